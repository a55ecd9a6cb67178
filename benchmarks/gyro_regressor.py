"""The gyro's errors in variables (MODEL.md 11) and the ``smoothed`` regressor that removes them.

The filter's rate model ``w = w~ + Gamma_g(w~) m_g - beta - eta`` takes the reading ``w~`` as
a known input.  With a physical gyro the white noise is in the reading, so the columns
``Gamma_g(w~)`` of the scale and misalignment states carry the same noise whose integral is
the attitude's random walk: the filter regresses those states on their own process noise.
Where the transverse motion is below the per-sample noise (IMEF before the coning grows),
``lg_y`` and ``lg_z`` are pulled off by tens of sigma and the filter's NEES is ~340 against 29.
Excluding the sample's own noise (``gyro_regressor`` ``previous`` / ``neighbors``) does not
help, because the errors are in the noise's low-frequency part, not in the sample.

``gyro_regressor: smoothed`` (postflight, with the relinearised pass) uses the first
pass's clean reading -- the reading of the body rate that carries the smoothed attitude from
each sample to the next (``pilot.clean_gyro_reading``) -- blended with the raw reading by
its reliability ratio (``pilot.gyro_reliability``, ``pilot.smoothed_regressor``).

This script prints, for ``raw`` (shipped) against ``smoothed``:

1. the physical-gyro Monte Carlo (``matched_model(gyro_noise="sensor")``: the filter's model
   but for the noise in the reading), ``--runs`` runs per scenario from seed 101: filter and
   smoother mean NEES over the flight against the 29-state 95 % band, the share of the flight
   inside it, the mean total attitude errors;
2. the shipped flights (``report.accuracy_flight`` with the shipped truth model), ``--seeds``
   per scenario: filter and smoother mean total attitude error from first sun + 5 s.

    .venv/bin/python benchmarks/gyro_regressor.py [--scenarios imef rich caper]
        [--runs 25] [--seeds 1 2 ... 12] [--workers 2] [--skip-mc] [--skip-flights]
        [--process]

Measured (2026-12-17, 2 cores, 676 s wall), raw -> smoothed:

* Monte Carlo, filter / smoother mean NEES (band 26.1-32.1), mean errors [deg]: IMEF
  341.4 / 61.9 -> 55.6 / 36.5, errors 1.148 / 0.446 -> 0.793 / 0.454; RICH 49.3 / 70.8
  unchanged (its transverse motion is far above the noise: the blend keeps the raw reading);
  CAPER 29.4 / 30.0 -> 29.1 / 29.9.
* Shipped flights, seeds 1-12, filter / smoother means: IMEF 1.068 / 0.530 -> 0.820 / 0.530
  (worst 1.390 / 0.735 -> 1.079 / 0.729); RICH 0.753 / 0.508 unchanged; CAPER
  0.428 / 0.290 unchanged (single flights within 0.001 deg).  The clean reading alone
  (without the blend) cost CAPER 0.007 / 0.003 deg.

So the option makes the filter pass honest and a quarter more accurate where the noise
dominates the transverse motion, and leaves the smoother as it is.  It models the noise in
the gyro's output: with ``--process`` the Monte Carlo puts it in the body's rate instead
(``gyro.noise_form: process``, the report's matched model), for which MODEL.md's raw
regressor is exact, and ``smoothed`` is then wrong (measured, IMEF 25 runs, calibration drawn
from the prior: filter / smoother NEES 31.0 / 30.4 -> 354.9 / 53.1) -- why it is off by
default.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads.analysis.montecarlo import Runner, matched_model, monte_carlo  # noqa: E402
from rocket_ads.analysis.report import EvalSpec, accuracy_flight  # noqa: E402

MODES = ("raw", "smoothed")


def monte_carlo_table(scenarios: list[str], runs: int, runner: Runner, process: bool) -> None:
    """Part 1 (module doc); ``process``: the noise in the body's rate, calibration drawn."""
    if process:
        print("\n1. matched-model Monte Carlo (field error off, noise in the body's rate), "
              f"calibration drawn from the prior, {runs} runs from seed 101")  # fmt: skip
    else:
        print("\n1. physical-gyro Monte Carlo (field error off, noise in the reading), "
              f"{runs} runs from seed 101")  # fmt: skip
    print("  scenario  regressor   NEES filter / smoother   inside filter / smoother"
          "   error filter / smoother [deg]")  # fmt: skip
    for name in scenarios:
        for mode in MODES:
            ov, cfg = matched_model(name, gyro_noise="process" if process else "sensor")
            res = monte_carlo(
                name,
                list(range(101, 101 + runs)),
                overrides=ov,
                config=cfg.with_changes(gyro_regressor=mode),
                runner=runner,
                prior=process,
            )
            assert res.smoother is not None
            ef = np.mean([np.mean(r.err_filter_deg) for r in res.runs])
            es = np.mean(
                [np.mean(r.err_smoother_deg) for r in res.runs if r.err_smoother_deg is not None]
            )
            lo, hi = res.filter.bounds
            print(
                f"  {name:8s}  {mode:9s}  {np.mean(res.filter.mean_nees):8.1f} / "
                f"{np.mean(res.smoother.mean_nees):6.1f}      {res.filter.fraction_within:6.0%} / "
                f"{res.smoother.fraction_within:4.0%}          {ef:.3f} / {es:.3f}"
                f"   (band {lo:.1f}-{hi:.1f})",
                flush=True,
            )


def flights_table(scenarios: list[str], seeds: list[int], runner: Runner) -> None:
    """Part 2 (module doc)."""
    specs = [
        EvalSpec(name, seed, bounds=False, config={"gyro_regressor": mode})
        for name in scenarios
        for seed in seeds
        for mode in MODES
    ]
    labels = [f"{s.scenario} seed {s.seed} {s.config['gyro_regressor']}" for s in specs]
    out = runner.map(accuracy_flight, specs, labels)
    got = {(s.scenario, s.seed, s.config["gyro_regressor"]): r for s, r in zip(specs, out)}
    print("\n2. shipped flights: mean total attitude error from first sun + 5 s [deg], "
          "filter / smoother")  # fmt: skip
    for name in scenarios:
        print(f"\n  {name}    seed        raw             smoothed")
        for seed in seeds:
            cells = [got[(name, seed, m)] for m in MODES]
            print(f"          {seed:4d}  " + "   ".join(
                f"{c['filter_mean_deg']:.3f} / {c['smoother_mean_deg']:.3f}" for c in cells
            ))  # fmt: skip
        for stat, fn in (("mean", np.mean), ("max", np.max)):
            vals = [
                (fn([got[(name, s, m)]["filter_mean_deg"] for s in seeds]),
                 fn([got[(name, s, m)]["smoother_mean_deg"] for s in seeds]))
                for m in MODES
            ]  # fmt: skip
            print(f"          {stat:>4s}  " + "   ".join(f"{f:.3f} / {s:.3f}" for f, s in vals))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "rich", "caper"])
    ap.add_argument("--runs", type=int, default=25, help="Monte Carlo runs per scenario")
    ap.add_argument("--seeds", nargs="+", type=int, default=list(range(1, 13)))
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--skip-mc", action="store_true", help="skip part 1")
    ap.add_argument("--skip-flights", action="store_true", help="skip part 2")
    ap.add_argument(
        "--process", action="store_true", help="part 1 with the noise in the body's rate instead"
    )
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with Runner(args.workers) as runner:
        if not args.skip_mc:
            monte_carlo_table(args.scenarios, args.runs, runner, args.process)
        if not args.skip_flights:
            flights_table(args.scenarios, args.seeds, runner)
    print(f"\n{time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
