"""Test-session set-up: ROS traffic stays in this process, each session on its own domain.

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``: the tests are single-process (in-process executors),
  so nothing is sent off loopback.  Subprocesses the tests start get ``LOCALHOST``.
* ``ROS_DOMAIN_ID`` is drawn per session (0-101) so parallel runs do not cross-talk.
* ``ROS_LOG_DIR`` lives under the session's temporary folder.
* A session started with SIGINT ignored (``nohup``, ``make test &`` from a script) gets
  Python's own SIGINT handler back, so the Ctrl-C tests -- in this process and in the
  subprocesses they start, which inherit an ignored signal -- test what a terminal gives.
"""

from __future__ import annotations

import os
import random
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(0, 101)))
_LOG = Path(tempfile.mkdtemp(prefix="rocket_ads_test_ros_log_"))
os.environ["ROS_LOG_DIR"] = str(_LOG)
os.environ.setdefault("MPLBACKEND", "Agg")
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def ros_context() -> Iterator[object]:
    """A fresh, initialised ``rclpy.Context`` for one test, shut down afterwards."""
    rclpy = pytest.importorskip("rclpy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


@pytest.fixture
def subprocess_env() -> dict[str, str]:
    """Environment for ROS subprocesses started by a test: loopback discovery only."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env
