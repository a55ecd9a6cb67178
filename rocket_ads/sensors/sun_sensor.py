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

A nominal mounting ``T0`` (sensor <- body) enters as ``T_sb = T_bs^T T0`` (:func:`t_sb_exact`,
the model of the filter and of the simulator alike); :func:`t_sb` is its first-order form
``(I3 - [alpha_s x]) T0``, which only fixes the signs of ``alpha_s``.

Why the exact rotation in the filter: the small-angle matrix is off by second order in
``alpha_s``, and the centroid's gain ``(e0+de) |grad_s f|`` grows to ~8,000 px/rad at the ends
of the array.  At the 0.7 deg of MODEL.md 10 (~1.5e-4 rad) the small-angle prediction is off
the truth model by 0.12 px on average on IMEF and by up to 1.1 px (std 0.2-0.3 px) on CAPER
and RICH, against 1.5 px of noise.  The shipped prior is 1 deg (1-sigma) per angle, and with
each angle at +-2 deg (+-3 deg) the small-angle centroid is off by 2.0 (4.6) px on average
and up to 14 (35) px over the array (sun directions uniform in elevation within +-60 deg): a
systematic error that the filter pulls into ``bs``, ``de`` and ``theta_s`` and then trusts.
Measured (matched-model Monte Carlo, 25 runs, mean NEES against 29, small-angle -> exact,
:mod:`rocket_ads.analysis.montecarlo`):

* every calibration drawn from the filter's prior (filter / smoother, share of the steps
  inside the 95 % band): RICH 51.0 / 75.1 (8 % / 0 %) -> 29.5 / 29.6 (96 % / 100 %), CAPER
  42.7 / 58.2 (14 % / 0 %) -> 30.1 / 29.5 (89 % / 100 %), IMEF 79.0 / 104.6 -> 64.8 / 65.9;
