"""Sun direction in the ``eci`` frame (J2000/EME2000) and Earth occultation (MODEL.md §10).

The sun's geocentric apparent direction comes from the low-precision solar theory of Meeus
(*Astronomical Algorithms*, 2nd ed., ch. 25) -- the Astronomical Almanac formula with its
coefficients' secular terms kept -- plus the Earth-Moon-barycentre term.  With ``T`` the TT
Julian centuries since J2000.0 (angles in degrees)::

    L0  = 280.46646 + 36000.76983 T + 0.0003032 T^2        mean longitude
    M   = 357.52911 + 35999.05029 T - 0.0001537 T^2        mean anomaly
    e   = 0.016708634 - 0.000042037 T - 0.0000001267 T^2
    C   = (1.914602 - 0.004817 T - 0.000014 T^2) sin M
          + (0.019993 - 0.000101 T) sin 2M + 0.000289 sin 3M
    R   = 1.000001018 (1 - e^2) / (1 + e cos(M + C))        distance [au]
    D   = 297.8501921 + 445267.1114034 T                    mean elongation of the Moon
    lam = L0 + C - 20.4898"/R + 6.44" sin D
    eps = 23.4392911 - (46.8150 T + 0.00059 T^2 - 0.001813 T^3) / 3600
    s_mod = [cos lam, cos eps sin lam, sin eps sin lam]

``-20.4898"/R`` is the annual aberration; ``6.44" sin D`` is the Earth's offset from the
Earth-Moon barycentre, ``(m_moon / (m_earth + m_moon)) a_moon / 1 au = 3.12e-5 rad``, which
shifts the geocentric sun towards the Moon.  Nutation is *not* applied: ``s_mod`` is in the
mean equator and equinox of date, and it is rotated to J2000 by the transpose of the IAU-76
precession, ``s_eci = P^T s_mod`` (without this step the direction is 0.36 deg off in 2026).
Against astropy's ``get_sun`` (GCRS, VSOP87-class ephemeris) the error is below 0.0081 deg
over 1900-2030 (mean 0.0025 deg); the bare Almanac formula (:func:`sun_mod_almanac`,
``L = 280.460 + 0.9856474 n``, ``g = 357.528 + 0.9856003 n``,
``lam = L + 1.915 sin g + 0.020 sin 2g``, ``eps = 23.439 - 4e-7 n``, ``n`` days from J2000)
reaches 0.0115 deg.  The remaining error is the planetary perturbations (a few arcseconds each).
The ~9e-5 deg geocentric-to-topocentric parallax is neglected.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.reference.frames import WGS84_A, WGS84_B, precession_iau76
from rocket_ads.reference.time import centuries_tt_since_j2000

Array = NDArray[np.float64]

__all__ = ["sun_mod", "sun_mod_almanac", "sun_eci", "sun_visible"]


def sun_mod_almanac(t_ns: ArrayLike) -> Array:
    """Unit sun vector of date from the bare Astronomical Almanac formula (0.01 deg class).

    Kept as the spec's baseline (MODEL.md §10); :func:`sun_mod` is the more accurate one.

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        Unit vectors in the mean equator and equinox of date, shape ``(..., 3)``.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    n = centuries_tt_since_j2000(t_ns) * 36525.0
    big_l = 280.460 + 0.9856474 * n
    g = np.radians(357.528 + 0.9856003 * n)
    lam = np.radians(big_l + 1.915 * np.sin(g) + 0.020 * np.sin(2.0 * g))
    eps = np.radians(23.439 - 0.0000004 * n)
    return _ecliptic_to_equator(lam, eps)


def _ecliptic_to_equator(lam: Array, eps: Array) -> Array:
    sl = np.sin(lam)
    return np.stack([np.cos(lam), np.cos(eps) * sl, np.sin(eps) * sl], axis=-1)


