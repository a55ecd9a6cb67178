"""The estimator node: player -> estimator in one executor == the batch filter; outputs; main()."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from rocket_ads import bag_io, pipeline, record  # noqa: E402
from rocket_ads.attitude import attitude_matrix  # noqa: E402
from rocket_ads.estimation import mekf  # noqa: E402
from rocket_ads.estimation.coordinates import to_model
from rocket_ads.estimation.pilot import filter_flight, first_pass_linearisation  # noqa: E402
from rocket_ads.nodes.estimator import EstimatorNode  # noqa: E402
from rocket_ads.nodes.player import BagPlayer  # noqa: E402
from rocket_ads.nodes.ros_util import lean_sub_events, replay_qos  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

pytestmark = pytest.mark.ros
OVR = {"reinit_check_s": 5.0, "odometry_rate_hz": 20.0, "calibration_rate_hz": 2.0}


@pytest.fixture(scope="module")
def flight_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, mekf.FilterResult]:
    f = simulate(load_scenario("imef", {"duration_s": 20, "dss": {"sun_from_s": 3.0}}), seed=2)
    bag = tmp_path_factory.mktemp("est") / "flight"
    bag_io.write_flight(f, bag)
    fl = bag_io.read_flight(bag)
    ref = mekf.run_filter(mekf.prepare_inputs(fl), mekf.FilterConfig(reinit_check_s=5.0))
    return bag, ref


class Collector(Node):
    def __init__(self, context: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from std_msgs.msg import String

        super().__init__("collector", context=context, start_parameter_services=False)
        self.odo: list[Any] = []
        self.cal: list[Any] = []
        self.diag: list[Any] = []
        for typ, topic, lst in (
            (Odometry, "ads/filtered/odometry", self.odo),
            (String, "ads/calibration", self.cal),
            (DiagnosticArray, "diagnostics", self.diag),
        ):
            self.create_subscription(
                typ, topic, lst.append, replay_qos(), event_callbacks=lean_sub_events()
            )


def spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)
    return cond()


def closeness(rec: Any, ref: mekf.FilterResult) -> dict[str, float]:
    """Attitude difference [rad], calibration and covariance differences in sigmas."""
    sig = np.sqrt(np.diagonal(ref.P_plus, axis1=1, axis2=2))
    s = np.where(sig > 0, sig, 1.0)
    corr = np.abs(rec.P_plus - ref.P_plus) / (s[:, :, None] * s[:, None, :])
    return {
        "q": float(np.max(np.abs(rec.q_plus - ref.q_plus))),
        "cal_sigma": float(np.max(np.abs(rec.cal_plus - ref.cal_plus) / s[:, 3:])),
        "P_corr": float(np.max(corr)),
        "w": float(np.max(np.abs(rec.w_hat - ref.w_hat))),
    }


def test_player_to_estimator_equals_batch(
    ros_context: Any, tmp_path: Path, flight_bag: tuple
) -> None:
    bag, ref = flight_bag
    rec_path = tmp_path / "rec"
    ex = SingleThreadedExecutor(context=ros_context)
    col = Collector(ros_context)
    params = [Parameter("record", value=str(rec_path))] + [
        Parameter(k, value=v) for k, v in OVR.items()
    ]
    est = EstimatorNode(context=ros_context, parameter_overrides=params)
    with bag_io.open_reader(bag) as r:
        total = sum(i.count for i in r.topics.values())
    player = BagPlayer(
        context=ros_context,
        parameter_overrides=[
            Parameter("bag", value=str(bag)),
            Parameter("wait_for_subscribers", value=1),
            Parameter("batch", value=16),
        ],
    )
    for n in (col, est, player):
        ex.add_node(n)
    t0 = time.monotonic()
    assert spin_until(ex, lambda: player.done and est.received >= total, 60.0), (
        est.received,
        total,
    )
    summary = est.finish_run()
    wall = time.monotonic() - t0
    spin_until(ex, lambda: bool(col.diag) and len(col.cal) >= 2, 2.0)
    assert player.exit_code == 0 and summary["status"] == "ok" and summary["complete"]
    assert est.received == total and est.filter.rejections.total() == 0
    print(f"\nnode pipeline: {total} messages in {wall:.2f} s")

    rec = record.read_record(rec_path)
    n_odo = len(rec.extra["/ads/filtered/odometry"][0])
    n_cal = len(rec.extra["/ads/calibration"][0])
    spin_until(ex, lambda: len(col.odo) >= n_odo and len(col.cal) >= n_cal, 10.0)
    assert rec.complete and rec.size == ref.t_ns.size
    assert np.array_equal(rec.t_ns, ref.t_ns) and np.array_equal(rec.gyro_index, ref.gyro_index)
    d = closeness(rec, ref)
    print("node vs batch:", d)
    assert d["q"] < 1e-12 and d["cal_sigma"] < 1e-9 and d["P_corr"] < 1e-9 and d["w"] < 1e-12
    # pass-through copies of truth and positions
    with bag_io.open_reader(bag) as r:
        src = {i.name: i.count for i in r.topics.values()}
    for t in ("/truth/attitude", "/truth/rate", "/truth/calibration", "/gps/fix"):
        assert len(rec.extra[t][0]) == src[t], t

    # the field-offset sensitivity recorded as the batch filter has it
    np.testing.assert_allclose(rec.sens_plus, ref.sens_plus, rtol=0,
                               atol=1e-9 * np.abs(ref.sens_plus).max())  # fmt: skip
    # odometry: ECI-axes attitude covariance (with the default 90 nT field error considered),
    # calibrated rate, 20 Hz in stamp time
    assert col.odo and len(col.odo) == len(rec.extra["/ads/filtered/odometry"][0])
    k_of = {int(t): k for k, t in enumerate(rec.t_ns)}
    assert est.field_sigma == 90.0
    Pc = rec.P_plus + 90.0**2 * np.einsum("kic,kjc->kij", rec.sens_plus, rec.sens_plus)
    grow = np.sqrt(
        np.einsum("kii->ki", Pc[:, 0:3, 0:3]) / np.einsum("kii->ki", rec.P_plus[:, 0:3, 0:3])
    )
    # a real term (measured: the transverse sigmas x 1.056, the spin axis's x 1.001)
    assert np.median(grow[rec.t_ns > rec.t_ns[0] + 5_000_000_000], axis=0).max() > 1.02
    for m in col.odo[:: max(1, len(col.odo) // 10)]:
        t = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        k = k_of[t]
        assert m.header.frame_id == "eci" and m.child_frame_id == "body"
        q = rec.q_plus[k]
        o = m.pose.pose.orientation
        assert np.array_equal([o.x, o.y, o.z, o.w], q)
        A = attitude_matrix(q)
        cov = np.asarray(m.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(cov[3:, 3:], A.T @ Pc[k][0:3, 0:3] @ A, rtol=1e-12, atol=1e-20)
        assert cov[0, 0] == -1.0  # position variance unknown
        w = m.twist.twist.angular
        assert np.array_equal([w.x, w.y, w.z], rec.w_hat[k])
    dt = np.diff([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in col.odo])
    assert np.all(dt >= 50_000_000)
    # calibration JSON and the typed record copy
    cal = json.loads(col.cal[-1].data)
    assert cal["names"][0] == "beta_x" and len(cal["values"]) == 26 and cal["source"] == "filter"
    k = k_of[cal["stamp"]]
    # in MODEL.md's coordinates (the record holds the filter's: TAM bias c = Sm b)
    assert rec.bias_coordinates == "output"
    cal_m, P_m = to_model(rec.cal_plus[k], Pc[k])
    np.testing.assert_allclose(cal["values"], cal_m, rtol=1e-15, atol=0)
    np.testing.assert_allclose(cal["sigmas"], np.sqrt(np.diagonal(P_m)[3:]))
    assert np.abs(np.array(cal["values"])[18:21] - rec.cal_plus[k][18:21]).max() > 0
    assert len(rec.extra["/ads/calibration"][0]) == len(col.cal)
    # diagnostics
    keys = {kv.key: kv.value for kv in col.diag[-1].status[0].values}
    assert keys["initialised"] == "True" and int(keys["gyro_accepted"]) == src["/imu/data_raw"]
    assert "nis_tam_mean" in keys and "nis_dss_bounds" in keys
    for key in ("tam", "dss"):  # only a NIS above its bounds is a warning
        lo, hi = map(float, keys[f"nis_{key}_bounds"].split(".."))
        mean = float(keys[f"nis_{key}_mean"])
        want = "above" if mean > hi else "below" if mean < lo else "inside"
        assert keys[f"nis_{key}_verdict"] == want
    assert keys["nis_tam_verdict"] == "below"  # s_tam 300 nT for the 190 nT sensor
    status = col.diag[-1].status[0]
    if not any("rejected" in k for k in keys) and keys["gyro_gaps"] == "0":
        from diagnostic_msgs.msg import DiagnosticStatus

        assert "NIS" not in status.message and status.level == DiagnosticStatus.OK, status
    for node in (player, est, col):
        node.destroy_node()
    ex.shutdown()


def _live_pair(ros_context: Any, rec: Path, bag: Path, **params: Any) -> tuple[Any, Any, Any]:
    """An executor with an estimator (``OVR`` and ``params``, recording to ``rec``) and a
    player of ``bag`` that waits for it: the live topic path in one process."""
    ex = SingleThreadedExecutor(context=ros_context)
    ps = [Parameter("record", value=str(rec))]
    ps += [Parameter(k, value=v) for k, v in {**OVR, **params}.items()]
    est = EstimatorNode(context=ros_context, parameter_overrides=ps)
    player = BagPlayer(context=ros_context, parameter_overrides=[
        Parameter("bag", value=str(bag)), Parameter("wait_for_subscribers", value=1)])  # fmt: skip
    for n in (est, player):
        ex.add_node(n)
    return ex, est, player


@pytest.mark.parametrize("stall", [False, True])
def test_idle_timeout_ends_a_live_run(
    ros_context: Any, tmp_path: Path, flight_bag: tuple, stall: bool
) -> None:
    """``idle_timeout_s``: once the player is done and nothing arrived for that long, the
    live (topic path) run finishes by itself -- complete, the batch's steps, done_future set
    -- where before only Ctrl-C ended it (an interrupted, incomplete record).  The node's own
    processing is not idle time: a 2.5 s stall in the filter (numba's first compile takes
    ~18 s) while messages queue up does not end the run early."""
    bag, ref = flight_bag
    ex, est, player = _live_pair(ros_context, tmp_path / "rec", bag, idle_timeout_s=1.0,
                                 advance_period_s=0.1)  # fmt: skip
    if stall:
        advance = est.filter.advance
        stalled = []

        def slow(until: int) -> Any:
            if not stalled and est.received > 2000:
                stalled.append(1)
                time.sleep(2.5)
            return advance(until)

        est.filter.advance = slow  # type: ignore[method-assign]
    assert spin_until(ex, lambda: est.done_future.done(), 60.0), est.received
    assert player.done
    summary = est.done_future.result()
    assert summary["status"] == "ok" and summary["complete"]
    rec = record.read_record(tmp_path / "rec")
    assert rec.complete and rec.size == ref.t_ns.size
    for node in (player, est):
        node.destroy_node()
    ex.shutdown()


def test_interrupt_processes_what_was_received(
    ros_context: Any, tmp_path: Path, flight_bag: tuple
) -> None:
    """Ctrl-C on the live path (``finish_run("interrupted")``): the samples still in the
    reorder window are processed before the record is closed (incomplete), so a run stopped
    after the source ended holds every step the batch has."""
    bag, ref = flight_bag
    with bag_io.open_reader(bag) as r:
        total = sum(i.count for i in r.topics.values())
    ex, est, player = _live_pair(ros_context, tmp_path / "rec", bag)
    assert spin_until(ex, lambda: player.done and est.received >= total, 60.0)
    est._advance()
    assert est.filter.steps_emitted < ref.t_ns.size  # the reorder window holds samples
    summary = est.finish_run(status="interrupted")
    assert summary["status"] == "interrupted" and not summary["complete"]
    rec = record.read_record(tmp_path / "rec")
    assert not rec.complete and rec.size == ref.t_ns.size
    for node in (player, est):
        node.destroy_node()
    ex.shutdown()


@pytest.mark.parametrize("drain", [True, False])
def test_callbacks_take_every_queued_message(ros_context: Any, drain: bool) -> None:
    """A burst on gps/fix and truth/rate is taken in one callback per topic (``drain``): an
    executor serves one message per subscription and cycle, so a callback that took one
    let caper's 10 Hz positions pile up behind its 20 Hz gyro until the replay stalled."""
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import NavSatFix

    ex = SingleThreadedExecutor(context=ros_context)
    est = EstimatorNode(
        context=ros_context,
        parameter_overrides=[Parameter("drain", value=drain), Parameter("qos", value="replay")],
    )
    src = Node("burst", context=ros_context, start_parameter_services=False)
    pubs = [src.create_publisher(NavSatFix, "gps/fix", replay_qos()),
            src.create_publisher(Vector3Stamped, "truth/rate", replay_qos())]  # fmt: skip
    for node in (est, src):
        ex.add_node(node)
    assert spin_until(ex, lambda: all(p.get_subscription_count() == 1 for p in pubs), 5.0)
    n = 200
    for k in range(n):
        fix = NavSatFix()
        fix.header.stamp.sec, fix.latitude, fix.longitude, fix.altitude = 1000 + k, 69.3, 16.0, 1e5
        fix.status.status = 0  # STATUS_FIX
        rate = Vector3Stamped()
        rate.header.stamp.sec = 1000 + k
        pubs[0].publish(fix)
        pubs[1].publish(rate)
    end = time.monotonic() + 5.0
    while not all(p.wait_for_all_acked(rclpy_duration(0.1)) for p in pubs):
        assert time.monotonic() < end
    for _ in range(6):  # a few executor cycles: one callback each
        ex.spin_once(timeout_sec=0.05)
    if drain:
        assert est.received == 2 * n and est.filter.received_counts["gps"] == n
    else:
        assert 0 < est.received <= 6
    for node in (est, src):
        node.destroy_node()
    ex.shutdown()


