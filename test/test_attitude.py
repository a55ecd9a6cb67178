"""Attitude algebra against MODEL.md section 1 identities, SciPy, and numerical integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from rocket_ads import attitude as att


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


def _rand_q(rng: np.random.Generator, n: int) -> np.ndarray:
    return att.normalize(rng.normal(size=(n, 4)))


def test_skew_is_cross_product(rng: np.random.Generator) -> None:
    a, b = rng.normal(size=(2, 50, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", att.skew(a), b), np.cross(a, b), atol=1e-14)


def test_attitude_matrix_is_xi_t_psi_and_orthonormal(rng: np.random.Generator) -> None:
    q = _rand_q(rng, 100)
    A = att.attitude_matrix(q)
    np.testing.assert_allclose(np.swapaxes(att.xi(q), -1, -2) @ att.psi(q), A, atol=1e-14)
    np.testing.assert_allclose(
        A @ np.swapaxes(A, -1, -2), np.broadcast_to(np.eye(3), A.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(A), 1.0, atol=1e-13)


def test_xi_psi_identities(rng: np.random.Generator) -> None:
    q = _rand_q(rng, 20)
    X, P = att.xi(q), att.psi(q)
    I3 = np.broadcast_to(np.eye(3), (20, 3, 3))
    np.testing.assert_allclose(np.swapaxes(X, -1, -2) @ X, I3, atol=1e-14)
    np.testing.assert_allclose(np.swapaxes(P, -1, -2) @ P, I3, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,ni->nj", X, q), 0.0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,ni->nj", P, q), 0.0, atol=1e-14)


def test_scipy_equivalence_matrix_is_transpose(rng: np.random.Generator) -> None:
    """``Rotation.from_quat(q).as_matrix() == A(q)^T`` (body -> ECI), MODEL.md section 1."""
    q = _rand_q(rng, 100)
    np.testing.assert_allclose(
        Rotation.from_quat(q).as_matrix(), np.swapaxes(att.attitude_matrix(q), -1, -2), atol=1e-14
    )
    np.testing.assert_allclose(att.to_rotation(q).as_matrix(), Rotation.from_quat(q).as_matrix())
    back = att.from_rotation(att.to_rotation(q))
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", back, q)), 1.0, atol=1e-14)


def test_product_composes_attitude_matrices(rng: np.random.Generator) -> None:
    qp, q = _rand_q(rng, 50), _rand_q(rng, 50)
    lhs = att.attitude_matrix(qp) @ att.attitude_matrix(q)
    np.testing.assert_allclose(att.attitude_matrix(att.quat_product(qp, q)), lhs, atol=1e-14)


def test_product_is_reversed_hamilton(rng: np.random.Generator) -> None:
    """The paper's ``q' (x) q`` is the Hamilton product ``q q'``: SciPy ``R(q) * R(q')``."""
    qp, q = _rand_q(rng, 50), _rand_q(rng, 50)
    hamilton = (Rotation.from_quat(q) * Rotation.from_quat(qp)).as_quat()
    ours = att.quat_product(qp, q)
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", hamilton, ours)), 1.0, atol=1e-13)
    # and it is *not* the Hamilton product in the written order
    wrong = (Rotation.from_quat(qp) * Rotation.from_quat(q)).as_quat()
    assert np.max(1 - np.abs(np.einsum("ni,ni->n", wrong, ours))) > 1e-3


def test_inverse_and_identity(rng: np.random.Generator) -> None:
    q = _rand_q(rng, 10)
    e = att.quat_product(q, att.quat_inverse(q))
    np.testing.assert_allclose(e, att.identity((10,)), atol=1e-14)


def test_omega_matches_product_with_rate_quaternion(rng: np.random.Generator) -> None:
    """``Omega(w) q = [w; 0] (x) q`` (the kinematics in product form)."""
    w, q = rng.normal(size=(30, 3)), _rand_q(rng, 30)
    wq = np.concatenate([w, np.zeros((30, 1))], axis=1)
    np.testing.assert_allclose(
        np.einsum("nij,nj->ni", att.omega(w), q), att.quat_product(wq, q), atol=1e-14
    )


def test_body_rate_rotates_body_frame(rng: np.random.Generator) -> None:
    """A positive body rate about x rotates the body so ECI vectors appear to turn by -w dt."""
    q0 = att.identity()
    q1 = att.propagate(q0, [0.1, 0.0, 0.0], 1.0)
    A = att.attitude_matrix(q1)
    # body frame turned by +0.1 rad about x: an ECI y vector seen in body axes is R1(-0.1) y.
    expected = np.array([0.0, np.cos(0.1), -np.sin(0.1)])
    np.testing.assert_allclose(A @ [0.0, 1.0, 0.0], expected, atol=1e-14)


@pytest.mark.parametrize("w", [[0.3, -0.2, 0.5], [37.7, 0.03, -0.04], [1e-9, 0.0, 2e-9]])
def test_propagation_matches_numerical_integration(
    w: list[float], rng: np.random.Generator
) -> None:
    q0 = _rand_q(rng, 1)[0]
    w = np.asarray(w)
    dt = 0.05

    def rhs(_t: float, q: np.ndarray) -> np.ndarray:
        return 0.5 * att.omega(w) @ q

    sol = solve_ivp(rhs, (0.0, dt), q0, rtol=1e-12, atol=1e-14, method="DOP853")
    np.testing.assert_allclose(att.propagate(q0, w, dt), sol.y[:, -1], atol=1e-11)


def test_propagation_matrix_is_expm(rng: np.random.Generator) -> None:
    from scipy.linalg import expm

    for w in rng.normal(scale=20.0, size=(5, 3)):
        for dt in (0.005, -0.005, 1e-9, -1e-9):  # backwards too (dT < 0: carrying back)
            np.testing.assert_allclose(
                att.propagation_matrix(w, dt), expm(0.5 * att.omega(w) * dt), atol=1e-14
            )


def test_fold_in_small_angle_matches_multiplicative_error(rng: np.random.Generator) -> None:
    q = _rand_q(rng, 20)
    da = rng.normal(scale=1e-4, size=(20, 3))
    exact = att.quat_product(att.small_angle_quat(da), q)
    folded = att.fold_in(q, da)
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", exact, folded)), 1.0, atol=1e-12)
    # A(q) ~ (I - [da x]) A(q_hat)
    A_lin = (np.eye(3) - att.skew(da)) @ att.attitude_matrix(q)
    np.testing.assert_allclose(att.attitude_matrix(folded), A_lin, atol=1e-7)


def test_error_angle_and_vector(rng: np.random.Generator) -> None:
    q = _rand_q(rng, 20)
    da = rng.normal(size=(20, 3)) * 0.3
    qt = att.quat_product(att.small_angle_quat(da), q)
    np.testing.assert_allclose(att.error_angle(qt, q), np.linalg.norm(da, axis=1), atol=1e-12)
    np.testing.assert_allclose(att.error_vector(qt, q), da, atol=1e-12)
    # sign ambiguity of quaternions does not matter
    np.testing.assert_allclose(att.error_angle(qt, -q), np.linalg.norm(da, axis=1), atol=1e-12)


def test_ros_conversion_is_component_identity(rng: np.random.Generator) -> None:
    """The ROS (x, y, z, w) of the body orientation in ECI is the paper's (q1, q2, q3, q4)."""
    q = _rand_q(rng, 5)
    xyzw = att.to_ros(q)
    np.testing.assert_array_equal(xyzw, q)
    np.testing.assert_array_equal(att.from_ros(xyzw), q)
    # ROS orientation maps child (body) vectors into the parent (eci) frame.
    v_body = rng.normal(size=3)
    v_eci = Rotation.from_quat(xyzw[0]).apply(v_body)
    np.testing.assert_allclose(att.attitude_matrix(q[0]) @ v_eci, v_body, atol=1e-14)


def test_body_rate_inverts_propagate(rng: np.random.Generator) -> None:
    """``body_rate(q, propagate(q, w, dT), dT)`` gives ``w`` back, up to IMEF's spin per
    sample (0.19 rad) and beyond; the sign is checked independently by
    ``test_body_rate_rotates_body_frame``."""
    q = _rand_q(rng, 30)
    w = rng.normal(size=(30, 3)) * np.array([40.0, 2.0, 2.0])  # rad/s
    dt = rng.uniform(0.001, 0.02, size=30)  # |w| dT up to ~0.8 rad
    q1 = att.propagate(q, w, dt)
    np.testing.assert_allclose(att.body_rate(q, q1, dt), w, rtol=1e-10, atol=1e-10)
    # the quaternion sign of either end does not matter
    np.testing.assert_allclose(att.body_rate(-q, q1, dt), w, rtol=1e-10, atol=1e-10)
