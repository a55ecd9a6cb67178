"""Assemble the postflight solution from a forward-filter run and its RTS smoothing.

:func:`build_solution` turns the filter's per-step arrays (``mekf.FilterResult`` or the
state record read back by :func:`rocket_ads.record.read_record`) and the
:class:`~rocket_ads.estimation.smoother.SmootherResult` into the plain arrays of a
:class:`~rocket_ads.postflight.solution.PostflightSolution`, which the products writer
(:func:`rocket_ads.postflight.products.write_products`) turns into INTERFACES.md's ``DIR``.

What is taken from where (``S`` filter steps, ``N`` of them gyro samples, ``g`` = ``is_gyro``):

* **per-sample products** (``attitude.csv`` has one row per gyro sample) use the gyro steps
  only; measurement sub-steps between gyro samples are left out:

  - filter attitude ``q_filt = q+_k[g]``, ``P_att_filt = P+_k[g][0:3, 0:3]`` (body axes),
    ``sigma_filt = sqrt(diag P_att_filt)``;
  - smoothed attitude ``q_smooth = q_{k|N}[g]``, ``P_att_smooth = P_{k|N}[g][0:3, 0:3]``;
  - every covariance here (these, the rates', the calibration's, the pre-start part's) with
    the reference field's error considered, ``P + sigma_c^2 D D^T`` (:func:`considered`,
    ``field_sigma_nT``, default :data:`FIELD_SIGMA_NT`; ``D`` the filter's ``sens_plus`` or
    the smoother's ``sens``), unless ``field_sigma_nT = 0`` or the run has no ``D``;
  - calibrated rates: filter ``w_hat_k`` (``w~ + Gamma_g(w~) m_g+ - beta+``), smoother
    ``w_{k|N} = w~ + Gamma_g(w~) m_g_{k|N} - beta_{k|N}``, each with the 1-sigma of
    ``cov(w) = J P[3:12, 3:12] J^T + s_v^2 / dT``, ``J = [-I3, Gamma_g(w~)]`` (MODEL.md
    section 3): the calibration's part plus the gyro white noise ``eta_v`` the reading
    carries (per-sample variance ``s_v^2 / dT``, ``s_v`` the filter's rate noise density,
    ``dT`` the median gyro interval; :func:`gyro_noise_variance`), so the sigma is that of the
    rate's error against the body's true rate;

* **filter calibration history**: ``cal+_k`` and ``sqrt(diag P+_k[3:, 3:])`` decimated to
  about ``cal_rate_hz`` (default 10 Hz): the first step of every ``1 / cal_rate_hz`` bin of the
  step stamps, **plus the final step** (the products call the last entry "the filter's end");
* **smoothed calibration**: the value and 1-sigma of the *first* step, ``cal_{0|N}``,
  ``sigma_{0|N}``.  For random constants the smoothed calibration is constant over the
  interval (MODEL.md section 7; then any step would do); for states with a random walk (the
  TAM bias) the first step is where the smoother differs most from the filter's end (at the
  last step they coincide).  ``cal_constancy`` = ``max_k |cal_{k|N} - cal_{0|N}| /
  sigma_{0|N}`` over the gyro steps (0 for inactive states) and ``meta["calibration_constancy"]``
  the smoother's split into random-constant and random-walk states
  (:meth:`SmootherResult.calibration_constancy`);
* **innovations**: TAM / DSS innovations, their covariances ``S`` and the gate's ``used``
  flags, as the filter recorded them;
* **truth** (simulated flights): the true attitude at the solution's gyro stamps (exact stamp
  match) and the true calibration when all 26 values are known;
* **ECI positions** (when ``gps/fix`` positions are given): ``ReferenceModel.position_eci`` at
  the gyro stamps (cubic spline of the ECEF track, rotated to J2000); samples more than 1 s
  outside the position span get NaN and are counted in ``meta["positions"]``; their 1-sigma
  per ECI axis from the fixes' ``position_covariance`` where declared
  (:func:`position_sigma_eci`);
* **meta**: the caller's ``meta`` plus the filter's start facts (``first_sun_t_ns``,
  ``init_t_ns``, the initializer residual, re-initialisations and every attempt), counts
  (steps, gyro steps, innovations used/rejected) and the calibration constancy.  Error and
  NIS statistics are *not* computed here: :class:`PostflightSolution` does that.

The filter-side quantities can be extracted *before* smoothing (:func:`extract_filter`), which
is what a memory-saving caller running ``rts_smooth(..., in_place=True)`` must do: that call
overwrites ``P_plus`` with the smoothed covariance.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.attitude import error_vector
from rocket_ads.estimation.coordinates import bias_coordinates, model_sigma, to_model
from rocket_ads.estimation.smoother import SmootherResult, carry_back
from rocket_ads.estimation.state import N_CAL, N_STATE
from rocket_ads.postflight.solution import (
    TRUTH_MAX_GAP,
    PostflightSolution,
    PreStart,
    calibration_constancy,
    truth_at,
)
from rocket_ads.sensors.gyro import corrected_rate, gamma_g, sample_variance

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

__all__ = [
    "FilterExtract",
    "extract_filter",
    "build_solution",
    "considered",
    "FIELD_SIGMA_NT",
    "rate_sigma",
    "gyro_noise_variance",
    "decimation_indices",
    "positions_eci",
    "position_sigma_eci",
    "record_inputs",
]

_NS = 1_000_000_000

#: Default reference-field error considered in the products' covariances [nT per ECI axis]:
#: MODEL.md 10's truth-only error (50 nT bias + Gauss-Markov drift, ~75 nT of it after 300 s
#: at 200 Hz); the IGRF's own error at sounding-rocket altitudes is of this order too.
FIELD_SIGMA_NT = 90.0


def considered(P: ArrayLike, D: ArrayLike | None, sigma_c: float) -> F64:
    """A covariance with a constant reference-field offset considered (Schmidt consider
    analysis, MODEL.md 10's field error, which the filter does not estimate).

    ``P + sigma_c^2 D D^T``: the error is ``e0 + D c`` with ``c`` the ECI offset of the
    reference field, ``cov(c) = sigma_c^2 I3``, independent of the noise ``e0`` is made of.

    Args:
        P: covariance blocks ``(K, m, m)``.
        D: the matching rows of the sensitivity ``d(error)/dc`` [per nT] ``(K, m, 3)``
            (``mekf.FilterResult.sens_plus``, ``SmootherResult.sens``), or None (no term).
        sigma_c: 1-sigma of the field offset per ECI axis [nT].

    Returns:
        ``(K, m, m)`` float64 (a new array).
    """
    out = np.array(P, dtype=np.float64)
    if D is None or sigma_c == 0.0:
        return out
    d = np.asarray(D, dtype=np.float64)
    out += float(sigma_c) ** 2 * np.matmul(d, np.swapaxes(d, -1, -2))
    return out


def _sens(obj: Any, name: str) -> F64 | None:
    """The field-offset sensitivity ``(S, 29, 3)`` of a filter run or smoothing, or None where
    it has none (a record written before it: NaN; any non-finite value drops it, as
    ``rts_smooth`` does)."""
    d = getattr(obj, name, None)
    if d is None:
        return None
    d = np.asarray(d)
    if d.ndim != 3 or d.shape[1:] != (N_STATE, 3) or not np.isfinite(d).all():
        return None
    return d


def _model_sigma_considered(
    cal: F64, P: Any, D: F64 | None, rows: Any, sigma_c: float, coords: str, chunk: int = 4096
) -> F64:
    """``model_sigma`` of the considered covariance at ``rows``, ``chunk`` rows at a time (a
    long flight's covariances are never copied whole), ``(len(rows), 29)``."""
    r = np.asarray(rows, dtype=np.intp)
    out = np.empty((r.size, N_STATE))
    for a in range(0, r.size, chunk):
        k = r[a : a + chunk]
        Pk = considered(P[k], None if D is None else D[k], sigma_c)
        out[a : a + chunk] = model_sigma(cal[k], Pk, coordinates=coords)
    return out


# ---------------------------------------------------------------------------- helpers
def rate_sigma(P_rate: F64, gyro: F64, noise_var: ArrayLike | None = None) -> F64:
    """1-sigma of the calibrated rate ``w = w~ + Gamma_g(w~) m_g - beta``, ``(K, 3)`` [rad/s].

    ``cov(w) = J P J^T + diag(noise_var)`` with ``J = [-I3, Gamma_g(w~)]`` over the states
    ``beta, m_g`` (error-state indices 3..11), so ``var(w_i) = sum_jl J_ij P_jl J_il +
    noise_var_i``: the calibration's part and the reading's white noise.

    Args:
        P_rate: covariance block ``P[3:12, 3:12]`` per sample, ``(K, 9, 9)``.
        gyro: raw gyro ``w~`` per sample [rad/s], ``(K, 3)``.
        noise_var: per-sample variance of the gyro's white noise [rad^2/s^2], ``(3,)``
            (:func:`gyro_noise_variance`); ``None``: the calibration's part alone.
    """
    K = gyro.shape[0]
    J = np.empty((K, 3, 9))
    J[:, :, 0:3] = -np.eye(3)
    J[:, :, 3:9] = gamma_g(gyro)
    var = np.einsum("kij,kjl,kil->ki", J, P_rate, J)
    if noise_var is not None:
        var = var + np.asarray(noise_var, dtype=np.float64).reshape(1, 3)
    return np.asarray(np.sqrt(np.maximum(var, 0.0)), dtype=np.float64)


def gyro_noise_variance(qc: ArrayLike, gyro_t_ns: ArrayLike, gyro_sample: str = "hold") -> F64:
    """Per-sample variance of the gyro's white noise, ``s_v^2 / dT`` [rad^2/s^2], ``(3,)``.

    Args:
        qc: the filter's process-noise densities ``(29,)``; ``qc[0:3] = s_v^2`` [rad^2/s].
        gyro_t_ns: the gyro stamps [ns] (``dT`` is their median interval); fewer than two
            give zeros (no interval to take).
        gyro_sample: the run's ``FilterConfig.gyro_sample``: with ``"instantaneous"`` the
            held rate is the mean of two readings, whose white noise has half the variance.

    See :func:`rocket_ads.sensors.gyro.sample_variance`.
    """
    t = np.asarray(gyro_t_ns, dtype=np.int64)
    dt = float(np.median(np.diff(t))) * 1e-9 if t.size >= 2 else 0.0
    if not dt > 0.0:
        return np.zeros(3)
    s_v = np.sqrt(np.asarray(qc, dtype=np.float64)[0:3])
    var = np.asarray(sample_variance(s_v, dt), dtype=np.float64)
    return 0.5 * var if gyro_sample == "instantaneous" else var


def _gyro_sample(filt: Any) -> str:
    """The run's ``FilterConfig.gyro_sample`` (``"hold"`` when the run does not say)."""
    return str(getattr(getattr(filt, "config", None), "gyro_sample", "hold"))


def decimation_indices(t_ns: I64, rate_hz: float) -> I64:
    """Indices of a ~``rate_hz`` subsample of the stamps, always including the last one.

    The first sample of every bin ``floor((t - t_0) rate_hz / 1e9)`` is kept, then the last
    sample is appended if it is not already in.  ``rate_hz <= 0`` keeps every sample.

    Args:
        t_ns: increasing stamps [int64 ns], ``(S,)``, ``S >= 1``.
        rate_hz: target rate [Hz].

    Returns:
        Strictly increasing indices ``(M,)``, ``M >= 1``, last = ``S - 1``.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    if rate_hz <= 0.0:
        return np.arange(t.size, dtype=np.int64)
    period = max(1, round(_NS / float(rate_hz)))
    b = (t - t[0]) // period
    keep = np.concatenate([[True], b[1:] != b[:-1]])
    keep[-1] = True
    return np.flatnonzero(keep).astype(np.int64)


def positions_eci(positions: Any, t_ns: I64) -> tuple[F64, int]:
    """ECI (J2000) position at the stamps from ``gps/fix``-like positions.

    Args:
        positions: a :class:`rocket_ads.reference.ReferenceModel`; an object with
            ``pos_t_ns, lat_deg, lon_deg, alt_m`` (e.g. ``FlightData``); a mapping with
            those keys (or ``t_ns``); a tuple ``(t_ns, llh)`` with ``llh`` ``(L, 3)`` =
            ``[lat_deg, lon_deg, alt_m]`` (``bag_io`` arrays of ``gps/fix``); or a tuple
            ``(t_ns, lat_deg, lon_deg, alt_m)``.
        t_ns: query stamps [int64 ns], ``(N,)``.

    Returns:
        ``(pos_eci (N, 3) [m], n_outside)``: NaN rows where a stamp is more than
        ``EXTRAPOLATION_TOLERANCE_NS`` outside the position span; their count.
    """
    from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS, ReferenceModel

    if isinstance(positions, ReferenceModel):
        ref: Any = positions
    else:
        pt, lat, lon, alt = _llh(positions)
        ref = ReferenceModel(pt, lat, lon, alt)  # IGRF is not evaluated for positions
    t = np.asarray(t_ns, dtype=np.int64)
    lo = ref.t0_ns - EXTRAPOLATION_TOLERANCE_NS
    hi = ref.t1_ns + EXTRAPOLATION_TOLERANCE_NS
    inside = (t >= lo) & (t <= hi)
    out = np.full((t.size, 3), np.nan)
    if inside.any():
        out[inside] = ref.position_eci(t[inside])
    return out, int(np.count_nonzero(~inside))


def position_sigma_eci(positions: Any, t_ns: I64) -> F64 | None:
    """1-sigma of the ECI position per axis [m] at the stamps, from the fixes' covariance.

    ``positions`` is a mapping with ``t_ns``, ``llh`` and ``cov_enu`` (:func:`_usable_positions`):
    the ENU covariance is interpolated linearly in time between the fixes, rotated to ECEF at
    the interpolated latitude/longitude (:func:`frames.enu_to_ecef_matrix`) and to ECI at the
    stamp (:func:`frames.ecef_to_eci_matrix`), ``C_eci = M E C_enu E^T M^T``; the result is
    ``sqrt(diag C_eci)``.  NaN where a neighbouring fix declares no covariance or the stamp is
    outside the fixes' span; ``None`` when the positions carry no covariance at all.
    """
    from rocket_ads.reference.frames import ecef_to_eci_matrix, enu_to_ecef_matrix

    cov = positions.get("cov_enu") if isinstance(positions, Mapping) else None
    if cov is None:
        return None
    pt = np.asarray(positions["t_ns"], dtype=np.int64)
    llh = np.asarray(positions["llh"], dtype=np.float64)
    t = np.asarray(t_ns, dtype=np.int64)
    x = (t - pt[0]).astype(np.float64)
    xp = (pt - pt[0]).astype(np.float64)
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 9)
    ci = np.stack([np.interp(x, xp, c[:, k], left=np.nan, right=np.nan) for k in range(9)], -1)
    lat = np.interp(x, xp, llh[:, 0])
    lon = np.degrees(np.interp(x, xp, np.unwrap(np.radians(llh[:, 1]))))
    m = ecef_to_eci_matrix(t) @ enu_to_ecef_matrix(lat, lon)
    c_eci = m @ ci.reshape(-1, 3, 3) @ np.swapaxes(m, -1, -2)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.maximum(np.diagonal(c_eci, axis1=1, axis2=2), 0.0))


def _llh(positions: Any) -> tuple[I64, F64, F64, F64]:
    if isinstance(positions, Mapping):
        t = positions.get("pos_t_ns", positions.get("t_ns"))
        if "llh" in positions:
            llh = np.asarray(positions["llh"], dtype=np.float64)
            return np.asarray(t, dtype=np.int64), llh[:, 0], llh[:, 1], llh[:, 2]
        return (
            np.asarray(t, dtype=np.int64),
            np.asarray(positions["lat_deg"], dtype=np.float64),
            np.asarray(positions["lon_deg"], dtype=np.float64),
            np.asarray(positions["alt_m"], dtype=np.float64),
        )
    if isinstance(positions, tuple):
        if len(positions) == 2:
            llh = np.asarray(positions[1], dtype=np.float64).reshape(-1, 3)
            return np.asarray(positions[0], dtype=np.int64), llh[:, 0], llh[:, 1], llh[:, 2]
        if len(positions) == 4:
            t, lat, lon, alt = positions
            return (
                np.asarray(t, dtype=np.int64),
                np.asarray(lat, dtype=np.float64),
                np.asarray(lon, dtype=np.float64),
                np.asarray(alt, dtype=np.float64),
            )
    if hasattr(positions, "lat_deg"):
        t = getattr(positions, "pos_t_ns", None)
        if t is None:
            t = positions.t_ns
        return (
            np.asarray(t, dtype=np.int64),
            np.asarray(positions.lat_deg, dtype=np.float64),
            np.asarray(positions.lon_deg, dtype=np.float64),
            np.asarray(positions.alt_m, dtype=np.float64),
        )
    raise TypeError(f"positions: unsupported type {type(positions).__name__}")


def _truth(truth: Any) -> tuple[I64 | None, F64 | None, F64 | None]:
    """``(t_ns, q, calibration)`` of a ``Truth``-like object or mapping (missing: ``None``)."""
    if truth is None:
        return None, None, None
    if isinstance(truth, Mapping):

        def get(*keys: str) -> Any:
            for k in keys:
                if k in truth and truth[k] is not None:
                    return truth[k]
            return None

        t = get("t_ns", "attitude_t_ns")
        q = get("q", "attitude")
        att = get("truth/attitude")
        if att is not None and q is None:
            t, q = att
        cal = get("calibration", "truth/calibration", "cal")
    else:
        t = getattr(truth, "t_ns", None)
        q = getattr(truth, "q", None)
        cal = getattr(truth, "calibration", None)
    t_arr = None if t is None else np.asarray(t, dtype=np.int64).reshape(-1)
    q_arr = None if q is None else np.asarray(q, dtype=np.float64).reshape(-1, 4)
    cal_arr = None if cal is None else np.asarray(cal, dtype=np.float64).reshape(-1)
    if t_arr is not None and q_arr is not None and t_arr.size == q_arr.shape[0]:
        # a truth sample that is no attitude (NaN, zero) is left out, not interpolated from
        n = np.linalg.norm(q_arr, axis=1)
        good = np.isfinite(n) & (n > 0.5)
        t_arr, q_arr = t_arr[good], q_arr[good]
    if t_arr is None or q_arr is None or t_arr.size == 0:
        t_arr, q_arr = None, None
    if cal_arr is not None and (cal_arr.shape != (N_CAL,) or not np.all(np.isfinite(cal_arr))):
        cal_arr = None
    return t_arr, q_arr, cal_arr


def _attempts(filt: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for a in getattr(filt, "attempts", None) or []:
        if isinstance(a, Mapping):
            out.append(dict(a))
        else:
            out.append({
                "t_ns": int(a.t_ns),
                "sun_index": int(a.sun_index),
                "residual_px": float(a.residual_px),
                "outcome": str(a.outcome),
            })  # fmt: skip
    return out


# ---------------------------------------------------------------------------- filter side
@dataclass
class FilterExtract:
    """The filter-side products, taken from ``P_plus`` before an in-place smoothing.

    Attributes:
        gyro_steps: indices of the gyro steps among the ``S`` filter steps, ``(N,)``.
        P_att: filter attitude-error covariance ``P+[0:3, 0:3]`` at the gyro steps [rad^2],
            ``(N, 3, 3)``.
        sigma_w: 1-sigma of the filter's calibrated rate ``w_hat`` at the gyro steps
            [rad/s], ``(N, 3)``.
        cal_steps: step indices of the decimated calibration history, ``(M,)``.
        cal_sigma: ``sqrt(diag P+[3:, 3:])`` at those steps, ``(M, 26)``.
        sigma_end: 1-sigma of all 29 states at the last step, ``(29,)``.
        field_sigma_nT: the reference-field error considered in all of these [nT per ECI
            axis] (:func:`considered`; 0: none).
        considered: whether the run had the sensitivity for it (a record written before
            ``sens_plus`` has not: then nothing is added).
    """

    gyro_steps: I64
    P_att: F64
    sigma_w: F64
    cal_steps: I64
    cal_sigma: F64
    sigma_end: F64
    field_sigma_nT: float = 0.0
    considered: bool = False


def _pre_start(
    filt: Any,
    smooth: SmootherResult,
    t_all: I64,
    positions: Any,
    truth: Any,
    noise: ArrayLike | None,
    sigma_c: float = 0.0,
) -> tuple[PreStart | None, dict[str, Any]]:
    """The :class:`PreStart` part of the solution from the record's pre-start gyro samples
    (``filt.pre_t_ns`` / ``filt.pre_gyro``; none on a batch ``FilterResult``) and its
    ``summary.json`` facts (with truth: the error statistics of that part); ``noise``: the
    gyro's per-sample white-noise variance over the run's interval (:func:`rate_sigma`);
    ``sigma_c``: the field error considered in the start's covariance (:func:`considered`;
    carried back exactly, the offset being constant)."""
    pre_t = np.asarray(getattr(filt, "pre_t_ns", np.empty(0)), dtype=np.int64)
    if pre_t.size == 0:
        return None, {"rows": 0}
    pre_g = np.asarray(filt.pre_gyro, dtype=np.float64)
    D = _sens(smooth, "sens")
    P0 = considered(smooth.P[0:1], None if D is None else D[0:1], sigma_c)[0]
    cb = carry_back(pre_t, pre_g, int(t_all[0]), smooth.q[0], smooth.cal[0], P0, filt.qc,
                    float(getattr(filt, "hold_dt_ns", 0.0)))  # fmt: skip
    sigma_w = rate_sigma(cb.P_rate, pre_g, noise)
    pos = pos_sig = None
    n_out = 0
    if positions is not None:
        pos, n_out = positions_eci(positions, pre_t)
        pos_sig = position_sigma_eci(positions, pre_t)
    pre = PreStart(pre_t, cb.q, cb.P_att, cb.w, sigma_w, pos, pos_sig)
    sig_deg = np.degrees(pre.sigma)
    meta: dict[str, Any] = {
        "rows": pre.n,
        "first_t_ns": int(pre_t[0]),
        "method": "the smoothed start carried back with the calibrated gyro (no TAM/DSS)",
        "positions_outside_span": int(n_out),
        "sigma_max_deg": float(sig_deg.max()),
        "sigma_first_deg": [float(x) for x in sig_deg[0]],
    }
    tt, tq, _ = _truth(truth)
    if tt is not None and tq is not None:
        o = np.argsort(tt, kind="stable")
        tt, tq = tt[o], tq[o]
        keep = np.concatenate([[True], np.diff(tt) > 0])
        gap = TRUTH_MAX_GAP * float(np.median(np.diff(pre_t))) if pre_t.size >= 2 else 0.0
        ok, q_true, _ = truth_at(tt[keep], tq[keep], pre_t, gap)
        if ok.size:
            e = error_vector(q_true, pre.q[ok])
            z = e / np.maximum(pre.sigma[ok], 1e-300)
            meta["error_vs_truth"] = {
                "rows": int(ok.size),
                "mean_deg": float(np.degrees(np.linalg.norm(e, axis=1)).mean()),
                "max_deg": float(np.degrees(np.linalg.norm(e, axis=1)).max()),
                "inside_3sigma": float(np.mean(np.all(np.abs(z) <= 3.0, axis=1))),
            }
    return pre, meta


def extract_filter(
    filt: Any, gyro: Any, *, cal_rate_hz: float = 10.0, field_sigma_nT: float = FIELD_SIGMA_NT
) -> FilterExtract:
    """Take everything the products need from the filter's ``P_plus`` (see :class:`FilterExtract`).

    Args:
        filt: the filter run (``mekf.FilterResult`` or the state record): ``t_ns``,
            ``is_gyro``, ``P_plus`` ``(S, 29, 29)``, ``sens_plus`` ``(S, 29, 3)`` (optional).
        gyro: raw gyro ``w~`` at each filter step [rad/s], ``(S, 3)``.
        cal_rate_hz: rate of the calibration history [Hz] (``<= 0``: every step).
        field_sigma_nT: reference-field error considered in every covariance [nT per ECI
            axis] (:func:`considered`; 0: none).

    Raises:
        ValueError: inconsistent shapes, a negative ``field_sigma_nT``.
    """
    if not (field_sigma_nT >= 0.0 and np.isfinite(field_sigma_nT)):
        raise ValueError(f"field_sigma_nT must be finite and >= 0, got {field_sigma_nT}")
    t_ns = np.asarray(filt.t_ns, dtype=np.int64)
    S = t_ns.shape[0]
    if S == 0:
        raise ValueError("build_solution: the filter run has no steps")
    is_gyro = np.asarray(filt.is_gyro, dtype=bool)
    if is_gyro.shape != (S,):
        raise ValueError(f"is_gyro must have shape ({S},), got {is_gyro.shape}")
    g = np.flatnonzero(is_gyro).astype(np.int64)
    if g.size == 0:
        raise ValueError("build_solution: the filter run has no gyro steps")
    P = filt.P_plus
    if P.shape != (S, N_STATE, N_STATE):
        raise ValueError(f"P_plus must have shape {(S, N_STATE, N_STATE)}, got {P.shape}")
    w = _gyro(gyro, S)
    D = _sens(filt, "sens_plus")
    sc = float(field_sigma_nT)

    def rows(idx: Any, a: int, b: int) -> F64 | None:
        return None if D is None else D[idx, a:b]

    P_att = considered(P[g, 0:3, 0:3], rows(g, 0, 3), sc)
    qc = getattr(filt, "qc", None)
    noise = None if qc is None else gyro_noise_variance(qc, t_ns[g], _gyro_sample(filt))
    sigma_w = rate_sigma(considered(P[g, 3:12, 3:12], rows(g, 3, 12), sc), w[g], noise)
    ci = decimation_indices(t_ns, cal_rate_hz)
    # calibration sigmas in MODEL.md's coordinates (the TAM bias: b = Sm^-1 c)
    coords = bias_coordinates(filt)
    cal_plus = np.asarray(filt.cal_plus, dtype=np.float64)
    cal_sigma = _model_sigma_considered(cal_plus, P, D, ci, sc, coords)[:, 3:]
    sigma_end = _model_sigma_considered(cal_plus, P, D, [S - 1], sc, coords)[0]
    return FilterExtract(g, P_att, sigma_w, ci, cal_sigma, sigma_end, sc, D is not None)


def _gyro(gyro: Any, S: int) -> F64:
    w = np.asarray(gyro, dtype=np.float64)
    if w.shape != (S, 3):
        raise ValueError(f"gyro must have the raw rate at each of the {S} steps, got {w.shape}")
    return w


# ---------------------------------------------------------------------------- assembly
def build_solution(
    filt: Any,
    smooth: SmootherResult,
    *,
    gyro: Any,
    truth: Any = None,
    positions: Any = None,
    meta: Mapping[str, Any] | None = None,
    filter_extract: FilterExtract | None = None,
    cal_rate_hz: float = 10.0,
    field_sigma_nT: float = FIELD_SIGMA_NT,
) -> PostflightSolution:
    """The :class:`PostflightSolution` of one flight (see the module docstring for the choices).

    Args:
        filt: the forward filter (``mekf.FilterResult`` or the state record), with ``t_ns,
            is_gyro, q_plus, cal_plus, P_plus, w_hat, tam_* / dss_*`` over ``S`` steps.
        smooth: :func:`rocket_ads.estimation.smoother.rts_smooth` of ``filt``.
        gyro: raw gyro ``w~`` held at each filter step [rad/s], ``(S, 3)``.
        truth: ``flight.Truth``, a mapping with ``t_ns, q, calibration`` (or ``truth/attitude``
            = ``(t_ns, q)`` and ``truth/calibration``), or ``None``.
        positions: ``gps/fix`` positions (any form :func:`positions_eci` takes) or ``None``.
        meta: run facts to carry into ``summary.json`` (run times, config, input counts, ...);
            the start facts and counts are added (caller's keys win).
        filter_extract: :func:`extract_filter` taken before an in-place smoothing; required
            when ``smooth.P`` *is* ``filt.P_plus``.
        cal_rate_hz: rate of the filter calibration history [Hz].
        field_sigma_nT: the reference-field error considered in every covariance, filter's
            and smoother's [nT per ECI axis] (:func:`considered`; 0: the filter's own
            covariances); ``filter_extract`` must have been taken with the same.

    Returns:
        The solution, ``N`` = number of gyro steps.

    Raises:
        ValueError: inconsistent shapes, an in-place smoothing without ``filter_extract``, a
            ``filter_extract`` taken with another ``field_sigma_nT``.
    """
    t_all = np.asarray(filt.t_ns, dtype=np.int64)
    S = t_all.shape[0]
    if np.asarray(smooth.t_ns).shape != (S,) or not np.array_equal(smooth.t_ns, t_all):
        raise ValueError("build_solution: the smoother result does not belong to this filter run")
    if filter_extract is None:
        if smooth.P is filt.P_plus or np.may_share_memory(smooth.P, filt.P_plus):
            raise ValueError(
                "build_solution: the smoother overwrote P_plus (in_place=True); pass "
                "filter_extract=extract_filter(...) taken before smoothing"
            )
        filter_extract = extract_filter(
            filt, gyro, cal_rate_hz=cal_rate_hz, field_sigma_nT=field_sigma_nT
        )
    ex = filter_extract
    sc = float(field_sigma_nT)
    if ex.field_sigma_nT != sc:
        raise ValueError(
            f"build_solution: filter_extract considers a field error of {ex.field_sigma_nT} nT, "
            f"field_sigma_nT is {sc}"
        )
    D = _sens(smooth, "sens")
    w_raw = _gyro(gyro, S)
    g = ex.gyro_steps
    t_ns = t_all[g]

    # smoother: attitude, rate, calibration
    P_att_s = considered(smooth.P[g, 0:3, 0:3], None if D is None else D[g, 0:3], sc)
    sig_s = np.sqrt(np.maximum(np.diagonal(P_att_s, axis1=1, axis2=2), 0.0))
    w_s = (
        smooth.w[g]
        if smooth.w is not None
        else corrected_rate(w_raw[g], smooth.cal[g, 3:9], smooth.cal[g, 0:3])
    )
    qc = getattr(filt, "qc", None)
    noise = None if qc is None else gyro_noise_variance(qc, t_ns, _gyro_sample(filt))
    sig_w_s = rate_sigma(considered(smooth.P[g, 3:12, 3:12], None if D is None else D[g, 3:12], sc),
                         w_raw[g], noise)  # fmt: skip
    # the calibration in MODEL.md's coordinates (the TAM bias: b = Sm^-1 c)
    coords = bias_coordinates(filt)
    cal_sg, _ = to_model(smooth.cal[g], coordinates=coords)
    cal_s = np.array(cal_sg[0], dtype=np.float64)
    cal_s_sig = _model_sigma_considered(smooth.cal, smooth.P, D, [0], sc, coords)[0, 3:]
    safe = np.where(cal_s_sig > 0.0, cal_s_sig, np.inf)
    constancy = calibration_constancy(cal_sg, cal_s, safe)
    cc = smooth.calibration_constancy()

    # filter
    sig_f = np.sqrt(np.maximum(np.diagonal(ex.P_att, axis1=1, axis2=2), 0.0))
    cal_t = t_all[ex.cal_steps]
    cal_f, _ = to_model(np.asarray(filt.cal_plus, dtype=np.float64)[ex.cal_steps],
                        coordinates=coords)  # fmt: skip

    # truth and positions
    tt, tq, tcal = _truth(truth)
    if tt is not None and tq is not None:
        order = np.argsort(tt, kind="stable")
        tt, tq = tt[order], tq[order]
        keep = np.concatenate([[True], np.diff(tt) > 0])
        tt, tq = tt[keep], tq[keep]
        # the samples over the solution's span and one on either side: the rows between two
        # are interpolated (solution.truth_at), so another tool's stamps need not be the gyro's
        lo = max(int(np.searchsorted(tt, t_ns[0], side="right")) - 1, 0)
        hi = int(np.searchsorted(tt, t_ns[-1], side="left")) + 1
        tt, tq = tt[lo:hi], tq[lo:hi]
        if tt[-1] < t_ns[0] or tt[0] > t_ns[-1]:  # all before or after the solution
            tt, tq = None, None
    pos = pos_sig = None
    pos_meta: dict[str, Any] = {"available": False}
    if positions is not None:
        pos, n_out = positions_eci(positions, t_ns)
        pos_sig = position_sigma_eci(positions, t_ns)
        pos_meta = {"available": True, "n_outside_span": n_out,
                    "covariance": pos_sig is not None}  # fmt: skip

    # before the start: the smoothed start carried back with the gyro
    pre, pre_meta = _pre_start(filt, smooth, t_all, positions, truth, noise, sc)

    # innovations
    tam_used = np.asarray(filt.tam_used, dtype=bool)
    dss_used = np.asarray(filt.dss_used, dtype=bool)

    # meta: start facts and counts (the caller's keys win)
    attempts = _attempts(filt)
    first_sun = attempts[0]["t_ns"] if attempts else int(getattr(filt, "init_t_ns", t_all[0]))
    facts: dict[str, Any] = {
        "first_sun_t_ns": int(first_sun),
        "init_t_ns": int(getattr(filt, "init_t_ns", t_all[0])),
        "init_residual_px": float(getattr(filt, "init_residual_px", float("nan"))),
        "n_reinit": int(getattr(filt, "n_reinit", 0)),
        "init_attempts": attempts,
        "counts": {
            "filter_steps": int(S),
            "gyro_steps": int(g.size),
            "measurement_substeps": int(S - g.size),
            "tam_innovations": int(tam_used.size),
            "tam_used": int(np.count_nonzero(tam_used)),
            "tam_rejected": int(tam_used.size - np.count_nonzero(tam_used)),
            "dss_innovations": int(dss_used.size),
            "dss_used": int(np.count_nonzero(dss_used)),
            "dss_rejected": int(dss_used.size - np.count_nonzero(dss_used)),
            "calibration_history": int(ex.cal_steps.size),
        },
        "active_states": int(np.count_nonzero(smooth.active)),
        "calibration_constancy": {
            "reference": "smoothed value at the first step",
            "max_dev_sigma_vs_end": cc.max_dev_sigma,
            "walk_ratio": cc.walk_ratio,
            "random_walk": cc.random_walk,
            "worst_constant": cc.worst_constant,
            "worst_walk": cc.worst_walk,
        },
        "positions": pos_meta,
        "calibration_rate_hz": float(cal_rate_hz),
        "pre_start": pre_meta,
        "reference_field_error": {
            "sigma_nT": sc,
            "considered": bool(D is not None and ex.considered and sc > 0.0),
            "what": (
                "every covariance (attitude, rate, calibration; filter and smoother) is "
                "P + sigma^2 D D^T, D the estimate's sensitivity to a constant ECI offset of "
                "the reference field (the filter's model has no field error)"
                if D is not None and ex.considered and sc > 0.0
                else "not considered: the covariances are the filter's and smoother's own"
                + ("" if sc == 0.0 else " (the record has no field sensitivity)")
            ),
        },
    }
    facts.update(dict(meta or {}))

    return PostflightSolution(
        t_ns=t_ns,
        q_filt=np.asarray(filt.q_plus, dtype=np.float64)[g],
        sigma_filt=sig_f,
        q_smooth=np.asarray(smooth.q, dtype=np.float64)[g],
        sigma_smooth=sig_s,
        w_filt=np.asarray(filt.w_hat, dtype=np.float64)[g],
        w_smooth=np.asarray(w_s, dtype=np.float64),
        cal_filt_t_ns=cal_t,
        cal_filt=cal_f,
        cal_filt_sigma=ex.cal_sigma,
        cal_smooth=cal_s,
        cal_smooth_sigma=cal_s_sig,
        P_att_filt=ex.P_att,
        P_att_smooth=P_att_s,
        sigma_w_filt=ex.sigma_w,
        sigma_w_smooth=sig_w_s,
        pos_eci=pos,
        pos_sigma=pos_sig,
        pre=pre,
        cal_constancy=constancy,
        tam_t_ns=np.asarray(filt.tam_t_ns, dtype=np.int64),
        tam_nu=np.asarray(filt.tam_nu, dtype=np.float64).reshape(-1, 3),
        tam_S=np.asarray(filt.tam_S, dtype=np.float64).reshape(-1, 3, 3),
        tam_accepted=tam_used,
        dss_t_ns=np.asarray(filt.dss_t_ns, dtype=np.int64),
        dss_nu=np.asarray(filt.dss_nu, dtype=np.float64).reshape(-1),
        dss_S=np.asarray(filt.dss_S, dtype=np.float64).reshape(-1),
        dss_accepted=dss_used,
        meta=facts,
        truth_t_ns=tt,
        truth_q=tq,
        truth_cal=tcal,
    )


# ---------------------------------------------------------------------------- state record
def _usable_positions(raws: list[bytes], topic: str) -> dict[str, Any] | None:
    """The record's ``gps/fix`` positions the estimator would accept: a fix (``status >= 0``),
    plausible values (:func:`validation.position_plausible`), stamps increasing; ``None`` when
    fewer than two remain.  (The record keeps every input message, bad ones included.)

    Returns:
        ``{"t_ns", "llh", "cov_enu"}``: ``cov_enu`` is the ``position_covariance`` (ENU
        [m^2], REP-145 / NavSatFix) ``(L, 3, 3)`` with NaN where its type is UNKNOWN, or
        ``None`` when no message declares one.
    """
    from rocket_ads import bag_io
    from rocket_ads.estimation.validation import position_plausible

    store = bag_io.typestore()
    n = len(raws)
    t, llh, fix = np.empty(n, np.int64), np.empty((n, 3)), np.empty(n, bool)
    cov = np.full((n, 3, 3), np.nan)
    for i, raw in enumerate(raws):
        try:
            msg = store.deserialize_cdr(raw, bag_io.MSGTYPES["gps"])
            t[i], llh[i] = bag_io.gps_to_array(msg)
        except Exception as exc:  # noqa: BLE001 - name the topic and message
            raise bag_io.BagError(
                f"record topic {topic!r}: message {i} is not a valid NavSatFix ({exc})"
            ) from exc
        fix[i] = int(msg.status.status) >= 0
        if int(msg.position_covariance_type) != 0:  # not COVARIANCE_TYPE_UNKNOWN
            cov[i] = np.asarray(msg.position_covariance, dtype=np.float64).reshape(3, 3)
    keep = fix & position_plausible(llh[:, 0], llh[:, 1], llh[:, 2])
    t, llh, cov = t[keep], llh[keep], cov[keep]
    order = np.argsort(t, kind="stable")
    t, llh, cov = t[order], llh[order], cov[order]
    first = np.concatenate([[True], np.diff(t) > 0])  # a repeated stamp: the first one
    t, llh, cov = t[first], llh[first], cov[first]
    if t.size < 2:
        return None
    known = np.all(np.isfinite(cov), axis=(1, 2))
    return {"t_ns": t, "llh": llh, "cov_enu": cov if known.any() else None}


def _decode_passthrough(raws: list[bytes], msgtype: str, kind: str, topic: str) -> tuple[I64, F64]:
    """Stamps and values of raw CDR messages of one pass-through topic (``bag_io`` decoders)."""
    from rocket_ads import bag_io

    fast = bag_io._fast_decode(kind, raws) if kind in ("quaternion", "vector3") else None
    store = bag_io.typestore()
    dec = {"quaternion": bag_io.quaternion_to_array, "gps": bag_io.gps_to_array,
           "vector3": bag_io.vector3_to_array}[kind]  # fmt: skip
    width = 4 if kind == "quaternion" else 3

    def one(i: int) -> tuple[int, F64]:
        try:
            return dec(store.deserialize_cdr(raws[i], msgtype))
        except Exception as exc:  # noqa: BLE001 - name the topic and message
            raise bag_io.BagError(
                f"record topic {topic!r}: message {i} is not a valid {msgtype} ({exc})"
            ) from exc

    if fast is not None and raws:
        t0, v0 = one(0)
        if t0 == fast[0][0] and np.array_equal(v0, fast[1][0], equal_nan=True):
            return fast
    t = np.empty(len(raws), dtype=np.int64)
    v = np.empty((len(raws), width))
    for i in range(len(raws)):
        t[i], v[i] = one(i)
    return t, v


def _truth_calibration(raws: list[bytes], topic: str) -> F64 | None:
    """The 26 true calibration values from the ``truth/calibration`` JSON, or ``None``."""
    import json

    from rocket_ads import bag_io
    from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS

    if not raws:
        return None
    try:
        msg = bag_io.typestore().deserialize_cdr(raws[0], "std_msgs/msg/String")
        obj = json.loads(msg.data)
        table = {str(n): (float(v), str(u))
                 for n, v, u in zip(obj["names"], obj["values"], obj["units"])}  # fmt: skip
    except Exception as exc:  # noqa: BLE001
        raise bag_io.BagError(
            f"record topic {topic!r}: malformed calibration JSON ({exc})"
        ) from exc
    if any(n not in table or table[n][1] != u for n, u in zip(CAL_NAMES, CAL_UNITS)):
        return None
    return np.array([table[n][0] for n in CAL_NAMES], dtype=np.float64)


def record_inputs(rec: Any) -> dict[str, Any]:
    """The ``build_solution`` keyword inputs of a state record (``record.read_record``).

    ``gyro`` = the record's held gyro rate per step (``FilterStep.gyro``: the raw reading, or
    as ``mekf.held_rates``); ``truth`` from the
    pass-through ``truth/attitude`` and ``truth/calibration`` (``None`` when absent);
    ``positions`` = ``(t_ns, [lat, lon, alt])`` from ``gps/fix`` (``None`` when absent);
    ``meta`` = the record's meta messages by kind (``open``, ``started``, ``end``) under
    ``"estimator"``, with ``record_complete`` / ``record_recovered``.

    Raises:
        rocket_ads.bag_io.BagError: a pass-through message that does not decode (names the
            topic).
    """
    from rocket_ads.bag_io import normalize_topic

    extra: Mapping[str, tuple[list[int], list[bytes]]] = getattr(rec, "extra", None) or {}
    by_name = {normalize_topic(k): (k, v) for k, v in extra.items()}

    def raws(topic: str) -> tuple[str, list[bytes]] | None:
        hit = by_name.get(normalize_topic(topic))
        return None if hit is None else (hit[0], list(hit[1][1]))

    truth: dict[str, Any] | None = None
    att = raws("truth/attitude")
    if att is not None and att[1]:
        t, q = _decode_passthrough(att[1], "geometry_msgs/msg/QuaternionStamped", "quaternion",
                                   att[0])  # fmt: skip
        cal_raw = raws("truth/calibration")
        cal = _truth_calibration(cal_raw[1], cal_raw[0]) if cal_raw is not None else None
        truth = {"t_ns": t, "q": q, "calibration": cal}
    positions = None
    fix = raws("gps/fix")
    if fix is not None and len(fix[1]) >= 2:
        positions = _usable_positions(fix[1], fix[0])
    metas = list(getattr(rec, "metas", None) or [])
    est: dict[str, Any] = {}
    for m in metas:
        if m.get("kind") == "holes":  # (gathered in the end meta; kept for a recovery)
            continue
        est[str(m.get("kind", f"meta_{len(est)}"))] = m
    meta: dict[str, Any] = {
        "estimator": est,
        "record_complete": bool(getattr(rec, "complete", True)),
        "record_recovered": bool(getattr(rec, "recovered", False)),
    }
    return {"gyro": rec.gyro, "truth": truth, "positions": positions, "meta": meta}
