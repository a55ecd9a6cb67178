"""The postflight solution: plain arrays of one processed flight, ready for the products writer.

The lead wires the forward filter (``FilterResult``) and the RTS smoother (``SmootherResult``)
into this container; :func:`rocket_ads.postflight.products.write_products` turns it into the
products of INTERFACES.md ("Postflight products").  Nothing here depends on the estimator's
internals.

Conventions (docs/ARCHITECTURE.md): stamps are int64 ns UTC; quaternions are the paper's
``[q1, q2, q3, q4]`` (scalar last, = ROS ``x, y, z, w``) of the body attitude in ECI, with
``A(q)`` mapping ECI -> body; attitude errors ``da`` are small rotation vectors in **body axes**
(``q_true = dq(da) (x) q_est``, MODEL.md section 1); internal units rad, rad/s, nT, px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from rocket_ads.attitude import error_angle, error_vector
from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS, N_CAL

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

__all__ = [
    "PostflightSolution",
    "PreStart",
    "calibration_constancy",
    "windowed_mean",
    "nis_bounds",
    "NIS_WARN",
    "nis_warning",
]

_RAD2DEG = 180.0 / np.pi
#: longest truth interval a row is interpolated across, in median gyro (solution) intervals
TRUTH_MAX_GAP = 2.0


def _f64(name: str, a: Any, shape: tuple[int | None, ...]) -> F64:
    arr = np.asarray(a, dtype=np.float64)
    _check_shape(name, arr, shape)
    return arr


def _i64(name: str, a: Any, shape: tuple[int | None, ...]) -> I64:
    arr = np.asarray(a)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: stamps must be int64 nanoseconds, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    _check_shape(name, arr, shape)
    return arr


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int | None, ...]) -> None:
    ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")


def _check_increasing(name: str, t: I64) -> None:
    if t.size > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"{name}: stamps must increase strictly (index {k + 1}: {t[k + 1]} ns)")


def calibration_constancy(cal_hist: Any, cal_ref: Any, sigma: Any) -> F64:
    """How constant a smoothed calibration history is: ``max_k |c_k - c_ref| / sigma``.

    Args:
        cal_hist: smoothed calibration at the solution samples, shape ``(K, 26)``.
        cal_ref: the reported smoothed calibration, shape ``(26,)``.
        sigma: its 1-sigma, shape ``(26,)`` (same units).

    Returns:
        The maximum deviation in units of sigma per parameter, shape ``(26,)``; values well
        below 1 mean the smoother's calibration is constant over the flight.
    """
    h = np.asarray(cal_hist, dtype=np.float64)
    ref = np.asarray(cal_ref, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    return np.asarray(np.max(np.abs(h - ref), axis=0) / s, dtype=np.float64)


def windowed_mean(x: Any, window: int) -> F64:
    """Trailing moving average over ``window`` samples (shorter at the start), shape of ``x``.

    ``m_k = mean(x[max(0, k - window + 1) : k + 1])``.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return x.copy()
    c = np.concatenate([[0.0], np.cumsum(x)])
    k = np.arange(1, x.size + 1)
    lo = np.maximum(0, k - window)
    return np.asarray((c[k] - c[lo]) / (k - lo), dtype=np.float64)


