"""PostflightSolution: validation, error statistics and NIS figures against independent oracles."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rocket_ads.postflight.solution import (
    PostflightSolution,
    calibration_constancy,
    nis_bounds,
    windowed_mean,
)


def _rotation_errors(q_true: np.ndarray, q_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Oracle through SciPy: R = A(q)^T (body -> ECI); A(dq) = A_t A_e^T, so the body-axis
    error rotation is R_e^T R_t and its rotation vector is ``da``."""
    r = Rotation.from_quat(q_est).inv() * Rotation.from_quat(q_true)
    return r.magnitude(), r.as_rotvec()


def _stats(da: np.ndarray, sig: np.ndarray) -> dict[str, Any]:
    deg = np.degrees(np.linalg.norm(da, axis=1))
    inside = np.abs(da) <= 3 * sig
    return {
        "mean_deg": deg.mean(),
        "max_deg": deg.max(),
        "rms_deg": np.sqrt(np.mean(deg**2)),
        "inside": inside.mean(axis=0),
        "all": inside.all(axis=1).mean(),
    }


def test_error_stats_match_scipy_oracle(solution_factory: Any) -> None:
    s: PostflightSolution = solution_factory(400)
    t_from = int(s.t_ns[100])
    got = s.error_stats(t_from)
    assert got is not None and got["n_samples"] == 300
    for which, q, sig in (
        ("filter", s.q_filt, s.sigma_filt),
        ("smoother", s.q_smooth, s.sigma_smooth),
    ):
        ang, da = _rotation_errors(s.truth_q[100:], q[100:])
        np.testing.assert_allclose(np.linalg.norm(da, axis=1), ang, atol=1e-12)
        ref = _stats(da, sig[100:])
        g = got[which]
        assert g["mean_deg"] == pytest.approx(ref["mean_deg"], rel=1e-9)
        assert g["max_deg"] == pytest.approx(ref["max_deg"], rel=1e-9)
        assert g["rms_deg"] == pytest.approx(ref["rms_deg"], rel=1e-9)
        np.testing.assert_allclose(g["inside_3sigma"], ref["inside"])
        assert g["inside_3sigma_all"] == pytest.approx(ref["all"])
        # the synthetic errors are sized so that some, not all, samples leave 3 sigma
        assert 0.5 < g["inside_3sigma_all"] <= 1.0
    assert got["smoother"]["mean_deg"] < got["filter"]["mean_deg"]


def test_error_stats_whole_flight_and_truth_subset(solution_factory: Any) -> None:
    s = solution_factory(200)
    full = s.error_stats()
    assert full["n_samples"] == 200 and full["from_t_ns"] is None
    assert s.truth_coverage() == {
        "rows_with_truth": 200, "interpolated": 0, "rows_in_truth_span_without": 0,
    }  # fmt: skip
    # truth on every second sample: the rows between get its geodesic interpolation, exact
    # for this constant-axis spin, so the statistics are the full truth's
    sub = solution_factory(200, truth_t_ns=s.t_ns[::2], truth_q=s.truth_q[::2])
    i_sol, q_true, n_interp = sub.truth_at_solution()
    np.testing.assert_array_equal(i_sol, np.arange(199))  # none after the truth's last
    assert n_interp == 99
    ang, _ = _rotation_errors(s.truth_q[:199], q_true)
    assert ang.max() < 1e-9
    got = sub.error_stats()
    assert got["n_samples"] == 199
    ang_s, _ = _rotation_errors(s.truth_q[:199], s.q_smooth[:199])
    assert got["smoother"]["max_deg"] == pytest.approx(np.degrees(ang_s.max()), rel=1e-7)
    # on every third (further apart than TRUTH_MAX_GAP gyro intervals): only equal stamps
    sub3 = solution_factory(200, truth_t_ns=s.t_ns[::3], truth_q=s.truth_q[::3])
    got3 = sub3.error_stats()
    assert got3["n_samples"] == len(s.t_ns[::3]) and sub3.truth_at_solution()[2] == 0
    ang, _ = _rotation_errors(s.truth_q[::3], s.q_smooth[::3])
    assert got3["smoother"]["max_deg"] == pytest.approx(np.degrees(ang.max()), rel=1e-9)
    # nothing after the end
    late = s.error_stats(int(s.t_ns[-1]) + 1)
    assert late["n_samples"] == 0 and late["filter"]["mean_deg"] is None


