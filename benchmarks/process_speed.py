"""Wall time and peak memory of the postflight pipeline (filter + smoother + products).

Default: ``rocket-ads process bags/imef`` (the full 300 s IMEF flight shipped in the
repository) run as a child process, with and without plots, as a user runs it: wall time,
CPU time, peak RSS, filter steps and the state record's bytes per step
(:func:`long_flight.measure_process`).  Target: < 20 s wall including plots on the 2-core
machines.  ``benchmarks/long_flight.py`` prints the same figures for the 1300 s flight.

``--stages`` times the pipeline stage by stage in this process instead: read the bag,
reference vectors, the 29-state MEKF (``config/estimator.yaml``), the RTS smoother (in
place, as the smoother node runs it), :func:`rocket_ads.postflight.assemble.build_solution`
and :func:`rocket_ads.postflight.products.write_products` (CSV, summary, solution bag,
plots), with the total since the interpreter started (imports and the numba cache load
included), the CPU time and the peak RSS.

``--via-record`` times the two halves of ``rocket-ads process`` in this process: the
estimator writes the state record (``rocket_ads.pipeline.estimate``), then
:func:`rocket_ads.nodes.smoother.run_smoother` reads it and writes the products.

``--accuracy`` prints the filter and smoother mean total attitude error from first sun + 5 s
(and the 3-sigma containment) on simulated flights, per scenario and seed (targets: smoother
imef <= 0.8 deg, rich <= 0.7 deg, caper <= 0.32 deg, and below the filter on every flight).
``--matched`` simulates without the truth-only field error and runs the filter with the
truth's TAM noise (190 nT): the filter's model then matches the simulation and the 3-sigma
containment should be >= 95 %.

    .venv/bin/python benchmarks/process_speed.py [--bag bags/imef] [--no-plots]
    .venv/bin/python benchmarks/process_speed.py --stages [--bag bags/imef] [--out DIR]
    .venv/bin/python benchmarks/process_speed.py --accuracy [--scenarios imef rich caper]
        [--seeds 1 2 3] [--matched]
"""

from __future__ import annotations

import time

_T_START = time.perf_counter()

import argparse  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from rocket_ads import bag_io  # noqa: E402
from rocket_ads.estimation import mekf  # noqa: E402
from rocket_ads.estimation.coordinates import BIAS_COORDINATES  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.postflight.assemble import build_solution, extract_filter  # noqa: E402
from rocket_ads.postflight.products import write_products  # noqa: E402

_DEG = np.pi / 180.0


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _params() -> dict[str, Any]:
    doc = yaml.safe_load((ROOT / "config" / "estimator.yaml").read_text())
    return dict(doc["estimator"]["ros__parameters"])


def process(bag: Path, out: Path, plots: bool) -> None:
    """Time the direct pipeline on one bag."""
    times: dict[str, float] = {}

    def lap(name: str, t: float) -> float:
        now = time.perf_counter()
        times[name] = now - t
        print(f"  {name:<10s} {times[name]:7.2f} s   peak RSS {_rss_mb():7.0f} MB", flush=True)
        return now

    print(f"process {bag} -> {out}")
    t = time.perf_counter()
    print(f"  {'imports':<10s} {t - _T_START:7.2f} s")
    flight = bag_io.read_flight(bag)
    t = lap("read bag", t)
    inp = mekf.prepare_inputs(flight)
    t = lap("reference", t)
    filt = mekf.run_filter(inp, mekf.FilterConfig.from_params(_params()))
    t = lap("filter", t)
    gyro = flight.gyro[filt.gyro_index]
    ex = extract_filter(filt, gyro)
    sm = rts_smooth(filt, gyro, in_place=True)
    t = lap("smoother", t)
    sol = build_solution(
        filt, sm, gyro=gyro, truth=flight.truth, positions=flight, meta={"bag": str(bag)},
        filter_extract=ex,
    )  # fmt: skip
    del sm, filt
    t = lap("assemble", t)
    write_products(sol, out, plots=plots)
    lap("products", t)
    total = time.perf_counter() - _T_START
    n_steps = sol.meta["counts"]["filter_steps"]
    print(
        f"  total {total:.2f} s wall (since interpreter start), {_cpu():.2f} s CPU, "
        f"peak RSS {_rss_mb():.0f} MB; {n_steps} filter steps, {sol.n} gyro samples"
    )
    st = sol.error_stats(sol.meta["first_sun_t_ns"] + 5_000_000_000)
    if st:
        print(
            f"  mean error from first sun + 5 s: filter {st['filter']['mean_deg']:.3f} deg, "
            f"smoother {st['smoother']['mean_deg']:.3f} deg"
        )
    print(f"  target: whole process < 20 s -> {'OK' if total < 20 else 'MISSED'}")


