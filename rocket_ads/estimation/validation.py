"""Input validation: the documented handling of bad sensor samples (INTERFACES "Bad input").

One screen, :class:`InputScreen`, is applied to the samples of each input topic in arrival
order (the bag's storage / log-time order) on both estimator paths: the streaming filter
(topics, :class:`rocket_ads.estimation.streaming.StreamingFilter` with ``validation``) and the
estimator's direct ``input_bag`` path (:func:`screen_arrays`, a pre-pass over the bag's
arrays).  Each topic is screened on its own, in its own order, so the decisions are the same on
both paths (but for a held reading whose contradicting successor arrives only after the
streaming filter's horizon passed it: :meth:`InputScreen.release_until`).  Every rejection is
counted per topic and reason (:class:`rocket_ads.estimation.streaming.Rejections`) and logged
with the topic name, the stamp (UTC ISO and ns) and the reason.

Checks and reasons (per sample ``t`` of topic ``X``; ``cfg`` = :class:`ValidationConfig`):

============== =============================================================================
reason          rule (rejected sample, the run continues unless said otherwise)
============== =============================================================================
non_finite      a NaN or infinite value
saturated       gyro: some ``|w_i| >= cfg.gyro_range`` [rad/s] (``0`` = off)
spike           gyro: some ``|w_i - w_prev,i| > cfg.gyro_spike`` [rad/s] against the last
                accepted sample, times the interval in nominal ones (the median of the last
                9) where readings were lost in between (not across a gap above ``gap_s``);
                after ``spike_reset`` consecutive spikes the new level is accepted (a step)
off_array       sun: ``|x| > cfg.sun_max_px`` [px] (the centroid cannot lie off the array)
out_of_range    gps: ``|lat| > 90`` deg, ``|lon| > 360`` deg or altitude outside
                ``[-12 km, 50,000 km]``
duplicate       stamp equal to the previous accepted stamp of the topic
out_of_order    stamp below the previous accepted stamp of the topic
stamp_jump      stamp ahead of the topic's time and not confirmed: more than
                ``cfg.stamp_hold`` nominal intervals of the topic (the median of its last 9
                accepted ones; any step of its second sample), or more than ``max_gap_s``,
                after the previous accepted stamp, and the topic's next sample lies between
                the two (mag / sun / gps: one that arrives within the streaming filter's
                reorder window); still held at the end: a step above ``max_gap_s`` of the
                gyro, or of another topic beyond the gyro's last stamp.  A topic's first
                sample is held for its next one alike (rejected when that lies before it;
                mag / sun / gps: or over a day after it, ``FIRST_STEP_MAX_NS``).  Both need
                ``stamp_hold > 0`` (as the ``false_start`` rule)
false_start     gyro: the topic's first samples, spanning less than ``max_gap_s``, before a
                gap beyond ``max_gap_s`` (a recorder's clock set after they were stamped, a
                first stamp of 0): dropped once the start after the gap spans ``max_gap_s``,
                the topic starting again there (said in the end's input warnings whatever
                the share); a sample between the two segments before that shows the wrong
                stamps were after the gap: those are rejected (``stamp_jump``) and the first
                segment goes on; at the end the longer segment is kept.  Until then both are
                kept back (:meth:`InputScreen.held` is the first stamp)
no_position     mag / sun: the stamp lies outside the position track (with its 1 s tolerance
                and its ballistic continuation): no reference field or sun direction
                (streaming ``_finalize`` / :func:`track_inputs`)
field_magnitude mag: ``| |B~| - |B_igrf| | > cfg.field_tolerance_nT`` (scalar check, paper
                section V; applied where the reference field is known: streaming
                ``_finalize`` / :func:`track_inputs`)
gap             gyro: an interval above ``gap_s`` is flagged (counted in ``gaps``, the filter
                propagates through it); above ``max_gap_s`` (confirmed by the next sample,
                after at least ``max_gap_s`` of samples) the run **stops** with
                :class:`InputError`
============== =============================================================================

A confirmed forward jump (a real gap, lost readings) is accepted.  Candidates are held back
until confirmed, so a wrong stamp in the future never moves the filter's processing horizon,
and never makes the topic's next readings look out of order (a flipped bit in
``header.stamp.nanosec`` moves a stamp by up to 0.54 s: below ``max_gap_s``, but 107 gyro
readings at 200 Hz).  A next sample at or before the previous accepted stamp (itself out of
order or repeated) says nothing about the candidate, which waits for the one after.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from statistics import median_low
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.sensors.sun_sensor import HALF_ARRAY_PX

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

__all__ = [
    "InputError",
    "InputScreen",
    "ValidationConfig",
    "VALIDATION_PARAMS",
    "field_magnitude_bad",
    "iso_stamp",
    "position_plausible",
    "rejection_warnings",
    "screen_arrays",
    "screen_flight",
    "stamp_text",
    "track_inputs",
]

_DEG = math.pi / 180.0
_NS = 1_000_000_000
#: a TAM / sun / GPS topic's first reading more than this before its next is not of the
#: flight (a clock not yet set: a first fix stamped 0 made the IGRF epoch 1970) [ns]
FIRST_STEP_MAX_NS = 86_400 * _NS
#: topics of the screen (the keys of the streaming filter)
SCREEN_TOPICS = ("gyro", "mag", "sun", "gps")


class InputError(RuntimeError):
    """Fatal bad input (e.g. a gyro gap beyond ``max_gap_s``); names topic, stamp and reason."""


def iso_stamp(t_ns: int) -> str:
    """A stamp as UTC ISO 8601 with nanoseconds (``2005-07-10T12:01:05.000000000Z``)."""
    try:
        return str(np.datetime64(int(t_ns), "ns")) + "Z"
    except (OverflowError, ValueError):  # pragma: no cover - int64 always converts
        return "?"


def stamp_text(t_ns: int) -> str:
    """``<ns> ns (<UTC ISO>)``: how messages name a stamp."""
    return f"{int(t_ns)} ns ({iso_stamp(t_ns)})"


@dataclass
class ValidationConfig:
    """Thresholds of the input screen (documented in ``config/estimator.yaml``).

    Attributes:
        gyro_range: gyro measuring range [rad/s]; a component at or beyond it is saturated
            (default 4000 deg/s, above the spin of the standard flights); ``0`` = off.
        gyro_spike: largest plausible change of a gyro component between consecutive samples
            [rad/s] (default 10 rad/s = 573 deg/s; the standard flights reach 4.1); ``0`` = off.
        spike_reset: consecutive spikes after which the new level is accepted [1].
        gap_s: a gyro interval above this is a flagged gap [s].
        max_gap_s: a confirmed gyro gap above this stops the run; a forward stamp step
            above it needs confirmation (every topic, also before its intervals are known) [s].
        stamp_hold: a forward stamp step above this many nominal intervals of the topic (the
            median of its last 9) needs confirmation [1] (default 1.5: a lost reading);
            ``0`` = only steps above ``max_gap_s``.
        field_tolerance_nT: largest ``| |B~| - |B_igrf| |`` [nT] (default 6000 nT; the raw
            readings of the standard flights reach 3000 nT: scale, bias and field-model
            error); ``0`` = off.
        sun_max_px: largest ``|x~c|`` on the array [px] (half the 2048-pixel array);
            ``0`` = off.
    """

    gyro_range: float = 4000.0 * _DEG
    gyro_spike: float = 10.0
    spike_reset: int = 3
    gap_s: float = 0.1
    max_gap_s: float = 1.0
    stamp_hold: float = 1.5
    field_tolerance_nT: float = 6000.0
    sun_max_px: float = HALF_ARRAY_PX

    def __post_init__(self) -> None:
        for f in fields(self):
            v = float(getattr(self, f.name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"validation parameter {f.name} must be finite and >= 0, not {v}")
        if self.max_gap_s <= 0 or self.gap_s <= 0:
            raise ValueError("validation parameters gap_s and max_gap_s must be > 0")
        if self.spike_reset < 1:
            raise ValueError("validation parameter spike_reset must be >= 1")
        self.spike_reset = int(self.spike_reset)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> ValidationConfig:
        """Take the known keys of a flat parameter dict (others are ignored)."""
        names = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {
            k: (int(v) if k == "spike_reset" else float(v)) for k, v in params.items() if k in names
        }
        return cls(**kw)


#: estimator node parameters of the screen: name -> description with units
VALIDATION_PARAMS: dict[str, str] = {
    "gyro_range": "gyro range: a component at or beyond it is saturated; 0 = off [rad/s]",
    "gyro_spike": "largest gyro change between consecutive samples; 0 = off [rad/s]",
    "spike_reset": "consecutive gyro spikes after which the new level is accepted [1]",
    "gap_s": "a gyro interval above this is a (flagged) gap [s]",
    "max_gap_s": "a gyro gap above this stops the run; forward stamp jumps need confirmation [s]",
    "stamp_hold": (
        "a forward stamp step above this many of the topic's nominal intervals needs "
        "confirmation by the next sample; 0 = only steps above max_gap_s [1]"
    ),
    "field_tolerance_nT": "largest | |B~| - |B_igrf| | (scalar check); 0 = off [nT]",
    "sun_max_px": "largest |centroid| on the array; 0 = off [px]",
}


def field_magnitude_bad(B_nT: ArrayLike, B_ref_nT: ArrayLike, tolerance_nT: float) -> B8:
    """Scalar check: ``| |B~| - |B_ref| | > tolerance`` per reading, ``(...,)`` of ``(..., 3)``.

    ``tolerance <= 0`` disables the check (all False).  Non-finite inputs are not flagged here.
    """
    b = np.asarray(B_nT, dtype=np.float64)
    r = np.asarray(B_ref_nT, dtype=np.float64)
    if tolerance_nT <= 0:
        return np.zeros(b.shape[:-1], dtype=bool)
    d = np.abs(np.linalg.norm(b, axis=-1) - np.linalg.norm(r, axis=-1))
    return np.asarray(d > tolerance_nT, dtype=bool)


def screen_flight(screen: InputScreen, flight: Any, log_t: dict[str, I64]) -> dict[str, I64]:
    """:func:`screen_arrays` over a flight's four sensor topics.

    Args:
        screen: the screen.
        flight: a :class:`rocket_ads.flight.FlightData` (the bag's samples, storage order).
        log_t: the bag's log times per topic, keyed ``imu``, ``mag``, ``sun``, ``gps``
            (:func:`rocket_ads.bag_io.read_flight` ``log_times``).

    Returns:
        ``{"gyro", "mag", "sun", "gps": indices of the accepted samples}``.
    """
    pos = np.stack([flight.lat_deg, flight.lon_deg, flight.alt_m], axis=-1)
    return screen_arrays(
        screen,
        {
            "gyro": (flight.gyro_t_ns, flight.gyro),
            "mag": (flight.mag_t_ns, flight.mag),
            "sun": (flight.sun_t_ns, flight.sun.reshape(-1, 1)),
            "gps": (flight.pos_t_ns, pos),
        },
        {"gyro": log_t["imu"], "mag": log_t["mag"], "sun": log_t["sun"], "gps": log_t["gps"]},
    )


#: share of a topic's samples rejected above which the run warns (:func:`rejection_warnings`)
REJECTED_WARN_SHARE = 0.01

#: what to check when most of a topic's rejections have this reason
_REJECTION_HINTS = {
    "out_of_order": (
        "its stamps go backwards in the bag's order (the order the messages were logged in); "
        "each topic is taken in that order and a stamp below the previous one is bad input "
        "(INTERFACES.md): if the stamps are right and only the log times are not, write the "
        "bag with each message's log time at its stamp"
    ),
    "duplicate": "the same stamp repeats: check the driver's time stamping",
    "field_magnitude": (
        "|B| disagrees with the IGRF at the positions: check the magnetometer's unit "
        "(sensor_msgs/MagneticField is in tesla) and the position track"
    ),
    "no_position": "the readings lie outside the position track (gps/fix or trajectory file)",
    "spike": "check gyro_spike against the flight's angular accelerations",
    "sun_not_usable": (
        "the Earth hides the sun at these stamps and positions: check that the stamps are UTC "
        "and the position track is the flight's"
    ),
    "saturated": "check gyro_range against the gyro's range",
    "false_start": (
        "the gyro's first readings lie before a gap beyond max_gap_s: the flight starts after "
        "it; check the recorder's clock (set after the first readings were stamped?)"
    ),
}


def rejection_warnings(
    received: dict[str, int],
    rejected: dict[str, dict[str, int]],
    names: dict[str, str] | None = None,
    first: dict[tuple[str, str], tuple[int, str]] | None = None,
    share: float = REJECTED_WARN_SHARE,
) -> list[str]:
    """One line per topic with more than ``share`` of its samples rejected (or a false start:
    the flight's start cut, said whatever its share).

    A few rejected samples are routine (each is logged as it happens); a topic losing a
    noticeable share of its data degrades the solution without stopping the run, so the run
    says so at its end, with the reasons, the first stamp and what to check.  GPS messages
    without a fix (``no_fix``) do not count.

    Args:
        received: samples received per topic key (``gyro``, ``mag``, ``sun``, ``gps``).
        rejected: ``{topic key: {reason: count}}``.
        names: topic key -> topic name for the lines.
        first: ``{(topic key, reason): (t_ns, detail)}`` of the first rejection.
        share: the threshold (fraction of the received samples).

    Returns:
        The lines (empty when no topic is above the threshold).
    """
    out = []
    for key, all_reasons in rejected.items():
        # a GPS without lock (before launch, in the boost) is routine, not bad data
        reasons = {r: n for r, n in all_reasons.items() if r != "no_fix"}
        n_rej = int(sum(reasons.values()))
        n_recv = int(received.get(key, 0))
        if n_recv <= 0 or (n_rej <= share * n_recv and "false_start" not in reasons):
            continue
        top = sorted(reasons.items(), key=lambda kv: (kv[0] != "false_start", -kv[1]))
        line = (
            f"{(names or {}).get(key, key)}: {n_rej} of {n_recv} samples rejected "
            f"({100.0 * n_rej / n_recv:.1f} %): " + ", ".join(f"{r} {n}" for r, n in top)
        )
        t_first = (first or {}).get((key, top[0][0]))
        if t_first is not None:
            line += f"; the first {top[0][0]} at stamp {stamp_text(int(t_first[0]))}"
        hint = _REJECTION_HINTS.get(top[0][0])
        out.append(line + (f"; {hint}" if hint else ""))
    return out


def track_inputs(
    flight: Any, reference: Any, field_tolerance_nT: float, rejections: Any = None
) -> Any:
    """The filter inputs of screened samples: reference at the stamps, two more checks.

    The step after :func:`screen_arrays` on the direct path and for the two-pass start's pilot
    (the same samples on both estimator paths): magnetometer and sun readings outside the
    position track are dropped (``no_position``, :meth:`rocket_ads.reference.ReferenceModel.
    covers`), the reference field and sun direction are evaluated at the rest
    (:func:`rocket_ads.estimation.mekf.prepare_inputs`), and readings failing the scalar field
    check (:func:`field_magnitude_bad`) are dropped (``field_magnitude``).

    Args:
        flight: the accepted samples, a :class:`rocket_ads.flight.FlightData`.
        reference: the :class:`rocket_ads.reference.ReferenceModel` of the accepted positions.
        field_tolerance_nT: the scalar check's tolerance (``<= 0`` = off).
        rejections: a :class:`rocket_ads.estimation.streaming.Rejections` for the dropped
            readings, or ``None``.

    Returns:
        :class:`rocket_ads.estimation.mekf.FilterInputs` of the kept samples (the gyro's all).

    Raises:
        ValueError: from :func:`rocket_ads.estimation.mekf.prepare_inputs`.
    """
    from dataclasses import replace

    from rocket_ads.estimation.mekf import prepare_inputs

    def in_track(key: str, stamps: I64) -> B8:
        inside = np.asarray(reference.covers(stamps), dtype=bool)
        if rejections is not None:
            for tt in stamps[~inside].tolist():
                rejections.add(key, "no_position", int(tt), "stamp outside the position track")
        return inside

    m_in = in_track("mag", flight.mag_t_ns)
    s_in = in_track("sun", flight.sun_t_ns)
    inp = prepare_inputs(
        replace(
            flight,
            mag_t_ns=flight.mag_t_ns[m_in],
            mag=flight.mag[m_in],
            sun_t_ns=flight.sun_t_ns[s_in],
            sun=flight.sun[s_in],
        ),
        reference,
    )
    bad = field_magnitude_bad(inp.mag, inp.B_eci, field_tolerance_nT)
    if rejections is not None:
        for i in np.flatnonzero(bad).tolist():
            d = float(np.linalg.norm(inp.mag[i]) - np.linalg.norm(inp.B_eci[i]))
            rejections.add(
                "mag",
                "field_magnitude",
                int(inp.mag_t_ns[i]),
                f"|B~| - |B_igrf| = {d:.0f} nT beyond field_tolerance_nT {field_tolerance_nT:g} nT",
            )
    good = ~bad
    return replace(inp, mag_t_ns=inp.mag_t_ns[good], mag=inp.mag[good], B_eci=inp.B_eci[good])


@dataclass
class _TopicState:
    last_t: int | None = None
    last_v: Any = None
    cand: tuple[int, Any, Any] | None = None
    n_spike: int = 0
    #: the last accepted intervals [ns] (gyro: the spike check's nominal interval)
    recent_d: deque[int] = field(default_factory=lambda: deque(maxlen=9))
    #: the stamp of the last sample that reached the spike check, accepted or not [ns]
    seen_t: int | None = None
    #: gyro: the accepted readings of the topic's start, kept back until they span
    #: ``max_gap_s`` (a gap beyond it before then is a false start, not a fatal gap)
    start: list[tuple[str, int, Any, Any]] = field(default_factory=list)
    started: bool = False
    #: the screen's ``gaps`` when the start began (a false start's gaps are not the flight's)
    gaps0: dict[str, Any] | None = None
    #: gyro, after a false start until the start after the gap spans ``max_gap_s``: the
    #: segment before the gap (its state, the screen's gaps then, the gap), restored if a
    #: reading between the two contradicts the new one (the wrong stamps were after the gap)
    prior: tuple[dict[str, Any], dict[str, Any], int, int] | None = None


Released = tuple[str, int, Any, Any]


def position_plausible(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> Any:
    """Finite, ``|lat| <= 90 deg``, ``|lon| <= 360 deg``, ``-12 km <= alt <= 50,000 km``
    (elementwise; the screen's ``out_of_range`` test, also used for the smoother's positions)."""
    lat, lon, alt = (np.asarray(a, dtype=np.float64) for a in (lat_deg, lon_deg, alt_m))
    with np.errstate(invalid="ignore"):
        return (np.abs(lat) <= 90.0) & (np.abs(lon) <= 360.0) & (alt >= -12e3) & (alt <= 5e7)


class InputScreen:
    """The per-topic screen of the module docstring, one sample at a time.

    Args:
        cfg: thresholds.
        rejections: a :class:`rocket_ads.estimation.streaming.Rejections` (counts, log).
        log: one-line sink for warnings (gaps, spike resets); ``None`` = silent.
        names: topic key -> topic name, for the messages.

    Attributes:
        gaps: ``{"count", "max_s", "first_t_ns"}`` of the flagged gyro gaps.
        received: samples pushed per topic.
    """

    def __init__(
        self,
        cfg: ValidationConfig,
        rejections: Any,
        log: Callable[[str], None] | None = None,
        names: dict[str, str] | None = None,
    ) -> None:
        self.cfg = cfg
        self.rej = rejections
        self.log = log
        self.names = dict(names or {})
        self._st = {k: _TopicState() for k in SCREEN_TOPICS}
        self.gaps: dict[str, Any] = {"count": 0, "max_s": 0.0, "first_t_ns": None}
        self.received = {k: 0 for k in SCREEN_TOPICS}
        #: what :meth:`push` did with its sample: ``accepted``, ``held`` or ``rejected``
        self.last_status = ""
        self._gap_ns = int(round(cfg.gap_s * 1e9))
        self._max_gap_ns = int(round(cfg.max_gap_s * 1e9))

    def _name(self, topic: str) -> str:
        return self.names.get(topic, topic)

    # ------------------------------------------------------------------ stateless checks
    def value_problem(self, topic: str, v: F64) -> tuple[str, str] | None:
        """``(reason, detail)`` of a sample's values, or ``None`` when they are plausible."""
        cfg = self.cfg
        if not bool(np.all(np.isfinite(v))):
            return "non_finite", "NaN or infinite value"
        if topic == "gyro":
            if cfg.gyro_range > 0 and float(np.max(np.abs(v))) >= cfg.gyro_range:
                return (
                    "saturated",
                    f"|w| = {float(np.max(np.abs(v))):.4g} rad/s at or beyond gyro_range "
                    f"{cfg.gyro_range:.4g} rad/s",
                )
        elif topic == "sun":
            if cfg.sun_max_px > 0 and abs(float(v.reshape(-1)[0])) > cfg.sun_max_px:
                return (
                    "off_array",
                    f"centroid {float(v.reshape(-1)[0]):.6g} px beyond +-{cfg.sun_max_px:g} px",
                )
        elif topic == "gps":
            lat, lon, alt = (float(x) for x in v.reshape(3))
            if not bool(position_plausible(lat, lon, alt)):
                return "out_of_range", f"lat {lat:.6g} deg, lon {lon:.6g} deg, alt {alt:.6g} m"
        return None

    # ------------------------------------------------------------------ the screen
    def push(self, topic: str, t_ns: int, value: ArrayLike, payload: Any = None) -> list[Released]:
        """Screen one sample; returns the samples released now, in order.

        A released sample is ``(topic, t_ns, value, payload)``; it may be an earlier held one
        of this topic.

        Raises:
            InputError: a confirmed gyro gap above ``max_gap_s``.
        """
        t = int(t_ns)
        self.received[topic] += 1
        v = np.asarray(value, dtype=np.float64)
        self.last_status = "rejected"
        bad = self.value_problem(topic, v)
        if bad is not None:
            self.rej.add(topic, bad[0], t, bad[1])
            return []
        st = self._st[topic]
        out: list[Released] = []
        if st.prior is not None and st.prior[0]["last_t"] < t < int(st.start[0][1]):
            self._restore_prior(f"the next sample is at stamp {stamp_text(t)}, before them")
        if st.cand is not None:
            ct, cv, cp = st.cand
            if t > ct:
                st.cand = None
                if st.last_t is None and topic != "gyro" and t - ct > FIRST_STEP_MAX_NS:
                    later = f"{(t - ct) * 1e-9:.6g} s later (over a day)"
                    self._reject_jump(topic, ct, f"the topic's next sample is {later}")
                else:
                    out += self._release(topic, ct, cv, cp)
            elif t == ct:
                self.rej.add(topic, "duplicate", t, "stamp repeats the previous (held) one")
                return out
            elif st.last_t is None or t > st.last_t:
                st.cand = None
                self._reject_jump(topic, ct, f"the next sample is at stamp {stamp_text(t)}")
            # else: this sample is itself repeated or out of order (rejected below): the
            # candidate waits for the next one
        last = st.last_t
        if last is not None:
            if t == last:
                self.rej.add(topic, "duplicate", t, "stamp repeats the previous one")
                return out
            if t < last:
                self.rej.add(topic, "out_of_order", t, f"previous stamp {stamp_text(last)}")
                return out
            # the step from the topic's last sample that passed the stamp checks (a gyro
            # spike's too: its stamp was fine)
            ref = last if st.seen_t is None else max(last, st.seen_t)
            if self._held_step(st, t - ref):
                # held until the topic's next sample confirms it (or, mag / sun / gps, the
                # streaming filter's horizon reaches it: release_until; the end: finish)
                st.cand = (t, v, payload)
                self.last_status = "held"
                return out
        elif self.cfg.stamp_hold > 0:
            # the topic's first sample: held until its next one (a wrong future stamp there
            # would make every reading up to it out of order; see the cand rules above)
            st.cand = (t, v, payload)
            self.last_status = "held"
            return out
        rel = self._release(topic, t, v, payload)
        if rel and rel[-1][0] == topic and rel[-1][1] == t:
            self.last_status = "accepted"
        elif self._st[topic].start and self._st[topic].start[-1][1] == t:
            self.last_status = "held"  # the gyro's start, kept back
        return out + rel

    def _held_step(self, st: _TopicState, d: int) -> bool:
        """Whether a forward step ``d`` [ns] of a topic needs confirmation: above
        ``max_gap_s``, or above ``stamp_hold`` nominal intervals (the median of the last 9;
        any step of the topic's second sample)."""
        if d > self._max_gap_ns:
            return True
        h = self.cfg.stamp_hold
        if h <= 0:
            return False
        # the topic's second sample: no interval known yet, so it waits for the third
        return not st.recent_d or d > h * median_low(st.recent_d)

    def held(self, topic: str) -> int | None:
        """The stamp of the topic's held sample (the gyro: of the first of its start, while
        kept back), or ``None``."""
        st = self._st[topic]
        if st.prior is not None and st.prior[0]["start"]:  # kept back until decided
            return min(int(st.prior[0]["start"][0][1]), int(st.start[0][1]))
        if st.start:  # the gyro's start, kept back
            return int(st.start[0][1])
        return None if st.cand is None else int(st.cand[0])

    def release_until(self, until: int) -> list[Released]:
        """Confirm the held mag / sun / gps samples with stamps ``<= until`` (the streaming
        filter's horizon: no sample of the topic between the previous stamp and the held one
        arrived within the reorder window; a reading logged late waits no longer)."""
        out: list[Released] = []
        for topic in SCREEN_TOPICS[1:]:
            st = self._st[topic]
            if st.cand is not None and st.cand[0] <= until:
                ct, cv, cp = st.cand
                st.cand = None
                out += self._release(topic, ct, cv, cp)
        return out

    def _reject_jump(self, topic: str, t: int, why: str) -> None:
        last = self._st[topic].last_t
        ahead = "" if last is None else f"{(t - last) * 1e-9:.6g} s after the previous sample; "
        self.rej.add(topic, "stamp_jump", t, f"{ahead}not confirmed: {why}")

    def _release(self, topic: str, t: int, v: F64, payload: Any) -> list[Released]:
        st = self._st[topic]
        cfg = self.cfg
        if topic == "gyro":
            last = st.last_t
            if last is not None:
                d = t - last
                if cfg.gyro_spike > 0 and d <= self._gap_ns and st.last_v is not None:
                    step = float(np.max(np.abs(v - st.last_v)))
                    # after lost readings (not after rejected ones) the rate had their time
                    # to change as well
                    since = t - (last if st.seen_t is None else max(st.seen_t, last))
                    nominal = median_low(st.recent_d) if st.recent_d else since
                    allowed = cfg.gyro_spike * max(1.0, since / max(nominal, 1))
                    st.seen_t = t
                    if step > allowed:
                        st.n_spike += 1
                        if st.n_spike < cfg.spike_reset:
                            self.rej.add(
                                "gyro",
                                "spike",
                                t,
                                f"change {step:.4g} rad/s from the previous sample above "
                                f"gyro_spike {cfg.gyro_spike:.4g} rad/s"
                                + (
                                    f" x {since / nominal:.3g} intervals"
                                    if allowed > cfg.gyro_spike
                                    else ""
                                ),  # fmt: skip
                            )
                            return []
                        if self.log is not None:
                            self.log(
                                f"{self._name('gyro')}: {st.n_spike} consecutive spikes at "
                                f"{stamp_text(t)}: accepting the new rate level"
                            )
                st.n_spike = 0
                if d > self._max_gap_ns and not st.started and cfg.stamp_hold > 0:
                    return self._false_start(t, v, payload, d)
                if d > self._gap_ns:
                    g = self.gaps
                    g["count"] += 1
                    g["max_s"] = max(float(g["max_s"]), d * 1e-9)
                    if g["first_t_ns"] is None:
                        g["first_t_ns"] = t
                    if d > self._max_gap_ns:
                        raise InputError(
                            f"topic {self._name('gyro')!r}: gap of {d * 1e-9:.6g} s before "
                            f"stamp {stamp_text(t)} exceeds max_gap_s = {cfg.max_gap_s:g} s (the "
                            f"attitude cannot be propagated through it; raise max_gap_s or "
                            f"split the flight)"
                        )
                    if self.log is not None and g["count"] <= 5:
                        self.log(
                            f"{self._name('gyro')}: gap of {d * 1e-9:.6g} s before "
                            f"{stamp_text(t)} (propagated through)"
                        )
        if st.last_t is not None and t > st.last_t:
            st.recent_d.append(t - st.last_t)
        st.last_t = t
        st.last_v = v
        if topic == "gyro" and not st.started and cfg.stamp_hold > 0:
            if not st.start:
                st.gaps0 = dict(self.gaps)
            st.start.append((topic, t, v, payload))
            if t - st.start[0][1] < self._max_gap_ns:
                return []
            return self._flush_start()
        return [(topic, t, v, payload)]

    def _false_start(self, t: int, v: F64, payload: Any, d: int) -> list[Released]:
        """A gyro gap ``d`` beyond ``max_gap_s`` before ``t`` while the readings before it
        span less than ``max_gap_s``: the topic starts again at ``t``; the readings before
        the gap are dropped (``false_start``) once the new start spans ``max_gap_s``, or
        taken back if a reading between the two contradicts the new start."""
        st = self._st["gyro"]
        if st.prior is not None:  # a second false start: the oldest segment goes for good
            self._drop_prior()
        snap = {f.name: getattr(st, f.name) for f in fields(_TopicState) if f.name != "prior"}
        saved = dict(self.gaps)
        if st.gaps0 is not None:
            self.gaps = dict(st.gaps0)  # the gaps within the segment are not the flight's
        fresh = _TopicState()  # the topic starts again (in place: push holds ``st``)
        for f in fields(_TopicState):
            setattr(st, f.name, getattr(fresh, f.name))
        st.prior = (snap, saved, t, d)
        return self._release("gyro", t, v, payload)

    def _drop_prior(self) -> None:
        """The segment before a false start's gap is dropped (counted ``false_start``)."""
        st = self._st["gyro"]
        assert st.prior is not None
        snap, _, t, d = st.prior
        st.prior = None
        seg = snap["start"]
        first, n = int(seg[0][1]), len(seg)
        span = (int(seg[-1][1]) - first) * 1e-9
        why = (
            f"{n} reading(s) over {span:.6g} s, then a gap of {d * 1e-9:.6g} s beyond "
            f"max_gap_s before {stamp_text(t)}: a clock set after they were stamped, or a "
            f"wrong first stamp; the gyro starts again after the gap"
        )
        self.rej.add("gyro", "false_start", first, why, n)  # (and an input warning at the end)

    def _restore_prior(self, why: str) -> None:
        """The start after a false start's gap is wrong (a reading between the two, or a
        shorter flight after it): its readings are rejected (``stamp_jump``) and the segment
        before the gap goes on."""
        st = self._st["gyro"]
        assert st.prior is not None
        snap, saved, t, d = st.prior
        seg = [r[1] for r in st.start] + ([st.cand[0]] if st.cand is not None else [])
        self.rej.add("gyro", "stamp_jump", int(seg[0]),
                     f"{len(seg)} reading(s) {d * 1e-9:.6g} s after the previous sample, not "
                     f"confirmed: {why}", len(seg))  # fmt: skip
        for k, val in snap.items():
            setattr(st, k, val)
        st.prior = None
        self.gaps = saved

    def _flush_start(self) -> list[Released]:
        """The gyro's start is released (it spans ``max_gap_s``, or the input ended)."""
        st = self._st["gyro"]
        if st.prior is not None:
            self._drop_prior()
        st.started = True
        out, st.start = st.start, []
        return out

    def finish(self) -> list[Released]:
        """End of input: a held sample no later one contradicted is accepted when its step is
        within ``max_gap_s`` (nothing tells a last reading after lost ones from a wrong one);
        beyond it, a mag / sun / gps one is confirmed when the gyro reached its stamp, and the
        rest are rejected (``stamp_jump``)."""
        out: list[Released] = []
        g = self._st["gyro"]
        if g.prior is not None:  # a false start and a start after it shorter than max_gap_s:
            n_new = len(g.start) + (g.cand is not None)  # the longer one is the flight
            if len(g.prior[0]["start"]) > n_new:
                self._restore_prior("the flight ends first, the readings before the gap are more")
        for topic in SCREEN_TOPICS:  # the gyro first: its last stamp confirms the others
            st = self._st[topic]
            if st.cand is None:
                out += self._flush_start() if topic == "gyro" else []
                continue
            ct, cv, cp = st.cand
            st.cand = None
            g_last = self._st["gyro"].last_t
            ref = st.last_t if st.seen_t is None or st.last_t is None else max(st.last_t, st.seen_t)
            if ref is None or ct - ref <= self._max_gap_ns:  # (None: the topic's only one)
                out += self._release(topic, ct, cv, cp)
            elif topic != "gyro" and g_last is not None and ct <= g_last:
                out += self._release(topic, ct, cv, cp)
            else:
                self._reject_jump(topic, ct, "no later sample")
            out += self._flush_start() if topic == "gyro" else []
        return out


def _values_ok(cfg: ValidationConfig, topic: str, v: F64) -> bool:
    """Vectorised :meth:`InputScreen.value_problem`: every sample of the topic is plausible."""
    if v.size == 0:
        return True
    if not bool(np.all(np.isfinite(v))):
        return False
    if topic == "gyro":
        return not (cfg.gyro_range > 0 and bool(np.any(np.abs(v) >= cfg.gyro_range)))
    if topic == "sun":
        return not (cfg.sun_max_px > 0 and bool(np.any(np.abs(v[:, 0]) > cfg.sun_max_px)))
    if topic == "gps":
        lat, lon, alt = v[:, 0], v[:, 1], v[:, 2]
        return bool(
            np.all(np.abs(lat) <= 90.0)
            and np.all(np.abs(lon) <= 360.0)
            and np.all((alt >= -12e3) & (alt <= 5e7))
        )
    return True


def _clean_topics(screen: InputScreen, arrays: dict[str, tuple[I64, F64]]) -> bool:
    """Whether the per-sample screen would accept every sample without a message.

    True when the screen is fresh (nothing pushed, nothing held), every value is plausible,
    every topic's stamps increase strictly with no step above ``max_gap_s`` (a step held for
    ``stamp_hold`` is confirmed by the next sample, or at the end), and the gyro has no
    interval above ``gap_s`` and no change above ``gyro_spike``.  Then the decisions do not
    depend on the arrival order across topics.
    """
    cfg = screen.cfg
    if any(st.last_t is not None or st.cand is not None for st in screen._st.values()):
        return False
    for k, (t, v) in arrays.items():
        if not _values_ok(cfg, k, v):
            return False
        d = np.diff(t)
        if d.size and (int(d.min()) <= 0 or int(d.max()) > screen._max_gap_ns):
            return False
        if k == "gyro" and d.size:
            if int(d.max()) > screen._gap_ns:
                return False
            if cfg.gyro_spike > 0 and float(np.max(np.abs(np.diff(v, axis=0)))) > cfg.gyro_spike:
                return False
    return True


def screen_arrays(
    screen: InputScreen,
    arrays: dict[str, tuple[I64, Any]],
    log_t: dict[str, I64] | None = None,
    fast: bool = True,
) -> dict[str, I64]:
    """Run a screen over whole topics in arrival order (the direct path's pre-pass).

    When every sample would pass (:func:`_clean_topics`: the usual case of a good bag) the
    result is computed in bulk, with the same end state of the screen (counts, last stamp
    and value per topic) as the per-sample loop; otherwise (or with ``fast=False``) every
    sample goes through :meth:`InputScreen.push` in arrival order.  (The loop costs ~2.5 s
    for the 124,000 samples of the shipped IMEF bag.)

    Args:
        screen: the screen (its rejections collect the counts).
        arrays: ``{topic key: (stamps (n,), values (n, ...))}`` in storage order per topic.
        log_t: ``{topic key: log times (n,)}``: the arrival order across topics (default: the
            stamps; ties by topic order gyro, mag, sun, gps).
        fast: allow the bulk path.

    Returns:
        ``{topic key: indices of the accepted samples, ascending}``.

    Raises:
        InputError: as :meth:`InputScreen.push`.
    """
    keys = [k for k in SCREEN_TOPICS if k in arrays]
    if fast:
        arr: dict[str, tuple[I64, F64]] = {}
        for k in keys:
            t = np.asarray(arrays[k][0], dtype=np.int64).reshape(-1)
            v = np.asarray(arrays[k][1], dtype=np.float64)
            arr[k] = (t, v.reshape(t.size, -1) if t.size else np.zeros((0, 1)))
        if _clean_topics(screen, arr):
            out: dict[str, I64] = {}
            for k in keys:
                t, v = arr[k]
                screen.received[k] += int(t.size)
                if t.size:
                    st = screen._st[k]
                    st.last_t = int(t[-1])
                    st.last_v = np.asarray(arrays[k][1][-1], dtype=np.float64)
                    st.recent_d.extend(np.diff(t[-10:]).tolist())
                    screen.last_status = "accepted"
                out[k] = np.arange(t.size, dtype=np.int64)
            screen._st["gyro"].started = True  # (as the loop's finish leaves it)
            return out
    order_t, which, index = [], [], []
    for j, k in enumerate(keys):
        t = np.asarray(arrays[k][0], dtype=np.int64)
        lt = t if log_t is None or k not in log_t else np.asarray(log_t[k], dtype=np.int64)
        order_t.append(lt)
        which.append(np.full(t.size, j, dtype=np.int64))
        index.append(np.arange(t.size, dtype=np.int64))
    lt_all = np.concatenate(order_t) if order_t else np.zeros(0, np.int64)
    w_all = np.concatenate(which) if which else np.zeros(0, np.int64)
    i_all = np.concatenate(index) if index else np.zeros(0, np.int64)
    order = np.lexsort((i_all, w_all, lt_all))
    kept: dict[str, list[int]] = {k: [] for k in keys}
    for m in order.tolist():
        k = keys[int(w_all[m])]
        i = int(i_all[m])
        t_arr, v_arr = arrays[k]
        for topic, _, _, idx in screen.push(k, int(t_arr[i]), v_arr[i], i):
            kept[topic].append(int(idx))
    for topic, _, _, idx in screen.finish():
        kept[topic].append(int(idx))
    return {k: np.asarray(sorted(v), dtype=np.int64) for k, v in kept.items()}
