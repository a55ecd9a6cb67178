"""IGRF-14 field: ppigrf wiring (argument order, units, shapes), ENU/ECEF/eci rotations."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import ppigrf
import pytest

from rocket_ads.reference.field import field_eci, igrf_ecef, igrf_enu, resolve_epoch
from rocket_ads.reference.frames import ecef_to_eci_matrix, enu_to_ecef_matrix, geodetic_to_ecef

NS = 1_000_000_000


def _stamp(y: int, mo: int, d: int, h: int = 0, mi: int = 0, s: int = 0) -> int:
    return int(datetime(y, mo, d, h, mi, s, tzinfo=UTC).timestamp()) * NS


LAT = np.array([69.29, -33.9, 5.0, 78.2, -75.0])
LON = np.array([16.02, 18.4, -52.8, 15.6, 123.3])
ALT = np.array([0.0, 1.2e5, 3.5e5, 8e4, 2e4])


def test_igrf_enu_matches_ppigrf_point_by_point() -> None:
    t = _stamp(2026, 3, 1, 12)
    b = igrf_enu(t, LAT, LON, ALT)
    assert b.shape == (5, 3)
    for k in range(5):
        be, bn, bu = ppigrf.igrf(LON[k], LAT[k], ALT[k] / 1e3, datetime(2026, 3, 1, 12))
        np.testing.assert_allclose(b[k], [be[0], bn[0], bu[0]], atol=1e-9)
    # Physical sanity: 20-70 uT everywhere, pointing down in the north, up in the south.
    mag = np.linalg.norm(b, axis=-1)
    assert np.all((mag > 2e4) & (mag < 7e4))
    assert b[0, 2] < -4e4 and b[4, 2] > 3e4


def test_ecef_field_against_ppigrf_geocentric_spherical() -> None:
    # Independent path: geocentric r, colatitude, longitude of my ECEF point -> igrf_gc.
    t = _stamp(2015, 7, 1)
    r = geodetic_to_ecef(LAT, LON, ALT)
    rad = np.linalg.norm(r, axis=-1)
    theta = np.arccos(r[:, 2] / rad)
    phi = np.arctan2(r[:, 1], r[:, 0])
    br, bth, bph = (
        x[0]
        for x in ppigrf.igrf_gc(rad / 1e3, np.degrees(theta), np.degrees(phi), datetime(2015, 7, 1))
    )
    st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    e_r = np.stack([st * cp, st * sp, ct], -1)
    e_t = np.stack([ct * cp, ct * sp, -st], -1)
    e_p = np.stack([-sp, cp, np.zeros_like(sp)], -1)
    ref = br[:, None] * e_r + bth[:, None] * e_t + bph[:, None] * e_p
    np.testing.assert_allclose(igrf_ecef(t, LAT, LON, ALT), ref, atol=0.5)


def test_field_eci_rotates_back_to_ppigrf_enu() -> None:
    rng = np.random.default_rng(3)
    t = rng.integers(_stamp(2000, 1, 1), _stamp(2030, 1, 1), 5).astype(np.int64)
    ep = datetime(2024, 5, 5)
    b_eci = field_eci(t, LAT, LON, ALT, epoch=ep)
    m = ecef_to_eci_matrix(t)
    e = enu_to_ecef_matrix(LAT, LON)
    back = np.einsum("nji,nj->ni", e, np.einsum("nji,nj->ni", m, b_eci))
    be, bn, bu = ppigrf.igrf(LON, LAT, ALT / 1e3, ep)
    np.testing.assert_allclose(back, np.stack([be[0], bn[0], bu[0]], -1), atol=1.0)
    # The rotation matters: eci and ECEF components differ by far more than 1 nT.
    assert np.all(np.linalg.norm(b_eci - igrf_ecef(t, LAT, LON, ALT, ep), axis=-1) > 100.0)


def test_default_epoch_is_the_earliest_stamp() -> None:
    t = np.array([_stamp(2020, 6, 1), _stamp(2010, 1, 1)], dtype=np.int64)
    assert resolve_epoch(t) == datetime(2010, 1, 1)
    np.testing.assert_allclose(
        igrf_enu(t, 60.0, 10.0, 0.0), igrf_enu(t, 60.0, 10.0, 0.0, datetime(2010, 1, 1))
    )
    # Secular variation: a decade changes the field by far more than 1 nT.
    d = igrf_enu(t[0], 60.0, 10.0, 0.0) - igrf_enu(t[1], 60.0, 10.0, 0.0)
    assert np.linalg.norm(d) > 100.0
    aware = datetime(2010, 1, 1, 1, tzinfo=UTC)
    assert resolve_epoch(t, aware) == datetime(2010, 1, 1, 1)


def test_secular_variation_continues_linearly_past_2030() -> None:
    def b(y: int, m: int, d: int) -> np.ndarray:
        return igrf_enu(_stamp(2026, 1, 1), LAT, LON, ALT, datetime(y, m, d))

    b0, b1, b2 = b(2029, 1, 1), b(2030, 1, 1), b(2030, 12, 31)
    # 2029 -> 2030 is 365 days, 2030-01-01 -> 2030-12-31 is 364 days.
    np.testing.assert_allclose(b2 - b1, (b1 - b0) * 364 / 365, atol=1e-6)
    assert np.linalg.norm(b2 - b1) > 1.0


def test_shapes_broadcast() -> None:
    t = np.full((4,), _stamp(2022, 2, 2), dtype=np.int64)
    assert igrf_enu(t, 50.0, 5.0, 1e3).shape == (4, 3)
    assert field_eci(t, 50.0, 5.0, 1e3).shape == (4, 3)
    assert field_eci(t[0], LAT[:, None], LON[None, :], 0.0).shape == (5, 5, 3)


def test_out_of_range_raises() -> None:
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        igrf_enu(_stamp(2031, 1, 2), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        field_eci(_stamp(2020, 1, 2), 0.0, 0.0, 0.0, epoch=datetime(2031, 6, 1))
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        field_eci(_stamp(1899, 1, 2), 0.0, 0.0, 0.0, epoch=datetime(1950, 6, 1))
