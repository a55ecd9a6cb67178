#!/usr/bin/env python3
"""Write ``config/examples/telemetry_example.csv``: 10 s of the simulated CAPER flight as a
telemetry export (the format ``config/telemetry_map.yaml`` describes).

Mission-elapsed time since the historical CAPER launch (decimal seconds, exact to the ns),
gyro in deg/s, magnetometer in gauss, sun centroid in pixels, WGS-84 latitude / longitude in
degrees and altitude in metres.  One row per distinct stamp; cells of a sensor that did not
sample at that stamp are empty.

    python tools/make_telemetry_example.py [--out FILE] [--duration S] [--seed N]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

LAUNCH_UTC = "1999-01-21T06:13:30"  # config/scenarios/caper.yaml launch.utc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="config/examples/telemetry_example.csv")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": a.duration}), seed=a.seed)
    launch = int(np.datetime64(LAUNCH_UTC, "ns").astype(np.int64))
    rows: dict[int, dict[str, str]] = {}

    def put(t_ns: np.ndarray, cols: list[str], vals: np.ndarray) -> None:
        for t, v in zip(t_ns.tolist(), np.atleast_2d(vals.T).T.tolist()):
            row = rows.setdefault(int(t), {})
            for c, x in zip(cols, v if isinstance(v, list) else [v]):
                row[c] = repr(float(x))

    deg = 180.0 / math.pi
    put(f.gyro_t_ns, ["gx_dps", "gy_dps", "gz_dps"], f.gyro * deg)
    put(f.mag_t_ns, ["bx_G", "by_G", "bz_G"], f.mag * 1e-5)
    put(f.sun_t_ns, ["sun_px"], f.sun.reshape(-1, 1))
    put(f.pos_t_ns, ["lat_deg", "lon_deg", "alt_m"],
        np.stack([f.lat_deg, f.lon_deg, f.alt_m], axis=-1))  # fmt: skip
    cols = ["met_s", "gx_dps", "gy_dps", "gz_dps", "bx_G", "by_G", "bz_G", "sun_px",
            "lat_deg", "lon_deg", "alt_m"]  # fmt: skip
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="utf-8") as fh:
        fh.write(f"# simulated CAPER flight (rocket-ads simulate caper, seed {a.seed}), first "
                 f"{a.duration:g} s; MET since {LAUNCH_UTC} UTC\n")  # fmt: skip
        fh.write(",".join(cols) + "\n")
        for t in sorted(rows):
            sec, ns = divmod(t - launch, 1_000_000_000)
            met = f"{sec}.{ns:09d}"
            fh.write(",".join([met] + [rows[t].get(c, "") for c in cols[1:]]) + "\n")
    print(f"wrote {out}: {len(rows)} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
