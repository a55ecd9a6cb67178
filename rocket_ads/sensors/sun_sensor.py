"""One-axis pinhole digital sun sensor (DSS) of MODEL.md section 2.3 and its Jacobian (section 5).

Geometry (sensor frame ``s``): the pinhole is at the origin, the 2048 x 1 CMOS line array lies
along ``va = [1, 0, 0]`` through the point ``h vp`` with ``vp = [0, 0, -1]`` (pinhole height
``h = 4 mm``); the boresight is ``+z_s``.  With the unit sun vector ``s`` (sensor axes),
``sa = s_x`` and ``sp = -s_z`` the centroid is the array point closest to the ray through the
pinhole,

    x~c = (e0 + de) f(s) + bs + v_DSS,     f(s) = sa sp / (1 - sa^2),     e0 = h / pitch [px]

(exact off-plane formula; in the array plane it reduces to ``-s_x/s_z``, i.e. ``sa/sp`` up to
the sign convention of ``vp``).

Misalignment: ``T_bs = R3(psi_s) R2(theta_s) R1(phi_s)`` (1-2-3 Euler angles) with the
right-handed *active* elementary rotations ``R1(a) = [[1,0,0],[0,c,-s],[0,s,c]]`` etc. (SciPy
``Rotation.from_euler("ZYX", [psi, theta, phi])``).  This sign convention is the one whose
first-order expansion reproduces the paper's small-angle matrix (P-16):

    T_sb = T_bs^T ~ I3 - [alpha_s x],      alpha_s = [phi_s, theta_s, psi_s]

A nominal mounting ``T0`` (sensor <- body) enters as ``T_sb = (I3 - [alpha_s x]) T0``
(filter model, :func:`t_sb`) or ``T_bs^T T0`` (truth model, :func:`t_sb_exact`).

The filter's prediction uses the small-angle ``T_sb`` *without* renormalising ``s`` (so its
Jacobian is the exact derivative of the model it predicts with), as MODEL.md 2.3 prescribes;
the difference from the exact model is second order in ``alpha_s`` (~1.5e-4 for 0.7 deg), but
the centroid's gain ``(e0+de) |grad_s f|`` grows to ~8,000 px/rad at the ends of the
array: measured against the simulator's exact rotation at the true state, the small-angle
prediction is off by 0.12 px on average on IMEF and by up to 1.1 px (std 0.2-0.3 px) on CAPER
and RICH, against 1.5 px of noise.  The exact rotation in the filter (tried, with exact
Jacobians) lowered the matched-model smoother NEES on CAPER (30.8 -> 28.7) and RICH
(30.6 -> 27.9), raised it on IMEF (34.8 -> 36.7) and left the smoother's accuracy unchanged
(IMEF filter 0.97 -> 1.01 deg over seeds 1-9), so the MODEL.md form stays.

Jacobian (29-state error, ``u_s = A(q_bar) S_eci``, ``s = T_sb u_s``,
``grad_s f = [sp (1+sa^2)/(1-sa^2)^2, 0, -sa/(1-sa^2)]``):

    dh/dda      = (e0+de) grad_s f . T_sb [u_s x]
    dh/dalpha_s = (e0+de) grad_s f . [(T0 u_s) x]
    dh/dbs = 1,  dh/dde = f,  zeros elsewhere.

``m_s = [phi_s, theta_s, psi_s, bs, de]`` (rad, rad, rad, px, px).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.attitude import attitude_matrix, skew
from rocket_ads.estimation.state import DA, MS, N_STATE

Array = NDArray[np.float64]

__all__ = [
    "PIXEL_PITCH_M",
    "PINHOLE_HEIGHT_M",
    "E0_PX",
    "N_PIXELS",
    "HALF_ARRAY_PX",
    "t_sb",
    "t_sb_exact",
    "centroid_from_sensor",
    "centroid_gradient",
    "sun_in_sensor",
    "dss_predict",
    "dss_jacobian",
    "plane_predict",
    "plane_jacobian",
    "plane_variance",
    "visible",
    "dss_predict_jac_1",
    "plane_predict_jac_1",
]

PIXEL_PITCH_M = 7e-6
"""Pixel pitch of the CMOS line array [m]."""
PINHOLE_HEIGHT_M = 4e-3
"""Pinhole height above the array [m]."""
E0_PX = PINHOLE_HEIGHT_M / PIXEL_PITCH_M
"""Pinhole height in pixels, ``e0 = c0 h`` = 571.43 px."""
N_PIXELS = 2048
"""Number of pixels of the line array."""
HALF_ARRAY_PX = 1024.0
"""Half length of the array [px] about the point nearest the pinhole (FOV +-60.8 deg)."""

_DA0 = DA.start
_MS0 = MS.start


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=np.float64)


def _t0(T0: ArrayLike | None) -> Array:
    return np.eye(3) if T0 is None else _f(T0)


def _mv(M: Array, v: Array) -> Array:
    return np.einsum("...ij,...j->...i", M, v)


def t_sb(alpha_s: ArrayLike, T0: ArrayLike | None = None) -> Array:
    """Small-angle body -> sensor matrix of the filter (P-16): ``(I3 - [alpha_s x]) T0``.

    Args:
        alpha_s: misalignment ``[phi_s, theta_s, psi_s]`` [rad], shape ``(..., 3)``.
        T0: nominal mounting (sensor <- body), ``(..., 3, 3)``; ``None`` = ``I3``.

    Returns:
        Shape ``(..., 3, 3)`` (not exactly orthogonal).
    """
    return (np.eye(3) - skew(alpha_s)) @ _t0(T0)


def _elementary(axis: int, ang: Array) -> Array:
    c, s = np.cos(ang), np.sin(ang)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out = np.zeros(ang.shape + (3, 3))
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def t_sb_exact(alpha_s: ArrayLike, T0: ArrayLike | None = None) -> Array:
    """Exact body -> sensor matrix of the truth model: ``T_bs^T T0``.

    ``T_bs = R3(psi_s) R2(theta_s) R1(phi_s)`` with the active right-handed elementary
    rotations (``R3(a) = [[c,-s,0],[s,c,0],[0,0,1]]``, etc.), equal to SciPy's
    ``Rotation.from_euler("ZYX", [psi_s, theta_s, phi_s]).as_matrix()``; its first-order
    expansion is :func:`t_sb`.

    Args:
        alpha_s: ``[phi_s, theta_s, psi_s]`` [rad], shape ``(..., 3)``.
        T0: nominal mounting (sensor <- body), ``(..., 3, 3)``; ``None`` = ``I3``.

    Returns:
        Orthogonal matrices, shape ``(..., 3, 3)``.
    """
    a = _f(alpha_s)
    t_bs = _elementary(2, a[..., 2]) @ _elementary(1, a[..., 1]) @ _elementary(0, a[..., 0])
    return np.swapaxes(t_bs, -1, -2) @ _t0(T0)


def centroid_from_sensor(
    s: ArrayLike, de: ArrayLike = 0.0, bs: ArrayLike = 0.0, e0: float = E0_PX
) -> Array:
    """Noise-free centroid ``(e0 + de) sa sp / (1 - sa^2) + bs`` [px].

    Args:
        s: sun vector in sensor axes, shape ``(..., 3)`` (unit for the physical geometry).
        de: scale error [px], broadcastable; bs: bias [px], broadcastable.
        e0: nominal pinhole height [px].

    Returns:
        Shape ``(...)``; ``inf``/``nan`` when the sun lies on the array axis (``sa^2 = 1``).
    """
    s = _f(s)
    sa = s[..., 0]
    sp = -s[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = sa * sp / (1.0 - sa * sa)
    return (e0 + _f(de)) * f + _f(bs)


def centroid_gradient(s: ArrayLike) -> Array:
    """Gradient of ``f(s) = sa sp/(1-sa^2)`` with respect to ``s``.

    ``grad_s f = [sp (1+sa^2)/(1-sa^2)^2, 0, -sa/(1-sa^2)]``, shape ``(..., 3)``.
    """
    s = _f(s)
    sa = s[..., 0]
    sp = -s[..., 2]
    d = 1.0 - sa * sa
    out = np.zeros(s.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[..., 0] = sp * (1.0 + sa * sa) / (d * d)
        out[..., 2] = -sa / d
    return out


def sun_in_sensor(
    q: ArrayLike,
    S_eci: ArrayLike,
    alpha_s: ArrayLike,
    T0: ArrayLike | None = None,
    exact: bool = False,
) -> Array:
    """Sun vector in sensor axes ``s = T_sb A(q) S_eci``.

    Args:
        q: attitudes, shape ``(..., 4)``.
        S_eci: sun unit vectors (ECI), shape ``(..., 3)``.
        alpha_s: misalignment [rad], shape ``(..., 3)``.
        T0: nominal mounting, ``(..., 3, 3)`` or ``None``.
        exact: use :func:`t_sb_exact` (truth) instead of the small-angle :func:`t_sb`.

    Returns:
        Shape ``(..., 3)`` (unit when ``exact``).
    """
    T = t_sb_exact(alpha_s, T0) if exact else t_sb(alpha_s, T0)
    return _mv(T, _mv(attitude_matrix(q), _f(S_eci)))


def dss_predict(
    q: ArrayLike, S_eci: ArrayLike, m_s: ArrayLike, T0: ArrayLike | None = None
) -> Array:
    """Filter's modelled centroid ``h1 = (e0+de) f(T_sb A(q) S_eci) + bs`` [px].

    Args:
        q: attitudes, ``(..., 4)``;  S_eci: sun unit vectors, ``(..., 3)``.
        m_s: ``[phi_s, theta_s, psi_s, bs, de]``, ``(..., 5)``.
        T0: nominal mounting or ``None``.

    Returns:
        Shape ``(...)`` [px].
    """
    m = _f(m_s)
    s = sun_in_sensor(q, S_eci, m[..., :3], T0)
    return centroid_from_sensor(s, m[..., 4], m[..., 3])


def dss_jacobian(
    q: ArrayLike, S_eci: ArrayLike, m_s: ArrayLike, T0: ArrayLike | None = None
) -> Array:
    """Row of ``H`` of the DSS with respect to the 29-element error state.

    Args:
        q: a-priori attitudes, ``(..., 4)``;  S_eci: sun unit vectors, ``(..., 3)``.
        m_s: ``[phi_s, theta_s, psi_s, bs, de]``, ``(..., 5)``.
        T0: nominal mounting or ``None``.

    Returns:
        Shape ``(..., 29)`` [px per state unit].
    """
    m = _f(m_s)
    T0m = _t0(T0)
    u = _mv(attitude_matrix(q), _f(S_eci))
    T = t_sb(m[..., :3], T0m)
    s = _mv(T, u)
    g = centroid_gradient(s) * (E0_PX + m[..., 4])[..., None]
    f = centroid_from_sensor(s)  # e0 * f
    lead = np.broadcast_shapes(g.shape[:-1], m.shape[:-1])
    H = np.zeros(lead + (N_STATE,))
    H[..., DA] = np.einsum("...i,...ij->...j", g, T @ skew(u))
    H[..., _MS0 : _MS0 + 3] = np.einsum("...i,...ij->...j", g, skew(_mv(T0m, u)))
    H[..., _MS0 + 3] = 1.0
    H[..., _MS0 + 4] = f / E0_PX
    return H


def plane_predict(
    q: ArrayLike, S_eci: ArrayLike, m_s: ArrayLike, T0: ArrayLike | None = None
) -> Array:
    """Sun-plane pseudo-measurement prediction ``s_y`` of ``s = T_sb A(q) S_eci`` [1].

    A reading exists only while the sun is near the sensor plane (x-z): the reading's stamp
    is the gyro sample nearest the crossing, so at the stamp ``s_y = 0 + v`` with ``v`` the
    sun's motion across the plane within half a sample (:func:`plane_variance`).  The filter
    may add this as a second, scalar row per reading (``FilterConfig.dss_plane_window``; not
    part of the paper's model, MODEL.md 5): it carries the spin phase, which the centroid
    itself sees only to second order.

    Args:
        q: a-priori attitudes ``(..., 4)``;  S_eci: sun unit vectors ``(..., 3)``.
        m_s: ``[phi_s, theta_s, psi_s, bs, de]`` ``(..., 5)``;  T0: nominal mounting.

    Returns:
        ``s_y``, shape ``(...)``.
    """
    return sun_in_sensor(q, S_eci, _f(m_s)[..., :3], T0)[..., 1]


def plane_jacobian(
    q: ArrayLike, S_eci: ArrayLike, m_s: ArrayLike, T0: ArrayLike | None = None
) -> Array:
    """Row of ``H`` of :func:`plane_predict` (29-element error state).

    ``d s_y / d da = e_y^T T_sb [u x]``, ``d s_y / d alpha_s = e_y^T [(T0 u) x]``
    (``u = A(q) S_eci``), zero elsewhere.  Shape ``(..., 29)``.
    """
    m = _f(m_s)
    T0m = _t0(T0)
    u = _mv(attitude_matrix(q), _f(S_eci))
    T = t_sb(m[..., :3], T0m)
    H = np.zeros(np.broadcast_shapes(u.shape[:-1], m.shape[:-1]) + (N_STATE,))
    H[..., DA] = (T @ skew(u))[..., 1, :]
    H[..., _MS0 : _MS0 + 3] = skew(_mv(T0m, u))[..., 1, :]
    return H


def plane_variance(
    s: ArrayLike,
    omega_body: ArrayLike,
    T0: ArrayLike | None,
    window_s: float,
    floor_rad: float,
) -> Array:
    """Variance of the plane pseudo-measurement: uniform timing within ``+-window_s / 2``.

    ``ds/dt = s x omega_s`` (a fixed inertial direction seen from the rotating sensor,
    ``omega_s = T0 omega_body``), so ``s_y`` moves at ``s_z omega_x - s_x omega_z`` and the
    variance is ``(|ds_y/dt| window_s / 2)^2 / 3 + floor^2``.

    Args:
        s: sun in sensor axes ``(..., 3)``;  omega_body: body rate [rad/s] ``(..., 3)``.
        T0: nominal mounting or ``None``;  window_s: timing window [s].
        floor_rad: extra 1-sigma [rad] (modelling margin).
    """
    sv = _f(s)
    om = _mv(_t0(T0), _f(omega_body))
    rate = sv[..., 2] * om[..., 0] - sv[..., 0] * om[..., 2]
    half = 0.5 * np.abs(rate) * float(window_s)
    return np.asarray(half * half / 3.0 + float(floor_rad) ** 2)


def visible(
    s: ArrayLike,
    plane_tol_rad: ArrayLike,
    half_array_px: float = HALF_ARRAY_PX,
    e0: float = E0_PX,
) -> NDArray[np.bool_]:
    """Whether the sun image falls on the array.

    True when the sun is in front (``s_z > 0``), the nominal centroid ``e0 f(s)`` is on the
    array (``|x_c| <= half_array_px``) and the sun is near the array plane (the sensor x-z
    plane): ``|asin(s_y)| <= plane_tol_rad``.  ``s`` is normalised first.

    Args:
        s: sun vectors in sensor axes, shape ``(..., 3)``.
        plane_tol_rad: admissible angle from the array plane [rad], broadcastable.
        half_array_px: half length of the array [px].
        e0: pinhole height [px].

    Returns:
        Booleans, shape ``(...)``.
    """
    sv = _f(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        sv = sv / np.linalg.norm(sv, axis=-1, keepdims=True)
        xc = centroid_from_sensor(sv, e0=e0)
        elev = np.arcsin(np.clip(sv[..., 1], -1.0, 1.0))
        out: NDArray[np.bool_] = (
            (sv[..., 2] > 0.0)
            & (np.abs(xc) <= half_array_px)
            & (np.abs(elev) <= _f(plane_tol_rad))
        )
    return out


@numba.njit(cache=True)
def _body_and_mount(A: Array, S_eci: Array, T0: Array) -> tuple[Array, Array]:  # pragma: no cover
    """``u = A S_eci`` (sun in body axes) and ``w = T0 u`` (nominal sensor axes)."""
    u = np.empty(3)
    for i in range(3):
        u[i] = A[i, 0] * S_eci[0] + A[i, 1] * S_eci[1] + A[i, 2] * S_eci[2]
    w = np.empty(3)
    for i in range(3):
        w[i] = T0[i, 0] * u[0] + T0[i, 1] * u[1] + T0[i, 2] * u[2]
    return u, w


@numba.njit(cache=True)
def dss_predict_jac_1(
    A: Array, S_eci: Array, m_s: Array, T0: Array, H_out: Array
) -> float:  # pragma: no cover - numba
    """Per-sample DSS prediction and Jacobian row.

    Args:
        A: attitude matrix ``A(q_bar)`` (3, 3);  S_eci: sun unit vector (3,).
        m_s: ``[phi_s, theta_s, psi_s, bs, de]`` (5,);  T0: nominal mounting (3, 3).
        H_out: (29,) output row; every element is written.

    Returns:
        ``h1`` [px].
    """
    u, w = _body_and_mount(A, S_eci, T0)
    ph, th, ps = m_s[0], m_s[1], m_s[2]
    # T_sb = (I - [alpha x]) T0  -> s = w - alpha x w
    s0 = w[0] - (th * w[2] - ps * w[1])
    s2 = w[2] - (ph * w[1] - th * w[0])
    sa = s0
    sp = -s2
    d = 1.0 - sa * sa
    f = sa * sp / d
    k = E0_PX + m_s[4]
    g0 = k * sp * (1.0 + sa * sa) / (d * d)
    g2 = -k * sa / d
    for j in range(H_out.shape[0]):
        H_out[j] = 0.0
    # row vector r = g . T_sb, with T_sb = (I - [alpha x]) T0;  g has no y-component.
    # g . (I - [alpha x]) = g + alpha x g  (since -g^T [alpha x] = (alpha x g)^T)
    r0 = g0 + th * g2
    r1 = ps * g0 - ph * g2
    r2 = g2 - th * g0
    rt = np.empty(3)  # r^T T0
    for j in range(3):
        rt[j] = r0 * T0[0, j] + r1 * T0[1, j] + r2 * T0[2, j]
    # rt^T [u x] = (rt x u)^T
    H_out[_DA0 + 0] = rt[1] * u[2] - rt[2] * u[1]
    H_out[_DA0 + 1] = rt[2] * u[0] - rt[0] * u[2]
    H_out[_DA0 + 2] = rt[0] * u[1] - rt[1] * u[0]
    # g^T [w x] = (g x w)^T, g = [g0, 0, g2]
    H_out[_MS0 + 0] = -g2 * w[1]
    H_out[_MS0 + 1] = g2 * w[0] - g0 * w[2]
    H_out[_MS0 + 2] = g0 * w[1]
    H_out[_MS0 + 3] = 1.0
    H_out[_MS0 + 4] = f
    return k * f + m_s[3]


@numba.njit(cache=True)
def plane_predict_jac_1(
    A: Array,
    S_eci: Array,
    m_s: Array,
    T0: Array,
    omega_body: Array,
    window_s: float,
    floor_rad: float,
    H_out: Array,
) -> tuple[float, float]:  # pragma: no cover - numba
    """Per-sample :func:`plane_predict`, :func:`plane_jacobian` and :func:`plane_variance`.

    Args:
        A: attitude matrix ``A(q_bar)``;  S_eci: sun unit vector;  m_s: ``(5,)``;
        T0: nominal mounting;  omega_body: body rate [rad/s];  window_s, floor_rad: as in
        :func:`plane_variance`;  H_out: ``(29,)`` output row (every element written).

    Returns:
        ``(s_y, variance)``.
    """
    u, w = _body_and_mount(A, S_eci, T0)
    ph, th, ps = m_s[0], m_s[1], m_s[2]
    # s = (I - [alpha x]) w
    sx = w[0] - (th * w[2] - ps * w[1])
    sy = w[1] - (ps * w[0] - ph * w[2])
    sz = w[2] - (ph * w[1] - th * w[0])
    om = np.empty(3)
    for i in range(3):
        om[i] = T0[i, 0] * omega_body[0] + T0[i, 1] * omega_body[1] + T0[i, 2] * omega_body[2]
    half = 0.5 * abs(sz * om[0] - sx * om[2]) * window_s
    var = half * half / 3.0 + floor_rad * floor_rad
    for j in range(H_out.shape[0]):
        H_out[j] = 0.0
    # e_y^T T_sb = (e_y + alpha x e_y)^T T0 = [-psi, 1, phi] T0;  then rt^T [u x] = (rt x u)^T
    rt = np.empty(3)
    for c in range(3):
        rt[c] = -ps * T0[0, c] + T0[1, c] + ph * T0[2, c]
    H_out[_DA0 + 0] = rt[1] * u[2] - rt[2] * u[1]
    H_out[_DA0 + 1] = rt[2] * u[0] - rt[0] * u[2]
    H_out[_DA0 + 2] = rt[0] * u[1] - rt[1] * u[0]
    # e_y^T [w x] = (e_y x w)^T = [w_z, 0, -w_x]
    H_out[_MS0 + 0] = w[2]
    H_out[_MS0 + 2] = -w[0]
    return sy, var
