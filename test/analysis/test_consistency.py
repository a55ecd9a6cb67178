"""NEES / NIS / whiteness statistics (MODEL.md section 9) on synthetic Gaussian data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from rocket_ads.analysis.consistency import (
    ConsistencyReport,
    consistency_report,
    fraction_within,
    nees,
    nees_bounds,
    nees_monte_carlo,
    nees_summary,
    nis,
    state_error,
    time_averaged_nis,
    whiteness,
    whiteness_bound,
    whiteness_test,
)
from rocket_ads.attitude import quat_product, small_angle_quat


def _random_spd(rng: np.random.Generator, K: int, n: int, spread: float = 3.0) -> np.ndarray:
    """``(K, n, n)`` SPD matrices with very different scales per state (like rad vs nT)."""
    A = rng.normal(size=(K, n, n))
    C = A @ np.swapaxes(A, 1, 2) / n + 0.1 * np.eye(n)
    s = 10.0 ** rng.uniform(-spread, spread, size=n)
    return C * s[None, :, None] * s[None, None, :]


def _draw(rng: np.random.Generator, P: np.ndarray, lead: tuple[int, ...] = ()) -> np.ndarray:
    L = np.linalg.cholesky(P)
    z = rng.normal(size=lead + P.shape[:-1])
    return np.einsum("...ij,...j->...i", L, z)


# ----------------------------------------------------------------------------- NEES / NIS values


def test_nees_matches_direct_solve() -> None:
    rng = np.random.default_rng(0)
    P = _random_spd(rng, 50, 7)
    e = _draw(rng, P)
    ref = np.array([ek @ np.linalg.solve(Pk, ek) for ek, Pk in zip(e, P)])
    np.testing.assert_allclose(nees(e, P), ref, rtol=1e-9)
    # leading axes (R, K, n)
    np.testing.assert_allclose(
        nees(e.reshape(5, 10, 7), P.reshape(5, 10, 7, 7)).ravel(), ref, rtol=1e-9
    )


def test_nees_active_mask_and_errors() -> None:
    rng = np.random.default_rng(1)
    P = _random_spd(rng, 20, 4, spread=0.5)
    e = _draw(rng, P)
    Pz = np.zeros((20, 6, 6))
    Pz[:, 1:5, 1:5] = P  # states 0 and 5 inactive (zero covariance)
    ez = np.zeros((20, 6))
    ez[:, 1:5] = e
    act = np.array([False, True, True, True, True, False])
    np.testing.assert_allclose(nees(ez, Pz, active=act), nees(e, P), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        nees(ez, Pz)
    bad = P.copy()
    bad[0, 0, 1] = bad[0, 1, 0] = 2.0 * np.sqrt(bad[0, 0, 0] * bad[0, 1, 1])  # indefinite
    with pytest.raises(np.linalg.LinAlgError):
        nees(e, bad)


def test_nis_vector_and_scalar() -> None:
    rng = np.random.default_rng(2)
    S = _random_spd(rng, 30, 3, spread=1.0)
    nu = _draw(rng, S)
    ref = np.einsum("ki,ki->k", nu, np.linalg.solve(S, nu[..., None])[..., 0])
    np.testing.assert_allclose(nis(nu, S), ref, rtol=1e-10)
    s1 = rng.uniform(1.0, 4.0, 30)
    x = rng.normal(size=30) * np.sqrt(s1)
    np.testing.assert_allclose(nis(x, s1), x**2 / s1)
    np.testing.assert_allclose(nis(x[:, None], s1[:, None, None]), x**2 / s1)


# ----------------------------------------------------------------------------- bounds


@pytest.mark.parametrize(("R", "n", "alpha"), [(50, 29, 0.05), (1, 3, 0.05), (20, 6, 0.01)])
def test_nees_bounds_are_chi2_quantiles(R: int, n: int, alpha: float) -> None:
    lo, hi = nees_bounds(R, n, alpha)
    assert lo == pytest.approx(stats.chi2(df=R * n).ppf(alpha / 2) / R, rel=1e-12)
    assert hi == pytest.approx(stats.chi2(df=R * n).isf(alpha / 2) / R, rel=1e-12)
    # the interval covers 1 - alpha of R * mean ~ chi2(R n) / R
    x = stats.chi2(df=R * n).rvs(size=20000, random_state=np.random.default_rng(3)) / R
    assert fraction_within(x, [lo, hi]) == pytest.approx(1 - alpha, abs=0.01)


def test_fraction_within() -> None:
    v = np.array([0.5, 1.0, 2.0, 3.0, np.nan, 10.0])
    assert fraction_within(v, [1.0, 3.0]) == pytest.approx(3 / 5)
    per = np.array([[0, 1], [0, 1], [0, 1], [0, 1], [0, 1], [9, 11]])
    assert fraction_within(v, per) == pytest.approx(3 / 5)  # 0.5, 1.0 (inclusive), 10.0
    assert np.isnan(fraction_within([np.nan], [0, 1]))


def test_time_averaged_nis_bounds_mixed_dof() -> None:
    dof = np.array([4, 3, 3, 1, 4, 1, 3])
    v = np.array([4.0, 3.0, 2.0, 1.0, 5.0, 0.5, np.nan])
    t = time_averaged_nis(v, dof)
    D = 4 + 3 + 3 + 1 + 4 + 1  # the nan sample is left out
    assert t.n == 6 and t.dof == D
    assert t.lower == pytest.approx(stats.chi2.ppf(0.025, D) / 6, rel=1e-12)
    assert t.upper == pytest.approx(stats.chi2.ppf(0.975, D) / 6, rel=1e-12)
    assert t.statistic == pytest.approx(np.mean(v[:6]))
    assert t.expected == pytest.approx(D / 6)


# ----------------------------------------------------------------------------- synthetic tests


def test_monte_carlo_nees_consistent_and_misscaled() -> None:
    rng = np.random.default_rng(4)
    R, K, n = 40, 150, 6
    P = _random_spd(rng, K, n)  # known covariance per step (shared by the runs)
    Ps = np.broadcast_to(P, (R, K, n, n))
    errs = _draw(rng, P, (R,))
    m = nees_monte_carlo(errs, Ps)
    assert m.shape == (K,)
    b = nees_bounds(R, n)
    frac = fraction_within(m, b)
    assert 0.88 <= frac <= 1.0
    assert nees_summary(errs, Ps).inside
    # covariance claimed twice too large / too small: essentially every step outside
    assert fraction_within(nees_monte_carlo(errs, 2.0 * Ps), b) < 0.05
    assert fraction_within(nees_monte_carlo(errs, 0.5 * Ps), b) < 0.05
    assert not nees_summary(errs, 0.5 * Ps).inside


def test_time_averaged_nis_synthetic() -> None:
    rng = np.random.default_rng(5)
    K, m = 2000, 3
    S = _random_spd(rng, K, m, spread=1.0)
    nu = _draw(rng, S)
    assert time_averaged_nis(nis(nu, S), m).inside
    assert not time_averaged_nis(nis(nu, 1.5 * S), m).inside
    assert not time_averaged_nis(nis(nu, S / 1.5), m).inside


def test_time_averaged_nis_coverage() -> None:
    """The interval of the mean holds ~95 % of replications (mixed 1- and 3-dof samples)."""
    rng = np.random.default_rng(6)
    dof = np.where(np.arange(40) % 4 == 0, 1, 3)
    inside = []
    for _ in range(1000):
        v = stats.chi2.rvs(dof, random_state=rng)
        inside.append(time_averaged_nis(v, dof).inside)
    assert np.mean(inside) == pytest.approx(0.95, abs=0.02)


# ----------------------------------------------------------------------------- whiteness


def _ar1(rng: np.random.Generator, K: int, nz: int, a: float) -> np.ndarray:
    x = np.zeros((K, nz))
    e = rng.normal(size=(K, nz))
    for k in range(1, K):
        x[k] = a * x[k - 1] + e[k]
    return x


def test_whiteness_formula_scalar_oracle() -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(size=300)
    K = x.size
    for j in (1, 2, 5, 17):
        num = sum(x[k] * x[k + j] for k in range(K - j))
        a = sum(x[k] ** 2 for k in range(K - j))
        b = sum(x[k + j] ** 2 for k in range(K - j))
        den = np.sqrt(a * b)
        for scale in ("model", "unit"):
            assert whiteness(x, [j], scale=scale)[0] == pytest.approx(num / den, rel=1e-12)
    assert whiteness(x, [0])[0] == pytest.approx(1.0)


def test_whiteness_vector_factor() -> None:
    rng = np.random.default_rng(8)
    nu = rng.normal(size=(400, 3))
    raw = np.array(
        [
            np.sum(nu[:-j] * nu[j:]) / np.sqrt(np.sum(nu[:-j] ** 2) * np.sum(nu[j:] ** 2))
            for j in (1, 3)
        ]
    )
    np.testing.assert_allclose(whiteness(nu, [1, 3]), raw / np.sqrt(3), rtol=1e-12)  # MODEL
    np.testing.assert_allclose(whiteness(nu, [1, 3], scale="unit"), raw * np.sqrt(3), rtol=1e-12)


def test_whiteness_null_spread() -> None:
    """Under whiteness ``scale='unit'`` has std 1/sqrt(K); MODEL's factor gives 1/(nz sqrt K)."""
    rng = np.random.default_rng(9)
    K, nz = 400, 3
    r_unit, r_model = [], []
    for _ in range(300):
        w = rng.normal(size=(K, nz))
        r_unit.append(whiteness(w, [1, 2], scale="unit"))
        r_model.append(whiteness(w, [1, 2], scale="model"))
    assert np.std(r_unit) == pytest.approx(1 / np.sqrt(K), rel=0.1)
    assert np.std(r_model) == pytest.approx(1 / (nz * np.sqrt(K)), rel=0.1)


