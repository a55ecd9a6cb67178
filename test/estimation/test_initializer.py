"""Minimum-quaternion + search initialisation (MODEL.md §8) and the bad-start NIS test."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rocket_ads.attitude import attitude_matrix, error_angle, error_vector
from rocket_ads.estimation.initializer import (
    InitializationError,
    bad_start,
    initialize,
    min_quaternion,
    nis_bound,
    q_of_phi,
)
from rocket_ads.sensors.sun_sensor import centroid_from_sensor, visible

RNG = np.random.default_rng(4242)
DEG = np.pi / 180.0
W_SPIN = np.array([2 * np.pi * 5.7, 0.05, -0.03])  # ~5.7 Hz spin, rad/s
DT = 0.002


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _sun_body(along_deg, off_deg=0.0):
    """Unit sun vector in body = sensor axes (T0 = I): angle from +z towards +x along the
    array, and angle off the array (x-z) plane."""
    a, o = along_deg * DEG, off_deg * DEG
    return np.array([np.sin(a) * np.cos(o), np.sin(o), np.cos(a) * np.cos(o)])


def _scenario(q_true, s_body, b_body_dir, B_mag=45000.0):
    """Exact noise-free readings for a true attitude: returns (b_body, B_eci, S_eci, xc)."""
    At = attitude_matrix(q_true)
    S_eci = At.T @ s_body
    B_eci = At.T @ (_unit(b_body_dir) * B_mag)
    b_body = At @ B_eci
    return b_body, B_eci, S_eci, float(centroid_from_sensor(s_body))


# --------------------------------------------------------------------------- q_min, q(phi)


@pytest.mark.parametrize("case", ["generic", "near_anti", "anti"])
def test_min_quaternion_maps_reference_onto_measured_for_every_phi(case):
    for _ in range(5):
        br = _unit(RNG.normal(size=3))
        if case == "generic":
            bb = _unit(RNG.normal(size=3))
        elif case == "near_anti":
            perp = _unit(np.cross(br, RNG.normal(size=3)))
            bb = _unit(-br + 1e-7 * perp)  # 1 + bb.br ~ 5e-15
        else:
            bb = -br
        qm = min_quaternion(bb, br)
        assert np.linalg.norm(qm) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(attitude_matrix(qm) @ br, bb, atol=1e-12)
        phi = np.linspace(0.0, 2 * np.pi, 721)
        q = q_of_phi(qm, bb, phi)
        np.testing.assert_allclose(
            attitude_matrix(q) @ br, np.broadcast_to(bb, (721, 3)), atol=1e-12
        )
        if case == "anti":
            # paper's [v; 0] with v perpendicular to bb
            assert qm[3] == pytest.approx(0.0, abs=1e-15)
            assert abs(qm[:3] @ bb) < 1e-14


def test_min_quaternion_is_the_minimum_rotation():
    bb, br = _unit(RNG.normal(size=3)), _unit(RNG.normal(size=3))
    qm = min_quaternion(bb, br)
    ang = np.degrees(2 * np.arccos(abs(qm[3])))
    assert ang == pytest.approx(np.degrees(np.arccos(bb @ br)), abs=1e-9)
    # and the family q(phi) sweeps rotations about bb (the phi-to-phi rotation is about bb)
    q1, q2 = q_of_phi(qm, bb, 0.3), q_of_phi(qm, bb, 0.3 + 0.2)
    dv = error_vector(q2, q1)
    np.testing.assert_allclose(dv, 0.2 * bb, atol=1e-12)


# --------------------------------------------------------------------------- recovery


def test_recovers_true_attitude_in_good_geometry():
    worst = 0.0
    n = 0
    while n < 12:
        q_true = Rotation.random(random_state=RNG.integers(1 << 31)).as_quat()
        s_body = _sun_body(RNG.uniform(-55, 55), RNG.uniform(-0.5, 0.5))
        b_dir = _unit(RNG.normal(size=3))
        # good geometry: field well away from the spin axis (x) and from the sun
        if abs(b_dir[0]) > 0.6 or abs(b_dir @ s_body) > 0.8:
            continue
        b_body, B_eci, S_eci, xc = _scenario(q_true, s_body, b_dir)
        res = initialize(b_body, B_eci, S_eci, xc, W_SPIN, DT)
        err = float(np.degrees(error_angle(q_true, res.q)))
        if len(res.branches) == 1 or abs(res.branches[1][1]) > 5.0:
            # unambiguous pixel match: must be the true attitude
            assert err < 0.05, (err, res)
            worst = max(worst, err)
            n += 1
        assert res.residual_px < 1.0
        assert 1 <= len(res.branches) <= 2
        assert res.n_admissible > 0
        assert res.q[3] >= 0.0 and np.linalg.norm(res.q) == pytest.approx(1.0)
        assert res.plane_tol_rad == pytest.approx(0.5 * np.linalg.norm(W_SPIN) * DT + 3 * DEG)
    assert worst < 0.05


def test_two_branches_and_pixel_match_picks_the_right_one():
    # field in the array plane, 11.3 deg from the boresight; sun 30 deg from the field: the
    # cone of sun directions about the field crosses the array plane at 41.3 deg and -18.7
    # deg (both on the array) -> two admissible branches with readings -502 and +193 px.
    b_dir = _unit([0.2, 0.0, 1.0])
    base = np.degrees(np.arctan2(0.2, 1.0))
    q_true = Rotation.random(random_state=11).as_quat()
    for along in (base + 30.0, base - 30.0):
        s_body = _sun_body(along)
        b_body, B_eci, S_eci, xc = _scenario(q_true, s_body, b_dir)
        res = initialize(b_body, B_eci, S_eci, xc, W_SPIN, DT)
        assert len(res.branches) == 2
        (phi_best, r_best), (phi_other, r_other) = res.branches
        assert phi_best == res.phi_rad and r_best == res.residual_px
        assert r_best < 0.5 and r_other > 600.0  # the other branch reads ~695 px away
        assert np.degrees(error_angle(q_true, res.q)) < 0.05
        # the wrong branch is a genuinely different, but also visible, attitude
        qm = min_quaternion(_unit(b_body), _unit(B_eci))
        q_wrong = q_of_phi(qm, _unit(b_body), phi_other)
        s_wrong = attitude_matrix(q_wrong) @ S_eci
        assert visible(s_wrong, res.plane_tol_rad)
        assert np.degrees(error_angle(q_true, q_wrong)) > 20.0


def test_antiparallel_field():
    # A(q_true) = diag(1, -1, -1) (pi about x) and B_eci along z: measured field = -B_eci
    q_true = np.array([1.0, 0.0, 0.0, 0.0])
    B_eci = np.array([0.0, 0.0, 40000.0])
    b_body = attitude_matrix(q_true) @ B_eci
    assert _unit(b_body) @ _unit(B_eci) == -1.0
    s_body = _sun_body(35.0, 0.2)
    S_eci = attitude_matrix(q_true).T @ s_body
    res = initialize(b_body, B_eci, S_eci, float(centroid_from_sensor(s_body)), W_SPIN, DT)
    assert np.degrees(error_angle(q_true, res.q)) < 0.05


def test_field_along_spin_axis_is_poorly_conditioned_but_admissible():
    # bb exactly along the spin axis: turning about it keeps the sun's angle from the axis, so
    # the reading only changes to second order with the angle from the plane.
    q_true = Rotation.random(random_state=5).as_quat()
    s_body = _sun_body(40.0, 0.4)
    b_body, B_eci, S_eci, xc = _scenario(q_true, s_body, [1.0, 0.0, 0.0])
    results = []
    for noise in (0.0, -1.5, 1.5, -3.0):
        res = initialize(b_body, B_eci, S_eci, xc + noise, W_SPIN, DT)
        results.append(res)
        A = attitude_matrix(res.q)
        assert len(res.branches) == 1
        assert visible(A @ S_eci, res.plane_tol_rad)  # still an admissible solution
        np.testing.assert_allclose(A @ _unit(B_eci), _unit(b_body), atol=1e-9)
        # the error is a rotation about the field (the spin axis), bounded by the tolerance
        err = error_vector(q_true, res.q)
        assert np.linalg.norm(err[1:]) < 1e-6
        assert np.linalg.norm(err) <= 2 * res.plane_tol_rad / np.sin(40 * DEG) + 1e-3
    # noise-free: one of the two mirror solutions +-0.4 deg off the plane (error <= 0.8/sin40)
    assert np.degrees(error_angle(q_true, results[0].q)) < 1.3
    # a 1.5 px error moves the solution by degrees (vs << 0.1 deg in good geometry)
    spread = max(np.degrees(error_angle(results[0].q, r.q)) for r in results[1:])
    assert spread > 2.0


def test_good_geometry_is_insensitive_to_a_pixel_error():
    q_true = Rotation.random(random_state=8).as_quat()
    s_body = _sun_body(-30.0, 0.1)
    b_body, B_eci, S_eci, xc = _scenario(q_true, s_body, [0.3, 0.8, -0.5])
    e = [
        np.degrees(error_angle(q_true, initialize(b_body, B_eci, S_eci, xc + d, W_SPIN, DT).q))
        for d in (-1.5, 1.5)
    ]
    assert max(e) < 0.3


def test_nothing_admissible_raises():
    # sun parallel to the field, field along body -z: the sun is always behind the sensor
    q_true = Rotation.random(random_state=2).as_quat()
    At = attitude_matrix(q_true)
    B_eci = At.T @ np.array([0.0, 0.0, -45000.0])
    S_eci = _unit(B_eci)
    with pytest.raises(InitializationError, match="no rotation about the measured field"):
        initialize(At @ B_eci, B_eci, S_eci, 100.0, W_SPIN, DT)
    with pytest.raises(InitializationError):
        initialize(np.zeros(3), B_eci, S_eci, 100.0, W_SPIN, DT)
    with pytest.raises(InitializationError):
        initialize(At @ B_eci, B_eci, S_eci, np.nan, W_SPIN, DT)


def test_with_nominal_mounting():
    # sensor boresight on body -y (T0 maps body -y to sensor +z), array still along x
    T0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    assert np.allclose(T0 @ [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]) and np.linalg.det(T0) > 0
    q_true = Rotation.random(random_state=21).as_quat()
    s_sensor = _sun_body(20.0, 0.2)
    s_body = T0.T @ s_sensor
    b_body, B_eci, S_eci, _ = _scenario(q_true, s_body, [0.1, 0.4, 0.9])
    res = initialize(b_body, B_eci, S_eci, float(centroid_from_sensor(s_sensor)), W_SPIN, DT, T0=T0)
    assert np.degrees(error_angle(q_true, res.q)) < 0.05


def test_search_is_fast():
    q_true = Rotation.random(random_state=3).as_quat()
    b_body, B_eci, S_eci, xc = _scenario(q_true, _sun_body(10.0), [0.2, 0.7, 0.3])
    initialize(b_body, B_eci, S_eci, xc, W_SPIN, DT)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        initialize(b_body, B_eci, S_eci, xc, W_SPIN, DT)
        times.append(time.perf_counter() - t0)
    assert min(times) < 0.05


# --------------------------------------------------------------------------- bad start


def test_nis_bound_against_chi_square_table():
    # tabulated chi-square 99.9 % points: 4 dof 18.467, 80 dof 124.839
    assert nis_bound(1, 4) == pytest.approx(18.467, abs=1e-3)
    assert nis_bound(20, 4) == pytest.approx(124.839 / 20, abs=1e-4)
    # mixed dimensions: 10 TAM-only (3) + 10 TAM+DSS (4) updates -> 70 dof
    assert nis_bound(20, [3] * 10 + [4] * 10) == pytest.approx(chi2.ppf(0.999, 70) / 20)


def test_bad_start_false_alarm_rate_on_consistent_nis():
    rng = np.random.default_rng(0)
    nis = rng.chisquare(4, size=(4000, 20))
    alarms = sum(bad_start(w, window=20, growth_windows=0) for w in nis)
    assert alarms <= 16  # nominal 1e-3 -> 4 expected; P(>16) ~ 1e-6
    # the 'growing' test alone at its 95 % level with 3 strictly rising windows: rare too
    long = rng.chisquare(4, size=(1000, 60))
    assert sum(bad_start(w, window=20, growth_windows=3, threshold=np.inf) for w in long) <= 30
    assert not bad_start(rng.chisquare(4, size=10), window=20)  # too short to decide


def test_bad_start_detects_large_and_growing_nis():
    rng = np.random.default_rng(1)
    assert bad_start(5.0 * rng.chisquare(4, size=40), window=20)
    growing = np.concatenate([np.full(20, 3.0), np.full(20, 4.0), np.full(20, 5.5)])
    assert bad_start(growing, window=20, growth_windows=3)
    assert not bad_start(growing, window=20, growth_windows=0)  # 5.5 < 6.24: not "large"
    assert not bad_start(growing[::-1], window=20, growth_windows=3)  # shrinking is fine
    assert bad_start(np.r_[np.ones(19), np.inf], window=20)
