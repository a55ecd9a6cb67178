"""Rate-gyro (IRU) model of MODEL.md section 2.1 (P-8..13).

The gyros define the body frame.  The true body rate follows from the measured rate ``w~``
(gyro axes) as

    w_b = (I3 + Mg) w~ - beta - eta_v = w~ + Gamma_g(w~) m_g - beta - eta_v

    Mg  = [[lgx, ez,  ey ],
           [ 0,  lgy, ex ],
           [ 0,  0,   lgz]]          m_g = [ex, ey, ez, lgx, lgy, lgz]

    Gamma_g(w~) = [[0,   w~z, w~y, w~x, 0,   0  ],
                   [w~z, 0,   0,   0,   w~y, 0  ],
                   [0,   0,   0,   0,   0,   w~z]]     so that  Mg w~ = Gamma_g(w~) m_g.

The truth model inverts it: ``w~ = (I3 + Mg)^-1 (w_b + beta + eta_v)``.

Vectorised functions take ``(..., 3)`` rates and ``(..., 6)`` / ``(..., 3)`` calibration
arrays (broadcast together); the ``*_1`` functions are per-sample ``numba.njit`` kernels for
the filter loop.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "gamma_g",
    "mg_matrix",
    "corrected_rate",
    "raw_rate",
    "sample_variance",
    "noise_density",
    "interval_rates",
    "bridge_rates",
    "hole_candidates",
    "hole_rate_variances",
    "bridge_error_variances",
    "hole_variances",
    "lost_holes",
    "HOLE_HISTORY",
    "hold_change_density",
    "BRIDGE_NODES",
    "HOLE_WINDOW_S",
    "HOLE_VAR_CAP",
    "GYRO_SAMPLES",
    "gamma_g_1",
    "corrected_rate_1",
]


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=np.float64)


def sample_variance(s_v: ArrayLike, dt_s: float) -> Array:
    """Per-sample variance of the gyro white noise [rad^2/s^2]: ``s_v^2 / dT``.

    MODEL.md 3: ``eta_v`` has spectral density ``s_v^2`` [rad^2/s], so one sample averaged over
    the interval ``dT`` has variance ``s_v^2 / dT``.  This is what a driver puts on the diagonal
    of ``sensor_msgs/Imu.angular_velocity_covariance`` (REP-145, INTERFACES.md).

    Args:
        s_v: noise density per axis [rad/sqrt(s)], ``(..., 3)``.
        dt_s: sample interval [s], > 0.
    """
    if not dt_s > 0.0:
        raise ValueError(f"gyro sample interval must be > 0 s, got {dt_s}")
    return _f(s_v) ** 2 / float(dt_s)


def noise_density(variance: ArrayLike, dt_s: float) -> Array:
    """Inverse of :func:`sample_variance`: ``s_v = sqrt(variance dT)`` [rad/sqrt(s)].

    Args:
        variance: per-sample noise variance per axis [rad^2/s^2], ``(..., 3)``, >= 0.
        dt_s: sample interval [s], > 0.
    """
    if not dt_s > 0.0:
        raise ValueError(f"gyro sample interval must be > 0 s, got {dt_s}")
    v = _f(variance)
    if np.any(~np.isfinite(v)) or np.any(v < 0.0):
        raise ValueError(f"gyro noise variance must be finite and >= 0, got {v}")
    return np.sqrt(v * float(dt_s))


def gamma_g(w_meas: ArrayLike) -> Array:
    """Sensitivity ``Gamma_g(w~)`` of the rate to ``m_g``, with ``Mg w~ = Gamma_g(w~) m_g``.

    Args:
        w_meas: measured rates ``w~`` [rad/s], shape ``(..., 3)``.

    Returns:
        ``Gamma_g``, shape ``(..., 3, 6)`` (columns ordered as ``m_g = [ex, ey, ez, lgx, lgy,
        lgz]``).
    """
    w = _f(w_meas)
    out = np.zeros(w.shape[:-1] + (3, 6))
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    out[..., 0, 1] = wz
    out[..., 0, 2] = wy
    out[..., 0, 3] = wx
    out[..., 1, 0] = wz
    out[..., 1, 4] = wy
    out[..., 2, 5] = wz
    return out


def mg_matrix(m_g: ArrayLike) -> Array:
    """Scale/non-orthogonality matrix ``Mg`` (upper triangular).

    Args:
        m_g: ``[ex, ey, ez, lgx, lgy, lgz]``, shape ``(..., 6)``.

    Returns:
        ``Mg = [[lgx, ez, ey], [0, lgy, ex], [0, 0, lgz]]``, shape ``(..., 3, 3)``.
    """
    m = _f(m_g)
    out = np.zeros(m.shape[:-1] + (3, 3))
    out[..., 0, 0] = m[..., 3]
    out[..., 0, 1] = m[..., 2]
    out[..., 0, 2] = m[..., 1]
    out[..., 1, 1] = m[..., 4]
    out[..., 1, 2] = m[..., 0]
    out[..., 2, 2] = m[..., 5]
    return out


def corrected_rate(w_meas: ArrayLike, m_g: ArrayLike, beta: ArrayLike) -> Array:
    """Calibrated body rate ``w_hat = w~ + Gamma_g(w~) m_g - beta`` (= ``(I3 + Mg) w~ - beta``).

    Args:
        w_meas: measured rates ``w~`` [rad/s], shape ``(..., 3)``.
        m_g: gyro scale/non-orthogonality, shape ``(..., 6)``.
        beta: gyro bias [rad/s], shape ``(..., 3)``.

    Returns:
        Body rates [rad/s], shape ``(..., 3)`` (broadcast of the inputs' leading shapes).
    """
    w = _f(w_meas)
    m = _f(m_g)
    beta = _f(beta)
    mw = np.empty(np.broadcast_shapes(w.shape, m.shape[:-1] + (3,)))
    mw[..., 0] = m[..., 3] * w[..., 0] + m[..., 2] * w[..., 1] + m[..., 1] * w[..., 2]
    mw[..., 1] = m[..., 4] * w[..., 1] + m[..., 0] * w[..., 2]
    mw[..., 2] = m[..., 5] * w[..., 2]
    return w + mw - beta


#: what a gyro reading stands for (``FilterConfig.gyro_sample``): ``"hold"``, the rate held
#: over the interval that starts at its stamp (the paper's propagation, P-37, and the standard
#: simulations); ``"instantaneous"``, the body rate at its stamp (a sampled continuous rate);
#: ``"mean"``, the mean rate over the interval that ends at its stamp (a delta-angle or
#: averaging IMU: the increment divided by the interval)
GYRO_SAMPLES = ("hold", "instantaneous", "mean")


def interval_rates(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    max_dt_s: float,
    sample: str = "instantaneous",
    t_prev_ns: int | None = None,
) -> Array:
    """The constant rate to hold over each gyro interval, from readings that are not held rates.

    The filter propagates ``q_{k+1} = exp(1/2 Omega(w) dT_k) q_k`` with one rate per interval
    ``[t_k, t_{k+1}]`` (MODEL.md 1, P-37).  Holding a reading that is the rate *at* its stamp
    lags the motion by half a sample, one that is the mean over the interval *before* its
    stamp by a whole sample: on a spinner a roll offset of that much rotation (9 / 18 deg on
    CAPER's 1 rev/s at 20 Hz), which the TAM and DSS misalignment states absorb, so no
    innovation shows it.  The interval's rotation vector, to second order in ``dT`` (Bortz;
    the two-sample coning correction), is

        instantaneous:  phi_k = (w_k + w_{k+1}) / 2 dT_k + dT_k^2 / 12  w_k x w_{k+1}
        mean:           phi_k = w_{k+1} dT_k + dT_k^3 / (6 (dT_{k-1} + dT_k))  w_k x w_{k+1}

    (``w_{k+1}`` is then the mean over ``[t_k, t_{k+1}]`` itself, ``w_k`` the one over the
    interval before, of length ``dT_{k-1}``; both cross terms are exact for a rate linear in
    time, and the mean one is ``dT^2 / 12`` for equal intervals), and the rate to hold is
    ``phi_k / dT_k``.  For mean readings the interval before must be one too (``0 <
    dT_{k-1} <= max_dt_s``), else the cross term is left out; the first reading's is taken
    equal to its own unless ``t_prev_ns`` gives the stamp before it.  The calibration ``w~ +
    Gamma_g(w~) m_g - beta`` is affine in ``w~``, so it commutes with the mean; the cross
    term is taken on the raw readings (the calibration changes it by ~1e-2 of itself).

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)``.
        max_dt_s: an interval longer than this (a gap), or of zero length, keeps its reading
            (the rate in between is unknown) [s].
        sample: ``"instantaneous"`` or ``"mean"`` (:data:`GYRO_SAMPLES`; ``"hold"`` returns
            the readings).
        t_prev_ns: the stamp of the reading before ``t_ns[0]`` (mean readings: the length of
            the first reading's interval), if there is one; a streaming caller passes its
            last final stamp so that its chunks give what one call over all readings gives.

    Returns:
        ``(N, 3)``: the rate to hold from each stamp; the last sample keeps its reading.
    """
    if sample not in GYRO_SAMPLES:
        raise ValueError(f"gyro sample must be one of {', '.join(GYRO_SAMPLES)}, got {sample!r}")
    t = np.asarray(t_ns, dtype=np.int64)
    w = _f(w_meas).reshape(-1, 3)
    out = w.copy()
    if t.size < 2 or sample == "hold":
        return out
    dt = np.diff(t).astype(np.float64) * 1e-9
    ok = (dt > 0.0) & (dt <= float(max_dt_s))
    w0, w1 = w[:-1][ok], w[1:][ok]
    if sample == "instantaneous":
        base = 0.5 * (w0 + w1)
        coef = dt[ok] / 12.0
    else:
        base = w1
        h1 = np.empty_like(dt)  # the length of the interval each w_k is the mean over
        h1[1:] = dt[:-1]
        h1[0] = dt[0] if t_prev_ns is None else (int(t[0]) - int(t_prev_ns)) * 1e-9
        h1, h2 = h1[ok], dt[ok]
        prev_ok = (h1 > 0.0) & (h1 <= float(max_dt_s))
        coef = np.where(prev_ok, h2 * h2 / (6.0 * np.where(prev_ok, h1 + h2, 1.0)), 0.0)
    out[:-1][ok] = base + coef[:, None] * np.cross(w0, w1)
    return out


#: readings on each side of a hole that :func:`bridge_rates` fits
BRIDGE_NODES = 4
#: an interval longer than this many times the local nominal one is a hole
_HOLE_FACTOR = 1.5
#: the largest ratio of the bridged rotation's reading noise to a held reading's that
#: :func:`bridge_rates` takes (about 39 lost readings); longer holes hold the reading
_BRIDGE_NOISE_MAX = 6.0


def hole_candidates(t_ns: ArrayLike, max_hole_s: float = np.inf) -> tuple[NDArray[np.int64], Array]:
    """The holes in the gyro stamps: intervals ``i`` (reading ``i`` to ``i + 1``) longer than
    1.5 times the local nominal interval (the median of the :data:`BRIDGE_NODES` intervals on
    each side, the hole itself excluded) and at most ``max_hole_s`` [s].

    Depends on the stamps ``i - K .. i + K + 1`` only (``K`` = :data:`BRIDGE_NODES`); the
    first interval is never a hole, and near the ends the median takes fewer intervals.

    Returns:
        ``(index (H,), nominal interval [ns] (H,))``.
    """
    from scipy.ndimage import median_filter

    t = np.asarray(t_ns, dtype=np.int64)
    k = BRIDGE_NODES
    none = (np.zeros(0, dtype=np.int64), np.zeros(0))
    if t.size < 3 or max_hole_s <= 0.0:
        return none
    d = np.diff(t)
    if d.size and d.min() > 0 and d.max() <= _HOLE_FACTOR * d.min():
        return none  # no interval is over 1.5 times any median of them (regular stamps)
    med = median_filter(d, size=2 * k + 1, mode="nearest")
    cand = np.flatnonzero((d > _HOLE_FACTOR * med) & (d * 1e-9 <= float(max_hole_s)))
    idx: list[int] = []
    nom: list[float] = []
    for i in cand:
        nb = np.concatenate([d[max(0, i - k) : i], d[i + 1 : i + k + 1]])
        nb = nb[nb > 0]
        if nb.size == 0:
            continue
        dt_ns = float(np.median(nb))
        if d[i] <= _HOLE_FACTOR * dt_ns:
            continue
        idx.append(int(i))
        nom.append(dt_ns)
    if not idx:
        return none
    return np.asarray(idx, dtype=np.int64), np.asarray(nom)


#: the window of readings before a held hole whose rate changes :func:`hole_rate_variances`
#: measures [s] (lags up to it; the readings it needs reach twice as far back)
HOLE_WINDOW_S = 0.5
#: the largest attitude variance per axis the rate's change over one held hole adds
#: [rad^2]: that of an angle uniform over a turn, ``pi^2 / 3`` (the attitude about the axis
#: is lost)
HOLE_VAR_CAP = float(np.pi**2 / 3.0)
_HOLE_LAGS = 4


def hole_rate_variances(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    holes: ArrayLike,
    noise_var: ArrayLike,
    window_s: float = HOLE_WINDOW_S,
) -> Array:
    """The mean square change of the rate over each held hole [rad^2/s^2].

    Holding reading ``i`` over a hole of length ``H`` leaves the attitude error ``e(tau) =
    int_0^tau (w(s) - w_i) ds``, whose square is at most ``tau int_0^tau |w(s) - w_i|^2 ds``
    (Cauchy-Schwarz): ``tau^2 D`` with ``D`` the mean over the hole of the squared change of
    the rate since reading ``i``, per axis.  ``D`` is measured from the readings themselves:
    the larger of the structure function of the readings before the hole (``|w(t_j) - w(t_j -
    s)|^2`` averaged over the readings ``t_j`` of the ``window_s`` before ``t_i`` and over the
    lags ``s = L (l + 1/2) / 4``, ``l = 0..3``, ``L = min(H, window_s)``, each partner the
    reading nearest ``t_j - s``) and a third of the change across the hole ``|w_{i+1} -
    w_i|^2`` (a ramp), each less the two readings' noise ``2 noise_var`` (not negative).

    Depends on the readings of ``[t_i - 2 window_s, t_i]`` and reading ``i + 1`` only: a
    streaming caller that keeps that much history gets what one call over all readings
    gives.

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)`` (as received).
        holes: the intervals held over a hole, ``(H,)`` (indices ``< N - 1``).
        noise_var: one reading's noise variance per axis [rad^2/s^2], ``(3,)``
            (``sample_variance(s_v, dT)``).
        window_s: the window before the hole [s].

    Returns:
        ``D`` per hole and axis [rad^2/s^2], ``(H, 3)``.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    w = _f(w_meas).reshape(-1, 3)
    hs = np.asarray(holes, dtype=np.int64).reshape(-1)
    nv = _f(noise_var).reshape(3)
    out = np.zeros((hs.size, 3))
    win = int(round(float(window_s) * 1e9))
    for n, i_ in enumerate(hs):
        i = int(i_)
        ta = int(t[i])
        dw = w[i + 1] - w[i]
        D = np.maximum(dw * dw - 2.0 * nv, 0.0) / 3.0
        L = min(int(t[i + 1]) - ta, win)
        lo = int(np.searchsorted(t, ta - win - L, side="left"))
        j0 = int(np.searchsorted(t, ta - win, side="left"))
        tj = t[j0 : i + 1]
        if tj.size >= 3 and L > 0:
            th, wh = t[lo : i + 1], w[lo : i + 1]
            acc = np.zeros(3)
            for l in range(_HOLE_LAGS):
                s = int(round(L * (l + 0.5) / _HOLE_LAGS))
                target = tj - s
                p = np.clip(np.searchsorted(th, target), 1, th.size - 1)
                p -= (target - th[p - 1]) <= (th[p] - target)  # the nearest (ties: earlier)
                diff = w[j0 : i + 1] - wh[p]
                acc += np.maximum(np.mean(diff * diff, axis=0) - 2.0 * nv, 0.0)
            D = np.maximum(D, acc / _HOLE_LAGS)
        out[n] = D
    return out


