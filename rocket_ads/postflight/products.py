"""The postflight products of INTERFACES.md, written atomically into one folder.

``write_products(solution, DIR)`` produces::

    DIR/attitude.csv        t,qx,qy,qz,qw,sigma_x,sigma_y,sigma_z,wx,wy,wz (one row per gyro sample)
    DIR/calibration.csv     name,estimate,sigma,unit,source[,truth]
    DIR/summary.json        run facts, NIS figures, error statistics against the truth
    DIR/solution/           rosbag2 (MCAP): ads/filtered/odometry, ads/smoothed/odometry,
                            ads/calibration (rocket_ads/msg/Calibration, definition embedded)
    DIR/attitude.png, attitude_error.png (with truth), calibration.png, innovations.png

Everything is built in a hidden sibling folder ``.DIR.tmp-XXXX`` and renamed into place only
when every product has been written; an existing ``DIR`` is replaced only then (moved aside,
the new folder renamed in, the old one deleted).  On any error the temporary folder is removed
and an existing ``DIR`` is left as it was.

Odometry layout (both topics): ``header.frame_id = "eci"``, ``child_frame_id = "body"``,
``pose.pose.orientation`` = attitude ``(x, y, z, w) = (q1, q2, q3, q4)``, ``pose.pose.position``
= ECI position [m] (zeros when unknown).  ``pose.covariance`` is 6x6 row-major over
``(x, y, z, rot_x, rot_y, rot_z)``: the position block is ``diag(pos_sigma^2)`` (the fixes'
``position_covariance`` rotated to ECI, :func:`assemble.position_sigma_eci`), or
``covariance[0] = -1`` when the position or its variance is unknown; the rotational block is
the attitude-error covariance **in ECI axes**, ``A(q)^T P_att A(q)`` (``P_att`` in body axes,
``A(q)`` ECI -> body, since ``da_eci = A^T da_body``).  ``twist.twist.angular`` = calibrated
body rate [rad/s] (body axes, the child frame), ``twist.twist.linear`` = 0 with
``twist.covariance[0] = -1`` (not estimated); the twist rotational block is
``diag(sigma_w^2)``, or ``twist.covariance[21] = -1`` when the rate's sigma is unknown.

Every sigma and covariance written (CSV, odometry, calibration, plots' bounds) is the
solution's: by default with the reference field's error considered
(:func:`rocket_ads.postflight.assemble.considered`; ``summary.json``
``run.reference_field_error`` says with how much, or that it was not).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rocket_ads.attitude import attitude_matrix
from rocket_ads.postflight.solution import PostflightSolution

__all__ = [
    "ATTITUDE_COLUMNS",
    "CALIBRATION_COLUMNS",
    "CALIBRATION_MSGTYPE",
    "TOPIC_FILTERED",
    "TOPIC_SMOOTHED",
    "TOPIC_CALIBRATION",
    "OutputDirError",
    "check_out_dir",
    "write_products",
    "write_attitude_csv",
    "write_calibration_csv",
    "write_summary",
    "build_summary",
    "write_solution_bag",
    "solution_typestore",
    "odometry_covariances",
    "format_stamp",
]

ATTITUDE_COLUMNS = ("t", "qx", "qy", "qz", "qw", "sigma_x", "sigma_y", "sigma_z", "wx", "wy", "wz")
CALIBRATION_COLUMNS = ("name", "estimate", "sigma", "unit", "source")
CALIBRATION_MSGTYPE = "rocket_ads/msg/Calibration"
ODOMETRY_MSGTYPE = "nav_msgs/msg/Odometry"
TOPIC_FILTERED = "ads/filtered/odometry"
TOPIC_SMOOTHED = "ads/smoothed/odometry"
TOPIC_CALIBRATION = "ads/calibration"

Progress = Callable[[float], None]
F64 = NDArray[np.float64]
_NS = 1_000_000_000
_INT32_MAX = 2**31 - 1
_CSV_BLOCK = 20_000
#: samples per block of odometry payloads built at a time by :func:`write_solution_bag`
BAG_BLOCK = 16_384


# ---------------------------------------------------------------------------- helpers
def format_stamp(t_ns: int) -> str:
    """UTC epoch seconds with full ns precision from an int64 stamp: ``"sec.nnnnnnnnn"``.

    Integer arithmetic only (a float64 cannot hold 1.7e18 ns exactly); negative stamps get a
    leading ``-`` on the magnitude.
    """
    t = int(t_ns)
    sign = "-" if t < 0 else ""
    s, ns = divmod(abs(t), _NS)
    return f"{sign}{s}.{ns:09d}"


def _iso(t_ns: int) -> str:
    s, ns = divmod(int(t_ns), _NS)
    d = datetime.fromtimestamp(s, tz=UTC)
    return d.strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"


def _g(x: float) -> str:
    return "%.17g" % x  # noqa: UP031 - printf-style is the documented format


def _jsonable(x: Any) -> Any:
    """Plain-JSON version of ``x``: numpy -> Python, non-finite floats -> ``None``."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (str, type(None))):
        return x
    if isinstance(x, Path):
        return str(x)
    return str(x)


