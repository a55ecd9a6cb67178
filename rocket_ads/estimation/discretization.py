"""Discretisation of the MEKF error dynamics (MODEL.md sections 3-4, P-27..31).

Continuous model (G = I29, process-noise spectral density ``Qc = diag(qc)``, ``qc`` (29,)):

    F = [[-W, C], [0, 0]],    W = [w_hat x],    C = [-I3, Gamma_g(w~), 0_{3x9}, 0_{3x3}, 0_{3x5}]

Only rows 0-2 of ``F`` are non-zero, so

    Phi = exp(F dT) = [[R, J C], [0, I26]],   R = exp(-W dT),   J = int_0^dT exp(-W s) ds

and, with ``Phi(s)`` the transition over ``s``, ``Q = int_0^dT Phi(s) Qc Phi(s)^T ds`` has

    Q_aa = int_0^dT [R(s) Qa R(s)^T + J(s) M J(s)^T] ds          (3x3, rows/cols 0-2)
    Q_ac = (int_0^dT J(s) ds) C Qcal                               (3x26)
    Q_cc = Qcal dT                                                 (26x26, diagonal)

where ``Qa = diag(qc[0:3])`` (gyro white noise), ``Qcal = diag(qc[3:29])`` and
``M = C Qcal C^T = diag(qc[3:6]) + Gamma_g diag(qc[6:12]) Gamma_g^T``.

Closed form.  Put ``x = |w_hat| dT``, ``Om = W dT`` (so ``Om^3 = -x^2 Om``) and ``tau = s/dT``.
Rodrigues gives ``R(tau) = a0 I + a1 Om + a2 Om^2`` and ``J(tau)/dT = b0 I + b1 Om + b2 Om^2``:

    a0 = 1,   a1 = -sin(x tau)/x,        a2 = (1 - cos(x tau))/x^2
    b0 = tau, b1 = -(1 - cos(x tau))/x^2, b2 = (x tau - sin(x tau))/x^3      (b_i' = a_i)

Because ``Om^T = -Om``, ``R M R^T = sum_ij a_i a_j (-1)^j Om^i M Om^j``, hence

    Q_aa = dT   sum_ij Ia_ij (-1)^j Om^i Qa Om^j + dT^3 sum_ij Ib_ij (-1)^j Om^i M Om^j
    Q_ac = dT^2 (Bb_0 I + Bb_1 Om + Bb_2 Om^2) C Qcal
    R    = I + a1(1) Om + a2(1) Om^2,       J = dT (I + b1(1) Om + b2(1) Om^2)

with the scalar integrals ``Ia_ij = int_0^1 a_i a_j dtau``, ``Ib_ij = int_0^1 b_i b_j dtau``,
``Bb_i = int_0^1 b_i dtau``.  Each is a function of ``x`` only, evaluated

* for ``x >= 1`` in closed form: every ``a_i``, ``b_i`` is a combination of the basis
  ``{1, tau, sin(x tau), cos(x tau)}``, so ``int f g = f^T G g`` with the Gram matrix
  ``G = int_0^1 e e^T dtau`` (entries ``1, 1/2, 1/3, (1-cos x)/x, sin x/x,
  (sin x - x cos x)/x^2, (x sin x + cos x - 1)/x^2, 1/2 -+ sin 2x/(4x), sin^2 x/(2x)``);
* for ``x < 1`` (every practical gyro step: the IMEF spin of 6 rev/s at 200 Hz is
  ``x = 0.19``) by the Taylor series in ``x^2`` obtained by integrating the series of the
  ``a_i``, ``b_i`` term by term (``a1 = -sum (-1)^k x^2k tau^(2k+1)/(2k+1)!`` etc.), 12 terms,
  truncation below 1e-20 relative, no cancellation.

Both branches agree with the dense Van Loan matrix exponential (:func:`van_loan`, the test
oracle) to ~1e-12 relative.

``discretize_1`` is the per-step ``numba`` kernel used by the filter loop; :func:`discretize`
is the vectorised numpy version (leading axes ``...``).  The structured outputs are

* ``phi_top`` (..., 3, 29): rows 0-2 of ``Phi`` (rows 3-28 are the identity),
* ``q_top``   (..., 3, 29): rows 0-2 of ``Q``,
* ``q_diag``  (..., 26):    the diagonal of the calibration block ``Q_cc`` (the rest of that
  block is zero).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from rocket_ads.estimation.state import N_CAL, N_STATE
from rocket_ads.sensors.gyro import gamma_g, gamma_g_1

Array = NDArray[np.float64]

__all__ = [
    "process_matrix",
    "van_loan",
    "scalar_integrals",
    "discretize",
    "discretize_1",
    "assemble",
    "N_SERIES",
    "X_SERIES",
]

#: Below this ``x = |w| dT`` the scalar integrals use their Taylor series.
X_SERIES = 1.0
#: Number of terms (powers of ``x^2``) of the series.
N_SERIES = 12

# Index of each scalar function in the table returned by scalar_integrals:
#  0..5  Ia_00 Ia_01 Ia_02 Ia_11 Ia_12 Ia_22
#  6..11 Ib_00 Ib_01 Ib_02 Ib_11 Ib_12 Ib_22
# 12..14 Bb_0 Bb_1 Bb_2
# 15..16 a1(1) a2(1)
# 17..18 b1(1) b2(1)
N_FUN = 19
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _series_tables() -> Array:
    """Taylor coefficients ``c[f, m]`` with ``fun_f(x) = sum_m c[f, m] x^(2m)``.

    Each ``a_i``/``b_i`` is ``sum_k d_k x^2k tau^(p + 2k)``; products and integrals over
    ``tau in [0, 1]`` follow term by term (``int tau^n = 1/(n+1)``).
    """
    n = N_SERIES
    fact = [float(math.factorial(k)) for k in range(2 * n + 8)]
    # (power p, coefficients d_k) for a0, a1, a2, b0, b1, b2
    a = [
        (0, np.array([1.0] + [0.0] * (n - 1))),
        (1, np.array([-((-1.0) ** k) / fact[2 * k + 1] for k in range(n)])),
        (2, np.array([((-1.0) ** k) / fact[2 * k + 2] for k in range(n)])),
    ]
    b = [
        (1, np.array([1.0] + [0.0] * (n - 1))),
        (2, np.array([-((-1.0) ** k) / fact[2 * k + 2] for k in range(n)])),
        (3, np.array([((-1.0) ** k) / fact[2 * k + 3] for k in range(n)])),
    ]
    tab = np.zeros((N_FUN, n))

    def prod_int(f: tuple[int, Array], g: tuple[int, Array]) -> Array:
        p, c = f
        q, d = g
        out = np.zeros(n)
        for m in range(n):
            s = 0.0
            for k in range(m + 1):
                s += c[k] * d[m - k]
            out[m] = s / (p + q + 2 * m + 1)
        return out

    for idx, (i, j) in enumerate(_PAIRS):
        tab[idx] = prod_int(a[i], a[j])
        tab[6 + idx] = prod_int(b[i], b[j])
    for i in range(3):
        p, c = b[i]
        tab[12 + i] = c / (p + 2 * np.arange(n) + 1)
    tab[15] = a[1][1]
    tab[16] = a[2][1]
    tab[17] = b[1][1]
    tab[18] = b[2][1]
    return tab


_SERIES = _series_tables()


def _closed_form(x: float) -> Array:
    """The 19 scalar functions at ``x`` (> 0, meant for ``x >= X_SERIES``) in closed form."""
    s, c = math.sin(x), math.cos(x)
    x2, x3 = x * x, x * x * x
    # basis e(tau) = [1, tau, sin(x tau), cos(x tau)]
    coef = np.zeros((6, 4))
    coef[0, 0] = 1.0  # a0
    coef[1, 2] = -1.0 / x  # a1
    coef[2, 0], coef[2, 3] = 1.0 / x2, -1.0 / x2  # a2
    coef[3, 1] = 1.0  # b0
    coef[4, 0], coef[4, 3] = -1.0 / x2, 1.0 / x2  # b1
    coef[5, 1], coef[5, 2] = 1.0 / x2, -1.0 / x3  # b2
    g = np.empty((4, 4))
    g[0, 0] = 1.0
    g[0, 1] = 0.5
    g[0, 2] = (1.0 - c) / x
    g[0, 3] = s / x
    g[1, 1] = 1.0 / 3.0
    g[1, 2] = (s - x * c) / x2
    g[1, 3] = (x * s + c - 1.0) / x2
    g[2, 2] = 0.5 - math.sin(2.0 * x) / (4.0 * x)
    g[2, 3] = s * s / (2.0 * x)
    g[3, 3] = 0.5 + math.sin(2.0 * x) / (4.0 * x)
    for i in range(4):
        for j in range(i):
            g[i, j] = g[j, i]
    out = np.empty(N_FUN)
    for idx, (i, j) in enumerate(_PAIRS):
        out[idx] = coef[i] @ g @ coef[j]
        out[6 + idx] = coef[3 + i] @ g @ coef[3 + j]
    for i in range(3):
        out[12 + i] = coef[3 + i] @ g[0]
    e1 = np.array([1.0, 1.0, s, c])
    out[15] = coef[1] @ e1
    out[16] = coef[2] @ e1
    out[17] = coef[4] @ e1
    out[18] = coef[5] @ e1
    return out


def scalar_integrals(x: ArrayLike) -> Array:
    """The scalar functions of ``x = |w_hat| dT`` used by the closed form (module docstring).

    Args:
        x: rotation angles per step [rad], shape ``(...)``, ``x >= 0``.

    Returns:
        Shape ``(..., 19)``: ``Ia_00 Ia_01 Ia_02 Ia_11 Ia_12 Ia_22, Ib_00 Ib_01 Ib_02 Ib_11
        Ib_12 Ib_22, Bb_0 Bb_1 Bb_2, a1(1) a2(1), b1(1) b2(1)``.
    """
    x = np.asarray(x, dtype=np.float64)
    x2 = x * x
    # Horner in x^2 for the series branch (all x; replaced where x >= X_SERIES).
    out = np.zeros(x.shape + (N_FUN,))
    for m in range(N_SERIES - 1, -1, -1):
        out = out * x2[..., None] + _SERIES[:, m]
    big = x >= X_SERIES
    if np.any(big):
        out[big] = np.array([_closed_form(float(v)) for v in x[big]])
    return out


@numba.njit(cache=True)
def _closed_form_1(x: float, out: Array) -> None:  # pragma: no cover - numba
    """Numba twin of :func:`_closed_form` (fills ``out`` (19,))."""
    s = math.sin(x)
    c = math.cos(x)
    s2 = math.sin(2.0 * x)
    x2 = x * x
    x3 = x2 * x
    coef = np.zeros((6, 4))
    coef[0, 0] = 1.0
    coef[1, 2] = -1.0 / x
    coef[2, 0] = 1.0 / x2
    coef[2, 3] = -1.0 / x2
    coef[3, 1] = 1.0
    coef[4, 0] = -1.0 / x2
    coef[4, 3] = 1.0 / x2
    coef[5, 1] = 1.0 / x2
    coef[5, 2] = -1.0 / x3
    g = np.empty((4, 4))
    g[0, 0] = 1.0
    g[0, 1] = 0.5
    g[0, 2] = (1.0 - c) / x
    g[0, 3] = s / x
    g[1, 1] = 1.0 / 3.0
    g[1, 2] = (s - x * c) / x2
    g[1, 3] = (x * s + c - 1.0) / x2
    g[2, 2] = 0.5 - s2 / (4.0 * x)
    g[2, 3] = s * s / (2.0 * x)
    g[3, 3] = 0.5 + s2 / (4.0 * x)
    for i in range(4):
        for j in range(i):
            g[i, j] = g[j, i]
    pi = (0, 0, 0, 1, 1, 2)
    pj = (0, 1, 2, 1, 2, 2)
    for idx in range(6):
        ta = 0.0
        tb = 0.0
        for k in range(4):
            for m in range(4):
                ta += coef[pi[idx], k] * g[k, m] * coef[pj[idx], m]
                tb += coef[3 + pi[idx], k] * g[k, m] * coef[3 + pj[idx], m]
        out[idx] = ta
        out[6 + idx] = tb
    for i in range(3):
        t = 0.0
        for k in range(4):
            t += coef[3 + i, k] * g[0, k]
        out[12 + i] = t
    out[15] = -s / x
    out[16] = (1.0 - c) / x2
    out[17] = -(1.0 - c) / x2
    out[18] = (x - s) / x3


@numba.njit(cache=True)
def _scalar_integrals_1(x: float, out: Array) -> None:  # pragma: no cover - numba
    """Per-step :func:`scalar_integrals` (fills ``out`` (19,))."""
    if x >= X_SERIES:
        _closed_form_1(x, out)
        return
    x2 = x * x
    for f in range(N_FUN):
        acc = 0.0
        for m in range(N_SERIES - 1, -1, -1):
            acc = acc * x2 + _SERIES[f, m]
        out[f] = acc


@numba.njit(cache=True)
def _mat3(a: Array, b: Array, out: Array) -> None:  # pragma: no cover - numba
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@numba.njit(cache=True)
def discretize_1(
    w_hat: Array,
    w_meas: Array,
    dt: float,
    qc: Array,
    phi_top: Array,
    q_top: Array,
    q_diag: Array,
) -> None:  # pragma: no cover - numba
    """Per-step structured ``Phi`` and ``Q`` (closed form of the module docstring).

    Args:
        w_hat: calibrated body rate ``w_hat`` [rad/s], (3,).
        w_meas: measured (raw) rate ``w~`` [rad/s] entering ``Gamma_g``, (3,).
        dt: interval [s] (>= 0).
        qc: process-noise spectral densities, (29,) (state order; units^2/s).
        phi_top: output (3, 29), rows 0-2 of ``Phi``.
        q_top: output (3, 29), rows 0-2 of ``Q``.
        q_diag: output (26,), diagonal of the calibration block of ``Q``.
    """
    x = math.sqrt(w_hat[0] ** 2 + w_hat[1] ** 2 + w_hat[2] ** 2) * dt
    fn = np.empty(N_FUN)
    _scalar_integrals_1(x, fn)
    # Om = [w_hat x] dt and its square
    om = np.zeros((3, 3))
    om[0, 1] = -w_hat[2] * dt
    om[0, 2] = w_hat[1] * dt
    om[1, 0] = w_hat[2] * dt
    om[1, 2] = -w_hat[0] * dt
    om[2, 0] = -w_hat[1] * dt
    om[2, 1] = w_hat[0] * dt
    om2 = np.empty((3, 3))
    _mat3(om, om, om2)
    # R and J
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            R[i, j] = e + fn[15] * om[i, j] + fn[16] * om2[i, j]
            J[i, j] = dt * (e + fn[17] * om[i, j] + fn[18] * om2[i, j])
    # Gamma_g(w~) and C (3 x 26) restricted to its non-zero columns 0..8 (beta, m_g)
    gam = np.empty((3, 6))
    gamma_g_1(w_meas, gam)
    Cn = np.zeros((3, 9))
    for i in range(3):
        Cn[i, i] = -1.0
        for j in range(6):
            Cn[i, 3 + j] = gam[i, j]
    for i in range(3):
        for j in range(N_STATE):
            phi_top[i, j] = 0.0
            q_top[i, j] = 0.0
        for j in range(3):
            phi_top[i, j] = R[i, j]
        for j in range(9):
            acc = 0.0
            for m in range(3):
                acc += J[i, m] * Cn[m, j]
            phi_top[i, 3 + j] = acc
    # M = C Qcal C^T
    M = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(9):
                acc += Cn[i, m] * qc[3 + m] * Cn[j, m]
            M[i, j] = acc
    # Q_aa = dt sum Ia_ij (-1)^j Om^i Qa Om^j + dt^3 sum Ib_ij (-1)^j Om^i M Om^j.
    # For i != j the (j, i) term is (-1)^i Om^j X Om^i = (-1)^j (Om^i X Om^j)^T (X symmetric,
    # Om^T = -Om), so each unordered pair is computed once.
    pows = np.empty((3, 3, 3))
    for i in range(3):
        for j in range(3):
            pows[0, i, j] = 1.0 if i == j else 0.0
            pows[1, i, j] = om[i, j]
            pows[2, i, j] = om2[i, j]
    Qa = np.zeros((3, 3))
    for i in range(3):
        Qa[i, i] = qc[i]
    tmp = np.empty((3, 3))
    tmp2 = np.empty((3, 3))
    qaa = np.zeros((3, 3))
    dt3 = dt * dt * dt
    pi = (0, 0, 0, 1, 1, 2)
    pj = (0, 1, 2, 1, 2, 2)
    for idx in range(6):
        i = pi[idx]
        j = pj[idx]
        sgn = 1.0 if j % 2 == 0 else -1.0
        # Om^i Qa Om^j  and  Om^i M Om^j
        _mat3(pows[i], Qa, tmp)
        _mat3(tmp, pows[j], tmp2)
        ca = dt * fn[idx] * sgn
        for r in range(3):
            for c in range(3):
                qaa[r, c] += ca * tmp2[r, c]
        if i != j:
            for r in range(3):
                for c in range(3):
                    qaa[r, c] += ca * tmp2[c, r]
    # the M (calibration-driven) sum
    for idx in range(6):
        i = pi[idx]
        j = pj[idx]
        sgn = 1.0 if j % 2 == 0 else -1.0
        _mat3(pows[i], M, tmp)
        _mat3(tmp, pows[j], tmp2)
        cb = dt3 * fn[6 + idx] * sgn
        for r in range(3):
            for c in range(3):
                qaa[r, c] += cb * tmp2[r, c]
        if i != j:
            for r in range(3):
                for c in range(3):
                    qaa[r, c] += cb * tmp2[c, r]
    for r in range(3):
        for c in range(3):
            q_top[r, c] = 0.5 * (qaa[r, c] + qaa[c, r])
    # Q_ac = dt^2 (Bb0 I + Bb1 Om + Bb2 Om^2) C Qcal
    dt2 = dt * dt
    for r in range(3):
        for j in range(9):
            acc = 0.0
            for m in range(3):
                e = 1.0 if r == m else 0.0
                kb = dt2 * (fn[12] * e + fn[13] * om[r, m] + fn[14] * om2[r, m])
                acc += kb * Cn[m, j]
            q_top[r, 3 + j] = acc * qc[3 + j]
    for j in range(N_CAL):
        q_diag[j] = qc[3 + j] * dt


def process_matrix(w_hat: ArrayLike, w_meas: ArrayLike) -> Array:
    """Dense system matrix ``F`` of the error dynamics (MODEL.md section 3).

    ``F[0:3, 0:3] = -[w_hat x]``, ``F[0:3, 3:6] = -I3``, ``F[0:3, 6:12] = Gamma_g(w~)``, zero
    elsewhere.

    Args:
        w_hat: calibrated body rate [rad/s], ``(..., 3)``.
        w_meas: raw measured rate ``w~`` [rad/s], ``(..., 3)``.

    Returns:
        Shape ``(..., 29, 29)``.
    """
    w_hat = np.asarray(w_hat, dtype=np.float64)
    w_meas = np.asarray(w_meas, dtype=np.float64)
    lead = np.broadcast_shapes(w_hat.shape[:-1], w_meas.shape[:-1])
    F = np.zeros(lead + (N_STATE, N_STATE))
    wx, wy, wz = w_hat[..., 0], w_hat[..., 1], w_hat[..., 2]
    F[..., 0, 1], F[..., 0, 2] = wz, -wy
    F[..., 1, 0], F[..., 1, 2] = -wz, wx
    F[..., 2, 0], F[..., 2, 1] = wy, -wx
    F[..., 0:3, 3:6] = -np.eye(3)
    F[..., 0:3, 6:12] = gamma_g(w_meas)
    return F


def van_loan(F: ArrayLike, Qc: ArrayLike, dt: float) -> tuple[Array, Array]:
    """Dense Van Loan discretisation (P-29..31), ``G = I``; the test oracle.

    ``A = [[-F, Qc], [0, F^T]] dT``, ``B = expm(A)``, ``Phi = B22^T``, ``Q = B22^T B12``.

    Args:
        F: system matrix, ``(n, n)``.
        Qc: spectral density, ``(n, n)`` or its diagonal ``(n,)``.
        dt: interval [s].

    Returns:
        ``(Phi, Q)``, each ``(n, n)``.
    """
    F = np.asarray(F, dtype=np.float64)
    Qc = np.asarray(Qc, dtype=np.float64)
    if Qc.ndim == 1:
        Qc = np.diag(Qc)
    n = F.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, :n] = -F
    A[:n, n:] = Qc
    A[n:, n:] = F.T
    Bm = scipy.linalg.expm(A * dt)
    B12 = Bm[:n, n:]
    B22 = Bm[n:, n:]
    Phi = B22.T
    Q = B22.T @ B12
    return Phi, Q


def discretize(
    w_hat: ArrayLike, w_meas: ArrayLike, dt: ArrayLike, qc: ArrayLike
) -> tuple[Array, Array, Array]:
    """Vectorised structured ``Phi`` and ``Q`` (closed form of the module docstring).

    Args:
        w_hat: calibrated body rates [rad/s], ``(..., 3)``.
        w_meas: raw measured rates ``w~`` [rad/s], ``(..., 3)``.
        dt: intervals [s], shape ``(...)`` (broadcast).
        qc: spectral densities, ``(29,)`` or ``(..., 29)``.

    Returns:
        ``phi_top (..., 3, 29)``, ``q_top (..., 3, 29)``, ``q_diag (..., 26)``.
    """
    w_hat = np.asarray(w_hat, dtype=np.float64)
    w_meas = np.asarray(w_meas, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    qc = np.asarray(qc, dtype=np.float64)
    lead = np.broadcast_shapes(w_hat.shape[:-1], w_meas.shape[:-1], dt.shape, qc.shape[:-1])
    w_hat = np.broadcast_to(w_hat, lead + (3,))
    w_meas = np.broadcast_to(w_meas, lead + (3,))
    dt = np.broadcast_to(dt, lead)
    qc = np.broadcast_to(qc, lead + (N_STATE,))
    x = np.linalg.norm(w_hat, axis=-1) * dt
    fn = scalar_integrals(x)
    d1 = dt[..., None, None]
    om = np.zeros(lead + (3, 3))
    om[..., 0, 1], om[..., 0, 2] = -w_hat[..., 2], w_hat[..., 1]
    om[..., 1, 0], om[..., 1, 2] = w_hat[..., 2], -w_hat[..., 0]
    om[..., 2, 0], om[..., 2, 1] = -w_hat[..., 1], w_hat[..., 0]
    om = om * d1
    om2 = om @ om
    eye = np.eye(3)
    pows = [np.broadcast_to(eye, lead + (3, 3)), om, om2]

    def f(k: int) -> Array:
        return fn[..., k][..., None, None]

    R = eye + f(15) * om + f(16) * om2
    J = d1 * (eye + f(17) * om + f(18) * om2)
    Cn = np.zeros(lead + (3, 9))
    Cn[..., :, 0:3] = -eye
    Cn[..., :, 3:9] = gamma_g(w_meas)
    phi_top = np.zeros(lead + (3, N_STATE))
    phi_top[..., 0:3] = R
    phi_top[..., 3:12] = J @ Cn
    Qa = qc[..., 0:3, None] * eye
    M = np.einsum("...im,...m,...jm->...ij", Cn, qc[..., 3:12], Cn)
    qaa = np.zeros(lead + (3, 3))
    for idx, (i, j) in enumerate(_PAIRS):
        for X, k, scale in ((Qa, idx, d1), (M, 6 + idx, d1**3)):
            term = pows[i] @ X @ pows[j]
            c = scale * f(k)
            qaa = qaa + c * (-1.0) ** j * term
            if i != j:
                qaa = qaa + c * (-1.0) ** j * np.swapaxes(term, -1, -2)
    q_top = np.zeros(lead + (3, N_STATE))
    q_top[..., 0:3] = 0.5 * (qaa + np.swapaxes(qaa, -1, -2))
    Kb = d1**2 * (f(12) * eye + f(13) * om + f(14) * om2)
    q_top[..., 3:12] = (Kb @ Cn) * qc[..., None, 3:12]
    q_diag = qc[..., 3:] * dt[..., None]
    return phi_top, q_top, np.array(q_diag)


def assemble(phi_top: ArrayLike, q_top: ArrayLike, q_diag: ArrayLike) -> tuple[Array, Array]:
    """Dense ``Phi`` and ``Q`` (..., 29, 29) from their structured parts.

    ``Phi = [[phi_top], [0 | I26]]``; ``Q`` has rows/columns 0-2 from ``q_top`` (symmetric)
    and ``diag(q_diag)`` in the calibration block.
    """
    phi_top = np.asarray(phi_top, dtype=np.float64)
    q_top = np.asarray(q_top, dtype=np.float64)
    q_diag = np.asarray(q_diag, dtype=np.float64)
    lead = phi_top.shape[:-2]
    Phi = np.zeros(lead + (N_STATE, N_STATE))
    Phi[..., 3:, 3:] = np.eye(N_CAL)
    Phi[..., 0:3, :] = phi_top
    Q = np.zeros(lead + (N_STATE, N_STATE))
    Q[..., 0:3, :] = q_top
    Q[..., 3:, 0:3] = np.swapaxes(q_top[..., :, 3:], -1, -2)
    idx = np.arange(3, N_STATE)
    Q[..., idx, idx] = q_diag
    return Phi, Q
