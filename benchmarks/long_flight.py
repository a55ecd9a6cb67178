"""Wall time and peak memory of ``rocket-ads process`` on a 1300 s, 200 Hz flight (issue 7).

Simulates ``config/scenarios/long.yaml`` (260,001 gyro samples; or takes ``--bag``), then runs
``rocket-ads process BAG --out DIR --record REC`` in a child process and prints its wall
time, CPU time and peak RSS (``os.wait4``: the process itself; the plot process it forks
shares its memory copy-on-write), the filter steps, the gyro samples and the state record's
size in bytes per step.  Targets: peak RSS < 6 GB; the record streams to disk (~4.8 kB per
filter step).  Takes a few minutes (simulation ~20 s, process ~1.5-2 min on 2 cores).

    .venv/bin/python benchmarks/long_flight.py [--bag DIR] [--keep DIR] [--no-plots]

:func:`measure_process` is shared with ``benchmarks/process_speed.py`` (the IMEF figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
GB = 1024**3


def folder_bytes(path: Path) -> int:
    """Total size of the files under ``path`` [bytes]."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def measure_process(bag: Path, work: Path, *, plots: bool = True) -> dict[str, Any]:
    """Run ``rocket-ads process`` on ``bag`` in a child process and measure it.

    Args:
        bag: the input flight bag.
        work: an empty folder for the products (``work/out``) and the kept record
            (``work/record``).
        plots: render the plots (else ``--no-plots``).

    Returns:
        ``wall_s``, ``cpu_s``, ``peak_rss_bytes``, ``steps`` (filter steps), ``gyro_samples``,
        ``record_bytes``, ``record_bytes_per_step``, ``record_bytes_per_sample``,
        ``run_times_s`` (the smoother's stages), ``estimator_wall_s``, ``write_time_s``,
        ``output`` (the command's stdout and stderr).

    Raises:
        RuntimeError: the command failed (its output is in the message).
    """
    out, rec = work / "out", work / "record"
    cmd = [sys.executable, "-m", "rocket_ads.cli", "process", str(bag), "--out", str(out),
           "--record", str(rec)] + ([] if plots else ["--no-plots"])  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert proc.stdout is not None
    text = proc.stdout.read().decode("utf-8", "replace")
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    proc.stdout.close()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{text[-4000:]}")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    run = summary["run"]
    steps = int(run["counts"]["filter_steps"])
    n = int(summary["samples"]["n_gyro"])
    size = folder_bytes(rec)
    end = (run.get("estimator") or {}).get("end") or {}
    return {
        "wall_s": wall,
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "peak_rss_bytes": ru.ru_maxrss * 1024,
        "steps": steps,
        "gyro_samples": n,
        "record_bytes": size,
        "record_bytes_per_step": size / steps,
        "record_bytes_per_sample": size / n,
        "run_times_s": run.get("run_times_s", {}),
        "estimator_wall_s": end.get("wall_s"),
        "write_time_s": summary["products"]["write_time_s"],
        "output": text,
    }


def report(label: str, m: dict[str, Any], rss_target_gb: float | None = None) -> str:
    """One block of figures for a :func:`measure_process` result."""
    times = ", ".join(
        f"{k.removeprefix('smoother_')} {v:.1f} s" for k, v in m["run_times_s"].items()
    )
    est = m["estimator_wall_s"]
    lines = [
        f"{label}: {m['wall_s']:.1f} s wall, {m['cpu_s']:.1f} s CPU, "
        f"peak RSS {m['peak_rss_bytes'] / GB:.2f} GB",
        f"  {m['steps']} filter steps, {m['gyro_samples']} solution samples; record "
        f"{m['record_bytes'] / 1e6:.0f} MB = {m['record_bytes_per_step']:.0f} B/step "
        f"({m['record_bytes_per_sample']:.0f} B per solution sample)",
        f"  estimator {est:.1f} s; smoother {times}; products {m['write_time_s']:.1f} s"
        if est is not None
        else f"  smoother {times}; products {m['write_time_s']:.1f} s",
    ]
    if rss_target_gb is not None:
        ok = m["peak_rss_bytes"] < rss_target_gb * GB
        lines.append(f"  target: peak RSS < {rss_target_gb:g} GB -> {'OK' if ok else 'MISSED'}")
    return "\n".join(lines)


def simulate_long(dest: Path) -> Path:
    """Simulate ``config/scenarios/long.yaml`` into ``dest`` (a bag folder); returns it."""
    cmd = [sys.executable, "-m", "rocket_ads.cli", "simulate", "long", "--out", str(dest)]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True)
    print(f"  simulated in {time.perf_counter() - t0:.1f} s, bag {folder_bytes(dest) / 1e6:.0f} MB")
    return dest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--bag", type=Path, default=None, help="flight bag (default: simulate long)")
    ap.add_argument("--keep", type=Path, default=None, help="keep bag/products/record here")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.keep) as tmp:
        work = Path(tmp)
        bag = args.bag if args.bag is not None else simulate_long(work / "long")
        m = measure_process(bag, work, plots=not args.no_plots)
        print(report(f"process {bag}" + (" --no-plots" if args.no_plots else ""), m, 6.0))
        if args.keep is not None:
            keep = args.keep / "long_flight"
            if keep.exists():
                import shutil

                shutil.rmtree(keep)
            os.replace(work, keep)
            work.mkdir()  # TemporaryDirectory removes it again
            print(f"  kept in {keep}")


if __name__ == "__main__":
    main()