@numba.njit(cache=True)
def hold_change_density(
    t_k: int, t_next: int, t_held: int, hold_dt_ns: float, D: float
) -> float:  # pragma: no cover - numba
    """The attitude noise density [rad^2/s] the rate's change adds over the step
    ``t_k -> t_next`` of a reading held from ``t_held`` over a hole with the mean square
    rate change ``D`` (:func:`hole_rate_variances`).

    The variance after ``tau`` is ``g(tau) = min(D (tau - dT)_+^2, HOLE_VAR_CAP)`` (nothing
    within the nominal interval ``dT`` = ``hold_dt_ns``, which the model covers); the step
    gets ``(g(tau2) - g(tau1)) / (t_next - t_k)``.  ``D <= 0`` or ``hold_dt_ns <= 0``: 0.
    """
    if D <= 0.0 or hold_dt_ns <= 0.0 or t_next <= t_k:
        return 0.0
    a = (float(t_k - t_held) - hold_dt_ns) * 1e-9
    b = (float(t_next - t_held) - hold_dt_ns) * 1e-9
    if b <= 0.0:
        return 0.0
    a = max(a, 0.0)
    ga = min(D * a * a, HOLE_VAR_CAP)
    gb = min(D * b * b, HOLE_VAR_CAP)
    return (gb - ga) / (float(t_next - t_k) * 1e-9)


