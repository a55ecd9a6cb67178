"""The estimator's state record: a rosbag2 bag the smoother reads (write, read, recover).

Topics (stored with a leading ``/``, log time = ``header.stamp`` or the sample's stamp):

==========================  =================================  ===============================
``ads/record/step``         ``rocket_ads/msg/FilterStep``      every filter step
``ads/record/innovation``   ``rocket_ads/msg/Innovation``      every TAM / DSS measurement
``ads/record/meta``         ``std_msgs/msg/String`` (JSON)     ``kind`` = ``open`` (at the
                                                               start: config incl. ``qc``,
                                                               ``active``, ``T0``, ``e0``;
                                                               inputs), ``started`` (the
                                                               accepted start), ``end``
                                                               (counts, rejections, status)
``ads/filtered/odometry``   ``nav_msgs/msg/Odometry``          as published by the node
``ads/calibration``         ``rocket_ads/msg/Calibration``     as published (typed here)
pass-through                the input types                    ``truth/attitude``,
                                                               ``truth/rate``,
                                                               ``truth/calibration``,
                                                               ``gps/fix`` when present
==========================  =================================  ===============================

The message definitions (custom ones included) are embedded, so the record decodes with a
plain ``rosbags`` ``AnyReader`` that has never seen this package.

Durability
----------
:class:`RecordWriter` writes **in place** (not via a temporary folder: an interrupted run
must leave what it wrote) and streams to disk: the MCAP writer's pending chunk is closed and
the file flushed to the OS every ``flush_steps`` steps or ``flush_s`` seconds (defaults 256
steps / 0.5 s; a chunk holds ~1.1 MB of steps at most), SQLite3 storage is committed at the
same points.  Exceptions, SIGINT and SIGTERM close the writer normally (the node and
:func:`rocket_ads.pipeline.estimate` do this; the ``end`` meta then says ``complete: false``
and why): the bag is complete and readable up to the last step written.  After a SIGKILL or
power loss the MCAP file has no summary/footer and the folder no ``metadata.yaml``; rosbags
cannot open that.  :func:`recover` (called by :func:`read_record` automatically) rebuilds the
bag from the file's records up to the last complete message -- with uncompressed chunks (the
default) even inside the last, unfinished chunk -- so at most the steps of the MCAP writer's
in-memory chunk are lost (those since the last flush).  For SQLite3 ``recover`` writes the
``metadata.yaml`` from the committed rows (SQLite's journal keeps the database consistent).

Size: a FilterStep is 4,981 bytes (4,944 of them the 618 float64s; ``P+`` as its upper
triangle, the field-offset sensitivity ``D+`` 87); with the innovations (149 B per TAM, 69 B
per DSS reading) and MCAP record/index overhead a 200 Hz flight with shared TAM stamps records
~5.2 kB per step (see :data:`STEP_BYTES`).  A record written before ``sens_plus`` existed
(4,285-byte steps, ``STEP_BYTES_V1``) is read too, in blocks like the current one (or through
its own embedded definition where a step is not in the standard layout), ``sens_plus`` NaN.

Writing speed: steps and innovations are serialised in blocks (:func:`encode_steps`,
:func:`encode_innovations`, byte-identical to ``rosbags``' serializer) and written with
:class:`rocket_ads.bag_io.FastMcapWrite` (byte-identical to ``rosbags``' ``Writer.write``,
~10x cheaper per message).

Reading
-------
:func:`read_record` returns a :class:`RecordResult` with the :class:`mekf.FilterResult` fields
the smoother needs.  It streams: a single-file MCAP record is parsed chunk by chunk (a numba
scan of each ~1 MB chunk; CRCs checked when present) and the steps are decoded block by block
straight into preallocated arrays, so the peak is the decoded arrays (``P_plus`` 1.75 GB for a
260,000-step flight) plus one chunk -- the raw messages are never all held (other storage goes
through ``rosbags``, message by message, into the same arrays).

``phi_top``, ``q_top`` and ``q_diag`` are not stored: they are rebuilt from ``(w_hat, gyro
regressor, dt to the next step, qc)`` with the filter's own per-step kernel
:func:`discretization.discretize_1` (bit-identical to the filter's values; the vectorised
:func:`discretization.discretize` agrees to ~1e-16 relative but not bitwise).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from rocket_ads.bag_io import (
    BagError,
    BagReader,
    FastMcapWrite,
    _Batch,
    _mcap_batches,
    _mcap_records,
    _mcap_storage_file,
    _one_record,
    _parse_inner,
    _read_str,
    split_stamp,
    typestore,
)
from rocket_ads.estimation.discretization import discretize_1
from rocket_ads.estimation.mekf import (
    RESET_VAR,
    FilterConfig,
    InitAttempt,
    StepArrays,
    hold_noise_scale,
)
from rocket_ads.estimation.state import N_CAL, N_STATE
from rocket_ads.interrupts import deferred_interrupts
from rocket_ads.sensors.gyro import hold_change_density

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

__all__ = [
    "RecordWriter",
    "RecordResult",
    "read_record",
    "recover",
    "config_to_dict",
    "config_from_dict",
    "encode_steps",
    "decode_steps",
    "rebuild_transitions",
    "TOPIC_STEP",
    "TOPIC_INNOVATION",
    "TOPIC_META",
    "TOPIC_GYRO_REG",
    "TOPIC_PRE_GYRO",
    "TOPIC_ODOMETRY",
    "TOPIC_CALIBRATION",
    "STEP_MSGTYPE",
    "INNOVATION_MSGTYPE",
    "CALIBRATION_MSGTYPE",
    "STEP_BYTES",
]

TOPIC_STEP = "/ads/record/step"
TOPIC_INNOVATION = "/ads/record/innovation"
TOPIC_META = "/ads/record/meta"
#: the Gamma_g regressor of each step when it is not rebuildable from the step's raw gyro
#: (``gyro_regressor: smoothed``): one geometry_msgs/Vector3Stamped per step, its stamp
TOPIC_GYRO_REG = "/ads/record/gyro_regressor"
#: the accepted gyro samples before the first step (the held rates -- the raw readings unless
#: ``gyro_sample`` says otherwise or a hole was bridged -- one geometry_msgs/Vector3Stamped
#: each, written before step 0): the smoother carries the attitude back over them
TOPIC_PRE_GYRO = "/ads/record/pre_start_gyro"
VECTOR3_STAMPED_MSGTYPE = "geometry_msgs/msg/Vector3Stamped"
TOPIC_ODOMETRY = "/ads/filtered/odometry"
TOPIC_CALIBRATION = "/ads/calibration"
STEP_MSGTYPE = "rocket_ads/msg/FilterStep"
INNOVATION_MSGTYPE = "rocket_ads/msg/Innovation"
CALIBRATION_MSGTYPE = "rocket_ads/msg/Calibration"
STRING_MSGTYPE = "std_msgs/msg/String"
ODOMETRY_MSGTYPE = "nav_msgs/msg/Odometry"

_NS = 1_000_000_000
_IU = np.triu_indices(N_STATE)
# FilterStep little-endian CDR layout with frame_id "body" (offsets from the message start,
# i.e. 4 + the CDR body offset): stamp @4, frame_id @12..21, step @24, is_gyro @28,
# gyro_index @32, then 618 float64 from 36 (q_minus 4, cal_minus 26, q_plus 4, cal_plus 26,
# dx_plus 29, p_plus 435, w_hat 3, gyro 3, nis 1, sens_plus 87) and dof (uint8) @4980; 4981
# bytes.
_STEP_FRAME = "body"
_STEP_F0 = 36
_STEP_NF = 4 + 26 + 4 + 26 + 29 + 435 + 3 + 3 + 1 + 87
#: size of one FilterStep message [bytes]
STEP_BYTES = _STEP_F0 + 8 * _STEP_NF + 1
#: the same before ``sens_plus`` (531 float64s, ``dof`` @4284): records of earlier versions
_STEP_NF_V1 = _STEP_NF - 87
STEP_BYTES_V1 = _STEP_F0 + 8 * _STEP_NF_V1 + 1
_SLICES = {
    "q_minus": (0, 4),
    "cal_minus": (4, 30),
    "q_plus": (30, 34),
    "cal_plus": (34, 60),
    "dx_plus": (60, 89),
    "p_plus": (89, 524),
    "w_hat": (524, 527),
    "gyro": (527, 530),
    "nis": (530, 531),
    "sens_plus": (531, 618),
}


# ============================================================================ config <-> dict


def config_to_dict(cfg: FilterConfig) -> dict[str, Any]:
    """A :class:`FilterConfig` as a JSON-ready dict (every field, plus ``qc``)."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[f.name] = v
    out["qc"] = cfg.qc().tolist()
    return out


