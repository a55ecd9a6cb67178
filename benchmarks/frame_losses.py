"""Lost telemetry frames: the held-reading gyro noise (``FilterConfig.held_noise``).

A sounding rocket's PCM telemetry loses frames; the gyro and magnetometer readings in them
never reach the bag, and the filter holds the last gyro reading across the hole.  That
reading carries one sample of noise (variance ``s_v^2 / dT``) over the whole interval, so
after ``tau`` its attitude error has variance ``s_v^2 tau^2 / dT``; MODEL.md's continuous
model gives ``s_v^2 tau`` -- the same over one nominal interval, a tenth of it over ten.
``held_noise: true`` (the shipped configuration) scales the gyro block of ``Q`` accordingly
(``rocket_ads.estimation.mekf.hold_noise_scale``); ``false`` is MODEL.md literally.

This script removes gyro and TAM readings from simulated flights -- in bursts of ``--burst``
samples (frame losses) and at random -- keeping those at sun readings (their stamps are the
gyro's), and runs the shipped postflight filter and smoother (``pilot.filter_flight``,
``config/estimator.yaml``) with ``held_noise`` true and false side by side.  It prints the
mean total attitude error from first sun + 5 s and the share of steps inside the smoother's
3-sigma bounds.

    .venv/bin/python benchmarks/frame_losses.py [--scenarios imef caper] [--seeds 1 2]
        [--losses 0 0.02 0.05 0.10] [--burst 10]

Measured (2026-12-18, seed 1, 2 cores, 119 s wall; bursts of 10 samples = 50 ms on IMEF's
200 Hz gyro, 0.5 s on CAPER's 20 Hz), smoother mean [deg] (share of steps in 3-sigma),
held_noise false -> true:

    loss                 imef                          caper
    none                 0.468 (0.98) -> identical     0.254 (0.99) -> identical
    2 %, bursts          0.722 (0.96) -> 0.465 (0.97)  1.658 (0.49) -> 0.932 (0.88)
    5 %, bursts          1.792 (0.50) -> 0.642 (0.97)  5.89 (0.00)  -> 2.84 (0.54)
    10 %, bursts         2.199 (0.26) -> 0.849 (0.94)  40 (0.01)    -> 47 (0.29), both lost
    5 %, independent     0.476 (0.97) -> 0.472 (0.98)  0.728 (0.41) -> 0.675 (0.56)
    10 %, independent    0.683 (0.97) -> 0.646 (0.98)  1.465 (0.01) -> 1.327 (0.03)

On IMEF the held noise is what the losses cost; on CAPER, whose 20 Hz gyro holds a reading
for 0.5 s of coning in a burst, the unknown change of the rate over the hole dominates, and
no noise scaling recovers it (a limit of holding one rate, not addressed).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads.analysis.montecarlo import shipped_config  # noqa: E402
from rocket_ads.attitude import error_angle, error_vector  # noqa: E402
from rocket_ads.estimation import mekf  # noqa: E402
from rocket_ads.estimation.pilot import filter_flight  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402


def lose(fl: object, share: float, burst: int, seed: int) -> object:
    """The flight with about ``share`` of its gyro and TAM readings lost (bursts of
    ``burst`` samples; 1 = independent losses), those at sun readings kept."""
    if share <= 0.0:
        return fl
    t = fl.gyro_t_ns  # type: ignore[attr-defined]
    rng = np.random.default_rng([seed, 0xF4A])
    keep = np.ones(t.size, bool)
    for a in np.flatnonzero(rng.random(t.size) < share / burst):
        keep[max(a, 6) : a + burst] = False
    keep |= np.isin(t, fl.sun_t_ns)  # type: ignore[attr-defined]
    km = ~np.isin(fl.mag_t_ns, t[~keep])  # type: ignore[attr-defined]
    return replace(
        fl,  # type: ignore[type-var]
        gyro_t_ns=t[keep],
        gyro=fl.gyro[keep],  # type: ignore[attr-defined]
        mag_t_ns=fl.mag_t_ns[km],  # type: ignore[attr-defined]
        mag=fl.mag[km],  # type: ignore[attr-defined]
    )


def run(fl: object, truth: object, scenario: str, held: bool) -> tuple[float, float, float]:
    """``(filter mean, smoother mean [deg], smoother share in 3-sigma)`` from first sun + 5 s."""
    cfg = shipped_config(scenario, held_noise=held)
    res, _ = filter_flight(mekf.prepare_inputs(fl), cfg)  # type: ignore[arg-type]
    sm = rts_smooth(res)
    tt = truth.t_ns  # type: ignore[attr-defined]
    j = np.clip(np.searchsorted(tt, res.t_ns), 0, tt.size - 1)
    ok = tt[j] == res.t_ns
    ok &= res.t_ns >= int(fl.sun_t_ns[0]) + 5_000_000_000  # type: ignore[attr-defined]
    q_true = truth.q[j[ok]]  # type: ignore[attr-defined]
    ef = np.degrees(error_angle(q_true, res.q_plus[ok])).mean()
    es = np.degrees(error_angle(q_true, sm.q[ok])).mean()
    z = np.abs(error_vector(q_true, sm.q[ok])) / sm.sigma[ok, :3]
    return float(ef), float(es), float(np.mean(np.all(z <= 3.0, axis=1)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--losses", nargs="+", type=float, default=[0.0, 0.02, 0.05, 0.10])
    ap.add_argument("--burst", type=int, default=10, help="samples per lost burst")
    a = ap.parse_args()
    t0 = time.monotonic()
    print("scenario seed  loss  burst | held_noise false: filter smoother in-3sig"
          " | true: filter smoother in-3sig")  # fmt: skip
    for sc in a.scenarios:
        for seed in a.seeds:
            fl = simulate(load_scenario(sc), seed=seed)
            for share in a.losses:
                for burst in [1] if share == 0 else [a.burst, 1]:
                    lossy = lose(fl, share, burst, seed)
                    off = run(lossy, fl.truth, sc, False)
                    on = run(lossy, fl.truth, sc, True)
                    print(
                        f"{sc:8s} {seed:4d} {share:5.2f} {burst:6d} | "
                        f"{off[0]:6.3f} {off[1]:6.3f} {off[2]:6.3f} | "
                        f"{on[0]:6.3f} {on[1]:6.3f} {on[2]:6.3f}",
                        flush=True,
                    )
    print(f"wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
