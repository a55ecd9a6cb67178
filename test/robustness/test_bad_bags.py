"""Bad-input suite: hand-made corruptions of a simulated flight, through ``rocket-ads process``.

Each case asserts the exit code, the message (topic, stamp, reason) and what was written; the
input bag is never modified.  The bags are rewritten with plain rosbags (``corruption.py``),
without the project's checksums: "someone else's tools".
"""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from pathlib import Path
from typing import Any

import corruption as cx
import numpy as np
import pytest

pytest.importorskip("rclpy")

from rocket_ads import bag_io, cli  # noqa: E402
from rocket_ads.estimation.validation import iso_stamp  # noqa: E402

IMU, MAG, SUN, GPS = "/imu/data_raw", "/imu/mag", "/sun_sensor/centroid", "/gps/fix"
pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 30.0}), seed=1)
    bag = tmp_path_factory.mktemp("bad") / "clean"
    bag_io.write_flight(f, bag)
    return bag


def digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def process(
    bag: Path, out: Path, capfd: pytest.CaptureFixture[str], *extra: str
) -> tuple[int, str]:
    before = digest(bag)
    rc = cli.main(["process", str(bag), "--out", str(out), "--no-plots", *extra])
    err = capfd.readouterr().err
    assert digest(bag) == before, "the input bag was modified"
    assert "Traceback" not in err
    return rc, err


def end_meta(summary: dict[str, Any]) -> dict[str, Any]:
    return dict(summary["run"]["estimator"]["end"])


def stamps(bag: Path, topic: str) -> list[int]:
    with bag_io.open_reader(bag) as r:
        return [cx.get_stamp(raw) for _, _, raw in r.raw_messages([topic])]


def edit_values(topic: str, which: dict[int, Any]) -> cx.Editor:
    """Editor applying ``which[index](raw, msgtype) -> raw`` to messages of ``topic``."""

    def ed(tp: str, msgtype: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        if tp != topic or i not in which:
            return None
        return [(cx.get_stamp(raw), which[i](raw, msgtype))]

    return ed


def nan(raw: bytes, mt: str) -> bytes:
    return cx.set_value(raw, mt, 0, float("nan"))


def times(k: float, comp: int = 0) -> Any:
    return lambda raw, mt: cx.set_value(raw, mt, comp, cx.get_value(raw, mt, comp) * k)


def scaled(k: float) -> Any:
    def f(raw: bytes, mt: str) -> bytes:
        for c in range(3):
            raw = cx.set_value(raw, mt, c, cx.get_value(raw, mt, c) * k)
        return raw

    return f


def const(v: float, comp: int = 0) -> Any:
    return lambda raw, mt: cx.set_value(raw, mt, comp, v)


# (name, topic, {index: edit}, reason key in rejected, expected count)
RECOVERABLE = [
    ("nan", IMU, {100: nan, 200: nan, 300: nan}, ("gyro", "non_finite"), 3),
    ("inf_mag", MAG, {50: const(float("inf"), 1)}, ("mag", "non_finite"), 1),
    ("saturated", IMU, {k: const(75.0) for k in range(400, 405)}, ("gyro", "saturated"), 5),
    ("spike", IMU, {k: const(-40.0) for k in (150, 350)}, ("gyro", "spike"), 2),
    ("field_magnitude", MAG, {k: scaled(1.3) for k in (120, 220, 320, 420)},
     ("mag", "field_magnitude"), 4),
    ("off_array", SUN, {3: const(3000.0), 5: const(-1500.0)}, ("sun", "off_array"), 2),
    ("glint", SUN, {k: lambda raw, mt: cx.set_value(raw, mt, 0, cx.get_value(raw, mt, 0) + 400.0)
                    for k in (24, 26)}, ("sun", "nis_gate"), 2),
    ("undecodable", IMU, {120: lambda raw, mt: raw[:12] + struct.pack("<I", 2**30) + raw[16:]},
     ("gyro", "undecodable"), 1),
    ("stamp_jump", IMU, {222: lambda raw, mt: cx.set_stamp(raw, cx.get_stamp(raw) + 4096 * 10**9)},
     ("gyro", "stamp_jump"), 1),
    # the first reading stamped 0 (a clock not yet set): a gap beyond max_gap_s stopped the run
    ("first_stamp", IMU, {0: lambda raw, mt: cx.set_stamp(raw, 0)}, ("gyro", "false_start"), 1),
]  # fmt: skip


@pytest.mark.parametrize("case", RECOVERABLE, ids=[c[0] for c in RECOVERABLE])
def test_recoverable_case(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str],
                          case: tuple) -> None:  # fmt: skip
    name, topic, which, (key, reason), n = case
    bag = tmp_path / name
    cx.rewrite_bag(base, bag, edit_values(topic, which))
    out = tmp_path / "out"
    rc, err = process(bag, out, capfd)
    assert rc == 0, err
    summary = json.loads((out / "summary.json").read_text())
    end = end_meta(summary)
    assert end["rejected"][key][reason] == n, end["rejected"]
    assert end["status"] == "ok" and end["complete"]
    # the message names the topic, the stamp (ns and UTC) and the reason
    first = min(which)
    t = stamps(bag, topic)[first] if name != "undecodable" else stamps(base, topic)[first]
    if name in ("stamp_jump", "first_stamp"):
        t = stamps(bag, topic)[first]
    if name == "first_stamp":  # the flight's start was cut: said at the end, whatever the share
        assert any("false_start 1" in w for w in end["input_warnings"]), end["input_warnings"]
    msg = end["rejection_examples"][key][reason][0]
    assert topic.lstrip("/") in msg and reason in msg
    if name != "glint":  # gated readings are counted in stamp order as well
        assert str(t) in msg and iso_stamp(t) in msg
    assert f"rejected {topic.lstrip('/')} sample at stamp" in err
    assert (out / "attitude.csv").exists() and summary["error_statistics"]["smoother"][
        "mean_deg"
    ] < 3


