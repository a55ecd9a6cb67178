"""An incomplete position track: a late start, a gap, an early end; the reference's continuation.

The reference field needs the rocket's position at every magnetometer reading.  A track that
ends early or starts late is continued on the ballistic arc of its last (first) 20 s
(``position_extrapolation_s``, :mod:`rocket_ads.reference.extrapolation`); a gap is spanned by
the not-a-knot spline of the fixes around it.  This script cuts simulated flights' ``gps/fix``
tracks, writes each as a bag and runs ``rocket-ads process`` on it (readings outside the
track and its continuation are rejected as ``no_position``; the products carry the start
back with the gyro), and prints the smoother's mean total attitude error (``attitude.csv``
against the truth) over the 10 s from the first sun reading, the 20 s after, and the whole
flight, and the TAM readings rejected.  The late start and the early end are cut at 30 s
after the first sun reading and 60 s before the end; "pad + gap" is the late start with a
minute of fixes on the launcher before launch (a receiver losing lock in the boost), the
gap spanned by the spline (``position_extrapolation_s`` 0) or filled from the ballistic arc
of the fixes after it (``gap_fill``).

    .venv/bin/python benchmarks/position_track.py [--scenarios caper imef rich] [--seeds 1]

Measured (2026-12-18, seed 1, 2 cores, 416 s wall), smoother mean [deg] over first sun +
0-10 s / + 10-30 s / every row of attitude.csv (the part before the first sun reading is the
start carried back with the gyro), TAM readings rejected:

    case                        caper                  imef                   rich
    whole track                 .251/.283/.254      0  .486/.420/1.31      0  .443/.659/1.47      0
    late start, not continued   .993/.850/.271    600  3.36/2.90/2.37  18840  11.2/6.82/3.98  18980
    late start, continued back  .251/.283/.254      0  .486/.420/1.31      0  .443/.659/1.47      0
    gap 60-200 s (spline)       .251/.283/.254      0  .486/.421/1.31      0  .443/.659/1.47      0
    early end, not continued    .276/.301/.331   1180  .930/.936/3.35  11800  .451/.665/2.35  11800
    early end, continued        .251/.283/.254      0  .486/.420/1.31      0  .443/.659/1.47      0
    pad + gap, spline           .306/.290/.257      0  .594/.440/1.35      0  .453/.667/1.48      0
    pad + gap, filled           .251/.283/.254      0  .486/.420/1.31      0  .443/.659/1.47      0

The continued and filled tracks give the whole track's figures to the third decimal: the
arcs are 7-13 m off the truth over 30 s (``test/reference/test_extrapolation.py``), the field
0.2 nT.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads import bag_io  # noqa: E402
from rocket_ads.attitude import error_angle  # noqa: E402
from rocket_ads.simulation import load_scenario, simulate  # noqa: E402

_NS = 1_000_000_000


def cut(fl: Any, keep: np.ndarray) -> Any:
    """The flight with only the fixes ``keep`` of its track."""
    return replace(fl, pos_t_ns=fl.pos_t_ns[keep], lat_deg=fl.lat_deg[keep],
                   lon_deg=fl.lon_deg[keep], alt_m=fl.alt_m[keep])  # fmt: skip


def run(fl: Any, work: Path, name: str, extend_s: float) -> tuple[list[float], int]:
    """``rocket-ads process`` on the flight: smoother mean error [deg] over first sun + 0-10 s,
    + 10-30 s and the whole flight; TAM readings rejected as no_position."""
    bag, out = work / f"{name}.bag", work / f"{name}.out"
    bag_io.write_flight(fl, bag)
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_LOG_DIR": str(work / "roslog"),
           "MPLBACKEND": "Agg", **os.environ}  # fmt: skip
    cmd = [sys.executable, "-m", "rocket_ads.cli", "process", str(bag), "--out", str(out),
           "--no-plots", "--ros-args", "-p", f"position_extrapolation_s:={extend_s}"]  # fmt: skip
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    d = np.genfromtxt(out / "attitude.csv", delimiter=",", names=True)
    q = np.column_stack([d["qx"], d["qy"], d["qz"], d["qw"]])
    truth = fl.truth
    t = np.round(d["t"] * 1e3).astype(np.int64) * 1_000_000  # the rows' stamps, to the ms
    j = np.clip(np.searchsorted(truth.t_ns, t - 500_000), 0, truth.t_ns.size - 1)
    e = np.degrees(error_angle(truth.q[j], q))
    rel = (t - int(fl.sun_t_ns[0])) / _NS
    win = [(rel >= a) & (rel < b) for a, b in ((0, 10), (10, 30), (-1e9, 1e9))]
    summ = json.loads((out / "summary.json").read_text())
    rej = summ["run"]["estimator"]["end"]["rejected"].get("mag", {}).get("no_position", 0)
    return [float(e[w].mean()) for w in win], int(rej)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["caper", "imef", "rich"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    a = ap.parse_args()
    t0 = time.monotonic()
    for sc in a.scenarios:
        for seed in a.seeds:
            fl = simulate(load_scenario(sc), seed=seed)
            tp, t_sun = fl.pos_t_ns, int(fl.sun_t_ns[0])
            late = tp >= t_sun + 30 * _NS
            gap = (tp < tp[0] + 60 * _NS) | (tp >= tp[0] + 200 * _NS)
            early = tp <= tp[-1] - 60 * _NS
            # fixes on the launcher for the minute before launch, none until the late start
            pad = int(fl.meta["launch_ns"]) - np.arange(60, 0, -1, dtype=np.int64) * _NS
            site = fl.meta["scenario_dict"]["launch"]
            on_pad = replace(fl, pos_t_ns=np.concatenate([pad, tp[late]]),
                             **{k: np.concatenate([np.full(60, site[k]), getattr(fl, k)[late]])
                                for k in ("lat_deg", "lon_deg", "alt_m")})  # fmt: skip
            cases = {
                "whole track": (fl, 600.0),
                "late start, not continued": (cut(fl, late), 0.0),
                "late start, continued back": (cut(fl, late), 600.0),
                "gap 60-200 s (spline)": (cut(fl, gap), 600.0),
                "early end, not continued": (cut(fl, early), 0.0),
                "early end, continued": (cut(fl, early), 600.0),
                "pad + gap, spline": (on_pad, 0.0),
                "pad + gap, filled": (on_pad, 600.0),
            }
            with tempfile.TemporaryDirectory() as tmp:
                for k, (name, (f, ext)) in enumerate(cases.items()):
                    e, n = run(f, Path(tmp), f"c{k}", ext)
                    print(f"{sc:6s} {seed:3d} {name:28s} {e[0]:.3f} / {e[1]:.3f} / {e[2]:.3f} "
                          f"{n:6d}", flush=True)  # fmt: skip
    print(f"wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