def config_from_dict(d: dict[str, Any]) -> FilterConfig:
    """Inverse of :func:`config_to_dict` (``qc`` is derived, so it is ignored)."""
    names = {f.name for f in fields(FilterConfig)}
    kw = {k: v for k, v in d.items() if k in names}
    if "active" in kw:
        kw["active"] = np.asarray(kw["active"], dtype=bool)
    if "T0" in kw:
        kw["T0"] = np.asarray(kw["T0"], dtype=np.float64).reshape(3, 3)
    return FilterConfig(**kw)


# ============================================================================ step codec


def _step_template() -> NDArray[np.uint8]:
    ts = typestore()
    T = ts.types
    msg = T[STEP_MSGTYPE](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=_STEP_FRAME
        ),
        step=0,
        is_gyro=False,
        gyro_index=0,
        q_minus=np.zeros(4),
        cal_minus=np.zeros(26),
        q_plus=np.zeros(4),
        cal_plus=np.zeros(26),
        dx_plus=np.zeros(29),
        p_plus=np.zeros(435),
        w_hat=np.zeros(3),
        gyro=np.zeros(3),
        nis=0.0,
        sens_plus=np.zeros(87),
        dof=0,
    )
    raw = np.frombuffer(bytes(ts.serialize_cdr(msg, STEP_MSGTYPE)), dtype=np.uint8)
    if raw.size != STEP_BYTES or raw[1] != 1:
        raise BagError(
            f"FilterStep CDR layout changed ({raw.size} bytes): update rocket_ads.record"
        )
    return raw


_TEMPLATE: NDArray[np.uint8] | None = None


def encode_steps(
    k0: int,
    t_ns: I64,
    is_gyro: B8,
    gyro_index: I64,
    floats: dict[str, F64],
    step_dof: I64,
) -> NDArray[np.uint8]:
    """CDR payloads of ``S`` FilterStep messages at once, ``(S, STEP_BYTES)`` uint8.

    Args:
        k0: step index of the first row.
        t_ns: stamps ``(S,)``; is_gyro ``(S,)``; gyro_index ``(S,)``; step_dof ``(S,)``.
        floats: ``q_minus (S,4)``, ``cal_minus (S,26)``, ``q_plus``, ``cal_plus``,
            ``dx_plus (S,29)``, ``P_plus (S,29,29)``, ``w_hat (S,3)``, ``gyro (S,3)``,
            ``step_nis (S,)``, ``sens_plus (S,29,3)`` (absent: NaN).

    Byte-identical to ``rosbags`` ``serialize_cdr`` (tested).
    """
    global _TEMPLATE
    if _TEMPLATE is None:
        _TEMPLATE = _step_template()
    n = int(t_ns.shape[0])
    out = np.tile(_TEMPLATE, (n, 1))
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), _NS)
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 24:28] = (np.arange(n, dtype=np.int64) + k0).astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 28] = np.asarray(is_gyro, dtype=np.uint8)
    out[:, 32:36] = np.asarray(gyro_index, dtype="<u4").view(np.uint8).reshape(n, 4)
    d = np.empty((n, _STEP_NF), dtype="<f8")
    for name, key in (
        ("q_minus", "q_minus"),
        ("cal_minus", "cal_minus"),
        ("q_plus", "q_plus"),
        ("cal_plus", "cal_plus"),
        ("dx_plus", "dx_plus"),
        ("w_hat", "w_hat"),
        ("gyro", "gyro"),
    ):
        a, b = _SLICES[name]
        d[:, a:b] = floats[key]
    a, b = _SLICES["p_plus"]
    d[:, a:b] = np.asarray(floats["P_plus"])[:, _IU[0], _IU[1]]
    d[:, 530] = floats["step_nis"]
    a, b = _SLICES["sens_plus"]
    sens = floats.get("sens_plus")
    d[:, a:b] = np.nan if sens is None else np.asarray(sens).reshape(n, 3 * N_STATE)
    out[:, _STEP_F0 : _STEP_F0 + 8 * _STEP_NF] = d.view(np.uint8).reshape(n, 8 * _STEP_NF)
    out[:, STEP_BYTES - 1] = np.asarray(step_dof, dtype=np.uint8)
    return out


_STEP_SHAPES: dict[str, tuple[tuple[int, ...], Any]] = {
    "t_ns": ((), np.int64),
    "step": ((), np.int64),
    "is_gyro": ((), np.bool_),
    "gyro_index": ((), np.int64),
    "q_minus": ((4,), np.float64),
    "cal_minus": ((N_CAL,), np.float64),
    "q_plus": ((4,), np.float64),
    "cal_plus": ((N_CAL,), np.float64),
    "dx_plus": ((N_STATE,), np.float64),
    "P_plus": ((N_STATE, N_STATE), np.float64),
    "sens_plus": ((N_STATE, 3), np.float64),
    "w_hat": ((3,), np.float64),
    "gyro": ((3,), np.float64),
    "step_nis": ((), np.float64),
    "step_dof": ((), np.int64),
}


def _alloc_steps(n: int) -> dict[str, NDArray[Any]]:
    """Empty per-step arrays for ``n`` steps (the :func:`decode_steps` keys and shapes)."""
    return {k: np.empty((n, *shape), dtype=dt) for k, (shape, dt) in _STEP_SHAPES.items()}


def _standard_layout(buf: NDArray[np.uint8]) -> bool:
    """Whether every row of ``buf (n, STEP_BYTES)`` (or ``STEP_BYTES_V1``) is little-endian
    CDR with frame ``body``."""
    return bool(
        np.all(buf[:, 1] == 1)
        and np.all(buf[:, 12:16].copy().view("<u4")[:, 0] == len(_STEP_FRAME) + 1)
    )


