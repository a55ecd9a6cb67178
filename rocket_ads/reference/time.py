"""Time scales for the reference models (MODEL.md section 10, INTERFACES.md "Clock and stamps").

Stamps are **int64 nanoseconds of UTC since the Unix epoch** (ROS ``header.stamp``).  Unix time
counts 86400 s per day and ignores leap seconds, so ``t_ns / 86400e9`` is exactly the number of
UTC days since 1970-01-01T00:00 (a stamp inside a leap second is ambiguous; that second is
ignored).

Scales used by the frame, sun and field models:

* **UTC** and **UT1**: UT1 is taken equal to UTC (``|UT1 - UTC| < 0.9 s``, i.e. at most
  0.004 deg of Earth rotation; INTERFACES.md "Frames").
* **TT** = UTC + (TAI - UTC) + 32.184 s, with the built-in leap-second table
  :data:`LEAP_SECONDS` (1972-01-01 .. 2017-01-01, TAI - UTC = 10 .. 37 s; no leap second has
  been introduced since 2017).  Before 1972 (the "rubber-second" era, and before UTC existed)
  TAI - UTC is taken as the 1972 value, 10 s; the error in TT is below ~50 s there, which moves
  the sun by under 0.0006 deg and is irrelevant to precession.

**Valid range.** Every function accepts stamps from 1900-01-01T00:00 UTC up to (excluding)
2031-01-01T00:00 UTC, i.e. through 2030-12-31 (the IGRF-14 definitive and predictive span
and the validity of the low-precision sun formula); any stamp outside raises ``ValueError``.
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "T_MIN_NS",
    "T_MAX_NS",
    "J2000_UNIX_S",
    "LEAP_SECONDS",
    "as_stamps",
    "check_range",
    "tai_minus_utc",
    "jd_utc",
    "jd_tt",
    "centuries_tt_since_j2000",
    "centuries_ut1_since_j2000",
    "stamp_to_datetime",
    "datetime_to_stamp",
]

_NS = 1_000_000_000
_DAY_NS = 86_400 * _NS
_CENTURY_NS = 36_525 * _DAY_NS
_UNIX_JD = 2440587.5
_TT_TAI_NS = 32_184_000_000

#: Unix seconds of 2000-01-01T12:00:00 (J2000.0 when read on the TT, resp. UT1, time line).
J2000_UNIX_S = 946_728_000


def _unix_ns(y: int, m: int, d: int) -> int:
    return int(datetime(y, m, d, tzinfo=UTC).timestamp()) * _NS


#: First valid stamp, 1900-01-01T00:00:00 UTC [ns].
T_MIN_NS = _unix_ns(1900, 1, 1)
#: First stamp past the valid range, 2031-01-01T00:00:00 UTC [ns] (exclusive bound).
T_MAX_NS = _unix_ns(2031, 1, 1)

#: ``(year, month, day, TAI-UTC [s])``: TAI - UTC from that UTC date on (IERS Bulletin C).
LEAP_SECONDS: tuple[tuple[int, int, int, int], ...] = (
    (1972, 1, 1, 10), (1972, 7, 1, 11), (1973, 1, 1, 12), (1974, 1, 1, 13),
    (1975, 1, 1, 14), (1976, 1, 1, 15), (1977, 1, 1, 16), (1978, 1, 1, 17),
    (1979, 1, 1, 18), (1980, 1, 1, 19), (1981, 7, 1, 20), (1982, 7, 1, 21),
    (1983, 7, 1, 22), (1985, 7, 1, 23), (1988, 1, 1, 24), (1990, 1, 1, 25),
    (1991, 1, 1, 26), (1992, 7, 1, 27), (1993, 7, 1, 28), (1994, 7, 1, 29),
    (1996, 1, 1, 30), (1997, 7, 1, 31), (1999, 1, 1, 32), (2006, 1, 1, 33),
    (2009, 1, 1, 34), (2012, 7, 1, 35), (2015, 7, 1, 36), (2017, 1, 1, 37),
)  # fmt: skip

_LEAP_T_NS = np.array([_unix_ns(y, m, d) for y, m, d, _ in LEAP_SECONDS], dtype=np.int64)
_LEAP_DAT = np.array([dat for *_, dat in LEAP_SECONDS], dtype=np.int64)


def as_stamps(t_ns: ArrayLike) -> NDArray[np.int64]:
    """Stamps as an int64 array (floats are rounded to the nearest ns).

    Args:
        t_ns: stamps [ns UTC since the Unix epoch], any shape.

    Returns:
        ``np.int64`` array of the same shape.
    """
    a = np.asarray(t_ns)
    if a.dtype.kind == "f":
        a = np.rint(a)
    elif a.dtype.kind not in "iub":
        raise TypeError(f"stamps must be integer nanoseconds, got dtype {a.dtype}")
    return a.astype(np.int64)


def check_range(t_ns: ArrayLike) -> NDArray[np.int64]:
    """Validate stamps against the supported range and return them as int64.

    Args:
        t_ns: stamps [ns UTC], any shape.

    Returns:
        The stamps as ``np.int64``, same shape.

    Raises:
        ValueError: if any stamp is before 1900-01-01 or after 2030-12-31 (UTC).
    """
    t = as_stamps(t_ns)
    if t.size and (t.min() < T_MIN_NS or t.max() >= T_MAX_NS):
        bad = t[(t < T_MIN_NS) | (t >= T_MAX_NS)].ravel()[0]
        raise ValueError(
            f"stamp {int(bad)} ns ({stamp_to_datetime(int(bad)).isoformat()}) is outside the "
            "supported range 1900-01-01 .. 2030-12-31 UTC (IGRF-14 span and the sun "
            "formula's validity)"
        )
    return t


def stamp_to_datetime(t_ns: int) -> datetime:
    """One stamp [ns UTC] as a timezone-aware UTC ``datetime`` (microsecond resolution)."""
    s, ns = divmod(int(t_ns), _NS)
    return datetime.fromtimestamp(s, tz=UTC).replace(microsecond=ns // 1000)


def datetime_to_stamp(dt: datetime) -> int:
    """A ``datetime`` as a stamp [ns UTC]; a naive ``datetime`` is read as UTC."""
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    delta = dt - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86_400 + delta.seconds) * _NS + delta.microseconds * 1000


def tai_minus_utc(t_ns: ArrayLike) -> NDArray[np.int64]:
    """TAI - UTC [whole seconds] from the built-in table (10 s before 1972, 37 s since 2017).

    Args:
        t_ns: stamps [ns UTC], any shape (range-checked).

    Returns:
        int64 seconds, same shape.
    """
    t = check_range(t_ns)
    idx = np.searchsorted(_LEAP_T_NS, t, side="right") - 1
    return np.where(idx < 0, _LEAP_DAT[0], _LEAP_DAT[np.maximum(idx, 0)])


def _tt_ns(t_ns: ArrayLike) -> NDArray[np.int64]:
    """TT on a Unix-like ns time line: ``t_UTC + (TAI-UTC) + 32.184 s`` (exact int64)."""
    t = check_range(t_ns)
    return t + tai_minus_utc(t) * _NS + _TT_TAI_NS


def jd_utc(t_ns: ArrayLike) -> NDArray[np.float64]:
    """Julian date of the UTC stamps, ``JD = 2440587.5 + t_ns / 86400e9``.

    Float64 JD resolves about 40 us; use :func:`centuries_tt_since_j2000` or the integer
    stamps where more is needed.

    Args:
        t_ns: stamps [ns UTC], any shape.

    Returns:
        Julian dates (UTC), same shape.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    t = check_range(t_ns)
    days, rem = np.divmod(t, _DAY_NS)
    return _UNIX_JD + days + rem / _DAY_NS


