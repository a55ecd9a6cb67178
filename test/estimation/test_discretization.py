"""Structured closed-form discretisation vs the dense Van Loan oracle (MODEL.md section 4)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import quad

from rocket_ads.estimation import discretization as D
from rocket_ads.estimation.state import N_STATE

RNG = np.random.default_rng(20260101)


def _qc(rng: np.random.Generator) -> np.ndarray:
    """Spectral densities with the project's magnitudes (rad, rad/s, nT, px)."""
    qc = np.empty(N_STATE)
    qc[0:3] = (np.radians([1.4, 0.3, 0.3]) * rng.uniform(0.5, 2.0, 3)) ** 2
    qc[3:6] = rng.uniform(1e-9, 1e-6, 3) ** 2
    qc[6:12] = rng.uniform(1e-6, 1e-3, 6) ** 2
    qc[12:21] = rng.uniform(1e-8, 1e-6, 9) ** 2
    qc[21:24] = rng.uniform(1.0, 10.0, 3) ** 2
    qc[24:29] = rng.uniform(1e-6, 1e-3, 5) ** 2
    return qc


def _rel_block_err(A: np.ndarray, B: np.ndarray) -> float:
    """Largest error of each block (attitude / calibration split) relative to its own size."""
    worst = 0.0
    for rs in (slice(0, 3), slice(3, None)):
        for cs in (slice(0, 3), slice(3, None)):
            a, b = A[rs, cs], B[rs, cs]
            scale = np.abs(b).max()
            if scale == 0.0:
                assert np.abs(a).max() == 0.0
                continue
            worst = max(worst, float(np.abs(a - b).max() / scale))
    return worst


def _cases() -> list[tuple[np.ndarray, np.ndarray, float]]:
    cases = []
    # imef spin: 6 rev/s at 200 Hz (10.8 deg per step) with 2 deg/s coning and gyro errors
    w = np.array([2 * np.pi * 6.0, np.radians(2.0), np.radians(-1.0)])
    cases.append((w, w * 1.01 + 0.01, 0.005))
    # exactly zero and tiny rates
    cases.append((np.zeros(3), np.array([1e-3, -2e-3, 5e-4]), 0.005))
    cases.append((np.array([1e-10, -3e-11, 2e-10]), np.array([1e-10, 0.0, 0.0]), 0.005))
    for _ in range(40):
        mag = 10.0 ** RNG.uniform(-8, 1.8)
        d = RNG.normal(size=3)
        w = d / np.linalg.norm(d) * mag
        cases.append((w, w + RNG.normal(size=3) * 0.05, float(RNG.choice([0.005, 0.05, 0.1]))))
    # large steps: the closed-form branch (x >= 1) up to ~3.5 rad
    for x in (0.999, 1.0, 1.001, 1.7, 3.5):
        d = RNG.normal(size=3)
        w = d / np.linalg.norm(d) * x / 0.05
        cases.append((w, w * 0.99, 0.05))
    return cases


@pytest.mark.parametrize("case", range(len(_cases())))
def test_structured_matches_van_loan(case: int) -> None:
    w_hat, w_meas, dt = _cases()[case]
    qc = _qc(np.random.default_rng(case))
    Phi_ref, Q_ref = D.van_loan(D.process_matrix(w_hat, w_meas), qc, dt)
    pt, qt, qd = D.discretize(w_hat, w_meas, dt, qc)
    Phi, Q = D.assemble(pt, qt, qd)
    assert _rel_block_err(Phi, Phi_ref) < 1e-9
    assert _rel_block_err(Q, Q_ref) < 1e-9
    # the numba per-step kernel gives the same numbers
    a, b, c = np.empty((3, N_STATE)), np.empty((3, N_STATE)), np.empty(N_STATE - 3)
    D.discretize_1(w_hat, w_meas, dt, qc, a, b, c)
    np.testing.assert_allclose(a, pt, rtol=1e-12, atol=1e-15 * np.abs(pt).max())
    np.testing.assert_allclose(b, qt, rtol=1e-11, atol=1e-13 * np.abs(qt).max())
    np.testing.assert_allclose(c, qd, rtol=1e-14)


def test_van_loan_oracle_itself() -> None:
    """Van Loan's Phi is expm(F dT) and Q solves the integral by quadrature (an oracle check)."""
    w_hat = np.array([3.0, -0.4, 0.2])
    w_meas = np.array([3.1, -0.3, 0.25])
    qc = _qc(np.random.default_rng(5))
    dt = 0.1
    F = D.process_matrix(w_hat, w_meas)
    Phi, Q = D.van_loan(F, qc, dt)
    np.testing.assert_allclose(Phi, scipy.linalg.expm(F * dt), atol=1e-13)
    # Q = int_0^dT expm(F s) Qc expm(F s)^T ds by Gauss-Legendre quadrature
    xs, ws = np.polynomial.legendre.leggauss(30)
    s = 0.5 * dt * (xs + 1.0)
    Qq = sum(
        0.5 * dt * wi * scipy.linalg.expm(F * si) @ np.diag(qc) @ scipy.linalg.expm(F * si).T
        for si, wi in zip(s, ws)
    )
    assert _rel_block_err(Q, Qq) < 1e-10


