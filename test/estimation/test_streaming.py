"""Streaming MEKF driver == batch run_filter (bit for bit), arrival order, rejections, re-init.

The flight is the simulator's IMEF scenario shortened to 40 s with the sun from 5 s, so the
start, the 20 s NIS watch and 15 s of accepted steps all fit.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from rocket_ads.estimation import mekf
from rocket_ads.estimation.streaming import (
    Rejections,
    StreamingFilter,
    StreamingReference,
    arrival_order,
    concat_chunks,
    feed,
)
from rocket_ads.reference import ReferenceModel
from rocket_ads.sensors.gyro import BRIDGE_NODES, HOLE_VAR_CAP
from rocket_ads.simulation import load_scenario, simulate

ARRAYS = [
    f.name
    for f in fields(mekf.FilterResult)
    if f.name
    not in (
        "active", "init_t_ns", "init_residual_px", "n_reinit", "attempts", "qc", "reacquired",
        "lost_stretches", "not_reacquired",
    )
]  # fmt: skip


@pytest.fixture(scope="module")
def flight() -> object:
    return simulate(load_scenario("imef", {"duration_s": 40, "dss": {"sun_from_s": 5.0}}), seed=1)


@pytest.fixture(scope="module")
def inputs(flight: object) -> mekf.FilterInputs:
    return mekf.prepare_inputs(flight)  # type: ignore[arg-type]


def assert_same(a: mekf.FilterResult, b: mekf.FilterResult) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, equal_nan=True, err_msg=name)
        else:
            assert np.array_equal(x, y), name
    assert a.init_t_ns == b.init_t_ns
    assert [(t.t_ns, t.outcome) for t in a.attempts] == [(t.t_ns, t.outcome) for t in b.attempts]


@pytest.mark.parametrize("plane", [0.0, 1.0])
def test_in_order_equals_batch_bitwise(inputs: mekf.FilterInputs, plane: float) -> None:
    cfg = mekf.FilterConfig(dss_plane_window=plane)
    ref = mekf.run_filter(inputs, cfg)
    sf = StreamingFilter(cfg)
    chunks = feed(sf, inputs, advance_every=37, window_ns=50_000_000)
    res = concat_chunks(chunks, cfg, sf.attempts)
    assert_same(res, ref)
    # the same kernel on the same numbers: identical to the last bit
    for name in ("q_plus", "P_plus", "cal_plus", "phi_top", "q_top"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert sf.rejections.total() == 0
    assert chunks[-1].last and sum(c.size for c in chunks) == ref.t_ns.size


def test_linearised_streaming_equals_batch(inputs: mekf.FilterInputs) -> None:
    """The rows at a first pass's calibration: streaming and batch, the same to the bit."""
    cfg = mekf.FilterConfig()
    first = mekf.run_filter(inputs, cfg)
    lin = mekf.Linearisation(first.t_ns, first.cal_plus[::-1].copy())  # any per-step point
    ref = mekf.run_filter(inputs, cfg, linearisation=lin)
    sf = StreamingFilter(cfg, linearisation=lin)
    res = concat_chunks(feed(sf, inputs, advance_every=37, window_ns=50_000_000), cfg, sf.attempts)
    assert_same(res, ref)
    for name in ("q_plus", "P_plus", "cal_plus"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert not np.array_equal(ref.P_plus[-1], first.P_plus[-1])


def test_linearisation_regressor_table_streaming_equals_batch(inputs: mekf.FilterInputs) -> None:
    """A linearisation with a ``Gamma_g`` regressor table (``gyro_regressor="smoothed"``):
    streaming and batch use it the same, to the bit; the chunks carry it per step (what the
    state record stores); samples the table does not list keep the raw reading."""
    cfg = mekf.FilterConfig(gyro_regressor="smoothed")
    first = mekf.run_filter(inputs, cfg)
    rng = np.random.default_rng(5)
    listed = np.sort(rng.choice(inputs.gyro_t_ns.size, inputs.gyro_t_ns.size // 2, replace=False))
    table = inputs.gyro[listed] * 1.3 + 0.01  # any regressor
    lin = mekf.Linearisation(first.t_ns, first.cal_plus, inputs.gyro_t_ns[listed], table)
    ref = mekf.run_filter(inputs, cfg, linearisation=lin)
    want = inputs.gyro.copy()
    want[listed] = table
    explicit = mekf.run_filter(
        inputs, cfg, linearisation=mekf.Linearisation(first.t_ns, first.cal_plus), gyro_reg=want
    )
    plain = mekf.run_filter(
        inputs, cfg, linearisation=mekf.Linearisation(first.t_ns, first.cal_plus)
    )
    sf = StreamingFilter(cfg, linearisation=lin)
    chunks = feed(sf, inputs, advance_every=37, window_ns=50_000_000)
    res = concat_chunks(chunks, cfg, sf.attempts)
    for name in ("q_plus", "P_plus", "cal_plus", "phi_top"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
        assert np.array_equal(getattr(explicit, name), getattr(ref, name)), name
    assert not np.array_equal(plain.phi_top, ref.phi_top)
    per_step = np.concatenate([c.gyro_reg for c in chunks if c.gyro_reg is not None])
    assert per_step.shape == (ref.t_ns.size, 3)
    np.testing.assert_array_equal(per_step, want[ref.gyro_index])


def test_shuffled_arrival_within_window_and_bad_samples_rejected(
    inputs: mekf.FilterInputs,
) -> None:
    cfg = mekf.FilterConfig()
    ref = mekf.run_filter(inputs, cfg)
    rng = np.random.default_rng(3)
    window = 60_000_000
    # arrival = stamp + a per-topic random delay (< window), monotone within each topic
    arr = []
    for k, t in ((0, inputs.gyro_t_ns), (1, inputs.mag_t_ns), (2, inputs.sun_t_ns)):
        delay = rng.integers(0, window - 5_000_000, t.size)
        a = np.maximum.accumulate(t + delay)
        arr += [(int(a[i]), k, i) for i in range(t.size)]
    arr.sort()
    assert [e[1] for e in arr] != [e[1] for e in arrival_order(inputs)]  # really shuffled
    logs: list[str] = []
    sf = StreamingFilter(cfg, log=logs.append)
    out = []
    n_bad = 0
    for n, (_, k, i) in enumerate(arr):
        if k == 0:
            sf.add_gyro(int(inputs.gyro_t_ns[i]), inputs.gyro[i], index=i)
            if i == 3000:  # duplicate, NaN, backwards (gyro_index counts arrivals unless given)
                assert not sf.add_gyro(int(inputs.gyro_t_ns[i]), inputs.gyro[i])
                assert not sf.add_gyro(int(inputs.gyro_t_ns[i]) + 1, [np.nan, 0.0, 0.0])
                assert not sf.add_gyro(int(inputs.gyro_t_ns[i - 5]), inputs.gyro[i - 5])
                n_bad += 3
        elif k == 1:
            sf.add_mag(int(inputs.mag_t_ns[i]), inputs.mag[i], inputs.B_eci[i])
            if i == 5000:
                late = int(sf.final_until) - 1_000_000
                assert not sf.add_sun(late, 10.0, inputs.S_eci[0], True)
                n_bad += 1
        else:
            sf.add_sun(
                int(inputs.sun_t_ns[i]), inputs.sun[i], inputs.S_eci[i], bool(inputs.sun_ok[i])
            )
        if n % 53 == 0:
            out += sf.advance(sf.latest_t_ns - window)
    out += sf.finish()
    assert_same(concat_chunks(out, cfg, sf.attempts), ref)
    rej = sf.rejections.counts
    assert rej["gyro"] == {"duplicate": 1, "non_finite": 1, "out_of_order": 1}
    assert rej["sun"] == {"late": 1}
    assert sf.rejections.total() == n_bad
    assert any("late" in m for m in logs) and any("duplicate" in m for m in logs)


def test_reinitialisation_identical_and_bad_start_never_emitted(
    inputs: mekf.FilterInputs,
) -> None:
    cfg = mekf.FilterConfig(reinit_threshold=1.2, max_reinit=3)  # forces re-initialisations
    ref = mekf.run_filter(inputs, cfg)
    assert [a.outcome for a in ref.attempts][-1] == "accepted" and ref.n_reinit >= 2
    emitted: list = []
    sf = StreamingFilter(cfg, on_steps=emitted.append)
    feed(sf, inputs, advance_every=37, window_ns=20_000_000)
    res = concat_chunks(emitted, cfg, sf.attempts)
    assert_same(res, ref)
    assert sf.n_reinit == ref.n_reinit
    # nothing of the rejected starts was emitted: the first step is the accepted start
    assert emitted[0].k0 == 0 and int(emitted[0].t_ns[0]) == ref.init_t_ns


@pytest.mark.parametrize("gate", [0.0, 100.0])
def test_a_start_off_in_roll_is_caught_on_a_slow_spinner(gate: float) -> None:
    """CAPER (1 rev/s, about one sun reading a second) with its first sun reading stamped
    0.3 s late: the start is 108 deg off in roll and the state puts every later sun reading
    behind the sensor (not used), so the watch saw no NIS and fewer than one window of sun
    readings in reinit_check_s: the whole flight was 107 deg off.  The unused readings count
    (mekf.watch_nis, mekf.unused_bad) and the watch waits for its first window
    (mekf.watching): the start is re-initialised on both paths alike, and the error is the
    clean flight's; one glint (a reading 300 px off, gated at 100) is no bad start."""
    from dataclasses import replace

    from rocket_ads.attitude import error_angle

    f = simulate(load_scenario("caper", {"duration_s": 90}), seed=1)
    bad = replace(
        f, sun_t_ns=f.sun_t_ns + np.where(np.arange(f.sun_t_ns.size) == 0, 300_000_000, 0)
    )
    ref = ReferenceModel(f.pos_t_ns, f.lat_deg, f.lon_deg, f.alt_m)
    cfg = mekf.FilterConfig(tam_gate=gate, dss_gate=gate)
    err = {}
    glint = replace(f, sun=f.sun + np.where(np.arange(f.sun.size) == 5, 300.0, 0.0))
    for name, fl in (("clean", f), ("bad", bad), ("glint", glint)):
        inp = mekf.prepare_inputs(fl, ref)
        assert int(np.sum(inp.sun_t_ns - inp.sun_t_ns[0] <= 20 * 10**9)) < 25
        res = mekf.run_filter(inp, cfg)
        sf = StreamingFilter(cfg)
        assert_same(concat_chunks(feed(sf, inp, advance_every=37, window_ns=20_000_000), cfg,
                                  sf.attempts), res)  # fmt: skip
        # (ungated, a glint's NIS fails the window by itself: the node gates at 100)
        assert sf.n_reinit == res.n_reinit == {"clean": 0, "bad": 1, "glint": int(not gate)}[name]
        j = np.searchsorted(f.truth.t_ns, res.t_ns)
        late = res.t_ns >= res.t_ns[0] + 10 * 10**9
        e = error_angle(f.truth.q[j[late]], res.q_plus[late])
        err[name] = float(np.degrees(e).mean())
    assert err["bad"] < 1.2 * err["clean"] + 0.05 and err["glint"] < 1.2 * err["clean"], err


@pytest.mark.parametrize(("bridge_s", "held_noise"), [(0.0, False), (0.0, True), (1.0, False)])
def test_hold_back_latency(inputs: mekf.FilterInputs, bridge_s: float, held_noise: bool) -> None:
    """Steps are held back until the start's NIS watch (reinit_check_s) has passed; then a
    gyro reading waits for its successor, with gyro_bridge_s (or reacquire_deg: both find
    the holes) for BRIDGE_NODES + 1 of them; the held noise alone does not wait."""
    cfg = mekf.FilterConfig(
        reinit_check_s=10.0, gyro_bridge_s=bridge_s, held_noise=held_noise, reacquire_deg=0.0
    )  # (reacquire_deg finds holes too: the same wait)
    sf = StreamingFilter(cfg)
    t_start = int(inputs.sun_t_ns[inputs.sun_ok][0])
    got = []
    for t, k, i in arrival_order(inputs):
        if k == 0:
            sf.add_gyro(t, inputs.gyro[i])
        elif k == 1:
            sf.add_mag(t, inputs.mag[i], inputs.B_eci[i])
        else:
            sf.add_sun(t, inputs.sun[i], inputs.S_eci[i], bool(inputs.sun_ok[i]))
        got += sf.advance(t - 1)  # samples at t from other topics may still come
        if t < t_start + 9_900_000_000:
            assert not got, "steps emitted during the watch period"
        if t > t_start + 10_200_000_000:
            break
    assert got and sf.started and sf.phase == "run" and sf.rejections.total() == 0
    assert int(got[0].t_ns[0]) == t_start
    # once accepted, the newest step waits only for its successor(s)
    dt = int(np.median(np.diff(inputs.gyro_t_ns)))
    ahead = BRIDGE_NODES + 1 if bridge_s > 0 else 1
    lag = t - int(got[-1].t_ns[-1])
    assert ahead * dt <= lag <= (ahead + 1) * dt


@pytest.mark.parametrize("mode", ["previous", "neighbors"])
def test_gyro_regressor_modes(inputs: mekf.FilterInputs, mode: str) -> None:
    cfg = mekf.FilterConfig(gyro_regressor=mode, reinit_check_s=0.0)
    ref = mekf.run_filter(inputs, cfg)
    sf = StreamingFilter(cfg)
    chunks = feed(sf, inputs, advance_every=37, window_ns=10_000_000)
    assert_same(concat_chunks(chunks, cfg, sf.attempts), ref)


def test_streaming_reference_matches_whole_track_model(flight: object) -> None:
    f = flight
    R = ReferenceModel(f.pos_t_ns, f.lat_deg, f.lon_deg, f.alt_m)  # type: ignore[attr-defined]
    full = R.field_eci(f.mag_t_ns)  # type: ignore[attr-defined]
    S = StreamingReference(lookahead=24, block=4)
    got = np.full_like(full, np.nan)
    done = 0
    for i in range(f.pos_t_ns.size):  # type: ignore[attr-defined]
        S.add_position(f.pos_t_ns[i], f.lat_deg[i], f.lon_deg[i], f.alt_m[i])  # type: ignore[attr-defined]
        hi = int(np.searchsorted(f.mag_t_ns, S.covered_until(), side="right"))  # type: ignore[attr-defined]
        if hi > done:
            got[done:hi] = S.field_eci(f.mag_t_ns[done:hi])  # type: ignore[attr-defined]
            done = hi
    assert 0 < done < full.shape[0]  # part of it evaluated before the end of the track
    S.finish()
    got[done:] = S.field_eci(f.mag_t_ns[done:])  # type: ignore[attr-defined]
    assert np.max(np.abs(got - full)) < 1e-14 * np.max(np.abs(full)) * 100  # ~1e-16 relative
    ts = f.sun_t_ns  # type: ignore[attr-defined]
    assert np.array_equal(S.sun_visible(ts), R.sun_visible(ts))
    np.testing.assert_allclose(S.position_eci(ts), R.position_eci(ts), rtol=1e-15, atol=1e-6)
    assert S.add_position(int(f.pos_t_ns[-1]), 0.0, 0.0, 0.0) == "duplicate"  # type: ignore[attr-defined]
    assert S.add_position(int(f.pos_t_ns[-1]) + 1, np.nan, 0.0, 0.0) == "non_finite"  # type: ignore[attr-defined]


def test_filter_with_reference_model_waits_for_positions(
    flight: object, inputs: mekf.FilterInputs
) -> None:
    """With a StreamingReference the filter evaluates B_eci/S_eci itself, positions interleaved."""
    f = flight
    cfg = mekf.FilterConfig()
    ref = mekf.run_filter(inputs, cfg)
    sf = StreamingFilter(cfg, StreamingReference())
    ev = [(int(t), 0, i) for i, t in enumerate(f.gyro_t_ns)]  # type: ignore[attr-defined]
    ev += [(int(t), 1, i) for i, t in enumerate(f.mag_t_ns)]  # type: ignore[attr-defined]
    ev += [(int(t), 2, i) for i, t in enumerate(f.sun_t_ns)]  # type: ignore[attr-defined]
    ev += [(int(t), 3, i) for i, t in enumerate(f.pos_t_ns)]  # type: ignore[attr-defined]
    ev.sort()
    out = []
    for n, (t, k, i) in enumerate(ev):
        if k == 0:
            sf.add_gyro(t, f.gyro[i])  # type: ignore[attr-defined]
        elif k == 1:
            sf.add_mag(t, f.mag[i])  # type: ignore[attr-defined]
        elif k == 2:
            sf.add_sun(t, f.sun[i])  # type: ignore[attr-defined]
        else:
            sf.add_position(t, f.lat_deg[i], f.lon_deg[i], f.alt_m[i])  # type: ignore[attr-defined]
        if n % 64 == 0:
            out += sf.advance(sf.latest_t_ns - 1)
            assert sf.final_until <= sf.reference.covered_until() or sf.final_until == -(2**63)
    out += sf.finish()
    res = concat_chunks(out, cfg, sf.attempts)
    assert res.t_ns.size == ref.t_ns.size and sf.rejections.total() == 0
    # the reference vectors differ from the whole-track ones by ~1e-16 (spline windows)
    d_att = np.max(np.abs(res.q_plus - ref.q_plus))
    sig = np.sqrt(np.diagonal(ref.P_plus, axis1=1, axis2=2))
    d_cal = np.max(np.abs(res.cal_plus - ref.cal_plus) / np.where(sig[:, 3:] > 0, sig[:, 3:], 1))
    assert d_att < 1e-12 and d_cal < 1e-10, (d_att, d_cal)


def test_rejections_counter() -> None:
    msgs: list[str] = []
    r = Rejections(msgs.append, max_logged=2)
    for k in range(5):
        r.add("imu", "late", 100 + k)
    r.add("mag", "non_finite", 7, n=3)
    assert r.counts == {"imu": {"late": 5}, "mag": {"non_finite": 3}}
    assert r.total() == 8 and r.total("imu") == 5
    assert len(msgs) == 3 and "stamp 100 ns" in msgs[0]
    assert r.first[("imu", "late")] == (100, "")


def test_no_start_without_sun(inputs: mekf.FilterInputs) -> None:
    sf = StreamingFilter(mekf.FilterConfig())
    for i in range(400):
        sf.add_gyro(int(inputs.gyro_t_ns[i]), inputs.gyro[i])
        sf.add_mag(int(inputs.mag_t_ns[i]), inputs.mag[i], inputs.B_eci[i])
    assert sf.finish() == [] and not sf.started and sf.steps_emitted == 0
    # before a start only a few samples are kept
    assert len(sf._g) <= 3 and len(sf._m) <= 2


@pytest.mark.parametrize("offset_ns", [0, 1_000_000])
def test_explicit_start_equals_batch_init(inputs: mekf.FilterInputs, offset_ns: int) -> None:
    """``StreamingFilter(start=...)`` == ``run_filter(init=...)``: same first step (the first
    sample at or after the requested stamp, also when the stamp falls between samples), same
    numbers, the samples before it unused."""
    cfg = mekf.FilterConfig(dss_plane_window=1.0)
    t0 = int(inputs.sun_t_ns[3]) + offset_ns
    q0 = np.array([0.1, -0.2, 0.3, 0.9])
    ref = mekf.run_filter(inputs, cfg, init=(t0, q0))
    assert ref.t_ns[0] >= t0 and (offset_ns == 0) == (ref.t_ns[0] == t0)
    sf = StreamingFilter(cfg, start=(t0, q0))
    res = concat_chunks(feed(sf, inputs, advance_every=37, window_ns=50_000_000), cfg, sf.attempts)
    assert_same(res, ref)
    assert sf.n_reinit == 0 and sf.init_t_ns == int(ref.t_ns[0])
    np.testing.assert_allclose(res.q_minus[0], q0 / np.linalg.norm(q0), rtol=0, atol=1e-15)


def test_explicit_start_rejects_a_non_quaternion() -> None:
    with pytest.raises(ValueError, match="unit quaternion"):
        StreamingFilter(mekf.FilterConfig(), start=(0, [0.0, 0.0, 0.0, 0.0]))


def test_set_config_before_the_start_only(inputs: mekf.FilterInputs) -> None:
    """A configuration set before any start attempt is the run's; after one it is refused."""
    cfg = mekf.FilterConfig(s_v=2.0 * mekf.FilterConfig().s_v)
    ref = mekf.run_filter(inputs, cfg)
    sf = StreamingFilter(mekf.FilterConfig())
    sf.set_config(cfg)
    res = concat_chunks(feed(sf, inputs, advance_every=37), cfg, sf.attempts)
    assert_same(res, ref)
    with pytest.raises(RuntimeError, match="already started"):
        sf.set_config(mekf.FilterConfig())
    assert sf.cfg is cfg


@pytest.mark.parametrize("span_s", [120.0, 2.0, 0.0])
def test_first_chunk_carries_the_gyro_before_the_start(
    inputs: mekf.FilterInputs, span_s: float
) -> None:
    """The run's first chunk carries the accepted gyro samples of the last ``pre_start_s``
    before its first step (all of them when the span covers the flight's start), no other
    chunk carries any, and ``pre_start_s = 0`` keeps none."""
    cfg = mekf.FilterConfig()
    sf = StreamingFilter(cfg, pre_start_s=span_s)
    chunks = feed(sf, inputs, advance_every=29, window_ns=30_000_000)
    first, rest = chunks[0], chunks[1:]
    assert first.k0 == 0 and all(c.pre_t_ns is None for c in rest)
    t0 = int(first.t_ns[0])
    g_t = inputs.gyro_t_ns
    want = (g_t < t0) & (g_t >= t0 - int(span_s * 1e9))
    if span_s == 0.0:
        assert first.pre_t_ns is None
        return
    assert first.pre_t_ns is not None and first.pre_gyro is not None
    np.testing.assert_array_equal(first.pre_t_ns, g_t[want])
    np.testing.assert_array_equal(first.pre_gyro, inputs.gyro[want])
    assert want.sum() > (0 if span_s < 5 else 900)  # the sun comes at 5 s (200 Hz)
    assert sf._pre_t is None  # released once carried


def test_gyro_before_the_start_is_bounded() -> None:
    """IMEF, sun from 110 s: with ``pre_start_s = 2`` the buffer never holds much more than
    that span plus the longest watch (``WATCH_MAX`` x ``reinit_check_s``) and the margin (not
    the whole wait), and the first chunk still carries exactly the 2 s before its first
    step."""
    from rocket_ads.estimation.streaming import _PRE_MARGIN_NS

    sc = load_scenario("imef", {"duration_s": 140, "dss": {"sun_from_s": 110.0}})
    inp = mekf.prepare_inputs(simulate(sc, seed=2))
    cfg = mekf.FilterConfig()
    sf = StreamingFilter(cfg, pre_start_s=2.0)
    held: list[int] = []

    def watch(n: int, total: int) -> None:
        if sf._pre_t is not None and n % 500 == 0:
            held.append(sum(int(b.size) for b in sf._pre_t))

    chunks = feed(sf, inp, advance_every=64, window_ns=30_000_000, on_sample=watch)
    t0 = int(chunks[0].t_ns[0])
    g_t = inp.gyro_t_ns
    want = (g_t < t0) & (g_t >= t0 - 2_000_000_000)
    assert chunks[0].pre_t_ns is not None
    np.testing.assert_array_equal(chunks[0].pre_t_ns, g_t[want])
    bound_s = 2.0 + mekf.WATCH_MAX * cfg.reinit_check_s + _PRE_MARGIN_NS * 1e-9 + 1.0
    assert t0 * 1e-9 - g_t[0] * 1e-9 > bound_s  # the wait is longer than what is kept
    assert max(held) <= bound_s * 200 + 64


INSTANT = {"gyro_sample": "instantaneous"}


@pytest.mark.parametrize(
    ("every", "window_ns", "sample"),
    [
        (37, 50_000_000, "instantaneous"),
        (1, 1, "instantaneous"),
        (500, 200_000_000, "instantaneous"),
        (23, 20_000_000, "mean"),
        (1, 1, "mean-jitter"),
        (37, 50_000_000, "mean-jitter"),
        (37, 50_000_000, "instantaneous-losses"),
        (5, 1, "mean-losses"),
    ],
)
def test_interval_gyro_streaming_equals_batch(
    inputs: mekf.FilterInputs, every: int, window_ns: int, sample: str
) -> None:
    """``gyro_sample`` ``instantaneous`` / ``mean``: each sample is final once its successor
    is, and the streaming filter holds the same two-sample rates as the batch (to the bit),
    for any advance pattern; the held rates are mekf.held_rates', not the readings.  With
    jittered gyro stamps the mean readings' cross term depends on the interval before each
    reading, which a chunk's first reading only knows from the last final stamp: the held
    rates are still the batch's to the bit (the filters themselves differ there by design:
    the streaming start takes the median gyro interval seen so far, the batch the flight's;
    module docstring)."""
    from dataclasses import replace

    jittered = sample == "mean-jitter"
    losses = sample.endswith("-losses")
    if losses:  # frame losses: the holes bridged alike (gyro_bridge_s)
        sample = sample.removesuffix("-losses")
        inputs = _frame_losses(inputs)
        bridged = mekf.held_rates(inputs, mekf.FilterConfig(gyro_sample=sample)).gyro
        plain = mekf.held_rates(
            inputs, mekf.FilterConfig(gyro_sample=sample, gyro_bridge_s=0.0)
        ).gyro
        assert np.count_nonzero(np.any(bridged != plain, axis=1)) >= 5
    if jittered:
        sample = "mean"
        jitter = np.random.default_rng(5).integers(-1_500_000, 1_500_000, inputs.gyro_t_ns.size)
        inputs = replace(inputs, gyro_t_ns=inputs.gyro_t_ns + jitter)  # 200 Hz: order kept
        assert np.all(np.diff(inputs.gyro_t_ns) > 0)
    cfg = mekf.FilterConfig(gyro_sample=sample)
    sf = StreamingFilter(cfg)
    chunks = feed(sf, inputs, advance_every=every, window_ns=window_ns)
    res = concat_chunks(chunks, cfg, sf.attempts)
    if not jittered:
        ref = mekf.run_filter(inputs, cfg)
        assert_same(res, ref)
        for name in ("q_plus", "P_plus", "phi_top", "w_hat"):
            assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    held = mekf.held_rates(inputs, cfg).gyro
    gyro = np.concatenate([c.gyro for c in chunks])
    rows = res.is_gyro
    assert np.array_equal(gyro[rows], held[res.gyro_index[rows]])
    assert not np.allclose(gyro[rows], inputs.gyro[res.gyro_index[rows]], rtol=0, atol=1e-6)
    # hold: the readings themselves (the default too, where no interval is a hole)
    assert mekf.held_rates(inputs, mekf.FilterConfig(gyro_bridge_s=0.0)) is inputs
    if not (jittered or losses):
        assert mekf.held_rates(inputs, mekf.FilterConfig()) is inputs


def test_instantaneous_gyro_with_rejected_samples(inputs: mekf.FilterInputs) -> None:
    """A rejected gyro sample (spike, NaN) is never anybody's successor: the screened stream
    gives the batch result of the accepted samples."""
    from dataclasses import replace

    from rocket_ads.estimation.validation import ValidationConfig

    cfg = mekf.FilterConfig(**INSTANT)
    bad = inputs.gyro.copy()
    bad[4000] = [50.0, 0.0, 0.0]  # a spike (gyro_spike 10 rad/s)
    bad[4500, 1] = np.nan
    noisy = replace(inputs, gyro=bad)
    keep = np.ones(inputs.gyro_t_ns.size, bool)
    keep[[4000, 4500]] = False
    clean = replace(inputs, gyro_t_ns=inputs.gyro_t_ns[keep], gyro=inputs.gyro[keep])
    ref = mekf.run_filter(clean, cfg)
    sf = StreamingFilter(cfg, validation=ValidationConfig())
    res = concat_chunks(feed(sf, noisy, advance_every=41, window_ns=30_000_000), cfg, sf.attempts)
    assert sf.rejections.counts["gyro"] == {"spike": 1, "non_finite": 1}
    for name in ("q_plus", "P_plus", "w_hat"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name


def test_interval_gyro_last_sample_released_after_an_open_ended_advance(
    inputs: mekf.FilterInputs,
) -> None:
    """``advance`` to the end of time (a delivery horizon without a reference bound) and then
    ``finish``: the held-back last gyro sample is still released, as in the batch."""
    cfg = mekf.FilterConfig(**INSTANT)
    ref = mekf.run_filter(inputs, cfg)
    sf = StreamingFilter(cfg)
    chunks = feed(sf, inputs, advance_every=41, window_ns=30_000_000, finish=False)
    chunks += sf.advance(2**63 - 2)
    chunks += sf.finish()
    res = concat_chunks(chunks, cfg, sf.attempts)
    assert res.t_ns.size == ref.t_ns.size
    assert np.array_equal(res.q_plus, ref.q_plus)


def test_interrupt_inside_a_step_leaves_the_filter_dirty(
    inputs: mekf.FilterInputs, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C lands where CPython next runs Python code: right after a kernel call, which
    has moved the state in place before the step counters follow.  The filter is then
    ``dirty``: ``finish()`` refuses to run on (it would repeat steps from the moved state:
    the final attitude was 0.72 off the batch's) and the chunks emitted before stand, each
    equal to the batch's steps."""
    cfg = mekf.FilterConfig()
    ref = mekf.run_filter(inputs, cfg)
    orig = mekf._run_steps
    calls = {"n": 0}

    def interrupted(*a: object, **k: object) -> object:
        out = orig(*a, **k)
        calls["n"] += 1
        if calls["n"] == 300:  # (the first chunks wait for the start to be accepted)
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(mekf, "_run_steps", interrupted)
    got: list = []
    sf = StreamingFilter(cfg, on_steps=got.append)
    with pytest.raises(KeyboardInterrupt):
        feed(sf, inputs, advance_every=37, window_ns=50_000_000)
    assert sf.dirty
    with pytest.raises(RuntimeError, match="interrupted mid-step"):
        sf.finish()
    t = np.concatenate([c.t_ns for c in got])
    q = np.concatenate([c.q_plus for c in got])
    assert 0 < t.size < ref.t_ns.size
    np.testing.assert_array_equal(t, ref.t_ns[: t.size])
    np.testing.assert_allclose(q, ref.q_plus[: t.size], rtol=0, atol=1e-12)
    monkeypatch.setattr(mekf, "_run_steps", orig)
    clean = StreamingFilter(cfg)
    feed(clean, inputs, advance_every=37, window_ns=50_000_000)
    assert not clean.dirty


def _frame_losses(
    inp: mekf.FilterInputs, burst: int = 10, share: float = 0.05
) -> mekf.FilterInputs:
    """Telemetry frame losses: gyro and TAM readings lost in bursts of ``burst`` samples
    (about ``share`` of them), the ones at sun readings kept."""
    from dataclasses import replace

    rng = np.random.default_rng(4)
    t = inp.gyro_t_ns
    keep = np.ones(t.size, bool)
    for a in np.flatnonzero(rng.random(t.size) < share / burst):
        keep[max(a, 6) : a + burst] = False
    keep |= np.isin(t, inp.sun_t_ns)
    km = ~np.isin(inp.mag_t_ns, t[~keep])
    return replace(
        inp, gyro_t_ns=t[keep], gyro=inp.gyro[keep], mag_t_ns=inp.mag_t_ns[km],
        mag=inp.mag[km], B_eci=inp.B_eci[km],
    )  # fmt: skip


def test_frame_losses_scale_the_held_noise_alike_on_every_path(inputs: mekf.FilterInputs) -> None:
    """After lost readings the held one's noise covers the whole interval
    (mekf.hold_noise_scale): the gyro block of Q is the continuous model's times
    ``(f(tau2) - f(tau1)) / (tau2 - tau1)`` with ``f = tau`` up to the nominal interval and
    ``tau^2 / dT`` beyond, on the kernel, the numpy reference loop and the streaming filter
    alike; with no losses the factor is exactly 1 (the same numbers as before)."""
    from rocket_ads.estimation.discretization import discretize

    lossy = _frame_losses(inputs)
    assert lossy.gyro_t_ns.size < inputs.gyro_t_ns.size - 40
    cfg = mekf.FilterConfig(reinit_check_s=5.0)
    ref = mekf.run_filter(lossy, cfg)
    slow = mekf.run_filter(lossy, cfg, reference=True)
    for name in ("q_plus", "cal_plus", "P_plus", "q_top"):  # as test_mekf compares them
        a, b = getattr(slow, name), getattr(ref, name)
        assert np.nanmax(np.abs(a - b) / (np.abs(b).max(axis=0) + 1e-300)) < 1e-8, name
    sf = StreamingFilter(cfg)
    chunks = feed(sf, lossy, advance_every=37, window_ns=50_000_000)
    res = concat_chunks(chunks, cfg, sf.attempts)
    assert_same(res, ref)
    # the holes' rates are bridged (gyro_bridge_s) alike: the streaming filter holds the
    # batch's rates, which differ from the readings at the bursts only
    held_w = mekf.held_rates(lossy, cfg).gyro
    bridged = np.any(held_w != lossy.gyro, axis=1)
    assert 5 <= bridged.sum() <= np.count_nonzero(np.diff(np.sort(lossy.gyro_t_ns)) > 7.5e6)
    rows = res.is_gyro
    gyro = np.concatenate([c.gyro for c in chunks])
    assert np.array_equal(gyro[rows], held_w[res.gyro_index[rows]])
    # Q against the definition, step by step (the held reading's stamp from the input)
    gt = np.sort(lossy.gyro_t_ns)
    dT = float(np.median(np.diff(gt)))
    held = gt[np.searchsorted(gt, ref.t_ns, side="right") - 1]
    tau1, tau2 = ref.t_ns[:-1] - held[:-1], ref.t_ns[1:] - held[:-1]

    def f(tau: np.ndarray) -> np.ndarray:  # the held variance / s_v^2: tau, tau^2/dT beyond dT
        return np.where(tau <= dT, tau, tau * tau / dT)

    scale = (f(tau2) - f(tau1)) / (tau2 - tau1)
    assert scale.max() > 5.0 and np.mean(scale == 1.0) > 0.9  # the bursts, and the rest
    qc = ref.qc * np.ones((scale.size, 1))
    qc[:, 0:3] *= scale[:, None]
    # plus the rate's change over each hole (sensors.gyro.hole_variances), D (tau - dT)^2
    og = np.argsort(lossy.gyro_t_ns, kind="stable")
    hv = mekf.held_hole_variances(lossy, cfg, dT, mekf._held_rates(lossy, cfg)[1])
    assert hv is not None and np.count_nonzero(np.any(hv > 0.0, axis=1)) >= 5
    D = hv[og][np.searchsorted(gt, held[:-1])]
    a = np.maximum(tau1 - dT, 0.0) * 1e-9
    b = np.maximum(tau2 - dT, 0.0) * 1e-9
    cap = HOLE_VAR_CAP
    extra = (np.minimum(D * b[:, None] ** 2, cap) - np.minimum(D * a[:, None] ** 2, cap)) / (
        (tau2 - tau1)[:, None] * 1e-9
    )
    assert np.count_nonzero(extra) >= 5
    qc[:, 0:3] += extra
    reg = held_w[ref.gyro_index[:-1]]  # gyro_regressor "raw": the held (bridged) rate
    _, q_top, _ = discretize(ref.w_hat[:-1], reg, np.diff(ref.t_ns) * 1e-9, qc)
    np.testing.assert_allclose(q_top[:, :, 0:3], ref.q_top[:-1, :, 0:3], rtol=1e-10, atol=1e-18)
    # summed over a held interval the steps give the held sample's variance s_v^2 H^2 / dT
    t_held, sub = 0, np.array([0, 3_000_000, 5_000_000, 12_000_000], np.int64)
    total = sum(
        mekf.hold_noise_scale(int(a), int(b), t_held, 5e6) * (b - a)
        for a, b in zip(sub[:-1], sub[1:], strict=True)
    )
    assert total == pytest.approx(12e6**2 / 5e6, rel=1e-12)
    assert mekf.hold_noise_scale(7, 5_000_007, 7, 5e6) == 1.0
    # inside a nominal interval (a sun reading between two gyro readings, a jittered stamp):
    # MODEL.md's model exactly; a shorter interval never gets less
    assert mekf.hold_noise_scale(1_300_000, 5_000_000, 0, 5e6) == 1.0
    assert mekf.hold_noise_scale(0, 3_000_000, 0, 5e6) == 1.0
    assert mekf.hold_noise_scale(3_000_000, 6_000_000, 0, 5e6) > 1.0


def test_held_noise_leaves_asynchronous_sensors_alone(inputs: mekf.FilterInputs) -> None:
    """Sun readings 1.3 ms after the gyro's stamps, no losses: held_noise changes nothing."""
    from dataclasses import replace

    shifted = replace(inputs, sun_t_ns=inputs.sun_t_ns + 1_300_000)
    a = mekf.run_filter(shifted, mekf.FilterConfig(reinit_check_s=5.0))
    b = mekf.run_filter(shifted, mekf.FilterConfig(reinit_check_s=5.0, held_noise=False))
    assert np.array_equal(a.q_top, b.q_top) and np.array_equal(a.P_plus, b.P_plus)


def _frames_lost(inp: mekf.FilterInputs, t0_s: float, dur_s: float) -> mekf.FilterInputs:
    """Every sensor's readings of ``[t0, t0 + dur)`` after the first gyro stamp lost."""
    from dataclasses import replace

    a = int(inp.gyro_t_ns[0]) + int(t0_s * 1e9)
    b = a + int(dur_s * 1e9)

    def keep(t: np.ndarray) -> np.ndarray:
        return (t < a) | (t >= b)

    kg, km, ks = keep(inp.gyro_t_ns), keep(inp.mag_t_ns), keep(inp.sun_t_ns)
    return replace(
        inp, gyro_t_ns=inp.gyro_t_ns[kg], gyro=inp.gyro[kg], mag_t_ns=inp.mag_t_ns[km],
        mag=inp.mag[km], B_eci=inp.B_eci[km], sun_t_ns=inp.sun_t_ns[ks], sun=inp.sun[ks],
        S_eci=inp.S_eci[ks], sun_ok=None if inp.sun_ok is None else inp.sun_ok[ks],
    )  # fmt: skip


def _every_path(
    inp: mekf.FilterInputs, cfg: mekf.FilterConfig, ref: mekf.FilterResult
) -> list[StreamingFilter]:
    """The numpy reference loop gives the batch's numbers (to 1e-8) and the streaming filter
    (two advance patterns) gives them to the bit; returns the streaming filters."""
    slow = mekf.run_filter(inp, cfg, reference=True)
    for name in ("q_plus", "P_plus", "q_top"):
        x, y = getattr(slow, name), getattr(ref, name)
        assert np.nanmax(np.abs(x - y) / (np.abs(y).max(axis=0) + 1e-300)) < 1e-8, name
    out = []
    for every, window in ((37, 50_000_000), (400, 300_000_000)):
        sf = StreamingFilter(cfg)
        res = concat_chunks(feed(sf, inp, advance_every=every, window_ns=window), cfg,
                            sf.attempts)  # fmt: skip
        assert_same(res, ref)
        out.append(sf)
    return out


def test_lost_hole_reacquired_alike_on_every_path(
    flight: object, inputs: mekf.FilterInputs
) -> None:
    """A 0.6 s hole in every sensor (120 gyro readings: not bridged) taken as lost
    (reacquire_deg 0.5 here; IMEF's coning makes it a few degrees): at the first step after
    it the attitude is the initializer's at the next sun reading turned back with the gyro,
    within a few degrees of the truth; the transition across the hole carries RESET_VAR; the
    numpy reference loop and the streaming filter (two advance patterns) give the same, and
    with reacquire_deg 0 nothing is re-acquired."""
    from rocket_ads.attitude import error_angle

    lossy = _frames_lost(inputs, 20.0, 0.6)
    cfg = mekf.FilterConfig(reinit_check_s=5.0, reacquire_deg=0.5)
    ref = mekf.run_filter(lossy, cfg)
    assert len(ref.reacquired) == 1
    r = ref.reacquired[0]
    gt = np.sort(lossy.gyro_t_ns)
    i = int(np.flatnonzero(np.diff(gt) > 0.5e9)[0])
    assert (r.hole_t_ns, r.t_ns) == (int(gt[i]), int(gt[i + 1]))
    assert r.hole_s == pytest.approx((gt[i + 1] - gt[i]) * 1e-9)
    kb = int(np.searchsorted(ref.t_ns, r.t_ns))
    assert np.all(np.diagonal(ref.q_top[kb - 1, :, 0:3]) >= 0.99 * mekf.RESET_VAR)
    assert np.all(np.diagonal(ref.q_top[kb, :, 0:3]) < 1e-3)
    truth = flight.truth  # type: ignore[attr-defined]
    j = np.searchsorted(truth.t_ns, ref.t_ns)
    err = np.degrees(error_angle(truth.q[j], ref.q_minus))
    assert err[kb] < 5.0  # the re-acquired attitude, before any update
    assert err[-1000:].mean() < 2.0  # and the filter converged again (IMEF: about 1 deg)
    for sf in _every_path(lossy, cfg, ref):
        assert [(x.t_ns, x.hole_t_ns) for x in sf.reacquired] == [(r.t_ns, r.hole_t_ns)]
        (meta,) = sf.summary()["reacquired"]
        assert meta["t_ns"] == r.t_ns and meta["hole_s"] == pytest.approx(r.hole_s)
    assert mekf.run_filter(lossy, cfg.with_changes(reacquire_deg=0.0)).reacquired == []
    # the default limit (30 deg): IMEF's hole is not lost
    assert mekf.run_filter(lossy, mekf.FilterConfig(reinit_check_s=5.0)).reacquired == []


def test_bridged_hole_lost_by_its_bridges_error(inputs: mekf.FilterInputs) -> None:
    """A 0.15 s hole in every sensor (30 readings: bridged) whose bridge's error (its trial
    holes) is over reacquire_deg is lost too: re-acquired at its end, the streaming filter's
    numbers the batch's; under the limit it is only bridged."""
    lossy = _frames_lost(inputs, 20.0, 0.15)
    cfg = mekf.FilterConfig(reinit_check_s=5.0)
    raw = lossy
    _, bridged = mekf._held_rates(raw, cfg)
    gt = np.sort(lossy.gyro_t_ns)
    i = int(np.flatnonzero(np.diff(gt) > 0.1e9)[0])
    assert i in np.asarray(bridged).tolist()
    hv = mekf.held_hole_variances(raw, cfg, 5e6, bridged)
    assert hv is not None
    D = hv[np.argsort(raw.gyro_t_ns, kind="stable")][i]
    sig_deg = np.degrees(np.sqrt(D.max()) * (gt[i + 1] - gt[i] - 5e6) * 1e-9)
    assert 0.0 < sig_deg < 30.0  # IMEF's coning: a fraction of a degree
    assert mekf.run_filter(lossy, cfg).reacquired == []
    cfg = cfg.with_changes(reacquire_deg=0.9 * sig_deg)
    assert mekf.lost_gyro_holes(raw, cfg, bridged, hv) == [(int(gt[i]), int(gt[i + 1]))]
    assert mekf.lost_gyro_holes(raw, cfg, bridged) == []
    ref = mekf.run_filter(lossy, cfg)
    assert [(r.hole_t_ns, r.t_ns) for r in ref.reacquired] == [(int(gt[i]), int(gt[i + 1]))]
    for every, window in ((37, 50_000_000), (400, 300_000_000)):
        sf = StreamingFilter(cfg)
        res = concat_chunks(feed(sf, lossy, advance_every=every, window_ns=window), cfg,
                            sf.attempts)  # fmt: skip
        assert_same(res, ref)
        assert sf.reacquired == ref.reacquired
    assert mekf.run_filter(lossy, cfg.with_changes(reacquire_deg=1.1 * sig_deg)).reacquired == []


def test_bridged_hole_without_trial_room_is_never_lost(inputs: mekf.FilterInputs) -> None:
    """Three 0.15 s holes in every sensor, 42 and 4 readings apart: the third is bridged but
    no trial hole fits before it (each would cross one of the others), so its ``D`` is the
    structure function's -- what a hold misses, not what the bridge does -- and it never
    judges the hole lost (``gyro.measured_hole_variances``); the two with trials do.  The
    batch, the numpy reference and the streaming filter alike."""
    lossy = _frames_lost(_frames_lost(_frames_lost(inputs, 20.0, 0.15), 20.36, 0.15), 20.53, 0.15)
    cfg = mekf.FilterConfig(reinit_check_s=5.0)
    _, bridged = mekf._held_rates(lossy, cfg)
    gt = np.sort(lossy.gyro_t_ns)
    holes = np.flatnonzero(np.diff(gt) > 0.1e9)
    assert holes.size == 3 and np.all(np.isin(holes, bridged))
    hv, measured = mekf._held_hole_variances(lossy, cfg, 5e6, bridged)
    assert hv is not None and measured is not None
    og = np.argsort(lossy.gyro_t_ns, kind="stable")
    D, M = hv[og][holes], measured[og][holes]
    assert np.all(D > 0.0) and np.all(M[:2] == D[:2]) and np.all(M[2] == 0.0)
    width = (gt[holes + 1] - gt[holes] - 5e6) * 1e-9
    sig_deg = np.degrees(np.sqrt(D.max(axis=1)) * width)
    cfg = cfg.with_changes(reacquire_deg=0.9 * float(sig_deg.min()))
    pairs = [(int(gt[i]), int(gt[i + 1])) for i in holes]
    assert mekf.lost_gyro_holes(lossy, cfg, bridged, hv) == pairs  # the fallback's D: lost
    assert mekf.lost_gyro_holes(lossy, cfg, bridged, measured) == pairs[:2]
    ref = mekf.run_filter(lossy, cfg)
    seen = [r.hole_t_ns for r in ref.reacquired] + [x.hole_t_ns for x in ref.lost_stretches]
    seen += [a for a, _ in ref.not_reacquired]
    assert sorted(set(seen)) == [a for a, _ in pairs[:2]]
    for sf in _every_path(lossy, cfg, ref):
        assert sf.reacquired == ref.reacquired and sf.lost_stretches == ref.lost_stretches


def test_late_reacquisition_with_a_slower_tam() -> None:
    """A TAM at 50 Hz beside the 200 Hz gyro: while the streaming filter runs a lost stretch
    (steps to the final readings, advanced one sample at a time), it keeps the TAM readings a
    late re-acquisition's sun reading takes (up to 100 ms before it), so it re-acquires at
    the batch's sun reading with the batch's numbers (it once pruned them and took a later
    one)."""
    f = simulate(load_scenario("imef", {"duration_s": 40, "dss": {"sun_from_s": 5.0},
                                        "rates": {"tam_hz": 50.0}}), seed=1)  # fmt: skip
    inp = mekf.prepare_inputs(f)
    s = _sun_after(inp, 12.0)
    lossy = _frames_lost(inp, (s + 5_000_000 - int(inp.gyro_t_ns[0])) * 1e-9, 0.6)
    a = s + 605_000_000
    dark = _sun_lost(lossy, a, a + 12_000_000_000)
    cfg = mekf.FilterConfig(reinit_check_s=5.0, reacquire_deg=0.5)
    ref = mekf.run_filter(dark, cfg)
    assert len(ref.lost_stretches) == 1 and len(ref.reacquired) == 1
    for every, window in ((1, 20_000_000), (37, 50_000_000)):
        sf = StreamingFilter(cfg)
        res = concat_chunks(feed(sf, dark, advance_every=every, window_ns=window), cfg,
                            sf.attempts)  # fmt: skip
        assert sf.reacquired == ref.reacquired
        assert_same(res, ref)


def test_lost_hole_at_the_watchs_sun_step(inputs: mekf.FilterInputs) -> None:
    """A lost hole right after a sun reading inside the start's NIS watch (the step before
    the hole's end is the sun step where the batch's watch pauses): re-acquired, the
    streaming filter's numbers the batch's to the bit."""
    s = _sun_after(inputs, 8.0)
    lossy = _frames_lost(inputs, (s + 5_000_000 - int(inputs.gyro_t_ns[0])) * 1e-9, 0.6)
    cfg = mekf.FilterConfig(reacquire_deg=0.5)  # (reinit_check_s 20: the hole in the watch)
    ref = mekf.run_filter(lossy, cfg)
    assert len(ref.reacquired) == 1 and ref.reacquired[0].t_sun_ns > s
    assert ref.lost_stretches == [] and ref.not_reacquired == []
    sf = StreamingFilter(cfg)
    res = concat_chunks(feed(sf, lossy, advance_every=37, window_ns=50_000_000), cfg,
                        sf.attempts)  # fmt: skip
    for name in ("q_plus", "P_plus", "q_top"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert [x.t_ns for x in sf.reacquired] == [ref.reacquired[0].t_ns]
    assert sf.not_reacquired == [] and sf.lost_stretches == []


def _sun_after(inputs: mekf.FilterInputs, t_s: float) -> int:
    """The first sun stamp ``t_s`` after the first gyro stamp."""
    st = np.sort(inputs.sun_t_ns)
    return int(st[np.searchsorted(st, int(inputs.gyro_t_ns[0]) + int(t_s * 1e9))])


def _sun_lost(inp: mekf.FilterInputs, a: int, b: int) -> mekf.FilterInputs:
    from dataclasses import replace

    keep = (inp.sun_t_ns < a) | (inp.sun_t_ns >= b)
    return replace(inp, sun_t_ns=inp.sun_t_ns[keep], sun=inp.sun[keep], S_eci=inp.S_eci[keep],
                   sun_ok=None if inp.sun_ok is None else inp.sun_ok[keep])  # fmt: skip


@pytest.mark.parametrize("dark_s", [12.0, 40.0])
def test_lost_stretch_without_sun(flight: object, inputs: mekf.FilterInputs, dark_s: float) -> None:
    """A lost hole (0.6 s, reacquire_deg 0.5) after which no sun reading comes for
    ``dark_s``: no re-acquisition within the 10 s limit, so the steps from the hole's end are
    a lost stretch -- the transition into it carries RESET_VAR, no TAM or DSS reading is
    used in it, the attitude's sigma says it is unknown (and covers the error) -- until the
    first sun reading after the gap re-acquires the attitude at its own step (a late
    re-acquisition, its transition RESET_VAR too; 12 s).  With no sun reading to the end
    (40 s) the stretch runs to the end and the hole is named not re-acquired.  The numpy
    reference loop and the streaming filter (its summary too) give the batch's numbers."""
    from rocket_ads.attitude import error_angle

    s = _sun_after(inputs, 12.0)
    t_hole = s + 5_000_000
    lossy = _frames_lost(inputs, (t_hole - int(inputs.gyro_t_ns[0])) * 1e-9, 0.6)
    a = t_hole + 600_000_000
    dark = _sun_lost(lossy, a, a + int(dark_s * 1e9))
    cfg = mekf.FilterConfig(reinit_check_s=5.0, reacquire_deg=0.5)
    ref = mekf.run_filter(dark, cfg)
    (lost,) = ref.lost_stretches
    kb = int(np.searchsorted(ref.t_ns, lost.t_ns))
    assert lost.hole_t_ns == int(ref.t_ns[kb - 1]) and lost.hole_s > 0.55
    assert np.all(np.diagonal(ref.q_top[kb - 1, :, 0:3]) >= 0.99 * mekf.RESET_VAR)
    if dark_s < 20.0:
        (r,) = ref.reacquired
        assert r.t_ns == r.t_sun_ns >= a + int(dark_s * 1e9) and r.hole_t_ns == lost.hole_t_ns
        assert r.hole_s == lost.hole_s and ref.not_reacquired == []
        ks = int(np.searchsorted(ref.t_ns, r.t_ns))
        assert np.all(np.diagonal(ref.q_top[ks - 1, :, 0:3]) >= 0.99 * mekf.RESET_VAR)
    else:
        assert ref.reacquired == []
        assert ref.not_reacquired == [(lost.hole_t_ns, lost.t_ns)]
        ks = ref.t_ns.size
    in_stretch = (ref.tam_step >= kb) & (ref.tam_step < ks)
    assert in_stretch.sum() > 100 and not ref.tam_used[in_stretch].any()
    assert ref.tam_used[ref.tam_step < kb].any()
    assert np.all(np.isnan(ref.step_nis[kb:ks]))
    sig = np.sqrt(np.diagonal(ref.P_plus[kb:ks, 0:3, 0:3], axis1=1, axis2=2))
    assert sig.min() > 9.9  # rad: unknown
    # the calibration is left as it was (no update), its covariance grows by the noise only
    assert np.array_equal(ref.cal_plus[kb], ref.cal_plus[ks - 1])
    truth = flight.truth  # type: ignore[attr-defined]
    j = np.searchsorted(truth.t_ns, ref.t_ns)
    err = np.degrees(error_angle(truth.q[j], ref.q_plus))
    if dark_s < 20.0:
        assert err[ks] < 5.0  # re-acquired
        assert err[-500:].mean() < 2.0
    for sf in _every_path(dark, cfg, ref):
        assert sf.lost_stretches == ref.lost_stretches
        assert sf.reacquired == ref.reacquired and sf.not_reacquired == ref.not_reacquired
        summ = sf.summary()
        assert [x["t_ns"] for x in summ["lost"]] == [lost.t_ns]
        assert summ["not_reacquired"] == [list(h) for h in ref.not_reacquired]