* IMEF with only the DSS calibration drawn: 51.3 / 81.9 -> 33.8 / 38.8;
* the fixed MODEL.md 10 calibration, smoother: IMEF 34.8 -> 36.7, CAPER 30.8 -> 28.7, RICH
  30.6 -> 27.9 (IMEF's excess is not a DSS-model effect).

The attitude accuracy is unchanged within the seeds' spread: the shipped flights, seeds 1-9,
filter / smoother mean error IMEF 0.97 / 0.518 -> 1.01 / 0.515 deg, RICH 0.733 / 0.490 (both),
CAPER 0.435 / 0.287 -> 0.436 / 0.289 deg; IMEF with the DSS calibration drawn from the prior
0.85 / 0.439 -> 0.83 / 0.433 deg; RICH and CAPER with every calibration drawn 0.695 / 0.421
-> 0.694 / 0.419 and 0.461 / 0.218 -> 0.461 / 0.217 deg.

Jacobian (29-state error, ``u_s = A(q_bar) S_eci``, ``s = T_sb u_s``,
``grad_s f = [sp (1+sa^2)/(1-sa^2)^2, 0, -sa/(1-sa^2)]``):

    dh/dda      = (e0+de) grad_s f . T_sb [u_s x]
    dh/dalpha_s = (e0+de) grad_s f . (dT_bs^T/dalpha_s) T0 u_s
    dh/dbs = 1,  dh/dde = f,  zeros elsewhere,

with ``dT_bs^T/dphi_s = R1'^T R2^T R3^T`` etc. (:func:`t_sb_exact_partials`); at
``alpha_s = 0`` the middle row is MODEL.md's ``(e0+de) grad_s f . [(T0 u_s) x]``.

``m_s = [phi_s, theta_s, psi_s, bs, de]`` (rad, rad, rad, px, px).
"""

from __future__ import annotations

import math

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
    "t_sb_exact_partials",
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
    """First-order body -> sensor matrix (P-16): ``(I3 - [alpha_s x]) T0``.

    It fixes the signs of ``alpha_s``; the model itself uses :func:`t_sb_exact`.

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


def _elementary_d(axis: int, ang: Array) -> Array:
    """Derivative of :func:`_elementary` with respect to the angle."""
    c, s = np.cos(ang), np.sin(ang)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out = np.zeros(ang.shape + (3, 3))
    out[..., i, i] = -s
    out[..., j, j] = -s
    out[..., i, j] = -c
    out[..., j, i] = c
    return out


def t_sb_exact_partials(alpha_s: ArrayLike, T0: ArrayLike | None = None) -> Array:
    """Partial derivatives of :func:`t_sb_exact` with respect to ``phi_s, theta_s, psi_s``.

    ``T_sb = R1^T R2^T R3^T T0``, so ``dT_sb/dphi_s = R1'^T R2^T R3^T T0``,
    ``dT_sb/dtheta_s = R1^T R2'^T R3^T T0``, ``dT_sb/dpsi_s = R1^T R2^T R3'^T T0``.

    Args:
        alpha_s: ``[phi_s, theta_s, psi_s]`` [rad], shape ``(..., 3)``.
        T0: nominal mounting or ``None``.

    Returns:
        Shape ``(..., 3, 3, 3)``: ``[..., i]`` is the derivative with respect to angle ``i``.
    """
    a = _f(alpha_s)
    r = [np.swapaxes(_elementary(k, a[..., k]), -1, -2) for k in range(3)]
    d = [np.swapaxes(_elementary_d(k, a[..., k]), -1, -2) for k in range(3)]
    T0m = _t0(T0)
    parts = [
        d[0] @ r[1] @ r[2] @ T0m,
        r[0] @ d[1] @ r[2] @ T0m,
        r[0] @ r[1] @ d[2] @ T0m,
    ]
    return np.stack(parts, axis=-3)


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
    exact: bool = True,
) -> Array:
    """Sun vector in sensor axes ``s = T_sb A(q) S_eci``.

    Args:
        q: attitudes, shape ``(..., 4)``.
        S_eci: sun unit vectors (ECI), shape ``(..., 3)``.
        alpha_s: misalignment [rad], shape ``(..., 3)``.
        T0: nominal mounting, ``(..., 3, 3)`` or ``None``.
        exact: :func:`t_sb_exact` (the model); ``False``: the small-angle :func:`t_sb`
            (for comparisons only).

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
    T = t_sb_exact(m[..., :3], T0m)
    s = _mv(T, u)
    g = centroid_gradient(s) * (E0_PX + m[..., 4])[..., None]
    f = centroid_from_sensor(s)  # e0 * f
    lead = np.broadcast_shapes(g.shape[:-1], m.shape[:-1])
    H = np.zeros(lead + (N_STATE,))
    H[..., DA] = np.einsum("...i,...ij->...j", g, T @ skew(u))
    ds = np.einsum("...kij,...j->...ik", t_sb_exact_partials(m[..., :3], T0m), u)
    H[..., _MS0 : _MS0 + 3] = np.einsum("...i,...ik->...k", g, ds)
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

    ``d s_y / d da = e_y^T T_sb [u x]``, ``d s_y / d alpha_s = e_y^T (dT_sb/dalpha_s) u``
    (``u = A(q) S_eci``; at ``alpha_s = 0`` the latter is ``e_y^T [(T0 u) x]``), zero
    elsewhere.  Shape ``(..., 29)``.
    """
    m = _f(m_s)
    T0m = _t0(T0)
    u = _mv(attitude_matrix(q), _f(S_eci))
    T = t_sb_exact(m[..., :3], T0m)
    H = np.zeros(np.broadcast_shapes(u.shape[:-1], m.shape[:-1]) + (N_STATE,))
    H[..., DA] = (T @ skew(u))[..., 1, :]
    ds = np.einsum("...kij,...j->...ik", t_sb_exact_partials(m[..., :3], T0m), u)
    H[..., _MS0 : _MS0 + 3] = ds[..., 1, :]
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
            (sv[..., 2] > 0.0) & (np.abs(xc) <= half_array_px) & (np.abs(elev) <= _f(plane_tol_rad))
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
def _mv3(M: Array, v: Array) -> Array:  # pragma: no cover - numba
    out = np.empty(3)
    for i in range(3):
        out[i] = M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2]
    return out


