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


def _late(f: Any, start_s: float) -> tuple[np.ndarray, ...]:
    keep = f.pos_t_ns >= f.pos_t_ns[0] + int(start_s * 1e9)
    return f.pos_t_ns[keep], f.lat_deg[keep], f.lon_deg[keep], f.alt_m[keep]


def test_the_arc_before_a_late_start_follows_the_truth(imef: Any) -> None:
    """``before``: fitted to the first 20 s of a track that starts 60 s into the flight, the
    arc back in time stays within 50 m of the truth, in increasing time, every second up to
    the first fix, and stops at the ground (IMEF's track starts there)."""
    t, la, lo, h = _late(imef, 60.0)
    te, la_e, lo_e, h_e = ballistic_extension(t, la, lo, h, 1e4, before=True)
    assert np.all(np.diff(te) == 1_000_000_000) and te[-1] == t[0] - 1_000_000_000
    assert h_e.min() >= 0 and te[0] >= imef.pos_t_ns[0]  # cut at the launch site's height
    assert te.size >= 57
    idx = np.searchsorted(imef.pos_t_ns, te)
    assert np.array_equal(imef.pos_t_ns[idx], te)
    r_true = geodetic_to_ecef(imef.lat_deg[idx], imef.lon_deg[idx], imef.alt_m[idx])
    err = np.linalg.norm(geodetic_to_ecef(la_e, lo_e, h_e) - r_true, axis=1)
    assert err.max() < 50.0, err.max()
    np.testing.assert_array_equal(ballistic_extension(t, la, lo, h, 5.0, before=True)[0],
                                  te[-5:])  # fmt: skip
    # a track starting on the launcher is not continued back
    pad = np.arange(300, dtype=np.int64) * 100_000_000 + int(t[0])
    still = [np.full(300, v) for v in (69.29, 16.02, 10.0)]
    assert ballistic_extension(pad, *still, 600.0, before=True)[0].size == 0
    assert ReferenceModel(pad, *still, extend_s=600.0).start_extension is None


def test_models_continue_a_late_start_alike(imef: Any) -> None:
    """A track starting 60 s late: in its span the values are the plain model's to the bit;
    before it the field is the whole track's within 2 nT; the streaming model has the same
    continuation once the first 20 s of fixes are in (and covers nothing before that), to the
    bit, before and after ``finish()``; ``track_start_ns`` is the first fix, ``t0_ns`` the
    arc's start."""
    t, la, lo, h = _late(imef, 60.0)
    plain = ReferenceModel(t, la, lo, h)
    ext = ReferenceModel(t, la, lo, h, extend_s=600.0)
    full = ReferenceModel(imef.pos_t_ns, imef.lat_deg, imef.lon_deg, imef.alt_m)
    assert ext.track_start_ns == plain.t0_ns == int(t[0]) and ext.t0_ns < t[0] - 50 * 10**9
    inside = np.linspace(t[0] - EXTRAPOLATION_TOLERANCE_NS, t[-1], 777).astype(np.int64)
    for name in ("field_eci", "position_eci", "sun_visible"):
        np.testing.assert_array_equal(getattr(ext, name)(inside), getattr(plain, name)(inside))
    before = np.linspace(ext.t0_ns, t[0] - 2 * 10**9, 333).astype(np.int64)
    assert not plain.covers(before).any() and ext.covers(before).all()
    d = np.linalg.norm(ext.field_eci(before) - full.field_eci(before), axis=1)
    assert d.max() < 2.0, d.max()
    mixed = np.concatenate([before[::50], inside[::50]])
    np.testing.assert_array_equal(
        ext.field_eci(mixed),
        np.concatenate([ext.field_eci(before[::50]), plain.field_eci(inside[::50])]),
    )
    sr = StreamingReference(extend_s=600.0)
    n20 = int(np.searchsorted(t, t[0] + 20 * 10**9, side="right"))
    for k in range(t.size):
        sr.add_position(int(t[k]), float(la[k]), float(lo[k]), float(h[k]))
        if 1 <= k < n20:  # the start's fit is not complete: readings before the track wait
            assert sr.start_extension is None
            assert sr.start_wait_before() == t[0] - EXTRAPOLATION_TOLERANCE_NS
        if k == n20:
            assert sr.start_extension is not None and sr.in_span(before).all()
            assert sr.start_wait_before() is None
            for name in ("field_eci", "position_eci", "sun_eci", "sun_visible"):
                np.testing.assert_array_equal(getattr(sr, name)(before),
                                              getattr(ext, name)(before))  # fmt: skip
    sr.finish()
    assert sr.track_start_ns == ext.track_start_ns
    np.testing.assert_array_equal(sr.field_eci(mixed), ext.field_eci(mixed))


