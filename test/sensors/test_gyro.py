"""Rate-gyro model (MODEL.md §2.1): Gamma_g, Mg, corrected rate and its inverse."""

from __future__ import annotations

import numpy as np
import pytest

from rocket_ads.attitude import error_vector, identity, propagate
from rocket_ads.estimation.state import paper_truth_calibration, split_calibration
from rocket_ads.sensors.gyro import (
    BRIDGE_NODES,
    HOLE_VAR_CAP,
    bridge_error_variances,
    bridge_rates,
    corrected_rate,
    corrected_rate_1,
    gamma_g,
    gamma_g_1,
    hold_change_density,
    hole_rate_variances,
    hole_variances,
    interval_rates,
    lost_holes,
    measured_hole_variances,
    mg_matrix,
    noise_density,
    raw_rate,
    sample_variance,
)

RNG = np.random.default_rng(20240611)


def _mg_by_name(ex, ey, ez, lgx, lgy, lgz):
    """MODEL.md §2.1 Mg written out from the named parameters."""
    return np.array([[lgx, ez, ey], [0.0, lgy, ex], [0.0, 0.0, lgz]])


def test_mg_matrix_layout_matches_spec():
    m = RNG.normal(size=6)
    np.testing.assert_array_equal(mg_matrix(m), _mg_by_name(*m))


def test_gamma_g_times_mg_equals_mg_times_w():
    w = RNG.normal(size=(7, 3))
    m = RNG.normal(size=(7, 6))
    lhs = np.einsum("kij,kj->ki", gamma_g(w), m)
    rhs = np.array([_mg_by_name(*mk) @ wk for mk, wk in zip(m, w)])
    np.testing.assert_allclose(lhs, rhs, rtol=1e-13, atol=1e-13)
    assert gamma_g(np.zeros((2, 4, 3))).shape == (2, 4, 3, 6)


def test_corrected_rate_equals_matrix_form():
    w = RNG.normal(size=(5, 3))
    m = RNG.normal(scale=0.05, size=6)
    beta = RNG.normal(scale=0.01, size=3)
    expect = (np.eye(3) + _mg_by_name(*m)) @ w.T - beta[:, None]
    np.testing.assert_allclose(corrected_rate(w, m, beta), expect.T, rtol=1e-13, atol=1e-14)
    # Gamma_g form of the same
    via_gamma = w + np.einsum("kij,j->ki", gamma_g(w), m) - beta
    np.testing.assert_allclose(corrected_rate(w, m, beta), via_gamma, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("with_noise", [False, True])
def test_raw_rate_round_trip(with_noise):
    cal = split_calibration(paper_truth_calibration())
    w_b = RNG.normal(scale=[36.0, 0.3, 0.3], size=(50, 3))
    eta = RNG.normal(scale=1e-3, size=(50, 3)) if with_noise else None
    w_raw = raw_rate(w_b, cal["m_g"], cal["beta"], eta)
    # independent inverse: solve (I + Mg) w~ = w_b + beta + eta
    rhs = w_b + cal["beta"] + (0.0 if eta is None else eta)
    solved = np.linalg.solve(np.eye(3) + mg_matrix(cal["m_g"]), rhs.T).T
    np.testing.assert_allclose(w_raw, solved, rtol=1e-12, atol=1e-13)
    back = corrected_rate(w_raw, cal["m_g"], cal["beta"])
    np.testing.assert_allclose(back, rhs - cal["beta"], rtol=1e-12, atol=1e-12)


def test_broadcasting_per_sample_calibration():
    w = RNG.normal(size=(3, 4, 3))
    m = RNG.normal(scale=0.02, size=(4, 6))
    beta = RNG.normal(size=3)
    out = corrected_rate(w, m, beta)
    assert out.shape == (3, 4, 3)
    np.testing.assert_allclose(out[1, 2], corrected_rate(w[1, 2], m[2], beta))
    np.testing.assert_allclose(raw_rate(out, m, beta), w, rtol=1e-12, atol=1e-12)


def test_njit_kernels_equal_vectorised():
    for _ in range(10):
        w = RNG.normal(size=3)
        m = RNG.normal(scale=0.05, size=6)
        beta = RNG.normal(scale=0.01, size=3)
        out = np.full((3, 6), np.nan)
        gamma_g_1(w, out)
        np.testing.assert_array_equal(out, gamma_g(w))
        np.testing.assert_allclose(
            corrected_rate_1(w, m, beta), corrected_rate(w, m, beta), rtol=1e-15, atol=1e-15
        )


def test_sample_variance_and_noise_density():
    # caper: 0.2 deg/sqrt(s) at 20 Hz is (0.2 deg)^2 * 20 per sample
    s_v = np.radians([0.2, 0.3, 1.4])
    var = sample_variance(s_v, 0.05)
    np.testing.assert_allclose(var, np.radians([0.2, 0.3, 1.4]) ** 2 * 20.0, rtol=1e-15)
    np.testing.assert_allclose(noise_density(var, 0.05), s_v, rtol=1e-15)
    # white noise of density s_v averaged over dT has that variance
    dt, n = 1e-3, 400_000
    fine = RNG.normal(size=(n, 3)) * (s_v / np.sqrt(dt))
    avg = fine.reshape(-1, 10, 3).mean(axis=1)  # samples at 10 dt
    np.testing.assert_allclose(avg.var(axis=0) / sample_variance(s_v, 10 * dt), 1.0, atol=0.03)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="interval"):
            sample_variance(s_v, bad)
        with pytest.raises(ValueError, match="interval"):
            noise_density(var, bad)
    for bad_var in ([1e-4, -1e-4, 1e-4], [1e-4, float("inf"), 1e-4]):
        with pytest.raises(ValueError, match="finite"):
            noise_density(bad_var, 0.05)


