"""Tests of the RTS smoother (MODEL.md section 7).

The oracle is the batch least-squares solution of a linear-Gaussian model: the prior, the
dynamics and the measurements stacked into one weighted LS problem over all states at once.
Its solution and the diagonal blocks of its inverse information are the smoothed means and
covariances, exactly.  A plain Kalman filter (written here, independent of the project's MEKF)
produces the ``FilterResult`` fields in error-state form relative to the a-priori estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from rocket_ads.attitude import attitude_matrix, error_vector, identity, normalize
from rocket_ads.estimation.smoother import SmootherError, rts_smooth

F64 = NDArray[np.float64]
NS = 29

# per-state scales of the stand-in model: rad, rad/s, 1, rad/1, nT, rad/px (heterogeneous on
# purpose, like the real state in internal units)
SCALES = np.array(
    [2e-2] * 3 + [2e-3] * 3 + [1e-3] * 3 + [1e-2] * 3 + [1e-2] * 3 + [3e-3] * 3 + [1e-2] * 3
    + [100.0] * 3 + [1e-2] * 3 + [3.0, 20.0]
)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# linear-Gaussian stand-in: model, Kalman filter, batch least squares


@dataclass
class LinearModel:
    Phi: F64  # (S, 29, 29), transition k -> k+1 (last unused)
    Q: F64  # (S, 29, 29)
    H: list[F64]  # per step (m_k, 29)
    R: list[F64]  # per step (m_k, m_k)
    z: list[F64]  # per step (m_k,)
    m0: F64
    P0: F64
    active: NDArray[np.bool_]


@dataclass
class StandIn:
    """A ``FilterResult`` look-alike produced by the linear Kalman filter."""

    t_ns: NDArray[np.int64]
    is_gyro: NDArray[np.bool_]
    q_minus: F64
    cal_minus: F64
    q_plus: F64
    cal_plus: F64
    dx_plus: F64
    P_plus: F64
    phi_top: F64
    q_top: F64
    q_diag: F64
    w_hat: F64
    active: NDArray[np.bool_]
    x_minus: F64 = field(default_factory=lambda: np.zeros((0, NS)))
    sens_plus: F64 | None = None


def make_model(
    rng: np.random.Generator,
    S: int,
    *,
    active: NDArray[np.bool_] | None = None,
    constant: NDArray[np.bool_] | None = None,
    meas_every: int = 1,
) -> LinearModel:
    """Random stable linear model with the filter's structure.

    ``Phi = [[R_k, B_k], [0, I]]`` (``R_k`` a rotation, as ``exp(-[w x] dT)``), ``Q`` with the
    Van Loan structure (rows/columns 0-2 full, diagonal calibration block), measurements of a
    few random combinations of the states at most steps.  ``constant`` calibration states get
    no process noise (random constants); ``active == False`` states have zero covariance.
    """
    act = np.ones(NS, dtype=bool) if active is None else active
    const = np.zeros(NS - 3, dtype=bool) if constant is None else constant
    s = SCALES
    dt = 0.005
    Phi = np.repeat(np.eye(NS)[None], S, axis=0)
    Q = np.zeros((S, NS, NS))
    for k in range(S):
        w = rng.normal(size=3) * np.array([30.0, 2.0, 2.0])
        Phi[k, 0:3, 0:3] = Rotation.from_rotvec(-w * dt).as_matrix()
        Phi[k, 0:3, 3:] = rng.normal(size=(3, NS - 3)) * (0.05 * s[0:3, None] / s[None, 3:])
        qd = (0.05 * s[3:]) ** 2 * (~const)
        qac = rng.normal(size=(3, NS - 3)) * 0.1 * np.sqrt(qd)[None, :] * (0.03 * s[0])
        qac[:, const] = 0.0
        qd_safe = np.where(qd > 0.0, qd, 1.0)
        A = rng.normal(size=(3, 3)) * 0.02 * s[0]
        Qaa = (qac / qd_safe) @ qac.T + A @ A.T + (0.03 * s[0]) ** 2 * np.eye(3)
        Qk = np.zeros((NS, NS))
        Qk[0:3, 0:3] = Qaa
        Qk[0:3, 3:] = qac
        Qk[3:, 0:3] = qac.T
        Qk[3:, 3:] = np.diag(qd)
        Qk *= act[:, None] * act[None, :]
        Q[k] = Qk
    Cc = rng.normal(size=(NS, NS))
    corr = Cc @ Cc.T / NS + np.eye(NS)
    dcorr = np.sqrt(np.diag(corr))
    P0 = corr / np.outer(dcorr, dcorr) * np.outer(s, s) * act[:, None] * act[None, :]
    m0 = rng.normal(size=NS) * s
    # truth and measurements
    x = m0 + _sqrtm_psd(P0) @ rng.normal(size=NS)
    H, R, z = [], [], []
    for k in range(S):
        m = int(rng.integers(1, 5)) if k % meas_every == 0 else 0
        Hk = rng.normal(size=(m, NS)) / s[None, :]
        r = rng.uniform(0.3, 1.0, size=m)
        Rk = np.diag(r**2)
        z.append(Hk @ x + r * rng.normal(size=m))
        H.append(Hk)
        R.append(Rk)
        x = Phi[k] @ x + _sqrtm_psd(Q[k]) @ rng.normal(size=NS)
    return LinearModel(Phi=Phi, Q=Q, H=H, R=R, z=z, m0=m0, P0=P0, active=act)


def _sqrtm_psd(A: F64) -> F64:
    """``L`` with ``L L^T = A`` for a symmetric PSD (possibly singular) ``A``.

    Eigen-decomposition of the diagonally scaled matrix (the scales span 1e-3..1e2, so an
    unscaled ``eigh`` would lose the small states' digits).
    """
    d = np.sqrt(np.clip(np.diag(A), 0.0, None))
    dsafe = np.where(d > 0.0, d, 1.0)
    As = 0.5 * (A + A.T) / np.outer(dsafe, dsafe)
    lam, V = np.linalg.eigh(As)
    return d[:, None] * (V * np.sqrt(np.clip(lam, 0.0, None))[None, :])


def run_kf(mod: LinearModel, G: list[F64] | None = None) -> StandIn:
    """Textbook Kalman filter (Joseph update) emitting the smoother's input fields.

    Runs in the scaled state ``y = x / SCALES`` (mathematically identical, numerically the
    filter is then as accurate as the oracle) and reports in the model's units.  With ``G``
    (per step ``(m_k, 3)``: how an unmodelled constant ``c`` would enter ``z_k``) it also
    carries the error's sensitivity to ``c``, ``D+ = (I - K H) D- - K G``, ``D- = Phi D+``.
    """
    S = mod.Phi.shape[0]
    sc = SCALES
    xm = np.zeros((S, NS))
    dx = np.zeros((S, NS))
    Pp = np.zeros((S, NS, NS))
    Dp = np.zeros((S, NS, 3))
    D = np.zeros((NS, 3))
    y, P = mod.m0 / sc, mod.P0 / np.outer(sc, sc)
    for k in range(S):
        xm[k] = y * sc
        Hk, Rk = mod.H[k] * sc[None, :], mod.R[k]
        if Hk.shape[0]:
            Sk = Hk @ P @ Hk.T + Rk
            K = np.linalg.solve(Sk, Hk @ P).T
            dy = K @ (mod.z[k] - Hk @ y)
            dx[k] = dy * sc
            IKH = np.eye(NS) - K @ Hk
            P = IKH @ P @ IKH.T + K @ Rk @ K.T
            if G is not None:
                D = IKH @ D - K @ G[k]
        else:
            dy = np.zeros(NS)
        P = 0.5 * (P + P.T)
        Pp[k] = P * np.outer(sc, sc)
        Dp[k] = D * sc[:, None]
        Phi = mod.Phi[k] * sc[None, :] / sc[:, None]
        y = Phi @ (y + dy)
        P = Phi @ P @ Phi.T + mod.Q[k] / np.outer(sc, sc)
        D = Phi @ D
    return StandIn(
        t_ns=1_700_000_000_000_000_000 + 5_000_000 * np.arange(S, dtype=np.int64),
        is_gyro=np.ones(S, dtype=bool),
        q_minus=identity((S,)),
        cal_minus=xm[:, 3:].copy(),
        q_plus=identity((S,)),
        cal_plus=(xm + dx)[:, 3:].copy(),
        dx_plus=dx,
        P_plus=Pp,
        phi_top=mod.Phi[:, 0:3, :].copy(),
        q_top=mod.Q[:, 0:3, :].copy(),
        q_diag=np.einsum("kii->ki", mod.Q[:, 3:, 3:]).copy(),
        w_hat=np.zeros((S, 3)),
        active=mod.active.copy(),
        x_minus=xm,
        sens_plus=None if G is None else Dp,
    )


def batch_ls(mod: LinearModel) -> tuple[F64, F64]:
    """Smoothed means ``(S, 29)`` and covariances ``(S, 29, 29)`` by one batch LS solve.

    Parameterise the whole trajectory by ``theta = [u0, u_0, ..., u_{S-2}]`` (all standard
    normal): ``x_0 = m0 + L0 u0``, ``x_{k+1} = Phi_k x_k + Lq_k u_k`` (``L L^T`` = ``P0``,
    ``Q_k``; singular covariances are fine).  Then ``x_k = xbar_k + A_k theta`` and the LS
    problem ``min |theta|^2 + sum_k |R_k^-1/2 (z_k - H_k x_k)|^2`` is solved by QR; the
    information is ``B^T B`` and ``cov(x_k) = A_k (B^T B)^-1 A_k^T``.
    """
    S = mod.Phi.shape[0]
    nth = NS * S
    A = np.zeros((S, NS, nth))
    xbar = np.zeros((S, NS))
    A[0][:, 0:NS] = _sqrtm_psd(mod.P0)
    xbar[0] = mod.m0
    for k in range(S - 1):
        A[k + 1] = mod.Phi[k] @ A[k]
        A[k + 1][:, NS * (k + 1) : NS * (k + 2)] = _sqrtm_psd(mod.Q[k])
        xbar[k + 1] = mod.Phi[k] @ xbar[k]
    rows, rhs = [np.eye(nth)], [np.zeros(nth)]
    for k in range(S):
        if mod.H[k].shape[0]:
            Wr = np.diag(1.0 / np.sqrt(np.diag(mod.R[k])))
            rows.append(Wr @ mod.H[k] @ A[k])
            rhs.append(Wr @ (mod.z[k] - mod.H[k] @ xbar[k]))
    B = np.vstack(rows)
    b = np.concatenate(rhs)
    Qr, Rr = np.linalg.qr(B)
    theta = np.linalg.solve(Rr, Qr.T @ b)
    Rinv = np.linalg.solve(Rr, np.eye(nth))  # small dense oracle: explicit inverse is fine
    cov_th = Rinv @ Rinv.T
    mean = xbar + np.einsum("kij,j->ki", A, theta)
    cov = A @ cov_th @ np.transpose(A, (0, 2, 1))
    return mean, cov


def dense_rts(run: StandIn, *, wrong_reference: bool = False) -> tuple[F64, F64]:
    """Plain dense RTS written from the textbook (explicit solves), for the bug check.

    ``wrong_reference=True`` takes ``e_{k+1|N}`` relative to the a-posteriori estimate at
    ``k+1`` (i.e. subtracts that step's update before mapping it back), the bug MODEL.md
    section 7 warns about.
    """
    S = run.t_ns.shape[0]
    act = np.flatnonzero(run.active)
    ix = np.ix_(act, act)
    e = np.zeros((S, NS))
    P = np.zeros((S, NS, NS))
    e[-1], P[-1] = run.dx_plus[-1], run.P_plus[-1]
    for k in range(S - 2, -1, -1):
        Phi = np.eye(NS)
        Phi[0:3] = run.phi_top[k]
        Q = np.diag(np.concatenate([np.zeros(3), run.q_diag[k]]))
        Q[0:3, :] = run.q_top[k]
        Q[:, 0:3] = run.q_top[k].T
        Pp = run.P_plus[k]
        Pm = Phi @ Pp @ Phi.T + Q
        C = np.zeros((NS, NS))
        C[ix] = np.linalg.solve(Pm[ix], (Phi @ Pp)[ix]).T
        nxt = e[k + 1] - (run.dx_plus[k + 1] if wrong_reference else 0.0)
        e[k] = run.dx_plus[k] + C @ nxt
        P[k] = Pp + C @ (P[k + 1] - Pm) @ C.T
    return e, P


def _rel_errors(run: StandIn, e: F64, Ps: F64, mean: F64, cov: F64) -> tuple[float, float]:
    """Scale-free errors: mean in units of the oracle's sigma, covariance as correlation."""
    act = run.active
    sig = np.sqrt(np.einsum("kii->ki", cov))[:, act]
    err_m = np.abs((run.x_minus + e)[:, act] - mean[:, act]) / sig
    norm = sig[:, :, None] * sig[:, None, :]
    err_P = np.abs(Ps[:, act][:, :, act] - cov[:, act][:, :, act]) / norm
    return float(err_m.max()), float(err_P.max())


@pytest.fixture(scope="module")
def full_case() -> tuple[LinearModel, StandIn, F64, F64]:
    rng = np.random.default_rng(20260501)
    mod = make_model(rng, 30)
    run = run_kf(mod)
    mean, cov = batch_ls(mod)
    return mod, run, mean, cov


# ----------------------------------------------------------------------------------------------
# the oracle tests


def test_oracle_is_sound(full_case: tuple[LinearModel, StandIn, F64, F64]) -> None:
    """Sanity of the oracle itself: the filter's last step equals the batch LS there."""
    mod, run, mean, cov = full_case
    em, eP = _rel_errors(run, run.dx_plus[-1:], run.P_plus[-1:], mean[-1:], cov[-1:])
    x_last = run.x_minus[-1] + run.dx_plus[-1]
    sig = np.sqrt(np.diag(cov[-1]))
    assert np.max(np.abs(x_last - mean[-1]) / sig) < 1e-9
    corr = np.abs(run.P_plus[-1] - cov[-1]) / np.outer(sig, sig)
    assert corr.max() < 1e-9
    # and the smoothed covariance is genuinely smaller than the filtered one early on
    assert np.all(np.diag(cov[0]) < np.diag(run.P_plus[0]) * 0.99)


@pytest.mark.parametrize("reference", [False, True])
def test_rts_equals_batch_least_squares(
    full_case: tuple[LinearModel, StandIn, F64, F64], reference: bool
) -> None:
    mod, run, mean, cov = full_case
    sm = rts_smooth(run, reference=reference)
    err_m, err_P = _rel_errors(run, sm.e, sm.P, mean, cov)
    assert err_m < 1e-9, err_m
    assert err_P < 1e-9, err_P
    np.testing.assert_allclose(sm.cal, mean[:, 3:], rtol=0, atol=1e-9 * SCALES[3:].max())
    np.testing.assert_allclose(sm.sigma, np.sqrt(np.einsum("kii->ki", cov)), rtol=1e-9)
    # symmetric output
    assert np.array_equal(sm.P, np.transpose(sm.P, (0, 2, 1)))


@pytest.mark.parametrize("reference", [False, True])
def test_sensitivity_equals_batch_least_squares(reference: bool) -> None:
    """The smoothed sensitivity to an unmodelled constant ``c`` in the measurements
    (``z_k = H_k x_k + G_k c + v_k``; the reference-field offset of the MEKF) is exact on a
    linear-Gaussian model: the batch LS estimate is linear in ``z``, so ``d(x_s)/dc_i`` is the
    LS solution for ``z_k = G_k e_i`` with a zero prior mean, and the error's sensitivity
    ``D_{k|N}`` its negative; on the full and on the six-state sub-block."""
    for active in (None, np.r_[np.ones(6, bool), np.zeros(NS - 6, bool)]):
        rng = np.random.default_rng(20261218)
        mod = make_model(rng, 25, active=active, meas_every=2)
        G = [rng.normal(size=(h.shape[0], 3)) * 0.7 for h in mod.H]
        run = run_kf(mod, G)
        sm = rts_smooth(run, reference=reference)
        assert sm.sens is not None
        _, cov = batch_ls(mod)
        act = mod.active
        sig = np.sqrt(np.einsum("kii->ki", cov))[:, act]
        for i in range(3):
            oracle = replace(mod, z=[g[:, i] for g in G], m0=np.zeros(NS))
            dmean, _ = batch_ls(oracle)
            err = np.abs(sm.sens[:, act, i] + dmean[:, act]) / sig
            assert err.max() < 1e-8, (i, err.max())
            assert np.abs(dmean[:, act] / sig).max() > 0.1  # a real effect, in sigmas
            np.testing.assert_array_equal(sm.sens[:, ~act, i], 0.0)
    # and no sensitivity in: none out
    assert rts_smooth(run_kf(mod)).sens is None


def test_posterior_reference_bug_is_detected(
    full_case: tuple[LinearModel, StandIn, F64, F64],
) -> None:
    """e_{k+1|N} taken relative to the a-posteriori estimate gives a wrong answer here."""
    mod, run, mean, cov = full_case
    e_ok, P_ok = dense_rts(run)
    e_bad, P_bad = dense_rts(run, wrong_reference=True)
    ok_m, _ = _rel_errors(run, e_ok, P_ok, mean, cov)
    bad_m, _ = _rel_errors(run, e_bad, P_bad, mean, cov)
    assert ok_m < 1e-8
    assert bad_m > 1e-2  # orders of magnitude above the 1e-9 tolerance of the oracle test
    # the project smoother is not the buggy one
    sm = rts_smooth(run)
    assert np.abs(sm.e - e_bad).max(axis=0)[3:].max() > 0.0
    assert _rel_errors(run, sm.e, sm.P, mean, cov)[0] < 1e-9


def test_active_subblock_six_state_baseline() -> None:
    """Inactive states (zero covariance) are excluded; result equals the LS on the 6 states."""
    rng = np.random.default_rng(7)
    active = np.zeros(NS, dtype=bool)
    active[:6] = True
    mod = make_model(rng, 25, active=active)
    run = run_kf(mod)
    assert np.all(run.P_plus[:, 6:, :] == 0.0)
    # the inactive columns of Phi's top rows are non-zero (as Gamma_g is in the MEKF)
    assert np.abs(run.phi_top[:, :, 6:]).min() > 0.0
    mean, cov = batch_ls(mod)
    for reference in (False, True):
        sm = rts_smooth(run, reference=reference)
        err_m, err_P = _rel_errors(run, sm.e, sm.P, mean, cov)
        assert err_m < 1e-9 and err_P < 1e-9, (reference, err_m, err_P)
        assert np.all(sm.P[:, 6:, :] == 0.0) and np.all(sm.P[:, :, 6:] == 0.0)
        assert np.all(sm.sigma[:, 6:] == 0.0)
        np.testing.assert_array_equal(sm.cal[:, 3:], run.cal_minus[:, 3:])


def test_numba_matches_reference_long_run() -> None:
    rng = np.random.default_rng(3)
    mod = make_model(rng, 300, meas_every=3)
    run = run_kf(mod)
    a = rts_smooth(run)
    b = rts_smooth(run, reference=True)
    sig = b.sigma
    assert np.max(np.abs(a.e - b.e) / sig) < 1e-10
    norm = sig[:, :, None] * sig[:, None, :]
    assert np.max(np.abs(a.P - b.P) / norm) < 1e-10
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-10)
    assert np.max(np.abs(a.q - b.q)) < 1e-12


def test_in_place_overwrites_p_plus_with_same_result() -> None:
    rng = np.random.default_rng(11)
    run = run_kf(make_model(rng, 40))
    ref = rts_smooth(run)
    P_before = run.P_plus.copy()
    sm = rts_smooth(run, in_place=True)
    assert sm.P is run.P_plus
    assert not np.array_equal(run.P_plus, P_before)
    np.testing.assert_array_equal(sm.P, ref.P)
    np.testing.assert_array_equal(sm.e, ref.e)
    # reference path in place as well
    run2 = run_kf(make_model(np.random.default_rng(11), 40))
    sm2 = rts_smooth(run2, reference=True, in_place=True)
    assert sm2.P is run2.P_plus
    sig = ref.sigma
    assert np.max(np.abs(sm2.P - ref.P) / (sig[:, :, None] * sig[:, None, :])) < 1e-10


# ----------------------------------------------------------------------------------------------
# calibration constancy


def test_calibration_constancy_random_constants_vs_walks() -> None:
    rng = np.random.default_rng(5)
    constant = np.zeros(NS - 3, dtype=bool)
    constant[:13] = True  # beta, m_g, first 4 of m_m: random constants; the rest walk
    mod = make_model(rng, 40, constant=constant)
    run = run_kf(mod)
    sm = rts_smooth(run)
    cc = sm.calibration_constancy()
    np.testing.assert_array_equal(cc.random_walk, ~constant)
    walk = np.sqrt(sum(np.diag(mod.Q[k])[3:] for k in range(39)))  # Q_39 is never used
    np.testing.assert_allclose(sm.walk_sigma, walk, rtol=1e-12)
    assert np.all(cc.walk_ratio[constant] == 0.0) and np.all(cc.walk_ratio[~constant] > 0.05)
    # exact for a linear model: smoothed constants equal the final filtered estimate
    assert cc.worst_constant < 1e-8, cc.worst_constant
    np.testing.assert_allclose(
        sm.cal[:, constant], np.broadcast_to(run.cal_plus[-1, constant], (40, 13)),
        rtol=0, atol=1e-8 * SCALES[3:][constant].max(),
    )  # fmt: skip
    # random-walk states drift (visibly, but by O(sigma))
    assert 1e-3 < cc.worst_walk < 20.0, cc.worst_walk
    assert cc.max_dev_sigma[~constant].min() > 0.0
    # the smoothed sigma of a random constant is constant too
    sig_c = sm.sigma[:, 3:][:, constant]
    np.testing.assert_allclose(sig_c, np.broadcast_to(sig_c[-1], sig_c.shape), rtol=1e-7)


# ----------------------------------------------------------------------------------------------
# multiplicative outputs: attitude fold-in, calibrated rate and its covariance


def _random_quats(rng: np.random.Generator, S: int) -> F64:
    return normalize(rng.normal(size=(S, 4)))


def test_attitude_fold_in_convention() -> None:
    """Smoothed q = a-priori q with e[0:3] folded in; checked against SciPy's composition.

    ``A(q) ~ (I - [e x]) A(q-)`` means body->ECI ``R(q) = R(q-) * exp(e)`` (rotation vector
    ``e`` in body axes, applied on the right).
    """
    rng = np.random.default_rng(2)
    run = run_kf(make_model(rng, 30))
    run.q_minus = _random_quats(rng, 30)
    sm = rts_smooth(run)
    da = sm.e[:, 0:3]
    ang = np.linalg.norm(da, axis=1)
    assert ang.max() > 1e-2  # a non-trivial correction
    # exact: normalize(q + 1/2 Xi(q) da) = normalize([da/2; 1]) (x) q, a rotation about da by
    # 2 atan(|da|/2); SciPy composes body->ECI rotations, the error acting on the right
    exact = Rotation.from_quat(run.q_minus) * Rotation.from_rotvec(
        da * (2.0 * np.arctan(0.5 * ang) / ang)[:, None]
    )
    assert (Rotation.from_quat(sm.q).inv() * exact).magnitude().max() < 1e-12
    # to first order it is the rotation vector da itself (difference |da|^3 / 12)
    approx = Rotation.from_quat(run.q_minus) * Rotation.from_rotvec(da)
    err = (Rotation.from_quat(sm.q).inv() * approx).magnitude()
    assert np.all(err <= ang**3 / 12.0 * 1.001 + 1e-14)
    np.testing.assert_allclose(error_vector(sm.q, run.q_minus), da, atol=float(ang.max()) ** 3)
    # A(q) = (I - [da x]) A(q-) to first order
    A_s = attitude_matrix(sm.q)
    A_m = attitude_matrix(run.q_minus)
    lin = A_m - np.cross(da[:, None, :], np.transpose(A_m, (0, 2, 1))).transpose(0, 2, 1)
    assert np.abs(A_s - lin).max() < ang.max() ** 2
    np.testing.assert_allclose(np.linalg.norm(sm.q, axis=1), 1.0, atol=1e-14)


def _mg(m_g: F64) -> F64:
    """``Mg`` of MODEL.md section 2.1 from ``m_g = [ex, ey, ez, lgx, lgy, lgz]``."""
    ex, ey, ez, lx, ly, lz = m_g
    return np.array([[lx, ez, ey], [0.0, ly, ex], [0.0, 0.0, lz]])


def _rate(wt: F64, cal: F64) -> F64:
    return (np.eye(3) + _mg(cal[3:9])) @ wt - cal[0:3]


def test_calibrated_rate_and_its_covariance() -> None:
    rng = np.random.default_rng(9)
    S = 20
    run = run_kf(make_model(rng, S))
    gyro = rng.normal(size=(S, 3)) * np.array([30.0, 1.0, 1.0])
    sm = rts_smooth(run, gyro)
    assert sm.w is not None
    expect = np.array([_rate(gyro[k], sm.cal[k]) for k in range(S)])
    np.testing.assert_allclose(sm.w, expect, rtol=1e-13, atol=1e-13)
    # covariance = J P J^T with J the finite-difference Jacobian of w wrt states 3..11
    cov = sm.rate_covariance()
    for k in (0, 7, S - 1):
        J = np.zeros((3, 9))
        for j in range(9):
            h = 1e-6
            cp, cm = sm.cal[k].copy(), sm.cal[k].copy()
            cp[j] += h
            cm[j] -= h
            J[:, j] = (_rate(gyro[k], cp) - _rate(gyro[k], cm)) / (2 * h)
        np.testing.assert_allclose(cov[k], J @ sm.P[k, 3:12, 3:12] @ J.T, rtol=1e-7)
    with pytest.raises(ValueError, match="raw gyro"):
        rts_smooth(run).rate_covariance()


# ----------------------------------------------------------------------------------------------
# edge cases and input errors


def test_single_step_is_the_filter() -> None:
    run = run_kf(make_model(np.random.default_rng(4), 1))
    sm = rts_smooth(run)
    np.testing.assert_array_equal(sm.e, run.dx_plus)
    np.testing.assert_array_equal(sm.P, run.P_plus)


def test_not_positive_definite_names_the_step() -> None:
    run = run_kf(make_model(np.random.default_rng(6), 12))
    run.P_plus[5] *= -1.0
    for reference in (False, True):
        with pytest.raises(SmootherError, match=rf"step 5 \(t_ns={int(run.t_ns[5])}\)"):
            rts_smooth(run, reference=reference)


def test_bad_inputs_raise() -> None:
    run = run_kf(make_model(np.random.default_rng(8), 6))
    run.phi_top = run.phi_top[:, :, :28]
    with pytest.raises(ValueError, match="phi_top"):
        rts_smooth(run)
    run = run_kf(make_model(np.random.default_rng(8), 6))
    run.active = run.active.copy()
    run.active[1] = False
    with pytest.raises(ValueError, match="attitude"):
        rts_smooth(run)
    run = run_kf(make_model(np.random.default_rng(8), 6))
    run.dx_plus[2, 4] = np.nan
    with pytest.raises(ValueError, match="dx_plus"):
        rts_smooth(run)
    run = run_kf(make_model(np.random.default_rng(8), 6))
    with pytest.raises(ValueError, match="gyro"):
        rts_smooth(run, np.zeros((5, 3)))
    run.P_plus = np.asfortranarray(run.P_plus)
    with pytest.raises(ValueError, match="in_place"):
        rts_smooth(run, in_place=True)


def test_smoothed_covariance_never_exceeds_filtered(
    full_case: tuple[LinearModel, StandIn, F64, F64],
) -> None:
    """``P+_k - P_{k|N} = C (P-_{k+1} - P_{k+1|N}) C^T >= 0`` (PSD, by induction)."""
    _, run, _, _ = full_case
    sm = rts_smooth(run)
    for k in range(0, run.t_ns.size - 1, 5):
        sp = np.sqrt(np.diag(run.P_plus[k]))
        diff = (run.P_plus[k] - sm.P[k]) / np.outer(sp, sp)
        assert np.linalg.eigvalsh(diff).min() > -1e-10


# ----------------------------------------------------------------------------------------------
# the multiplicative smoother on a simulated flight (simulator + MEKF of the project)


def test_smoother_beats_filter_on_simulated_flight() -> None:
    simulation = pytest.importorskip("rocket_ads.simulation")
    mekf = pytest.importorskip("rocket_ads.estimation.mekf")
    from rocket_ads.attitude import error_angle

    flight = simulation.simulate(simulation.load_scenario("caper", {"duration_s": 150.0}))
    res = mekf.run_filter(mekf.prepare_inputs(flight))
    sm = rts_smooth(res, flight.gyro[res.gyro_index])
    truth = flight.truth
    assert truth is not None
    idx = np.minimum(np.searchsorted(truth.t_ns, res.t_ns), truth.t_ns.size - 1)
    ok = (truth.t_ns[idx] == res.t_ns) & (res.t_ns >= res.init_t_ns + 5_000_000_000)
    assert ok.sum() > 2000
    err_f = np.degrees(error_angle(truth.q[idx[ok]], res.q_plus[ok]))
    err_s = np.degrees(error_angle(truth.q[idx[ok]], sm.q[ok]))
    assert err_s.mean() < 0.85 * err_f.mean(), (err_s.mean(), err_f.mean())
    assert err_s.max() < err_f.max()
    # smoothed sigmas never above the filter's
    sig_f = np.sqrt(np.maximum(np.diagonal(res.P_plus, axis1=1, axis2=2), 0.0))
    assert np.all(sm.sigma <= sig_f * (1 + 1e-9) + 1e-300)
    # near-zero-density calibration states are random constants: the smoothed ones are flat
    cc = sm.calibration_constancy()
    assert (~cc.random_walk & cc.active).sum() >= 10
    assert cc.worst_constant < 1e-3, cc.worst_constant
    # and equal to the filter's final estimate
    const = ~cc.random_walk & cc.active
    dev = np.abs(sm.cal[0, const] - res.cal_plus[-1, const]) / sm.sigma[-1, 3:][const]
    assert dev.max() < 1e-3
    # the smoothed rate uses the smoothed calibration (checked in detail above)
    assert sm.w is not None
    np.testing.assert_allclose(
        sm.w[-1], _rate(flight.gyro[res.gyro_index[-1]], sm.cal[-1]), rtol=1e-12, atol=1e-15
    )


def _carry_case(n: int = 400, seed: int = 3) -> dict[str, Any]:
    from rocket_ads.estimation.mekf import FilterConfig

    rng = np.random.default_rng(seed)
    dt_ns = 5_000_000
    t = 10**18 + np.arange(n, dtype=np.int64) * dt_ns
    t0 = int(t[-1] + dt_ns)
    gyro = np.column_stack([
        np.full(n, 30.0), 0.3 * np.sin(np.arange(n) * 0.02), 0.2 * np.cos(np.arange(n) * 0.03)
    ]) + 0.01 * rng.standard_normal((n, 3))  # fmt: skip
    cfg = FilterConfig()
    cal0 = np.concatenate([[0.01, -0.005, 0.002], 1e-3 * rng.standard_normal(23)])
    A = rng.standard_normal((29, 29)) * 1e-3
    P0 = A @ A.T + np.diag(np.concatenate([[1e-5] * 3, cfg.p0_cal()]) + 1e-12)
    q0 = normalize(rng.standard_normal(4))
    return {"t": t, "t0": t0, "gyro": gyro, "cal0": cal0, "P0": P0, "q0": q0, "qc": cfg.qc()}


def test_carry_back_inverts_the_filter_propagation() -> None:
    """Propagated forward with the filter's own Phi, Q and rate model, every carried-back
    sample gives the next one (and the last gives the start): the dense oracle of
    ``P_k = Phi^-1 (P_{k+1} + Q) Phi^-T`` and ``q_k = exp(-1/2 Omega dT) q_{k+1}``."""
    from rocket_ads.attitude import propagate
    from rocket_ads.estimation.discretization import assemble, discretize
    from rocket_ads.estimation.smoother import carry_back
    from rocket_ads.sensors.gyro import corrected_rate

    c = _carry_case()
    cb = carry_back(c["t"], c["gyro"], c["t0"], c["q0"], c["cal0"], c["P0"], c["qc"])
    n = c["t"].size
    w = corrected_rate(c["gyro"], c["cal0"][3:9], c["cal0"][0:3])
    np.testing.assert_allclose(cb.w, w, rtol=0, atol=1e-15)
    dt = np.diff(np.concatenate([c["t"], [c["t0"]]])) * 1e-9
    phi_top, q_top, q_diag = discretize(w, c["gyro"], dt, c["qc"])
    q_next = np.vstack([cb.q[1:], c["q0"][None]])
    fwd = propagate(cb.q, w, dt)
    fwd *= np.sign(np.sum(fwd * q_next, axis=1))[:, None]
    np.testing.assert_allclose(fwd, q_next, atol=1e-12)
    # the covariance against a dense oracle: P_k = Phi^-1 (P_{k+1} + Q) Phi^-T with the dense
    # Phi and Q of the filter's structured parts, by linear solves
    P = c["P0"]
    for k in range(n - 1, -1, -1):
        Phi, Q = assemble(phi_top[k], q_top[k], q_diag[k])
        P = np.linalg.solve(Phi, np.linalg.solve(Phi, (P + Q).T).T)
        P = 0.5 * (P + P.T)
        if k % 97 == 0 or k == n - 1:
            np.testing.assert_allclose(cb.P_att[k], P[0:3, 0:3], rtol=1e-8, atol=1e-20)
            np.testing.assert_allclose(cb.P_rate[k], P[3:12, 3:12], rtol=1e-8, atol=1e-20)
    # the attitude uncertainty grows backwards from the start
    tr = np.trace(cb.P_att, axis1=1, axis2=2)
    assert tr[0] > tr[-1] > np.trace(c["P0"][0:3, 0:3])


def test_carry_back_checks_its_inputs() -> None:
    from rocket_ads.estimation.smoother import carry_back

    c = _carry_case(20)
    args = (c["q0"], c["cal0"], c["P0"], c["qc"])
    with pytest.raises(ValueError, match="precede the start"):
        carry_back(c["t"], c["gyro"], int(c["t"][-1]), *args)
    with pytest.raises(ValueError, match="stamps"):
        carry_back(c["t"][:5], c["gyro"], c["t0"], *args)
    empty = carry_back(c["t"][:0], c["gyro"][:0], c["t0"], *args)
    assert empty.q.shape == (0, 4) and empty.P_att.shape == (0, 3, 3)


def test_carry_back_holds_the_noise_of_lost_readings() -> None:
    """Readings lost before the start: with the filter's nominal interval (``hold_dt_ns``)
    the gyro noise of each longer interval is the held reading's (mekf.hold_noise_scale),
    the dense oracle's ``Q`` with the scaled density; on regular intervals the option
    changes nothing."""
    from rocket_ads.estimation.discretization import assemble, discretize
    from rocket_ads.estimation.mekf import hold_noise_scale
    from rocket_ads.estimation.smoother import carry_back
    from rocket_ads.sensors.gyro import corrected_rate

    c = _carry_case(120)
    args = (c["q0"], c["cal0"], c["P0"], c["qc"])
    plain = carry_back(c["t"], c["gyro"], c["t0"], *args)
    same = carry_back(c["t"], c["gyro"], c["t0"], *args, hold_dt_ns=5e6)
    np.testing.assert_array_equal(same.P_att, plain.P_att)
    keep = np.ones(c["t"].size, bool)
    keep[[20, 21, 22, 23, 60, 61, 119]] = False  # two holes, and one before the start
    t, g = c["t"][keep], c["gyro"][keep]
    lost = carry_back(t, g, c["t0"], *args)
    held = carry_back(t, g, c["t0"], *args, hold_dt_ns=5e6)
    t1 = np.concatenate([t[1:], [c["t0"]]])
    scale = np.array([hold_noise_scale(int(a), int(b), int(a), 5e6) for a, b in zip(t, t1)])
    assert sorted(scale[scale != 1.0].round(6).tolist()) == [2.0, 3.0, 5.0]
    qc = np.repeat(c["qc"][None], t.size, axis=0)
    qc[:, 0:3] *= scale[:, None]
    w = corrected_rate(g, c["cal0"][3:9], c["cal0"][0:3])
    phi_top, q_top, q_diag = discretize(w, g, np.diff(np.concatenate([t, [c["t0"]]])) * 1e-9, qc)
    P = c["P0"]
    for k in range(t.size - 1, -1, -1):
        Phi, Q = assemble(phi_top[k], q_top[k], q_diag[k])
        P = np.linalg.solve(Phi, np.linalg.solve(Phi, (P + Q).T).T)
        P = 0.5 * (P + P.T)
    np.testing.assert_allclose(held.P_att[0], P[0:3, 0:3], rtol=1e-8, atol=1e-20)
    assert np.trace(held.P_att[0]) > np.trace(lost.P_att[0])
