"""Two-pass start: a pilot filter + smoother over the first seconds re-linearises the start.

Why.  The initializer (MODEL.md section 8) fixes the attitude about the measured field from a
single sun reading; when the field is near the spin axis that angle is poorly conditioned and
the start can be 10-20 deg off (IMEF-like flights: 1-19 deg over 25 seeds, the reference
implementation saw up to 17 deg).  The uncalibrated gyro scale factor adds tens of deg/s about
the spin axis (``lg_x`` 1.75 % of 6 rev/s) until the filter has learnt it.  The MEKF is
linearised at its estimate, so the first tens of seconds run with errors of several degrees:
the linearisation errors are written into the calibration states and stay there (the filter
and smoother then end overconfident: Monte Carlo NEES ~50 against 29 on IMEF, with the truth
attitude as the start ~28).

What.  Postflight the data after the start are available, so the start can be refined:

1. *pilot*: run the filter (initializer and NIS-watched re-initialisation as usual) on the data
   up to ``window_s`` seconds after the first valid sun reading, and the RTS smoother over it;
2. *second pass*: run the filter over the whole flight from the pilot's start stamp ``t0``
   with the **smoothed** pilot attitude at ``t0`` as the initial attitude (error ~0.5 deg
   instead of several), and the configured prior for everything else: the initial
   calibration ``cal0`` and the covariance ``P0`` (attitude ``sig0_da_field`` on every axis,
   :meth:`FilterConfig.p0` with ``bb = None``, as ``run_filter(init=...)`` does).

Only the attitude is carried over, so no calibration information is used twice; the attitude
prior stays at its configured width (much wider than the refined start's error), so the data
the pilot saw are not counted twice in any practical sense either.  The second pass is the
estimate; the pilot is discarded.

Measured (matched-model Monte Carlo, 12 IMEF runs, seeds 101-112): filter / smoother mean
NEES 49.9 / 50.3 -> 26.8 / 31.4 (29 expected), mean error 1.22 / 0.58 -> 0.98 / 0.46 deg; on the
shipped truth model (seeds 1-9) neutral on rich and CAPER (within 0.01 deg) and on average
on IMEF (smoother 0.541 -> 0.533 deg mean over nine seeds, some seeds better, some worse).

The batch form is :func:`run_filter_two_pass`; the estimator node takes the refined start
through its ``start_t_ns`` / ``start_q`` parameters (``rocket_ads.pipeline.estimate`` computes
them with :func:`pilot_start`), and the streaming filter's ``start`` argument reproduces
``run_filter(init=...)``.

Relinearised rows (``FilterConfig.relinearise``).  The filter's TAM, DSS and sun-plane
Jacobians depend on the calibration.  At the running estimate they take it while it is still
far off early in the flight, and those linearisation errors stay in the estimate (the Monte
Carlo's last-step NEES against the truth-linearised covariance shows the excess in the
estimate, not in the covariance, :meth:`rocket_ads.analysis.montecarlo.MonteCarloResult.
final_step`).  Postflight a better point is available: :func:`first_pass_linearisation` runs
the filter from the same start over the whole flight and the RTS smoother, and the run
evaluates its rows at the smoothed calibration of each step (:class:`mekf.Linearisation`).
Only the calibration of the rows moves, and the DSS and sun-plane predictions are made affine
in ``m_s`` about it (``h(q, m_s_lin) + H_ms (m_s - m_s_lin)``, :class:`mekf.Linearisation`;
the TAM's are affine in ``(m_m, c)`` already); the attitude in the rows and predictions and
the propagation stay at the running estimate (the error state is relative to it; the first
pass's attitude in the rows diverges), so the prior and the data are each used once and the
smoother is unchanged.  The
iterated-filter idea, for the calibration only: a full Gauss-Newton step about the first
pass's trajectory (attitude too) was measured worse (:mod:`rocket_ads.analysis.montecarlo`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from rocket_ads.attitude import body_rate
from rocket_ads.estimation.mekf import (
    FilterConfig,
    FilterError,
    FilterInputs,
    FilterResult,
    Linearisation,
    held_rates,
)
from rocket_ads.estimation.mekf import run_filter as _run_filter
from rocket_ads.estimation.smoother import SmootherError, SmootherResult, rts_smooth
from rocket_ads.estimation.state import CAL_BETA, CAL_MG, CAL_MM
from rocket_ads.sensors.gyro import raw_rate

F64 = NDArray[np.float64]

__all__ = [
    "DEFAULT_WINDOW_S",
    "PilotStart",
    "RELIABILITY_WINDOW_S",
    "clean_gyro_reading",
    "filter_flight",
    "first_pass_linearisation",
    "relinearises",
    "pilot_start",
    "gyro_reliability",
    "run_filter_two_pass",
    "smoothed_regressor",
    "window",
]

#: Pilot window after the first valid sun reading [s].  IMEF-like starts have converged to
#: ~1 deg by then; a 60 s and a whole-flight pilot gave the same second pass within 0.02 deg
#: (IMEF seeds 1, 2, 3, 6, 9).
DEFAULT_WINDOW_S = 60.0

#: Window of :func:`gyro_reliability` [s].  Measured insensitive: 2, 10 and 30 s gave the same
#: IMEF and CAPER errors within 0.002 deg (seeds 1, 2, 3, 6, 8).
RELIABILITY_WINDOW_S = 10.0


@dataclass(frozen=True)
class PilotStart:
    """A refined start for the second pass.

    Attributes:
        t_ns: start stamp (the pilot's accepted start, a sun-reading stamp) [ns].
        q: smoothed pilot attitude at ``t_ns`` (scalar-last, ``(4,)``).
        sigma_deg: the pilot smoother's 1-sigma attitude uncertainty at ``t_ns`` (rms of the
            three axes) [deg].
        window_s: the pilot window after the first valid sun reading [s].
        n_steps: filter steps of the pilot.
        n_reinit: re-initialisations the pilot made.
    """

    t_ns: int
    q: F64
    sigma_deg: float
    window_s: float
    n_steps: int
    n_reinit: int


def _first_valid_sun(inputs: FilterInputs) -> int:
    ok = np.ones(inputs.sun_t_ns.size, bool) if inputs.sun_ok is None else inputs.sun_ok
    good = ok & np.isfinite(inputs.sun) & np.all(np.isfinite(inputs.S_eci), axis=1)
    if not good.any():
        raise FilterError("pilot: no valid sun reading to start from")
    return int(np.min(inputs.sun_t_ns[good]))


def window(inputs: FilterInputs, t_to_ns: int) -> FilterInputs:
    """The inputs with every sample stamped after ``t_to_ns`` removed (same arrays otherwise)."""
    g = inputs.gyro_t_ns <= t_to_ns
    m = inputs.mag_t_ns <= t_to_ns
    s = inputs.sun_t_ns <= t_to_ns
    return replace(
        inputs,
        gyro_t_ns=inputs.gyro_t_ns[g],
        gyro=inputs.gyro[g],
        mag_t_ns=inputs.mag_t_ns[m],
        mag=inputs.mag[m],
        B_eci=inputs.B_eci[m],
        sun_t_ns=inputs.sun_t_ns[s],
        sun=inputs.sun[s],
        S_eci=inputs.S_eci[s],
        sun_ok=None if inputs.sun_ok is None else inputs.sun_ok[s],
    )


def pilot_start(
    inputs: FilterInputs, config: FilterConfig, window_s: float = DEFAULT_WINDOW_S
) -> PilotStart:
    """Pilot filter + RTS smoother over the first ``window_s`` s; the refined start.

    Args:
        inputs: the flight's filter inputs (all of it; only the window is used).
        config: the filter configuration (the same one as the second pass).
        window_s: pilot window after the first valid sun reading [s], > 0.

    Returns:
        :class:`PilotStart`.

    When no start is accepted inside the window (each bad start costs ``reinit_check_s``),
    the pilot runs over the whole flight instead.

    Raises:
        FilterError: no valid start in the flight (as :func:`mekf.run_filter`).
        ValueError: ``window_s <= 0``.
        rocket_ads.estimation.smoother.SmootherError: the pilot's covariance is unusable.
    """
    if not window_s > 0.0:
        raise ValueError(f"pilot window must be > 0 s, got {window_s}")
    t_first = _first_valid_sun(inputs)
    sub = window(inputs, t_first + int(round(window_s * 1e9)))
    try:
        res = _run_filter(sub, config)
    except FilterError:
        # no accepted start inside the window (bad starts used up its sun readings): the
        # pilot runs over the whole flight, as the single pass would
        sub = inputs
        res = _run_filter(sub, config)
    sm = rts_smooth(res, held_rates(sub, config).gyro[res.gyro_index])
    P0 = np.asarray(sm.P[0], dtype=np.float64)
    sig = float(np.degrees(np.sqrt(max(np.trace(P0[:3, :3]) / 3.0, 0.0))))
    return PilotStart(
        t_ns=int(res.t_ns[0]),
        q=np.array(sm.q[0], dtype=np.float64),
        sigma_deg=sig,
        window_s=float(window_s),
        n_steps=int(res.t_ns.size),
        n_reinit=int(res.n_reinit),
    )


def run_filter_two_pass(
    inputs: FilterInputs,
    config: FilterConfig,
    window_s: float = DEFAULT_WINDOW_S,
    reference: bool = False,
) -> tuple[FilterResult, PilotStart]:
    """The filter from the refined start: :func:`pilot_start`, then the second pass.

    Args:
        inputs: the flight's filter inputs.
        config: filter configuration of both passes.
        window_s: pilot window [s].
        reference: run the second pass on the numpy reference loop.

    Returns:
        ``(result, pilot)``: the second pass over the whole flight and the start it used.
    """
    pilot = pilot_start(inputs, config, window_s)
    res = _run_filter(inputs, config, init=(pilot.t_ns, pilot.q), reference=reference)
    return res, pilot


def relinearises(config: FilterConfig) -> bool:
    """Whether ``config`` runs the relinearised pass: ``relinearise`` and at least one of the
    calibration states the TAM, DSS and sun-plane rows depend on (``m_m``, ``b``, ``m_s``) is
    active.  With none active (the 6-state baseline) those states are held at ``cal0`` in
    every pass, so the rows would be the same and the first pass wasted."""
    return bool(config.relinearise) and bool(np.any(config.active[3 + CAL_MM.start :]))


def first_pass_linearisation(
    inputs: FilterInputs,
    config: FilterConfig,
    start: tuple[int, F64] | None = None,
    reference: bool = False,
) -> Linearisation:
    """The first pass of the relinearised filter: its smoothed calibration at every step.

    The filter over the whole flight (from ``start``, else the initializer) and the RTS
    smoother; the smoothed calibration is the point at which the second pass evaluates its
    measurement rows (:class:`mekf.Linearisation`, ``FilterConfig.relinearise``).  With
    ``gyro_regressor="smoothed"`` the linearisation also carries the second pass's
    ``Gamma_g`` regressor per gyro stamp (:func:`smoothed_regressor`).

    Raises:
        FilterError, rocket_ads.estimation.smoother.SmootherError: as the filter and smoother.
    """
    res = _run_filter(inputs, config, init=start, reference=reference)
    sm = rts_smooth(res, in_place=True)  # only the calibration and attitude are kept
    if config.gyro_regressor != "smoothed":
        return Linearisation(res.t_ns, sm.cal)
    # blended with the rates the filter held (gyro_sample), not the readings
    held = held_rates(inputs, config)
    reg = smoothed_regressor(held, res, sm, np.asarray(config.s_v, dtype=np.float64))
    order = np.argsort(inputs.gyro_t_ns, kind="stable")
    t = inputs.gyro_t_ns[order]
    keep = np.ones(t.size, dtype=bool)
    keep[:-1] = t[1:] != t[:-1]  # duplicate stamps: the last sample is the held one
    return Linearisation(res.t_ns, sm.cal, t[keep], reg[order][keep])


def filter_flight(
    inputs: FilterInputs, config: FilterConfig, reference: bool = False
) -> tuple[FilterResult, PilotStart | None]:
    """The postflight filter run as configured: two-pass when ``config.pilot_window_s > 0``,
    relinearised about a first pass when ``config.relinearise``.

    What ``rocket-ads estimate`` / ``process`` compute (the node's ``input_bag`` path and the
    pipeline feed the streaming filter the same start and linearisation), and what the
    report's runs use.  Relinearised: the first pass runs from the same start, and the run is
    the second pass with its rows at the first pass's smoothed calibration; a first pass
    whose smoother fails leaves the rows at the estimate.  With ``gyro_regressor="smoothed"``
    the run's ``Gamma_g`` regressor is the first pass's :func:`smoothed_regressor`.

    Returns:
        ``(result, pilot)``; ``pilot`` is ``None`` for a single pass.
    """
    pilot: PilotStart | None = None
    if config.pilot_window_s > 0.0:
        try:
            pilot = pilot_start(inputs, config, config.pilot_window_s)
        except SmootherError:
            pilot = None  # an unusable pilot covariance: the single pass
    start = None if pilot is None else (pilot.t_ns, pilot.q)
    lin = None
    if relinearises(config):
        try:
            lin = first_pass_linearisation(inputs, config, start, reference)
        except SmootherError:
            lin = None
    res = _run_filter(inputs, config, init=start, reference=reference, linearisation=lin)
    return res, pilot


def clean_gyro_reading(inputs: FilterInputs, result: FilterResult, smoothed: SmootherResult) -> F64:
    """The gyro reading without its noise, as a smoothed run sees it: for each gyro sample the
    reading ``(I3 + Mg)^-1 (w + beta)`` of the body rate ``w`` that carries the smoothed
    attitude at this sample's step to the next sample's
    (:func:`rocket_ads.attitude.body_rate`), with that step's smoothed ``m_g`` and ``beta``
    (:func:`rocket_ads.sensors.gyro.raw_rate`).  Samples the run does not cover (before its
    start, the last one) keep the raw reading.

    What for: a regressor for ``Gamma_g`` (:func:`smoothed_regressor`) that does not
    contain the low-frequency part of the realised gyro noise.  With the noise in the reading
    (the physical gyro), the filter's ``Gamma_g(w~)`` columns carry the same noise whose
    integral is the attitude's random walk, so the scale and misalignment states regress on
    their own process noise (errors in variables, MODEL.md 11); the smoothed attitude knows
    that integral to the attitude's accuracy.  Measured: ``benchmarks/gyro_regressor.py``.

    Args:
        inputs: the flight's inputs (the gyro order of the result's ``gyro_index``).
        result: the filter run that was smoothed.
        smoothed: its RTS smoother result.

    Returns:
        ``(N, 3)`` [rad/s], in the order of ``inputs.gyro``.
    """
    out = np.array(inputs.gyro, dtype=np.float64, copy=True)
    rows = np.flatnonzero(result.is_gyro)
    if rows.size < 2:
        return out
    t = result.t_ns[rows]
    w = body_rate(smoothed.q[rows[:-1]], smoothed.q[rows[1:]], np.diff(t) * 1e-9)
    cal = smoothed.cal[rows[:-1]]
    out[result.gyro_index[rows[:-1]]] = raw_rate(w, cal[:, CAL_MG], cal[:, CAL_BETA])
    return out


def gyro_reliability(
    gyro_t_ns: NDArray[np.int64],
    gyro: F64,
    s_v: F64,
    window_s: float = RELIABILITY_WINDOW_S,
) -> F64:
    """Reliability ratio of each gyro axis's reading as a regressor, per sample:
    ``lambda = max(0, 1 - sigma_n^2 / var_w(w~))`` with ``var_w`` the reading's variance in a
    centred moving window of ``window_s`` and ``sigma_n^2 = s_v^2 / dT`` the white noise's
    per-sample variance (``dT`` the median gyro interval).

    The variation of the reading is what tells a scale or misalignment state from the bias
    (a constant rate is the bias's, whatever its size), so ``lambda`` is the share of that
    variation which is signal: about 1 where the motion dominates (RICH, CAPER: 0.99 on the
    transverse axes), about 0.1 where the noise does (IMEF's transverse axes before the coning
    grows).  The classical regression-calibration factor of an errors-in-variables model.

    Args:
        gyro_t_ns: stamps ``(N,)`` (any order); gyro: readings [rad/s] ``(N, 3)``.
        s_v: noise density per axis [rad/sqrt(s)] ``(3,)``.
        window_s: moving-window length [s].

    Returns:
        ``(N, 3)`` in ``[0, 1]``, in the order of the inputs.
    """
    t = np.asarray(gyro_t_ns, dtype=np.int64)
    g = np.asarray(gyro, dtype=np.float64)
    out = np.ones_like(g)
    if t.size < 3:
        return out
    order = np.argsort(t, kind="stable")
    d = np.diff(t[order])
    d = d[d > 0]
    if d.size == 0:
        return out
    dt = float(np.median(d)) * 1e-9
    n = max(3, int(round(window_s / dt)))
    gs = g[order]
    m = uniform_filter1d(gs, n, axis=0, mode="nearest")
    var = uniform_filter1d(gs * gs, n, axis=0, mode="nearest") - m * m
    noise = np.asarray(s_v, dtype=np.float64) ** 2 / dt
    lam = np.clip(1.0 - noise / np.maximum(var, 1e-300), 0.0, 1.0)
    out[order] = lam
    return out


def smoothed_regressor(
    inputs: FilterInputs,
    result: FilterResult,
    smoothed: SmootherResult,
    s_v: F64,
    window_s: float = RELIABILITY_WINDOW_S,
) -> F64:
    """The ``Gamma_g`` regressor of ``gyro_regressor="smoothed"``: per sample and axis
    ``lambda w~ + (1 - lambda) w_clean``, the raw reading where it is reliable and the first
    pass's clean reading where the noise dominates (:func:`gyro_reliability`,
    :func:`clean_gyro_reading`).

    Why the blend: the clean reading removes the errors in variables where the noise
    dominates (IMEF filter mean error 1.07 -> 0.81 deg), but where the motion dominates it
    only adds the smoothed attitude's errors (CAPER filter +0.007 deg with the clean reading
    alone; with the blend within 0.001 deg of the raw run).  Measured:
    ``benchmarks/gyro_regressor.py``.

    Returns:
        ``(N, 3)`` [rad/s] in the order of ``inputs.gyro``.
    """
    lam = gyro_reliability(inputs.gyro_t_ns, inputs.gyro, s_v, window_s)
    clean = clean_gyro_reading(inputs, result, smoothed)
    return np.asarray(lam * inputs.gyro + (1.0 - lam) * clean, dtype=np.float64)
