"""``rocket-ads report``: the accuracy report against the paper (issue 6).

One invocation runs, in worker processes (or on a Dask cluster), everything the report
quotes -- no number in ``REPORT.md`` comes from anywhere else:

* per standard scenario (``rich``, ``imef``, ``caper``; SCENARIOS.md) and seed, on the shipped
  truth model and the shipped filter configuration (``config/estimator.yaml``, ``s_v`` from the
  scenario's gyro) -- :func:`evaluate_flight`:
  the 29-state filter, the RTS smoother, the 6-state filter and gyro-only propagation
  (:mod:`.baselines`), their total attitude errors against the truth, the time-averaged NIS
  and whiteness tests of the filter's TAM and DSS innovations (:mod:`.consistency`), the
  observability Gramian (P-48) and the truth-linearised smoother lower bound
  (:mod:`.observability` via :func:`.baselines.truth_linearisation`, with the sensors' true
  noise);
* per scenario, a Monte Carlo set on the **matched model** (truth-only field error off, gyro
  noise in the truth rate, filter ``s_tam = 190 nT`` and no TAM random walks;
  :func:`.montecarlo.matched_model`): run-averaged NEES of filter and smoother per step against
  the chi-square 95 % bounds; in the full form also a set with only the field error off (the
  physical gyro, noise in the reading), to show what the gyro's errors-in-variables does;
* per scenario, the filter and smoother accuracy alone on further seeds (``ReportPlan.
  more_seeds``, 4-13; :func:`accuracy_flight`): flights not in the repository, against the
  smoother targets :data:`SMOOTHER_TARGET_DEG`.

Error statistics use the window from the first sun reading + 5 s to the end (the filter's
convergence; MODEL.md section 11 uses the same), on the gyro steps.  ``mean``/``peak``/``rms``
are the mean, maximum and root mean square of the total attitude error
``2 asin(|vec(q_true (x) q_est^-1)|)`` in that window; "3 sigma" accuracy is ``3 x rms``.
The lower bound's figure is ``sqrt(mean_k trace P_att,k)`` over the same window, directly
comparable with the achieved ``rms``.

Outputs in ``DIR``: ``REPORT.md``, ``report.json`` (every number, machine readable) and
``figures/*.png`` (:mod:`.figures`: the paper's Figs. 2, 4, 5, 6, 8, 9 on our flights and the
NEES plots).  ``--update-readme`` copies the comparison table into the README between the
markers ``<!-- report-table:start -->`` and ``<!-- report-table:end -->`` (nothing else of the
file changes; a README without them is an error).

``--quick`` (CI): one seed per scenario (and one more for the accuracy alone), 4 Monte Carlo
runs, CAPER shortened to 300 s; about
1-2 minutes on 2 cores.  The full report (3 seeds, 25 runs per scenario) takes about 5-10
minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rocket_ads.analysis.baselines import (
    field_bias_bound,
    gramian,
    gyro_only,
    lower_bound,
    run_six_state,
    truth_linearisation,
)
from rocket_ads.analysis.consistency import (
    consistency_report,
    time_averaged_nis,
    whiteness_test,
)
from rocket_ads.analysis.montecarlo import (
    MonteCarloError,
    MonteCarloResult,
    RunNEES,
    Runner,
    RunSpec,
    matched_model,
    run_nees,
    shipped_config,
    summarise_runs,
    truth_at_steps,
)
from rocket_ads.analysis.observability import LowerBound
from rocket_ads.attitude import error_angle, error_vector
from rocket_ads.estimation.coordinates import model_sigma, to_model
from rocket_ads.estimation.mekf import held_rates, prepare_inputs
from rocket_ads.estimation.pilot import filter_flight
from rocket_ads.estimation.smoother import rts_smooth
from rocket_ads.estimation.state import STATE_NAMES
from rocket_ads.postflight.assemble import FIELD_SIGMA_NT, considered
from rocket_ads.simulation.scenario import first_sample_ns, load_scenario
from rocket_ads.simulation.simulator import simulate, truth_calibration

__all__ = [
    "MARK_END",
    "MARK_START",
    "PAPER",
    "EvalSpec",
    "ReportError",
    "ReportPlan",
    "evaluate_flight",
    "paper_rows",
    "render_report",
    "render_table",
    "run_report",
    "run_report_command",
    "update_readme",
    "accuracy_flight",
    "bound_rms_deg",
    "more_flights_section",
    "FIELD_BIAS_SIGMA_NT",
    "SETTLE_NS",
    "SMOOTHER_TARGET_DEG",
]

MARK_START = "<!-- report-table:start -->"
MARK_END = "<!-- report-table:end -->"
SCENARIOS = ("rich", "imef", "caper")
_CASE = {"rich": "1 rich", "imef": "2 IMEF", "caper": "3 CAPER"}
#: The accuracy window starts this long after the first sun reading (issue 5: "first sun + 5 s").
SETTLE_NS = 5_000_000_000

#: Smoother mean-error targets of the postflight solution (issue 5), deg, from first sun + 5 s.
SMOOTHER_TARGET_DEG: dict[str, float] = {"imef": 0.8, "rich": 0.7, "caper": 0.32}
#: Prior 1-sigma of each ECI component of the field bias in the bias-aware bound [nT]
#: (:func:`rocket_ads.analysis.baselines.field_bias_bound`; the truth's bias is 50 nT per axis).
FIELD_BIAS_SIGMA_NT = 50.0
_NPTS = 700  # bins of the drawn series (min and max kept per bin)

#: The paper's results (SCENARIOS.md), as quoted.
PAPER: dict[str, str] = {
    "rich_filter_mean": "~0.2 deg",
    "rich_below1": "t = 67 s (first sun 65 s)",
    "rich_gramian": "29 / 7.1e6",
    "imef_smoother": "~0.4 / < 0.8 deg",
    "imef_29_vs_6": "~1 vs ~4 deg",
    "imef_gramian": "29 / 3.28e13",
    "imef_sun": "1255",
    "caper_smoother": "~0.25 / ~0.5 deg",
    "caper_gramian": "29 / 9.73e10",
    "caper_sun": "133",
    "accuracy": "0.5-1 deg (3 sigma)",
    "nees": "passed with pseudo-noise (matched model); not passed with the IGRF error",
    "imef_nis": "outside the acceptance region (last 2000 samples)",
    "imef_whiteness": "inside (with a small pseudo-noise)",
    "imef_six_nis": "very far from passing",
}


class ReportError(RuntimeError):
    """The report cannot be produced or the README cannot be updated."""


# ============================================================================ plan


@dataclass
class ReportPlan:
    """What one report invocation runs.

    Attributes:
        scenarios: scenario names (the standard three by default).
        seeds: accuracy seeds per scenario (the first one is drawn in the figures).
        mc_runs: matched-model Monte Carlo runs per scenario (seeds ``mc_first_seed + i``).
        mc_first_seed: first Monte Carlo seed.
        overrides: per-scenario overrides of every run of that scenario (``--quick``
            shortens CAPER).
        quick: the CI form.
        sensor_noise_mc: also run the Monte Carlo with only the field error off (the physical
            gyro: noise in the reading; full form).
        prior_mc: also run the matched-model Monte Carlo with each run's truth calibration
            drawn from the filter's prior (:func:`.montecarlo.prior_calibration`).
        more_seeds: further seeds per scenario for the filter and smoother accuracy alone
            (:func:`accuracy_flight`): flights not in the repository, against
            :data:`SMOOTHER_TARGET_DEG`.
    """

    scenarios: tuple[str, ...] = SCENARIOS
    seeds: tuple[int, ...] = (1, 2, 3)
    mc_runs: int = 25
    mc_first_seed: int = 101
    overrides: dict[str, dict[str, object]] = field(default_factory=dict)
    quick: bool = False
    sensor_noise_mc: bool = True
    prior_mc: bool = True
    more_seeds: tuple[int, ...] = tuple(range(4, 14))

    @classmethod
    def full(cls) -> ReportPlan:
        return cls()

    @classmethod
    def quick_plan(cls) -> ReportPlan:
        return cls(
            seeds=(1,),
            mc_runs=4,
            overrides={"caper": {"duration_s": 300.0}},
            quick=True,
            sensor_noise_mc=False,
            more_seeds=(2,),
        )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ReportPlan:
        plan = cls.quick_plan() if getattr(args, "quick", False) else cls.full()
        if getattr(args, "seeds", None):
            plan.seeds = tuple(int(s) for s in args.seeds)
        if getattr(args, "mc_runs", None) is not None:
            if int(args.mc_runs) < 2:
                raise ReportError("--mc-runs must be at least 2")
            plan.mc_runs = int(args.mc_runs)
        return plan

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenarios": list(self.scenarios),
            "seeds": [int(s) for s in self.seeds],
            "mc_runs": int(self.mc_runs),
            "mc_seeds": [self.mc_first_seed + i for i in range(self.mc_runs)],
            "overrides": {k: dict(v) for k, v in self.overrides.items()},
            "quick": bool(self.quick),
            "sensor_noise_mc": bool(self.sensor_noise_mc),
            "prior_mc": bool(self.prior_mc),
            "more_seeds": [int(s) for s in self.more_seeds],
        }


# ============================================================================ one flight


@dataclass(frozen=True)
class EvalSpec:
    """One accuracy run: scenario, seed, overrides, whether to keep figure series, whether
    :func:`accuracy_flight` computes the truth-linearised bounds (``bounds``), and changes to
    the shipped filter configuration (``config``: :class:`FilterConfig` fields, for
    benchmarks; the report's runs use none)."""

    scenario: str
    seed: int
    overrides: dict[str, object] = field(default_factory=dict)
    series: bool = False
    bounds: bool = True
    config: dict[str, Any] = field(default_factory=dict)


def _err_stats(err: np.ndarray, m: np.ndarray) -> dict[str, Any]:
    e = err[m] if m.any() else err
    return {
        "mean": float(e.mean()),
        "peak": float(e.max()),
        "rms": float(math.sqrt(float(np.mean(e * e)))),
    }


def _below_from(t_s: np.ndarray, err: np.ndarray, limit: float = 1.0) -> float:
    """Time from which the error stays below ``limit`` (``nan`` if the last sample exceeds)."""
    above = np.flatnonzero(err >= limit)
    if above.size == 0:
        return float(t_s[0])
    k = int(above[-1]) + 1
    return float(t_s[k]) if k < t_s.size else float("nan")


def _inside3(
    q_true: np.ndarray, q_est: np.ndarray, P: np.ndarray, D: np.ndarray | None, m: np.ndarray
) -> tuple[float, float]:
    """Share of the steps ``m`` whose three attitude errors (body axes, as ``summary.json``'s
    ``inside_3sigma_all``) lie inside 3-sigma: with the run's own attitude covariance ``P``
    ``(n, 3, 3)``, and with the products' reference-field term (:data:`FIELD_SIGMA_NT`,
    ``D`` the attitude rows of the sensitivity, ``(n, 3, 3)``; None: nan)."""
    e = error_vector(q_true[m], q_est[m])

    def share(Pa: np.ndarray) -> float:
        sig = np.sqrt(np.maximum(np.einsum("kii->ki", Pa), 0.0))
        return float(np.mean(np.all(np.abs(e) <= 3.0 * sig, axis=1))) if e.size else float("nan")

    own = share(P[m])
    return own, (share(considered(P[m], D[m], FIELD_SIGMA_NT)) if D is not None else float("nan"))


def _sig3_total(P: np.ndarray, rows: np.ndarray) -> np.ndarray:
    tr = np.trace(P[:, 0:3, 0:3], axis1=1, axis2=2)[rows]
    return np.asarray(3.0 * np.degrees(np.sqrt(np.maximum(tr, 0.0))))


def _nis_last(vals: np.ndarray, used: np.ndarray, dof: int, n_last: int) -> dict[str, Any] | None:
    v = vals[used]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return time_averaged_nis(v[-n_last:], dof).to_dict()


def evaluate_flight(spec: EvalSpec) -> dict[str, Any]:
    """Every single-flight number of the report for one scenario and seed (module docstring).

    A top-level function (runs in a worker process).  Returns a JSON-friendly dict; with
    ``spec.series`` also ``"series"``: the reduced time series the figures draw (arrays).
    """
    from rocket_ads.postflight.plots import decimation_index

    T: dict[str, float] = {}
    t_all = time.perf_counter()

    def tick(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        T[name] = t1 - t0
        return t1

    t = time.perf_counter()
    sc = load_scenario(spec.scenario, dict(spec.overrides))
    fl = simulate(sc, seed=spec.seed)
    t = tick("simulate", t)
    inp = prepare_inputs(fl)
    t = tick("reference", t)
    cfg = shipped_config(sc, **spec.config)
    res, pilot = filter_flight(inp, cfg)
    t = tick("filter", t)
    tr = fl.truth
    assert tr is not None
    t0 = int(fl.gyro_t_ns[0])
    first_sun = int(np.min(fl.sun_t_ns))
    rows = np.flatnonzero(res.is_gyro)
    tg = res.t_ns[rows]
    ts = (tg - t0).astype(np.float64) * 1e-9
    settled = tg >= first_sun + SETTLE_NS
    q_true, _, _ = truth_at_steps(fl, tg)
    cal_true = tr.calibration

    err_f = np.degrees(error_angle(q_true, res.q_plus[rows]))
    sig3_f = _sig3_total(res.P_plus, rows)
    # calibration in MODEL.md's coordinates (the filter holds the TAM bias as c = Sm b)
    sig_all_f = model_sigma(res.cal_plus, res.P_plus, rows)
    cerr_f = cal_true[None, :] - to_model(res.cal_plus[rows])[0]
    filt = _err_stats(err_f, settled)
    filt["below1_from_s"] = _below_from(ts, err_f)
    filt["sig3_median"] = float(np.median(sig3_f[settled])) if settled.any() else float("nan")
    filt["inside_3sigma"], filt["inside_3sigma_field"] = _inside3(
        q_true, res.q_plus[rows], res.P_plus[rows, 0:3, 0:3], res.sens_plus[rows, 0:3], settled
    )
    z_end = cerr_f[-1] / np.where(sig_all_f[-1, 3:] > 0, sig_all_f[-1, 3:], np.nan)

    tam_u = res.tam_used & np.all(np.isfinite(res.tam_nu), axis=1)
    dss_u = res.dss_used & np.isfinite(res.dss_nu)
    nis = {
        "tam": _nis_last(res.tam_nis, tam_u, 3, tam_u.size),
        "dss": _nis_last(res.dss_nis, dss_u, 1, dss_u.size),
        "tam_last2000": _nis_last(res.tam_nis, tam_u, 3, 2000),
        "dss_last200": _nis_last(res.dss_nis, dss_u, 1, 200),
    }
    cr = consistency_report(
        {
            "tam": (res.tam_nu[tam_u], res.tam_S[tam_u]),
            "dss": (res.dss_nu[dss_u], res.dss_S[dss_u]),
        },
        lags=20,
        whiten=True,
    )
    white = {k: v.to_dict() for k, v in cr.whiteness.items()}
    white_unit = {}
    for k, (nu, S) in {
        "tam": (res.tam_nu[tam_u], res.tam_S[tam_u]),
        "dss": (res.dss_nu[dss_u], res.dss_S[dss_u]),
    }.items():
        white_unit[k] = whiteness_test(nu, 20, S, scale="unit").to_dict()
    t = tick("consistency", t)

    # baselines
    res6 = run_six_state(inp, cfg)
    rows6 = np.flatnonzero(res6.is_gyro)
    q6, _, _ = truth_at_steps(fl, res6.t_ns[rows6])
    e6 = np.degrees(error_angle(q6, res6.q_plus[rows6]))
    err_6 = np.interp(tg.astype(np.float64), res6.t_ns[rows6].astype(np.float64), e6)
    six = _err_stats(err_6, settled)
    u6 = res6.tam_used & np.isfinite(res6.tam_nis)
    six["nis_tam"] = time_averaged_nis(res6.tam_nis[u6], 3).to_dict() if u6.any() else None
    d6 = res6.dss_used & np.isfinite(res6.dss_nis)
    six["nis_dss"] = time_averaged_nis(res6.dss_nis[d6], 1).to_dict() if d6.any() else None
    del res6
    t = tick("six_state", t)
    qg = gyro_only(res, fl.gyro)
    err_g = np.degrees(error_angle(q_true, qg[rows]))
    gyro = _err_stats(err_g, settled)
    t = tick("gyro_only", t)

    # truth-linearised lower bound and Gramian (the sensors' true noise)
    _, mcfg = matched_model(sc)
    lin = truth_linearisation(fl, inp, res, mcfg)
    lb = lower_bound(lin)
    t = tick("lower_bound", t)
    gr = gramian(lin)
    t = tick("gramian", t)
    bound = {
        "rms_smoothed": bound_rms_deg(lb, rows, settled),
        "rms_filtered": bound_rms_deg(lb, rows, settled, filtered=True),
    }
    lb3_s = 3.0 * np.degrees(lb.sigma_total_smoothed[rows])
    del lin, lb

    # smoother (in place: the filter's covariance is no longer needed)
    # (the rates the filter held: bridged gyro holes, gyro_sample)
    sm = rts_smooth(res, held_rates(inp, cfg).gyro[res.gyro_index], in_place=True)
    t = tick("smoother", t)
    err_s = np.degrees(error_angle(q_true, sm.q[rows]))
    smooth = _err_stats(err_s, settled)
    sig3_s = 3.0 * np.degrees(np.sqrt(np.maximum(np.sum(sm.sigma[rows, 0:3] ** 2, axis=1), 0.0)))
    smooth["sig3_median"] = float(np.median(sig3_s[settled])) if settled.any() else float("nan")
    smooth["inside_3sigma"], smooth["inside_3sigma_field"] = _inside3(
        q_true, sm.q[rows], sm.P[rows, 0:3, 0:3],
        None if sm.sens is None else sm.sens[rows, 0:3], settled,
    )  # fmt: skip
    cerr_s = cal_true[None, :] - to_model(sm.cal[rows])[0]
    sig_s = model_sigma(sm.cal, sm.P, rows)
    const = sm.calibration_constancy()

    out: dict[str, Any] = {
        "scenario": spec.scenario,
        "seed": int(spec.seed),
        "overrides": dict(spec.overrides),
        "duration_s": float(ts[-1] - ts[0]),
        "n_sun": int(fl.sun_t_ns.size),
        "n_steps": int(res.t_ns.size),
        "first_sun_s": (first_sun - t0) * 1e-9,
        "init_s": (int(res.init_t_ns) - t0) * 1e-9,
        "n_reinit": int(res.n_reinit),
        "start": (
            {"method": "pilot", "sigma_deg": pilot.sigma_deg, "n_reinit": pilot.n_reinit}
            if pilot is not None
            else {"method": "initializer"}
        ),
        "window_s": [float(ts[settled][0]) if settled.any() else float(ts[0]), float(ts[-1])],
        "filter": filt,
        "smoother": smooth,
        "six_state": six,
        "gyro_only": gyro,
        "bound": bound,
        "nis": nis,
        "whiteness": white,
        "whiteness_unit": white_unit,
        "gramian": gr.to_dict(),
        "calibration_z_end": {n: float(v) for n, v in zip(STATE_NAMES[3:], z_end)},
        "smoother_constancy_worst_sigma": float(const.worst_constant),
        "timings_s": T,
        "elapsed_s": time.perf_counter() - t_all,
    }
    if spec.series:
        cols = np.column_stack([err_f, err_s, err_6, cerr_f[:, 24], cerr_f[:, 25]])
        idx = decimation_index(cols, _NPTS)
        ib = 18 + np.arange(3)
        out["series"] = {
            "t_s": ts[idx],
            "first_sun_s": out["first_sun_s"],
            "err_f": err_f[idx],
            "err_s": err_s[idx],
            "err_6": err_6[idx],
            "err_g": err_g[idx],
            "sig3_f": sig3_f[idx],
            "sig3_s": sig3_s[idx],
            "lb3_s": lb3_s[idx],
            "bs_err_f": cerr_f[idx, 24],
            "bs_sig_f": sig_all_f[idx, 27],
            "de_err_f": cerr_f[idx, 25],
            "de_sig_f": sig_all_f[idx, 28],
            "bs_err_s": cerr_s[idx, 24],
            "bs_sig_s": sig_s[idx, 27],
            "de_err_s": cerr_s[idx, 25],
            "de_sig_s": sig_s[idx, 28],
            "b_err_f": cerr_f[idx][:, ib],
            "b_sig_f": sig_all_f[idx][:, 3 + ib],
        }
    return out


def accuracy_flight(spec: EvalSpec) -> dict[str, Any]:
    """Filter and smoother accuracy alone for one scenario and seed (shipped model and
    configuration, as :func:`evaluate_flight`): mean total attitude error from first sun + 5 s
    [deg], sun readings, the truth-linearised smoother bounds over the same window [deg, rms]
    (``bound_deg``: the 29 states, as :func:`evaluate_flight`'s; ``bound_field_bias_deg``: with
    the field bias unknown, :func:`rocket_ads.analysis.baselines.field_bias_bound`; ``nan``
    unless ``spec.bounds``), wall time.
    A top-level function (runs in a worker process)."""
    t_all = time.perf_counter()
    sc = load_scenario(spec.scenario, dict(spec.overrides))
    fl = simulate(sc, seed=spec.seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, shipped_config(sc, **spec.config))
    rows = np.flatnonzero(res.is_gyro)
    tg = res.t_ns[rows]
    settled = tg >= int(np.min(fl.sun_t_ns)) + SETTLE_NS
    # the truth-linearised bounds (the sensors' true noise), before the smoother overwrites P
    bound = bound_fb = float("nan")
    if spec.bounds:
        lin = truth_linearisation(fl, inp, res, matched_model(sc)[1])
        bound = bound_rms_deg(lower_bound(lin), rows, settled)
        lb_fb = field_bias_bound(lin, fl, sigma_nT=FIELD_BIAS_SIGMA_NT)
        bound_fb = bound_rms_deg(lb_fb, rows, settled)
        del lin, lb_fb
    sm = rts_smooth(res, in_place=True)  # the filter's covariance is not needed afterwards
    q_true, _, _ = truth_at_steps(fl, tg)
    err_f = np.degrees(error_angle(q_true, res.q_plus[rows]))[settled]
    err_s = np.degrees(error_angle(q_true, sm.q[rows]))[settled]
    return {
        "scenario": spec.scenario,
        "seed": int(spec.seed),
        "n_sun": int(fl.sun_t_ns.size),
        "filter_mean_deg": float(err_f.mean()) if err_f.size else float("nan"),
        "smoother_mean_deg": float(err_s.mean()) if err_s.size else float("nan"),
        "bound_deg": bound,
        "bound_field_bias_deg": bound_fb,
        "elapsed_s": time.perf_counter() - t_all,
    }


def bound_rms_deg(
    lb: LowerBound, rows: NDArray[np.intp], settled: NDArray[np.bool_], filtered: bool = False
) -> float:
    """``sqrt(mean_k trace P_att,k)`` of a bound's smoothed (``filtered``: filtered) attitude
    over the window: ``rows`` the gyro steps, ``settled`` (over ``rows``) the window, the
    whole of ``rows`` when it is empty [deg]."""
    P = lb.P_att_filtered if filtered else lb.P_att_smoothed
    tr = np.trace(P, axis1=1, axis2=2)[rows]
    m = settled if settled.any() else np.ones(rows.size, bool)
    return float(np.degrees(math.sqrt(max(float(tr[m].mean()), 0.0))))


def _job(item: tuple[str, Any]) -> Any:
    """Worker entry point of the report: ``("eval", EvalSpec)``, ``("acc", EvalSpec)`` or
    ``("mc[:set]", RunSpec)``."""
    kind, spec = item
    if kind == "eval":
        return evaluate_flight(spec)
    if kind == "acc":
        return accuracy_flight(spec)
    if kind == "mc" or kind.startswith("mc:"):
        return run_nees(spec)
    raise ValueError(f"unknown report job {kind!r}")


# ============================================================================ the run


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _nees_series(mc: MonteCarloResult) -> dict[str, Any]:
    from rocket_ads.postflight.plots import decimation_index

    f = mc.filter.mean_nees
    s = mc.smoother.mean_nees if mc.smoother is not None else None
    cols = [np.log(np.maximum(f, 1e-12))]
    if s is not None:
        cols.append(np.log(np.maximum(s, 1e-12)))
    idx = decimation_index(np.column_stack(cols), _NPTS)
    af = mc.attitude_filter.mean_nees
    as_ = mc.attitude_smoother.mean_nees if mc.attitude_smoother is not None else None
    return {
        "t_s": mc.t_s[idx],
        "filter": f[idx],
        "smoother": None if s is None else s[idx],
        "att_filter": af[idx],
        "att_smoother": None if as_ is None else as_[idx],
        "bounds": mc.filter.bounds,
        "att_bounds": mc.attitude_filter.bounds,
        "n_dof": mc.filter.n_dof,
        "n_runs": mc.n_runs,
    }


def _worst_states(runs: Sequence[RunNEES], k: int = 4) -> list[dict[str, Any]]:
    """States with the largest median (over runs) rms normalised filter error ``e / sigma``."""
    z = np.array([r.z_rms_filter for r in runs if r.z_rms_filter.size])
    if z.size == 0:
        return []
    med = np.median(z, axis=0)
    order = np.argsort(-med)[:k]
    return [
        {"state": STATE_NAMES[i], "median_rms_z": float(med[i]),
         "share_of_runs_rms_z_above_2": float(np.mean(z[:, i] > 2.0))}
        for i in order
    ]  # fmt: skip


def run_report(
    plan: ReportPlan,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every job of ``plan``; returns the report's data (see :func:`render_report`).

    The returned dict holds ``"flights"`` (one :func:`evaluate_flight` dict per scenario and
    seed, figure series of the first seed), ``"monte_carlo"`` (``{scenario:
    MonteCarloResult.to_dict() + worst states}``), ``"_mc"``, ``"_mc_prior"`` (the
    :class:`MonteCarloResult` objects, for figures), timings and facts.
    """
    t_start = time.perf_counter()
    items: list[tuple[str, Any]] = []
    labels: list[str] = []
    mc_over: dict[str, dict[str, object]] = {}
    fixed_z: dict[str, list[float]] = {}
    for name in plan.scenarios:
        ov = dict(plan.overrides.get(name, {}))
        for i, seed in enumerate(plan.seeds):
            items.append(("eval", EvalSpec(name, int(seed), ov, series=(i == 0))))
            labels.append(f"{name} seed {seed}: filter, smoother, baselines, bound, Gramian")
        for seed in plan.more_seeds:
            items.append(("acc", EvalSpec(name, int(seed), ov)))
            labels.append(f"{name} seed {seed}: filter and smoother accuracy")
    for name in plan.scenarios:
        ov = dict(plan.overrides.get(name, {}))
        forms = ["process"] + (["prior"] if plan.prior_mc else [])
        forms += ["sensor"] if plan.sensor_noise_mc else []
        for form in forms:
            g_form = "sensor" if form == "sensor" else "process"
            m_ov, _ = matched_model(name, gyro_noise=g_form)
            ov_all = {**ov, **m_ov}
            key = name if form == "process" else f"{name}/{form}"
            mc_over[key] = ov_all
            _, m_cfg = matched_model(load_scenario(name, ov_all), gyro_noise=g_form)
            if form == "prior":
                # where the fixed MODEL.md 10 calibration lies in the prior the draws come from
                sig = np.sqrt(m_cfg.p0_cal())
                cal = truth_calibration(load_scenario(name, ov_all)) - m_cfg.cal_init()
                fixed_z[name] = [float(z) for z in cal[sig > 0] / sig[sig > 0]]
            for i in range(plan.mc_runs):
                seed = plan.mc_first_seed + i
                spec = RunSpec(name, seed, ov_all, m_cfg, True, prior=form == "prior")
                items.append((f"mc:{key}", spec))
                labels.append(f"{key} Monte Carlo run {i + 1}/{plan.mc_runs} (seed {seed})")
    with Runner(workers, scheduler, progress) as runner:
        backend = runner.description
        results = runner.map(_job, items, labels)
    flights = [r for (k, _), r in zip(items, results) if k == "eval"]
    more = [r for (k, _), r in zip(items, results) if k == "acc"]
    mc_runs: dict[str, list[RunNEES]] = {k: [] for k in mc_over}
    for (k, _), r in zip(items, results):
        if k.startswith("mc:"):
            mc_runs[k[3:]].append(r)
    mcs: dict[str, MonteCarloResult] = {}
    mc_dicts: dict[str, Any] = {}
    mc_sensor: dict[str, Any] = {}
    mc_prior: dict[str, Any] = {}
    mcs_prior: dict[str, MonteCarloResult] = {}
    for key, runs in mc_runs.items():
        if not runs:
            continue
        name = key.split("/")[0]
        t_first = first_sample_ns(load_scenario(name, mc_over[key]))
        mc = summarise_runs(
            runs, name, mc_over[key], t_first_ns=t_first,
            elapsed_s=float(sum(r.elapsed_s for r in runs)), backend=backend,
        )  # fmt: skip
        d = mc.to_dict()
        d["worst_states"] = _worst_states(runs)
        d["cpu_s"] = d.pop("elapsed_s")
        if key == name:
            mcs[name] = mc
            mc_dicts[name] = d
        elif key.endswith("/prior"):
            d["fixed_calibration_z"] = fixed_z.get(name, [])
            mc_prior[name] = d
            mcs_prior[name] = mc
        else:
            mc_sensor[name] = d
    wall = time.perf_counter() - t_start
    return {
        "plan": plan.to_dict(),
        "backend": backend,
        "workers": workers if workers is not None else (os.cpu_count() or 1),
        "flights": flights,
        "more_flights": more,
        "monte_carlo": mc_dicts,
        "monte_carlo_sensor_noise": mc_sensor,
        "monte_carlo_prior": mc_prior,
        "_mc": mcs,
        "_mc_prior": mcs_prior,
        "wall_s": wall,
        "cpu_s": float(
            sum(f["elapsed_s"] for f in flights)
            + sum(f["elapsed_s"] for f in more)
            + sum(d["cpu_s"] for d in mc_dicts.values())
            + sum(d["cpu_s"] for d in mc_sensor.values())
            + sum(d["cpu_s"] for d in mc_prior.values())
        ),
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S"),
        "commit": _git_commit(),
        "command": " ".join(["rocket-ads"] + sys.argv[1:]) if sys.argv else "rocket-ads report",
    }


# ============================================================================ rendering


def _by(data: dict[str, Any], name: str) -> list[dict[str, Any]]:
    return [f for f in data["flights"] if f["scenario"] == name]


def _vals(fl: list[dict[str, Any]], *path: str) -> list[float]:
    out = []
    for f in fl:
        v: Any = f
        for p in path:
            v = v[p] if v is not None else None
        if v is not None:
            out.append(float(v))
    return out


def _agg(v: list[float], fmt: str = "{:.2f}") -> str:
    """``mean`` or ``mean (min-max)`` over the seeds."""
    v = [x for x in v if np.isfinite(x)]
    if not v:
        return "n/a"
    if len(v) == 1:
        return fmt.format(v[0])
    return f"{fmt.format(float(np.mean(v)))} ({fmt.format(min(v))}-{fmt.format(max(v))})"


def _num(x: Any, fmt: str = "{:.3f}") -> str:
    """``x`` formatted, or "n/a" when missing or not finite."""
    return fmt.format(float(x)) if x is not None and np.isfinite(float(x)) else "n/a"


def _mean(v: list[float]) -> float:
    v = [x for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def _e(x: float) -> str:
    return f"{x:.2g}" if np.isfinite(x) else "inf"


@dataclass
class Row:
    """One line of the comparison table.  ``worse``: True/False/None (not comparable)."""

    case: str
    quantity: str
    paper: str
    ours: str
    worse: bool | None = None
    key: str = ""


def _gram_text(fl: list[dict[str, Any]]) -> str:
    if not fl:
        return "n/a"
    ranks = sorted({int(f["gramian"]["rank"]) for f in fl})
    req = sorted({int(f["gramian"]["rank_equilibrated"]) for f in fl})
    cond = [float(f["gramian"]["condition"]) for f in fl]
    cn = [float(f["gramian"]["condition_normalised"]) for f in fl]
    r = "/".join(str(x) for x in ranks)
    re_ = "/".join(str(x) for x in req)
    return (
        f"rank {r} (unit-free {re_}) / raw cond {_e(float(np.median(cond)))}, "
        f"prior-normalised {_e(float(np.median(cn)))}"
    )


def paper_rows(data: dict[str, Any]) -> list[Row]:
    """The table of the paper's figures beside ours (module docstring for the definitions)."""
    rows: list[Row] = []
    mc = data["monte_carlo"]
    rich, imef, caper = _by(data, "rich"), _by(data, "imef"), _by(data, "caper")
    if rich:
        v = _vals(rich, "filter", "mean")
        rows.append(Row("1 rich", "filter total attitude error after convergence, mean",
                        PAPER["rich_filter_mean"], _agg(v) + " deg", _mean(v) > 0.22,
                        "rich_filter_mean"))  # fmt: skip
        b1 = _vals(rich, "filter", "below1_from_s")
        fs = _vals(rich, "first_sun_s")
        rows.append(Row("1 rich", "filter error below 1 deg from", PAPER["rich_below1"],
                        f"t = {_agg(b1, '{:.1f}')} s (first sun {_agg(fs, '{:.1f}')} s)",
                        not (np.all(np.isfinite(b1)) and _mean(b1) - _mean(fs) <= 2.5),
                        "rich_below1"))  # fmt: skip
        rows.append(Row("1 rich", "observability Gramian rank / condition number",
                        PAPER["rich_gramian"], _gram_text(rich), None, "gramian"))  # fmt: skip
    if imef:
        vm, vp = _vals(imef, "smoother", "mean"), _vals(imef, "smoother", "peak")
        rows.append(Row("2 IMEF", "smoother total attitude error, mean / peak",
                        PAPER["imef_smoother"], f"{_agg(vm)} / {_agg(vp)} deg",
                        _mean(vm) > 0.44 or _mean(vp) > 0.8, "imef_smoother"))  # fmt: skip
        f29, f6 = _vals(imef, "filter", "mean"), _vals(imef, "six_state", "mean")
        ratio = _mean(f6) / _mean(f29) if f29 else float("nan")
        rows.append(Row("2 IMEF", "filter mean error, 29-state vs 6-state",
                        PAPER["imef_29_vs_6"],
                        f"{_agg(f29)} vs {_agg(f6)} deg ({ratio:.1f}x)",
                        _mean(f29) > 1.1, "imef_29_vs_6"))  # fmt: skip
        rows.append(Row("2 IMEF", "observability Gramian rank / condition number",
                        PAPER["imef_gramian"], _gram_text(imef), None, "gramian"))  # fmt: skip
        rows.append(Row("2 IMEF", "sun readings", PAPER["imef_sun"],
                        _agg(_vals(imef, "n_sun"), "{:.0f}"), None, "sun"))  # fmt: skip
        n2 = [f["nis"]["tam_last2000"] for f in imef if f["nis"]["tam_last2000"]]
        nd = [f["nis"]["dss_last200"] for f in imef if f["nis"]["dss_last200"]]
        txt = (
            "TAM "
            + _agg([x["statistic"] for x in n2])
            + (
                f" vs [{n2[0]['lower']:.2f}, {n2[0]['upper']:.2f}]: "
                f"{sum(x['inside'] for x in n2)}/{len(n2)} inside"
                if n2
                else ""
            )
        )
        txt += (
            "; DSS (last 200) "
            + _agg([x["statistic"] for x in nd])
            + (
                f" vs [{nd[0]['lower']:.2f}, {nd[0]['upper']:.2f}]: "
                f"{sum(x['inside'] for x in nd)}/{len(nd)} inside"
                if nd
                else ""
            )
        )
        rows.append(Row("2 IMEF", "time-averaged NIS, last 2000 samples", PAPER["imef_nis"],
                        txt, None, "imef_nis"))  # fmt: skip
        wt = [f["whiteness"]["tam"]["inside"] for f in imef]
        wd = [f["whiteness"]["dss"]["inside"] for f in imef]
        wtf = _vals(imef, "whiteness", "tam", "fraction_inside")
        wdf = _vals(imef, "whiteness", "dss", "fraction_inside")
        rows.append(Row("2 IMEF", "innovation whiteness (lags 1-20, MODEL.md 9 statistic)",
                        PAPER["imef_whiteness"],
                        f"TAM {sum(wt)}/{len(wt)} runs inside (lags inside {_agg(wtf)}); "
                        f"DSS {sum(wd)}/{len(wd)} inside ({_agg(wdf)})",
                        not all(wt + wd), "imef_whiteness"))  # fmt: skip
        s6 = [f["six_state"]["nis_tam"] for f in imef if f["six_state"]["nis_tam"]]
        rows.append(Row("2 IMEF", "6-state filter NIS (TAM, whole flight)", PAPER["imef_six_nis"],
                        _agg([x["statistic"] for x in s6]) +
                        (f" vs [{s6[0]['lower']:.2f}, {s6[0]['upper']:.2f}]" if s6 else ""),
                        None, "six_nis"))  # fmt: skip
    if caper:
        vm, vp = _vals(caper, "smoother", "mean"), _vals(caper, "smoother", "peak")
        rows.append(Row("3 CAPER", "smoother total attitude error, mean / peak",
                        PAPER["caper_smoother"], f"{_agg(vm)} / {_agg(vp)} deg",
                        _mean(vm) > 0.275 or _mean(vp) > 0.55, "caper_smoother"))  # fmt: skip
        rows.append(Row("3 CAPER", "observability Gramian rank / condition number",
                        PAPER["caper_gramian"], _gram_text(caper), None, "gramian"))  # fmt: skip
        rows.append(Row("3 CAPER", "sun readings", PAPER["caper_sun"],
                        _agg(_vals(caper, "n_sun"), "{:.0f}"), None, "sun"))  # fmt: skip
    parts, worse = [], False
    for name in SCENARIOS:
        fl = _by(data, name)
        if fl:
            v = [3 * x for x in _vals(fl, "smoother", "rms")]
            parts.append(f"{name} {_agg(v)}")
            worse = worse or _mean(v) > 1.0
    if parts:
        rows.append(Row("all", "attitude accuracy, smoother 3 x rms error", PAPER["accuracy"],
                        "; ".join(parts) + " deg", worse, "accuracy"))  # fmt: skip
    parts = []
    for name in SCENARIOS:
        fl = _by(data, name)
        if fl and all("inside_3sigma" in (f.get("smoother") or {}) for f in fl):
            own = [100 * x for x in _vals(fl, "smoother", "inside_3sigma")]
            fld = [100 * x for x in _vals(fl, "smoother", "inside_3sigma_field")]
            fo = [100 * x for x in _vals(fl, "filter", "inside_3sigma_field")]
            parts.append(f"{name} {_agg(own, '{:.0f}')} -> {_agg(fld, '{:.0f}')} % "
                         f"(filter {_agg(fo, '{:.0f}')} %)")  # fmt: skip
    if parts:
        rows.append(Row("all", "smoother 3-sigma bounds: share of steps with the error inside, "
                        "own covariance -> with the products' reference-field term "
                        f"({FIELD_SIGMA_NT:g} nT; the truth has MODEL.md 10's field error)",
                        "-", "; ".join(parts), None, "bounds"))  # fmt: skip
    for name in SCENARIOS:
        if name not in mc:
            continue
        d = mc[name]
        f, s = d["filter"], d["smoother"]
        af, as_ = d["attitude_filter"], d["attitude_smoother"]
        ok = f["fraction_within"] >= 0.9 and s is not None and s["fraction_within"] >= 0.9
        dp = data.get("monte_carlo_prior", {}).get(name)
        if dp and dp.get("smoother"):
            # the textbook form decides: the truth a draw from the filter's prior (with the
            # fixed MODEL.md 10 calibration the prior is not the truth's distribution)
            ok = (dp["filter"]["fraction_within"] >= 0.9
                  and dp["smoother"]["fraction_within"] >= 0.9)  # fmt: skip
        ours = (
            f"{100 * f['fraction_within']:.0f} % / "
            f"{100 * s['fraction_within']:.0f} % ({100 * af['fraction_within']:.0f} % / "
            f"{100 * as_['fraction_within']:.0f} %)" if s and as_ else "n/a"
        )  # fmt: skip
        quantity = (
            f"Monte Carlo NEES, {name}, matched model ({d['n_runs']} runs): share of steps "
            "inside the 95 % bounds, filter / smoother (attitude block)"
        )
        if dp and dp.get("smoother"):
            quantity += (
                "; the same with the calibration drawn from the prior (the textbook form, "
                "which decides the verdict)"
            )
            ours += (
                f"; prior-drawn {100 * dp['filter']['fraction_within']:.0f} % / "
                f"{100 * dp['smoother']['fraction_within']:.0f} %"
            )
        rows.append(Row(_CASE[name], quantity, PAPER["nees"], ours, not ok, f"nees_{name}"))
    parts = []
    for name in SCENARIOS:
        fl = _by(data, name)
        if fl:
            b, a = _vals(fl, "bound", "rms_smoothed"), _vals(fl, "smoother", "rms")
            parts.append(f"{name} {_agg(b, '{:.3f}')} vs {_agg(a, '{:.3f}')} "
                         f"({_mean(a) / _mean(b):.1f}x)")  # fmt: skip
    if parts:
        rows.append(Row("all", "lower bound (truth-linearised smoother, rms) vs smoother rms",
                        "-", "; ".join(parts) + " deg", None, "bound"))  # fmt: skip
    rows.append(Row("all", "run time of this report", "-",
                    f"{data['wall_s']:.0f} s wall ({data['backend']}), "
                    f"{data['cpu_s']:.0f} s of runs", None, "time"))  # fmt: skip
    return rows


def render_table(rows: Sequence[Row]) -> str:
    """The comparison table as Markdown (what ``--update-readme`` copies)."""
    lines = [
        "| case | quantity | paper | this project | |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        mark = {True: "worse", False: "ok", None: ""}[r.worse]
        lines.append(f"| {r.case} | {r.quantity} | {r.paper} | {r.ours} | {mark} |")
    return "\n".join(lines)


def _reasons(data: dict[str, Any], rows: Sequence[Row]) -> list[str]:
    """Plain statements of where we are worse than the paper, with the measured reasons."""
    out: list[str] = []
    mc = data["monte_carlo"]
    mc_sensor = data.get("monte_carlo_sensor_noise", {})
    said: set[str] = set()

    def bound_ratio(name: str, which: str) -> tuple[float, float, float]:
        fl = _by(data, name)
        a = _mean(_vals(fl, which, "rms"))
        key = "rms_smoothed" if which == "smoother" else "rms_filtered"
        b = _mean(_vals(fl, "bound", key))
        return a, b, a / b if b > 0 else float("nan")

    def matched_err(name: str, which: str) -> float:
        v = mc.get(name, {}).get(f"mean_error_{which}_deg")
        return float(v) if v is not None else float("nan")

    def worst(name: str, n: int = 3) -> str:
        ws = mc.get(name, {}).get("worst_states", [])[:n]
        return ", ".join(f"{w['state']} (rms e/sigma {w['median_rms_z']:.1f})" for w in ws)

    def accuracy_reason(name: str, which: str, what: str) -> str:
        a, b, q = bound_ratio(name, which)
        me = matched_err(name, which)
        txt = (
            f"**{name}, {which} ({what}).** Achieved rms {a:.2f} deg; the truth-linearised "
            f"{which} bound with the sensors' true noise is {b:.2f} deg ({q:.1f}x). "
        )
        if q < 1.3:
            txt += (
                "The estimate is close to what these sensors allow on this flight, so the gap "
                "to the paper is mostly the flight itself (our synthetic motion, sun geometry "
                "and field direction, SCENARIOS.md), not the estimator. "
            )
        else:
            txt += "The estimator loses against the bound: "
        txt += (
            "The truth-only reference-field error (50 nT bias + Gauss-Markov drift, MODEL.md "
            "10) is in no filter state; the shipped configuration covers it with a 300 nT TAM "
            "noise and a 5 nT/sqrt(s) TAM-bias walk. Without it (matched-model Monte Carlo, "
            f"190 nT) the mean {which} error is {me:.2f} deg."
        )
        if name == "imef":
            ws = mc_sensor.get("imef", {}).get("worst_states", [])[:3]
            txt += (
                " On IMEF the gyro scale factors lg_y, lg_z are pulled many sigma off while "
                "the per-sample transverse gyro noise (0.3 deg/sqrt(s) at 200 Hz: 4 deg/s per "
                "sample) exceeds the 2 deg/s coning before 240 s: the filter's regressor "
                "Gamma_g(w~) is the noisy measured rate (MODEL.md 11, an errors-in-variables "
                "effect)."
            )
            if ws:
                txt += (
                    " Filter states farthest off with the physical gyro (field error off): "
                    + ", ".join(f"{w['state']} (rms e/sigma {w['median_rms_z']:.1f})" for w in ws)
                    + "."
                )
        return txt

    for r in rows:
        if not r.worse:
            continue
        if r.key in ("rich_filter_mean", "rich_below1"):
            if "rich_filter" in said:
                continue
            said.add("rich_filter")
            n_sun = _agg(_vals(_by(data, "rich"), "n_sun"), "{:.0f}")
            out.append(
                accuracy_reason("rich", "filter", f"mean error {r.ours} vs {r.paper}")
                + f" On our rich flight the roll only oscillates (1000 deg/s at 4 Hz), so the "
                f"sun crosses the sensor plane rarely ({n_sun} readings), and the attitude about "
                "the field line is fixed by those readings alone."
            )
        elif r.key in ("imef_smoother", "caper_smoother"):
            name = r.key.split("_")[0]
            said.add(f"{name}_smoother")
            out.append(accuracy_reason(name, "smoother", f"mean / peak {r.ours} vs {r.paper}"))
        elif r.key == "imef_29_vs_6":
            out.append(accuracy_reason("imef", "filter", f"29-state {r.ours} vs {r.paper}"))
        elif r.key == "accuracy":
            parts = []
            for n in SCENARIOS:
                fl = _by(data, n)
                if fl:
                    a, b, q = bound_ratio(n, "smoother")
                    parts.append(f"{n} 3 x rms {3 * a:.2f} deg vs 3 x bound {3 * b:.2f} deg")
            out.append(
                f"**3-sigma accuracy ({r.ours} vs {r.paper}).** "
                + "; ".join(parts)
                + ". Where the bound itself exceeds 1 deg, no estimator reaches the paper's "
                "figure on that flight with these sensors; the reasons per flight are above."
            )
            for n in SCENARIOS:
                if _by(data, n) and f"{n}_smoother" not in said:
                    said.add(f"{n}_smoother")
                    out.append(accuracy_reason(n, "smoother", "smoother 3-sigma accuracy"))
        elif r.key.startswith("nees_"):
            n = r.key[5:]
            d = mc[n]
            f = d["filter"]
            sm = d["smoother"] or {}
            extra = _fixed_calibration_sentence(f, sm)
            extra += final_step_sentence(d.get("final_step"))
            dp = data.get("monte_carlo_prior", {}).get(n)
            if dp:
                sp = dp.get("smoother") or {}
                a_sm = (dp.get("attitude_smoother") or {}).get("fraction_within", float("nan"))
                extra += (
                    " With each run's calibration drawn from the filter's prior (the textbook "
                    f"form, table below): filter {dp['filter']['mean_of_mean_nees']:.1f}, "
                    f"{100 * dp['filter']['fraction_within']:.0f} % inside; smoother "
                    f"{sp.get('mean_of_mean_nees', float('nan')):.1f}, "
                    f"{100 * sp.get('fraction_within', float('nan')):.0f} % inside; attitude "
                    f"block {100 * dp['attitude_filter']['fraction_within']:.0f} % / "
                    f"{100 * a_sm:.0f} %."
                ) + final_step_sentence(dp.get("final_step"))
            out.append(
                f"**Monte Carlo NEES, {n} ({r.ours} of the steps inside; >= 90 % wanted).** "
                f"Mean NEES filter {f['mean_of_mean_nees']:.1f}, smoother "
                f"{sm.get('mean_of_mean_nees', float('nan')):.1f}; expected {f['n_dof']}, "
                f"bounds [{f['lower']:.1f}, {f['upper']:.1f}]. Filter states farthest off "
                f"(median over runs of the rms normalised error): {worst(n) or 'n/a'}.{extra}"
            )
        elif r.key == "imef_whiteness":
            out.append(
                f"**IMEF whiteness ({r.ours}).** The 200 Hz TAM innovations carry the "
                "reference-field error (slowly varying in ECI, spinning with the rocket in body "
                "axes) and the calibration errors still being learned, so consecutive "
                "innovations are correlated and the test detects it. The paper passed it only "
                "after adding pseudo-noise."
            )
    return out


def more_flights_section(data: dict[str, Any]) -> list[str]:
    """The "accuracy on more flights" section (lines, ending with a blank one) from
    ``data["more_flights"]`` (:func:`accuracy_flight` dicts); empty when there are none.

    Per scenario: the seeds, the smoother target (:data:`SMOOTHER_TARGET_DEG`), the filter
    and smoother mean error (mean, range), the worst flight, the flights above the target
    (named by seed, with their two bounds), whether the smoother beat the filter on every
    flight, and the mean truth-linearised bounds: the 29-state one (``bound_deg``) and the
    one with the field bias as unknown states (``bound_field_bias_deg``,
    :func:`rocket_ads.analysis.baselines.field_bias_bound`); "n/a" where a flight lacks them.
    """
    more = data.get("more_flights") or []
    if not more:
        return []
    seeds = sorted({int(f["seed"]) for f in more})
    contiguous = seeds == list(range(seeds[0], seeds[-1] + 1))
    seeds_txt = f"{seeds[0]}-{seeds[-1]}" if contiguous and len(seeds) > 1 else str(seeds)
    L = ["## Accuracy on more flights", ""]
    L.append(
        f"The shipped truth model and configuration on seeds {seeds_txt} (flights not in the "
        "repository; filter and smoother only): mean total attitude error from first sun + 5 s, "
        "deg, against the smoother targets of the postflight solution. A flight above its "
        "target points first at the truth-only reference-field error (50 nT ECI bias + drift, "
        "MODEL.md 10), which no filter state models, and at its sun geometry (fewer sun "
        "readings). The bounds are rms total angles, sqrt(mean trace P_att) over the same "
        "window, of the smoother covariance linearised about the true trajectory with the "
        "sensors' true noise: with the 29 states (a perfect reference field, what the targets "
        "were set against) and with the field error's ECI bias added as three unknown "
        f"constants of prior sigma {FIELD_BIAS_SIGMA_NT:g} nT (what an estimator that also "
        "estimated that bias could reach; its drift only adds to it). A mean error is about "
        "0.9 times the rms of the same errors."
    )
    L.append("")
    L.append(
        "| scenario | flights | smoother target | filter mean | smoother mean | worst "
        "smoother | above the target (bounds: 29 states / field bias unknown) | smoother "
        "below the filter | bound, 29 states | bound, field bias unknown |"
    )
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    names = [n for n in SCENARIOS if any(f["scenario"] == n for f in more)]
    names += sorted({f["scenario"] for f in more} - set(names))
    for n in names:
        fl = [f for f in more if f["scenario"] == n]
        fm = [float(f["filter_mean_deg"]) for f in fl]
        sm = [float(f["smoother_mean_deg"]) for f in fl]
        target = SMOOTHER_TARGET_DEG.get(n)
        worst = fl[int(np.argmax(sm))]
        above = [f for f in fl if target is not None and f["smoother_mean_deg"] > target]
        above_txt = (
            "n/a"
            if target is None
            else "none"
            if not above
            else f"{len(above)} of {len(fl)}: "
            + ", ".join(
                f"seed {f['seed']} {f['smoother_mean_deg']:.3f} "
                f"({_num(f.get('bound_deg'))} / {_num(f.get('bound_field_bias_deg'))})"
                for f in above
            )
        )
        beat = sum(1 for a, b in zip(fm, sm) if b < a)
        b29 = [float(f.get("bound_deg", np.nan)) for f in fl]
        bfb = [float(f.get("bound_field_bias_deg", np.nan)) for f in fl]
        L.append(
            f"| {n} | {len(fl)} | {'-' if target is None else f'<= {target:g}'} | "
            f"{_agg(fm, '{:.3f}')} | {_agg(sm, '{:.3f}')} | "
            f"{worst['smoother_mean_deg']:.3f} (seed {worst['seed']}, {worst['n_sun']} sun "
            f"readings) | {above_txt} | "
            f"{'every flight' if beat == len(fl) else f'{beat} of {len(fl)}'} | "
            f"{_agg(b29, '{:.3f}')} | {_agg(bfb, '{:.3f}')} |"
        )
    L.append("")
    return L


def final_step_sentence(fs: dict[str, Any] | None) -> str:
    """Where a Monte Carlo's excess NEES lies, from ``MonteCarloResult.final_step()``.

    The filter's last-step NEES with its own covariance ``X`` and with the truth-linearised
    covariance ``Y`` (``n`` dof): ``X - Y`` is the part of the excess due to the covariance
    (information the filter's moving linearisation adds, or lacks when negative) and
    ``Y - n`` the part due to the estimate itself (said as such when ``X - Y`` is at most a
    tenth of the excess, negative included).  Empty when the figures are missing.
    """
    if not fs:
        return ""
    x, y, n = fs["nees_filter"], fs["nees_truth_linearised"], fs["n_dof"]
    lo, hi = fs["bounds"]
    head = (
        f" At the filter's last step the mean NEES is {x:.1f} with its own covariance and "
        f"{y:.1f} with the covariance of its linearised system rebuilt on the true trajectory "
        f"(exact Jacobians; bounds [{lo:.1f}, {hi:.1f}])"
    )
    if lo <= x <= hi and lo <= y <= hi:
        return head + ": both inside."
    if x > hi:
        if x - y <= 0.1 * (x - n):
            return head + (
                ": the filter's covariance is about the one exact Jacobians give, so the "
                f"excess {x - n:.1f} over {n} is in the estimate (an error larger than that "
                "covariance allows)."
            )
        return head + (
            f": of the excess {x - n:.1f} over {n}, {x - y:.1f} is the covariance and "
            f"{y - n:.1f} the estimate (an error larger than that covariance allows)."
        )
    return head + "."


def _fmt_t(d: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in d.items())


def _verdict(ok: bool, f: dict[str, Any]) -> str:
    """``pass``, or ``FAIL`` with ``below the band`` when the filter's mean NEES is under it."""
    if ok:
        return "pass"
    return "FAIL, filter below the band (conservative)" if f["mean_of_mean_nees"] < f[
        "lower"] else "FAIL"  # fmt: skip


def _fixed_calibration_sentence(f: dict[str, Any], sm: dict[str, Any]) -> str:
    """What a fixed-calibration Monte Carlo's filter / smoother shares say (from the data)."""
    fm, lo, hi = f["mean_of_mean_nees"], f["lower"], f["upper"]
    if f["fraction_within"] >= 0.9 and sm.get("fraction_within", 0.0) >= 0.9:
        return ""
    if fm < lo or (f["fraction_within"] < 0.9 and fm < 0.5 * (lo + hi)):
        return (
            " The filter's NEES is below the band for much of the flight (conservative): the "
            "fixed calibration (MODEL.md 10) lies well inside the prior on the weakly observed "
            "states, and the start is better than its 10 deg prior, so those states look "
            "better known than the filter says until the data have taken over"
            + ("; the smoother, which has the whole flight, is inside." if sm.get(
                "fraction_within", 0.0) >= 0.9 else ".")
        )  # fmt: skip
    return (
        " The NEES is above the band: the estimate's error exceeds its covariance "
        "(analysis/montecarlo.py lists what was measured about it)."
    )


def _mc_compare_row(name: str, d: dict[str, Any]) -> str:
    """Table row start of a comparison Monte Carlo: runs, NEES and shares, attitude block,
    the states farthest off (ends with ``|``)."""
    f, s = d["filter"], d["smoother"]
    af, as_ = d["attitude_filter"], d["attitude_smoother"]
    ws = ", ".join(f"{w['state']} {w['median_rms_z']:.1f}" for w in d.get("worst_states", [])[:3])
    return (
        f"| {name} | {d['n_runs']} | {f['mean_of_mean_nees']:.1f}, "
        f"{100 * f['fraction_within']:.0f} % | "
        + (f"{s['mean_of_mean_nees']:.1f}, {100 * s['fraction_within']:.0f} % | " if s
           else "n/a | ")
        + f"{100 * af['fraction_within']:.0f} % / "
        + (f"{100 * as_['fraction_within']:.0f} %" if as_ else "n/a")
        + f" | {_final_cell(d)} | {ws} |"
    )  # fmt: skip


def _final_cell(d: dict[str, Any]) -> str:
    """``own / truth-linearised`` last-step NEES of a Monte Carlo summary (``n/a`` if absent)."""
    fs = d.get("final_step")
    if not fs:
        return "n/a"
    return f"{fs['nees_filter']:.1f} / {fs['nees_truth_linearised']:.1f}"


def render_report(data: dict[str, Any], figures: dict[str, Path], out: Path) -> str:
    """``REPORT.md`` text from :func:`run_report` data and the written figures."""
    from rocket_ads.analysis.figures import FIGURES

    rows = paper_rows(data)
    plan = data["plan"]
    L: list[str] = []
    L.append("# rocket_ads accuracy report against the paper")
    L.append("")
    L.append(
        f"Generated {data['created_utc']} UTC by `{data['command']}`"
        + (f" at commit `{data['commit']}`" if data.get("commit") else "")
        + f"; {'quick (CI) form' if plan['quick'] else 'full form'}. Every number below comes "
        "from a run in this invocation (details in `report.json`)."
    )
    L.append("")
    L.append(
        f"* Scenarios {', '.join(plan['scenarios'])}; accuracy seeds {plan['seeds']} on the "
        "shipped truth model and the shipped filter configuration (`config/estimator.yaml`, "
        "`s_v` from the scenario's gyro)."
    )
    if plan["overrides"]:
        L.append(f"* Scenario overrides: {json.dumps(plan['overrides'])}.")
    L.append(
        f"* Monte Carlo: {plan['mc_runs']} runs per scenario (seeds {plan['mc_seeds'][0]}-"
        f"{plan['mc_seeds'][-1]}) on the matched model (below)."
    )
    L.append(
        "* Error statistics from first sun + 5 s to the end, on the gyro steps; total attitude "
        "error `2 asin(|vec(q_true (x) q_est^-1)|)`; 3 sigma accuracy = 3 x rms error."
    )
    L.append("")
    L.append("## The paper's results beside ours")
    L.append("")
    L.append(render_table(rows))
    L.append("")
    L.append(
        "Our flights are synthetic (SCENARIOS.md): a number is a target for the same kind of "
        "flight, not an identical experiment. The raw Gramian condition number depends on the "
        "units of states and measurements (ours: rad, rad/s, nT, px; the paper's are not "
        "stated), so only the rank and the unit-free prior-normalised form are meaningful here."
    )
    L.append("")
    L.append("## Where we are worse than the paper, and why")
    L.append("")
    reasons = _reasons(data, rows)
    if reasons:
        L.extend(f"* {x}" for x in reasons)
    else:
        L.append("* Nowhere in this run.")
    L.append("")
    L.append("## Per-flight results")
    L.append("")
    L.append(
        "| scenario | seed | sun readings | filter mean / peak / rms | smoother mean / peak / "
        "rms | 6-state mean | gyro-only mean | bound rms (filter / smoother) | "
        "NIS TAM / DSS | reinit |"
    )
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for f in data["flights"]:
        fi, sm, b = f["filter"], f["smoother"], f["bound"]
        nt, nd = f["nis"]["tam"], f["nis"]["dss"]

        def nis_txt(x: dict[str, Any] | None) -> str:
            if not x:
                return "n/a"
            return f"{x['statistic']:.2f} {'in' if x['inside'] else 'out'}"

        L.append(
            f"| {f['scenario']} | {f['seed']} | {f['n_sun']} | "
            f"{fi['mean']:.2f} / {fi['peak']:.2f} / {fi['rms']:.2f} | "
            f"{sm['mean']:.2f} / {sm['peak']:.2f} / {sm['rms']:.2f} | "
            f"{f['six_state']['mean']:.2f} | {f['gyro_only']['mean']:.1f} | "
            f"{b['rms_filtered']:.3f} / {b['rms_smoothed']:.3f} | "
            f"{nis_txt(nt)} / {nis_txt(nd)} | {f['n_reinit']} |"
        )
    L.append("")
    L.append(
        "Errors in deg. The gyro-only baseline propagates the filter's initial estimate through "
        "the gyros with the nominal (zero) calibration: its error grows with the uncorrected "
        "1 deg/s bias. The 6-state filter estimates attitude and gyro bias only. The bound is "
        "the fixed-interval smoother covariance of the system linearised about the true "
        "trajectory with the sensors' true noise (190 nT, 1.5 px) and the filter's prior: "
        "no unbiased estimator with these sensors does better on average (Cramer-Rao for the "
        "linear-Gaussian model). Time-averaged NIS bounds are the chi-square 95 % interval of "
        "the mean over the whole flight."
    )
    L.append("")
    L.extend(more_flights_section(data))
    L.append("## Consistency: Monte Carlo NEES on the matched model")
    L.append("")
    L.append(
        "NEES needs the filter's model to be the truth model. The truth model has an IGRF "
        "error (50 nT bias + Gauss-Markov drift) that the filter does not model; the shipped "
        "configuration covers it by inflating the TAM noise from the sensor's 190 nT to "
        "300 nT and giving the TAM bias a 5 nT/sqrt(s) random walk (MODEL.md 11), which makes "
        "the filter deliberately conservative on a flight without that error. The Monte Carlo "
        "therefore switches the field error off (`field_error.enabled: false`). "
        "Runs are aligned by gyro stamp (all seeds share them); the run-averaged NEES at each "
        "step is tested against `chi2.ppf([0.025, 0.975], R n) / R`. The matched model also "
        "puts the gyro noise into the truth rate instead of the reading "
        "(`gyro.noise_form: process`): the filter's model (MODEL.md 3) treats the measured rate "
        "as a known input and its noise as independent of it, which a physical gyro violates "
        "(the noise is in `Gamma_g(w~)` as well: errors in variables). The filter is the "
        "shipped one otherwise (two-pass start, relinearised rows, sun-plane "
        "pseudo-measurement, gates), with `s_tam = 190` nT and no TAM random walks "
        "(`s_b = 0`, `s_m = 1e-8`), the allowances of the shipped configuration for the "
        "field error."
    )
    L.append("")
    L.append(
        "| scenario | runs | steps | filter: mean NEES, inside | smoother: mean NEES, inside | "
        "attitude block filter / smoother inside | last step: own / truth-linearised P | "
        "NIS inside (runs) TAM / DSS | verdict |"
    )
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, d in data["monte_carlo"].items():
        f, s = d["filter"], d["smoother"]
        af, as_ = d["attitude_filter"], d["attitude_smoother"]
        ok = f["inside"] and s is not None and s["inside"]
        L.append(
            f"| {name} | {d['n_runs']} | {d['n_steps']} | {f['mean_of_mean_nees']:.1f} "
            f"(n = {f['n_dof']}, [{f['lower']:.1f}, {f['upper']:.1f}]), "
            f"{100 * f['fraction_within']:.0f} % | "
            + (
                f"{s['mean_of_mean_nees']:.1f}, {100 * s['fraction_within']:.0f} % | "
                if s
                else "n/a | "
            )
            + f"{100 * af['fraction_within']:.0f} % / "
            + (f"{100 * as_['fraction_within']:.0f} %" if as_ else "n/a")
            + f" | {_final_cell(d)}"
            + f" | {100 * d['nis_tam_inside_fraction']:.0f} % / "
            f"{100 * d['nis_dss_inside_fraction']:.0f} % | "
            f"{_verdict(ok, f)} (>= 90 % of steps) |"
        )
    L.append("")
    L.append(
        "*Last step*: the filter's mean NEES at its final step with its own covariance, and "
        "the same errors against the covariance of its linearised system rebuilt on the true "
        "trajectory (true attitude, rate and calibration; the same prior and noise: "
        "`baselines.final_covariance_bound`), the covariance a filter with exact Jacobians "
        "would carry. The difference is the part of an excess due to the covariance; what "
        "remains above n is due to the estimate (its error is larger than that covariance "
        "allows)."
    )
    mp = data.get("monte_carlo_prior", {})
    if mp:
        zs = [np.abs(np.asarray(d.get("fixed_calibration_z", []))) for d in mp.values()]
        zs = [z for z in zs if z.size]
        where = (
            f"the fixed values lie {min(z.min() for z in zs):.1f}-"
            f"{max(z.max() for z in zs):.1f} sigma from `cal0` (sum of squares "
            f"{' / '.join(sorted({f'{float(np.sum(z**2)):.1f}' for z in zs}))} against "
            f"{zs[0].size} expected), so with them"
            if zs
            else "with the fixed values"
        )
        L.append("")
        L.append(
            "The same matched model with each run's truth calibration drawn from the filter's "
            "prior, `N(cal0, P0)` (its own random stream per seed; "
            "`montecarlo.prior_calibration`), instead of the fixed MODEL.md 10 values. This is "
            "the textbook form of the test, which assumes the truth is a draw from the "
            f"filter's prior: {where} the weakly observed states "
            "look better known than the filter says and the NEES sits low where they dominate. "
            "It is also the test of a flight whose sensors are as far off as the prior allows:"
        )
        L.append("")
        L.append(
            "| scenario | runs | filter: mean NEES, inside | smoother: mean NEES, inside | "
            "attitude block filter / smoother inside | last step: own / truth-linearised P | "
            "filter states farthest off | smoother mean error | verdict |"
        )
        L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for name, d in mp.items():
            s = d["smoother"]
            ok = d["filter"]["inside"] and s is not None and s["inside"]
            err = d.get("mean_error_smoother_deg")
            L.append(
                _mc_compare_row(name, d)
                + (f" {err:.2f} deg |" if err is not None else " n/a |")
                + f" {_verdict(ok, d['filter'])} (>= 90 % of steps) |"
            )
    ms = data.get("monte_carlo_sensor_noise", {})
    if ms:
        L.append("")
        L.append(
            "The same runs with only the field error off (the physical gyro: noise in the "
            "reading), for comparison. The errors in variables are the filter's excess here; "
            "the option `gyro_regressor: smoothed` (a regressor from the first pass's "
            "smoothed attitude, `rocket_ads/estimation/pilot.py`) removes most of it, "
            "measured side by side in `benchmarks/gyro_regressor.py`:"
        )
        L.append("")
        L.append(
            "| scenario | runs | filter: mean NEES, inside | smoother: mean NEES, inside | "
            "attitude block filter / smoother inside | last step: own / truth-linearised P | "
            "filter states farthest off |"
        )
        L.append("| --- | --- | --- | --- | --- | --- | --- |")
        for name, d in ms.items():
            L.append(_mc_compare_row(name, d))
    L.append("")
    L.append("## Observability Gramian (P-48), whole flight from the start, first seed")
    L.append("")
    L.append(
        "| scenario | rows | rank raw / unit-free | condition raw | condition prior-normalised "
        "| weakest prior-normalised directions (largest components) |"
    )
    L.append("| --- | --- | --- | --- | --- | --- |")
    for name in SCENARIOS:
        fl = _by(data, name)
        if not fl:
            continue
        g = fl[0]["gramian"]
        weak = g["normalised"]["weakest"] if g.get("normalised") else []
        wtxt = "; ".join(
            f"{w['singular_value']:.2g}: "
            + ", ".join(f"{c[0]} {c[1]:+.2f}" for c in w["components"][:3])
            for w in weak[:3]
        )
        L.append(
            f"| {name} | {g['n_rows']} | {g['rank']} / {g['rank_equilibrated']} | "
            f"{_e(g['condition'])} | {_e(g['condition_normalised'])} | {wtxt} |"
        )
    L.append("")
    L.append(
        "The prior-normalised form `P0^1/2 (sum Phi^T H^T R^-1 H Phi) P0^1/2` is unit free: an "
        "eigenvalue `lambda` in a direction means the data shrink the prior variance there by "
        "`1 / (1 + lambda)`; directions with `lambda << 1` are the ones the flight does not "
        "calibrate."
    )
    L.append("")
    L.append("## Figures")
    L.append("")
    for num, (stem, scen) in sorted(FIGURES.items()):
        if stem in figures:
            L.append(f"**Fig. {num}** ({scen}, seed {plan['seeds'][0]}):")
            L.append("")
            L.append(f"![Fig. {num}]({figures[stem].relative_to(out).as_posix()})")
            L.append("")
    for stem, p in figures.items():
        if stem.startswith("nees_"):
            name, prior = stem[5:].removesuffix("_prior"), stem.endswith("_prior")
            how = "matched model, calibration drawn from the prior" if prior else "matched model"
            L.append(f"**Monte Carlo NEES, {name}** ({how}):")
            L.append("")
            L.append(f"![{stem}]({p.relative_to(out).as_posix()})")
            L.append("")
    L.append("## Run times")
    L.append("")
    L.append(
        f"Whole report {data['wall_s']:.1f} s wall on {data['backend']} "
        f"({data['cpu_s']:.0f} s summed over the runs)."
    )
    L.append("")
    L.append("| run | seconds |")
    L.append("| --- | --- |")
    for f in data["flights"]:
        L.append(f"| {f['scenario']} seed {f['seed']}: {_fmt_t(f['timings_s'])} | "
                 f"{f['elapsed_s']:.1f} |")  # fmt: skip
    for name, d in data["monte_carlo"].items():
        L.append(f"| {name} Monte Carlo, {d['n_runs']} runs (sum) | {d['cpu_s']:.1f} |")
    L.append("")
    return "\n".join(L)


# ============================================================================ output


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_report(data: dict[str, Any], out: Path) -> dict[str, Path]:
    """Figures, ``REPORT.md`` and ``report.json`` into ``out``; returns the written paths."""
    from rocket_ads.analysis.figures import write_paper_figures

    out.mkdir(parents=True, exist_ok=True)
    series = {}
    for f in data["flights"]:
        if "series" in f and f["scenario"] not in series:
            series[f["scenario"]] = f["series"]
    nees = {name: _nees_series(mc) for name, mc in data.get("_mc", {}).items()}
    prior = {name: _nees_series(mc) for name, mc in data.get("_mc_prior", {}).items()}
    figs = write_paper_figures(series, nees, out / "figures", prior)
    text = render_report(data, figs, out)
    _write_atomic(out / "REPORT.md", text)
    slim = dict(data)
    slim["flights"] = [{k: v for k, v in f.items() if k != "series"} for f in data["flights"]]
    slim["table"] = [r.__dict__ for r in paper_rows(data)]
    _write_atomic(out / "report.json", json.dumps(_jsonable(slim), indent=1))
    return {"report": out / "REPORT.md", "json": out / "report.json", **figs}


def update_readme(path: Path, table: str) -> None:
    """Replace the block between :data:`MARK_START` and :data:`MARK_END` of ``path``.

    Only the text between the two markers changes (the markers stay).

    Raises:
        ReportError: the file or a marker is missing, or the markers are out of order.
    """
    if not path.exists():
        raise ReportError(f"{path} not found: cannot copy the report table into the README")
    text = path.read_text()
    i, j = text.find(MARK_START), text.find(MARK_END)
    if i < 0 or j < 0 or j < i:
        raise ReportError(
            f"{path}: the markers {MARK_START} and {MARK_END} are missing (or out of order); "
            "add them where the report table should go and run again"
        )
    new = text[: i + len(MARK_START)] + "\n" + table.strip() + "\n" + text[j:]
    _write_atomic(path, new)


def _readme_path() -> Path:
    cwd = Path.cwd() / "README.md"
    if cwd.exists():
        return cwd
    return Path(__file__).resolve().parents[2] / "README.md"


def readme_table(data: dict[str, Any]) -> str:
    """The README block: the comparison table and where it came from."""
    plan = data["plan"]
    head = (
        f"_From `rocket-ads report` ({'quick' if plan['quick'] else 'full'} form, "
        f"{data['created_utc']} UTC"
        + (f", commit `{data['commit']}`" if data.get("commit") else "")
        + f"; seeds {plan['seeds']}, {plan['mc_runs']} Monte Carlo runs per scenario). "
        "Details and figures: the report's REPORT.md._"
    )
    return head + "\n\n" + render_table(paper_rows(data))


def run_report_command(args: argparse.Namespace) -> int:
    """Entry point of ``rocket-ads report`` (see the module docstring); returns the exit code."""
    out = Path(args.out)

    def progress(msg: str) -> None:
        print(f"rocket-ads report: {msg}", file=sys.stderr, flush=True)

    try:
        plan = ReportPlan.from_args(args)
        progress(
            f"{'quick' if plan.quick else 'full'} form: {len(plan.scenarios)} scenarios x "
            f"{len(plan.seeds)} seeds, {plan.mc_runs} Monte Carlo runs each"
        )
        data = run_report(plan, args.workers, args.scheduler, progress)
        paths = write_report(data, out)
    except (ReportError, MonteCarloError) as exc:
        print(f"rocket-ads report: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {paths['report']} ({data['wall_s']:.0f} s)")
    print(render_table(paper_rows(data)))
    if getattr(args, "update_readme", False):
        readme = _readme_path()
        try:
            update_readme(readme, readme_table(data))
        except ReportError as exc:
            print(f"rocket-ads report: error: {exc}", file=sys.stderr)
            return 1
        print(f"updated the report table in {readme}")
    return 0