# --------------------------------------------------------------- instantaneous readings


def _coning(t):
    """A prolate spinner's body rate (SCENARIOS.md): 1 rev/s spin, 30 deg/s coning."""
    wx, a = 2 * np.pi, np.radians(30.0)
    lam = 0.95 * wx
    t = np.asarray(t, dtype=float)
    return np.stack([np.full_like(t, wx), a * np.cos(lam * t), -a * np.sin(lam * t)], axis=-1)


def _continuous(t0, dt, n=4000):
    """Rotation over ``[t0, t0 + dt]`` of the continuous ``_coning`` rate (4000 midpoint
    steps, the slow reference) and the mean rate over it."""
    from rocket_ads.attitude import identity, propagate

    q = identity()
    tm = t0 + (np.arange(n) + 0.5) * dt / n
    for j in range(n):
        q = propagate(q, _coning(tm[j]), dt / n)
    return q, _coning(tm).mean(axis=0)


def _one_interval_errors(dt, sample="instantaneous"):
    """Rotation error [rad] over the interval ``[0.3, 0.3 + dt]`` s of ``_coning``: holding
    the reading at its start (the paper's P-37), the plain estimate of the mean rate (the mean
    of the two readings, or the successor's reading), the two-sample rate and the two-sample
    rate with the cross term's sign flipped.  ``instantaneous`` readings are the rates at
    the stamps; ``mean`` ones the mean rate over the interval ending at the stamp."""
    from rocket_ads.attitude import error_angle, identity, propagate

    t0 = 0.3
    q, mean_now = _continuous(t0, dt)
    if sample == "instantaneous":
        w = _coning(t0 + np.array([0.0, dt]))
        plain = 0.5 * (w[0] + w[1])
    else:
        w = np.stack([_continuous(t0 - dt, dt)[1], mean_now])
        plain = w[1]
    w_int = interval_rates(np.array([0, int(round(dt * 1e9))], dtype=np.int64), w, 1.0, sample)
    np.testing.assert_array_equal(w_int[1], w[1])  # the last sample keeps its reading
    flipped = plain - dt / 12.0 * np.cross(w[0], w[1])
    return [
        float(error_angle(q, propagate(identity(), rate, dt)))
        for rate in (w[0], plain, w_int[0], flipped)
    ]