@pytest.mark.parametrize("nz", [1, 3])
def test_whiteness_accepts_white_rejects_ar1(nz: int) -> None:
    rng = np.random.default_rng(10 + nz)
    K = 2000
    white = rng.normal(size=(K, nz)) * np.linspace(1.0, 3.0, nz)
    for scale in ("model", "unit"):
        t = whiteness_test(white, 20, scale=scale)  # type: ignore[arg-type]
        assert t.bound == pytest.approx(1.96 / np.sqrt(K), rel=1e-3)
        assert t.inside, (scale, t.rho)
        assert t.p_value > 0.01
    ar = _ar1(rng, K, nz, 0.5)
    for scale in ("model", "unit"):
        t = whiteness_test(ar, 20, scale=scale)  # type: ignore[arg-type]
        assert abs(t.rho[0]) > 3 * t.bound
        assert not t.inside
        assert t.p_value < 1e-6
    # lag-1 correlation coefficient of the AR(1) is 0.5: times sqrt(nz) resp. / sqrt(nz)
    assert whiteness(ar, [1], scale="unit")[0] == pytest.approx(0.5 * np.sqrt(nz), abs=0.05)
    assert whiteness(ar, [1], scale="model")[0] == pytest.approx(0.5 / np.sqrt(nz), abs=0.05)