class _Stages:
    """Maps the progress of consecutive stages (with weights) onto one ``[0, 1]`` callback."""

    def __init__(self, progress: Progress | None, weights: dict[str, float]) -> None:
        self.progress = progress
        total = sum(weights.values())
        self.start: dict[str, float] = {}
        self.width: dict[str, float] = {}
        acc = 0.0
        for k, w in weights.items():
            self.start[k] = acc / total
            self.width[k] = w / total
            acc += w

    def sub(self, stage: str) -> Progress:
        def cb(frac: float) -> None:
            if self.progress is not None:
                f = min(max(float(frac), 0.0), 1.0)
                self.progress(self.start[stage] + self.width[stage] * f)

        return cb


# ---------------------------------------------------------------------------- CSV
def write_attitude_csv(solution: PostflightSolution, path: Path) -> None:
    """``attitude.csv``: one row per gyro sample of the **smoothed** solution.

    Every gyro sample the estimator accepted has a row (a rejected one has none): from the
    filter's start (the first usable sun reading) the smoother's solution, before it the
    smoothed start carried back with the gyro (``solution.pre``, :class:`PreStart`; its sigma
    grows backwards from the start).

    Columns ``t,qx,qy,qz,qw,sigma_x,sigma_y,sigma_z,wx,wy,wz``: ``t`` UTC epoch seconds printed
    exactly from the int64 stamp (``sec.nnnnnnnnn``), the attitude (paper ``q1..q4`` = ROS
    ``x,y,z,w``), the 1-sigma attitude error about the body axes [rad] and the calibrated body
    rate [rad/s], each ``%.17g`` (round-trips float64 exactly).
    """
    row_fmt = ",".join(["%.17g"] * 10)
    parts = [(solution.t_ns, solution.q_smooth, solution.sigma_smooth, solution.w_smooth)]
    pre = solution.pre
    if pre is not None and pre.n:
        parts.insert(0, (pre.t_ns, pre.q, pre.sigma, pre.w))
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(ATTITUDE_COLUMNS) + "\n")
        for t_ns, q, sigma, w in parts:
            n = t_ns.shape[0]
            for a in range(0, n, _CSV_BLOCK):  # in blocks: a long flight's text is ~50 MB
                b = min(n, a + _CSV_BLOCK)
                vals = np.concatenate([q[a:b], sigma[a:b], w[a:b]], axis=1)
                fh.writelines(
                    format_stamp(t) + "," + (row_fmt % tuple(r)) + "\n"
                    for t, r in zip(t_ns[a:b].tolist(), vals.tolist())
                )


def write_calibration_csv(solution: PostflightSolution, path: Path) -> None:
    """``calibration.csv``: ``name,estimate,sigma,unit,source[,truth]``.

    26 rows with ``source=filter`` (the last entry of the filter history, when there is one),
    then 26 with ``source=smoother``; values in internal units (the ``unit`` column), ``truth``
    appended when the true calibration is known.
    """
    cols = list(CALIBRATION_COLUMNS)
    truth = solution.truth_cal
    if truth is not None:
        cols.append("truth")
    rows: list[list[str]] = []
    blocks: list[tuple[str, F64, F64]] = []
    if solution.cal_filt.shape[0]:
        blocks.append(("filter", solution.cal_filt[-1], solution.cal_filt_sigma[-1]))
    blocks.append(("smoother", solution.cal_smooth, solution.cal_smooth_sigma))
    for source, est, sig in blocks:
        for i, name in enumerate(solution.cal_names):
            r = [name, _g(est[i]), _g(sig[i]), solution.cal_units[i], source]
            if truth is not None:
                r.append(_g(truth[i]))
            rows.append(r)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(cols) + "\n")
        fh.writelines(",".join(r) + "\n" for r in rows)


