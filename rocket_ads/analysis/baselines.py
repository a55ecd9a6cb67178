"""Baselines on the same data as the 29-state filter, and its truth-linearised lower bound.

* **6-state filter** (the paper's comparison, Fig. 6): the same MEKF with only the attitude
  and the gyro biases active; the other 23 calibration parameters are held at their nominal
  (zero) values with zero covariance (:meth:`FilterConfig.six_state`), every other setting
  identical (:func:`six_state_config`, :func:`run_six_state`).
* **Gyro-only propagation** (:func:`gyro_only`): the filter's initial estimate (the
  initializer's attitude at the start, ``q-_0``) propagated through the held gyro samples with
  the nominal calibration and no measurement update,

      w_k     = w~_k + Gamma_g(w~_k) m_g0 - beta_0          (MODEL.md 2.1, nominal m_g0, beta_0)
      q_{k+1} = exp(1/2 Omega(w_k) dT_k) q_k                 (P-37, the filter's propagation)

  so the attitude error grows with the uncorrected gyro bias (~1 deg/s here): what the
  magnetometer and sun sensor buy.
* **Smoother** (:func:`rocket_ads.estimation.smoother.rts_smooth`) -- run by the caller.
* **Attitude lower bound** (:func:`truth_linearisation`, :func:`lower_bound`): the covariance
  recursion of the fixed-interval smoother evaluated on the linearised system about the *true*
  trajectory (true attitude, true body rate, true calibration, the raw gyro in ``Gamma_g``),
  with the filter's prior ``P0``, process noise ``Q~`` and measurement noise ``R``
  (:func:`rocket_ads.analysis.observability.information_lower_bound`).  For a linear-Gaussian
  model it is the Cramer-Rao bound: no unbiased estimator using these sensors (with that
  prior and these noise levels) has a smaller attitude covariance.  Use the sensors' *true*
  noise (``s_tam = 190 nT``) for "what the sensors allow"; the same inputs give the
  observability Gramian (P-48, :func:`gramian`).
* **Final covariance bound** (:func:`final_covariance_bound`): the whole-state covariance of
  that truth-linearised system's filter at the last step, the covariance a filter with exact
  Jacobians would end with.  The Monte Carlo compares the NEES of the filter's final error
  against it and against the filter's own ``P+``: the difference is the part of an excess
  due to the covariance, the rest is due to the estimate.
* **Bound with the field bias unknown** (:func:`field_bias_bound`): the same bound with the
  truth-only reference-field error's ECI bias (MODEL.md 10, not a filter state) appended as
  three unknown constants -- what an estimator that also estimated that bias could reach,
  against which the 29-state smoother's error on a flight with the field error is judged
  (``benchmarks/field_error.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.analysis.montecarlo import truth_at_steps
from rocket_ads.analysis.observability import (
    GramianResult,
    LowerBound,
    MeasurementRows,
    forward_covariance_end,
    information_lower_bound,
    measurement_rows,
    observability_gramian,
)
from rocket_ads.attitude import attitude_matrix, propagation_matrix
from rocket_ads.estimation.discretization import discretize
from rocket_ads.estimation.mekf import FilterConfig, FilterInputs, FilterResult
from rocket_ads.estimation.pilot import filter_flight
from rocket_ads.estimation.state import CAL_BETA, CAL_MG, CAL_MM, CAL_MS, N_CAL, N_STATE
from rocket_ads.flight import FlightData
from rocket_ads.sensors.gyro import corrected_rate
from rocket_ads.sensors.magnetometer import sm_matrix
from rocket_ads.sensors.sun_sensor import plane_variance, sun_in_sensor

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

__all__ = [
    "TruthLinearisation",
    "field_bias_bound",
    "field_bias_rows",
    "final_covariance_bound",
    "gramian",
    "gyro_only",
    "lower_bound",
    "run_six_state",
    "six_state_config",
    "truth_linearisation",
]


# ============================================================================ 6-state filter


def six_state_config(config: FilterConfig) -> FilterConfig:
    """``config`` with only the attitude and gyro-bias states active (the paper's baseline)."""
    act = np.zeros(N_STATE, dtype=bool)
    act[0:6] = True
    return config.with_changes(active=act)


def run_six_state(inputs: FilterInputs, config: FilterConfig) -> FilterResult:
    """Run the 6-state baseline (:func:`six_state_config`) on the same inputs, with the same
    start treatment as the 29-state run (:func:`rocket_ads.estimation.pilot.filter_flight`:
    the two-pass start when ``config.pilot_window_s > 0``)."""
    return filter_flight(inputs, six_state_config(config))[0]


# ============================================================================ gyro only


@numba.njit(cache=True)
def _chain(M: F64, q0: F64, out: F64) -> None:  # pragma: no cover - numba
    """``out[0] = q0``, ``out[k+1] = normalize(M[k] out[k])``."""
    out[0] = q0
    for k in range(M.shape[0]):
        nrm = 0.0
        for i in range(4):
            acc = 0.0
            for j in range(4):
                acc += M[k, i, j] * out[k, j]
            out[k + 1, i] = acc
            nrm += acc * acc
        nrm = np.sqrt(nrm)
        for i in range(4):
            out[k + 1, i] /= nrm


def gyro_only(
    result: FilterResult,
    gyro: ArrayLike,
    cal: ArrayLike | None = None,
    q0: ArrayLike | None = None,
) -> F64:
    """Gyro-only attitude over the filter's steps (module docstring).

    Args:
        result: a filter run; its steps, stamps and held gyro samples (``gyro_index``) are used.
        gyro: the flight's raw gyro ``w~`` [rad/s], ``(N, 3)`` (indexed by ``gyro_index``).
        cal: calibration used to correct the rates, ``(26,)`` (default nominal zero: the
            filter's a-priori knowledge at the start).
        q0: start attitude (default the filter's initial estimate ``result.q_minus[0]``).

    Returns:
        Attitude ``(S, 4)`` at the filter's steps.
    """
    c = np.zeros(N_CAL) if cal is None else np.asarray(cal, dtype=np.float64).reshape(N_CAL)
    g = np.asarray(gyro, dtype=np.float64)[np.asarray(result.gyro_index, dtype=np.int64)]
    w = corrected_rate(g, c[CAL_MG], c[CAL_BETA])
    t = np.asarray(result.t_ns, dtype=np.int64)
    dt = np.diff(t).astype(np.float64) * 1e-9
    M = np.ascontiguousarray(propagation_matrix(w[:-1], dt))
    start = np.asarray(result.q_minus[0] if q0 is None else q0, dtype=np.float64)
    out = np.empty((t.size, 4))
    _chain(M, np.ascontiguousarray(start / np.linalg.norm(start)), out)
    return out


# ============================================================================ lower bound


@dataclass
class TruthLinearisation:
    """The filter's linearised system evaluated on the true trajectory.

    Attributes:
        t_ns: the filter's step stamps ``(S,)``.
        phi_top, q_top: rows 0-2 of ``Phi_k``, ``Q_k`` ``(S, 3, 29)``;  q_diag: ``(S, 26)``.
        rows: measurement rows at the true attitude and calibration (readings the filter used).
        P0: the filter's prior covariance at its start ``(29, 29)``.
        active: state mask of the configuration ``(29,)``.
    """

    t_ns: I64
    phi_top: F64
    q_top: F64
    q_diag: F64
    rows: MeasurementRows
    P0: F64
    active: NDArray[np.bool_]


def _lookup(t_all: I64, t_want: I64) -> NDArray[np.intp]:
    order = np.argsort(t_all, kind="stable")
    pos = np.searchsorted(t_all[order], t_want)
    pos = np.clip(pos, 0, order.size - 1)
    idx = order[pos]
    if np.any(t_all[idx] != t_want):
        raise ValueError("a reading of the filter result is not among the inputs' stamps")
    return np.asarray(idx)


def truth_linearisation(
    flight: FlightData,
    inputs: FilterInputs,
    result: FilterResult,
    config: FilterConfig,
) -> TruthLinearisation:
    """Linearised system of a filter run about the truth (for :func:`lower_bound`, :func:`gramian`).

    ``Phi_k``, ``Q_k`` from :func:`discretization.discretize` with the true body rate (the
    rotation ``exp(-[w x] dT)``) and the raw gyro (``Gamma_g(w~)``, which couples ``m_g``),
    ``dT`` from the step stamps and ``Q~ = config.qc()``; the rows of every TAM and DSS reading
    the filter used, at the true attitude and calibration, with ``R`` from ``config``
    (``s_tam``, ``s_dss``), and, when ``config.dss_plane_window > 0``, the sun-plane
    pseudo-measurement row after each sun row (its variance from the true sun direction and
    rate, :func:`rocket_ads.sensors.sun_sensor.plane_variance`); ``P0 = config.p0(bb)`` with
    ``bb`` the measured field direction at the start (as the filter's initialisation).  One TAM
    reading per step (the last one if a step has several).

    Raises:
        ValueError: the flight has no truth.
    """
    tr = flight.truth
    if tr is None:
        raise ValueError("truth_linearisation needs a simulated flight (truth)")
    t = np.asarray(result.t_ns, dtype=np.int64)
    S = t.size
    q_true, w_true, _ = truth_at_steps(flight, t)
    w_meas = np.asarray(flight.gyro, dtype=np.float64)[result.gyro_index]
    dt = np.zeros(S)
    dt[:-1] = np.diff(t) * 1e-9
    phi, qt, qd = discretize(w_true, w_meas, dt, config.qc())

    has_tam = np.zeros(S, dtype=bool)
    B = np.zeros((S, 3))
    mu = np.asarray(result.tam_used, dtype=bool)
    if mu.any():
        mi = _lookup(inputs.mag_t_ns, result.tam_t_ns[mu])
        st = result.tam_step[mu]
        has_tam[st] = True
        B[st] = inputs.B_eci[mi]
    has_sun = np.zeros(S, dtype=bool)
    Sv = np.zeros((S, 3))
    su = np.asarray(result.dss_used, dtype=bool)
    if su.any():
        si = _lookup(inputs.sun_t_ns, result.dss_t_ns[su])
        st = result.dss_step[su]
        has_sun[st] = True
        Sv[st] = inputs.S_eci[si]
    plane_var = None
    if config.dss_plane_window > 0.0:
        gt = np.sort(np.asarray(inputs.gyro_t_ns, dtype=np.int64))
        dg = np.diff(gt)
        dt_gyro = float(np.median(dg[dg > 0])) * 1e-9 if np.any(dg > 0) else 0.0
        s_sen = sun_in_sensor(q_true, Sv, tr.calibration[CAL_MS][:3], config.T0)
        plane_var = plane_variance(
            s_sen,
            w_true,
            config.T0,
            float(config.dss_plane_window) * dt_gyro,
            math.radians(float(config.dss_plane_floor_deg)),
        )
    rows = measurement_rows(
        q_true,
        tr.calibration,
        B,
        Sv,
        has_sun,
        config.T0,
        has_tam=has_tam,
        sigma_tam=float(config.s_tam),
        sigma_dss=float(config.s_dss),
        plane_var=plane_var,
    )
    k0 = int(np.argmin(np.abs(inputs.mag_t_ns - t[0])))
    P0 = config.p0(inputs.mag[k0])
    return TruthLinearisation(t, phi, qt, qd, rows, P0, np.asarray(config.active).copy())


def _masked(lin: TruthLinearisation) -> tuple[F64, F64, F64, F64]:
    """``(q_top, q_diag, P0, H)`` of ``lin`` with the inactive states held: no process noise,
    no prior, no sensitivity (the bounds of an inactive state's configuration)."""
    act = lin.active
    qt, qd, P0, H = lin.q_top, lin.q_diag, lin.P0, lin.rows.H
    if not act.all():
        qt = qt * act[None, None, :]
        qd = qd * act[None, 3:]
        P0 = P0 * np.outer(act, act)
        H = H * act[None, :]
    return qt, qd, P0, H


def lower_bound(lin: TruthLinearisation) -> LowerBound:
    """Smoother (and filter) attitude covariance of the truth-linearised system (module doc)."""
    qt, qd, P0, H = _masked(lin)
    return information_lower_bound(lin.phi_top, qt, qd, H, lin.rows.step, lin.rows.R_diag, P0)


def final_covariance_bound(lin: TruthLinearisation) -> F64:
    """Whole-state filter covariance of the truth-linearised system at its last step.

    :func:`rocket_ads.analysis.observability.forward_covariance_end` on ``lin`` (inactive
    states as in :func:`lower_bound`: no noise, no prior, no sensitivity), ``(29, 29)``.
    """
    qt, qd, P0, H = _masked(lin)
    return forward_covariance_end(lin.phi_top, qt, qd, H, lin.rows.step, lin.rows.R_diag, P0)


def field_bias_rows(lin: TruthLinearisation, flight: FlightData) -> F64:
    """Sensitivity of each row of ``lin.rows`` to an ECI offset ``c`` of the reference field.

    TAM rows (three per reading, x y z): ``dh/dc = Sm A(q_true,k)`` at the true attitude and
    TAM calibration; DSS and sun-plane rows: zero.  Shape ``(M, 3)`` [nT/nT].

    Raises:
        ValueError: the flight has no truth, or the TAM rows are not in threes.
    """
    tr = flight.truth
    if tr is None:
        raise ValueError("field_bias_rows needs a simulated flight (truth)")
    step, sensor = lin.rows.step, lin.rows.sensor
    q_true, _, _ = truth_at_steps(flight, lin.t_ns)
    SA = sm_matrix(tr.calibration[CAL_MM]) @ attitude_matrix(q_true)  # (S, 3, 3)
    Hc = np.zeros((step.size, 3))
    it = np.flatnonzero(sensor == 0)
    if it.size % 3 or np.any(step[it[0::3]] != step[it[2::3]]):
        raise ValueError("field_bias_rows: TAM rows must come in threes per reading")
    Hc[it] = SA[step[it], np.arange(it.size) % 3]
    return Hc


def field_bias_bound(
    lin: TruthLinearisation,
    flight: FlightData,
    sigma_nT: float = 50.0,
    drift_nT2: float = 0.0,
) -> LowerBound:
    """:func:`lower_bound` with an unknown reference-field bias in ECI appended to the state.

    The truth model's field is ``B_true = B_igrf + c + x_k`` (MODEL.md 10: ``c`` = 50 nT on each
    ECI axis, ``x_k`` a Gauss-Markov drift), and no filter state models ``c``.  Here the state
    is ``[x (29); c (3)]``, ``c`` constant, prior ``N(0, sigma_nT^2 I3)``, independent of the
    rest, and every TAM reading's three rows gain the columns

        dh/dc = Sm A(q_true,k)          (h = Sm (A(q) (B + c) + b), MODEL.md 2.2)

    (DSS and sun-plane rows: zeros; :func:`field_bias_rows`).  ``Phi`` and ``Q`` keep their
    structure (rows 3.. of ``Phi`` the identity), so
    :func:`observability.information_lower_bound` runs on ``n = 32``.
    With ``drift_nT2 = 0`` this is a bound for any flight whose field error is the bias plus
    independent zero-mean errors (a drift only adds noise); ``drift_nT2 > 0`` adds a random
    walk of that variance per step to ``c`` (the truth's 0.16 nT^2 per gyro sample is a
    Gauss-Markov process with a 500 s time constant, whose variance grows more slowly: an
    approximation, not a bound).  ``sigma_nT -> 0`` gives :func:`lower_bound` back.

    Args:
        lin: :func:`truth_linearisation` of a filter run on ``flight``.
        flight: the simulated flight (its truth gives ``q_true`` and ``Sm``).
        sigma_nT: prior 1-sigma of each ECI component of the bias [nT], > 0.
        drift_nT2: random-walk variance per step [nT^2], >= 0.

    Returns:
        :class:`LowerBound` (attitude blocks [rad^2]; ``P_filtered_end`` is ``(32, 32)``).

    Raises:
        ValueError: the flight has no truth, or a bad ``sigma_nT`` / ``drift_nT2``.
    """
    tr = flight.truth
    if tr is None:
        raise ValueError("field_bias_bound needs a simulated flight (truth)")
    if not (sigma_nT > 0.0 and math.isfinite(sigma_nT)):
        raise ValueError(f"sigma_nT must be finite and > 0, got {sigma_nT}")
    if not (drift_nT2 >= 0.0 and math.isfinite(drift_nT2)):
        raise ValueError(f"drift_nT2 must be finite and >= 0, got {drift_nT2}")
    qt, qd, P0, H = _masked(lin)
    S = lin.t_ns.size
    step = lin.rows.step
    Hc = field_bias_rows(lin, flight)
    P0c = np.zeros((N_STATE + 3, N_STATE + 3))
    P0c[:N_STATE, :N_STATE] = P0
    P0c[N_STATE:, N_STATE:] = np.eye(3) * float(sigma_nT) ** 2
    return information_lower_bound(
        np.concatenate([lin.phi_top, np.zeros((S, 3, 3))], axis=2),
        np.concatenate([qt, np.zeros((S, 3, 3))], axis=2),
        np.concatenate([qd, np.full((S, 3), float(drift_nT2))], axis=1),
        np.hstack([H, Hc]),
        step,
        lin.rows.R_diag,
        P0c,
    )


def gramian(
    lin: TruthLinearisation, window: tuple[int, int] | None = None, n_weak: int = 3
) -> GramianResult:
    """Observability Gramian (P-48) of the truth-linearised system over ``window`` (steps)."""
    return observability_gramian(
        lin.phi_top,
        lin.rows.H,
        lin.rows.step,
        lin.rows.R_diag,
        lin.P0,
        window,
        active=lin.active,
        n_weak=n_weak,
    )
