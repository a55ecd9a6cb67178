"""Hand-made corruption of flight bags, written with rosbags directly (not with bag_io).

The bags this module writes are "someone else's": plain rosbags ``Writer`` output without the
project's checksums, the messages' CDR bytes edited in place (the offsets are worked out here
from the CDR layout, independently of :mod:`rocket_ads.bag_io`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: index (in float64 words after the header) of the first value used by the estimator
VALUE_WORD = {
    "sensor_msgs/msg/Imu": 13,  # angular_velocity.x (after orientation 4 + covariance 9)
    "sensor_msgs/msg/MagneticField": 0,  # magnetic_field.x
    "geometry_msgs/msg/PointStamped": 0,  # point.x
}
N_VALUES = {"sensor_msgs/msg/Imu": 3, "sensor_msgs/msg/MagneticField": 3,
            "geometry_msgs/msg/PointStamped": 1}  # fmt: skip


def float_block_offset(raw: bytes) -> int:
    """Byte offset of the first float64 after a ``std_msgs/Header`` (little-endian CDR)."""
    (strlen,) = struct.unpack_from("<I", raw, 12)
    body = 12 + strlen  # relative to the CDR body (after the 4 encapsulation bytes)
    return 4 + ((body + 7) // 8) * 8


def value_offset(raw: bytes, msgtype: str, component: int) -> int:
    """Byte offset of value ``component`` (0..2) of a sensor message."""
    return float_block_offset(raw) + 8 * (VALUE_WORD[msgtype] + component)


def set_value(raw: bytes, msgtype: str, component: int, value: float) -> bytes:
    buf = bytearray(raw)
    struct.pack_into("<d", buf, value_offset(raw, msgtype, component), value)
    return bytes(buf)


def get_value(raw: bytes, msgtype: str, component: int) -> float:
    return float(struct.unpack_from("<d", raw, value_offset(raw, msgtype, component))[0])


def set_stamp(raw: bytes, t_ns: int) -> bytes:
    buf = bytearray(raw)
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    struct.pack_into("<iI", buf, 4, sec, nsec)
    return bytes(buf)


def get_stamp(raw: bytes) -> int:
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def flip_bit(raw: bytes, byte: int, bit: int) -> bytes:
    buf = bytearray(raw)
    buf[byte] ^= 1 << bit
    return bytes(buf)


Editor = Callable[[str, str, int, bytes], list[tuple[int, bytes]] | None]


def rewrite_bag(
    src: Path,
    dst: Path,
    edit: Editor | None = None,
    storage: str = "mcap",
    drop: tuple[str, ...] = (),
    retype: dict[str, str] | None = None,
) -> None:
    """Copy ``src`` to ``dst`` message by message with plain rosbags, editing on the way.

    Args:
        edit: ``edit(topic, msgtype, index_in_topic, raw)`` returns ``None`` (keep the message)
            or a list of ``(log_time, raw)`` to write instead (empty = drop it).
        drop: topics left out.
        retype: topic -> message type to declare instead (the bytes are kept).
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    retype = retype or {}
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=plugin) as w:
        conns = {}
        for c in r.connections:
            if c.topic in drop:
                continue
            conns[c.id] = w.add_connection(c.topic, retype.get(c.topic, c.msgtype), typestore=store)
        seen: dict[str, int] = {}
        for c, t, raw in r.messages():
            if c.id not in conns:
                continue
            i = seen.get(c.topic, 0)
            seen[c.topic] = i + 1
            out = None if edit is None else edit(c.topic, c.msgtype, i, bytes(raw))
            if out is None:
                w.write(conns[c.id], t, bytes(raw))
            else:
                for lt, data in out:
                    w.write(conns[c.id], lt, data)


def corrupt_fraction(
    src: Path, dst: Path, fraction: float = 0.01, seed: int = 0
) -> dict[str, dict[str, int]]:
    """Corrupt ``fraction`` of the gyro, TAM and sun messages of a bag (each chosen one with
    one of: a NaN value, a spike, a random bit flip anywhere in the message after the CDR
    encapsulation); returns the counts per topic and kind."""
    rng = np.random.default_rng(seed)
    counts: dict[str, dict[str, int]] = {}
    spike = {"sensor_msgs/msg/Imu": (15.0, 60.0), "sensor_msgs/msg/MagneticField": (2e-5, 1e-4),
             "geometry_msgs/msg/PointStamped": (100.0, 900.0)}  # fmt: skip

    def edit(topic: str, msgtype: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        if msgtype not in VALUE_WORD or rng.random() >= fraction:
            return None
        kind = ("nan", "spike", "bitflip")[int(rng.integers(3))]
        per = counts.setdefault(topic, {})
        per[kind] = per.get(kind, 0) + 1
        t = get_stamp(raw)
        comp = int(rng.integers(N_VALUES[msgtype]))
        if kind == "nan":
            data = set_value(raw, msgtype, comp, float("nan"))
        elif kind == "spike":
            lo, hi = spike[msgtype]
            v = get_value(raw, msgtype, comp)
            if msgtype == "geometry_msgs/msg/PointStamped":
                # a glint: a plausible centroid elsewhere on the array
                data = set_value(raw, msgtype, comp, float(rng.uniform(-1000.0, 1000.0)))
            else:
                off = float(rng.choice([-1, 1]) * rng.uniform(lo, hi))
                data = set_value(raw, msgtype, comp, v + off)
        else:
            data = flip_bit(raw, int(rng.integers(4, len(raw))), int(rng.integers(8)))
        return [(t, data)]

    rewrite_bag(src, dst, edit)
    return counts
