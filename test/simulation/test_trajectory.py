"""Ballistic trajectory: apogee shaping, launch state, conservation laws, end of flight."""

from __future__ import annotations

import numpy as np
import pytest

from rocket_ads.reference import frames
from rocket_ads.simulation.trajectory import MU_EARTH, ballistic, shaped_trajectory

LAUNCH = 1_120_996_800 * 10**9  # 2005-07-10 12:00 UTC
SITE = (69.2943, 16.02, 0.0)
OMEGA_E = 7.2921158553e-5  # rad/s, IAU-82 GMST rate (independent constant)


@pytest.fixture(scope="module")
def traj110():
    return shaped_trajectory(LAUNCH, *SITE, 85.0, 0.0, 110e3, t_max_s=301.0, min_alt_m=2000.0)


def _sec(t_s: np.ndarray) -> np.ndarray:
    return LAUNCH + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def test_apogee_matches_request_on_an_independent_grid(traj110) -> None:
    t = np.arange(100.0, 200.0, 0.01)
    alt = traj110.geodetic(_sec(t))[2]
    assert alt.max() == pytest.approx(110e3, abs=0.5)
    assert traj110.apogee_m == pytest.approx(110e3, abs=0.1)
    # Drag-free 110 km at 85 deg: ~1.46 km/s, apogee ~150 s, ~4-5 km up at 300 s.
    assert 1400 < traj110.rail_speed_mps < 1530
    assert 140 < traj110.apogee_s < 160
    assert 1_000 < traj110.geodetic(_sec(300.0))[2] < 10_000


def test_energy_and_angular_momentum_conserved(traj110) -> None:
    t = np.linspace(0.0, 300.0, 301)
    r, v = traj110.state_eci(_sec(t))
    e = 0.5 * np.sum(v * v, -1) - MU_EARTH / np.linalg.norm(r, axis=-1)
    h = np.cross(r, v)
    assert np.ptp(e) < 1e-6 * abs(e[0])
    assert np.max(np.linalg.norm(h - h[0], axis=-1)) < 1e-8 * np.linalg.norm(h[0])
    # Gravity only: the acceleration from the dense output is -mu r/|r|^3.
    dt = 0.05
    r_p = traj110.r_eci(_sec(t[1:-1] + dt))
    r_m = traj110.r_eci(_sec(t[1:-1] - dt))
    acc = (r_p - 2 * r[1:-1] + r_m) / dt**2
    g = -MU_EARTH * r[1:-1] / np.linalg.norm(r[1:-1], axis=-1, keepdims=True) ** 3
    assert np.max(np.linalg.norm(acc - g, axis=-1)) < 1e-4


def test_launch_state_rail_and_earth_rotation(traj110) -> None:
    r0_ecef = frames.geodetic_to_ecef(*SITE)
    m0 = frames.ecef_to_eci_matrix(LAUNCH)
    np.testing.assert_allclose(traj110.r0_eci, m0 @ r0_ecef, atol=1e-6)
    # Site velocity = Earth rotation: |v| = omega p, horizontal (perpendicular to the pole).
    v_site = traj110.v0_eci - traj110.rail_speed_mps * traj110.rail_eci
    p = np.hypot(r0_ecef[0], r0_ecef[1])
    assert np.linalg.norm(v_site) == pytest.approx(OMEGA_E * p, rel=1e-6)
    pole = m0 @ np.array([0.0, 0.0, 1.0])
    assert abs(v_site @ pole) < 1e-6 * np.linalg.norm(v_site)
    # Eastward: along the local east direction in eci.
    lat, lon = np.radians(SITE[0]), np.radians(SITE[1])
    east = m0 @ np.array([-np.sin(lon), np.cos(lon), 0.0])
    assert v_site @ east == pytest.approx(np.linalg.norm(v_site), rel=1e-9)
    # Rail: 85 deg above the horizon towards north.
    up = m0 @ np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    north = np.cross(up, east)
    u = traj110.rail_eci
    assert np.degrees(np.arcsin(u @ up)) == pytest.approx(85.0, abs=1e-9)
    assert abs(u @ east) < 1e-12 and u @ north > 0
    # Ground-relative velocity at launch is along the rail (finite difference in ECEF).
    t = np.array([0.0, 0.002])
    rs = traj110.r_eci(_sec(t))
    ms = frames.ecef_to_eci_matrix(_sec(t))
    re = np.einsum("nji,nj->ni", ms, rs)
    v_ground = (re[1] - re[0]) / 0.002
    u_ecef = m0.T @ u
    np.testing.assert_allclose(v_ground, traj110.rail_speed_mps * u_ecef, atol=0.05)


def test_flight_ends_at_min_altitude() -> None:
    tr = ballistic(LAUNCH, *SITE, 85.0, 0.0, 1400.0, t_max_s=None, min_alt_m=3000.0)
    assert tr.end_s > tr.apogee_s
    assert tr.altitude_s(tr.end_s) == pytest.approx(3000.0, abs=0.01)
    t = np.linspace(tr.apogee_s, tr.end_s, 200)
    assert np.all(tr.altitude_s(t) >= 3000.0 - 0.01)
    # With an earlier requested end the flight stops there instead.
    tr2 = ballistic(LAUNCH, *SITE, 85.0, 0.0, 1400.0, t_max_s=100.0)
    assert tr2.end_s == pytest.approx(100.0)


def test_high_apogee_caper_like() -> None:
    t0 = (10612 * 86400 + 6 * 3600 + 13 * 60 + 30) * 10**9
    tr = shaped_trajectory(t0, *SITE, 85.0, 0.0, 1.36e6, t_max_s=1222.0)
    assert tr.apogee_m == pytest.approx(1.36e6, abs=0.5)
    t = np.linspace(tr.apogee_s - 5, tr.apogee_s + 5, 1001)
    alt = tr.altitude_s(t)
    assert alt.max() == pytest.approx(1.36e6, abs=0.5)
    assert tr.end_s == pytest.approx(1222.0)  # still high up at the end of the record
    assert tr.altitude_s(1221.0) > 50e3