def rclpy_duration(s: float) -> Any:
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(s * 1e9))


@pytest.mark.parametrize("gyro_sample", ["hold", "instantaneous"])
def test_pipeline_input_bag_is_the_batch_filter(
    tmp_path: Path, flight_bag: tuple, gyro_sample: str
) -> None:
    bag, ref = flight_bag
    rec_path = tmp_path / "rec"
    fracs: list[float] = []
    s = pipeline.estimate(
        bag,
        rec_path,
        params_file="config/estimator.yaml",
        use_topics=False,
        overrides={**OVR, "gyro_sample": gyro_sample},
        progress=fracs.append,
    )
    assert s["status"] == "ok" and fracs[-1] == 1.0 and s["steps"] == ref.t_ns.size
    import yaml

    cfg = mekf.FilterConfig.from_params(yaml.safe_load(Path("config/estimator.yaml").read_text()))
    assert cfg.pilot_window_s > 0  # the shipped configuration's two-pass start
    ref, pilot = filter_flight(
        mekf.prepare_inputs(bag_io.read_flight(bag)),
        cfg.with_changes(reinit_check_s=5.0, gyro_sample=gyro_sample),
    )
    assert pilot is not None and s["start"]["method"] == "pilot"
    assert s["start"]["t_ns"] == pilot.t_ns == ref.t_ns[0]
    rec = record.read_record(rec_path)
    for name in ("q_plus", "cal_plus", "P_plus", "phi_top", "q_top", "w_hat", "tam_nu", "dss_nu"):
        assert np.array_equal(getattr(rec, name), getattr(ref, name), equal_nan=True), name
    assert s["record"]["bytes_per_step"] > record.STEP_BYTES
    assert len(rec.extra["/truth/attitude"][0]) > 0
    assert_record_spans_the_flight(rec_path, bag)


