"""Sun direction in J2000 against astropy's GCRS, and Earth occultation geometry."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
import pytest

from rocket_ads.reference.frames import (
    WGS84_A,
    WGS84_B,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    precession_iau76,
)
from rocket_ads.reference.sun import sun_eci, sun_mod, sun_mod_almanac, sun_visible

from .conftest import utc_time

NS = 1_000_000_000
pytestmark = pytest.mark.filterwarnings("ignore::erfa.ErfaWarning")


def _stamp(y: int, mo: int, d: int, h: int = 0, mi: int = 0, s: int = 0) -> int:
    return int(datetime(y, mo, d, h, mi, s, tzinfo=UTC).timestamp()) * NS


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def _astropy_sun_gcrs(time_cls: Any, t_ns: np.ndarray) -> np.ndarray:
    from astropy.coordinates import get_sun

    xyz = get_sun(utc_time(time_cls, t_ns)).cartesian.xyz.value.T
    return xyz / np.linalg.norm(xyz, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def dates_2000_2030() -> np.ndarray:
    rng = np.random.default_rng(11)
    return rng.integers(_stamp(2000, 1, 1), _stamp(2031, 1, 1), 60).astype(np.int64)


def test_sun_within_001_deg_of_astropy_gcrs(astropy_offline: Any, dates_2000_2030: Any) -> None:
    ref = _astropy_sun_gcrs(astropy_offline, dates_2000_2030)
    err = _angle_deg(sun_eci(dates_2000_2030), ref)
    assert err.max() < 0.01


def test_sun_dense_over_the_whole_range(astropy_offline: Any) -> None:
    # Every ~2.4 days from 1900 to 2030: the worst case, not a lucky sample.
    t_ns = np.linspace(_stamp(1900, 1, 1), _stamp(2030, 12, 31), 20000).astype(np.int64)
    ref = _astropy_sun_gcrs(astropy_offline, t_ns)
    err = _angle_deg(sun_eci(t_ns), ref)
    assert err.max() < 0.009
    assert err.mean() < 0.004
    # The bare Almanac formula is the 0.01-deg class the spec names (slightly above here).
    alm = np.einsum("...ji,...j->...i", precession_iau76(t_ns), sun_mod_almanac(t_ns))
    err_alm = _angle_deg(alm, ref)
    assert err_alm.max() < 0.013
    assert err.max() < err_alm.max()


def test_of_date_vector_is_not_j2000(astropy_offline: Any) -> None:
    # Skipping the precession step costs ~0.36 deg in 2026 (MODEL.md section 10).
    t_ns = np.array([_stamp(2026, m, 1) for m in range(1, 13)], dtype=np.int64)
    ref = _astropy_sun_gcrs(astropy_offline, t_ns)
    err_mod = _angle_deg(sun_mod(t_ns), ref)
    assert np.all(err_mod > 0.1) and err_mod.max() > 0.3
    assert _angle_deg(sun_eci(t_ns), ref).max() < 0.01


def test_sun_is_unit_and_vectorised() -> None:
    t = np.array([[_stamp(2010, 1, 1), _stamp(2020, 6, 21)]] * 3, dtype=np.int64)
    s = sun_eci(t)
    assert s.shape == (3, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(s, axis=-1), 1.0, atol=1e-15)
    # Around the June solstice the declination is ~ +23.44 deg.
    dec = np.degrees(np.arcsin(s[0, 1, 2]))
    assert 23.3 < dec < 23.5


def test_sun_out_of_range_raises() -> None:
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        sun_eci(_stamp(2031, 1, 1))
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        sun_eci(np.array([_stamp(2020, 1, 1), _stamp(1899, 12, 31)]))


# --- occultation -----------------------------------------------------------------------------


def _brute_force_visible(r: np.ndarray, s: np.ndarray, pole: np.ndarray) -> bool:
    """Independent oracle: march along the ray and test the ellipsoid's implicit equation."""
    s = s / np.linalg.norm(s)
    lengths = np.linspace(0.0, 3e7, 300001)[1:]  # 100 m steps
    pts = r[None, :] + lengths[:, None] * s[None, :]
    z = pts @ pole
    rho2 = np.sum(pts * pts, axis=1) - z * z
    return not np.any(rho2 / WGS84_A**2 + z * z / WGS84_B**2 < 1.0)


def test_occultation_constructed_geometries() -> None:
    d = 2.0 * WGS84_A
    cases = [
        ([d, 0, 0], [-1, 0, 0], False),  # sun behind the Earth
        ([d, 0, 0], [1, 0, 0], True),  # sun in front
        ([d, 0, 0], [0, 1, 0], True),  # sun perpendicular to the radius
        ([-d, WGS84_A + 10.0, 0], [1, 0, 0], True),  # grazing 10 m above the equator
        ([-d, WGS84_A - 10.0, 0], [1, 0, 0], False),  # 10 m below the limb
        ([-d, 0, WGS84_B + 10.0], [1, 0, 0], True),  # over the pole: ellipsoid, not sphere
        ([-d, 0, WGS84_B - 10.0], [1, 0, 0], False),
        ([d, 0, 0], [-1, 0.49, 0], False),
        ([d, 0, 0], [-1, 0.60, 0], True),  # tangent at 1/sqrt(3) ~ 0.577
    ]
    r = np.array([c[0] for c in cases], dtype=float)
    s = np.array([c[1] for c in cases], dtype=float)
    expected = np.array([c[2] for c in cases])
    np.testing.assert_array_equal(sun_visible(r, s), expected)
    # The sphere of the equatorial radius would block the polar grazing ray.
    assert WGS84_B + 10.0 < WGS84_A


def test_occultation_with_tilted_pole_matches_brute_force() -> None:
    rng = np.random.default_rng(21)
    pole = np.array([0.0, np.sin(0.3), np.cos(0.3)])
    n = 40
    dirs = rng.normal(size=(n, 3))
    r = dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * rng.uniform(6.4e6, 1.2e7, (n, 1))
    s = rng.normal(size=(n, 3))
    got = sun_visible(r, s, pole)
    for k in range(n):
        assert got[k] == _brute_force_visible(r[k], s[k], pole), k
    assert 0 < got.sum() < n


def test_on_the_pad_the_horizon_decides() -> None:
    lat, lon = 69.29, 16.02
    r = geodetic_to_ecef(lat, lon, 0.0)
    e = enu_to_ecef_matrix(lat, lon)
    for elev_deg, vis in ((0.5, True), (-0.5, False), (45.0, True), (-45.0, False)):
        el = np.radians(elev_deg)
        s_enu = np.array([0.0, np.cos(el), np.sin(el)])
        assert bool(sun_visible(r, e @ s_enu)) is vis
        # Slightly below the surface (numerical noise) the answer is the same.
        assert bool(sun_visible(r * (1 - 1e-12), e @ s_enu)) is vis


def test_visible_broadcasts() -> None:
    r = np.zeros((5, 2, 3))
    r[..., 0] = 7e6
    s = np.array([1.0, 0.0, 0.0])
    assert sun_visible(r, s).shape == (5, 2)
    assert sun_visible(r, -s).sum() == 0
