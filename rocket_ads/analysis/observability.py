"""Observability Gramian (MODEL.md section 9, P-48) and a Cramer-Rao-type attitude bound.

Conventions (those of the filter's per-step records, :mod:`rocket_ads.estimation.mekf`):
step ``k`` has stamp ``t_k``; the measurements of step ``k`` are linearised there;
``phi_top[k]`` (3, n) are rows 0-2 of ``Phi_k`` (``t_k -> t_{k+1}``; rows 3.. are the
identity), ``q_top[k]`` rows 0-2 of ``Q_k`` and ``q_diag[k]`` the diagonal of its calibration
block (:func:`rocket_ads.estimation.discretization.assemble`).  ``n`` is 29 for the MEKF; the
functions accept any ``n >= 3`` with that structure.

Transition products
-------------------
With ``Phi_k = [[R_k, B_k], [0, I]]`` (``R_k`` 3x3, ``B_k`` 3x(n-3)) the cumulative product
keeps the block form, ``Phi(t_k, t_0) = Phi_{k-1} ... Phi_0 = [[Rc_k, Bc_k], [0, I]]`` with

    Rc_0 = I,  Bc_0 = 0,     Rc_{k+1} = R_k Rc_k,     Bc_{k+1} = R_k Bc_k + B_k

so only its top rows ``T_k = [Rc_k, Bc_k]`` (3, n) are carried (:func:`transition_products`).

Gramian
-------
For measurement rows ``h_i`` (1, n) at steps ``k_i`` with variances ``r_i``
(:func:`observability_gramian`):

    g_i = h_i Phi(t_{k_i}, t_0) = h_i[0:3] T_{k_i} + [0, h_i[3:]]
    W      = sum_i g_i^T g_i                    (P-48, raw: depends on units)
    W_info = sum_i g_i^T g_i / r_i              (Fisher information of x(t_0))
    W_norm = P0^1/2 W_info P0^1/2               (prior-normalised, unit free)

``P0^1/2`` is the symmetric square root (``eigh``), so for a diagonal ``P0`` the coordinates of
``W_norm`` are the states in units of their prior sigma and a singular vector's components
name states directly.  ``W_norm`` has eigenvalue ``lambda`` in a direction whose posterior
variance, relative to the prior, is ``1 / (1 + lambda)`` (no process noise): ``lambda << 1``
means the data add little to the prior there.  Only the rows are propagated (``g_i``, (M, n));
no ``n x n`` transition matrix is stored.

Rank is the number of singular values above ``rtol * s_max`` with the default
``rtol = n * eps(float64)`` (the convention of ``numpy.linalg.matrix_rank``); the condition
number is ``s_max / s_min`` (``inf`` for a singular matrix).  The raw Gramian mixes rows in
nT (TAM, ~5e4 nT/rad on the attitude) with rows in px (DSS, 1 px/px on ``b_s``), so its
condition number easily exceeds ``1 / (n eps)`` and its plain rank then drops below ``n`` for
numerical, not structural, reasons; every form therefore also reports the rank of its
Jacobi-equilibrated matrix ``diag(W)^-1/2 W diag(W)^-1/2`` (unit free in the states).

Attitude lower bound
--------------------
:func:`information_lower_bound` evaluates the fixed-interval smoother covariance of the
linearised system (the Cramer-Rao bound of the linear-Gaussian model) along a given
linearisation (the true trajectory with the true calibration, rows from
:func:`measurement_rows`), in the two-filter form:

* forward covariance filter (a-priori ``P-_k``, scalar sequential updates
  ``P <- P - (P h)(P h)^T / (h P h^T + r)``, structured propagation
  ``P- = Phi P+ Phi^T + Q`` in ``O(3 n^2)``);
* backward information filter of the measurements at ``k..N`` alone (no prior),
  ``Y_k = Ybar_k + sum_{i at k} h_i^T h_i / r_i`` and
  ``Ybar_{k-1} = Phi_{k-1}^T (I + Y_k Q_{k-1})^-1 Y_k Phi_{k-1}``
  (``= Phi^T (Y^-1 + Q)^-1 Phi`` without requiring ``Y`` or ``Q`` to be invertible);
* combination ``P_{k|N} = (P-_k^-1 + Y_k)^-1 = (I + P-_k Y_k)^-1 P-_k``, of which only the
  columns 0-2 are solved for (3 right-hand sides).

This equals the RTS covariance recursion of MODEL section 7 and never inverts ``P``.  The
problem is first scaled by ``D = diag(sqrt(diag P0))`` (``x' = D^-1 x``) so that nT and rad
states are commensurate.  Memory stays ``O(sqrt(S) n^2)``: the forward pass keeps ``P-`` at
checkpoints every ``~sqrt(S)`` steps and the backward pass recomputes one segment at a time
(two forward passes, one backward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.estimation.state import CAL_B, CAL_MM, CAL_MS, N_STATE, STATE_NAMES
from rocket_ads.sensors.magnetometer import tam_jacobian
from rocket_ads.sensors.sun_sensor import dss_jacobian, plane_jacobian

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

__all__ = [
    "GramianForm",
    "GramianResult",
    "LowerBound",
    "MeasurementRows",
    "WeakDirection",
    "forward_covariance_end",
    "information_lower_bound",
    "measurement_rows",
    "observability_gramian",
    "propagated_rows",
    "transition_products",
]


# ============================================================================ numba kernels


@numba.njit(cache=True)
def _advance(T: F64, ph: F64) -> None:  # pragma: no cover - numba
    """``T <- top rows of Phi_k [[T], [0, I]]`` in place (``T``, ``ph``: (3, n))."""
    n = T.shape[1]
    tmp = np.empty((3, n))
    for i in range(3):
        for j in range(n):
            acc = 0.0
            for m in range(3):
                acc += ph[i, m] * T[m, j]
            tmp[i, j] = acc
    for i in range(3):
        for j in range(3, n):
            tmp[i, j] += ph[i, j]
    T[:, :] = tmp


@numba.njit(cache=True)
def _transition_kernel(phi_top: F64, out: F64) -> None:  # pragma: no cover - numba
    S, _, n = phi_top.shape
    T = np.zeros((3, n))
    for i in range(3):
        T[i, i] = 1.0
    for k in range(S):
        out[k] = T
        if k < S - 1:
            _advance(T, phi_top[k])


@numba.njit(cache=True)
def _rows_kernel(phi_top: F64, H: F64, step: I64, k0: int, G: F64) -> None:  # pragma: no cover
    """``G[i] = H[i] Phi(t_{step[i]}, t_{k0})`` for rows sorted by ``step`` (all >= k0)."""
    n = H.shape[1]
    T = np.zeros((3, n))
    for i in range(3):
        T[i, i] = 1.0
    k = k0
    for r in range(H.shape[0]):
        while k < step[r]:
            _advance(T, phi_top[k])
            k += 1
        for j in range(n):
            acc = H[r, j] if j >= 3 else 0.0
            for m in range(3):
                acc += H[r, m] * T[m, j]
            G[r, j] = acc


@numba.njit(cache=True)
def _update(P: F64, H: F64, rvar: F64, r0: int, r1: int) -> None:  # pragma: no cover - numba
    """Sequential scalar Kalman covariance updates ``P <- P - u u^T / (h u + r)``."""
    n = P.shape[0]
    u = np.empty(n)
    for r in range(r0, r1):
        s = rvar[r]
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * H[r, j]
            u[i] = acc
            s += H[r, i] * acc
        for i in range(n):
            ui = u[i] / s
            for j in range(n):
                P[i, j] -= ui * u[j]
        for i in range(n):  # exact symmetry
            for j in range(i + 1, n):
                v = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v


@numba.njit(cache=True)
def _propagate(P: F64, ph: F64, qt: F64, qd: F64) -> None:  # pragma: no cover - numba
    """``P <- Phi P Phi^T + Q`` with ``Phi = [[ph], [0, I]]``, ``Q`` from ``qt``, ``qd``."""
    n = P.shape[0]
    A = np.empty((3, n))  # rows 0-2 of Phi P
    for i in range(3):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += ph[i, m] * P[m, j]
            A[i, j] = acc
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(n):
                acc += A[i, m] * ph[j, m]
            P[i, j] = acc
    for i in range(3):
        for j in range(3, n):
            P[i, j] = A[i, j]
            P[j, i] = A[i, j]
    for i in range(3):
        for j in range(i + 1, 3):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    for i in range(3):
        for j in range(n):
            P[i, j] += qt[i, j]
            if j >= 3:
                P[j, i] += qt[i, j]
    for j in range(3, n):
        P[j, j] += qd[j - 3]


@numba.njit(cache=True)
def _forward_kernel(
    phi: F64,
    qt: F64,
    qd: F64,
    H: F64,
    rvar: F64,
    rptr: I64,
    P0: F64,
    every: int,
    ckpt: F64,
    att_plus: F64,
    P_end: F64,
) -> None:  # pragma: no cover - numba
    """Forward covariance pass; ``P-`` at every ``every``-th step into ``ckpt``, the last
    step's ``P+`` into ``P_end``."""
    S = phi.shape[0]
    P = P0.copy()
    for k in range(S):
        if k % every == 0:
            ckpt[k // every] = P
        _update(P, H, rvar, rptr[k], rptr[k + 1])
        att_plus[k] = P[0:3, 0:3]
        if k < S - 1:
            _propagate(P, phi[k], qt[k], qd[k])
    P_end[:, :] = P


@numba.njit(cache=True)
def _segment_kernel(
    phi: F64,
    qt: F64,
    qd: F64,
    H: F64,
    rvar: F64,
    rptr: I64,
    Pstart: F64,
    k0: int,
    k1: int,
    buf: F64,
) -> None:  # pragma: no cover - numba
    """Recompute ``P-_k``, ``k0 <= k < k1``, from ``P-_{k0} = Pstart`` into ``buf``."""
    P = Pstart.copy()
    for k in range(k0, k1):
        buf[k - k0] = P
        _update(P, H, rvar, rptr[k], rptr[k + 1])
        _propagate(P, phi[k], qt[k], qd[k])


@numba.njit(cache=True)
def _lu_solve(A: F64, B: F64) -> None:  # pragma: no cover - numba
    """Solve ``A X = B`` in place (``B <- X``; ``A`` destroyed), LU with partial pivoting."""
    n = A.shape[0]
    m = B.shape[1]
    for c in range(n):
        p = c
        big = abs(A[c, c])
        for i in range(c + 1, n):
            if abs(A[i, c]) > big:
                big = abs(A[i, c])
                p = i
        if p != c:
            for j in range(n):
                t = A[c, j]
                A[c, j] = A[p, j]
                A[p, j] = t
            for j in range(m):
                t = B[c, j]
                B[c, j] = B[p, j]
                B[p, j] = t
        inv = 1.0 / A[c, c]
        for i in range(c + 1, n):
            f = A[i, c] * inv
            if f != 0.0:
                for j in range(c + 1, n):
                    A[i, j] -= f * A[c, j]
                for j in range(m):
                    B[i, j] -= f * B[c, j]
    for c in range(n - 1, -1, -1):
        inv = 1.0 / A[c, c]
        for j in range(m):
            acc = B[c, j]
            for i in range(c + 1, n):
                acc -= A[c, i] * B[i, j]
            B[c, j] = acc * inv


@numba.njit(cache=True)
def _matmul(A: F64, B: F64, out: F64) -> None:  # pragma: no cover - numba
    """``out = A B`` (square ``n x n``)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
        for m in range(n):
            a = A[i, m]
            if a != 0.0:
                for j in range(n):
                    out[i, j] += a * B[m, j]


@numba.njit(cache=True)
def _backward_kernel(
    phi: F64,
    qt: F64,
    qd: F64,
    H: F64,
    rvar: F64,
    rptr: I64,
    buf: F64,
    k0: int,
    k1: int,
    Ybar: F64,
    att_s: F64,
) -> None:  # pragma: no cover - numba
    """Backward information pass over ``k1-1 .. k0`` (``Ybar``: in/out), smoothed blocks."""
    n = Ybar.shape[0]
    Y = np.empty((n, n))
    Mx = np.empty((n, n))
    X = np.empty((n, 3))
    Mk = np.empty((n, n))
    MP = np.empty((n, n))
    for k in range(k1 - 1, k0 - 1, -1):
        Y[:, :] = Ybar
        for r in range(rptr[k], rptr[k + 1]):
            w = 1.0 / rvar[r]
            for i in range(n):
                hi = H[r, i] * w
                if hi != 0.0:
                    for j in range(n):
                        Y[i, j] += hi * H[r, j]
        # combination: X = (I + P Y)^-1 P[:, 0:3]; smoothed attitude block = X[0:3]
        P = buf[k - k0]
        _matmul(P, Y, Mx)
        for i in range(n):
            Mx[i, i] += 1.0
            for j in range(3):
                X[i, j] = P[i, j]
        _lu_solve(Mx, X)
        for i in range(3):
            for j in range(3):
                att_s[k, i, j] = 0.5 * (X[i, j] + X[j, i])
        if k == 0:
            continue
        # Ybar_{k-1} = Phi^T (I + Y Q)^-1 Y Phi  with Phi = Phi_{k-1}, Q = Q_{k-1}
        ph = phi[k - 1]
        qk = qt[k - 1]
        dk = qd[k - 1]
        # Mx = I + Y Q with the structure of Q (rows/columns 0-2 from qk, diagonal dk)
        for i in range(n):
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += Y[i, m] * qk[m, j]
                for m in range(3, n):
                    acc += Y[i, m] * qk[j, m]
                Mx[i, j] = acc
            for j in range(3, n):
                Mx[i, j] = Y[i, 0] * qk[0, j] + Y[i, 1] * qk[1, j] + Y[i, 2] * qk[2, j]
                Mx[i, j] += Y[i, j] * dk[j - 3]
            Mx[i, i] += 1.0
        Mk[:, :] = Y
        _lu_solve(Mx, Mk)
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (Mk[i, j] + Mk[j, i])
                Mk[i, j] = v
                Mk[j, i] = v
        # Mk Phi: columns 0-2 = Mk[:, 0:3] R;  columns 3.. = Mk[:, 0:3] B + Mk[:, 3:]
        for i in range(n):
            for j in range(n):
                acc = Mk[i, j] if j >= 3 else 0.0
                for m in range(3):
                    acc += Mk[i, m] * ph[m, j]
                MP[i, j] = acc
        # Phi^T (Mk Phi): rows 0-2 = R^T MP[0:3];  rows 3.. = B^T MP[0:3] + MP[3:]
        for i in range(n):
            for j in range(n):
                acc = MP[i, j] if i >= 3 else 0.0
                for m in range(3):
                    acc += ph[m, i] * MP[m, j]
                Ybar[i, j] = acc
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (Ybar[i, j] + Ybar[j, i])
                Ybar[i, j] = v
                Ybar[j, i] = v


# ============================================================================ helpers


def _f(a: ArrayLike) -> F64:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64))


def _check_phi(phi_top: ArrayLike) -> F64:
    phi = _f(phi_top)
    if phi.ndim != 3 or phi.shape[1] != 3 or phi.shape[2] < 3:
        raise ValueError("phi_top must have shape (S, 3, n), n >= 3")
    return phi


def _sorted_rows(
    H_rows: ArrayLike, step_index: ArrayLike, *extra: ArrayLike
) -> tuple[F64, I64, list[F64]]:
    H = _f(H_rows)
    if H.ndim == 1:
        H = H[None, :]
    st = np.asarray(step_index, dtype=np.int64).ravel()
    if st.shape[0] != H.shape[0]:
        raise ValueError("step_index must have one entry per row of H_rows")
    order = np.argsort(st, kind="stable")
    return (
        np.ascontiguousarray(H[order]),
        np.ascontiguousarray(st[order]),
        [np.ascontiguousarray(np.asarray(e, dtype=np.float64).ravel()[order]) for e in extra],
    )


def _names(n: int, names: tuple[str, ...] | None) -> tuple[str, ...]:
    if names is not None:
        if len(names) != n:
            raise ValueError("names must have one entry per state")
        return tuple(names)
    if n == N_STATE:
        return STATE_NAMES
    return tuple(f"x{i}" for i in range(n))


def _sym_sqrt(P: F64) -> F64:
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return np.asarray((V * np.sqrt(np.clip(w, 0.0, None))) @ V.T)


# ============================================================================ public API


def transition_products(phi_top: ArrayLike) -> F64:
    """Top rows of the cumulative transitions ``Phi(t_k, t_0) = Phi_{k-1} ... Phi_0``.

    Args:
        phi_top: rows 0-2 of the per-step ``Phi_k``, shape ``(S, 3, n)`` (rows 3.. of every
            ``Phi_k`` are the identity).

    Returns:
        ``T`` of shape ``(S, 3, n)``: ``Phi(t_k, t_0) = [[T[k]], [0, I_{n-3}]]``;
        ``T[0] = [I3, 0]``.  (``phi_top[S-1]`` maps beyond the last step and is not used.)
    """
    phi = _check_phi(phi_top)
    out = np.empty_like(phi)
    if phi.shape[0]:
        _transition_kernel(phi, out)
    return out


def propagated_rows(
    phi_top: ArrayLike, H_rows: ArrayLike, step_index: ArrayLike, start: int = 0
) -> F64:
    """Measurement rows mapped to the state at ``t_start``: ``g_i = h_i Phi(t_{k_i}, t_start)``.

    Args:
        phi_top: ``(S, 3, n)``.
        H_rows: ``(M, n)``;  step_index: ``(M,)`` step of each row (``start <= k_i < S``).
        start: the reference step.

    Returns:
        ``(M, n)`` in the order of the input rows.
    """
    phi = _check_phi(phi_top)
    H = _f(H_rows)
    st = np.asarray(step_index, dtype=np.int64).ravel()
    if H.shape[0] and (st.min() < start or st.max() >= phi.shape[0]):
        raise ValueError("step_index outside [start, S)")
    order = np.argsort(st, kind="stable")
    G = np.empty_like(H)
    Gs = np.empty_like(H)
    _rows_kernel(phi, np.ascontiguousarray(H[order]), np.ascontiguousarray(st[order]), start, Gs)
    G[order] = Gs
    return G


@dataclass
class WeakDirection:
    """A weakly observable direction: a small singular value and its dominant states.

    Attributes:
        singular_value: ``s_i``.
        components: up to three ``(state name, weight)`` pairs, the largest ``|v_j|`` of the
            unit singular vector ``v`` (signed; sign of the largest made positive).
    """

    singular_value: float
    components: list[tuple[str, float]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "singular_value": float(self.singular_value),
            "components": [[n, float(w)] for n, w in self.components],
        }


@dataclass
class GramianForm:
    """SVD summary of one form of the Gramian.

    Attributes:
        kind: ``"raw"``, ``"information"`` or ``"normalised"``.
        matrix: ``(n', n')`` (active states).
        singular_values: ``(n',)``, descending.
        rank: number above ``rtol * s_max``;  rtol: the relative tolerance used.
        condition: ``s_max / s_min`` (``inf`` if ``s_min == 0``).
        weakest: the directions of the smallest singular values, weakest first.
        rank_equilibrated: rank of ``E W E``, ``E = diag(W)^-1/2`` (same tolerance), which
            does not depend on the units of the states (a state with a zero diagonal counts
            as unobservable).  The raw Gramian mixes nT/rad and px/px rows, so its plain
            rank can drop below 29 for purely numerical reasons; this one does not.
    """

    kind: str
    matrix: F64
    singular_values: F64
    rank: int
    rtol: float
    condition: float
    weakest: list[WeakDirection]
    rank_equilibrated: int = 0

    def to_dict(self, include_matrix: bool = False) -> dict[str, Any]:
        d: dict[str, Any] = {
            "kind": self.kind,
            "rank": int(self.rank),
            "rank_equilibrated": int(self.rank_equilibrated),
            "n": int(self.singular_values.size),
            "rtol": float(self.rtol),
            "condition": float(self.condition),
            "singular_values": [float(s) for s in self.singular_values],
            "weakest": [w.to_dict() for w in self.weakest],
        }
        if include_matrix:
            d["matrix"] = self.matrix.tolist()
        return d


@dataclass
class GramianResult:
    """Observability Gramian of a window of a flight (P-48) in its three forms.

    Attributes:
        raw: ``sum Phi^T H^T H Phi`` (unit dependent; the paper's number).
        information: ``sum Phi^T H^T R^-1 H Phi`` (``None`` without ``R_diag``).
        normalised: ``P0^1/2 W_info P0^1/2`` (``None`` without ``R_diag`` and ``P0``).
        state_names: names of the (active) states, in matrix order.
        window: ``(start, stop)`` steps; the Gramian is of the state at ``t_start``.
        n_rows: number of measurement rows used.
    """

    raw: GramianForm
    information: GramianForm | None
    normalised: GramianForm | None
    state_names: tuple[str, ...]
    window: tuple[int, int]
    n_rows: int

    @property
    def rank(self) -> int:
        """Rank of the raw Gramian (29 = observable)."""
        return self.raw.rank

    @property
    def rank_equilibrated(self) -> int:
        """Unit-free rank (:attr:`GramianForm.rank_equilibrated`) of the raw Gramian."""
        return self.raw.rank_equilibrated

    @property
    def condition(self) -> float:
        """SVD condition number of the raw Gramian."""
        return self.raw.condition

    @property
    def condition_normalised(self) -> float:
        """Condition number of the prior-normalised form (``nan`` if not computed)."""
        return self.normalised.condition if self.normalised is not None else float("nan")

    def to_dict(self, include_matrix: bool = False) -> dict[str, Any]:
        return {
            "window": [int(self.window[0]), int(self.window[1])],
            "n_rows": int(self.n_rows),
            "state_names": list(self.state_names),
            "rank": int(self.rank),
            "rank_equilibrated": int(self.rank_equilibrated),
            "condition": float(self.condition),
            "condition_normalised": float(self.condition_normalised),
            "raw": self.raw.to_dict(include_matrix),
            "information": None
            if self.information is None
            else self.information.to_dict(include_matrix),
            "normalised": None
            if self.normalised is None
            else self.normalised.to_dict(include_matrix),
        }


def _form(
    kind: str, W: F64, names: tuple[str, ...], rtol: float | None, n_weak: int
) -> GramianForm:
    W = 0.5 * (W + W.T)
    n = W.shape[0]
    U, s, Vt = np.linalg.svd(W)
    tol_rel = n * np.finfo(np.float64).eps if rtol is None else float(rtol)
    smax = float(s[0]) if s.size else 0.0
    rank = int(np.count_nonzero(s > tol_rel * smax)) if smax > 0 else 0
    cond = float(smax / s[-1]) if s.size and s[-1] > 0 else float("inf")
    # Rank of the Jacobi-equilibrated matrix E W E, E = diag(W)^-1/2 (0 where diag(W) = 0):
    # invariant to the units of the states.
    dg = np.diag(W)
    e = np.where(dg > 0.0, 1.0 / np.sqrt(np.where(dg > 0.0, dg, 1.0)), 0.0)
    se = np.linalg.svd(W * np.outer(e, e), compute_uv=False)
    rank_eq = int(np.count_nonzero(se > tol_rel * se[0])) if se.size and se[0] > 0 else 0
    weak: list[WeakDirection] = []
    for i in range(n - 1, max(n - 1 - n_weak, -1), -1):
        v = Vt[i]
        top = np.argsort(-np.abs(v), kind="stable")[:3]
        sign = 1.0 if v[top[0]] >= 0 else -1.0
        weak.append(WeakDirection(float(s[i]), [(names[j], float(sign * v[j])) for j in top]))
    return GramianForm(kind, W, s, rank, tol_rel, cond, weak, rank_eq)


def observability_gramian(
    phi_top: ArrayLike,
    H_rows: ArrayLike,
    step_index: ArrayLike,
    R_diag: ArrayLike | None = None,
    P0: ArrayLike | None = None,
    window: tuple[int, int] | None = None,
    *,
    active: ArrayLike | None = None,
    rtol: float | None = None,
    n_weak: int = 3,
    names: tuple[str, ...] | None = None,
) -> GramianResult:
    """Observability Gramian (P-48) and its information / prior-normalised forms.

    ``W = sum_i Phi(t_{k_i}, t_s)^T h_i^T h_i Phi(t_{k_i}, t_s)`` over the rows ``h_i`` with
    ``s <= k_i < e`` (``window = (s, e)``); ``W_info`` weights each row by ``1 / r_i``;
    ``W_norm = P0^1/2 W_info P0^1/2`` (module docstring).

    Args:
        phi_top: ``(S, 3, n)`` rows 0-2 of ``Phi_k``.
        H_rows: ``(M, n)`` measurement rows (e.g. :func:`measurement_rows`).
        step_index: ``(M,)`` step of each row.
        R_diag: ``(M,)`` variance of each row; enables the information form.
        P0: ``(n, n)`` prior covariance of the state at ``t_s`` (e.g. the filter's
            initial ``P``); with ``R_diag`` enables the normalised form.
        window: ``(start, stop)`` steps (default the whole record).
        active: boolean mask ``(n,)``: analyse only these states (e.g. the 6-state filter).
        rtol: relative SVD tolerance for the rank (default ``n * eps``).
        n_weak: number of weakest directions reported per form.
        names: state names (default :data:`STATE_NAMES` for ``n = 29``, else ``x0..``).

    Returns:
        :class:`GramianResult`.
    """
    phi = _check_phi(phi_top)
    S, _, n = phi.shape
    s0, s1 = (0, S) if window is None else (int(window[0]), int(window[1]))
    if not 0 <= s0 < s1 <= S:
        raise ValueError("window must satisfy 0 <= start < stop <= S")
    extra = [] if R_diag is None else [R_diag]
    H, st, ex = _sorted_rows(H_rows, step_index, *extra)
    if H.shape[1] != n:
        raise ValueError("H_rows must have n columns")
    if st.size and (st[0] < 0 or st[-1] >= S):
        raise ValueError("step_index outside [0, S)")
    sel = (st >= s0) & (st < s1)
    H, st = np.ascontiguousarray(H[sel]), np.ascontiguousarray(st[sel])
    G = np.empty_like(H)
    if H.shape[0]:
        _rows_kernel(phi, H, st, s0, G)
    nm = _names(n, names)
    idx = np.arange(n) if active is None else np.flatnonzero(np.asarray(active, dtype=bool))
    sub_names = tuple(nm[i] for i in idx)

    def sub(W: F64) -> F64:
        return np.asarray(W[np.ix_(idx, idx)])

    raw = _form("raw", sub(G.T @ G), sub_names, rtol, n_weak)
    info = norm = None
    if R_diag is not None:
        r = ex[0][sel]
        if np.any(~(r > 0.0)):
            raise ValueError("R_diag must be positive")
        Wi = G.T @ (G / r[:, None])
        info = _form("information", sub(Wi), sub_names, rtol, n_weak)
        if P0 is not None:
            P0a = sub(_f(P0))
            Ph = _sym_sqrt(P0a)
            norm = _form("normalised", Ph @ sub(Wi) @ Ph, sub_names, rtol, n_weak)
    return GramianResult(raw, info, norm, sub_names, (s0, s1), int(H.shape[0]))


@dataclass
class MeasurementRows:
    """Stacked measurement rows along a trajectory.

    Attributes:
        H: ``(M, 29)`` rows;  step: ``(M,)`` step index;  R_diag: ``(M,)`` variances;
        sensor: ``(M,)`` 0 = TAM (3 consecutive rows per reading), 1 = DSS.
    """

    H: F64
    step: I64
    R_diag: F64
    sensor: NDArray[np.int8]


def measurement_rows(
    q: ArrayLike,
    cal: ArrayLike,
    B_eci: ArrayLike,
    S_eci: ArrayLike,
    has_sun: ArrayLike,
    T0: ArrayLike | None = None,
    *,
    has_tam: ArrayLike | None = None,
    sigma_tam: float = 190.0,
    sigma_dss: float = 1.5,
    plane_var: ArrayLike | None = None,
) -> MeasurementRows:
    """TAM and DSS rows of ``H`` (MODEL section 5) along a trajectory.

    At every step with a TAM reading three rows
    ``rocket_ads.sensors.magnetometer.tam_jacobian(q_k, B_k, m_m, b)``; at every step with a sun
    reading one row ``rocket_ads.sensors.sun_sensor.dss_jacobian(q_k, S_k, m_s, T0)``; TAM rows
    first within a step.  For a lower bound use the true attitude and calibration.

    Args:
        q: ``(S, 4)`` attitudes;  cal: ``(S, 26)`` or ``(26,)`` calibration.
        B_eci: ``(S, 3)`` reference field [nT];  S_eci: ``(S, 3)`` unit sun vectors.
        has_sun: ``(S,)`` bool;  T0: DSS nominal mounting (sensor <- body) or ``None``.
        has_tam: ``(S,)`` bool (default: every step).
        sigma_tam, sigma_dss: noise sigmas [nT], [px] for ``R_diag``.
        plane_var: ``(S,)`` variances of the sun-plane pseudo-measurement
            (:func:`rocket_ads.sensors.sun_sensor.plane_jacobian`, one more row after each
            sun row, sensor code 2); ``None`` = no such rows.

    Returns:
        :class:`MeasurementRows`.
    """
    qa = _f(q)
    S = qa.shape[0]
    c = np.broadcast_to(_f(cal), (S, 26))
    sun = np.asarray(has_sun, dtype=bool).ravel()
    tam = np.ones(S, bool) if has_tam is None else np.asarray(has_tam, dtype=bool).ravel()
    B = np.broadcast_to(_f(B_eci), (S, 3))
    Sv = np.broadcast_to(_f(S_eci), (S, 3))
    kt = np.flatnonzero(tam)
    ks = np.flatnonzero(sun)
    Ht = tam_jacobian(qa[kt], B[kt], c[kt, CAL_MM], c[kt, CAL_B]).reshape(-1, N_STATE)
    Hs = dss_jacobian(qa[ks], Sv[ks], c[ks, CAL_MS], T0).reshape(-1, N_STATE)
    H = np.concatenate([Ht, Hs])
    step = np.concatenate([np.repeat(kt, 3), ks]).astype(np.int64)
    R = np.concatenate([np.full(3 * kt.size, sigma_tam**2), np.full(ks.size, sigma_dss**2)])
    sensor = np.concatenate([np.zeros(3 * kt.size, np.int8), np.ones(ks.size, np.int8)])
    if plane_var is not None:
        Hp = plane_jacobian(qa[ks], Sv[ks], c[ks, CAL_MS], T0).reshape(-1, N_STATE)
        H = np.concatenate([H, Hp])
        step = np.concatenate([step, ks]).astype(np.int64)
        R = np.concatenate([R, np.asarray(plane_var, dtype=np.float64).ravel()[ks]])
        sensor = np.concatenate([sensor, np.full(ks.size, 2, np.int8)])
    order = np.argsort(step, kind="stable")
    return MeasurementRows(H[order], step[order], R[order], sensor[order])


@dataclass
class LowerBound:
    """Attitude covariance bounds of the linearised system (rad^2, body axes).

    Attributes:
        P_att_smoothed: ``(S, 3, 3)`` fixed-interval smoother covariance (all data).
        P_att_filtered: ``(S, 3, 3)`` a-posteriori filter covariance (data up to ``t_k``).
        checkpoint_every: segment length of the backward pass.
        P_filtered_end: ``(n, n)`` the whole a-posteriori filter covariance at the last
            step (every state, in the states' units), e.g. for the NEES of an estimate's
            final error against the covariance the linearised sensors allow.
    """

    P_att_smoothed: F64
    P_att_filtered: F64
    checkpoint_every: int = field(default=0)
    P_filtered_end: F64 = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def sigma_smoothed(self) -> F64:
        """Per-axis 1-sigma bound of the smoother [rad], ``(S, 3)``."""
        return np.sqrt(np.clip(np.diagonal(self.P_att_smoothed, axis1=1, axis2=2), 0, None))

    @property
    def sigma_filtered(self) -> F64:
        """Per-axis 1-sigma bound of the filter [rad], ``(S, 3)``."""
        return np.sqrt(np.clip(np.diagonal(self.P_att_filtered, axis1=1, axis2=2), 0, None))

    @property
    def sigma_total_smoothed(self) -> F64:
        """RMS total-angle bound ``sqrt(trace P_att)`` of the smoother [rad], ``(S,)``."""
        return np.sqrt(np.clip(np.trace(self.P_att_smoothed, axis1=1, axis2=2), 0, None))

    @property
    def sigma_total_filtered(self) -> F64:
        """RMS total-angle bound ``sqrt(trace P_att)`` of the filter [rad], ``(S,)``."""
        return np.sqrt(np.clip(np.trace(self.P_att_filtered, axis1=1, axis2=2), 0, None))


def information_lower_bound(
    phi_top: ArrayLike,
    q_top: ArrayLike,
    q_diag: ArrayLike,
    H_rows: ArrayLike,
    step_index: ArrayLike,
    R_diag: ArrayLike,
    P0: ArrayLike,
    *,
    checkpoint_every: int | None = None,
) -> LowerBound:
    """Cramer-Rao-type attitude bound: smoother (and filter) covariance of the linear model.

    Linearised about the trajectory the rows were built on (use the true attitude and true
    calibration), the covariance of the fixed-interval smoother is the Cramer-Rao bound of the
    linear-Gaussian model: no unbiased estimator using these sensors does better.  Algorithm
    (two-filter form, no ``P`` inverse, ``O(sqrt(S) n^2)`` memory): module docstring.

    For a truth-linearised bound build the inputs from the truth, e.g.
    ``phi_top, q_top, q_diag = discretization.discretize(w_true, w_meas, dt, qc)`` with the
    true body rate ``w_true`` and the gyro reading ``w_meas`` (``Gamma_g(w~)`` couples
    ``m_g``), ``qc`` and ``P0`` of the filter configuration, and
    ``measurement_rows(q_true, cal_true, B_eci, S_eci, has_sun)``.

    Args:
        phi_top: ``(S, 3, n)`` rows 0-2 of ``Phi_k`` (``t_k -> t_{k+1}``).
        q_top: ``(S, 3, n)`` rows 0-2 of ``Q_k``;  q_diag: ``(S, n-3)`` calibration diagonal.
        H_rows: ``(M, n)``;  step_index: ``(M,)``;  R_diag: ``(M,)`` row variances.
        P0: ``(n, n)`` a-priori covariance at step 0 (before its measurements).
        checkpoint_every: segment length (default ``ceil(sqrt(S))``).

    Returns:
        :class:`LowerBound` (attitude blocks, in the units of ``phi_top``'s state: rad).
    """
    sc = _scaled_system(phi_top, q_top, q_diag, H_rows, step_index, R_diag, P0)
    phi_s, qt_s, qd_s, H_s, r, rptr, P0_s, d = sc
    S, _, n = phi_s.shape
    da = d[:3]
    every = int(checkpoint_every or max(1, math.ceil(math.sqrt(max(S, 1)))))
    n_ck = (S + every - 1) // every
    ckpt = np.empty((max(n_ck, 1), n, n))
    att_f = np.empty((S, 3, 3))
    att_s = np.empty((S, 3, 3))
    P_end = np.zeros((n, n))
    if S:
        _forward_kernel(phi_s, qt_s, qd_s, H_s, r, rptr, P0_s, every, ckpt, att_f, P_end)
        buf = np.empty((every, n, n))
        Ybar = np.zeros((n, n))
        for c in range(n_ck - 1, -1, -1):
            k0, k1 = c * every, min(S, (c + 1) * every)
            _segment_kernel(phi_s, qt_s, qd_s, H_s, r, rptr, ckpt[c], k0, k1, buf)
            _backward_kernel(phi_s, qt_s, qd_s, H_s, r, rptr, buf, k0, k1, Ybar, att_s)
    scale = np.outer(da, da)[None]
    return LowerBound(att_s * scale, att_f * scale, every, P_end * np.outer(d, d))


def _scaled_system(
    phi_top: ArrayLike,
    q_top: ArrayLike,
    q_diag: ArrayLike,
    H_rows: ArrayLike,
    step_index: ArrayLike,
    R_diag: ArrayLike,
    P0: ArrayLike,
) -> tuple[F64, F64, F64, F64, F64, I64, F64, F64]:
    """Checked, step-sorted and Jacobi-scaled (``x' = x / d``, ``d = sqrt(diag P0)``) inputs.

    Returns ``(phi, q_top, q_diag, H, R, row_ptr, P0, d)`` in the scaled states; the rows of
    step ``k`` are ``H[row_ptr[k]:row_ptr[k + 1]]``.
    """
    phi = _check_phi(phi_top)
    S, _, n = phi.shape
    qt = _f(q_top)
    qd = _f(q_diag)
    if qt.shape != phi.shape or qd.shape != (S, n - 3):
        raise ValueError("q_top must be (S, 3, n) and q_diag (S, n-3)")
    P0m = _f(P0)
    if P0m.shape != (n, n):
        raise ValueError("P0 must be (n, n)")
    H, st, (r,) = _sorted_rows(H_rows, step_index, R_diag)
    if H.shape[0] and (st.min() < 0 or st.max() >= S):
        raise ValueError("step_index outside [0, S)")
    if np.any(~(r > 0.0)):
        raise ValueError("R_diag must be positive")
    dg = np.sqrt(np.clip(np.diag(P0m), 0.0, None))
    d = np.where(dg > 0.0, dg, 1.0)
    da = d[:3]
    phi_s = np.ascontiguousarray(phi * d[None, None, :] / da[None, :, None])
    qt_s = np.ascontiguousarray(qt / (da[None, :, None] * d[None, None, :]))
    qd_s = np.ascontiguousarray(qd / (d[3:] ** 2)[None, :])
    H_s = np.ascontiguousarray(H * d[None, :])
    P0_s = np.ascontiguousarray(P0m / np.outer(d, d))
    rptr = np.searchsorted(st, np.arange(S + 1), side="left").astype(np.int64)
    return phi_s, qt_s, qd_s, H_s, np.ascontiguousarray(r), rptr, P0_s, d


def forward_covariance_end(
    phi_top: ArrayLike,
    q_top: ArrayLike,
    q_diag: ArrayLike,
    H_rows: ArrayLike,
    step_index: ArrayLike,
    R_diag: ArrayLike,
    P0: ArrayLike,
) -> F64:
    """A-posteriori covariance of the linear model's Kalman filter at its last step.

    The forward pass of :func:`information_lower_bound` alone (about a third of its cost):
    ``P-_0 = P0``; at each step ``k`` the scalar updates of its rows, then
    ``P-_{k+1} = Phi_k P+_k Phi_k^T + Q_k``.  Built on the true trajectory (rows from
    :func:`measurement_rows` at the truth) it is the covariance a filter with exact
    Jacobians would carry at the end of the flight; the NEES of an estimate's final error
    against it, beside the NEES against the estimate's own covariance, separates an
    overconfident covariance (spurious information) from an estimate that is off by more
    than the linearised sensors allow (:mod:`rocket_ads.analysis.montecarlo`).

    Args: as :func:`information_lower_bound`.

    Returns:
        ``P+_{S-1}``, ``(n, n)``, in the units of the inputs' states.
    """
    phi_s, qt_s, qd_s, H_s, r, rptr, P0_s, d = _scaled_system(
        phi_top, q_top, q_diag, H_rows, step_index, R_diag, P0
    )
    S, _, n = phi_s.shape
    P_end = np.zeros((n, n))
    if S:
        ckpt = np.empty((1, n, n))
        att_f = np.empty((S, 3, 3))
        _forward_kernel(phi_s, qt_s, qd_s, H_s, r, rptr, P0_s, S, ckpt, att_f, P_end)
    return np.asarray(P_end * np.outer(d, d))
