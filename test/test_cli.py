"""The ``rocket-ads`` command: clear errors without tracebacks, and the simulate command."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rocket_ads import bag_io, cli


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return subprocess.run(
        [sys.executable, "-m", "rocket_ads.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip


def test_simulate_writes_a_readable_bag(tmp_path: Path) -> None:
    out = tmp_path / "flight"
    rc = cli.main(["simulate", "caper", "--out", str(out), "--seed", "2", "--set", "duration_s=5"])
    assert rc == 0
    flight = bag_io.read_flight(out)
    assert flight.meta.get("seed") == 2
    assert len(flight.gyro_t_ns) == 5 * 20 + 1 or len(flight.gyro_t_ns) == 5 * 20
    assert flight.truth is not None


def test_unknown_scenario_key_is_a_clear_error(tmp_path: Path) -> None:
    res = _run("simulate", "imef", "--out", str(tmp_path / "x"), "--set", "bogus=1", cwd=tmp_path)
    assert res.returncode == 2
    assert "bogus" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "x").exists()


def test_missing_bag_is_a_clear_error(tmp_path: Path) -> None:
    res = _run("process", str(tmp_path / "nope"), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert res.returncode != 0
    assert "nope" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "out").exists()


def test_bag_without_required_topic_names_it(tmp_path: Path) -> None:
    from rocket_ads.simulation import load_scenario, simulate

    flight = simulate(load_scenario("caper", {"duration_s": 5}), seed=1)
    bag = tmp_path / "nosun"
    bag_io.write_flight(flight, bag, topics=bag_io.TopicNames(sun="other/centroid"))
    res = _run("process", str(bag), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert res.returncode != 0
    assert "sun_sensor/centroid" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "out").exists()
    # estimate: no record is left behind (a re-run after fixing the bag is not refused), on
    # the topic path and the direct one; a record that was there before is never removed
    for direct in ([], ["--direct"]):
        res = _run("estimate", str(bag), "--record", str(tmp_path / "rec"), *direct, cwd=tmp_path)
        assert res.returncode == 1 and "sun_sensor/centroid" in res.stderr, res.stderr
        assert not (tmp_path / "rec").exists(), direct
    (tmp_path / "rec").mkdir()
    res = _run("estimate", str(bag), "--record", str(tmp_path / "rec"), cwd=tmp_path)
    assert res.returncode != 0 and (tmp_path / "rec").is_dir()


def test_out_never_replaces_an_input_or_a_foreign_folder(tmp_path: Path) -> None:
    from rocket_ads.simulation import load_scenario, simulate

    flight = simulate(load_scenario("caper", {"duration_s": 5}), seed=1)
    here = tmp_path / "flightdir"
    bag = here / "bag"
    bag_io.write_flight(flight, bag)
    (here / "notes.txt").write_text("mine")
    before = {str(p): p.read_bytes() for p in here.rglob("*") if p.is_file()}
    cases = [
        (("process", str(bag), "--out", str(here)), "contains the input"),
        (("process", str(bag), "--out", str(bag)), "is the input"),
        (("process", str(bag), "--out", str(bag / "products")), "lies in the input"),
        (("smooth", str(bag), "--out", str(here)), "contains the input"),
    ]
    for argv, what in cases:
        res = _run(*argv, cwd=tmp_path)
        assert res.returncode != 0, argv
        assert what in res.stderr and "Traceback" not in res.stderr, (argv, res.stderr)
    # a folder that is not a previous products folder is refused before the run
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("keep")
    res = _run("process", str(bag), "--out", str(other), cwd=tmp_path)
    assert res.returncode == 2 and "is not a products folder (keep.txt)" in res.stderr
    assert (other / "keep.txt").read_text() == "keep"
    assert {str(p): p.read_bytes() for p in here.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flightdir", "other"]


@pytest.mark.parametrize("argv", [["--help"], ["process", "--help"], ["demo", "--help"]])
def test_help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_report_shows_the_mean_nis_and_warns_when_it_does_not_fit(tmp_path: Path) -> None:
    from rocket_ads.cli import format_report

    ok = {"nis": {"tam": {"mean_nis": 1.25, "dof": 3}, "dss": {"mean_nis": 0.94, "dof": 1}}}
    text = format_report(ok, tmp_path, 1.0)
    assert "Mean NIS: TAM 1.25 (3 dof), DSS 0.94 (1 dof)" in text and "warning" not in text
    bad = {"nis": {"tam": {"mean_nis": 4.42, "dof": 3}, "dss": {"mean_nis": 6.27, "dof": 1}}}
    text = format_report(bad, tmp_path, 1.0)
    assert "warning: the innovations are larger" in text and "TAM 4.42, DSS 6.27" in text
    assert "reference-field error" not in text
    rfe = {"sigma_nT": 90.0, "considered": True}
    text = format_report({"run": {"reference_field_error": rfe}}, tmp_path, 1.0)
    assert "Sigmas include a 90 nT reference-field error per ECI axis" in text
    rfe["considered"] = False
    assert "reference-field" not in format_report({"run": {"reference_field_error": rfe}},
                                                  tmp_path, 1.0)  # fmt: skip


def test_sigterm_mid_process_cleans_up(tmp_path: Path) -> None:
    """SIGTERM (a scheduler, ``timeout``, ``kill``) ends ``process`` like Ctrl-C: cleanup
    runs (no temporary folder left, no products), the partial record is kept under its
    documented name, and the exit status is the shell's 143 (the default action would have
    skipped the cleanup)."""
    import signal
    import time

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF", MPLBACKEND="Agg")
    bag = Path(__file__).resolve().parents[1] / "bags" / "imef"
    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, "-m", "rocket_ads.cli", "process", str(bag), "--out", str(out)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert p.stderr is not None
        seen = []
        for line in p.stderr:  # progress lines: the estimator is running
            seen.append(line)
            if "estimate:" in line and "%" in line:
                break
        time.sleep(0.5)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    err = "".join(seen) + err
    assert p.returncode == 143, err
    assert "rocket-ads: interrupted" in err and "Traceback" not in err, err
    assert not out.exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.partial-record"], err


def test_position_track_ending_early(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """A gps/fix track that ends 25 s before the sensors (GPS lost lock): the later TAM
    readings use the track's ballistic continuation (a warning says so; summary.json's
    position_track), so nothing is rejected and the smoother is as accurate as with the whole
    track; with position_extrapolation_s 0 they are rejected (no_position) with a warning."""
    import json
    from dataclasses import replace

    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 60}), seed=2)
    keep = f.pos_t_ns <= f.pos_t_ns[0] + 35_000_000_000
    short = replace(f, pos_t_ns=f.pos_t_ns[keep], lat_deg=f.lat_deg[keep],
                    lon_deg=f.lon_deg[keep], alt_m=f.alt_m[keep])  # fmt: skip
    bag_io.write_flight(f, tmp_path / "full")
    bag_io.write_flight(short, tmp_path / "short")
    runs = {"full": ["full"], "short": ["short"], "off": ["short"]}
    summ = {}
    for name, (bag,) in runs.items():
        ros = ["--ros-args", "-p", "position_extrapolation_s:=0"] if name == "off" else []
        rc = cli.main(["process", str(tmp_path / bag), "--out", str(tmp_path / f"o_{name}"),
                       "--no-plots", *ros])  # fmt: skip
        err = capfd.readouterr().err
        assert rc == 0, err
        summ[name] = json.loads((tmp_path / f"o_{name}" / "summary.json").read_text())
        track = summ[name]["run"]["estimator"]["end"]["position_track"]
        if name == "full":
            assert track["mag_after_end_s"] == 0.0 and "position track ends" not in err
        else:
            assert track["mag_after_end_s"] == pytest.approx(25.0, abs=0.1)
            assert "the position track ends at" in err, err
    rej = {k: s["run"]["estimator"]["end"]["rejected"] for k, s in summ.items()}
    assert rej["full"] == {} and rej["short"] == {}
    # 20 Hz TAM; the second after the last fix is within the models' 1 s tolerance
    assert rej["off"]["mag"]["no_position"] == 24 * 20
    err = {k: s["error_statistics"]["smoother"]["mean_deg"] for k, s in summ.items()}
    assert err["short"] == pytest.approx(err["full"], rel=0.02), err
    assert err["off"] > 1.15 * err["full"], err  # (measured 1.20 vs 0.95 deg)


def test_position_track_starting_late(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """A gps/fix track that starts 25 s after the sensors (the receiver acquired late): the
    earlier TAM and sun readings use the track's ballistic continuation back in time (a
    warning; summary.json's position_track), on both paths alike, so nothing is rejected and
    the first 25 s are as with the whole track; with position_extrapolation_s 0 they are
    rejected (no_position) with a warning."""
    import json
    from dataclasses import replace

    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 60}), seed=2)
    keep = f.pos_t_ns >= f.pos_t_ns[0] + 25_000_000_000
    late = replace(f, pos_t_ns=f.pos_t_ns[keep], lat_deg=f.lat_deg[keep],
                   lon_deg=f.lon_deg[keep], alt_m=f.alt_m[keep])  # fmt: skip
    bag_io.write_flight(f, tmp_path / "full")
    bag_io.write_flight(late, tmp_path / "late")
    runs = {"full": ("full", []), "late": ("late", []), "topics": ("late", ["--through-topics"]),
            "off": ("late", ["--ros-args", "-p", "position_extrapolation_s:=0"])}  # fmt: skip
    summ = {}
    for name, (bag, extra) in runs.items():
        rc = cli.main(["process", str(tmp_path / bag), "--out", str(tmp_path / f"o_{name}"),
                       "--no-plots", *extra])  # fmt: skip
        err = capfd.readouterr().err
        assert rc == 0, err
        summ[name] = json.loads((tmp_path / f"o_{name}" / "summary.json").read_text())
        track = summ[name]["run"]["estimator"]["end"]["position_track"]
        if name == "full":
            assert track["mag_before_start_s"] == 0.0 and "position track starts" not in err
        else:
            assert track["mag_before_start_s"] == pytest.approx(25.0, abs=0.1)
            assert "the position track starts at" in err, err
            assert ("extrapolated back" in err) == (name != "off"), err
    assert (
        summ["topics"]["run"]["estimator"]["end"]["position_track"]
        == (summ["late"]["run"]["estimator"]["end"]["position_track"])
    )
    rej = {k: s["run"]["estimator"]["end"]["rejected"] for k, s in summ.items()}
    assert rej["full"] == {} and rej["late"] == {} and rej["topics"] == {}
    assert rej["off"]["mag"]["no_position"] == 24 * 20  # (the 1 s tolerance before the fix)
    from rocket_ads.attitude import error_angle

    a, e = {}, {}
    for k in summ:
        d = np.genfromtxt(tmp_path / f"o_{k}" / "attitude.csv", delimiter=",", names=True)
        a[k] = np.column_stack([d["qx"], d["qy"], d["qz"], d["qw"]])
        t = np.round((d["t"] - f.truth.t_ns[0] * 1e-9) * 20.0).astype(np.int64)  # 20 Hz rows
        first = (t >= 5 * 20) & (t < 25 * 20)  # from 5 s to the first fix
        e[k] = float(np.degrees(error_angle(f.truth.q[t[first]], a[k][first])).mean())
    np.testing.assert_allclose(a["topics"], a["late"], atol=1e-12)
    # the first 25 s: as with the whole track (on this 60 s flight the start carried back
    # from 26 s is no worse there; on the 300 s CAPER seed 1 with 30 s cut, 1.07 deg against
    # the whole track's 0.26 over the first 10 s)
    assert e["late"] == pytest.approx(e["full"], rel=0.01), e
    assert abs(e["off"] - e["full"]) > 0.05, e


def test_no_start_says_which_readings_were_missing(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A flight whose magnetometer is in the wrong unit (x 1e6): no start; the error says
    that every TAM reading was rejected and why, not only "no usable start"."""
    from dataclasses import replace

    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 20}), seed=1)
    bag_io.write_flight(replace(f, mag=f.mag * 1e6), tmp_path / "bad")
    rc = cli.main(["process", str(tmp_path / "bad"), "--out", str(tmp_path / "o"), "--no-plots"])
    err = capfd.readouterr().err
    assert rc == 1 and "no usable start" in err, err
    n = f.mag_t_ns.size
    assert f"imu/mag: {n} received, 0 accepted (rejected: " in err, err
    assert "sun_sensor/centroid: " in err and "Traceback" not in err