def test_whiteness_whitening_with_S_and_nan_rows() -> None:
    rng = np.random.default_rng(12)
    K = 3000
    sig = np.exp(rng.uniform(-3, 3, K))  # wildly varying innovation variance
    x = rng.normal(size=K)
    nu = x * sig
    t = whiteness_test(nu, 10, S=sig**2, scale="unit")
    np.testing.assert_allclose(t.rho, whiteness(x, 10, scale="unit"), atol=1e-12)
    assert t.inside
    nu3 = np.stack([x, 2 * x + rng.normal(size=K), rng.normal(size=K)], 1)  # correlated axes
    C = np.array([[1.0, 2.0, 0.0], [2.0, 5.0, 0.0], [0.0, 0.0, 1.0]])
    w3 = np.linalg.solve(np.linalg.cholesky(C), nu3.T).T
    np.testing.assert_allclose(
        whiteness(nu3, [1, 4], S=np.broadcast_to(C, (K, 3, 3))), whiteness(w3, [1, 4]), atol=1e-12
    )
    # a row with nan is dropped, later samples shift by one
    nun = np.insert(x, 5, np.nan)
    np.testing.assert_allclose(whiteness(nun, 5), whiteness(x, 5), atol=1e-15)
    assert whiteness_bound(400) == pytest.approx(stats.norm.ppf(0.975) / 20)


# ----------------------------------------------------------------------------- report, errors


def test_report_verdicts_and_dict() -> None:
    rng = np.random.default_rng(13)
    K = 1500
    S3 = _random_spd(rng, K, 3, spread=1.0)
    tam_nu = _draw(rng, S3)
    dss_S = rng.uniform(1.0, 3.0, K)
    dss_nu = rng.normal(size=K) * np.sqrt(dss_S)
    R, Kn, n = 30, 60, 4
    P = _random_spd(rng, Kn, n, spread=0.5)
    errs = _draw(rng, P, (R,))
    rep = consistency_report(
        {"tam": (tam_nu, S3), "dss": (dss_nu, dss_S)},
        {"filter": (errs, np.broadcast_to(P, (R, Kn, n, n)))},
        lags=15,
    )
    assert isinstance(rep, ConsistencyReport)
    assert rep.verdicts == {
        "nis/tam": True,
        "nis/dss": True,
        "whiteness/tam": True,
        "whiteness/dss": True,
        "nees/filter": True,
    }
    assert rep.passed
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["nis"]["tam"]["dof"] == 3 * K and d["nis"]["dss"]["dof"] == K
    assert len(d["whiteness"]["dss"]["rho"]) == 15
    assert d["nees"]["filter"]["n_runs"] == R
    # an inconsistent (over-confident) sensor flips its verdicts
    bad = consistency_report({"tam": (tam_nu, 0.3 * S3), "dss": (_ar1(rng, K, 1, 0.6), dss_S)})
    assert not bad.verdicts["nis/tam"]
    assert not bad.verdicts["whiteness/dss"]
    assert not bad.passed


def test_state_error_recovers_small_angle() -> None:
    rng = np.random.default_rng(14)
    q_est = rng.normal(size=(10, 4))
    q_est /= np.linalg.norm(q_est, axis=1, keepdims=True)
    da = rng.normal(size=(10, 3)) * 0.01
    q_true = quat_product(small_angle_quat(da), q_est)  # q_true = dq(da) (x) q_est
    c_est = rng.normal(size=(10, 26))
    dc = rng.normal(size=26)
    e = state_error(q_true, c_est + dc, q_est, c_est)
    assert e.shape == (10, 29)
    np.testing.assert_allclose(e[:, :3], da, atol=1e-12)
    np.testing.assert_allclose(e[:, 3:], np.broadcast_to(dc, (10, 26)), atol=1e-12)