def bridge_rates(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    max_hole_s: float,
    sample: str = "hold",
    t_prev_ns: int | None = None,
) -> tuple[NDArray[np.int64], Array]:
    """The constant rate to hold over each hole in the gyro readings (lost telemetry frames).

    A hole is an interval ``i`` (from reading ``i`` to ``i + 1``) longer than 1.5 times the
    local nominal interval ``dT`` (the median of the ``K`` = :data:`BRIDGE_NODES` intervals
    on each side) and at most ``max_hole_s``.  Holding reading ``i`` over it misses the
    change of the rate in between: on CAPER's 20 Hz gyro a burst of 10 lost readings is 0.5 s
    of coning, on RICH's 200 Hz a 50 ms burst a fifth of its 4 Hz roll oscillation (degrees of
    attitude per hole).  The missing readings on the grid ``t_i + j dT`` (``j = 1 .. m``,
    ``m = round(H / dT) - 1`` for a hole of length ``H``) are taken from a least-squares cubic
    in time through the ``K`` readings on each side (``i - K + 1 .. i`` and ``i + 1 .. i +
    K``; each component apart), and the hole's rate is the one constant rate whose rotation
    over ``H`` is the product of the sub-intervals' rotations,

        exp(1/2 Omega(w_eq) H) = prod_j exp(1/2 Omega(r_j) h_j),   h_j = dT (the last: the rest)

    with ``r_j`` the sub-interval rates of ``sample`` (``"hold"``: the grid values, reading
    ``i`` itself first; ``"instantaneous"`` / ``"mean"``: :func:`interval_rates` over the grid
    with reading ``i + 1`` at its end), and the rotation angle's branch (``+ 2 pi n``) the
    one nearest the sum of ``r_j h_j`` (a hole can hold more than half a turn).  Exact where
    the rate is a cubic in time and the lost readings lay on the nominal grid; the attitude
    at the hole's ends is then right, the path in between is a uniform rotation (a
    magnetometer reading inside the hole sees that path).  The calibration ``w~ +
    Gamma_g(w~) m_g - beta`` is applied to ``w_eq`` as to a reading (the rotation of the bias
    over the hole is taken along the uniform path).  The readings are taken as samples of
    an IMU that kept sampling on its grid while the frames were lost: a ``"mean"`` reading
    after a hole is the mean over its own nominal interval (not an increment since the last
    reading received), and a bridged hole of ``"instantaneous"`` / ``"mean"`` readings
    takes no account of ``gyro_sample_max_dt_s``.

    The fit's noise grows with the hole: the readings' noise in the bridged rotation is
    ``|c|^2 / H^2`` times a held reading's (``c`` the readings' weights in ``sum h_j r_j``):
    0.5 for one lost reading, 0.94 for 10, 2.2 for 20, 6 for 39, 32 for 100 -- and a cubic
    through ``K`` readings a side does not follow a spinner's transverse rate over a long
    hole either: beyond ``_BRIDGE_NOISE_MAX`` (6, about 39 lost readings) the reading is held
    (``FilterConfig.held_noise`` covers it).  Measured: IMEF, a 0.3 s hole at 260 s (60
    lost readings at 6 rev/s, growing coning) bridged 11 deg off, held 0.47; RICH's merged
    50 ms bursts (up to ~30 readings, 0.15 s of its 4 Hz roll oscillation) need the bridge
    (5 % lost: 0.59 deg, held 82); a limit of 2.2 lost those; CAPER's 1.55 s hole (30
    readings) bridged 0.72 against 0.44 held, the cost of 6.  Below the limit the held
    noise understates the bridged hole's noise by up to that factor.  Holes within ``K``
    readings of the ends of the readings are not found (the median there includes the hole).

    The result at interval ``i`` depends on the readings ``i - K .. i + K + 1`` only, so a
    streaming caller that passes ``K`` readings before its first and ``K + 1`` after its
    last interval gets what one call over all readings gives.

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)`` (as received, not held rates).
        max_hole_s: longer intervals are left alone (a gap; the filter holds its reading)
            [s]; ``<= 0`` finds no hole.
        sample: what a reading stands for (:data:`GYRO_SAMPLES`).
        t_prev_ns: the stamp before ``t_ns[0]`` (``"mean"``, as :func:`interval_rates`).

    Returns:
        ``(holes, rates)``: the intervals' indices ``(H,)`` (into ``t_ns``, each the reading
        at the hole's start) and the rates to hold over them [rad/s] ``(H, 3)``.
    """
    if sample not in GYRO_SAMPLES:
        raise ValueError(f"gyro sample must be one of {', '.join(GYRO_SAMPLES)}, got {sample!r}")
    t = np.asarray(t_ns, dtype=np.int64)
    w = _f(w_meas).reshape(-1, 3)
    none = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    if t.size < 3 or max_hole_s <= 0.0:
        return none
    holes: list[int] = []
    rates: list[Array] = []
    for i, dt_ns in zip(*hole_candidates(t, max_hole_s), strict=True):
        r = _bridge_one(t, w, int(i), float(dt_ns), sample, t_prev_ns)
        if r is not None:
            holes.append(int(i))
            rates.append(r[0])
    if not holes:
        return none
    return np.asarray(holes, dtype=np.int64), np.vstack(rates)


