"""What a gyro reading stands for: held rate (the paper) or instantaneous rate (a real rocket).

The filter propagates with one rate per gyro interval (MODEL.md 1, P-37).  The paper, and the
standard simulated flights, hold each reading over the interval that starts at its stamp
(``truth.substeps: 1``).  A real rocket's gyro samples a continuous rate: the reading is the
body rate *at* its stamp.  Holding it then lags the motion by half a sample; on a spinner
that is a roll offset of half a sample's rotation, which the TAM and DSS misalignment states
absorb -- the innovations look as good as ever.  ``FilterConfig.gyro_sample: instantaneous``
holds the two-sample rate of ``rocket_ads.sensors.gyro.interval_rates`` instead.

This script flies each scenario and seed twice -- the standard truth (``truth.substeps 1``)
and a truth propagated in ``--substeps`` sub-steps per gyro interval (close to continuous
motion; the gyro still reads the rate at its stamps) -- through the shipped postflight filter
and smoother (``pilot.filter_flight``, ``config/estimator.yaml``) with ``gyro_sample`` ``hold``
and ``instantaneous``, and prints per run the filter and smoother mean total attitude error
from first sun + 5 s and the TAM / DSS mean NIS (clipped at the gate, 100): the model that
matches the truth wins by degrees while the NIS barely moves.

    .venv/bin/python benchmarks/gyro_sample.py [--scenarios imef caper rich] [--seeds 1 2 3]
        [--substeps 50] [--workers 2]

Measured (2026-12-17, seeds 1-3, 2 cores, 69 s wall), smoother mean error [deg] and TAM mean
NIS, ``hold`` vs ``instantaneous``:

    truth          imef                  caper                 rich
    held (1)       0.455 vs 2.984        0.275 vs 6.075        0.462 vs 1.902
    fine (50)      2.758 vs 0.462        5.991 vs 0.282        2.331 vs 0.455
    TAM NIS        1.25 either way       1.25-1.27 either way  1.28 matched, 4.2-4.7 not

On imef and caper nothing in the innovations tells the two apart: the choice has to come
from what the IMU's stamps mean.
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

MODES = ("hold", "instantaneous")
GATE = 100.0


def run(job: tuple[str, int, int, str]) -> dict[str, Any]:
    """One flight through the postflight filter and smoother (a worker job)."""
    name, seed, substeps, mode = job
    sc = load_scenario(name, {"truth.substeps": substeps})
    fl = simulate(sc, seed=seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, shipped_config(sc, gyro_sample=mode))
    rows = np.flatnonzero(res.is_gyro)
    tg = res.t_ns[rows]
    settled = tg >= int(np.min(fl.sun_t_ns)) + SETTLE_NS
    tam_nis = float(np.mean(np.minimum(res.tam_nis, GATE)))
    dss_nis = float(np.mean(np.minimum(res.dss_nis, GATE)))
    sm = rts_smooth(res, in_place=True)
    q_true, _, _ = truth_at_steps(fl, tg)
    ef = np.degrees(error_angle(q_true, res.q_plus[rows]))[settled]
    es = np.degrees(error_angle(q_true, sm.q[rows]))[settled]
    return {"filter": float(ef.mean()), "smoother": float(es.mean()), "tam": tam_nis,
            "dss": dss_nis}  # fmt: skip


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "caper", "rich"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--substeps", type=int, default=50, help="sub-steps of the fine truth")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    jobs = [
        (name, seed, sub, mode)
        for name in args.scenarios
        for sub in (1, args.substeps)
        for seed in args.seeds
        for mode in MODES
    ]
    with Runner(args.workers) as runner:
        out = runner.map(run, jobs, [f"{j[0]} seed {j[1]} substeps {j[2]} {j[3]}" for j in jobs])
    got = dict(zip(jobs, out))
    print("mean total attitude error from first sun + 5 s [deg] and mean NIS (clipped at 100)")
    print(f"{'scenario':>8} {'truth':>12} {'seed':>4}   " + "   ".join(
        f"{m + ': filter smoother NIS tam/dss':>44}" for m in MODES))  # fmt: skip
    for name in args.scenarios:
        for sub in (1, args.substeps):
            label = "held (1)" if sub == 1 else f"fine ({sub})"
            cells: dict[str, list[float]] = {m: [] for m in MODES}
            for seed in args.seeds:
                line = f"{name:>8} {label:>12} {seed:4d}   "
                for m in MODES:
                    r = got[(name, seed, sub, m)]
                    cells[m].append(r["smoother"])
                    line += f"{r['filter']:17.3f} {r['smoother']:8.3f} "
                    line += f"{r['tam']:8.2f}/{r['dss']:5.2f}   "
                print(line)
            means = "   ".join(f"{m}: smoother mean {np.mean(cells[m]):.3f}" for m in MODES)
            print(f"{name:>8} {label:>12} mean   {means}")
    print(f"\n{len(jobs)} runs in {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