@pytest.mark.parametrize("dark", [False, True])
def test_holes_metas_carry_the_lost_holes(tmp_path: Path, dark: bool) -> None:
    """The node writes each gyro hole's noise, re-acquisition and lost stretch in a
    ``holes`` meta as the steps go out (``_write_holes``), so that a record cut short (no
    ``end`` meta; ``record.recover``) rebuilds the same transitions: without the ``end``
    meta the metas gather to its lists.  A 0.5 s hole in every sensor at 12 s (re-acquired
    from the next sun reading) or at 5 s with no sun reading for 11 s after it (``dark``: a
    lost stretch, then a late re-acquisition); and a 50 ms one at 25 s (bridged: its noise
    in ``hole_var``)."""
    from dataclasses import replace

    f = simulate(load_scenario("imef", {"duration_s": 30, "dss": {"sun_from_s": 3.0}}), seed=2)
    a = int(f.gyro_t_ns[0]) + (5_000_000_000 if dark else 12_000_000_000)
    b = a + 500_000_000
    c = int(f.gyro_t_ns[0]) + 25_000_000_000
    ks = (f.sun_t_ns < a) | (f.sun_t_ns >= (b + 11_000_000_000 if dark else b))
    kg = (f.gyro_t_ns < a) | (f.gyro_t_ns >= b)
    km = (f.mag_t_ns < a) | (f.mag_t_ns >= b)
    ks &= (f.sun_t_ns < c) | (f.sun_t_ns >= c + 50_000_000)
    kg &= (f.gyro_t_ns < c) | (f.gyro_t_ns >= c + 50_000_000)
    km &= (f.mag_t_ns < c) | (f.mag_t_ns >= c + 50_000_000)
    lossy = replace(f, gyro_t_ns=f.gyro_t_ns[kg], gyro=f.gyro[kg], mag_t_ns=f.mag_t_ns[km],
                    mag=f.mag[km], sun_t_ns=f.sun_t_ns[ks], sun=f.sun[ks])  # fmt: skip
    bag = tmp_path / "flight"
    bag_io.write_flight(lossy, bag)
    s = pipeline.estimate(
        bag, tmp_path / "rec", use_topics=False, overrides={**OVR, "reacquire_deg": 0.5}
    )
    assert s["status"] == "ok"
    rec = record.read_record(tmp_path / "rec")
    end = rec.metas[-1]
    assert end["kind"] == "end"
    assert len(end["reacquired"]) == 1 and len(end["lost"]) == int(dark), end["lost"]
    assert [h[0] for h in end["hole_var"]] == [int(f.gyro_t_ns[f.gyro_t_ns < c][-1])]
    cut = rec.metas[:-1]  # a record without its end meta
    assert sum(m.get("kind") == "holes" for m in cut) >= 1
    for key in ("hole_var", "reacquired", "lost"):
        assert record.gathered(cut, key) == end[key], key
    steps = record.reset_steps(
        rec.t_ns, record.gathered(cut, "reacquired") + record.gathered(cut, "lost")
    )
    assert steps is not None and steps.sum() == 1 + int(dark)
    for k in np.flatnonzero(steps):
        assert rec.q_top[k - 1, 0, 0] >= 0.99 * mekf.RESET_VAR


