"""Truth-model simulator: each sensor's errors and noise against the model, the sun-reading
logic, truth kinematics, determinism and random-stream independence.

Oracles are written here from MODEL.md (``Mg``, ``Sm``, the centroid formula, ``T_bs`` via
SciPy's Euler angles, rotations via SciPy), not taken from the simulator's own helpers.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from rocket_ads.estimation.state import paper_truth_calibration
from rocket_ads.reference import field as ref_field
from rocket_ads.reference import frames
from rocket_ads.reference import sun as ref_sun
from rocket_ads.simulation.scenario import launch_ns, load_scenario, scenario_from_dict
from rocket_ads.simulation.simulator import body_rates, simulate, simulate_with_details

DEG = np.pi / 180.0
E0 = 4e-3 / 7e-6  # pinhole height / pixel pitch [px]
QUIET = {"gyro.noise_deg_rt_s": [0, 0, 0], "tam.noise_nT": 0, "dss.noise_px": 0}


def _sim(name: str, **over: Any) -> tuple[Any, Any]:
    return simulate_with_details(load_scenario(name, over))


@pytest.fixture(scope="module")
def rich_pair() -> tuple[Any, Any, Any, Any]:
    base = {"duration_s": 20.0}
    f, d = _sim("rich", **base)
    f0, d0 = _sim("rich", **base, **QUIET)
    return f, d, f0, d0


@pytest.fixture(scope="module")
def imef_pair() -> tuple[Any, Any, Any, Any]:
    base = {"duration_s": 20.0, "dss.sun_from_s": 5.0}
    f, d = _sim("imef", **base)
    f0, d0 = _sim("imef", **base, **QUIET)
    return f, d, f0, d0


def _a(q: np.ndarray) -> np.ndarray:
    """A(q) (ECI -> body) from SciPy: from_quat(q).as_matrix() is A^T (body -> ECI)."""
    return np.swapaxes(Rotation.from_quat(q).as_matrix(), -1, -2)


def _chi_tol(n: int) -> float:
    """Four standard errors of a sample standard deviation's ratio to the truth."""
    return 4.0 / np.sqrt(2.0 * n)


# ---------------------------------------------------------------------------------------------
# gyro
# ---------------------------------------------------------------------------------------------


def _mg(cal: np.ndarray) -> np.ndarray:
    ex, ey, ez, lx, ly, lz = cal[3:9]
    return np.array([[lx, ez, ey], [0, ly, ex], [0, 0, lz]])


def test_gyro_errors_recovered_by_least_squares(rich_pair) -> None:
    _, _, f0, _ = rich_pair
    wm, wb = f0.gyro, f0.truth.w
    cal = f0.truth.calibration
    # w_b = (I + Mg) w~ - beta, row by row (MODEL.md 2.1), unknowns linear.
    x, *_ = np.linalg.lstsq(np.column_stack([wm, -np.ones(len(wm))]), wb[:, 0] - wm[:, 0])
    y, *_ = np.linalg.lstsq(np.column_stack([wm[:, 1:], -np.ones(len(wm))]), wb[:, 1] - wm[:, 1])
    z, *_ = np.linalg.lstsq(np.column_stack([wm[:, 2:], -np.ones(len(wm))]), wb[:, 2] - wm[:, 2])
    lg = np.array([x[0], y[0], z[0]])
    e = np.array([y[1], x[2], x[1]])  # ex (y row, w~z), ey (x row, w~z), ez (x row, w~y)
    beta = np.array([x[3], y[2], z[1]])
    np.testing.assert_allclose(lg, [17.5e-3, 8.7e-3, 12.2e-3], atol=1e-10)
    np.testing.assert_allclose(e, np.array([0.4, 0.6, -0.6]) * DEG, atol=1e-10)
    np.testing.assert_allclose(beta, np.array([1.0, 0.5, 0.7]) * DEG, atol=1e-10)
    np.testing.assert_allclose(cal, paper_truth_calibration())


