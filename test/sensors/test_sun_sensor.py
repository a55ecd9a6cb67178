"""One-axis pinhole DSS (MODEL.md §2.3, §5): geometry, misalignment, visibility, Jacobian."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocket_ads.attitude import attitude_matrix, quat_product, skew, small_angle_quat
from rocket_ads.estimation.state import BETA, DA, MG, MM, MS, N_STATE, B
from rocket_ads.sensors.sun_sensor import (
    E0_PX,
    HALF_ARRAY_PX,
    PINHOLE_HEIGHT_M,
    PIXEL_PITCH_M,
    centroid_from_sensor,
    centroid_gradient,
    dss_jacobian,
    dss_predict,
    dss_predict_jac_1,
    plane_jacobian,
    plane_predict,
    plane_predict_jac_1,
    plane_variance,
    sun_in_sensor,
    t_sb,
    t_sb_exact,
    t_sb_exact_partials,
    visible,
)

RNG = np.random.default_rng(99)


def test_constants():
    assert E0_PX == pytest.approx(571.428571, rel=1e-8)
    # FOV along the array: +-atan(1024 px * 7 um / 4 mm) = +-60.8 deg
    fov = np.degrees(np.arctan(HALF_ARRAY_PX * PIXEL_PITCH_M / PINHOLE_HEIGHT_M))
    assert fov == pytest.approx(60.8, abs=0.05)


def _closest_point_on_array(s):
    """Independent geometry: the array is the line {(x, 0, -h)}; the light ray through the
    pinhole (origin) travels along -s.  Solve min |t (-s) - (a + x e1)| by least squares."""
    h = PINHOLE_HEIGHT_M
    a = np.array([0.0, 0.0, -h])
    M = np.column_stack([-s, -np.array([1.0, 0.0, 0.0])])
    (t, x), *_ = np.linalg.lstsq(M, a, rcond=None)
    assert t > 0  # the ray travels from the pinhole towards the array
    return x / PIXEL_PITCH_M


def test_centroid_matches_ray_line_closest_point_off_plane():
    for _ in range(50):
        # sun in front, within the FOV, up to 20 deg off the array plane
        along = np.radians(RNG.uniform(-60, 60))
        off = np.radians(RNG.uniform(-20, 20))
        s = np.array([np.sin(along) * np.cos(off), np.sin(off), np.cos(along) * np.cos(off)])
        xc = centroid_from_sensor(s)
        assert xc == pytest.approx(_closest_point_on_array(s), rel=1e-9, abs=1e-9)


def test_centroid_in_plane_is_pinhole_projection_and_calibration_enters_linearly():
    ang = np.radians(np.array([-50.0, -10.0, 0.0, 25.0, 60.0]))
    s = np.stack([np.sin(ang), np.zeros_like(ang), np.cos(ang)], axis=-1)
    # the ray through the pinhole hits z = -h at x = -h tan(ang)
    np.testing.assert_allclose(centroid_from_sensor(s), -E0_PX * np.tan(ang), atol=1e-9)
    np.testing.assert_allclose(
        centroid_from_sensor(s, de=-28.6, bs=3.0), -(E0_PX - 28.6) * np.tan(ang) + 3.0, atol=1e-9
    )


def test_t_sb_matches_paper_small_angle_matrix():
    ph, th, ps = 0.01, -0.02, 0.03
    paper = np.array([[1, ps, -th], [-ps, 1, ph], [th, -ph, 1]])
    np.testing.assert_allclose(t_sb([ph, th, ps]), paper, atol=1e-15)


def test_t_sb_exact_is_123_euler_transposed_and_first_order_equals_t_sb():
    a = RNG.normal(size=(6, 3))
    # T_bs = R3(psi) R2(theta) R1(phi): SciPy intrinsic ZYX with [psi, theta, phi]
    T_bs = Rotation.from_euler("ZYX", a[:, ::-1]).as_matrix()
    np.testing.assert_allclose(t_sb_exact(a), np.swapaxes(T_bs, -1, -2), atol=1e-14)
    # first-order agreement: the difference is O(eps^2)
    d = a[0] / np.linalg.norm(a[0])
    errs = [np.abs(t_sb_exact(e * d) - t_sb(e * d)).max() for e in (1e-2, 1e-3)]
    assert errs[0] < 1e-4 and errs[1] < 1e-6
    assert errs[0] / errs[1] == pytest.approx(100.0, rel=0.05)  # quadratic
    # with a nominal mounting T0
    T0 = Rotation.random(random_state=3).as_matrix()
    np.testing.assert_allclose(t_sb_exact(1e-4 * d, T0), t_sb(1e-4 * d, T0), atol=1e-7)
    np.testing.assert_allclose(t_sb_exact(0.0 * d, T0), T0, atol=1e-15)


def test_sun_in_sensor_convention():
    q = Rotation.random(4, random_state=1).as_quat()
    S = RNG.normal(size=(4, 3))
    S /= np.linalg.norm(S, axis=-1, keepdims=True)
    alpha = np.radians([0.7, -0.7, 0.5])
    body = Rotation.from_quat(q).inv().apply(S)
    exact = sun_in_sensor(q, S, alpha, exact=True)
    np.testing.assert_allclose(exact, body @ t_sb_exact(alpha).T, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(exact, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(sun_in_sensor(q, S, alpha), exact, atol=0)  # the model's default
    small = sun_in_sensor(q, S, alpha, exact=False)
    np.testing.assert_allclose(small, body @ t_sb(alpha).T, atol=1e-14)
    # the filter's prediction is the exact (truth) model ...
    m_s = np.concatenate([alpha, [3.0, -28.6]])
    xs_exact = centroid_from_sensor(exact, -28.6, 3.0)
    ok = np.abs(exact[:, 0]) < 0.8
    np.testing.assert_allclose(dss_predict(q, S, m_s)[ok], xs_exact[ok], rtol=1e-13, atol=1e-10)
    # ... which the small-angle matrix misses by second-order terms, amplified to a
    # measurable fraction of the 1.5 px noise away from the boresight
    diff = np.abs(centroid_from_sensor(small, -28.6, 3.0) - xs_exact)[ok]
    assert np.all(diff < 0.5) and diff.max() > 1e-3


def test_t_sb_exact_partials_match_central_differences():
    a = RNG.normal(scale=0.3, size=(5, 3))
    T0 = Rotation.random(5, random_state=4).as_matrix()
    D = t_sb_exact_partials(a, T0)
    assert D.shape == (5, 3, 3, 3)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (t_sb_exact(a + e, T0) - t_sb_exact(a - e, T0)) / (2 * h)
        np.testing.assert_allclose(D[:, i], fd, atol=1e-9)
    # at alpha = 0 the partials are MODEL.md's small-angle ones: d/dalpha_i (-[alpha x]) T0
    D0 = t_sb_exact_partials(np.zeros(3), T0[0])
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        np.testing.assert_allclose(D0[i], -skew(e) @ T0[0], atol=1e-15)


def test_dss_jacobian_at_zero_misalignment_is_model_md_form():
    """At alpha_s = 0: dh/dalpha_s = (e0+de) grad_s f . [(T0 u) x] (MODEL.md section 5)."""
    q, S, m_s, T0 = _random_dss_states(6, True)
    m_s[:, :3] = 0.0
    H = dss_jacobian(q, S, m_s, T0)
    for k in range(6):
        u = attitude_matrix(q[k]) @ S[k]
        s = T0[k] @ u
        g = centroid_gradient(s) * (E0_PX + m_s[k, 4])
        np.testing.assert_allclose(
            H[k, MS.start : MS.start + 3], g @ skew(T0[k] @ u), rtol=1e-12, atol=1e-9
        )


def test_visible():
    tol = np.radians(3.0)
    ang = np.radians(40.0)
    front = np.array([np.sin(ang), 0.0, np.cos(ang)])
    assert visible(front, tol)
    assert not visible(front * [1, 1, -1], tol)  # behind
    off = np.radians(3.5)
    assert not visible([np.sin(ang) * np.cos(off), np.sin(off), np.cos(ang) * np.cos(off)], tol)
    off = np.radians(2.5)
    assert visible([np.sin(ang) * np.cos(off), np.sin(off), np.cos(ang) * np.cos(off)], tol)
    # along the array: inside / outside +-60.8 deg
    for deg, expect in ((60.0, True), (61.5, False), (-60.0, True), (-61.5, False)):
        a = np.radians(deg)
        assert bool(visible([np.sin(a), 0.0, np.cos(a)], tol)) is expect
    # vectorised, un-normalised input accepted
    s = np.array([front * 3.0, -front, [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(visible(s, tol), [True, False, False])


def _random_dss_states(n, with_T0):
    qs, Ss, ms, T0s = [], [], [], []
    while len(qs) < n:
        q = Rotation.random(random_state=RNG.integers(1 << 31)).as_quat()
        S = RNG.normal(size=3)
        S /= np.linalg.norm(S)
        m_s = np.concatenate([RNG.normal(scale=0.02, size=3), RNG.normal(scale=5.0, size=2)])
        T0 = (
            Rotation.random(random_state=RNG.integers(1 << 31)).as_matrix()
            if with_T0
            else np.eye(3)
        )
        s = sun_in_sensor(q, S, m_s[:3], T0)
        if abs(s[0]) < 0.9:
            qs.append(q)
            Ss.append(S)
            ms.append(m_s)
            T0s.append(T0)
    return np.array(qs), np.array(Ss), np.array(ms), np.array(T0s)


def _fd_row(predict, q, S, m_s, T0, step):
    """Central-difference row of ``predict(q, S, m_s, T0)`` in the 29-state error.

    The attitude error enters as ``q = dq(da) (x) q_bar`` (MODEL.md section 1), ``m_s`` as
    ``m_s + dx[MS]``; every other state has no effect (a zero column).
    """

    def h(dx):
        qq = quat_product(small_angle_quat(dx[DA]), q)
        return predict(qq, S, m_s + dx[MS], T0)

    out = np.zeros(N_STATE)
    for j in range(N_STATE):
        dx = np.zeros(N_STATE)
        dx[j] = step[j]
        out[j] = (h(dx) - h(-dx)) / (2 * step[j])
    return out


@pytest.mark.parametrize("with_T0", [False, True])
def test_jacobian_matches_central_differences(with_T0):
    q, S, m_s, T0 = _random_dss_states(8, with_T0)
    H = dss_jacobian(q, S, m_s, T0)
    assert H.shape == (8, N_STATE)
    step = np.full(N_STATE, 1e-6)
    step[MS.start + 3 : MS.stop] = 1e-3
    for k in range(8):
        H_fd = _fd_row(dss_predict, q[k], S[k], m_s[k], T0[k], step)
        scale = np.abs(H_fd).max()
        np.testing.assert_allclose(H[k], H_fd, rtol=1e-6, atol=1e-7 * scale)
        for sl in (BETA, MG, MM, B):
            assert np.all(H[k][sl] == 0.0)
        assert H[k][MS.start + 3] == 1.0


def test_predict_with_zero_calibration_matches_geometry():
    q, S, _, _ = _random_dss_states(5, False)
    body = Rotation.from_quat(q).inv().apply(S)
    for k in range(5):
        if body[k, 2] > 0:  # closest-point construction needs the sun in front
            assert dss_predict(q[k], S[k], np.zeros(5)) == pytest.approx(
                _closest_point_on_array(body[k]), rel=1e-9
            )


def test_filter_prediction_is_the_simulators_model_at_large_misalignment():
    """At a 3-sigma (3 deg) misalignment the filter predicts exactly what the simulator reads.

    The small-angle matrix would be off by many pixels there (module docstring); the filter
    uses the exact 1-2-3 rotation, so with the true calibration the prediction is the
    simulator's noise-free centroid (``simulation/simulator.py``) to rounding.
    """
    q, S, m_s, T0 = _random_dss_states(40, True)
    m_s[:, :3] = np.radians(3.0) * np.sign(m_s[:, :3])
    m_s[:, 4] = 80.0  # de, 2 sigma
    truth = centroid_from_sensor(
        sun_in_sensor(q, S, m_s[:, :3], T0, exact=True), m_s[:, 4], m_s[:, 3]
    )
    np.testing.assert_allclose(dss_predict(q, S, m_s, T0), truth, rtol=0, atol=1e-9)
    approx = centroid_from_sensor(
        sun_in_sensor(q, S, m_s[:, :3], T0, exact=False), m_s[:, 4], m_s[:, 3]
    )
    assert np.max(np.abs(approx - truth)) > 1.5  # the small-angle form: > 1 sigma of noise
    H = np.zeros(29)
    for k in range(len(q)):
        h1 = dss_predict_jac_1(np.ascontiguousarray(attitude_matrix(q[k])), S[k], m_s[k], T0[k], H)
        assert h1 == pytest.approx(truth[k], abs=1e-9)


@pytest.mark.parametrize("with_T0", [False, True])
def test_njit_kernel_equals_vectorised(with_T0):
    q, S, m_s, T0 = _random_dss_states(10, with_T0)
    for k in range(10):
        H_out = np.full(N_STATE, np.nan)
        h = dss_predict_jac_1(attitude_matrix(q[k]), S[k], m_s[k], T0[k], H_out)
        assert h == pytest.approx(
            float(dss_predict(q[k], S[k], m_s[k], T0[k])), rel=1e-12, abs=1e-9
        )
        H = dss_jacobian(q[k], S[k], m_s[k], T0[k])
        np.testing.assert_allclose(H_out, H, rtol=1e-11, atol=1e-9 * np.abs(H).max())


@pytest.mark.parametrize("with_T0", [False, True])
def test_plane_jacobian_matches_central_differences(with_T0):
    q, S, m_s, T0 = _random_dss_states(8, with_T0)
    H = plane_jacobian(q, S, m_s, T0)
    assert H.shape == (8, N_STATE)
    np.testing.assert_allclose(
        plane_predict(q, S, m_s, T0), sun_in_sensor(q, S, m_s[:, :3], T0)[:, 1], rtol=1e-14
    )

    for k in range(8):
        H_fd = _fd_row(plane_predict, q[k], S[k], m_s[k], T0[k], np.full(N_STATE, 1e-6))
        np.testing.assert_allclose(H[k], H_fd, rtol=1e-6, atol=1e-9)
        assert np.all(H[k][MS.start + 3 :] == 0.0) and np.all(H[k][BETA] == 0.0)


def test_plane_variance_is_the_crossing_rate_over_the_window():
    """The s_y rate of the formula equals a numerical derivative of s_y along the rotation."""
    q, S, m_s, T0 = _random_dss_states(6, True)
    omega = RNG.normal(0.0, 5.0, (6, 3))  # rad/s
    dt = 1e-6
    for k in range(6):
        # attitude after dt of body rate omega: A(t + dt) = exp(-[omega x] dt) A(t)
        q2 = quat_product(small_angle_quat(omega[k] * dt), q[k])
        q1 = quat_product(small_angle_quat(-omega[k] * dt), q[k])
        rate = (
            plane_predict(q2, S[k], np.zeros(5), T0[k])
            - plane_predict(q1, S[k], np.zeros(5), T0[k])
        ) / (2 * dt)
        s = sun_in_sensor(q[k], S[k], np.zeros(3), T0[k])
        var = plane_variance(s, omega[k], T0[k], 0.005, 0.0)
        assert float(var) == pytest.approx((0.5 * abs(rate) * 0.005) ** 2 / 3.0, rel=1e-4)
        assert float(plane_variance(s, omega[k], T0[k], 0.005, 1e-3)) == pytest.approx(
            float(var) + 1e-6, rel=1e-12
        )


@pytest.mark.parametrize("with_T0", [False, True])
def test_plane_njit_kernel_equals_vectorised(with_T0):
    q, S, m_s, T0 = _random_dss_states(10, with_T0)
    omega = RNG.normal(0.0, 10.0, (10, 3))
    for k in range(10):
        H_out = np.full(N_STATE, np.nan)
        sy, var = plane_predict_jac_1(
            attitude_matrix(q[k]), S[k], m_s[k], T0[k], omega[k], 0.005, 1e-3, H_out
        )
        assert sy == pytest.approx(float(plane_predict(q[k], S[k], m_s[k], T0[k])), abs=1e-14)
        s = sun_in_sensor(q[k], S[k], m_s[k, :3], T0[k])
        assert var == pytest.approx(
            float(plane_variance(s, omega[k], T0[k], 0.005, 1e-3)), rel=1e-12
        )
        np.testing.assert_allclose(
            H_out, plane_jacobian(q[k], S[k], m_s[k], T0[k]), rtol=1e-12, atol=1e-14
        )