def test_backwards_and_repeated_stamps(base: Path, tmp_path: Path,
                                       capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    st = stamps(base, IMU)
    bag = tmp_path / "order"
    cx.rewrite_bag(base, bag, edit_values(IMU, {
        150: lambda raw, mt: cx.set_stamp(raw, st[140]),
        160: lambda raw, mt: cx.set_stamp(raw, st[159]),
    }))  # fmt: skip
    rc, err = process(bag, tmp_path / "out", capfd)
    assert rc == 0
    end = end_meta(json.loads((tmp_path / "out" / "summary.json").read_text()))
    assert end["rejected"]["gyro"] == {"out_of_order": 1, "duplicate": 1}
    assert f"{st[140]} ns" in err and "out_of_order" in err and "duplicate" in err


@pytest.mark.parametrize("topics", [False, True], ids=["direct", "through_topics"])
def test_stamp_moved_ahead_is_rejected_not_the_readings_after_it(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str], topics: bool
) -> None:
    """A gyro and a TAM stamp 0.27 s ahead (bit 28 of nanosec; below max_gap_s): the two
    readings are rejected, and the 5 gyro and 2 TAM readings after them are not (the screen
    before stamp_hold took them for out of order)."""
    g, m = stamps(base, IMU), stamps(base, MAG)
    bag = tmp_path / "ahead"
    cx.rewrite_bag(base, bag, lambda tp, mt, i, raw: (
        [(cx.get_stamp(raw), cx.set_stamp(raw, g[150] + 2**28))] if tp == IMU and i == 150
        else [(cx.get_stamp(raw), cx.set_stamp(raw, m[80] + 2**28))] if tp == MAG and i == 80
        else None))  # fmt: skip
    extra = ["--through-topics"] if topics else []
    rc, err = process(bag, tmp_path / "out", capfd, *extra)
    assert rc == 0
    end = end_meta(json.loads((tmp_path / "out" / "summary.json").read_text()))
    assert end["rejected"]["gyro"] == {"stamp_jump": 1}
    assert end["rejected"]["mag"] == {"stamp_jump": 1}
    assert f"{g[150] + 2**28} ns" in err and "not confirmed" in err