# ---------------------------------------------------------------------------- summary
def build_summary(solution: PostflightSolution) -> dict[str, Any]:
    """The content of ``summary.json`` (plain JSON types, non-finite numbers as ``null``).

    Keys: ``run`` (``solution.meta``), ``samples`` (counts, first/last stamps, duration),
    ``nis`` (:meth:`PostflightSolution.nis_stats`), ``error_statistics`` (from
    ``meta["first_sun_t_ns"] + 5 s`` when given, else the whole flight; ``null`` without
    truth), ``error_statistics_all`` (whole flight), ``calibration`` (names, units, filter end
    and smoother values with sigmas, constancy, truth) and ``calibration_errors``.
    """
    s = solution
    first_sun = s.meta.get("first_sun_t_ns")
    from_t = None if first_sun is None else int(first_sun) + 5 * _NS
    cal: dict[str, Any] = {
        "names": list(s.cal_names),
        "units": list(s.cal_units),
        "smoother": s.cal_smooth,
        "smoother_sigma": s.cal_smooth_sigma,
        "filter_end": s.cal_filt[-1] if s.cal_filt.shape[0] else None,
        "filter_end_sigma": s.cal_filt_sigma[-1] if s.cal_filt.shape[0] else None,
        "filter_end_t_ns": int(s.cal_filt_t_ns[-1]) if s.cal_filt.shape[0] else None,
        "constancy": s.cal_constancy,
        "truth": s.truth_cal,
    }
    t0, t1 = int(s.t_ns[0]), int(s.t_ns[-1])
    summary = {
        "format": "rocket_ads postflight summary",
        "version": 1,
        "run": s.meta,
        "samples": {
            "n_gyro": s.n,
            "n_pre_start": 0 if s.pre is None else s.pre.n,
            "n_attitude_rows": s.n + (0 if s.pre is None else s.pre.n),
            "t_start_ns": t0,
            "t_end_ns": t1,
            "t_start_utc": _iso(t0),
            "t_end_utc": _iso(t1),
            "duration_s": (t1 - t0) * 1e-9,
            "n_tam_innovations": int(s.tam_t_ns.size),
            "n_dss_innovations": int(s.dss_t_ns.size),
            "n_calibration_history": int(s.cal_filt_t_ns.size),
            "has_truth": s.has_truth,
            "truth": s.truth_coverage() if s.has_truth else None,
        },
        "nis": s.nis_stats(),
        "error_statistics": s.error_stats(from_t),
        "error_statistics_all": s.error_stats(None),
        "calibration": cal,
        "calibration_errors": s.calibration_errors(),
    }
    return dict(_jsonable(summary))


def write_summary(
    solution: PostflightSolution, path: Path, extra: dict[str, Any] | None = None
) -> None:
    """Write :func:`build_summary` (plus ``extra`` top-level keys) as strict JSON."""
    summary = build_summary(solution)
    if extra:
        summary.update(_jsonable(extra))
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, allow_nan=False)
        fh.write("\n")


# ---------------------------------------------------------------------------- bag
def solution_typestore() -> Any:
    """The project's typestore (ROS 2 Jazzy + ``rocket_ads/msg/*``, :func:`bag_io.typestore`)."""
    from rocket_ads import bag_io

    ts = bag_io.typestore()
    if CALIBRATION_MSGTYPE not in ts.types:  # pragma: no cover - msg file missing
        raise RuntimeError(f"{CALIBRATION_MSGTYPE} not registered: rocket_ads/msg/Calibration.msg")
    return ts


def odometry_covariances(
    q: F64,
    P_att_body: F64,
    sigma_w: F64 | None,
    pos_sigma: F64 | None,
) -> tuple[F64, F64]:
    """6x6 pose and twist covariances of the Odometry messages, ``(N, 6, 6)`` each.

    Pose: ``[0:3, 0:3] = diag(pos_sigma^2)`` or ``[0, 0] = -1`` (unknown);
    ``[3:6, 3:6] = A(q)^T P_att_body A(q)`` (attitude error in ECI axes).
    Twist: ``[0, 0] = -1`` (linear velocity not estimated); ``[3:6, 3:6] = diag(sigma_w^2)``
    or ``[3, 3] = -1`` (unknown).

    Args:
        q: attitude ``(N, 4)``; ``P_att_body``: attitude-error covariance, body axes,
            ``(N, 3, 3)`` [rad^2]; ``sigma_w``: rate 1-sigma ``(N, 3)`` [rad/s] or ``None``;
            ``pos_sigma``: ECI position 1-sigma ``(N, 3)`` [m] or ``None``.
    """
    n = q.shape[0]
    a = attitude_matrix(q)
    p_eci = np.einsum("nji,njk,nkl->nil", a, P_att_body, a)
    p_eci = 0.5 * (p_eci + np.swapaxes(p_eci, -1, -2))
    idx = np.arange(3)
    pose = np.zeros((n, 6, 6))
    if pos_sigma is None:
        pose[:, 0, 0] = -1.0
    else:
        known = np.all(np.isfinite(pos_sigma), axis=1)
        pose[:, idx, idx] = np.where(known[:, None], pos_sigma * pos_sigma, 0.0)
        pose[~known, 0, 0] = -1.0  # no covariance at these stamps
    pose[:, 3:, 3:] = p_eci
    twist = np.zeros((n, 6, 6))
    twist[:, 0, 0] = -1.0
    if sigma_w is None:
        twist[:, 3, 3] = -1.0
    else:
        twist[:, 3 + idx, 3 + idx] = sigma_w * sigma_w
    return pose, twist


