"""The ``rocket-ads`` command: the suite's jobs on bags, for scripts and users.

Every subcommand calls the same functions the nodes call; fatal problems print one clear
message (naming the topic, stamp and problem where there is one) and exit non-zero without a
traceback.

    rocket-ads simulate SCENARIO --out BAG [--seed N] [--set key=value ...]
    rocket-ads estimate BAG --record RECORD [--params-file FILE]
    rocket-ads smooth RECORD --out DIR
    rocket-ads process BAG --out DIR
    rocket-ads demo [--bag BAG] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_FAILED = 1


class CliError(Exception):
    """A problem the user can fix; printed without a traceback."""


def _progress(prefix: str) -> Callable[[float], None]:
    """A throttled progress printer on stderr: call with a fraction in [0, 1].

    On a terminal it redraws one line; otherwise (logs, CI) it prints a line per 25 %.
    """
    tty = sys.stderr.isatty()
    step = 1 if tty else 25
    state = {"last": -1, "t": 0.0}

    def show(frac: float) -> None:
        now = time.monotonic()
        pct = int(100 * max(0.0, min(1.0, frac)))
        if frac < 1.0 and (now - state["t"] < 0.5 or pct < state["last"] + step):
            return
        if pct == state["last"]:
            return
        state["t"], state["last"] = now, pct
        end = "\n" if (frac >= 1.0 or not tty) else "\r"
        print(f"{prefix}: {pct:3d} %", end=end, file=sys.stderr, flush=True)

    return show


def cmd_simulate(args: argparse.Namespace) -> int:
    from rocket_ads import bag_io
    from rocket_ads.simulation import load_scenario, simulate
    from rocket_ads.simulation.scenario import parse_overrides

    overrides = parse_overrides(args.set or [])
    scenario = load_scenario(args.scenario, overrides)
    t0 = time.monotonic()
    flight = simulate(scenario, seed=args.seed)
    bag_io.write_flight(flight, Path(args.out), storage=args.storage, compress=args.compress)
    n = len(flight.gyro_t_ns)
    print(
        f"simulated {args.scenario} (seed {flight.meta.get('seed')}): {n} gyro samples, "
        f"{len(flight.sun_t_ns)} sun readings -> {args.out} ({time.monotonic() - t0:.1f} s)"
    )
    return EXIT_OK


def _human_value(value: float, unit: str) -> tuple[float, str]:
    """Internal units -> the units a flight report uses (deg, deg/s, e-3, nT, px)."""
    deg = 180.0 / math.pi
    if unit == "rad/s":
        return value * deg, "deg/s"
    if unit == "rad":
        return value * deg, "deg"
    if unit == "1":
        return value * 1e3, "e-3"
    return value, unit


def _innovation_lines(nis: dict[str, Any]) -> list[str]:
    """The report's mean-NIS line and, when they do not fit the model, the warning."""
    from rocket_ads.postflight.solution import nis_warning

    got = [(k, (nis.get(k) or {}).get("mean_nis")) for k in ("tam", "dss")]
    parts = [
        f"{k.upper()} {float(v):.2f} ({nis[k].get('dof')} dof)" for k, v in got if v is not None
    ]
    if not parts:
        return []
    warn = nis_warning(nis)
    return ["Mean NIS: " + ", ".join(parts)] + ([f"warning: {warn}"] if warn else [])