def _decode_block_into(out: dict[str, NDArray[Any]], r0: int, buf: NDArray[np.uint8]) -> None:
    """Decode standard-layout FilterStep rows ``buf (n, STEP_BYTES)`` into ``out[k][r0:r0+n]``
    (rows of ``STEP_BYTES_V1``, a record from before ``sens_plus``: that one NaN).

    Writes straight into the (preallocated) destination arrays: the only temporary is the
    block's float64 part (``n x 618``).
    """
    n = buf.shape[0]
    r1 = r0 + n
    nbytes = buf.shape[1]
    nf = _STEP_NF if nbytes == STEP_BYTES else _STEP_NF_V1
    assert nbytes in (STEP_BYTES, STEP_BYTES_V1)
    sec = buf[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = buf[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    out["t_ns"][r0:r1] = sec * _NS + nsec
    out["step"][r0:r1] = buf[:, 24:28].copy().view("<u4")[:, 0]
    out["is_gyro"][r0:r1] = buf[:, 28] != 0
    out["gyro_index"][r0:r1] = buf[:, 32:36].copy().view("<u4")[:, 0]
    out["step_dof"][r0:r1] = buf[:, nbytes - 1]
    d = buf[:, _STEP_F0 : _STEP_F0 + 8 * nf].copy().view("<f8")
    out["step_nis"][r0:r1] = d[:, 530]
    for name in ("q_minus", "cal_minus", "q_plus", "cal_plus", "dx_plus", "w_hat", "gyro"):
        a, b = _SLICES[name]
        out[name][r0:r1] = d[:, a:b]
    a, b = _SLICES["sens_plus"]
    if nf == _STEP_NF:
        out["sens_plus"][r0:r1] = d[:, a:b].reshape(n, N_STATE, 3)
    else:
        out["sens_plus"][r0:r1] = np.nan
    a, b = _SLICES["p_plus"]
    _unpack_tri_into(d[:, a:b], out["P_plus"][r0:r1])


@numba.njit(cache=True)
def _unpack_tri_into(tri: F64, P: F64) -> None:  # pragma: no cover - numba
    """``P[k]`` = the symmetric matrix whose row-major upper triangle is ``tri[k]``."""
    n = P.shape[1]
    for k in range(P.shape[0]):
        m = 0
        for i in range(n):
            for j in range(i, n):
                v = tri[k, m]
                P[k, i, j] = v
                P[k, j, i] = v
                m += 1


def decode_steps(raws: list[bytes], store: Any = None) -> dict[str, NDArray[Any]]:
    """Decode FilterStep payloads (vectorised when they have the standard layout).

    Returns:
        ``{"t_ns", "step", "is_gyro", "gyro_index", "q_minus", "cal_minus", "q_plus",
        "cal_plus", "dx_plus", "P_plus" (S,29,29), "sens_plus" (S,29,3), "w_hat", "gyro",
        "step_nis", "step_dof"}``.
    """
    n = len(raws)
    size = len(raws[0]) if n else 0
    if n > 0 and size in (STEP_BYTES, STEP_BYTES_V1) and all(len(r) == size for r in raws):
        buf = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, size)
        if _standard_layout(buf):
            out = _alloc_steps(n)
            _decode_block_into(out, 0, buf)
            return out
    return _decode_steps_slow(raws, store)


class _StepSink:
    """Decodes FilterStep payloads block by block into preallocated ``(cap, ...)`` arrays.

    Memory: the arrays themselves plus one block of raw bytes (``block x STEP_BYTES``); the raw
    messages are never all held at once.
    """

    def __init__(self, cap: int, store: Any, where: str, block: int = 2048) -> None:
        self.cap = int(cap)
        self.store = store
        self.where = where
        self.out = _alloc_steps(self.cap)
        self.n = 0
        self.buf = np.empty((min(block, max(self.cap, 1)), STEP_BYTES), dtype=np.uint8)
        self.nb = 0

    def add(self, raw: bytes | memoryview) -> None:
        if self.n + self.nb >= self.cap:
            raise BagError(f"{self.where}: more steps than the bag's index lists ({self.cap})")
        if len(raw) == STEP_BYTES:
            self.buf[self.nb] = np.frombuffer(raw, dtype=np.uint8)
            self.nb += 1
            if self.nb == self.buf.shape[0]:
                self.flush()
        else:
            self.flush()
            self._slow([bytes(raw)])

    def add_rows(self, rows: NDArray[np.uint8]) -> None:
        """Add ``(k, STEP_BYTES)`` (or ``STEP_BYTES_V1``) payload rows at once."""
        k = rows.shape[0]
        if self.n + self.nb + k > self.cap:
            raise BagError(f"{self.where}: more steps than the bag's index lists ({self.cap})")
        self.flush()
        for a in range(0, k, self.buf.shape[0]):
            b = rows[a : a + self.buf.shape[0]]
            if _standard_layout(b):
                _decode_block_into(self.out, self.n, b)
                self.n += b.shape[0]
            else:
                self._slow([r.tobytes() for r in b])

    def _slow(self, raws: list[bytes]) -> None:
        dec = _decode_steps_slow(raws, self.store)
        r1 = self.n + len(raws)
        for k, v in dec.items():
            self.out[k][self.n : r1] = v
        self.n = r1

    def flush(self) -> None:
        if not self.nb:
            return
        b = self.buf[: self.nb]
        self.nb = 0
        if _standard_layout(b):
            _decode_block_into(self.out, self.n, b)
            self.n += b.shape[0]
        else:
            self._slow([r.tobytes() for r in b])

    def result(self) -> dict[str, NDArray[Any]]:
        self.flush()
        if self.n == self.cap:
            return self.out
        return {k: v[: self.n] for k, v in self.out.items()}


def _unpack_p(tri: F64) -> F64:
    n = tri.shape[0]
    P = np.empty((n, N_STATE, N_STATE))
    P[:, _IU[0], _IU[1]] = tri
    P[:, _IU[1], _IU[0]] = tri
    return P


def _decode_steps_slow(raws: list[bytes], store: Any) -> dict[str, NDArray[Any]]:
    store = typestore() if store is None else store
    cols: dict[str, list[Any]] = {
        k: []
        for k in (
            "t_ns",
            "step",
            "is_gyro",
            "gyro_index",
            "q_minus",
            "cal_minus",
            "q_plus",
            "cal_plus",
            "dx_plus",
            "p_plus",
            "w_hat",
            "gyro",
            "step_nis",
            "step_dof",
            "sens_plus",
        )
    }
    for raw in raws:
        m = store.deserialize_cdr(raw, STEP_MSGTYPE)
        cols["t_ns"].append(int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec))
        cols["step"].append(m.step)
        cols["is_gyro"].append(bool(m.is_gyro))
        cols["gyro_index"].append(m.gyro_index)
        for k in (
            "q_minus",
            "cal_minus",
            "q_plus",
            "cal_plus",
            "dx_plus",
            "p_plus",
            "w_hat",
            "gyro",
        ):
            cols[k].append(np.asarray(getattr(m, k), dtype=np.float64))
        cols["step_nis"].append(m.nis)
        cols["step_dof"].append(m.dof)
        sens = getattr(m, "sens_plus", None)  # absent in records written before it
        cols["sens_plus"].append(
            np.full(3 * N_STATE, np.nan) if sens is None else np.asarray(sens, dtype=np.float64)
        )
    n = len(raws)
    out: dict[str, NDArray[Any]] = {
        "t_ns": np.asarray(cols["t_ns"], dtype=np.int64),
        "step": np.asarray(cols["step"], dtype=np.int64),
        "is_gyro": np.asarray(cols["is_gyro"], dtype=bool),
        "gyro_index": np.asarray(cols["gyro_index"], dtype=np.int64),
        "step_nis": np.asarray(cols["step_nis"], dtype=np.float64),
        "step_dof": np.asarray(cols["step_dof"], dtype=np.int64),
    }
    widths = {
        "q_minus": 4,
        "cal_minus": 26,
        "q_plus": 4,
        "cal_plus": 26,
        "dx_plus": 29,
        "w_hat": 3,
        "gyro": 3,
    }
    for k, w in widths.items():
        out[k] = np.asarray(cols[k], dtype=np.float64).reshape(n, w)
    out["P_plus"] = _unpack_p(np.asarray(cols["p_plus"], dtype=np.float64).reshape(n, 435))
    out["sens_plus"] = np.asarray(cols["sens_plus"], dtype=np.float64).reshape(n, N_STATE, 3)
    return out


# ---------------------------------------------------------------------------- innovations
# little-endian CDR of rocket_ads/msg/Innovation with frame_id "body": stamp @4, frame_id @12,
# sensor (uint8) @21, step @24, then per sensor: total bytes, offset of nu, len(nu), offset of
# S, len(S), offset of nis, offset of used (see the offsets the template is checked against)
_INN_LAYOUT = {0: (149, 36, 3, 68, 9, 140, 148), 1: (69, 36, 1, 52, 1, 60, 68)}
_INN_TEMPLATES: dict[int, NDArray[np.uint8]] = {}


def _innovation_raw(
    store: Any, t_ns: int, sensor: int, step: int, nu: F64, S: F64, nis: float, used: bool
) -> bytes:
    T = store.types
    sec, nsec = split_stamp(t_ns)
    msg = T[INNOVATION_MSGTYPE](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="body"
        ),
        sensor=sensor,
        step=step,
        nu=np.asarray(nu, dtype=np.float64).reshape(-1),
        s=np.asarray(S, dtype=np.float64).reshape(-1),
        nis=float(nis),
        used=bool(used),
    )
    return bytes(store.serialize_cdr(msg, INNOVATION_MSGTYPE))


def _innovation_template(sensor: int) -> NDArray[np.uint8]:
    tmpl = _INN_TEMPLATES.get(sensor)
    if tmpl is None:
        size, _, n_nu, _, n_s, _, _ = _INN_LAYOUT[sensor]
        raw = _innovation_raw(typestore(), 0, sensor, 0, np.zeros(n_nu), np.zeros(n_s), 0.0, False)
        tmpl = np.frombuffer(raw, dtype=np.uint8)
        if tmpl.size != size or tmpl[1] != 1 or tmpl[12] != 5 or tmpl[21] != sensor:
            raise BagError(
                f"Innovation CDR layout changed ({tmpl.size} bytes): update rocket_ads.record"
            )
        _INN_TEMPLATES[sensor] = tmpl
    return tmpl