@pytest.mark.parametrize("sample", ["instantaneous", "mean"])
def test_interval_rates_follow_the_continuous_motion(sample):
    """Held over one interval, the two-sample rate reproduces the rotation of the continuous
    rate far better than holding the reading; the cross term's sign is the one of the
    filter's Omega (flipped it is worse than without it); from 20 Hz to 100 Hz the hold's
    error falls as dT^2 (25 x), the two-sample rate's at least as dT^3 (125 x; mean readings
    dT^4)."""
    hold, plain, two, flipped = _one_interval_errors(0.05, sample)
    assert two < 0.1 * hold and two < 0.6 * plain < flipped
    hold5, _, two5, _ = _one_interval_errors(0.01, sample)
    assert 20 < hold / hold5 < 30
    assert two / two5 > 100


def test_interval_rates_mean_readings_of_unequal_intervals():
    """Mean readings over intervals of different lengths (a jittery IMU clock): the cross
    term weighs the interval before (``dT^2 / (6 (dT_prev + dT))``), which follows the
    continuous motion about 3.5 times better than the equal-interval ``dT / 12`` when the
    lengths differ by a factor 2-2.5 (and is that for equal ones); a gap or a
    zero-length interval before leaves it out; the stamp before the first reading
    (``t_prev_ns``) makes a chunk give what one call over all readings gives."""
    from rocket_ads.attitude import error_angle, identity, propagate

    t0 = 0.3
    for h1, h2 in ((0.02, 0.05), (0.06, 0.03)):
        q, mean_now = _continuous(t0, h2)
        w_prev = _continuous(t0 - h1, h1)[1]
        w = np.stack([np.zeros(3), w_prev, mean_now])
        t = np.round(np.array([t0 - h1, t0, t0 + h2]) * 1e9).astype(np.int64)
        held = interval_rates(t, w, 1.0, "mean")[1]  # the interval [t0, t0 + h2]
        equal = mean_now + h2 / 12.0 * np.cross(w_prev, mean_now)
        err = [float(error_angle(q, propagate(identity(), r, h2))) for r in (held, equal)]
        assert err[0] < 0.4 * err[1], (h1, h2, err)
    t = np.array([0, 50_000_000, 100_000_000], dtype=np.int64)
    w = RNG.normal(size=(3, 3))
    np.testing.assert_allclose(
        interval_rates(t, w, 1.0, "mean")[1], w[2] + 0.05 / 12 * np.cross(w[1], w[2]), rtol=1e-15
    )
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.integers(4_000_000, 6_000_000, 50)).astype(np.int64)
    t[20] = t[19]  # a duplicate stamp
    t[30:] += 1_000_000_000  # a gap before reading 30
    w = rng.normal(size=(50, 3))
    whole = interval_rates(t, w, 0.25, "mean")
    for k in (1, 7, 21, 31):
        part = interval_rates(t[k:], w[k:], 0.25, "mean", t_prev_ns=int(t[k - 1]))
        np.testing.assert_array_equal(part, whole[k:])
    # after a gap (reading 30's interval) and after a duplicate (reading 20's, zero length)
    # the next interval's held rate is the reading alone
    np.testing.assert_array_equal(whole[30], w[31])
    np.testing.assert_array_equal(whole[20], w[21])
    assert not np.array_equal(whole[21], w[22])


def test_interval_rates_rejects_an_unknown_sample():
    with pytest.raises(ValueError, match="gyro sample must be one of"):
        interval_rates(np.array([0, 1]), np.zeros((2, 3)), 1.0, "midpoint")
    w = RNG.normal(size=(3, 3))
    np.testing.assert_array_equal(interval_rates(np.array([0, 1, 2]), w, 1.0, "hold"), w)


