"""Three-axis magnetometer (TAM) model of MODEL.md section 2.2 and its Jacobian (section 5).

    B~ = Sm (A(q) B_eci + b) + v_TAM,          v_TAM ~ N(0, s_TAM^2 I3)

    Sm = I3 + Mm = [[1+lmx, rxy,   rxz  ],
                    [ryx,   1+lmy, ryz  ],
                    [rzx,   rzy,   1+lmz]]
    m_m = [rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy]

    Mm v = Gamma_m(v) m_m,
    Gamma_m(v) = [[vy, vz, 0,  vx, 0,  0,  0,  0,  0 ],
                  [0,  0,  vz, 0,  vy, 0,  vx, 0,  0 ],
                  [0,  0,  0,  0,  0,  vz, 0,  vx, vy]]

The bias ``b`` (nT) sits *inside* the scale/misalignment matrix.  With the small attitude
error ``A(q) = (I3 - [da x]) A(q_bar)`` the measurement Jacobian with respect to the 29-state
error (layout of :mod:`rocket_ads.estimation.state`) has, with ``u = A(q_bar) B_eci`` and
``v = u + b``,

    dh/dda = Sm [u x],     dh/dm_m = Gamma_m(v),     dh/db = Sm,     zeros elsewhere.

All of these are exact derivatives of the nonlinear model at ``da = 0`` (the model is linear
in ``m_m`` and ``b`` separately, bilinear jointly).  Units: nT.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.attitude import attitude_matrix, skew
from rocket_ads.estimation.state import DA, MM, N_STATE, B

Array = NDArray[np.float64]

__all__ = [
    "sm_matrix",
    "gamma_m",
    "tam_predict",
    "tam_jacobian",
    "tam_predict_jac_1",
]

_DA0 = DA.start
_MM0 = MM.start
_B0 = B.start


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=np.float64)


def sm_matrix(m_m: ArrayLike) -> Array:
    """Scale/misalignment matrix ``Sm = I3 + Mm``.

    Args:
        m_m: ``[rxy, rxz, ryz, lmx, lmy, lmz, ryx, rzx, rzy]``, shape ``(..., 9)``.

    Returns:
        ``Sm``, shape ``(..., 3, 3)``.
    """
    m = _f(m_m)
    out = np.empty(m.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1.0 + m[..., 3]
    out[..., 0, 1] = m[..., 0]
    out[..., 0, 2] = m[..., 1]
    out[..., 1, 0] = m[..., 6]
    out[..., 1, 1] = 1.0 + m[..., 4]
    out[..., 1, 2] = m[..., 2]
    out[..., 2, 0] = m[..., 7]
    out[..., 2, 1] = m[..., 8]
    out[..., 2, 2] = 1.0 + m[..., 5]
    return out


def gamma_m(v: ArrayLike) -> Array:
    """``Gamma_m(v)`` with ``(Sm - I3) v = Gamma_m(v) m_m``.

    Args:
        v: vectors [nT], shape ``(..., 3)``.

    Returns:
        Shape ``(..., 3, 9)``.
    """
    v = _f(v)
    out = np.zeros(v.shape[:-1] + (3, 9))
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 0] = vy
    out[..., 0, 1] = vz
    out[..., 0, 3] = vx
    out[..., 1, 2] = vz
    out[..., 1, 4] = vy
    out[..., 1, 6] = vx
    out[..., 2, 5] = vz
    out[..., 2, 7] = vx
    out[..., 2, 8] = vy
    return out


def tam_predict(q: ArrayLike, B_eci: ArrayLike, m_m: ArrayLike, b: ArrayLike) -> Array:
    """Modelled (noise-free) TAM reading ``Sm (A(q) B_eci + b)`` [nT].

    Args:
        q: attitudes (scalar last), shape ``(..., 4)``.
        B_eci: reference field in ECI [nT], shape ``(..., 3)``.
        m_m: TAM scale/misalignment, shape ``(..., 9)``.
        b: TAM bias [nT], shape ``(..., 3)``.

    Returns:
        Shape ``(..., 3)`` (broadcast of the leading shapes).
    """
    u = np.einsum("...ij,...j->...i", attitude_matrix(q), _f(B_eci))
    v = u + _f(b)
    return np.einsum("...ij,...j->...i", sm_matrix(m_m), v)


def tam_jacobian(q: ArrayLike, B_eci: ArrayLike, m_m: ArrayLike, b: ArrayLike) -> Array:
    """Rows of ``H`` of the TAM with respect to the 29-element error state.

    ``dh/dda = Sm [u x]``, ``dh/dm_m = Gamma_m(v)``, ``dh/db = Sm`` with ``u = A(q) B_eci``,
    ``v = u + b``; zero for ``beta``, ``m_g`` and ``m_s``.

    Args:
        q: a-priori attitudes, shape ``(..., 4)``.
        B_eci: reference field [nT], shape ``(..., 3)``.
        m_m: shape ``(..., 9)``;  b: shape ``(..., 3)`` [nT].

    Returns:
        Shape ``(..., 3, 29)`` [nT per state unit].
    """
    u = np.einsum("...ij,...j->...i", attitude_matrix(q), _f(B_eci))
    b = _f(b)
    sm = sm_matrix(m_m)
    u, b = np.broadcast_arrays(u, b)
    lead = np.broadcast_shapes(u.shape[:-1], sm.shape[:-2])
    H = np.zeros(lead + (3, N_STATE))
    H[..., :, DA] = sm @ skew(u)
    H[..., :, MM] = gamma_m(u + b)
    H[..., :, B] = sm
    return H


@numba.njit(cache=True)
def tam_predict_jac_1(
    A: Array, B_eci: Array, m_m: Array, b: Array, H_out: Array
) -> Array:  # pragma: no cover - numba
    """Per-sample TAM prediction and Jacobian.

    Args:
        A: attitude matrix ``A(q_bar)`` (ECI -> body), (3, 3).
        B_eci: reference field [nT], (3,).
        m_m: (9,);  b: (3,) [nT].
        H_out: (3, 29) output (may be a view of a larger ``H``); every element is written
            (zeros outside the ``da``, ``m_m`` and ``b`` columns).

    Returns:
        ``h = Sm (A B_eci + b)``, (3,) [nT].
    """
    u = np.empty(3)
    for i in range(3):
        u[i] = A[i, 0] * B_eci[0] + A[i, 1] * B_eci[1] + A[i, 2] * B_eci[2]
    vx = u[0] + b[0]
    vy = u[1] + b[1]
    vz = u[2] + b[2]
    sm = np.empty((3, 3))
    sm[0, 0] = 1.0 + m_m[3]
    sm[0, 1] = m_m[0]
    sm[0, 2] = m_m[1]
    sm[1, 0] = m_m[6]
    sm[1, 1] = 1.0 + m_m[4]
    sm[1, 2] = m_m[2]
    sm[2, 0] = m_m[7]
    sm[2, 1] = m_m[8]
    sm[2, 2] = 1.0 + m_m[5]
    h = np.empty(3)
    for i in range(3):
        h[i] = sm[i, 0] * vx + sm[i, 1] * vy + sm[i, 2] * vz
        for j in range(H_out.shape[1]):
            H_out[i, j] = 0.0
    # Sm [u x]:  [u x] = [[0,-u3,u2],[u3,0,-u1],[-u2,u1,0]]
    for i in range(3):
        H_out[i, _DA0 + 0] = sm[i, 1] * u[2] - sm[i, 2] * u[1]
        H_out[i, _DA0 + 1] = -sm[i, 0] * u[2] + sm[i, 2] * u[0]
        H_out[i, _DA0 + 2] = sm[i, 0] * u[1] - sm[i, 1] * u[0]
        for j in range(3):
            H_out[i, _B0 + j] = sm[i, j]
    H_out[0, _MM0 + 0] = vy
    H_out[0, _MM0 + 1] = vz
    H_out[0, _MM0 + 3] = vx
    H_out[1, _MM0 + 2] = vz
    H_out[1, _MM0 + 4] = vy
    H_out[1, _MM0 + 6] = vx
    H_out[2, _MM0 + 5] = vz
    H_out[2, _MM0 + 7] = vx
    H_out[2, _MM0 + 8] = vy
    return h