_TEMPLATES: dict[int, bytes] = {}


def _odometry_template(ts: Any) -> bytes:
    """CDR of an all-zero Odometry with the fixed frame ids (the layout the batch fills);
    cached per typestore."""
    hit = _TEMPLATES.get(id(ts))
    if hit is None:
        hit = _TEMPLATES[id(ts)] = _odometry_template_uncached(ts)
    return hit


def _odometry_template_uncached(ts: Any) -> bytes:
    t = ts.types
    msg = t[ODOMETRY_MSGTYPE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="eci"
        ),
        child_frame_id="body",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0),
            ),
            covariance=np.zeros(36),
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=np.zeros(36),
        ),
    )
    return bytes(ts.serialize_cdr(msg, ODOMETRY_MSGTYPE))


_ODOM_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36  # position, orientation, pose cov, linear, angular, cov


def odometry_cdr_batch(
    ts: Any,
    t_ns: NDArray[np.int64],
    q: F64,
    w: F64,
    pos: F64 | None,
    pose_cov: F64,
    twist_cov: F64,
) -> NDArray[np.uint8]:
    """CDR payloads of ``N`` Odometry messages at once, ``(N, L)`` uint8.

    With the frame ids fixed, the little-endian CDR of ``nav_msgs/Odometry`` is a fixed-size
    record: 4-byte encapsulation header, ``int32 sec, uint32 nanosec`` at bytes 4..12, the two
    strings, then (8-aligned) the 85 float64 of pose, pose covariance, twist and twist
    covariance as the record's tail.  The template comes from the typestore's serializer; the
    stamps and doubles are written into copies of it (about 50x faster than serialising each
    message; the tests compare against ``serialize_cdr``).
    """
    tmpl = np.frombuffer(_odometry_template(ts), dtype=np.uint8)
    if tmpl[1] != 1:  # CDR_LE
        raise RuntimeError("unexpected CDR encapsulation (expected little-endian)")
    n = t_ns.shape[0]
    sec, nsec = np.divmod(t_ns.astype(np.int64), _NS)
    if sec.size and (sec.min() < -(2**31) or sec.max() > _INT32_MAX):
        raise ValueError("stamps outside the int32 seconds range of builtin_interfaces/Time")
    out = np.tile(tmpl, (n, 1))
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    d = np.zeros((n, _ODOM_DOUBLES), dtype="<f8")
    if pos is not None:
        d[:, 0:3] = pos
    d[:, 3:7] = q
    d[:, 7:43] = pose_cov.reshape(n, 36)
    d[:, 46:49] = w
    d[:, 49:85] = twist_cov.reshape(n, 36)
    off = tmpl.size - 8 * _ODOM_DOUBLES
    out[:, off:] = d.view(np.uint8).reshape(n, 8 * _ODOM_DOUBLES)
    return out


def _stored(topic: str) -> str:
    """Topic name as stored in the bag: absolute, like ``ros2 bag record`` and ``bag_io``."""
    return "/" + topic.lstrip("/")


def _calibration_msg(ts: Any, t_ns: int, s: PostflightSolution, v: F64, sig: F64, src: str):
    t = ts.types
    sec, nsec = divmod(int(t_ns), _NS)
    return t[CALIBRATION_MSGTYPE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="body"
        ),
        names=list(s.cal_names),
        values=np.asarray(v, dtype=np.float64),
        sigmas=np.asarray(sig, dtype=np.float64),
        units=list(s.cal_units),
        source=src,
    )