@numba.njit(cache=True)
def _mm3(A: Array, B: Array) -> Array:  # pragma: no cover - numba
    """``A B`` of two 3x3 matrices."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return out


@numba.njit(cache=True)
def _exact_mount(m_s: Array, w: Array) -> tuple[Array, Array, Array]:  # pragma: no cover
    """``s = R1^T R2^T R3^T w`` (``w = T0 u``), ``ds[:, i] = ds/dalpha_i`` and the rows.

    Returns ``(s, ds, M)`` with ``M = R3 R2 R1`` (so ``T_sb^T g = T0^T (M g)``).
    """
    c1, s1 = math.cos(m_s[0]), math.sin(m_s[0])
    c2, s2 = math.cos(m_s[1]), math.sin(m_s[1])
    c3, s3 = math.cos(m_s[2]), math.sin(m_s[2])
    # transposed active elementary rotations and their derivatives
    R1t = np.array([[1.0, 0.0, 0.0], [0.0, c1, s1], [0.0, -s1, c1]])
    R2t = np.array([[c2, 0.0, -s2], [0.0, 1.0, 0.0], [s2, 0.0, c2]])
    R3t = np.array([[c3, s3, 0.0], [-s3, c3, 0.0], [0.0, 0.0, 1.0]])
    D1t = np.array([[0.0, 0.0, 0.0], [0.0, -s1, c1], [0.0, -c1, -s1]])
    D2t = np.array([[-s2, 0.0, -c2], [0.0, 0.0, 0.0], [c2, 0.0, -s2]])
    D3t = np.array([[-s3, c3, 0.0], [-c3, -s3, 0.0], [0.0, 0.0, 0.0]])
    v3 = _mv3(R3t, w)
    v2 = _mv3(R2t, v3)
    s = _mv3(R1t, v2)
    ds = np.empty((3, 3))
    ds[:, 0] = _mv3(D1t, v2)
    ds[:, 1] = _mv3(R1t, _mv3(D2t, v3))
    ds[:, 2] = _mv3(R1t, _mv3(R2t, _mv3(D3t, w)))
    # M = R3 R2 R1 = (R1t R2t R3t)^T
    M = np.ascontiguousarray(_mm3(R1t, _mm3(R2t, R3t)).T)
    return s, ds, M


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
    s, ds, M = _exact_mount(m_s, w)
    sa = s[0]
    sp = -s[2]
    d = 1.0 - sa * sa
    f = sa * sp / d
    k = E0_PX + m_s[4]
    g0 = k * sp * (1.0 + sa * sa) / (d * d)
    g2 = -k * sa / d
    for j in range(H_out.shape[0]):
        H_out[j] = 0.0
    # rt = T_sb^T g = T0^T (M g), g = [g0, 0, g2];  then g^T T_sb [u x] = (rt x u)^T
    r = np.empty(3)
    for i in range(3):
        r[i] = M[i, 0] * g0 + M[i, 2] * g2
    rt = np.empty(3)
    for j in range(3):
        rt[j] = r[0] * T0[0, j] + r[1] * T0[1, j] + r[2] * T0[2, j]
    H_out[_DA0 + 0] = rt[1] * u[2] - rt[2] * u[1]
    H_out[_DA0 + 1] = rt[2] * u[0] - rt[0] * u[2]
    H_out[_DA0 + 2] = rt[0] * u[1] - rt[1] * u[0]
    for i in range(3):
        H_out[_MS0 + i] = g0 * ds[0, i] + g2 * ds[2, i]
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
    s, ds, M = _exact_mount(m_s, w)
    sx, sy, sz = s[0], s[1], s[2]
    om = np.empty(3)
    for i in range(3):
        om[i] = T0[i, 0] * omega_body[0] + T0[i, 1] * omega_body[1] + T0[i, 2] * omega_body[2]
    half = 0.5 * abs(sz * om[0] - sx * om[2]) * window_s
    var = half * half / 3.0 + floor_rad * floor_rad
    for j in range(H_out.shape[0]):
        H_out[j] = 0.0
    # rt = T_sb^T e_y = T0^T (M e_y);  then e_y^T T_sb [u x] = (rt x u)^T
    rt = np.empty(3)
    for c in range(3):
        rt[c] = M[0, 1] * T0[0, c] + M[1, 1] * T0[1, c] + M[2, 1] * T0[2, c]
    H_out[_DA0 + 0] = rt[1] * u[2] - rt[2] * u[1]
    H_out[_DA0 + 1] = rt[2] * u[0] - rt[0] * u[2]
    H_out[_DA0 + 2] = rt[0] * u[1] - rt[1] * u[0]
    for i in range(3):
        H_out[_MS0 + i] = ds[1, i]
    return sy, var