def encode_innovations(
    sensor: int, t_ns: I64, step: I64, nu: F64, S: F64, nis: F64, used: B8
) -> NDArray[np.uint8]:
    """CDR payloads of ``K`` Innovation messages of one sensor at once, ``(K, L)`` uint8.

    Args:
        sensor: 0 = TAM (``nu (K, 3)``, ``S (K, 3, 3)``, ``L = 149``), 1 = DSS (``nu (K,)``,
            ``S (K,)``, ``L = 69``).
        t_ns: stamps ``(K,)``; step: filter step of each ``(K,)``; nis ``(K,)``; used ``(K,)``.

    Byte-identical to ``rosbags`` ``serialize_cdr`` (tested).
    """
    size, o_nu, n_nu, o_s, n_s, o_nis, o_used = _INN_LAYOUT[sensor]
    tmpl = _innovation_template(sensor)
    k = int(np.asarray(t_ns).shape[0])
    out = np.tile(tmpl, (k, 1))
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), _NS)
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(k, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(k, 4)
    out[:, 24:28] = np.asarray(step, dtype="<u4").view(np.uint8).reshape(k, 4)
    for off, n, v in ((o_nu, n_nu, nu), (o_s, n_s, S), (o_nis, 1, nis)):
        a = np.ascontiguousarray(np.asarray(v, dtype="<f8").reshape(k, n))
        out[:, off : off + 8 * n] = a.view(np.uint8).reshape(k, 8 * n)
    out[:, o_used] = np.asarray(used, dtype=bool).astype(np.uint8)
    return out


# Vector3Stamped little-endian CDR with frame_id "body": encapsulation @0, stamp @4 (sec,
# nanosec), frame_id @12..20 ("body\0"), padding, x y z float64 @28; 52 bytes.
_V3S_BYTES = 52
_V3S_HEAD = np.frombuffer(bytes.fromhex("00010000" + "00" * 8 + "05000000626f647900"), np.uint8)


def encode_gyro_reg(t_ns: I64, reg: F64) -> NDArray[np.uint8]:
    """``TOPIC_GYRO_REG`` messages (Vector3Stamped, frame ``body``) as rows ``(n, 52)``:
    stamp ``t_ns``, vector the regressor [rad/s]."""
    t = np.asarray(t_ns, dtype=np.int64)
    n = t.size
    out = np.zeros((n, _V3S_BYTES), dtype=np.uint8)
    out[:, : _V3S_HEAD.size] = _V3S_HEAD
    out[:, 4:8] = (t // _NS).astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 8:12] = (t % _NS).astype("<u4").view(np.uint8).reshape(n, 4)
    v = np.ascontiguousarray(np.asarray(reg, dtype="<f8").reshape(n, 3))
    out[:, 28:52] = v.view(np.uint8).reshape(n, 24)
    return out


def _decode_gyro_reg(raws: list[bytes], store: Any) -> tuple[I64, F64]:
    """Stamps and vectors of ``TOPIC_GYRO_REG`` messages (the fixed layout, else rosbags)."""
    n = len(raws)
    t = np.empty(n, dtype=np.int64)
    v = np.empty((n, 3))
    if n and all(len(raw) == _V3S_BYTES for raw in raws):
        rows = np.frombuffer(b"".join(bytes(r) for r in raws), np.uint8).reshape(n, _V3S_BYTES)
        if np.all(rows[:, 12:21] == _V3S_HEAD[12:21]) and np.all(rows[:, :2] == (0, 1)):
            st = np.ascontiguousarray(rows[:, 4:12]).view("<u4").astype(np.int64)
            t[:] = st[:, 0] * _NS + st[:, 1]
            v[:] = np.ascontiguousarray(rows[:, 28:52]).view("<f8")
            return t, v
    for i, raw in enumerate(raws):  # another writer's layout: rosbags
        m = store.deserialize_cdr(raw, VECTOR3_STAMPED_MSGTYPE)
        t[i] = int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec)
        v[i] = (m.vector.x, m.vector.y, m.vector.z)
    return t, v


def _decode_innovations(raws: list[bytes], store: Any) -> dict[str, NDArray[Any]]:
    """Split innovation messages into TAM and DSS arrays (as FilterResult's tam_*/dss_*).

    Vectorised when every message has the standard layout (what :class:`RecordWriter`
    writes); otherwise message by message.
    """
    n = len(raws)
    lens = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    sel = {s: lens == _INN_LAYOUT[s][0] for s in (0, 1)}
    if not np.all(sel[0] | sel[1]):
        return _decode_innovations_slow(raws, store)
    bufs = {}
    for s in (0, 1):
        size = _INN_LAYOUT[s][0]
        b = np.frombuffer(b"".join(r for r, k in zip(raws, sel[s]) if k), dtype=np.uint8)
        b = b.reshape(-1, size)
        if not (np.all(b[:, 1] == 1) and np.all(b[:, 12] == 5) and np.all(b[:, 21] == s)):
            return _decode_innovations_slow(raws, store)
        bufs[s] = b
    out: dict[str, NDArray[Any]] = {}
    for pre, s in (("tam", 0), ("dss", 1)):
        size, o_nu, n_nu, o_s, n_s, o_nis, o_used = _INN_LAYOUT[s]
        b = bufs[s]
        k = b.shape[0]
        sec = b[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
        nsec = b[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
        out[f"{pre}_t_ns"] = sec * _NS + nsec
        out[f"{pre}_step"] = b[:, 24:28].copy().view("<u4")[:, 0].astype(np.int64)
        nu = b[:, o_nu : o_nu + 8 * n_nu].copy().view("<f8").astype(np.float64)
        S = b[:, o_s : o_s + 8 * n_s].copy().view("<f8").astype(np.float64)
        if s == 0:
            out[f"{pre}_nu"] = nu.reshape(k, 3)
            out[f"{pre}_S"] = S.reshape(k, 3, 3)
        else:
            out[f"{pre}_nu"] = nu.reshape(k)
            out[f"{pre}_S"] = S.reshape(k)
        out[f"{pre}_nis"] = b[:, o_nis : o_nis + 8].copy().view("<f8")[:, 0].astype(np.float64)
        out[f"{pre}_used"] = b[:, o_used] != 0
    return out


def _decode_innovations_slow(raws: list[bytes], store: Any) -> dict[str, NDArray[Any]]:
    """Message-by-message twin of :func:`_decode_innovations` (any layout)."""
    tam: dict[str, list[Any]] = {k: [] for k in ("t", "step", "nu", "S", "nis", "used")}
    dss: dict[str, list[Any]] = {k: [] for k in ("t", "step", "nu", "S", "nis", "used")}
    nu: Any
    S: Any
    for raw in raws:
        b = memoryview(raw)
        if len(raw) == 149 and raw[1] == 1 and raw[12] == 5 and raw[21] == 0:
            sec, nsec = struct.unpack_from("<iI", b, 4)
            step = struct.unpack_from("<I", b, 24)[0]
            vals = np.frombuffer(raw, dtype="<f8", count=3, offset=36)
            Sv = np.frombuffer(raw, dtype="<f8", count=9, offset=68)
            nis = struct.unpack_from("<d", b, 140)[0]
            used = raw[148] != 0
            dst, nu, S = tam, vals.copy(), Sv.reshape(3, 3).copy()
        elif len(raw) == 69 and raw[1] == 1 and raw[12] == 5 and raw[21] == 1:
            sec, nsec = struct.unpack_from("<iI", b, 4)
            step = struct.unpack_from("<I", b, 24)[0]
            nu_v = struct.unpack_from("<d", b, 36)[0]
            s_v = struct.unpack_from("<d", b, 52)[0]
            nis = struct.unpack_from("<d", b, 60)[0]
            used = raw[68] != 0
            dst, nu, S = dss, nu_v, s_v
        else:
            m = store.deserialize_cdr(raw, INNOVATION_MSGTYPE)
            sec, nsec = m.header.stamp.sec, m.header.stamp.nanosec
            step, nis, used = m.step, m.nis, bool(m.used)
            if m.sensor == 0:
                dst, nu, S = tam, np.asarray(m.nu).copy(), np.asarray(m.s).reshape(3, 3).copy()
            else:
                dst, nu, S = dss, float(m.nu[0]), float(m.s[0])
        dst["t"].append(int(sec) * _NS + int(nsec))
        dst["step"].append(int(step))
        dst["nu"].append(nu)
        dst["S"].append(S)
        dst["nis"].append(float(nis))
        dst["used"].append(bool(used))
    out: dict[str, NDArray[Any]] = {}
    for pre, d, w in (("tam", tam, (3,)), ("dss", dss, ())):
        k = len(d["t"])
        out[f"{pre}_t_ns"] = np.asarray(d["t"], dtype=np.int64)
        out[f"{pre}_step"] = np.asarray(d["step"], dtype=np.int64)
        out[f"{pre}_nu"] = np.asarray(d["nu"], dtype=np.float64).reshape((k,) + w)
        out[f"{pre}_S"] = np.asarray(d["S"], dtype=np.float64).reshape((k,) + w + w)
        out[f"{pre}_nis"] = np.asarray(d["nis"], dtype=np.float64)
        out[f"{pre}_used"] = np.asarray(d["used"], dtype=bool)
    return out


# ============================================================================ writer


class RecordWriter:
    """Streams a state record bag to disk (context manager; see the module docstring).

    Args:
        path: the record folder to create (must not exist unless ``overwrite``).
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        flush_steps: close the MCAP chunk / commit after this many steps ...
        flush_s: ... or this many seconds of wall time, whichever first.
        overwrite: replace an existing folder (deleted when the writer opens).

    Attributes:
        counts: messages written per topic.
        steps: FilterStep messages written.
        nbytes: payload bytes written.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        storage: str = "mcap",
        flush_steps: int = 256,
        flush_s: float = 0.5,
        overwrite: bool = False,
    ) -> None:
        if storage not in ("mcap", "sqlite3"):
            raise ValueError(f"record storage must be 'mcap' or 'sqlite3', not {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self.flush_steps = max(1, int(flush_steps))
        self.flush_s = float(flush_s)
        self.overwrite = overwrite
        self.store = typestore()
        self._w: Any = None
        self._fast: FastMcapWrite | None = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.steps = 0
        self.nbytes = 0
        self._since_flush = 0
        self._t_flush = time.monotonic()
        self.closed = False

    # -- lifecycle
    def open(self) -> RecordWriter:
        """Create the bag folder and the storage file."""
        from rosbags.rosbag2 import StoragePlugin, Writer

        if self.path.exists():
            if not self.overwrite:
                raise BagError(f"record {self.path}: exists already, not overwriting")
            shutil.rmtree(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._w = Writer(self.path, version=9, storage_plugin=plugin)
            self._w.open()
            self._fast = FastMcapWrite.of(self._w)
        except Exception as exc:  # noqa: BLE001
            raise BagError(
                f"record {self.path}: cannot create ({type(exc).__name__}: {exc})"
            ) from exc
        for topic, typ in (
            (TOPIC_META, STRING_MSGTYPE),
            (TOPIC_STEP, STEP_MSGTYPE),
            (TOPIC_INNOVATION, INNOVATION_MSGTYPE),
        ):
            self.add_topic(topic, typ)
        return self

    def __enter__(self) -> RecordWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Finish the bag (summary, ``metadata.yaml``); idempotent.  Never deletes data."""
        if self.closed or self._w is None:
            self.closed = True
            return
        self.closed = True
        try:
            with deferred_interrupts():  # the summary and metadata.yaml are written whole
                self._w.close()
        except Exception as exc:  # noqa: BLE001
            raise BagError(
                f"record {self.path}: cannot finish ({type(exc).__name__}: {exc})"
            ) from exc

    # -- topics and raw writes
    def add_topic(self, topic: str, msgtype: str) -> None:
        """Add a topic (idempotent) with its full embedded definition."""
        topic = "/" + topic.lstrip("/")
        if topic in self._conns:
            return
        if msgtype not in self.store.types:
            raise BagError(f"record {self.path}: topic {topic!r}: unknown type {msgtype}")
        self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.store)
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        """Whether ``topic`` was added."""
        return "/" + topic.lstrip("/") in self._conns

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Write serialized CDR bytes on an added topic at log time ``t_ns``."""
        topic = "/" + topic.lstrip("/")
        with deferred_interrupts():  # a message is written and counted, or not at all
            if self._fast is not None:
                self._fast.write(self._conns[topic], int(t_ns), data)
            else:
                self._w.write(self._conns[topic], int(t_ns), data)
            self.counts[topic] += 1
            self.nbytes += len(data)

    def write_msg(self, topic: str, t_ns: int, msg: Any, msgtype: str) -> None:
        """Serialize a rosbags message object and write it."""
        self.write_raw(topic, t_ns, self.store.serialize_cdr(msg, msgtype))

    def write_meta(self, t_ns: int, meta: dict[str, Any]) -> None:
        """Write one ``ads/record/meta`` JSON message (flushed at once)."""
        text = json.dumps(meta, default=_json_default, allow_nan=False)
        self.write_msg(
            TOPIC_META, t_ns, self.store.types[STRING_MSGTYPE](data=text), STRING_MSGTYPE
        )
        self.flush()

    def write_chunk(self, chunk: Any) -> None:
        """Write the steps and innovations of a :class:`streaming.StepChunk` (and, before the
        first chunk's steps, its pre-start gyro samples on ``TOPIC_PRE_GYRO``).  A signal
        meanwhile is raised after the chunk (:func:`rocket_ads.interrupts.deferred_interrupts`):
        a record kept after Ctrl-C has whole chunks, and its index agrees with its file."""
        with deferred_interrupts():
            self._write_chunk(chunk)

    def _write_chunk(self, chunk: Any) -> None:
        n = chunk.size
        write = self._fast.write if self._fast is not None else self._w.write
        pre_t = getattr(chunk, "pre_t_ns", None)
        if pre_t is not None and len(pre_t):
            self.add_topic(TOPIC_PRE_GYRO, VECTOR3_STAMPED_MSGTYPE)
            conn_pre = self._conns[TOPIC_PRE_GYRO]
            for t, row in zip(np.asarray(pre_t).tolist(), encode_gyro_reg(pre_t, chunk.pre_gyro)):
                write(conn_pre, t, row.data)
            self.counts[TOPIC_PRE_GYRO] += len(pre_t)
            self.nbytes += _V3S_BYTES * len(pre_t)
        if n:
            payload = encode_steps(
                chunk.k0,
                chunk.t_ns,
                chunk.is_gyro,
                chunk.gyro_index,
                {
                    "q_minus": chunk.q_minus,
                    "cal_minus": chunk.cal_minus,
                    "q_plus": chunk.q_plus,
                    "cal_plus": chunk.cal_plus,
                    "dx_plus": chunk.dx_plus,
                    "P_plus": chunk.P_plus,
                    "sens_plus": chunk.sens_plus,
                    "w_hat": chunk.w_hat,
                    "gyro": chunk.gyro,
                    "step_nis": chunk.step_nis,
                },
                chunk.step_dof,
            )
            # innovations in stamp order, each after the step that processed it (stable order
            # by (step, sensor): TAM before DSS at the same step)
            tam = encode_innovations(
                0, chunk.tam_t_ns, chunk.tam_step, chunk.tam_nu, chunk.tam_S,
                chunk.tam_nis, chunk.tam_used,
            )  # fmt: skip
            dss = encode_innovations(
                1, chunk.dss_t_ns, chunk.dss_step, chunk.dss_nu, chunk.dss_S,
                chunk.dss_nis, chunk.dss_used,
            )  # fmt: skip
            n_tam = tam.shape[0]
            inn_step = np.concatenate(
                [np.asarray(chunk.tam_step, np.int64), np.asarray(chunk.dss_step, np.int64)]
            )
            inn_sensor = np.concatenate([np.zeros(n_tam, np.int8), np.ones(dss.shape[0], np.int8)])
            order = np.lexsort((inn_sensor, inn_step)).tolist()
            steps_sorted = inn_step[order].tolist()
            n_inn = len(order)
            ii = 0
            t_list = chunk.t_ns.tolist()
            conn_step = self._conns[TOPIC_STEP]
            conn_inn = self._conns[TOPIC_INNOVATION]
            greg = getattr(chunk, "gyro_reg", None)
            regs = None
            if greg is not None:
                self.add_topic(TOPIC_GYRO_REG, VECTOR3_STAMPED_MSGTYPE)
                conn_reg = self._conns[TOPIC_GYRO_REG]
                regs = encode_gyro_reg(chunk.t_ns, greg)
            nbytes = 0
            for i in range(n):
                t = t_list[i]
                if regs is not None:  # before its step: a record cut between keeps both or one
                    write(conn_reg, t, regs[i].data)
                    nbytes += _V3S_BYTES
                row = payload[i]
                write(conn_step, t, row.data)
                nbytes += STEP_BYTES
                k = chunk.k0 + i
                while ii < n_inn and steps_sorted[ii] == k:
                    j = order[ii]
                    raw = tam[j] if j < n_tam else dss[j - n_tam]
                    write(conn_inn, t, raw.data)
                    nbytes += raw.shape[0]
                    ii += 1
            self.counts[TOPIC_STEP] += n
            self.counts[TOPIC_INNOVATION] += ii
            if regs is not None:
                self.counts[TOPIC_GYRO_REG] += n
            self.nbytes += nbytes
            self.steps += n
            self._since_flush += n
        if self._since_flush >= self.flush_steps or (
            time.monotonic() - self._t_flush >= self.flush_s
        ):
            self.flush()

    def flush(self) -> None:
        """Push everything written so far to the file (MCAP: close the chunk; SQLite: commit)."""
        if self._w is None or self.closed:
            return
        with deferred_interrupts():
            self._flush()

    def _flush(self) -> None:
        st = self._w.storage
        if self.storage == "mcap":
            chunk = getattr(st, "chunk", None)
            if chunk is not None and chunk.bio.tell():
                st.close_chunk()
            st.bio.flush()
        else:
            st.conn.commit()
        self._since_flush = 0
        self._t_flush = time.monotonic()


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def clean_json(obj: Any) -> Any:
    """Replace non-finite floats by ``None`` (recursively) so ``json.dumps`` is valid JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, np.generic):
        return clean_json(obj.item())
    return obj


# ============================================================================ recovery


def _storage_file(path: Path) -> tuple[Path, str] | None:
    for ext, kind in ((".mcap", "mcap"), (".db3", "sqlite3")):
        f = path / f"{path.name}{ext}"
        if f.exists():
            return f, kind
    for ext, kind in ((".mcap", "mcap"), (".db3", "sqlite3")):
        found = sorted(path.glob(f"*{ext}"))
        if found:
            return found[0], kind
    return None


def _is_readable(path: Path) -> bool:
    try:
        with BagReader(path) as r:
            infos = list(r.topics.values())
            r.collect_raw([i.name for i in infos])  # verifies counts against the index
        return True
    except BagError:
        return False


def recover(path: str | os.PathLike[str]) -> dict[str, int]:
    """Rebuild a record folder left by a killed writer (no ``metadata.yaml`` / no MCAP footer).

    MCAP: the file's records are parsed up to the last complete one (inside a truncated
    uncompressed chunk too); schemas, channels and messages found are written into a new,
    complete bag that replaces the folder.  SQLite3: ``metadata.yaml`` is written from the
    committed rows.  A readable bag is left alone.

    Returns:
        Messages recovered per topic.

    Raises:
        BagError: nothing recoverable (no storage file, not MCAP/SQLite, no messages).
    """
    path = Path(path)
    if path.is_dir() and (path / "metadata.yaml").exists() and _is_readable(path):
        with BagReader(path) as r:
            return {i.name: i.count for i in r.topics.values()}
    found = _storage_file(path) if path.is_dir() else None
    if found is None:
        raise BagError(f"record {path}: no MCAP or SQLite3 storage file to recover")
    sfile, kind = found
    if kind == "sqlite3":
        return _recover_sqlite(path, sfile)
    return _recover_mcap(path, sfile)


def _recover_mcap(path: Path, sfile: Path) -> dict[str, int]:
    from rosbags.rosbag2 import StoragePlugin, Writer

    data = sfile.read_bytes()
    if data[:8] != b"\x89MCAP0\r\n":
        raise BagError(f"record {path}: {sfile.name} is not an MCAP file")
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[int, str]] = {}
    msgs: list[tuple[int, int, bytes]] = []
    for op, rec, complete in _mcap_records(data, 8):
        if op == 0x06:  # chunk: start, end, uncompressed size, crc, compression, records
            if len(rec) < 32:
                break
            p = 28
            comp, p = _read_str(rec, p)
            (size,) = struct.unpack_from("<Q", rec, p)
            inner = rec[p + 8 : p + 8 + size]
            if comp == "zstd":
                if not complete:
                    break
                from rosbags.rosbag2.storage_mcap import decompress

                (usize,) = struct.unpack_from("<Q", rec, 16)
                inner = decompress(inner, comp, usize, 0)
            elif comp not in ("",):
                break
            _parse_inner(inner, schemas, channels, msgs)
            if not complete:
                break
        elif not complete:
            break
        elif op in (0x03, 0x04, 0x05):
            _one_record(op, rec, schemas, channels, msgs)
        elif op in (0x02, 0x0F):  # footer / data end
            break
    if not msgs:
        raise BagError(f"record {path}: no complete message to recover in {sfile.name}")
    store = typestore()
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.recover-", dir=path.parent))
    out = tmp / path.name
    counts: dict[str, int] = {}
    try:
        w = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        conns: dict[int, Any] = {}
        for cid, (sid, topic) in sorted(channels.items()):
            name, enc, text = schemas.get(sid, ("", "", ""))
            if name in store.types:
                conns[cid] = w.add_connection(topic, name, typestore=store)
            else:
                conns[cid] = w.add_connection(topic, name, msgdef=text, rihs01="RIHS01_" + "0" * 64)
            counts[topic] = 0
        for cid, t, raw in msgs:
            c = conns.get(cid)
            if c is None:
                continue
            w.write(c, t, raw)
            counts[channels[cid][1]] += 1
        w.set_custom_data(
            "rocket_ads.recovered", json.dumps({"from": sfile.name, "bytes": len(data)})
        )
        w.close()
        shutil.rmtree(path)
        os.replace(out, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts


def _recover_sqlite(path: Path, sfile: Path) -> dict[str, int]:
    import sqlite3

    from rosbags.rosbag2.metadata import dump_qos_v9  # noqa: F401 - presence check
    from ruamel.yaml import YAML

    con = sqlite3.connect(f"file:{sfile}?mode=ro", uri=True)
    try:
        topics = con.execute(
            "SELECT id, name, type, serialization_format, offered_qos_profiles,"
            " type_description_hash FROM topics"
        ).fetchall()
        counts = dict(con.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id"))
        row = con.execute(
            "SELECT MIN(timestamp), MAX(timestamp), COUNT(*) FROM messages"
        ).fetchone()
        has_meta = con.execute("SELECT COUNT(*) FROM metadata").fetchone()[0]
    finally:
        con.close()
    if not row or not row[2]:
        raise BagError(f"record {path}: no committed message to recover in {sfile.name}")
    t0, t1, total = int(row[0]), int(row[1]), int(row[2])
    if not has_meta:
        con = sqlite3.connect(f"file:{sfile}", uri=True)
        try:
            con.execute("INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)", (9, ""))
            con.commit()
        finally:
            con.close()
    meta = {
        "rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "sqlite3",
            "relative_file_paths": [sfile.name],
            "duration": {"nanoseconds": t1 - t0},
            "starting_time": {"nanoseconds_since_epoch": t0},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": typ,
                        "serialization_format": fmt,
                        "offered_qos_profiles": qos or [],
                        "type_description_hash": digest,
                    },
                    "message_count": int(counts.get(tid, 0)),
                }
                for tid, name, typ, fmt, qos, digest in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": sfile.name,
                    "starting_time": {"nanoseconds_since_epoch": t0},
                    "duration": {"nanoseconds": t1 - t0},
                    "message_count": total,
                }
            ],
            "custom_data": {"rocket_ads.recovered": sfile.name},
            "ros_distro": "rosbags",
        }
    }
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    with (path / "metadata.yaml").open("w", encoding="utf-8") as fh:
        yaml.dump(meta, fh)
    return {name: int(counts.get(tid, 0)) for tid, name, *_ in topics}