def test_interval_rates_gaps_and_constant_rates():
    t = np.array([0, 10, 20, 20, 1_000_000_030, 1_000_000_040], dtype=np.int64) * 1000
    w = RNG.normal(size=(6, 3))
    out = interval_rates(t, w, max_dt_s=0.25)
    # a zero-length interval (duplicate stamp), a gap (1 s > 0.25 s) and the last sample
    # keep their readings; the others hold the two-sample rate
    for k in (2, 3, 5):
        np.testing.assert_array_equal(out[k], w[k])
    dt = 1e-5
    np.testing.assert_allclose(
        out[0], 0.5 * (w[0] + w[1]) + dt / 12 * np.cross(w[0], w[1]), rtol=1e-15
    )
    assert not np.array_equal(out[4], w[4])
    const = np.tile([1.0, -2.0, 0.5], (5, 1))
    np.testing.assert_allclose(
        interval_rates(np.arange(5, dtype=np.int64) * 5_000_000, const, 0.25), const, rtol=1e-15
    )


def test_interval_rates_white_noise_variance():
    """The held rate of instantaneous readings averages two of them: its white noise has half
    the variance (what assemble.gyro_noise_variance reports for gyro_sample instantaneous);
    of interval means it is the successor's reading, the full variance."""
    from rocket_ads.postflight.assemble import gyro_noise_variance

    t = np.arange(200_001, dtype=np.int64) * 5_000_000
    w = RNG.normal(0.0, 0.01, (t.size, 3))  # noise about a zero rate: the cross term vanishes
    for sample, ratio in (("instantaneous", 0.5), ("mean", 1.0)):
        held = interval_rates(t, w, 0.25, sample)[:-1]
        np.testing.assert_allclose(held.var(axis=0) / w.var(axis=0), ratio, rtol=0.02)
    qc = np.concatenate([[1e-4, 2e-4, 3e-4], np.zeros(26)])
    hold = gyro_noise_variance(qc, t[:10])
    np.testing.assert_allclose(gyro_noise_variance(qc, t[:10], "instantaneous"), 0.5 * hold)
    np.testing.assert_allclose(gyro_noise_variance(qc, t[:10], "mean"), hold)


def _cubic_rates(t_s: np.ndarray) -> np.ndarray:
    """A rate cubic in time on every axis: a 6 rev/s spin slowing down, a transverse rate
    swinging through zero [rad/s]."""
    return np.stack(
        [
            2 * np.pi * 6.0 - 3.0 * t_s + 0.4 * t_s**3,
            0.3 - 2.0 * t_s + 1.5 * t_s**2,
            -0.2 + 1.0 * t_s - 0.8 * t_s**3,
        ],
        axis=-1,
    )


