"""Streaming driver of the MEKF: samples in, filter steps out, same numbers as the batch API.

:class:`StreamingFilter` takes the sensor samples one at a time (``add_gyro``, ``add_mag``,
``add_sun``), in any interleaving across topics, and runs the numba kernel of
:mod:`rocket_ads.estimation.mekf` (``mekf._kernel``, the batch filter's own per-step loop) over
the samples that have become *final*.  It gives the same estimates as
:func:`mekf.run_filter` on the same inputs (to the last bits: both run the same kernel on
the same numbers; the tests compare to 1e-12), including the start at the first valid sun
reading and the NIS-watched re-initialisation of MODEL.md section 8.

Finality and the reorder window
-------------------------------
``advance(until_t_ns)`` declares that no sample with a stamp ``<= until_t_ns`` will arrive any
more (the node calls it with ``latest stamp seen - reorder_window``); the filter then runs
every step it can.  A step at ``t_k`` is run (update at ``t_k`` *and* propagation to
``t_{k+1}``) once ``t_{k+1}`` is final, so the newest final step waits for its successor.
Steps after the newest final gyro sample wait for a later gyro sample: the batch filter drops
measurements after the last gyro stamp, and :meth:`finish` does the same.  ``finish()`` makes
everything final and runs to the end.

Rejected input (counted per topic and reason in :class:`Rejections`, logged, never raised):

* ``late`` -- stamp ``<=`` the last ``until`` (older than the reorder window);
* ``out_of_order`` -- stamp below the previous accepted stamp of the same topic;
* ``duplicate`` -- stamp equal to the previous accepted stamp of the same topic;
* ``non_finite`` -- NaN or infinite values;
* ``no_position`` -- (with a reference model) the stamp is outside the position track;
* ``after_last_gyro`` -- TAM/DSS samples after the last gyro sample (dropped by :meth:`finish`,
  as in the batch filter);
* ``sun_not_usable`` -- DSS reading with the sun occulted by the Earth (the batch filter does
  not use these either).

The batch filter keeps a duplicated gyro stamp (the last sample wins) and turns a non-finite
TAM reading into a step without an update; the streaming filter rejects both instead (so on
such inputs the two differ by design).

Start, re-initialisation and latency
------------------------------------
Before the start only the last few gyro samples and TAM readings are kept for the filter
(and, for the products, the gyro of the last ``pre_start_s`` before the first step: the
first emitted chunk carries it in ``pre_t_ns`` / ``pre_gyro``).  The start is
tried on each final valid sun reading (initialised by ``mekf._initial_state``, the batch
function: it needs the TAM reading nearest in time, so it waits until that one is known).
While the start is watched (the first ``reinit_check_s`` seconds after it, when
``reinit_check_s > 0`` and fewer than ``max_reinit`` re-initialisations were made) the steps
are computed but **held back**: if the windowed NIS flags a bad start they are discarded and
the filter restarts on the next sun reading, exactly as :func:`mekf.run_filter` does, so a bad
start's steps are never emitted.  The latency of the first emitted step is therefore
``reinit_check_s`` (20 s by default) plus the reorder window; once the start is accepted the
latency is the reorder window plus one step (plus one more gyro sample with ``gyro_sample``
``instantaneous`` / ``mean``, whose held rate needs the next reading; plus, with a
:class:`StreamingReference`, the position look-ahead).  ``gyro_index`` of a step counts the
gyro samples in arrival order, rejected ones included (= the index in the input bag's imu
topic when it is played in order), unless ``add_gyro`` is given explicit indices.

Explicit start: ``start=(t_ns, q0)`` reproduces ``mekf.run_filter(init=(t_ns, q0))``: no
initializer and no re-initialisation; the first step is the first sample stamp at or after
``t_ns``, with attitude ``q0``, the configured ``cal0`` and ``P0`` (``FilterConfig.p0(None)``);
samples before it are dropped.  The two-pass start of :mod:`rocket_ads.estimation.pilot` uses
it.

``dt_gyro`` (the initializer's nominal gyro interval) is the median of the positive gyro
intervals seen up to the start (and, for a re-acquisition after a lost gyro hole,
``FilterConfig.reacquire_deg``, up to it); the batch filter takes the median over the whole
flight.  Both are the same for a regularly sampled gyro.

Reference vectors
-----------------
Each TAM/DSS sample needs the reference field / sun direction at its stamp.  Either the
caller passes them (``add_mag(t, B, B_eci)``, ``add_sun(t, xc, S_eci, ok)``) or the filter is
given a reference model: any object with ``field_eci(t_ns)``, ``sun_eci(t_ns)``,
``sun_visible(t_ns)`` (e.g. :class:`rocket_ads.reference.ReferenceModel` over a known track)
and optionally ``covered_until()`` (finality is then limited to stamps the model can evaluate
finally) and ``finish()``.  :class:`StreamingReference` builds the model from position samples
as they arrive (``gps/fix``) and reproduces :class:`ReferenceModel` on the whole track (to
~1e-16 relative: the not-a-knot cubic spline is evaluated on a window of knots around the
stamps, ``lookahead`` knots beyond them, whose influence decays as 0.27 per knot).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.estimation import initializer as _init
from rocket_ads.estimation import mekf
from rocket_ads.estimation.mekf import FilterConfig, FilterResult, InitAttempt, StepArrays
from rocket_ads.sensors.gyro import (
    BRIDGE_NODES,
    HOLE_HISTORY,
    HOLE_WINDOW_S,
    bridge_rates,
    hole_candidates,
    interval_rates,
    lost_holes,
    measured_hole_variances,
)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

__all__ = [
    "Rejections",
    "StepChunk",
    "StreamingFilter",
    "StreamingReference",
    "arrival_order",
    "concat_chunks",
    "feed",
    "TOPICS",
]

#: topic keys of the streaming filter (the reference model's positions are ``gps``).
TOPICS = ("gyro", "mag", "sun", "gps")

_NEVER = -(2**63)
_FOREVER = 2**63 - 1
#: steps per kernel call (bounds the per-call output arrays, ~9 kB per step)
MAX_CHUNK = 2048
#: default span of gyro before the first step carried in the first chunk [s] (a sounding
#: rocket's launch to nose-cone ejection: IMEF's 65 s; the pad time before is not kept)
PRE_START_S = 120.0
#: default continuation of a position track that ends before the sensors [s]
#: (:class:`StreamingReference` ``extend_s``; the estimator's ``position_extrapolation_s``)
POSITION_EXTRAPOLATION_S = 600.0
_PRE_MARGIN_NS = 30_000_000_000  # reorder window, TAM wait of a start (generous)


# ============================================================================ rejections


class Rejections:
    """Counter of rejected samples by topic and reason, with rate-limited logging.

    Args:
        log: called with a one-line message for the first ``max_logged`` rejections of each
            (topic, reason) and then for every 1000th; ``None`` = silent.
        max_logged: see ``log``.
        names: topic key -> topic name for the messages (``gyro`` -> ``imu/data_raw``).

    Attributes:
        counts: ``{topic: {reason: count}}``.
        first: ``{(topic, reason): (t_ns, detail)}`` of the first occurrence.
        examples: the first ``max_logged`` messages per (topic, reason), as logged.
    """

    def __init__(
        self,
        log: Callable[[str], None] | None = None,
        max_logged: int = 5,
        names: dict[str, str] | None = None,
    ) -> None:
        self.log = log
        self.max_logged = max_logged
        self.names: dict[str, str] = dict(names or {})
        self.counts: dict[str, dict[str, int]] = {}
        self.first: dict[tuple[str, str], tuple[int, str]] = {}
        self.examples: dict[tuple[str, str], list[str]] = {}

    def message(self, topic: str, reason: str, t_ns: int, detail: str = "") -> str:
        """The one-line message of a rejection: topic name, stamp (UTC ISO and ns), reason."""
        from rocket_ads.estimation.validation import stamp_text

        name = self.names.get(topic, topic)
        extra = f" ({detail})" if detail else ""
        return f"rejected {name} sample at stamp {stamp_text(t_ns)}: {reason}{extra}"

    def add(self, topic: str, reason: str, t_ns: int, detail: str = "", n: int = 1) -> None:
        """Count ``n`` rejections of ``topic`` samples for ``reason`` (first at ``t_ns``)."""
        if n <= 0:
            return
        per = self.counts.setdefault(topic, {})
        before = per.get(reason, 0)
        per[reason] = before + n
        self.first.setdefault((topic, reason), (int(t_ns), detail))
        logged = before < self.max_logged
        if logged or (before + n) // 1000 > before // 1000:
            text = self.message(topic, reason, t_ns, detail)
            if n > 1:
                text += f" and {n - 1} more"
            if logged:
                self.examples.setdefault((topic, reason), []).append(text)
            if self.log is not None:
                self.log(f"{text} [{before + n} so far]")

    def merge(self, other: Rejections) -> None:
        """Add the counts (and first occurrences, examples) of another counter."""
        for topic, per in other.counts.items():
            mine = self.counts.setdefault(topic, {})
            for reason, n in per.items():
                mine[reason] = mine.get(reason, 0) + n
        for key, v in other.first.items():
            self.first.setdefault(key, v)
        for key, lst in other.examples.items():
            self.examples.setdefault(key, []).extend(lst)

    def total(self, topic: str | None = None) -> int:
        """Total rejections (of one topic, or all)."""
        if topic is not None:
            return sum(self.counts.get(topic, {}).values())
        return sum(sum(v.values()) for v in self.counts.values())

    def as_dict(self) -> dict[str, dict[str, int]]:
        """A JSON-ready copy of :attr:`counts`."""
        return {t: dict(v) for t, v in self.counts.items()}

    def examples_dict(self) -> dict[str, dict[str, list[str]]]:
        """``{topic: {reason: [first messages]}}`` (JSON-ready)."""
        out: dict[str, dict[str, list[str]]] = {}
        for (topic, reason), lst in self.examples.items():
            out.setdefault(topic, {})[reason] = list(lst)
        return out


# ============================================================================ reference


def _split_eval(
    t: I64, beyond: B8, base: Any, ext: Any, width: int, before: Any = None, pre: Any = None
) -> Any:
    from rocket_ads.reference import split_eval

    return split_eval(t, beyond, base, ext, width, before, pre)


#: fixes the start's continuation needs before it is built: its fit's 3 and the 4 of the
#: track that anchor its splines (``reference._TAIL``), as the whole-track model has them
_START_SAMPLES = 4


class StreamingReference:
    """The :class:`rocket_ads.reference.ReferenceModel` of a growing position track.

    Positions are added in stamp order (``add_position``); a stamp can be evaluated *finally*
    once ``lookahead`` position samples beyond it are known (:meth:`covered_until`), or after
    :meth:`finish`.  The IGRF field is computed once per position sample (same epoch rule as
    ``ReferenceModel``: the first position stamp) and the not-a-knot cubic splines of the ECEF
    position and field are built on a window of samples around the queried stamps with
    ``lookahead`` samples of margin on each side (the true ends where the window reaches
    them), with the same time origin as the whole-track model; the rotation to ``eci``, the
    sun and the occultation use the same functions as ``ReferenceModel``.

    With ``extend_s`` the track is continued on its ballistic arcs as ``ReferenceModel``
    does: after its end by :meth:`finish`, before its start once the samples of the start's
    fit are in (the first ``FIT_S`` = 20 s, at least 4 fixes; until then readings before the
    track wait, :meth:`start_wait_before`); a gap over ``GAP_S`` is filled as
    ``ReferenceModel`` fills it once the fixes of its far side's fit are in (``FIT_S`` after
    the gap; until then nothing from ``lookahead`` samples before the gap on is final) --
    decided at once where the fixes before it are ballistic (no fill).

    IGRF (``ppigrf``) costs ~30 ms per call whatever the number of points (it reads its
    coefficient file each time), so positions are taken into the model in blocks of
    ``block`` samples (:meth:`covered_until` advances block-wise until :meth:`finish`).

    Args:
        lookahead: margin in position samples (24: the far samples' influence is below
            ~1e-14 of the field's local spline curvature term; at 10 Hz a 2.4 s latency).
        epoch: IGRF coefficient epoch (default: the first position stamp).
        block: position samples per IGRF evaluation (16: at 10 Hz up to 1.6 s more latency).
    """

    def __init__(
        self,
        lookahead: int = 24,
        epoch: datetime | None = None,
        block: int = 16,
        extend_s: float = 0.0,
    ) -> None:
        if lookahead < 2:
            raise ValueError("StreamingReference: lookahead must be >= 2")
        self.lookahead = int(lookahead)
        self.extend_s = float(extend_s)
        #: the track's ballistic continuation, built by :meth:`finish` (``extend_s > 0``;
        #: ``ReferenceModel(extend_s=...)``'s, from the same samples)
        self.extension: Any = None
        #: the continuation before the track's start, built once the samples it is fitted
        #: to are in (the first ``FIT_S`` seconds, at least 3) or by :meth:`finish`
        self.start_extension: Any = None
        self._start_done = extend_s <= 0
        self.block = max(1, int(block))
        self._epoch = epoch
        self.epoch: datetime | None = None
        #: the spline's knots: the measured samples and the gaps' fills
        self._t: list[int] = []
        self._llh: list[tuple[float, float, float]] = []
        #: the measured samples
        self._mt: list[int] = []
        self._mllh: list[tuple[float, float, float]] = []
        #: the gaps not yet filled: (measured index of the gap's first fix, decided by the
        #: fixes before it alone: ``gap_decided_early``, known once the gap is seen)
        self._pending: list[tuple[int, bool]] = []
        #: the gaps over ``GAP_S`` and their fills, as ``ReferenceModel.gaps``
        self.gaps: list[dict[str, Any]] = []
        self._r: F64 = np.zeros((0, 3))
        self._b: F64 = np.zeros((0, 3))
        self.finished = False

    @property
    def count(self) -> int:
        """Position samples held (measured)."""
        return len(self._mt)

    @property
    def track_end_ns(self) -> int | None:
        """The last measured position stamp (as ``ReferenceModel.track_end_ns``), if any."""
        return self._mt[-1] if self._mt else None

    @property
    def track_start_ns(self) -> int | None:
        """The first measured position stamp (as ``ReferenceModel.track_start_ns``), if any."""
        return self._mt[0] if self._mt else None

    def add_position(self, t_ns: int, lat_deg: float, lon_deg: float, alt_m: float) -> str | None:
        """Append a position sample; returns ``None`` or the rejection reason."""
        t = int(t_ns)
        vals = (float(lat_deg), float(lon_deg), float(alt_m))
        if not all(math.isfinite(v) for v in vals):
            return "non_finite"
        from rocket_ads.reference.extrapolation import FIT_S, GAP_S, gap_decided_early

        gap = False
        if self._mt:
            if t == self._mt[-1]:
                return "duplicate"
            if t < self._mt[-1]:
                return "out_of_order"
            gap = self.extend_s > 0 and t - self._mt[-1] > int(GAP_S * 1e9)
        self._mt.append(t)
        self._mllh.append(vals)
        if gap:  # (the fixes before it are all in: the early decision is final now)
            llh = np.asarray(self._mllh, dtype=np.float64)
            i = len(self._mt) - 2
            early = gap_decided_early(np.asarray(self._mt, dtype=np.int64), llh[:, 0],
                                      llh[:, 1], llh[:, 2], i)  # fmt: skip
            self._pending.append((i, early))
        self._t.append(t)
        self._llh.append(vals)
        if not self._start_done and len(self._mt) >= _START_SAMPLES:
            if t > self._mt[0] + int(FIT_S * 1e9):  # every sample of the start's fit is in
                self._start_extension()
        self._fill_gaps(final=False)
        return None

    def _fill_gaps(self, final: bool) -> None:
        """Fill the pending gaps whose far side's fit is complete (``final``: all)."""
        from bisect import bisect_right

        from rocket_ads.reference.extrapolation import FIT_S, gap_fill
        from rocket_ads.reference.field import igrf_ecef
        from rocket_ads.reference.frames import geodetic_to_ecef

        while self._pending:
            i, early = self._pending[0]
            if not (final or early or self._mt[-1] > self._mt[i + 1] + int(FIT_S * 1e9)):
                return
            self._pending.pop(0)
            t = np.asarray(self._mt, dtype=np.int64)
            llh = np.asarray(self._mllh, dtype=np.float64)
            (tf, la, lo, h), info = gap_fill(t, llh[:, 0], llh[:, 1], llh[:, 2], i, self.extend_s)
            if info is not None:
                self.gaps.append(info)
            if tf.size == 0:
                continue
            j = bisect_right(self._t, int(t[i]))
            self._t[j:j] = [int(x) for x in tf]
            self._llh[j:j] = list(zip(la.tolist(), lo.tolist(), h.tolist(), strict=True))
            if self._b.shape[0] > j:  # knots after the gap already evaluated: insert the fill's
                r = geodetic_to_ecef(la, lo, h)
                b = igrf_ecef(tf, la, lo, h, self.epoch)
                self._r = np.concatenate([self._r[:j], r, self._r[j:]])
                self._b = np.concatenate([self._b[:j], b, self._b[j:]])

    def _extension(self, before: bool) -> Any:
        from rocket_ads.reference import extension_model
        from rocket_ads.reference.field import resolve_epoch

        t = np.asarray(self._mt, dtype=np.int64)
        llh = np.asarray(self._mllh, dtype=np.float64)
        epoch = self.epoch or resolve_epoch(t[:1], self._epoch)
        return extension_model(
            t, llh[:, 0], llh[:, 1], llh[:, 2], self.extend_s, epoch, before=before
        )

    def start_wait_before(self) -> int | None:
        """Stamps below this need the start's continuation, not built yet (the samples of its
        fit are not all in): readings there must wait (``StreamingFilter._horizon``); None
        when nothing waits."""
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        if self._start_done or self.finished or len(self._mt) < 2:
            return None
        return self._mt[0] - EXTRAPOLATION_TOLERANCE_NS

    def _start_extension(self) -> None:
        self._start_done = True
        if self.extend_s > 0 and len(self._mt) >= 2:
            self.start_extension = self._extension(before=True)

    def finish(self) -> None:
        """No more positions: the track's end is final (and continued on its ballistic arc
        for ``extend_s``, as ``ReferenceModel(extend_s=...)`` does; so is its start, if not
        yet)."""
        if not self.finished:
            self._fill_gaps(final=True)
        if not self.finished and self.extend_s > 0 and len(self._mt) >= 2:
            self.extension = self._extension(before=False)
        if not self._start_done:
            self._start_extension()
        self.finished = True

    def _beyond(self, t: I64) -> B8 | None:
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        if self.extension is None:
            return None
        return np.asarray(t > self._t[-1] + EXTRAPOLATION_TOLERANCE_NS)

    def _before(self, t: I64) -> B8 | None:
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        if self.start_extension is None:
            return None
        return np.asarray(t < self._t[0] - EXTRAPOLATION_TOLERANCE_NS)

    def _split(self, t: I64, name: str, width: int) -> Any:
        """The values of method ``name`` where the extensions take the stamps, else None."""
        beyond, before = self._beyond(t), self._before(t)
        if not ((beyond is not None and beyond.any()) or (before is not None and before.any())):
            return None
        ext = None if self.extension is None else getattr(self.extension, name)
        pre = None if self.start_extension is None else getattr(self.start_extension, name)
        own = getattr(self, name)
        b_own = beyond if beyond is not None else np.zeros(t.shape, bool)
        return np.asarray(_split_eval(t, b_own, own, ext, width, before, pre))

    def covered_until(self) -> int:
        """Largest stamp whose reference values are final now (``-2**63`` if none)."""
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        n = len(self._t)
        if n < 2:
            return _NEVER
        if self.finished:
            end = self._t[-1] if self.extension is None else self.extension.t1_ns
            return int(end) + EXTRAPOLATION_TOLERANCE_NS
        n = (n // self.block) * self.block
        if self._pending:  # a gap not filled yet: the knots after its first fix will change
            from bisect import bisect_left

            n = min(n, bisect_left(self._t, self._mt[self._pending[0][0]]) + 1)
        if n - 1 - self.lookahead < 0:
            return _NEVER
        return self._t[n - 1 - self.lookahead] - 1

    def _update_field(self) -> None:
        from rocket_ads.reference.field import igrf_ecef, resolve_epoch
        from rocket_ads.reference.frames import geodetic_to_ecef

        n = len(self._t)
        done = self._b.shape[0]
        if done == n:
            return
        t = np.asarray(self._t[done:], dtype=np.int64)
        llh = np.asarray(self._llh[done:], dtype=np.float64)
        if self.epoch is None:
            self.epoch = resolve_epoch(np.asarray(self._t[:1], dtype=np.int64), self._epoch)
        r = geodetic_to_ecef(llh[:, 0], llh[:, 1], llh[:, 2])
        b = igrf_ecef(t, llh[:, 0], llh[:, 1], llh[:, 2], self.epoch)
        self._r = np.concatenate([self._r, r])
        self._b = np.concatenate([self._b, b])

    def _splines(self, t: I64) -> tuple[Any, Any, float]:
        from scipy.interpolate import CubicSpline

        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS
        from rocket_ads.reference.time import check_range

        check_range(t)
        n = len(self._t)
        if n < 2:
            raise ValueError("StreamingReference: fewer than two position samples")
        self._update_field()
        knots = np.asarray(self._t, dtype=np.int64)
        lo_t, hi_t = int(t.min()), int(t.max())
        if lo_t < knots[0] - EXTRAPOLATION_TOLERANCE_NS or hi_t > (
            knots[-1] + EXTRAPOLATION_TOLERANCE_NS
        ):
            raise ValueError(
                f"stamps {lo_t}..{hi_t} ns reach outside the position span "
                f"{int(knots[0])}..{int(knots[-1])} ns by more than the 1 s tolerance"
            )
        i_lo = max(0, int(np.searchsorted(knots, lo_t, side="right")) - 1 - self.lookahead)
        i_hi = min(n, int(np.searchsorted(knots, hi_t, side="right")) + 1 + self.lookahead)
        if i_hi - i_lo < 2:
            i_lo = max(0, i_hi - 2)
        x = (knots[i_lo:i_hi] - knots[0]) * 1e-9
        r_s = CubicSpline(x, self._r[i_lo:i_hi], axis=0)
        b_s = CubicSpline(x, self._b[i_lo:i_hi], axis=0)
        return r_s, b_s, float(knots[0])

    def _x(self, t: I64) -> F64:
        return np.asarray((t - self._t[0]) * 1e-9, dtype=np.float64)

    def field_eci(self, t_ns: ArrayLike) -> F64:
        """IGRF field in ``eci`` [nT] at the stamps, ``(..., 3)``."""
        from rocket_ads.reference.frames import ecef_to_eci_matrix

        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return np.zeros(t.shape + (3,))
        split = self._split(t, "field_eci", 3)
        if split is not None:
            return split  # type: ignore[no-any-return]
        _, b_s, _ = self._splines(t)
        return np.asarray(
            np.einsum("...ij,...j->...i", ecef_to_eci_matrix(t), b_s(self._x(t))),
            dtype=np.float64,
        )

    def sun_eci(self, t_ns: ArrayLike) -> F64:
        """Unit sun vector in ``eci`` at the stamps, ``(..., 3)``."""
        from rocket_ads.reference.sun import sun_eci

        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return np.zeros(t.shape + (3,))
        split = self._split(t, "sun_eci", 3)
        if split is not None:
            return split  # type: ignore[no-any-return]
        self._splines(t)  # range check as ReferenceModel
        return np.asarray(sun_eci(t), dtype=np.float64)

    def sun_visible(self, t_ns: ArrayLike) -> B8:
        """Whether the sun is not occulted by the Earth at the stamps."""
        from rocket_ads.reference.frames import ecef_to_eci_matrix
        from rocket_ads.reference.sun import sun_eci, sun_visible

        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return np.zeros(t.shape, dtype=bool)
        split = self._split(t, "sun_visible", 0)
        if split is not None:
            return split  # type: ignore[no-any-return]
        r_s, _, _ = self._splines(t)
        m = ecef_to_eci_matrix(t)
        r = np.einsum("...ij,...j->...i", m, r_s(self._x(t)))
        return np.asarray(sun_visible(r, sun_eci(t), m[..., :, 2]), dtype=bool)

    def position_eci(self, t_ns: ArrayLike) -> F64:
        """Interpolated position in ``eci`` [m], ``(..., 3)``."""
        from rocket_ads.reference.frames import ecef_to_eci_matrix

        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return np.zeros(t.shape + (3,))
        split = self._split(t, "position_eci", 3)
        if split is not None:
            return split  # type: ignore[no-any-return]
        r_s, _, _ = self._splines(t)
        return np.asarray(
            np.einsum("...ij,...j->...i", ecef_to_eci_matrix(t), r_s(self._x(t))),
            dtype=np.float64,
        )

    def in_span(self, t_ns: ArrayLike) -> B8:
        """Which stamps lie within the (tolerance-extended) span of the positions so far."""
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        t = np.asarray(t_ns, dtype=np.int64)
        if len(self._t) < 2:
            return np.zeros(t.shape, dtype=bool)
        tol = EXTRAPOLATION_TOLERANCE_NS
        end = self._t[-1] if self.extension is None else int(self.extension.t1_ns)
        start = self._t[0] if self.start_extension is None else int(self.start_extension.t0_ns)
        return (t >= start - tol) & (t <= end + tol)


# ============================================================================ output


@dataclass
class StepChunk(StepArrays):
    """Consecutive filter steps (the rows of a :class:`mekf.FilterResult`) and their innovations.

    ``k0`` is the index of the first step counted from the accepted start (step 0).  Per-step
    arrays have ``S`` rows; ``gyro`` is the rate held at each step (the raw reading, or with
    ``gyro_sample`` ``instantaneous`` / ``mean`` the interval's two-sample rate).  ``tam_*`` /
    ``dss_*`` list the measurements processed at these steps (``tam_step`` / ``dss_step`` are
    absolute step indices like ``k0``).  ``last`` marks the final chunk of the run (its last
    step has ``phi_top = [I 0]``, ``q_top = 0``, ``q_diag = 0`` as in the batch result).
    ``gyro_reg`` is the ``Gamma_g`` regressor of each step's transition when it comes from the
    linearisation's table (``gyro_regressor="smoothed"``; the state record stores it), else
    ``None`` (the record rebuilds it from ``gyro``).  The first chunk of a run (``k0 == 0``)
    carries in ``pre_t_ns`` / ``pre_gyro`` the accepted gyro samples before its first step
    (stamps and raw rates, ``(P,)`` / ``(P, 3)``; the smoother carries the attitude back over
    them), the other chunks ``None``.
    """

    k0: int
    gyro: F64
    last: bool = False
    gyro_reg: F64 | None = None
    pre_t_ns: I64 | None = None
    pre_gyro: F64 | None = None

    @property
    def size(self) -> int:
        """Number of steps."""
        return int(self.t_ns.shape[0])

    def shifted(self, dk: int) -> StepChunk:
        """The same chunk with step indices moved by ``dk``."""
        return _replace_chunk(
            self, k0=self.k0 + dk, tam_step=self.tam_step + dk, dss_step=self.dss_step + dk
        )


def _replace_chunk(c: StepChunk, **kw: Any) -> StepChunk:
    from dataclasses import replace

    return replace(c, **kw)


def concat_chunks(
    chunks: list[StepChunk],
    config: FilterConfig,
    attempts: list[InitAttempt] | None = None,
    init_residual_px: float = float("nan"),
    n_reinit: int = 0,
) -> FilterResult:
    """Concatenate emitted chunks into a :class:`mekf.FilterResult` (for tests, small runs).

    Raises:
        ValueError: no chunks, or chunks that are not consecutive.
    """
    if not chunks:
        raise ValueError("concat_chunks: no steps")
    k = 0
    for c in chunks:
        if c.k0 != k:
            raise ValueError(f"concat_chunks: chunk starts at step {c.k0}, expected {k}")
        k += c.size
    cat = {f: np.concatenate([getattr(c, f) for c in chunks]) for f in mekf.step_field_names()}
    return FilterResult(
        **cat,  # type: ignore[arg-type]
        active=config.active.copy(),
        init_t_ns=int(cat["t_ns"][0]),
        init_residual_px=float(init_residual_px),
        n_reinit=int(n_reinit),
        attempts=list(attempts or []),
        qc=config.qc(),
    )


# ============================================================================ buffers


class _Buf:
    """A final (time-sorted) sample buffer: stamps, values and extras as numpy arrays."""

    def __init__(self, width: dict[str, tuple[int, ...]], dtypes: dict[str, Any]) -> None:
        self.t: I64 = np.zeros(0, dtype=np.int64)
        self.cols: dict[str, NDArray[Any]] = {
            k: np.zeros((0,) + w, dtype=dtypes.get(k, np.float64)) for k, w in width.items()
        }
        self.base = 0  # number of samples dropped from the front so far

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def extend(self, t: I64, **cols: NDArray[Any]) -> None:
        if t.size == 0:
            return
        self.t = np.concatenate([self.t, t])
        for k, v in cols.items():
            self.cols[k] = np.concatenate([self.cols[k], v])

    def drop_front(self, n: int) -> None:
        if n <= 0:
            return
        self.t = self.t[n:]
        for k in self.cols:
            self.cols[k] = self.cols[k][n:]
        self.base += n


# ============================================================================ the driver


class StreamingFilter:
    """Incremental MEKF over sample streams; see the module docstring.

    Args:
        config: the filter tuning (:class:`mekf.FilterConfig`).
        reference: reference model for the TAM/DSS reference vectors (``None``: pass them
            to ``add_mag`` / ``add_sun``); see the module docstring.
        on_steps: called with each emitted :class:`StepChunk` (else collect the return
            values of :meth:`advance` / :meth:`finish`).
        log: one-line log sink for rejections and (re-)initialisations.
        validation: screen every input sample with
            :class:`rocket_ads.estimation.validation.InputScreen` (saturation, spikes, stamp
            jumps, gaps, off-array sun, scalar field check; see that module); ``None`` = only
            the checks listed in the module docstring (the batch-identical behaviour).
        names: topic key -> topic name for the messages.
        start: explicit start ``(t_ns, q0)`` instead of the initializer (module docstring).
        linearisation: evaluate the measurement rows at this calibration
            (:class:`mekf.Linearisation`, as ``run_filter(linearisation=...)``); settable
            as the attribute of that name until the first step runs.
        pre_start_s: how much of the gyro before the first step the first chunk carries
            (``StepChunk.pre_*``) [s]; older samples are not kept (a bag that starts long
            before the launch, a flight that never starts); ``<= 0``: none.

    Attributes:
        rejections: the :class:`Rejections` counter.
        attempts: every start tried (:class:`mekf.InitAttempt`, ``sun_index`` = arrival index
            of the sun reading).
        n_reinit: re-initialisations so far.
        received: samples received per topic (rejected ones included).
        accepted: samples accepted per topic.
        steps_emitted: steps emitted so far.
        started: a start has been accepted (steps are being emitted).
        init_t_ns, init_residual_px: the accepted start.
    """

    def __init__(
        self,
        config: FilterConfig | None = None,
        reference: Any = None,
        on_steps: Callable[[StepChunk], None] | None = None,
        log: Callable[[str], None] | None = None,
        validation: Any = None,
        names: dict[str, str] | None = None,
        start: tuple[int, ArrayLike] | None = None,
        linearisation: mekf.Linearisation | None = None,
        pre_start_s: float = PRE_START_S,
    ) -> None:
        self.cfg = FilterConfig() if config is None else config
        self._pre_ns = int(max(float(pre_start_s), 0.0) * 1e9)
        self.linearisation = linearisation
        self._start: tuple[int, F64] | None = None
        self.reference = reference
        self.on_steps = on_steps
        self.log = log
        self.rejections = Rejections(log, names=names)
        self.validation = validation
        self.screen: Any = None
        if validation is not None:
            from rocket_ads.estimation.validation import InputScreen

            self.screen = InputScreen(validation, self.rejections, log, names)
        cfg = self.cfg
        # plane_dt (dss_plane_window x dt_gyro) is set at the start, when dt_gyro is known
        self._ca: dict[str, Any] = mekf.kernel_constants(cfg, 0.0)
        self._check_ns = int(cfg.reinit_check_s * 1e9)
        # pending (not yet final) accepted samples, in arrival (= stamp) order per topic
        self._pend: dict[str, list[tuple[Any, ...]]] = {"gyro": [], "mag": [], "sun": []}
        self._last_t: dict[str, int] = {k: _NEVER for k in TOPICS}
        self.received: dict[str, int] = {k: 0 for k in TOPICS}
        self.accepted: dict[str, int] = {k: 0 for k in TOPICS}
        self.latest_t_ns: int = _NEVER
        #: an exception (a Ctrl-C's KeyboardInterrupt) left advance/finish mid-step: the
        #: kernel updates the state in place before the step counters, so running on would
        #: repeat steps from a moved state; only the chunks already emitted are valid
        self.dirty = False
        #: newest stamp of an accepted TAM reading (its position is needed)
        self.last_mag_t_ns: int = _NEVER
        #: oldest stamp of an accepted TAM reading
        self.first_mag_t_ns: int = -_NEVER
        self.final_until: int = _NEVER
        self._finishing = False
        self.done = False
        # final buffers
        self._g = _Buf({"w": (3,), "idx": (), "hv": (3,)}, {"idx": np.int64})
        self._m = _Buf({"B": (3,), "Be": (3,)}, {})
        self._s = _Buf({"x": (), "S": (3,), "idx": ()}, {"idx": np.int64})
        self._g_total = 0  # final gyro samples ever (global sorted index of the next one)
        # the final gyro samples of the last pre_start_s until the first step is emitted
        # (for StepChunk.pre_*), in blocks as finalised
        self._pre_t: list[I64] | None = [] if self._pre_ns > 0 else None
        self._pre_w: list[F64] = []
        self._dt_hist: Counter[int] = Counter()
        self._last_final_gyro_t = _NEVER
        #: the gyro holes bridged (FilterConfig.gyro_bridge_s): count, longest [s], first stamp
        self.bridged: dict[str, Any] = {"count": 0, "max_s": 0.0, "first_t_ns": None}
        #: the last final gyro readings as received (bridge_rates' and hole_variances'
        #: window: BRIDGE_NODES, with the held noise HOLE_HISTORY and 2 HOLE_WINDOW_S)
        self._raw_hist: tuple[I64, F64] = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
        #: the holes' rate change the filter adds to its noise (mekf.held_hole_variances):
        #: [stamp of the reading before the hole, D per axis] each (the record's meta)
        self.hole_var: list[list[float]] = []
        #: the lost gyro holes found so far (mekf.lost_gyro_holes): (stamp before, after)
        self._lost: list[tuple[int, int]] = []
        #: the re-acquisitions made (mekf.Reacquisition), and the one decided next:
        #: (step set at, mekf.find_reacquisition's, t_before, t_after) of its hole
        self.reacquired: list[mekf.Reacquisition] = []
        self._reacq: tuple[int, tuple[int, F64, F64, float, mekf.SunFix], int, int] | None = None
        self._reacq_none: set[int] = set()  # hole ends decided without a re-acquisition
        #: the lost holes no sun reading re-acquired (before, after), before the next lost
        #: hole: the attitude after them is not known until the next re-acquisition
        self.not_reacquired: list[tuple[int, int]] = []
        self._reacq_tried: dict[int, int] = {}  # hole end -> sun readings before it failed
        #: the lost stretches (mekf.LostStretch): no update from ``_lost_from`` until the
        #: next re-acquisition; ``_stretch_at``: the hole end one starts at (its transition
        #: gets RESET_VAR); ``_late``: the hole (before, after) whose late re-acquisition
        #: is looked for
        self.lost_stretches: list[mekf.LostStretch] = []
        self._lost_from: int | None = None
        self._stretch_at: tuple[int, int] | None = None
        self._late: tuple[int, int] | None = None
        # state machine
        self.phase = "wait"  # wait -> watch -> run (-> done)
        self._after = _NEVER  # next start candidate: first valid sun stamp > this
        self.attempts: list[InitAttempt] = []
        self.n_reinit = 0
        self.started = False
        self.init_t_ns: int | None = None
        self.init_residual_px = float("nan")
        self.steps_emitted = 0
        self._att_t = 0
        self._att_idx = -1
        self._att_resid = float("nan")
        self._st: dict[str, Any] = {}
        self._held_g = -1  # global sorted index of the held gyro sample
        self._held_t0: int | None = None  # its stamp at the start
        self._flush_gyro = False  # finish(): finalise the last gyro sample without a successor
        self._t_next = _FOREVER  # stamp of the next (pending) step
        self._k = 0  # steps run in this attempt
        self._hold: list[StepChunk] = []
        self._hist: list[float] = []
        #: sun steps of the watch whose reading went unused (mekf.watch_nis)
        self._n_unused = 0
        self._watch_sun_t = _NEVER  # sun readings up to this stamp were checked
        #: gyro regressor of the sample held at step 0 (for rebuilding Phi from a record)
        self.gyro_reg0: F64 | None = None
        if start is not None:
            self.set_start(int(start[0]), start[1])

    # ------------------------------------------------------------------ input
    def _accept(self, topic: str, t_ns: int, values_ok: bool) -> bool:
        self.received[topic] += 1
        if not values_ok:
            self.rejections.add(topic, "non_finite", t_ns, "NaN or infinite value")
            return False
        if t_ns <= self.final_until or self._finishing:
            self.rejections.add(
                topic,
                "late",
                t_ns,
                f"stamp is not after the processed horizon {self.final_until} ns",
            )
            return False
        last = self._last_t[topic]
        if t_ns == last:
            self.rejections.add(topic, "duplicate", t_ns, "stamp repeats the previous one")
            return False
        if t_ns < last:
            self.rejections.add(topic, "out_of_order", t_ns, f"previous stamp {last} ns")
            return False
        self._last_t[topic] = t_ns
        self.accepted[topic] += 1
        if t_ns > self.latest_t_ns:
            self.latest_t_ns = t_ns
        return True

    def add_gyro(self, t_ns: int, w: ArrayLike, index: int | None = None) -> bool:
        """Add a raw gyro sample ``w~`` [rad/s] ``(3,)``; returns False when rejected.

        Args:
            t_ns: stamp [int64 ns UTC].
            w: raw rate.
            index: the sample's index in its input topic (default: the arrival count).
        """
        idx = self.received["gyro"] if index is None else int(index)
        wv = np.asarray(w, dtype=np.float64).reshape(3)
        if self.screen is not None:
            return self._screened("gyro", int(t_ns), wv, idx)
        return self._add_gyro(int(t_ns), wv, idx)

    def _add_gyro(self, t_ns: int, wv: F64, idx: int) -> bool:
        if not self._accept("gyro", int(t_ns), bool(np.all(np.isfinite(wv)))):
            return False
        self._pend["gyro"].append((int(t_ns), wv, idx))
        return True

    def _screened(self, topic: str, t_ns: int, value: Any, payload: Any) -> bool:
        """Push through the screen; hand the released samples to the filter.  Returns False
        when this sample was rejected by the screen (True when accepted or held)."""
        rel = self.screen.push(topic, t_ns, value, payload)
        status = self.screen.last_status
        res = status == "held"
        for r in rel:
            ok = self._dispatch_one(r)
            if status == "accepted" and r[0] == topic and r[1] == t_ns and r[3] is payload:
                res = ok
        return res

    def _dispatch(self, rel: list[tuple[str, int, Any, Any]]) -> None:
        for r in rel:
            self._dispatch_one(r)

    def _dispatch_one(self, r: tuple[str, int, Any, Any]) -> bool:
        topic, t, v, p = r
        if topic == "gyro":
            return self._add_gyro(t, v, p)
        if topic == "mag":
            return self._add_mag(t, v, p)
        if topic == "sun":
            return self._add_sun(t, float(np.asarray(v).reshape(-1)[0]), *p)
        lat, lon, alt = (float(x) for x in np.asarray(v).reshape(3))
        return self._add_position(t, lat, lon, alt)

    @property
    def received_counts(self) -> dict[str, int]:
        """Samples received per topic (rejected ones included; the screen's count if any)."""
        if self.screen is not None:
            return dict(self.screen.received)
        return dict(self.received)

    def add_mag(self, t_ns: int, B_nT: ArrayLike, B_eci: ArrayLike | None = None) -> bool:
        """Add a raw TAM reading ``B~`` [nT] ``(3,)`` (and its reference field, or ``None``)."""
        b = np.asarray(B_nT, dtype=np.float64).reshape(3)
        be = None if B_eci is None else np.asarray(B_eci, dtype=np.float64).reshape(3)
        if be is None and self.reference is None:
            raise ValueError("add_mag: B_eci is required when the filter has no reference model")
        if self.screen is not None:
            return self._screened("mag", int(t_ns), b, be)
        return self._add_mag(int(t_ns), b, be)

    def _add_mag(self, t_ns: int, b: F64, be: F64 | None) -> bool:
        ok = bool(np.all(np.isfinite(b))) and (be is None or bool(np.all(np.isfinite(be))))
        if not self._accept("mag", int(t_ns), ok):
            return False
        self._pend["mag"].append((int(t_ns), b, be))
        self.last_mag_t_ns = max(self.last_mag_t_ns, int(t_ns))
        self.first_mag_t_ns = min(self.first_mag_t_ns, int(t_ns))
        return True

    def add_sun(
        self,
        t_ns: int,
        xc: float,
        S_eci: ArrayLike | None = None,
        ok: bool | None = None,
    ) -> bool:
        """Add a DSS centroid ``x~c`` [px] (and the unit sun vector, and its visibility).

        ``ok = False`` marks a reading that must not be used (e.g. sun occulted); with a
        reference model, ``S_eci``/``ok`` left ``None`` are evaluated from it.
        """
        idx = self.screen.received["sun"] if self.screen is not None else self.received["sun"]
        x = float(xc)
        s = None if S_eci is None else np.asarray(S_eci, dtype=np.float64).reshape(3)
        if s is None and self.reference is None:
            raise ValueError("add_sun: S_eci is required when the filter has no reference model")
        if self.screen is not None:
            return self._screened("sun", int(t_ns), np.array([x]), (s, ok, idx))
        return self._add_sun(int(t_ns), x, s, ok, idx)

    def _add_sun(
        self, t_ns: int, x: float, s: F64 | None, ok: bool | None, idx: int | None = None
    ) -> bool:
        if idx is None:
            idx = self.received["sun"]
        good = math.isfinite(x) and (s is None or bool(np.all(np.isfinite(s))))
        if not self._accept("sun", int(t_ns), good):
            return False
        self._pend["sun"].append((int(t_ns), x, s, ok, idx))
        return True

    def add_position(self, t_ns: int, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        """Forward a position sample to the reference model (a :class:`StreamingReference`)."""
        if self.screen is not None:
            v = np.array([float(lat_deg), float(lon_deg), float(alt_m)])
            return self._screened("gps", int(t_ns), v, None)
        return self._add_position(int(t_ns), float(lat_deg), float(lon_deg), float(alt_m))

    def _add_position(self, t_ns: int, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        self.received["gps"] += 1
        add = getattr(self.reference, "add_position", None)
        if add is None:
            return False
        why = add(t_ns, lat_deg, lon_deg, alt_m)
        if why is not None:
            self.rejections.add("gps", why, int(t_ns))
            return False
        self.accepted["gps"] += 1
        return True

    # ------------------------------------------------------------------ finality
    def _horizon(self, until: int) -> int:
        ref = self.reference
        if ref is not None and hasattr(ref, "covered_until"):
            until = min(until, int(ref.covered_until()))
            lim = ref.start_wait_before() if hasattr(ref, "start_wait_before") else None
            if lim is not None:  # readings before the track wait for its continuation back
                for key in ("mag", "sun"):
                    pend = self._pend[key]
                    if pend and int(pend[0][0]) < lim:
                        until = min(until, int(pend[0][0]) - 1)
        return until

    def _finalize(self, until: int) -> None:
        """Move pending samples with stamps <= until into the final buffers."""
        if until <= self.final_until:
            if not (self._flush_gyro and self._pend["gyro"]):
                return
            until = self.final_until  # finish(): the held-back gyro sample (gyro_sample)
        self.final_until = until
        g = self._pend["gyro"]
        n = _count_le(g, until)
        interval = self.cfg.gyro_sample != "hold"  # the held rate needs the next reading
        bridge = self.cfg.gyro_bridge_s > 0.0  # a hole's rate needs BRIDGE_NODES + 1 more
        # a bridged hole's noise (mekf.held_hole_variances) and a lost hole (mekf.lost_gyro_
        # holes) need the same and a longer history
        holes_d = self.cfg.held_noise and bridge
        reacq = self.cfg.reacquire_deg > 0.0
        window = bridge or reacq
        ahead = BRIDGE_NODES + 1 if window else 1 if interval else 0
        if not self._flush_gyro:
            n = min(n, len(g) - ahead)  # the last samples wait for their successors
        if n > 0:
            items, self._pend["gyro"] = g[:n], g[n:]
            t = np.fromiter((it[0] for it in items), dtype=np.int64, count=n)
            w = np.array([it[1] for it in items], dtype=np.float64).reshape(n, 3)
            idx = np.fromiter((it[2] for it in items), dtype=np.int64, count=n)
            hv = np.zeros((n, 3))
            if window:  # mekf.held_rates: the same window of readings around each interval
                nxt = self._pend["gyro"][:ahead]
                ht, hw = self._raw_hist
                wt = np.concatenate([ht, t, np.array([it[0] for it in nxt], dtype=np.int64)])
                ww = np.concatenate(
                    [hw, w, np.array([it[1] for it in nxt], np.float64).reshape(-1, 3)]
                )
                holes = np.zeros(0, dtype=np.int64)
                bv: tuple[Any, Any] | None = None  # the bridged holes' error (lost_holes)
                # the holes of the new readings depend on BRIDGE_NODES before them only (the
                # longer history is for hole_variances / lost_holes): bridge_rates and the
                # first look at the short window
                off = max(0, ht.size - BRIDGE_NODES)
                if bridge:
                    holes, rates = bridge_rates(wt[off:], ww[off:], self.cfg.gyro_bridge_s,
                                                self.cfg.gyro_sample)  # fmt: skip
                    holes = holes + off
                any_hole = hole_candidates(wt[off:])[0].size > 0
                if holes_d and holes.size:
                    s2 = np.asarray(self.cfg.s_v, dtype=np.float64) ** 2
                    hh, D, measured = measured_hole_variances(
                        wt, ww, holes, s2, self.cfg.gyro_sample, (ht.size, ht.size + n)
                    )
                    bv = (hh[measured], D[measured])
                    if D.size:
                        hv[hh - ht.size] = D
                        for j, dj in zip(hh, D, strict=True):
                            if np.any(dj > 0.0):
                                self.hole_var.append([int(wt[j]), *map(float, dj)])
                if reacq and any_hole:
                    for j in lost_holes(
                        wt, ww, holes, np.asarray(self.cfg.s_v, dtype=np.float64) ** 2,
                        math.radians(self.cfg.reacquire_deg), (ht.size, ht.size + n), bv,
                    ):  # fmt: skip
                        self._lost.append((int(wt[j]), int(wt[j + 1])))
                n_keep = BRIDGE_NODES
                if holes_d or reacq:  # the holes' history: HOLE_HISTORY and 2 HOLE_WINDOW_S
                    tall = np.concatenate([ht, t])
                    t_from = int(tall[-1]) - int(2e9 * HOLE_WINDOW_S) - 1
                    by_t = tall.size - int(np.searchsorted(tall, t_from, side="left"))
                    n_keep = max(HOLE_HISTORY + 1, by_t)
                self._raw_hist = (
                    np.concatenate([ht, t])[-n_keep:],
                    np.concatenate([hw, w])[-n_keep:],
                )
            if interval:  # FilterConfig.gyro_sample: mekf.held_rates, sample by sample
                nxt = self._pend["gyro"][:1]
                te = np.concatenate([t, np.array([it[0] for it in nxt], dtype=np.int64)])
                we = np.concatenate([w, np.array([it[1] for it in nxt], np.float64).reshape(-1, 3)])
                cfg = self.cfg
                prev_t = None if self._last_final_gyro_t == _NEVER else self._last_final_gyro_t
                w = interval_rates(te, we, cfg.gyro_sample_max_dt_s, cfg.gyro_sample,
                                   prev_t)[:n]  # fmt: skip
            if bridge:
                sel = (holes >= ht.size) & (holes < ht.size + n)
                if sel.any():
                    w = w.copy()  # (the readings stay in the raw history)
                    w[holes[sel] - ht.size] = rates[sel]
                    b = self.bridged
                    hs = holes[sel]
                    b["count"] += int(hs.size)
                    b["max_s"] = max(b["max_s"], float(np.max(wt[hs + 1] - wt[hs])) * 1e-9)
                    if b["first_t_ns"] is None:
                        b["first_t_ns"] = int(wt[hs[0]])
            prev = self._last_final_gyro_t
            d = np.diff(np.concatenate([[prev], t]) if prev != _NEVER else t)
            self._dt_hist.update(int(v) for v in d[d > 0])
            self._g.extend(t, w=w, idx=idx, hv=hv)
            if self._pre_t is not None:
                self._pre_t.append(t)
                self._pre_w.append(w)
                # blocks older than any first step can still want: the start is at most the
                # watch span (up to WATCH_MAX x reinit_check_s) and a margin behind the newest
                # final sample
                cut = int(t[-1]) - self._pre_ns - mekf.WATCH_MAX * self._check_ns - _PRE_MARGIN_NS
                while len(self._pre_t) > 1 and int(self._pre_t[0][-1]) < cut:
                    del self._pre_t[0], self._pre_w[0]
            self._g_total += n
            self._last_final_gyro_t = int(t[-1])
        m = self._pend["mag"]
        n = _count_le(m, until)
        if n:
            items, self._pend["mag"] = m[:n], m[n:]
            t = np.fromiter((it[0] for it in items), dtype=np.int64, count=n)
            B = np.array([it[1] for it in items], dtype=np.float64).reshape(n, 3)
            Be = np.empty((n, 3))
            need = np.array([it[2] is None for it in items])
            for i, it in enumerate(items):
                if it[2] is not None:
                    Be[i] = it[2]
            keep = np.ones(n, dtype=bool)
            if need.any():
                keep &= self._ref_eval(t, need, "mag", Be, None, None)
            if self.validation is not None:
                keep &= ~self._field_check(t, B, Be, keep)
            if not keep.all():
                t, B, Be = t[keep], B[keep], Be[keep]
            self._m.extend(t, B=B, Be=Be)
        s = self._pend["sun"]
        n = _count_le(s, until)
        if n:
            items, self._pend["sun"] = s[:n], s[n:]
            t = np.fromiter((it[0] for it in items), dtype=np.int64, count=n)
            x = np.fromiter((it[1] for it in items), dtype=np.float64, count=n)
            idx = np.fromiter((it[4] for it in items), dtype=np.int64, count=n)
            S = np.empty((n, 3))
            ok = np.ones(n, dtype=bool)
            need_s = np.array([it[2] is None for it in items])
            need_ok = np.array([it[3] is None for it in items])
            for i, it in enumerate(items):
                if it[2] is not None:
                    S[i] = it[2]
                if it[3] is not None:
                    ok[i] = bool(it[3])
            keep = np.ones(n, dtype=bool)
            if (need_s | need_ok).any() and self.reference is not None:
                keep &= self._ref_eval(t, need_s | need_ok, "sun", S, ok, need_ok)
            usable = keep & ok & np.all(np.isfinite(S), axis=1)
            bad = keep & ~usable
            if bad.any():
                self.rejections.add(
                    "sun",
                    "sun_not_usable",
                    int(t[bad][0]),
                    "sun occulted by the Earth or marked not ok",
                    int(bad.sum()),
                )
            self._s.extend(t[usable], x=x[usable], S=S[usable], idx=idx[usable])

    def _field_check(self, t: I64, B: F64, Be: F64, keep: B8) -> B8:
        """Scalar field check of the kept readings; counts and returns the bad ones."""
        from rocket_ads.estimation.validation import field_magnitude_bad

        tol = float(self.validation.field_tolerance_nT)
        bad = np.zeros(t.size, dtype=bool)
        if tol <= 0 or not keep.any():
            return bad
        bad[keep] = field_magnitude_bad(B[keep], Be[keep], tol)
        self.accepted["mag"] -= int(bad.sum())  # accepted on arrival, rejected now
        for i in np.flatnonzero(bad).tolist():
            d = float(np.linalg.norm(B[i]) - np.linalg.norm(Be[i]))
            self.rejections.add(
                "mag",
                "field_magnitude",
                int(t[i]),
                f"|B~| - |B_igrf| = {d:.0f} nT beyond field_tolerance_nT {tol:g} nT",
            )
        return bad

    def _ref_eval(
        self,
        t: I64,
        need: B8,
        topic: str,
        out: F64,
        ok: B8 | None,
        need_ok: B8 | None,
    ) -> B8:
        """Fill reference values where ``need``; returns the mask of samples kept."""
        keep = np.ones(t.size, dtype=bool)
        ref = self.reference
        span = getattr(ref, "in_span", None)
        if span is not None:
            inside = np.asarray(span(t), dtype=bool)
            out_ = need & ~inside
            if out_.any():
                self.rejections.add(
                    topic,
                    "no_position",
                    int(t[out_][0]),
                    "stamp outside the position track",
                    int(out_.sum()),
                )
                keep &= ~out_
        sel = need & keep
        if not sel.any():
            return keep
        ts = t[sel]
        try:
            if topic == "mag":
                out[sel] = ref.field_eci(ts)
            else:
                out[sel] = ref.sun_eci(ts)
                if ok is not None and need_ok is not None:
                    vis = np.asarray(ref.sun_visible(ts), dtype=bool)
                    sub = need_ok[sel]
                    idx = np.flatnonzero(sel)
                    ok[idx[sub]] = vis[sub]
        except ValueError as exc:
            self.rejections.add(topic, "no_position", int(ts[0]), str(exc), int(sel.sum()))
            keep &= ~sel
        return keep

    # ------------------------------------------------------------------ public driving
    def advance(self, until_t_ns: int) -> list[StepChunk]:
        """Declare stamps ``<= until_t_ns`` final and run every step that can run.

        Returns:
            The chunks emitted by this call (also passed to ``on_steps``).
        """
        if self.done or self._finishing:
            return []
        self.dirty = True  # cleared only on a normal return (see :attr:`dirty`)
        until = self._horizon(int(until_t_ns))
        if self.screen is not None:
            held = self.screen.held("gyro")
            if held is not None:  # a held gyro reading arrived: it must not become late
                until = min(until, held - 1)
            if until > self.final_until:
                # held mag / sun / gps samples the horizon reaches: confirmed, not late
                self._dispatch(self.screen.release_until(until))
                until = self._horizon(until)  # (one before the track waits for its start)
        self._finalize(until)
        out = self._process()
        self.dirty = False
        return out

    def finish(self) -> list[StepChunk]:
        """No more input: make everything final and run to the end.

        Returns:
            The chunks emitted by this call.
        """
        if self.done:
            return []
        if self.dirty:
            raise RuntimeError(
                "StreamingFilter.finish: an earlier advance/finish was interrupted mid-step "
                "(the state is partly updated); the steps emitted so far stand, nothing more"
            )
        self.dirty = True
        if self.screen is not None:
            self._dispatch(self.screen.finish())
        fin = getattr(self.reference, "finish", None)
        if fin is not None:
            fin()
        self._flush_gyro = True  # the last gyro sample has no successor: it keeps its reading
        self._finalize(_FOREVER - 1)
        self._finishing = True
        out = self._process()
        # measurements after the last gyro sample are dropped (batch semantics)
        if self._last_final_gyro_t != _NEVER:
            for buf, topic in ((self._m, "mag"), (self._s, "sun")):
                n = int(np.count_nonzero(buf.t > self._last_final_gyro_t))
                if n:
                    t0 = int(buf.t[buf.t > self._last_final_gyro_t][0])
                    self.rejections.add(
                        topic, "after_last_gyro", t0, "after the last gyro sample", n
                    )
        self.done = True
        self.phase = "done"
        self.dirty = False
        return out

    @property
    def pending(self) -> int:
        """Samples buffered and not yet final."""
        return sum(len(v) for v in self._pend.values())

    def summary(self) -> dict[str, Any]:
        """Counts, rejections and start information (JSON-ready)."""
        return {
            "phase": self.phase,
            "started": self.started,
            "init_t_ns": self.init_t_ns,
            "init_residual_px": None
            if not math.isfinite(self.init_residual_px)
            else self.init_residual_px,
            "n_reinit": self.n_reinit,
            "attempts": [
                {
                    "t_ns": a.t_ns,
                    "sun_index": a.sun_index,
                    "residual_px": a.residual_px if math.isfinite(a.residual_px) else None,
                    "outcome": a.outcome,
                }
                for a in self.attempts
            ],
            "received": self.received_counts,
            "accepted": dict(self.accepted),
            "rejected": self.rejections.as_dict(),
            "rejection_examples": self.rejections.examples_dict(),
            "gaps": None if self.screen is None else dict(self.screen.gaps),
            "bridged": dict(self.bridged),
            # [stamp, D_x, D_y, D_z] of each hole's rate change in the noise (the record's
            # transitions are rebuilt with it)
            "hole_var": [list(h) for h in self.hole_var],
            # the attitudes re-acquired after lost gyro holes (the record's transitions into
            # them get mekf.RESET_VAR)
            "reacquired": [
                {
                    "t_ns": r.t_ns,
                    "hole_t_ns": r.hole_t_ns,
                    "hole_s": r.hole_s,
                    "residual_px": r.residual_px,
                    "t_sun_ns": r.t_sun_ns,
                }
                for r in self.reacquired
            ],
            "not_reacquired": [[a, b] for a, b in self.not_reacquired],  # fmt: skip
            # the lost stretches (mekf.LostStretch; the record's transitions into them get
            # mekf.RESET_VAR)
            "lost": [
                {"t_ns": x.t_ns, "hole_t_ns": x.hole_t_ns, "hole_s": x.hole_s}
                for x in self.lost_stretches
            ],
            "steps": self.steps_emitted,
            "final_until_t_ns": self.final_until if self.final_until != _NEVER else None,
            # the nominal gyro interval of the held-reading noise (mekf.hold_noise_scale); the
            # record's transitions are rebuilt with it
            "hold_dt_ns": float(self._ca.get("hold_dt_ns", 0.0)),
            "held_t0_ns": self._held_t0,
        }

    # ------------------------------------------------------------------ state machine
    def _emit(self, chunks: list[StepChunk], out: list[StepChunk]) -> None:
        for c in chunks:
            if self._pre_t is not None and c.k0 == 0 and c.size:
                t = np.concatenate(self._pre_t) if self._pre_t else np.empty(0, np.int64)
                w = np.concatenate(self._pre_w) if self._pre_w else np.empty((0, 3))
                t0 = int(c.t_ns[0])
                before = (t < t0) & (t >= t0 - self._pre_ns)
                c.pre_t_ns, c.pre_gyro = t[before], w[before]
                self._pre_t, self._pre_w = None, []
            self._count_gated(c)
            self.steps_emitted += c.size
            out.append(c)
            if self.on_steps is not None:
                self.on_steps(c)

    def _process(self) -> list[StepChunk]:
        out: list[StepChunk] = []
        while True:
            if self.phase == "wait":
                if not self._try_start():
                    break
                continue
            if self.phase in ("watch", "run"):
                progressed = self._run_available()
                if self.phase == "watch":
                    verdict = self._watch()
                    if verdict == "bad":
                        continue
                    if verdict == "accepted":
                        self._accept_start(out)
                elif self._hold:
                    self._emit(self._hold, out)
                    self._hold = []
                if self.phase == "run":
                    self._prune()
                if not progressed:
                    break
                continue
            break
        if self.phase in ("run", "watch") and self._t_next == _FOREVER and self._finishing:
            self.phase = "done"
        return out

    def _count_gated(self, c: StepChunk) -> None:
        """Count the readings the NIS gates rejected (``nis_gate``) in an emitted chunk."""
        for topic, t, used, nis, gate in (
            ("mag", c.tam_t_ns, c.tam_used, c.tam_nis, self.cfg.tam_gate),
            ("sun", c.dss_t_ns, c.dss_used, c.dss_nis, self.cfg.dss_gate),
        ):
            if gate <= 0 or t.size == 0:
                continue
            gated = ~used & np.isfinite(nis)
            for i in np.flatnonzero(gated).tolist():
                self.rejections.add(
                    topic,
                    "nis_gate",
                    int(t[i]),
                    f"NIS {float(nis[i]):.4g} above the gate {float(gate):g} (inconsistent with "
                    "the prediction)",
                )

    def _accept_start(self, out: list[StepChunk]) -> None:
        self.phase = "run"
        self.started = True
        self.init_t_ns = self._att_t
        self.init_residual_px = self._att_resid
        self.attempts.append(InitAttempt(self._att_t, self._att_idx, self._att_resid, "accepted"))
        if self.log is not None:
            self.log(
                f"start accepted at stamp {self._att_t} ns (residual {self._att_resid:.3f} px, "
                f"{self.n_reinit} re-initialisation(s))"
            )
        hold, self._hold = self._hold, []
        self._emit(hold, out)

    # -- start
    def _dt_gyro(self) -> float:
        return self._dt_gyro_ns() * 1e-9

    def _dt_gyro_ns(self) -> float:
        """Median positive gyro interval so far [ns] (0 before two readings)."""
        if not self._dt_hist:
            return 0.0
        keys = sorted(self._dt_hist)
        counts = np.array([self._dt_hist[k] for k in keys])
        n = int(counts.sum())
        cum = np.cumsum(counts)

        def kth(i: int) -> int:
            return int(keys[int(np.searchsorted(cum, i + 1))])

        if n % 2:
            med = float(kth(n // 2))
        else:
            med = 0.5 * (kth(n // 2 - 1) + kth(n // 2))
        return med

    def set_start(self, t_ns: int, q0: ArrayLike) -> None:
        """Use the explicit start ``(t_ns, q0)`` (as the ``start`` argument); only before the
        filter has tried a start.

        Raises:
            RuntimeError: a start was already tried.
            ValueError: ``q0`` is not a quaternion.
        """
        if self.phase != "wait" or self.attempts:
            raise RuntimeError("set_start: the filter has already started")
        q = np.asarray(q0, dtype=np.float64).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 0.5:
            raise ValueError(f"explicit start: q0 must be a unit quaternion, got {q}")
        self._start = (int(t_ns), q / np.linalg.norm(q))

    def set_config(self, config: FilterConfig) -> None:
        """Replace the filter configuration; only before the filter has tried a start.

        The estimator node uses it to apply a gyro noise declared by the IMU messages
        (``angular_velocity_covariance``) once the sample interval is known.

        Raises:
            RuntimeError: a start was already tried.
        """
        if self.phase != "wait" or self.attempts:
            raise RuntimeError("set_config: the filter has already started")
        self.cfg = config
        self._ca = mekf.kernel_constants(config, 0.0)
        self._check_ns = int(config.reinit_check_s * 1e9)

    def _try_explicit_start(self) -> bool:
        """Start at the explicit ``(t_ns, q0)`` once the first step is known."""
        assert self._start is not None
        t0, q0 = self._start
        gl = self._last_final_gyro_t
        self._after = t0 - 1  # sun readings before the start are never needed
        if gl == _NEVER or gl < t0:
            self._prune_wait(min(t0, self.final_until))
            return False
        g, m, s = self._g, self._m, self._s
        cands = [int(g.t[int(np.searchsorted(g.t, t0, side="left"))])]
        for buf in (m, s):
            i = int(np.searchsorted(buf.t, t0, side="left"))
            if i < len(buf):
                cands.append(int(buf.t[i]))
        t1 = min(cands)
        gi = int(np.searchsorted(g.t, t1, side="right")) - 1
        if gi < 0:
            raise mekf.FilterError(
                f"explicit start at stamp {t0} ns: no gyro sample at or before the first step"
            )
        cfg = self.cfg
        cal0, P0 = cfg.internal_prior(None)
        self._st = {
            "q": q0.copy(),
            "cal": cal0,
            "P": P0,
            "w_meas": np.array(g.cols["w"][gi], dtype=np.float64),
            "sens": np.zeros((mekf.N_STATE, 3)),
        }
        self._ca["plane_dt"] = float(cfg.dss_plane_window) * self._dt_gyro()
        self._ca["hold_dt_ns"] = self._dt_gyro_ns() if cfg.held_noise else 0.0
        self._held_g = g.base + gi
        self._held_t0 = int(g.t[gi])  # the held reading's stamp at the start (record meta)
        self._att_t = t1
        self._att_idx = -1
        self._att_resid = float("nan")
        self._t_next = t1
        self._k = 0
        self._hold = []
        self._hist = []
        self._n_unused = 0
        self.phase = "watch"  # accepted right after the first run, see _watch
        self._watch_sun_t = _FOREVER
        if self.log is not None:
            self.log(f"explicit start at stamp {t1} ns (requested {t0} ns)")
        return True

    def _try_start(self) -> bool:
        """Initialise on the next candidate sun reading; True when the phase changed."""
        if self._start is not None:
            return self._try_explicit_start()
        s = self._s
        gl = self._last_final_gyro_t
        while True:
            j = int(np.searchsorted(s.t, self._after, side="right"))
            if j >= len(s):
                self._prune_wait(self.final_until)
                return False
            t_s = int(s.t[j])
            if gl == _NEVER or t_s > gl:
                self._prune_wait(t_s)
                return False  # wait for a gyro sample after it (or the end)
            if not self._finishing and not self._nearest_tam_known(t_s):
                self._prune_wait(t_s)
                return False
            ev = SimpleNamespace(
                sun_t=s.t,
                gyro_orig=np.arange(len(self._g), dtype=np.int64),
                gyro=self._g.cols["w"],
                S_eci=s.cols["S"],
                sun=s.cols["x"],
            )
            inp = SimpleNamespace(
                gyro_t_ns=self._g.t,
                mag_t_ns=self._m.t,
                mag=self._m.cols["B"],
                B_eci=self._m.cols["Be"],
            )
            try:
                st, resid = mekf._initial_state(ev, inp, self.cfg, j, self._dt_gyro(), 0)  # type: ignore[arg-type]
            except _init.InitializationError as exc:
                self.attempts.append(
                    InitAttempt(t_s, int(s.cols["idx"][j]), float("nan"), "init failed")
                )
                if self.log is not None:
                    self.log(f"initialisation at stamp {t_s} ns failed: {exc}")
                self._after = t_s
                continue
            self._st = {
                "q": st["q"],
                "cal": st["cal"],
                "P": st["P"],
                "w_meas": st["w_meas"],
                "sens": st["sens"],
            }
            self._ca["plane_dt"] = float(self.cfg.dss_plane_window) * self._dt_gyro()
            self._ca["hold_dt_ns"] = self._dt_gyro_ns() if self.cfg.held_noise else 0.0
            self._held_g = self._g.base + int(st["held"][0])
            self._held_t0 = int(self._g.t[self._held_g - self._g.base])
            self._att_t = t_s
            self._att_idx = int(s.cols["idx"][j])
            self._att_resid = resid
            self._t_next = t_s
            self._k = 0
            self._hold = []
            self._hist = []
            self._n_unused = 0
            self._watch_sun_t = t_s - 1
            watch = self._check_ns > 0 and self.n_reinit < self.cfg.max_reinit
            if watch:
                self.phase = "watch"
            else:
                self._hold = []
                self.phase = "watch"  # accepted right after the first run, see _watch
                self._watch_sun_t = _FOREVER
            return True

    def _nearest_tam_known(self, t_s: int) -> bool:
        m = self._m
        if len(m) and int(m.t[-1]) >= t_s:
            return True
        if not len(m):
            return False
        d = t_s - int(m.t[-1])
        return self.final_until >= t_s + d

    def _prune_wait(self, keep_from: int) -> None:
        """Before a start: keep the gyro samples from the last one <= keep_from (and one
        before it), the TAM readings from the last one <= keep_from, the sun readings after
        the last candidate."""
        g = self._g
        i = int(np.searchsorted(g.t, keep_from, side="right")) - 2
        g.drop_front(max(0, i))
        m = self._m
        i = int(np.searchsorted(m.t, keep_from, side="right")) - 1
        m.drop_front(max(0, i))
        s = self._s
        s.drop_front(int(np.searchsorted(s.t, self._after, side="right")))

    def _prune(self) -> None:
        """After the accepted start: drop what the steps run so far no longer need."""
        g = self._g
        hb = self._held_g - g.base
        g.drop_front(max(0, hb - 1))
        for buf in (self._m, self._s):
            keep = self._t_next
            if buf is self._m and self._late is not None:
                # a late re-acquisition's sun reading (after _t_next) takes the last TAM
                # reading before it, up to mekf._REACQUIRE_TAM_NS older
                keep -= mekf._REACQUIRE_TAM_NS
            buf.drop_front(int(np.searchsorted(buf.t, keep, side="left")))

    # -- watch
    def _watch(self) -> str:
        """Check the NIS of newly run sun steps; 'bad', 'accepted' or 'watching'."""
        if self._watch_sun_t == _FOREVER:
            return "accepted"
        cfg = self.cfg
        t_end = self._att_t + self._check_ns
        # sun readings run since the last check, up to the end of the watch period
        # (mekf.watching: longer until the first window of NIS values is complete)
        run_to = self._t_next if self._t_next != _FOREVER else _FOREVER
        for c in self._hold:
            if c.dss_t_ns.size == 0:
                continue
            for r in np.flatnonzero(c.dss_t_ns > self._watch_sun_t).tolist():
                t_sun, ks = int(c.dss_t_ns[r]), int(c.dss_step[r])
                if not mekf.watching(t_sun - self._att_t, len(self._hist) + self._n_unused,
                                     self._check_ns, cfg.reinit_window):  # fmt: skip
                    return "accepted"
                i = ks - c.k0
                v, unused = mekf.watch_nis(c.step_nis[i], c.step_dof[i], c.dss_used[r])
                if v is not None:
                    self._hist.append(v)
                self._n_unused += unused
                self._watch_sun_t = t_sun
                if unused and mekf.unused_bad(self._n_unused, len(self._hist),
                                              cfg.reinit_window):  # fmt: skip
                    self._bad_start(t_sun)
                    return "bad"
                if self._hist and len(self._hist) % cfg.reinit_window == 0:
                    thr = cfg.reinit_threshold if cfg.reinit_threshold > 0.0 else None
                    if _init.bad_start(
                        np.array(self._hist),
                        window=cfg.reinit_window,
                        threshold=thr,
                        dof=4,
                        alpha=cfg.reinit_alpha,
                    ):
                        self._bad_start(t_sun)
                        return "bad"
        if len(self._hist) + self._n_unused < cfg.reinit_window:
            t_end = self._att_t + mekf.WATCH_MAX * self._check_ns
        if run_to > t_end or (self._finishing and self._t_next == _FOREVER):
            return "accepted"
        return "watching"

    def _bad_start(self, t_bad: int) -> None:
        self.attempts.append(InitAttempt(self._att_t, self._att_idx, self._att_resid, "bad start"))
        if self.log is not None:
            self.log(
                f"bad start at stamp {self._att_t} ns (NIS test failed at the sun reading "
                f"{t_bad} ns): re-initialising on the next sun reading"
            )
        self.n_reinit += 1
        self._hold = []
        self._hist = []
        self._n_unused = 0
        self.reacquired = [r for r in self.reacquired if r.t_ns < self._att_t]
        self._reacq = None
        self._reacq_none = set()
        self._reacq_tried = {}
        self.not_reacquired = [h for h in self.not_reacquired if h[1] < self._att_t]
        self.lost_stretches = [x for x in self.lost_stretches if x.t_ns < self._att_t]
        self._lost_from = None
        self._stretch_at = None
        self._late = None
        self._after = t_bad
        self._t_next = _FOREVER
        self.phase = "wait"

    # -- running steps
    def _reg(self, lo: int, hi: int) -> F64:
        """Gyro regressor (FilterConfig.gyro_regressor) of final buffer rows lo..hi-1."""
        w = self._g.cols["w"]
        mode = self.cfg.gyro_regressor
        out = np.ascontiguousarray(w[lo:hi].copy())
        lin = self.linearisation
        if lin is not None and lin.gyro_reg is not None:  # "smoothed": the first pass's
            return np.ascontiguousarray(lin.regressor_at(self._g.t[lo:hi], out))
        if mode in ("raw", "smoothed"):
            return out
        n_all = self._g_total
        if n_all < 2:
            return out
        for r in range(lo, hi):
            gi = self._g.base + r  # global sorted index
            first = gi == 0
            last = self._finishing and gi == n_all - 1
            if mode == "previous":
                out[r - lo] = w[r] if first else w[r - 1]
            else:  # neighbors
                if first:
                    out[r - lo] = w[r + 1]
                elif last:
                    out[r - lo] = w[r - 1]
                elif r + 1 >= w.shape[0]:
                    out[r - lo] = w[r]  # the pending step's sample: not used before its successor
                else:
                    out[r - lo] = 0.5 * (w[r - 1] + w[r + 1])
        return out

    def _reacquisition(self, t0: int) -> tuple[int, bool] | None:
        """The re-acquisitions and lost stretches after the lost holes
        (mekf._run_reacquiring, step by step): with the pending step where one is decided,
        set the state (or start the stretch) now; before it, ``(cap, reset)``: run no step
        beyond ``cap`` (while undecided: the step before the hole's end, or in a stretch the
        readings final; once decided: its step, the transition into it flagged).  None: no
        cap."""
        cfg = self.cfg
        if self._reacq is not None and self._reacq[0] == t0:
            t_r, decided, t_a, t_b = self._reacq
            t_s = decided[0]
            g = self._g
            resid = mekf.set_reacquired(self._st, decided, t_r, g.t, g.cols["w"], g.cols["hv"],
                                        cfg, self._ca, self._dt_gyro())  # fmt: skip
            r = mekf.Reacquisition(t_r, t_a, (t_b - t_a) * 1e-9, resid, t_s)
            self.reacquired.append(r)
            self._reacq = None
            self._lost_from = None
            if self.log is not None:
                late = "" if t_r == t_b else f" {(t_r - t_b) * 1e-9:.1f} s after it"
                self.log(
                    f"imu/data_raw: the attitude is lost over the gyro hole of {r.hole_s:.3f} "
                    f"s after stamp {t_a} ns (reacquire_deg); re-acquired{late} from the "
                    f"sun reading at {t_s} ns (residual {resid:.2f} px)"
                )
        if self._stretch_at is not None and self._stretch_at[1] == t0:
            t_a, t_b = self._stretch_at
            self._lost_from = t_b
            self._stretch_at = None
            self.lost_stretches.append(mekf.LostStretch(t_b, t_a, (t_b - t_a) * 1e-9))
        if self._reacq is not None:
            return (self._reacq[0], True)
        if self._stretch_at is not None:
            return (self._stretch_at[1], True)
        # final: the sun and TAM readings to final_until, the gyro's (held rates) to the
        # last final reading
        fu = min(self.final_until, self._last_final_gyro_t)
        m, sb = self._m, self._s
        args = (sb.t, sb.cols["x"], sb.cols["S"], m.t, m.cols["B"], m.cols["Be"], self._g.t,
                self._g.cols["w"], cfg, self._dt_gyro())  # fmt: skip
        if self._late is not None:  # in a lost stretch: a sun reading after the limit
            t_a, t_b = self._late
            nxt = mekf.late_limit(self._lost, self._lost.index(self._late))
            upto = min(nxt, fu + 1)
            found = mekf.find_reacquisition(t_b, upto, *args, self._reacq_tried.get(t_b))
            self._reacq_tried[t_b] = upto
            if found is not None:
                self._reacq = (found[0], found, t_a, t_b)
                self._late = None
                return (found[0], True)
            if fu < nxt - 1 and not self._finishing:
                return (fu, False)  # undecided: the readings to fu are passed
            self._late = None
            self._not_reacquired(t_a, t_b)
        for n, (t_a, t_b) in enumerate(self._lost):
            if t_b <= t0 or t_b in self._reacq_none:
                continue
            lim = mekf.reacquire_limit(self._lost, n)
            upto = min(lim, fu + 1)
            found = mekf.find_reacquisition(t_b, upto, *args, self._reacq_tried.get(t_b))
            self._reacq_tried[t_b] = upto
            if found is not None:
                self._reacq = (t_b, found, t_a, t_b)
                return (t_b, True)
            if fu >= lim - 1 or self._finishing:
                # no sun reading re-acquires it in time: a lost stretch from its end
                self._reacq_none.add(t_b)
                self._stretch_at = (t_a, t_b)
                if lim < mekf.late_limit(self._lost, n):
                    self._late = (t_a, t_b)
                    self._reacq_tried[t_b] = lim
                else:
                    self._not_reacquired(t_a, t_b)
                if self.log is not None:
                    self.log(
                        f"imu/data_raw: the attitude is lost over the gyro hole of "
                        f"{(t_b - t_a) * 1e-9:.3f} s after stamp {t_a} ns and no sun reading "
                        "re-acquires it before the next lost hole or within 10 s: no updates "
                        "(the attitude unknown) until a sun reading re-acquires it"
                    )
                return (t_b, True)
            return (t_b - 1, False)  # undecided: wait before the hole's end
        return None

    def _not_reacquired(self, t_a: int, t_b: int) -> None:
        """Name a lost hole no sun reading re-acquires before the next lost hole."""
        self.not_reacquired.append((t_a, t_b))
        if self.log is not None:
            self.log(
                f"imu/data_raw: no sun reading re-acquires the attitude lost over the gyro "
                f"hole after stamp {t_a} ns before the next lost hole or the end: the "
                "attitude after it is not known until the next re-acquisition"
            )

    def _run_available(self) -> bool:
        """Run the steps whose successor is final; True if any step ran."""
        if self._t_next == _FOREVER:
            return False
        gl = self._last_final_gyro_t
        if gl == _NEVER:
            return False
        limit = gl  # steps after the last final gyro sample wait (or are dropped at the end)
        t0 = self._t_next
        reset_last = False
        if self._lost:
            cap = self._reacquisition(t0)
            if cap is not None:
                limit, reset_last = min(limit, cap[0]), cap[1]
                if limit < t0:
                    return False
        g, m, s = self._g, self._m, self._s
        g_lo = int(np.searchsorted(g.t, t0, side="left"))
        g_hi = int(np.searchsorted(g.t, limit, side="right"))
        m_lo = int(np.searchsorted(m.t, t0, side="left"))
        m_hi = int(np.searchsorted(m.t, limit, side="right"))
        s_lo = int(np.searchsorted(s.t, t0, side="left"))
        s_hi = int(np.searchsorted(s.t, limit, side="right"))
        steps = np.unique(np.concatenate([g.t[g_lo:g_hi], m.t[m_lo:m_hi], s.t[s_lo:s_hi]]))
        if steps.size == 0 or steps[0] != t0:
            # the pending step must be the first (it has an event at t0)
            steps = np.unique(np.concatenate([[t0], steps]))
        last = self._finishing and self._g_total == g.base + g_hi and g_hi == len(g)
        n_run = steps.size if last else steps.size - 1
        if n_run <= 0:
            return False
        if n_run > MAX_CHUNK:
            n_run = MAX_CHUNK
            last = False
        steps = steps[: n_run + (0 if last else 1)]
        t_hi = int(steps[-1])
        # events of the passed steps (the pending last one's events are included; the
        # kernel does not run it)
        g_hi = int(np.searchsorted(g.t, t_hi, side="right"))
        m_hi = int(np.searchsorted(m.t, t_hi, side="right"))
        s_hi = int(np.searchsorted(s.t, t_hi, side="right"))
        hb = self._held_g - g.base
        gyro = np.ascontiguousarray(g.cols["w"][hb:g_hi])
        reg = self._reg(hb, g_hi)
        step_gyro = np.full(steps.size, -1, dtype=np.int64)
        pos = np.searchsorted(steps, g.t[g_lo:g_hi])
        step_gyro[pos] = np.arange(g_lo, g_hi, dtype=np.int64) - hb
        # the stamp of the reading held at each step (from the held one on: as the batch's)
        gt_run = g.t[hb:g_hi]
        hi = np.searchsorted(gt_run, steps, side="right") - 1
        step_held_t = np.where(hi >= 0, gt_run[np.maximum(hi, 0)], steps).astype(np.int64)
        hv_run = g.cols["hv"][hb:g_hi]
        step_hole_var = np.zeros((0, 3))
        if np.any(hv_run > 0.0):
            step_hole_var = np.ascontiguousarray(
                np.where((hi >= 0)[:, None], hv_run[np.maximum(hi, 0)], 0.0)
            )
        mt = m.t[m_lo:m_hi]
        st_t = s.t[s_lo:s_hi]
        mag_lo = np.searchsorted(mt, steps, side="left").astype(np.int64)
        mag_hi = np.searchsorted(mt, steps, side="right").astype(np.int64)
        sun_lo = np.searchsorted(st_t, steps, side="left").astype(np.int64)
        sun_hi = np.searchsorted(st_t, steps, side="right").astype(np.int64)
        ev = mekf._Events(
            step_t=steps.astype(np.int64),
            step_gyro=step_gyro,
            gyro=gyro,
            gyro_reg=reg,
            gyro_orig=np.zeros(0, dtype=np.int64),
            mag_lo=mag_lo,
            mag_hi=mag_hi,
            mag=np.ascontiguousarray(m.cols["B"][m_lo:m_hi]),
            B_eci=np.ascontiguousarray(m.cols["Be"][m_lo:m_hi]),
            mag_t=mt,
            sun_lo=sun_lo,
            sun_hi=sun_hi,
            sun=np.ascontiguousarray(s.cols["x"][s_lo:s_hi]),
            S_eci=np.ascontiguousarray(s.cols["S"][s_lo:s_hi]),
            sun_t=st_t,
            sun_orig=np.zeros(0, dtype=np.int64),
            sun_step=np.zeros(0, dtype=np.int64),
            lin_cal=(
                np.zeros((0, mekf.N_CAL))
                if self.linearisation is None
                else self.linearisation.at(steps)
            ),
            step_held_t=step_held_t,
            step_hole_var=step_hole_var,
        )
        if reset_last and int(steps[-1]) == limit and not last:
            ev.step_reset = np.zeros(steps.size, dtype=bool)
            ev.step_reset[-1] = True  # the transition across the lost hole (mekf.RESET_VAR)
        if self._lost_from is not None:  # a lost stretch: no updates (mekf._run_reacquiring)
            ev.mag_hi = ev.mag_lo.copy()
            ev.sun_hi = ev.sun_lo.copy()
        outd = mekf._alloc(steps.size, mt.size, st_t.size)
        kst = {
            "q": self._st["q"],
            "cal": self._st["cal"],
            "P": self._st["P"],
            "w_meas": self._st["w_meas"],
            "held": np.array([0], dtype=np.int64),
            "sens": self._st["sens"],
        }
        mekf._run_steps(0, n_run, ev, self._ca, kst, outd, False)
        self._held_g = self._g.base + hb + int(kst["held"][0])
        # slice the run steps and the measurements processed at them
        sl = slice(0, n_run)
        n_m = int(mag_lo[n_run]) if not last else mt.size
        n_s = int(sun_lo[n_run]) if not last else st_t.size
        gidx_local = outd["gyro_index"][sl]
        grows = hb + gidx_local
        k0 = self._k
        if k0 == 0:
            self.gyro_reg0 = reg[0].copy()  # regressor of the held sample at step 0
        chunk = StepChunk(
            k0=k0,
            t_ns=steps[sl].astype(np.int64),
            is_gyro=step_gyro[sl] >= 0,
            gyro_index=g.cols["idx"][grows].astype(np.int64),
            gyro=g.cols["w"][grows].copy(),
            gyro_reg=(
                reg[gidx_local].copy()
                if self.linearisation is not None and self.linearisation.gyro_reg is not None
                else None
            ),
            q_minus=outd["q_minus"][sl],
            cal_minus=outd["cal_minus"][sl],
            q_plus=outd["q_plus"][sl],
            cal_plus=outd["cal_plus"][sl],
            dx_plus=outd["dx_plus"][sl],
            P_plus=outd["P_plus"][sl],
            sens_plus=outd["sens_plus"][sl],
            phi_top=outd["phi_top"][sl],
            q_top=outd["q_top"][sl],
            q_diag=outd["q_diag"][sl],
            w_hat=outd["w_hat"][sl],
            step_nis=outd["step_nis"][sl],
            step_dof=outd["step_dof"][sl],
            tam_t_ns=mt[:n_m].copy(),
            tam_step=(np.searchsorted(steps, mt[:n_m]) + k0).astype(np.int64),
            tam_nu=outd["tam_nu"][:n_m],
            tam_S=outd["tam_S"][:n_m],
            tam_nis=outd["tam_nis"][:n_m],
            tam_used=outd["tam_used"][:n_m],
            dss_t_ns=st_t[:n_s].copy(),
            dss_step=(np.searchsorted(steps, st_t[:n_s]) + k0).astype(np.int64),
            dss_nu=outd["dss_nu"][:n_s],
            dss_S=outd["dss_S"][:n_s],
            dss_nis=outd["dss_nis"][:n_s],
            dss_used=outd["dss_used"][:n_s],
            last=last,
        )
        self._k += n_run
        self._t_next = _FOREVER if last else int(steps[n_run])
        self._hold.append(chunk)
        return True


# ============================================================================ array feed


def arrival_order(inputs: mekf.FilterInputs) -> list[tuple[int, int, int]]:
    """All samples of ``inputs`` as ``(stamp_ns, kind, index)``, sorted (stamp, then kind).

    ``kind`` is ``0`` gyro, ``1`` TAM, ``2`` DSS; ``index`` is the sample's row in its arrays.
    This is the order in which a bag recorded in stamp order plays the three topics.
    """
    ev = [(int(t), 0, i) for i, t in enumerate(inputs.gyro_t_ns)]
    ev += [(int(t), 1, i) for i, t in enumerate(inputs.mag_t_ns)]
    ev += [(int(t), 2, i) for i, t in enumerate(inputs.sun_t_ns)]
    ev.sort()
    return ev


def feed(
    sf: StreamingFilter,
    inputs: mekf.FilterInputs,
    order: list[tuple[int, int, int]] | None = None,
    *,
    advance_every: int = 64,
    window_ns: int = 20_000_000,
    on_sample: Callable[[int, int], None] | None = None,
    finish: bool = True,
) -> list[StepChunk]:
    """Push the samples of ``inputs`` into ``sf`` one at a time, as a live node would.

    After every ``advance_every``-th sample ``sf.advance(latest stamp - window_ns)`` declares
    the older stamps final; at the end ``sf.finish()`` (unless ``finish=False``).

    Args:
        sf: the streaming filter.
        inputs: the flight's arrays (``sun_ok`` ``None``: each reading's ``ok`` is not given).
        order: ``(stamp, kind, index)`` items (default :func:`arrival_order`); any order, e.g.
            a shuffled one, to exercise the reorder window and the rejections.
        advance_every: samples between two ``advance`` calls (>= 1).
        window_ns: the reorder window [ns].
        on_sample: called as ``on_sample(n, total)`` after the ``n``-th sample (0-based).
        finish: call ``sf.finish()`` at the end.

    Returns:
        The chunks emitted (also passed to ``sf``'s ``on_steps``).
    """
    if advance_every < 1:
        raise ValueError(f"advance_every must be >= 1, got {advance_every}")
    ev = arrival_order(inputs) if order is None else order
    sun_ok = inputs.sun_ok
    out: list[StepChunk] = []
    total = len(ev)
    for n, (_, k, i) in enumerate(ev):
        if k == 0:
            sf.add_gyro(int(inputs.gyro_t_ns[i]), inputs.gyro[i])
        elif k == 1:
            sf.add_mag(int(inputs.mag_t_ns[i]), inputs.mag[i], inputs.B_eci[i])
        else:
            ok = None if sun_ok is None else bool(sun_ok[i])
            sf.add_sun(int(inputs.sun_t_ns[i]), inputs.sun[i], inputs.S_eci[i], ok)
        if n % advance_every == 0:
            out += sf.advance(sf.latest_t_ns - window_ns)
        if on_sample is not None:
            on_sample(n, total)
    if finish:
        out += sf.finish()
    return out


def _count_le(items: list[tuple[Any, ...]], until: int) -> int:
    """Number of leading items (stamp-sorted) with stamp <= until."""
    lo, hi = 0, len(items)
    while lo < hi:
        mid = (lo + hi) // 2
        if items[mid][0] <= until:
            lo = mid + 1
        else:
            hi = mid
    return lo