def test_truth_on_other_stamps_is_interpolated_not_dropped(solution_factory: Any) -> None:
    """Another tool's truth: stamps off by float rounding (tens of ns), or on a clock half
    an interval away, with a gap.  Matching equal stamps only compared a few rows or none;
    now every row inside the truth's span outside its gaps has truth."""
    s = solution_factory(300)
    ref = s.error_stats()
    rng = np.random.default_rng(5)
    off = rng.integers(-48, 49, size=300)
    off[::5] = 0  # some equal, as float seconds give
    rounded = solution_factory(300, truth_t_ns=s.t_ns + off)
    got = rounded.error_stats()
    cov = rounded.truth_coverage()
    assert got["n_samples"] >= 298 and cov["interpolated"] > 200
    for which in ("filter", "smoother"):
        assert got[which]["mean_deg"] == pytest.approx(ref[which]["mean_deg"], abs=1e-5)
    # half an interval later, with a gap of 20 samples: none inside the gap, the rest
    half = s.t_ns + 5_000_003
    keep = np.ones(300, bool)
    keep[100:120] = False
    moved = solution_factory(300, truth_t_ns=half[keep], truth_q=s.truth_q[keep])
    i_sol, q_true, n_interp = moved.truth_at_solution()
    in_gap = (s.t_ns > half[99]) & (s.t_ns < half[120])
    assert not np.isin(np.flatnonzero(in_gap), i_sol).any()
    assert moved.truth_coverage()["rows_in_truth_span_without"] == int(in_gap.sum())
    assert i_sol.size == 300 - 1 - int(in_gap.sum()) and n_interp == i_sol.size
    # the interpolated truth, half an interval before each sample, against the exact one
    from rocket_ads.attitude import error_angle

    # (each row's truth is labelled 5 ms late: the interpolation is 5 ms of the 3 rad/s spin
    # behind the row's own truth)
    np.testing.assert_allclose(error_angle(s.truth_q[i_sol], q_true), 3.0 * 5.0e-3, rtol=1e-4)


def test_coarse_truth_is_not_interpolated_across_half_a_turn(solution_factory: Any) -> None:
    """A reference attitude at a tenth of the gyro rate while the body turns 3.6 rad between
    its samples: the geodesic between them is the wrong way round (the short way), so only
    equal stamps are compared, as the exact stamps are right."""
    s = solution_factory(300, dt_ns=60_000_000)  # 3 rad/s: 3.6 rad per 20 samples
    coarse = solution_factory(300, dt_ns=60_000_000, truth_t_ns=s.t_ns[::20],
                              truth_q=s.truth_q[::20])  # fmt: skip
    i_sol, q_true, n_interp = coarse.truth_at_solution()
    np.testing.assert_array_equal(i_sol, np.arange(0, 300, 20))
    assert n_interp == 0
    np.testing.assert_array_equal(q_true, s.truth_q[::20])
    assert coarse.truth_coverage()["rows_in_truth_span_without"] == 281 - 15


def test_no_truth_gives_no_error_stats(solution_factory: Any) -> None:
    s = solution_factory(50, truth=False)
    assert not s.has_truth
    assert s.error_stats() is None
    assert s.calibration_errors() is None


def test_calibration_errors(solution_factory: Any) -> None:
    s = solution_factory(60)
    ce = s.calibration_errors()
    np.testing.assert_allclose(
        ce["smoother_nerr"], (s.cal_smooth - s.truth_cal) / s.cal_smooth_sigma
    )
    np.testing.assert_allclose(ce["filter_error"], s.cal_filt[-1] - s.truth_cal)


def test_nis_stats_independent(solution_factory: Any) -> None:
    s = solution_factory(300)
    got = s.nis_stats()
    acc = s.tam_accepted
    nis_t = np.array([nu @ np.linalg.inv(S) @ nu for nu, S in zip(s.tam_nu, s.tam_S)])
    k = int(acc.sum())
    assert got["tam"]["n_accepted"] == k and got["tam"]["n_rejected"] == 2
    assert got["tam"]["mean_nis"] == pytest.approx(nis_t[acc].mean(), rel=1e-10)
    lo, hi = chi2.ppf(0.025, 3 * k) / k, chi2.ppf(0.975, 3 * k) / k
    np.testing.assert_allclose(got["tam"]["bounds"], [lo, hi])
    assert got["tam"]["inside"] == bool(lo <= nis_t[acc].mean() <= hi)
    single = (nis_t[acc] >= chi2.ppf(0.025, 3)) & (nis_t[acc] <= chi2.ppf(0.975, 3))
    assert got["tam"]["fraction_inside_single"] == pytest.approx(single.mean())
    d = s.dss_nu**2 / s.dss_S
    ad = s.dss_accepted
    assert got["dss"]["mean_nis"] == pytest.approx(d[ad].mean())
    assert got["dss"]["dof"] == 1 and got["dss"]["n_rejected"] == 1
    # consistent synthetic innovations: the TAM average NIS is near its 3 dof
    assert 2.2 < got["tam"]["mean_nis"] < 3.8


