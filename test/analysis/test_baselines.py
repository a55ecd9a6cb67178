"""Baselines (rocket_ads.analysis.baselines): gyro-only, 6-state, truth-linearised bound."""

from __future__ import annotations

import numpy as np
import pytest

from rocket_ads.analysis import baselines as bl
from rocket_ads.analysis.montecarlo import matched_model, shipped_config, truth_at_steps
from rocket_ads.attitude import error_angle
from rocket_ads.estimation import mekf
from rocket_ads.simulation.scenario import load_scenario
from rocket_ads.simulation.simulator import simulate

SHORT = {"duration_s": 45.0, "dss.sun_from_s": 2.0}


@pytest.fixture(scope="module")
def imef_short():
    sc = load_scenario("imef", SHORT)
    fl = simulate(sc, seed=2)
    inp = mekf.prepare_inputs(fl)
    cfg = shipped_config(sc)
    res = mekf.run_filter(inp, cfg)
    return sc, fl, inp, cfg, res


def test_gyro_only_is_worse_than_the_filter(imef_short) -> None:
    _, fl, _, _, res = imef_short
    q_true, _, _ = truth_at_steps(fl, res.t_ns)
    e_f = np.degrees(error_angle(q_true, res.q_plus))
    e_g = np.degrees(error_angle(q_true, bl.gyro_only(res, fl.gyro)))
    late = res.t_ns >= res.t_ns[0] + 10_000_000_000
    assert e_g[late].mean() > 5.0 * e_f[late].mean()
    # the uncorrected 1 deg/s-class bias makes the gyro-only error grow roughly linearly
    assert e_g[-1] > e_g[late][0] + 10.0


def test_gyro_only_with_truth_reproduces_noise_free_truth() -> None:
    """True calibration, true start, no gyro noise: the propagation is the truth model's."""
    sc = load_scenario("caper", {"duration_s": 20.0, "gyro.noise_deg_rt_s": [0.0, 0.0, 0.0]})
    fl = simulate(sc, seed=1)
    tr = fl.truth
    assert tr is not None
    res = mekf.run_filter(mekf.prepare_inputs(fl), shipped_config(sc))
    q_true, _, _ = truth_at_steps(fl, res.t_ns)
    q = bl.gyro_only(res, fl.gyro, cal=tr.calibration, q0=q_true[0])
    assert np.max(error_angle(q_true, q)) < 1e-7
    # with the nominal calibration the error grows at the rate error Mg w~ - beta
    # (mostly lg_x times the 1 rev/s spin): at most its integral, and not much less
    from rocket_ads.sensors.gyro import corrected_rate

    g = fl.gyro[res.gyro_index]
    w_err = corrected_rate(g, tr.calibration[3:9], tr.calibration[0:3]) - g
    q0 = bl.gyro_only(res, fl.gyro, q0=q_true[0])
    dt = np.diff(res.t_ns) * 1e-9
    integral = np.degrees(np.sum(np.linalg.norm(w_err[:-1], axis=1) * dt))
    final = np.degrees(error_angle(q_true[-1], q0[-1]))
    assert 0.5 * integral < final <= integral * 1.001


def test_six_state_holds_the_other_states(imef_short) -> None:
    _, fl, inp, cfg, res = imef_short
    c6 = bl.six_state_config(cfg)
    assert c6.active[:6].all() and not c6.active[6:].any()
    assert c6.s_tam == cfg.s_tam and np.array_equal(c6.s_v, cfg.s_v)
    r6 = bl.run_six_state(inp, cfg)
    assert np.all(r6.cal_plus[:, 3:] == 0.0)
    assert np.all(r6.P_plus[:, 6:, :] == 0.0)
    q_true, _, _ = truth_at_steps(fl, r6.t_ns)
    e6 = np.degrees(error_angle(q_true, r6.q_plus)).mean()
    q_true29, _, _ = truth_at_steps(fl, res.t_ns)
    e29 = np.degrees(error_angle(q_true29, res.q_plus)).mean()
    assert e6 > e29


