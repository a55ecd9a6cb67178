"""Tests of rocket_ads.bag_io: flight round trips, wire conventions checked with an independent
rosbags reader, embedded definitions, error reporting and atomic writes."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from rocket_ads import bag_io
from rocket_ads.bag_io import BagError, BagWriter
from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS, paper_truth_calibration
from rocket_ads.flight import FlightData, Truth

T0 = 1_714_000_000_123_456_789  # 2024-04-24, int64 ns


def make_flight(n: int = 400, seed: int = 0, truth: bool = True) -> FlightData:
    """A synthetic flight with awkward values (extremes, denormal-ish, negative zero)."""
    rng = np.random.default_rng(seed)
    g_t = T0 + np.cumsum(rng.integers(4_000_000, 6_000_000, n)).astype(np.int64)
    gyro = rng.normal(0.0, 10.0, (n, 3))
    gyro[0] = [-0.0, 1e-300, -1.7976931348623157e308]
    m_t = g_t[::2] + 1_234  # own stamps
    mag = rng.normal(0.0, 3e4, (len(m_t), 3))
    s_t = g_t[5::37] + 17
    sun = rng.uniform(-10.0, 520.0, len(s_t))
    p_t = g_t[::50]
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    tr = Truth(g_t.copy(), q, rng.normal(size=(n, 3)), paper_truth_calibration()) if truth else None
    return FlightData(
        gyro_t_ns=g_t,
        gyro=gyro,
        mag_t_ns=m_t,
        mag=mag,
        sun_t_ns=s_t,
        sun=sun,
        pos_t_ns=p_t,
        lat_deg=rng.uniform(-90, 90, len(p_t)),
        lon_deg=rng.uniform(-180, 180, len(p_t)),
        alt_m=rng.uniform(0, 4e5, len(p_t)),
        truth=tr,
        meta={"scenario": "unit", "seed": seed},
    )


def assert_flights_equal(a: FlightData, b: FlightData) -> None:
    for name in ("gyro_t_ns", "gyro", "mag_t_ns", "sun_t_ns", "sun", "pos_t_ns", "lat_deg",
                 "lon_deg", "alt_m"):  # fmt: skip
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        # bit-exact: compare the bytes (also distinguishes -0.0 and 0.0)
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes(), name
    assert b.gyro_t_ns.dtype == np.int64
    # nT -> T -> nT: two correctly rounded scalings, at most one ulp apart.
    assert a.mag.shape == b.mag.shape
    assert np.all(np.abs(a.mag - b.mag) <= np.spacing(np.abs(a.mag)))
    assert (a.truth is None) == (b.truth is None)
    if a.truth is not None and b.truth is not None:
        for name in ("t_ns", "q", "w", "calibration"):
            assert getattr(a.truth, name).tobytes() == getattr(b.truth, name).tobytes(), name


def tree_digest(path: Path) -> dict[str, str]:
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file()
    }


# ------------------------------------------------------------------------------------------
# Round trips
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("storage", "compress"), [("mcap", False), ("mcap", True), ("sqlite3", False)]
)
def test_flight_round_trip(tmp_path: Path, storage: str, compress: bool) -> None:
    f = make_flight()
    bag = tmp_path / "flight"
    bag_io.write_flight(f, bag, storage=storage, compress=compress)
    before = tree_digest(bag)
    g = bag_io.read_flight(bag)
    assert_flights_equal(f, g)
    assert g.meta["scenario"] == "unit" and g.meta["seed"] == 0
    assert g.meta["stamp_backsteps"] == {"imu": 0, "mag": 0, "sun": 0, "gps": 0}
    assert tree_digest(bag) == before  # reading never modifies the input bag
    suffix = {"mcap": ".mcap", "sqlite3": ".db3"}[storage]
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*" + suffix))


def test_round_trip_without_truth_and_with_renamed_topics(tmp_path: Path) -> None:
    f = make_flight(truth=False)
    bag = tmp_path / "b"
    bag_io.write_flight(f, bag, imu="rocket/gyro", mag="rocket/tam")
    with pytest.raises(BagError, match="imu/data_raw"):
        bag_io.read_flight(bag)
    g = bag_io.read_flight(bag, imu="/rocket/gyro", mag="rocket/tam")
    assert_flights_equal(f, g)
    assert g.truth is None


def test_gyro_variance_round_trip(tmp_path: Path) -> None:
    """A declared gyro noise is the angular_velocity_covariance diagonal; zero = unknown."""
    f = make_flight(n=60, truth=False)
    assert bag_io.read_flight(write(f, tmp_path / "none")).gyro_variance is None  # not declared
    f.gyro_variance = np.array([2.4e-4, 1.1e-5, 3.3e-3])
    bag = write(f, tmp_path / "declared")
    g = bag_io.read_flight(bag)
    assert g.gyro_variance is not None and g.gyro_variance.tolist() == f.gyro_variance.tolist()
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        conn = [c for c in r.connections if c.topic == "/imu/data_raw"]
        msgs = [ts.deserialize_cdr(raw, c.msgtype) for c, _, raw in r.messages(conn)]
    expected = np.diag(f.gyro_variance).reshape(9).tolist()
    assert all(m.angular_velocity_covariance.tolist() == expected for m in msgs)  # type: ignore[attr-defined]
    f.gyro_variance = np.zeros(3)  # a quiet simulation declares zero: read back as unknown
    assert bag_io.read_flight(write(f, tmp_path / "zero")).gyro_variance is None
    f.gyro_variance = np.array([1e-4, -1e-4, 1e-4])
    with pytest.raises(BagError, match="gyro_variance"):
        bag_io.write_flight(f, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def write(f: FlightData, bag: Path) -> Path:
    bag_io.write_flight(f, bag)
    return bag


def test_wire_conventions_with_independent_reader(tmp_path: Path) -> None:
    """Check the bag with plain rosbags (not bag_io): types, units, frames, stamps = log time."""
    f = make_flight(n=120)
    bag = tmp_path / "b"
    bag_io.write_flight(f, bag)
    ts = get_typestore(Stores.ROS2_JAZZY)
    seen: dict[str, list[tuple[int, object]]] = {}
    with Reader(bag) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == {
            "/imu/data_raw": "sensor_msgs/msg/Imu",
            "/imu/mag": "sensor_msgs/msg/MagneticField",
            "/sun_sensor/centroid": "geometry_msgs/msg/PointStamped",
            "/gps/fix": "sensor_msgs/msg/NavSatFix",
            "/truth/attitude": "geometry_msgs/msg/QuaternionStamped",
            "/truth/rate": "geometry_msgs/msg/Vector3Stamped",
            "/truth/calibration": "std_msgs/msg/String",
        }
        last = -1
        for c, t, raw in r.messages():
            assert t >= last  # written in stamp order across topics
            last = t
            seen.setdefault(c.topic, []).append((t, ts.deserialize_cdr(raw, c.msgtype)))
    for topic, items in seen.items():
        for t, msg in items:
            if topic != "/truth/calibration":
                h = msg.header  # type: ignore[attr-defined]
                assert h.stamp.sec * 1_000_000_000 + h.stamp.nanosec == t  # header = log time
    imu = [m for _, m in seen["/imu/data_raw"]]
    assert [m.header.frame_id for m in imu] == ["imu"] * len(imu)  # type: ignore[attr-defined]
    for k, m in enumerate(imu):
        assert m.orientation_covariance[0] == -1  # type: ignore[attr-defined]
        assert m.linear_acceleration_covariance[0] == -1  # type: ignore[attr-defined]
        av = m.angular_velocity  # type: ignore[attr-defined]
        assert [av.x, av.y, av.z] == f.gyro[k].tolist()
    mags = [m for _, m in seen["/imu/mag"]]
    b = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z] for m in mags])  # type: ignore[attr-defined]
    np.testing.assert_allclose(b, f.mag * 1e-9, rtol=1e-15)  # tesla on the wire
    assert mags[0].header.frame_id == "tam"  # type: ignore[attr-defined]
    sun = [m for _, m in seen["/sun_sensor/centroid"]]
    assert [m.point.x for m in sun] == f.sun.tolist()  # type: ignore[attr-defined]
    assert all(m.point.y == 0 and m.point.z == 0 for m in sun)  # type: ignore[attr-defined]
    fix = [m for _, m in seen["/gps/fix"]]
    assert [m.latitude for m in fix] == f.lat_deg.tolist()  # type: ignore[attr-defined]
    assert [m.altitude for m in fix] == f.alt_m.tolist()  # type: ignore[attr-defined]
    att = [m for _, m in seen["/truth/attitude"]]
    assert att[0].header.frame_id == "eci"  # type: ignore[attr-defined]
    q0 = att[0].quaternion  # type: ignore[attr-defined]
    assert f.truth is not None
    assert [q0.x, q0.y, q0.z, q0.w] == f.truth.q[0].tolist()  # (x,y,z,w) = (q1..q4)
    cal = seen["/truth/calibration"]
    assert len(cal) == 1 and cal[0][0] == f.truth.t_ns[0]
    obj = json.loads(cal[0][1].data)  # type: ignore[attr-defined]
    assert obj["names"] == list(CAL_NAMES) and obj["units"] == list(CAL_UNITS)
    assert obj["values"] == f.truth.calibration.tolist()


# ------------------------------------------------------------------------------------------
# CDR fast paths against the rosbags serialiser
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", ["", "a", "imu", "sun_sensor", "a_much_longer_frame_id_x"])
def test_fast_encode_matches_rosbags_and_fast_decode(frame: str) -> None:
    ts = bag_io.typestore()
    T = ts.types
    rng = np.random.default_rng(len(frame))
    t_ns = np.array([T0, -1, 0, 2**31 * 10**9 - 1], dtype=np.int64)
    t_ns = t_ns[t_ns < 2**31 * 10**9]
    block = rng.normal(size=(len(t_ns), 3))
    raws = bag_io._fast_encode(t_ns, block, frame)
    for t, v, raw in zip(t_ns.tolist(), block, raws):
        s, ns = divmod(t, 1_000_000_000)
        msg = T["geometry_msgs/msg/Vector3Stamped"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=s, nanosec=ns), frame_id=frame
            ),
            vector=T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2]),
        )
        assert bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/Vector3Stamped")) == raw
    dec = bag_io._fast_decode("vector3", raws)
    assert dec is not None
    assert np.array_equal(dec[0], t_ns) and dec[1].tobytes() == block.tobytes()


def test_fast_decode_falls_back_on_mixed_layouts(tmp_path: Path) -> None:
    """Messages of one topic with different frame_id lengths decode through the generic path."""
    ts = bag_io.typestore()
    T = ts.types
    bag = tmp_path / "mixed"
    frames = ["a", "bbbbbbbbbbbbbbbbbb", "cc"]
    with BagWriter(bag) as w:
        w.add_topic("/imu/mag", "sensor_msgs/msg/MagneticField")
        for k, fr in enumerate(frames):
            msg = T["sensor_msgs/msg/MagneticField"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=10 + k, nanosec=5), frame_id=fr
                ),
                magnetic_field=T["geometry_msgs/msg/Vector3"](x=1e-5 * k, y=-2e-5, z=3e-5),
                magnetic_field_covariance=np.zeros(9),
            )
            w.write("/imu/mag", 10**10 + k, msg)
    t, b = bag_io.read_topic_arrays(bag, "imu/mag", "mag")
    assert t.tolist() == [(10 + k) * 10**9 + 5 for k in range(3)]
    np.testing.assert_allclose(b, [[1e4 * k, -2e4, 3e4] for k in range(3)], rtol=1e-15)


def test_decoders_accept_rclpy_messages() -> None:
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from sensor_msgs.msg import Imu, MagneticField, NavSatFix

    imu = Imu()
    imu.header.stamp.sec, imu.header.stamp.nanosec = 1_714_000_000, 999_999_999
    imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = 0.1, -0.2, 36.0
    t, w = bag_io.imu_to_array(imu)
    assert t == 1_714_000_000_999_999_999 and w.tolist() == [0.1, -0.2, 36.0]
    assert bag_io.imu_gyro_variance(imu) is None  # all-zero covariance = unknown
    imu.angular_velocity_covariance[0], imu.angular_velocity_covariance[8] = 1e-6, 3e-6
    assert bag_io.imu_gyro_variance(imu) is None  # a partial declaration is not used
    imu.angular_velocity_covariance[4] = 2e-6
    assert bag_io.imu_gyro_variance(imu).tolist() == [1e-6, 2e-6, 3e-6]  # type: ignore[union-attr]
    imu.angular_velocity_covariance[0] = -1.0  # marked absent
    assert bag_io.imu_gyro_variance(imu) is None
    mag = MagneticField()
    mag.magnetic_field.x = 2.5e-5
    assert bag_io.mag_to_array(mag)[1][0] == pytest.approx(25_000.0, rel=1e-15)
    sun = PointStamped()
    sun.point.x = 123.25
    assert bag_io.sun_to_array(sun)[1] == 123.25
    fix = NavSatFix()
    fix.latitude, fix.longitude, fix.altitude = 69.29, 16.02, 120e3
    assert bag_io.gps_to_array(fix)[1].tolist() == [69.29, 16.02, 120e3]
    q = QuaternionStamped()
    q.quaternion.x, q.quaternion.w = 0.6, 0.8
    assert bag_io.quaternion_to_array(q)[1].tolist() == [0.6, 0.0, 0.0, 0.8]
    v = Vector3Stamped()
    v.vector.z = -3.0
    assert bag_io.vector3_to_array(v)[1].tolist() == [0.0, 0.0, -3.0]


def test_split_stamp_inverts_stamp_ns() -> None:
    class H:
        class stamp:  # noqa: N801
            sec = 0
            nanosec = 0

    for t in (0, 1, 999_999_999, 1_000_000_000, T0, -1, -1_000_000_001):
        s, ns = bag_io.split_stamp(t)
        assert 0 <= ns < 1_000_000_000
        H.stamp.sec, H.stamp.nanosec = s, ns
        assert bag_io.stamp_ns(H) == t


# ------------------------------------------------------------------------------------------
# Embedded definitions: decodable without this package
# ------------------------------------------------------------------------------------------

EXAMPLE_MSG = """\
# A record-like custom type
std_msgs/Header header
float64[] values
Item[] items
string note
"""
ITEM_MSG = "uint8 kind\nfloat64[3] vec\n"


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_custom_types_are_embedded_and_decodable_by_fresh_typestore(
    tmp_path: Path, storage: str
) -> None:
    msgs = tmp_path / "msg"
    msgs.mkdir()
    (msgs / "Example.msg").write_text(EXAMPLE_MSG)
    (msgs / "Item.msg").write_text(ITEM_MSG)
    store = bag_io.make_typestore(msgs)
    assert "rocket_ads/msg/Example" in store.types and "rocket_ads/msg/Item" in store.types
    E, I = store.types["rocket_ads/msg/Example"], store.types["rocket_ads/msg/Item"]
    H, Tm = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    bag = tmp_path / "rec"
    written = []
    with BagWriter(bag, storage=storage, typestore=store) as w:
        w.add_topic("/ads/record", "rocket_ads/msg/Example")
        for k in range(5):
            m = E(
                header=H(stamp=Tm(sec=k, nanosec=k), frame_id="eci"),
                values=np.arange(k, dtype=np.float64) / 3,
                items=[I(kind=j, vec=np.array([j, -j, 0.5])) for j in range(k)],
                note=f"n{k}",
            )
            written.append(m)
            w.write("/ads/record", k * 10**9 + k, m)

    # A fresh, EMPTY typestore fed only with what the bag carries.
    fresh = get_typestore(Stores.EMPTY)
    with Reader(bag) as r:
        (conn,) = r.connections
        assert conn.msgdef.format == MessageDefinitionFormat.MSG
        fresh.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        got = [fresh.deserialize_cdr(raw, conn.msgtype) for _, _, raw in r.messages()]
    assert len(got) == 5
    for a, b in zip(written, got):
        assert b.note == a.note and b.header.stamp.nanosec == a.header.stamp.nanosec
        assert np.array_equal(b.values, a.values)
        assert [(i.kind, i.vec.tolist()) for i in b.items] == [
            (i.kind, i.vec.tolist()) for i in a.items
        ]
    # and BagReader decodes it from the bag's own definitions too
    with bag_io.open_reader(bag) as br:
        notes = [m.note for _, m in br.messages("ads/record")]
    assert notes == [f"n{k}" for k in range(5)]


def test_register_package_msgs_rejects_bad_definition(tmp_path: Path) -> None:
    (tmp_path / "Bad.msg").write_text("float64[ broken\n")
    with pytest.raises(BagError, match="Bad.msg"):
        bag_io.make_typestore(tmp_path)


def test_package_typestore_builds() -> None:
    assert "sensor_msgs/msg/Imu" in bag_io.typestore().types


# ------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------


@pytest.fixture
def small_bag(tmp_path: Path) -> Path:
    bag = tmp_path / "small"
    bag_io.write_flight(make_flight(n=300, truth=False), bag)
    return bag


def test_missing_bag(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(BagError, match="nope.*does not exist"):
        bag_io.read_flight(missing)


def test_not_a_bag(tmp_path: Path) -> None:
    d = tmp_path / "empty_dir"
    d.mkdir()
    with pytest.raises(BagError, match="empty_dir.*cannot open"):
        bag_io.read_flight(d)
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping\n")
    with pytest.raises(BagError, match="cannot open"):
        bag_io.read_flight(d)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("keep", [0.0, 0.5, 0.97])
def test_truncated_bag(tmp_path: Path, storage: str, keep: float) -> None:
    bag = tmp_path / "t"
    bag_io.write_flight(make_flight(n=2000, truth=False), bag, storage=storage)
    (store,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    data = store.read_bytes()
    store.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagError, match=str(bag)):
        bag_io.read_flight(bag)


def test_corrupted_chunk(tmp_path: Path) -> None:
    """Bytes flipped inside the data: a clear BagError, not a crash or silent garbage."""
    bag = tmp_path / "c"
    bag_io.write_flight(make_flight(n=3000, truth=False), bag, compress=True)
    (store,) = bag.glob("*.mcap")
    data = bytearray(store.read_bytes())
    mid = len(data) // 3
    data[mid : mid + 64] = bytes(64)
    store.write_bytes(bytes(data))
    with pytest.raises(BagError, match="c"):
        bag_io.read_flight(bag)


def test_missing_required_topic(tmp_path: Path) -> None:
    f = make_flight(n=50, truth=False)
    bag = tmp_path / "b"
    bag_io.write_flight(f, bag, sun="other/sun")
    with pytest.raises(BagError, match=r"sun_sensor/centroid.*missing"):
        bag_io.read_flight(bag)
    # not required -> empty arrays
    g = bag_io.read_flight(bag, required=("imu", "mag"))
    assert g.sun_t_ns.shape == (0,) and g.sun.shape == (0,) and g.sun_t_ns.dtype == np.int64
    assert np.array_equal(g.gyro, f.gyro)
    # a missing position topic points to the other way of giving positions
    bag_io.write_flight(f, tmp_path / "nogps", gps="other/fix")
    with pytest.raises(BagError, match=r"gps/fix.*missing.*trajectory file") as ei:
        bag_io.read_flight(tmp_path / "nogps", required=("imu", "mag", "gps"))
    assert "--trajectory" in str(ei.value)
    with pytest.raises(BagError) as ei, bag_io.BagReader(bag) as r:
        r.require("other/nothing")
    assert "trajectory" not in str(ei.value)


def test_wrong_message_type(tmp_path: Path) -> None:
    ts = bag_io.typestore()
    T = ts.types
    bag = tmp_path / "w"
    with BagWriter(bag) as w:
        w.add_topic("/imu/data_raw", "sensor_msgs/msg/Imu")
        w.add_topic("/imu/mag", "geometry_msgs/msg/Vector3Stamped")  # wrong type
        w.add_topic("/sun_sensor/centroid", "geometry_msgs/msg/PointStamped")
        w.write(
            "/imu/mag",
            1,
            T["geometry_msgs/msg/Vector3Stamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=1), frame_id=""
                ),
                vector=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
        )
    with pytest.raises(BagError, match=r"/imu/mag.*Vector3Stamped.*expected sensor_msgs/msg/Mag"):
        bag_io.read_flight(bag)


def test_undecodable_message(tmp_path: Path) -> None:
    bag = tmp_path / "u"
    with BagWriter(bag) as w:
        w.add_topic("/gps/fix", "sensor_msgs/msg/NavSatFix")
        w.write_raw("/gps/fix", 42, b"\x00\x01\x00\x00\x01")
    with pytest.raises(BagError, match=r"/gps/fix.*42 ns.*NavSatFix"):
        bag_io.read_topic_arrays(bag, "gps/fix", "gps")


def test_malformed_calibration(tmp_path: Path) -> None:
    f = make_flight(n=30)
    bag = tmp_path / "cal"
    ts = bag_io.typestore()
    with bag_io.open_reader(_write(f, tmp_path / "src")) as r:
        raws = list(r.raw_messages())
        types = {i.name: i.msgtype for i in r.topics.values()}
    with BagWriter(bag) as w:
        for name, typ in types.items():
            w.add_topic(name, typ)
        for info, t, raw in raws:
            if info.name == "/truth/calibration":
                obj = json.loads(ts.deserialize_cdr(raw, info.msgtype).data)
                obj["units"][0] = "deg/h"
                raw = ts.serialize_cdr(ts.types["std_msgs/msg/String"](data=json.dumps(obj)),
                                       "std_msgs/msg/String")  # fmt: skip
            w.write_raw(info.name, t, raw)
    with pytest.raises(BagError, match=r"truth/calibration.*beta_x.*deg/h"):
        bag_io.read_flight(bag)


def _write(f: FlightData, path: Path) -> Path:
    bag_io.write_flight(f, path)
    return path


def test_backwards_stamp_is_kept_and_counted(tmp_path: Path) -> None:
    f = make_flight(n=100, truth=False)
    f.gyro_t_ns[50], f.gyro_t_ns[51] = f.gyro_t_ns[51], f.gyro_t_ns[50]
    bag = tmp_path / "b"
    bag_io.write_flight(f, bag)
    g = bag_io.read_flight(bag)
    # the writer orders by stamp, so the pair arrives in stamp order with swapped values
    assert g.meta["stamp_backsteps"]["imu"] == 0  # type: ignore[index]
    assert np.array_equal(g.gyro[50], f.gyro[51])
    # a bag whose storage order has a backward step (log time = arrival, not stamp) is read
    # in storage order, and the step is counted rather than silently sorted away
    bag2 = tmp_path / "b2"
    with bag_io.open_reader(bag) as r:
        raws = list(r.raw_messages(["imu/data_raw", "imu/mag", "sun_sensor/centroid"]))
        types = {i.name: i.msgtype for i in r.topics.values()}
    imu_pos = [k for k, (info, _, _) in enumerate(raws) if info.name == "/imu/data_raw"]
    a, b = imu_pos[10], imu_pos[11]
    raws[a], raws[b] = raws[b], raws[a]
    with BagWriter(bag2, storage="sqlite3") as w:
        for name in ("/imu/data_raw", "/imu/mag", "/sun_sensor/centroid"):
            w.add_topic(name, types[name])
        for k, (info, _, raw) in enumerate(raws):
            w.write_raw(info.name, 1000 + k, raw)  # log time = arrival index
    h = bag_io.read_flight(bag2)
    assert h.meta["stamp_backsteps"]["imu"] == 1  # type: ignore[index]
    assert h.gyro_t_ns[10] == g.gyro_t_ns[11] and h.gyro_t_ns[11] == g.gyro_t_ns[10]
    assert np.array_equal(h.gyro[10], g.gyro[11])


# ------------------------------------------------------------------------------------------
# Atomic writing
# ------------------------------------------------------------------------------------------


def test_atomic_write_on_exception(tmp_path: Path) -> None:
    bag = tmp_path / "out"

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom), BagWriter(bag) as w:
        w.add_topic("/x", "std_msgs/msg/String")
        w.write("/x", 1, bag_io.typestore().types["std_msgs/msg/String"](data="half"))
        raise Boom
    assert not bag.exists()
    assert list(tmp_path.iterdir()) == []  # no partial sibling left either


def test_atomic_write_on_bad_value(tmp_path: Path) -> None:
    f = make_flight(n=20, truth=False)
    f.gyro_t_ns = f.gyro_t_ns.astype(np.float64)  # type: ignore[assignment]
    with pytest.raises(BagError, match="integer nanoseconds"):
        bag_io.write_flight(f, tmp_path / "bad")
    assert list(tmp_path.iterdir()) == []


def test_no_overwrite_and_overwrite(small_bag: Path) -> None:
    before = tree_digest(small_bag)
    with pytest.raises(BagError, match="exists"):
        bag_io.write_flight(make_flight(n=10, truth=False), small_bag)
    assert tree_digest(small_bag) == before

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom), BagWriter(small_bag, overwrite=True) as w:
        w.add_topic("/x", "std_msgs/msg/String")
        raise Boom
    assert tree_digest(small_bag) == before  # the old bag survives a failed overwrite
    f = make_flight(n=10, truth=False, seed=3)
    bag_io.write_flight(f, small_bag, overwrite=True)
    assert_flights_equal(f, bag_io.read_flight(small_bag))
    assert sorted(p.name for p in small_bag.parent.iterdir()) == ["small"]


def test_writer_rejects_unknown_type_and_topic(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="unknown message type"), BagWriter(tmp_path / "a") as w:
        w.add_topic("/x", "nope_msgs/msg/Nothing")
    with pytest.raises(BagError, match="not added"), BagWriter(tmp_path / "b") as w:
        w.write_raw("/y", 0, b"")
    assert list(tmp_path.iterdir()) == []


def test_reader_lists_topics_and_counts(small_bag: Path) -> None:
    with bag_io.open_reader(small_bag) as r:
        assert r.require("imu/data_raw").count == 300
        assert r.require("/imu/mag", "sensor_msgs/msg/MagneticField").count == 150
        assert r.message_count == sum(i.count for i in r.topics.values())
        n = sum(1 for _ in r.raw_messages(["imu/mag"]))
        assert n == 150
    shutil.rmtree(small_bag)


# --------------------------------------------------------------------------------------------
# The fast MCAP reader (BagReader(fast=True), the default) against the rosbags path
# --------------------------------------------------------------------------------------------


def _all_raw(
    bag: Path, fast: bool, topics: list[str] | None = None
) -> list[tuple[str, int, bytes]]:
    with bag_io.open_reader(bag, fast=fast) as r:
        return [(i.name, t, raw) for i, t, raw in r.raw_messages(topics)]


def _collected(bag: Path, fast: bool) -> dict[str, tuple[list[int], list[bytes]]]:
    with bag_io.open_reader(bag, fast=fast) as r:
        return r.collect_raw(list(r.topics))


def _rosbags_forbidden(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any message read through rosbags fail (proves the fast path did the reading)."""

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("rosbags message iteration used")

    monkeypatch.setattr(Reader, "messages", boom)