def test_calibration_overrides_invert_truth_calibration() -> None:
    """Every parameter lands in its own state slot with its unit (distinct values per slot)."""
    from rocket_ads.simulation.simulator import calibration_overrides, truth_calibration

    cal = np.arange(1, 27) * np.array([1e-3] * 18 + [10.0] * 3 + [1e-3] * 3 + [0.5] * 2)
    sc = load_scenario("imef", calibration_overrides(cal))
    np.testing.assert_allclose(truth_calibration(sc), cal, rtol=1e-12)
    # and it reproduces the file's own calibration from its truth_calibration
    base = load_scenario("caper")
    assert calibration_overrides(truth_calibration(base))["tam.misalignment_deg"] == pytest.approx(
        base.tam.misalignment_deg, rel=1e-12
    )
    with pytest.raises(ValueError, match="26 elements"):
        calibration_overrides(np.zeros(25))


def test_gyro_noise_level_and_whiteness(rich_pair) -> None:
    f, _, f0, _ = rich_pair
    cal = f.truth.calibration
    eta = f.gyro @ (np.eye(3) + _mg(cal)).T - cal[0:3] - f.truth.w
    dt = 1.0 / 200.0
    expected = np.array([1.4, 0.3, 0.3]) * DEG / np.sqrt(dt)
    n = len(eta)
    np.testing.assert_allclose(eta.std(axis=0) / expected, 1.0, atol=_chi_tol(n))
    assert np.all(np.abs(eta.mean(axis=0)) < 4 * expected / np.sqrt(n))
    z = eta / expected
    lag1 = np.mean(z[1:] * z[:-1], axis=0)
    assert np.all(np.abs(lag1) < 4 / np.sqrt(n))
    assert abs(np.mean(z[:, 0] * z[:, 1])) < 4 / np.sqrt(n)
    # the variance the IMU messages declare (angular_velocity_covariance) is the noise's own
    np.testing.assert_allclose(f.gyro_variance / eta.var(axis=0), 1.0, atol=2 * _chi_tol(n))
    assert f0.gyro_variance is not None and not np.any(f0.gyro_variance)  # QUIET: no noise


# ---------------------------------------------------------------------------------------------
# magnetometer and field error
# ---------------------------------------------------------------------------------------------


def _sm(cal: np.ndarray) -> np.ndarray:
    rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy = cal[9:18]
    return np.array([[1 + lmx, rxy, rxz], [ryx, 1 + lmy, ryz], [rzx, rzy, 1 + lmz]])


def test_tam_errors_recovered_by_least_squares(rich_pair) -> None:
    _, _, f0, d0 = rich_pair
    u = np.einsum("nij,nj->ni", _a(d0.mag_q), d0.mag_b_true)
    # B~_i = Sm_i . u + (Sm b)_i, linear in 12 unknowns per flight.
    X = np.column_stack([u, np.ones(len(u))])
    coef, *_ = np.linalg.lstsq(X, f0.mag, rcond=None)
    sm_hat = coef[:3].T
    b_hat = np.linalg.solve(sm_hat, coef[3])
    cal = f0.truth.calibration
    np.testing.assert_allclose(sm_hat, _sm(cal), atol=1e-9)
    np.testing.assert_allclose(b_hat, [100.0, 130.0, 150.0], atol=1e-4)
    np.testing.assert_allclose(_sm(cal)[0, 1], 1.0 * DEG)  # rxy as radians in Sm
    np.testing.assert_allclose(_sm(cal)[1, 0], 0.8 * DEG)  # ryx


def test_tam_noise_level(rich_pair) -> None:
    f, d, _, _ = rich_pair
    cal = f.truth.calibration
    u = np.einsum("nij,nj->ni", _a(d.mag_q), d.mag_b_true)
    v = f.mag - (u + cal[18:21]) @ _sm(cal).T
    np.testing.assert_allclose(v.std(axis=0) / 190.0, 1.0, atol=_chi_tol(len(v)))
    assert np.all(np.abs(v.mean(axis=0)) < 4 * 190.0 / np.sqrt(len(v)))


