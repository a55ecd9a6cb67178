"""Tests of the bag player node: lossless in-order in-process replay, parameters, main()."""

from __future__ import annotations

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

from rocket_ads import bag_io  # noqa: E402
from rocket_ads.flight import FlightData  # noqa: E402
from rocket_ads.nodes.player import BagPlayer, message_class  # noqa: E402
from rocket_ads.nodes.ros_util import (  # noqa: E402
    from_ros_time,
    lean_sub_events,
    replay_qos,
    sensor_qos,
    to_ros_time,
)

pytestmark = pytest.mark.ros

T0 = 1_714_000_000_000_000_000
INPUT_TOPICS = {
    "/imu/data_raw": "sensor_msgs/msg/Imu",
    "/imu/mag": "sensor_msgs/msg/MagneticField",
    "/sun_sensor/centroid": "geometry_msgs/msg/PointStamped",
    "/gps/fix": "sensor_msgs/msg/NavSatFix",
}


def flight(n: int, dt_ns: int = 5_000_000, seed: int = 0) -> FlightData:
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * dt_ns
    return FlightData(
        gyro_t_ns=t,
        gyro=rng.normal(size=(n, 3)),
        mag_t_ns=t[::10] + 1,
        mag=rng.normal(0, 3e4, (len(t[::10]), 3)),
        sun_t_ns=t[::100] + 2,
        sun=rng.uniform(0, 512, len(t[::100])),
        pos_t_ns=t[::1000],
        lat_deg=np.full(len(t[::1000]), 69.3),
        lon_deg=np.full(len(t[::1000]), 16.0),
        alt_m=np.linspace(0, 1e5, len(t[::1000])),
    )


class Collector(Node):
    """Subscribes (raw) to the given topics with the replay QoS and keeps what arrives."""

    def __init__(self, context: Any, topics: dict[str, str]) -> None:
        super().__init__("collector", context=context, start_parameter_services=False)
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        self.subs = [
            self.create_subscription(
                message_class(typ),
                topic,
                self._cb(topic),
                replay_qos(),
                raw=True,
                event_callbacks=lean_sub_events(),
            )
            for topic, typ in topics.items()
        ]

    def _cb(self, topic: str) -> Callable[[bytes], None]:
        lst = self.got[topic]
        return lst.append

    def total(self) -> int:
        return sum(len(v) for v in self.got.values())


def spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    return cond()