def _pad_gap(f: Any, resume_s: float, pad_s: float = 30.0) -> tuple[np.ndarray, ...]:
    """Fixes at rest on the launcher (1 Hz for ``pad_s`` up to 1 s before the flight's first
    fix), then none until ``resume_s`` into the flight (a receiver losing lock in the boost)."""
    keep = f.pos_t_ns >= f.pos_t_ns[0] + int(resume_s * 1e9)
    n = int(pad_s)
    pad = int(f.pos_t_ns[0]) - np.arange(n, 0, -1, dtype=np.int64) * 1_000_000_000
    lla = [np.full(n, f.lat_deg[0]), np.full(n, f.lon_deg[0]), np.full(n, f.alt_m[0])]
    return (np.concatenate([pad, f.pos_t_ns[keep]]),
            *(np.concatenate([a, b[keep]]) for a, b in zip(lla, (f.lat_deg, f.lon_deg, f.alt_m),
                                                            strict=True)))  # fmt: skip


def test_a_gap_over_the_boost_is_filled_from_its_ballistic_side(imef: Any) -> None:
    """Pad fixes, then the track from 90 s on: the spline joined a rocket at rest to one at
    1.2 km/s (the field up to hundreds of nT off inside the gap); the gap is filled from the
    arc of the fixes after it (within 50 m and 1 nT of the truth there), the values outside
    the gap are the plain model's but for the spline's reach around its ends; ``gaps`` says
    so.  A gap with both sides ballistic (a coasting arc) or neither keeps the spline."""
    from rocket_ads.reference.extrapolation import GAP_S, fill_gaps, gap_fill

    t, la, lo, h = _pad_gap(imef, 90.0)
    plain = ReferenceModel(t, la, lo, h)
    ext = ReferenceModel(t, la, lo, h, extend_s=600.0)
    full = ReferenceModel(imef.pos_t_ns, imef.lat_deg, imef.lon_deg, imef.alt_m)
    t_a, t_b = int(imef.pos_t_ns[0]) - 10**9, int(imef.pos_t_ns[900])
    (g,) = ext.gaps
    assert g["start_ns"] == t_a and g["end_ns"] == t_b and g["ballistic"] == [False, True]
    assert g["filled_from"] == "after" and g["fill_ns"][1] == t_b - 10**9
    assert g["fill_ns"][0] <= int(imef.pos_t_ns[0]) + 2 * 10**9  # back to the ground
    inside = np.linspace(imef.pos_t_ns[0] + 10**9, t_b, 500).astype(np.int64)
    err_plain = np.linalg.norm(plain.field_eci(inside) - full.field_eci(inside), axis=1)
    err = np.linalg.norm(ext.field_eci(inside) - full.field_eci(inside), axis=1)
    d_pos = np.linalg.norm(ext.position_eci(inside) - full.position_eci(inside), axis=1)
    assert err_plain.max() > 100.0 and err.max() < 1.0 and d_pos.max() < 50.0, (
        err_plain.max(), err.max(), d_pos.max())  # fmt: skip
    later = np.linspace(t_b + 60 * 10**9, t[-1], 300).astype(np.int64)
    np.testing.assert_allclose(ext.field_eci(later), plain.field_eci(later), atol=1e-6)
    assert ext.track_start_ns == t[0] and ext.track_end_ns == t[-1]
    # no fill: no gap, a coasting gap (both sides ballistic), extend_s 0
    assert ReferenceModel(imef.pos_t_ns, imef.lat_deg, imef.lon_deg, imef.alt_m,
                          extend_s=600.0).gaps == []  # fmt: skip
    coast = (imef.pos_t_ns < imef.pos_t_ns[600]) | (imef.pos_t_ns > imef.pos_t_ns[2000])
    tc, lac, loc, hc = (a[coast] for a in (imef.pos_t_ns, imef.lat_deg, imef.lon_deg,
                                            imef.alt_m))  # fmt: skip
    (_, _, _, _), (gc,) = fill_gaps(tc, lac, loc, hc, 600.0)
    assert gc["ballistic"] == [True, None] and gc["filled_from"] is None
    assert ReferenceModel(t, la, lo, h).gaps == []
    # a sparse track (fixes every 10.1 s: fewer than 4 within 20 s of any interval) has none
    sp = slice(None, None, 101)
    assert fill_gaps(imef.pos_t_ns[sp], imef.lat_deg[sp], imef.lon_deg[sp], imef.alt_m[sp],
                     600.0)[1] == []  # fmt: skip
    # the mirror: the coasting track, then fixes at rest (a landed payload): not filled (an
    # arc forward from the coast would fall through the ground where drag and a parachute
    # slowed the rocket)
    k = 1200
    tm = np.concatenate([imef.pos_t_ns[:k], imef.pos_t_ns[k] + np.arange(60, 120) * 10**9])
    lm, om, hm = (np.concatenate([a[:k], np.full(60, a[k])])
                  for a in (imef.lat_deg, imef.lon_deg, imef.alt_m))  # fmt: skip
    fill, info = gap_fill(tm, lm, om, hm, k - 1, 600.0)
    assert info is not None and info["ballistic"] == [True, None]
    assert info["filled_from"] is None and fill[0].size == 0
    assert (tm[k] - tm[k - 1]) * 1e-9 > GAP_S


