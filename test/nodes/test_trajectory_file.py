"""Positions from a trajectory file instead of ``gps/fix`` (INTERFACES.md, ``trajectory_file``).

The oracle is the same flight with its positions on ``gps/fix``: the record must be the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rocket_ads import bag_io, cli, pipeline, record  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

pytestmark = pytest.mark.ros
OVR = {"reinit_check_s": 5.0, "pilot_window_s": 8.0}


def write_trajectory(path: Path, t_ns: Any, lat: Any, lon: Any, alt: Any) -> Path:
    lines = ["# positions of the flight", "t,alt_m,lat_deg,lon_deg"]  # any column order
    for t, a, b, c in zip(t_ns, alt, lat, lon):
        vals = ",".join(repr(float(x)) for x in (a, b, c))  # round-trip exact
        lines.append(f"{int(t) // 10**9}.{int(t) % 10**9:09d},{vals}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(bag with gps/fix, the same bag without it, the trajectory file)."""
    f = simulate(load_scenario("imef", {"duration_s": 20, "dss": {"sun_from_s": 3.0}}), seed=2)
    d = tmp_path_factory.mktemp("traj")
    bag_io.write_flight(f, d / "with_gps")
    bag_io.write_flight(f, d / "no_gps", topics=bag_io.TopicNames(gps="radar/other"))
    traj = write_trajectory(d / "trajectory.csv", f.pos_t_ns, f.lat_deg, f.lon_deg, f.alt_m)
    return d / "with_gps", d / "no_gps", traj


@pytest.mark.parametrize("use_topics", [False, True], ids=["direct", "through_topics"])
def test_trajectory_file_replaces_gps_fix(tmp_path: Path, bags: tuple, use_topics: bool) -> None:
    with_gps, no_gps, traj = bags
    with pytest.raises(bag_io.BagError, match="gps/fix"):  # without the file: missing topic
        pipeline.estimate(no_gps, tmp_path / "r0", use_topics=use_topics, progress=lambda x: None)
    ref_s = pipeline.estimate(
        with_gps, tmp_path / "ref", use_topics=use_topics, overrides=OVR, progress=lambda x: None
    )
    s = pipeline.estimate(
        no_gps,
        tmp_path / "rec",
        use_topics=use_topics,
        overrides={**OVR, "trajectory_file": str(traj)},
        progress=lambda x: None,
    )
    assert s["status"] == "ok" and s["accepted"]["gps"] == ref_s["accepted"]["gps"] > 100
    assert s["start"]["method"] == "pilot" and s["start"]["q"] == ref_s["start"]["q"]
    ref, rec = record.read_record(tmp_path / "ref"), record.read_record(tmp_path / "rec")
    assert np.array_equal(rec.t_ns, ref.t_ns)
    assert np.max(np.abs(rec.q_plus - ref.q_plus)) < 1e-12
    assert np.max(np.abs(rec.P_plus - ref.P_plus)) < 1e-12 * np.max(np.abs(ref.P_plus))
    # the record carries the positions on gps/fix, as the smoother's products need them
    t_ref, raw_ref = ref.extra["/gps/fix"]
    t_rec, raw_rec = rec.extra["/gps/fix"]
    assert list(t_rec) == list(t_ref)
    dec = [bag_io.gps_to_array(bag_io.typestore().deserialize_cdr(r, bag_io.MSGTYPES["gps"]))
           for r in (raw_rec[0], raw_rec[-1], raw_ref[0], raw_ref[-1])]  # fmt: skip
    assert dec[0][0] == dec[2][0] and np.array_equal(dec[0][1], dec[2][1])
    assert dec[1][0] == dec[3][0] and np.array_equal(dec[1][1], dec[3][1])


def test_process_command_with_a_trajectory(tmp_path: Path, bags: tuple,
                                           capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    _, no_gps, traj = bags
    out = tmp_path / "out"
    assert cli.main(["process", str(no_gps), "--out", str(out), "--no-plots",
                     "--trajectory", str(traj)]) == 0  # fmt: skip
    assert (out / "attitude.csv").is_file()
    bad = tmp_path / "bad.csv"
    bad.write_text("t,lat_deg,lon_deg\n1,2,3\n")
    rc = cli.main(["process", str(no_gps), "--out", str(tmp_path / "o2"), "--trajectory", str(bad)])
    err = capfd.readouterr().err
    assert rc != 0 and "alt_m" in err and str(bad) in err and "Traceback" not in err
    assert not (tmp_path / "o2").exists()