def test_nis_stats_without_innovations(solution_factory: Any) -> None:
    s = solution_factory(
        40, tam_t_ns=np.zeros(0, np.int64), tam_nu=np.zeros((0, 3)), tam_S=np.zeros((0, 3, 3)),
        tam_accepted=None,
    )  # fmt: skip
    got = s.nis_stats()
    assert got["tam"]["n"] == 0 and got["tam"]["mean_nis"] is None


def test_windowed_mean_and_bounds() -> None:
    x = np.random.default_rng(3).normal(size=57)
    w = 7
    ref = [x[max(0, k - w + 1) : k + 1].mean() for k in range(x.size)]
    np.testing.assert_allclose(windowed_mean(x, w), ref)
    lo, hi = nis_bounds(np.array([1, 10]), 3)
    np.testing.assert_allclose(lo, [chi2.ppf(0.025, 3), chi2.ppf(0.025, 30) / 10])
    np.testing.assert_allclose(hi, [chi2.ppf(0.975, 3), chi2.ppf(0.975, 30) / 10])


def test_calibration_constancy() -> None:
    hist = np.zeros((5, 26))
    hist[3, 4] = 0.3
    hist[1, 7] = -2.0
    c = calibration_constancy(hist, np.zeros(26), np.full(26, 0.5))
    assert c[4] == pytest.approx(0.6) and c[7] == pytest.approx(4.0) and c[0] == 0.0


def test_p_att_falls_back_to_diagonal(solution_factory: Any) -> None:
    s = solution_factory(20)
    assert s.P_att_filt is None
    np.testing.assert_array_equal(np.diagonal(s.P_att("filter"), axis1=1, axis2=2), s.sigma_filt**2)
    np.testing.assert_array_equal(s.P_att("smoother"), s.P_att_smooth)
    with pytest.raises(ValueError, match="which"):
        s.P_att("both")


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"q_filt": np.zeros((19, 4))}, "q_filt"),
        ({"sigma_smooth": np.zeros((20, 2))}, "sigma_smooth"),
        ({"cal_smooth": np.zeros(25)}, "cal_smooth"),
        ({"tam_accepted": np.ones(3, bool)}, "tam_accepted"),
        ({"t_ns": np.linspace(0.0, 1.0, 20)}, "int64"),
        ({"t_ns": np.zeros(20, np.int64)}, "increase"),
        ({"truth_t_ns": None}, "together"),
    ],
)
def test_validation(solution_factory: Any, override: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        solution_factory(20, **override)


@pytest.mark.parametrize(("gyro_sample", "warns"), [("hold", True), ("instantaneous", False)])
def test_nis_warning_flags_a_model_that_does_not_fit(gyro_sample: str, warns: bool) -> None:
    """RICH (tumbling, 100 s, sun from 65 s) with a truth close to continuous motion (20
    sub-steps): holding the instantaneous readings makes the innovations too large for the
    filter's noise model and the products say so; the matching gyro_sample does not."""
    from rocket_ads.analysis.montecarlo import shipped_config
    from rocket_ads.estimation.mekf import prepare_inputs
    from rocket_ads.estimation.pilot import filter_flight
    from rocket_ads.estimation.smoother import rts_smooth
    from rocket_ads.postflight.assemble import build_solution
    from rocket_ads.postflight.solution import NIS_WARN, nis_warning
    from rocket_ads.simulation import load_scenario, simulate

    sc = load_scenario("rich", {"duration_s": 100.0, "truth.substeps": 20})
    fl = simulate(sc, seed=2)
    cfg = shipped_config(sc, gyro_sample=gyro_sample, pilot_window_s=0.0, relinearise=False)
    res, _ = filter_flight(prepare_inputs(fl), cfg)
    gyro = fl.gyro[res.gyro_index]
    sol = build_solution(res, rts_smooth(res, gyro), gyro=gyro, truth=fl.truth)
    nis = sol.nis_stats()
    warn = nis_warning(nis)
    assert (warn is not None) == warns, (nis["tam"]["mean_nis"], nis["dss"]["mean_nis"])
    if warns:
        assert "gyro_sample" in warn and "TAM" in warn
    else:
        assert nis["tam"]["mean_nis"] < 0.6 * NIS_WARN["tam"]
    assert nis_warning({}) is None and nis_warning({"tam": {"mean_nis": float("nan")}}) is None


def test_truth_at_solution_is_computed_once_per_set_of_arrays(solution_factory: Any) -> None:
    s = solution_factory(100)
    first = s.truth_at_solution()
    assert s.truth_at_solution() is first  # the statistics, coverage and plots share it
    flipped = -s.truth_q
    s.truth_q = flipped  # a new array: computed again, from it
    again = s.truth_at_solution()
    assert again is not first and np.array_equal(again[1], flipped)
