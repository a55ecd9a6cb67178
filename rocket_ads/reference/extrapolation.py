"""Positions beyond a position track's ends: the ballistic arc of its last (first) seconds.

GPS receivers on spinning rockets lose lock, and telemetry of the position often ends before
that of the sensors.  Without positions the reference field (and the sun's occultation) is
unknown, so the estimator had to drop every later magnetometer reading.  Above the dense
atmosphere a sounding rocket is ballistic, so the track is continued on the arc that fits
its last ``fit_s`` seconds:

    r(t) = r_e + v_e tau + 1/2 g(r_e) tau^2,   tau = t - t_e <= 0   (least squares, ECI)

(the gravity change over the window is below 0.1 m/s^2 at sounding-rocket speeds: metres over
20 s), then ``r_e, v_e`` is propagated under inverse-square gravity (``MU``, no J2, no drag)
and sampled every ``step_s``.  The window must *be* ballistic: a free fit of the acceleration
over it (``r_e + v_e tau + 1/2 a tau^2``) has to agree with gravity within
``MAX_ACCEL_MISFIT`` (1 m/s^2; GPS noise of 10 m at 10 Hz gives ~0.05 m/s^2), else there is
no continuation (thrust in the window -- 20 m/s^2 put the arc 46 km and ~500 nT off --, a
descent under drag or a parachute, a rocket on the pad).  The field's sensitivity to
position is about 20 nT/km, so an arc a few km off still gives the field well within the
filter's TAM noise; J2 alone moves the arc by ~1 km over 300 s (~20 nT).  The arc stops at
ellipsoidal height 0.

Thrust or drag *after* the track's end (a stage firing later, the descent into the dense
atmosphere) still breaks the arc unseen: it is for the coasting part of a flight, and the
estimator logs a warning whenever it uses it.

A track that starts late (a receiver that acquires after the sensors start) is continued
*backwards* the same way (``before=True``): the arc fitted to
its first ``fit_s`` seconds, propagated back in time.  Before burnout it is wrong unseen (the
rocket was slower and lower than the arc): the estimator warns, and the scalar field check
still applies.

A gap inside the track whose fixes before it are not ballistic and after it are (fixes on
the launcher, then none until the coast) is filled from the arc of those after it, back in
time (:func:`gap_fill`); the track's spline would join a rocket at rest to one at km/s.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from rocket_ads.reference.frames import ecef_to_eci_matrix, ecef_to_geodetic, geodetic_to_ecef

__all__ = [
    "MU",
    "FIT_S",
    "GAP_S",
    "MAX_ACCEL_MISFIT",
    "ballistic_fit",
    "ballistic_extension",
    "fill_gaps",
    "gap_decided_early",
    "gap_fill",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Earth's gravitational parameter [m^3/s^2] (WGS-84).
MU = 3.986004418e14
#: Span of the track's end the arc is fitted to [s].
FIT_S = 20.0
#: Largest difference between the window's fitted acceleration and gravity [m/s^2].
MAX_ACCEL_MISFIT = 1.0
#: A gap in a track: an interval between fixes over this [s] (INTERFACES.md: fixes at >= 0.1 Hz).
GAP_S = 10.0
#: Fixes within ``FIT_S`` of a gap's side that its fit needs.
GAP_FIT_SAMPLES = 4


def _gravity(r: F64) -> F64:
    return np.asarray(-MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3)


def ballistic_fit(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    fit_s: float = FIT_S,
    before: bool = False,
) -> tuple[F64, F64, float]:
    """The ballistic state at a track's last (``before``: first) stamp, and how ballistic
    that end is.

    Args:
        t_ns, lat_deg, lon_deg, alt_m: the track, ``(N,)`` each, ``N >= 3``, increasing.
        fit_s: the span before the last stamp (after the first) fitted [s] (at least the
            last (first) 3 samples).
        before: fit the track's start instead of its end.

    Returns:
        ``(r_e, v_e, misfit)``: ECI position [m] and velocity [m/s] at the last (first) stamp
        (fit with gravity fixed at ``g(r_e)``), and ``|a - g(r_e)|`` [m/s^2] for ``a`` the
        acceleration of a free quadratic fit over the same window.
    """
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    lat = np.asarray(lat_deg, dtype=np.float64).ravel()
    lon = np.asarray(lon_deg, dtype=np.float64).ravel()
    alt = np.asarray(alt_m, dtype=np.float64).ravel()
    t_e = int(t[0] if before else t[-1])
    span = int(fit_s * 1e9)
    sel = t <= t_e + span if before else t >= t_e - span
    if sel.sum() < 3:
        sel = np.zeros(t.size, bool)
        sel[slice(0, 3) if before else slice(-3, None)] = True
    m = ecef_to_eci_matrix(t[sel])
    r = np.einsum("kij,kj->ki", m, geodetic_to_ecef(lat[sel], lon[sel], alt[sel]))
    tau = (t[sel] - t_e) * 1e-9
    g_e = _gravity(r[0] if before else r[-1])
    design = np.stack([np.ones_like(tau), tau], axis=1)
    coef, *_ = np.linalg.lstsq(design, r - 0.5 * tau[:, None] ** 2 * g_e, rcond=None)
    free = np.stack([np.ones_like(tau), tau, 0.5 * tau**2], axis=1)
    cq, *_ = np.linalg.lstsq(free, r, rcond=None)
    return coef[0], coef[1], float(np.linalg.norm(cq[2] - g_e))


def ballistic_extension(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    horizon_s: float,
    step_s: float = 1.0,
    fit_s: float = FIT_S,
    max_misfit: float = MAX_ACCEL_MISFIT,
    before: bool = False,
) -> tuple[I64, F64, F64, F64]:
    """Positions on the ballistic arc after a track's last sample (``before``: before its
    first sample).

    Args:
        t_ns: stamps of the track [ns UTC], ``(N,)``, increasing.
        lat_deg: geodetic latitude [deg], ``(N,)``.
        lon_deg: longitude [deg], ``(N,)``.
        alt_m: ellipsoidal height [m], ``(N,)``.
        horizon_s: how far after the last stamp [s]; ``<= 0``: none.
        step_s: spacing of the returned samples [s].
        fit_s: the span before the last stamp the arc is fitted to [s] (at least the last
            three samples are used).
        max_misfit: the window's fitted acceleration must be gravity within this [m/s^2]
            (:func:`ballistic_fit`), else there is no continuation.
        before: continue the track's start backwards in time instead of its end.

    Returns:
        ``(t_ns, lat_deg, lon_deg, alt_m)`` of the samples at ``t_e + step_s``, ``t_e + 2
        step_s``, ... up to ``t_e + horizon_s`` (``t_e`` the last stamp; ``before``: at
        ``t_e - horizon_s``, ... ``t_e - step_s``, ``t_e`` the first stamp, increasing), cut
        where the arc reaches the ground; empty arrays when ``horizon_s <= 0``, the track has
        fewer than three samples or its end (start) is not ballistic.
    """
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0))
    if horizon_s <= 0 or t.size < 3:
        return empty
    t_e = int(t[0] if before else t[-1])
    r_e, v_e, misfit = ballistic_fit(t, lat_deg, lon_deg, alt_m, fit_s, before=before)
    if not misfit <= max_misfit:
        return empty
    n = int(np.floor(horizon_s / step_s + 1e-9))
    if n < 1:
        return empty
    ts = step_s * np.arange(1, n + 1) * (-1.0 if before else 1.0)  # away from the track

    def rhs(_t: float, y: F64) -> F64:
        return np.concatenate([y[3:], _gravity(y[:3])])

    sol = solve_ivp(rhs, (0.0, float(ts[-1])), np.concatenate([r_e, v_e]), method="DOP853",
                    t_eval=ts, rtol=1e-11, atol=1e-6)  # fmt: skip
    t_out = t_e + np.round(ts * 1e9).astype(np.int64)
    r_ecef = np.einsum("kji,kj->ki", ecef_to_eci_matrix(t_out), sol.y[:3].T)  # M^T r_eci
    la, lo, h = ecef_to_geodetic(r_ecef)
    below = np.flatnonzero(h < 0.0)
    k = int(below[0]) if below.size else t_out.size
    out = t_out[:k], np.asarray(la)[:k], np.asarray(lo)[:k], np.asarray(h)[:k]
    if before:  # in increasing time
        return out[0][::-1].copy(), out[1][::-1].copy(), out[2][::-1].copy(), out[3][::-1].copy()
    return out


def _gap_sides(
    t: I64, lat: F64, lon: F64, alt: F64, i: int
) -> tuple[tuple[NDArray[np.bool_], NDArray[np.bool_]], Callable[[int], bool]]:
    """The fixes within ``FIT_S`` before and after the gap after fix ``i``, and the
    ballistic test of a side (0: before, 1: after)."""
    t_a, t_b = int(t[i]), int(t[i + 1])
    span = int(FIT_S * 1e9)
    sides = ((t >= t_a - span) & (t <= t_a), (t >= t_b) & (t <= t_b + span))

    def ballistic(k: int) -> bool:
        sel = sides[k]
        if int(sel.sum()) < GAP_FIT_SAMPLES:
            return False
        misfit = ballistic_fit(t[sel], lat[sel], lon[sel], alt[sel], before=k == 1)[2]
        return bool(misfit <= MAX_ACCEL_MISFIT)

    return sides, ballistic


def gap_decided_early(t_ns: ArrayLike, lat_deg: ArrayLike, lon_deg: ArrayLike,
                      alt_m: ArrayLike, i: int) -> bool:  # fmt: skip
    """Whether :func:`gap_fill` decides the gap after fix ``i`` from the fixes before it
    alone (at least ``GAP_FIT_SAMPLES`` of them within ``FIT_S``, ballistic: no fill), so a
    live track need not wait for the fixes after it."""
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    lat, lon, alt = (np.asarray(a, dtype=np.float64).ravel() for a in (lat_deg, lon_deg, alt_m))
    sides, ballistic = _gap_sides(t, lat, lon, alt, i)
    return int(sides[0].sum()) >= GAP_FIT_SAMPLES and ballistic(0)


def gap_fill(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    i: int,
    horizon_s: float,
    step_s: float = 1.0,
) -> tuple[tuple[I64, F64, F64, F64], dict[str, object] | None]:
    """Positions inside the gap between fixes ``i`` and ``i + 1`` of a measured track.

    A gap over the boost (fixes on the launcher, a receiver that re-acquires in the coast)
    is spanned badly by the track's spline: it joins a rocket at rest to one at km/s (CAPER
    seed 1, pad fixes and the track from first sun + 30 s: smoother error over the first
    10 s 0.25 -> 0.31 deg).  Where the fixes before the gap are not ballistic (or fewer than
    ``GAP_FIT_SAMPLES`` within ``FIT_S``) and those after it are (:func:`ballistic_fit`'s
    test), the gap is filled from the arc of those after it, back in time, cut at the ground
    (:func:`ballistic_extension`; the spline joins it to the fixes before): right in the
    coast, wrong before burnout, as the continuation back of a late start (the sun sensor,
    whose first reading starts the filter, reads from the nose cone's ejection on).  Nothing
    else is filled: fixes before the gap ballistic -- a coasting arc, which the spline spans
    well (140 s gaps: 18-38 m), or a descent into the atmosphere after it, where an arc
    forward from them would fall through the ground (a review: 904 against 561 nT across a
    parachute descent) --; neither side ballistic: nothing is known.  A sparse track (fewer
    than ``GAP_FIT_SAMPLES`` fixes within ``FIT_S`` on both sides: a 0.1 Hz track) has no
    gap there.

    Args:
        t_ns, lat_deg, lon_deg, alt_m: the measured track, ``(N,)`` each, increasing.
        i: the gap's first fix (``t[i + 1] - t[i]`` is the gap).
        horizon_s: the longest fill [s] (``position_extrapolation_s``).
        step_s: spacing of the fill [s].

    Returns:
        ``((t_ns, lat_deg, lon_deg, alt_m), info)``: the fill's samples strictly inside the
        gap (empty arrays for none) and ``info`` = ``{"start_ns", "end_ns", "ballistic":
        [before, after] (after: ``None`` when not needed), "filled_from": "after" | None,
        "fill_ns": [first, last] | None}`` (``None``: a sparse track, no gap).
    """
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    lat, lon, alt = (np.asarray(a, dtype=np.float64).ravel() for a in (lat_deg, lon_deg, alt_m))
    t_a, t_b = int(t[i]), int(t[i + 1])
    sides, ballistic = _gap_sides(t, lat, lon, alt, i)
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0))
    if max(int(sides[0].sum()), int(sides[1].sum())) < GAP_FIT_SAMPLES:
        return empty, None
    bal: list[bool | None] = [ballistic(0), None]
    info: dict[str, object] = {"start_ns": t_a, "end_ns": t_b, "ballistic": bal,
                               "filled_from": None, "fill_ns": None}  # fmt: skip
    if bal[0]:
        return empty, info
    bal[1] = ballistic(1)
    if not bal[1]:
        return empty, info
    sel = sides[1]
    h = min((t_b - t_a) * 1e-9, float(horizon_s))
    arc = ballistic_extension(t[sel], lat[sel], lon[sel], alt[sel], h, step_s, before=True)
    half = int(step_s * 0.5e9)
    inside = (arc[0] > t_a + half) & (arc[0] < t_b - half)
    out = (arc[0][inside], arc[1][inside], arc[2][inside], arc[3][inside])
    if out[0].size:
        info["filled_from"] = "after"
        info["fill_ns"] = [int(out[0][0]), int(out[0][-1])]
    return out, info


def fill_gaps(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    horizon_s: float,
) -> tuple[tuple[I64, F64, F64, F64], list[dict[str, object]]]:
    """The track with every gap over ``GAP_S`` filled as :func:`gap_fill` says.

    Returns:
        ``((t_ns, lat_deg, lon_deg, alt_m), gaps)``: the measured fixes and the fills, in
        time order, and the :func:`gap_fill` ``info`` of each gap.
    """
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    lat, lon, alt = (np.asarray(a, dtype=np.float64).ravel() for a in (lat_deg, lon_deg, alt_m))
    gaps: list[dict[str, object]] = []
    if horizon_s <= 0 or t.size < 2:
        return (t, lat, lon, alt), gaps
    fills = []
    for i in np.flatnonzero(np.diff(t) > int(GAP_S * 1e9)).tolist():
        fill, info = gap_fill(t, lat, lon, alt, int(i), horizon_s)
        if info is not None:
            gaps.append(info)
        if fill[0].size:
            fills.append(fill)
    if not fills:
        return (t, lat, lon, alt), gaps
    tt = np.concatenate([t] + [f[0] for f in fills])
    order = np.argsort(tt, kind="stable")
    out_t: I64 = tt[order]
    la, lo, h = (np.concatenate([a] + [f[k] for f in fills])[order]
                 for k, a in ((1, lat), (2, lon), (3, alt)))  # fmt: skip
    return (out_t, la, lo, h), gaps
