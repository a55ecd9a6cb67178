"""Two-pass start (estimation/pilot.py): the pilot refines a bad initializer start; the
second pass is the batch filter from that start; the window drops exactly the later samples."""

from __future__ import annotations

import numpy as np
import pytest

from rocket_ads.attitude import error_angle
from rocket_ads.estimation import mekf
from rocket_ads.estimation.pilot import (
    filter_flight,
    first_pass_linearisation,
    pilot_start,
    run_filter_two_pass,
    window,
)
from rocket_ads.estimation.smoother import rts_smooth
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