def test_streaming_reference_fills_a_gap_alike(imef: Any) -> None:
    """The topic path's model fills the gap as the whole-track model once the 20 s of fixes
    after it are in; until then nothing from ``lookahead`` fixes before the gap on is final
    (its coverage stops there), and its values equal the whole-track model's to 1e-9 nT."""
    t, la, lo, h = _pad_gap(imef, 90.0)
    ext = ReferenceModel(t, la, lo, h, extend_s=600.0)
    sr = StreamingReference(extend_s=600.0)
    t_b = int(imef.pos_t_ns[900])
    for k in range(t.size):
        sr.add_position(int(t[k]), float(la[k]), float(lo[k]), float(h[k]))
        if t[k] <= t_b + 20 * 10**9:
            assert sr.covered_until() < int(t[29 - sr.lookahead + 1]), k  # (pad fix 29: the gap's)
            assert sr.gaps == []
    assert sr.gaps == ext.gaps and sr.covered_until() > t_b + 10 * 10**9
    # a coasting gap is decided by the fixes before it, at once: no wait for those after it
    coast = (imef.pos_t_ns < imef.pos_t_ns[600]) | (imef.pos_t_ns > imef.pos_t_ns[1200])
    tc, lac, loc, hc = (a[coast] for a in (imef.pos_t_ns, imef.lat_deg, imef.lon_deg,
                                            imef.alt_m))  # fmt: skip
    sc = StreamingReference(extend_s=600.0)
    for k in range(601):
        sc.add_position(int(tc[k]), float(lac[k]), float(loc[k]), float(hc[k]))
    assert [g["ballistic"] for g in sc.gaps] == [[True, None]] and not sc._pending
    q = np.linspace(t[0], t[-1] - 5 * 10**9, 2000).astype(np.int64)
    q = q[q <= sr.covered_until()]
    np.testing.assert_allclose(sr.field_eci(q), ext.field_eci(q), rtol=0, atol=1e-9)
    np.testing.assert_allclose(sr.position_eci(q), ext.position_eci(q), rtol=0, atol=1e-6)