def test_field_error_bias_and_gauss_markov(rich_pair) -> None:
    f, d, _, _ = rich_pair
    x = d.mag_b_true - d.mag_b_igrf
    np.testing.assert_allclose(x[0], [50.0, 50.0, 50.0], atol=1e-9)  # x_0 = 0
    gm = x - 50.0
    phi = np.exp(-(1.0 / 200.0) / 500.0)
    w = gm[1:] - phi * gm[:-1]
    np.testing.assert_allclose(w.std(axis=0) / 0.4, 1.0, atol=_chi_tol(len(w)))
    assert np.all(np.abs(np.mean(w[1:] * w[:-1], axis=0)) < 4 * 0.16 / np.sqrt(len(w)))


def test_field_error_can_be_disabled() -> None:
    f, d = _sim("imef", duration_s=2.0, **{"field_error.enabled": False})
    np.testing.assert_array_equal(d.mag_b_true, d.mag_b_igrf)


def test_igrf_interpolation_matches_direct_evaluation_at_published_fixes(rich_pair) -> None:
    f, d, _, _ = rich_pair
    # The 10 Hz gps/fix stamps coincide with TAM stamps; evaluate IGRF directly there from the
    # published positions and compare with the interpolated reference field.
    k = np.searchsorted(f.mag_t_ns, f.pos_t_ns)
    assert np.array_equal(f.mag_t_ns[k], f.pos_t_ns)
    b = ref_field.field_eci(f.pos_t_ns, f.lat_deg, f.lon_deg, f.alt_m)
    assert np.max(np.abs(b - d.mag_b_igrf[k])) < 1e-6
    # Between the fixes (mid-way off the 10 Hz grid) too.
    mid = k[:-1] + 10
    lat, lon, alt = d.trajectory.geodetic(f.mag_t_ns[mid])
    b_mid = ref_field.field_eci(f.mag_t_ns[mid], lat, lon, alt, ref_field.resolve_epoch(f.mag_t_ns))
    assert np.max(np.abs(b_mid - d.mag_b_igrf[mid])) < 0.01


