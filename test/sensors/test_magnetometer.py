"""TAM model (MODEL.md §2.2) and its Jacobian (§5) against finite differences."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from rocket_ads.attitude import attitude_matrix, quat_product, small_angle_quat
from rocket_ads.estimation.state import BETA, DA, MG, MM, MS, N_STATE, B
from rocket_ads.sensors.magnetometer import (
    gamma_m,
    model_bias,
    output_bias,
    sm_matrix,
    tam_jacobian,
    tam_jacobian_output,
    tam_predict,
    tam_predict_jac_1,
    tam_predict_output,
)

RNG = np.random.default_rng(7)


def _sm_by_name(rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy):
    return np.array([[1 + lmx, rxy, rxz], [ryx, 1 + lmy, ryz], [rzx, rzy, 1 + lmz]])


def _random_state(n):
    q = Rotation.random(n, random_state=RNG.integers(1 << 31)).as_quat()
    B_eci = RNG.normal(scale=3e4, size=(n, 3))
    m_m = RNG.normal(scale=0.02, size=(n, 9))
    b = RNG.normal(scale=200.0, size=(n, 3))
    return q, B_eci, m_m, b


def test_sm_layout_and_gamma_m_identity():
    m = RNG.normal(size=(6, 9))
    v = RNG.normal(size=(6, 3))
    for mk, smk in zip(m, sm_matrix(m)):
        np.testing.assert_array_equal(smk, _sm_by_name(*mk))
    lhs = np.einsum("kij,kj->ki", sm_matrix(m) - np.eye(3), v)
    rhs = np.einsum("kij,kj->ki", gamma_m(v), m)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-13, atol=1e-13)


def test_predict_uses_body_field_from_scipy_convention():
    q, B_eci, m_m, b = _random_state(5)
    # SciPy's rotation of q is body -> ECI, so the body field is its inverse applied
    u = Rotation.from_quat(q).inv().apply(B_eci)
    expect = np.array([_sm_by_name(*mk) @ (uk + bk) for mk, uk, bk in zip(m_m, u, b)])
    np.testing.assert_allclose(tam_predict(q, B_eci, m_m, b), expect, rtol=1e-12)


def _fd_jacobian(predict, q_hat, B_eci, m_m, bias):
    """Central differences of ``predict(q, B, m_m, bias)`` in the 29-state error."""
    step = np.full(N_STATE, 1e-6)
    step[B] = 1e-2
    H_fd = np.zeros((3, N_STATE))
    for j in range(N_STATE):
        hs = []
        for sgn in (1.0, -1.0):
            d = np.zeros(N_STATE)
            d[j] = sgn * step[j]
            q = quat_product(small_angle_quat(d[DA]), q_hat)
            hs.append(predict(q, B_eci, m_m + d[MM], bias + d[B]))
        H_fd[:, j] = (hs[0] - hs[1]) / (2 * step[j])
    return H_fd


def test_jacobian_matches_central_differences():
    q, B_eci, m_m, b = _random_state(6)
    H = tam_jacobian(q, B_eci, m_m, b)
    assert H.shape == (6, 3, N_STATE)
    for k in range(6):
        H_fd = _fd_jacobian(tam_predict, q[k], B_eci[k], m_m[k], b[k])
        scale = np.abs(H_fd).max()
        np.testing.assert_allclose(H[k], H_fd, rtol=1e-6, atol=1e-7 * scale)
        # columns of states the TAM does not see are exactly zero
        for sl in (BETA, MG, MS):
            assert np.all(H[k][:, sl] == 0.0)


def test_jacobian_broadcasts():
    q, B_eci, m_m, b = _random_state(4)
    H = tam_jacobian(q, B_eci[0], m_m[0], b[0])
    assert H.shape == (4, 3, N_STATE)
    np.testing.assert_allclose(H[2], tam_jacobian(q[2], B_eci[0], m_m[0], b[0]))


def test_output_form_is_the_same_model_and_its_jacobian_matches_central_differences():
    """The filter's coordinates c = Sm b: same reading, rows Sm [u x], Gamma_m(u), I3."""
    q, B_eci, m_m, b = _random_state(6)
    c = output_bias(m_m, b)
    np.testing.assert_allclose(c, np.einsum("kij,kj->ki", sm_matrix(m_m), b), rtol=1e-14)
    np.testing.assert_allclose(model_bias(m_m, c), b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(
        tam_predict_output(q, B_eci, m_m, c), tam_predict(q, B_eci, m_m, b), rtol=1e-13
    )
    H = tam_jacobian_output(q, B_eci, m_m, c)
    for k in range(6):
        H_fd = _fd_jacobian(tam_predict_output, q[k], B_eci[k], m_m[k], c[k])
        scale = np.abs(H_fd).max()
        np.testing.assert_allclose(H[k], H_fd, rtol=1e-6, atol=1e-7 * scale)
        np.testing.assert_array_equal(H[k][:, B], np.eye(3))
        # differs from MODEL.md's rows in the m_m and bias columns (unless b = 0)
        Hb = tam_jacobian(q[k], B_eci[k], m_m[k], b[k])
        np.testing.assert_allclose(H[k][:, DA], Hb[:, DA], rtol=1e-13)
        assert np.abs(H[k][:, MM] - Hb[:, MM]).max() > 1.0


def test_njit_kernel_equals_vectorised():
    """The filter's numba kernel is the output-axes form (bias slot = c = Sm b)."""
    q, B_eci, m_m, b = _random_state(8)
    c = output_bias(m_m, b)
    for k in range(8):
        H_out = np.full((3, N_STATE), np.nan)
        h = tam_predict_jac_1(attitude_matrix(q[k]), B_eci[k], m_m[k], c[k], H_out)
        np.testing.assert_allclose(h, tam_predict(q[k], B_eci[k], m_m[k], b[k]), rtol=1e-13)
        np.testing.assert_allclose(
            H_out, tam_jacobian_output(q[k], B_eci[k], m_m[k], c[k]), rtol=1e-13, atol=1e-9
        )
    # writes into a view of a larger measurement matrix
    Hbig = np.full((4, N_STATE), np.nan)
    tam_predict_jac_1(attitude_matrix(q[0]), B_eci[0], m_m[0], c[0], Hbig[1:4])
    assert np.all(np.isnan(Hbig[0]))
    np.testing.assert_allclose(
        Hbig[1:4], tam_jacobian_output(q[0], B_eci[0], m_m[0], c[0]), rtol=1e-13, atol=1e-9
    )