def jd_tt(t_ns: ArrayLike) -> NDArray[np.float64]:
    """Julian date in TT, ``JD_TT = JD_UTC + ((TAI-UTC) + 32.184 s) / 86400 s``.

    Args:
        t_ns: stamps [ns UTC], any shape.

    Returns:
        Julian dates (TT), same shape.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    days, rem = np.divmod(_tt_ns(t_ns), _DAY_NS)
    return _UNIX_JD + days + rem / _DAY_NS


def centuries_tt_since_j2000(t_ns: ArrayLike) -> NDArray[np.float64]:
    """Julian centuries of TT since J2000.0, ``T = (JD_TT - 2451545.0) / 36525``.

    Computed from the exact int64 difference to 2000-01-01T12:00:00 TT, so it keeps ns
    resolution.

    Args:
        t_ns: stamps [ns UTC], any shape.

    Returns:
        ``T`` [Julian centuries], same shape.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    return (_tt_ns(t_ns) - J2000_UNIX_S * _NS) / _CENTURY_NS


def centuries_ut1_since_j2000(t_ns: ArrayLike) -> NDArray[np.float64]:
    """Julian centuries of UT1 (= UTC here) since 2000-01-01T12:00 UT1, ``(JD_UT1-2451545)/36525``.

    Args:
        t_ns: stamps [ns UTC], any shape.

    Returns:
        ``Tu`` [Julian centuries], same shape.

    Raises:
        ValueError: outside 1900-01-01 .. 2030-12-31.
    """
    return (check_range(t_ns) - J2000_UNIX_S * _NS) / _CENTURY_NS