def test_tam_at_its_own_rate() -> None:
    base = {"duration_s": 4.0, **QUIET}
    f1, d1 = _sim("rich", **base)
    f4, d4 = _sim("rich", **base, **{"rates.tam_hz": 50.0})
    np.testing.assert_array_equal(f4.mag_t_ns, f1.mag_t_ns[::4])
    np.testing.assert_allclose(f4.mag, f1.mag[::4], atol=1e-6)
    # Off-grid stamps: the truth attitude between gyro samples is the constant-rate
    # (geodesic) rotation, i.e. SciPy's Slerp of the truth.
    f3, d3 = _sim("rich", **base, **{"rates.tam_hz": 30.0})
    assert len(f3.mag_t_ns) == 121
    ts = f3.truth.t_ns - f3.truth.t_ns[0]
    slerp = Slerp(ts * 1e-9, Rotation.from_quat(f3.truth.q))
    q_ref = slerp((f3.mag_t_ns - f3.truth.t_ns[0]) * 1e-9).as_quat()
    dots = np.abs(np.sum(q_ref * d3.mag_q, axis=-1))
    assert np.all(dots > 1 - 1e-12)
    cal = f3.truth.calibration
    u = np.einsum("nij,nj->ni", _a(d3.mag_q), d3.mag_b_true)
    np.testing.assert_allclose(f3.mag, (u + cal[18:21]) @ _sm(cal).T, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# sun sensor
# ---------------------------------------------------------------------------------------------


def _sensor_sun(f, T0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sun in sensor axes at every gyro sample, from SciPy's 1-2-3 matrix (MODEL.md 2.3)."""
    phi, theta, psi = f.truth.calibration[21:24]
    t_bs = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()  # R3 R2 R1
    s_eci = ref_sun.sun_eci(f.truth.t_ns)
    T = t_bs.T if T0 is None else t_bs.T @ T0
    s = np.einsum("ij,njk,nk->ni", T, _a(f.truth.q), s_eci)
    return s, s_eci


def _oracle_readings(f, d, sun_from_s: float, T0: np.ndarray | None = None) -> np.ndarray:
    s, s_eci = _sensor_sun(f, T0)
    sy = s[:, 1]
    k = np.nonzero(np.sign(sy[:-1]) * np.sign(sy[1:]) < 0)[0]
    j = np.unique(np.where(np.abs(sy[k]) <= np.abs(sy[k + 1]), k, k + 1))
    sa, sp = s[j, 0], -s[j, 2]
    xc = E0 * sa * sp / (1 - sa**2)
    t = (f.truth.t_ns[j] - f.truth.t_ns[0]) * 1e-9
    ok = (s[j, 2] > 0) & (np.abs(xc) <= 1024.0) & (t >= sun_from_s)
    ok &= ref_sun.sun_visible(d.r_eci[j], s_eci[j])
    return j[ok]


def test_sun_readings_at_plane_crossings(imef_pair) -> None:
    f, d, f0, d0 = imef_pair
    j = _oracle_readings(f0, d0, 5.0)
    assert len(j) > 50
    np.testing.assert_array_equal(f0.sun_t_ns, f0.truth.t_ns[j])
    np.testing.assert_array_equal(f.sun_t_ns, f0.sun_t_ns)  # selection does not see noise
    # None before the nose-cone ejection; the first soon after.
    t_sun = (f.sun_t_ns - f.gyro_t_ns[0]) * 1e-9
    assert t_sun.min() >= 5.0 and t_sun.min() < 5.0 + 1.0 / 6.0 + 0.01


def test_one_sun_reading_per_spin(imef_pair) -> None:
    f, _, _, _ = imef_pair
    t_sun = (f.sun_t_ns - f.gyro_t_ns[0]) * 1e-9
    # The sun is fixed inertially; it sweeps the sensor plane once per body revolution
    # relative to it (wx = 6 rev/s, coning only 2 deg/s): intervals of 1/6 s +- 1 sample.
    gaps = np.diff(t_sun)
    period = 1.0 / 6.0
    n_per = np.round(gaps / period)
    assert np.all(n_per >= 1)
    assert np.all(np.abs(gaps - n_per * period) <= 1.5 / 200.0)
    # The sun stays in view in this 15 s window: one reading for each revolution.
    assert np.all(n_per == 1)
    assert len(t_sun) == pytest.approx(15.0 * 6.0, abs=2)


def test_sun_reading_values_exact_formula(imef_pair) -> None:
    _, _, f0, d0 = imef_pair
    s, _ = _sensor_sun(f0)
    j = np.searchsorted(f0.truth.t_ns, f0.sun_t_ns)
    sa, sp = s[j, 0], -s[j, 2]
    xc = (E0 - 28.6) * sa * sp / (1 - sa**2) + 3.0
    np.testing.assert_allclose(f0.sun, xc, atol=1e-8)
    # Near the plane: within half a sample's rotation of the sun crossing.
    half_step = 0.5 * np.linalg.norm(f0.truth.w[j], axis=-1) / 200.0
    assert np.all(np.abs(np.arcsin(s[j, 1])) <= half_step + 1e-9)


def test_dss_errors_recovered_by_least_squares(imef_pair) -> None:
    _, _, f0, _ = imef_pair
    j = np.searchsorted(f0.truth.t_ns, f0.sun_t_ns)
    u = np.einsum("njk,nk->nj", _a(f0.truth.q[j]), ref_sun.sun_eci(f0.sun_t_ns))

    def resid(p: np.ndarray) -> np.ndarray:
        t_bs = Rotation.from_euler("ZYX", [p[2], p[1], p[0]]).as_matrix()
        s = u @ t_bs  # T_bs^T u, row-wise
        sa, sp = s[:, 0], -s[:, 2]
        return (E0 + p[4]) * sa * sp / (1 - sa**2) + p[3] - f0.sun

    sol = least_squares(resid, np.zeros(5), x_scale=[0.01, 0.01, 0.01, 1.0, 10.0], xtol=1e-14)
    # theta_s, psi_s, bs, de are determined by the centroids alone; phi_s (about the array
    # axis) acts on them only at second order near the plane, so it gets a looser bound.
    np.testing.assert_allclose(sol.x[1:3], np.array([-0.7, 0.5]) * DEG, atol=1e-6)
    np.testing.assert_allclose(sol.x[3:], [3.0, -28.6], atol=1e-3)
    assert abs(sol.x[0] - 0.7 * DEG) < 0.2 * DEG
    assert np.max(np.abs(sol.fun)) < 1e-6


def test_dss_noise_level(imef_pair) -> None:
    f, _, f0, _ = imef_pair
    v = f.sun - f0.sun
    assert len(v) > 50
    assert v.std() / 1.5 == pytest.approx(1.0, abs=_chi_tol(len(v)))


def test_dss_mounting_rotates_the_sensor() -> None:
    # Boresight on body -y: T0 = R1(90 deg)^T in the 1-2-3 convention, the array still on x.
    over = {"duration_s": 6.0, "dss.sun_from_s": 0.0, "dss.mount_euler_deg": [90, 0, 0], **QUIET}
    f, d = _sim("imef", **over)
    T0 = Rotation.from_euler("ZYX", [0, 0, np.pi / 2]).as_matrix().T
    np.testing.assert_allclose(d.T0, T0, atol=1e-15)
    np.testing.assert_allclose(T0 @ [0, -1, 0], [0, 0, 1], atol=1e-15)  # body -y -> boresight
    j = _oracle_readings(f, d, 0.0, T0)
    assert len(j) > 10
    np.testing.assert_array_equal(f.sun_t_ns, f.truth.t_ns[j])


def test_earth_occultation_blocks_the_sun() -> None:
    # Polar night at Andøya, midnight: the sun is ~44 deg below the horizon and stays
    # behind the Earth from 110 km; the sensor geometry alone would give readings.
    over = {"duration_s": 10.0, "dss.sun_from_s": 0.0, "launch.utc": "2005-01-10T00:00:00"}
    f, d = _sim("imef", **over)
    assert len(f.sun) == 0
    s, s_eci = _sensor_sun(f)
    sa, sp = s[:, 0], -s[:, 2]
    on_array = (
        (s[:, 2] > 0) & (np.abs(E0 * sa * sp / (1 - sa**2)) < 1024) & (np.abs(s[:, 1]) < 0.02)
    )
    assert on_array.sum() > 5
    assert not np.any(ref_sun.sun_visible(d.r_eci, s_eci))


# ---------------------------------------------------------------------------------------------
# truth kinematics and motion profiles
# ---------------------------------------------------------------------------------------------


def test_truth_attitude_consistent_with_truth_rate(rich_pair, imef_pair) -> None:
    for f in (rich_pair[0], imef_pair[0]):
        r = Rotation.from_quat(f.truth.q)  # body -> ECI
        rv = (r[:-1].inv() * r[1:]).as_rotvec()  # body-frame increment
        dt = np.diff(f.truth.t_ns) * 1e-9
        np.testing.assert_allclose(rv / dt[:, None], f.truth.w[:-1], atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(f.truth.q, axis=-1), 1.0, atol=1e-14)


def test_substeps_change_the_truth_slightly() -> None:
    f1 = simulate(load_scenario("rich", {"duration_s": 5.0}))
    f4 = simulate(load_scenario("rich", {"duration_s": 5.0, "truth.substeps": 4}))
    ang = (Rotation.from_quat(f1.truth.q).inv() * Rotation.from_quat(f4.truth.q)).magnitude()
    # The zero-order hold lags the finer truth by about half a step of the 1000 deg/s roll
    # oscillation: bounded by max|wx| dT/2 (2.5 deg), not growing.
    assert 0.1 * DEG < ang.max() < 3 * DEG
    assert ang[-200:].max() < 3 * DEG
    np.testing.assert_array_equal(f1.truth.w, f4.truth.w)  # same rates at the samples
    # With substeps the increment is the composition of the substep rotations.
    sc = load_scenario("rich", {"duration_s": 5.0})
    r4 = Rotation.from_quat(f4.truth.q)
    t = (f4.truth.t_ns - f4.truth.t_ns[0]) * 1e-9
    h = 1.0 / 800.0
    inc = Rotation.identity(len(t) - 1)
    for j in range(4):
        inc = inc * Rotation.from_rotvec(body_rates(sc.motion, t[:-1] + j * h) * h)
    err = (r4[1:].inv() * (r4[:-1] * inc)).magnitude()
    assert err.max() < 1e-9


def test_mean_sampling_reads_the_mean_rate_of_the_interval_before() -> None:
    """``gyro.sampling: mean`` (a delta-angle IMU): without gyro errors and noise the reading
    at t_k is the mean of the truth's sub-step rates over [t_{k-1}, t_k] (quadrature written
    here from body_rates); the first reads its own rate; the truth is unchanged."""
    errs = {"gyro.bias_deg_s": [0, 0, 0], "gyro.misalignment_deg": [0, 0, 0],
            "gyro.scale_e3": [0, 0, 0]}  # fmt: skip
    over = {"duration_s": 3.0, "truth.substeps": 5, **QUIET, **errs}
    f_inst = simulate(load_scenario("rich", over))
    f_mean = simulate(load_scenario("rich", {**over, "gyro.sampling": "mean"}))
    np.testing.assert_array_equal(f_mean.truth.q, f_inst.truth.q)
    sc = load_scenario("rich", over)
    t = (f_mean.gyro_t_ns - f_mean.gyro_t_ns[0]) * 1e-9
    h = np.diff(t) / 5
    want = np.mean([body_rates(sc.motion, t[:-1] + j * h) for j in range(5)], axis=0)
    np.testing.assert_allclose(f_mean.gyro[1:], want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f_mean.gyro[0], f_inst.gyro[0], rtol=1e-12)
    np.testing.assert_allclose(f_inst.gyro, body_rates(sc.motion, t), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="gyro.sampling"):
        load_scenario("rich", {"gyro.sampling": "sum"})


def test_initial_attitude_along_rail_and_roll() -> None:
    sc = load_scenario("imef", {"duration_s": 1.0, "initial_roll_deg": 0.0})
    f0 = simulate(sc)
    f30 = simulate(load_scenario("imef", {"duration_s": 1.0, "initial_roll_deg": 30.0}))
    t0 = launch_ns(sc)
    m0 = frames.ecef_to_eci_matrix(t0)
    e = frames.enu_to_ecef_matrix(sc.launch.lat_deg, sc.launch.lon_deg)
    rail = m0 @ e @ np.array([0.0, np.cos(85 * DEG), np.sin(85 * DEG)])
    east = m0 @ e @ np.array([1.0, 0.0, 0.0])
    r0 = Rotation.from_quat(f0.truth.q[0])
    np.testing.assert_allclose(r0.apply([1.0, 0, 0]), rail, atol=1e-12)
    np.testing.assert_allclose(r0.apply([0, 1.0, 0]), east, atol=1e-12)  # roll 0: y horizontal
    r30 = Rotation.from_quat(f30.truth.q[0])
    np.testing.assert_allclose(
        (r0.inv() * r30).as_rotvec(), [30 * DEG, 0, 0], atol=1e-12
    )  # roll is about body x
    # A random roll from the seed otherwise.
    fa = simulate(load_scenario("imef", {"duration_s": 1.0}), seed=1)
    fb = simulate(load_scenario("imef", {"duration_s": 1.0}), seed=2)
    assert fa.meta["initial_roll_deg"] != fb.meta["initial_roll_deg"]
    ra, rb = Rotation.from_quat(fa.truth.q[0]), Rotation.from_quat(fb.truth.q[0])
    np.testing.assert_allclose(ra.apply([1.0, 0, 0]), rb.apply([1.0, 0, 0]), atol=1e-12)


def test_motion_profiles() -> None:
    rich, imef, caper = (load_scenario(n) for n in ("rich", "imef", "caper"))
    t = np.array([0.01, 0.3, 7.7, 123.4])
    w = body_rates(rich.motion, t)
    ref = np.column_stack(
        [
            1000 * np.sin(2 * np.pi * 4 * t),
            500 * np.sin(2 * np.pi * 0.1 * t),
            500 * np.sin(2 * np.pi * 0.15 * t),
        ]
    )
    np.testing.assert_allclose(w / DEG, ref, rtol=1e-12, atol=1e-9)
    # imef: spin 6 rev/s to 240 s then linear to 4; coning 2 deg/s then exp to 80 at 300 s.
    t = np.array([0.0, 100.0, 240.0, 270.0, 300.0])
    w = body_rates(imef.motion, t)
    np.testing.assert_allclose(w[:, 0] / (2 * np.pi), [6, 6, 6, 5, 4], atol=1e-12)
    a = np.hypot(w[:, 1], w[:, 2]) / DEG
    np.testing.assert_allclose(a, [2, 2, 2, 2 * np.sqrt(40.0), 80], rtol=1e-12)
    # The transverse rate turns at lambda = (1 - 0.05) wx in the body y-z plane.
    tt = np.arange(0.0, 300.0, 0.0005)
    ww = body_rates(imef.motion, tt)
    ang = np.unwrap(np.arctan2(-ww[:, 2], ww[:, 1]))
    rate = np.gradient(ang, tt)
    np.testing.assert_allclose(rate[10:-10], 0.95 * ww[10:-10, 0], rtol=1e-4)
    # caper: 1.0 -> 0.5 rev/s and 2 -> 30 deg/s, linear over 1040 s.
    w = body_rates(caper.motion, np.array([0.0, 520.0, 1040.0]))
    np.testing.assert_allclose(w[:, 0] / (2 * np.pi), [1.0, 0.75, 0.5], atol=1e-12)
    np.testing.assert_allclose(np.hypot(w[:, 1], w[:, 2]) / DEG, [2, 16, 30], rtol=1e-12)
    ttc = np.arange(0.0, 1040.0, 0.01)
    wc = body_rates(caper.motion, ttc)
    ang = np.unwrap(np.arctan2(-wc[:, 2], wc[:, 1]))
    np.testing.assert_allclose(np.gradient(ang, ttc)[5:-5], 0.95 * wc[5:-5, 0], rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# determinism, streams, container
# ---------------------------------------------------------------------------------------------


def _arrays(f) -> list[np.ndarray]:
    return [f.gyro, f.mag, f.sun, f.sun_t_ns, f.truth.q, f.lat_deg]


def test_reproducible_for_a_seed_and_different_for_another() -> None:
    sc = load_scenario("imef", {"duration_s": 8.0, "dss.sun_from_s": 0.0})
    a, b, c = simulate(sc, seed=5), simulate(sc, seed=5), simulate(sc, seed=6)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.gyro, c.gyro)
    assert not np.array_equal(a.mag, c.mag)
    assert not np.array_equal(a.truth.q, c.truth.q)
    assert a.meta["seed"] == 5 and c.meta["seed"] == 6
    assert a.meta["scenario_dict"]["seed"] == 5  # the recorded scenario reproduces the flight
    e = simulate(scenario_from_dict(json.loads(json.dumps(a.meta["scenario_dict"]))))
    for x, y in zip(_arrays(a), _arrays(e), strict=True):
        np.testing.assert_array_equal(x, y)
    # The scenario's own seed is used when none is given.
    d = simulate(load_scenario("imef", {"duration_s": 8.0, "dss.sun_from_s": 0.0, "seed": 5}))
    np.testing.assert_array_equal(d.gyro, a.gyro)


def test_noise_streams_are_independent() -> None:
    base = {"duration_s": 8.0, "dss.sun_from_s": 0.0, "initial_roll_deg": 10.0}
    a = simulate(load_scenario("imef", base))
    b = simulate(load_scenario("imef", {**base, "gyro.noise_deg_rt_s": [0.2, 0.2, 0.2]}))
    c = simulate(load_scenario("imef", {**base, "tam.noise_nT": 50.0, "dss.noise_px": 0.5}))
    np.testing.assert_array_equal(a.mag, b.mag)
    np.testing.assert_array_equal(a.sun, b.sun)
    assert not np.array_equal(a.gyro, b.gyro)
    np.testing.assert_array_equal(a.gyro, c.gyro)
    # Same normalised draws, scaled by the new noise level.
    da = a.mag - simulate(load_scenario("imef", {**base, "tam.noise_nT": 0.0})).mag
    dc = c.mag - simulate(load_scenario("imef", {**base, "tam.noise_nT": 0.0})).mag
    np.testing.assert_allclose(dc, da * 50.0 / 190.0, atol=1e-6)


def test_flight_container_and_meta(imef_pair) -> None:
    f, _, _, _ = imef_pair
    n = len(f.gyro_t_ns)
    assert n == 20 * 200 + 1
    assert f.gyro.shape == (n, 3) and f.truth.q.shape == (n, 4) and f.truth.w.shape == (n, 3)
    assert f.gyro_t_ns.dtype == np.int64 and np.all(np.diff(f.gyro_t_ns) == 5_000_000)
    assert f.truth.calibration.shape == (26,)
    assert len(f.pos_t_ns) == 201 and np.all(np.diff(f.pos_t_ns) == 100_000_000)
    assert f.sun.shape == f.sun_t_ns.shape
    assert f.gyro_t_ns[0] == launch_ns(load_scenario("imef"))
    m = f.meta
    assert m["scenario"] == "imef" and m["seed"] == 1
    assert m["counts"] == {"gyro": n, "mag": len(f.mag), "sun": len(f.sun), "pos": 201}
    assert m["scenario_dict"]["duration_s"] == 20.0
    json.dumps(m)
    # gps/fix: climbing near the launch site.
    assert f.alt_m[0] == pytest.approx(0.0, abs=1e-3) and np.all(np.diff(f.alt_m) > 0)
    assert f.lat_deg[0] == pytest.approx(69.2943, abs=1e-9)


def test_caper_clock_offset() -> None:
    f = simulate(load_scenario("caper", {"duration_s": 10.0}))
    sc = load_scenario("caper")
    assert f.gyro_t_ns[0] - launch_ns(sc) == 181 * 10**9
    assert np.all(np.diff(f.gyro_t_ns) == 50_000_000)
    assert f.alt_m[0] > 400e3  # 181 s into a 1360 km flight
    assert len(f.sun) > 3  # sun from the first sample, ~1 reading per second


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, lo, hi", [("rich", 280, 610), ("imef", 1300, 1380), ("caper", 650, 850)]
)
def test_full_scenarios_sun_reading_counts(name: str, lo: int, hi: int) -> None:
    f = simulate(load_scenario(name), seed=1)
    assert lo <= len(f.sun) <= hi
    assert not f.meta["truncated"]


def test_process_noise_form_puts_the_gyro_noise_into_the_truth_rate() -> None:
    """gyro.noise_form = process: noise-free reading of the nominal rate, truth rate = nominal
    - eta (the same eta stream the sensor form adds to the reading), attitude from it."""
    from rocket_ads.estimation.state import CAL_BETA, CAL_MG
    from rocket_ads.sensors.gyro import raw_rate
    from rocket_ads.simulation.scenario import ScenarioError

    over = {"duration_s": 4.0}
    sensor = simulate(load_scenario("imef", over), seed=3)
    proc = simulate(load_scenario("imef", {**over, "gyro.noise_form": "process"}), seed=3)
    cal = sensor.truth.calibration
    m_g, beta = cal[CAL_MG], cal[CAL_BETA]
    w_nom = sensor.truth.w
    eta = w_nom - proc.truth.w
    np.testing.assert_allclose(proc.gyro, raw_rate(w_nom, m_g, beta), rtol=0, atol=1e-12)
    np.testing.assert_allclose(sensor.gyro, raw_rate(w_nom, m_g, beta, eta), rtol=0, atol=1e-12)
    # eta has the gyro's noise level per axis (s_v / sqrt(dT))
    s_v = np.radians([1.4, 0.3, 0.3]) * np.sqrt(200.0)
    np.testing.assert_allclose(eta.std(axis=0), s_v, rtol=0.05)
    r = Rotation.from_quat(proc.truth.q)
    rv = (r[:-1].inv() * r[1:]).as_rotvec()
    np.testing.assert_allclose(rv * 200.0, proc.truth.w[:-1], atol=1e-9, rtol=1e-9)
    with pytest.raises(ScenarioError, match="noise_form"):
        load_scenario("imef", {"gyro.noise_form": "reading"}).validate()
    with pytest.raises(ScenarioError, match="substeps"):
        load_scenario("imef", {"gyro.noise_form": "process", "truth.substeps": 4}).validate()
