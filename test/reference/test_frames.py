"""Frames: GMST (IAU-82), precession (IAU-76), ECEF -> eci (J2000) against astropy/erfa, WGS-84."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import erfa
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocket_ads.reference.frames import (
    WGS84_A,
    WGS84_B,
    ecef_to_eci_matrix,
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    gmst_iau82,
    precession_iau76,
    rot1,
    rot2,
    rot3,
)
from rocket_ads.reference.time import jd_tt

from .conftest import utc_time

NS = 1_000_000_000
pytestmark = pytest.mark.filterwarnings("ignore::erfa.ErfaWarning")


def _stamp(y: int, mo: int, d: int, h: int = 0, mi: int = 0, s: int = 0) -> int:
    return int(datetime(y, mo, d, h, mi, s, tzinfo=UTC).timestamp()) * NS


def _stamps(n: int, seed: int = 1, y0: int = 2000, y1: int = 2031) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(_stamp(y0, 1, 1), _stamp(y1, 1, 1), n).astype(np.int64)


def test_elementary_rotations_are_frame_rotations() -> None:
    # A frame rotated by +a about an axis sees a fixed vector rotated by -a (SciPy is active).
    a = np.array([0.3, -1.2])
    for fn, axis in ((rot1, "x"), (rot2, "y"), (rot3, "z")):
        expected = Rotation.from_euler(axis, -a[:, None]).as_matrix()
        np.testing.assert_allclose(fn(a), expected, atol=1e-15)


def test_gmst_against_astropy_iau1982(astropy_offline: Any) -> None:
    # From 1972 (before, astropy's "rubber-second" UTC is not the Unix-time UTC of stamps).
    t_ns = _stamps(60, y0=1972)
    t = utc_time(astropy_offline, t_ns)
    ref = t.sidereal_time("mean", longitude=0.0, model="IAU1982").rad
    d = np.angle(np.exp(1j * (gmst_iau82(t_ns) - ref)))
    assert np.max(np.abs(d)) < 1e-9  # rad, ~0.2 mas


def test_gmst_against_erfa_over_the_whole_range() -> None:
    t_ns = _stamps(100, seed=2, y0=1900)
    days, rem = np.divmod(t_ns, 86400 * NS)
    ref = erfa.gmst82(2440587.5 + days, rem / (86400 * NS))
    d = np.angle(np.exp(1j * (gmst_iau82(t_ns) - ref)))
    assert np.max(np.abs(d)) < 1e-9
    g = gmst_iau82(t_ns)
    assert np.all((g >= 0) & (g < 2 * np.pi))


def test_gmst_rate_is_sidereal() -> None:
    t = _stamp(2026, 3, 1)
    d = np.angle(np.exp(1j * (gmst_iau82(t + 3600 * NS) - gmst_iau82(t))))
    assert d == pytest.approx(2 * np.pi / 86164.0905 * 3600, rel=1e-7)


def test_precession_against_erfa_pmat76() -> None:
    t_ns = _stamps(40, y0=1900)
    ref = np.array([erfa.pmat76(2451545.0, jd - 2451545.0) for jd in jd_tt(t_ns)])
    np.testing.assert_allclose(precession_iau76(t_ns), ref, rtol=0, atol=1e-13)


def test_precession_polynomial_at_one_century() -> None:
    # Lieske et al. (1977) angles at t = +1 century (sums of the published coefficients), as
    # an independent build of P from the SciPy rotation convention.
    zeta, z, theta = (
        np.radians(x / 3600.0)
        for x in (
            2306.2181 + 0.30188 + 0.017998,
            2306.2181 + 1.09468 + 0.018203,
            2004.3109 - 0.42665 - 0.041833,
        )
    )
    # Frame rotation R3(a) is the active rotation by -a: P = Rz(z) Ry(-theta) Rz(zeta).
    p = Rotation.from_euler("ZYZ", [z, -theta, zeta]).as_matrix()
    np.testing.assert_allclose(p, erfa.pmat76(2451545.0, 36525.0), atol=1e-12)
    t = _stamp(2030, 12, 31)
    jd = float(jd_tt(t))
    np.testing.assert_allclose(
        precession_iau76(t), erfa.pmat76(2451545.0, jd - 2451545.0), atol=1e-14
    )


def test_ecef_to_eci_against_astropy_gcrs(astropy_offline: Any) -> None:
    from astropy import units as u
    from astropy.coordinates import GCRS, ITRS, CartesianRepresentation

    t_ns = np.repeat(_stamps(12, seed=3), 4)
    vecs = np.tile(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, -0.48, 0.64]]), (12, 1))
    t = utc_time(astropy_offline, t_ns)
    itrs = ITRS(CartesianRepresentation((vecs * 7e6).T * u.m), obstime=t)
    ref = itrs.transform_to(GCRS(obstime=t)).cartesian.xyz.to_value(u.m).T
    mine = np.einsum("nij,nj->ni", ecef_to_eci_matrix(t_ns), vecs * 7e6)
    cosang = np.sum(ref * mine, 1) / np.linalg.norm(ref, axis=1) / np.linalg.norm(mine, axis=1)
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    assert ang.max() < 0.005
    m = ecef_to_eci_matrix(t_ns)
    np.testing.assert_allclose(
        m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-14)


def test_eci_differs_from_true_of_date_by_precession() -> None:
    # In 2026 the mean equator of date is ~0.36 deg from J2000: the J2000 frame is not of-date.
    t = _stamp(2026, 6, 1)
    p = precession_iau76(t)
    angle = np.degrees(np.arccos((np.trace(p) - 1) / 2))
    assert 0.33 < angle < 0.39
    m = ecef_to_eci_matrix(t)
    # The Earth's pole in eci is P^T z, tilted from the J2000 z axis by theta_A.
    np.testing.assert_allclose(m[:, 2], p.T[:, 2], atol=1e-15)


def test_geodetic_to_ecef_known_points() -> None:
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [WGS84_A, 0, 0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 90.0, 100.0), [0, WGS84_A + 100, 0], atol=1e-8)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0, 0, WGS84_B], atol=1e-8)
    np.testing.assert_allclose(
        geodetic_to_ecef(-90.0, 10.0, 50.0), [0, 0, -WGS84_B - 50], atol=1e-8
    )


def test_geodetic_against_erfa() -> None:
    rng = np.random.default_rng(5)
    lat = rng.uniform(-90, 90, 300)
    lon = rng.uniform(-180, 180, 300)
    alt = rng.uniform(-1e3, 1.5e6, 300)
    ref = erfa.gd2gc(1, np.radians(lon), np.radians(lat), alt)
    np.testing.assert_allclose(geodetic_to_ecef(lat, lon, alt), ref, rtol=0, atol=1e-6)


def test_geodetic_round_trip() -> None:
    rng = np.random.default_rng(6)
    lat = np.concatenate([rng.uniform(-90, 90, 500), [90.0, -90.0, 0.0, 89.9999999]])
    lon = np.concatenate([rng.uniform(-179.9, 179.9, 500), [0.0, 0.0, 45.0, 120.0]])
    alt = np.concatenate([rng.uniform(-5e3, 2e6, 500), [1e3, 0.0, 3e5, 1e4]])
    la, lo, h = ecef_to_geodetic(geodetic_to_ecef(lat, lon, alt))
    np.testing.assert_allclose(la, lat, atol=1e-10)
    np.testing.assert_allclose(h, alt, atol=1e-6)
    ok = np.abs(lat) < 89.99
    np.testing.assert_allclose(lo[ok], lon[ok], atol=1e-10)
    r = geodetic_to_ecef(lat, lon, alt).reshape(4, -1, 3)
    assert ecef_to_geodetic(r)[0].shape == r.shape[:-1]


def test_enu_matrix_is_the_geodetic_frame() -> None:
    rng = np.random.default_rng(7)
    lat = rng.uniform(-89, 89, 50)
    lon = rng.uniform(-180, 180, 50)
    e = enu_to_ecef_matrix(lat, lon)
    np.testing.assert_allclose(np.linalg.det(e), 1.0, atol=1e-14)
    # Finite differences of the geodetic->ECEF map give the directions of east, north, up.
    h = 1e-6
    r0 = geodetic_to_ecef(lat, lon, 1000.0)
    for col, dr in (
        (0, geodetic_to_ecef(lat, lon + h, 1000.0) - r0),
        (1, geodetic_to_ecef(lat + h, lon, 1000.0) - r0),
        (2, geodetic_to_ecef(lat, lon, 1000.0 + 1.0) - r0),
    ):
        u = dr / np.linalg.norm(dr, axis=-1, keepdims=True)
        np.testing.assert_allclose(e[..., :, col], u, atol=1e-7)
