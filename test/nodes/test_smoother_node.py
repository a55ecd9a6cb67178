"""Tests of the smoother node: a state record in, every postflight product out.

The record is written with the project's own record writer (``rocket_ads.record``): the
steps of a batch filter run over a short simulated flight plus the pass-through truth and
``gps/fix`` topics copied from the flight's bag.  The node's products are compared with the
same pipeline run directly on arrays (filter -> smoother -> ``build_solution``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")
record = pytest.importorskip("rocket_ads.record")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from rocket_ads import bag_io  # noqa: E402
from rocket_ads.estimation import mekf  # noqa: E402
from rocket_ads.estimation.coordinates import BIAS_COORDINATES  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.estimation.state import CAL_NAMES  # noqa: E402
from rocket_ads.estimation.streaming import StepChunk  # noqa: E402
from rocket_ads.nodes.player import message_class  # noqa: E402
from rocket_ads.nodes.ros_util import lean_sub_events, replay_qos  # noqa: E402
from rocket_ads.nodes.smoother import SmootherNode, SmoothingError, run_smoother  # noqa: E402
from rocket_ads.postflight.assemble import build_solution  # noqa: E402
from rocket_ads.postflight.products import ATTITUDE_COLUMNS  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

pytestmark = pytest.mark.ros

PASS_THROUGH = ("/truth/attitude", "/truth/rate", "/truth/calibration", "/gps/fix")


def _write_record(filt: mekf.FilterResult, gyro: np.ndarray, cfg: mekf.FilterConfig,
                  flight_bag: Path, path: Path) -> None:  # fmt: skip
    """Write ``filt`` as a state record with :class:`rocket_ads.record.RecordWriter`."""
    chunk = StepChunk(
        k0=0, gyro=gyro, last=True,
        **{f: getattr(filt, f) for f in mekf.step_field_names()},
    )  # fmt: skip
    attempts = [
        {"t_ns": a.t_ns, "sun_index": a.sun_index, "residual_px": a.residual_px,
         "outcome": a.outcome} for a in filt.attempts
    ]  # fmt: skip
    t0 = int(filt.t_ns[0])
    with bag_io.open_reader(flight_bag) as src, record.RecordWriter(path) as w:
        w.write_meta(t0, {"kind": "open", "config": record.config_to_dict(cfg),
                          "inputs": {"bag": str(flight_bag)},
                          "tam_bias_coordinates": BIAS_COORDINATES})  # fmt: skip
        w.write_meta(t0, {"kind": "started", "attempts": attempts, "n_reinit": filt.n_reinit,
                          "init_residual_px": filt.init_residual_px})  # fmt: skip
        for info, t, raw in src.raw_messages(PASS_THROUGH):
            w.add_topic(info.name, info.msgtype)
            w.write_raw(info.name, t, raw)
        w.write_chunk(chunk)
        w.write_meta(int(filt.t_ns[-1]), {
            "kind": "end", "complete": True, "config": record.config_to_dict(cfg),
            "attempts": attempts, "n_reinit": filt.n_reinit,
            "init_residual_px": filt.init_residual_px,
            "counts": {"steps": int(filt.t_ns.size)}, "rejections": {},
        })  # fmt: skip


@pytest.fixture(scope="module")
def case(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("smoother_node")
    sc = load_scenario("caper", {"duration_s": 60.0})
    fl = simulate(sc, seed=2)
    bag = bag_io.write_flight(fl, tmp / "flight")
    cfg = mekf.FilterConfig(s_v=np.radians(sc.gyro.noise_deg_rt_s))
    filt = mekf.run_filter(mekf.prepare_inputs(fl), cfg)
    gyro = fl.gyro[filt.gyro_index]
    rec = tmp / "record"
    _write_record(filt, gyro, cfg, bag, rec)
    sm = rts_smooth(filt, gyro)
    direct = build_solution(filt, sm, gyro=gyro, truth=fl.truth, positions=fl)
    return {"tmp": tmp, "flight": fl, "bag": bag, "record": rec, "direct": direct, "filt": filt,
            "gyro": gyro, "cfg": cfg}  # fmt: skip


def _spin(node: Node, ctx: Any, timeout: float = 120.0, extra: Node | None = None) -> None:
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    if extra is not None:
        ex.add_node(extra)
    try:
        ex.spin_until_future_complete(node.done_future, timeout_sec=timeout)
    finally:
        ex.shutdown(timeout_sec=1.0)
    assert node.done, "smoother did not finish in time"


def _node(ctx: Any, **params: Any) -> SmootherNode:
    return SmootherNode(
        context=ctx,
        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
        start_parameter_services=False,
    )


def test_node_writes_every_product(case: dict[str, Any], ros_context: Any) -> None:
    out = case["tmp"] / "products"
    fracs: list[float] = []
    node = SmootherNode(
        context=ros_context,
        parameter_overrides=[Parameter("record", value=str(case["record"])),
                             Parameter("out", value=str(out))],
        progress=fracs.append,
    )  # fmt: skip
    try:
        _spin(node, ros_context)
        assert node.exit_code == 0, node.error
    finally:
        node.destroy_node()
    d = case["direct"]
    assert fracs and fracs[-1] == 1.0 and np.all(np.diff(fracs) >= 0)
    names = {p.name for p in out.iterdir()}
    assert {"attitude.csv", "calibration.csv", "summary.json", "solution"} <= names
    assert {"attitude.png", "attitude_error.png", "calibration.png", "innovations.png"} <= names

    # attitude.csv: one row per gyro sample, the documented columns, the smoothed solution
    with open(out / "attitude.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == ATTITUDE_COLUMNS
    body = np.array([[float(x) for x in r[1:]] for r in rows[1:]])
    assert body.shape == (d.n, 10)
    stamps = [int(r[0].replace(".", "")) for r in rows[1:]]
    np.testing.assert_array_equal(stamps, d.t_ns)
    np.testing.assert_allclose(body[:, 0:4], d.q_smooth, rtol=0, atol=1e-12)
    np.testing.assert_allclose(body[:, 4:7], d.sigma_smooth, rtol=1e-9)
    np.testing.assert_allclose(body[:, 7:10], d.w_smooth, rtol=0, atol=1e-12)

    # calibration.csv: 26 filter-end rows and 26 smoother rows, with the truth
    with open(out / "calibration.csv", newline="") as fh:
        cal = list(csv.DictReader(fh))
    assert [r["source"] for r in cal] == ["filter"] * 26 + ["smoother"] * 26
    assert [r["name"] for r in cal[26:]] == list(CAL_NAMES)
    np.testing.assert_allclose([float(r["estimate"]) for r in cal[26:]], d.cal_smooth, rtol=1e-9)
    np.testing.assert_allclose(
        [float(r["truth"]) for r in cal[26:]], case["flight"].truth.calibration
    )

    # summary.json: run facts, NIS, errors against the pass-through truth
    s = json.loads((out / "summary.json").read_text())
    assert s == node.summary
    assert s["samples"]["n_gyro"] == d.n and s["samples"]["has_truth"]
    ref = d.error_stats(d.meta["first_sun_t_ns"] + 5_000_000_000)
    assert s["error_statistics"]["smoother"]["mean_deg"] == pytest.approx(
        ref["smoother"]["mean_deg"], rel=1e-9
    )
    assert (
        s["error_statistics"]["smoother"]["mean_deg"] < s["error_statistics"]["filter"]["mean_deg"]
    )
    assert s["nis"]["tam"]["n"] == d.tam_t_ns.size
    assert s["run"]["estimator"]["end"]["complete"] is True
    assert s["run"]["record_complete"] is True
    assert s["run"]["first_sun_t_ns"] == int(np.min(case["flight"].sun_t_ns))
    assert {"smoother_read", "smoother_smooth"} <= set(s["run"]["run_times_s"])

    # solution/: the three topics, odometry per gyro sample, positions from gps/fix
    with bag_io.open_reader(out / "solution") as r:
        counts = {n: i.count for n, i in r.topics.items()}
        assert counts["/ads/filtered/odometry"] == d.n
        assert counts["/ads/smoothed/odometry"] == d.n
        assert counts["/ads/calibration"] == d.cal_filt_t_ns.size + 1
        t, msg = next(iter(r.messages("/ads/smoothed/odometry")))
    assert msg.header.frame_id == "eci" and msg.child_frame_id == "body"
    o = msg.pose.pose.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], d.q_smooth[0], atol=1e-15)
    p = msg.pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], d.pos_eci[0], rtol=1e-9)


def test_run_smoother_publishes_odometry(case: dict[str, Any], ros_context: Any) -> None:
    """``publish:=true``: every smoothed odometry reaches an in-process reliable subscriber."""
    got: list[bytes] = []
    sub_node = Node("odom_listener", context=ros_context, start_parameter_services=False)
    sub_node.create_subscription(
        message_class("nav_msgs/msg/Odometry"), "ads/smoothed/odometry", got.append,
        replay_qos(), raw=True, event_callbacks=lean_sub_events(),
    )  # fmt: skip
    out = case["tmp"] / "published"
    node = _node(ros_context, record=str(case["record"]), out=str(out), publish=True,
                 plots=False)  # fmt: skip
    try:
        _spin(node, ros_context, extra=sub_node)
        assert node.exit_code == 0, node.error
        # drain what is still queued for the listener (acknowledged = in its history; up to
        # publish_window per topic may still wait there, one callback per spin_once)
        ex = SingleThreadedExecutor(context=ros_context)
        ex.add_node(sub_node)
        idle_until = time.monotonic() + 2.0
        while len(got) < case["direct"].n and time.monotonic() < idle_until:
            n = len(got)
            ex.spin_once(timeout_sec=0.05)
            if len(got) > n:
                idle_until = time.monotonic() + 2.0
        ex.shutdown(timeout_sec=1.0)
    finally:
        node.destroy_node()
        sub_node.destroy_node()
    d = case["direct"]
    assert len(got) == d.n
    assert node.published["ads/smoothed/odometry"] == d.n
    # the published bytes are the solution bag's
    with bag_io.open_reader(out / "solution") as r:
        stored = [raw for _, _, raw in r.raw_messages(["/ads/smoothed/odometry"])]
    assert got == stored


def test_run_smoother_function(case: dict[str, Any]) -> None:
    out = case["tmp"] / "fn"
    seen: list[float] = []
    summary = run_smoother(case["record"], out, plots=False, progress=seen.append)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["samples"]["n_gyro"] == case["direct"].n
    assert seen[-1] == 1.0
    assert not list(out.glob("*.png"))
    assert summary["run"]["record"] == str(Path(case["record"]).resolve())  # absolute
    rfe = summary["run"]["reference_field_error"]
    assert rfe["sigma_nT"] == 90.0 and rfe["considered"] is True


def test_reference_field_sigma_parameter(case: dict[str, Any]) -> None:
    """``reference_field_sigma:=0``: the products carry the filter's and smoother's own
    covariances (what build_solution gives without the term); a negative value is refused."""
    out = case["tmp"] / "own"
    summary = run_smoother(case["record"], out, plots=False,
                           ros_args=["--ros-args", "-p", "reference_field_sigma:=0.0"])  # fmt: skip
    assert summary["run"]["reference_field_error"]["considered"] is False
    filt, gyro = case["filt"], case["gyro"]
    own = build_solution(filt, rts_smooth(filt, gyro), gyro=gyro, field_sigma_nT=0.0)
    with open(out / "attitude.csv", newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    sig = np.array([[float(x) for x in r[5:8]] for r in rows])
    np.testing.assert_allclose(sig, own.sigma_smooth, rtol=1e-9)
    assert np.all(case["direct"].sigma_smooth >= own.sigma_smooth)
    assert np.median(case["direct"].sigma_smooth / own.sigma_smooth, axis=0).max() > 1.02
    with pytest.raises(SmoothingError, match="reference_field_sigma"):
        run_smoother(case["record"], case["tmp"] / "neg", plots=False,
                     ros_args=["--ros-args", "-p", "reference_field_sigma:=-5.0"])  # fmt: skip
    with pytest.raises(SmoothingError, match="reference_field_sigma must be a number"):
        run_smoother(case["record"], case["tmp"] / "txt", plots=False,
                     ros_args=["--ros-args", "-p", "reference_field_sigma:=lots"])  # fmt: skip
    # an integer literal (rclpy types it INTEGER) is taken for the double it means
    out_i = case["tmp"] / "own_int"
    s_i = run_smoother(case["record"], out_i, plots=False,
                       ros_args=["--ros-args", "-p", "reference_field_sigma:=0",
                                 "-p", "calibration_rate:=5"])  # fmt: skip
    assert s_i["run"]["reference_field_error"]["considered"] is False
    assert s_i["run"]["calibration_rate_hz"] == 5.0
    assert (out_i / "attitude.csv").read_bytes() == (out / "attitude.csv").read_bytes()


def test_parameter_names_known_and_typos_refused(case: dict[str, Any], ros_context: Any) -> None:
    """SMOOTHER_PARAMETERS is what the node declares (beyond a bare rclpy node's own); a
    ``--ros-args -p`` name no node of the command declares stops run_smoother before it
    writes anything, one another node declares (``other_params``) does not."""
    from rocket_ads.nodes.smoother import SMOOTHER_PARAMETERS

    bare = Node("bare", context=ros_context, start_parameter_services=False)
    base = set(bare._parameters)
    bare.destroy_node()
    node = _node(ros_context, record=str(case["record"]), out=str(case["tmp"] / "unused"))
    assert set(node._parameters) - base == set(SMOOTHER_PARAMETERS)
    node.destroy_node()
    out = case["tmp"] / "typo"
    with pytest.raises(SmoothingError, match="'plotz'.*not parameters of the smoother"):
        run_smoother(case["record"], out, ros_args=["--ros-args", "-p", "plotz:=false"])
    assert not out.exists()
    summary = run_smoother(
        case["record"], out, plots=False,
        ros_args=["--ros-args", "-p", "gyro_sample:=hold"], other_params=("gyro_sample",),
    )  # fmt: skip
    assert summary["samples"]["n_gyro"] == case["direct"].n


def test_bad_records_fail_cleanly(case: dict[str, Any], ros_context: Any) -> None:
    tmp = case["tmp"]
    out = tmp / "keep"
    out.mkdir()  # a previous products folder (its summary lists what is in it)
    (out / "sentinel.txt").write_text("old products")
    listed = {"products": {"files": ["sentinel.txt", "summary.json"]}}
    (out / "summary.json").write_text(json.dumps(listed))
    # 1) the flight bag is not a record: the step topic is missing
    with pytest.raises(SmoothingError) as ei:
        run_smoother(case["bag"], out, plots=False, context=ros_context)
    msg = str(ei.value)
    assert str(case["bag"]) in msg and "ads/record/step" in msg
    # 2) a corrupted record (storage file truncated mid-way)
    bad = tmp / "bad_record"
    shutil.copytree(case["record"], bad)
    (mcap,) = bad.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2] + b"\x00garbage" * 100)
    node = _node(ros_context, record=str(bad), out=str(out))
    try:
        _spin(node, ros_context)
    finally:
        node.destroy_node()
    assert node.exit_code != 0
    assert node.error is not None and str(bad) in node.error
    # 3) a record that does not exist
    with pytest.raises(SmoothingError, match="nope"):
        run_smoother(tmp / "nope", out, plots=False, context=ros_context)
    # 4) a covariance that is not positive definite: SmootherError names step and stamp
    filt, gyro, cfg = case["filt"], case["gyro"], case["cfg"]
    k = filt.t_ns.size // 2
    P = filt.P_plus.copy()
    P[k, 0, 0] = np.nan
    nan_rec = tmp / "nan_record"
    _write_record(dataclasses.replace(filt, P_plus=P), gyro, cfg, case["bag"], nan_rec)
    with pytest.raises(SmoothingError) as ei:
        run_smoother(nan_rec, out, plots=False, context=ros_context)
    msg = str(ei.value)
    assert str(nan_rec) in msg and "SmootherError" in msg
    assert f"t_ns={int(filt.t_ns[k])}" in msg or f"t_ns={int(filt.t_ns[k - 1])}" in msg
    # nothing already written was touched
    assert sorted(p.name for p in out.iterdir()) == ["sentinel.txt", "summary.json"]
    assert (out / "sentinel.txt").read_text() == "old products"
    assert not list(tmp.glob(".keep.tmp-*"))
    # 5) missing required parameters
    with pytest.raises(ValueError, match="'record'"):
        _node(ros_context, out=str(out))


def test_main_exit_codes(case: dict[str, Any], subprocess_env: dict[str, str]) -> None:
    out = case["tmp"] / "main_out"
    base = [sys.executable, "-m", "rocket_ads.nodes.smoother", "--ros-args"]
    cmd = base + ["-p", f"record:={case['bag']}", "-p", f"out:={out}"]
    p = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    assert "ads/record/step" in p.stderr + p.stdout
    assert "Traceback" not in p.stderr
    assert not out.exists()
    cmd = base + ["-p", f"record:={case['record']}", "-p", f"out:={out}", "-p", "plots:=false"]
    p = subprocess.run(cmd, env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (out / "attitude.csv").exists() and (out / "summary.json").exists()


def test_record_from_the_estimator(case: dict[str, Any]) -> None:
    """A record written by the estimator node itself (``pipeline.estimate``) smooths the same."""
    pipeline = pytest.importorskip("rocket_ads.pipeline")
    rec = case["tmp"] / "estimator_record"
    cfg = case["cfg"]
    pipeline.estimate(
        case["bag"], rec, progress=lambda f: None, use_topics=False,
        overrides={"s_v": [float(v) for v in cfg.s_v], "pilot_window_s": cfg.pilot_window_s,
                   "relinearise": cfg.relinearise},
    )  # fmt: skip
    out = case["tmp"] / "from_estimator"
    s = run_smoother(rec, out, plots=False)
    d = case["direct"]
    assert s["samples"]["n_gyro"] == d.n
    ref = d.error_stats(d.meta["first_sun_t_ns"] + 5_000_000_000)
    st = s["error_statistics"]
    assert st["smoother"]["mean_deg"] < st["filter"]["mean_deg"]
    assert st["smoother"]["mean_deg"] == pytest.approx(ref["smoother"]["mean_deg"], rel=1e-3)
    assert s["run"]["record_complete"] is True
    assert s["calibration"]["truth"] is not None
    # the gyro samples before the start travel in the record and get rows of their own
    fl = case["flight"]
    n_before = int(np.count_nonzero(fl.gyro_t_ns < s["samples"]["t_start_ns"]))
    assert n_before > 0 and s["samples"]["n_pre_start"] == n_before
    r = record.read_record(rec)
    np.testing.assert_array_equal(r.pre_t_ns, fl.gyro_t_ns[:n_before])
    np.testing.assert_array_equal(r.pre_gyro, fl.gyro[:n_before])
    pre = s["run"]["pre_start"]
    assert pre["rows"] == n_before and pre["error_vs_truth"]["inside_3sigma"] >= 0.9
    rows = np.loadtxt(out / "attitude.csv", delimiter=",", skiprows=1)
    assert rows.shape == (fl.gyro_t_ns.size, len(ATTITUDE_COLUMNS))  # one per gyro sample
    assert np.all(np.diff(rows[:, 0]) > 0)
    with bag_io.open_reader(out / "solution") as b:
        assert b.topics["/ads/smoothed/odometry"].count == fl.gyro_t_ns.size
        assert b.topics["/ads/filtered/odometry"].count == fl.gyro_t_ns.size - n_before