# ============================================================================ reading


@numba.njit(cache=True)
def _rebuild_kernel(
    t_ns: I64,
    w_hat: F64,
    reg: F64,
    qc: F64,
    phi_top: F64,
    q_top: F64,
    q_diag: F64,
    held_t: I64,
    hold_dt_ns: float,
    hole_var: F64,
    reset: B8,
) -> None:  # pragma: no cover - numba
    S = t_ns.shape[0]
    qcs = qc.copy()
    holes = hole_var.shape[0] > 0
    resets = reset.shape[0] > 0
    for k in range(S):
        if k < S - 1:
            dt = (t_ns[k + 1] - t_ns[k]) * 1e-9
            if hold_dt_ns > 0.0:
                sc = hold_noise_scale(t_ns[k], t_ns[k + 1], held_t[k], hold_dt_ns)
                for i in range(3):
                    qcs[i] = qc[i] * sc
                    if holes:
                        qcs[i] += hold_change_density(
                            t_ns[k], t_ns[k + 1], held_t[k], hold_dt_ns, hole_var[k, i]
                        )
            if resets:
                for i in range(3):
                    if hold_dt_ns <= 0.0:
                        qcs[i] = qc[i]
                    if reset[k + 1] and dt > 0.0:
                        qcs[i] += RESET_VAR / dt
            discretize_1(w_hat[k], reg[k], dt, qcs, phi_top[k], q_top[k], q_diag[k])
        else:
            for i in range(3):
                for j in range(N_STATE):
                    phi_top[k, i, j] = 1.0 if i == j else 0.0
                    q_top[k, i, j] = 0.0
            for j in range(N_CAL):
                q_diag[k, j] = 0.0