def assert_record_spans_the_flight(rec_path: Path, bag: Path) -> None:
    """The record bag's log times lie within the flight's (its "open" meta is not at 0,
    which would make ros2 bag info/play see a bag starting in 1970)."""
    with bag_io.open_reader(bag) as b, bag_io.open_reader(rec_path) as r:
        assert b.start_ns <= r.start_ns and r.end_ns <= b.end_ns + 10**9, (r.start_ns, b.start_ns)


@pytest.mark.parametrize("gyro_sample", ["hold", "instantaneous"])
def test_pipeline_through_topics(tmp_path: Path, flight_bag: tuple, gyro_sample: str) -> None:
    bag, ref = flight_bag
    if gyro_sample != "hold":
        cfg = mekf.FilterConfig(reinit_check_s=5.0, gyro_sample=gyro_sample)
        ref = mekf.run_filter(mekf.prepare_inputs(bag_io.read_flight(bag)), cfg)
    s = pipeline.estimate(
        bag,
        tmp_path / "rec",
        overrides={
            **OVR,
            "pilot_window_s": 0.0,
            "relinearise": False,
            "gyro_sample": gyro_sample,
        },  # fmt: skip
        progress=lambda f: None,
    )
    # the single pass (node defaults: pilot and relinearised)
    assert s["start"] == {"method": "initializer"}
    assert s["status"] == "ok" and s["received"]["gyro"] == s["accepted"]["gyro"]
    rec = record.read_record(tmp_path / "rec")
    d = closeness(rec, ref)
    assert d["q"] < 1e-12 and d["cal_sigma"] < 1e-9, d
    assert len(rec.extra["/truth/rate"][0]) > 0  # copied from the bag (passthrough off)
    assert_record_spans_the_flight(tmp_path / "rec", bag)


@pytest.mark.parametrize(
    ("relinearise", "regressor"), [(False, "raw"), (True, "raw"), (True, "smoothed")]
)
def test_pipeline_two_pass_start_through_topics(
    tmp_path: Path, flight_bag: tuple, relinearise: bool, regressor: str
) -> None:
    """The pipeline's pilot (read from the bag) gives the node the start of the batch
    two-pass filter, and the node's run from it is that filter's second pass; relinearised
    (the node default), the first pass's smoothed calibration in the rows as well, and with
    ``gyro_regressor: smoothed`` its regressor, which the record stores and the smoother's
    transitions are rebuilt from."""
    bag, _ = flight_bag
    s = pipeline.estimate(
        bag,
        tmp_path / "rec",
        overrides={
            **OVR,
            "pilot_window_s": 8.0,
            "relinearise": relinearise,
            "gyro_regressor": regressor,
        },
        progress=lambda f: None,
    )
    cfg = mekf.FilterConfig(
        reinit_check_s=5.0,
        pilot_window_s=8.0,
        relinearise=relinearise,
        gyro_regressor=regressor,
    )
    ref, pilot = filter_flight(mekf.prepare_inputs(bag_io.read_flight(bag)), cfg)
    assert pilot is not None and pilot.window_s == 8.0 and 0.0 < pilot.sigma_deg < 5.0
    assert s["start"]["method"] == "pilot" and s["start"]["t_ns"] == pilot.t_ns
    assert ("relinearised" in s["start"]) == relinearise
    if relinearise:
        assert s["start"]["relinearised"]["first_pass_steps"] == ref.t_ns.size
    np.testing.assert_allclose(s["start"]["q"], pilot.q, rtol=0, atol=1e-12)
    rec = record.read_record(tmp_path / "rec")
    assert rec.size == ref.t_ns.size and np.array_equal(rec.t_ns, ref.t_ns)
    d = closeness(rec, ref)
    assert d["q"] < 1e-12 and d["cal_sigma"] < 1e-9, d
    with bag_io.open_reader(tmp_path / "rec") as r:
        has_reg = r.find_topic(record.TOPIC_GYRO_REG) is not None
    assert has_reg == (regressor == "smoothed")
    np.testing.assert_allclose(rec.phi_top, ref.phi_top, rtol=0, atol=1e-9)
    if regressor == "smoothed":
        raw, _ = filter_flight(
            mekf.prepare_inputs(bag_io.read_flight(bag)), cfg.with_changes(gyro_regressor="raw")
        )
        assert np.max(np.abs(raw.phi_top - ref.phi_top)) > 1e-6  # the regressor mattered


