"""Filter and pipeline speed (issue 4): prints figures.

* batch filter steps/s on IMEF (``mekf.run_filter``, after the JIT warm-up);
* streaming filter steps/s on the same inputs (sample by sample, advance every 64 samples);
* the node pipeline (player -> estimator, one executor, ``pipeline.estimate``) on a 200 Hz
  flight: speed relative to real time, and messages in vs processed (nothing may be lost);
* the ``input_bag`` path (``use_topics=False``) on the same bag.

Targets: >= 20,000 filter steps/s; pipeline >= 5x real time.

    .venv/bin/python benchmarks/pipeline_speed.py [--duration 120] [--imef-duration 300]
        [--caper-duration 300]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--imef-duration", type=float, default=300.0, help="batch flight [s]")
    ap.add_argument("--duration", type=float, default=120.0, help="imef pipeline flight [s]")
    ap.add_argument("--caper-duration", type=float, default=300.0, help="caper pipeline flight [s]")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    from rocket_ads.estimation import mekf
    from rocket_ads.estimation.streaming import StreamingFilter, arrival_order, feed
    from rocket_ads.simulation import load_scenario, simulate

    # ---------------------------------------------------------------- batch filter
    f = simulate(load_scenario("imef", {"duration_s": args.imef_duration}), seed=1)
    inp = mekf.prepare_inputs(f)
    cfg = mekf.FilterConfig()
    mekf.run_filter(
        mekf.prepare_inputs(
            simulate(load_scenario("imef", {"duration_s": 15, "dss": {"sun_from_s": 2.0}}), seed=1)
        ),
        cfg,
    )  # warm-up
    t0 = time.perf_counter()
    res = mekf.run_filter(inp, cfg)
    dt = time.perf_counter() - t0
    S = res.t_ns.size
    print(
        f"batch filter (imef {args.imef_duration:.0f} s): {S} steps in {dt:.2f} s = "
        f"{S / dt:,.0f} steps/s (target >= 20,000)"
    )
    del res

    # ---------------------------------------------------------------- streaming filter
    ev = arrival_order(inp)
    n_steps = [0]
    sf = StreamingFilter(cfg, on_steps=lambda c: n_steps.__setitem__(0, n_steps[0] + c.size))
    t0 = time.perf_counter()
    feed(sf, inp, ev, advance_every=64, window_ns=50_000_000)
    dt = time.perf_counter() - t0
    print(
        f"streaming filter: {n_steps[0]} steps in {dt:.2f} s = {n_steps[0] / dt:,.0f} steps/s "
        f"({len(ev)} samples fed one by one)"
    )

    # ---------------------------------------------------------------- node pipeline
    work = Path(tempfile.mkdtemp(prefix="rocket_ads_bench_"))
    try:
        flights: tuple[tuple[str, float, dict[str, Any]], ...] = (
            ("imef", args.duration, {"dss": {"sun_from_s": 5.0}}),
            # 20 Hz gyro beside 10 Hz positions: the rate ratio that once stalled the replay
            ("caper", args.caper_duration, {}),
        )
        for name, duration, over in flights:
            _pipeline(work, name, simulate(load_scenario(name, {"duration_s": duration, **over}),
                                           seed=1))  # fmt: skip
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _pipeline(work: Path, name: str, fl: Any) -> None:
    """Both estimator paths on one flight: wall time, real-time factor, nothing lost."""
    from rocket_ads import bag_io, pipeline, record

    bag = work / name
    bag_io.write_flight(fl, bag)
    span = (int(fl.gyro_t_ns[-1]) - int(fl.gyro_t_ns[0])) * 1e-9
    hz = (fl.gyro_t_ns.size - 1) / span
    with bag_io.open_reader(bag) as r:
        n_in = {i.name: i.count for i in r.topics.values()}
    for use_topics in (True, False):
        rec = work / f"rec_{name}_{use_topics}"
        t0 = time.perf_counter()
        s = pipeline.estimate(bag, rec, use_topics=use_topics, progress=lambda x: None)
        wall = time.perf_counter() - t0
        rr = record.read_record(rec, extra=False)
        acc = s["accepted"]
        lost = {
            k: n_in["/" + t] - acc[k]
            for k, t in (
                ("gyro", "imu/data_raw"),
                ("mag", "imu/mag"),
                ("sun", "sun_sensor/centroid"),
                ("gps", "gps/fix"),
            )
        }
        label = (
            f"player (batch {s['player_batch']}) -> estimator (topics)"
            if use_topics
            else "input_bag path"
        )
        print(
            f"pipeline, {label}, {name} {span:.0f} s {hz:.0f} Hz flight: {wall:.2f} s wall "
            f"= {span / wall:.1f}x real time (target >= 5x); messages in: gyro "
            f"{n_in['/imu/data_raw']}, mag {n_in['/imu/mag']}, sun "
            f"{n_in['/sun_sensor/centroid']}, gps {n_in['/gps/fix']}; accepted "
            f"{acc}; lost {lost}; rejected {s['rejected']}; steps {rr.size}; record "
            f"{s['record']['bytes_per_step']:.0f} B/step"
        )
        assert all(v == 0 for v in lost.values()) and not s["rejected"], "messages lost"


if __name__ == "__main__":
    main()
