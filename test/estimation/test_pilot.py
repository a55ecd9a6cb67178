"""Two-pass start (estimation/pilot.py): the pilot refines a bad initializer start; the
second pass is the batch filter from that start; the window drops exactly the later samples."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rocket_ads.attitude import attitude_matrix, error_angle, propagate
from rocket_ads.estimation import mekf
from rocket_ads.estimation.pilot import (
    clean_gyro_reading,
    filter_flight,
    first_pass_linearisation,
    gyro_reliability,
    pilot_start,
    run_filter_two_pass,
    smoothed_regressor,
    window,
)
from rocket_ads.estimation.smoother import rts_smooth
from rocket_ads.estimation.state import CAL_BETA, CAL_MG
from rocket_ads.sensors.gyro import raw_rate
from rocket_ads.simulation import load_scenario, simulate


@pytest.fixture(scope="module")
def flight() -> object:
    # seed 2: the initializer starts 14.7 deg off (field near the spin axis)
    return simulate(load_scenario("imef", {"duration_s": 40, "dss": {"sun_from_s": 5.0}}), seed=2)


@pytest.fixture(scope="module")
def inputs(flight: object) -> mekf.FilterInputs:
    return mekf.prepare_inputs(flight)  # type: ignore[arg-type]


def _truth_err_deg(flight: object, t_ns: int, q: np.ndarray) -> float:
    tr = flight.truth  # type: ignore[attr-defined]
    k = int(np.searchsorted(tr.t_ns, t_ns))
    assert tr.t_ns[k] == t_ns
    return float(np.degrees(error_angle(tr.q[k], q)))


def test_pilot_refines_a_bad_start(flight: object, inputs: mekf.FilterInputs) -> None:
    cfg = mekf.FilterConfig()
    single = mekf.run_filter(inputs, cfg)
    e_init = _truth_err_deg(flight, int(single.t_ns[0]), single.q_minus[0])
    p = pilot_start(inputs, cfg, 20.0)
    e_pilot = _truth_err_deg(flight, p.t_ns, p.q)
    assert p.t_ns == single.t_ns[0] and p.window_s == 20.0 and p.n_reinit == 0
    assert e_init > 10.0 and e_pilot < 2.5, (e_init, e_pilot)
    # the smoother's sigma at the start describes the refined error, not the prior's 10 deg
    assert 0.2 < p.sigma_deg < 3.0 and e_pilot < 3 * p.sigma_deg


def test_second_pass_is_the_filter_from_the_pilot_start(inputs: mekf.FilterInputs) -> None:
    cfg = mekf.FilterConfig(pilot_window_s=20.0)
    res, p = filter_flight(inputs, cfg)
    assert p is not None
    ref = mekf.run_filter(inputs, cfg, init=(p.t_ns, p.q))
    for name in ("t_ns", "q_plus", "cal_plus", "P_plus"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert np.array_equal(res.q_minus[0], p.q / np.linalg.norm(p.q))
    # only the attitude is carried over: calibration and covariance start from the prior
    assert np.array_equal(res.cal_minus[0], cfg.cal_init())
    res2, p2 = run_filter_two_pass(inputs, cfg, 20.0)
    assert p2.t_ns == p.t_ns and np.array_equal(p2.q, p.q)
    assert np.array_equal(res2.q_plus, res.q_plus)
    # pilot_window_s = 0: the single pass
    res0, p0 = filter_flight(inputs, cfg.with_changes(pilot_window_s=0.0))
    assert p0 is None
    assert np.array_equal(res0.q_plus, mekf.run_filter(inputs, cfg).q_plus)


def test_relinearised_flight_is_the_second_pass_about_the_first(
    inputs: mekf.FilterInputs,
) -> None:
    """``relinearise``: the run is the filter from the pilot start with its rows at the first
    pass's smoothed calibration (the first pass: the filter from the same start)."""
    cfg = mekf.FilterConfig(pilot_window_s=20.0, relinearise=True)
    res, p = filter_flight(inputs, cfg)
    assert p is not None
    lin = first_pass_linearisation(inputs, cfg, (p.t_ns, p.q))
    plain = mekf.run_filter(inputs, cfg, init=(p.t_ns, p.q))
    assert np.array_equal(lin.t_ns, plain.t_ns)
    ref = mekf.run_filter(inputs, cfg, init=(p.t_ns, p.q), linearisation=lin)
    for name in ("t_ns", "q_plus", "cal_plus", "P_plus"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert not np.array_equal(res.P_plus[-1], plain.P_plus[-1])
    # the point is the first pass's smoothed calibration at each step
    sm = rts_smooth(plain)
    np.testing.assert_array_equal(lin.cal, sm.cal)
    assert lin.at(res.t_ns).shape == (res.t_ns.size, 26)


def test_smoothed_regressor_is_the_first_pass_regressor(inputs: mekf.FilterInputs) -> None:
    """``gyro_regressor="smoothed"``: the run is the relinearised second pass with the first
    pass's :func:`smoothed_regressor` in ``Gamma_g`` (the first pass itself is the raw one);
    it differs from the raw run; without a first pass (``relinearise`` off) it is raw."""
    cfg = mekf.FilterConfig(pilot_window_s=20.0, relinearise=True, gyro_regressor="smoothed")
    res, p = filter_flight(inputs, cfg)
    assert p is not None
    start = (p.t_ns, p.q)
    first = mekf.run_filter(inputs, cfg, init=start)
    raw_first = mekf.run_filter(inputs, cfg.with_changes(gyro_regressor="raw"), init=start)
    assert np.array_equal(first.P_plus, raw_first.P_plus)  # no regressor given: raw
    sm = rts_smooth(first)
    reg = smoothed_regressor(inputs, first, sm, np.asarray(cfg.s_v))
    lin = mekf.Linearisation(first.t_ns, sm.cal)
    ref = mekf.run_filter(inputs, cfg, init=start, linearisation=lin, gyro_reg=reg)
    for name in ("t_ns", "q_plus", "cal_plus", "P_plus", "phi_top"):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    raw_run, _ = filter_flight(inputs, cfg.with_changes(gyro_regressor="raw"))
    assert not np.array_equal(res.phi_top, raw_run.phi_top)
    # the first pass's linearisation carries the same regressor, by gyro stamp
    lin_t = first_pass_linearisation(inputs, cfg, start)
    assert lin_t.gyro_t_ns is not None and lin_t.gyro_reg is not None
    assert np.array_equal(lin_t.gyro_t_ns, inputs.gyro_t_ns)  # sorted, distinct here
    assert np.array_equal(lin_t.gyro_reg, reg)
    assert (
        first_pass_linearisation(inputs, cfg.with_changes(gyro_regressor="raw"), start).gyro_reg
        is None
    )
    # a record rebuilds "smoothed" without its regressor topic as raw; unknown modes refused
    from rocket_ads.record import BagError, _regressor

    g = np.arange(12.0).reshape(4, 3)
    assert np.array_equal(_regressor(g, np.arange(4), "smoothed", None, True), g)
    with pytest.raises(BagError, match="filtered"):
        _regressor(g, np.arange(4), "filtered", None, True)
    with pytest.raises(ValueError, match="gyro_regressor"):
        mekf.FilterConfig(gyro_regressor="filtered")
    single, _ = filter_flight(inputs, cfg.with_changes(relinearise=False))
    plain, _ = filter_flight(inputs, cfg.with_changes(relinearise=False, gyro_regressor="raw"))
    assert np.array_equal(single.P_plus, plain.P_plus)


def test_no_first_pass_when_no_row_calibration_is_active(
    inputs: mekf.FilterInputs, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The 6-state baseline holds m_m, b, m_s at cal0 in every pass: ``relinearise`` runs no
    first pass for it (its rows would be the same), and the result is the single pass's."""
    from rocket_ads.analysis.baselines import six_state_config
    from rocket_ads.estimation import pilot as pilot_mod

    cfg = six_state_config(mekf.FilterConfig(pilot_window_s=20.0, relinearise=True))
    assert not pilot_mod.relinearises(cfg) and pilot_mod.relinearises(
        mekf.FilterConfig(relinearise=True)
    )
    assert not pilot_mod.relinearises(mekf.FilterConfig(relinearise=False))

    def fail(*a: object, **k: object) -> None:
        raise AssertionError("first pass run")

    monkeypatch.setattr(pilot_mod, "first_pass_linearisation", fail)
    res, p = filter_flight(inputs, cfg)
    ref, _ = filter_flight(inputs, cfg.with_changes(relinearise=False))
    assert p is not None and np.array_equal(res.P_plus, ref.P_plus)


def test_window_keeps_samples_up_to_the_stamp(inputs: mekf.FilterInputs) -> None:
    t = int(inputs.sun_t_ns[10])
    w = window(inputs, t)
    for ts, full in ((w.gyro_t_ns, inputs.gyro_t_ns), (w.mag_t_ns, inputs.mag_t_ns)):
        assert ts.max() <= t and ts.size == np.count_nonzero(full <= t)
    assert w.sun_t_ns[-1] == t and w.sun_t_ns.size == 11
    assert w.sun_ok is not None and inputs.sun_ok is not None
    assert np.array_equal(w.sun_ok, inputs.sun_ok[:11])
    assert np.array_equal(w.B_eci, inputs.B_eci[: w.mag_t_ns.size])


def test_bad_window_and_config() -> None:
    with pytest.raises(ValueError, match="pilot_window_s"):
        mekf.FilterConfig(pilot_window_s=-1.0)
    empty = mekf.FilterInputs(
        gyro_t_ns=np.arange(3),
        gyro=np.zeros((3, 3)),
        mag_t_ns=np.arange(3),
        mag=np.ones((3, 3)),
        B_eci=np.ones((3, 3)),
        sun_t_ns=np.zeros(0, np.int64),
        sun=np.zeros(0),
        S_eci=np.zeros((0, 3)),
    )
    with pytest.raises(mekf.FilterError, match="no valid sun"):
        pilot_start(empty, mekf.FilterConfig(), 10.0)
    with pytest.raises(ValueError, match="window"):
        pilot_start(empty, mekf.FilterConfig(), 0.0)


def test_pilot_falls_back_to_the_whole_flight_without_a_start_in_the_window(
    inputs: mekf.FilterInputs, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No start accepted inside the window (run_filter raises there, e.g. bad starts that used
    up the window's sun readings): the pilot runs over the whole flight instead."""
    import rocket_ads.estimation.pilot as pilot_mod

    calls: list[int] = []

    def fake(inp: mekf.FilterInputs, cfg: mekf.FilterConfig, **kw: object) -> object:
        calls.append(int(inp.gyro_t_ns.size))
        if len(calls) == 1:
            raise mekf.FilterError("run_filter: no usable start (3 attempts: bad start, ...)")
        return mekf.run_filter(inp, cfg, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(pilot_mod, "_run_filter", fake)
    cfg = mekf.FilterConfig()
    p = pilot_start(inputs, cfg, 5.0)
    assert calls[0] < calls[1] == inputs.gyro_t_ns.size  # window first, then the whole flight
    assert p.t_ns == mekf.run_filter(inputs, cfg).t_ns[0]


def test_clean_gyro_reading_inverts_the_rate_model() -> None:
    """Oracle: attitudes propagated with known constant rates, a calibration per step, and
    a measurement step between two gyro samples -- the clean reading is the truth model's
    noise-free ``raw_rate`` of each interval's rate; uncovered samples keep the raw value."""
    rng = np.random.default_rng(7)
    n = 12
    w = rng.normal(size=(n, 3)) * np.array([30.0, 1.0, 1.0])
    cal = rng.normal(scale=0.02, size=(n, 26))
    t_g = np.arange(n, dtype=np.int64) * 5_000_000 + 1_000_000_000
    q = np.empty((n, 4))
    q[0] = [0.1, -0.2, 0.3, 0.9]
    q[0] /= np.linalg.norm(q[0])
    for k in range(n - 1):
        q[k + 1] = propagate(q[k], w[k], 0.005)
    # steps: gyro samples 2..11 (the run starts at sample 2) and one TAM stamp after sample 5
    keep = np.arange(2, n)
    t_mid = t_g[5] + 2_000_000
    steps = np.sort(np.append(t_g[keep], t_mid))
    is_gyro = steps != t_mid
    gidx = np.searchsorted(t_g, steps, side="right") - 1  # the held sample
    q_steps = np.empty((steps.size, 4))
    q_steps[is_gyro] = q[keep]
    q_steps[~is_gyro] = propagate(q[5], w[5], 0.002)
    cal_steps = cal[gidx]
    raw = rng.normal(size=(n, 3))
    inputs = SimpleNamespace(gyro=raw)
    result = SimpleNamespace(t_ns=steps, is_gyro=is_gyro, gyro_index=gidx)
    smoothed = SimpleNamespace(q=q_steps, cal=cal_steps)
    got = clean_gyro_reading(inputs, result, smoothed)  # type: ignore[arg-type]
    want = raw_rate(w, cal[:, CAL_MG], cal[:, CAL_BETA])
    np.testing.assert_allclose(got[2 : n - 1], want[2 : n - 1], rtol=1e-10, atol=1e-12)
    # before the run and the last sample: the raw reading
    assert np.array_equal(got[[0, 1, n - 1]], raw[[0, 1, n - 1]])


def test_clean_gyro_reading_removes_the_noise_the_attitude_integrates(
    flight: object, inputs: mekf.FilterInputs
) -> None:
    """On a simulated flight with the noise in the reading: the error of the clean reading
    against the truth's noise-free reading, rotated to ECI and integrated over 5 s (the part
    of the gyro noise that turns the attitude), is a fraction of the raw reading's
    (measured 0.15 / 0.26 / 0.23 of it per axis)."""
    res, _ = filter_flight(inputs, mekf.FilterConfig(pilot_window_s=20.0))
    sm = rts_smooth(res)
    W = clean_gyro_reading(inputs, res, sm)
    tr = flight.truth  # type: ignore[attr-defined]
    assert np.array_equal(tr.t_ns, inputs.gyro_t_ns)
    clean = raw_rate(tr.w, tr.calibration[CAL_MG], tr.calibration[CAL_BETA])
    rows = np.flatnonzero(res.is_gyro)
    idx = res.gyro_index[rows[:-1]]
    n = 1000  # 5 s at 200 Hz
    idx = idx[: (idx.size // n) * n]
    A = attitude_matrix(tr.q[idx])

    def rms_turn(X: np.ndarray) -> np.ndarray:
        e = np.einsum("nji,nj->ni", A, X[idx] - clean[idx]).reshape(-1, n, 3).sum(axis=1)
        return np.sqrt(np.mean((e * 0.005) ** 2, axis=0))

    ratio = rms_turn(W) / rms_turn(inputs.gyro)
    assert np.all(ratio < 0.4), ratio


def test_gyro_reliability_is_the_signal_share_of_the_variation() -> None:
    """A sinusoid of amplitude A in white noise sigma: ``lambda = 1 - sigma^2 / (A^2/2 +
    sigma^2)``; noise alone or a constant plus noise: ~0; no noise: 1; the order of the
    samples does not matter."""
    rng = np.random.default_rng(3)
    dt, n = 0.005, 40_000
    t = np.arange(n) * dt
    sig = np.radians(4.0)  # per-sample noise [rad/s]
    s_v = np.full(3, sig * np.sqrt(dt))
    a = np.radians(12.0)
    g = np.stack([a * np.sin(2 * np.pi * 1.3 * t), np.full(n, 0.5), np.zeros(n)], axis=1)
    g[:, :2] += rng.normal(scale=sig, size=(n, 2))
    stamps = (t * 1e9).astype(np.int64) + 10**18
    lam = gyro_reliability(stamps, g, s_v, window_s=10.0)
    mid = slice(5000, n - 5000)
    want = 1.0 - sig**2 / (a**2 / 2 + sig**2)
    np.testing.assert_allclose(np.median(lam[mid, 0]), want, atol=0.01)
    assert np.percentile(lam[mid, 1], 95) < 0.05  # a constant rate is the bias's
    assert np.all(lam[:, 2] == 0.0)  # var 0 < noise: clipped
    lam0 = gyro_reliability(stamps, g, np.zeros(3), window_s=10.0)
    assert np.all(lam0[:, 0] == 1.0)
    perm = rng.permutation(n)
    np.testing.assert_array_equal(gyro_reliability(stamps[perm], g[perm], s_v, 10.0), lam[perm])
