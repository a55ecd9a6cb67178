"""Speed and memory of the RTS smoother (``rocket_ads.estimation.smoother.rts_smooth``).

Builds a synthetic filter record of ``--steps`` steps (default 260,000: a 1300 s flight at
200 Hz) with realistic structure -- a spinning ``Phi`` (36 rad/s, 5 ms steps), Van Loan-like
``Q`` and covariances spanning rad to nT scales -- runs the numba backward pass once on a small
input to JIT-compile it (or load it from the cache), then times the full pass and prints
steps/s and the peak RSS of the whole process (input arrays included).

Steps/s is given for wall time and for the process's CPU time (user + system): on a shared
machine the wall figure mostly measures the other processes.  OpenBLAS is pinned to one
thread (the kernel is single-threaded; its 29 x 29 BLAS calls would not thread anyway).

    .venv/bin/python benchmarks/smoother_speed.py [--steps N] [--in-place] [--active 29|6]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: before numpy loads OpenBLAS
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from rocket_ads.attitude import identity  # noqa: E402
from rocket_ads.estimation.smoother import rts_smooth  # noqa: E402

F64 = NDArray[np.float64]


@dataclass
class SyntheticRecord:
    """A filter record with the fields ``rts_smooth`` reads (see ``FilterResultLike``)."""

    t_ns: NDArray[np.int64]
    is_gyro: NDArray[np.bool_]
    q_minus: F64
    cal_minus: F64
    dx_plus: F64
    P_plus: F64
    phi_top: F64
    q_top: F64
    q_diag: F64
    active: NDArray[np.bool_]
    sens_plus: F64 | None = None


def _rot(w: F64, dt: float) -> F64:
    """``exp(-[w x] dt)`` for each row of ``w`` (Rodrigues), ``(S, 3, 3)``."""
    th = np.linalg.norm(w, axis=1) * dt
    k = w / np.linalg.norm(w, axis=1, keepdims=True)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - np.transpose(K, (0, 2, 1))
    s, c = np.sin(-th)[:, None, None], np.cos(-th)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def synthetic_record(
    steps: int, n_active: int = 29, seed: int = 1, sens: bool = True
) -> SyntheticRecord:
    """A synthetic ``steps``-step record (see the module docstring); with ``sens`` a
    field-offset sensitivity ``sens_plus`` too (the smoother then smooths it)."""
    rng = np.random.default_rng(seed)
    dt = 0.005
    scales = np.array(
        [1e-2] * 3 + [1e-3] * 3 + [1e-3] * 6 + [1e-3] * 9 + [50.0] * 3 + [1e-2] * 3 + [2.0, 10.0]
    )
    active = np.zeros(29, dtype=bool)
    active[:n_active] = True
    A = rng.standard_normal((29, 29))
    C = A @ A.T / 29 + 0.5 * np.eye(29)
    P0 = C * np.outer(scales, scales) * active[:, None] * active[None, :]
    w = np.column_stack(
        [np.full(steps, 36.0), 0.3 * np.sin(np.arange(steps) * 0.01), 0.2 * np.ones(steps)]
    )
    phi_top = np.zeros((steps, 3, 29))
    phi_top[:, :, 0:3] = _rot(w, dt)
    phi_top[:, :, 3:6] = -dt * np.eye(3)
    phi_top[:, 0, 7], phi_top[:, 0, 8], phi_top[:, 0, 9] = dt * w[:, 2], dt * w[:, 1], dt * w[:, 0]
    phi_top[:, 1, 6], phi_top[:, 1, 10] = dt * w[:, 2], dt * w[:, 1]
    phi_top[:, 2, 11] = dt * w[:, 2]
    q_top = np.zeros((steps, 3, 29))
    q_top[:, :, 0:3] = (0.02**2 * dt) * np.eye(3)
    q_top[:, :, 3:6] = (-0.5 * 1e-8 * dt * dt) * np.eye(3)
    q_diag = np.zeros((steps, 26))
    q_diag[:, 0:3] = 1e-8 * dt
    q_diag[:, 18:21] = 25.0 * dt
    q_diag *= active[3:]
    q_top *= active
    P_plus = np.empty((steps, 29, 29))
    f = 1.0 + 0.1 * np.sin(np.arange(steps) * 1e-3)
    np.multiply(P0[None, :, :], f[:, None, None], out=P_plus)
    dx = np.zeros((steps, 29))
    dx[::200] = rng.standard_normal((dx[::200].shape[0], 29)) * scales * 0.1 * active
    return SyntheticRecord(
        t_ns=np.arange(steps, dtype=np.int64) * 5_000_000 + 1_700_000_000_000_000_000,
        is_gyro=np.ones(steps, dtype=bool),
        q_minus=identity((steps,)),
        cal_minus=np.zeros((steps, 26)),
        dx_plus=dx,
        P_plus=P_plus,
        phi_top=phi_top,
        q_top=q_top,
        q_diag=q_diag,
        active=active,
        sens_plus=(
            rng.standard_normal((steps, 29, 3)) * (scales * active)[None, :, None] * 1e-3
            if sens
            else None
        ),
    )


def peak_rss_gb() -> float:
    """Peak resident set size of this process [GB] (Linux ``ru_maxrss`` is in kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=260_000)
    ap.add_argument("--active", type=int, default=29, choices=(6, 29))
    ap.add_argument("--in-place", action="store_true", help="overwrite P_plus with P_{k|N}")
    args = ap.parse_args(argv)

    rts_smooth(synthetic_record(50, args.active))  # JIT warm-up (or cache load)
    print(f"steps            {args.steps}")
    print(f"active states    {args.active}")
    print(f"in_place         {args.in_place}")
    # without and with the field-offset sensitivity, alternately (a noisy machine), twice
    for sens in (False, True, False, True):
        t0 = time.perf_counter()
        rec = synthetic_record(args.steps, args.active, sens=sens)
        t_build = time.perf_counter() - t0
        gyro = np.zeros((args.steps, 3))
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.perf_counter()
        sm = rts_smooth(rec, gyro, in_place=args.in_place)
        t_run = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        user, system = r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime
        c_run = user + system
        assert np.isfinite(sm.sigma).all() and (sm.sens is not None) == sens
        print(f"-- {'with' if sens else 'without'} the sensitivity (input build {t_build:.2f} s)")
        print(f"rts_smooth       {t_run:.2f} s wall, {user:.2f} s user + {system:.2f} s system CPU")
        print(
            f"steps/s          {args.steps / t_run:,.0f} (wall), "
            f"{args.steps / c_run:,.0f} (CPU time)"
        )
        del rec, sm
    print(f"peak RSS         {peak_rss_gb():.2f} GB (whole process, inputs included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
