"""Filter/smoother consistency statistics (MODEL.md section 9, paper P-44..47).

Everything here works on plain arrays (no dependence on the filter's internals):

* **NEES** ``eps_k = e_k^T P_k^-1 e_k`` (:func:`nees`), computed with a Cholesky factor and a
  triangular solve of the Jacobi-scaled covariance (no inverse).  Over ``R`` Monte Carlo runs
  ``R * mean_r(eps_k) ~ chi2(R n)`` for a consistent estimator, so the two-sided
  ``1 - alpha`` acceptance interval of the run-averaged NEES (:func:`nees_monte_carlo`) is
  ``chi2.ppf([alpha/2, 1 - alpha/2], R n) / R`` (:func:`nees_bounds`).
* **NIS** ``nu_k^T S_k^-1 nu_k`` (:func:`nis`); time-averaged over ``K`` samples,
  ``sum_k nis_k ~ chi2(sum_k m_k)``, so the mean has the bounds
  ``chi2.ppf([alpha/2, 1 - alpha/2], sum_k m_k) / K`` (:func:`time_averaged_nis`; for a single
  sensor ``sum_k m_k = K m``; mixed dimensions, e.g. the filter's per-step NIS of TAM + DSS
  steps, simply add up).
* **Whiteness** (P-46, 47): the time-averaged autocorrelation at lag ``j``

      rho_j = c / sqrt(nz) * sum_{k=1}^{K-j} nu_k^T nu_{k+j}
                / sqrt( sum_{k=1}^{K-j} nu_k^T nu_k  *  sum_{k=1}^{K-j} nu_{k+j}^T nu_{k+j} )

  accepted if inside ``+-1.96 / sqrt(K)`` (:func:`whiteness`, :func:`whiteness_test`).  MODEL
  section 9 (and the paper) write the factor ``1 / sqrt(nz)`` (``scale="model"``, the default,
  ``c = 1``).  Note on that factor: for white ``nu_k ~ N(0, s^2 I_nz)`` the ratio without the
  factor has standard deviation ``1 / sqrt(nz K)``, so with ``1 / sqrt(nz)`` the statistic's
  standard deviation is ``1 / (nz sqrt(K))`` and the ``1.96 / sqrt(K)`` region is ``nz`` times
  wider than a 95 % region (for ``nz = 1`` it is exact).  ``scale="unit"`` uses the factor
  ``sqrt(nz)`` instead (``c = nz``), whose standard deviation is ``1 / sqrt(K)``: a true 95 %
  test for any ``nz``.  For irregularly sampled innovations (the sun sensor: one reading per
  spin, with gaps while the sun is out of view) the lag counts *consecutive samples*, not time.
  Optionally the innovations are whitened first with their covariances (``S``), which makes
  samples with different ``S_k`` comparable.

:class:`ConsistencyReport` gathers the verdicts (inside / outside the bounds) of any subset of
these tests; :func:`consistency_report` builds one from innovation records and Monte Carlo
errors.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from rocket_ads.attitude import error_vector

F64 = NDArray[np.float64]

__all__ = [
    "ChiSquareTest",
    "ConsistencyReport",
    "NEESSummary",
    "WhitenessResult",
    "chi2_interval",
    "consistency_report",
    "fraction_within",
    "nees",
    "nees_bounds",
    "nees_monte_carlo",
    "nees_summary",
    "nis",
    "state_error",
    "time_averaged_nis",
    "whiteness",
    "whiteness_bound",
    "whiteness_test",
]


# ----------------------------------------------------------------------------- quadratic forms


def _chol_quadratic(e: F64, P: F64) -> F64:
    """``e^T P^-1 e`` over leading axes via Cholesky of the Jacobi-scaled ``P``.

    ``P = D C D`` with ``D = diag(sqrt(diag P))``; ``C = L L^T``; ``y = L^-1 (e / d)``;
    the result is ``|y|^2``.  Scaling does not change the value but keeps the Cholesky factor
    well conditioned when the states have very different units (nT vs rad).
    """
    d = np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    if np.any(~(d > 0.0)):
        raise np.linalg.LinAlgError(
            "covariance has a non-positive diagonal entry (inactive state? pass `active`)"
        )
    C = P / (d[..., :, None] * d[..., None, :])
    L = np.linalg.cholesky(C)  # raises LinAlgError if not positive definite
    r = e / d
    n = r.shape[-1]
    y = np.empty_like(r)
    # Forward substitution, vectorised over the leading axes.
    for i in range(n):
        acc = r[..., i] - np.einsum("...j,...j->...", L[..., i, :i], y[..., :i])
        y[..., i] = acc / L[..., i, i]
    return np.asarray(np.einsum("...i,...i->...", y, y))


def _select(e: F64, P: F64, active: ArrayLike | None) -> tuple[F64, F64]:
    if active is None:
        return e, P
    idx = np.flatnonzero(np.asarray(active, dtype=bool))
    return e[..., idx], P[..., idx[:, None], idx[None, :]]


def nees(err: ArrayLike, P: ArrayLike, active: ArrayLike | None = None) -> F64:
    """Normalised estimation error squared ``eps_k = e_k^T P_k^-1 e_k`` (P-44).

    Args:
        err: estimation errors ``e = x_true - x_hat``, shape ``(..., n)`` (typically
            ``(K, n)``; see :func:`state_error` for the 29-element error of the MEKF).
        P: the estimator's covariances, shape ``(..., n, n)``, positive definite on the
            selected states.
        active: optional boolean mask ``(n,)``; only these states enter (``nx`` = their
            number), e.g. to leave out states held with zero covariance.

    Returns:
        ``eps``, shape ``(...)`` (``(K,)`` for ``(K, n)`` input).

    Raises:
        numpy.linalg.LinAlgError: if a selected covariance is not positive definite.
    """
    e, Pm = _select(np.asarray(err, dtype=np.float64), np.asarray(P, dtype=np.float64), active)
    return _chol_quadratic(e, Pm)


def nis(nu: ArrayLike, S: ArrayLike) -> F64:
    """Normalised innovation squared ``nu_k^T S_k^-1 nu_k`` (P-45).

    Args:
        nu: innovations, shape ``(K, m)``; or ``(K,)`` for a scalar sensor (the DSS).
        S: innovation covariances, ``(K, m, m)``; or variances ``(K,)`` for a scalar sensor
            (``nu`` ``(K,)`` or ``(K, 1)``).

    Returns:
        Shape ``(K,)``.
    """
    nu = np.asarray(nu, dtype=np.float64)
    S = np.asarray(S, dtype=np.float64)
    if nu.ndim == S.ndim + 1 and nu.shape[-1] == 1:  # nu (K, 1) with variances S (K,)
        nu = nu[..., 0]
    if nu.ndim == S.ndim:  # scalar measurements: nu (K,), S (K,)
        if np.any(~(S > 0.0)):
            raise np.linalg.LinAlgError("innovation variance not positive")
        return np.asarray(nu * nu / S)
    return _chol_quadratic(nu, S)


def state_error(
    q_true: ArrayLike, cal_true: ArrayLike, q_est: ArrayLike, cal_est: ArrayLike
) -> F64:
    """29-element estimation error ``e = x_true - x_hat`` of the MEKF state (MODEL sections 1, 3).

    ``e[0:3] = da`` with ``q_true = dq(da) (x) q_est`` (body axes, rad;
    :func:`rocket_ads.attitude.error_vector`), ``e[3:] = cal_true - cal_est``.

    Args:
        q_true, q_est: ``(..., 4)``;  cal_true, cal_est: ``(..., 26)`` (broadcast).

    Returns:
        Shape ``(..., 29)``.
    """
    da = error_vector(q_true, q_est)
    dc = np.asarray(cal_true, dtype=np.float64) - np.asarray(cal_est, dtype=np.float64)
    lead = np.broadcast_shapes(da.shape[:-1], dc.shape[:-1])
    out = np.empty(lead + (3 + dc.shape[-1],))
    out[..., :3] = da
    out[..., 3:] = dc
    return out


# ----------------------------------------------------------------------------- chi-square bounds


def chi2_interval(dof: float, n: float, alpha: float = 0.05) -> F64:
    """Two-sided ``1 - alpha`` interval of ``X / n`` with ``X ~ chi2(dof)``: ``(2,)``."""
    if dof <= 0 or n <= 0:
        raise ValueError("dof and n must be positive")
    return np.asarray(stats.chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], dof) / n)


def nees_bounds(n_runs: int, n_dof: int, alpha: float = 0.05) -> F64:
    """Acceptance interval of the run-averaged NEES (P-44): ``chi2.ppf([a/2, 1-a/2], R n) / R``.

    Args:
        n_runs: number of Monte Carlo runs ``R``.
        n_dof: state dimension ``nx``.
        alpha: significance level (0.05: 95 % interval).

    Returns:
        ``[lower, upper]``, shape ``(2,)``.
    """
    return chi2_interval(n_runs * n_dof, n_runs, alpha)


def nees_monte_carlo(errs: ArrayLike, Ps: ArrayLike, active: ArrayLike | None = None) -> F64:
    """Run-averaged NEES per step ``mean_r eps_{r,k}`` (P-44).

    Args:
        errs: errors ``(R, K, n)``;  Ps: covariances ``(R, K, n, n)``;  active: see :func:`nees`.

    Returns:
        Shape ``(K,)``.
    """
    return np.asarray(nees(errs, Ps, active).mean(axis=0))


def fraction_within(values: ArrayLike, bounds: ArrayLike) -> float:
    """Fraction of the finite ``values`` inside ``[bounds[..., 0], bounds[..., 1]]`` (inclusive).

    ``bounds`` is ``(2,)`` or broadcasts against ``values`` with a trailing axis of 2.
    Non-finite values are ignored; ``nan`` if there are none.
    """
    v = np.asarray(values, dtype=np.float64)
    b = np.asarray(bounds, dtype=np.float64)
    lo, hi = b[..., 0], b[..., 1]
    ok = np.isfinite(v)
    v, lo, hi, ok = np.broadcast_arrays(v, lo, hi, ok)
    if not np.any(ok):
        return float("nan")
    inside = (v >= lo) & (v <= hi)
    return float(np.count_nonzero(inside & ok) / np.count_nonzero(ok))


# ----------------------------------------------------------------------------- result types


@dataclass
class ChiSquareTest:
    """A time-averaged chi-square test: ``statistic`` (a mean) against ``[lower, upper]``.

    Attributes:
        statistic: the averaged quantity (e.g. mean NIS).
        lower, upper: the two-sided ``1 - alpha`` acceptance interval of that mean.
        dof: total degrees of freedom of the summed statistic.
        n: number of samples averaged.
        alpha: significance level.
        expected: mean under the hypothesis (``dof / n``).
    """

    statistic: float
    lower: float
    upper: float
    dof: int
    n: int
    alpha: float

    @property
    def expected(self) -> float:
        return self.dof / self.n

    @property
    def inside(self) -> bool:
        """Verdict: the statistic lies inside the acceptance interval."""
        return bool(self.lower <= self.statistic <= self.upper)

    def to_dict(self) -> dict[str, Any]:
        return {
            "statistic": float(self.statistic),
            "lower": float(self.lower),
            "upper": float(self.upper),
            "expected": float(self.expected),
            "dof": int(self.dof),
            "n": int(self.n),
            "alpha": float(self.alpha),
            "inside": self.inside,
        }


@dataclass
class NEESSummary:
    """Run-averaged NEES per step against its acceptance interval.

    Attributes:
        mean_nees: ``(K,)`` run-averaged NEES.
        bounds: ``(2,)`` from :func:`nees_bounds`.
        n_runs, n_dof, alpha: as in :func:`nees_bounds`.
        fraction_within: share of the steps inside the bounds (ideally ``~1 - alpha``).
        min_fraction: verdict threshold on ``fraction_within``.
    """

    mean_nees: F64
    bounds: F64
    n_runs: int
    n_dof: int
    alpha: float
    fraction_within: float
    min_fraction: float

    @property
    def inside(self) -> bool:
        """Verdict: at least ``min_fraction`` of the steps inside the bounds."""
        return bool(self.fraction_within >= self.min_fraction)

    def to_dict(self) -> dict[str, Any]:
        m = self.mean_nees[np.isfinite(self.mean_nees)]
        return {
            "n_runs": int(self.n_runs),
            "n_dof": int(self.n_dof),
            "alpha": float(self.alpha),
            "lower": float(self.bounds[0]),
            "upper": float(self.bounds[1]),
            "n_steps": int(self.mean_nees.size),
            "mean_of_mean_nees": float(m.mean()) if m.size else float("nan"),
            "median_of_mean_nees": float(np.median(m)) if m.size else float("nan"),
            "fraction_within": float(self.fraction_within),
            "min_fraction": float(self.min_fraction),
            "inside": self.inside,
        }


@dataclass
class WhitenessResult:
    """Autocorrelation ``rho_j`` of one innovation sequence at the given lags (P-46, 47).

    Attributes:
        lags: ``(L,)`` lags in samples.
        rho: ``(L,)`` statistics.
        bound: ``1.96 / sqrt(K)`` (for ``alpha = 0.05``; ``z_{1-alpha/2} / sqrt(K)`` in general).
        n_samples: ``K``;  nz: measurement dimension;  scale: ``"model"`` or ``"unit"``.
        fraction_inside: share of the lags with ``|rho_j| <= bound``.
        min_fraction: verdict threshold on ``fraction_inside``.
        portmanteau: Ljung-Box type ``Q = K (K + 2) sum_j r_j^2 / (K - j)`` of the
            unit-normalised autocorrelations ``r_j`` (``~ chi2(L)`` for white innovations).
        p_value: upper-tail probability of ``Q``.
    """

    lags: NDArray[np.int64]
    rho: F64
    bound: float
    n_samples: int
    nz: int
    scale: str
    fraction_inside: float
    min_fraction: float
    portmanteau: float
    p_value: float

    @property
    def inside(self) -> bool:
        """Verdict: at least ``min_fraction`` of the lags inside ``+-bound``."""
        return bool(self.fraction_inside >= self.min_fraction)

    def to_dict(self) -> dict[str, Any]:
        return {
            "lags": [int(v) for v in self.lags],
            "rho": [float(v) for v in self.rho],
            "bound": float(self.bound),
            "n_samples": int(self.n_samples),
            "nz": int(self.nz),
            "scale": self.scale,
            "fraction_inside": float(self.fraction_inside),
            "min_fraction": float(self.min_fraction),
            "portmanteau": float(self.portmanteau),
            "p_value": float(self.p_value),
            "inside": self.inside,
        }


# ----------------------------------------------------------------------------- NIS / NEES tests


def time_averaged_nis(
    nis_values: ArrayLike, dof: int | ArrayLike, alpha: float = 0.05
) -> ChiSquareTest:
    """Time-averaged NIS with its chi-square acceptance interval (P-45).

    ``mean = (1/K) sum_k nis_k``; ``sum_k nis_k ~ chi2(D)``, ``D = sum_k m_k``, so the
    interval of the mean is ``chi2.ppf([a/2, 1-a/2], D) / K``.  With a scalar ``dof = m``,
    ``D = K m``.  Samples whose value is not finite (e.g. the filter's ``step_nis`` is ``nan``
    at steps without a measurement) or whose ``dof`` is 0 are left out.

    Args:
        nis_values: ``(K,)``.
        dof: measurement dimension, scalar or per sample ``(K,)`` (mixed TAM/DSS steps).
        alpha: significance level.

    Returns:
        :class:`ChiSquareTest`.
    """
    v = np.asarray(nis_values, dtype=np.float64).ravel()
    d = np.broadcast_to(np.asarray(dof), v.shape).astype(np.int64)
    ok = np.isfinite(v) & (d > 0)
    v, d = v[ok], d[ok]
    if v.size == 0:
        raise ValueError("no finite NIS values")
    K = int(v.size)
    D = int(d.sum())
    lo, hi = chi2_interval(D, K, alpha)
    return ChiSquareTest(float(v.mean()), float(lo), float(hi), D, K, float(alpha))


def nees_summary(
    errs: ArrayLike,
    Ps: ArrayLike,
    alpha: float = 0.05,
    active: ArrayLike | None = None,
    min_fraction: float = 0.9,
) -> NEESSummary:
    """Monte Carlo NEES test: per-step run average, bounds and share of steps inside.

    Args:
        errs: ``(R, K, n)``;  Ps: ``(R, K, n, n)``;  active: see :func:`nees`.
        alpha: significance level of the per-step interval.
        min_fraction: verdict threshold (a consistent estimator has ``~1 - alpha`` of its
            steps inside; 0.9 leaves room for the correlation of the steps of one run).
    """
    e = np.asarray(errs, dtype=np.float64)
    if e.ndim != 3:
        raise ValueError("errs must be (R, K, n)")
    R = e.shape[0]
    n = e.shape[-1] if active is None else int(np.count_nonzero(np.asarray(active, bool)))
    m = nees_monte_carlo(e, Ps, active)
    b = nees_bounds(R, n, alpha)
    return NEESSummary(m, b, R, n, float(alpha), fraction_within(m, b), float(min_fraction))


# ----------------------------------------------------------------------------- whiteness


Scale = Literal["model", "unit"]


def _prepare_innovations(nu: ArrayLike, S: ArrayLike | None) -> F64:
    v = np.asarray(nu, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    if S is not None:
        Sm = np.asarray(S, dtype=np.float64)
        if Sm.ndim == 1:
            Sm = Sm[:, None, None]
        L = np.linalg.cholesky(Sm)
        v = np.linalg.solve(L, v[..., None])[..., 0]  # L^-1 nu: unit covariance
    keep = np.all(np.isfinite(v), axis=1)
    return np.asarray(v[keep])


def _lags(lags: int | Sequence[int] | ArrayLike) -> NDArray[np.int64]:
    arr = np.asarray(lags)
    if arr.ndim == 0:
        return np.arange(1, int(arr) + 1, dtype=np.int64)
    return arr.astype(np.int64)


def whiteness_bound(n_samples: int, alpha: float = 0.05) -> float:
    """Acceptance half-width ``z_{1-alpha/2} / sqrt(K)`` (``1.96 / sqrt(K)`` for 95 %)."""
    return float(stats.norm.ppf(1.0 - alpha / 2.0) / math.sqrt(n_samples))


def whiteness(
    nu: ArrayLike,
    lags: int | Sequence[int] | ArrayLike,
    S: ArrayLike | None = None,
    scale: Scale = "model",
) -> F64:
    """Time-averaged innovation autocorrelation ``rho_j`` (P-46; formula in the module docstring).

    Args:
        nu: innovations in sample order, ``(K, nz)`` or ``(K,)``; rows with a non-finite entry
            are dropped first (lags then count the remaining consecutive samples).
        lags: an int ``L`` (lags ``1..L``) or the lags themselves (each ``0 <= j < K``).
        S: optional innovation covariances ``(K, nz, nz)`` (or ``(K,)``) to whiten with first.
        scale: ``"model"``: factor ``1/sqrt(nz)`` of MODEL section 9; ``"unit"``: factor
            ``sqrt(nz)`` (standard deviation ``1/sqrt(K)`` under whiteness for every ``nz``).
            Without a factor the ratio is the lag-``j`` correlation coefficient (``a`` for an
            AR(1) process ``nu_{k+1} = a nu_k + w_k``), so ``"model"`` gives
            ``coefficient / sqrt(nz)`` and ``"unit"`` ``coefficient * sqrt(nz)``.

    Returns:
        ``rho``, shape ``(L,)``.
    """
    v = _prepare_innovations(nu, S)
    return _rho(v, _lags(lags), scale)


def _rho(v: F64, lags: NDArray[np.int64], scale: Scale) -> F64:
    K, nz = v.shape
    if np.any(lags < 0) or np.any(lags >= K):
        raise ValueError("lags must lie in [0, K)")
    sq = np.einsum("ki,ki->k", v, v)
    c = {"model": 1.0 / math.sqrt(nz), "unit": math.sqrt(nz)}[scale]
    out = np.empty(lags.size)
    for i, j in enumerate(lags):
        a, b = v[: K - j], v[j:]
        num = float(np.einsum("ki,ki->", a, b))
        den = math.sqrt(float(sq[: K - j].sum()) * float(sq[j:].sum()))
        out[i] = c * num / den if den > 0.0 else float("nan")
    return out


def whiteness_test(
    nu: ArrayLike,
    lags: int | Sequence[int] | ArrayLike = 20,
    S: ArrayLike | None = None,
    scale: Scale = "model",
    alpha: float = 0.05,
    min_fraction: float = 0.9,
) -> WhitenessResult:
    """Whiteness test (P-46, 47): ``rho_j`` against ``+-1.96/sqrt(K)`` plus a portmanteau.

    Arguments as :func:`whiteness`; ``min_fraction`` is the verdict threshold on the share of
    lags inside the bound (with ``alpha = 0.05`` about 95 % of the lags of a white sequence are
    inside for ``scale="unit"``, more for ``"model"`` when ``nz > 1``).
    """
    v = _prepare_innovations(nu, S)
    lg = _lags(lags)
    K, nz = v.shape
    rho = _rho(v, lg, scale)
    bound = whiteness_bound(K, alpha)
    unit = rho if scale == "unit" else rho * nz  # sqrt(nz) / (1/sqrt(nz)) = nz
    pos = lg[lg > 0]
    r_pos = unit[lg > 0]
    Q = float(K * (K + 2) * np.sum(r_pos**2 / (K - pos))) if pos.size else 0.0
    p = float(stats.chi2.sf(Q, pos.size)) if pos.size else 1.0
    frac = fraction_within(rho, np.array([-bound, bound]))
    return WhitenessResult(lg, rho, bound, K, nz, scale, frac, float(min_fraction), Q, p)


# ----------------------------------------------------------------------------- report


@dataclass
class ConsistencyReport:
    """Verdicts of a set of consistency tests (MODEL section 9).

    Attributes:
        nis: per sensor (e.g. ``"tam"``, ``"dss"``, ``"step"``) time-averaged NIS test.
        whiteness: per sensor whiteness test.
        nees: per label (e.g. ``"filter"``, ``"smoother"``, ``"attitude"``) Monte Carlo NEES.
    """

    nis: dict[str, ChiSquareTest] = field(default_factory=dict)
    whiteness: dict[str, WhitenessResult] = field(default_factory=dict)
    nees: dict[str, NEESSummary] = field(default_factory=dict)

    @property
    def verdicts(self) -> dict[str, bool]:
        """``{"nis/tam": True, "whiteness/dss": False, ...}``: inside (True) or outside."""
        out: dict[str, bool] = {}
        for kind, tests in (("nis", self.nis), ("whiteness", self.whiteness), ("nees", self.nees)):
            for name, t in tests.items():
                out[f"{kind}/{name}"] = t.inside
        return out

    @property
    def passed(self) -> bool:
        """All tests inside their bounds."""
        return all(self.verdicts.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly nested dict (plain floats, ints, bools, lists)."""
        return {
            "passed": self.passed,
            "verdicts": self.verdicts,
            "nis": {k: v.to_dict() for k, v in self.nis.items()},
            "whiteness": {k: v.to_dict() for k, v in self.whiteness.items()},
            "nees": {k: v.to_dict() for k, v in self.nees.items()},
        }