def _rotation(rates: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The quaternion of holding ``rates[j]`` over ``h[j]`` in turn, from the identity."""
    q = identity()
    for r, dt in zip(rates, h, strict=True):
        q = propagate(q, r, dt)
    return q


@pytest.mark.parametrize("sample", ["hold", "instantaneous", "mean"])
def test_bridge_rates_rebuild_the_rotation_over_lost_readings(sample):
    """Readings of a rate cubic in time, 19 of them lost: the bridged interval's one rate
    turns the attitude as holding the rates of all the readings did (the fit gives the lost
    readings back), over 0.6 rev here (past half a turn: the angle's branch)."""
    dt = 5_000_000
    t = 1_000_000_000 + dt * np.arange(60, dtype=np.int64)
    w = _cubic_rates((t - t[0]) * 1e-9)
    full = interval_rates(t, w, np.inf, sample)  # = w for "hold"
    keep = np.ones(t.size, bool)
    keep[25:44] = False
    holes, rates = bridge_rates(t[keep], w[keep], 1.0, sample)
    assert holes.tolist() == [24]  # the reading before the hole, in the kept readings
    got = propagate(identity(), rates[0], (t[44] - t[24]) * 1e-9)
    want = _rotation(full[24:44], np.full(20, dt * 1e-9))
    np.testing.assert_allclose(error_vector(got, want), 0.0, atol=1e-10)
    # the branch: about the spin at about its rate (0.4 rev the other way round would give
    # the same quaternion)
    assert abs(rates[0][0] - full[24:44, 0].mean()) < 0.05 * abs(rates[0][0])
    # holding the reading instead leaves a tenth of a degree and more over the hole
    held = propagate(identity(), full[24], (t[44] - t[24]) * 1e-9)
    assert np.degrees(np.linalg.norm(error_vector(held, want))) > 0.1


def test_bridge_rates_finds_holes_only():
    """Regular and jittered stamps (under 1.5 nominal intervals) have no hole; a gap longer
    than ``max_hole_s`` or than 4 nodes a side can bridge and a zero ``max_hole_s`` are left
    alone; a hole's result depends on
    the readings ``i - K .. i + K + 1`` only (what a streaming caller passes)."""
    rng = np.random.default_rng(3)
    dt = 5_000_000
    t = dt * np.arange(400, dtype=np.int64)
    w = _cubic_rates(t * 1e-9) + rng.normal(0.0, 0.01, (t.size, 3))
    assert bridge_rates(t, w, 1.0)[0].size == 0
    jit = t + rng.integers(-1_000_000, 1_000_000, t.size)  # intervals 3..7 ms
    assert bridge_rates(jit, w, 1.0)[0].size == 0
    keep = np.ones(t.size, bool)
    keep[[50, 51, 52, 200]] = False  # holes of 4 and 2 intervals
    keep[300:340] = False  # a 0.205 s gap
    tk, wk = t[keep], w[keep]
    holes, rates = bridge_rates(tk, wk, 0.1)
    assert tk[holes].tolist() == [t[49], t[199]]
    assert bridge_rates(tk, wk, 0.0)[0].size == 0
    assert tk[bridge_rates(tk, wk, 0.012)[0]].tolist() == [t[199]]  # 20 ms > 12 ms > 10 ms
    # a longer limit does not bridge 40 lost readings either (beyond what 4 nodes a side
    # can bridge: held)
    holes_all = bridge_rates(tk, wk, 1.0)[0]
    assert tk[holes_all].tolist() == [t[49], t[199]]
    k = BRIDGE_NODES
    for i, r in zip(holes, rates, strict=True):
        part = slice(i - k, i + k + 2)
        hi, ri = bridge_rates(tk[part], wk[part], 0.1)
        assert hi.tolist() == [k]
        np.testing.assert_array_equal(ri[0], r)
    with pytest.raises(ValueError, match="gyro sample"):
        bridge_rates(tk, wk, 1.0, "held")


def test_bridge_rates_holds_a_hole_longer_than_its_nodes_can_bridge():
    """A hole of 100 lost readings: the cubic through 4 readings on each side would carry
    about 30 times a held reading's noise (and cannot follow a coning rate that long), so
    the reading is held (no result), on a steady noisy spin and on a coning one alike; 20
    lost readings are still bridged.  A noisy hole of 9.4 nominal intervals (a remainder
    step) is bridged closer to the truth than holding."""
    rng = np.random.default_rng(11)
    dt = 5_000_000
    t = dt * np.arange(300, dtype=np.int64)
    ts = t * 1e-9
    noise = rng.normal(0.0, 0.02, (t.size, 3))
    steady = np.column_stack([np.full(t.size, 2 * np.pi * 6.0), np.zeros(t.size), np.zeros(t.size)])
    coning = steady.copy()
    coning[:, 1], coning[:, 2] = 4.0 * np.cos(2.0 * ts), -4.0 * np.sin(2.0 * ts)
    keep = np.ones(t.size, bool)
    keep[100:200] = False
    for w in (steady, coning):
        assert bridge_rates(t[keep], (w + noise)[keep], 2.0)[0].size == 0
    keep = np.ones(t.size, bool)
    keep[100:120] = False
    assert bridge_rates(t[keep], (coning + noise)[keep], 2.0)[0].tolist() == [99]
    # 9.4 intervals: the lost grid has 8 readings and a last step of 1.4 dT
    tt = t.copy()
    tt[60:] += 2_000_000
    keep = np.ones(t.size, bool)
    keep[52:60] = False
    w = _cubic_rates((tt - tt[0]) * 1e-9)
    holes, rates = bridge_rates(tt[keep], (w + noise)[keep], 2.0)
    i = int(np.flatnonzero(np.flatnonzero(keep) == 51)[0])
    assert holes.tolist() == [i]
    h = np.diff(tt[51:61]) * 1e-9
    want = _rotation(w[51:60], h)  # the truth: each reading held over its own interval
    H = float(h.sum())
    err_bridge = np.linalg.norm(error_vector(propagate(identity(), rates[0], H), want))
    err_hold = np.linalg.norm(error_vector(propagate(identity(), (w + noise)[51], H), want))
    assert err_bridge < 0.5 * err_hold


# ---------------------------------------------------------------- the holes' rate change


def _sine_rates(t_s: np.ndarray, amp: float, f_hz: float) -> np.ndarray:
    w = np.zeros((t_s.size, 3))
    w[:, 0] = 6.0 + amp * np.sin(2 * np.pi * f_hz * t_s)
    w[:, 1] = 0.2
    return w


def test_hole_rate_variances_measure_the_rates_change():
    """A held hole's D is the structure function of the readings before it: for ``w_x = 6 +
    A sin(2 pi f t)`` the mean over the four lags ``s_l`` of ``A^2 (1 - cos 2 pi f s_l)``
    (the window of 0.5 s holds two periods of 4 Hz), the readings' noise taken off; nothing
    on a steady axis; and the bound it stands for holds: the error of holding the reading over
    the hole, squared and averaged over the holes, stays below ``H^2 D``."""
    dt = 5_000_000
    t = dt * np.arange(2000, dtype=np.int64)
    A, f = 3.0, 4.0
    w = _sine_rates(t * 1e-9, A, f)
    nv = np.array([0.04, 0.01, 0.01])  # the readings' noise variance per axis
    noisy = w + np.random.default_rng(7).normal(0.0, np.sqrt(nv), w.shape)
    L = 0.3
    lags = L * (np.arange(4) + 0.5) / 4
    want = np.mean(A**2 * (1.0 - np.cos(2 * np.pi * f * lags)))
    t_h = t.copy()
    t_h[1001:] += int(L * 1e9) - dt  # a 0.3 s hole after reading 1000
    D_clean = hole_rate_variances(t_h, _sine_rates(t_h * 1e-9, A, f), [1000], np.zeros(3))[0]
    assert D_clean[0] == pytest.approx(want, rel=0.02)
    assert D_clean[1] == pytest.approx(0.0, abs=1e-12) and D_clean[2] == 0.0
    D = hole_rate_variances(t_h, _sine_rates(t_h * 1e-9, A, f) + noisy - w, [1000], nv)[0]
    assert D[0] == pytest.approx(want, rel=0.1)  # the noise taken off
    assert D[1] < 2.0 * nv[1] and D[2] < 2.0 * nv[2]  # the noise (2 nv a pair) taken off
    # the bound: holding reading i over 0.3 s at many phases
    errs, bounds = [], []
    for i in range(300, 1900, 37):
        ts = t[i : i + 61] * 1e-9  # the 0.3 s after reading i on the 5 ms grid
        ex = np.sum((_sine_rates(ts, A, f)[:-1, 0] - w[i, 0]) * dt * 1e-9)
        errs.append(ex**2)
        tt = t.copy()
        tt[i + 1 :] += int(L * 1e9) - dt
        bounds.append(
            L**2 * hole_rate_variances(tt, _sine_rates(tt * 1e-9, A, f), [i], 0 * nv)[0, 0]
        )
    assert np.mean(errs) <= np.mean(bounds)
    assert np.mean(errs) > 0.2 * np.mean(bounds)  # a bound, not a wild one


def test_hole_rate_variances_see_a_ramp_across_the_hole():
    """A rate ramping across the hole with no change before it: the change across the hole,
    a third of its square (the mean of ``(r s)^2`` over the hole against ``(r H)^2``)."""
    dt = 5_000_000
    t = dt * np.arange(400, dtype=np.int64)
    w = np.zeros((t.size, 3))
    w[201:, 2] = 2.0  # the rate jumps in the hole after reading 200
    t[201:] += 200_000_000
    D = hole_rate_variances(t, w, [200], np.zeros(3))[0]
    assert D[2] == pytest.approx(4.0 / 3.0, rel=1e-12) and D[0] == 0.0 and D[1] == 0.0


def test_bridge_error_variances_on_trials_before_the_hole():
    """A bridged hole's error from trial holes before it: none where the rate is a cubic in
    time and the readings noiseless (the bridge is exact there); on a rate the cubic cannot
    follow, about the error the bridge makes over the hole itself."""
    dt = 5_000_000
    t = 1_000_000_000 + dt * np.arange(200, dtype=np.int64)
    keep = np.ones(t.size, bool)
    keep[151:161] = False  # 10 lost readings after reading 150
    w = _cubic_rates((t - t[0]) * 1e-9)
    holes, _ = bridge_rates(t[keep], w[keep], 1.0)
    assert holes.tolist() == [150]
    V = bridge_error_variances(t[keep], w[keep], holes, np.zeros(3))
    np.testing.assert_allclose(V, 0.0, atol=1e-18)
    # 9 Hz oscillation of 2 rad/s: the cubic through 4 readings a side misses its turn; over
    # holes at many phases the trials' error is about the holes' own
    ws = _sine_rates((t - t[0]) * 1e-9, 2.0, 9.0)
    e2, Vs = [], []
    for a in range(120, 180, 3):
        kk = np.ones(t.size, bool)
        kk[a + 1 : a + 11] = False
        holes, rates = bridge_rates(t[kk], ws[kk], 1.0)
        assert holes.tolist() == [a]
        Vs.append(bridge_error_variances(t[kk], ws[kk], holes, np.zeros(3))[0, 0])
        got = propagate(identity(), rates[0], (t[a + 11] - t[a]) * 1e-9)
        want = _rotation(ws[a : a + 11], np.full(11, dt * 1e-9))
        e2.append(error_vector(got, want)[0] ** 2)
    assert 0.3 * np.mean(e2) < np.mean(Vs) < 3.0 * np.mean(e2)
    # the trials must lie before the hole on a regular grid: none too near the start
    assert np.isnan(bridge_error_variances(t[keep], ws[keep], [5], np.zeros(3))).all()


def test_hold_change_density_adds_up_to_the_hole_variance():
    """The steps of a held interval add ``min(D (H - dT)^2, HOLE_VAR_CAP)``; nothing within
    the nominal interval."""
    dT = 5e6
    sub = np.array([0, 2_000_000, 5_000_000, 9_000_000, 40_000_000, 305_000_000], np.int64)
    for D, want in ((3.0, 3.0 * 0.3**2), (1e4, HOLE_VAR_CAP)):
        total = sum(
            hold_change_density(int(a), int(b), 0, dT, D) * (b - a) * 1e-9
            for a, b in zip(sub[:-1], sub[1:], strict=True)
        )
        assert total == pytest.approx(want, rel=1e-12)
    assert hold_change_density(0, 5_000_000, 0, dT, 10.0) == 0.0
    assert hold_change_density(0, 50_000_000, 0, dT, 0.0) == 0.0


def test_hole_variances_bridged_and_held():
    """hole_variances: a bridged hole gets its trials' error spread over the hole, ``V / (H -
    dT)^2``; a held hole (beyond the bridge) none; one with no room for trials before it the
    structure function; regular readings none."""
    dt = 5_000_000
    t = 1_000_000_000 + dt * np.arange(400, dtype=np.int64)
    keep = np.ones(t.size, bool)
    keep[151:161] = False  # bridged
    keep[301:361] = False  # 60 lost: held
    ws = _sine_rates((t - t[0]) * 1e-9, 2.0, 9.0)
    tk, wk = t[keep], ws[keep]
    bridged, _ = bridge_rates(tk, wk, 1.0)
    assert bridged.tolist() == [150]
    nv = np.zeros(3)
    holes, D = hole_variances(tk, wk, bridged, nv)
    assert holes.tolist() == [150]  # not the held one at 290 (reading 300 of all)
    V = bridge_error_variances(tk, wk, [150], nv)[0]
    assert np.all(V > 0.0)
    np.testing.assert_allclose(D[0], V / ((tk[151] - tk[150] - dt) * 1e-9) ** 2, rtol=1e-12)
    # a bridged hole 8 readings from the start: no trial fits before it
    keep2 = np.ones(t.size, bool)
    keep2[9:14] = False
    b2, _ = bridge_rates(t[keep2], ws[keep2], 1.0)
    assert b2.tolist() == [8]
    h3, D3 = hole_variances(t[keep2], ws[keep2], b2, nv)
    assert h3.tolist() == [8]
    np.testing.assert_allclose(D3, hole_rate_variances(t[keep2], ws[keep2], [8], nv), rtol=1e-12)
    # which D the trials measured: the first hole's, not the one without room for a trial
    hm, Dm, measured = measured_hole_variances(tk, wk, bridged, nv)
    assert np.array_equal(hm, holes) and np.array_equal(Dm, D) and measured.tolist() == [True]
    _, D3m, measured3 = measured_hole_variances(t[keep2], ws[keep2], b2, nv)
    assert np.array_equal(D3m, D3) and measured3.tolist() == [False]
    h2, D2 = hole_variances(t, ws, np.zeros(0, np.int64), nv)
    assert h2.size == 0 and D2.shape == (0, 3)


def test_lost_holes_where_the_rates_change_loses_the_attitude():
    """lost_holes: a 0.3 s hole held over a 4 Hz roll oscillation of 3 rad/s is lost at
    30 deg (the change measured before it); the same hole on a steady spin is not, nor a
    bridged one, nor any with the limit 0."""
    dt = 5_000_000
    t = dt * np.arange(600, dtype=np.int64)
    t[301:] += 300_000_000 - dt  # a 0.3 s hole after reading 300
    s_v2 = np.full(3, np.radians(0.3) ** 2)
    osc = _sine_rates(t * 1e-9, 3.0, 4.0)
    assert lost_holes(t, osc, [], s_v2, np.radians(30.0)).tolist() == [300]
    assert lost_holes(t, osc, [300], s_v2, np.radians(30.0)).size == 0
    assert lost_holes(t, osc, [], s_v2, 0.0).size == 0
    steady = _sine_rates(t * 1e-9, 0.0, 4.0) + RNG.normal(0.0, 0.01, (t.size, 3))
    assert lost_holes(t, steady, [], s_v2, np.radians(30.0)).size == 0
    assert lost_holes(t, osc, [], s_v2, np.radians(30.0), span=(0, 300)).size == 0


def test_lost_holes_where_a_bridges_error_loses_the_attitude():
    """lost_holes with the bridged holes' error (bridged_var, D of hole_variances): a
    bridged hole is lost where ``min(D (H - dT)^2, HOLE_VAR_CAP)`` exceeds the limit on some
    axis (the threshold checked on either side of it), never without bridged_var or outside
    the span; a held hole beside it is judged by the rate's change as before."""
    dt = 5_000_000
    t = dt * np.arange(900, dtype=np.int64)
    t[301:] += 150_000_000 - dt  # a 0.15 s hole after reading 300 (bridged)
    t[601:] += 300_000_000 - dt  # a 0.3 s hole after reading 600 (held)
    s_v2 = np.full(3, np.radians(0.3) ** 2)
    osc = _sine_rates(t * 1e-9, 3.0, 4.0)
    lim = np.radians(30.0)
    width = 0.15 - dt * 1e-9
    D_at = lim**2 / width**2  # D whose variance over the hole is the limit's
    for f, lost in ((1.01, [300, 600]), (0.99, [600])):
        D = np.array([[0.0, f * D_at, 0.0]])
        assert lost_holes(t, osc, [300], s_v2, lim, bridged_var=([300], D)).tolist() == lost
    D = np.array([[0.0, 2.0 * D_at, 0.0]])
    assert lost_holes(t, osc, [300], s_v2, lim).tolist() == [600]
    assert lost_holes(
        t, osc, [300], s_v2, lim, span=(400, 900), bridged_var=([300], D)
    ).tolist() == [600]
    assert lost_holes(t, osc, [300, 600], s_v2, lim, bridged_var=([300], D)).tolist() == [300]
