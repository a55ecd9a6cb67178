"""The filter's TAM-bias coordinates (c = Sm b) and their conversion to MODEL.md's b."""

from __future__ import annotations

import numpy as np
import pytest

from rocket_ads.estimation.coordinates import (
    bias_coordinates,
    model_sigma,
    to_internal,
    to_model,
)
from rocket_ads.estimation.mekf import FilterConfig
from rocket_ads.estimation.state import CAL_B, CAL_MM, MM, N_CAL, N_STATE, B
from rocket_ads.sensors.magnetometer import model_bias, output_bias, sm_matrix

RNG = np.random.default_rng(11)


def _cal(n: int | None = None) -> np.ndarray:
    shape = (N_CAL,) if n is None else (n, N_CAL)
    cal = RNG.normal(scale=0.01, size=shape)
    cal[..., CAL_B] = RNG.normal(scale=300.0, size=shape[:-1] + (3,))
    return cal


def _spd(n: int | None = None) -> np.ndarray:
    lead = () if n is None else (n,)
    A = RNG.normal(size=lead + (N_STATE, N_STATE)) * np.r_[np.full(21, 0.01), np.full(3, 50.0),
                                                          np.full(5, 0.01)]  # fmt: skip
    return A @ np.swapaxes(A, -1, -2) + 1e-6 * np.eye(N_STATE)


def test_values_round_trip_and_match_the_sensor_model():
    cal = _cal(5)
    ci, _ = to_internal(cal)
    np.testing.assert_allclose(ci[:, CAL_B], output_bias(cal[:, CAL_MM], cal[:, CAL_B]))
    np.testing.assert_array_equal(np.delete(ci, CAL_B, axis=1), np.delete(cal, CAL_B, axis=1))
    back, _ = to_model(ci)
    np.testing.assert_allclose(back, cal, rtol=1e-12, atol=1e-9)
    # the input is not modified
    c2 = cal.copy()
    to_internal(cal)
    to_model(cal)
    np.testing.assert_array_equal(cal, c2)


def test_first_order_covariance_is_the_jacobian_of_the_exact_map():
    ci = to_internal(_cal())[0]
    P = _spd()
    # T = d(model)/d(internal) by central differences of b = Sm^-1 c
    T = np.eye(N_STATE)
    h = 1e-6
    for j in list(range(MM.start, MM.stop)) + list(range(B.start, B.stop)):
        d = np.zeros(N_CAL)
        d[j - 3] = h * (1e3 if j >= B.start else 1.0)
        bp = model_bias(ci[CAL_MM] + d[CAL_MM], ci[CAL_B] + d[CAL_B])
        bm = model_bias(ci[CAL_MM] - d[CAL_MM], ci[CAL_B] - d[CAL_B])
        T[B, j] = (bp - bm) / (2 * d[j - 3])
    _, Pm = to_model(ci, P, second_order=False)
    np.testing.assert_allclose(Pm, T @ P @ T.T, rtol=1e-7, atol=1e-9 * np.abs(P).max())
    # and to_internal inverts it
    _, Pi = to_internal(to_model(ci)[0], Pm)
    np.testing.assert_allclose(Pi, P, rtol=1e-9, atol=1e-12 * np.abs(P).max())


def test_second_order_term_makes_a_curved_posterior_consistent():
    """A posterior that pins the spin-mean of two TAM axes (U rzx + c_z, U ryx + c_y with the
    axial field U = 40000 nT, 1 nT) while the misalignments (2 deg) and the axial bias
    (300 nT) stay broad: the NEES of exact samples against the first-order covariance in b is
    far above its 12 degrees of freedom, and at 12 with the second-order term."""
    cal = np.zeros(N_CAL)
    cal[CAL_MM] = RNG.normal(scale=0.01, size=9)
    cal[CAL_B] = output_bias(cal[CAL_MM], [100.0, 130.0, 150.0])
    P = np.diag(np.r_[np.full(12, 1e-6), np.full(9, 0.035**2), np.full(3, 300.0**2),
                      np.full(5, 1e-6)])  # fmt: skip
    for mis, axis in ((19, 23), (18, 22)):  # rzx with c_z, ryx with c_y
        H = np.zeros(N_STATE)
        H[mis], H[axis] = 40000.0, 1.0
        K = P @ H / (H @ P @ H + 1.0)
        P = P - np.outer(K, H @ P)
    P = 0.5 * (P + P.T)
    n = 100_000
    d = RNG.standard_normal((n, N_STATE)) @ np.linalg.cholesky(P + 1e-18 * np.eye(N_STATE)).T
    x = np.r_[np.zeros(3), cal] + d
    b = model_bias(x[:, 12:21], x[:, 21:24])
    cm, P2 = to_model(cal, P)
    _, P1 = to_model(cal, P, second_order=False)
    assert P2 is not None and P1 is not None
    e = np.concatenate([d[:, 12:21], b - cm[CAL_B]], axis=1)
    sl = slice(12, 24)
    nees2 = np.einsum("ni,ni->n", e, np.linalg.solve(P2[sl, sl], e.T).T).mean()
    nees1 = np.einsum("ni,ni->n", e, np.linalg.solve(P1[sl, sl], e.T).T).mean()
    assert abs(nees2 - 12.0) < 0.3, nees2
    assert nees1 > 100.0, nees1
    # the term only touches the bias block
    np.testing.assert_array_equal(np.delete(P2, B, 0), np.delete(P1, B, 0))


def test_model_coordinates_identity_and_errors():
    cal, P = _cal(3), _spd(3)
    c, p = to_model(cal, P, coordinates="model")
    np.testing.assert_array_equal(c, cal)
    assert p is not None
    np.testing.assert_array_equal(p, P)
    with pytest.raises(ValueError, match="coordinates"):
        to_model(cal, coordinates="sensor")
    with pytest.raises(ValueError, match="26"):
        to_model(np.zeros(25))
    with pytest.raises(ValueError, match="leading shape"):
        to_model(cal, P[:2])
    assert bias_coordinates(object()) == "output"

    class Old:
        bias_coordinates = "model"

    assert bias_coordinates(Old()) == "model"


def test_model_sigma_in_chunks_equals_the_full_conversion():
    cal, P = _cal(7), _spd(7)
    rows = np.array([6, 0, 3, 3, 5])
    _, Pm = to_model(cal[rows], P[rows])
    assert Pm is not None
    expect = np.sqrt(np.diagonal(Pm, axis1=1, axis2=2))
    np.testing.assert_allclose(model_sigma(cal, P, rows, chunk=2), expect, rtol=1e-14)
    np.testing.assert_allclose(model_sigma(cal, P)[rows], expect, rtol=1e-14)


def test_filter_prior_is_converted():
    cal0 = np.zeros(N_CAL)
    cal0[CAL_MM] = 0.01
    cal0[CAL_B] = [100.0, -50.0, 20.0]
    cfg = FilterConfig(cal0=cal0)
    ci, Pi = cfg.internal_prior(None)
    np.testing.assert_allclose(ci[CAL_B], sm_matrix(cal0[CAL_MM]) @ cal0[CAL_B])
    _, Pm = to_model(ci, Pi, second_order=False)
    assert Pm is not None
    np.testing.assert_allclose(Pm, cfg.p0(None), rtol=1e-9, atol=1e-9)
    # the nominal prior (b0 = 0, m_m0 = 0) is the same in both coordinates
    c0, P0 = FilterConfig().internal_prior(None)
    np.testing.assert_array_equal(c0, FilterConfig().cal_init())
    np.testing.assert_allclose(P0, FilterConfig().p0(None), rtol=1e-15)
