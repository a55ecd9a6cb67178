"""Lost telemetry frames: the held-reading gyro noise and the bridged holes.

A sounding rocket's PCM telemetry loses frames; the gyro and magnetometer readings in them
never reach the bag.  MODEL.md's filter holds the last gyro reading across the hole
(``hold``).  That reading carries one sample of noise (variance ``s_v^2 / dT``) over the
whole interval, so after ``tau`` its attitude error has variance ``s_v^2 tau^2 / dT``, where
MODEL.md's continuous model gives ``s_v^2 tau``: ``held_noise: true`` scales the gyro block
of ``Q`` accordingly (``rocket_ads.estimation.mekf.hold_noise_scale``).  Holding also misses
the change of the rate over the hole; ``gyro_bridge_s`` (2 s) holds instead the rate whose
rotation over the hole equals that of a least-squares cubic through the readings on each
side (``rocket_ads.sensors.gyro.bridge_rates``).  The shipped configuration has both.

This script removes gyro and TAM readings from simulated flights -- in bursts of ``--burst``
samples (frame losses) and at random -- keeping those at sun readings (their stamps are the
gyro's), and runs the postflight filter and smoother (``pilot.filter_flight``,
``config/estimator.yaml``) three ways side by side: ``hold`` (MODEL.md literally: no held
noise, no bridge), ``held_noise`` (no bridge) and ``shipped``.  It prints the mean total
attitude error from first sun + 5 s of the filter and the smoother and the share of steps
inside the smoother's 3-sigma bounds.

    .venv/bin/python benchmarks/frame_losses.py [--scenarios imef caper rich] [--seeds 1 2]
        [--losses 0 0.02 0.05 0.10] [--burst 10]

Also, with ``--frames``, PCM frames of that length lost in runs (mean 3 frames, ``--frame-loss``
of them): the gyro, TAM and sun readings in a lost frame all go.

Measured (2026-12-18, seed 1, 2 cores, 492 s wall; bursts of 10 samples = 50 ms on the 200 Hz
gyros of IMEF and RICH, 0.5 s on CAPER's 20 Hz), smoother mean [deg], hold / held_noise /
shipped (the re-acquisition after lost holes, ``reacquire_deg``, is on in all three), and the
shipped run's share of steps in 3-sigma:

    loss              imef                     caper                    rich
    none              0.468, all three (0.98)  0.254, all three (0.99)  0.537, all three (0.96)
    5 %, bursts       1.792 / 0.642 / 0.484    5.89 / 2.84 / 0.265      16.4 / 14.0 / 0.596
    10 %, bursts      2.199 / 0.849 / 0.490    40.1 / 47.2 / 0.274      19.8 / 16.3 / 0.663
    5 %, at random    0.476 / 0.472 / 0.492    0.728 / 0.675 / 0.264    0.699 / 0.678 / 0.560
    10 %, at random   0.683 / 0.646 / 0.495    1.465 / 1.327 / 0.269    0.887 / 0.828 / 0.568
    5 % of 50 ms PCM  0.580 / 0.526 / 0.491    3.13 / 1.69 / 0.281      6.45 / 6.15 / 1.39 (0.93)
    5 % of 0.1 s PCM  0.847 / 0.533 / 0.492    12.7 / 7.77 / 0.268      3.70 / 3.70 / 3.34 (0.95)
    shipped in 3-sigma otherwise: imef 0.98, caper 0.99, rich 0.97-0.99

Side by side with the code before the lost stretches and the bridged holes lost by their
bridge's error (same run conditions), shipped: RICH 50 ms PCM 2.92 deg (0.88 in 3-sigma) ->
1.39 (0.93), 0.1 s PCM 3.44 (0.92) -> 3.34 (0.95), RICH 10 % bursts 0.663, unchanged (a
bridged hole is judged lost only by the error its trial holes measured: the structure
function's, where no trial fits, gave 26-34 deg for 50 ms holes whose bridge missed by 0-6
deg, and 0.684); IMEF and CAPER unchanged.  Before the stop that added
the bridged hole's own error in ``Q`` (``sensors/gyro.py hole_variances``) and the
re-acquisition: CAPER 0.1 s PCM 2.05 deg (87 % in 3-sigma), CAPER 10 % bursts 0.294, RICH 50 ms
PCM lost for the rest of the flight (131 deg).

The bridge is what makes losses affordable on moving rates (CAPER's coning, RICH's 4 Hz
roll oscillation of 1000 deg/s).  IMEF's single lost readings at 2-5 % show 0.47 -> 0.49:
not the bridge's doing -- the lost readings themselves, composed over each hole (an oracle
bridge), give 0.481 at 5 %, and the flight without losses 0.468; holding there is lucky by
as much.  Not bridged: holes longer than ``gyro_bridge_s`` or than about 39 readings (the
fit's noise) -- and bridged ones whose bridge's error is over ``reacquire_deg`` (RICH's
0.15 s holes, 25-39 deg) -- lose the attitude on RICH (its roll oscillation), which the
filter re-acquires from the next sun reading; where another lost hole comes first (RICH's sun
readings are seconds apart at times), the steps between are a lost stretch without updates,
its sigma that of an unknown attitude (RICH seed 2: most of its 9.5 deg at 50 ms PCM, 97 % in
3-sigma).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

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


def lose_frames(fl: object, share: float, frame_s: float, seed: int, runlen: float = 3.0) -> object:
    """The flight with about ``share`` of its PCM frames of ``frame_s`` lost in runs (mean
    ``runlen`` frames): the gyro, TAM and sun readings in a lost frame all go."""
    t0 = int(fl.gyro_t_ns[0])  # type: ignore[attr-defined]
    nfr = int((int(fl.gyro_t_ns[-1]) - t0) / 1e9 / frame_s) + 2  # type: ignore[attr-defined]
    rng = np.random.default_rng([seed, 0x9C3])
    lost = np.zeros(nfr, bool)
    i = 0
    while i < nfr:
        if rng.random() < share / runlen:
            n = max(1, int(rng.exponential(runlen) + 0.5))
            lost[i : i + n] = True
            i += n
        i += 1

    def kept(t: np.ndarray) -> np.ndarray:
        return ~lost[np.clip(((t - t0) / 1e9 / frame_s).astype(int), 0, nfr - 1)]

    kg = kept(fl.gyro_t_ns)  # type: ignore[attr-defined]
    kg[:8] = True
    km, ks = kept(fl.mag_t_ns), kept(fl.sun_t_ns)  # type: ignore[attr-defined]
    return replace(
        fl,  # type: ignore[type-var]
        gyro_t_ns=fl.gyro_t_ns[kg], gyro=fl.gyro[kg],  # type: ignore[attr-defined]
        mag_t_ns=fl.mag_t_ns[km], mag=fl.mag[km],  # type: ignore[attr-defined]
        sun_t_ns=fl.sun_t_ns[ks], sun=fl.sun[ks],  # type: ignore[attr-defined]
    )  # fmt: skip


def run(fl: object, truth: object, scenario: str, **changes: Any) -> tuple[float, float, float]:
    """``(filter mean, smoother mean [deg], smoother share in 3-sigma)`` from first sun + 5 s,
    with the shipped configuration and ``changes``."""
    cfg = shipped_config(scenario, **changes)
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


#: the settings side by side: MODEL.md literally, the held-reading noise, and the shipped
#: configuration (held noise and the bridged holes)
SETTINGS: dict[str, dict[str, Any]] = {
    "hold": {"held_noise": False, "gyro_bridge_s": 0.0},
    "held_noise": {"held_noise": True, "gyro_bridge_s": 0.0},
    "shipped": {},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--losses", nargs="+", type=float, default=[0.0, 0.02, 0.05, 0.10])
    ap.add_argument("--burst", type=int, default=10, help="samples per lost burst")
    ap.add_argument("--frames", nargs="*", type=float, default=[0.1],
                    help="PCM frames [s] lost in runs, all sensors")  # fmt: skip
    ap.add_argument("--frame-loss", type=float, default=0.05)
    a = ap.parse_args()
    t0 = time.monotonic()
    print("scenario seed  loss  burst | " + " | ".join(
        f"{name}: filter smoother in-3sig" for name in SETTINGS))  # fmt: skip
    for sc in a.scenarios:
        for seed in a.seeds:
            fl = simulate(load_scenario(sc), seed=seed)
            for share in a.losses:
                for burst in [1] if share == 0 else [a.burst, 1]:
                    lossy = lose(fl, share, burst, seed)
                    cols = [run(lossy, fl.truth, sc, **kw) for kw in SETTINGS.values()]
                    print(
                        f"{sc:8s} {seed:4d} {share:5.2f} {burst:6d} | "
                        + " | ".join(f"{c[0]:6.3f} {c[1]:6.3f} {c[2]:6.3f}" for c in cols),
                        flush=True,
                    )
            for frame in a.frames:
                lossy = lose_frames(fl, a.frame_loss, frame, seed)
                cols = [run(lossy, fl.truth, sc, **kw) for kw in SETTINGS.values()]
                print(
                    f"{sc:8s} {seed:4d} {a.frame_loss:5.2f} {frame:5.2f}s | "
                    + " | ".join(f"{c[0]:6.3f} {c[1]:6.3f} {c[2]:6.3f}" for c in cols),
                    flush=True,
                )
    print(f"wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
