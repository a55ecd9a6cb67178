"""Every rosbag2 read and write of the project (rosbags 0.11, no ROS installation needed).

Four layers:

* **Typestore** -- :func:`make_typestore` / :func:`typestore`: the ROS 2 Jazzy message types plus
  the package's own ``rocket_ads/msg/*.msg`` definitions (type names ``rocket_ads/msg/<Name>``),
  registered by :func:`register_package_msgs`.
* **Generic bags** -- :class:`BagReader` (:func:`open_reader`) iterates raw or decoded messages by
  topic, MCAP or SQLite3 storage alike, and decodes the sensor topics into arrays (a vectorised
  CDR fast path with a per-message fallback).  MCAP storage with a chunk index is read by a
  built-in chunk reader (the messages, order, checks and errors of ``rosbags``, ~10x cheaper
  per message); anything it does not handle goes through ``rosbags``.  :class:`BagWriter`
  writes MCAP (default, optional zstd chunk compression) or SQLite3 **atomically**: the bag is
  built in a hidden temporary
  sibling folder and renamed into place only when it is complete, so a failed write leaves
  nothing that looks like a bag.  Every connection is added with its full message definition
  (dependencies included), so a written bag -- custom record types too -- is decodable by a tool
  that has never seen this package (``AnyReader``, ``ros2 bag``, Foxglove).
* **Flights** -- :func:`write_flight` / :func:`read_flight` convert a
  :class:`~rocket_ads.flight.FlightData` to and from the INTERFACES.md topics;
  :func:`encode_flight` is the one flight-to-CDR serialisation (the bag writer and the simulator
  node both publish its bytes).
* **Fast MCAP helpers** -- :class:`FastMcapWrite` (byte-identical stand-in for ``rosbags``'
  ``Writer.write``) and the chunk parsing the state record reader and its recovery use.

Per-message decoders (:func:`stamp_ns`, :func:`imu_to_array`, :func:`mag_to_array`, ...) only
use attribute access, so they work on rosbags message objects and on rclpy messages alike (the
estimator node calls them on live messages: one conversion path).

Conventions on the wire (INTERFACES.md):

* ``header.stamp`` = UTC sample time; the bag log time is written equal to it.  Reading uses
  the header stamps only; within a topic the storage (log-time) order is kept, so a stamp that
  goes backwards stays visible to the estimator's validation and is counted in
  ``FlightData.meta["stamp_backsteps"]``.  Nothing depends on the ordering across topics.
* Magnetometer in **tesla** on the wire, nT in memory: written as ``B_nT / 1e9`` and read as
  ``B_T * 1e9``, each correctly rounded, so a round trip returns within 1 ulp (all other values
  are bit-exact).

Every failure is a :class:`BagError` naming the bag, and where known the topic and stamp.  Input
bags are opened read-only and never modified.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shutil
import struct
import tempfile
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS, N_CAL
from rocket_ads.flight import FlightData, Truth

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

__all__ = [
    "BagError",
    "BagReader",
    "BagWriter",
    "TopicNames",
    "MSGTYPES",
    "GPS_HINT",
    "NT_PER_TESLA",
    "make_typestore",
    "typestore",
    "register_package_msgs",
    "open_reader",
    "read_topic_arrays",
    "read_flight",
    "write_flight",
    "encode_flight",
    "merge_order",
    "FlightStream",
    "stamp_ns",
    "split_stamp",
    "imu_to_array",
    "imu_gyro_variance",
    "mag_to_array",
    "sun_to_array",
    "gps_to_array",
    "quaternion_to_array",
    "vector3_to_array",
    "normalize_topic",
]

NT_PER_TESLA = 1e9
_NS = 1_000_000_000

#: ROS type of each array kind understood by :meth:`BagReader.arrays`.
MSGTYPES: dict[str, str] = {
    "imu": "sensor_msgs/msg/Imu",
    "mag": "sensor_msgs/msg/MagneticField",
    "sun": "geometry_msgs/msg/PointStamped",
    "gps": "sensor_msgs/msg/NavSatFix",
    "quaternion": "geometry_msgs/msg/QuaternionStamped",
    "vector3": "geometry_msgs/msg/Vector3Stamped",
    "string": "std_msgs/msg/String",
}

#: Appended to the error for a missing position topic: the positions can come from a file.
GPS_HINT = (
    "; without a position topic, give the flight's positions as a CSV trajectory file "
    "(rocket-ads --trajectory FILE, or the estimator's trajectory_file parameter)"
)


_DIGEST_KEY = "rocket_ads.digest"
_MOD = 1 << 256


def _message_digest(t_ns: int, raw: bytes | memoryview) -> int:
    """256-bit hash of one message (log time and bytes)."""
    data = int(t_ns).to_bytes(8, "little", signed=True) + raw
    return int.from_bytes(hashlib.blake2b(data, digest_size=32).digest(), "little")


def _by_topic(batch: Any) -> Iterator[tuple[str, Sequence[int], Sequence[Any]]]:
    """The messages of one :class:`_RawBatch` per topic: ``(stored name, log times, raws)``."""
    if batch.which is None or len(batch.infos) == 1:
        yield batch.infos[0].name, batch.times, batch.raws
        return
    times, raws = batch.times, batch.raws
    for k, info in enumerate(batch.infos):
        sel = np.flatnonzero(batch.which == k).tolist()
        if sel:
            yield info.name, [times[i] for i in sel], [raws[i] for i in sel]


class BagError(Exception):
    """A bag cannot be read or written; the message names the path, topic, stamp and problem."""


# --------------------------------------------------------------------------------------------
# Typestore
# --------------------------------------------------------------------------------------------


def register_package_msgs(store: Any, folder: str | os.PathLike[str] | None = None) -> list[str]:
    """Register the ``.msg`` files of ``folder`` as ``rocket_ads/msg/<Name>`` in ``store``.

    Args:
        store: a rosbags ``Typestore`` (modified in place).
        folder: folder of ``.msg`` files; default the package's ``rocket_ads/msg``.

    Returns:
        The registered type names, sorted.

    Raises:
        BagError: a definition does not parse or conflicts with a registered type.
    """
    from rosbags.typesys import get_types_from_msg

    if folder is None:
        from rocket_ads.resources import msg_dir

        folder = msg_dir()
    folder = Path(folder)
    typs: dict[str, Any] = {}
    for f in sorted(folder.glob("*.msg")):
        name = f"rocket_ads/msg/{f.stem}"
        try:
            typs.update(get_types_from_msg(f.read_text(encoding="utf-8"), name))
        except Exception as exc:  # noqa: BLE001 - any parser failure is a definition error
            raise BagError(f"cannot parse message definition {f}: {exc}") from exc
    if typs:
        try:
            store.register(typs)
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"cannot register message definitions of {folder}: {exc}") from exc
    return sorted(typs)


def make_typestore(msg_folder: str | os.PathLike[str] | None = None) -> Any:
    """A new ROS 2 Jazzy typestore with the custom messages of ``msg_folder`` registered."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    register_package_msgs(store, msg_folder)
    return store


_DEFAULT_STORE: Any = None


def typestore() -> Any:
    """The shared Jazzy + package typestore (built once per process)."""
    global _DEFAULT_STORE
    if _DEFAULT_STORE is None:
        _DEFAULT_STORE = make_typestore()
    return _DEFAULT_STORE


# --------------------------------------------------------------------------------------------
# Per-message decoders (rosbags objects and rclpy messages)
# --------------------------------------------------------------------------------------------


def normalize_topic(topic: str) -> str:
    """Topic name without leading slash, for comparing ``/imu/data_raw`` with ``imu/data_raw``."""
    return topic.lstrip("/")


def raw_header_stamp(raw: bytes) -> int:
    """``header.stamp`` [ns] of a header-first CDR message (``sec`` int32 @4, ``nanosec`` @8
    after the 4-byte encapsulation), without deserialising it; 0 for a too-short message."""
    if len(raw) < 12:
        return 0
    sec = int.from_bytes(raw[4:8], "little", signed=True)
    return sec * _NS + int.from_bytes(raw[8:12], "little", signed=False)


def stamp_ns(header: Any) -> int:
    """``header.stamp`` (``sec``, ``nanosec``) as int64 nanoseconds: ``sec * 1e9 + nanosec``."""
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


def split_stamp(t_ns: int) -> tuple[int, int]:
    """Nanoseconds to ``(sec, nanosec)`` with ``0 <= nanosec < 1e9`` (floor division)."""
    sec, nsec = divmod(int(t_ns), _NS)
    return sec, nsec


def imu_to_array(msg: Any) -> tuple[int, F64]:
    """``sensor_msgs/Imu`` -> ``(t_ns, w~)``; ``w~ = angular_velocity`` [rad/s], shape ``(3,)``."""
    w = msg.angular_velocity
    return stamp_ns(msg.header), np.array([w.x, w.y, w.z], dtype=np.float64)


def imu_gyro_variance(msg: Any) -> F64 | None:
    """Per-axis gyro noise variance from the ``angular_velocity_covariance`` diagonal.

    Returns:
        ``(3,)`` variances [rad^2/s^2], or ``None`` when the covariance is unknown (all zero
        per REP-145), marked absent (``[0] = -1``), or its diagonal is not finite and positive
        on every axis (a partial declaration is not used).
    """
    c = np.asarray(msg.angular_velocity_covariance, dtype=np.float64).reshape(9)
    d = np.array([c[0], c[4], c[8]])
    if c[0] < 0 or not np.all(np.isfinite(d)) or not np.all(d > 0.0):
        return None
    return d