def calibration_cdr_batch(
    ts: Any,
    s: PostflightSolution,
    t_ns: NDArray[np.int64],
    values: F64,
    sigmas: F64,
    source: str,
) -> list[bytes]:
    """CDR payloads of ``M`` Calibration messages of one ``source`` at once.

    With the names, units, source and frame id fixed the message has a fixed layout: the first
    message is serialised by the typestore, the offsets of ``values`` and ``sigmas`` are
    located with a probe message, and the stamps and the ``(M, 26)`` values / sigmas are
    written into copies (the tests compare against ``serialize_cdr``).
    """
    m = int(np.asarray(t_ns).shape[0])
    if m == 0:
        return []
    k = len(s.cal_names)

    def one(t: int, v: Any, sg: Any) -> bytes:
        return bytes(
            ts.serialize_cdr(_calibration_msg(ts, t, s, v, sg, source), CALIBRATION_MSGTYPE)
        )

    probe_v = 1.0 + np.arange(k) * 2.0**-20
    probe_s = -1.0 - np.arange(k) * 2.0**-20
    probe = one(0, probe_v, probe_s)
    tmpl = np.frombuffer(one(0, np.zeros(k), np.zeros(k)), dtype=np.uint8)
    ov = probe.find(probe_v.astype("<f8").tobytes())
    os_ = probe.find(probe_s.astype("<f8").tobytes())
    if ov < 0 or os_ < 0 or tmpl[1] != 1 or len(probe) != tmpl.size:
        return [one(int(t), values[i], sigmas[i]) for i, t in enumerate(np.asarray(t_ns).tolist())]
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), _NS)
    if sec.min() < -(2**31) or sec.max() > _INT32_MAX:
        raise ValueError("stamps outside the int32 seconds range of builtin_interfaces/Time")
    out = np.tile(tmpl, (m, 1))
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(m, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(m, 4)
    for off, arr in ((ov, values), (os_, sigmas)):
        a = np.ascontiguousarray(np.asarray(arr, dtype="<f8").reshape(m, k))
        out[:, off : off + 8 * k] = a.view(np.uint8).reshape(m, 8 * k)
    return [r.tobytes() for r in out]


def _solution_bag_writer_class() -> Any:
    from rocket_ads import bag_io
    from rocket_ads.record import FastMcapWrite

    class SolutionBagWriter(bag_io.BagWriter):
        """:class:`bag_io.BagWriter` with :class:`rocket_ads.record.FastMcapWrite` for MCAP.

        Same bytes, counts and checksums (``rocket_ads.digest``) as ``BagWriter.write_raw``;
        falls back to it when the fast path does not apply (SQLite3, other internals).
        """

        def __enter__(self) -> Any:
            super().__enter__()
            self._fast = None
            digest = getattr(bag_io, "_message_digest", None)
            mod = getattr(bag_io, "_MOD", None)
            inner = getattr(self, "_writer", None)
            if (
                digest is not None
                and mod is not None
                and inner is not None
                and isinstance(getattr(self, "_conns", None), dict)
                and isinstance(getattr(self, "_digest", None), dict)
            ):
                self._fast = FastMcapWrite.of(inner)
                self._hash, self._mod = digest, mod
            return self

        def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
            fast = self._fast
            conn = self._conns.get(topic)
            if fast is None or conn is None:
                super().write_raw(topic, t_ns, data)
                return
            fast.write(conn, int(t_ns), data)
            self.counts[topic] += 1
            # the order-independent sum; reduced modulo 2^256 before the writer stores it
            self._digest[topic] += self._hash(t_ns, data)

        def __exit__(self, *exc: Any) -> None:
            if self._fast is not None:
                for k, v in self._digest.items():
                    self._digest[k] = v % self._mod
            super().__exit__(*exc)

    return SolutionBagWriter


def _SolutionBagWriter(path: Path, *, storage: str, typestore: Any) -> Any:  # noqa: N802
    """A :class:`bag_io.BagWriter` for the solution bag (fast MCAP path, see above)."""
    global _SOLUTION_WRITER
    if _SOLUTION_WRITER is None:
        _SOLUTION_WRITER = _solution_bag_writer_class()
    return _SOLUTION_WRITER(path, storage=storage, typestore=typestore)


_SOLUTION_WRITER: Any = None


def write_solution_bag(
    solution: PostflightSolution,
    path: Path,
    *,
    storage: str = "mcap",
    progress: Progress | None = None,
) -> dict[str, int]:
    """Write the solution bag (see the module docstring for the message layout).

    Topics: ``ads/filtered/odometry`` and ``ads/smoothed/odometry`` (one message per gyro
    sample; the smoothed one also before the start, from ``solution.pre``),
    ``ads/calibration`` (the filter history with ``source="filter"`` and one final message
    with the smoothed values, ``source="smoother"``, stamped at the last sample).
    Topics are stored with a leading ``/`` (``/ads/filtered/odometry``, as ``ros2 bag record``
    names them).  Messages are written in stamp order; bag log time = ``header.stamp``.  Written
    through :class:`rocket_ads.bag_io.BagWriter`, which embeds the full message definitions
    (the custom Calibration one included).

    Args:
        path: the bag directory (must not exist).
        storage: ``"mcap"`` or ``"sqlite3"``.

    Returns:
        Message counts per topic.
    """
    if storage not in ("mcap", "sqlite3"):
        raise ValueError(f"bag storage must be 'mcap' or 'sqlite3', got {storage!r}")
    s = solution
    ts = solution_typestore()
    pre = s.pre if s.pre is not None and s.pre.n else None
    # odometry streams: (stamps, P_att, q, w, sigma_w, pos, pos_sigma); 3 = the smoothed
    # solution before the start (on the smoothed topic, ahead of stream 1)
    sources: list[tuple[Any, ...]] = [
        (s.t_ns, s.P_att("filter"), s.q_filt, s.w_filt, s.sigma_w_filt, s.pos_eci, s.pos_sigma),
        (s.t_ns, s.P_att("smoother"), s.q_smooth, s.w_smooth, s.sigma_w_smooth, s.pos_eci,
         s.pos_sigma),
    ]  # fmt: skip
    if pre is not None:
        sources.append((pre.t_ns, pre.P_att, pre.q, pre.w, pre.sigma_w, pre.pos_eci,
                        pre.pos_sigma))  # fmt: skip

    def payload_block(st: int, blk: int) -> NDArray[np.uint8]:
        """Odometry CDR of samples ``[blk B, (blk + 1) B)`` of stream ``st`` (0: filter,
        1: smoother, 3: the smoother before the start)."""
        t, P, q, w, sw, pe, ps = sources[st if st < 2 else 2]
        a, b = blk * BAG_BLOCK, min(t.shape[0], (blk + 1) * BAG_BLOCK)
        pose_cov, twist_cov = odometry_covariances(
            q[a:b],
            P[a:b],
            None if sw is None else sw[a:b],
            None if ps is None else ps[a:b],
        )
        pos = None if pe is None else pe[a:b]
        return odometry_cdr_batch(ts, t[a:b], q[a:b], w[a:b], pos, pose_cov, twist_cov)

    cal_msgs = calibration_cdr_batch(ts, s, s.cal_filt_t_ns, s.cal_filt, s.cal_filt_sigma, "filter")
    t_end = int(max(s.t_ns[-1], s.cal_filt_t_ns[-1] if s.cal_filt_t_ns.size else s.t_ns[-1]))
    cal_msgs.append(
        bytes(ts.serialize_cdr(
            _calibration_msg(ts, t_end, s, s.cal_smooth, s.cal_smooth_sigma, "smoother"),
            CALIBRATION_MSGTYPE,
        ))
    )  # fmt: skip
    cal_t = np.concatenate([s.cal_filt_t_ns, [t_end]]).astype(np.int64)

    # merge the streams in stamp order (ties: filtered, smoothed, calibration; the pre-start
    # part precedes everything); the odometry payloads are built block by block as the merge
    # reaches them (each block once)
    n = s.n
    n_pre = 0 if pre is None else pre.n
    pre_t = np.empty(0, np.int64) if pre is None else pre.t_ns
    stamps = np.concatenate([s.t_ns, s.t_ns, cal_t, pre_t])
    stream = np.concatenate([
        np.zeros(n, np.int8), np.ones(n, np.int8), np.full(cal_t.size, 2, np.int8),
        np.full(n_pre, 3, np.int8),
    ])  # fmt: skip
    index = np.concatenate([np.arange(n), np.arange(n), np.arange(cal_t.size), np.arange(n_pre)])
    order = np.lexsort((stream, stamps))
    total = order.size
    step = max(1, total // 50)
    topics = [_stored(TOPIC_FILTERED), _stored(TOPIC_SMOOTHED), _stored(TOPIC_CALIBRATION),
              _stored(TOPIC_SMOOTHED)]  # fmt: skip
    blocks: list[Any] = [None, None, None, None]
    current = [-1, -1, -1, -1]
    with _SolutionBagWriter(path, storage=storage, typestore=ts) as writer:
        writer.add_topic(topics[0], ODOMETRY_MSGTYPE)
        writer.add_topic(topics[1], ODOMETRY_MSGTYPE)
        writer.add_topic(topics[2], CALIBRATION_MSGTYPE)
        write = writer.write_raw
        for a in range(0, total, step):
            ks = order[a : a + step]
            for st, i, t in zip(stream[ks].tolist(), index[ks].tolist(), stamps[ks].tolist()):
                if st == 2:
                    data: Any = cal_msgs[i]
                else:
                    blk = i // BAG_BLOCK
                    if blk != current[st]:
                        blocks[st] = payload_block(st, blk)
                        current[st] = blk
                    data = blocks[st][i - blk * BAG_BLOCK].data
                write(topics[st], t, data)
            if progress is not None:
                progress(a / total)
    if progress is not None:
        progress(1.0)
    return {TOPIC_FILTERED: n, TOPIC_SMOOTHED: n + n_pre, TOPIC_CALIBRATION: int(cal_t.size)}


# ---------------------------------------------------------------------------- the folder
def _make_tmp_dir(out_dir: Path) -> Path:
    """Create ``out_dir.parent / ".NAME.tmp-XXXXXXXX"`` (``os.mkdir``: honours the umask,
    unlike ``tempfile.mkdtemp``'s 0700, so the renamed products keep normal permissions)."""
    for _ in range(100):
        tmp = out_dir.parent / f".{out_dir.name}.tmp-{uuid.uuid4().hex[:8]}"
        try:
            os.mkdir(tmp)
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"could not create a temporary folder next to {out_dir}")


class OutputDirError(ValueError):
    """The products cannot go where asked without removing or writing into something that
    is not a previous products folder (:func:`check_out_dir`)."""


def check_out_dir(
    out_dir: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str] | None] = ()
) -> Path:
    """Check that writing the products into ``out_dir`` can damage nothing.

    The products folder is replaced as a whole on success, so it may only be a path that
    does not exist, an empty folder, or a previous products folder: one whose
    ``summary.json`` lists (``products.files``) every entry in it.  It may neither be, lie
    inside nor contain one of ``inputs`` (the bag, record, params or trajectory file of the
    run; a rosbag2 storage file stands for its bag folder; ``None`` entries are skipped),
    which the replacement would delete or write into, nor the current directory, nor be a
    symbolic link (the replacement would move the link, not the folder).

    Args:
        out_dir: the products folder asked for.
        inputs: the run's input paths.

    Returns:
        ``out_dir`` as an absolute path.

    Raises:
        OutputDirError: naming ``out_dir`` and what it would damage.
    """
    out = Path(os.path.abspath(out_dir))  # "a/.." shown as what it names
    if out.is_symlink():
        raise OutputDirError(
            f"output folder {out} is a symbolic link; give the folder it points to "
            f"({out.resolve()}) or another --out"
        )
    real = out.resolve()
    if Path.cwd().resolve().is_relative_to(real):
        raise OutputDirError(
            f"output folder {out} is or contains the current directory, which the products "
            "would replace; choose another --out"
        )
    for inp in inputs:
        if inp is None:
            continue
        src = Path(inp).resolve()
        if src.is_file() and (src.parent / "metadata.yaml").is_file():
            src = src.parent  # a rosbag2 storage file: its bag folder is the input
        if real == src or src.is_relative_to(real) or real.is_relative_to(src):
            rel = "is" if real == src else "contains" if src.is_relative_to(real) else "lies in"
            raise OutputDirError(
                f"output folder {out} {rel} the input {Path(inp)}: writing the products there "
                "would delete or change it; choose another --out"
            )
    if not out.exists() and not out.is_symlink():
        return out
    if not out.is_dir():
        raise OutputDirError(f"output folder {out} exists and is not a directory")
    entries = sorted(os.listdir(out))
    if not entries:
        return out
    listed: set[str] = set()
    try:
        with open(out / "summary.json", encoding="utf-8") as fh:
            listed = set(json.load(fh)["products"]["files"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    foreign = [e for e in entries if e not in listed]
    if foreign:
        what = "is not a products folder" if not listed else "holds more than its products"
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        shown = ", ".join(foreign[:5]) + more
        raise OutputDirError(
            f"output folder {out} exists and {what} ({shown}); the products replace the whole "
            "folder, so choose another --out or remove it yourself"
        )
    return out


def _replace_dir(tmp: Path, out_dir: Path) -> None:
    """Rename ``tmp`` to ``out_dir``; an existing ``out_dir`` is moved aside first and deleted
    only after the new one is in place (restored if the rename fails)."""
    if not out_dir.exists():
        os.rename(tmp, out_dir)
        return
    old = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
    os.rename(out_dir, old)
    try:
        os.rename(tmp, out_dir)
    except BaseException:
        os.rename(old, out_dir)
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_products(
    solution: PostflightSolution,
    out_dir: str | os.PathLike[str],
    *,
    bag_storage: str = "mcap",
    plots: bool = True,
    progress: Progress | None = None,
    parallel_plots: bool = True,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
) -> Path:
    """Write every postflight product into ``out_dir``, atomically.

    Args:
        solution: the processed flight.
        out_dir: the products folder (created, or replaced as a whole on success; it must
            pass :func:`check_out_dir`).
        bag_storage: ``"mcap"`` (default) or ``"sqlite3"`` for ``solution/``.
        plots: also render the PNG plots (:mod:`rocket_ads.postflight.plots`).
        parallel_plots: render them in a forked process while the CSV files and the bag are
            written (Linux; see :class:`_PlotJob`); same files either way.
        progress: optional callback receiving the completed fraction in ``[0, 1]``.
        inputs: the run's input paths, which ``out_dir`` must keep clear of.

    Returns:
        The products folder.

    Raises:
        OutputDirError: ``out_dir`` fails :func:`check_out_dir` (checked before and after
            the products are built; nothing is written then).
        Exception: whatever failed while writing; ``out_dir`` is then untouched and no
            temporary folder is left behind.
    """
    inputs = tuple(inputs)
    out = check_out_dir(out_dir, inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    stages = _Stages(progress, {"csv": 1.0, "bag": 4.0, "plots": 3.0 if plots else 0.0})
    tmp = _make_tmp_dir(out)
    t_start = time.perf_counter()
    job: _PlotJob | None = None
    try:
        if plots and parallel_plots:
            job = _PlotJob.start(solution, tmp)
        write_attitude_csv(solution, tmp / "attitude.csv")
        write_calibration_csv(solution, tmp / "calibration.csv")
        stages.sub("csv")(1.0)
        counts = write_solution_bag(
            solution, tmp / "solution", storage=bag_storage, progress=stages.sub("bag")
        )
        pngs: list[str] = []
        if plots:
            names = job.result() if job is not None else None
            job = None
            if names is None:  # serial (no fork, or the plot process did not answer)
                from rocket_ads.postflight import plots as plotting

                names = [p.name for p in plotting.write_plots(solution, tmp, stages.sub("plots"))]
            pngs = names
            stages.sub("plots")(1.0)
        files = sorted(p.name for p in tmp.iterdir()) + ["summary.json"]
        write_summary(
            solution,
            tmp / "summary.json",
            extra={
                "products": {
                    "files": sorted(files),
                    "bag_storage": bag_storage,
                    "bag_messages": counts,
                    "plots": pngs,
                    "write_time_s": time.perf_counter() - t_start,
                }
            },
        )
        check_out_dir(out, inputs)  # the folder may have changed during the run
        _replace_dir(tmp, out)
    except BaseException:
        if job is not None:
            job.kill()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if progress is not None:
        progress(1.0)
    return out


class _PlotJob:
    """The PNG plots rendered in a forked child process while the parent writes the rest.

    ``fork`` shares the solution's arrays copy-on-write (nothing is pickled or re-imported);
    the child disables the garbage collector (it must not finalise anything it inherited, such
    as ROS handles), renders :func:`plots.write_plots` into the temporary folder, sends back the
    file names -- or the exception, which :meth:`result` re-raises in the parent -- and leaves
    with ``os._exit``.  Without ``os.fork`` (or when forking fails) :meth:`start` returns
    ``None`` and the caller renders in-process; a child that does not answer within
    :data:`PLOT_TIMEOUT_S` is killed and the caller renders in-process too.
    """

    def __init__(self, pid: int, fd: int) -> None:
        self.pid = pid
        self.fd = fd

    @staticmethod
    def start(solution: PostflightSolution, tmp: Path) -> _PlotJob | None:
        import gc
        import pickle
        import sys

        if not hasattr(os, "fork") or not sys.platform.startswith("linux"):
            return None
        r, w = os.pipe()
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
        except OSError:
            os.close(r)
            os.close(w)
            return None
        if pid == 0:  # pragma: no cover - the child (exercised by the tests through the parent)
            code = 0
            try:
                gc.disable()
                os.close(r)
                from rocket_ads.postflight import plots as plotting

                paths = plotting.write_plots(solution, tmp)
                payload = pickle.dumps(("ok", [p.name for p in paths]))
            except BaseException as exc:  # noqa: BLE001 - handed to the parent
                code = 1
                try:
                    payload = pickle.dumps(("error", exc))
                except Exception:  # noqa: BLE001
                    payload = pickle.dumps(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))
            try:
                view = memoryview(payload)
                while view:
                    view = view[os.write(w, view) :]
            finally:
                os._exit(code)
        os.close(w)
        return _PlotJob(pid, r)

    def result(self) -> list[str] | None:
        """The written file names (re-raises the child's exception); ``None`` = render serially."""
        import pickle
        import select

        chunks: list[bytes] = []
        deadline = time.monotonic() + PLOT_TIMEOUT_S
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                    self.kill()
                    return None
                data = os.read(self.fd, 1 << 16)
                if not data:
                    break
                chunks.append(data)
        finally:
            os.close(self.fd)
            self.fd = -1
        os.waitpid(self.pid, 0)
        self.pid = 0
        if not chunks:  # the child died without answering (e.g. a signal): render serially
            return None
        kind, value = pickle.loads(b"".join(chunks))  # noqa: S301 - our own child
        if kind == "error":
            raise value
        return list(value)

    def kill(self) -> None:
        """Stop the child (idempotent)."""
        import signal

        if self.pid:
            try:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
            except OSError:
                pass
            self.pid = 0
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


#: seconds the plot process may take before the plots are rendered in-process instead
PLOT_TIMEOUT_S = 120.0