def format_report(summary: dict[str, Any], out_dir: Path, wall_s: float) -> str:
    """The short table ``make demo`` prints: attitude error and calibration against truth."""
    lines: list[str] = []
    errs = summary.get("error_statistics")
    if errs:
        lines.append("Total attitude error from first sun + 5 s (deg):")
        lines.append(f"  {'':10s} {'mean':>8s} {'max':>8s} {'rms':>8s} {'in 3-sigma':>11s}")
        for which in ("filter", "smoother"):
            e = errs.get(which) or {}
            if e.get("mean_deg") is None:
                continue
            inside = e.get("inside_3sigma_all")
            inside_s = "-" if inside is None else f"{100 * inside:.1f} %"
            lines.append(
                f"  {which:10s} {e['mean_deg']:8.3f} {e['max_deg']:8.3f} {e['rms_deg']:8.3f} "
                f"{inside_s:>11s}"
            )
    else:
        lines.append("No truth in the bag: attitude error statistics not available.")
    rfe = (summary.get("run") or {}).get("reference_field_error") or {}
    if rfe.get("considered"):
        lines.append(
            f"Sigmas include a {float(rfe['sigma_nT']):g} nT reference-field error per ECI axis "
            "(reference_field_sigma; 0: the filter's own)"
        )
    lines += _innovation_lines(summary.get("nis") or {})
    end = ((summary.get("run") or {}).get("estimator") or {}).get("end") or {}
    for w in end.get("input_warnings") or []:
        lines.append(f"WARNING (input): {w}")
    bridged = end.get("bridged") or {}
    if bridged.get("count"):
        lines.append(
            f"Gyro holes (lost readings) bridged: {bridged['count']}, the longest "
            f"{float(bridged['max_s']):.3f} s (gyro_bridge_s)"
        )
    reacq = end.get("reacquired") or []
    if reacq:
        lines.append(
            f"Attitude lost over gyro holes and re-acquired from the sun sensor: {len(reacq)}, "
            f"the first at {int(reacq[0]['t_ns'])} ns after a {float(reacq[0]['hole_s']):.3f} "
            "s hole (reacquire_deg)"
        )
    stretches = end.get("lost") or []
    if stretches:
        lines.append(
            f"Attitude unknown over {len(stretches)} stretch(es) after a lost gyro hole with no "
            "sun reading within 10 s or before the next lost hole (the first from stamp "
            f"{int(stretches[0]['t_ns'])} ns): "
            "no updates there, the attitude's sigma says so, until a sun reading re-acquires it"
        )
    lost = end.get("not_reacquired") or []
    if lost:
        lines.append(
            f"WARNING (input): the attitude was lost over {len(lost)} gyro hole(s) that no sun "
            f"reading re-acquired (the first after stamp {int(lost[0][0])} ns): the solution "
            "after each is not to be trusted until the next re-acquisition"
        )
    pre = (summary.get("run") or {}).get("pre_start") or {}
    if pre.get("rows"):
        line = (
            f"Before the start: {pre['rows']} gyro samples, the smoothed start carried back "
            f"with the gyro (1-sigma up to {pre['sigma_max_deg']:.2f} deg"
        )
        ev = pre.get("error_vs_truth")
        if ev:
            line += (
                f"; error mean {ev['mean_deg']:.2f} / max {ev['max_deg']:.2f} deg, "
                f"{100 * ev['inside_3sigma']:.1f} % in 3-sigma"
            )
        lines.append(line + ")")
    cal = summary.get("calibration") or {}
    names = cal.get("names") or []
    truth = cal.get("truth")
    est = cal.get("smoother") or []
    sig = cal.get("smoother_sigma") or []
    if names and est:
        lines.append("")
        lines.append("Calibration (smoother) against truth:")
        head = f"  {'name':8s} {'unit':>6s} {'estimate':>10s} {'1-sigma':>9s}"
        if truth:
            head += f" {'truth':>10s} {'err/sigma':>9s}"
        lines.append(head)
        units = cal.get("units") or [""] * len(names)
        for i, name in enumerate(names):
            if est[i] is None:
                continue
            v, u = _human_value(float(est[i]), units[i])
            sg = _human_value(float(sig[i]), units[i])[0] if sig[i] is not None else math.nan
            row = f"  {name:8s} {u:>6s} {v:10.4g} {sg:9.3g}"
            if truth:
                tv = _human_value(float(truth[i]), units[i])[0]
                nerr = (v - tv) / sg if sg > 0 else math.nan
                row += f" {tv:10.4g} {nerr:9.2f}"
            lines.append(row)
    lines.append("")
    lines.append(f"Run time: {wall_s:.1f} s")
    lines.append(f"Products: {out_dir}/ (attitude.csv, calibration.csv, summary.json, solution/)")
    pngs = sorted(p.name for p in out_dir.glob("*.png"))
    if pngs:
        lines.append(f"Plots:    {', '.join(str(out_dir / p) for p in pngs)}")
    return "\n".join(lines)


