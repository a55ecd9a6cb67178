"""Filter initialisation by the minimum quaternion and a search about the field (MODEL.md §8).

At the first valid sun reading, with ``bb = B~/|B~|`` (measured field, body ~ TAM axes) and
``br = B_eci/|B_eci|`` (reference field), every attitude that maps ``br`` onto ``bb`` is

    q(phi) = [bb sin(phi/2); cos(phi/2)] (x) q_min(bb, br),        phi in [0, 2 pi)   (P-43)

    q_min = [bb x br; 1 + bb.br] / sqrt(2 (1 + bb.br))      (bb.br > -1)          (P-42)
    q_min = [v; 0],  v a unit vector perpendicular to bb     (bb.br = -1)

(``A(q(phi)) br = bb`` for every ``phi``: ``A([bb sin; cos])`` is a rotation about ``bb``.)
``phi`` is searched on a 0.01 deg grid (36,000 points, vectorised); a grid point is
*admissible* when the sun is physically visible to the sensor with all calibration errors zero
(:func:`rocket_ads.sensors.sun_sensor.visible` on ``s = T0 A(q(phi)) S_eci``): in front, on
the array, and within ``|w| dt / 2 + margin`` of the array plane (the reading is the gyro
sample nearest the plane crossing, so the true sun is at most half a sample's rotation off
the plane; the margin absorbs the misalignments and the field error).  The admissible points
form one or two contiguous *branches* (the cone of sun directions about ``bb`` cuts the
half plane ``y_s = 0, z_s > 0`` at most twice); the point of smallest pixel residual
``|e0 f(s) - x~c|`` is chosen.

Conditioning.  The sun reading measures, in effect, the sun's angle from the spin axis in the
array plane.  When ``bb`` is near the spin axis (body x, the array direction), turning about
``bb`` leaves that angle nearly unchanged and the modelled reading varies only to second order
with the angle from the plane: the pixel match is flat over the admissible window and ``phi``
is fixed only by the plane constraint, so the initial error about the field can be as large as
the plane tolerance (a few degrees).  The result is still admissible (the sun is visible) and
the field direction is matched exactly; the filter then has to converge from there.
``bb.br = -1`` (antiparallel field, only from bad data in practice) is handled exactly.

Re-initialisation: :func:`bad_start` tests the filter's NIS after start against chi-square
bounds (see there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from rocket_ads.attitude import attitude_matrix, normalize, quat_product
from rocket_ads.sensors.sun_sensor import E0_PX, HALF_ARRAY_PX, centroid_from_sensor, visible

Array = NDArray[np.float64]

__all__ = [
    "InitializationError",
    "InitResult",
    "min_quaternion",
    "q_of_phi",
    "initialize",
    "nis_bound",
    "bad_start",
]

# Below this value of 1 + bb.br the generic formula is replaced by the antiparallel one.
_ANTI_TOL = 1e-12


class InitializationError(RuntimeError):
    """No attitude about the measured field makes the sun visible to the sensor."""


@dataclass
class InitResult:
    """Outcome of :func:`initialize`.

    Attributes:
        q: initial attitude (scalar last, ``q4 >= 0``), shape ``(4,)``.
        phi_rad: chosen rotation about the measured field [rad], in ``[0, 2 pi)``.
        residual_px: ``|modelled - measured|`` centroid at the chosen ``phi`` [px].
        n_admissible: number of admissible grid points (sun visible).
        branches: ``(phi_rad, residual_px)`` of the best point of each contiguous admissible
            branch, best first.
        plane_tol_rad: the plane tolerance used [rad].
    """

    q: Array
    phi_rad: float
    residual_px: float
    n_admissible: int
    branches: list[tuple[float, float]] = field(default_factory=list)
    plane_tol_rad: float = float("nan")


def _unit(v: ArrayLike, name: str) -> Array:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if not np.all(np.isfinite(v)) or np.any(n <= 0.0):
        raise InitializationError(f"{name} must be finite and non-zero, got {v!r}")
    return v / n


def _perpendicular(a: Array) -> Array:
    """A unit vector perpendicular to each unit ``a`` (..., 3)."""
    k = np.argmin(np.abs(a), axis=-1)
    e = np.zeros(a.shape)
    np.put_along_axis(e, k[..., None], 1.0, axis=-1)
    return normalize(np.cross(a, e))


def min_quaternion(bb: ArrayLike, br: ArrayLike) -> Array:
    """Minimum-rotation quaternion with ``A(q_min) br = bb`` (P-42).

    Generic case ``q_min = [bb x br; 1 + bb.br] / sqrt(2 (1 + bb.br))``.  When
    ``1 + bb.br < 1e-12`` (antiparallel to rounding) it is ``q2 (x) [v; 0]`` with ``v`` a unit
    vector perpendicular to ``br`` (``A([v; 0]) br = -br``) and ``q2`` the generic quaternion
    from ``-br`` to ``bb`` (identity when exactly antiparallel, giving the paper's ``[v; 0]``).

    Args:
        bb: measured field directions (body), shape ``(..., 3)`` (normalised here).
        br: reference field directions (ECI), shape ``(..., 3)`` (normalised here).

    Returns:
        Unit quaternions, shape ``(..., 4)``.
    """
    bb, br = np.broadcast_arrays(normalize(bb), normalize(br))

    def generic(a: Array, r: Array) -> Array:
        c = np.einsum("...i,...i->...", a, r)
        q = np.empty(a.shape[:-1] + (4,))
        q[..., :3] = np.cross(a, r)
        q[..., 3] = 1.0 + c
        return normalize(q)

    c = np.einsum("...i,...i->...", bb, br)
    anti = (1.0 + c) < _ANTI_TOL
    out = generic(bb, np.where(anti[..., None], -br, br))
    if np.any(anti):
        qv = np.zeros(out.shape)
        qv[..., :3] = _perpendicular(br)
        out = np.where(anti[..., None], quat_product(out, qv), out)
    return out


def q_of_phi(q_min: ArrayLike, bb: ArrayLike, phi: ArrayLike) -> Array:
    """``q(phi) = [bb sin(phi/2); cos(phi/2)] (x) q_min`` (P-43).

    Args:
        q_min: ``(..., 4)``;  bb: unit measured field ``(..., 3)``;  phi: angles [rad] ``(...)``.

    Returns:
        Shape ``(..., 4)``.
    """
    phi = np.asarray(phi, dtype=np.float64)
    bb = normalize(bb)
    dq = np.empty(np.broadcast_shapes(phi.shape, bb.shape[:-1]) + (4,))
    dq[..., :3] = np.sin(0.5 * phi)[..., None] * bb
    dq[..., 3] = np.cos(0.5 * phi)
    return quat_product(dq, q_min)


def _runs(mask: NDArray[np.bool_]) -> list[NDArray[np.intp]]:
    """Index arrays of the contiguous True runs of a circular boolean array."""
    n = mask.size
    if mask.all():
        return [np.arange(n)]
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    # rotate so that the array starts just after a False
    start = int(np.flatnonzero(~mask)[0])
    order = (np.arange(n) + start) % n
    m = mask[order]
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    beg, end = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [order[b:e] for b, e in zip(beg, end)]


def initialize(
    b_body: ArrayLike,
    B_eci: ArrayLike,
    S_eci: ArrayLike,
    xc_meas: float,
    w_body: ArrayLike,
    dt: float,
    T0: ArrayLike | None = None,
    e0: float = E0_PX,
    grid_deg: float = 0.01,
    margin_deg: float = 3.0,
    half_array_px: float = HALF_ARRAY_PX,
) -> InitResult:
    """Initial attitude from one TAM reading and one sun reading (MODEL.md §8).

    Args:
        b_body: raw TAM reading ``B~`` [nT] (body ~ TAM axes), shape ``(3,)``.
        B_eci: reference field in ECI [nT], ``(3,)``.
        S_eci: sun direction in ECI (normalised here), ``(3,)``.
        xc_meas: measured centroid ``x~c`` [px].
        w_body: body rate at the reading [rad/s], ``(3,)`` (sets the plane tolerance).
        dt: gyro sample interval [s].
        T0: nominal sensor mounting (sensor <- body) or ``None`` (= ``I3``).
        e0: pinhole height [px].
        grid_deg: ``phi`` grid spacing [deg].
        margin_deg: extra plane tolerance [deg] on top of ``|w| dt / 2``.
        half_array_px: half length of the array [px].

    Returns:
        :class:`InitResult`.

    Raises:
        InitializationError: bad inputs, or no ``phi`` makes the sun visible.
    """
    bb = _unit(b_body, "b_body")
    br = _unit(B_eci, "B_eci")
    S = _unit(S_eci, "S_eci")
    if not np.isfinite(xc_meas):
        raise InitializationError(f"xc_meas must be finite, got {xc_meas!r}")
    w = np.asarray(w_body, dtype=np.float64)
    tol = 0.5 * float(np.linalg.norm(w)) * float(dt) + np.radians(margin_deg)
    T0m = np.eye(3) if T0 is None else np.asarray(T0, dtype=np.float64)

    qm = min_quaternion(bb, br)
    n = int(round(360.0 / grid_deg))
    phi = np.arange(n) * (2.0 * np.pi / n)
    # A(q(phi)) S = A(dq(phi)) u0,  A(dq) = cos I + (1 - cos) bb bb^T - sin [bb x]
    u0 = attitude_matrix(qm) @ S
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    u = c * u0 + (1.0 - c) * (bb @ u0) * bb - s * np.cross(bb, u0)
    s_sen = u @ T0m.T
    adm = visible(s_sen, tol, half_array_px, e0)
    n_adm = int(np.count_nonzero(adm))
    if n_adm == 0:
        ang = np.degrees(np.arccos(np.clip(bb @ (attitude_matrix(qm) @ S), -1.0, 1.0)))
        raise InitializationError(
            "no rotation about the measured field puts the sun on the sun sensor "
            f"(sun-field angle {ang:.2f} deg, plane tolerance {np.degrees(tol):.2f} deg); "
            "the field/sun reference, the TAM reading or the sensor mounting is wrong"
        )
    resid = np.where(adm, np.abs(centroid_from_sensor(s_sen, e0=e0) - xc_meas), np.inf)
    branches = []
    for run in _runs(adm):
        k = int(run[np.argmin(resid[run])])
        branches.append((float(phi[k]), float(resid[k])))
    branches.sort(key=lambda b: b[1])
    k = int(np.argmin(resid))
    q = normalize(q_of_phi(qm, bb, phi[k]))
    if q[3] < 0.0:
        q = -q
    return InitResult(
        q=q,
        phi_rad=float(phi[k]),
        residual_px=float(resid[k]),
        n_admissible=n_adm,
        branches=branches,
        plane_tol_rad=float(tol),
    )


def nis_bound(window: int, dof: ArrayLike = 4, alpha: float = 1e-3) -> float:
    """Upper ``1 - alpha`` bound of the mean NIS over ``window`` consistent samples.

    ``sum_k NIS_k ~ chi2(sum_k nz_k)`` for independent innovations, so the bound on the mean is
    ``chi2.ppf(1 - alpha, window * dof) / window`` (``dof`` may be per-sample, length
    ``window``).  E.g. ``dof = 4`` (DSS + TAM), ``alpha = 1e-3``: 18.47 for one sample, 7.34
    for 10, 6.24 for 20, 5.35 for 50.
    """
    d = np.asarray(dof, dtype=np.float64)
    total = float(d.sum()) if d.ndim else float(d) * window
    return float(chi2.ppf(1.0 - alpha, total)) / window


def bad_start(
    nis_history: ArrayLike,
    window: int = 20,
    threshold: float | None = None,
    dof: ArrayLike = 4,
    alpha: float = 1e-3,
    growth_windows: int = 3,
) -> bool:
    """Whether the NIS after start indicates a bad initialisation (re-initialise then).

    The filter keeps the NIS ``nu^T S^-1 nu`` of each update since (re)initialisation and calls
    this after each update; on ``True`` it re-initialises on a later sun reading (paper §V).

    Decision (on the last ``window`` samples; ``False`` while fewer are available):

    * **large**: the windowed mean exceeds ``threshold``, by default :func:`nis_bound`
      ``(window, dof, alpha)`` with ``alpha = 1e-3`` — for the combined DSS + TAM update
      (``nz = 4``) and ``window = 20`` a mean above 6.24 (chi-square with 80 dof at 99.9 %),
      so a consistent filter triggers it about once per thousand windows, while a start a few
      degrees off puts a field error of ~1000 nT (vs ``s_TAM = 190`` nT) into the TAM
      innovations and a mean NIS in the tens to hundreds once ``P`` has contracted;
    * **growing**: the means of the last ``growth_windows`` consecutive non-overlapping
      windows increase strictly and the last one exceeds the 95 % bound
      (``chi2.ppf(0.95, window dof) / window``, 5.09 for the example) — the signature of a
      start inside the initial covariance but on the wrong branch, whose innovations grow as the
      covariance shrinks.

    Pass ``dof`` per sample (array as long as ``nis_history``) when updates mix TAM-only (3)
    and TAM + DSS (4) steps.  The truth-only field error (~50 nT) raises the TAM NIS by a few
    percent only; inflate ``R`` or the TAM-bias random walk (MODEL.md §11) rather than the
    threshold.

    Args:
        nis_history: NIS values since (re)initialisation, shape ``(n,)``.
        window: samples per window.
        threshold: mean-NIS threshold, or ``None`` for the chi-square bound above.
        dof: measurement dimension per sample (scalar or ``(n,)``).
        alpha: false-alarm probability per window of the *large* test.
        growth_windows: windows of the *growing* test (``0`` or ``1`` disables it).

    Returns:
        ``True`` when re-initialisation is advised.
    """
    nis = np.asarray(nis_history, dtype=np.float64).ravel()
    d = np.asarray(dof, dtype=np.float64)
    dofs = np.broadcast_to(d, nis.shape) if d.ndim else np.full(nis.shape, float(d))
    if nis.size < window or window < 1:
        return False
    last = nis[-window:]
    thr = nis_bound(window, dofs[-window:], alpha) if threshold is None else float(threshold)
    if not np.all(np.isfinite(last)) or last.mean() > thr:
        return True
    if growth_windows >= 2 and nis.size >= window * growth_windows:
        m = nis[nis.size - window * growth_windows :].reshape(growth_windows, window).mean(axis=1)
        bound95 = nis_bound(window, dofs[-window:], 0.05)
        if np.all(np.diff(m) > 0.0) and m[-1] > bound95:
            return True
    return False
