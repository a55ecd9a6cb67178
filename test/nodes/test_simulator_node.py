"""Tests of the simulator node: complete, exact, in-order publication of a simulated flight,
real-time pacing, parameters, bad scenarios and ``main()``."""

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
from rclpy.serialization import deserialize_message  # noqa: E402

from rocket_ads import bag_io  # noqa: E402
from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS  # noqa: E402
from rocket_ads.nodes.player import StreamSource, message_class  # noqa: E402
from rocket_ads.nodes.ros_util import (  # noqa: E402
    from_ros_time,
    lean_sub_events,
    replay_qos,
    sensor_qos,
)
from rocket_ads.nodes.simulator import SimulatorNode  # noqa: E402
from rocket_ads.simulation import ScenarioError, load_scenario, simulate  # noqa: E402

pytestmark = pytest.mark.ros

INPUTS = {
    "/imu/data_raw": "sensor_msgs/msg/Imu",
    "/imu/mag": "sensor_msgs/msg/MagneticField",
    "/sun_sensor/centroid": "geometry_msgs/msg/PointStamped",
    "/gps/fix": "sensor_msgs/msg/NavSatFix",
}
TRUTH = {
    "/truth/attitude": "geometry_msgs/msg/QuaternionStamped",
    "/truth/rate": "geometry_msgs/msg/Vector3Stamped",
    "/truth/calibration": "std_msgs/msg/String",
}
ALL = {**INPUTS, **TRUTH}


class Collector(Node):
    """Raw subscriptions (replay QoS) keeping the bytes and the arrival time of each message."""

    def __init__(self, context: Any, topics: dict[str, str]) -> None:
        super().__init__("collector", context=context, start_parameter_services=False)
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        self.when: dict[str, list[float]] = {t: [] for t in topics}
        self.types = topics
        self.subs = [
            self.create_subscription(
                message_class(typ), topic, self._cb(topic), replay_qos(), raw=True,
                event_callbacks=lean_sub_events(),
            )
            for topic, typ in topics.items()
        ]  # fmt: skip

    def _cb(self, topic: str) -> Callable[[bytes], None]:
        got, when = self.got[topic], self.when[topic]

        def cb(raw: bytes) -> None:
            when.append(time.monotonic())
            got.append(raw)

        return cb

    def total(self) -> int:
        return sum(len(v) for v in self.got.values())

    def decoded(self, topic: str) -> list[Any]:
        cls = message_class(self.types[topic])
        return [deserialize_message(r, cls) for r in self.got[topic]]


def spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    return cond()


def sim_node(ctx: Any, **params: Any) -> SimulatorNode:
    return SimulatorNode(
        context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
    )


def stamps(msgs: list[Any]) -> list[int]:
    return [from_ros_time(m.header) for m in msgs]


def test_publishes_every_message_exactly_and_in_order(ros_context: Any, tmp_path: Path) -> None:
    seed = 7
    # independent oracle: the library simulation of the same scenario and seed
    f = simulate(load_scenario("caper", {"duration_s": "30"}), seed=seed)
    tr = f.truth
    assert tr is not None
    n_expected = {
        "/imu/data_raw": len(f.gyro_t_ns), "/imu/mag": len(f.mag_t_ns),
        "/sun_sensor/centroid": len(f.sun_t_ns), "/gps/fix": len(f.pos_t_ns),
        "/truth/attitude": len(tr.t_ns), "/truth/rate": len(tr.t_ns), "/truth/calibration": 1,
    }  # fmt: skip
    assert n_expected["/imu/data_raw"] > 500 and n_expected["/sun_sensor/centroid"] > 5

    sub = Collector(ros_context, ALL)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    node = sim_node(ros_context, scenario="caper", seed=seed, overrides=["duration_s=30"],
                    rate=0.0, wait_for_subscribers=1, wait_timeout=10.0)  # fmt: skip
    ex.add_node(node)
    assert node.settings.rate == 0.0 and node.sim_seconds > 0
    total = sum(n_expected.values())
    t0 = time.monotonic()
    ok = spin_until(ex, lambda: node.done and sub.total() >= total, 60.0)
    wall = time.monotonic() - t0
    spin_until(ex, lambda: False, 0.2)  # nothing extra may arrive
    print(f"\nsimulator: {total} messages in {wall:.2f} s = {total / wall:.0f} msg/s")
    assert ok, {t: len(v) for t, v in sub.got.items()}
    assert node.exit_code == 0 and node.done_future.done() and node.done_future.result() == 0
    assert {"/" + t: c for t, c in node.counts.items()} == n_expected
    assert {t: len(v) for t, v in sub.got.items()} == n_expected

    imu = sub.decoded("/imu/data_raw")
    assert stamps(imu) == f.gyro_t_ns.tolist()  # complete and in order
    w = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in imu])
    np.testing.assert_array_equal(w, f.gyro)
    assert {m.header.frame_id for m in imu} == {"imu"}
    assert all(m.orientation_covariance[0] == -1 and m.linear_acceleration_covariance[0] == -1
               for m in imu)  # fmt: skip

    mag = sub.decoded("/imu/mag")
    assert stamps(mag) == f.mag_t_ns.tolist()
    b = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z] for m in mag])
    np.testing.assert_array_equal(b, f.mag / 1e9)  # tesla on the wire (REP-103)
    np.testing.assert_allclose(b * 1e9, f.mag, rtol=1e-15, atol=0)

    sun = sub.decoded("/sun_sensor/centroid")
    assert stamps(sun) == f.sun_t_ns.tolist()
    np.testing.assert_array_equal([m.point.x for m in sun], f.sun)
    assert all(m.point.y == 0 and m.point.z == 0 for m in sun)

    gps = sub.decoded("/gps/fix")
    assert stamps(gps) == f.pos_t_ns.tolist()
    np.testing.assert_array_equal([m.latitude for m in gps], f.lat_deg)
    np.testing.assert_array_equal([m.longitude for m in gps], f.lon_deg)
    np.testing.assert_array_equal([m.altitude for m in gps], f.alt_m)

    att = sub.decoded("/truth/attitude")
    assert stamps(att) == tr.t_ns.tolist() and {m.header.frame_id for m in att} == {"eci"}
    q = np.array([[m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w] for m in att])
    np.testing.assert_array_equal(q, tr.q)
    rate = sub.decoded("/truth/rate")
    assert stamps(rate) == tr.t_ns.tolist()
    np.testing.assert_array_equal([[m.vector.x, m.vector.y, m.vector.z] for m in rate], tr.w)
    cal = json.loads(sub.decoded("/truth/calibration")[0].data)
    assert cal["names"] == list(CAL_NAMES) and cal["units"] == list(CAL_UNITS)
    np.testing.assert_array_equal(cal["values"], tr.calibration)

    # one conversion path: the live bytes are the bytes `rocket-ads simulate` puts in a bag
    bag = tmp_path / "same"
    bag_io.write_flight(f, bag)
    with bag_io.open_reader(bag) as r:
        for info, _, raw in r.raw_messages():
            assert raw == sub.got[info.name].pop(0), info.name
    assert sub.total() == 0
    ex.shutdown()
    node.destroy_node()
    sub.destroy_node()