def nis_bounds(n: Any, dof: int, level: float = 0.95) -> tuple[F64, F64]:
    """Two-sided chi-square bounds of the average of ``n`` NIS values with ``dof`` each.

    ``n * mean(NIS) ~ chi2(n * dof)``, so the bounds of the mean are
    ``chi2.ppf((1 -/+ level) / 2, n dof) / n`` (Bar-Shalom).  ``n`` may be an array.
    """
    n_arr = np.maximum(np.asarray(n, dtype=np.float64), 1.0)
    a = 0.5 * (1.0 - level)
    lo = chi2.ppf(a, n_arr * dof) / n_arr
    hi = chi2.ppf(1.0 - a, n_arr * dof) / n_arr
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def _none_if_nan(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def truth_at(
    truth_t_ns: I64, truth_q: F64, t_ns: I64, max_interval_ns: float
) -> tuple[I64, F64, int]:
    """The true attitude at stamps ``t_ns`` (see :meth:`PostflightSolution.truth_at_solution`).

    Args:
        truth_t_ns: truth stamps, increasing ``(Nt,)``.
        truth_q: truth attitudes ``(Nt, 4)`` (x, y, z, w).
        t_ns: the stamps wanted ``(N,)``.
        max_interval_ns: the longest truth interval interpolated across [ns].

    Returns:
        ``(i, q, n_interpolated)``: indices into ``t_ns`` with truth ``(K,)``, the true
        attitude there ``(K, 4)`` (a truth sample at an equal stamp, else the slerp of the two
        around it when they are at most ``max_interval_ns`` apart) and how many of the K were
        interpolated.
    """
    tt, tq, t = truth_t_ns, truth_q, np.asarray(t_ns, dtype=np.int64)
    if tt.size == 0 or t.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4)), 0
    j = np.searchsorted(tt, t)  # first truth stamp >= t
    jc = np.minimum(j, tt.size - 1)
    exact = tt[jc] == t
    out_q = np.full((t.size, 4), np.nan)
    out_q[exact] = tq[jc[exact]]
    n_interp = 0
    if tt.size >= 2:
        lo = np.clip(j - 1, 0, tt.size - 2)
        hi = lo + 1
        between = ~exact & (j > 0) & (j < tt.size) & (t > tt[lo]) & (t < tt[hi])
        between &= (tt[hi] - tt[lo]) <= max_interval_ns
        if between.any():
            from scipy.spatial.transform import Rotation

            a, b = lo[between], hi[between]
            f = (t[between] - tt[a]) / (tt[b] - tt[a]).astype(np.float64)
            r0 = Rotation.from_quat(tq[a])
            rel = (r0.inv() * Rotation.from_quat(tq[b])).as_rotvec()  # the short way
            out_q[between] = (r0 * Rotation.from_rotvec(f[:, None] * rel)).as_quat()
        n_interp = int(np.count_nonzero(between))
    i = np.flatnonzero(np.isfinite(out_q[:, 0])).astype(np.int64)
    return i, out_q[i], n_interp


@dataclass
class PreStart:
    """The smoothed solution before the filter's start (``P`` gyro samples), carried back
    from the start with the gyro (:func:`rocket_ads.estimation.smoother.carry_back`).

    Attributes:
        t_ns: stamps [int64 ns], ``(P,)``, increasing, all before the solution's ``t_ns[0]``.
        q: attitude ``(P, 4)``; ``P_att``: its error covariance about the body axes [rad^2]
            ``(P, 3, 3)``; ``w``: calibrated body rate [rad/s] ``(P, 3)``; ``sigma_w``: its
            1-sigma ``(P, 3)``; ``pos_eci`` / ``pos_sigma``: ECI position and 1-sigma [m]
            ``(P, 3)`` or ``None`` (as the solution's).
    """

    t_ns: I64
    q: F64
    P_att: F64
    w: F64
    sigma_w: F64
    pos_eci: F64 | None = None
    pos_sigma: F64 | None = None

    def __post_init__(self) -> None:
        self.t_ns = _i64("pre.t_ns", self.t_ns, (None,))
        n = self.t_ns.shape[0]
        if n:
            _check_increasing("pre.t_ns", self.t_ns)
        self.q = _f64("pre.q", self.q, (n, 4))
        self.P_att = _f64("pre.P_att", self.P_att, (n, 3, 3))
        self.w = _f64("pre.w", self.w, (n, 3))
        self.sigma_w = _f64("pre.sigma_w", self.sigma_w, (n, 3))
        for name in ("pos_eci", "pos_sigma"):
            if getattr(self, name) is not None:
                setattr(self, name, _f64(f"pre.{name}", getattr(self, name), (n, 3)))

    @property
    def n(self) -> int:
        """Number of samples ``P``."""
        return int(self.t_ns.shape[0])

    @property
    def sigma(self) -> F64:
        """1-sigma attitude error about the body axes [rad], ``(P, 3)``."""
        return np.sqrt(np.maximum(np.diagonal(self.P_att, axis1=1, axis2=2), 0.0))