PUBLISH_HELP = "the smoother also publishes the solution on its topics (ads/*)"
TRAJECTORY_HELP = "positions from this CSV (t, lat_deg, lon_deg, alt_m) instead of gps/fix"


def _trajectory_override(path: str | None) -> dict[str, Any] | None:
    """``--trajectory FILE`` -> the estimator parameter ``trajectory_file``."""
    return None if path is None else {"trajectory_file": str(Path(path))}


def cmd_estimate(args: argparse.Namespace) -> int:
    from rocket_ads import pipeline
    from rocket_ads.nodes.ros_util import signals_ignored

    record = Path(args.record)
    existed = record.exists() or record.is_symlink()  # refused by estimate, never removed
    try:
        summary = pipeline.estimate(
            Path(args.bag),
            record,
            params_file=None if args.params_file is None else Path(args.params_file),
            progress=_progress("estimate"),
            use_topics=not args.direct,
            overrides=_trajectory_override(args.trajectory),
            ros_args=args.ros_args,
        )
    except BaseException:
        # a run stopped before any of the flight reached the record (a missing topic, a
        # damaged bag) leaves no record behind: re-running after the fix is not refused;
        # one that holds filter steps is kept, closed with "complete": false
        with signals_ignored():
            if not existed and record.is_dir() and not _worth_keeping(record):
                shutil.rmtree(record, ignore_errors=True)
        raise
    print(f"estimate: record written to {args.record}")
    for key in ("steps", "init_t_ns", "n_reinit", "rejected"):
        if key in summary:
            print(f"  {key}: {summary[key]}")
    for w in summary.get("input_warnings") or []:
        print(f"  WARNING (input): {w}")
    return EXIT_OK


def cmd_smooth(args: argparse.Namespace) -> int:
    from rocket_ads.nodes.smoother import run_smoother

    t0 = time.monotonic()
    summary = run_smoother(
        Path(args.record),
        Path(args.out),
        plots=not args.no_plots,
        progress=_progress("smooth"),
        publish=args.publish,
        ros_args=args.ros_args,
    )
    print(format_report(summary, Path(args.out), time.monotonic() - t0))
    return EXIT_OK


def run_process(
    bag: Path,
    out: Path,
    *,
    params_file: Path | None = None,
    record: Path | None = None,
    through_topics: bool = False,
    plots: bool = True,
    trajectory: Path | None = None,
    publish: bool = False,
    ros_args: Sequence[str] = (),
) -> dict[str, Any]:
    """Estimate + smooth one bag into ``out`` (the main job); returns the summary.

    ``trajectory``: a trajectory file (:func:`rocket_ads.telemetry.read_trajectory`) with
    the positions, instead of the bag's ``gps/fix``; ``publish``: the smoother also publishes
    the solution on its topics; ``ros_args``: ``--ros-args ...`` for the nodes.
    """
    from rocket_ads import pipeline
    from rocket_ads.nodes.ros_util import signals_ignored
    from rocket_ads.nodes.smoother import SMOOTHER_PARAMETERS, run_smoother
    from rocket_ads.postflight.products import OutputDirError, check_out_dir

    try:  # before the run: it would fail only at the end, after the estimate
        out = check_out_dir(out, [bag, params_file, trajectory, record])  # absolute: "." named
    except OutputDirError as exc:
        raise CliError(str(exc)) from None
    keep = record is not None
    if record is None:
        out.parent.mkdir(parents=True, exist_ok=True)
        record = Path(tempfile.mkdtemp(prefix=f".{out.name}.record-", dir=out.parent)) / "record"
    try:
        est = pipeline.estimate(
            bag,
            record,
            params_file=params_file,
            progress=_progress("estimate"),
            use_topics=through_topics,
            overrides=_trajectory_override(None if trajectory is None else str(trajectory)),
            ros_args=ros_args,
            other_params=SMOOTHER_PARAMETERS,  # -p goes to both nodes
        )
        return run_smoother(
            record,
            out,
            plots=plots,
            progress=_progress("smooth"),
            publish=publish,
            ros_args=ros_args,
            other_params=est["node_parameters"],  # -p goes to both nodes
            record_kept=keep,
        )
    except BaseException:
        with signals_ignored():  # a second Ctrl-C must not cut the cleanup short
            if not keep and _worth_keeping(record):
                # nothing already written is lost: the (closed, "complete": false) record
                kept = _unique(out.parent / f"{out.name}.partial-record")
                try:
                    record.rename(kept)
                    print(f"process: the state record written so far is kept in {kept}",
                          file=sys.stderr)  # fmt: skip
                except OSError as exc:
                    print(f"process: could not keep the partial state record ({exc})",
                          file=sys.stderr)  # fmt: skip
        raise
    finally:
        if not keep:
            with signals_ignored():
                shutil.rmtree(record.parent, ignore_errors=True)