def test_lower_bound_matches_matched_filter_covariance() -> None:
    """On a matched-model flight the EKF's own covariance recursion (linearised at its
    estimate) and the truth-linearised bound agree; the smoothed bound is below the filtered."""
    ov, cfg = matched_model("caper")
    ov["duration_s"] = 100.0
    fl = simulate(load_scenario("caper", ov), seed=1)
    inp = mekf.prepare_inputs(fl)
    res = mekf.run_filter(inp, cfg)
    lin = bl.truth_linearisation(fl, inp, res, cfg)
    # TAM rows, one DSS row and one sun-plane row per used reading (cfg.dss_plane_window = 1)
    assert cfg.dss_plane_window > 0
    n_sun = int(res.dss_used.sum())
    assert lin.rows.H.shape[0] == 3 * int(res.tam_used.sum()) + 2 * n_sun
    assert np.count_nonzero(lin.rows.sensor == 2) == n_sun
    lb = bl.lower_bound(lin)
    sf = np.sqrt(np.trace(res.P_plus[:, :3, :3], axis1=1, axis2=2))
    late = res.t_ns >= res.t_ns[0] + 10_000_000_000
    ratio = lb.sigma_total_filtered[late] / sf[late]
    assert np.all(ratio > 0.8) and np.all(ratio < 1.25)
    assert np.all(lb.sigma_total_smoothed <= lb.sigma_total_filtered * (1 + 1e-9))
    g = bl.gramian(lin)
    assert g.rank_equilibrated == 29
    assert g.n_rows == lin.rows.H.shape[0]
    # a longer window carries more information: the prior-normalised trace grows
    S = res.t_ns.size
    g_half = bl.gramian(lin, window=(0, S // 2))
    assert np.trace(g.normalised.matrix) > np.trace(g_half.normalised.matrix)  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def caper_matched():
    ov, cfg = matched_model("caper")
    ov["duration_s"] = 100.0
    fl = simulate(load_scenario("caper", ov), seed=1)
    inp = mekf.prepare_inputs(fl)
    res = mekf.run_filter(inp, cfg)
    return fl, bl.truth_linearisation(fl, inp, res, cfg)


def test_field_bias_rows_are_the_tam_derivative_wrt_an_eci_field_offset(caper_matched) -> None:
    """The appended columns against central differences of the TAM model at the truth."""
    from rocket_ads.estimation.state import CAL_B, CAL_MM
    from rocket_ads.sensors.magnetometer import tam_predict

    fl, lin = caper_matched
    Hc = bl.field_bias_rows(lin, fl)
    sensor, step = lin.rows.sensor, lin.rows.step
    assert Hc.shape == (lin.rows.H.shape[0], 3)
    assert np.all(Hc[sensor != 0] == 0.0)
    it = np.flatnonzero(sensor == 0)
    q_true, _, _ = truth_at_steps(fl, lin.t_ns)
    cal = fl.truth.calibration
    rng = np.random.default_rng(7)
    B = rng.normal(0.0, 3e4, 3)  # the derivative does not depend on the field
    for r in rng.choice(it[0::3], 5, replace=False):
        k = step[r]
        fd = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1.0
            hp = tam_predict(q_true[k], B + d, cal[CAL_MM], cal[CAL_B])
            hm = tam_predict(q_true[k], B - d, cal[CAL_MM], cal[CAL_B])
            fd[:, j] = (hp - hm) / 2.0
        np.testing.assert_allclose(Hc[r : r + 3], fd, rtol=1e-9, atol=1e-9)


def test_field_bias_bound_limits_and_information(caper_matched) -> None:
    fl, lin = caper_matched
    lb = bl.lower_bound(lin)
    tiny = bl.field_bias_bound(lin, fl, sigma_nT=1e-4)
    np.testing.assert_allclose(tiny.P_att_smoothed, lb.P_att_smoothed, rtol=1e-6, atol=1e-16)
    b50 = bl.field_bias_bound(lin, fl, sigma_nT=50.0)
    walk = bl.field_bias_bound(lin, fl, sigma_nT=50.0, drift_nT2=0.16)
    s0, s50, sw = lb.sigma_total_smoothed, b50.sigma_total_smoothed, walk.sigma_total_smoothed
    assert np.all(s50 >= s0 * (1 - 1e-9)) and np.all(sw >= s50 * (1 - 1e-9))
    assert s50.mean() > 1.01 * s0.mean()  # an unknown bias costs attitude accuracy
    # the flight informs the bias: its final filter variance is below the 50 nT prior
    assert b50.P_filtered_end.shape == (32, 32)
    assert np.all(np.diag(b50.P_filtered_end)[29:] < 50.0**2)
    with pytest.raises(ValueError, match="sigma_nT"):
        bl.field_bias_bound(lin, fl, sigma_nT=0.0)
    with pytest.raises(ValueError, match="drift_nT2"):
        bl.field_bias_bound(lin, fl, drift_nT2=-1.0)
