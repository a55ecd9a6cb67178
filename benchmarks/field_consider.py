"""Would a consider covariance for the reference-field error make the smoother's bounds honest?

The truth model adds to IGRF a 50 nT ECI bias and a Gauss-Markov drift (MODEL.md 10) that no
filter state models; the shipped configuration covers it with a 300 nT TAM noise and TAM
random walks (MODEL.md 11).  That keeps the mean error near the bound
(``benchmarks/field_error.py``), but not the smoother's 3-sigma bounds: an ECI-fixed error
spins with the rocket in body axes, so the filter averages it as white noise while the
attitude error it causes does not average out.  On flights whose field error happens to
project badly the share of steps inside 3-sigma falls well below 95 % (matched model,
``field_error.enabled: false``: 99-100 % on every seed tried, RICH 5, 7, 8, IMEF 5-7, CAPER
5, 6, 8).

This script measures the remedy a Schmidt "consider" analysis gives, without changing the
29-state filter: the sensitivity ``D_k = d(smoothed attitude error)/d c`` (``(3, 3)`` per
step, rad/nT) of the shipped postflight filter and smoother (``pilot.filter_flight``,
``rts_smooth``) to a constant ECI offset ``c`` of its reference field, from three reruns
with the reference moved by ``--delta`` nT on one ECI axis each (one-sided differences of the
whole nonlinear pipeline, the two-pass start included); then the attitude covariance
``P_att + sigma_c^2 D D^T`` for each ``--sigmas`` value.  Printed per flight: the share of
steps from first sun + 5 s whose three attitude errors lie inside 3-sigma, the mean attitude
NEES (3 expected), the mean attitude sigma [deg]; first with the smoother's own ``P``, then
with each consider term; then the same for the final calibration (the last step's, where the
smoother's is the filter's; MODEL.md's coordinates, ``coordinates.to_model``; its sensitivity
from the same reruns): how many active states lie beyond 3 sigma of the truth, the farthest and its
|z|.

    .venv/bin/python benchmarks/field_consider.py [--scenarios rich imef caper]
        [--seeds 5] [--sigmas 50 70 90] [--delta 50] [--matched] [--workers 2]

``--matched`` runs the same flights with the field error off as well (does the term make the
bounds much too wide where there is no error?).

Measured (2026-12-18, 2 cores; the default run, 25 s wall, with ``--matched`` 96 s on one
worker, and ``--seeds 1 6 7 8``, 88 s on two), in 3-sigma / NEES, shipped and with a consider term
of 50 / 70 / 90 nT per ECI axis (15 flights):

    rich  1  0.961 /  5.0  -> 0.988 / 3.4   0.993 / 2.8   0.996 / 2.3
    rich  5  0.639 / 15.1  -> 0.848 / 8.8   0.941 / 6.5   0.981 / 5.0 (sigma 0.202 -> 0.238 deg)
    rich  6  0.965 /  6.1  -> 0.992 / 4.2   0.996 / 3.4   0.998 / 2.8
    rich  7  0.894 /  9.7  -> 0.977 / 5.9   0.991 / 4.4   0.996 / 3.5
    rich  8  0.871 /  8.7  -> 0.979 / 5.2   0.996 / 4.0   0.999 / 3.1
    imef  1  0.976 /  3.6  -> 0.995 / 2.5   0.999 / 2.0   1.000 / 1.7
    imef  5  0.761 /  7.7  -> 0.866 / 5.8   0.921 / 4.8   0.961 / 4.0 (sigma 0.265 -> 0.302)
    imef  6  0.959 /  5.7  -> 0.985 / 4.3   0.994 / 3.5   0.999 / 2.9
    imef  7  0.873 /  7.2  -> 0.950 / 5.2   0.982 / 4.2   0.995 / 3.4
    imef  8  0.948 /  4.6  -> 0.985 / 3.4   0.995 / 2.8   0.999 / 2.3
    caper 1  0.990 /  3.1  -> 0.997 / 2.3   0.999 / 2.0   0.999 / 1.7
    caper 5  0.982 /  4.1  -> 0.996 / 3.0   0.998 / 2.5   0.999 / 2.2
    caper 6  0.931 /  5.9  -> 0.980 / 4.3   0.992 / 3.5   0.996 / 2.9 (sigma 0.166 -> 0.213)
    caper 7  0.984 /  4.3  -> 0.996 / 3.2   0.998 / 2.7   0.999 / 2.3
    caper 8  0.960 /  5.2  -> 0.986 / 4.0   0.993 / 3.4   0.996 / 2.9
    matched model, seed 5: rich 0.989 / 2.4 -> 0.993 / 1.6 (90 nT), imef 0.998 / 1.9 -> 1.000 /
    1.2, caper 0.998 / 2.0 -> 1.000 / 1.3 (the shipped TAM noise already covers more than the
    sensor's; the term widens those bounds by the same 14-28 %)

Shipped, 7 of the 15 flights are below 95 % in 3-sigma (the lowest 64 %); with 90 nT none
(the lowest 96 %), for 11-28 % more sigma.  The bias alone (50 nT, the truth's) is not
enough where the drift, ~75 nT by the end of a 300 s flight at 200 Hz, dominates (RICH seed
5, IMEF seed 5).  The calibration: RICH seed 5's TAM scale factor ``lm_x``, 25.5 sigma off
the truth with the smoother's own ``P`` (5 states beyond 3 sigma), is inside with the term
(2 beyond: the DSS mounting ``phi_s``, ``psi_s``, 4.6 sigma, which the term does not
cover); IMEF and CAPER seed 5 have none beyond 3 sigma either way.

The products now carry this term with the sensitivity computed inside the filter
(``mekf.FilterResult.sens_plus``: ``D+ = (I - K H) D- - K H_c``, ``H_c = Sm A(q)`` on TAM rows,
``D- = Phi D+``) and the smoother (``SmootherResult.sens``: ``D_s = D+ + C (D_s,next -
Phi D+)``), ``sigma_c`` the smoother's ``reference_field_sigma`` (default 90 nT); the script
prints the same tables with it.  Measured side by side in one run (2026-12-18, ``--seeds 1 5
6 7 8``, 126 s wall on two workers): the in-filter consider sigma is the reruns' to a median
ratio of 0.976-1.001 per flight (5th-95th percentile 0.90-1.02; IMEF lowest, where the
linearisation leaves out most), and the shares in 3-sigma with 90 nT are the reruns' within
0.004 (IMEF seed 5: 0.957 against 0.961; every flight 0.957 or more); the final calibration
counts are the same but for RICH seed 8 at 70 nT (2 beyond 3 sigma against 1).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from rocket_ads.analysis.montecarlo import Runner, shipped_config, truth_at_steps  # noqa: E402
from rocket_ads.analysis.report import SETTLE_NS  # noqa: E402
from rocket_ads.attitude import error_vector  # noqa: E402
from rocket_ads.estimation.coordinates import to_model  # noqa: E402
from rocket_ads.estimation.mekf import prepare_inputs  # noqa: E402
from rocket_ads.estimation.pilot import filter_flight  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.estimation.state import CAL_NAMES  # noqa: E402
from rocket_ads.simulation.scenario import load_scenario  # noqa: E402
from rocket_ads.simulation.simulator import simulate  # noqa: E402

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Job:
    """One flight: scenario, seed, whether the truth has its field error, the offset [nT]."""

    scenario: str
    seed: int
    field_error: bool
    delta_nT: float


def consistency(e: F64, P: F64) -> tuple[float, float, float]:
    """``(share of steps with all three |e_i| <= 3 sigma_i, mean NEES, mean sigma [deg])``
    of attitude errors ``e`` ``(n, 3)`` [rad] against covariances ``P`` ``(n, 3, 3)``."""
    sig = np.sqrt(np.einsum("nii->ni", P))
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)
    inside = np.all(np.abs(e) <= 3.0 * sig, axis=1)
    return float(np.mean(inside)), float(np.mean(nees)), float(np.degrees(sig).mean())


def cal_cell(e: F64, P: F64, active: NDArray[np.bool_]) -> str:
    """One calibration cell (23 wide): how many active states lie beyond 3 sigma of the
    truth (errors ``e`` ``(26,)``, covariance ``P`` ``(26, 26)``), the farthest and its |z|."""
    idx = np.flatnonzero(active)
    z = np.abs(e[idx]) / np.sqrt(np.diag(P)[idx])
    far = int(np.argmax(z))
    return f"{int(np.sum(z > 3.0)):10d} {CAL_NAMES[idx[far]]:>7s} {z[far]:4.1f}"


def sensitivity(job: Job) -> tuple[F64, ...]:
    """``(e (n, 3) [rad], P_att (n, 3, 3), D (n, 3, 3) [rad/nT])`` from first sun + 5 s for
    one flight, then the final calibration's error, covariance and sensitivity ``(26,)``,
    ``(26, 26)``, ``(26, 3)`` and its active mask, then the in-filter sensitivities of the
    attitude and the final calibration (``SmootherResult.sens``, what the products use) (a
    worker job; module doc)."""
    ov = {} if job.field_error else {"field_error.enabled": False}
    sc = load_scenario(job.scenario, ov)
    fl = simulate(sc, seed=job.seed)
    inp = prepare_inputs(fl)
    cfg = shipped_config(sc)
    res, _ = filter_flight(inp, cfg)
    sm = rts_smooth(res)
    rows = np.flatnonzero(res.is_gyro)
    rows = rows[res.t_ns[rows] >= int(np.min(fl.sun_t_ns)) + SETTLE_NS]
    q_true, _, _ = truth_at_steps(fl, res.t_ns[rows])
    cal_m, P_m = to_model(sm.cal[-1], sm.P[-1])  # MODEL.md's coordinates, as the truth's
    assert P_m is not None
    cols, cal_cols = [], []
    for axis in range(3):
        off = np.zeros(3)
        off[axis] = job.delta_nT
        r2, _ = filter_flight(replace(inp, B_eci=inp.B_eci + off), cfg)
        s2 = rts_smooth(r2)
        j = np.searchsorted(r2.t_ns, res.t_ns[rows])
        if np.any(j >= r2.t_ns.size) or not np.array_equal(r2.t_ns[j], res.t_ns[rows]):
            raise RuntimeError(f"{job}: the rerun's steps differ (another start)")
        cols.append(error_vector(sm.q[rows], s2.q[j]) / job.delta_nT)
        cal_cols.append((to_model(s2.cal[-1])[0] - cal_m) / job.delta_nT)
    D = np.stack(cols, axis=2)
    e_cal = cal_m - fl.truth.calibration
    assert sm.sens is not None
    # the in-filter sensitivity of the final calibration in MODEL.md's coordinates (to_model is
    # nonlinear in the TAM-bias slots: a small step along each column)
    h = 1e-3
    Df_cal = np.stack(
        [(to_model(sm.cal[-1] + h * sm.sens[-1, 3:, a])[0] - cal_m) / h for a in range(3)], axis=1
    )
    return (error_vector(q_true, sm.q[rows]), sm.P[rows][:, :3, :3], D, e_cal,
            P_m[3:, 3:], np.stack(cal_cols, axis=1), sm.active[3:], sm.sens[rows, 0:3, :],
            Df_cal)  # fmt: skip


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["rich", "imef", "caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[5])
    ap.add_argument("--sigmas", nargs="+", type=float, default=[50.0, 70.0, 90.0])
    ap.add_argument("--delta", type=float, default=50.0, help="reference offset [nT]")
    ap.add_argument("--matched", action="store_true", help="also without the field error")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    jobs = [
        Job(sc, seed, fe, args.delta)
        for sc in args.scenarios
        for seed in args.seeds
        for fe in ([True, False] if args.matched else [True])
    ]
    labels = [f"{j.scenario} seed {j.seed}{'' if j.field_error else ' matched'}" for j in jobs]
    with Runner(args.workers) as runner:
        out = runner.map(sensitivity, jobs, labels)
    print("in 3-sigma / mean attitude NEES (3 expected) / mean sigma [deg], from first sun + 5 s")
    heads = ["shipped"] + [f"+ {s:g} nT" for s in args.sigmas]
    print(f"{'flight':22s} " + "".join(f"{h:>22s}" for h in heads))
    cal_lines, f_lines, fcal_lines, ratios = [], [], [], []
    for label, (e, P, D, e_cal, P_cal, D_cal, act, Df, Df_cal) in zip(labels, out, strict=True):
        for dd, dcal, lines, clines in ((D, D_cal, None, cal_lines), (Df, Df_cal, f_lines,
                                                                     fcal_lines)):  # fmt: skip
            cells = [consistency(e, P)]
            DD = np.einsum("nij,nkj->nik", dd, dd)
            cells += [consistency(e, P + s**2 * DD) for s in args.sigmas]
            line = f"{label:22s} " + "".join(f"{c[0]:8.3f} {c[1]:6.2f} {c[2]:6.3f}" for c in cells)
            if lines is None:
                print(line)
            else:
                lines.append(line)
            clines.append(
                f"{label:22s} "
                + "".join(
                    cal_cell(e_cal, P_cal + s**2 * dcal @ dcal.T, act) for s in [0, *args.sigmas]
                )
            )
        # the in-filter sensitivity against the reruns': the consider sigma each gives
        sr = np.sqrt(np.einsum("nij,nij->ni", D, D))
        sf = np.sqrt(np.einsum("nij,nij->ni", Df, Df))
        ratios.append(f"{label:22s} {np.median(sf / sr):8.3f} {np.percentile(sf / sr, 5):8.3f} "
                      f"{np.percentile(sf / sr, 95):8.3f}")  # fmt: skip
    print("\nthe same with the in-filter sensitivity (SmootherResult.sens: the products' term)")
    print(f"{'flight':22s} " + "".join(f"{h:>22s}" for h in heads))
    for line in f_lines:
        print(line)
    print("\nin-filter / rerun consider sigma per axis: median, 5th and 95th percentile")
    for line in ratios:
        print(line)
    print("\nfinal calibration (the smoother's = the filter's at the last step, MODEL.md's")
    print("coordinates): states beyond 3 sigma of the truth, the farthest and its |z|")
    print(f"{'flight':22s} " + "".join(f"{h:>23s}" for h in heads))
    for line in cal_lines:
        print(line)
    print("the same with the in-filter sensitivity")
    for line in fcal_lines:
        print(line)
    wall = time.perf_counter() - t0
    print(f"\n{len(jobs)} flights ({4 * len(jobs)} filter runs) in {wall:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
