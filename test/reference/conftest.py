"""Shared set-up for the reference-model tests: astropy as an offline, test-only oracle."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from typing import Any

import pytest


@pytest.fixture
def astropy_offline() -> Iterator[Any]:
    """Configure astropy's IERS handling for offline use and silence its date warnings.

    Yields the ``astropy.time.Time`` class.
    """
    iers = pytest.importorskip("astropy.utils.iers")
    iers.conf.auto_download = False
    iers.conf.auto_max_age = None
    from astropy.time import Time

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield Time


def utc_time(time_cls: Any, t_ns: Any) -> Any:
    """Astropy UTC ``Time`` of int64 ns stamps with UT1 = UTC (the project's assumption)."""
    import numpy as np

    t_ns = np.asarray(t_ns, dtype=np.int64)
    s, ns = np.divmod(t_ns, 1_000_000_000)
    t = time_cls(s.astype(float), ns * 1e-9, format="unix", scale="utc")
    t.delta_ut1_utc = np.zeros(t.shape)
    return t
