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