def _worth_keeping(record: Path) -> bool:
    """Whether a failed run's state record holds anything of the flight: filter steps, or
    messages at real stamps (its metas alone sit at log time 0 when no sample arrived, as
    when a required topic is missing)."""
    from rocket_ads import bag_io
    from rocket_ads.record import TOPIC_STEP

    if not record.exists():
        return False
    try:
        with bag_io.open_reader(record) as r:
            info = r.find_topic(TOPIC_STEP)
            return (info is not None and info.count > 0) or r.end_ns > 1
    except Exception:  # noqa: BLE001 - an unreadable record is worth keeping for a look
        return True


def _unique(path: Path) -> Path:
    """``path``, or ``path.1``, ``path.2`` ... whichever does not exist yet."""
    k, p = 0, path
    while p.exists():
        k += 1
        p = path.with_name(f"{path.name}.{k}")
    return p


def cmd_process(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    out = Path(args.out)
    summary = run_process(
        Path(args.bag),
        out,
        params_file=None if args.params_file is None else Path(args.params_file),
        record=None if args.record is None else Path(args.record),
        through_topics=args.through_topics,
        plots=not args.no_plots,
        trajectory=None if args.trajectory is None else Path(args.trajectory),
        publish=args.publish,
        ros_args=args.ros_args,
    )
    print(format_report(summary, out, time.monotonic() - t0))
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    bag = Path(args.bag)
    if not bag.exists():
        raise CliError(f"demo bag {bag} not found (run `make bags` to regenerate bags/)")
    print(f"rocket-ads demo: postflight reconstruction of {bag} -> {args.out}", flush=True)
    t0 = time.monotonic()
    summary = run_process(bag, Path(args.out))
    print(format_report(summary, Path(args.out), time.monotonic() - t0))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rocket-ads",
        description="Attitude reconstruction and in-flight calibration for spinning sounding "
        "rockets (29-state MEKF + RTS smoother).",
        epilog="estimate, smooth and process take ROS arguments last: --ros-args -r "
        "imu/data_raw:=/rocket/gyro -p name:=value ... (a -p value is overridden by "
        "--params-file and by the command's own options)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="write a truth-model flight (SCENARIOS.md) as a bag")
    s.add_argument("scenario", help="scenario name (rich, imef, caper) or a YAML file")
    s.add_argument("--out", required=True, help="output bag folder")
    s.add_argument("--seed", type=int, default=None, help="random seed (default: the YAML's)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    s.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    s.add_argument("--compress", action="store_true", help="compress MCAP chunks (zstd)")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("estimate", help="player + estimator nodes over a bag: the state record")
    e.add_argument("bag", help="input flight bag (INTERFACES.md topics)")
    e.add_argument("--record", required=True, help="state record bag to write")
    e.add_argument("--params-file", help="estimator ROS params file (config/estimator.yaml)")
    e.add_argument("--direct", action="store_true", help="estimator reads the bag itself")
    e.add_argument("--trajectory", help=TRAJECTORY_HELP)
    e.set_defaults(func=cmd_estimate)

    m = sub.add_parser("smooth", help="smoother node over a state record: postflight products")
    m.add_argument("record", help="state record bag written by `estimate`")
    m.add_argument("--out", required=True, help="output folder (written atomically)")
    m.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    m.add_argument("--publish", action="store_true", help=PUBLISH_HELP)
    m.set_defaults(func=cmd_smooth)

    r = sub.add_parser("process", help="estimate + smooth: the postflight solution of a bag")
    r.add_argument("bag", help="input flight bag")
    r.add_argument("--out", required=True, help="output folder (written atomically)")
    r.add_argument("--params-file", help="estimator ROS params file")
    r.add_argument("--record", help="keep the state record here (default: temporary)")
    r.add_argument("--through-topics", action="store_true", help="feed through the player")
    r.add_argument("--trajectory", help=TRAJECTORY_HELP)
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--publish", action="store_true", help=PUBLISH_HELP)
    r.set_defaults(func=cmd_process)

    d = sub.add_parser("demo", help="process the shipped sample flight and print the table")
    d.add_argument("--bag", default=str(_default_bag()), help="flight bag (default: bags/imef)")
    d.add_argument("--out", default="out/demo", help="output folder")
    d.set_defaults(func=cmd_demo)

    rp = sub.add_parser("report", help="accuracy report against the paper (REPORT.md + figures)")
    rp.add_argument("--out", required=True, help="output folder for REPORT.md and the figures")
    rp.add_argument("--quick", action="store_true", help="fewer seeds and runs (for CI)")
    rp.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds per scenario")
    rp.add_argument("--mc-runs", type=int, default=None, help="Monte Carlo runs per scenario")
    rp.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    rp.add_argument("--scheduler", default=None, help="Dask scheduler address (optional)")
    rp.add_argument("--update-readme", action="store_true", help="copy the table into README.md")
    rp.set_defaults(func=cmd_report)

    im = sub.add_parser("import", help="telemetry CSV -> flight bag (INTERFACES.md topics)")
    im.add_argument("telemetry", help="telemetry export (CSV)")
    im.add_argument("--map", required=True, help="column map YAML (see config/telemetry_map.yaml)")
    im.add_argument("--out", required=True, help="output bag folder (written atomically)")
    im.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    im.set_defaults(func=cmd_import)
    return p


def cmd_report(args: argparse.Namespace) -> int:
    from rocket_ads.analysis import report

    return int(report.run_report_command(args))


def cmd_import(args: argparse.Namespace) -> int:
    from rocket_ads import telemetry

    return int(telemetry.run_import_command(args))


def _default_bag() -> Path:
    from rocket_ads.resources import share_dirs

    for d in share_dirs():
        if (d / "bags" / "imef").exists():
            return d / "bags" / "imef"
    return Path("bags/imef")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rocket-ads`` console script.

    Everything from ``--ros-args`` on goes to the ROS nodes of ``estimate``, ``smooth`` and
    ``process`` (``-r imu/data_raw:=/rocket/gyro``, ``-p name:=value``, ``--params-file``).
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    args = parser.parse_args(argv)
    args.ros_args = ros_args
    if ros_args and args.command not in ("estimate", "smooth", "process"):
        parser.error(f"--ros-args applies to estimate, smooth and process, not {args.command}")
    from rocket_ads.nodes.ros_util import interrupt_exit_code, interrupt_signals

    try:
        with interrupt_signals():  # SIGTERM too runs the cleanup (temporary folders)
            return int(args.func(args))
    except KeyboardInterrupt as exc:
        print("rocket-ads: interrupted", file=sys.stderr)
        return interrupt_exit_code(exc)  # 130 Ctrl-C, 143 SIGTERM
    except (CliError, FileNotFoundError, ValueError, KeyError) as exc:
        print(f"rocket-ads {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # an unwritable output folder, a full disk, ...
        print(f"rocket-ads {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # noqa: BLE001 - the user gets one line, not a traceback
        name = type(exc).__name__
        if name.endswith("Error") and type(exc).__module__.startswith("rocket_ads"):
            print(f"rocket-ads {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        raise


if __name__ == "__main__":
    sys.exit(main())
