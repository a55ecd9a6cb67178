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
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_FAILED = 1


class CliError(Exception):
    """A problem the user can fix; printed without a traceback."""


def _progress(prefix: str) -> Callable[[float], None]:
    """A throttled progress printer on stderr: call with a fraction in [0, 1]."""
    state = {"last": -1.0, "t": 0.0}

    def show(frac: float) -> None:
        now = time.monotonic()
        if frac < 1.0 and now - state["t"] < 0.5:
            return
        state["t"] = now
        pct = int(100 * max(0.0, min(1.0, frac)))
        if pct != state["last"]:
            state["last"] = pct
            end = "\n" if frac >= 1.0 else "\r"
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rocket-ads",
        description="Attitude reconstruction and in-flight calibration for spinning sounding "
        "rockets (29-state MEKF + RTS smoother).",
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

    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rocket-ads`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("rocket-ads: interrupted", file=sys.stderr)
        return 130
    except (CliError, FileNotFoundError, ValueError, KeyError) as exc:
        print(f"rocket-ads {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - the user gets one line, not a traceback
        name = type(exc).__name__
        if name.endswith("Error") and type(exc).__module__.startswith("rocket_ads"):
            print(f"rocket-ads {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        raise


if __name__ == "__main__":
    sys.exit(main())
