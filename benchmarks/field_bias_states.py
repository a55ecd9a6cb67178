"""What three field-bias states would buy the smoother (issue 5; outside the 29-state model).

``benchmarks/field_error.py`` shows that the flights above their smoother targets are there
because of the truth-only reference-field error (50 nT ECI bias + Gauss-Markov drift,
MODEL.md 10), and ``baselines.field_bias_bound`` that a smoother which also modelled the bias
could, linearised about the truth, get close to the 29-state bound.  This script tests the
estimator itself: a dense numpy MEKF + RTS smoother (MODEL.md 5-7) whose state is the 29 of
MODEL.md 3 plus the ECI field bias ``c`` (3), with

    h_TAM = Sm (A(q) (B_eci + c) + b),     dh/dc = Sm A(q)   (at the estimate),
    c_{k+1} = c_k + w_k,   w_k ~ N(0, drift I3)   (the drift as a random walk),
    c_0 ~ N(0, sigma_c^2 I3)

run with the sensors' true noise (``montecarlo.matched_model``: ``s_tam`` 190 nT, no TAM
random walks; those were allowances for the field error the new states now model) from the
shipped two-pass start (``pilot.pilot_start``), rows at the running estimate.  Per seed it
prints the shipped postflight smoother's mean total attitude error from first sun + 5 s
(``report.accuracy_flight``), the same dense filter without the three states (the matched
noise alone) and with them, and the estimated bias (the truth's is +50 nT on each axis).

The MODEL.md contract is 29 states (the state record, the nodes and the products carry
them), so this is an experiment, not a mode of the estimator.  It first verifies the dense
loop (``--skip-check`` to skip): without the extra states and with the shipped configuration
it must reproduce ``rts_smooth(run_filter(...))`` from the same start.

Measured (2026-12-16, CAPER seeds 1-6, 8, 21; smoother mean [deg]): shipped 0.293, matched
noise alone 0.283, with the states 0.281 (flights above 0.32: 3 / 2 / 1); bias estimates
scatter about +-50 nT around zero (truth +50); ``--drift 0`` 0.291 (3 above).  RICH seed 43:
0.786 / 0.774 / 0.791.  IMEF seed 5: 0.752 / 5.66 (no TAM walks: the field error drives the TAM
states off, MODEL.md 11) / 0.620.  The truth-linearised bound with the bias unknown promises
more (CAPER mean about 0.25); linearised at its estimate the filter does not get there.

    .venv/bin/python benchmarks/field_bias_states.py [--scenarios caper]
        [--seeds 1 2 3 4 5 6 8 21] [--drift 0.16] [--sigma-c 50] [--workers 2] [--skip-check]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from rocket_ads.analysis.montecarlo import (  # noqa: E402
    Runner,
    matched_model,
    shipped_config,
    truth_at_steps,
)
from rocket_ads.analysis.report import (  # noqa: E402
    SETTLE_NS,
    SMOOTHER_TARGET_DEG,
    EvalSpec,
    accuracy_flight,
)
from rocket_ads.attitude import attitude_matrix, error_angle, fold_in, normalize, propagate  # noqa: E402
from rocket_ads.estimation.discretization import assemble, discretize  # noqa: E402
from rocket_ads.estimation.mekf import (  # noqa: E402
    FilterConfig,
    FilterInputs,
    _build_events,
    kernel_constants,
    prepare_inputs,
    run_filter,
)
from rocket_ads.estimation.pilot import pilot_start  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402
from rocket_ads.estimation.state import CAL_B, CAL_BETA, CAL_MG, CAL_MM, CAL_MS, N_STATE  # noqa: E402
from rocket_ads.sensors.gyro import corrected_rate  # noqa: E402
from rocket_ads.sensors.magnetometer import (  # noqa: E402
    sm_matrix,
    tam_jacobian_output,
    tam_predict_output,
)
from rocket_ads.sensors.sun_sensor import (  # noqa: E402
    dss_jacobian,
    dss_predict,
    plane_jacobian,
    plane_predict,
    plane_variance,
    sun_in_sensor,
)
from rocket_ads.simulation.scenario import load_scenario  # noqa: E402
from rocket_ads.simulation.simulator import simulate  # noqa: E402

F64 = NDArray[np.float64]


def dense_smoother(
    inputs: FilterInputs,
    cfg: FilterConfig,
    start: tuple[int, F64],
    field_bias: bool,
    sigma_c: float = 50.0,
    drift: float = 0.16,
) -> tuple[NDArray[np.int64], NDArray[np.bool_], F64, F64]:
    """Dense MEKF + RTS (MODEL.md 7) with or without the three field-bias states.

    Args:
        inputs, cfg: as ``run_filter``;  start: ``(t_ns, q)`` as ``run_filter(init=...)``.
        field_bias: append ``c`` (module doc);  sigma_c [nT], drift [nT^2 per step].

    Returns:
        step stamps ``(S,)``, gyro-step mask ``(S,)``, smoothed attitude ``(S, 4)``,
        smoothed field bias ``(S, 3)`` (zeros without it) [nT].
    """
    na = 3 if field_bias else 0
    n = N_STATE + na
    gt = np.sort(inputs.gyro_t_ns)
    dg = np.diff(gt)
    ca = kernel_constants(cfg, float(np.median(dg[dg > 0])) * 1e-9)
    ev = _build_events(inputs, int(start[0]), cfg.gyro_regressor, None)
    S = ev.step_t.size
    held = int(np.searchsorted(gt, ev.step_t[0], side="right")) - 1
    w_meas = ev.gyro[held].copy()
    q, c = normalize(np.asarray(start[1], float)), np.zeros(3)
    cal, P0 = cfg.internal_prior(None)
    P = np.zeros((n, n))
    P[:N_STATE, :N_STATE] = P0
    P[N_STATE:, N_STATE:] = np.eye(na) * sigma_c**2
    act = np.concatenate([ca["act"] > 0.0, np.ones(na, bool)])
    T0, de_off = ca["T0"], ca["de_off"]
    x_minus = np.zeros((S, 4 + 26 + 3))  # a-priori q, cal, c
    P_minus, P_plus, phi = np.zeros((S, n, n)), np.zeros((S, n, n)), np.zeros((S, n, n))
    dx_plus = np.zeros((S, n))
    for k in range(S):
        x_minus[k] = np.concatenate([q, cal, c])
        P_minus[k] = P
        if ev.step_gyro[k] >= 0:
            held = int(ev.step_gyro[k])
            w_meas = ev.gyro[held].copy()
        dx = np.zeros(n)
        used = False

        def update(H: F64, nu: F64, r: float, gate: float) -> bool:
            nonlocal P, dx
            H = np.where(act[None, :], H, 0.0)
            Sk = H @ P @ H.T + r * np.eye(H.shape[0])
            if gate > 0.0 and float(nu @ np.linalg.solve(Sk, nu)) > gate:
                return False
            K = np.linalg.solve(Sk, H @ P).T
            K[~act] = 0.0
            IKH = np.eye(n) - K @ H
            P = IKH @ P @ IKH.T + r * K @ K.T
            P = 0.5 * (P + P.T)
            dx = dx + K @ nu
            return True

        m_m, b = cal[CAL_MM], cal[CAL_B]
        for j in range(ev.mag_lo[k], ev.mag_hi[k]):
            B = ev.B_eci[j] + c
            H = np.zeros((3, n))
            H[:, :N_STATE] = tam_jacobian_output(q, B, m_m, b)  # the filter's c = Sm b
            if field_bias:
                H[:, N_STATE:] = sm_matrix(m_m) @ attitude_matrix(q)
            nu = ev.mag[j] - tam_predict_output(q, B, m_m, b) - H @ dx
            used |= update(H, nu, ca["r_tam"], ca["tam_gate"])
        for j in range(ev.sun_lo[k], ev.sun_hi[k]):
            ms = cal[CAL_MS].copy()
            ms[4] += de_off
            h1 = float(dss_predict(q, ev.S_eci[j], ms, T0))
            if not (np.isfinite(h1) and float((T0 @ attitude_matrix(q) @ ev.S_eci[j])[2]) > 0):
                continue
            H = np.zeros((1, n))
            H[0, :N_STATE] = dss_jacobian(q, ev.S_eci[j], ms, T0)
            ok = update(H, np.array([ev.sun[j] - h1]) - H @ dx, ca["r_dss"], ca["dss_gate"])
            used |= ok
            if ok and ca["plane_dt"] > 0.0:
                s = sun_in_sensor(q, ev.S_eci[j], ms[:3], T0)
                w_b = w_meas - cal[CAL_BETA]
                r_pl = float(plane_variance(s, w_b, T0, ca["plane_dt"], ca["plane_floor"]))
                H = np.zeros((1, n))
                H[0, :N_STATE] = plane_jacobian(q, ev.S_eci[j], ms, T0)
                nu = np.array([-float(plane_predict(q, ev.S_eci[j], ms, T0))]) - H @ dx
                update(H, nu, r_pl, 0.0)
        dx = np.where(act, dx, 0.0)
        dx_plus[k] = dx
        if used:
            q, cal = fold_in(q, dx[:3]), cal + dx[3:N_STATE]
            if field_bias:
                c = c + dx[N_STATE:]
        P_plus[k] = P
        w_reg = ev.gyro_reg[held]
        w_hat = w_meas + (corrected_rate(w_reg, cal[CAL_MG], cal[CAL_BETA]) - w_reg)
        if k < S - 1:
            dt = (int(ev.step_t[k + 1]) - int(ev.step_t[k])) * 1e-9
            Phi29, Q29 = assemble(*discretize(w_hat, w_reg, dt, ca["qc"]))
            phi[k] = np.eye(n)
            phi[k][:N_STATE, :N_STATE] = Phi29
            Q = np.zeros((n, n))
            Q[:N_STATE, :N_STATE] = Q29
            Q[N_STATE:, N_STATE:] = np.eye(na) * drift
            q = normalize(propagate(q, w_hat, dt))
            P = phi[k] @ P @ phi[k].T + Q
            P = 0.5 * (P + P.T)
    # RTS, the smoothed error relative to the a-priori estimate (MODEL.md 7)
    q_s, c_s = np.zeros((S, 4)), np.zeros((S, 3))
    e = dx_plus[-1]
    for k in range(S - 1, -1, -1):
        if k < S - 1:
            C = np.linalg.solve(P_minus[k + 1], phi[k] @ P_plus[k]).T  # P+ Phi^T (P-)^-1
            e = dx_plus[k] + C @ e
        q_s[k] = fold_in(x_minus[k, :4], e[:3])
        c_s[k] = x_minus[k, 30:] + e[N_STATE:] if field_bias else 0.0
    return ev.step_t, ev.step_gyro >= 0, q_s, c_s


def flight_job(item: tuple[str, int, float, float]) -> dict[str, Any]:
    """Shipped smoother, dense filter without / with the field-bias states (a worker job)."""
    name, seed, sigma_c, drift = item
    shipped = accuracy_flight(EvalSpec(name, seed))["smoother_mean_deg"]
    sc = load_scenario(name, {})
    fl = simulate(sc, seed=seed)
    inp = prepare_inputs(fl)
    ship = shipped_config(sc)
    ps = pilot_start(inp, ship, ship.pilot_window_s)
    cfg = matched_model(sc)[1]
    out: dict[str, Any] = {"scenario": name, "seed": seed, "shipped": shipped}
    for key, fb in (("matched noise", False), ("+ field-bias states", True)):
        t, is_g, q_s, c_s = dense_smoother(inp, cfg, (ps.t_ns, ps.q), fb, sigma_c, drift)
        q_true, _, _ = truth_at_steps(fl, t)
        m = is_g & (t >= int(np.min(fl.sun_t_ns)) + SETTLE_NS)
        out[key] = float(np.degrees(error_angle(q_true, q_s))[m].mean())
        if fb:
            out["c"] = c_s[0]
    return out


def check() -> float:
    """Largest attitude difference [deg] between the dense loop (no extra states, shipped
    configuration) and ``rts_smooth(run_filter(...))`` from the same start, 60 s of CAPER."""
    sc = load_scenario("caper", {"duration_s": 60.0})
    inp = prepare_inputs(simulate(sc, seed=1))
    cfg = shipped_config(sc)
    ps = pilot_start(inp, cfg, 20.0)
    res = run_filter(inp, cfg, init=(ps.t_ns, ps.q))
    sm = rts_smooth(res)
    t, _, q_s, _ = dense_smoother(inp, cfg, (ps.t_ns, ps.q), False)
    if not np.array_equal(t, res.t_ns):
        raise SystemExit("check: the dense loop's steps differ from run_filter's")
    return float(np.degrees(error_angle(sm.q, q_s)).max())


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["caper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6, 8, 21])
    ap.add_argument("--drift", type=float, default=0.16, help="bias walk [nT^2 per step]")
    ap.add_argument("--sigma-c", type=float, default=50.0, help="bias prior sigma [nT]")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--skip-check", action="store_true", help="do not verify the dense loop")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if not args.skip_check:
        d = check()
        print(f"check: dense loop vs rts_smooth(run_filter): max attitude difference {d:.2e} deg")
        if not d < 1e-6:
            return 1
    items = [(n, s, args.sigma_c, args.drift) for n in args.scenarios for s in args.seeds]
    with Runner(args.workers) as runner:
        out = runner.map(flight_job, items, [f"{n} seed {s}" for n, s, _, _ in items])
    keys = ("shipped", "matched noise", "+ field-bias states")
    for name in args.scenarios:
        rows = [r for r in out if r["scenario"] == name]
        target = SMOOTHER_TARGET_DEG.get(name, float("inf"))
        print(f"\n{name}: smoother mean total attitude error [deg] (target <= {target:g}); "
              f"bias prior {args.sigma_c:g} nT, walk {args.drift:g} nT^2/step")  # fmt: skip
        print("  seed" + "".join(f"{k:>21}" for k in keys) + "   estimated bias [nT]")
        for r in rows:
            c = " ".join(f"{v:6.1f}" for v in r["c"])
            print(f"  {r['seed']:4d}" + "".join(f"{r[k]:21.3f}" for k in keys) + f"   {c}")
        print("  mean" + "".join(f"{np.mean([r[k] for r in rows]):21.3f}" for k in keys))
        print("  above" + "".join(f"{sum(r[k] > target for r in rows):20d} " for k in keys))
    print(f"\n{len(items)} flights in {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
