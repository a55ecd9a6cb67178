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

from rocket_ads.estimation.mekf import (
    FilterConfig,
    FilterError,
    FilterInputs,
    FilterResult,
    Linearisation,
)
from rocket_ads.estimation.mekf import run_filter as _run_filter
from rocket_ads.estimation.smoother import SmootherError, rts_smooth
from rocket_ads.estimation.state import CAL_MM

F64 = NDArray[np.float64]

__all__ = [
    "DEFAULT_WINDOW_S",
    "PilotStart",
    "filter_flight",
    "first_pass_linearisation",
    "relinearises",
    "pilot_start",
    "run_filter_two_pass",
    "window",
]

#: Pilot window after the first valid sun reading [s].  IMEF-like starts have converged to
#: ~1 deg by then; a 60 s and a whole-flight pilot gave the same second pass within 0.02 deg
#: (IMEF seeds 1, 2, 3, 6, 9).
DEFAULT_WINDOW_S = 60.0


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
    sm = rts_smooth(res, sub.gyro[res.gyro_index])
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
    measurement rows (:class:`mekf.Linearisation`, ``FilterConfig.relinearise``).

    Raises:
        FilterError, rocket_ads.estimation.smoother.SmootherError: as the filter and smoother.
    """
    res = _run_filter(inputs, config, init=start, reference=reference)
    sm = rts_smooth(res, in_place=True)  # only the calibration is kept
    return Linearisation(res.t_ns, sm.cal)


def filter_flight(
    inputs: FilterInputs, config: FilterConfig, reference: bool = False
) -> tuple[FilterResult, PilotStart | None]:
    """The postflight filter run as configured: two-pass when ``config.pilot_window_s > 0``,
    relinearised about a first pass when ``config.relinearise``.

    What ``rocket-ads estimate`` / ``process`` compute (the node's ``input_bag`` path and the
    pipeline feed the streaming filter the same start and linearisation), and what the
    report's runs use.  Relinearised: the first pass runs from the same start, and the run is
    the second pass with its rows at the first pass's smoothed calibration; a first pass
    whose smoother fails leaves the rows at the estimate.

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
