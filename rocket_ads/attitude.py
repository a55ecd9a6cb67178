"""Attitude algebra of MODEL.md section 1 (Lefferts-Markley-Shuster conventions).

Quaternions are ``q = [rho; q4]`` with the scalar **last**, unit norm, and every function
accepts arrays of shape ``(..., 4)`` (and vectors ``(..., 3)``) so a whole flight is processed
in one call.

* ``A(q)`` maps ECI vectors to body vectors, ``v_body = A(q) v_eci`` (P-1..4).
* The paper's product ``q' (x) q`` satisfies ``A(q') A(q) = A(q' (x) q)`` (P-5); it equals the
  Hamilton product ``q q'`` (the reverse order).
* The components ``(q1, q2, q3, q4)`` are exactly the ROS ``geometry_msgs/Quaternion``
  ``(x, y, z, w)`` of the body orientation in ECI, and
  ``Rotation.from_quat(q).as_matrix() == A(q).T``.
* ``da`` (3) is the small attitude error in body axes: ``q = dq(da) (x) q_hat``,
  ``A(q) ~ (I3 - [da x]) A(q_hat)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

__all__ = [
    "Array",
    "skew",
    "xi",
    "psi",
    "attitude_matrix",
    "quat_product",
    "quat_inverse",
    "normalize",
    "omega",
    "propagate",
    "propagation_matrix",
    "fold_in",
    "small_angle_quat",
    "error_angle",
    "error_vector",
    "body_rate",
    "to_ros",
    "from_ros",
    "to_rotation",
    "from_rotation",
    "identity",
]


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=np.float64)


def skew(a: ArrayLike) -> Array:
    """Cross-product matrix ``[a x]`` such that ``[a x] b = a x b``.

    Args:
        a: vectors, shape ``(..., 3)``.

    Returns:
        Matrices, shape ``(..., 3, 3)``:
        ``[[0, -a3, a2], [a3, 0, -a1], [-a2, a1, 0]]``.
    """
    a = _f(a)
    out = np.zeros(a.shape[:-1] + (3, 3))
    out[..., 0, 1] = -a[..., 2]
    out[..., 0, 2] = a[..., 1]
    out[..., 1, 0] = a[..., 2]
    out[..., 1, 2] = -a[..., 0]
    out[..., 2, 0] = -a[..., 1]
    out[..., 2, 1] = a[..., 0]
    return out


def xi(q: ArrayLike) -> Array:
    """``Xi(q) = [q4 I3 + [rho x]; -rho^T]``, shape ``(..., 4, 3)``."""
    q = _f(q)
    rho, q4 = q[..., :3], q[..., 3]
    out = np.empty(q.shape[:-1] + (4, 3))
    out[..., :3, :] = q4[..., None, None] * np.eye(3) + skew(rho)
    out[..., 3, :] = -rho
    return out


def psi(q: ArrayLike) -> Array:
    """``Psi(q) = [q4 I3 - [rho x]; -rho^T]``, shape ``(..., 4, 3)``."""
    q = _f(q)
    rho, q4 = q[..., :3], q[..., 3]
    out = np.empty(q.shape[:-1] + (4, 3))
    out[..., :3, :] = q4[..., None, None] * np.eye(3) - skew(rho)
    out[..., 3, :] = -rho
    return out


def attitude_matrix(q: ArrayLike) -> Array:
    """Attitude matrix ``A(q)`` (ECI -> body), shape ``(..., 3, 3)``.

    ``A(q) = (q4^2 - |rho|^2) I3 + 2 rho rho^T - 2 q4 [rho x]`` (equal to ``Xi^T Psi``).
    """
    q = _f(q)
    rho, q4 = q[..., :3], q[..., 3]
    rr = np.einsum("...i,...i->...", rho, rho)
    out = (q4 * q4 - rr)[..., None, None] * np.eye(3)
    out = out + 2.0 * rho[..., :, None] * rho[..., None, :]
    out = out - 2.0 * q4[..., None, None] * skew(rho)
    return out


def quat_product(qp: ArrayLike, q: ArrayLike) -> Array:
    """The paper's product ``q' (x) q`` (P-5), with ``A(q') A(q) = A(q' (x) q)``.

    ``q' (x) q = [q4' rho + q4 rho' - rho' x rho; q4' q4 - rho' . rho]``; equal to the
    Hamilton product ``q q'``.

    Args:
        qp: left factor ``q'``, shape ``(..., 4)``.
        q: right factor ``q``, shape ``(..., 4)``.
    """
    qp, q = np.broadcast_arrays(_f(qp), _f(q))
    rp, sp = qp[..., :3], qp[..., 3]
    r, s = q[..., :3], q[..., 3]
    out = np.empty(qp.shape)
    out[..., :3] = sp[..., None] * r + s[..., None] * rp - np.cross(rp, r)
    out[..., 3] = sp * s - np.einsum("...i,...i->...", rp, r)
    return out


def quat_inverse(q: ArrayLike) -> Array:
    """Inverse (conjugate) of a unit quaternion: ``[-rho; q4]``."""
    q = _f(q).copy()
    q[..., :3] *= -1.0
    return q


def normalize(q: ArrayLike) -> Array:
    """Unit-normalise quaternions (or any vectors) along the last axis."""
    q = _f(q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def identity(shape: tuple[int, ...] = ()) -> Array:
    """Identity quaternion(s) ``[0, 0, 0, 1]`` of the given leading shape."""
    out = np.zeros(shape + (4,))
    out[..., 3] = 1.0
    return out


def omega(w: ArrayLike) -> Array:
    """``Omega(w)`` of the kinematics ``dq/dt = 1/2 Omega(w) q`` (P-6, 7), shape ``(..., 4, 4)``."""
    w = _f(w)
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    out = np.zeros(w.shape[:-1] + (4, 4))
    out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = wz, -wy, wx
    out[..., 1, 0], out[..., 1, 2], out[..., 1, 3] = -wz, wx, wy
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 3] = wy, -wx, wz
    out[..., 3, 0], out[..., 3, 1], out[..., 3, 2] = -wx, -wy, -wz
    return out


def propagation_matrix(w: ArrayLike, dt: ArrayLike) -> Array:
    """Exact discrete propagation matrix ``exp(1/2 Omega(w) dT)`` (P-37), shape ``(..., 4, 4)``.

    Closed form ``cos(|w| dT/2) I4 + sin(|w| dT/2)/|w| Omega(w)``, with the ``|w| -> 0`` limit
    handled by a series.
    """
    w = _f(w)
    dt = _f(dt)
    n = np.linalg.norm(w, axis=-1)
    half = 0.5 * n * dt
    c = np.cos(half)
    small = np.abs(half) < 1e-6  # dT < 0 (backwards) takes the closed form too
    safe_n = np.where(small, 1.0, n)
    s = np.where(small, 0.5 * dt * (1.0 - half * half / 6.0), np.sin(half) / safe_n)
    return c[..., None, None] * np.eye(4) + s[..., None, None] * omega(w)


def propagate(q: ArrayLike, w: ArrayLike, dt: ArrayLike) -> Array:
    """Propagate ``q`` over ``dT`` with constant body rate ``w``: ``exp(1/2 Omega(w) dT) q``.

    Args:
        q: quaternions, shape ``(..., 4)``.
        w: body rates [rad/s], shape ``(..., 3)``.
        dt: intervals [s], broadcastable to the leading shape.
    """
    return np.einsum("...ij,...j->...i", propagation_matrix(w, dt), _f(q))


def small_angle_quat(da: ArrayLike) -> Array:
    """Unit quaternion of the rotation vector ``da`` (body axes), ``~[da/2; 1]`` when small."""
    da = _f(da)
    ang = np.linalg.norm(da, axis=-1)
    half = 0.5 * ang
    small = ang < 1e-8
    safe = np.where(small, 1.0, ang)
    k = np.where(small, 0.5 - ang * ang / 48.0, np.sin(half) / safe)
    out = np.empty(da.shape[:-1] + (4,))
    out[..., :3] = k[..., None] * da
    out[..., 3] = np.cos(half)
    return out


def fold_in(q: ArrayLike, da: ArrayLike) -> Array:
    """Multiplicative update (P-39, 40): ``normalize(q + 1/2 Xi(q) da)``."""
    q = _f(q)
    return normalize(q + 0.5 * np.einsum("...ij,...j->...i", xi(q), _f(da)))


def error_vector(q_true: ArrayLike, q_est: ArrayLike) -> Array:
    """Rotation vector ``da`` (body axes) with ``q_true = dq(da) (x) q_est``."""
    dq = quat_product(q_true, quat_inverse(q_est))
    dq = np.where(dq[..., 3:4] < 0.0, -dq, dq)
    vn = np.linalg.norm(dq[..., :3], axis=-1)
    ang = 2.0 * np.arctan2(vn, dq[..., 3])
    safe = np.where(vn < 1e-15, 1.0, vn)
    k = np.where(vn < 1e-15, 2.0, ang / safe)
    return k[..., None] * dq[..., :3]


def body_rate(q0: ArrayLike, q1: ArrayLike, dt: ArrayLike) -> Array:
    """The constant body rate that carries ``q0`` into ``q1`` over ``dT``: the inverse of
    :func:`propagate`, ``error_vector(q1, q0) / dT`` [rad/s].

    Exact for rotations below pi per interval.

    Args:
        q0, q1: quaternions at the start and end of each interval, shape ``(..., 4)``.
        dt: intervals [s] (positive), broadcastable to the leading shape.

    Returns:
        Body rates [rad/s], shape ``(..., 3)``.
    """
    return error_vector(q1, q0) / _f(dt)[..., None]


def error_angle(q_true: ArrayLike, q_est: ArrayLike) -> Array:
    """Total attitude error [rad]: ``2 asin(|vec(q_true (x) q_est^-1)|)`` (SCENARIOS.md)."""
    dq = quat_product(q_true, quat_inverse(q_est))
    vn = np.clip(np.linalg.norm(dq[..., :3], axis=-1), 0.0, 1.0)
    return 2.0 * np.arcsin(vn)


def to_ros(q: ArrayLike) -> Array:
    """Paper quaternion -> ROS ``(x, y, z, w)``: the same components, in the same order."""
    return _f(q).copy()


def from_ros(xyzw: ArrayLike) -> Array:
    """ROS ``(x, y, z, w)`` -> paper quaternion ``[q1, q2, q3, q4]`` (identical components)."""
    return _f(xyzw).copy()


def to_rotation(q: ArrayLike) -> Rotation:
    """SciPy rotation of body -> ECI: ``to_rotation(q).as_matrix() == A(q).T``."""
    return Rotation.from_quat(_f(q))


def from_rotation(r: Rotation) -> Array:
    """Paper quaternion of a SciPy body -> ECI rotation (inverse of :func:`to_rotation`)."""
    return np.asarray(r.as_quat(), dtype=np.float64)