def _declared_gyro_variance(
    r: BagReader, info: TopicInfo, logs: list[int], raws: list[bytes]
) -> F64 | None:
    """:func:`imu_gyro_variance` of the first decodable IMU message (``None`` if none)."""
    for t, raw in itertools.islice(zip(logs, raws), 10):
        try:
            msg = r.deserialize(raw, info.msgtype, info.name, t)
        except BagError:
            continue
        return imu_gyro_variance(msg)
    return None


def mag_to_array(msg: Any) -> tuple[int, F64]:
    """``sensor_msgs/MagneticField`` -> ``(t_ns, B~)`` with ``B~ = magnetic_field * 1e9`` [nT]."""
    b = msg.magnetic_field
    return stamp_ns(msg.header), np.array([b.x, b.y, b.z], dtype=np.float64) * NT_PER_TESLA


def sun_to_array(msg: Any) -> tuple[int, float]:
    """``geometry_msgs/PointStamped`` -> ``(t_ns, x~c)``; centroid ``point.x`` [px]."""
    return stamp_ns(msg.header), float(msg.point.x)


def gps_to_array(msg: Any) -> tuple[int, F64]:
    """``sensor_msgs/NavSatFix`` -> ``(t_ns, [lat_deg, lon_deg, alt_m])``, shape ``(3,)``."""
    return stamp_ns(msg.header), np.array(
        [msg.latitude, msg.longitude, msg.altitude], dtype=np.float64
    )


def quaternion_to_array(msg: Any) -> tuple[int, F64]:
    """``geometry_msgs/QuaternionStamped`` -> ``(t_ns, q)``; ``q = (x, y, z, w)``, ``(4,)``."""
    q = msg.quaternion
    return stamp_ns(msg.header), np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def vector3_to_array(msg: Any) -> tuple[int, F64]:
    """``geometry_msgs/Vector3Stamped`` -> ``(t_ns, v)``, shape ``(3,)``."""
    v = msg.vector
    return stamp_ns(msg.header), np.array([v.x, v.y, v.z], dtype=np.float64)


_DECODERS: dict[str, Callable[[Any], tuple[int, Any]]] = {
    "imu": imu_to_array,
    "mag": mag_to_array,
    "sun": sun_to_array,
    "gps": gps_to_array,
    "quaternion": quaternion_to_array,
    "vector3": vector3_to_array,
}

# Vectorised CDR fast path: for header-first messages, the float64 fields used by each kind,
# as (index of the first float64 after the header, number of values, total float64 count,
# extra bytes between the header and the first float64 block).  Layout (little-endian CDR,
# offsets relative to the body after the 4-byte encapsulation): sec int32 @0, nanosec uint32
# @4, frame_id uint32 length L (with NUL) @8, chars @12..12+L, float64 block aligned to 8.
_FAST: dict[str, tuple[int, int, int]] = {
    # Imu: orientation(4) orientation_cov(9) angular_velocity(3) av_cov(9) lin_acc(3) la_cov(9)
    "imu": (13, 3, 37),
    "mag": (0, 3, 12),  # magnetic_field(3), cov(9)
    "sun": (0, 1, 3),  # point(3): x only
    "quaternion": (0, 4, 4),
    "vector3": (0, 3, 3),
}


#: reason of a ``gps/fix`` message left out because its status says no fix (see ``_decode``)
NO_FIX = "NavSatFix status NO_FIX (no position)"