@pytest.mark.parametrize("extend", [False, True], ids=["not_continued", "continued_back"])
def test_two_pass_start_screens_as_the_direct_path(
    tmp_path: Path, flight_bag: tuple, extend: bool
) -> None:
    """The topic path's pilot gets the direct path's screened samples: magnetometer readings
    before the first fix are dropped (no reference there; with the track's ballistic
    continuation back from its first fix they are kept), not a reason to give up the
    two-pass start, and a reading failing the scalar field check inside the pilot's window
    is dropped too.  Both paths then start from the same attitude and give the same record."""
    from dataclasses import replace

    fl = bag_io.read_flight(flight_bag[0])
    late = fl.pos_t_ns >= fl.gyro_t_ns[0] + 2_500_000_000  # first fix 2.5 s into the flight
    mag = fl.mag.copy()
    k = int(np.searchsorted(fl.mag_t_ns, fl.sun_t_ns[0] + 2_000_000_000))  # in the window
    mag[k] *= 1.5
    fl = replace(
        fl,
        mag=mag,
        pos_t_ns=fl.pos_t_ns[late],
        lat_deg=fl.lat_deg[late],
        lon_deg=fl.lon_deg[late],
        alt_m=fl.alt_m[late],
    )
    bag = tmp_path / "late_fix"
    bag_io.write_flight(fl, bag)
    ovr = {**OVR, "pilot_window_s": 8.0, "relinearise": True,
           "position_extrapolation_s": 600.0 if extend else 0.0}  # fmt: skip
    out = {}
    for use_topics in (False, True):
        rec = tmp_path / f"rec_{use_topics}"
        out[use_topics] = s = pipeline.estimate(
            bag, rec, use_topics=use_topics, overrides=ovr, progress=lambda f: None
        )
        assert s["status"] == "ok" and s["start"]["method"] == "pilot", s["start"]
        assert "error" not in s["start"]["relinearised"]
        rej = s["rejected"]["mag"]
        assert rej.get("no_position", 0) == (0 if extend else 300) and (  # 1.5 s at 200 Hz
            rej["field_magnitude"] == 1
        ), rej
    a, b = out[False], out[True]
    assert a["start"]["t_ns"] == b["start"]["t_ns"]
    np.testing.assert_allclose(a["start"]["q"], b["start"]["q"], rtol=0, atol=1e-12)
    ra, rb = record.read_record(tmp_path / "rec_False"), record.read_record(tmp_path / "rec_True")
    assert np.array_equal(ra.t_ns, rb.t_ns)
    np.testing.assert_allclose(rb.q_plus, ra.q_plus, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rb.cal_plus, ra.cal_plus, rtol=0, atol=1e-9)


def test_one_bogus_zero_stamp_moves_neither_the_record_nor_the_clock_check(
    tmp_path: Path, flight_bag: tuple
) -> None:
    """A first magnetometer reading stamped 0 (over a day before the next: rejected as a wrong
    stamp): the record still starts with the flight, and no 'before 1990' warning (the other
    stamps are UTC)."""
    from dataclasses import replace

    fl = bag_io.read_flight(flight_bag[0])
    t = fl.mag_t_ns.copy()
    t[0] = 0
    bag = tmp_path / "zero"
    bag_io.write_flight(replace(fl, mag_t_ns=t), bag)
    s = pipeline.estimate(
        bag, tmp_path / "rec", use_topics=False, overrides=OVR, progress=lambda f: None
    )
    assert s["status"] == "ok" and s["rejected"]["mag"] == {"stamp_jump": 1}, s["rejected"]
    assert not any("before 1990" in w for w in s["input_warnings"])
    with bag_io.open_reader(tmp_path / "rec") as r:
        assert r.start_ns >= int(fl.gyro_t_ns[0])  # not 1970


@pytest.fixture(scope="module")
def declared_bag(
    tmp_path_factory: pytest.TempPathFactory, flight_bag: tuple
) -> tuple[Path, Any, Path]:
    """The fixture flight with its IMU declaring twice the default gyro noise density, and
    with no declared noise (the simulator declares its own, which is the default's)."""
    from rocket_ads.sensors.gyro import sample_variance

    fl = bag_io.read_flight(flight_bag[0])
    assert fl.gyro_variance is not None
    s_v = 2.0 * mekf.FilterConfig().s_v
    fl.gyro_variance = sample_variance(s_v, float(np.median(np.diff(fl.gyro_t_ns))) * 1e-9)
    bag = tmp_path_factory.mktemp("declared") / "flight"
    bag_io.write_flight(fl, bag)
    fl.gyro_variance = None
    bag_none = tmp_path_factory.mktemp("declared_none") / "flight"
    bag_io.write_flight(fl, bag_none)
    return bag, s_v, bag_none


