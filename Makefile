# rocket_ads — the two commands of the README:
#   make demo   set up .venv and run the main job on the shipped default flight
#   make test   set up .venv and run every check (ruff, mypy, pytest, colcon layout)

PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.rocket_ads-installed
BUILD   := build
OUT     ?= out/demo
DEMO_BAG ?= bags/imef

# Every ROS process started from here stays on this machine and logs under build/.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_LOG_DIR ?= $(CURDIR)/$(BUILD)/ros_log
export MPLBACKEND ?= Agg
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: venv demo test lint typecheck pytest bags check-bags benchmark clean clean-cache

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(VPY) || $(PY) -m venv $(VENV)
	@touch $(VENV)/COLCON_IGNORE
	@echo "[setup] installing the environment into $(VENV) (ROS 2 Jazzy wheels, numpy, scipy, ...)"
	@$(VPY) -m pip install -q -r requirements.txt 2>&1 | grep -v "^WARNING: Location" || true
	@$(VPY) -m pip install -q --no-deps --no-build-isolation --use-pep517 -e . 2>&1 | grep -v "^WARNING: Location" || true
	@$(VPY) -c "import rclpy, rosbags, ppigrf, numba, rocket_ads" || (echo "[setup] environment check failed" >&2; exit 1)
	@touch $@

demo: venv
	@mkdir -p $(BUILD)
	$(VENV)/bin/rocket-ads demo --bag $(DEMO_BAG) --out $(OUT)

lint: venv
	$(VENV)/bin/ruff check rocket_ads test benchmarks tools setup.py
	$(VENV)/bin/ruff format --check rocket_ads test benchmarks tools setup.py

typecheck: venv
	$(VENV)/bin/mypy rocket_ads

pytest: venv
	@mkdir -p $(BUILD)
	$(VPY) -m pytest -q

test: lint typecheck pytest

bags: venv
	$(VPY) tools/make_bags.py

benchmark: venv
	$(VPY) benchmarks/run_all.py

clean: clean-cache
	rm -rf $(BUILD) out

# numba's cache does not track kernels called from a cached kernel (edit a sensor kernel -> run this)
clean-cache:
	find rocket_ads \( -name '*.nbi' -o -name '*.nbc' \) -delete