@dataclass
class PostflightSolution:
    """All arrays of one processed flight (filter, smoother, innovations, truth).

    ``N`` is the number of gyro samples in the solution, ``M`` the length of the decimated
    filter calibration history, ``Kt`` / ``Kd`` the number of TAM / DSS innovations.

    Attributes:
        t_ns: UTC stamps of the gyro samples [int64 ns], ``(N,)``, strictly increasing.
        q_filt: forward-filter attitude (paper ``[q1..q4]`` = ROS ``x,y,z,w``), ``(N, 4)``.
        sigma_filt: filter 1-sigma attitude error about the body axes [rad], ``(N, 3)``.
        q_smooth: smoothed attitude, ``(N, 4)``.
        sigma_smooth: smoothed 1-sigma attitude error about the body axes [rad], ``(N, 3)``.
        w_filt: filter calibrated body rate ``w_hat`` [rad/s], ``(N, 3)``.
        w_smooth: smoothed calibrated body rate [rad/s], ``(N, 3)``.
        cal_filt_t_ns: stamps of the filter calibration history [int64 ns], ``(M,)``; its last
            entry is taken as "the filter's end".
        cal_filt: filter calibration estimates, state order, internal units, ``(M, 26)``.
        cal_filt_sigma: their 1-sigma, ``(M, 26)``.
        cal_smooth: smoothed calibration, ``(26,)``.
        cal_smooth_sigma: its 1-sigma, ``(26,)``.
        P_att_filt: filter attitude-error covariance, body axes [rad^2], ``(N, 3, 3)`` or
            ``None`` (then ``diag(sigma_filt^2)`` is used).
        P_att_smooth: smoothed attitude-error covariance [rad^2], ``(N, 3, 3)`` or ``None``.
        sigma_w_filt: 1-sigma of ``w_filt`` [rad/s], ``(N, 3)`` or ``None``.
        sigma_w_smooth: 1-sigma of ``w_smooth`` [rad/s], ``(N, 3)`` or ``None``.
        pos_eci: ECI (J2000) position of the rocket [m], ``(N, 3)`` or ``None``.
        pos_sigma: 1-sigma of ``pos_eci`` per ECI axis [m], ``(N, 3)`` or ``None``.
        cal_names: the 26 calibration names (``rocket_ads.estimation.state.CAL_NAMES``).
        cal_units: their units (``CAL_UNITS``).
        cal_constancy: max deviation / sigma of the smoothed calibration over the flight,
            ``(26,)`` (see :func:`calibration_constancy`) or ``None``.
        tam_t_ns: TAM innovation stamps ``(Kt,)``; ``tam_nu`` innovations [nT] ``(Kt, 3)``;
            ``tam_S`` innovation covariances [nT^2] ``(Kt, 3, 3)``; ``tam_accepted`` ``(Kt,)``
            (False: rejected by the gate, not used in the update).
        dss_t_ns: DSS innovation stamps ``(Kd,)``; ``dss_nu`` [px] ``(Kd,)``; ``dss_S``
            [px^2] ``(Kd,)``; ``dss_accepted`` ``(Kd,)``.
        meta: run facts, JSON-serialisable (inputs, counts, rejections, initialisation time
            and residual, re-initialisations, run times, ``first_sun_t_ns``, ...).
        truth_t_ns: stamps of the truth attitude ``(Nt,)`` (usually ``t_ns``) or ``None``.
        truth_q: true attitude ``(Nt, 4)`` or ``None``.
        truth_cal: true calibration ``(26,)`` or ``None``.
        pre: the smoothed solution before the start (:class:`PreStart`; the gyro samples the
            estimator accepted before its first step) or ``None``; ``attitude.csv`` and
            ``ads/smoothed/odometry`` begin with it.
    """

    t_ns: I64
    q_filt: F64
    sigma_filt: F64
    q_smooth: F64
    sigma_smooth: F64
    w_filt: F64
    w_smooth: F64
    cal_filt_t_ns: I64
    cal_filt: F64
    cal_filt_sigma: F64
    cal_smooth: F64
    cal_smooth_sigma: F64
    P_att_filt: F64 | None = None
    P_att_smooth: F64 | None = None
    sigma_w_filt: F64 | None = None
    sigma_w_smooth: F64 | None = None
    pos_eci: F64 | None = None
    pos_sigma: F64 | None = None
    cal_names: tuple[str, ...] = CAL_NAMES
    cal_units: tuple[str, ...] = CAL_UNITS
    cal_constancy: F64 | None = None
    tam_t_ns: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tam_nu: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    tam_S: F64 = field(default_factory=lambda: np.zeros((0, 3, 3)))
    tam_accepted: B8 | None = None
    dss_t_ns: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    dss_nu: F64 = field(default_factory=lambda: np.zeros(0))
    dss_S: F64 = field(default_factory=lambda: np.zeros(0))
    dss_accepted: B8 | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    truth_t_ns: I64 | None = None
    truth_q: F64 | None = None
    truth_cal: F64 | None = None
    _truth_cache: tuple[Any, ...] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    pre: PreStart | None = None

    def __post_init__(self) -> None:
        self.t_ns = _i64("t_ns", self.t_ns, (None,))
        n = self.t_ns.shape[0]
        if n == 0:
            raise ValueError("t_ns: the solution has no samples")
        _check_increasing("t_ns", self.t_ns)
        self.q_filt = _f64("q_filt", self.q_filt, (n, 4))
        self.q_smooth = _f64("q_smooth", self.q_smooth, (n, 4))
        for name in ("sigma_filt", "sigma_smooth", "w_filt", "w_smooth"):
            setattr(self, name, _f64(name, getattr(self, name), (n, 3)))
        for name in ("sigma_w_filt", "sigma_w_smooth", "pos_eci", "pos_sigma"):
            if getattr(self, name) is not None:
                setattr(self, name, _f64(name, getattr(self, name), (n, 3)))
        for name in ("P_att_filt", "P_att_smooth"):
            if getattr(self, name) is not None:
                setattr(self, name, _f64(name, getattr(self, name), (n, 3, 3)))
        if self.pos_sigma is not None and self.pos_eci is None:
            raise ValueError("pos_sigma given without pos_eci")

        self.cal_names = tuple(str(s) for s in self.cal_names)
        self.cal_units = tuple(str(s) for s in self.cal_units)
        if len(self.cal_names) != N_CAL or len(self.cal_units) != N_CAL:
            raise ValueError(f"cal_names/cal_units: expected {N_CAL} entries")
        self.cal_filt_t_ns = _i64("cal_filt_t_ns", self.cal_filt_t_ns, (None,))
        _check_increasing("cal_filt_t_ns", self.cal_filt_t_ns)
        m = self.cal_filt_t_ns.shape[0]
        self.cal_filt = _f64("cal_filt", self.cal_filt, (m, N_CAL))
        self.cal_filt_sigma = _f64("cal_filt_sigma", self.cal_filt_sigma, (m, N_CAL))
        self.cal_smooth = _f64("cal_smooth", self.cal_smooth, (N_CAL,))
        self.cal_smooth_sigma = _f64("cal_smooth_sigma", self.cal_smooth_sigma, (N_CAL,))
        if self.cal_constancy is not None:
            self.cal_constancy = _f64("cal_constancy", self.cal_constancy, (N_CAL,))

        self.tam_t_ns = _i64("tam_t_ns", self.tam_t_ns, (None,))
        kt = self.tam_t_ns.shape[0]
        self.tam_nu = _f64("tam_nu", self.tam_nu, (kt, 3))
        self.tam_S = _f64("tam_S", self.tam_S, (kt, 3, 3))
        self.tam_accepted = (
            np.ones(kt, dtype=bool)
            if self.tam_accepted is None
            else np.asarray(self.tam_accepted, dtype=bool)
        )
        _check_shape("tam_accepted", self.tam_accepted, (kt,))
        self.dss_t_ns = _i64("dss_t_ns", self.dss_t_ns, (None,))
        kd = self.dss_t_ns.shape[0]
        self.dss_nu = _f64("dss_nu", self.dss_nu, (kd,))
        self.dss_S = _f64("dss_S", self.dss_S, (kd,))
        self.dss_accepted = (
            np.ones(kd, dtype=bool)
            if self.dss_accepted is None
            else np.asarray(self.dss_accepted, dtype=bool)
        )
        _check_shape("dss_accepted", self.dss_accepted, (kd,))

        self.meta = dict(self.meta)
        if (self.truth_q is None) != (self.truth_t_ns is None):
            raise ValueError("truth_t_ns and truth_q must be given together")
        if self.truth_t_ns is not None:
            self.truth_t_ns = _i64("truth_t_ns", self.truth_t_ns, (None,))
            _check_increasing("truth_t_ns", self.truth_t_ns)
            self.truth_q = _f64("truth_q", self.truth_q, (self.truth_t_ns.shape[0], 4))
        if self.truth_cal is not None:
            self.truth_cal = _f64("truth_cal", self.truth_cal, (N_CAL,))
        if self.pre is not None and self.pre.n and self.pre.t_ns[-1] >= self.t_ns[0]:
            raise ValueError("pre: its stamps must precede the solution's first stamp")

    # ------------------------------------------------------------------ basic facts
    @property
    def n(self) -> int:
        """Number of gyro samples ``N``."""
        return int(self.t_ns.shape[0])

    @property
    def has_truth(self) -> bool:
        """True when a truth attitude is attached."""
        return self.truth_q is not None

    def seconds(self, t_ns: Any | None = None) -> F64:
        """Float seconds since the first solution sample (for plotting only)."""
        t = self.t_ns if t_ns is None else np.asarray(t_ns, dtype=np.int64)
        return np.asarray((t - self.t_ns[0]), dtype=np.float64) * 1e-9

    def P_att(self, which: str) -> F64:
        """Attitude-error covariance in body axes, ``(N, 3, 3)`` [rad^2].

        Args:
            which: ``"filter"`` or ``"smoother"``; when the full matrix was not given the
                diagonal ``diag(sigma^2)`` is returned.
        """
        p, s = self._pick(which, "P_att", "sigma")
        if p is not None:
            return p
        out = np.zeros((self.n, 3, 3))
        idx = np.arange(3)
        out[:, idx, idx] = s * s
        return out

    def _pick(self, which: str, a: str, b: str) -> tuple[Any, Any]:
        suffix = {"filter": "_filt", "smoother": "_smooth"}.get(which)
        if suffix is None:
            raise ValueError(f"which must be 'filter' or 'smoother', got {which!r}")
        return getattr(self, a + suffix), getattr(self, b + suffix)

    # ------------------------------------------------------------------ truth comparisons
    def truth_interval_ns(self) -> float:
        """The longest truth interval a row is interpolated across: :data:`TRUTH_MAX_GAP`
        median intervals of the solution's rows (the gyro samples)."""
        if self.t_ns.size < 2:
            return 0.0
        return TRUTH_MAX_GAP * float(np.median(np.diff(self.t_ns)))

    def truth_at_solution(self) -> tuple[I64, F64, int]:
        """The true attitude at the solution's stamps, where the truth covers them.

        A truth sample at the row's stamp is taken as it is (the simulator's bags: truth at
        each gyro sample, the same stamps).  A row between two truth samples no more than
        :data:`TRUTH_MAX_GAP` gyro intervals apart (:meth:`truth_interval_ns`) gets their
        geodesic interpolation (slerp): another tool's truth stamps may differ from the
        gyro's by rounding (float seconds) or be on their own clock -- matching only equal
        stamps then compared a fraction of the rows, or none.  Across longer truth intervals
        a spinning body turns too far for a geodesic (more than half a turn between 10 Hz
        samples at 6 rev/s): there only equal stamps are compared.  Rows outside the truth's
        span or in its gaps have no truth.

        Returns:
            ``(i_sol, q_true, n_interpolated)``: solution indices ``(K,)``, the true attitude
            there ``(K, 4)`` (x, y, z, w), and how many of the K were interpolated.
        """
        if self.truth_t_ns is None or self.truth_q is None:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4)), 0
        # the statistics, the coverage and the plots all ask: computed once per set of
        # arrays (held here, so a replaced array is never mistaken for the old one)
        c = self._truth_cache
        if c is not None and c[0] is self.t_ns and c[1] is self.truth_t_ns and c[2] is self.truth_q:
            return c[3]
        out = truth_at(self.truth_t_ns, self.truth_q, self.t_ns, self.truth_interval_ns())
        self._truth_cache = (self.t_ns, self.truth_t_ns, self.truth_q, out)
        return out

    def truth_coverage(self) -> dict[str, Any]:
        """How the truth met the solution: rows with truth, of them interpolated, and rows
        inside the truth's time span without it (``summary.json`` ``samples.truth``)."""
        i_sol, _, n_interp = self.truth_at_solution()
        tt = self.truth_t_ns
        inside = 0
        if tt is not None and tt.size:
            inside = int(np.count_nonzero((self.t_ns >= tt[0]) & (self.t_ns <= tt[-1])))
        return {
            "rows_with_truth": int(i_sol.size),
            "interpolated": int(n_interp),
            "rows_in_truth_span_without": int(inside - i_sol.size),
        }

    def attitude_errors(self, which: str) -> tuple[I64, F64, F64]:
        """Errors of one estimate against the truth, at the rows with truth
        (:meth:`truth_at_solution`).

        Returns:
            ``(i_sol, angle, da)``: solution indices ``(K,)``, total attitude error
            ``2 asin(|vec(q_true (x) q_est^-1)|)`` [rad] ``(K,)`` and the error rotation
            vector in body axes ``da`` with ``q_true = dq(da) (x) q_est`` [rad] ``(K, 3)``.
        """
        q_est, _ = self._pick(which, "q", "sigma")
        i_sol, q_true, _ = self.truth_at_solution()
        if i_sol.size == 0:
            return i_sol, np.zeros(0), np.zeros((0, 3))
        q = q_est[i_sol]
        return i_sol, error_angle(q_true, q), error_vector(q_true, q)

    def error_stats(self, from_t_ns: int | None = None) -> dict[str, Any] | None:
        """Attitude error statistics against the truth (``None`` without truth).

        For the filter and the smoother over the rows with truth (:meth:`truth_at_solution`)
        and ``t >= from_t_ns``: mean / max / RMS of the total attitude error [deg]
        (``attitude.error_angle``) and the fraction of samples whose body-axis error
        ``da = attitude.error_vector(q_true, q_est)`` lies inside ``|da_i| <= 3 sigma_i`` per
        axis (and on all three at once).

        Args:
            from_t_ns: first stamp included [int64 ns]; ``None`` = the whole solution.

        Returns:
            ``{"from_t_ns", "n_samples", "filter": {...}, "smoother": {...}}`` with
            ``mean_deg, max_deg, rms_deg, inside_3sigma [x, y, z], inside_3sigma_all``;
            statistics of an empty selection are ``None``.
        """
        if not self.has_truth:
            return None
        out: dict[str, Any] = {"from_t_ns": None if from_t_ns is None else int(from_t_ns)}
        for which in ("filter", "smoother"):
            i_sol, ang, da = self.attitude_errors(which)
            _, sig = self._pick(which, "q", "sigma")
            keep = np.ones(i_sol.size, dtype=bool)
            if from_t_ns is not None:
                keep = self.t_ns[i_sol] >= int(from_t_ns)
            ang, da, s = ang[keep], da[keep], sig[i_sol[keep]]
            out["n_samples"] = int(ang.size)
            if ang.size == 0:
                out[which] = {
                    "mean_deg": None, "max_deg": None, "rms_deg": None,
                    "inside_3sigma": [None, None, None], "inside_3sigma_all": None,
                }  # fmt: skip
                continue
            deg = ang * _RAD2DEG
            inside = np.abs(da) <= 3.0 * s
            out[which] = {
                "mean_deg": float(np.mean(deg)),
                "max_deg": float(np.max(deg)),
                "rms_deg": float(np.sqrt(np.mean(deg * deg))),
                "inside_3sigma": [float(v) for v in np.mean(inside, axis=0)],
                "inside_3sigma_all": float(np.mean(np.all(inside, axis=1))),
            }
        return out

    def calibration_errors(self) -> dict[str, Any] | None:
        """Calibration against the truth (``None`` without ``truth_cal``).

        Returns:
            ``{"names", "truth", "filter_error", "filter_nerr", "smoother_error",
            "smoother_nerr"}``: errors ``estimate - truth`` (internal units) and normalised
            errors ``(estimate - truth) / sigma`` for the filter's end and the smoother.
        """
        if self.truth_cal is None:
            return None
        out: dict[str, Any] = {"names": list(self.cal_names), "truth": self.truth_cal.tolist()}
        if self.cal_filt.shape[0]:
            e = self.cal_filt[-1] - self.truth_cal
            out["filter_error"] = e.tolist()
            out["filter_nerr"] = (e / self.cal_filt_sigma[-1]).tolist()
        e = self.cal_smooth - self.truth_cal
        out["smoother_error"] = e.tolist()
        out["smoother_nerr"] = (e / self.cal_smooth_sigma).tolist()
        return out

    # ------------------------------------------------------------------ innovations
    def tam_nis(self) -> F64:
        """TAM normalised innovation squared ``nu^T S^-1 nu`` (3 dof), ``(Kt,)``."""
        if self.tam_nu.shape[0] == 0:
            return np.zeros(0)
        x = np.linalg.solve(self.tam_S, self.tam_nu[..., None])[..., 0]
        return np.asarray(np.einsum("ki,ki->k", self.tam_nu, x), dtype=np.float64)

    def dss_nis(self) -> F64:
        """DSS normalised innovation squared ``nu^2 / S`` (1 dof), ``(Kd,)``."""
        return np.asarray(self.dss_nu * self.dss_nu / self.dss_S, dtype=np.float64)

    def nis_stats(self, level: float = 0.95) -> dict[str, Any]:
        """Time-averaged NIS of TAM and DSS over the accepted innovations, with bounds.

        For each sensor with ``K`` accepted innovations of ``dof`` components:
        ``mean_nis = mean(NIS_k)``, and the two-sided chi-square bounds of that average,
        ``chi2.ppf((1 -/+ level)/2, K dof) / K`` (consistent filter: inside).  Also the
        fraction of single NIS values inside the per-sample bounds ``chi2.ppf(., dof)``.

        Returns:
            ``{"level", "tam": {...}, "dss": {...}}`` with ``dof, n, n_accepted,
            n_rejected, mean_nis, bounds [lo, hi], inside, fraction_inside_single``.
        """
        out: dict[str, Any] = {"level": float(level)}
        a = 0.5 * (1.0 - level)
        for name, nis, acc, dof in (
            ("tam", self.tam_nis(), self.tam_accepted, 3),
            ("dss", self.dss_nis(), self.dss_accepted, 1),
        ):
            assert acc is not None
            v = nis[acc]
            k = int(v.size)
            rec: dict[str, Any] = {
                "dof": dof, "n": int(nis.size), "n_accepted": k, "n_rejected": int(nis.size - k),
            }  # fmt: skip
            if k:
                lo, hi = nis_bounds(k, dof, level)
                m = float(np.mean(v))
                slo, shi = chi2.ppf(a, dof), chi2.ppf(1.0 - a, dof)
                rec.update(
                    mean_nis=_none_if_nan(m),
                    bounds=[float(lo), float(hi)],
                    inside=bool(lo <= m <= hi),
                    fraction_inside_single=float(np.mean((v >= slo) & (v <= shi))),
                )
            else:
                rec.update(mean_nis=None, bounds=None, inside=None, fraction_inside_single=None)
            out[name] = rec
        return out


#: mean NIS above which the products warn that the innovations do not fit the filter's
#: model: the TAM's 3 dof (the shipped 300 nT ``s_tam`` puts a fitting flight near 1.25)
#: and twice the DSS's 1 dof (fitting flights 0.8-1.0).  A wrong ``gyro_sample`` on tumbling
#: motion gives 4-20 on both (``benchmarks/gyro_sample.py``, RICH).
NIS_WARN: dict[str, float] = {"tam": 3.0, "dss": 2.0}


def nis_warning(nis: dict[str, Any]) -> str | None:
    """The warning for a ``summary.json`` ``nis`` block whose mean NIS exceeds
    :data:`NIS_WARN` (``None`` when every mean is below it or missing)."""
    high = []
    for k, limit in NIS_WARN.items():
        v = (nis.get(k) or {}).get("mean_nis")
        if v is not None and math.isfinite(float(v)) and float(v) > limit:
            high.append(f"{k.upper()} {float(v):.2f}")
    if not high:
        return None
    return (
        f"the innovations are larger than the filter's noise model allows (mean NIS "
        f"{', '.join(high)}): check what the gyro readings are (gyro_sample: hold, "
        "instantaneous or mean), the sensor noise (s_tam, s_dss) and the topics' units"
    )
