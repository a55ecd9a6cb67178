"""Inertial and Earth frames: the project's ``eci`` frame is **J2000/EME2000** (MODEL.md §1, §10).

``eci`` is the mean equator and equinox of J2000.0, reached from the Earth-fixed frame (ECEF,
WGS-84 axes) by the IAU-1982 Greenwich mean sidereal time and the IAU-1976 precession:

    r_eci = M r_ecef,      M = P^T R3(-GMST),

with ``R3(a) = [[cos a, sin a, 0], [-sin a, cos a, 0], [0, 0, 1]]`` (a frame rotation about
z) and ``P`` the precession matrix, ``r_mean_of_date = P r_J2000``.  Nutation (at most
~0.003 deg of axis tilt), polar motion (< 0.0002 deg), the ICRS frame bias (0.000007 deg) and
UT1 - UTC (taken as zero, < 0.004 deg of Earth rotation) are neglected, so ``eci`` agrees with
GCRS to within about 0.005 deg (INTERFACES.md "Frames").

Geodetic coordinates are WGS-84 (``a = 6378137 m``, ``f = 1/298.257223563``): geodetic
latitude and longitude in degrees, ellipsoidal height in metres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.reference.time import (
    J2000_UNIX_S,
    centuries_tt_since_j2000,
    check_range,
)

Array = NDArray[np.float64]

__all__ = [
    "WGS84_A",
    "WGS84_F",
    "WGS84_B",
    "WGS84_E2",
    "rot1",
    "rot2",
    "rot3",
    "gmst_iau82",
    "precession_angles_iau76",
    "precession_iau76",
    "ecef_to_eci_matrix",
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "enu_to_ecef_matrix",
]

#: WGS-84 semi-major axis [m].
WGS84_A = 6378137.0
#: WGS-84 flattening.
WGS84_F = 1.0 / 298.257223563
#: WGS-84 semi-minor axis [m].
WGS84_B = WGS84_A * (1.0 - WGS84_F)
#: WGS-84 first eccentricity squared.
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

_ARCSEC = np.pi / (180.0 * 3600.0)
_NS = 1_000_000_000
_DAY_NS = 86_400 * _NS
_CENTURY_NS = 36_525 * _DAY_NS


def _rot(angle: ArrayLike, axis: int) -> Array:
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = s
    out[..., j, i] = -s
    return out


def rot1(angle: ArrayLike) -> Array:
    """Frame rotation about x, ``[[1,0,0],[0,c,s],[0,-s,c]]``; shape ``(..., 3, 3)``."""
    return _rot(angle, 0)


def rot2(angle: ArrayLike) -> Array:
    """Frame rotation about y, ``[[c,0,-s],[0,1,0],[s,0,c]]``; shape ``(..., 3, 3)``."""
    return _rot(angle, 1)


def rot3(angle: ArrayLike) -> Array:
    """Frame rotation about z, ``[[c,s,0],[-s,c,0],[0,0,1]]``; shape ``(..., 3, 3)``."""
    return _rot(angle, 2)


def gmst_iau82(t_ns: ArrayLike) -> Array:
    """Greenwich mean sidereal time, IAU 1982 (Aoki et al.), UT1 taken as UTC.

    ``GMST = 24110.54841 s - 43200 s + 8640184.812866 Tu + 0.093104 Tu^2 - 6.2e-6 Tu^3 + f``
    converted at ``2 pi / 86400 s`` per second, where ``Tu`` is the UT1 Julian centuries since
    2000-01-01T12:00 and ``f`` the seconds since the last UT1 noon (the form used by SOFA
    ``iauGmst82``; the ``1.0027379...`` ratio of sidereal to solar time is in the linear term).

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        GMST [rad] in ``[0, 2 pi)``, shape ``(...)``.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    d = check_range(t_ns) - J2000_UNIX_S * _NS
    tu = d / _CENTURY_NS
    f = np.mod(d, _DAY_NS) / _NS
    sec = (24110.54841 - 43200.0) + (8640184.812866 + (0.093104 - 6.2e-6 * tu) * tu) * tu + f
    return np.mod(sec * (2.0 * np.pi / 86400.0), 2.0 * np.pi)