def drop_range(topic: str, lo: int, hi: int) -> cx.Editor:
    def ed(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        return [] if tp == topic and lo <= i < hi else None

    return ed


def test_gap_within_the_limit_is_flagged(base: Path, tmp_path: Path,
                                         capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    bag = tmp_path / "gap"
    cx.rewrite_bag(base, bag, drop_range(IMU, 300, 310))  # 0.55 s at 20 Hz
    rc, err = process(bag, tmp_path / "out", capfd)
    assert rc == 0
    end = end_meta(json.loads((tmp_path / "out" / "summary.json").read_text()))
    assert end["gaps"]["count"] == 1 and end["gaps"]["max_s"] == pytest.approx(0.55)
    assert "gap of 0.55 s" in err


@pytest.mark.parametrize("topics", [False, True], ids=["direct", "through_topics"])
def test_gap_beyond_the_limit_stops(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                    topics: bool) -> None:  # fmt: skip
    bag = tmp_path / "biggap"
    cx.rewrite_bag(base, bag, drop_range(IMU, 300, 340))  # 2.05 s
    t_after = stamps(bag, IMU)[300]
    rec = tmp_path / "rec"
    extra = ["--record", str(rec)] + (["--through-topics"] if topics else [])
    rc, err = process(bag, tmp_path / "out", capfd, *extra)
    assert rc == 1
    assert "imu/data_raw" in err and "gap of 2.05 s" in err and str(t_after) in err
    assert "max_gap_s" in err
    assert "topic 'gyro'" not in err  # the topic path's first look at the bag names it too
    assert not (tmp_path / "out").exists()
    # the record written so far is kept, closed, and says why it stopped
    with bag_io.open_reader(rec) as r:
        metas = [json.loads(r.deserialize(raw, "std_msgs/msg/String").data)
                 for _, _, raw in r.raw_messages(["/ads/record/meta"])]  # fmt: skip
    assert metas[-1]["kind"] == "end" and metas[-1]["complete"] is False
    assert "gap of" in metas[-1]["status"]


def test_failed_process_keeps_the_record_written_so_far(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Without --record the state record is temporary, but a failed run keeps it."""
    bag = tmp_path / "biggap"
    cx.rewrite_bag(base, bag, drop_range(IMU, 300, 340))
    rc, err = process(bag, tmp_path / "out", capfd)
    kept = tmp_path / "out.partial-record"
    assert rc == 1 and f"kept in {kept}" in err
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []  # no temp
    with bag_io.open_reader(kept) as r:
        metas = [json.loads(r.deserialize(raw, "std_msgs/msg/String").data)
                 for _, _, raw in r.raw_messages(["/ads/record/meta"])]  # fmt: skip
    assert metas[-1]["kind"] == "end" and metas[-1]["complete"] is False
    rc, err = process(bag, tmp_path / "out", capfd)  # again: a second name, nothing replaced
    assert rc == 1 and (tmp_path / "out.partial-record.1").is_dir() and kept.is_dir()


def test_unwritable_output_is_a_clear_error(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("not a folder")
    rc, err = process(base, tmp_path / "file" / "out", capfd)
    assert rc == 1 and "file" in err


@pytest.mark.parametrize("topics", [False, True], ids=["direct", "through_topics"])
def test_fatal_bag_problems(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str],
                            topics: bool) -> None:  # fmt: skip
    extra = ["--through-topics"] if topics else []
    # a required topic missing
    bag = tmp_path / "nosun"
    cx.rewrite_bag(base, bag, drop=(SUN,))
    rc, err = process(bag, tmp_path / "o1", capfd, *extra)
    assert rc == 1 and "sun_sensor/centroid" in err and "missing" in err
    assert not (tmp_path / "o1").exists()
    assert not list(tmp_path.glob("o1.partial-record*"))  # a record without steps: not kept
    # an unknown message type on a required topic (same bytes, another declared type)
    bag = tmp_path / "retyped"
    cx.rewrite_bag(base, bag, retype={SUN: "geometry_msgs/msg/Vector3Stamped"})
    rc, err = process(bag, tmp_path / "o2", capfd, *extra)
    assert rc == 1 and "geometry_msgs/msg/Vector3Stamped" in err
    assert "expected geometry_msgs/msg/PointStamped" in err
    assert not (tmp_path / "o2").exists()


@pytest.mark.parametrize("topics", [False, True], ids=["direct", "through_topics"])
def test_truncated_and_corrupted_storage(base: Path, tmp_path: Path,
                                         capfd: pytest.CaptureFixture[str],
                                         topics: bool) -> None:  # fmt: skip
    """Refused on both paths, through topics before anything is played (the player would
    otherwise publish the readable part and the estimator see a gap)."""
    extra = ["--through-topics"] if topics else []
    bag = tmp_path / "trunc"
    shutil.copytree(base, bag)
    (mcap,) = bag.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    rc, err = process(bag, tmp_path / "o1", capfd, *extra)
    assert rc == 1 and str(bag) in err
    assert "truncated" in err and "corrupt" in err, err
    assert not (tmp_path / "o1").exists()
    # bytes changed in place inside a chunk (the bag's checksum catches it)
    bag = tmp_path / "flipped"
    shutil.copytree(base, bag)
    (mcap,) = bag.glob("*.mcap")
    buf = bytearray(mcap.read_bytes())
    i = len(buf) // 2
    buf[i : i + 8] = bytes(b ^ 0x5A for b in buf[i : i + 8])
    mcap.write_bytes(bytes(buf))
    rc, err = process(bag, tmp_path / "o2", capfd, *extra)
    assert rc == 1 and str(bag) in err and "corrupt" in err
    assert "gap of" not in err and "max_gap_s" not in err, err
    assert not (tmp_path / "o2").exists()
    assert not list(tmp_path.glob("o2.partial-record*"))  # refused before the run


def both_paths(bag: Path, tmp_path: Path,
               capfd: pytest.CaptureFixture[str]) -> list[tuple[Path, dict[str, Any]]]:  # fmt: skip
    """``process`` on the direct and on the topic path: ``(out dir, end meta)`` of each."""
    runs = []
    for extra in ([], ["--through-topics"]):
        out = tmp_path / f"out{len(extra)}"
        rc, _ = process(bag, out, capfd, *extra)
        assert rc == 0
        runs.append((out, end_meta(json.loads((out / "summary.json").read_text()))))
    return runs


def test_log_times_behind_the_stamps(base: Path, tmp_path: Path,
                                     capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """Sun readings logged 3 s after their stamps (a bag recorded from a slow link): the
    player replays in log-time order, the estimator goes by stamps -- through topics the
    pipeline advances the filter only over what every topic has delivered, so the result is
    the direct path's, with nothing rejected as late."""

    def ed(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        return [(cx.get_stamp(raw) + 3 * 10**9, raw)] if tp == SUN else None

    bag = tmp_path / "late"
    cx.rewrite_bag(base, bag, ed)
    got = []
    for out, end in both_paths(bag, tmp_path, capfd):
        assert end["rejected"] == {}, end["rejected"]
        got.append(np.loadtxt(out / "attitude.csv", delimiter=",", skiprows=1))
    assert got[0].shape == got[1].shape
    np.testing.assert_allclose(got[0], got[1], rtol=0, atol=1e-9)  # the same to rounding


def test_both_paths_count_the_same(base: Path, tmp_path: Path,
                                   capfd: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """A bag with several kinds of bad samples: the direct and the topic path agree."""
    st = stamps(base, IMU)
    edits = {
        100: nan,
        150: lambda raw, mt: cx.set_stamp(raw, st[140]),
        250: const(80.0),
        300: lambda raw, mt: cx.set_stamp(raw, cx.get_stamp(raw) + 2**20 * 10**9),
    }

    ts = bag_io.typestore()

    def no_fix(raw: bytes, mt: str) -> bytes:  # a receiver without a fix reports 0/0/0
        msg = ts.deserialize_cdr(raw, mt)
        msg.status.status, msg.latitude, msg.longitude, msg.altitude = -1, 0.0, 0.0, 0.0
        return bytes(ts.serialize_cdr(msg, mt))

    def ed(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        if tp == IMU and i in edits:
            return [(cx.get_stamp(raw), edits[i](raw, mt))]
        if tp == MAG and i in (90, 190):
            return [(cx.get_stamp(raw), scaled(1.4)(raw, mt))]
        if tp == GPS and 40 <= i < 60:
            return [(cx.get_stamp(raw), no_fix(raw, mt))]
        return None

    bag = tmp_path / "mixed"
    cx.rewrite_bag(base, bag, ed)
    got = []
    for out, end in both_paths(bag, tmp_path, capfd):
        got.append((end["rejected"], end["received"], end["accepted"]))
        # the no-fix 0/0/0 positions are not in the solution's ECI positions either
        with bag_io.open_reader(out / "solution") as r:
            pos = np.array([[p.x, p.y, p.z] for p in (
                r.deserialize(raw, info.msgtype).pose.pose.position
                for info, _, raw in r.raw_messages(["/ads/smoothed/odometry"]))])  # fmt: skip
        assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) < 5e3  # m per step
    assert got[0] == got[1]
    assert got[0][0]["gyro"] == {"non_finite": 1, "out_of_order": 1, "saturated": 1,
                                 "stamp_jump": 1}  # fmt: skip
    assert got[0][0]["mag"]["field_magnitude"] == 2  # and none from the no-fix positions
    assert got[0][0]["gps"] == {"no_fix": 20}


@pytest.mark.parametrize("topics", [False, True], ids=["direct", "through_topics"])
def test_truth_attitude_without_rate(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str], topics: bool
) -> None:
    """A reference attitude without rates (another system's truth): processed, and the error
    statistics are computed against it."""
    bag = tmp_path / "norate"
    cx.rewrite_bag(base, bag, drop=("/truth/rate",))
    with bag_io.open_reader(bag) as r:
        assert r.find_topic("truth/rate") is None and r.find_topic("truth/attitude") is not None
    flight = bag_io.read_flight(bag)
    assert flight.truth is not None and np.isnan(flight.truth.w).all()
    rc, err = process(bag, tmp_path / "out", capfd, *(["--through-topics"] if topics else []))
    assert rc == 0, err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["error_statistics"]["smoother"]["mean_deg"] < 1.0


def test_a_topic_losing_many_samples_is_warned_about(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Every 10th IMU message logged 120 ms late (after the next two, at 20 Hz): its stamp goes
    backwards in the bag's order, so it is rejected (INTERFACES.md), one by one at INFO --
    and at the end of the run a warning names the topic, the share, the reason and what to
    check, in the log, summary.json and the printed report."""
    bag = tmp_path / "late_log"

    def late(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        return [(cx.get_stamp(raw) + 120_000_000, raw)] if tp == IMU and i % 10 == 5 else None

    cx.rewrite_bag(base, bag, late)
    out = tmp_path / "out"
    rc = cli.main(["process", str(bag), "--out", str(out), "--no-plots"])
    cap = capfd.readouterr()
    assert rc == 0, cap.err
    end = end_meta(json.loads((out / "summary.json").read_text()))
    n = len(stamps(base, IMU))
    assert end["rejected"]["gyro"] == {"out_of_order": len(range(5, n, 10))}
    (w,) = end["input_warnings"]
    assert w.startswith(f"imu/data_raw: {len(range(5, n, 10))} of {n} samples rejected (10.0 %)")
    assert "out_of_order" in w and "log time at its stamp" in w
    (logged,) = [ln for ln in cap.err.splitlines() if w in ln]
    assert logged.startswith("[WARN]") and "[estimator]" in logged
    assert f"WARNING (input): {w}" in cap.out
    # the clean flight: no warning
    rc = cli.main(["process", str(base), "--out", str(tmp_path / "clean"), "--no-plots"])
    assert rc == 0
    clean = end_meta(json.loads((tmp_path / "clean" / "summary.json").read_text()))
    assert clean["input_warnings"] == [] and "WARNING (input)" not in capfd.readouterr().out


def test_stamps_counting_from_boot_are_named(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Every stamp moved to 100 s after the epoch (a clock counting from boot): the run
    cannot start (the Earth hides the sun on 1970-01-01 at these positions), and the messages
    say that the stamps are the problem, not only which readings were rejected."""
    t0 = min(stamps(base, IMU))
    shift = t0 - 100_000_000_000

    def boot(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        if mt == "std_msgs/msg/String":
            return [(100_000_000_000, raw)]
        t = cx.get_stamp(raw) - shift
        return [(t, cx.set_stamp(raw, t))]

    bag = tmp_path / "boot"
    cx.rewrite_bag(base, bag, boot)
    rc, err = process(bag, tmp_path / "out", capfd)
    assert rc == 1 and not (tmp_path / "out").exists()
    assert "the stamps are before 1990 (the latest, 1970-01-01T00:0" in err
    assert "not the time since boot" in err
    (last,) = [ln for ln in err.splitlines() if ln.startswith("rocket-ads process: error")]
    assert "no usable start" in last and "before 1990" in last


def test_lost_gyro_frames_are_bridged_alike_on_both_paths(
    base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Gyro messages lost in three bursts (10, 6 and 2 readings: telemetry frames): each
    hole is bridged (gyro_bridge_s), counted with its longest interval in the end meta and
    printed in the report, the same on the direct and the topic path (the same held rates,
    the same solution)."""
    lost = set(range(100, 110)) | set(range(300, 306)) | {450, 451}
    bag = tmp_path / "frames"
    cx.rewrite_bag(base, bag, lambda tp, mt, i, raw: [] if tp == IMU and i in lost else None)
    t = stamps(base, IMU)
    runs = both_paths(bag, tmp_path, capfd)
    sols = []
    for out, end in runs:
        b = end["bridged"]
        assert b["count"] == 3 and b["first_t_ns"] == t[99]
        assert b["max_s"] == pytest.approx((t[110] - t[99]) * 1e-9)
        s = json.loads((out / "summary.json").read_text())
        sols.append(s["error_statistics"]["smoother"]["mean_deg"])
    assert sols[0] == pytest.approx(sols[1], rel=1e-9)
    rc = cli.main(["process", str(bag), "--out", str(tmp_path / "shown"), "--no-plots"])
    assert rc == 0
    assert "Gyro holes (lost readings) bridged: 3, the longest 0.550 s" in capfd.readouterr().out
    rc = cli.main(["process", str(base), "--out", str(tmp_path / "clean"), "--no-plots"])
    assert rc == 0 and "bridged" not in capfd.readouterr().out
    assert (
        end_meta(json.loads((tmp_path / "clean" / "summary.json").read_text()))["bridged"]["count"]
        == 0
    )