def rebuild_transitions(
    t_ns: I64,
    w_hat: F64,
    gyro_reg: F64,
    qc: F64,
    held_t: I64 | None = None,
    hold_dt_ns: float = 0.0,
    hole_var: F64 | None = None,
    reset: B8 | None = None,
) -> tuple[F64, F64, F64]:
    """``phi_top (S,3,29)``, ``q_top (S,3,29)``, ``q_diag (S,26)`` of every step -> next.

    Uses the filter's kernel :func:`discretization.discretize_1` with
    ``dt = (t_{k+1} - t_k) 1e-9`` and, with ``held_t`` (the stamp of the gyro reading held
    at each step) and ``hold_dt_ns > 0``, the filter's held-reading noise scale
    (:func:`rocket_ads.estimation.mekf.hold_noise_scale`) and, with ``hole_var`` (the rate
    change over the hole of the reading held at each step, ``(S, 3)``), the hole's noise
    (:func:`rocket_ads.sensors.gyro.hold_change_density`), and with ``reset`` (the steps
    where the attitude was re-acquired after a lost gyro hole, ``(S,)``) the transition into
    each gets :data:`rocket_ads.estimation.mekf.RESET_VAR`; the last step gets ``[I 0]``, 0,
    0 (as the filter).
    """
    S = int(t_ns.shape[0])
    if held_t is None or hold_dt_ns <= 0.0:
        held_t, hold_dt_ns = np.asarray(t_ns, dtype=np.int64), 0.0
    phi = np.zeros((S, 3, N_STATE))
    qt = np.zeros((S, 3, N_STATE))
    qd = np.zeros((S, N_CAL))
    _rebuild_kernel(
        np.ascontiguousarray(t_ns, dtype=np.int64),
        np.ascontiguousarray(w_hat, dtype=np.float64),
        np.ascontiguousarray(gyro_reg, dtype=np.float64),
        np.ascontiguousarray(qc, dtype=np.float64),
        phi,
        qt,
        qd,
        np.ascontiguousarray(held_t, dtype=np.int64),
        float(hold_dt_ns),
        np.zeros((0, 3)) if hole_var is None else np.ascontiguousarray(hole_var, np.float64),
        np.zeros(0, dtype=bool) if reset is None else np.ascontiguousarray(reset, dtype=bool),
    )
    return phi, qt, qd