def test_paced_at_rate_with_clock(ros_context: Any) -> None:
    from rosgraph_msgs.msg import Clock

    rate = 2.0
    sub = Collector(ros_context, {"/imu/data_raw": INPUTS["/imu/data_raw"]})
    clocks: list[int] = []

    def on_clock(m: Any) -> None:
        clocks.append(from_ros_time(m.clock))

    sub.create_subscription(Clock, "/clock", on_clock, sensor_qos(1000))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    node = sim_node(ros_context, scenario="imef", overrides=["duration_s=2"], rate=rate,
                    publish_truth=False, publish_clock=True, wait_for_subscribers=1,
                    wait_topics=["imu/data_raw"])  # fmt: skip
    assert sorted(node.counts) == sorted(t.lstrip("/") for t in INPUTS)  # no truth topics
    ex.add_node(node)
    f = node.flight
    n = len(f.gyro_t_ns)
    assert spin_until(ex, lambda: node.done and len(sub.got["/imu/data_raw"]) >= n, 20.0)
    assert node.exit_code == 0 and len(sub.got["/imu/data_raw"]) == n
    arrived = np.array(sub.when["/imu/data_raw"]) - sub.when["/imu/data_raw"][0]
    due = (f.gyro_t_ns - f.gyro_t_ns[0]) * 1e-9 / rate  # 2 s of flight at 2x: 1 s
    assert due[-1] == pytest.approx(1.0, abs=0.06)
    # never early (beyond scheduling jitter), never far behind: paced, not bursted
    assert np.all(arrived >= due - 0.05), np.min(arrived - due)
    assert np.all(arrived <= due + 0.5), np.max(arrived - due)
    assert 0.9 <= arrived[-1] <= 1.6
    # /clock carries the simulated UTC time, advancing monotonically over the flight
    assert clocks and clocks == sorted(clocks)
    assert f.gyro_t_ns[0] <= clocks[0] and clocks[-1] <= f.gyro_t_ns[-1] + 100_000_000
    node.destroy_node()


def test_seed_default_is_the_files_and_parameters(ros_context: Any) -> None:
    node = sim_node(ros_context, scenario="imef", overrides=["duration_s=1"])
    assert node.settings.rate == 1.0  # default: real time
    assert node.flight.meta["seed"] == load_scenario("imef").seed
    assert len(node.counts) == 7
    node.destroy_node()
    other = sim_node(ros_context, scenario="imef", overrides=["duration_s=1"], seed=3, rate=2)
    assert other.flight.meta["seed"] == 3 and other.settings.rate == 2.0  # int rate accepted
    assert not np.array_equal(other.flight.gyro, node.flight.gyro)
    other.destroy_node()