def bag_raws(bag: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with bag_io.open_reader(bag) as r:
        for info, _, raw in r.raw_messages():
            out.setdefault(info.name, []).append(raw)
    return out


def player(ctx: Any, bag: Path, **params: Any) -> BagPlayer:
    overrides = [Parameter("bag", value=str(bag))] + [
        Parameter(k, value=v) for k, v in params.items()
    ]
    return BagPlayer(context=ctx, parameter_overrides=overrides)


def test_lossless_in_order_60k(ros_context: Any, tmp_path: Path) -> None:
    bag = tmp_path / "flight"
    bag_io.write_flight(flight(60_000), bag)
    expected = bag_raws(bag)
    n_expected = sum(len(v) for v in expected.values())
    assert len(expected["/imu/data_raw"]) == 60_000

    sub = Collector(ros_context, INPUT_TOPICS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    p = player(ros_context, bag, wait_for_subscribers=1, wait_timeout=10.0)
    ex.add_node(p)
    t0 = time.monotonic()
    ok = spin_until(ex, lambda: p.done and sub.total() >= n_expected, 60.0)
    wall = time.monotonic() - t0
    spin_until(ex, lambda: False, 0.2)  # nothing extra may arrive
    print(f"\nplayer: {n_expected} messages in {wall:.2f} s = {n_expected / wall:.0f} msg/s")
    assert ok, {t: len(v) for t, v in sub.got.items()}
    assert p.exit_code == 0 and p.done_future.done() and p.done_future.result() == 0
    for topic, raws in expected.items():
        assert len(sub.got[topic]) == len(raws), topic
        assert sub.got[topic] == raws, topic  # every message, byte-identical, in order
    assert p.counts == {t: len(v) for t, v in expected.items()}
    ex.shutdown()
    p.destroy_node()
    sub.destroy_node()


def test_topics_filter_clock_and_decoding(ros_context: Any, tmp_path: Path) -> None:
    bag = tmp_path / "small"
    f = flight(300)
    bag_io.write_flight(f, bag)
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import MagneticField

    sub = Collector(ros_context, {"/imu/mag": "sensor_msgs/msg/MagneticField"})
    clocks: list[int] = []
    sub.create_subscription(
        Clock, "/clock", lambda m: clocks.append(from_ros_time(m.clock)), sensor_qos(1000)
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    p = player(ros_context, bag, topics=["imu/mag"], publish_clock=True, wait_for_subscribers=True)
    ex.add_node(p)
    assert list(p.counts) == ["/imu/mag"]
    assert spin_until(ex, lambda: p.done and sub.total() >= 30, 20.0)
    spin_until(ex, lambda: False, 0.2)
    assert p.exit_code == 0 and p.counts == {"/imu/mag": 30}
    assert sub.got == {"/imu/mag": bag_raws(bag)["/imu/mag"]}
    # the replayed bytes decode with rclpy to the flight's values (one conversion path)
    from rclpy.serialization import deserialize_message

    dec = [bag_io.mag_to_array(deserialize_message(r, MagneticField)) for r in sub.got["/imu/mag"]]
    assert [t for t, _ in dec] == f.mag_t_ns.tolist()
    np.testing.assert_allclose([b for _, b in dec], f.mag, rtol=1e-15)
    assert clocks and clocks == sorted(clocks) and set(clocks) <= set(f.mag_t_ns.tolist())
    p.destroy_node()


def test_rate_paces_playback(ros_context: Any, tmp_path: Path) -> None:
    bag = tmp_path / "paced"
    bag_io.write_flight(flight(101, dt_ns=5_000_000), bag)  # 0.5 s of bag time
    sub = Collector(ros_context, {"/imu/data_raw": "sensor_msgs/msg/Imu"})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    p = player(ros_context, bag, rate=2.0, topics=["/imu/data_raw"], wait_for_subscribers=1)
    ex.add_node(p)
    t0 = time.monotonic()
    half = None
    while not p.done and time.monotonic() - t0 < 10:
        ex.spin_once(timeout_sec=0.01)
        if half is None and len(sub.got["/imu/data_raw"]) >= 51:
            half = time.monotonic() - t0
    wall = time.monotonic() - t0
    assert spin_until(ex, lambda: sub.total() >= 101, 5.0)
    assert p.exit_code == 0
    assert 0.2 <= wall < 3.0, wall  # 0.5 s of bag at 2x = 0.25 s (+ subscriber wait)
    assert half is not None and half >= 0.1


def test_wait_timeout_then_play_and_loop(ros_context: Any, tmp_path: Path) -> None:
    bag = tmp_path / "b"
    bag_io.write_flight(flight(50), bag)
    ex = SingleThreadedExecutor(context=ros_context)
    p = player(ros_context, bag, wait_for_subscribers=3, wait_timeout=0.3)
    ex.add_node(p)
    t0 = time.monotonic()
    assert spin_until(ex, lambda: p.done, 10.0)
    assert time.monotonic() - t0 >= 0.3
    assert p.exit_code == 0 and p.counts["/imu/data_raw"] == 50
    p.destroy_node()
    q = player(ros_context, bag, loop=True, topics=["imu/data_raw"])
    ex.add_node(q)
    assert spin_until(ex, lambda: q.counts["/imu/data_raw"] >= 120, 10.0)
    assert not q.done


def test_overrun_fails_loudly_instead_of_losing(ros_context: Any, tmp_path: Path) -> None:
    """A player forced to outrun its subscriber (huge batch) stops with an error, no crash."""
    bag = tmp_path / "burst"
    bag_io.write_flight(flight(12_000), bag)
    sub = Collector(ros_context, {"/imu/data_raw": "sensor_msgs/msg/Imu"})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    p = player(ros_context, bag, topics=["imu/data_raw"], wait_for_subscribers=1,
               batch=100_000, window=100_000, ack_timeout=1.5)  # fmt: skip
    ex.add_node(p)
    assert spin_until(ex, lambda: p.done, 30.0)
    spin_until(ex, lambda: False, 0.3)
    got = len(sub.got["/imu/data_raw"])
    # either everything arrived, or the run is marked failed: never a silent loss
    assert got == 12_000 or p.exit_code == 1, (got, p.exit_code)
    assert p.exit_code == 1  # this burst exceeds the ~5,000-sample KEEP_ALL reader
    p.destroy_node()


def test_truth_calibration_latched_for_late_subscribers(ros_context: Any, tmp_path: Path) -> None:
    """``truth/calibration`` (sent once) reaches a TRANSIENT_LOCAL subscriber joining later.

    The other topics stay VOLATILE: the late subscriber gets nothing of them, and a VOLATILE
    subscriber present from the start receives the calibration as before.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from rocket_ads.flight import Truth

    f = flight(200)
    n = f.gyro_t_ns.size
    cal = np.linspace(-1.0, 1.0, 26)
    f.truth = Truth(f.gyro_t_ns, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), np.zeros((n, 3)), cal)
    bag = tmp_path / "truth"
    bag_io.write_flight(f, bag)
    expected = bag_raws(bag)["/truth/calibration"]
    assert len(expected) == 1

    early = Collector(ros_context, {"/truth/calibration": "std_msgs/msg/String"})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(early)
    p = player(ros_context, bag, wait_for_subscribers=1, wait_timeout=10.0)
    ex.add_node(p)
    assert spin_until(ex, lambda: p.done and early.total() >= 1, 20.0)
    assert p.exit_code == 0 and early.got["/truth/calibration"] == expected

    late = Node("late", context=ros_context, start_parameter_services=False)
    tl = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=5,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    got: dict[str, list[bytes]] = {"cal": [], "imu": []}
    late.create_subscription(String, "/truth/calibration", got["cal"].append, tl, raw=True)
    vol = replay_qos()
    late.create_subscription(message_class("sensor_msgs/msg/Imu"), "/imu/data_raw",
                             got["imu"].append, vol, raw=True)  # fmt: skip
    ex.add_node(late)
    assert spin_until(ex, lambda: len(got["cal"]) >= 1, 10.0)
    spin_until(ex, lambda: False, 0.3)
    assert got["cal"] == expected  # once, byte-identical
    assert got["imu"] == []  # VOLATILE topics are not replayed to late joiners
    import json

    from rclpy.serialization import deserialize_message

    doc = json.loads(deserialize_message(got["cal"][0], String).data)
    np.testing.assert_allclose(doc["values"], cal)
    ex.shutdown()
    for nd in (p, early, late):
        nd.destroy_node()


def test_declared_parameters_are_player_parameters(ros_context: Any, tmp_path: Path) -> None:
    """PLAYER_PARAMETERS (what rocket-ads accepts for the player on the topic path) is what
    the node declares beyond a bare rclpy node's own."""
    from rclpy.node import Node

    from rocket_ads.nodes.player import PLAYER_PARAMETERS

    bare = Node("bare", context=ros_context, start_parameter_services=False)
    base = set(bare._parameters)
    bare.destroy_node()
    bag = tmp_path / "flight"
    bag_io.write_flight(flight(200), bag)
    p = player(ros_context, bag)
    assert set(p._parameters) - base == set(PLAYER_PARAMETERS)
    p.destroy_node()


def test_bad_parameters(ros_context: Any, tmp_path: Path) -> None:
    with pytest.raises(bag_io.BagError, match="does not exist"):
        player(ros_context, tmp_path / "missing")
    bag = tmp_path / "b"
    bag_io.write_flight(flight(20), bag)
    with pytest.raises(bag_io.BagError, match="not in the bag"):
        player(ros_context, bag, topics=["no/such"])
    with pytest.raises(bag_io.BagError, match="'bag' is not set"):
        BagPlayer(context=ros_context)


def test_damaged_bag_is_refused_before_playing(ros_context: Any, tmp_path: Path) -> None:
    """Bytes changed in the storage: the player refuses the bag (naming topic and problem)
    before it publishes anything; with ``verify`` false it plays and fails at the end."""
    bag = tmp_path / "damaged"
    bag_io.write_flight(flight(300), bag)
    with bag_io.open_reader(bag) as r:
        first = bytes(next(iter(r.raw_messages(["imu/data_raw"])))[2])
    (store,) = bag.glob("*.mcap")
    data = bytearray(store.read_bytes())
    pos = bytes(data).index(first)
    data[pos + len(first) - 2] ^= 0x01  # still decodes; only the checksum sees it
    store.write_bytes(bytes(data))
    sub = Collector(ros_context, INPUT_TOPICS)
    with pytest.raises(bag_io.BagError, match="imu/data_raw.*checksum"):
        player(ros_context, bag)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    spin_until(ex, lambda: False, 0.2)
    assert sub.total() == 0
    p = player(ros_context, bag, verify=False)  # played as stored: the damage goes through
    ex.add_node(p)
    assert spin_until(ex, lambda: p.done, 30.0)
    ex.shutdown()
    p.destroy_node()
    sub.destroy_node()


def test_ros_time_helpers() -> None:
    for t in (0, 1, T0 + 999_999_999, -1):
        st = to_ros_time(t)
        assert 0 <= st.nanosec < 1_000_000_000
        assert from_ros_time(st) == t
    with pytest.raises(ImportError):
        message_class("nonexistent_pkg_xyz/msg/Thing")
    from sensor_msgs.msg import Imu

    assert message_class("sensor_msgs/msg/Imu") is Imu and message_class("sensor_msgs/Imu") is Imu


def _run_main(args: list[str], env: dict[str, str], **kw: Any) -> subprocess.Popen[str]:
    code = "import sys; from rocket_ads.nodes.player import main; sys.exit(main(sys.argv))"
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_main_exit_codes(tmp_path: Path, subprocess_env: dict[str, str]) -> None:
    bag = tmp_path / "b"
    bag_io.write_flight(flight(200), bag)
    pr = _run_main(["--ros-args", "-p", f"bag:={bag}"], subprocess_env)
    out, err = pr.communicate(timeout=60)
    assert pr.returncode == 0, err
    assert "/imu/data_raw: 200" in out + err and "Traceback" not in err
    pr = _run_main(["--ros-args", "-p", f"bag:={tmp_path / 'nope'}"], subprocess_env)
    out, err = pr.communicate(timeout=60)
    assert pr.returncode == 1 and "does not exist" in err and "Traceback" not in err


def test_main_ctrl_c(tmp_path: Path, subprocess_env: dict[str, str]) -> None:
    bag = tmp_path / "slow"
    bag_io.write_flight(flight(2000, dt_ns=50_000_000), bag)  # 100 s of bag time
    pr = _run_main(["--ros-args", "-p", f"bag:={bag}", "-p", "rate:=1.0"], subprocess_env)
    time.sleep(3.0)
    assert pr.poll() is None
    os.kill(pr.pid, signal.SIGINT)
    out, err = pr.communicate(timeout=30)
    assert "Traceback" not in err, err
    assert pr.returncode in (0, 130)
