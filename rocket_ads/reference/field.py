"""IGRF-14 geomagnetic reference field in geodetic ENU and in ``eci`` (MODEL.md §2.2, §10).

The main field comes from ``ppigrf.igrf(lon, lat, h_km, date)`` (IGRF-14, degree 13; note the
longitude-first argument order and the height in km; it returns ``Be, Bn, Bu`` [nT] with a
leading axis of dates).  One coefficient epoch per call is used: the secular variation over a
sounding-rocket flight (< 1 nT per hour) is negligible.  The epoch defaults to the first
(earliest) stamp.  Epochs after 2030-01-01 (the end of the IGRF-14 predictive secular
variation) are handled by extending that secular variation linearly, which is what the IGRF
definition prescribes: ``B(e) = B(2030) + (B(2030) - B(2025)) (e - 2030) / 5 yr`` (the
field is linear in the coefficients).  Stamps and epochs must lie within 1900-01-01 ..
2030-12-31 (``ValueError`` otherwise).

``field_eci`` rotates ENU -> ECEF (:func:`~rocket_ads.reference.frames.enu_to_ecef_matrix`)
-> ``eci`` (:func:`~rocket_ads.reference.frames.ecef_to_eci_matrix`) at each stamp.
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import ppigrf
from numpy.typing import ArrayLike, NDArray

from rocket_ads.reference.frames import ecef_to_eci_matrix, enu_to_ecef_matrix
from rocket_ads.reference.time import (
    T_MAX_NS,
    T_MIN_NS,
    check_range,
    datetime_to_stamp,
    stamp_to_datetime,
)

Array = NDArray[np.float64]

__all__ = ["igrf_enu", "igrf_ecef", "field_eci", "resolve_epoch"]

_IGRF_LAST = datetime(2030, 1, 1)
_IGRF_PREV = datetime(2025, 1, 1)


def resolve_epoch(t_ns: ArrayLike, epoch: datetime | None = None) -> datetime:
    """The coefficient epoch as a naive UTC ``datetime``: ``epoch``, else the earliest stamp.

    Args:
        t_ns: stamps [ns UTC] (used only when ``epoch`` is None).
        epoch: a ``datetime`` (naive = UTC) or None.

    Returns:
        Naive UTC ``datetime``.

    Raises:
        ValueError: if the epoch is outside 1900-01-01 .. 2030-12-31.
    """
    if epoch is None:
        t = check_range(t_ns)
        if t.size == 0:
            raise ValueError("no stamps to take the IGRF epoch from; pass epoch=")
        ns = int(t.min())
    else:
        ns = datetime_to_stamp(epoch)
        if not T_MIN_NS <= ns < T_MAX_NS:
            raise ValueError(
                f"IGRF epoch {epoch.isoformat()} is outside the supported range "
                "1900-01-01 .. 2030-12-31 UTC"
            )
    return stamp_to_datetime(ns).astimezone(UTC).replace(tzinfo=None)


def _ppigrf_enu(lat: Array, lon: Array, h_km: Array, date: datetime) -> Array:
    be, bn, bu = ppigrf.igrf(lon, lat, h_km, date)
    return np.stack([be[0], bn[0], bu[0]], axis=-1)


def igrf_enu(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    epoch: datetime | None = None,
) -> Array:
    """IGRF-14 main field in local geodetic east/north/up components.

    Args:
        t_ns: stamps [ns UTC], broadcastable with the position arrays; only range-checked
            and used for the default epoch (the coefficients are taken at one epoch).
        lat_deg: WGS-84 geodetic latitude [deg].
        lon_deg: longitude [deg], east positive.
        alt_m: ellipsoidal height [m].
        epoch: coefficient epoch (naive ``datetime`` = UTC); default the earliest stamp.

    Returns:
        ``[B_east, B_north, B_up]`` [nT], shape ``(..., 3)`` with ``...`` the broadcast shape
        of ``t_ns, lat_deg, lon_deg, alt_m``.

    Raises:
        ValueError: stamps or epoch outside 1900-01-01 .. 2030-12-31.
    """
    t = check_range(t_ns)
    ep = resolve_epoch(t, epoch)
    t, lat, lon, h = np.broadcast_arrays(
        t,
        np.asarray(lat_deg, dtype=np.float64),
        np.asarray(lon_deg, dtype=np.float64),
        np.asarray(alt_m, dtype=np.float64),
    )
    shape = t.shape
    lat, lon, h_km = lat.ravel(), lon.ravel(), h.ravel() * 1e-3
    if ep <= _IGRF_LAST:
        b = _ppigrf_enu(lat, lon, h_km, ep)
    else:
        b1 = _ppigrf_enu(lat, lon, h_km, _IGRF_LAST)
        b0 = _ppigrf_enu(lat, lon, h_km, _IGRF_PREV)
        frac = (ep - _IGRF_LAST).total_seconds() / (_IGRF_LAST - _IGRF_PREV).total_seconds()
        b = b1 + (b1 - b0) * frac
    return b.reshape(shape + (3,))


def igrf_ecef(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    epoch: datetime | None = None,
) -> Array:
    """IGRF-14 main field in ECEF components, ``B_ecef = E(lat, lon) B_enu`` [nT].

    Args/Returns/Raises: as :func:`igrf_enu`, components in ECEF, shape ``(..., 3)``.
    """
    b = igrf_enu(t_ns, lat_deg, lon_deg, alt_m, epoch)
    e = enu_to_ecef_matrix(lat_deg, lon_deg)
    return np.einsum("...ij,...j->...i", e, b)


def field_eci(
    t_ns: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    epoch: datetime | None = None,
) -> Array:
    """IGRF-14 main field in ``eci`` (J2000), ``B_eci = M(t) E(lat, lon) B_enu`` [nT].

    Args:
        t_ns: stamps [ns UTC] at which the rotation ECEF -> ``eci`` is taken.
        lat_deg: WGS-84 geodetic latitude [deg].
        lon_deg: longitude [deg].
        alt_m: ellipsoidal height [m].
        epoch: coefficient epoch (naive ``datetime`` = UTC); default the earliest stamp.

    Returns:
        Field [nT], shape ``(..., 3)`` (broadcast shape of the inputs).

    Raises:
        ValueError: stamps or epoch outside 1900-01-01 .. 2030-12-31.
    """
    b = igrf_ecef(t_ns, lat_deg, lon_deg, alt_m, epoch)
    m = ecef_to_eci_matrix(np.broadcast_to(check_range(t_ns), b.shape[:-1]))
    return np.einsum("...ij,...j->...i", m, b)