def consistency_report(
    innovations: Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    nees_runs: Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    lags: int | Sequence[int] = 20,
    alpha: float = 0.05,
    whiteness_scale: Scale = "model",
    whiten: bool = False,
    nees_active: ArrayLike | None = None,
) -> ConsistencyReport:
    """Build a :class:`ConsistencyReport` from innovation records and Monte Carlo errors.

    Args:
        innovations: ``{sensor: (nu (K, m) or (K,), S (K, m, m) or (K,))}`` in sample order
            (e.g. the filter's ``tam_nu, tam_S`` and ``dss_nu, dss_S`` of the used readings).
            Each gets a time-averaged NIS test (``dof = m``) and a whiteness test.
        nees_runs: ``{label: (errs (R, K, n), Ps (R, K, n, n))}`` for NEES tests.
        lags: whiteness lags (int ``L`` -> ``1..L``), clipped to ``K - 1``.
        alpha: significance level of every test.
        whiteness_scale: see :func:`whiteness`.
        whiten: whiten the innovations with ``S`` before the whiteness test.
        nees_active: state mask for the NEES tests.
    """
    rep = ConsistencyReport()
    for name, (nu, S) in (innovations or {}).items():
        nu_a = np.asarray(nu, dtype=np.float64)
        m = 1 if nu_a.ndim == 1 else nu_a.shape[1]
        rep.nis[name] = time_averaged_nis(nis(nu_a, S), m, alpha)
        lg = _lags(lags)
        K = int(np.count_nonzero(np.all(np.isfinite(nu_a.reshape(nu_a.shape[0], -1)), axis=1)))
        lg = lg[lg < K]
        rep.whiteness[name] = whiteness_test(
            nu_a, lg, S if whiten else None, whiteness_scale, alpha
        )
    for label, (errs, Ps) in (nees_runs or {}).items():
        rep.nees[label] = nees_summary(errs, Ps, alpha, nees_active)
    return rep