def test_bad_scenario_and_parameters(ros_context: Any, tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="unknown scenario 'no_such_flight'"):
        sim_node(ros_context, scenario="no_such_flight")
    with pytest.raises(ScenarioError, match="not found"):
        sim_node(ros_context, scenario=str(tmp_path / "missing.yaml"))
    with pytest.raises(ScenarioError, match="no_such_key"):
        sim_node(ros_context, scenario="caper", overrides=["no_such_key=1"])
    with pytest.raises(ScenarioError, match="key=value"):
        sim_node(ros_context, scenario="caper", overrides=["duration_s"])
    with pytest.raises(ScenarioError, match="seed"):
        sim_node(ros_context, scenario="caper", seed=-5)
    with pytest.raises(ValueError, match="rate"):
        sim_node(ros_context, scenario="caper", overrides=["duration_s=1"], rate=-1.0)


def test_merge_order_and_stream_source() -> None:
    rng = np.random.default_rng(3)
    streams = [
        bag_io.FlightStream(f"t{k}", "std_msgs/msg/String", np.sort(rng.integers(0, 50, n)),
                            [f"{k}:{i}".encode() for i in range(n)])
        for k, n in enumerate((40, 0, 25, 60))
    ]  # fmt: skip
    # oracle: a stable sort of (stamp, stream, sample) triples
    triples = sorted((int(t), k, i) for k, s in enumerate(streams) for i, t in enumerate(s.t_ns))
    which, index, t_ns = bag_io.merge_order(streams)
    assert list(zip(t_ns.tolist(), which.tolist(), index.tolist())) == triples
    src = StreamSource(streams, "test")
    counts = [(i.name, i.count) for i in src.topics]
    assert counts == [("t0", 40), ("t1", 0), ("t2", 25), ("t3", 60)]
    got = list(src.messages(["t3", "t0"]))
    want = [(f"t{k}", t, f"{k}:{i}".encode()) for t, k, i in triples if k in (0, 3)]
    assert [(info.name, t, raw) for info, t, raw in got] == want
    assert list(src.messages(["t0"])) == [m for m in got if m[0].name == "t0"]  # re-iterable
    with pytest.raises(ValueError, match="duplicate"):
        StreamSource([streams[0], streams[0]])
    with pytest.raises(ValueError, match="stamps for"):
        StreamSource([bag_io.FlightStream("x", "std_msgs/msg/String", np.zeros(2, np.int64), [])])


def test_encode_flight_without_truth() -> None:
    f = simulate(load_scenario("imef", {"duration_s": 0.5}))
    full = bag_io.encode_flight(f)
    inputs = bag_io.encode_flight(f, truth=False, imu="my/imu")
    assert [s.topic for s in full] == [t.lstrip("/") for t in ALL]
    assert [s.topic for s in inputs] == ["my/imu", "imu/mag", "sun_sensor/centroid", "gps/fix"]
    for a, b in zip(full, inputs):
        assert a.msgtype == b.msgtype and np.array_equal(a.t_ns, b.t_ns) and a.raws == b.raws
    # decoded by an independent CDR implementation (rosbags)
    store = bag_io.typestore()
    m = store.deserialize_cdr(full[1].raws[-1], full[1].msgtype)
    assert bag_io.stamp_ns(m.header) == f.mag_t_ns[-1] and m.header.frame_id == "tam"
    b = m.magnetic_field
    assert [b.x, b.y, b.z] == (f.mag[-1] / 1e9).tolist()


def _run_main(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    code = "import sys; from rocket_ads.nodes.simulator import main; sys.exit(main(sys.argv))"
    return subprocess.Popen(
        [sys.executable, "-c", code, "--ros-args", *args],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_main_exit_codes(subprocess_env: dict[str, str]) -> None:
    pr = _run_main(["-p", "scenario:=imef", "-p", "overrides:=[duration_s=1]", "-p", "rate:=0.0"],
                   subprocess_env)  # fmt: skip
    out, err = pr.communicate(timeout=90)
    log = out + err
    assert pr.returncode == 0, log
    assert "simulated imef" in log and "imu/data_raw: 201" in log and "Traceback" not in log
    pr = _run_main(["-p", "scenario:=no_such_flight"], subprocess_env)
    out, err = pr.communicate(timeout=90)
    assert pr.returncode == 1, out + err
    assert "unknown scenario 'no_such_flight'" in err and "Traceback" not in out + err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_main_ctrl_c(subprocess_env: dict[str, str], signum: int) -> None:
    pr = _run_main(["-p", "scenario:=imef", "-p", "overrides:=[duration_s=60]"], subprocess_env)
    assert pr.stderr is not None
    seen = []
    for line in pr.stderr:  # the node logs "playing ..." once it publishes (60 s, real time)
        seen.append(line)
        if "playing simulated imef" in line:
            break
    assert pr.poll() is None, seen
    time.sleep(0.5)
    os.kill(pr.pid, signum)
    out, err = pr.communicate(timeout=30)
    err = "".join(seen) + err
    assert "Traceback" not in err, err
    assert pr.returncode == 128 + signum, (pr.returncode, err)  # the shell's 130 / 143