@pytest.mark.parametrize("compress", [False, True])
def test_fast_reader_matches_rosbags(
    tmp_path: Path, compress: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Same topics, log times, order across topics and bytes; several chunks (> 1 MB)."""
    bag = tmp_path / "f"
    flight = make_flight(n=6000, seed=3)
    bag_io.write_flight(flight, bag, compress=compress)
    ref_all = _all_raw(bag, fast=False)
    ref_sel = _all_raw(bag, fast=False, topics=["imu/mag", "/truth/calibration", "gps/fix"])
    ref_col = _collected(bag, fast=False)
    assert len(ref_all) == sum(len(v[0]) for v in ref_col.values()) > 20_000
    with bag_io.open_reader(bag) as r:  # the written bag has several chunks
        assert len(r._reader.storage.storages[0].chunks) >= 3

    _rosbags_forbidden(monkeypatch)
    assert _all_raw(bag, fast=True) == ref_all
    assert _all_raw(bag, fast=True, topics=["imu/mag", "/truth/calibration", "gps/fix"]) == ref_sel
    assert _collected(bag, fast=True) == ref_col
    assert_flights_equal(bag_io.read_flight(bag), flight)


def test_fast_reader_overlapping_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Chunks whose time ranges overlap (topics written one after the other, log times not
    in file order): merged by log time exactly as rosbags merges them, ties included."""
    ts = bag_io.typestore()
    T = ts.types
    bag = tmp_path / "o"
    streams = bag_io.encode_flight(make_flight(n=5000, seed=4, truth=False))
    with BagWriter(bag) as w:
        for st in streams:
            w.add_topic("/" + st.topic, st.msgtype)
        for st in streams:  # whole topics in turn: every chunk spans the flight
            for t, raw in zip(st.t_ns.tolist(), st.raws):
                w.write_raw("/" + st.topic, t, raw)
        # equal log times on two topics in different chunks
        w.add_topic("/tie", "std_msgs/msg/String")
        t_tie = int(streams[0].t_ns[10])
        w.write_raw("/tie", t_tie, ts.serialize_cdr(T["std_msgs/msg/String"](data="x"),
                                                    "std_msgs/msg/String"))  # fmt: skip
    ref = _all_raw(bag, fast=False)
    ref_col = _collected(bag, fast=False)
    with bag_io.open_reader(bag) as r:
        chunks = r._reader.storage.storages[0].chunks
        assert len(chunks) >= 3
        assert any(a.message_end_time > b.message_start_time for a, b in zip(chunks, chunks[1:]))
    times = [t for _, t, _ in ref]
    assert times == sorted(times)
    _rosbags_forbidden(monkeypatch)
    assert _all_raw(bag, fast=True) == ref
    assert _collected(bag, fast=True) == ref_col


def test_fast_reader_sqlite_uses_rosbags(tmp_path: Path) -> None:
    bag = tmp_path / "s"
    flight = make_flight(n=300, seed=5)
    bag_io.write_flight(flight, bag, storage="sqlite3")
    assert _all_raw(bag, fast=True) == _all_raw(bag, fast=False)
    assert_flights_equal(bag_io.read_flight(bag), flight)


def _outcome(
    fn: Callable[[], Iterator[tuple[str, int, bytes]]],
) -> tuple[list[tuple[str, int, bytes]], str | None]:
    """The messages an iteration yields (before its BagError, if any) and the error text."""
    got: list[tuple[str, int, bytes]] = []
    try:
        for item in fn():
            got.append(item)
    except BagError as exc:
        return got, str(exc)
    return got, None


def _chunk_offsets(bag: Path) -> list[tuple[int, int]]:
    with bag_io.open_reader(bag, fast=False) as r:
        return [
            (int(c.chunk_start_offset), int(c.chunk_length))
            for c in r._reader.storage.storages[0].chunks
        ]


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("damage", ["zero", "truncate_record"])
def test_fast_reader_corrupt_chunk_same_error(tmp_path: Path, compress: bool, damage: str) -> None:
    """A damaged second chunk: the fast path delivers the same messages before the failure
    and raises the same BagError (naming bag, topic and last good log time) as rosbags."""
    bag = tmp_path / "c"
    bag_io.write_flight(make_flight(n=6000, seed=6, truth=False), bag, compress=compress)
    (store,) = bag.glob("*.mcap")
    data = bytearray(store.read_bytes())
    off, length = _chunk_offsets(bag)[1]
    if damage == "zero":
        a = off + 9 + length // 2
        data[a : a + 64] = bytes(64)
    else:  # a message record length pointing beyond the chunk
        comp_len = int.from_bytes(data[off + 9 + 28 : off + 9 + 32], "little")
        first = off + 9 + 40 + comp_len
        if compress:
            data[first : first + 16] = b"\xff" * 16
        else:
            data[first + 1 : first + 9] = (1 << 40).to_bytes(8, "little")
    store.write_bytes(bytes(data))

    slow = _outcome(lambda: _all_raw_lazy(bag, False))
    fast = _outcome(lambda: _all_raw_lazy(bag, True))
    assert fast == slow
    if slow[1] is not None:
        assert str(bag) in slow[1] and "corrupt or truncated storage" in slow[1]
    errors = []
    for use_fast in (False, True):
        with bag_io.open_reader(bag, fast=use_fast) as r:
            with pytest.raises(BagError) as info:
                r.collect_raw(list(r.topics))
        errors.append(str(info.value))
    assert errors[0] == errors[1]
    assert str(bag) in errors[0]
    with pytest.raises(BagError, match=str(bag)):
        bag_io.read_flight(bag)
    # verify() (the player's check before playing) refuses it with the same text
    for use_fast in (False, True):
        with bag_io.open_reader(bag, fast=use_fast) as r:
            with pytest.raises(BagError) as info:
                r.verify()
        assert str(info.value) == errors[0]


def _all_raw_lazy(bag: Path, fast: bool) -> Iterator[tuple[str, int, bytes]]:
    with bag_io.open_reader(bag, fast=fast) as r:
        for i, t, raw in r.raw_messages():
            yield i.name, t, raw


def test_fast_reader_checksum_still_checked(tmp_path: Path) -> None:
    """Bytes changed inside an uncompressed chunk without a chunk CRC still parse, and the
    per-topic checksum written with the bag catches them on both paths, with the same text."""
    bag = tmp_path / "k"
    flight = make_flight(n=600, seed=7, truth=False)
    bag_io.write_flight(flight, bag)
    (store,) = bag.glob("*.mcap")
    data = bytearray(store.read_bytes())
    off, _ = _chunk_offsets(bag)[0]
    assert data[off + 9 + 24 : off + 9 + 28] == bytes(4)  # rosbags writes no chunk CRC
    # the last float64 byte of the first IMU message: parses, but the values change
    raws = _all_raw(bag, fast=False, topics=["imu/data_raw"])
    first = bytes(raws[0][2])
    pos = bytes(data).index(first)
    data[pos + len(first) - 2] ^= 0x01
    store.write_bytes(bytes(data))
    msgs = []
    for fast in (False, True):
        with pytest.raises(BagError, match="imu/data_raw.*checksum") as info:
            with bag_io.open_reader(bag, fast=fast) as r:
                r.collect_raw(["imu/data_raw"])
        msgs.append(str(info.value))
    assert msgs[0] == msgs[1]
    with pytest.raises(BagError, match="checksum"):
        bag_io.read_flight(bag)
    with bag_io.open_reader(bag) as r:
        with pytest.raises(BagError) as info:
            r.verify()
        assert str(info.value) == msgs[0]
        # the other topics are intact
        counts = r.verify(["imu/mag", "/sun_sensor/centroid"])
        assert counts == {n: r.topics[n].count for n in counts} and len(counts) == 2


def test_verify_counts_every_topic_without_keeping_them(tmp_path: Path) -> None:
    bag = tmp_path / "v"
    bag_io.write_flight(make_flight(n=900, seed=8), bag)
    with bag_io.open_reader(bag) as r:
        counts = r.verify()
        assert counts == {n: i.count for n, i in r.topics.items()}
        assert counts == {n: len(v[0]) for n, v in r.collect_raw(list(r.topics)).items()}
        with pytest.raises(BagError, match="no/such"):
            r.verify(["no/such"])


def test_record_uses_bag_io_mcap_helpers() -> None:
    """One implementation of the fast MCAP writer/reader: record.py imports bag_io's."""
    from rocket_ads import record

    assert record.FastMcapWrite is bag_io.FastMcapWrite
    assert record._mcap_batches is bag_io._mcap_batches
