"""``--ros-args -r``: remapped input topics are read from the bag under their remapped names
(INTERFACES.md: every topic is remappable), on both estimator paths and through the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rocket_ads import bag_io, cli  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

pytestmark = pytest.mark.ros
REMAP = ["--ros-args", "-r", "imu/data_raw:=/rocket/gyro", "-r", "gps/fix:=radar/fix"]


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    f = simulate(load_scenario("caper", {"duration_s": 30.0}), seed=1)
    d = tmp_path_factory.mktemp("remap")
    bag_io.write_flight(f, d / "plain")
    bag_io.write_flight(f, d / "renamed", topics=bag_io.TopicNames(imu="rocket/gyro",
                                                                   gps="radar/fix"))  # fmt: skip
    return d / "plain", d / "renamed"


@pytest.mark.parametrize("topics", [[], ["--through-topics"]], ids=["direct", "through_topics"])
def test_remapped_inputs(tmp_path: Path, bags: tuple, topics: list[str],
                         capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    plain, renamed = bags
    base = ["process", "--no-plots", *topics]
    assert cli.main([*base, str(plain), "--out", str(tmp_path / "ref")]) == 0
    rc = cli.main([*base, str(renamed), "--out", str(tmp_path / "x")])
    err = capfd.readouterr().err
    assert rc == 1 and "imu/data_raw" in err and "missing" in err  # not remapped: not found
    rc = cli.main([*base, "--publish", str(renamed), "--out", str(tmp_path / "out"), *REMAP])
    assert rc == 0, capfd.readouterr().err
    ref = json.loads((tmp_path / "ref" / "summary.json").read_text())
    got = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert got["samples"] == ref["samples"]
    for k in ("filter", "smoother"):
        e, e_ref = got["error_statistics"][k], ref["error_statistics"][k]
        assert e["mean_deg"] == pytest.approx(e_ref["mean_deg"], rel=1e-9), k
    end = got["run"]["estimator"]["end"]
    assert end["accepted"] == ref["run"]["estimator"]["end"]["accepted"]
    # run facts: the flight bag read, absolute, on either path; process's record was
    # temporary, so no path to a deleted folder
    assert end["source_bag"] == str(renamed.resolve())
    assert ref["run"]["estimator"]["end"]["source_bag"] == str(plain.resolve())
    assert got["run"]["record"] is None and "--record" in got["run"]["record_note"]
    assert end["accepted"]["gyro"] > 500 and end["accepted"]["gps"] > 200
    # (through topics the run repeats to rounding only: the chunking of the steps varies)
    a, b = (np.loadtxt(tmp_path / d / "attitude.csv", delimiter=",", skiprows=1)
            for d in ("ref", "out"))  # fmt: skip
    assert a.shape == b.shape
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_ros_args_only_for_ros_commands(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        cli.main(["simulate", "caper", "--out", str(tmp_path / "b"), *REMAP])


@pytest.mark.parametrize("bad", [["--bogus-option"], ["-r", "no_rule_here"]])
def test_bad_ros_args_are_a_clear_error(tmp_path: Path, bags: tuple, bad: list[str],
                                        capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    plain, _ = bags
    rc = cli.main(["process", str(plain), "--out", str(tmp_path / "o"), "--ros-args", *bad])
    err = capfd.readouterr().err
    assert rc == 1 and "ROS arguments" in err and bad[-1] in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() and list(tmp_path.iterdir()) == []
