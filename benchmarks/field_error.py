"""How much of the smoother's error is the truth-only reference-field error (issue 5).

The truth model adds to IGRF a 50 nT bias on each ECI axis plus a Gauss-Markov drift
(MODEL.md 10); no filter state models it (the shipped configuration covers it with a 300 nT
TAM noise and TAM random walks, MODEL.md 11).  This script flies the same seeds four times --
the shipped truth model, without the bias, without the drift, without either -- through the
shipped postflight filter and smoother (``rocket_ads.analysis.report.accuracy_flight``, the
report's job) and prints the smoother's mean total attitude error from first sun + 5 s per
seed, the means, and the flights above the smoother target
(``report.SMOOTHER_TARGET_DEG``: caper 0.32, rich 0.7, imef 0.8 deg).

Beside them, per seed of the shipped flight, the truth-linearised smoother bounds the report
computes (``accuracy_flight``: rms total angle ``sqrt(mean trace P_att)`` over the same window,
the sensors' true noise): ``bound 29``, the 29 states with a perfect reference field (what the
targets were set against), and ``+bias``, the field error's ECI bias added as three unknown
constants of prior sigma 50 nT (``baselines.field_bias_bound``: what an estimator that also
estimated the bias could reach; the drift only adds noise, so this is still a bound).
``--walk`` adds ``+walk``: the same with the drift as a random walk of the truth's 0.16 nT^2
per gyro sample (an approximation, not a bound: the truth's Gauss-Markov drift, 500 s time
constant, grows more slowly).  The 29-state filter has neither (MODEL.md 3).  A mean error is
about 0.9 times the rms of the same errors.

``--sun-line`` adds, per shipped flight, where the field error puts the smoother: ``about sun``
is the mean of its attitude error's component about the (ECI) sun line, ``projected`` the
mean rotation about the sun line that the truth's field error alone implies, ``d . (s x B) /
|s x B|^2`` at each TAM sample (``d`` the field error, ``B`` the IGRF field, ``s`` the sun),
over the same window.  The sun sensor fixes the two axes normal to the sun line; the rotation
about it comes from the field alone, so an estimator that does not know ``d`` carries that
rotation (no 29-state filter can estimate it: in body axes an ECI-fixed ``d`` spins with the
rocket).

    .venv/bin/python benchmarks/field_error.py [--scenarios caper] [--seeds 1 2 ... 12]
        [--workers 2] [--walk] [--sun-line]

Measured (2026-12-17, ``--scenarios caper rich --seeds 1 2 3 6 8 21 43 --walk --sun-line``,
2 cores, 291 s wall), smoother mean [deg]:

    caper seed  shipped  no bias  no drift   none  bound 29  +bias  +walk  about sun  projected
         1       0.254    0.243     0.270  0.233     0.274  0.289  0.301     +0.087     +0.098
         6       0.342    0.265     0.297  0.248     0.276  0.291  0.303     +0.213     +0.195
         8       0.322    0.270     0.282  0.248     0.267  0.281  0.295     +0.161     +0.170
        21       0.322    0.265     0.292  0.252     0.261  0.275  0.289     +0.160     +0.163
      mean (7)   0.297    0.255     0.283  0.242     0.269  0.284  0.297     +0.144     +0.141
    rich    43   0.786    0.730     0.621  0.580     0.694  0.703  0.714     -0.591     -0.205

On CAPER the flights above 0.32 are the ones whose field error projects farthest onto the
sun line, and the smoother's offset about it is that projection (within 0.02 deg on every
seed); without the field error (``none``) every one is at 0.25.  RICH's sun readings are
sparse (the roll only oscillates), so there the offset is larger than the projection and the
drift, not the bias, is the larger part (seed 43: 0.621 without the drift, 0.730 without the
bias).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402

from rocket_ads.analysis.baselines import field_bias_bound, truth_linearisation  # noqa: E402
from rocket_ads.analysis.montecarlo import (  # noqa: E402
    Runner,
    matched_model,
    shipped_config,
    truth_at_steps,
)
from rocket_ads.analysis.report import (  # noqa: E402
    FIELD_BIAS_SIGMA_NT,
    SETTLE_NS,
    SMOOTHER_TARGET_DEG,
    EvalSpec,
    accuracy_flight,
    bound_rms_deg,
)
from rocket_ads.attitude import attitude_matrix, error_vector  # noqa: E402
from rocket_ads.estimation.mekf import prepare_inputs  # noqa: E402
from rocket_ads.estimation.pilot import filter_flight  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.simulation.scenario import load_scenario  # noqa: E402
from rocket_ads.simulation.simulator import simulate, simulate_with_details  # noqa: E402

#: the truth's drift: 0.4 nT per gyro sample (MODEL.md 10) [nT^2 per step]
DRIFT_NT2 = 0.16

VARIANTS: dict[str, dict[str, object]] = {
    "shipped": {},
    "no bias": {"field_error.bias_nT": [0.0, 0.0, 0.0]},
    "no drift": {"field_error.gm_std_nT": 0.0},
    "none": {"field_error.enabled": False},
}


def walk_bound(spec: EvalSpec) -> float:
    """``+walk`` [deg] for one shipped flight (module doc; a worker job)."""
    sc = load_scenario(spec.scenario, dict(spec.overrides))
    fl = simulate(sc, seed=spec.seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, shipped_config(sc))
    rows = np.flatnonzero(res.is_gyro)
    settled = res.t_ns[rows] >= int(np.min(fl.sun_t_ns)) + SETTLE_NS
    lin = truth_linearisation(fl, inp, res, matched_model(sc)[1])
    lb = field_bias_bound(lin, fl, sigma_nT=FIELD_BIAS_SIGMA_NT, drift_nT2=DRIFT_NT2)
    return bound_rms_deg(lb, rows, settled)


def sun_line(spec: EvalSpec) -> tuple[float, float]:
    """``(about sun, projected)`` [deg] for one shipped flight (module doc; a worker job)."""
    sc = load_scenario(spec.scenario, dict(spec.overrides))
    fl, det = simulate_with_details(sc, seed=spec.seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, shipped_config(sc))
    start = int(np.min(fl.sun_t_ns)) + SETTLE_NS
    rows = np.flatnonzero(res.is_gyro)
    rows = rows[res.t_ns[rows] >= start]
    sm = rts_smooth(res, in_place=True)
    q_true, _, _ = truth_at_steps(fl, res.t_ns[rows])
    err_eci = np.einsum(  # body-axes error vector into ECI: A(q)^T e
        "nji,nj->ni", attitude_matrix(q_true), error_vector(q_true, sm.q[rows])
    )
    s = np.mean(inp.S_eci, axis=0)  # the sun moves < 0.02 deg over these flights
    s /= np.linalg.norm(s)
    sel = fl.mag_t_ns >= start
    c = np.cross(s, det.mag_b_igrf[sel])
    d = det.mag_b_true[sel] - det.mag_b_igrf[sel]
    projected = np.einsum("ij,ij->i", d, c) / np.einsum("ij,ij->i", c, c)
    return float(np.degrees(np.mean(err_eci @ s))), float(np.degrees(np.mean(projected)))


def fmt(column: str, value: float, signed: tuple[str, ...]) -> str:
    """One table cell: signed for the sun-line columns."""
    return f"{value:+10.3f}" if column in signed else f"{value:10.3f}"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=list(range(1, 13)))
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--walk", action="store_true", help="also the +walk column (module doc)")
    ap.add_argument("--sun-line", action="store_true", help="also the sun-line columns (doc)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    specs = [  # the bounds do not depend on the field error: only the shipped flight's
        EvalSpec(name, seed, ov, bounds=not ov)
        for name in args.scenarios
        for ov in VARIANTS.values()
        for seed in args.seeds
    ]
    labels = [f"{s.scenario} seed {s.seed} {s.overrides or 'shipped'}" for s in specs]
    shipped_specs = [EvalSpec(n, s) for n in args.scenarios for s in args.seeds]
    wspecs = shipped_specs if args.walk else []
    lspecs = shipped_specs if args.sun_line else []
    with Runner(args.workers) as runner:
        out = runner.map(accuracy_flight, specs, labels)
        walk = runner.map(walk_bound, wspecs, [f"{s.scenario} seed {s.seed} walk" for s in wspecs])
        line = runner.map(sun_line, lspecs, [f"{s.scenario} seed {s.seed} line" for s in lspecs])
    err = {
        (s.scenario, str(s.overrides), s.seed): r["smoother_mean_deg"] for s, r in zip(specs, out)
    }
    shipped = {(s.scenario, s.seed): r for s, r in zip(specs, out) if not s.overrides}
    walked = {(s.scenario, s.seed): w for s, w in zip(wspecs, walk)}
    lined = {(s.scenario, s.seed): v for s, v in zip(lspecs, line)}
    bkeys = {"bound 29": "bound_deg", "+bias": "bound_field_bias_deg"}
    if args.walk:
        bkeys["+walk"] = ""
    for name in args.scenarios:
        target = SMOOTHER_TARGET_DEG.get(name, float("inf"))
        print(f"\n{name}: smoother mean total attitude error [deg] (target <= {target:g})")
        signed = ("about sun", "projected") if args.sun_line else ()
        heads = [*VARIANTS, *bkeys, *signed]
        print("  seed " + "".join(f"{v:>10}" for v in heads))
        cols = {v: [err[(name, str(ov), s)] for s in args.seeds] for v, ov in VARIANTS.items()}
        for b, key in bkeys.items():
            cols[b] = [
                walked[(name, s)] if not key else shipped[(name, s)][key] for s in args.seeds
            ]
        for j, col in enumerate(signed):
            cols[col] = [lined[(name, s)][j] for s in args.seeds]
        for i, seed in enumerate(args.seeds):
            print(f"  {seed:4d} " + "".join(fmt(v, cols[v][i], signed) for v in heads))
        print("  mean " + "".join(fmt(v, float(np.mean(cols[v])), signed) for v in heads))
        print("  above" + "".join(f"{sum(e > target for e in cols[v]):10d}" for v in VARIANTS))
    print(f"\n{len(specs)} flights in {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
