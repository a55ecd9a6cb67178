"""ReferenceModel: interpolation along a ballistic track, frames, span checks, astropy oracle."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
import ppigrf
import pytest

from rocket_ads.reference import ReferenceModel
from rocket_ads.reference.field import field_eci
from rocket_ads.reference.frames import (
    ecef_to_eci_matrix,
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
)
from rocket_ads.reference.sun import sun_eci, sun_visible

from .conftest import utc_time

NS = 1_000_000_000
pytestmark = pytest.mark.filterwarnings("ignore::erfa.ErfaWarning")
T0 = int(datetime(2026, 3, 1, 9, 30, tzinfo=UTC).timestamp()) * NS


def ballistic_track(t_ns: np.ndarray, t0_ns: int = T0) -> tuple[np.ndarray, ...]:
    """Geodetic lat, lon, alt of a 600 s, ~300 km apogee flight from Andoya (flat-Earth ENU)."""
    s = (t_ns - t0_ns) * 1e-9
    lat0, lon0 = 69.294, 16.020
    enu = np.stack([150.0 * s, 450.0 * s, 2400.0 * s - 0.5 * 9.81 * s * s + 20.0], -1)
    r = geodetic_to_ecef(lat0, lon0, 0.0) + enu @ enu_to_ecef_matrix(lat0, lon0).T
    return ecef_to_geodetic(r)


@pytest.fixture(scope="module")
def track() -> tuple[ReferenceModel, np.ndarray]:
    t = T0 + np.arange(0, 600 * NS + 1, NS // 10, dtype=np.int64)  # gps/fix at 10 Hz
    lat, lon, alt = ballistic_track(t)
    return ReferenceModel(t, lat, lon, alt), t


def test_field_interpolation_within_1_nT(track: Any) -> None:
    rm, t = track
    rng = np.random.default_rng(0)
    tq = np.sort(rng.integers(t[0], t[-1], 3000)).astype(np.int64)
    lat, lon, alt = ballistic_track(tq)
    direct = field_eci(tq, lat, lon, alt, epoch=rm.epoch)
    err = np.linalg.norm(rm.field_eci(tq) - direct, axis=-1)
    assert err.max() < 1.0
    # The field changes a lot along the track (so the interpolation is doing real work).
    assert np.ptp(np.linalg.norm(direct, axis=-1)) > 5000.0


def test_position_eci(track: Any) -> None:
    rm, t = track
    tq = t[:-1] + 37_000_000
    lat, lon, alt = ballistic_track(tq)
    r_direct = np.einsum("nij,nj->ni", ecef_to_eci_matrix(tq), geodetic_to_ecef(lat, lon, alt))
    np.testing.assert_allclose(rm.position_eci(tq), r_direct, atol=1e-3)
    np.testing.assert_allclose(
        rm.position_ecef(t), geodetic_to_ecef(*ballistic_track(t)), atol=1e-6
    )


def test_sun_accessors_match_direct(track: Any) -> None:
    rm, t = track
    np.testing.assert_array_equal(rm.sun_eci(t[::50]), sun_eci(t[::50]))
    vis = rm.sun_visible(t)
    direct = sun_visible(rm.position_eci(t), sun_eci(t), ecef_to_eci_matrix(t)[:, :, 2])
    np.testing.assert_array_equal(vis, direct)
    assert vis.all()  # March morning at Andoya: the sun is up


def test_polar_night_ground_vs_altitude() -> None:
    # 2025-12-21 10:45 UTC at Andoya: the sun is ~2.7 deg below the horizon on the ground, but
    # visible from 150 km (horizon dip ~12 deg).
    t0 = int(datetime(2025, 12, 21, 10, 45, tzinfo=UTC).timestamp()) * NS
    t = t0 + np.array([0, NS], dtype=np.int64)
    ground = ReferenceModel(t, [69.29] * 2, [16.02] * 2, [0.0] * 2)
    high = ReferenceModel(t, [69.29] * 2, [16.02] * 2, [1.5e5] * 2)
    assert not ground.sun_visible(t).any()
    assert high.sun_visible(t).all()
    up = ecef_to_eci_matrix(t0) @ enu_to_ecef_matrix(69.29, 16.02)[:, 2]
    elev = np.degrees(np.arcsin(up @ sun_eci(t0)))
    assert -4.0 < elev < -1.0


def test_span_and_tolerance(track: Any) -> None:
    rm, t = track
    rm.field_eci(np.array([t[0] - NS, t[-1] + NS]))  # 1 s tolerance
    for bad in (t[0] - NS - 1, t[-1] + NS + 1):
        for fn in (rm.field_eci, rm.position_eci, rm.sun_eci, rm.sun_visible):
            with pytest.raises(ValueError, match="position span"):
                fn(np.array([t[5], bad]))


def test_unsorted_and_duplicate_samples(track: Any) -> None:
    rm, t = track
    lat, lon, alt = ballistic_track(t)
    perm = np.random.default_rng(1).permutation(t.size)
    idx = np.concatenate([perm, perm[:20]])
    rm2 = ReferenceModel(t[idx], lat[idx], lon[idx], alt[idx])
    tq = t[3:-3] + 12_345_678
    np.testing.assert_allclose(rm2.field_eci(tq), rm.field_eci(tq), atol=1e-9)
    assert rm2.epoch == rm.epoch == datetime(2026, 3, 1, 9, 30)


def test_bad_inputs() -> None:
    t = T0 + np.arange(3, dtype=np.int64) * NS
    with pytest.raises(ValueError, match="at least two"):
        ReferenceModel(t[:1], [0.0], [0.0], [0.0])
    with pytest.raises(ValueError, match="at least two"):
        ReferenceModel([T0, T0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="length"):
        ReferenceModel(t, [0.0, 1.0], [0.0] * 3, [0.0] * 3)
    with pytest.raises(ValueError, match="finite"):
        ReferenceModel(t, [0.0, np.nan, 1.0], [0.0] * 3, [0.0] * 3)
    with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
        ReferenceModel(t + 10 * 365 * 86400 * NS, [0.0] * 3, [0.0] * 3, [0.0] * 3)


def test_sun_field_angle_against_astropy(astropy_offline: Any, track: Any) -> None:
    """Angle between the two reference vectors, built independently with astropy + igrf_gc."""
    from astropy import units as u
    from astropy.coordinates import GCRS, ITRS, CartesianRepresentation, EarthLocation, get_sun

    rm, t = track
    tq = t[::600]
    lat, lon, alt = ballistic_track(tq)
    loc = EarthLocation.from_geodetic(lon * u.deg, lat * u.deg, alt * u.m)
    r = np.stack([loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)], -1)
    rad = np.linalg.norm(r, axis=-1)
    th, ph = np.arccos(r[:, 2] / rad), np.arctan2(r[:, 1], r[:, 0])
    br, bt, bp = (x[0] for x in ppigrf.igrf_gc(rad / 1e3, np.degrees(th), np.degrees(ph), rm.epoch))
    st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    b_ecef = (
        br[:, None] * np.stack([st * cp, st * sp, ct], -1)
        + bt[:, None] * np.stack([ct * cp, ct * sp, -st], -1)
        + bp[:, None] * np.stack([-sp, cp, np.zeros_like(sp)], -1)
    )
    time = utc_time(astropy_offline, tq)
    b_gcrs = (
        ITRS(CartesianRepresentation(b_ecef.T * u.m), obstime=time)
        .transform_to(GCRS(obstime=time))
        .cartesian.xyz.to_value(u.m)
        .T
    )
    s_gcrs = get_sun(time).cartesian.xyz.value.T

    def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        c = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        return np.degrees(np.arccos(np.clip(c, -1, 1)))

    ref = angle(s_gcrs, b_gcrs)
    mine = angle(rm.sun_eci(tq), rm.field_eci(tq))
    assert np.max(np.abs(mine - ref)) < 0.01
    # And each vector on its own is close to astropy's GCRS.
    assert angle(rm.field_eci(tq), b_gcrs).max() < 0.005