def sun_mod(t_ns: ArrayLike) -> Array:
    """Unit sun vector in the mean equator and equinox of date (Meeus + lunar term).

    See the module docstring for the formula.

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        Unit vectors, shape ``(..., 3)``.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    t = centuries_tt_since_j2000(t_ns)
    l0 = 280.46646 + (36000.76983 + 0.0003032 * t) * t
    m = np.radians(357.52911 + (35999.05029 - 0.0001537 * t) * t)
    e = 0.016708634 - (0.000042037 + 0.0000001267 * t) * t
    c = (
        (1.914602 - (0.004817 + 0.000014 * t) * t) * np.sin(m)
        + (0.019993 - 0.000101 * t) * np.sin(2.0 * m)
        + 0.000289 * np.sin(3.0 * m)
    )
    r_au = 1.000001018 * (1.0 - e * e) / (1.0 + e * np.cos(m + np.radians(c)))
    d = np.radians(297.8501921 + 445267.1114034 * t)
    lam = np.radians(l0 + c + (-20.4898 / r_au + 6.44 * np.sin(d)) / 3600.0)
    eps = np.radians(23.4392911 - ((0.00059 - 0.001813 * t) * t + 46.8150) * t / 3600.0)
    return _ecliptic_to_equator(lam, eps)


def sun_eci(t_ns: ArrayLike) -> Array:
    """Unit sun vector in ``eci`` (J2000): ``s_eci = P(t)^T s_mod(t)``.

    Args:
        t_ns: stamps [ns UTC], any shape ``(...)``.

    Returns:
        Unit vectors, shape ``(..., 3)``.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    s = sun_mod(t_ns)
    p = precession_iau76(t_ns)
    return np.einsum("...ji,...j->...i", p, s)


def sun_visible(
    r_eci_m: ArrayLike, s_eci: ArrayLike, pole_eci: ArrayLike | None = None
) -> NDArray[np.bool_]:
    """Whether the line of sight from a position towards the sun clears the Earth.

    The Earth is the WGS-84 ellipsoid (no atmosphere, no refraction; the sun is a point at
    infinity, so the test is on the sun's centre).  The ellipsoid's polar axis is
    ``pole_eci`` (default ``[0, 0, 1]``; the exact J2000 direction of the Earth's mean pole is
    ``ecef_to_eci_matrix(t)[..., :, 2]``, within 0.1 deg of z in 1990-2030, i.e. < 40 m
    of surface shift).  Scaling the polar component by ``a/b`` maps the ellipsoid onto the
    sphere of radius ``a``; with ``p`` and ``d`` the scaled position and direction the ray
    ``p + t d`` (``t > 0``) is blocked iff

        p.d < 0   and   |p|^2 - (p.d)^2 / |d|^2 < a^2.

    For a point on or below the surface this reduces to "the sun is below the local geodetic
    horizon plane" (``p.d < 0``), so a rocket on the pad sees the sun exactly when it is above
    the horizon.  A ray grazing the limb (minimum distance exactly ``a``) counts as visible.

    Args:
        r_eci_m: positions [m], shape ``(..., 3)``.
        s_eci: sun directions (need not be unit), shape broadcastable to ``(..., 3)``.
        pole_eci: Earth's polar axis (unit), broadcastable to ``(..., 3)``; default z.

    Returns:
        Booleans, the broadcast shape without the last axis.
    """
    r = np.asarray(r_eci_m, dtype=np.float64)
    s = np.asarray(s_eci, dtype=np.float64)
    k = np.array([0.0, 0.0, 1.0]) if pole_eci is None else np.asarray(pole_eci, dtype=np.float64)
    scale = WGS84_A / WGS84_B - 1.0
    p = r + scale * np.sum(r * k, axis=-1, keepdims=True) * k
    d = s + scale * np.sum(s * k, axis=-1, keepdims=True) * k
    pd = np.sum(p * d, axis=-1)
    dmin2 = np.sum(p * p, axis=-1) - pd * pd / np.sum(d * d, axis=-1)
    return np.asarray(~((pd < 0.0) & (dmin2 < WGS84_A**2)))
