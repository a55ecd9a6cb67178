"""Filter accuracy and speed on the standard scenarios (issue 4 targets).

Prints, per scenario and seed, the mean total attitude error (``attitude.error_angle``) of the
29-state MEKF from first sun + 5 s, the 6-state baseline's (IMEF by default), the calibration
errors in units of their final 1-sigma, the NIS means and the filter's steps/s.  The filter
runs as configured (``estimation.pilot.filter_flight``: with the shipped
``config/estimator.yaml``, the default ``--params``, that is the two-pass start; the steps/s
then count both passes' wall time against the second pass's steps).

Usage::

    .venv/bin/python benchmarks/filter_accuracy.py [--scenarios imef rich caper]
        [--seeds 1 2 3] [--no-six] [--cache DIR] [--params config/estimator.yaml]
        [--single-pass]

Targets (seeds 1-3): imef <= 1.4 deg, rich <= 1.0 deg, caper <= 0.55 deg; the 6-state
baseline >= 2x worse on imef; calibration within 3 sigma on imef for most parameters.
"""

from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rocket_ads.attitude import error_angle
from rocket_ads.estimation import mekf
from rocket_ads.estimation.coordinates import to_model
from rocket_ads.estimation.pilot import filter_flight
from rocket_ads.estimation.state import CAL_NAMES
from rocket_ads.flight import FlightData
from rocket_ads.simulation.scenario import load_scenario
from rocket_ads.simulation.simulator import simulate

TARGETS = {"imef": 1.4, "rich": 1.0, "caper": 0.55}


def _flight(name: str, seed: int, cache: Path | None) -> FlightData:
    if cache is not None:
        f = cache / f"{name}_{seed}.pkl"
        if f.exists():
            with f.open("rb") as fh:
                return pickle.load(fh)  # noqa: S301 - our own cache
    fl = simulate(load_scenario(name), seed=seed)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        with (cache / f"{name}_{seed}.pkl").open("wb") as fh:
            pickle.dump(fl, fh)
    return fl


def _config(base: dict[str, Any], name: str, six: bool) -> mekf.FilterConfig:
    params = dict(base)
    sc = load_scenario(name)
    # the gyro noise is the one preflight knowledge that differs between the scenarios
    params["s_v"] = list(np.radians(np.asarray(sc.gyro.noise_deg_rt_s, dtype=float)))
    if six:
        params["mode"] = "six_state"
    return mekf.FilterConfig.from_params(params)


def evaluate(fl: FlightData, cfg: mekf.FilterConfig) -> dict[str, Any]:
    """Run the filter on a simulated flight and compare with its truth."""
    inp = mekf.prepare_inputs(fl)
    t0 = time.perf_counter()
    res, _ = filter_flight(inp, cfg)
    el = time.perf_counter() - t0
    tr = fl.truth
    assert tr is not None
    idx = np.clip(np.searchsorted(tr.t_ns, res.t_ns), 0, tr.t_ns.size - 1)
    at_truth = tr.t_ns[idx] == res.t_ns
    err = np.degrees(error_angle(tr.q[idx], res.q_plus))
    first_sun = int(np.min(fl.sun_t_ns))
    m = at_truth & (res.t_ns >= first_sun + 5_000_000_000)
    # in MODEL.md's coordinates (the filter holds the TAM bias as c = Sm b)
    cal_end, P_end = to_model(res.cal_plus[-1], res.P_plus[-1])
    assert P_end is not None
    sig = np.sqrt(np.maximum(np.diagonal(P_end)[3:], 0.0))
    cal_err = cal_end - tr.calibration
    act = res.active[3:]
    ratio = np.where(act & (sig > 0), cal_err / np.where(sig > 0, sig, 1.0), 0.0)
    return {
        "mean": float(err[m].mean()),
        "max": float(err[m].max()),
        "steps": res.t_ns.size,
        "elapsed": el,
        "steps_per_s": res.t_ns.size / el,
        "ratio": ratio,
        "active": act,
        "n_reinit": res.n_reinit,
        "init_s": (res.init_t_ns - first_sun) * 1e-9,
        "tam_nis": float(np.nanmean(res.tam_nis[res.tam_used])),
        "dss_nis": float(np.nanmean(res.dss_nis[res.dss_used])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["imef", "rich", "caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--no-six", action="store_true", help="skip the 6-state baseline")
    ap.add_argument("--six-all", action="store_true", help="6-state on every scenario")
    ap.add_argument("--cache", type=Path, default=None, help="cache simulated flights here")
    ap.add_argument(
        "--params",
        type=Path,
        default=Path(__file__).resolve().parents[1] / "config" / "estimator.yaml",
        help="estimator params file (default: the shipped config/estimator.yaml)",
    )
    ap.add_argument(
        "--single-pass", action="store_true", help="no two-pass start (pilot_window_s = 0)"
    )
    ap.add_argument("--verbose", action="store_true", help="print every calibration ratio")
    args = ap.parse_args()
    base: dict[str, Any] = {}
    if args.params is not None:
        doc = yaml.safe_load(args.params.read_text())
        base = dict(doc["estimator"]["ros__parameters"])
    if args.single_pass:
        base["pilot_window_s"] = 0.0

    # JIT warm-up on a short flight (not timed)
    warm = simulate(load_scenario("imef", {"duration_s": 8.0, "dss.sun_from_s": 0.0}), seed=1)
    mekf.run_filter(mekf.prepare_inputs(warm), _config(base, "imef", False))

    head = ["scenario", "seed", "filter", "6-state", "ratio", "in3sig", "reinit", "NIS tam"]
    print(" ".join(f"{h:>8s}" for h in head) + "  NIS dss   steps/s")
    for name in args.scenarios:
        means: list[float] = []
        sixes: list[float] = []
        for seed in args.seeds:
            fl = _flight(name, seed, args.cache)
            r = evaluate(fl, _config(base, name, False))
            means.append(r["mean"])
            six_txt = "-"
            ratio_txt = "-"
            if (name == "imef" and not args.no_six) or args.six_all:
                r6 = evaluate(fl, _config(base, name, True))
                sixes.append(r6["mean"])
                six_txt = f"{r6['mean']:.3f}"
                ratio_txt = f"{r6['mean'] / r['mean']:.2f}"
            within = int(np.sum(np.abs(r["ratio"][r["active"]]) <= 3.0))
            print(
                f"{name:8s} {seed:4d} {r['mean']:8.3f} {six_txt:>8s} {ratio_txt:>6s} "
                f"{within:3d}/{int(r['active'].sum()):<3d} {r['n_reinit']:6d} "
                f"{r['tam_nis']:8.2f} {r['dss_nis']:8.2f} {r['steps_per_s']:9.0f}"
            )
            if args.verbose or within < int(r["active"].sum()):
                bad = [
                    f"{n}={v:+.1f}"
                    for n, v, a in zip(CAL_NAMES, r["ratio"], r["active"])
                    if a and (args.verbose or abs(v) > 3.0)
                ]
                print("         calibration error / sigma: " + " ".join(bad))
        line = f"{name:8s} mean {np.mean(means):.3f} deg (target <= {TARGETS.get(name, np.nan)})"
        if sixes:
            line += f"; 6-state {np.mean(sixes):.3f} deg ({np.mean(sixes) / np.mean(means):.2f}x)"
        print(line)


if __name__ == "__main__":
    main()