def precession_angles_iau76(t_ns: ArrayLike) -> tuple[Array, Array, Array]:
    """IAU 1976 (Lieske 1977) precession angles from J2000.0 to the date, in radians.

    With ``t`` the TT Julian centuries since J2000.0 (arcseconds)::

        zeta  = 2306.2181 t + 0.30188 t^2 + 0.017998 t^3
        z     = 2306.2181 t + 1.09468 t^2 + 0.018203 t^3
        theta = 2004.3109 t - 0.42665 t^2 - 0.041833 t^3

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        ``(zeta, z, theta)`` [rad], each of shape ``(...)``.
    """
    t = centuries_tt_since_j2000(t_ns)
    zeta = ((0.017998 * t + 0.30188) * t + 2306.2181) * t * _ARCSEC
    z = ((0.018203 * t + 1.09468) * t + 2306.2181) * t * _ARCSEC
    theta = ((-0.041833 * t - 0.42665) * t + 2004.3109) * t * _ARCSEC
    return zeta, z, theta


def precession_iau76(t_ns: ArrayLike) -> Array:
    """IAU 1976 precession matrix ``P = R3(-z) R2(theta) R3(-zeta)``, ``r_mod = P r_J2000``.

    ``r_mod`` is the position in the mean equator and equinox of date (SOFA ``iauPmat76``).

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    zeta, z, theta = precession_angles_iau76(t_ns)
    return rot3(-z) @ rot2(theta) @ rot3(-zeta)


def ecef_to_eci_matrix(t_ns: ArrayLike) -> Array:
    """Rotation from ECEF to ``eci`` (J2000), ``r_eci = M r_ecef``, ``M = P^T R3(-GMST)``.

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    p = precession_iau76(t_ns)
    return np.swapaxes(p, -1, -2) @ rot3(-gmst_iau82(t_ns))


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> Array:
    """WGS-84 geodetic coordinates to ECEF position.

    ``N = a / sqrt(1 - e^2 sin^2 lat)``;
    ``r = [(N+h) cos lat cos lon, (N+h) cos lat sin lon, (N (1-e^2) + h) sin lat]``.

    Args:
        lat_deg: geodetic latitude [deg], shape broadcastable with the others.
        lon_deg: longitude [deg], east positive.
        alt_m: ellipsoidal height [m].

    Returns:
        ECEF position [m], shape ``(..., 3)`` (the broadcast shape plus 3).
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(alt_m, dtype=np.float64)
    lat, lon, h = np.broadcast_arrays(lat, lon, h)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.stack(
        [(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon), (n * (1.0 - WGS84_E2) + h) * sl],
        axis=-1,
    )


def ecef_to_geodetic(r: ArrayLike) -> tuple[Array, Array, Array]:
    """ECEF position to WGS-84 geodetic coordinates (Bowring's iteration, 4 passes).

    Iterates on the parametric latitude ``beta``:
    ``lat = atan2(z + e'^2 b sin^3 beta, p - e^2 a cos^3 beta)``,
    ``beta = atan2((1-f) sin lat, cos lat)``, with ``p = sqrt(x^2 + y^2)``; then
    ``h = p cos lat + z sin lat - a sqrt(1 - e^2 sin^2 lat)``.  Sub-millimetre from the centre
    region (|r| > 100 km) out to lunar distances, and stable at the poles.

    Args:
        r: ECEF positions [m], shape ``(..., 3)``.

    Returns:
        ``(lat_deg, lon_deg, alt_m)``, each of shape ``(...)``.
    """
    r = np.asarray(r, dtype=np.float64)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    ep2 = WGS84_E2 / (1.0 - WGS84_E2)
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)
    lat = beta
    for _ in range(4):
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + ep2 * WGS84_B * sb**3, p - WGS84_E2 * WGS84_A * cb**3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sl = np.sin(lat)
    h = p * np.cos(lat) + z * sl - WGS84_A * np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.degrees(lat), np.degrees(np.arctan2(y, x)), h


def enu_to_ecef_matrix(lat_deg: ArrayLike, lon_deg: ArrayLike) -> Array:
    """Rotation from local geodetic east/north/up to ECEF, ``v_ecef = E v_enu``.

    The columns are the ECEF unit vectors::

        east  = [-sin lon,          cos lon,          0      ]
        north = [-sin lat cos lon, -sin lat sin lon,  cos lat]
        up    = [ cos lat cos lon,  cos lat sin lon,  sin lat]

    (``up`` is the WGS-84 ellipsoid normal, ``lat`` geodetic).

    Args:
        lat_deg: geodetic latitude [deg], broadcastable with ``lon_deg``.
        lon_deg: longitude [deg].

    Returns:
        Matrices, shape ``(..., 3, 3)``.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    lat, lon = np.broadcast_arrays(lat, lon)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    out = np.empty(lat.shape + (3, 3))
    out[..., :, 0] = np.stack([-so, co, np.zeros_like(so)], axis=-1)
    out[..., :, 1] = np.stack([-sl * co, -sl * so, cl], axis=-1)
    out[..., :, 2] = np.stack([cl * co, cl * so, sl], axis=-1)
    return out