def gathered(metas: list[dict[str, Any]], key: str) -> list[Any]:
    """The entries of ``key`` over the record's metas: the ``end`` meta's whole list where
    there is one, else the ``holes`` metas' (written with the steps, so a record without its
    end has them too) and the ``started`` one's."""
    for m in metas:
        if m.get("kind") == "end" and key in m:
            return list(m[key])
    out: list[Any] = []
    for m in metas:
        if m.get("kind") in ("holes", "started"):
            out += list(m.get(key) or [])
    return out


def reset_steps(t_ns: I64, reacquired: Any) -> B8 | None:
    """The steps whose transition gets ``RESET_VAR``: where the filter re-acquired the
    attitude after a lost gyro hole or a lost stretch began, from the record's ``reacquired``
    and ``lost`` metas (``{"t_ns": ...}`` each; None: none)."""
    if not reacquired:
        return None
    return np.isin(np.asarray(t_ns, dtype=np.int64), [int(r["t_ns"]) for r in reacquired])


def step_hole_var(held_t: I64, holes: Any) -> F64 | None:
    """The rate change over the hole of the reading held at each step, ``(S, 3)``, from the
    record's ``hole_var`` meta (``[stamp, D_x, D_y, D_z]`` each; None: none)."""
    if not holes:
        return None
    h = np.asarray(holes, dtype=np.float64).reshape(-1, 4)
    ht = np.asarray([int(v[0]) for v in holes], dtype=np.int64)  # the stamps exactly
    o = np.argsort(ht, kind="stable")
    ht, D = ht[o], h[o, 1:]
    t = np.asarray(held_t, dtype=np.int64)
    j = np.clip(np.searchsorted(ht, t), 0, ht.size - 1)
    return np.where((ht[j] == t)[:, None], D[j], 0.0)


def held_stamps(t_ns: I64, is_gyro: B8, t_before: int | None) -> I64:
    """The stamp of the gyro reading held at each step of a record: the last gyro step at or
    before it; before the first, ``t_before`` (the reading held at the start, the meta's
    ``held_t0_ns``, or in an older record the last pre-start reading) or else the step."""
    t = np.asarray(t_ns, dtype=np.int64)
    g = np.flatnonzero(np.asarray(is_gyro, dtype=bool))
    j = np.searchsorted(g, np.arange(t.size), side="right") - 1
    first = t if t_before is None else np.full(t.size, int(t_before), dtype=np.int64)
    return np.where(j >= 0, t[g[np.maximum(j, 0)]] if g.size else t, first).astype(np.int64)


def _regressor(gyro: F64, gyro_index: I64, mode: str, reg0: Any, complete: bool) -> F64:
    """The gyro regressor of each step (FilterConfig.gyro_regressor) from the held samples."""
    if mode in ("raw", "smoothed"):  # smoothed without the regressor topic: the raw reading
        return np.ascontiguousarray(gyro)
    if mode not in ("previous", "neighbors"):
        raise BagError(f"unknown gyro_regressor {mode!r}")
    S = gyro.shape[0]
    # distinct held samples in step order
    change = np.ones(S, dtype=bool)
    change[1:] = gyro_index[1:] != gyro_index[:-1]
    seq = gyro[change]
    which = np.cumsum(change) - 1
    n = seq.shape[0]
    reg = np.empty_like(seq)
    for r in range(n):
        if r == 0 and reg0 is not None:
            reg[r] = reg0
        elif mode == "previous":
            reg[r] = seq[r - 1] if r > 0 else seq[r]
        elif r == n - 1:
            reg[r] = seq[r - 1] if (complete and n > 1) else seq[r]
        else:
            reg[r] = 0.5 * (seq[r - 1] + seq[r + 1]) if r > 0 else seq[r + 1]
    return np.ascontiguousarray(reg[which])


def _record_batches(path: Path, r: BagReader, keep: set[str]) -> Any:
    """:class:`_Batch` es of the record's messages on ``keep``, streamed.

    Single-file MCAP records (what :class:`RecordWriter` writes) are parsed directly, in file
    order (for a topic written in log-time order this is ``rosbags``' order; the caller sorts
    the others); other storage goes through ``rosbags``, one message per batch.
    """
    sfile = _mcap_storage_file(path)
    if sfile is not None:
        yield from _mcap_batches(sfile, keep, f"record {path}")
        return
    for info, t, raw in r.raw_messages(sorted(keep)):
        yield _Batch(info.name, np.array([t], dtype=np.int64), raws=[raw])


def _by_time(times: list[int], items: list[Any]) -> tuple[list[int], list[Any]]:
    """``(times, items)`` stably sorted by time (unchanged when already in order)."""
    t = np.asarray(times, dtype=np.int64)
    if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):
        return times, items
    order = np.argsort(t, kind="stable").tolist()
    return [times[i] for i in order], [items[i] for i in order]


@dataclass
class RecordResult(StepArrays):
    """A state record as arrays: the :class:`mekf.FilterResult` fields the smoother needs.

    Per step (``S``): ``t_ns``, ``is_gyro``, ``gyro_index``, ``gyro`` (the rate held: the raw
    reading, or as ``mekf.held_rates``), ``q_minus``, ``cal_minus``, ``q_plus``, ``cal_plus``,
    ``dx_plus``, ``P_plus (S,29,29)``, ``phi_top``, ``q_top``, ``q_diag`` (rebuilt),
    ``w_hat``, ``step_nis``, ``step_dof``;
    per measurement ``tam_*`` / ``dss_*`` as in FilterResult; ``active``, ``qc``, ``config``;
    ``meta`` (the last meta message: ``end`` when complete), ``metas`` (all of them),
    ``bias_coordinates`` (what the TAM-bias slots of ``cal_*``, ``dx_plus`` and ``P_plus``
    hold: ``"output"``, ``c = Sm b``, from the meta's ``tam_bias_coordinates``; ``"model"``,
    MODEL.md's ``b``, for a record without it, :mod:`rocket_ads.estimation.coordinates`),
    ``complete`` (the writer closed normally after the run ended), ``recovered`` (rebuilt by
    :func:`recover`), ``init_t_ns``, ``init_residual_px``, ``n_reinit``, ``attempts``, and
    the pass-through topics' raw messages in ``extra`` (``{topic: (log times, raws)}``), and
    ``pre_t_ns`` / ``pre_gyro``: the accepted gyro samples before the first step
    (``TOPIC_PRE_GYRO``; empty for a record without them).
    """

    gyro: F64
    active: B8
    qc: F64
    config: FilterConfig
    meta: dict[str, Any]
    metas: list[dict[str, Any]]
    complete: bool
    recovered: bool
    init_t_ns: int
    init_residual_px: float
    n_reinit: int
    attempts: list[InitAttempt] = field(default_factory=list)
    extra: dict[str, tuple[list[int], list[bytes]]] = field(default_factory=dict)
    bias_coordinates: str = "model"
    pre_t_ns: I64 = field(default_factory=lambda: np.empty(0, np.int64))
    pre_gyro: F64 = field(default_factory=lambda: np.empty((0, 3)))
    #: the nominal gyro interval of the held-reading noise (meta ``hold_dt_ns``; 0 = none)
    hold_dt_ns: float = 0.0

    @property
    def size(self) -> int:
        """Number of steps."""
        return int(self.t_ns.shape[0])