def _quad(f: object) -> float:
    return float(quad(f, 0, 1, epsabs=0, epsrel=1e-13, limit=200)[0])  # type: ignore[arg-type]


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
def test_scalar_integrals_against_quadrature() -> None:
    pairs = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    for x in (0.3, 0.99, 1.01, 2.5, 6.0):

        def a(i: int, t: float, x: float = x) -> float:
            return [1.0, -np.sin(x * t) / x, (1.0 - np.cos(x * t)) / x**2][i]

        def b(i: int, t: float, x: float = x) -> float:
            return [t, -(1.0 - np.cos(x * t)) / x**2, (x * t - np.sin(x * t)) / x**3][i]

        ref = [_quad(lambda t, i=i, j=j: a(i, t) * a(j, t)) for i, j in pairs]
        ref += [_quad(lambda t, i=i, j=j: b(i, t) * b(j, t)) for i, j in pairs]
        ref += [_quad(lambda t, i=i: b(i, t)) for i in range(3)]
        ref += [a(1, 1.0), a(2, 1.0), b(1, 1.0), b(2, 1.0)]
        got = D.scalar_integrals(x)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=0)


def test_series_and_closed_form_agree_across_the_switch() -> None:
    for x in (0.6, 0.9, 1.0, 1.2):
        series = np.zeros(D.N_FUN)
        for m in range(D.N_SERIES - 1, -1, -1):
            series = series * x * x + D._SERIES[:, m]
        closed = D._closed_form(x)
        np.testing.assert_allclose(series, closed, rtol=1e-11)


def test_zero_rate_limits() -> None:
    """|w| = 0: R = I, J = dT I, Q_aa = Qa dT + M dT^3/3, Q_ac = -dT^2/2 ... (hand oracle)."""
    qc = _qc(np.random.default_rng(9))
    dt = 0.02
    w_meas = np.array([0.5, -0.2, 0.1])
    pt, qt, qd = D.discretize(np.zeros(3), w_meas, dt, qc)
    np.testing.assert_allclose(pt[:, 0:3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(pt[:, 3:6], -dt * np.eye(3), atol=1e-17)
    C = np.zeros((3, 26))
    C[:, 0:3] = -np.eye(3)
    C[0, 4], C[0, 5], C[0, 6] = w_meas[2], w_meas[1], w_meas[0]
    C[1, 3], C[1, 7] = w_meas[2], w_meas[1]
    C[2, 8] = w_meas[2]
    M = C @ np.diag(qc[3:]) @ C.T
    np.testing.assert_allclose(qt[:, 0:3], np.diag(qc[0:3]) * dt + M * dt**3 / 3, rtol=1e-12)
    np.testing.assert_allclose(qt[:, 3:], dt**2 / 2 * C @ np.diag(qc[3:]), rtol=1e-12, atol=0)
    np.testing.assert_allclose(qd, qc[3:] * dt)


def test_vectorised_leading_axes_and_psd() -> None:
    w = RNG.normal(size=(2, 4, 3)) * 20.0
    wm = w + RNG.normal(size=(2, 4, 3)) * 0.1
    dt = np.full((2, 4), 0.005)
    qc = _qc(RNG)
    pt, qt, qd = D.discretize(w, wm, dt, qc)
    assert pt.shape == (2, 4, 3, 29) and qt.shape == (2, 4, 3, 29) and qd.shape == (2, 4, 26)
    for i in range(2):
        for j in range(4):
            p1, q1, d1 = D.discretize(w[i, j], wm[i, j], 0.005, qc)
            np.testing.assert_allclose(pt[i, j], p1, rtol=1e-14, atol=1e-300)
            np.testing.assert_allclose(qt[i, j], q1, rtol=1e-14, atol=1e-300)
            Phi, Q = D.assemble(p1, q1, d1)
            assert np.allclose(Q, Q.T, rtol=0, atol=1e-14 * np.abs(Q).max())
            # PSD (scale to unit diagonal first: the entries span 1e-14 .. 1e2)
            d = np.sqrt(np.diag(Q))
            ev = np.linalg.eigvalsh(Q / np.outer(d, d))
            assert ev.min() > -1e-9
            assert np.allclose(Phi[3:, 3:], np.eye(26)) and np.all(Phi[3:, 0:3] == 0.0)