def _fast_decode(kind: str, raws: list[bytes]) -> tuple[I64, F64] | None:
    """Decode equal-layout CDR messages with numpy, or ``None`` when a message does not fit."""
    spec = _FAST.get(kind)
    if spec is None or not raws:
        return None
    first, count, total = spec
    n = len(raws)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    if np.any(lengths != lengths[0]):
        return None
    size = int(lengths[0])
    if size < 16:
        return None
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, size)
    if np.any(buf[:, 0] != 0) or np.any(buf[:, 1] != 1):  # CDR_LE encapsulation only
        return None
    strlen = buf[:, 12:16].copy().view("<u4")[:, 0]
    if np.any(strlen != strlen[0]):
        return None
    body_off = 12 + int(strlen[0])
    start = 4 + ((body_off + 7) // 8) * 8
    if not 0 <= size - (start + 8 * total) <= 3:  # fixed layout (+ CDR padding to 4 bytes)
        return None
    sec = buf[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = buf[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    vals = buf[:, start : start + 8 * total].copy().view("<f8")[:, first : first + count]
    return sec * _NS + nsec, np.ascontiguousarray(vals, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name as stored, ROS type, message count."""

    name: str
    msgtype: str
    count: int


class BagReader:
    """A read-only rosbag2 (MCAP or SQLite3) with a typestore built from its own definitions.

    Use through :func:`open_reader`.  Messages are deserialised with the definitions embedded
    in the bag (falling back to the Jazzy + package typestore for connections that carry none),
    so bags from other ROS distributions decode as recorded.

    Args:
        path: the bag folder (or storage file).
        fast: read MCAP storage with the built-in chunk reader (same messages, order, checks
            and errors as ``rosbags``, see :meth:`raw_messages`); ``False`` = always through
            ``rosbags``.

    Attributes:
        path: the bag folder (or storage file).
        topics: ``{name as stored: TopicInfo}``.
        fast: as the argument.
    """

    def __init__(self, path: str | os.PathLike[str], *, fast: bool = True) -> None:
        from rosbags.rosbag2 import Reader

        self.path = Path(path)
        self.fast = bool(fast)
        if not self.path.exists():
            raise BagError(f"bag {self.path}: does not exist")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds; all are "unreadable"
            raise BagError(
                f"bag {self.path}: cannot open: corrupt, truncated or not a rosbag2 "
                f"({type(exc).__name__}: {exc})"
            ) from exc
        self._closed = False
        try:
            self._store = self._build_store()
        except Exception:
            self.close()
            raise
        topics: dict[str, TopicInfo] = {}
        for c in self._reader.connections:
            prev = topics.get(c.topic)
            if prev is not None and prev.msgtype != c.msgtype:
                self.close()
                raise BagError(
                    f"bag {self.path}: topic {c.topic!r} carries two types "
                    f"({prev.msgtype}, {c.msgtype})"
                )
            topics[c.topic] = TopicInfo(
                c.topic, c.msgtype, (prev.count if prev else 0) + c.msgcount
            )
        self.topics = topics
        self._digests: dict[str, dict[str, Any]] = {}
        text = self.custom_data.get(_DIGEST_KEY)
        if text:
            try:
                loaded = json.loads(text)
                if isinstance(loaded, dict):
                    self._digests = {k: v for k, v in loaded.items() if isinstance(v, dict)}
            except json.JSONDecodeError:
                pass

    # -- set-up -------------------------------------------------------------------------------
    def _build_store(self) -> Any:
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        typs: dict[str, Any] = {}
        missing = False
        for c in self._reader.connections:
            fmt, data = c.msgdef.format, c.msgdef.data
            try:
                if fmt == MessageDefinitionFormat.MSG:
                    typs.update(get_types_from_msg(data, c.msgtype))
                elif fmt == MessageDefinitionFormat.IDL:
                    sep = "=" * 80 + "\n"
                    for part in data.split(sep)[1:] if data.startswith(sep) else [data]:
                        body = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
                        typs.update(get_types_from_idl(body))
                else:
                    missing = True
            except Exception as exc:  # noqa: BLE001
                raise BagError(
                    f"bag {self.path}: topic {c.topic!r}: embedded definition of {c.msgtype} "
                    f"does not parse ({exc})"
                ) from exc
        store = get_typestore(Stores.EMPTY)
        try:
            store.register(typs)
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"bag {self.path}: embedded definitions conflict ({exc})") from exc
        if missing:  # older bags without definitions: use the known types
            default = typestore()
            store.register({k: v for k, v in default.fielddefs.items() if k not in store.fielddefs})
        return store

    # -- context ------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the storage (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001, S110 - closing a broken bag must not mask errors
                pass

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- queries ------------------------------------------------------------------------------
    @property
    def typestore(self) -> Any:
        """The typestore built from the bag's definitions."""
        return self._store

    @property
    def start_ns(self) -> int:
        """Earliest log time [ns]."""
        return int(self._reader.start_time)

    @property
    def end_ns(self) -> int:
        """Latest log time + 1 [ns]."""
        return int(self._reader.end_time)

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return int(self._reader.message_count)

    @property
    def custom_data(self) -> dict[str, str]:
        """``metadata.yaml`` ``custom_data`` (empty for storage files or when absent)."""
        storage = getattr(self._reader, "storage", None)
        meta = getattr(storage, "metadata", None)
        custom = getattr(meta, "custom", None)
        return dict(custom) if custom else {}

    def find_topic(self, topic: str) -> TopicInfo | None:
        """The stored topic matching ``topic`` with or without the leading slash."""
        if topic in self.topics:
            return self.topics[topic]
        want = normalize_topic(topic)
        for name, info in self.topics.items():
            if normalize_topic(name) == want:
                return info
        return None

    def require(self, topic: str, msgtype: str | None = None, hint: str = "") -> TopicInfo:
        """The topic's info; :class:`BagError` when it is missing (``hint`` appended to the
        message) or of another type."""
        info = self.find_topic(topic)
        if info is None:
            have = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(self.topics.items()))
            raise BagError(f"bag {self.path}: required topic {topic!r} missing (has: {have}){hint}")
        if msgtype is not None and info.msgtype != msgtype:
            raise BagError(
                f"bag {self.path}: topic {info.name!r} has type {info.msgtype}, expected {msgtype}"
            )
        return info

    # -- iteration ----------------------------------------------------------------------------
    def raw_messages(
        self, topics: Collection[str] | None = None
    ) -> Iterator[tuple[TopicInfo, int, bytes]]:
        """Raw CDR messages in storage (log-time) order.

        Args:
            topics: topic names to keep (with or without leading slash); ``None`` = all.

        Yields:
            ``(topic info, log time [ns], serialized bytes)``.

        Raises:
            BagError: the storage is truncated or corrupt (names the last good log time).

        MCAP storage with a chunk index is read by the built-in chunk reader
        (:func:`_mcap_fast_plan`: the chunks, messages and order ``rosbags`` yields, chunk
        CRCs checked as ``rosbags`` checks them, ~10x cheaper per message); anything else
        (SQLite3, compressed files or messages, unindexed MCAP) through ``rosbags``.
        """
        for batch in self._raw_batches(topics):
            infos = batch.infos
            if batch.which is None:
                info = infos[0]
                for t, raw in zip(batch.times, batch.raws):
                    yield info, t, raw
            else:
                for k, t, raw in zip(batch.which.tolist(), batch.times, batch.raws):
                    yield infos[k], t, raw

    def _raw_batches(self, topics: Collection[str] | None = None) -> Iterator[_RawBatch]:
        """The messages of :meth:`raw_messages` in batches (one per MCAP chunk on the fast path).

        MCAP storage with a chunk index is parsed directly (:func:`_mcap_fast_plan`: the same
        chunks, messages and order as ``rosbags``, chunk CRCs checked as ``rosbags`` does, about
        10x cheaper per message); anything else goes through ``rosbags``.  When the fast reader
        meets something it does not handle (a bad chunk, a truncated record), ``rosbags`` takes
        over from the first message not yet delivered, so problems are reported exactly as on
        the ``rosbags`` path.
        """
        conns = list(self._reader.connections)
        if topics is not None:
            want = {normalize_topic(t) for t in topics}
            conns = [c for c in conns if normalize_topic(c.topic) in want]
            if not conns:
                return
        last: int | None = None
        topic = "?"
        done = 0
        try:
            plan = _mcap_fast_plan(self._reader, conns, self.topics) if self.fast else None
            if plan is not None:
                try:
                    for batch in _mcap_fast_batches(*plan):
                        if batch.times:
                            done += len(batch.times)
                            last = batch.times[-1]
                            k = 0 if batch.which is None else int(batch.which[-1])
                            topic = batch.infos[k].name
                            yield batch
                    return
                except _FastUnavailable:
                    pass  # rosbags re-reads, skips the `done` messages delivered and reports
            skip = done
            for conn, t, raw in self._reader.messages(connections=conns):
                topic = conn.topic
                last = t
                if skip:
                    skip -= 1
                    continue
                yield _RawBatch([self.topics[conn.topic]], None, [int(t)], [bytes(raw)])
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - storage-level failure mid-bag
            where = (
                f"after log time {last} ns (topic {topic!r})" if last is not None else "at start"
            )
            raise BagError(
                f"bag {self.path}: corrupt or truncated storage {where}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc

    def collect_raw(self, topics: Collection[str]) -> dict[str, tuple[list[int], list[bytes]]]:
        """Raw messages of several topics in one pass: ``{stored name: (log times, raws)}``.

        Topics that are not in the bag are left out.  Each topic is checked with
        :meth:`verify_topic` (count and checksum).
        """
        infos = [i for i in (self.find_topic(t) for t in topics) if i is not None]
        buckets: dict[str, tuple[list[int], list[bytes]]] = {i.name: ([], []) for i in infos}
        if buckets:
            for batch in self._raw_batches(list(buckets)):
                for name, times, raws in _by_topic(batch):
                    b = buckets[name]
                    b[0].extend(times)
                    b[1].extend(raws)
        for info in infos:
            self.verify_topic(info, *buckets[info.name])
        return buckets

    def verify_topic(self, info: TopicInfo, logs: list[int], raws: list[bytes]) -> None:
        """Check that a topic was read completely and unaltered.

        The message count must match the bag's index; for bags written by :class:`BagWriter`
        the order-independent sum of per-message BLAKE2b hashes stored in ``custom_data``
        (``rocket_ads.digest``) must match too, which catches corrupted bytes that still
        parse (rosbags does not check MCAP chunk CRCs).

        Raises:
            BagError: naming the topic and the mismatch.
        """
        digest = None
        if info.name in self._digests:
            digest = sum(map(_message_digest, logs, raws)) % _MOD
        self._check_topic(info, len(logs), digest)

    def _check_topic(self, info: TopicInfo, count: int, digest: int | None) -> None:
        """:meth:`verify_topic`'s checks on a topic's message count and digest sum (``None``:
        not computed, i.e. the bag has no checksum for it)."""
        if count != info.count:
            raise BagError(
                f"bag {self.path}: topic {info.name!r}: read {count} messages, the index "
                f"lists {info.count} (truncated or corrupt storage)"
            )
        ref = self._digests.get(info.name)
        if ref is None or digest is None:
            return
        if int(ref.get("count", -1)) != count or f"{digest:064x}" != ref.get("sum"):
            raise BagError(
                f"bag {self.path}: topic {info.name!r}: message content does not match the "
                f"checksum written with the bag (corrupt storage)"
            )

    def verify(self, topics: Collection[str] | None = None) -> dict[str, int]:
        """Read the storage of ``topics`` once, without decoding, and check each topic as
        :meth:`verify_topic` does (count against the index; the checksum where the bag has
        one).  Nothing is kept in memory.

        Args:
            topics: topic names (leading slash optional); ``None`` = every topic.

        Returns:
            ``{stored name: messages read}``.

        Raises:
            BagError: a topic is missing, or the storage is truncated or corrupt (naming the
                topic, or the last good log time).
        """
        infos = list(self.topics.values()) if topics is None else [self.require(t) for t in topics]
        counts = {i.name: 0 for i in infos}
        sums = {i.name: 0 for i in infos}
        hashed = {i.name for i in infos if i.name in self._digests}
        if infos:
            for batch in self._raw_batches(list(counts)):
                for name, times, raws in _by_topic(batch):
                    counts[name] += len(times)
                    if name in hashed:
                        sums[name] += sum(map(_message_digest, times, raws))
        for info in infos:
            self._check_topic(
                info, counts[info.name], sums[info.name] % _MOD if info.name in hashed else None
            )
        return counts

    def deserialize(
        self, raw: bytes, msgtype: str, topic: str = "?", t_ns: int | None = None
    ) -> Any:
        """Deserialize one CDR message with the bag's typestore; :class:`BagError` on failure."""
        try:
            return self._store.deserialize_cdr(raw, msgtype)
        except Exception as exc:  # noqa: BLE001
            raise BagError(
                f"bag {self.path}: topic {topic!r}: message at log time {t_ns} ns does not "
                f"decode as {msgtype} ({type(exc).__name__}: {exc})"
            ) from exc

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """Decoded messages of one topic: ``(log time [ns], message)``."""
        info = self.require(topic)
        for _, t, raw in self.raw_messages([info.name]):
            yield t, self.deserialize(raw, info.msgtype, info.name, t)

    def arrays(self, topic: str, kind: str) -> tuple[I64, F64]:
        """Decode a sensor/truth topic into arrays (vectorised when the layout is uniform).

        Args:
            topic: topic name (leading slash optional).
            kind: one of ``imu`` (-> ``(N, 3)`` rad/s), ``mag`` (``(N, 3)`` nT), ``sun``
                (``(N,)`` px), ``gps`` (``(N, 3)`` lat deg, lon deg, alt m), ``quaternion``
                (``(N, 4)`` x, y, z, w), ``vector3`` (``(N, 3)``).

        Returns:
            ``(t_ns (N,), values)`` with header stamps, in storage order.

        Raises:
            BagError: missing topic, wrong type, undecodable message.
        """
        return self.read_arrays({topic: kind})[topic]

    def read_arrays(self, requests: Mapping[str, str]) -> dict[str, tuple[I64, F64]]:
        """Several topics as arrays in one pass over the bag (see :meth:`arrays`).

        Args:
            requests: ``{topic: kind}``.

        Returns:
            ``{topic (as requested): (t_ns, values)}``.
        """
        infos: dict[str, TopicInfo] = {}
        for topic, kind in requests.items():
            if kind not in _DECODERS:
                raise ValueError(
                    f"unknown array kind {kind!r}; expected one of {sorted(_DECODERS)}"
                )
            infos[topic] = self.require(topic, MSGTYPES[kind])
        buckets = self.collect_raw([i.name for i in infos.values()])
        return {
            topic: self._decode(info, requests[topic], *buckets[info.name])
            for topic, info in infos.items()
        }

    def _decode(
        self,
        info: TopicInfo,
        kind: str,
        logs: list[int],
        raws: list[bytes],
        bad: list[tuple[str, int, int, str]] | None = None,
        no_fix: list[int] | None = None,
    ) -> tuple[I64, F64]:
        """Decode one topic's raw messages (see :meth:`arrays`).

        With ``bad`` (a list), a message that does not decode is left out and listed there as
        ``(topic, index in the topic, log time, reason)`` instead of raising; the kept
        messages' log times are then ``logs`` without those entries.  A ``NavSatFix`` whose
        ``status.status`` is negative (no fix) carries no position: it is always left out, and
        listed in ``bad`` with the reason :data:`NO_FIX` (and its index in ``no_fix``).
        """
        fast = _fast_decode(kind, raws)
        if fast is not None and kind == "mag":
            fast = (fast[0], fast[1] * NT_PER_TESLA)
        if fast is not None and raws:
            # Cross-check the fast path on the first message against the generic decoder.
            t0, v0 = _DECODERS[kind](self.deserialize(raws[0], info.msgtype, info.name, logs[0]))
            same = np.array_equal(np.atleast_1d(v0), np.atleast_1d(fast[1][0]), equal_nan=True)
            if t0 != fast[0][0] or not same:
                fast = None
        if fast is not None:
            t_ns, vals = fast
            return t_ns, (vals[:, 0].copy() if kind == "sun" else vals)
        width = {"sun": 0, "quaternion": 4}.get(kind, 3)
        t_out = np.empty(len(raws), dtype=np.int64)
        v_out = np.empty((len(raws),) if width == 0 else (len(raws), width))
        keep = np.ones(len(raws), dtype=bool)
        for i, (t, raw) in enumerate(zip(logs, raws)):
            try:
                msg = self.deserialize(raw, info.msgtype, info.name, t)
                t_out[i], v_out[i] = _DECODERS[kind](msg)
                if kind == "gps" and int(msg.status.status) < 0:
                    # no position (REP-145 / NavSatStatus STATUS_NO_FIX): not a reading
                    keep[i] = False
                    if bad is not None:
                        bad.append((info.name, i, int(t), NO_FIX))
                    if no_fix is not None:
                        no_fix.append(i)
                    continue
            except (BagError, ValueError, TypeError, OverflowError, AttributeError) as exc:
                if bad is None:
                    if isinstance(exc, BagError):
                        raise
                    raise BagError(
                        f"bag {self.path}: topic {info.name!r}: message at log time {t} ns: "
                        f"{type(exc).__name__}: {exc}"
                    ) from exc
                keep[i] = False
                bad.append((info.name, i, int(t), f"{type(exc).__name__}: {exc}"))
        if not keep.all():
            return t_out[keep], v_out[keep]
        return t_out, v_out


@contextmanager
def open_reader(path: str | os.PathLike[str], *, fast: bool = True) -> Iterator[BagReader]:
    """Open a bag read-only (context manager yielding a :class:`BagReader`, see there)."""
    reader = BagReader(path, fast=fast)
    try:
        yield reader
    finally:
        reader.close()


def read_topic_arrays(path: str | os.PathLike[str], topic: str, kind: str) -> tuple[I64, F64]:
    """One topic of a bag as arrays; see :meth:`BagReader.arrays`."""
    with open_reader(path) as r:
        return r.arrays(topic, kind)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


class BagWriter:
    """Atomic rosbag2 writer (context manager).

    The bag is written into a hidden temporary sibling folder ``.<name>.partial-XXXX`` and
    renamed to ``path`` when the ``with`` block ends without an exception; on an exception the
    temporary folder is deleted and ``path`` is left untouched.

    Args:
        path: the bag folder to create.
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        compress: zstd compression (MCAP: chunk compression, readable by every MCAP reader;
            SQLite3: per-message compression).
        typestore: types to serialise and to take definitions from (default :func:`typestore`).
        overwrite: replace an existing ``path`` (only once the new bag is complete).

    Example::

        with BagWriter(out) as w:
            w.add_topic("/imu/data_raw", "sensor_msgs/msg/Imu")
            w.write("/imu/data_raw", t_ns, msg)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        storage: str = "mcap",
        compress: bool = False,
        typestore: Any = None,
        overwrite: bool = False,
    ) -> None:
        if storage not in ("mcap", "sqlite3"):
            raise ValueError(f"storage must be 'mcap' or 'sqlite3', not {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self.compress = compress
        self.overwrite = overwrite
        self._store = typestore
        self._tmp: Path | None = None
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._custom: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._digest: dict[str, int] = {}

    @property
    def store(self) -> Any:
        """The typestore used for serialisation."""
        if self._store is None:
            self._store = typestore()
        return self._store

    def __enter__(self) -> BagWriter:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        if self.path.exists() and not self.overwrite:
            raise BagError(f"bag {self.path}: exists already, not overwriting")
        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=parent))
            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self._tmp / self.path.name, version=9, storage_plugin=plugin)
            if self.compress:
                mode = (
                    CompressionMode.STORAGE if self.storage == "mcap" else CompressionMode.MESSAGE
                )
                self._writer.set_compression(mode, CompressionFormat.ZSTD)
            self._writer.open()
        except Exception as exc:  # noqa: BLE001
            self._cleanup()
            raise BagError(f"bag {self.path}: cannot create ({type(exc).__name__}: {exc})") from exc
        return self

    def set_metadata(self, key: str, value: str) -> None:
        """Store ``key: value`` in ``metadata.yaml`` ``custom_data``."""
        self._custom[key] = str(value)

    def add_topic(self, topic: str, msgtype: str, qos: Any = None) -> None:
        """Add a topic (idempotent for the same type) with its full embedded definition.

        Args:
            topic: topic name as stored.
            msgtype: ROS type name (``pkg/msg/Name``) known to the writer's typestore.
            qos: optional rosbags ``Qos`` list offered on this topic.
        """
        if self._writer is None:
            raise BagError(f"bag {self.path}: writer not open (use it as a context manager)")
        if topic in self._types:
            if self._types[topic] != msgtype:
                raise BagError(
                    f"bag {self.path}: topic {topic!r} already added as {self._types[topic]}"
                )
            return
        if msgtype not in self.store.types:
            raise BagError(f"bag {self.path}: topic {topic!r}: unknown message type {msgtype}")
        kwargs: dict[str, Any] = {"typestore": self.store}
        if qos:
            kwargs["offered_qos_profiles"] = list(qos)
        self._conns[topic] = self._writer.add_connection(topic, msgtype, **kwargs)
        self._types[topic] = msgtype
        self.counts[topic] = 0
        self._digest[topic] = 0

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Write serialized CDR bytes with log time ``t_ns`` on an added topic."""
        conn = self._conns.get(topic)
        if conn is None:
            raise BagError(f"bag {self.path}: topic {topic!r} not added")
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1
        self._digest[topic] = (self._digest[topic] + _message_digest(t_ns, data)) % _MOD

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object and write it with log time ``t_ns``."""
        self.write_raw(topic, t_ns, self.store.serialize_cdr(msg, self._types[topic]))

    def _cleanup(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        writer, self._writer = self._writer, None
        if exc_type is not None:
            try:
                if writer is not None:
                    writer.abort()
            finally:
                self._cleanup()
            return
        assert self._tmp is not None and writer is not None
        try:
            for k, v in self._custom.items():
                writer.set_custom_data(k, v)
            digests = {
                t: {"count": self.counts[t], "sum": f"{d:064x}"} for t, d in self._digest.items()
            }
            writer.set_custom_data(_DIGEST_KEY, json.dumps(digests))
            writer.close()
            built = self._tmp / self.path.name
            old: Path | None = None
            if self.path.exists():
                if not self.overwrite:
                    raise BagError(f"bag {self.path}: appeared while writing, not overwriting")
                old = self._tmp / (self.path.name + ".old")
                os.replace(self.path, old)
            os.replace(built, self.path)
        except BagError:
            self._cleanup()
            raise
        except Exception as exc:  # noqa: BLE001
            self._cleanup()
            raise BagError(f"bag {self.path}: cannot finish ({type(exc).__name__}: {exc})") from exc
        self._cleanup()


# --------------------------------------------------------------------------------------------
# Flights
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicNames:
    """The flight topics (INTERFACES.md defaults); any of them can be renamed."""

    imu: str = "imu/data_raw"
    mag: str = "imu/mag"
    sun: str = "sun_sensor/centroid"
    gps: str = "gps/fix"
    truth_attitude: str = "truth/attitude"
    truth_rate: str = "truth/rate"
    truth_calibration: str = "truth/calibration"


_META_KEY = "rocket_ads.meta"


def _abs(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def _fast_encode(t_ns: I64, block: F64, frame: str) -> list[bytes]:
    """CDR-serialise header-first messages whose body is a float64 block, vectorised.

    Produces exactly the bytes of the rosbags/Fast CDR serialisers (little-endian CDR,
    encapsulation ``00 01 00 00``, zero padding): ``sec, nanosec, frame_id`` then the block.

    Args:
        t_ns: stamps ``(N,)``.
        block: all float64 fields of each message in declaration order, ``(N, K)``.
        frame: ``header.frame_id``.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    block = np.ascontiguousarray(block, dtype="<f8")
    n, k = block.shape
    fid = frame.encode("utf-8") + b"\x00"
    start = 4 + ((12 + len(fid) + 7) // 8) * 8
    size = start + 8 * k
    buf = np.zeros((n, size), dtype=np.uint8)
    buf[:, 1] = 1
    sec, nsec = np.divmod(t_ns, _NS)
    if n and (sec.min() < -(2**31) or sec.max() >= 2**31):
        raise BagError("stamp outside the int32 seconds range of builtin_interfaces/Time")
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.array([len(fid)], dtype="<u4").tobytes(), dtype=np.uint8)
    buf[:, 16 : 16 + len(fid)] = np.frombuffer(fid, dtype=np.uint8)
    buf[:, start:] = block.view(np.uint8).reshape(n, 8 * k)
    flat = buf.tobytes()
    return [flat[i * size : (i + 1) * size] for i in range(n)]


class FlightStream(NamedTuple):
    """One topic of an encoded flight (see :func:`encode_flight`).

    Attributes:
        topic: topic name as configured (no leading slash is added).
        msgtype: ROS type name, ``pkg/msg/Name``.
        t_ns: header stamps = sample times, int64 ns UTC, shape ``(n,)``.
        raws: the ``n`` CDR-serialised messages (little-endian CDR, as stored in a bag and as
            ``Publisher.publish(bytes)`` takes them).
    """

    topic: str
    msgtype: str
    t_ns: I64
    raws: list[bytes]


def encode_positions(
    t_ns: ArrayLike, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, frame: str = "gps"
) -> list[bytes]:
    """``sensor_msgs/NavSatFix`` CDR bytes, one per position: ``header.stamp`` = its stamp,
    status FIX / service GPS, covariance type UNKNOWN (zero covariance).

    Args:
        t_ns: stamps ``(L,)``; ``lat_deg``, ``lon_deg`` (WGS-84 geodetic), ``alt_m``
            (ellipsoidal) ``(L,)``.
        frame: ``header.frame_id``.
    """
    store = typestore()
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Fix, Status = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/NavSatStatus"]
    zero9 = np.zeros(9)
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    lat, lon, alt = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (lat_deg, lon_deg, alt_m))
    out = []
    for i in range(t.size):
        s, ns = split_stamp(int(t[i]))
        msg = Fix(
            header=Header(stamp=Time(sec=s, nanosec=ns), frame_id=frame),
            status=Status(status=0, service=1),
            latitude=float(lat[i]),
            longitude=float(lon[i]),
            altitude=float(alt[i]),
            position_covariance=zero9,
            position_covariance_type=0,
        )
        out.append(bytes(store.serialize_cdr(msg, MSGTYPES["gps"])))
    return out


def encode_flight(
    flight: FlightData,
    *,
    topics: TopicNames | None = None,
    imu_frame: str = "imu",
    mag_frame: str = "tam",
    sun_frame: str = "sun_sensor",
    gps_frame: str = "gps",
    truth: bool = True,
    **topic_names: str,
) -> list[FlightStream]:
    """Serialise a flight into the INTERFACES.md topics: the one flight-to-CDR conversion.

    :func:`write_flight` stores these streams in a bag and the simulator node publishes them;
    both therefore carry identical bytes.  One message per sample, ``header.stamp`` = its UTC
    stamp.  ``imu/data_raw`` carries ``orientation = (0, 0, 0, 1)`` with
    ``orientation_covariance[0] = -1`` (no orientation), ``linear_acceleration_covariance[0] =
    -1`` (no accelerometer) and ``angular_velocity_covariance`` = ``diag(flight.gyro_variance)``
    (zero = unknown, REP-145, when the flight declares none); ``imu/mag``
    carries ``B_nT / 1e9`` tesla with zero covariance; ``sun_sensor/centroid`` the centroid in
    ``point.x``; ``gps/fix`` status FIX/GPS, covariance type UNKNOWN.  With ``flight.truth`` (and
    ``truth=True``), ``truth/attitude`` (frame ``eci``) and ``truth/rate`` (frame ``body``) at
    the truth stamps and ``truth/calibration`` (JSON ``names``/``values``/``units``) once at the
    first truth stamp.

    Args:
        flight: the flight.
        topics: topic names; alternatively keyword overrides such as ``imu="my/imu"``
            (field names of :class:`TopicNames`).
        imu_frame, mag_frame, sun_frame, gps_frame: ``header.frame_id`` values.
        truth: include the truth topics (when the flight has a truth).

    Returns:
        Streams in the order imu, mag, sun, gps[, truth attitude, rate, calibration]; every
        stream is present (possibly empty).  :func:`merge_order` interleaves them by stamp.

    Raises:
        BagError: non-integer stamps, a stamp outside the int32-seconds range, or a stream
            whose stamp and value counts differ.
    """
    names = _topic_names(topics, topic_names)
    store = typestore()
    T = store.types

    def ints(name: str, a: object) -> I64:
        arr = np.asarray(a)
        if arr.dtype.kind not in "iu":
            raise BagError(f"{name} must be integer nanoseconds, got {arr.dtype}")
        return arr.astype(np.int64)

    def f64(a: object, width: int) -> F64:
        return np.asarray(a, dtype=np.float64).reshape(-1, width)

    absent = np.zeros(9)
    absent[0] = -1.0
    g_t = ints("gyro_t_ns", flight.gyro_t_ns)
    m_t = ints("mag_t_ns", flight.mag_t_ns)
    s_t = ints("sun_t_ns", flight.sun_t_ns)
    p_t = ints("pos_t_ns", flight.pos_t_ns)
    n = len(g_t)
    imu_block = np.zeros((n, 37))
    imu_block[:, 3] = 1.0  # orientation w
    imu_block[:, 4:13] = absent
    imu_block[:, 13:16] = f64(flight.gyro, 3)
    if flight.gyro_variance is not None:
        gv = np.asarray(flight.gyro_variance, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(gv)) and np.all(gv >= 0.0)):
            raise BagError(f"gyro_variance must be finite and >= 0, got {gv}")
        imu_block[:, [16, 20, 24]] = gv  # angular_velocity_covariance diagonal
    imu_block[:, 28:37] = absent
    mag_block = np.zeros((len(m_t), 12))
    mag_block[:, 0:3] = f64(flight.mag, 3) / NT_PER_TESLA
    sun_block = np.zeros((len(s_t), 3))
    sun_block[:, 0] = np.asarray(flight.sun, dtype=np.float64).reshape(-1)

    gps_raw = encode_positions(p_t, flight.lat_deg, flight.lon_deg, flight.alt_m, gps_frame)

    streams = [
        FlightStream(names.imu, MSGTYPES["imu"], g_t, _fast_encode(g_t, imu_block, imu_frame)),
        FlightStream(names.mag, MSGTYPES["mag"], m_t, _fast_encode(m_t, mag_block, mag_frame)),
        FlightStream(names.sun, MSGTYPES["sun"], s_t, _fast_encode(s_t, sun_block, sun_frame)),
        FlightStream(names.gps, MSGTYPES["gps"], p_t, gps_raw),
    ]
    tr = flight.truth
    if tr is not None and truth:
        tt = ints("truth.t_ns", tr.t_ns)
        cal_text = json.dumps(
            {
                "names": list(CAL_NAMES),
                "values": [float(v) for v in np.asarray(tr.calibration, np.float64)],
                "units": list(CAL_UNITS),
            }
        )
        cal_raw = bytes(
            store.serialize_cdr(T["std_msgs/msg/String"](data=cal_text), MSGTYPES["string"])
        )
        streams += [
            FlightStream(names.truth_attitude, MSGTYPES["quaternion"], tt,
                         _fast_encode(tt, f64(tr.q, 4), "eci")),
            FlightStream(names.truth_rate, MSGTYPES["vector3"], tt,
                         _fast_encode(tt, f64(tr.w, 3), "body")),
            FlightStream(names.truth_calibration, MSGTYPES["string"], tt[:1],
                         [cal_raw] * len(tt[:1])),
        ]  # fmt: skip
    for st in streams:
        if len(st.t_ns) != len(st.raws):
            raise BagError(f"topic {st.topic!r}: {len(st.t_ns)} stamps for {len(st.raws)} values")
    return streams


def merge_order(streams: Sequence[FlightStream]) -> tuple[I64, I64, I64]:
    """The stamp-ordered interleaving of several streams (stable, ties by stream order).

    Returns:
        ``(which, index, t_ns)``, each ``(sum n,)``: message ``j`` of the merged sequence is
        ``streams[which[j]].raws[index[j]]`` at stamp ``t_ns[j]``; ordered by stamp, then
        stream position, then sample order.
    """
    if not streams:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty.copy(), empty.copy()
    stamps = np.concatenate([np.asarray(s.t_ns, dtype=np.int64) for s in streams])
    which = np.concatenate([np.full(len(s.t_ns), k, dtype=np.int64) for k, s in enumerate(streams)])
    index = np.concatenate([np.arange(len(s.t_ns), dtype=np.int64) for s in streams])
    order = np.lexsort((index, which, stamps))
    return which[order], index[order], stamps[order]


def write_flight(
    flight: FlightData,
    path: str | os.PathLike[str],
    storage: str = "mcap",
    compress: bool = False,
    *,
    topics: TopicNames | None = None,
    imu_frame: str = "imu",
    mag_frame: str = "tam",
    sun_frame: str = "sun_sensor",
    gps_frame: str = "gps",
    overwrite: bool = False,
    **topic_names: str,
) -> Path:
    """Write a flight as a bag with the INTERFACES.md input (and truth) topics.

    The messages are those of :func:`encode_flight` (see there for their content); each one's
    bag log time is its header stamp, and they are written in stamp order across topics
    (:func:`merge_order`: ties by topic order imu, mag, sun, gps, truth, then sample order).
    ``flight.meta`` goes to the bag's ``custom_data`` (key ``rocket_ads.meta``, JSON).  Topics
    are stored with a leading slash (as ``ros2 bag record`` stores them).

    Args:
        flight: the flight to write.
        path: the bag folder to create (atomically, see :class:`BagWriter`).
        storage: ``"mcap"`` or ``"sqlite3"``.
        compress: zstd compression.
        topics: topic names; alternatively keyword overrides such as ``imu="my/imu"``
            (field names of :class:`TopicNames`).
        imu_frame, mag_frame, sun_frame, gps_frame: ``header.frame_id`` values.
        overwrite: replace an existing bag.

    Returns:
        The bag path.

    Raises:
        BagError: the bag cannot be written (nothing is left at ``path`` then).
    """
    try:
        streams = encode_flight(
            flight, topics=_topic_names(topics, topic_names), imu_frame=imu_frame,
            mag_frame=mag_frame, sun_frame=sun_frame, gps_frame=gps_frame,
        )  # fmt: skip
    except BagError as exc:
        raise BagError(f"bag {path}: {exc}") from exc
    which, index, stamps = merge_order(streams)

    with BagWriter(path, storage=storage, compress=compress, overwrite=overwrite) as w:
        for topic, msgtype, _, _ in streams:
            w.add_topic(_abs(topic), msgtype)
        w.set_metadata(_META_KEY, json.dumps(dict(flight.meta), default=_json_default))
        tops = [_abs(s.topic) for s in streams]
        raws_by = [s.raws for s in streams]
        for k, i, t in zip(which.tolist(), index.tolist(), stamps.tolist()):
            w.write_raw(tops[k], t, raws_by[k][i])
    return Path(path)


def _topic_names(topics: TopicNames | None, overrides: Mapping[str, str]) -> TopicNames:
    names = topics or TopicNames()
    if overrides:
        bad = set(overrides) - set(TopicNames.__dataclass_fields__)
        if bad:
            raise TypeError(f"unknown topic keyword(s) {sorted(bad)}")
        names = TopicNames(**{**names.__dict__, **overrides})
    return names


def _backsteps(t_ns: I64) -> int:
    return int(np.count_nonzero(np.diff(t_ns) < 0)) if len(t_ns) > 1 else 0


def read_flight(
    path: str | os.PathLike[str],
    *,
    topics: TopicNames | None = None,
    required: Collection[str] = ("imu", "mag", "sun"),
    log_times: dict[str, I64] | None = None,
    undecodable: list[tuple[str, int, int, str]] | None = None,
    **topic_names: str,
) -> FlightData:
    """Read a bag with the INTERFACES.md topics into a :class:`FlightData`.

    Values come from the messages (header stamps, tesla converted to nT); the bag's log times
    and the ordering across topics are not used.  Optional topics that are absent give empty
    arrays; the truth is read when ``truth/attitude`` is present.

    Args:
        path: bag folder (MCAP or SQLite3) or storage file.
        topics: topic names; or keyword overrides (``imu="..."``, ...) as in
            :func:`write_flight`.
        required: which of ``imu, mag, sun, gps`` must be present.
        log_times: if given (a dict), filled with the bag log times of the kept messages of
            each present topic (keys ``imu, mag, sun, gps``): the arrival order.
        undecodable: if given (a list), messages of ``imu, mag, sun, gps`` that do not decode
            are left out and listed there as ``(topic, index, log time, reason)`` instead of
            raising.

    Returns:
        The flight; ``meta`` holds the writer's ``rocket_ads.meta`` (if any), ``source_bag``,
        and ``stamp_backsteps`` (per topic, count of stamps going backwards in storage order);
        ``gyro_variance`` is the diagonal of the first decodable IMU message's
        ``angular_velocity_covariance`` (``None`` when it is zero or marked absent).

    Raises:
        BagError: unreadable/truncated bag, missing required topic, wrong message type,
            truth topics with different stamps, malformed calibration JSON.
    """
    names = _topic_names(topics, topic_names)
    with open_reader(path) as r:
        for key in required:
            if key not in ("imu", "mag", "sun", "gps"):
                raise ValueError(f"unknown required topic key {key!r}")
            r.require(getattr(names, key), MSGTYPES[key], GPS_HINT if key == "gps" else "")

        want = {
            "imu": (names.imu, "imu"),
            "mag": (names.mag, "mag"),
            "sun": (names.sun, "sun"),
            "gps": (names.gps, "gps"),
            "tq": (names.truth_attitude, "quaternion"),
            "tw": (names.truth_rate, "vector3"),
        }
        have_q = r.find_topic(names.truth_attitude) is not None
        have_w = r.find_topic(names.truth_rate) is not None
        present = {k: v for k, v in want.items() if r.find_topic(v[0]) is not None}
        for topic, kind in present.values():
            r.require(topic, MSGTYPES[kind])
        cal_info = r.find_topic(names.truth_calibration)
        if cal_info is not None:
            r.require(cal_info.name, MSGTYPES["string"])
        buckets = r.collect_raw(
            [r.require(t).name for t, _ in present.values()] + ([cal_info.name] if cal_info else [])
        )
        got = {}
        for key, (topic, kind) in present.items():
            info = r.require(topic)
            logs, raws = buckets[info.name]
            tolerant = undecodable if key in ("imu", "mag", "sun", "gps") else None
            n_bad = 0 if tolerant is None else len(tolerant)
            no_fix: list[int] = []
            got[topic] = r._decode(info, kind, logs, raws, tolerant, no_fix)
            if log_times is not None and key in ("imu", "mag", "sun", "gps"):
                lt = np.asarray(logs, dtype=np.int64)
                drop = no_fix if tolerant is None else [b[1] for b in tolerant[n_bad:]]
                if drop:
                    lt = np.delete(lt, drop)
                log_times[key] = lt

        def opt(key: str, width: int) -> tuple[I64, F64]:
            if key not in present:
                shape = (0,) if width == 0 else (0, width)
                return np.empty(0, dtype=np.int64), np.empty(shape)
            return got[present[key][0]]

        g_t, g = opt("imu", 3)
        gyro_var = None
        if "imu" in present:
            info = r.require(present["imu"][0])
            gyro_var = _declared_gyro_variance(r, info, *buckets[info.name])
        m_t, m = opt("mag", 3)
        s_t, s = opt("sun", 0)
        p_t, p = opt("gps", 3)

        truth: Truth | None = None
        if have_q:
            q_t, q = opt("tq", 4)
            w_t, w = opt("tw", 3)
            if not have_w:  # a reference attitude without rates: the rate is unknown (NaN)
                w_t, w = q_t, np.full((q_t.size, 3), np.nan)
            if not np.array_equal(q_t, w_t):
                raise BagError(
                    f"bag {r.path}: truth topics {names.truth_attitude!r} and "
                    f"{names.truth_rate!r} have different stamps"
                )
            cal = _read_calibration(r, cal_info, buckets.get(cal_info.name) if cal_info else None)
            truth = Truth(t_ns=q_t, q=q, w=w, calibration=cal)

        meta: dict[str, object] = {}
        text = r.custom_data.get(_META_KEY)
        if text:
            try:
                loaded = json.loads(text)
                if isinstance(loaded, dict):
                    meta.update(loaded)
            except json.JSONDecodeError:
                pass
        meta["source_bag"] = str(Path(path))
        meta["stamp_backsteps"] = {
            "imu": _backsteps(g_t),
            "mag": _backsteps(m_t),
            "sun": _backsteps(s_t),
            "gps": _backsteps(p_t),
        }

    return FlightData(
        gyro_t_ns=g_t,
        gyro=g,
        mag_t_ns=m_t,
        mag=m,
        sun_t_ns=s_t,
        sun=s,
        pos_t_ns=p_t,
        lat_deg=p[:, 0].copy(),
        lon_deg=p[:, 1].copy(),
        alt_m=p[:, 2].copy(),
        truth=truth,
        meta=meta,
        gyro_variance=gyro_var,
    )


def _read_calibration(
    r: BagReader, info: TopicInfo | None, bucket: tuple[list[int], list[bytes]] | None
) -> F64:
    """The 26 truth calibration values (state order) from the JSON String topic, NaN if absent."""
    if info is None or bucket is None or not bucket[0]:
        return np.full(N_CAL, np.nan)
    t, raw = bucket[0][0], bucket[1][0]
    msg = r.deserialize(raw, info.msgtype, info.name, t)
    where = f"bag {r.path}: topic {info.name!r} at log time {t} ns"
    try:
        obj = json.loads(msg.data)
        names, values, units = list(obj["names"]), list(obj["values"]), list(obj["units"])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise BagError(f"{where}: malformed calibration JSON ({exc})") from exc
    if not (len(names) == len(values) == len(units)):
        raise BagError(f"{where}: names/values/units lengths differ")
    table = dict(zip(names, zip(values, units)))
    missing = [n for n in CAL_NAMES if n not in table]
    if missing:
        raise BagError(f"{where}: calibration lacks {missing}")
    out = np.empty(N_CAL)
    for k, (n, unit) in enumerate(zip(CAL_NAMES, CAL_UNITS)):
        v, u = table[n]
        if u != unit:
            raise BagError(f"{where}: {n} in {u!r}, expected {unit!r}")
        try:
            out[k] = float(v)
        except (TypeError, ValueError) as exc:
            raise BagError(f"{where}: {n} = {v!r} is not a number") from exc
        if math.isinf(out[k]):
            raise BagError(f"{where}: {n} is infinite")
    return out


# --------------------------------------------------------------------------------------------
# Fast MCAP writing and record parsing (the state record, the solution bag, recovery)
# --------------------------------------------------------------------------------------------

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_REC_HEAD = struct.Struct("<BQ")
_MSG_IDS = struct.Struct("<HIQ")
_CHUNK_LIMIT = 1 << 20  # rosbags closes a chunk once it holds more than this


class FastMcapWrite:
    """Byte-identical, allocation-free stand-in for ``rosbags`` ``Writer.write`` on MCAP.

    ``rosbags``' MCAP writer builds every message record in a fresh ``BytesIO`` with five small
    writes (~20 us per message); this writes the same 31-byte record header with one
    ``struct.pack`` and updates the same bookkeeping (chunk message index, time bounds, channel
    statistics, the writer's counts and time span), closing the chunk at the same size -- the
    file is byte for byte what ``Writer.write`` would produce (tested).  Only for uncompressed or
    chunk-compressed MCAP storage of the ``rosbags`` version it was written for:
    :meth:`of` returns ``None`` otherwise, and callers then use ``Writer.write``.

    Args:
        writer: an open ``rosbags.rosbag2.Writer``.
    """

    def __init__(self, writer: Any) -> None:
        self._w = writer
        self._st = writer.storage
        self._counts = writer.counts

    @staticmethod
    def of(writer: Any) -> FastMcapWrite | None:
        """The fast writer for ``writer``, or ``None`` when the fast path does not apply."""
        try:
            from rosbags.rosbag2.enums import CompressionMode
            from rosbags.rosbag2.storage_mcap import McapWriter
        except ImportError:  # pragma: no cover - other rosbags layout
            return None
        st = getattr(writer, "storage", None)
        if type(st) is not McapWriter or getattr(writer, "compression_mode", None) not in (
            CompressionMode.NONE,
            CompressionMode.STORAGE,
        ):
            return None
        chunk = getattr(st, "chunk", None)
        need = ("bio", "msgs", "message_start_time", "message_end_time")
        if chunk is None or not all(hasattr(chunk, a) for a in need):
            return None  # pragma: no cover - other rosbags layout
        if not all(hasattr(st, a) for a in ("channel_stats", "close_chunk", "message_end_time")):
            return None  # pragma: no cover
        if not all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp")):
            return None  # pragma: no cover
        return FastMcapWrite(writer)

    def write(self, conn: Any, t_ns: int, data: Any) -> None:
        """Write one message (``data``: bytes-like) on ``conn`` at log time ``t_ns``."""
        st = self._st
        ch = st.chunk
        bio = ch.bio
        cid = conn.id
        if t_ns < st.message_start_time:
            st.message_start_time = t_ns
        if t_ns > st.message_end_time:
            st.message_end_time = t_ns
        st.channel_stats[cid] += 1
        if t_ns < ch.message_start_time:
            ch.message_start_time = t_ns
        if t_ns > ch.message_end_time:
            ch.message_end_time = t_ns
        ch.msgs[cid].append((t_ns, bio.tell()))
        bio.write(_MSG_HEAD.pack(5, 22 + len(data), cid, 0, t_ns, t_ns))
        bio.write(data)
        if bio.tell() > _CHUNK_LIMIT:
            st.close_chunk()
        self._counts[cid] += 1
        w = self._w
        if t_ns < w.min_timestamp:
            w.min_timestamp = t_ns
        if t_ns > w.max_timestamp:
            w.max_timestamp = t_ns


def _mcap_records(data: bytes, start: int) -> Any:
    """Yield ``(op, body)`` of complete top-level MCAP records from ``start``."""
    pos, n = start, len(data)
    while pos + 9 <= n:
        op = data[pos]
        (ln,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + ln
        if end > n:
            yield op, data[pos + 9 : n], False  # truncated record (partial body)
            return
        yield op, data[pos + 9 : end], True
        pos = end


def _parse_inner(
    body: bytes,
    schemas: dict[int, tuple[str, str, str]],
    channels: dict[int, tuple[int, str]],
    msgs: list[tuple[int, int, bytes]],
) -> None:
    """Parse schema / channel / message records (a chunk's content or top-level ones)."""
    for op, rec, complete in _mcap_records(body, 0):
        if not complete:
            return
        _one_record(op, rec, schemas, channels, msgs)


def _read_str(b: bytes | memoryview, p: int) -> tuple[str, int]:
    (ln,) = struct.unpack_from("<I", b, p)
    return bytes(b[p + 4 : p + 4 + ln]).decode("utf-8"), p + 4 + ln


def _one_record(
    op: int,
    rec: bytes,
    schemas: dict[int, tuple[str, str, str]],
    channels: dict[int, tuple[int, str]],
    msgs: list[tuple[int, int, bytes]],
) -> None:
    if op == 0x03:  # schema
        (sid,) = struct.unpack_from("<H", rec, 0)
        name, p = _read_str(rec, 2)
        enc, p = _read_str(rec, p)
        (ln,) = struct.unpack_from("<I", rec, p)
        schemas[sid] = (name, enc, rec[p + 4 : p + 4 + ln].decode("utf-8"))
    elif op == 0x04:  # channel
        cid, sid = struct.unpack_from("<HH", rec, 0)
        topic, _ = _read_str(rec, 4)
        channels[cid] = (sid, topic)
    elif op == 0x05:  # message
        (cid,) = struct.unpack_from("<H", rec, 0)
        (log_t,) = struct.unpack_from("<Q", rec, 6)
        msgs.append((cid, int(log_t), rec[22:]))


def _mcap_storage_file(path: Path) -> Path | None:
    """The record's single MCAP storage file per ``metadata.yaml``, or ``None`` (other storage,
    several files, unreadable metadata: the caller then reads through ``rosbags``)."""
    import yaml

    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
        info = meta["rosbag2_bagfile_information"]
        files = list(info.get("relative_file_paths") or [])
        storage = str(info.get("storage_identifier", ""))
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return None
    if storage != "mcap" or len(files) != 1:
        return None
    f = path / str(files[0])
    return f if f.is_file() else None


def _scan_records_py(
    buf: NDArray[np.uint8],
) -> tuple[Any, Any, Any, Any, Any, int]:  # pragma: no cover
    """Top-level records of an MCAP chunk's content ``buf``.

    Returns ``(op, body start, body end, channel id, log time, status)`` per record (the last
    two only meaningful for message records, opcode 5); ``status`` is 0, or 1 when the last
    record is truncated.
    """
    n = buf.shape[0]
    cap = n // 9 + 1
    ops = np.empty(cap, np.uint8)
    starts = np.empty(cap, np.int64)
    ends = np.empty(cap, np.int64)
    cids = np.zeros(cap, np.int64)
    logs = np.zeros(cap, np.int64)
    pos = np.int64(0)
    k = 0
    status = 0
    while pos + 9 <= n:
        ln = np.int64(0)
        for i in range(8):
            ln |= np.int64(buf[pos + 1 + i]) << (8 * i)
        b = pos + 9
        e = b + ln
        if ln < 0 or e > n:
            status = 1
            break
        ops[k] = buf[pos]
        starts[k] = b
        ends[k] = e
        if buf[pos] == 5 and ln >= 22:
            cids[k] = np.int64(buf[b]) | (np.int64(buf[b + 1]) << 8)
            t = np.int64(0)
            for i in range(8):
                t |= np.int64(buf[b + 6 + i]) << (8 * i)
            logs[k] = t
        k += 1
        pos = e
    return ops[:k], starts[:k], ends[:k], cids[:k], logs[:k], status


class _Batch:
    """Messages of one topic from one chunk: log times, and the payloads as ``(start, end)``
    byte ranges of ``buf`` (MCAP fast path) or as a list of bytes (``rosbags`` path)."""

    __slots__ = ("topic", "times", "buf", "starts", "ends", "raws")

    def __init__(
        self,
        topic: str,
        times: NDArray[np.int64],
        buf: NDArray[np.uint8] | None = None,
        starts: NDArray[np.int64] | None = None,
        ends: NDArray[np.int64] | None = None,
        raws: list[bytes] | None = None,
    ) -> None:
        self.topic = topic
        self.times = times
        self.buf = buf
        self.starts = starts
        self.ends = ends
        self.raws = raws

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def payloads(self) -> list[bytes]:
        """Every payload as ``bytes``."""
        if self.raws is not None:
            return self.raws
        assert self.buf is not None and self.starts is not None and self.ends is not None
        mv = memoryview(self.buf.data)
        return [bytes(mv[a:b]) for a, b in zip(self.starts.tolist(), self.ends.tolist())]

    def fixed_rows(self, size: int) -> NDArray[np.uint8] | None:
        """The payloads as a ``(k, size)`` array when they all have ``size`` bytes, else None."""
        if self.buf is None or self.starts is None or self.ends is None:
            return None
        if not bool(np.all(self.ends - self.starts == size)):
            return None
        rows = np.empty((self.starts.shape[0], size), dtype=np.uint8)
        _gather_rows(self.buf, self.starts, rows)
        return rows


def _gather_rows_py(
    buf: NDArray[np.uint8], starts: I64, rows: NDArray[np.uint8]
) -> None:  # pragma: no cover
    """``rows[k] = buf[starts[k] : starts[k] + rows.shape[1]]``."""
    size = rows.shape[1]
    for k in range(starts.shape[0]):
        a = starts[k]
        rows[k, :] = buf[a : a + size]


def _chunk_batches(
    buf: NDArray[np.uint8], channels: dict[int, str], keep: set[str], where: str
) -> list[_Batch]:
    """The messages of one chunk's content, grouped by topic (file order within a topic)."""
    ops, starts, ends, cids, logs, status = _scan_records(buf)
    if status:
        raise BagError(f"{where}: truncated record inside a chunk")
    for k in np.flatnonzero(ops == 0x04).tolist():  # channels (rosbags writes them in chunks)
        b = int(starts[k])
        mv = memoryview(buf.data)
        (cid,) = struct.unpack_from("<H", mv, b)
        channels[cid] = _read_str(mv, b + 4)[0]
    msg = ops == 0x05
    if not msg.any():
        return []
    if np.any(ends[msg] - starts[msg] < 22):
        raise BagError(f"{where}: malformed message record")
    out = []
    for cid in np.unique(cids[msg]).tolist():
        topic = channels.get(cid)
        if topic is None:
            raise BagError(f"{where}: message on unknown channel {cid}")
        if topic not in keep:
            continue
        sel = msg & (cids == cid)
        out.append(_Batch(topic, logs[sel], buf, starts[sel] + 22, ends[sel]))
    return out


def _mcap_batches(sfile: Path, keep: set[str], where: str) -> Any:
    """Yield the :class:`_Batch` es of every chunk of an MCAP file, in file order.

    Streams: one chunk (~1 MB) in memory at a time.  Chunk CRCs are checked when present;
    compressed chunks are decompressed with ``rosbags``' decompressors.
    """
    import zlib

    channels: dict[int, str] = {}
    with open(sfile, "rb") as fh:
        if fh.read(8) != _MCAP_MAGIC:
            raise BagError(f"{where}: {sfile.name} is not an MCAP file")
        while True:
            hdr = fh.read(9)
            if len(hdr) < 9:
                raise BagError(f"{where}: {sfile.name} ends without an MCAP footer")
            op, ln = _REC_HEAD.unpack(hdr)
            if op == 0x06:  # chunk
                body = fh.read(ln)
                if len(body) != ln:
                    raise BagError(f"{where}: {sfile.name}: truncated chunk")
                (usize,) = struct.unpack_from("<Q", body, 16)
                (crc,) = struct.unpack_from("<I", body, 24)
                comp, p = _read_str(body, 28)
                (size,) = struct.unpack_from("<Q", body, p)
                inner: bytes | memoryview = memoryview(body)[p + 8 : p + 8 + size]
                if comp:
                    from rosbags.rosbag2.storage_mcap import decompress

                    try:
                        inner = decompress(bytes(inner), comp, usize, crc)
                    except Exception as exc:  # noqa: BLE001
                        raise BagError(f"{where}: {sfile.name}: bad chunk ({exc})") from exc
                elif crc and zlib.crc32(inner) != crc:
                    raise BagError(f"{where}: {sfile.name}: chunk checksum mismatch")
                buf = np.frombuffer(inner, dtype=np.uint8)
                yield from _chunk_batches(buf, channels, keep, where)
            elif op in (0x04, 0x05):  # channel / message outside a chunk
                body = fh.read(ln)
                rec = np.frombuffer(_REC_HEAD.pack(op, ln) + body, dtype=np.uint8)
                yield from _chunk_batches(rec, channels, keep, where)
            elif op in (0x02, 0x0F):  # footer / data end
                return
            else:
                fh.seek(ln, 1)


def _lazy_njit(name: str) -> Callable[..., Any]:
    """``numba.njit(cache=True)`` of the module function ``name``, compiled on first call.

    Importing this module then does not import numba (~0.4 s) for the many callers that never
    parse MCAP files themselves.
    """
    compiled: list[Any] = []

    def call(*args: Any) -> Any:
        if not compiled:
            import numba

            compiled.append(numba.njit(cache=True)(globals()[name]))
        return compiled[0](*args)

    call.__name__ = call.__qualname__ = name.removesuffix("_py")
    return call


_scan_records = _lazy_njit("_scan_records_py")
_gather_rows = _lazy_njit("_gather_rows_py")


# --------------------------------------------------------------------------------------------
# Fast MCAP reading of input bags (same messages, order and errors as rosbags)
# --------------------------------------------------------------------------------------------


class _FastUnavailable(Exception):
    """The fast MCAP reader met something it does not handle; ``rosbags`` takes over."""


class _RawBatch(NamedTuple):
    """Consecutive raw messages in storage order (see :meth:`BagReader.raw_batches`).

    Attributes:
        infos: the distinct topics of the batch.
        which: per message, its index in ``infos`` (``None``: every message is ``infos[0]``).
        times: log times [ns].
        raws: serialized CDR messages.
    """

    infos: list[TopicInfo]
    which: I64 | None
    times: list[int]
    raws: list[bytes]


class _McapPlan(NamedTuple):
    """What the fast reader reads from one MCAP storage file: the chunks ``rosbags`` would
    read (from the file's chunk index), and the channel id -> topic mapping."""

    path: Path
    chunks: list[Any]
    channels: dict[int, int]  # channel id -> index into the plan's topic list
    ordered: bool  # chunks in file order without overlap in time: stream chunk by chunk


def _mcap_fast_plan(
    reader: Any, conns: list[Any], topics: Mapping[str, TopicInfo]
) -> tuple[list[TopicInfo], list[_McapPlan]] | None:
    """The fast read plan for ``conns`` of an open ``rosbags`` reader, or ``None``.

    ``None`` (``rosbags`` reads) unless the bag is MCAP without file/message compression,
    every storage file has a chunk index, and the ``rosbags`` internals are the expected ones.
    The chunk and connection selection replicates ``rosbags`` 0.11 (``DirectoryReader`` /
    ``McapReader.messages``), so the same messages are read.
    """
    try:
        from rosbags.rosbag2.reader import DirectoryReader
        from rosbags.rosbag2.storage_mcap import McapReader
    except ImportError:  # pragma: no cover - other rosbags layout
        return None
    top = getattr(reader, "storage", None)
    if isinstance(top, DirectoryReader):
        if getattr(top.metadata, "compression_mode", None):
            return None
        storages = list(top.storages)
    elif isinstance(top, McapReader):
        storages = [top]
    else:
        return None
    infos: list[TopicInfo] = []
    index: dict[str, int] = {}
    plans: list[_McapPlan] = []
    for st in storages:
        if type(st) is not McapReader or not all(
            hasattr(st, a) for a in ("chunks", "connections", "path")
        ):
            return None
        if top is st:
            connmap = {c.id: c for c in conns}
        else:
            connmap = {
                x.id: conn
                for x in st.connections
                if (
                    conn := next(
                        (
                            y
                            for y in conns
                            if y.topic == x.topic
                            and y.msgtype == x.msgtype
                            and y.ext == x.ext
                            and (not x.digest or not y.digest or y.digest == x.digest)
                        ),
                        None,
                    )
                )
                is not None
            }
        if not connmap:
            continue
        if not st.chunks:
            return None  # unindexed file: rosbags scans it (and checks the order)
        channels: dict[int, int] = {}
        for cid, conn in connmap.items():
            if conn.topic not in index:
                index[conn.topic] = len(infos)
                infos.append(topics[conn.topic])
            channels[cid] = index[conn.topic]
        chunks = [c for c in st.chunks if any(c.channel_count.get(cid, 0) for cid in channels)]
        offsets = [c.chunk_start_offset for c in chunks]
        if len(set(offsets)) != len(offsets):
            return None
        ordered = all(
            a.chunk_start_offset < b.chunk_start_offset
            and a.message_end_time <= b.message_start_time
            for a, b in zip(chunks, chunks[1:])
        )
        plans.append(_McapPlan(Path(str(st.path)), chunks, channels, ordered))
    return infos, plans


def _read_chunk(fh: Any, chunk: Any) -> NDArray[np.uint8]:
    """A chunk's decompressed content, read as ``rosbags`` reads it (offsets from the index);
    :class:`_FastUnavailable` on any problem (``rosbags`` then reports it)."""
    from rosbags.rosbag2.storage_mcap import decompress

    comp = str(chunk.compression)
    head = 9 + 40 + len(comp)
    fh.seek(int(chunk.chunk_start_offset))
    data = fh.read(head + int(chunk.compressed_size))
    if len(data) != head + int(chunk.compressed_size):
        raise _FastUnavailable("truncated chunk")
    (crc,) = struct.unpack_from("<I", data, 9 + 24)
    try:
        inner = decompress(data[head:], comp, int(chunk.uncompressed_size), crc)
    except Exception as exc:  # noqa: BLE001 - bad size, checksum, compression
        raise _FastUnavailable(str(exc)) from exc
    return np.frombuffer(inner, dtype=np.uint8)


def _chunk_messages(
    buf: NDArray[np.uint8], chunk: Any, channels: Mapping[int, int]
) -> tuple[I64, I64, I64, I64]:
    """The selected messages of one chunk's content, in ``rosbags`` order (stable by log time).

    Returns:
        ``(topic index, log time, payload start, payload end)`` per message.

    Raises:
        _FastUnavailable: a record ``rosbags`` would not parse the same way.
    """
    ops, starts, ends, cids, logs, status = _scan_records(buf)
    n = buf.shape[0]
    if status or (n and (ends.size == 0 or int(ends[-1]) != n)):
        raise _FastUnavailable("truncated record")
    msg = ops == 0x05
    if np.any(ends[msg] - starts[msg] < 22) or np.any(logs[msg] < 0):
        raise _FastUnavailable("malformed message record")
    lo, hi = int(chunk.message_start_time), int(chunk.message_end_time) + 1
    keep = np.zeros(cids.shape[0], dtype=np.int64) - 1
    for cid, k in channels.items():
        keep[msg & (cids == cid)] = k
    sel = np.flatnonzero((keep >= 0) & (logs >= lo) & (logs < hi))
    sel = sel[np.argsort(logs[sel], kind="stable")]
    return keep[sel], logs[sel], starts[sel] + 22, ends[sel]


def _mcap_fast_batches(infos: list[TopicInfo], plans: list[_McapPlan]) -> Iterator[_RawBatch]:
    """The planned messages in ``rosbags`` order, one batch per chunk (or per file when its
    chunks overlap in time and have to be merged)."""
    for plan in plans:
        with open(plan.path, "rb") as fh:
            if plan.ordered:
                for chunk in plan.chunks:
                    buf = _read_chunk(fh, chunk)
                    which, logs, a, b = _chunk_messages(buf, chunk, plan.channels)
                    yield _batch(infos, which, logs, [buf], np.zeros_like(a), a, b)
                continue
            parts = []
            for j, chunk in enumerate(plan.chunks):
                buf = _read_chunk(fh, chunk)
                parts.append((j, buf, *_chunk_messages(buf, chunk, plan.channels)))
        if not parts:
            continue
        # heapq.merge of the per-chunk streams: by log time, then chunk offset (file order)
        which = np.concatenate([p[2] for p in parts])
        logs = np.concatenate([p[3] for p in parts])
        a = np.concatenate([p[4] for p in parts])
        b = np.concatenate([p[5] for p in parts])
        src = np.concatenate([np.full(p[2].shape[0], p[0], np.int64) for p in parts])
        offs = np.array([int(c.chunk_start_offset) for c in plan.chunks], dtype=np.int64)
        pos = np.arange(which.shape[0])
        order = np.lexsort((pos, offs[src], logs))
        yield _batch(
            infos, which[order], logs[order], [p[1] for p in parts], src[order], a[order],
            b[order],
        )  # fmt: skip


def _batch(
    infos: list[TopicInfo],
    which: I64,
    logs: I64,
    bufs: list[NDArray[np.uint8]],
    src: I64,
    a: I64,
    b: I64,
) -> _RawBatch:
    views = [memoryview(x.data) for x in bufs]
    if len(views) == 1:
        mv = views[0]
        raws = [bytes(mv[i:j]) for i, j in zip(a.tolist(), b.tolist())]
    else:
        raws = [bytes(views[s][i:j]) for s, i, j in zip(src.tolist(), a.tolist(), b.tolist())]
    return _RawBatch(infos, which, logs.tolist(), raws)
