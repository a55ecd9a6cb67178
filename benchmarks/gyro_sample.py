"""What a gyro reading stands for: held rate (the paper) or instantaneous rate (a real rocket).

The filter propagates with one rate per gyro interval (MODEL.md 1, P-37).  The paper, and the
standard simulated flights, hold each reading over the interval that starts at its stamp
(``truth.substeps: 1``).  A real rocket's gyro samples a continuous rate: the reading is the
body rate *at* its stamp.  Holding it then lags the motion by half a sample; on a spinner
that is a roll offset of half a sample's rotation, which the TAM and DSS misalignment states
absorb -- the innovations look as good as ever.  ``FilterConfig.gyro_sample: instantaneous``
holds the two-sample rate of ``rocket_ads.sensors.gyro.interval_rates`` instead.

A delta-angle IMU reads the mean rate over the interval that ends at the stamp
(``gyro_sample: mean``).

This script flies each scenario and seed three times -- the standard truth
(``truth.substeps 1``), a truth propagated in ``--substeps`` sub-steps per gyro interval
(close to continuous motion) read at the stamps, and the same read as interval means
(``gyro.sampling: mean``) -- through the shipped postflight filter and smoother
(``pilot.filter_flight``, ``config/estimator.yaml``) with each ``gyro_sample``, and prints per
run the smoother and filter mean total attitude error from first sun + 5 s and the TAM mean
NIS (clipped at the gate, 100): the model that matches the readings wins by degrees while
the NIS barely moves.

    .venv/bin/python benchmarks/gyro_sample.py [--scenarios imef caper rich] [--seeds 1 2 3]
        [--substeps 50] [--workers 2]

Measured (2026-12-17, seeds 1-3, 2 cores, 164 s wall), smoother mean error [deg] with
``gyro_sample`` hold / instantaneous / mean ("fine": truth in 50 sub-steps):

    truth                 imef                 caper                 rich
    held (standard)       0.46 / 2.98 / 5.78   0.28 / 6.08 / 12.06   0.46 / 1.90 / 10.1
    fine, rate at stamp   2.76 / 0.46 / 3.10   5.99 / 0.28 / 6.18    2.33 / 0.46 / 2.08
    fine, interval mean   5.65 / 2.83 / 0.45   12.1 / 6.10 / 0.28    66.0 / 2.41 / 0.46

The matching model reaches the standard flights' accuracy on every truth.  TAM mean NIS:
imef and caper 1.25-1.30 whichever model (nothing in the innovations tells them apart; the
choice has to come from what the IMU's stamps mean), rich 1.28 matched, 4-20 not.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads.analysis.montecarlo import Runner, shipped_config, truth_at_steps  # noqa: E402
from rocket_ads.analysis.report import SETTLE_NS  # noqa: E402
from rocket_ads.attitude import error_angle  # noqa: E402
from rocket_ads.estimation.mekf import prepare_inputs  # noqa: E402
from rocket_ads.estimation.pilot import filter_flight  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.simulation.scenario import load_scenario  # noqa: E402
from rocket_ads.simulation.simulator import simulate  # noqa: E402

MODES = ("hold", "instantaneous", "mean")
GATE = 100.0


def truths(substeps: int) -> dict[str, dict[str, Any]]:
    """The truth variants: label -> scenario overrides."""
    return {
        "held": {"truth.substeps": 1},
        f"fine {substeps}": {"truth.substeps": substeps},
        f"fine {substeps} mean": {"truth.substeps": substeps, "gyro.sampling": "mean"},
    }


def run(job: tuple[str, int, str, dict[str, Any], str]) -> dict[str, Any]:
    """One flight through the postflight filter and smoother (a worker job)."""
    name, seed, _, over, mode = job
    sc = load_scenario(name, over)
    fl = simulate(sc, seed=seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, shipped_config(sc, gyro_sample=mode))
    rows = np.flatnonzero(res.is_gyro)
    tg = res.t_ns[rows]
    settled = tg >= int(np.min(fl.sun_t_ns)) + SETTLE_NS
    tam_nis = float(np.mean(np.minimum(res.tam_nis, GATE)))
    sm = rts_smooth(res, in_place=True)
    q_true, _, _ = truth_at_steps(fl, tg)
    ef = np.degrees(error_angle(q_true, res.q_plus[rows]))[settled]
    es = np.degrees(error_angle(q_true, sm.q[rows]))[settled]
    return {"filter": float(ef.mean()), "smoother": float(es.mean()), "tam": tam_nis}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "caper", "rich"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--substeps", type=int, default=50, help="sub-steps of the fine truth")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    tv = truths(args.substeps)
    jobs = [
        (name, seed, label, over, mode)
        for name in args.scenarios
        for label, over in tv.items()
        for seed in args.seeds
        for mode in MODES
    ]
    with Runner(args.workers) as runner:
        out = runner.map(run, jobs, [f"{j[0]} seed {j[1]} {j[2]} {j[4]}" for j in jobs])
    got = {(j[0], j[1], j[2], j[4]): r for j, r in zip(jobs, out)}
    print("smoother mean total attitude error from first sun + 5 s [deg] (filter's in brackets)")
    print("and TAM mean NIS (clipped at 100), per gyro_sample")
    print(f"{'scenario':>8} {'truth':>14} {'seed':>4} " + "".join(f"{m:>26}" for m in MODES))
    for name in args.scenarios:
        for label in tv:
            cells: dict[str, list[float]] = {m: [] for m in MODES}
            for seed in args.seeds:
                line = f"{name:>8} {label:>14} {seed:4d} "
                for m in MODES:
                    r = got[(name, seed, label, m)]
                    cells[m].append(r["smoother"])
                    line += f"{r['smoother']:10.3f} ({r['filter']:6.3f}) {r['tam']:6.2f}"
                print(line)
            print(f"{name:>8} {label:>14} mean " + "".join(
                f"{np.mean(cells[m]):10.3f}{'':16}" for m in MODES))  # fmt: skip
    print(f"\n{len(jobs)} runs in {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
