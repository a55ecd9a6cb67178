"""rocket_ads.reference.extrapolation and the models' continuation of a track that ends early."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rocket_ads.estimation.streaming import StreamingReference
from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS, ReferenceModel
from rocket_ads.reference.extrapolation import ballistic_extension
from rocket_ads.reference.frames import geodetic_to_ecef
from rocket_ads.simulation import load_scenario, simulate


@pytest.fixture(scope="module")
def imef() -> Any:
    """The IMEF truth track (ballistic in ECI, 10 Hz, no noise), 300 s."""
    return simulate(load_scenario("imef", {}), seed=1)


def _cut(f: Any, cut_s: float) -> tuple[np.ndarray, ...]:
    keep = f.pos_t_ns <= f.pos_t_ns[0] + int(cut_s * 1e9)
    return f.pos_t_ns[keep], f.lat_deg[keep], f.lon_deg[keep], f.alt_m[keep]


def test_the_arc_follows_the_ballistic_truth(imef: Any) -> None:
    """Fitted to the 20 s before a cut at 70 s, the arc stays within 50 m of the truth's
    ballistic track for the remaining 230 s (the simulator's point-mass gravity; the field's
    sensitivity is ~20 nT/km), is sampled every second and stops at the ground."""
    t, la, lo, h = _cut(imef, 70.0)
    te, la_e, lo_e, h_e = ballistic_extension(t, la, lo, h, 1e4)
    assert np.all(np.diff(te) == 1_000_000_000) and te[0] == t[-1] + 1_000_000_000
    assert h_e.min() >= 0 and h_e[-1] < 2000  # cut at the ground, on the way down
    idx = np.searchsorted(imef.pos_t_ns, te)
    on = idx < imef.pos_t_ns.size
    assert on.sum() > 220 and np.array_equal(imef.pos_t_ns[idx[on]], te[on])
    r_true = geodetic_to_ecef(imef.lat_deg[idx[on]], imef.lon_deg[idx[on]], imef.alt_m[idx[on]])
    err = np.linalg.norm(geodetic_to_ecef(la_e[on], lo_e[on], h_e[on]) - r_true, axis=1)
    assert err.max() < 50.0, err.max()
    # a shorter horizon is a prefix; none without a horizon or with too short a track
    t5 = ballistic_extension(t, la, lo, h, 5.0)[0]
    np.testing.assert_array_equal(t5, te[:5])
    assert ballistic_extension(t, la, lo, h, 0.0)[0].size == 0
    assert ballistic_extension(t[:2], la[:2], lo[:2], h[:2], 60.0)[0].size == 0


def test_reference_model_continues_the_track(imef: Any) -> None:
    """``extend_s``: within the measured span (and its tolerance) the values are those of the
    model without it, to the bit; after it the field is the full track's within 2 nT; the
    usable span ends with the arc (``t1_ns``), ``track_end_ns`` is the last fix."""
    t, la, lo, h = _cut(imef, 70.0)
    plain = ReferenceModel(t, la, lo, h)
    ext = ReferenceModel(t, la, lo, h, extend_s=600.0)
    full = ReferenceModel(imef.pos_t_ns, imef.lat_deg, imef.lon_deg, imef.alt_m)
    assert ext.track_end_ns == plain.t1_ns and ext.t1_ns > plain.t1_ns + 200 * 10**9
    inside = np.linspace(t[0], t[-1] + EXTRAPOLATION_TOLERANCE_NS, 777).astype(np.int64)
    for name in ("field_eci", "position_eci", "sun_visible"):
        np.testing.assert_array_equal(getattr(ext, name)(inside), getattr(plain, name)(inside))
    after = np.linspace(t[-1] + 2 * 10**9, t[-1] + 200 * 10**9, 333).astype(np.int64)
    with pytest.raises(ValueError, match="outside the position span"):
        plain.field_eci(after)
    d = np.linalg.norm(ext.field_eci(after) - full.field_eci(after), axis=1)
    assert d.max() < 2.0, d.max()
    # covers: exactly the stamps the model evaluates (the 1 s tolerance at both ends)
    tol = EXTRAPOLATION_TOLERANCE_NS
    edges = np.array([t[0] - tol - 1, t[0] - tol, t[-1] + tol, t[-1] + tol + 1], np.int64)
    assert plain.covers(edges).tolist() == [False, True, True, False]
    assert ext.covers(after).all() and not ext.covers(np.array([ext.t1_ns + tol + 1])).any()
    for tt, ok in zip(edges.tolist(), plain.covers(edges).tolist(), strict=True):
        if ok:
            plain.field_eci(np.array([tt]))
        else:
            with pytest.raises(ValueError, match="outside the position span"):
                plain.field_eci(np.array([tt]))
    mixed = np.concatenate([inside[::50], after[::50]])
    np.testing.assert_array_equal(
        ext.field_eci(mixed),
        np.concatenate([plain.field_eci(inside[::50]), ext.field_eci(after[::50])]),  # fmt: skip
    )


def test_streaming_reference_continues_it_alike(imef: Any) -> None:
    """The topic path's model: the same continuation after ``finish()`` (built from the same
    samples: equal to the whole-track model's to the bit), and in its span and coverage."""
    t, la, lo, h = _cut(imef, 70.0)
    sr = StreamingReference(extend_s=600.0)
    for k in range(t.size):
        sr.add_position(int(t[k]), float(la[k]), float(lo[k]), float(h[k]))
    after = np.linspace(t[-1] + 2 * 10**9, t[-1] + 200 * 10**9, 50).astype(np.int64)
    assert not sr.in_span(after).any()
    sr.finish()
    ext = ReferenceModel(t, la, lo, h, extend_s=600.0)
    assert sr.track_end_ns == ext.track_end_ns == int(t[-1])
    assert sr.in_span(after).all() and sr.covered_until() == ext.t1_ns + EXTRAPOLATION_TOLERANCE_NS
    for name in ("field_eci", "position_eci", "sun_eci", "sun_visible"):
        np.testing.assert_array_equal(getattr(sr, name)(after), getattr(ext, name)(after))
    off = StreamingReference()
    for k in range(t.size):
        off.add_position(int(t[k]), float(la[k]), float(lo[k]), float(h[k]))
    off.finish()
    assert off.extension is None and not off.in_span(after).any()


