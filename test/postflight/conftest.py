"""Synthetic postflight solutions (no estimator involved) shared by the postflight tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from rocket_ads.attitude import normalize, quat_product, small_angle_quat
from rocket_ads.estimation.state import N_CAL, paper_truth_calibration
from rocket_ads.postflight.solution import PostflightSolution

T0_NS = 1_767_225_600_123_456_789  # 2026-01-01T00:00:00.123456789Z, odd ns on purpose


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, 3, 3)) * scale
    return np.einsum("nij,nkj->nik", a, a) + np.eye(3) * scale**2


def _red_noise(rng: np.random.Generator, n: int, a: float = 0.98) -> np.ndarray:
    """Unit-variance AR(1) noise ``(n, 3)``: ``x_k = a x_{k-1} + sqrt(1 - a^2) e_k``."""
    from scipy.signal import lfilter

    e = rng.normal(size=(n, 3)) * np.sqrt(1.0 - a * a)
    x0 = rng.normal(size=3) * a
    return lfilter([1.0], [1.0, -a], e, axis=0, zi=x0[None, :])[0]


def make_solution(
    n: int = 300,
    *,
    truth: bool = True,
    seed: int = 1,
    dt_ns: int = 10_000_007,
    **overrides: Any,
) -> PostflightSolution:
    """A spinning-rocket-like solution with known errors.

    The truth spins about body x at ~3 rad/s around a tilted axis; the filter and smoother
    estimates are the truth perturbed by ``dq(-da)`` with random body-axis errors whose size
    is comparable to the stated sigmas (so some samples fall outside 3 sigma).
    """
    rng = np.random.default_rng(seed)
    # default ~100 Hz with an odd ns step so the stamps are not round
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * dt_ns
    ts = (t_ns - t_ns[0]) * 1e-9
    tilt = small_angle_quat(np.array([0.3, -0.7, 0.4]))
    spin = small_angle_quat(np.stack([3.0 * ts, np.zeros(n), np.zeros(n)], axis=1))
    q_true = normalize(quat_product(spin, tilt))  # body spin after the fixed tilt

    # sigmas: converging, with a once-per-spin sawtooth; errors: correlated, unit variance
    saw = 1.0 + 0.3 * ((ts * 0.5) % 1.0)
    sig_f = 0.003 * (1.0 + 4.0 * np.exp(-ts / 5.0))[:, None] * saw[:, None] * [1.0, 1.3, 0.8]
    sig_s = 0.5 * sig_f
    da_f = _red_noise(rng, n) * sig_f * 1.2
    da_s = _red_noise(rng, n) * sig_s * 1.1
    # q_true = dq(da) (x) q_est  <=>  q_est = dq(da)^-1 (x) q_true = dq(-da) (x) q_true
    q_filt = quat_product(small_angle_quat(-da_f), q_true)
    q_smooth = quat_product(small_angle_quat(-da_s), q_true)
    P_s = _spd(rng, n, 0.002)
    w = np.stack([3.0 + 0.01 * np.sin(ts), 0.02 * np.cos(ts), -0.01 * np.ones(n)], axis=1)

    m = min(12, n)
    cal_t = t_ns[np.linspace(0, n - 1, m).astype(int)]
    cal_truth = paper_truth_calibration()
    cal_sig0 = np.abs(cal_truth) * 0.5 + 1e-6
    decay = np.exp(-np.linspace(0, 3, m))[:, None]
    cal_filt_sigma = cal_sig0 * (0.1 + decay)
    cal_filt = cal_truth + rng.normal(size=(m, N_CAL)) * cal_filt_sigma
    cal_smooth_sigma = cal_sig0 * 0.08
    cal_smooth = cal_truth + rng.normal(size=N_CAL) * cal_smooth_sigma

    kt = n // 2
    tam_t = t_ns[::2][:kt] + 3
    S_t = _spd(rng, 1, 40.0) * (1.0 + 0.3 * np.sin(0.05 * ts[::2][:kt]))[:, None, None]
    L = np.linalg.cholesky(S_t)
    tam_nu = np.einsum("nij,nj->ni", L, rng.normal(size=(kt, 3)))
    tam_acc = np.ones(kt, dtype=bool)
    bad = [kt // 6, kt // 2]  # two gated-out outliers
    tam_acc[bad] = False
    tam_nu[bad] *= 10.0
    kd = max(3, n // 30)
    dss_t = t_ns[np.linspace(min(5, n - 1), n - 1, kd).astype(int)] + 11 + np.arange(kd)
    dss_S = 1.0 + 0.5 * np.cos(np.linspace(0.0, 6.0, kd))
    dss_nu = rng.normal(size=kd) * np.sqrt(dss_S)
    dss_acc = np.ones(kd, dtype=bool)
    dss_acc[1] = False

    kw: dict[str, Any] = dict(
        t_ns=t_ns, q_filt=q_filt, sigma_filt=sig_f, q_smooth=q_smooth, sigma_smooth=sig_s,
        P_att_smooth=P_s, w_filt=w + 1e-3, w_smooth=w,
        sigma_w_smooth=np.full((n, 3), 1e-4),
        cal_filt_t_ns=cal_t, cal_filt=cal_filt, cal_filt_sigma=cal_filt_sigma,
        cal_smooth=cal_smooth, cal_smooth_sigma=cal_smooth_sigma,
        cal_constancy=np.full(N_CAL, 0.05),
        tam_t_ns=tam_t, tam_nu=tam_nu, tam_S=S_t, tam_accepted=tam_acc,
        dss_t_ns=dss_t, dss_nu=dss_nu, dss_S=dss_S, dss_accepted=dss_acc,
        meta={"inputs": {"bag": "synthetic"}, "counts": {"gyro": n},
              "first_sun_t_ns": int(t_ns[n // 4]), "init_residual_deg": np.float64(0.3)},
    )  # fmt: skip
    if truth:
        kw.update(truth_t_ns=t_ns, truth_q=q_true, truth_cal=cal_truth)
    kw.update(overrides)
    return PostflightSolution(**kw)


@pytest.fixture(scope="session")
def solution_factory() -> Callable[..., PostflightSolution]:
    return make_solution


def _check_png(path: Path, min_w: int = 600, min_h: int = 600) -> None:
    """A valid PNG of reasonable size with drawn content (not a blank canvas)."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 20_000
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        w, h = im.size
        px = np.asarray(im.convert("L"), dtype=float)
    assert w >= min_w and h >= min_h
    assert (px < 200).mean() > 0.01 and px.std() > 10


@pytest.fixture(scope="session")
def check_png() -> Callable[..., None]:
    return _check_png