def read_record(
    path: str | os.PathLike[str], *, auto_recover: bool = True, extra: bool = True
) -> RecordResult:
    """Read a state record (recovering an interrupted one first, see :func:`recover`).

    Args:
        path: the record folder.
        auto_recover: rebuild a folder without ``metadata.yaml`` (killed writer) in place.
        extra: also return the pass-through topics' raw messages.

    Raises:
        BagError: unreadable record, no steps, or steps out of order.
    """
    path = Path(path)
    recovered = False
    if path.is_dir() and not (path / "metadata.yaml").exists():
        if not auto_recover:
            raise BagError(f"record {path}: no metadata.yaml (interrupted); call record.recover")
        recover(path)
        recovered = True
    with BagReader(path) as r:
        recovered = recovered or "rocket_ads.recovered" in r.custom_data
        info = r.require(TOPIC_STEP, STEP_MSGTYPE)
        inn_i = r.find_topic(TOPIC_INNOVATION)
        meta_i = r.find_topic(TOPIC_META)
        reg_i = r.find_topic(TOPIC_GYRO_REG)
        pre_i = r.find_topic(TOPIC_PRE_GYRO)
        want = [info.name] + [i.name for i in (inn_i, meta_i, reg_i, pre_i) if i is not None]
        others = [n for n in r.topics if n not in want] if extra else []
        keep = set(want) | set(others)
        store = r.typestore
        sink = _StepSink(info.count, store, f"record {path}: topic {info.name!r}")
        lists: dict[str, tuple[list[int], list[bytes]]] = {n: ([], []) for n in keep}
        got = dict.fromkeys(keep, 0)
        for batch in _record_batches(path, r, keep):
            got[batch.topic] += len(batch)
            if batch.topic == info.name:
                rows = batch.fixed_rows(STEP_BYTES)
                if rows is None:  # a record from before sens_plus
                    rows = batch.fixed_rows(STEP_BYTES_V1)
                if rows is not None:
                    sink.add_rows(rows)
                else:
                    for raw in batch.payloads():
                        sink.add(raw)
            else:
                b = lists[batch.topic]
                b[0].extend(batch.times.tolist())
                b[1].extend(batch.payloads())
        for name in keep:
            if got[name] != r.topics[name].count:
                raise BagError(
                    f"record {path}: topic {name!r}: read {got[name]} messages, the index lists "
                    f"{r.topics[name].count} (truncated or corrupt storage)"
                )
        steps = sink.result()
        del sink
        inn_raws = _by_time(*lists[inn_i.name])[1] if inn_i else []
        inn = _decode_innovations(inn_raws, store)
        del inn_raws
        metas: list[dict[str, Any]] = []
        if meta_i is not None:
            for raw in _by_time(*lists[meta_i.name])[1]:
                try:
                    metas.append(json.loads(store.deserialize_cdr(raw, STRING_MSGTYPE).data))
                except (json.JSONDecodeError, ValueError) as exc:
                    raise BagError(f"record {path}: malformed meta JSON ({exc})") from exc
        greg = _decode_gyro_reg(_by_time(*lists[reg_i.name])[1], store) if reg_i else None
        pre = _decode_gyro_reg(_by_time(*lists[pre_i.name])[1], store) if pre_i else None
        ext = {n: _by_time(*lists[n]) for n in others}
        del lists
    S = int(steps["t_ns"].shape[0])
    if S == 0:
        raise BagError(f"record {path}: no filter steps")
    order = np.argsort(steps["step"], kind="stable")
    if not np.array_equal(steps["step"][order], np.arange(S)):
        raise BagError(f"record {path}: step indices are not 0..{S - 1} (missing steps)")
    if not np.array_equal(order, np.arange(S)):
        steps = {k: v[order] for k, v in steps.items()}
    if np.any(np.diff(steps["t_ns"]) <= 0):
        raise BagError(f"record {path}: step stamps do not increase")
    by_kind = {m.get("kind"): m for m in metas}
    opened = by_kind.get("open", {})
    started = by_kind.get("started", {})
    end = by_kind.get("end")
    cfg_d = (end or started or opened).get("config") or opened.get("config")
    config = config_from_dict(cfg_d) if cfg_d else FilterConfig()
    qc = np.asarray(
        (end or started or opened).get("config", {}).get("qc", config.qc()), dtype=np.float64
    )
    complete = bool(end is not None and end.get("complete", False))
    if greg is not None:
        # the regressor the filter used, stored per step (gyro_regressor: smoothed), each
        # written before its step (a recovered record may hold one more)
        o = np.argsort(greg[0], kind="stable")
        gt, gv = greg[0][o], greg[1][o]
        i = np.clip(np.searchsorted(gt, steps["t_ns"]), 0, max(gt.size - 1, 0))
        if gt.size == 0 or not np.array_equal(gt[i], steps["t_ns"]):
            raise BagError(
                f"record {path}: topic {TOPIC_GYRO_REG!r}: its {gt.size} messages do not "
                f"cover the {S} steps' stamps"
            )
        reg = np.ascontiguousarray(gv[i])
    else:
        reg0 = started.get("gyro_reg0")
        reg = _regressor(
            steps["gyro"],
            steps["gyro_index"],
            config.gyro_regressor,
            None if reg0 is None else np.asarray(reg0, dtype=np.float64),
            complete,
        )
    hold_ns = float((end or started).get("hold_dt_ns") or 0.0)  # (0: a record before it)
    # the reading held at the first step: the filter's own word for it, else the last
    # pre-start reading (a record from before held_t0_ns)
    t_pre = (end or started).get("held_t0_ns")
    if t_pre is None and pre is not None and np.any(pre[0] < steps["t_ns"][0]):
        t_pre = int(pre[0][pre[0] < steps["t_ns"][0]].max())
    held_t = held_stamps(steps["t_ns"], steps["is_gyro"], t_pre)
    phi, qt, qd = rebuild_transitions(
        steps["t_ns"], steps["w_hat"], reg, qc, held_t, hold_ns,
        step_hole_var(held_t, gathered(metas, "hole_var")) if hold_ns > 0.0 else None,
        reset_steps(steps["t_ns"], gathered(metas, "reacquired") + gathered(metas, "lost")),
    )  # fmt: skip
    if pre is None:
        pre = (np.empty(0, np.int64), np.empty((0, 3)))
    else:
        keep = pre[0] < steps["t_ns"][0]
        t_u, first = np.unique(pre[0][keep], return_index=True)  # sorted; a repeat: the first
        pre = (t_u, pre[1][keep][first])
    attempts = [
        InitAttempt(
            int(a["t_ns"]),
            int(a["sun_index"]),
            float("nan") if a.get("residual_px") is None else float(a["residual_px"]),
            str(a["outcome"]),
        )
        for a in (end or started).get("attempts", [])
    ]
    init_res = (end or started).get("init_residual_px")
    return RecordResult(
        t_ns=steps["t_ns"],
        is_gyro=steps["is_gyro"],
        gyro_index=steps["gyro_index"],
        gyro=steps["gyro"],
        q_minus=steps["q_minus"],
        cal_minus=steps["cal_minus"],
        q_plus=steps["q_plus"],
        cal_plus=steps["cal_plus"],
        dx_plus=steps["dx_plus"],
        P_plus=steps["P_plus"],
        sens_plus=steps["sens_plus"],
        phi_top=phi,
        q_top=qt,
        q_diag=qd,
        w_hat=steps["w_hat"],
        step_nis=steps["step_nis"],
        step_dof=steps["step_dof"],
        tam_t_ns=inn["tam_t_ns"],
        tam_step=inn["tam_step"],
        tam_nu=inn["tam_nu"],
        tam_S=inn["tam_S"],
        tam_nis=inn["tam_nis"],
        tam_used=inn["tam_used"],
        dss_t_ns=inn["dss_t_ns"],
        dss_step=inn["dss_step"],
        dss_nu=inn["dss_nu"],
        dss_S=inn["dss_S"],
        dss_nis=inn["dss_nis"],
        dss_used=inn["dss_used"],
        active=config.active.copy(),
        qc=qc,
        config=config,
        meta=metas[-1] if metas else {},
        metas=metas,
        complete=complete,
        recovered=recovered,
        init_t_ns=int(steps["t_ns"][0]),
        init_residual_px=float("nan") if init_res is None else float(init_res),
        n_reinit=int((end or started).get("n_reinit", 0)),
        attempts=attempts,
        extra=ext,
        bias_coordinates=str(
            opened.get("tam_bias_coordinates", started.get("tam_bias_coordinates", "model"))
        ),
        pre_t_ns=pre[0],
        pre_gyro=pre[1],
        hold_dt_ns=hold_ns,
    )
