"""Regenerate the sample flights in ``bags/`` from the simulator (``make bags``).

The committed bags are exactly what this script writes: ``test/test_shipped_bags.py``
regenerates them into a temporary folder and compares the decoded content.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class SampleBag:
    """One shipped flight: scenario, seed and overrides (e.g. a shorter duration)."""

    name: str
    scenario: str
    seed: int
    overrides: tuple[tuple[str, object], ...] = ()


SAMPLE_BAGS: tuple[SampleBag, ...] = (
    SampleBag("imef", "imef", 1),
    SampleBag("caper", "caper", 1),
    SampleBag("rich", "rich", 1),
)


def build(sample: SampleBag, out: Path) -> None:
    """Simulate ``sample`` and write it as a compressed MCAP bag at ``out``."""
    from rocket_ads import bag_io
    from rocket_ads.simulation import load_scenario, simulate

    scenario = load_scenario(sample.scenario, dict(sample.overrides))
    flight = simulate(scenario, seed=sample.seed)
    bag_io.write_flight(flight, out, storage="mcap", compress=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=REPO / "bags", help="folder for the bags")
    ap.add_argument("names", nargs="*", help="bags to build (default: all)")
    args = ap.parse_args(argv)
    wanted = set(args.names) or {b.name for b in SAMPLE_BAGS}
    for sample in SAMPLE_BAGS:
        if sample.name not in wanted:
            continue
        t0 = time.monotonic()
        dest = args.out / sample.name
        if dest.exists():
            import shutil

            shutil.rmtree(dest)
        build(sample, dest)
        size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())
        print(f"{sample.name}: {size / 1e6:.1f} MB in {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