@pytest.mark.parametrize("use_topics", [False, True])
def test_gyro_noise_from_the_imu_covariance(
    tmp_path: Path, flight_bag: tuple, declared_bag: tuple, use_topics: bool
) -> None:
    """Declared angular_velocity_covariance -> s_v = sqrt(var dT) (both paths); the s_v
    parameter when use_imu_covariance is false or the messages declare none."""
    bag, s_v, bag_none = declared_bag
    ovr = {**OVR, "pilot_window_s": 0.0, "relinearise": False}
    s = pipeline.estimate(
        bag, tmp_path / "rec", use_topics=use_topics, overrides=ovr, progress=lambda f: None
    )
    g = s["gyro_noise"]
    assert g["source"] == "imu_covariance" and g["topic"] == "imu/data_raw"
    np.testing.assert_allclose(np.radians(g["s_v_deg_rt_s"]), s_v, rtol=1e-12)
    np.testing.assert_allclose(np.radians(g["parameter_s_v_deg_rt_s"]), s_v / 2, rtol=1e-12)
    assert g["dt_s"] == pytest.approx(1.0 / 200.0, rel=1e-9) and "warning" not in g
    inp = mekf.prepare_inputs(bag_io.read_flight(bag))
    ref = mekf.run_filter(inp, mekf.FilterConfig(reinit_check_s=5.0, s_v=s_v))
    rec = record.read_record(tmp_path / "rec")
    assert rec.size == ref.t_ns.size and closeness(rec, ref)["q"] < 1e-12
    assert rec.meta["gyro_noise"]["source"] == "imu_covariance"
    # the parameter: refused covariance, and a bag that declares none
    s = pipeline.estimate(
        bag,
        tmp_path / "rec_param",
        use_topics=use_topics,
        overrides={**ovr, "use_imu_covariance": False},
        progress=lambda f: None,
    )
    assert s["gyro_noise"]["source"] == "parameter"
    assert "use_imu_covariance" in s["gyro_noise"]["reason"]
    ref_param = mekf.run_filter(inp, mekf.FilterConfig(reinit_check_s=5.0))
    rec = record.read_record(tmp_path / "rec_param")
    assert rec.size == ref_param.t_ns.size and closeness(rec, ref_param)["q"] < 1e-12
    assert closeness(rec, ref)["q"] > 1e-6  # the two noise levels give different estimates
    s = pipeline.estimate(
        bag_none,
        tmp_path / "rec_none",
        use_topics=use_topics,
        overrides=ovr,
        progress=lambda f: None,
    )
    assert s["gyro_noise"] == {
        "source": "parameter",
        "reason": "none declared",
        "s_v_deg_rt_s": np.degrees(mekf.FilterConfig().s_v).tolist(),
    }


def test_declared_gyro_noise_reaches_the_pilot(tmp_path: Path, declared_bag: tuple) -> None:
    """Through topics with the two-pass start: the pipeline's pilot runs with the declared
    noise too (its start is the batch two-pass filter's with that s_v)."""
    bag, s_v, _ = declared_bag
    s = pipeline.estimate(
        bag,
        tmp_path / "rec",
        overrides={**OVR, "pilot_window_s": 8.0, "relinearise": False},
        progress=lambda f: None,
    )
    assert s["gyro_noise"]["source"] == "imu_covariance" and s["start"]["method"] == "pilot"
    inp = mekf.prepare_inputs(bag_io.read_flight(bag))
    ref, pilot = filter_flight(
        inp, mekf.FilterConfig(reinit_check_s=5.0, pilot_window_s=8.0, s_v=s_v)
    )
    _, pilot_param = filter_flight(inp, mekf.FilterConfig(reinit_check_s=5.0, pilot_window_s=8.0))
    assert pilot is not None and pilot_param is not None
    np.testing.assert_allclose(s["start"]["q"], pilot.q, rtol=0, atol=1e-12)
    assert np.max(np.abs(np.asarray(pilot_param.q) - pilot.q)) > 1e-9  # s_v matters
    assert closeness(record.read_record(tmp_path / "rec"), ref)["q"] < 1e-12


@pytest.mark.parametrize("use_topics", [False, True])
def test_gyro_noise_in_wrong_units_is_warned(
    tmp_path: Path, flight_bag: tuple, use_topics: bool
) -> None:
    """A covariance filled in deg^2/s^2 (s_v 57x too large) is used but flagged."""
    from rocket_ads.sensors.gyro import sample_variance

    fl = bag_io.read_flight(flight_bag[0])
    fl.gyro_variance = sample_variance(np.degrees(mekf.FilterConfig().s_v), 1.0 / 200.0)
    bag_io.write_flight(fl, tmp_path / "deg")
    s = pipeline.estimate(
        tmp_path / "deg",
        tmp_path / "rec",
        use_topics=use_topics,
        overrides={**OVR, "pilot_window_s": 0.0},
        progress=lambda f: None,
    )
    g = s["gyro_noise"]
    assert g["source"] == "imu_covariance" and "10x" in g["warning"]
    np.testing.assert_allclose(np.radians(g["s_v_deg_rt_s"]), np.degrees(mekf.FilterConfig().s_v))