def _bridge_one(
    t: NDArray[np.int64], w: Array, i: int, dt_ns: float, sample: str, t_prev_ns: int | None
) -> tuple[Array, float] | None:
    """:func:`bridge_rates`' rate over the hole at interval ``i`` (nominal ``dt_ns``) and
    the fit's noise ratio ``|c|^2 / H^2``, or None where the nodes cannot bridge it."""
    from rocket_ads.attitude import error_vector, identity, propagate

    k = BRIDGE_NODES
    n_all = t.size
    d_i = int(t[i + 1]) - int(t[i])
    nodes = np.r_[max(0, i - k + 1) : i + 1, i + 1 : min(n_all, i + 1 + k)]
    if nodes.size < 5:  # a cubic needs more than four readings to average noise
        return None
    m = int(round(d_i / dt_ns)) - 1
    if m < 0:
        return None
    tn = (t[nodes] - t[i]) * 1e-9
    scale = float(d_i) * 1e-9
    tg = np.arange(1, m + 1) * (dt_ns * 1e-9)  # the missing grid, from t_i
    pinv = np.linalg.pinv(np.vander(tn / scale, 4))  # the cubic's coefficients' weights
    L = np.vander(tg / scale, 4) @ pinv  # the lost readings from the nodes, (m, n)
    grid = np.vstack([w[i], L @ w[nodes], w[i + 1]])
    h = np.full(m + 1, dt_ns * 1e-9)
    h[-1] = scale - m * dt_ns * 1e-9
    # the readings' noise in the bridged rotation against one held reading's, h0 w_i +
    # sum h_j r_j against H w_i (the held-noise model): grows as the hole outgrows the
    # nodes (0.5 for one lost reading, 0.94 for 10, 2.2 for 20, 6 for 39, 32 for 100)
    c = h[1:] @ L
    c[int(np.flatnonzero(nodes == i)[0])] += h[0]
    ratio = float(c @ c) / scale**2
    if ratio > _BRIDGE_NOISE_MAX:
        return None  # a longer hole than the nodes can bridge: the reading is held
    if sample == "hold":
        r = grid[:-1]
    else:
        tgrid = np.concatenate([[0.0], tg, [scale]])
        tgrid_ns = int(t[i]) + np.round(tgrid * 1e9).astype(np.int64)
        tgrid_ns[-1] = int(t[i + 1])
        prev = int(t[i - 1]) if i > 0 else t_prev_ns
        r = interval_rates(tgrid_ns, grid, np.inf, sample, prev)[:-1]
    q = identity()
    for j in range(m + 1):
        q = propagate(q, r[j], h[j])
    th = error_vector(q, identity())
    ang = float(np.linalg.norm(th))
    ref = (r * h[:, None]).sum(axis=0)
    if ang > 1e-12:  # the branch of the angle nearest the integrated rate
        u = th / ang
        turns = np.arange(-int(np.linalg.norm(ref) / (2 * np.pi)) - 2,
                          int(np.linalg.norm(ref) / (2 * np.pi)) + 3)  # fmt: skip
        cands = (ang + 2.0 * np.pi * turns)[:, None] * u
        th = cands[np.argmin(np.linalg.norm(cands - ref, axis=1))]
    return np.asarray(th / scale), ratio


