"""Wrong stamps ahead of time: the screen's ``stamp_hold`` against the screen without it.

A bit error in a message's ``header.stamp.nanosec`` moves its stamp by up to 0.54 s (bit
29), below ``max_gap_s`` (1 s).  Without ``stamp_hold`` (``0``: only steps above
``max_gap_s`` held for confirmation) a stamp moved *ahead* was accepted and the topic's next
readings up to it rejected as ``out_of_order``: 107 gyro readings at 200 Hz for bit 29, a hole
in the attitude's propagation.  With it (1.5, the shipped value) a forward step above 1.5
nominal intervals of the topic waits for the topic's next sample; when that one lies between
the previous and the held stamp, the held one is rejected (``stamp_jump``).  A stamp moved back
is ``out_of_order`` either way.

This script flips one of the bits 20-29 of ``nanosec`` (1 ms to 0.54 s; the lower bits move a
stamp by less than a microsecond to a millisecond) in ``--share`` of the gyro, TAM and sun
readings of simulated flights, leaves the log times (the order of arrival) at the true stamps,
screens them as ``rocket-ads process`` does (``validation.screen_arrays``), and runs the
postflight filter and smoother (``pilot.filter_flight``, ``config/estimator.yaml``) on what
the screen accepted.  It prints, per setting, the readings the screen rejected (gyro / TAM /
sun) and the mean total attitude error from first sun + 5 s of the filter and the smoother.

    .venv/bin/python benchmarks/stamp_errors.py [--scenarios imef caper rich] [--seeds 1]
        [--shares 0.001 0.01]

Measured (2026-12-18, seeds 1 and 2, 2 cores, 171 s wall), readings rejected gyro / TAM /
sun, smoother mean [deg]; ``stamp_hold 0`` is this screen with the hold switched off (as the
screen before it, which also let the gyro confirm a held TAM or sun reading):

    flight (clean smoother)   share   stamp_hold 0             stamp_hold 1.5
    imef 1 (0.468)            0.1 %   510/1047/0, 0.577        33/48/0, 0.471
                              1 %     6805/5537/2, 3.470       415/409/2, 0.597
    imef 2 (0.465)            0.1 %   376/407/0, 0.467         25/45/0, 0.464
                              1 %     6236/6474/2, 1.779       426/387/2, 0.527
    rich 1 (0.537)            0.1 %   520/1047/0, 8.196        33/48/0, 0.533
                              1 %     6953/5537/2, 35.719      417/409/2, 1.608
    rich 2 (0.481)            0.1 %   380/407/0, 5.996         25/45/0, 0.482
                              1 %     6402/6474/1, 60.743      426/387/1, 0.494
    caper 1 (0.254)           0.1 %   27/12/0, 0.254           7/7/0, 0.253
                              1 %     239/305/0, 0.282         81/87/0, 0.257
    caper 2 (0.270)           0.1 %   28/20/0, 0.274           6/8/0, 0.269
                              1 %     312/222/0, 0.326         106/82/0, 0.275

What is left at 1 % (RICH seed 1, 1.608 deg) is the gyro's (its stamp errors alone give
1.598, the TAM's alone 0.536): stamps moved by less than the hold (bits 20-22, 1-4 ms at
the 5 ms interval) are accepted, and a rate reading misplaced by 4 ms in RICH's 1000 deg/s
roll oscillation (440 rad/s^2) turns the attitude by about 0.5 deg.  The sun readings, one
pass per turn, are rarely moved past a neighbour: a wrong one is left to the DSS gate.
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
from rocket_ads.attitude import error_angle  # noqa: E402
from rocket_ads.estimation import mekf  # noqa: E402
from rocket_ads.estimation.pilot import filter_flight  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.estimation.streaming import Rejections  # noqa: E402
from rocket_ads.estimation.validation import (  # noqa: E402
    InputScreen,
    ValidationConfig,
    screen_arrays,
)
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

_NS = 1_000_000_000


def flip_stamps(t: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """``t`` with one of the bits 20-29 of the nanosecond field flipped in ``share`` of it."""
    out = t.copy()
    for i in np.flatnonzero(rng.random(t.size) < share):
        sec, ns = divmod(int(t[i]), _NS)
        out[i] = sec * _NS + (ns ^ (1 << int(rng.integers(20, 30))))
    return out


def screened(fl: Any, stamps: dict[str, np.ndarray], hold: float) -> tuple[Any, dict[str, int]]:
    """The flight as the screen accepts it (stamps as corrupted, log times the true ones)."""
    screen = InputScreen(ValidationConfig(stamp_hold=hold), Rejections(None))
    pos = np.stack([fl.lat_deg, fl.lon_deg, fl.alt_m], axis=-1)
    arrays = {"gyro": (stamps["gyro"], fl.gyro), "mag": (stamps["mag"], fl.mag),
              "sun": (stamps["sun"], fl.sun.reshape(-1, 1)), "gps": (fl.pos_t_ns, pos)}  # fmt: skip
    log_t = {"gyro": fl.gyro_t_ns, "mag": fl.mag_t_ns, "sun": fl.sun_t_ns, "gps": fl.pos_t_ns}
    kept = screen_arrays(screen, arrays, log_t)
    g, m, s = kept["gyro"], kept["mag"], kept["sun"]
    out = replace(fl, gyro_t_ns=stamps["gyro"][g], gyro=fl.gyro[g], mag_t_ns=stamps["mag"][m],
                  mag=fl.mag[m], sun_t_ns=stamps["sun"][s], sun=fl.sun[s])  # fmt: skip
    lost = {k: int(stamps[k].size - kept[k].size) for k in ("gyro", "mag", "sun")}
    return out, lost


def run(fl: Any, truth: Any, scenario: str, t_sun0: int) -> tuple[float, float]:
    """``(filter mean, smoother mean)`` [deg] from first sun + 5 s, shipped configuration."""
    res, _ = filter_flight(mekf.prepare_inputs(fl), shipped_config(scenario))
    sm = rts_smooth(res)
    tt = truth.t_ns
    j = np.clip(np.searchsorted(tt, res.t_ns), 0, tt.size - 1)
    ok = (tt[j] == res.t_ns) & (res.t_ns >= t_sun0 + 5 * _NS)
    q_true = truth.q[j[ok]]
    ef = np.degrees(error_angle(q_true, res.q_plus[ok])).mean()
    es = np.degrees(error_angle(q_true, sm.q[ok])).mean()
    return float(ef), float(es)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["imef", "caper", "rich"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--shares", nargs="+", type=float, default=[0.001, 0.01])
    a = ap.parse_args()
    t0 = time.monotonic()
    print("scenario seed  share | stamp_hold 0: rejected g/m/s, filter, smoother "
          "| stamp_hold 1.5: the same")  # fmt: skip
    for sc in a.scenarios:
        for seed in a.seeds:
            fl = simulate(load_scenario(sc), seed=seed)
            t_sun0 = int(fl.sun_t_ns[0])
            clean = run(fl, fl.truth, sc, t_sun0)
            print(f"{sc:8s} {seed:4d}  clean | {clean[0]:.3f} {clean[1]:.3f}", flush=True)
            for share in a.shares:
                rng = np.random.default_rng([seed, int(share * 1e6), 0x57A])
                stamps = {"gyro": flip_stamps(fl.gyro_t_ns, share, rng),
                          "mag": flip_stamps(fl.mag_t_ns, share, rng),
                          "sun": flip_stamps(fl.sun_t_ns, share, rng)}  # fmt: skip
                cols = []
                for hold in (0.0, 1.5):
                    acc, lost = screened(fl, stamps, hold)
                    ef, es = run(acc, fl.truth, sc, t_sun0)
                    cols.append(f"{lost['gyro']}/{lost['mag']}/{lost['sun']}, {ef:.3f}, {es:.3f}")
                print(f"{sc:8s} {seed:4d} {share:6.3f} | " + " | ".join(cols), flush=True)
    print(f"wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