def command(bag: Path, plot_modes: list[bool]) -> None:
    """``rocket-ads process BAG`` in a child process, with and/or without plots."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from long_flight import measure_process, report

    for plots in plot_modes:
        with tempfile.TemporaryDirectory() as tmp:
            m = measure_process(bag, Path(tmp), plots=plots)
        label = f"rocket-ads process {bag}" + ("" if plots else " --no-plots")
        print(report(label, m), flush=True)
        if plots:
            print(
                f"  target: < 20 s wall including plots -> {'OK' if m['wall_s'] < 20 else 'MISSED'}"
            )


def _emulated_estimate(bag: Path, rec: Path) -> None:
    """Batch filter + :class:`rocket_ads.record.RecordWriter` (the record the estimator writes)."""
    from rocket_ads import record
    from rocket_ads.estimation.streaming import StepChunk

    flight = bag_io.read_flight(bag)
    cfg = mekf.FilterConfig.from_params(_params())
    filt = mekf.run_filter(mekf.prepare_inputs(flight), cfg)
    names = mekf.step_field_names()
    chunk = StepChunk(k0=0, gyro=flight.gyro[filt.gyro_index], last=True,
                      **{n: getattr(filt, n) for n in names})  # fmt: skip
    att = [{"t_ns": a.t_ns, "sun_index": a.sun_index, "residual_px": a.residual_px,
            "outcome": a.outcome} for a in filt.attempts]  # fmt: skip
    t0, t1 = int(filt.t_ns[0]), int(filt.t_ns[-1])
    with bag_io.open_reader(bag) as src, record.RecordWriter(rec) as w:
        conf = record.config_to_dict(cfg)
        w.write_meta(t0, {"kind": "open", "config": conf,
                          "tam_bias_coordinates": BIAS_COORDINATES})  # fmt: skip
        w.write_meta(t0, {"kind": "started", "attempts": att, "n_reinit": filt.n_reinit})
        for info, t, raw in src.raw_messages(
            ["/truth/attitude", "/truth/rate", "/truth/calibration", "/gps/fix"]
        ):
            w.add_topic(info.name, info.msgtype)
            w.write_raw(info.name, t, raw)
        w.write_chunk(chunk)
        w.write_meta(t1, {"kind": "end", "complete": True, "config": conf, "attempts": att,
                          "n_reinit": filt.n_reinit})  # fmt: skip


def via_record(bag: Path, out: Path, plots: bool) -> None:
    """Time estimate (state record written) + ``run_smoother`` (record read, node, products).

    Uses ``rocket_ads.pipeline.estimate(bag, record)`` when it exists, else an emulation of
    the estimator's output (batch filter + ``RecordWriter``, same record format).
    """
    from rocket_ads.nodes.smoother import run_smoother
    from rocket_ads.pipeline import estimate

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "record"
        t = time.perf_counter()
        if estimate is not None:
            estimate(bag, rec)
            label = "estimate (pipeline)"
        else:
            _emulated_estimate(bag, rec)
            label = "estimate (emulated: batch filter + RecordWriter)"
        t1 = time.perf_counter()
        size = sum(f.stat().st_size for f in rec.iterdir()) / 1e6
        print(f"  {label}: {t1 - t:.2f} s, record {size:.0f} MB, peak RSS {_rss_mb():.0f} MB")
        run_smoother(rec, out, plots=plots)
        t2 = time.perf_counter()
        print(f"  smooth (run_smoother) {t2 - t1:.2f} s   peak RSS {_rss_mb():.0f} MB")
    total = time.perf_counter() - _T_START
    print(f"  total {total:.2f} s wall, {_cpu():.2f} s CPU, peak RSS {_rss_mb():.0f} MB")
    print(f"  target: whole process < 20 s -> {'OK' if total < 20 else 'MISSED'}")


def accuracy(scenarios: list[str], seeds: list[int], matched: bool) -> None:
    """Filter vs smoother mean error from first sun + 5 s on simulated flights."""
    from rocket_ads.simulation import load_scenario, simulate

    targets = {"imef": 0.8, "rich": 0.7, "caper": 0.32}
    base = _params()
    print(f"{'scenario':>8s} {'seed':>4s} {'filter':>8s} {'smoother':>8s} "
          f"{'in3s f':>7s} {'in3s s':>7s} {'cal-const':>9s}  steps  time")  # fmt: skip
    for name in scenarios:
        sm_means = []
        for seed in seeds:
            over: dict[str, object] = {"field_error.enabled": False} if matched else {}
            sc = load_scenario(name, over)
            fl = simulate(sc, seed=seed)
            p = dict(base)
            p["s_v"] = list(np.asarray(sc.gyro.noise_deg_rt_s, dtype=float) * _DEG)
            if matched:
                p["s_tam"] = 190.0
            t = time.perf_counter()
            filt = mekf.run_filter(mekf.prepare_inputs(fl), mekf.FilterConfig.from_params(p))
            gyro = fl.gyro[filt.gyro_index]
            sm = rts_smooth(filt, gyro)
            sol = build_solution(filt, sm, gyro=gyro, truth=fl.truth)
            el = time.perf_counter() - t
            st = sol.error_stats(int(np.min(fl.sun_t_ns)) + 5_000_000_000)
            assert st is not None
            f, s = st["filter"], st["smoother"]
            sm_means.append(s["mean_deg"])
            cc = sol.meta["calibration_constancy"]["worst_constant"]
            print(
                f"{name:>8s} {seed:4d} {f['mean_deg']:8.3f} {s['mean_deg']:8.3f} "
                f"{f['inside_3sigma_all']:7.3f} {s['inside_3sigma_all']:7.3f} {cc:9.2e} "
                f"{filt.t_ns.size:6d} {el:5.1f}s"
                + ("" if s["mean_deg"] < f["mean_deg"] else "  SMOOTHER NOT BETTER"),
                flush=True,
            )
            del sm, filt, sol
        tgt = targets.get(name)
        if tgt is not None and not matched:
            ok = max(sm_means) <= tgt
            verdict = "OK" if ok else "MISSED"
            print(f"{name:>8s} smoother mean {np.mean(sm_means):.3f} deg "
                  f"(worst {max(sm_means):.3f}); target <= {tgt} -> {verdict}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "imef")
    ap.add_argument("--out", type=Path, default=None, help="products folder (default: temp)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--via-record", action="store_true")
    ap.add_argument("--stages", action="store_true")
    ap.add_argument("--accuracy", action="store_true")
    ap.add_argument("--matched", action="store_true")
    ap.add_argument("--scenarios", nargs="+", default=["imef", "rich", "caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    args = ap.parse_args()
    if args.accuracy:
        accuracy(args.scenarios, args.seeds, args.matched)
        return
    if not (args.stages or args.via_record):
        command(args.bag, [False] if args.no_plots else [True, False])
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out if args.out is not None else Path(tmp) / "products"
        if args.via_record:
            via_record(args.bag, out, not args.no_plots)
        else:
            process(args.bag, out, not args.no_plots)
        if args.out is None:
            print(f"  (products written to a temporary folder, {len(os.listdir(out))} entries)")


if __name__ == "__main__":
    main()