#: trial holes :func:`bridge_error_variances` bridges in the readings before a hole
_TRIALS = 4
#: the readings before a hole :func:`hole_variances` may look at (besides ``2 HOLE_WINDOW_S``)
HOLE_HISTORY = 2 * BRIDGE_NODES + 1 + 40 + (_TRIALS - 1) * 20 + 2


def bridge_error_variances(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    holes: ArrayLike,
    noise_var: ArrayLike,
    sample: str = "hold",
    nominal: ArrayLike | None = None,
) -> Array:
    """The variance per axis of the bridged rotation's error over each bridged hole beyond
    a held reading's noise [rad^2], measured on trial holes in the readings before it (NaN:
    no trial).

    For a hole of ``m`` lost readings at interval ``i``, the trial holes hide ``m`` readings
    ``p + 1 .. p + m`` with ``p = i - m - K - j max(1, (m + 1) // 2)``, ``j = 0 ..
    _TRIALS - 1`` (``K`` = :data:`BRIDGE_NODES`; every trial and its nodes before the hole,
    on a regular grid), bridge them as :func:`bridge_rates` does and compare the rotation
    with the one the hidden readings make (``sample``'s sub-interval rates): the mean of the
    squared error components (body axes) less the readings' noise in it (``noise_var (m
    dT^2 + |c|^2)``, the hidden readings' and the fit's, ``|c|^2 / H^2`` the fit's noise
    ratio), is the cubic's miss of the rate's change as it is on this rocket at this time.
    The hole's own error is that plus its fit's noise ``noise_var |c|^2``; the filter's held
    noise covers ``noise_var H^2`` of it, so the result is ``miss + noise_var (|c|^2 -
    H^2)``, not negative.

    Depends on the readings ``i - HOLE_HISTORY .. i + K + 1`` only.

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)`` (as received).
        holes: bridged intervals, ``(H,)``.
        noise_var: one reading's noise variance per axis [rad^2/s^2], ``(3,)``.
        sample: what a reading stands for (:data:`GYRO_SAMPLES`).
        nominal: the holes' local nominal intervals [ns] (:func:`hole_candidates`), for the
            hole's own fit noise as :func:`bridge_rates` has it; None: the window's median.

    Returns:
        ``(H, 3)`` [rad^2].
    """
    from rocket_ads.attitude import error_vector, identity, propagate

    t = np.asarray(t_ns, dtype=np.int64)
    w = _f(w_meas).reshape(-1, 3)
    hs = np.asarray(holes, dtype=np.int64).reshape(-1)
    nv = _f(noise_var).reshape(3)
    out = np.full((hs.size, 3), np.nan)
    k = BRIDGE_NODES
    for n, i_ in enumerate(hs):
        i = int(i_)
        lo = max(0, i - HOLE_HISTORY)
        d = np.diff(t[lo : i + 1])
        if d.size < 2 * k + 2:
            continue
        dt_ns = float(np.median(d[d > 0])) if np.any(d > 0) else 0.0
        if dt_ns <= 0.0:
            continue
        m = int(round((int(t[i + 1]) - int(t[i])) / dt_ns)) - 1
        if m < 1:
            continue  # not a hole on this window's grid (jittered stamps)
        step = max(1, (m + 1) // 2)
        errs: list[Array] = []
        for j in range(_TRIALS):
            p = i - m - k - j * step
            if p - k < lo:
                break
            seg = t[p - k + 1 : p + m + k + 1]
            if np.any(np.diff(seg) > _HOLE_FACTOR * dt_ns):
                continue  # not a regular stretch (another hole)
            keep = np.r_[p - k : p + 1, p + m + 1 : p + m + k + 1]
            # (the trial's reading before p is keep[k - 1]: no t_prev needed)
            rb = _bridge_one(t[keep], w[keep], k, dt_ns, sample, None)
            if rb is None:
                continue
            rb_rate, ratio_t = rb
            tt = t[p : p + m + 2]
            prev = int(t[p - 1]) if p >= 1 else None
            rr = interval_rates(tt, w[p : p + m + 2], np.inf, sample, prev)[:-1]
            hh = np.diff(tt) * 1e-9
            q = identity()
            for jj in range(m + 1):
                q = propagate(q, rr[jj], hh[jj])
            Ht = float(tt[-1] - tt[0]) * 1e-9
            qb = propagate(identity(), rb_rate, Ht)
            e = error_vector(q, qb)
            noise = nv * (m * (dt_ns * 1e-9) ** 2 + ratio_t * Ht**2)
            errs.append(e * e - noise)
        if errs:
            H = float(int(t[i + 1]) - int(t[i])) * 1e-9
            dt_own = dt_ns if nominal is None else float(np.asarray(nominal).reshape(-1)[n])
            own = _bridge_one(t[lo : i + k + 2], w[lo : i + k + 2], i - lo, dt_own, sample, None)
            ratio = own[1] if own is not None else 1.0
            miss = np.maximum(np.mean(errs, axis=0), 0.0)
            out[n] = np.maximum(miss + nv * (ratio - 1.0) * H**2, 0.0)
    return out


def raw_rate(
    w_body: ArrayLike, m_g: ArrayLike, beta: ArrayLike, eta: ArrayLike | None = None
) -> Array:
    """Truth-model gyro output ``w~ = (I3 + Mg)^-1 (w_b + beta + eta)``.

    ``I3 + Mg`` is upper triangular, so the inverse is a back-substitution.

    Args:
        w_body: true body rates [rad/s], shape ``(..., 3)``.
        m_g: gyro scale/non-orthogonality, shape ``(..., 6)``.
        beta: gyro bias [rad/s], shape ``(..., 3)``.
        eta: per-sample rate noise [rad/s] (already scaled to the sample), ``(..., 3)`` or
            ``None`` for none.

    Returns:
        Measured rates ``w~`` [rad/s], shape ``(..., 3)``.
    """
    r = _f(w_body) + _f(beta)
    if eta is not None:
        r = r + _f(eta)
    m = _f(m_g)
    shape = np.broadcast_shapes(r.shape, m.shape[:-1] + (3,))
    r = np.broadcast_to(r, shape)
    out = np.empty(shape)
    out[..., 2] = r[..., 2] / (1.0 + m[..., 5])
    out[..., 1] = (r[..., 1] - m[..., 0] * out[..., 2]) / (1.0 + m[..., 4])
    out[..., 0] = (r[..., 0] - m[..., 2] * out[..., 1] - m[..., 1] * out[..., 2]) / (
        1.0 + m[..., 3]
    )
    return out


@numba.njit(cache=True)
def gamma_g_1(w: Array, out: Array) -> None:  # pragma: no cover - numba
    """Per-sample ``Gamma_g(w~)``: fill ``out`` (3, 6) in place (every element written)."""
    for i in range(3):
        for j in range(6):
            out[i, j] = 0.0
    out[0, 1] = w[2]
    out[0, 2] = w[1]
    out[0, 3] = w[0]
    out[1, 0] = w[2]
    out[1, 4] = w[1]
    out[2, 5] = w[2]


@numba.njit(cache=True)
def corrected_rate_1(w: Array, m_g: Array, beta: Array) -> Array:  # pragma: no cover - numba
    """Per-sample ``w~ + Gamma_g(w~) m_g - beta``: ``w`` (3,), ``m_g`` (6,), ``beta`` (3,)."""
    out = np.empty(3)
    out[0] = w[0] + m_g[3] * w[0] + m_g[2] * w[1] + m_g[1] * w[2] - beta[0]
    out[1] = w[1] + m_g[4] * w[1] + m_g[0] * w[2] - beta[1]
    out[2] = w[2] + m_g[5] * w[2] - beta[2]
    return out


def hole_variances(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    bridged: ArrayLike,
    s_v2: ArrayLike,
    sample: str = "hold",
    span: tuple[int, int] | None = None,
) -> tuple[NDArray[np.int64], Array]:
    """The rate change the filter adds to its attitude noise over each bridged hole
    [rad^2/s^2].

    Over a bridged hole (``bridged``, :func:`bridge_rates`) of length ``H`` the attitude
    variance grows as ``D (tau - dT)^2`` (:func:`hold_change_density`), ``D = V / (H -
    dT)^2`` with ``V`` the bridge's error measured on trial holes before it
    (:func:`bridge_error_variances`), reached at ``tau = H``; where no trial is possible (other
    holes before it), ``D`` of :func:`hole_rate_variances` (the rate's change a hold misses).
    Holes that are not bridged get none: that term on held holes (the structure function of
    the rate) measured worse -- IMEF with 10 % of 100 ms frames lost in runs, holes to 1.6 s:
    smoother 1.08 -> 1.21 deg, in 3-sigma 0.90 -> 0.70 -- and did not save RICH's lost
    flights (its roll oscillation over an unbridged hole needs a re-initialisation).

    Depends on the readings ``i - HOLE_HISTORY .. i + K + 1`` and those of
    ``[t_i - 2 HOLE_WINDOW_S, t_i]`` only.

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)`` (as received).
        bridged: the intervals :func:`bridge_rates` bridged.
        s_v2: the gyro noise density squared per axis [rad^2/s], ``(3,)``; one reading's
            noise variance is ``s_v2 / dT`` with ``dT`` the hole's local nominal interval
            (:func:`hole_candidates`: the same for any caller that has the readings).
        sample: what a reading stands for (:data:`GYRO_SAMPLES`).
        span: only the intervals ``lo <= i < hi`` (a streaming caller's new readings).

    Returns:
        ``(holes (H,), D (H, 3))``, the holes' intervals and their ``D`` per axis.
    """
    holes, D, _ = measured_hole_variances(t_ns, w_meas, bridged, s_v2, sample, span)
    return holes, D


def measured_hole_variances(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    bridged: ArrayLike,
    s_v2: ArrayLike,
    sample: str = "hold",
    span: tuple[int, int] | None = None,
) -> tuple[NDArray[np.int64], Array, NDArray[np.bool_]]:
    """:func:`hole_variances` and which of its ``D`` the trial holes measured, ``(H,)``
    (False: the structure function's, no trial possible) -- only those judge a bridged hole
    lost (:func:`lost_holes`): the structure function is what a hold misses, far more than a
    bridge does (RICH with 10 % of its readings lost in 50 ms bursts: 26-34 deg for holes
    whose bridge missed by 0-6 deg)."""
    t = np.asarray(t_ns, dtype=np.int64)
    cand, nom = hole_candidates(t)
    if span is not None:
        sel = (cand >= span[0]) & (cand < span[1])
        cand, nom = cand[sel], nom[sel]
    if cand.size == 0:
        return cand, np.zeros((0, 3)), np.zeros(0, dtype=bool)
    isb = np.isin(cand, np.asarray(bridged, dtype=np.int64))
    cand, nom = cand[isb], nom[isb]
    measured = np.zeros(cand.size, dtype=bool)
    if cand.size == 0:
        return cand, np.zeros((0, 3)), measured
    s2 = _f(s_v2).reshape(3)
    D = np.zeros((cand.size, 3))
    for n, (i, dt_ns) in enumerate(zip(cand, nom, strict=True)):
        nv = s2 / (float(dt_ns) * 1e-9)
        V = bridge_error_variances(t, w_meas, [i], nv, sample, [dt_ns])[0]
        width = (float(t[i + 1] - t[i]) - float(dt_ns)) * 1e-9
        if np.all(np.isfinite(V)) and width > 0.0:
            D[n] = V / width**2
            measured[n] = True
        else:
            D[n] = hole_rate_variances(t, w_meas, [i], nv)[0]
    return cand, D, measured


def lost_holes(
    t_ns: ArrayLike,
    w_meas: ArrayLike,
    bridged: ArrayLike,
    s_v2: ArrayLike,
    limit_rad: float,
    span: tuple[int, int] | None = None,
    bridged_var: tuple[ArrayLike, ArrayLike] | None = None,
) -> NDArray[np.int64]:
    """The holes across which the attitude is lost: held over (not bridged), where the rate's
    change over the hole (:func:`hole_rate_variances`, the readings' noise ``s_v2 / dT`` with
    the hole's local nominal interval) makes ``min(D (H - dT)^2, HOLE_VAR_CAP)`` exceed
    ``limit_rad^2`` on some axis -- a spinner's roll oscillation over a hole of several of
    its cycles; bridged, where the bridge's own error (``bridged_var``: the ``D`` the trial
    holes of :func:`measured_hole_variances` measured) does the same (the filter's linear
    updates do not bring back an attitude that far off: RICH's bridged 0.15 s holes, 25-39
    deg, left it 10-50 deg off with a sigma of a few).  The filter re-acquires the attitude
    after such a hole (``FilterConfig.reacquire_deg``).

    Depends on the readings ``i - K .. i + K + 1`` and those of ``[t_i - 2 HOLE_WINDOW_S,
    t_i]`` only.

    Args:
        t_ns: stamps [int64 ns], ``(N,)``, non-decreasing.
        w_meas: readings [rad/s], ``(N, 3)`` (as received).
        bridged: the intervals :func:`bridge_rates` bridged (never lost).
        s_v2: the gyro noise density squared per axis [rad^2/s], ``(3,)``.
        limit_rad: the attitude standard deviation beyond which it is lost [rad]; ``<= 0``:
            none.
        span: only the intervals ``lo <= i < hi``.
        bridged_var: ``(holes, D)``: bridged holes' intervals ``(H,)`` and their rate change
            ``(H, 3)`` [rad^2/s^2] as their trial holes measured it
            (:func:`measured_hole_variances`); None: bridged holes are never lost.

    Returns:
        The lost holes' intervals, ``(L,)``.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    if limit_rad <= 0.0:
        return none
    cand, nom = hole_candidates(t)
    if span is not None:
        keep = (cand >= span[0]) & (cand < span[1])
        cand, nom = cand[keep], nom[keep]
    is_bridged = np.isin(cand, np.asarray(bridged, dtype=np.int64))
    s2 = _f(s_v2).reshape(3)
    b_D: dict[int, Array] = {}
    if bridged_var is not None:
        bh = np.asarray(bridged_var[0], dtype=np.int64).reshape(-1)
        b_D = dict(zip(bh.tolist(), _f(bridged_var[1]).reshape(-1, 3), strict=True))
    out: list[int] = []
    for i, dt_ns, br in zip(cand, nom, is_bridged, strict=True):
        if br:
            if int(i) not in b_D:
                continue
            D = b_D[int(i)]  # the bridge's own error
        else:
            D = hole_rate_variances(t, w_meas, [i], s2 / (float(dt_ns) * 1e-9))[0]
        width = (float(t[i + 1] - t[i]) - float(dt_ns)) * 1e-9
        var = np.minimum(D * width**2, HOLE_VAR_CAP)
        if np.any(var > float(limit_rad) ** 2):
            out.append(int(i))
    return np.asarray(out, dtype=np.int64)
