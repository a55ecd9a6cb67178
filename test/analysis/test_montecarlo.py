"""Monte Carlo NEES (rocket_ads.analysis.montecarlo): kernel, alignment, Dask path, a real run."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from scipy import stats

from rocket_ads.analysis import montecarlo as mc
from rocket_ads.analysis.consistency import nees
from rocket_ads.simulation.scenario import load_scenario
from rocket_ads.simulation.simulator import simulate

HAVE_DASK = importlib.util.find_spec("dask") is not None


def _random_pd(rng: np.random.Generator, S: int, n: int) -> np.ndarray:
    A = rng.standard_normal((S, n, n))
    scale = 10.0 ** rng.uniform(-6, 4, size=n)  # mixed units, like rad vs nT
    P = A @ np.swapaxes(A, 1, 2) + n * np.eye(n)
    return P * scale[None, :, None] * scale[None, None, :]


def test_chunked_nees_matches_direct_solve_and_consistency_nees() -> None:
    rng = np.random.default_rng(3)
    S, n = 40, 29
    P = _random_pd(rng, S, n)
    rows = rng.integers(0, S, size=25)
    act = np.ones(n, bool)
    act[10:14] = False
    e = rng.standard_normal((25, n)) * np.sqrt(np.diagonal(P[rows], axis1=1, axis2=2))
    got = mc.chunked_nees(e, P, rows, act)
    idx = np.flatnonzero(act)
    direct = np.array(
        [e[i, idx] @ np.linalg.solve(P[r][np.ix_(idx, idx)], e[i, idx]) for i, r in enumerate(rows)]
    )
    np.testing.assert_allclose(got, direct, rtol=1e-9)
    np.testing.assert_allclose(got, nees(e, P[rows], act), rtol=1e-9)
    # not positive definite -> nan, not a crash
    Pbad = P.copy()
    Pbad[rows[0]] = -np.eye(n)
    assert np.isnan(mc.chunked_nees(e[:1], Pbad, rows[:1], None))[0]


def _run(seed: int, t: np.ndarray, v: np.ndarray, n: int = 4) -> mc.RunNEES:
    return mc.RunNEES(
        seed=seed, t_ns=t, nees_filter=v, nees_smoother=2 * v, att_nees_filter=v / 2,
        att_nees_smoother=v, err_filter_deg=v, err_smoother_deg=v, n_dof=n, nis_tam=None,
        nis_dss=None, n_sun=0, n_reinit=0, init_t_ns=int(t[0]), elapsed_s=0.0,
    )  # fmt: skip


def test_summarise_aligns_runs_by_stamp_and_uses_chi2_bounds() -> None:
    t = np.arange(0, 100, dtype=np.int64) * 5_000_000
    a = _run(1, t[10:], np.full(90, 4.0))
    b = _run(2, t[3:95], np.arange(92, dtype=float))  # later end, earlier start
    res = mc.summarise_runs([a, b], "x", t_first_ns=0)
    assert res.grid == "common"
    np.testing.assert_array_equal(res.t_ns, t[10:95])
    # run b at stamp t[k] has value k - 3
    np.testing.assert_allclose(res.filter.mean_nees, 0.5 * (4.0 + (np.arange(10, 95) - 3)))
    lo, hi = stats.chi2.ppf([0.025, 0.975], 2 * 4) / 2
    np.testing.assert_allclose(res.filter.bounds, [lo, hi])
    lo3, hi3 = stats.chi2.ppf([0.025, 0.975], 2 * 3) / 2
    np.testing.assert_allclose(res.attitude_filter.bounds, [lo3, hi3])
    inside = (res.filter.mean_nees >= lo) & (res.filter.mean_nees <= hi)
    assert res.filter.fraction_within == pytest.approx(inside.mean())
    np.testing.assert_allclose(res.t_s, t[10:95] * 1e-9)


def test_summarise_interpolates_when_stamps_differ() -> None:
    t1 = np.arange(0, 50, dtype=np.int64) * 10
    t2 = t1[:-1] + 5  # shifted grid
    r1 = _run(1, t1, t1.astype(float))
    r2 = _run(2, t2, t2.astype(float))
    res = mc.summarise_runs([r1, r2])
    assert res.grid == "interpolated"
    # both runs are the identity in time: the mean is the stamp itself
    np.testing.assert_allclose(res.filter.mean_nees, res.t_ns.astype(float))


def test_summarise_rejects_mixed_dimensions_and_empty() -> None:
    t = np.arange(5, dtype=np.int64)
    with pytest.raises(mc.MonteCarloError):
        mc.summarise_runs([_run(1, t, np.ones(5), 4), _run(2, t, np.ones(5), 6)])
    with pytest.raises(mc.MonteCarloError):
        mc.summarise_runs([])


@pytest.mark.skipif(HAVE_DASK, reason="dask is installed here")
def test_dask_scheduler_without_dask_fails_clearly() -> None:
    with pytest.raises(mc.MonteCarloError, match="dask"):
        mc.Runner(scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(mc.MonteCarloError, match="not installed"):
        mc.monte_carlo("caper", [1, 2], scheduler="tcp://127.0.0.1:8786")


def test_runner_in_process_keeps_order() -> None:
    with mc.Runner(workers=1) as r:
        assert r.map(abs, [-3, 2, -1]) == [3, 2, 1]
        assert r.description == "in process"


def test_matched_model_config() -> None:
    ov, cfg = mc.matched_model("caper")
    assert ov == {"field_error.enabled": False, "gyro.noise_form": "process"}
    assert cfg.s_tam == 190.0
    np.testing.assert_array_equal(cfg.s_b, 0.0)
    np.testing.assert_array_equal(cfg.s_m, 1e-8)
    # the rest is the shipped configuration (two-pass start, plane pseudo-measurement)
    assert cfg.pilot_window_s == mc.shipped_config("caper").pilot_window_s > 0
    assert cfg.dss_plane_window == 1.0
    ov_s, cfg_s = mc.matched_model("caper", gyro_noise="sensor")
    assert ov_s == {"field_error.enabled": False} and cfg_s.s_tam == 190.0
    with pytest.raises(ValueError, match="gyro_noise"):
        mc.matched_model("caper", gyro_noise="nope")
    # CAPER gyros: 0.2 deg/sqrt(s) on each axis, from the scenario
    np.testing.assert_allclose(cfg.s_v, np.radians([0.2, 0.2, 0.2]))
    assert not load_scenario("caper", ov).field_error.enabled
    shipped = mc.shipped_config("imef")
    assert shipped.s_tam == 300.0 and np.all(shipped.s_b == 5.0)


def test_prior_calibration_overrides_set_the_drawn_truth() -> None:
    """The overrides give the simulator exactly the drawn calibration (units, TAM order)."""
    from rocket_ads.simulation.simulator import truth_calibration

    _, cfg = mc.matched_model("imef")
    for seed in (101, 7):
        cal = mc.prior_calibration(cfg, seed)
        sc = load_scenario("imef", mc.prior_calibration_overrides(cfg, seed))
        np.testing.assert_allclose(truth_calibration(sc), cal, rtol=1e-12, atol=1e-15)
    # independent of the flight's noise stream, reproducible, different per seed
    np.testing.assert_array_equal(mc.prior_calibration(cfg, 3), mc.prior_calibration(cfg, 3))
    assert not np.allclose(mc.prior_calibration(cfg, 3), mc.prior_calibration(cfg, 4))


def test_prior_calibration_is_a_draw_from_the_prior() -> None:
    """Over 400 seeds the normalised draws have zero mean, unit variance, no correlation."""
    _, cfg = mc.matched_model("caper")
    sig = np.sqrt(cfg.p0_cal())
    z = np.array([(mc.prior_calibration(cfg, s) - cfg.cal0) / sig for s in range(400)])
    assert np.all(np.abs(z.mean(axis=0)) < 4.0 / np.sqrt(400))
    # chi-square(399) / 399 per state: 99.9 % interval about [0.79, 1.24]
    var = z.var(axis=0, ddof=1)
    assert np.all((var > 0.75) & (var < 1.27)), var
    c = np.corrcoef(z.T)[np.triu_indices(26, 1)]
    assert np.max(np.abs(c)) < 0.25
    # the fixed MODEL.md 10 calibration, by contrast, is well inside the prior
    from rocket_ads.simulation.simulator import truth_calibration

    z_fixed = (truth_calibration(load_scenario("caper")) - cfg.cal0) / sig
    assert float(np.sum(z_fixed**2)) < 10.0


def test_truth_at_steps_between_samples_propagates() -> None:
    fl = simulate(load_scenario("caper", {"duration_s": 3.0}), seed=1)
    tr = fl.truth
    assert tr is not None
    q, w, idx = mc.truth_at_steps(fl, tr.t_ns[:5])
    np.testing.assert_array_equal(q, tr.q[:5])
    # half-way between samples 2 and 3 the truth is half of the discrete step of sample 2
    mid = (tr.t_ns[2] + tr.t_ns[3]) // 2
    qm, _, _ = mc.truth_at_steps(fl, np.array([mid]))
    from rocket_ads.attitude import error_angle

    full = error_angle(tr.q[3], tr.q[2])
    half = error_angle(qm[0], tr.q[2])
    assert half == pytest.approx(0.5 * full, rel=1e-6)


def test_monte_carlo_matched_short_flight_within_bounds() -> None:
    """8 matched-model runs of a 160 s CAPER flight: NEES inside for >= 90 % of the steps.

    The single pass (``relinearise`` off: the filter of MODEL.md as it is).  Relinearised (the
    shipped configuration) the filter's share drops to ~88 % on this short flight, below the
    band early (conservative: its estimate is better than the covariance of rows at the
    running calibration says); the smoother stays inside and the last step too.
    """
    ov, cfg0 = mc.matched_model("caper")
    assert cfg0.relinearise  # the shipped configuration
    cfg = cfg0.with_changes(relinearise=False)
    ov["duration_s"] = 160.0
    with mc.Runner(workers=2) as runner:
        res = mc.monte_carlo("caper", list(range(1, 9)), overrides=ov, config=cfg, runner=runner)
        rel = mc.monte_carlo("caper", list(range(1, 9)), overrides=ov, config=cfg0, runner=runner)
        # the same flights with an over-confident filter (TAM noise 60 nT) must fail
        bad = mc.monte_carlo(
            "caper", [1, 2], overrides={**ov, "duration_s": 60.0},
            config=cfg.with_changes(s_tam=60.0), runner=runner,
        )  # fmt: skip
    assert res.grid == "common" and res.n_runs == 8
    assert res.filter.n_dof == 29
    assert res.smoother is not None
    print(
        f"\nNEES inside: filter {res.filter.fraction_within:.3f}, "
        f"smoother {res.smoother.fraction_within:.3f}; over-confident "
        f"{bad.filter.fraction_within:.3f}"
    )
    assert res.filter.fraction_within >= 0.9
    assert res.smoother.fraction_within >= 0.9
    d = res.to_dict()
    assert d["filter"]["inside"] and d["smoother"]["inside"]
    assert bad.filter.fraction_within < 0.5
    # last step: the filter's own covariance and the truth-linearised one (exact Jacobians)
    # agree on a matched, well-linearised flight, and both NEES are inside
    fs = d["final_step"]
    print(f"final step: {fs}; over-confident {bad.final_step()}")
    assert fs["n_runs"] == 8 and fs["n_dof"] == 29
    lo, hi = fs["bounds"]
    assert lo <= fs["nees_filter"] <= hi
    assert lo <= fs["nees_truth_linearised"] <= hi
    for r in res.runs:
        assert r.nees_end_filter == pytest.approx(r.nees_filter[-1], rel=1e-9)
        assert abs(r.nees_end_truth_lin / r.nees_end_filter - 1.0) < 0.25
    bfs = bad.final_step()
    assert bfs is not None and bfs["nees_filter"] > bfs["bounds"][1]
    # relinearised: the smoother inside, the filter's last step inside, never above the band
    print(f"relinearised: filter {rel.filter.fraction_within:.3f}, smoother "
          f"{rel.smoother.fraction_within if rel.smoother else float('nan'):.3f}")  # fmt: skip
    assert rel.smoother is not None and rel.smoother.fraction_within >= 0.9
    rfs = rel.final_step()
    assert rfs is not None and rfs["bounds"][0] <= rfs["nees_filter"] <= rfs["bounds"][1]
    assert np.all(rel.filter.mean_nees <= rel.filter.bounds[1])
    assert not np.array_equal(rel.runs[0].nees_filter, res.runs[0].nees_filter)