def test_gyro_noise_topic_path_skips_bad_messages_and_gaps(ros_context: Any) -> None:
    """Topic path: the first IMU message that decodes declares the noise, and dT is the
    median of the first intervals, so a gap after the first sample does not enter it."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    from rocket_ads.nodes.estimator import NOISE_MIN_INTERVALS
    from rocket_ads.sensors.gyro import sample_variance

    est = EstimatorNode(context=ros_context)
    s_v = np.radians([0.2, 0.3, 0.4])
    msg = Imu()
    for i, v in enumerate(sample_variance(s_v, 0.005)):
        msg.angular_velocity_covariance[4 * i] = float(v)
    good = serialize_message(msg)
    t0 = 10**18
    stamps = [t0] + [t0 + 10**9 + 5_000_000 * k for k in range(NOISE_MIN_INTERVALS + 2)]
    est._note_imu_noise([b"\x00\x01 not an Imu"], stamps[:1])  # undecodable: undecided
    assert est.gyro_noise is None
    est._note_imu_noise([good] * 4, stamps[1:5])  # too few intervals yet
    assert est.gyro_noise is None
    est._note_imu_noise([good] * (len(stamps) - 5), stamps[5:])
    g = est.gyro_noise
    assert g is not None and g["source"] == "imu_covariance" and g["dt_s"] == 0.005
    np.testing.assert_allclose(est.config.s_v, s_v, rtol=1e-12)
    np.testing.assert_allclose(est.filter.cfg.s_v, s_v, rtol=1e-12)
    est.destroy_node()


def test_gyro_noise_undecided_is_reported(ros_context: Any) -> None:
    est = EstimatorNode(context=ros_context)
    s = est.finish_run()
    assert s["gyro_noise"]["source"] == "parameter" and "intervals" in s["gyro_noise"]["reason"]
    est.destroy_node()


def test_explicit_start_parameters(tmp_path: Path, flight_bag: tuple) -> None:
    bag, _ = flight_bag
    fl = bag_io.read_flight(bag)
    t0 = int(fl.sun_t_ns[2])
    assert fl.truth is not None
    q0 = [float(x) for x in fl.truth.q[int(np.searchsorted(fl.truth.t_ns, t0))]]
    s = pipeline.estimate(
        bag,
        tmp_path / "rec",
        use_topics=False,
        overrides={**OVR, "start_t_ns": t0, "start_q": q0, "pilot_window_s": 8.0},
        progress=lambda f: None,
    )
    rel = s["start"].pop("relinearised")  # the node default: first pass from that start
    assert s["start"] == {"method": "explicit", "t_ns": t0, "q": q0}  # no pilot over it
    inp = mekf.prepare_inputs(fl)
    lin = first_pass_linearisation(inp, mekf.FilterConfig(), (t0, np.asarray(q0)))
    assert rel["first_pass_steps"] == lin.t_ns.size
    ref = mekf.run_filter(inp, mekf.FilterConfig(), init=(t0, q0), linearisation=lin)
    rec = record.read_record(tmp_path / "rec")
    assert np.array_equal(rec.t_ns, ref.t_ns) and closeness(rec, ref)["q"] < 1e-12
    from rocket_ads.nodes.estimator import EstimatorError

    with pytest.raises(EstimatorError, match="start_q"):
        pipeline.estimate(
            bag,
            tmp_path / "rec2",
            overrides={"start_t_ns": t0, "start_q": [0.0, 0.0, 0.0]},
            progress=lambda f: None,
        )


def test_first_pass_that_cannot_read_keeps_the_explicit_start(
    tmp_path: Path, flight_bag: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Through topics, the first pass's samples cannot be read: the explicit start stays, the
    summary says why the rows are at the running estimate, the run is the plain filter."""
    bag, _ = flight_bag
    fl = bag_io.read_flight(bag)
    t0 = int(fl.sun_t_ns[2])
    assert fl.truth is not None
    q0 = [float(x) for x in fl.truth.q[int(np.searchsorted(fl.truth.t_ns, t0))]]

    def fail(*a: Any, **k: Any) -> Any:
        raise RuntimeError("unreadable for the test")

    monkeypatch.setattr(pipeline, "pilot_inputs", fail)
    s = pipeline.estimate(
        bag,
        tmp_path / "rec",
        overrides={**OVR, "start_t_ns": t0, "start_q": q0},
        progress=lambda f: None,
    )
    assert s["status"] == "ok"
    assert s["start"]["method"] == "explicit" and s["start"]["t_ns"] == t0
    assert s["start"]["relinearised"] == {"error": "unreadable for the test"}
    ref = mekf.run_filter(mekf.prepare_inputs(fl), mekf.FilterConfig(), init=(t0, q0))
    rec = record.read_record(tmp_path / "rec")
    assert np.array_equal(rec.t_ns, ref.t_ns) and closeness(rec, ref)["q"] < 1e-12