def test_position_track_gap_over_the_boost(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Fixes on the launcher, then none until 25 s into the sensors' data (a receiver losing
    lock in the boost): the spline joined a rocket at rest to one at km/s; the gap is filled
    from the ballistic arc of the fixes after it (a warning; summary.json's
    position_track.gaps), on both paths alike, so the first 25 s are as with the whole track;
    with position_extrapolation_s 0 the spline stays and they are not."""
    import json
    from dataclasses import replace

    from rocket_ads.attitude import error_angle
    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 60}), seed=2)
    keep = f.pos_t_ns >= f.pos_t_ns[0] + 25_000_000_000
    pad = int(f.meta["launch_ns"]) - np.arange(30, 0, -1, dtype=np.int64) * 1_000_000_000
    site = [np.full(30, v) for v in (69.2943, 16.02, 0.0)]
    cols = zip(("lat_deg", "lon_deg", "alt_m"), site, strict=True)
    gap = replace(f, pos_t_ns=np.concatenate([pad, f.pos_t_ns[keep]]),
                  **{k: np.concatenate([s, getattr(f, k)[keep]]) for k, s in cols})  # fmt: skip
    bag_io.write_flight(f, tmp_path / "full")
    bag_io.write_flight(gap, tmp_path / "gap")
    runs = {"full": ("full", []), "gap": ("gap", []), "topics": ("gap", ["--through-topics"]),
            "off": ("gap", ["--ros-args", "-p", "position_extrapolation_s:=0"])}  # fmt: skip
    summ, e, a = {}, {}, {}
    for name, (bag, extra) in runs.items():
        rc = cli.main(["process", str(tmp_path / bag), "--out", str(tmp_path / f"o_{name}"),
                       "--no-plots", *extra])  # fmt: skip
        err = capfd.readouterr().err
        assert rc == 0, err
        summ[name] = json.loads((tmp_path / f"o_{name}" / "summary.json").read_text())
        gaps = summ[name]["run"]["estimator"]["end"]["position_track"].get("gaps", [])
        filled = name in ("gap", "topics")
        assert ("ballistic arc of the fixes after it" in err) == filled, err
        assert [g["filled_from"] for g in gaps] == (["after"] if filled else []), gaps
        d = np.genfromtxt(tmp_path / f"o_{name}" / "attitude.csv", delimiter=",", names=True)
        a[name] = np.column_stack([d["qx"], d["qy"], d["qz"], d["qw"]])
        t = np.round((d["t"] - f.truth.t_ns[0] * 1e-9) * 20.0).astype(np.int64)  # 20 Hz rows
        first = (t >= 5 * 20) & (t < 25 * 20)  # from 5 s to the first fix after the gap
        e[name] = float(np.degrees(error_angle(f.truth.q[t[first]], a[name][first])).mean())
    track = {k: s["run"]["estimator"]["end"]["position_track"] for k, s in summ.items()}
    assert track["topics"] == track["gap"]
    np.testing.assert_allclose(a["topics"], a["gap"], atol=1e-12)
    assert e["gap"] == pytest.approx(e["full"], rel=0.01), e
    # the spline's field (up to hundreds of nT off) changes the first 25 s (measured 0.849
    # against 0.867 deg: on this 60 s flight the early calibration makes it no worse; on the
    # 300 s CAPER seed 1 with the track from first sun + 30 s, 0.31 against 0.25 over the
    # first 10 s, benchmarks/position_track.py)
    assert abs(e["off"] - e["full"]) > 0.01, e
