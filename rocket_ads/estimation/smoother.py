"""Fixed-interval Rauch-Tung-Striebel smoother of the MEKF (MODEL.md section 7, paper P-41).

The backward pass runs on the linearised error-state system the filter used.  With ``S``
filter steps ``k = 0 .. N`` (``N = S - 1``), ``P+_k`` the a-posteriori covariance,
``dx+_k = K_k nu_k`` the update made at step ``k`` (zero where there was no measurement) and
``Phi_k``, ``Q_k`` the transition and process noise of the interval ``k -> k+1``:

    P-_{k+1} = Phi_k P+_k Phi_k^T + Q_k                    (rebuilt on the fly, not stored)
    C_k      = P+_k Phi_k^T (P-_{k+1})^-1
    e_{N|N}  = dx+_N
    e_{k|N}  = dx+_k + C_k e_{k+1|N}
    P_{k|N}  = P+_k + C_k (P_{k+1|N} - P-_{k+1}) C_k^T

``e_{k|N}`` is the smoothed error state **relative to the a-priori estimate at k** (the filter
linearised about it, and ``Phi_k`` maps a-posteriori errors at ``k`` to a-priori errors at
``k+1``).  Taking it relative to the a-posteriori estimate would silently drop each step's
update.  The smoothed estimate folds ``e_{k|N}`` into the a-priori estimate (P-39..41):

    q_{k|N}   = normalize(q-_k + 1/2 Xi(q-_k) e_{k|N}[0:3])
    cal_{k|N} = cal-_k + e_{k|N}[3:29]

The reference field's error, which no state models, is carried as a consider parameter: the
filter's sensitivity ``D+_k`` of its error to a constant ECI field offset
(``mekf.FilterResult.sens_plus``) is smoothed by the same linear recursion as the estimate,

    D_{k|N}  = D+_k + C_k (D_{k+1|N} - Phi_k D+_k),   D_{N|N} = D+_N

(exact for a linear-Gaussian model, tested against batch least squares), and the products'
covariance is ``P_{k|N} + sigma_c^2 D_{k|N} D_{k|N}^T`` (a Schmidt consider covariance).

Structure and numerics
----------------------
* ``Phi_k = [[phi_top_k], [0, I26]]``: only rows 0-2 differ from the identity, so
  ``M = Phi P+`` costs ``3 n^2`` (rows 3.. are those of ``P+``), and ``P- = M Phi^T + Q`` costs
  another ``3 n^2`` (columns 3.. are those of ``M``).  ``Q_k`` is given by its rows 0-2
  (``q_top``, and by symmetry its columns 0-2) plus the diagonal of its calibration block.
* ``C_k^T = (P-)^-1 M`` (``P+`` and ``P-`` symmetric) is obtained by a Cholesky solve of the
  diagonally scaled ``P-``: with ``D = diag(sqrt(diag P-))``, ``Ps = D^-1 P- D^-1 = L L^T``
  (unit diagonal, condition ~1e4 in nT units instead of ~1e13), ``C^T = D^-1 L^-T L^-1 D^-1 M``.
  No explicit inverse is ever formed.  Double precision throughout.
* Inactive states (``active == False``, e.g. the 6-state baseline) carry zero covariance; the
  whole pass runs on the active sub-block only, and the inactive rows of the outputs stay zero
  (their estimates stay at the filter's a-priori value).
* The per-step loop is a numba kernel (``@njit(cache=True)``) whose ``n^3`` parts are BLAS
  (two ``dgemm``) and LAPACK (``dpotrf``/``dpotrs``); ``reference=True`` runs an independent
  dense numpy/SciPy implementation (dense ``Phi`` and ``Q``, ``scipy.linalg.cho_solve``) used
  as the test oracle.  They agree to ~3e-14 (means in sigmas, covariances as correlations),
  and both match a batch least-squares solution of a linear-Gaussian model to ~5e-14.
* A NaN in ``P_plus`` surfaces as a failed factorisation (:class:`SmootherError` naming the
  step); the other inputs are checked for finiteness up front.

Speed
-----
About 30,000 steps/s of CPU time on one core (29 active states; ``benchmarks/
smoother_speed.py``), ~35 us per step: the Cholesky solve ~13 us, the two products ~8 us.

Memory
------
The smoothed covariance has the size of ``P_plus`` (1.75 GB for a 260,000-step, 1300 s
200 Hz flight).  By default it is written to a **new** ``(S, 29, 29)`` array so the filter's
``P_plus`` stays valid (the filtered odometry needs it): peak ~ inputs + 1.75 GB, about 4 GB
for that flight.  ``in_place=True`` writes ``P_{k|N}`` over ``P_plus[k]`` instead (safe: the
recursion only needs ``P+_k`` at step ``k``, read before it is overwritten, and carries
``P_{k+1|N}`` in a local buffer), so the whole smoothing adds only O(S * 29) memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import llvmlite.binding as _llvm
import numpy as np
import scipy.linalg
from numba import njit
from numba import types as numba_types
from numba.extending import get_cython_function_address
from numpy.typing import ArrayLike, NDArray

from rocket_ads.attitude import fold_in
from rocket_ads.estimation.state import CAL_BETA, CAL_MG, N_CAL, N_STATE
from rocket_ads.sensors.gyro import corrected_rate, gamma_g

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

__all__ = [
    "FilterResultLike",
    "SmootherResult",
    "CalibrationConstancy",
    "SmootherError",
    "rts_smooth",
    "CarriedBack",
    "carry_back",
]


class SmootherError(RuntimeError):
    """The backward pass met a covariance that is not positive definite."""


class FilterResultLike(Protocol):
    """What :func:`rts_smooth` reads from the filter (``mekf.FilterResult`` or any look-alike).

    Arrays over ``S`` filter steps; ``Phi_k``, ``Q_k`` are those of the interval ``k -> k+1``
    (the last step's are unused).
    """

    @property
    def t_ns(self) -> NDArray[Any]:
        """Step stamps, int64 ns UTC, ``(S,)``."""
        ...

    @property
    def is_gyro(self) -> NDArray[Any]:
        """True where the step is a gyro sample (not a measurement sub-step), ``(S,)``."""
        ...

    @property
    def q_minus(self) -> NDArray[Any]:
        """A-priori attitude quaternion at step k, ``(S, 4)``."""
        ...

    @property
    def cal_minus(self) -> NDArray[Any]:
        """A-priori calibration at step k, ``(S, 26)``."""
        ...

    @property
    def dx_plus(self) -> NDArray[Any]:
        """Update ``K_k nu_k`` made at step k (zero without measurement), ``(S, 29)``."""
        ...

    @property
    def P_plus(self) -> NDArray[Any]:
        """A-posteriori covariance, ``(S, 29, 29)``."""
        ...

    @property
    def phi_top(self) -> NDArray[Any]:
        """Rows 0-2 of ``Phi_k`` (rows 3-28 are the identity's), ``(S, 3, 29)``."""
        ...

    @property
    def q_top(self) -> NDArray[Any]:
        """Rows 0-2 of ``Q_k`` (its columns 0-2 by symmetry), ``(S, 3, 29)``."""
        ...

    @property
    def q_diag(self) -> NDArray[Any]:
        """Diagonal of ``Q_k``'s calibration block (the rest of that block is zero), ``(S, 26)``."""
        ...

    @property
    def active(self) -> NDArray[Any]:
        """Active-state mask; inactive states have zero covariance, ``(29,)`` bool."""
        ...


@dataclass
class CalibrationConstancy:
    """How constant the smoothed calibration is over the interval (MODEL.md section 7).

    For random-constant states the smoothed estimate of a linear-Gaussian model is exactly the
    final filtered estimate at every step; in the MEKF it is constant up to linearisation
    effects.  States with a random walk drift (legitimately), by up to about their
    accumulated walk ``walk_ratio`` in sigmas.

    A state counts as a random walk when the standard deviation its process noise accumulates
    over the interval, ``sqrt(sum_k q_diag_k)``, exceeds ``threshold`` (default 0.01) times its
    final sigma: a "near-zero density" walk (MODEL.md section 3) is a random constant.

    Attributes:
        max_dev: ``max_k |cal_{k|N} - cal_{N|N}|`` per calibration state, ``(26,)``.
        max_dev_sigma: ``max_dev / sigma_{N|N}`` (0 for inactive states), ``(26,)``.
        walk_ratio: ``sqrt(sum_k q_diag_k) / sigma_{N|N}`` (0 for inactive states), ``(26,)``.
        random_walk: ``walk_ratio > threshold``, ``(26,)``.
        active: active calibration states, ``(26,)``.
        worst_constant: largest ``max_dev_sigma`` over active random-constant states (0 if
            there are none).
        worst_walk: largest ``max_dev_sigma`` over active random-walk states (0 if none).
    """

    max_dev: F64
    max_dev_sigma: F64
    walk_ratio: F64
    random_walk: NDArray[np.bool_]
    active: NDArray[np.bool_]
    worst_constant: float
    worst_walk: float


@dataclass
class SmootherResult:
    """Output of :func:`rts_smooth`, arrays over the ``S`` filter steps.

    Attributes:
        t_ns: step stamps (int64 ns UTC), ``(S,)``.
        is_gyro: gyro-sample steps, ``(S,)``.
        q: smoothed attitude (paper order = ROS ``x, y, z, w``), ``(S, 4)``.
        cal: smoothed calibration (state order, internal units), ``(S, 26)``.
        e: smoothed error state ``e_{k|N}`` relative to the a-priori estimate, ``(S, 29)``.
        P: smoothed covariance ``P_{k|N}`` (error-state, body axes for the attitude),
            ``(S, 29, 29)``; the filter's ``P_plus`` array itself when ``in_place``.
        sigma: ``sqrt(diag P_{k|N})``, ``(S, 29)``.
        w: calibrated body rate with the smoothed calibration,
            ``w = (I3 + Mg) w~ - beta`` [rad/s], ``(S, 3)``; ``None`` without the raw gyro.
        gyro: the raw gyro ``w~`` per step that ``w`` was computed from, or ``None``.
        active: active-state mask, ``(29,)``.
        walk_sigma: standard deviation of the random walk each calibration state
            accumulates over the interval, ``sqrt(sum_{k<N} q_diag_k)``, ``(26,)``.
        sens: smoothed sensitivity ``D_{k|N}`` of the error to a constant ECI offset of the
            reference field [per nT] (``D_{k|N} = D+_k + C_k (D_{k+1|N} - Phi_k D+_k)``, the
            recursion of the estimate, which is linear in the data), ``(S, 29, 3)``; None
            when the filter result has none.  The products' consider covariance
            ``P + sigma_c^2 D D^T``: :func:`rocket_ads.postflight.assemble.considered`.
    """

    t_ns: NDArray[np.int64]
    is_gyro: NDArray[np.bool_]
    q: F64
    cal: F64
    e: F64
    P: F64
    sigma: F64
    w: F64 | None
    gyro: F64 | None
    active: NDArray[np.bool_]
    walk_sigma: F64
    sens: F64 | None = None

    def calibration_constancy(self, threshold: float = 0.01) -> CalibrationConstancy:
        """Deviation of the smoothed calibration from its final value, in sigmas.

        ``max_dev_i = max_k |cal_{k|N,i} - cal_{N|N,i}|`` and ``max_dev_sigma_i = max_dev_i /
        sigma_{N|N,i}``, reported separately for random-constant and random-walk states (see
        :class:`CalibrationConstancy` for the split at ``threshold``).
        """
        dev = np.abs(self.cal - self.cal[-1]).max(axis=0)
        sig = self.sigma[-1, 3:]
        act = np.asarray(self.active[3:], dtype=bool)
        ok = act & (sig > 0.0)
        rel = np.zeros(N_CAL)
        rel[ok] = dev[ok] / sig[ok]
        ratio = np.zeros(N_CAL)
        ratio[ok] = self.walk_sigma[ok] / sig[ok]
        random_walk = ratio > threshold
        const = ok & ~random_walk
        walk = ok & random_walk
        return CalibrationConstancy(
            max_dev=dev,
            max_dev_sigma=rel,
            walk_ratio=ratio,
            random_walk=random_walk,
            active=act,
            worst_constant=float(rel[const].max()) if const.any() else 0.0,
            worst_walk=float(rel[walk].max()) if walk.any() else 0.0,
        )

    def rate_covariance(self) -> F64:
        """Covariance of the calibrated rate ``w``, ``(S, 3, 3)`` [rad^2/s^2].

        ``dw = Gamma_g(w~) dm_g - dbeta`` (MODEL.md section 3), so with
        ``J = [-I3, Gamma_g(w~)]`` over states ``3:12``, ``cov(w) = J P_{k|N}[3:12, 3:12] J^T``.
        (Excludes the gyro white noise ``eta_v``.)

        Raises:
            ValueError: when the smoother was run without the raw gyro.
        """
        if self.gyro is None:
            raise ValueError("rate_covariance needs the raw gyro: pass gyro= to rts_smooth")
        J = np.zeros((self.gyro.shape[0], 3, 9))
        J[:, :, 0:3] = -np.eye(3)
        J[:, :, 3:9] = gamma_g(self.gyro)
        return np.einsum("kij,kjl,kml->kim", J, self.P[:, 3:12, 3:12], J)


def _calibrated_rate(wt: F64, cal: F64) -> F64:
    """``w = w~ + Gamma_g(w~) m_g - beta`` (MODEL.md section 2.1), ``(S, 3)``."""
    return corrected_rate(wt, cal[:, CAL_MG], cal[:, CAL_BETA])


# ----------------------------------------------------------------------------------------------
# numba backward kernel
#
# The n^3 products go to BLAS (numba's ``np.dot`` -> dgemm) and the Cholesky factorisation and
# solve to LAPACK (dpotrf / dpotrs from SciPy's Cython LAPACK, called by symbol name so the
# kernel stays cacheable): numba's own loops do not vectorise at n = 29 and were ~3x slower.

for _name in ("dpotrf", "dpotrs"):
    _llvm.add_symbol(
        "rocket_ads_smoother_" + _name,
        get_cython_function_address("scipy.linalg.cython_lapack", _name),
    )
_vp = numba_types.voidptr
# dpotrf(uplo, n, a, lda, info); dpotrs(uplo, n, nrhs, a, lda, b, ldb, info) -- Fortran ABI
_dpotrf: Any = numba_types.ExternalFunction(
    "rocket_ads_smoother_dpotrf", numba_types.void(_vp, _vp, _vp, _vp, _vp)
)
_dpotrs: Any = numba_types.ExternalFunction(
    "rocket_ads_smoother_dpotrs", numba_types.void(_vp, _vp, _vp, _vp, _vp, _vp, _vp, _vp)
)


@njit(cache=True)
def _backward_kernel(
    P_plus: F64,
    P_out: F64,
    in_place: bool,
    phi_top: F64,
    q_top: F64,
    q_diag: F64,
    dx_plus: F64,
    act: NDArray[np.int64],
    e_out: F64,
    sig_out: F64,
    sens_plus: F64,
    sens_out: F64,
) -> int:
    """Backward RTS recursion on the active sub-block; returns -1 or the failing step.

    ``sens_plus`` (S, 29, 3) (or (0, 29, 3): none) is the filter's field-offset sensitivity
    ``D+`` (``mekf.FilterResult.sens_plus``); ``sens_out`` gets the smoothed one,
    ``D_{k|N} = D+_k + C (D_{k+1|N} - Phi D+_k)``.

    Per step, with ``n`` active states (all arrays C-ordered ``n x n`` work buffers):

        Mt = P+ Phi^T           (columns 0-2: P+ ph^T; columns 3..: those of P+)
        P- = Phi Mt + Q         (rows 0-2: ph Mt; rows 3..: those of Mt)
        As = D^-1 P- D^-1 = L L^T                      (dpotrf; D = diag(sqrt(diag P-)))
        C  = Mt D^-1 As^-1 D^-1                        (dpotrs on the rows of Mt D^-1)
        e_k = dx+_k + C e_{k+1},   P_{k|N} = P+ + (C (P_{k+1|N} - P-)) C^T  (dgemm x2)

    LAPACK is column-major: the symmetric ``As`` is the same in both orders, and the rows of
    the C-ordered right-hand side are LAPACK's columns, so solving with ``Mt D^-1`` gives
    ``(As^-1 D^-1 Mt^T)^T = Mt D^-1 As^-1`` directly.
    """
    S = P_plus.shape[0]
    n = act.shape[0]
    target = P_plus if in_place else P_out
    P = np.empty((n, n))
    Mt = np.empty((n, n))
    Pm = np.empty((n, n))
    As = np.empty((n, n))
    C = np.empty((n, n))
    W = np.empty((n, n))
    Dl = np.empty((n, n))
    Ps = np.empty((n, n))
    Pn = np.empty((n, n))
    d = np.empty(n)
    dinv = np.empty(n)
    e = np.empty(n)
    en = np.empty(n)
    ph = np.empty((3, n))
    qd = np.zeros(n)
    has_sens = sens_plus.shape[0] == S
    Ds = np.zeros((n, 3))
    Dn = np.zeros((n, 3))
    Dd = np.zeros((n, 3))
    Dp = np.zeros((n, 3))
    ints = np.empty(3, dtype=np.int32)  # n, info
    ints[0] = n
    ints[1] = 0
    uplo = np.empty(1, dtype=np.uint8)
    uplo[0] = 76  # 'L'
    n_p = ints[0:1].ctypes
    info_p = ints[1:2].ctypes

    # step N: e = dx+_N, P_{N|N} = P+_N
    N = S - 1
    for i in range(n):
        e[i] = dx_plus[N, act[i]]
        for j in range(n):
            Ps[i, j] = P_plus[N, act[i], act[j]]
    if has_sens:
        for i in range(n):
            for c in range(3):
                Ds[i, c] = sens_plus[N, act[i], c]
        _write_sens(sens_out, N, act, Ds)
    _write_step(target, e_out, sig_out, N, act, Ps, e)

    for k in range(N - 1, -1, -1):
        for i in range(n):
            ai = act[i]
            for j in range(n):
                P[i, j] = P_plus[k, ai, act[j]]
        for r in range(3):
            for j in range(n):
                ph[r, j] = phi_top[k, r, act[j]]
        for j in range(3, n):
            qd[j] = q_diag[k, act[j] - 3]

        # Mt = P+ Phi^T
        for i in range(n):
            for r in range(3):
                s = 0.0
                for l in range(n):
                    s += P[i, l] * ph[r, l]
                Mt[i, r] = s
            for j in range(3, n):
                Mt[i, j] = P[i, j]
        # P- = Phi Mt + Q
        for r in range(3):
            for j in range(n):
                s = q_top[k, r, act[j]]
                for l in range(n):
                    s += ph[r, l] * Mt[l, j]
                Pm[r, j] = s
        for i in range(3, n):
            for j in range(n):
                Pm[i, j] = Mt[i, j]
            for r in range(3):
                Pm[i, r] += q_top[k, r, act[i]]
            Pm[i, i] += qd[i]
        for i in range(n):  # symmetrise (the two triangles differ by rounding)
            for j in range(i):
                v = 0.5 * (Pm[i, j] + Pm[j, i])
                Pm[i, j] = v
                Pm[j, i] = v

        # scaled Cholesky factorisation and solve
        for i in range(n):
            if not Pm[i, i] > 0.0:
                return k
            d[i] = np.sqrt(Pm[i, i])
            dinv[i] = 1.0 / d[i]
        for i in range(n):
            di = dinv[i]
            for j in range(n):
                As[i, j] = Pm[i, j] * (di * dinv[j])
                C[i, j] = Mt[i, j] * dinv[j]
        _dpotrf(uplo.ctypes, n_p, As.ctypes, n_p, info_p)
        if ints[1] != 0:
            return k
        _dpotrs(uplo.ctypes, n_p, n_p, As.ctypes, n_p, C.ctypes, n_p, info_p)
        if ints[1] != 0:
            return k
        for i in range(n):
            for j in range(n):
                C[i, j] *= dinv[j]

        # e_k = dx+_k + C e_{k+1}
        for i in range(n):
            s = dx_plus[k, act[i]]
            for j in range(n):
                s += C[i, j] * e[j]
            en[i] = s

        # P_{k|N} = P+ + C (P_{k+1|N} - P-) C^T
        for i in range(n):
            for j in range(n):
                Dl[i, j] = Ps[i, j] - Pm[i, j]
        np.dot(C, Dl, W)
        np.dot(W, C.T, Pn)
        for i in range(n):
            for j in range(i):
                v = 0.5 * (Pn[i, j] + Pn[j, i]) + 0.5 * (P[i, j] + P[j, i])
                Pn[i, j] = v
                Pn[j, i] = v
            Pn[i, i] += P[i, i]

        if has_sens:
            # D_{k|N} = D+_k + C (D_{k+1|N} - Phi D+_k)   (Phi: rows 0-2 ph, then I)
            for i in range(n):
                for c in range(3):
                    Dp[i, c] = sens_plus[k, act[i], c]
            for r in range(3):
                for c in range(3):
                    v = 0.0
                    for l in range(n):
                        v += ph[r, l] * Dp[l, c]
                    Dd[r, c] = Ds[r, c] - v
            for i in range(3, n):
                for c in range(3):
                    Dd[i, c] = Ds[i, c] - Dp[i, c]
            np.dot(C, Dd, Dn)
            for i in range(n):
                for c in range(3):
                    Dn[i, c] += Dp[i, c]
            _write_sens(sens_out, k, act, Dn)
            Ds, Dn = Dn, Ds
        _write_step(target, e_out, sig_out, k, act, Pn, en)
        Ps, Pn = Pn, Ps
        e, en = en, e
    return -1


@njit(cache=True)
def _write_sens(sens_out: F64, k: int, act: NDArray[np.int64], Dk: F64) -> None:
    """Scatter the active rows ``Dk`` of step ``k``'s sensitivity (inactive rows 0)."""
    for i in range(sens_out.shape[1]):
        for c in range(3):
            sens_out[k, i, c] = 0.0
    for i in range(act.shape[0]):
        for c in range(3):
            sens_out[k, act[i], c] = Dk[i, c]


@njit(cache=True)
def _write_step(
    target: F64, e_out: F64, sig_out: F64, k: int, act: NDArray[np.int64], Pk: F64, ek: F64
) -> None:
    """Scatter the active block ``Pk``, ``ek`` of step ``k`` into the full 29-state outputs."""
    n = act.shape[0]
    nf = target.shape[1]
    if n < nf:
        for i in range(nf):
            for j in range(nf):
                target[k, i, j] = 0.0
        for i in range(n):
            ai = act[i]
            for j in range(n):
                target[k, ai, act[j]] = Pk[i, j]
    else:
        target[k] = Pk
    for i in range(n):
        ai = act[i]
        e_out[k, ai] = ek[i]
        v = Pk[i, i]
        sig_out[k, ai] = np.sqrt(v) if v > 0.0 else 0.0


# ----------------------------------------------------------------------------------------------
# dense numpy reference


def _backward_reference(
    P_plus: F64,
    P_out: F64,
    phi_top: F64,
    q_top: F64,
    q_diag: F64,
    dx_plus: F64,
    act: NDArray[np.int64],
    e_out: F64,
    sig_out: F64,
    sens_plus: F64,
    sens_out: F64,
) -> int:
    """Dense numpy/SciPy twin of :func:`_backward_kernel` (full ``Phi``, ``Q``, ``cho_solve``)."""
    S = P_plus.shape[0]
    ix = np.ix_(act, act)
    N = S - 1
    Ps = P_plus[N][ix].copy()
    e = dx_plus[N, act].copy()
    has_sens = sens_plus.shape[0] == S
    Ds = sens_plus[N][act].copy() if has_sens else np.zeros((act.size, 3))

    def write(k: int, Pk: F64, ek: F64) -> None:
        full = np.zeros((N_STATE, N_STATE))
        full[ix] = Pk
        P_out[k] = full
        e_out[k, act] = ek
        sig_out[k, act] = np.sqrt(np.clip(np.diag(Pk), 0.0, None))
        if has_sens:
            d = np.zeros((N_STATE, 3))
            d[act] = Ds
            sens_out[k] = d

    write(N, Ps, e)
    for k in range(N - 1, -1, -1):
        Phi = np.eye(N_STATE)
        Phi[0:3, :] = phi_top[k]
        Q = np.zeros((N_STATE, N_STATE))
        Q[0:3, :] = q_top[k]
        Q[:, 0:3] = q_top[k].T
        Q[3:, 3:] += np.diag(q_diag[k])
        Pp = P_plus[k][ix].copy()
        Ph = Phi[ix]
        Pm = Ph @ Pp @ Ph.T + Q[ix]
        Pm = 0.5 * (Pm + Pm.T)
        dg = np.diag(Pm)
        if not np.all(dg > 0.0):
            return k
        dsc = np.sqrt(dg)
        try:
            cf = scipy.linalg.cho_factor(Pm / np.outer(dsc, dsc), lower=True)
        except np.linalg.LinAlgError:
            return k
        # C^T = P-^-1 Phi P+  (so C = P+ Phi^T P-^-1)
        Ct = scipy.linalg.cho_solve(cf, (Ph @ Pp) / dsc[:, None]) / dsc[:, None]
        C = Ct.T
        e = dx_plus[k, act] + C @ e
        Ps = Pp + C @ (Ps - Pm) @ C.T
        Ps = 0.5 * (Ps + Ps.T)
        if has_sens:
            Dp = sens_plus[k][act]
            Ds = Dp + C @ (Ds - Ph @ Dp)
        write(k, Ps, e)
    return -1


# ----------------------------------------------------------------------------------------------
# public API


def rts_smooth(
    result: FilterResultLike,
    gyro: NDArray[Any] | None = None,
    *,
    reference: bool = False,
    in_place: bool = False,
) -> SmootherResult:
    """Run the RTS backward pass of MODEL.md section 7 over a filter run.

    Args:
        result: the filter's output (``mekf.FilterResult`` or any object with the attributes of
            :class:`FilterResultLike`).
        gyro: the raw gyro ``w~`` at each filter step [rad/s], ``(S, 3)`` (e.g.
            ``flight.gyro[result.gyro_index]``); needed for the smoothed rate ``w``.
        reference: use the dense numpy/SciPy reference pass instead of the numba kernel (slow;
            a test oracle).
        in_place: write ``P_{k|N}`` over ``result.P_plus`` (which must then be a C-contiguous
            float64 array) instead of a new array; see the module docstring on memory.

    Returns:
        The :class:`SmootherResult`.

    Raises:
        ValueError: inconsistent shapes, an inactive attitude state, non-finite inputs.
        SmootherError: ``P-_{k+1}`` not positive definite at some step (names the stamp).
    """
    t_ns = np.asarray(result.t_ns, dtype=np.int64)
    S = t_ns.shape[0]
    if S < 1:
        raise ValueError("rts_smooth: empty filter result")
    active = np.asarray(result.active, dtype=bool).reshape(-1)
    if active.shape != (N_STATE,):
        raise ValueError(f"rts_smooth: active must have shape (29,), got {active.shape}")
    if not active[0:3].all():
        raise ValueError("rts_smooth: the attitude error states 0-2 must be active")
    act = np.flatnonzero(active).astype(np.int64)

    def arr(name: str, shape: tuple[int, ...]) -> F64:
        a = np.ascontiguousarray(getattr(result, name), dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"rts_smooth: {name} must have shape {shape}, got {a.shape}")
        return a

    phi_top = arr("phi_top", (S, 3, N_STATE))
    q_top = arr("q_top", (S, 3, N_STATE))
    q_diag = arr("q_diag", (S, N_CAL))
    dx_plus = arr("dx_plus", (S, N_STATE))
    q_minus = arr("q_minus", (S, 4))
    cal_minus = arr("cal_minus", (S, N_CAL))
    if in_place:
        P_plus = result.P_plus
        if (
            not isinstance(P_plus, np.ndarray)
            or P_plus.dtype != np.float64
            or not P_plus.flags.c_contiguous
            or not P_plus.flags.writeable
        ):
            raise ValueError(
                "rts_smooth(in_place=True) needs P_plus as a writeable C-contiguous float64 array"
            )
        if P_plus.shape != (S, N_STATE, N_STATE):
            raise ValueError(
                f"rts_smooth: P_plus must have shape {(S, N_STATE, N_STATE)}, got {P_plus.shape}"
            )
    else:
        P_plus = arr("P_plus", (S, N_STATE, N_STATE))
    for name, a in (
        ("phi_top", phi_top),
        ("q_top", q_top),
        ("q_diag", q_diag),
        ("dx_plus", dx_plus),
    ):
        if not np.isfinite(a).all():
            raise ValueError(f"rts_smooth: non-finite values in {name}")

    e_out = np.zeros((S, N_STATE))
    sig_out = np.zeros((S, N_STATE))
    sens_in = getattr(result, "sens_plus", None)
    if sens_in is not None:
        sens_in = np.ascontiguousarray(sens_in, dtype=np.float64)
        if sens_in.shape != (S, N_STATE, 3):
            raise ValueError(
                f"rts_smooth: sens_plus must have shape {(S, N_STATE, 3)}, got {sens_in.shape}"
            )
        if not np.isfinite(sens_in).all():  # a record without it (NaN): no consider term
            sens_in = None
    if sens_in is None:
        sens_in = np.empty((0, N_STATE, 3))
        sens_out = sens_in
    else:
        sens_out = np.empty((S, N_STATE, 3))  # (in_place is P's only: sens_plus is kept)
    if reference:
        P_out = P_plus if in_place else np.zeros((S, N_STATE, N_STATE))
        bad = _backward_reference(
            P_plus, P_out, phi_top, q_top, q_diag, dx_plus, act, e_out, sig_out, sens_in, sens_out
        )
    else:
        P_out = P_plus if in_place else np.empty((S, N_STATE, N_STATE))
        bad = _backward_kernel(
            P_plus,
            P_out if not in_place else np.empty((0, 1, 1)),
            in_place,
            phi_top,
            q_top,
            q_diag,
            dx_plus,
            act,
            e_out,
            sig_out,
            sens_in,
            sens_out,
        )
    if bad >= 0:
        raise SmootherError(
            f"rts_smooth: predicted covariance P-_{{k+1}} not positive definite at step {bad} "
            f"(t_ns={int(t_ns[bad])}); the filter's P_plus/Q are inconsistent there"
        )

    q = fold_in(q_minus, e_out[:, 0:3])
    cal = cal_minus + e_out[:, 3:]
    w: F64 | None = None
    g: F64 | None = None
    if gyro is not None:
        g = np.asarray(gyro, dtype=np.float64)
        if g.shape != (S, 3):
            raise ValueError(f"rts_smooth: gyro must have shape {(S, 3)}, got {g.shape}")
        w = _calibrated_rate(g, cal)
    walk_sigma = np.sqrt(np.clip(q_diag[:-1].sum(axis=0), 0.0, None))
    return SmootherResult(
        t_ns=t_ns,
        is_gyro=np.asarray(result.is_gyro, dtype=bool),
        q=q,
        cal=cal,
        e=e_out,
        P=P_out,
        sigma=sig_out,
        w=w,
        gyro=g,
        active=active,
        walk_sigma=walk_sigma,
        sens=sens_out if sens_out.shape[0] == S else None,
    )


# ----------------------------------------------------------------------------------------------
# before the start: the smoothed start carried back with the gyro


@dataclass
class CarriedBack:
    """The attitude before the filter's start (:func:`carry_back`), ``P`` gyro samples.

    Attributes:
        t_ns: the samples' stamps [int64 ns], ``(P,)``, increasing, all before the start.
        q: attitude (body in ECI, paper ``[q1..q4]``), ``(P, 4)``.
        P_att: attitude-error covariance about the body axes [rad^2], ``(P, 3, 3)``.
        P_rate: covariance of the gyro calibration ``beta, m_g`` (states 3..11), ``(P, 9, 9)``.
        w: calibrated body rate ``w~ + Gamma_g(w~) m_g - beta`` [rad/s], ``(P, 3)``.
    """

    t_ns: I64
    q: F64
    P_att: F64
    P_rate: F64
    w: F64


def carry_back(
    t_ns: ArrayLike,
    gyro: ArrayLike,
    t0_ns: int,
    q0: ArrayLike,
    cal0: ArrayLike,
    P0: ArrayLike,
    qc: ArrayLike,
    hold_dt_ns: float = 0.0,
) -> CarriedBack:
    """Carry the smoothed start back over the gyro samples before it (no TAM or DSS there).

    The filter propagates ``q_{k+1} = exp(1/2 Omega(w_k) dT_k) q_k`` with the calibrated rate
    ``w_k`` of the sample at ``t_k`` over ``dT_k = t_{k+1} - t_k``, and its error state
    ``x_{k+1} = Phi_k x_k + v_k``, ``v_k ~ N(0, Q_k)`` (:func:`discretization.discretize`,
    the filter's own ``Phi``, ``Q``).  Backwards from the start ``(q0, cal0, P0)`` at
    ``t0_ns`` (the smoothed state and covariance of step 0) with the calibration held at
    ``cal0`` (a constant over the flight):

        q_k = exp(-1/2 Omega(w_k) dT_k) q_{k+1}
        P_k = Phi_k^-1 (P_{k+1} + Q_k) Phi_k^-T,   Phi^-1 = [[A^-1, -A^-1 B], [0, I]]

    so the covariance grows with the gyro's white noise and with the calibration's
    uncertainty times the rotation carried.  The magnetometer readings before the start
    are not used: the result is the post-start data's estimate of the earlier attitude,
    conservative where the field would have fixed two of its axes.  The ``Gamma_g``
    regressor is the raw reading (``gyro_regressor: raw``, the shipped one; a first pass's
    smoothed regressor does not reach before the start).  With ``hold_dt_ns > 0`` the gyro
    noise of an interval longer than it (lost readings) is the filter's held-reading noise
    (:func:`rocket_ads.estimation.mekf.hold_noise_scale`: each reading held from its stamp).

    Args:
        t_ns: stamps of the gyro samples before the start [int64 ns], ``(P,)``, increasing,
            each ``< t0_ns``.
        gyro: their raw rates ``w~`` [rad/s], ``(P, 3)``.
        t0_ns: the start's stamp (step 0).
        q0: smoothed attitude at the start ``(4,)``; ``cal0``: smoothed calibration ``(26,)``
            (the filter's coordinates; only ``beta``, ``m_g`` are used); ``P0``: smoothed
            covariance ``(29, 29)``; ``qc``: the filter's process-noise densities ``(29,)``.
        hold_dt_ns: the filter's nominal gyro interval of the held-reading noise [ns]
            (``FilterConfig.held_noise``; the record's ``hold_dt_ns``); 0 = none.

    Returns:
        The :class:`CarriedBack` attitude, covariances and rates.

    Raises:
        ValueError: inconsistent shapes, or stamps not increasing or not before ``t0_ns``.
    """
    from rocket_ads.attitude import normalize, propagation_matrix
    from rocket_ads.estimation.discretization import discretize

    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    g = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
    n = t.size
    if g.shape[0] != n:
        raise ValueError(f"carry_back: {n} stamps but {g.shape[0]} gyro samples")
    if n and (np.any(np.diff(t) <= 0) or t[-1] >= int(t0_ns)):
        raise ValueError("carry_back: stamps must increase and precede the start")
    cal = np.asarray(cal0, dtype=np.float64).reshape(N_CAL)
    P = np.array(P0, dtype=np.float64).reshape(N_STATE, N_STATE)
    w = corrected_rate(g, cal[CAL_MG], cal[CAL_BETA]) if n else np.empty((0, 3))
    dt = np.diff(np.concatenate([t, [int(t0_ns)]])) * 1e-9
    if n:
        qcs = np.asarray(qc, dtype=np.float64)
        if hold_dt_ns > 0.0:
            # mekf.hold_noise_scale of each reading held from its stamp (tau1 = 0), vectorised
            b = np.diff(np.concatenate([t, [int(t0_ns)]])).astype(np.float64)
            dT = float(hold_dt_ns)
            scale = np.where(b <= dT, 1.0, (b * b / dT) / np.maximum(b, 1.0))
            if np.any(scale != 1.0):
                qcs = np.repeat(qcs.reshape(1, -1), n, axis=0)
                qcs[:, 0:3] *= scale[:, None]
        phi_top, q_top, q_diag = discretize(w, g, dt, qcs)
    else:
        phi_top, q_top, q_diag = (
            np.empty((0, 3, N_STATE)),
            np.empty((0, 3, N_STATE)),
            np.empty((0, N_CAL)),
        )
    q_out = np.empty((n, 4))
    P_att = np.empty((n, 3, 3))
    P_rate = np.empty((n, 9, 9))
    if n:
        a_inv = np.linalg.inv(phi_top[:, :, 0:3])
        T = np.concatenate([a_inv, -a_inv @ phi_top[:, :, 3:]], axis=2)  # rows 0-2 of Phi^-1
        _carry_back_kernel(
            np.ascontiguousarray(T),
            np.ascontiguousarray(q_top),
            np.ascontiguousarray(q_diag),
            np.ascontiguousarray(propagation_matrix(w, -dt)),
            normalize(np.asarray(q0, dtype=np.float64).reshape(4)),
            P,
            q_out,
            P_att,
            P_rate,
        )
    return CarriedBack(t, q_out, P_att, P_rate, np.asarray(w, dtype=np.float64))


@njit(cache=True)
def _carry_back_kernel(  # pragma: no cover - numba
    T: F64, q_top: F64, q_diag: F64, Mq: F64, q: F64, P: F64, q_out: F64, P_att: F64, P_rate: F64
) -> None:
    """The backward loop of :func:`carry_back` (``P`` is overwritten).

    ``Phi^-1`` differs from the identity in rows 0-2 only (``T_k``), so with ``M = P + Q``:
    ``X = T M`` (3 x n), ``P[0:3, 0:3] = X T^T``, ``P[0:3, 3:] = X[:, 3:]`` (and its
    transpose), ``P[3:, 3:] = M[3:, 3:]``.
    """
    n_steps = T.shape[0]
    ns = P.shape[0]
    X = np.empty((3, ns))
    for k in range(n_steps - 1, -1, -1):
        qn = Mq[k] @ q
        q = qn / np.sqrt(np.sum(qn * qn))
        for i in range(3):  # M = P + Q (rows/columns 0-2 from q_top, diagonal below)
            for j in range(ns):
                P[i, j] += q_top[k, i, j]
                if j >= 3:
                    P[j, i] += q_top[k, i, j]
        for j in range(3, ns):
            P[j, j] += q_diag[k, j - 3]
        for i in range(3):
            for j in range(ns):
                acc = 0.0
                for m in range(ns):
                    acc += T[k, i, m] * P[m, j]
                X[i, j] = acc
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for m in range(ns):
                    acc += X[i, m] * T[k, j, m]
                P[i, j] = acc
        for i in range(3):
            for j in range(i + 1, 3):
                v = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v
            for j in range(3, ns):
                P[i, j] = X[i, j]
                P[j, i] = X[i, j]
        q_out[k] = q
        P_att[k] = P[0:3, 0:3]
        P_rate[k] = P[3:12, 3:12]
