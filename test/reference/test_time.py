"""Time scales: leap seconds, Julian dates, TT, the supported range."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import erfa
import numpy as np
import pytest

from rocket_ads.reference.time import (
    T_MAX_NS,
    T_MIN_NS,
    centuries_tt_since_j2000,
    centuries_ut1_since_j2000,
    check_range,
    datetime_to_stamp,
    jd_tt,
    jd_utc,
    stamp_to_datetime,
    tai_minus_utc,
)

NS = 1_000_000_000
pytestmark = pytest.mark.filterwarnings("ignore::erfa.ErfaWarning")


def _stamp(y: int, mo: int, d: int, h: int = 0, mi: int = 0, s: int = 0) -> int:
    return int(datetime(y, mo, d, h, mi, s, tzinfo=UTC).timestamp()) * NS


def test_leap_seconds_match_erfa_table() -> None:
    # erfa.dat is SOFA's independent table; compare on the 1st and 15th of every month.
    dates = [(y, m, d) for y in range(1972, 2031) for m in range(1, 13) for d in (1, 15)]
    t = np.array([_stamp(y, m, d) for y, m, d in dates], dtype=np.int64)
    expected = [erfa.dat(y, m, d, 0.0) for y, m, d in dates]
    np.testing.assert_array_equal(tai_minus_utc(t), expected)


def test_leap_second_steps_at_midnight() -> None:
    t = _stamp(2017, 1, 1)
    assert tai_minus_utc(t - 1) == 36
    assert tai_minus_utc(t) == 37
    assert tai_minus_utc(_stamp(2030, 12, 31)) == 37
    assert tai_minus_utc(_stamp(1950, 6, 1)) == 10


def test_julian_dates_against_astropy(astropy_offline: Any) -> None:
    time_cls = astropy_offline
    rng = np.random.default_rng(0)
    t_ns = rng.integers(_stamp(1972, 1, 1), _stamp(2030, 12, 31), 200)
    t = time_cls(t_ns // NS, (t_ns % NS) * 1e-9, format="unix", scale="utc")
    np.testing.assert_allclose(jd_utc(t_ns), t.utc.jd, rtol=0, atol=1e-9)  # ~0.1 ms
    np.testing.assert_allclose(jd_tt(t_ns), t.tt.jd, rtol=0, atol=1e-9)
    tt = t.tt
    cent = ((tt.jd1 - 2451545.0) + tt.jd2) / 36525.0
    np.testing.assert_allclose(centuries_tt_since_j2000(t_ns), cent, rtol=0, atol=1e-14)


def test_j2000_epoch_and_ns_resolution() -> None:
    # J2000.0 = 2000-01-01T12:00:00 TT = 11:58:55.816 UTC (TAI-UTC = 32 s).
    t = _stamp(2000, 1, 1, 11, 58, 55) + 816_000_000
    assert centuries_tt_since_j2000(t) == 0.0
    one_ns = centuries_tt_since_j2000(t + 1) * 36525 * 86400e9
    assert one_ns == pytest.approx(1.0, rel=1e-6)
    assert centuries_ut1_since_j2000(_stamp(2000, 1, 1, 12)) == 0.0
    assert jd_utc(_stamp(2000, 1, 1, 12)) == 2451545.0


def test_vectorised_shapes() -> None:
    t = np.full((2, 3), _stamp(2020, 5, 5), dtype=np.int64)
    assert jd_tt(t).shape == (2, 3)
    assert centuries_tt_since_j2000(t).shape == (2, 3)
    assert np.ndim(jd_utc(_stamp(2020, 5, 5))) == 0


def test_range_limits() -> None:
    check_range([T_MIN_NS, T_MAX_NS - 1])
    assert stamp_to_datetime(T_MIN_NS) == datetime(1900, 1, 1, tzinfo=UTC)
    assert stamp_to_datetime(T_MAX_NS) == datetime(2031, 1, 1, tzinfo=UTC)
    for bad in (T_MIN_NS - 1, T_MAX_NS, _stamp(2035, 1, 1), _stamp(1850, 1, 1)):
        for fn in (jd_utc, jd_tt, centuries_tt_since_j2000, tai_minus_utc):
            with pytest.raises(ValueError, match="1900-01-01 .. 2030-12-31"):
                fn(np.array([_stamp(2020, 1, 1), bad]))


def test_datetime_round_trip() -> None:
    dt = datetime(2026, 3, 1, 12, 34, 56, 789000)
    t = datetime_to_stamp(dt)
    assert t == _stamp(2026, 3, 1, 12, 34, 56) + 789_000_000
    assert stamp_to_datetime(t) == dt.replace(tzinfo=UTC)


def test_rejects_non_numeric_stamps() -> None:
    with pytest.raises(TypeError):
        jd_utc(np.array(["2020"]))
