"""How much of the smoother's error is the truth-only reference-field error (issue 5).

The truth model adds to IGRF a 50 nT bias on each ECI axis plus a Gauss-Markov drift
(MODEL.md 10); no filter state models it (the shipped configuration covers it with a 300 nT
TAM noise and TAM random walks, MODEL.md 11).  This script flies the same seeds four times --
the shipped truth model, without the bias, without the drift, without either -- through the
shipped postflight filter and smoother (``rocket_ads.analysis.report.accuracy_flight``, the
report's job) and prints the smoother's mean total attitude error from first sun + 5 s per
seed, the means, and the flights above the smoother target
(``report.SMOOTHER_TARGET_DEG``: caper 0.32, rich 0.7, imef 0.8 deg).

    .venv/bin/python benchmarks/field_error.py [--scenarios caper] [--seeds 1 2 ... 12]
        [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads.analysis.montecarlo import Runner  # noqa: E402
from rocket_ads.analysis.report import SMOOTHER_TARGET_DEG, EvalSpec, accuracy_flight  # noqa: E402

VARIANTS: dict[str, dict[str, object]] = {
    "shipped": {},
    "no bias": {"field_error.bias_nT": [0.0, 0.0, 0.0]},
    "no drift": {"field_error.gm_std_nT": 0.0},
    "none": {"field_error.enabled": False},
}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=list(range(1, 13)))
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    specs = [
        EvalSpec(name, seed, ov)
        for name in args.scenarios
        for ov in VARIANTS.values()
        for seed in args.seeds
    ]
    labels = [f"{s.scenario} seed {s.seed} {s.overrides or 'shipped'}" for s in specs]
    with Runner(args.workers) as runner:
        out = runner.map(accuracy_flight, specs, labels)
    err = {
        (s.scenario, str(s.overrides), s.seed): r["smoother_mean_deg"] for s, r in zip(specs, out)
    }
    for name in args.scenarios:
        target = SMOOTHER_TARGET_DEG.get(name, float("inf"))
        print(f"\n{name}: smoother mean total attitude error [deg] (target <= {target:g})")
        print("  seed " + "".join(f"{v:>10}" for v in VARIANTS))
        cols = {v: [err[(name, str(ov), s)] for s in args.seeds] for v, ov in VARIANTS.items()}
        for i, seed in enumerate(args.seeds):
            print(f"  {seed:4d} " + "".join(f"{cols[v][i]:10.3f}" for v in VARIANTS))
        print("  mean " + "".join(f"{np.mean(cols[v]):10.3f}" for v in VARIANTS))
        print("  above" + "".join(f"{sum(e > target for e in cols[v]):10d}" for v in VARIANTS))
    print(f"\n{len(specs)} flights in {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