def test_no_continuation_when_the_end_is_not_ballistic(imef: Any) -> None:
    """Thrust in the fitted window (20 m/s^2 more, along the local vertical, over the last
    20 s; the arc would be ~46 km and ~500 nT off) or a rocket at rest: the free fit's
    acceleration is not gravity, so there is no continuation; the coasting end fits within
    0.1 m/s^2."""
    from rocket_ads.reference.extrapolation import MAX_ACCEL_MISFIT, ballistic_fit
    from rocket_ads.reference.frames import ecef_to_geodetic

    t, la, lo, h = _cut(imef, 40.0)
    assert ballistic_fit(t, la, lo, h)[2] < 0.1
    r = geodetic_to_ecef(la, lo, h)
    tau = np.clip((t - (t[-1] - 20 * 10**9)) * 1e-9, 0.0, None)
    up = r / np.linalg.norm(r, axis=1, keepdims=True)
    la2, lo2, h2 = ecef_to_geodetic(r + 0.5 * 20.0 * tau[:, None] ** 2 * up)
    assert ballistic_fit(t, la2, lo2, h2)[2] > 10 * MAX_ACCEL_MISFIT
    assert ballistic_extension(t, la2, lo2, h2, 600.0)[0].size == 0
    assert ReferenceModel(t, la2, lo2, h2, extend_s=600.0).extension is None
    pad = np.arange(50, dtype=np.int64) * 100_000_000 + int(t[0])  # on the launcher
    still = [np.full(50, v) for v in (69.29, 16.02, 10.0)]
    assert ballistic_extension(pad, *still, 600.0)[0].size == 0