def test_every_shipped_parameter_is_declared_and_unknown_ones_are_named(
    ros_context: Any, tmp_path: Path, flight_bag: tuple
) -> None:
    """config/estimator.yaml holds only parameters the node declares (rclpy would drop any
    other name silently); an unknown one is warned about by the ros2-run entry points and is
    an error for rocket-ads, before anything is written."""
    from rocket_ads.estimation.validation import VALIDATION_PARAMS
    from rocket_ads.nodes.estimator import FILTER_PARAMS
    from rocket_ads.nodes.ros_util import undeclared_overrides, warn_undeclared

    shipped = pipeline.load_params("config/estimator.yaml")
    assert {"s_tam", "gyro_range", "pre_start_s", "use_imu_covariance"} <= set(shipped)
    est = EstimatorNode(context=ros_context, parameter_overrides=pipeline._parameters(shipped))
    assert undeclared_overrides(est) == []
    # every other parameter of the node is one FilterConfig.from_params knows to skip, so a
    # params file may hold any of them (and a pre-stop-20 file its 'ignore' list)
    bare = Node("bare", context=ros_context, start_parameter_services=False)
    others = set(est._parameters) - set(FILTER_PARAMS) - set(VALIDATION_PARAMS) - {"mode"}
    assert others - set(bare._parameters) == set(mekf.NODE_INPUT_PARAMS) - {"use_sim_time"}
    bare.destroy_node()
    legacy = {"s_tam": 200.0, "imu_topic": "/x", "record": "r", "ignore": ["gap_s"], "gap_s": 0.2}
    cfg = mekf.FilterConfig.from_params(legacy)
    assert cfg.s_tam == 200.0
    # the yaml's filter settings
    want = record.config_to_dict(mekf.FilterConfig.from_params(shipped))
    assert record.config_to_dict(est.config) == want
    est.destroy_node()
    typo = {**shipped, "s_tamm": 250.0}
    est = EstimatorNode(context=ros_context, parameter_overrides=pipeline._parameters(typo))
    assert warn_undeclared(est) == ["s_tamm"] and est.config.s_tam == shipped["s_tam"]
    est.destroy_node()
    with pytest.raises(pipeline.PipelineError, match="'s_tamm'.*not parameters of the estimator"):
        pipeline.estimate(bag_path := flight_bag[0], tmp_path / "rec", overrides={"s_tamm": 1.0})
    assert bag_path.exists() and not (tmp_path / "rec").exists()
    # a --ros-args -p name: refused unless another node of the command declares it
    with pytest.raises(pipeline.PipelineError, match="'plotz'"):
        pipeline.estimate(bag_path, tmp_path / "rec", ros_args=["--ros-args", "-p", "plotz:=0"])
    assert not (tmp_path / "rec").exists()
    s = pipeline.estimate(
        bag_path, tmp_path / "rec", use_topics=False, overrides=OVR, progress=lambda f: None,
        ros_args=["--ros-args", "-p", "plots:=false"], other_params=("plots",),
    )  # fmt: skip
    assert s["status"] == "ok" and s["gyro_sample"] == "hold"
    assert {"s_tam", "gyro_sample", "record"} <= set(s["node_parameters"])
    # the topic path runs a player in the same context: its -p names are known too
    s = pipeline.estimate(
        bag_path, tmp_path / "rec_topics", overrides=OVR, progress=lambda f: None,
        ros_args=["--ros-args", "-p", "publish_clock:=false"],
    )  # fmt: skip
    assert s["status"] == "ok" and "publish_clock" in s["node_parameters"]
    # rocket-ads process: a -p name scoped to the smoother is checked by the smoother
    from rocket_ads.cli import run_process
    from rocket_ads.nodes.smoother import SmoothingError

    with pytest.raises(SmoothingError, match="'plotz'"):
        run_process(bag_path, tmp_path / "out", plots=False,
                    ros_args=["--ros-args", "-p", "smoother:plotz:=false"])  # fmt: skip
    assert not (tmp_path / "out").exists()


def test_pipeline_errors_name_the_problem(tmp_path: Path, flight_bag: tuple) -> None:
    bag, _ = flight_bag
    f = bag_io.read_flight(bag)
    no_sun = tmp_path / "nosun"
    f.sun = np.full_like(f.sun, np.nan)
    bag_io.write_flight(f, no_sun)
    with pytest.raises(pipeline.PipelineError, match="no usable start"):
        pipeline.estimate(
            no_sun, tmp_path / "rec1", use_topics=False, overrides=OVR, progress=lambda x: None
        )
    meta = record.read_record  # the record exists, closed, with an 'end' meta
    with bag_io.open_reader(tmp_path / "rec1") as r:
        metas = [
            json.loads(r.deserialize(raw, "std_msgs/msg/String").data)["kind"]
            for _, _, raw in r.raw_messages(["/ads/record/meta"])
        ]
    assert metas == ["open", "end"] and meta is not None
    with pytest.raises(bag_io.BagError, match="sun_sensor/centroid"):
        pipeline.estimate(
            bag, tmp_path / "rec2", overrides={"sun_topic": "nope/sun"}, progress=lambda x: None
        )
    with pytest.raises(pipeline.PipelineError, match="params file"):
        pipeline.load_params(tmp_path / "missing.yaml")
    from rocket_ads.nodes.estimator import EstimatorError

    with pytest.raises(EstimatorError, match="calibration_rate_hz"):
        pipeline.estimate(
            bag,
            tmp_path / "rec3",
            use_topics=False,
            overrides={"calibration_rate_hz": 0.5},
            progress=lambda x: None,
        )
    for bad, what in (("lots", "must be a number"), (-1.0, "must be >= 0")):
        with pytest.raises(EstimatorError, match=f"reference_field_sigma {what}"):
            pipeline.estimate(bag, tmp_path / "rec4", use_topics=False,
                              overrides={"reference_field_sigma": bad},
                              progress=lambda x: None)  # fmt: skip


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_main_sigint_closes_the_record(
    tmp_path: Path, subprocess_env: dict[str, str], signum: int
) -> None:
    rec = tmp_path / "rec"
    code = (
        "import sys; from rocket_ads.nodes.estimator import main; "
        f"sys.exit(main(['estimator', '--ros-args', '-p', 'record:={rec}']))"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code],
        env=subprocess_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        end = time.monotonic() + 30
        while not rec.exists() and time.monotonic() < end and p.poll() is None:
            time.sleep(0.1)
        time.sleep(0.5)
        os.kill(p.pid, signum)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + signum, err.decode()  # the shell's 130 / 143
    assert b"Traceback" not in err
    with bag_io.open_reader(rec) as r:
        metas = [
            json.loads(r.deserialize(raw, "std_msgs/msg/String").data)
            for _, _, raw in r.raw_messages(["/ads/record/meta"])
        ]
    assert metas[-1]["kind"] == "end" and metas[-1]["status"] == "interrupted"
    assert metas[-1]["complete"] is False
