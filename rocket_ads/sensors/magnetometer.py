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

The filter's bias coordinates.  The filter estimates the bias in the sensor's *output* axes,

    c = Sm b,          B~ = Sm A(q) B_eci + c + v_TAM,

the same model, reparameterised so that it is linear in ``(m_m, c)`` jointly (bilinear only in
the attitude and ``m_m``).  Rows (:func:`tam_jacobian_output`, the numba
:func:`tam_predict_jac_1`): ``dh/dda = Sm [u x]``, ``dh/dm_m = Gamma_m(u)``, ``dh/dc = I3``.
Why: in ``b`` the well-observed combinations (the mean of each axis over a spin, e.g.
``b_z + rzx (u_x + b_x)`` when the field is near the spin axis) are curved, with second-order
terms ``dMm db`` of the poorly observed axial bias and misalignments (about 10 nT with the
prior's 300 nT and 2 deg); the EKF writes those into the combination early in the flight and
never removes them.  In ``c`` the combination is linear.  The results are reported in
MODEL.md's ``b`` (:func:`model_bias`, :mod:`rocket_ads.estimation.coordinates`).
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
    "tam_predict_output",
    "tam_jacobian_output",
    "tam_field_jacobian",
    "tam_field_jac_1",
    "output_bias",
    "model_bias",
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
def _sm_1(m_m: Array) -> Array:  # pragma: no cover - numba
    """Per-sample :func:`sm_matrix` (3, 3) from ``m_m`` (9,) (the kernels' one place for it)."""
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
    return sm


@numba.njit(cache=True)
def tam_predict_jac_1(
    A: Array, B_eci: Array, m_m: Array, c: Array, H_out: Array
) -> Array:  # pragma: no cover - numba
    """Per-sample TAM prediction and Jacobian in the filter's coordinates (bias ``c = Sm b``).

    Args:
        A: attitude matrix ``A(q_bar)`` (ECI -> body), (3, 3).
        B_eci: reference field [nT], (3,).
        m_m: (9,);  c: (3,) output-axes bias [nT].
        H_out: (3, 29) output (may be a view of a larger ``H``); every element is written
            (zeros outside the ``da``, ``m_m`` and ``c`` columns).

    Returns:
        ``h = Sm A B_eci + c``, (3,) [nT]; rows ``Sm [u x]``, ``Gamma_m(u)``, ``I3``
        (:func:`tam_jacobian_output`).
    """
    u = np.empty(3)
    for i in range(3):
        u[i] = A[i, 0] * B_eci[0] + A[i, 1] * B_eci[1] + A[i, 2] * B_eci[2]
    vx = u[0]
    vy = u[1]
    vz = u[2]
    sm = _sm_1(m_m)
    h = np.empty(3)
    for i in range(3):
        h[i] = sm[i, 0] * vx + sm[i, 1] * vy + sm[i, 2] * vz + c[i]
        for j in range(H_out.shape[1]):
            H_out[i, j] = 0.0
    # Sm [u x]:  [u x] = [[0,-u3,u2],[u3,0,-u1],[-u2,u1,0]]
    for i in range(3):
        H_out[i, _DA0 + 0] = sm[i, 1] * u[2] - sm[i, 2] * u[1]
        H_out[i, _DA0 + 1] = -sm[i, 0] * u[2] + sm[i, 2] * u[0]
        H_out[i, _DA0 + 2] = sm[i, 0] * u[1] - sm[i, 1] * u[0]
        H_out[i, _B0 + i] = 1.0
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


def tam_predict_output(q: ArrayLike, B_eci: ArrayLike, m_m: ArrayLike, c: ArrayLike) -> Array:
    """Modelled TAM reading in the filter's coordinates, ``Sm A(q) B_eci + c`` [nT].

    Equals :func:`tam_predict` with ``b = Sm^-1 c`` (:func:`model_bias`).  Shapes as
    :func:`tam_predict` (``c`` in place of ``b``).
    """
    u = np.einsum("...ij,...j->...i", attitude_matrix(q), _f(B_eci))
    return np.einsum("...ij,...j->...i", sm_matrix(m_m), u) + _f(c)


def tam_jacobian_output(q: ArrayLike, B_eci: ArrayLike, m_m: ArrayLike, c: ArrayLike) -> Array:
    """Rows of ``H`` of :func:`tam_predict_output` (the 29-state error, ``c`` in the ``b``
    slot): ``dh/dda = Sm [u x]``, ``dh/dm_m = Gamma_m(u)``, ``dh/dc = I3``; shape
    ``(..., 3, 29)``.  ``c`` only sets the broadcast shape (the rows do not depend on it)."""
    u = np.einsum("...ij,...j->...i", attitude_matrix(q), _f(B_eci))
    sm = sm_matrix(m_m)
    u, _ = np.broadcast_arrays(u, _f(c))
    lead = np.broadcast_shapes(u.shape[:-1], sm.shape[:-2])
    H = np.zeros(lead + (3, N_STATE))
    H[..., :, DA] = sm @ skew(u)
    H[..., :, MM] = gamma_m(u)
    H[..., :, B] = np.eye(3)
    return H


def tam_field_jacobian(q: ArrayLike, m_m: ArrayLike) -> Array:
    """``dh/dB_eci = Sm A(q)`` of :func:`tam_predict_output`: how the modelled reading moves
    with the reference field (the consider term of a field offset, MODEL.md 10's truth-only
    error, which the filter does not estimate); shape ``(..., 3, 3)`` [nT/nT]."""
    return np.asarray(sm_matrix(m_m) @ attitude_matrix(q))


@numba.njit(cache=True)
def tam_field_jac_1(A: Array, m_m: Array, out: Array) -> None:  # pragma: no cover - numba
    """Per-sample :func:`tam_field_jacobian` from the attitude matrix ``A`` (3, 3) and
    ``m_m`` (9,): ``out`` (3, 3) = ``Sm A``."""
    sm = _sm_1(m_m)
    for i in range(3):
        for j in range(3):
            out[i, j] = sm[i, 0] * A[0, j] + sm[i, 1] * A[1, j] + sm[i, 2] * A[2, j]


def output_bias(m_m: ArrayLike, b: ArrayLike) -> Array:
    """The bias in output axes ``c = Sm b`` [nT], shape ``(..., 3)``."""
    return np.einsum("...ij,...j->...i", sm_matrix(m_m), _f(b))


def model_bias(m_m: ArrayLike, c: ArrayLike) -> Array:
    """MODEL.md's bias ``b = Sm^-1 c`` [nT] from the output-axes bias, shape ``(..., 3)``."""
    sm = sm_matrix(m_m)
    c = np.broadcast_to(_f(c), np.broadcast_shapes(sm.shape[:-2], np.shape(c)[:-1]) + (3,))
    return np.linalg.solve(np.broadcast_to(sm, c.shape[:-1] + (3, 3)), c[..., None])[..., 0]
