"""Observability Gramian, transition products and the attitude lower bound (MODEL.md 9, P-48)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from scipy.linalg import sqrtm
from scipy.spatial.transform import Rotation

from rocket_ads.analysis.observability import (
    forward_covariance_end,
    information_lower_bound,
    measurement_rows,
    observability_gramian,
    propagated_rows,
    transition_products,
)
from rocket_ads.attitude import attitude_matrix, propagation_matrix
from rocket_ads.estimation.discretization import assemble, discretize
from rocket_ads.estimation.state import (
    CAL_B,
    CAL_MM,
    CAL_MS,
    STATE_NAMES,
    paper_truth_calibration,
)
from rocket_ads.sensors.magnetometer import tam_jacobian
from rocket_ads.sensors.sun_sensor import dss_jacobian

DEG = np.pi / 180.0


# ----------------------------------------------------------------------------- fixtures


def _random_system(
    rng: np.random.Generator, S: int, n: int, q_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random structured ``phi_top`` (rotation + coupling) and a positive definite ``Q``."""
    phi = np.zeros((S, 3, n))
    qt = np.zeros((S, 3, n))
    qd = np.zeros((S, n - 3))
    for k in range(S):
        phi[k, :, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        phi[k, :, 3:] = rng.normal(size=(3, n - 3)) * 0.2
        D = rng.uniform(0.01, 0.1, n - 3)
        C = rng.normal(size=(3, n - 3)) * 0.01
        qt[k, :, :3] = C @ np.diag(1.0 / D) @ C.T + np.diag(rng.uniform(0.01, 0.05, 3))
        qt[k, :, 3:] = C
        qd[k] = D
    return phi, qt * q_scale, qd * q_scale


def _random_rows(
    rng: np.random.Generator, S: int, n: int, max_per_step: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    H, st, r = [], [], []
    for k in rng.permutation(S):  # rows deliberately not sorted by step
        for _ in range(int(rng.integers(0, max_per_step + 1))):
            H.append(rng.normal(size=n))
            st.append(k)
            r.append(rng.uniform(0.5, 2.0))
    return np.array(H), np.array(st), np.array(r)


def _rich_trajectory(S: int, dt: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Body rates of SCENARIOS 'rich' and the attitude propagated with them."""
    t = np.arange(S) * dt
    w = (
        np.stack(
            [
                1000 * np.sin(2 * np.pi * 4 * t),
                500 * np.sin(2 * np.pi * 0.1 * t + 0.3),
                500 * np.sin(2 * np.pi * 0.15 * t + 1.0),
            ],
            -1,
        )
        * DEG
    )
    M = propagation_matrix(w, dt)
    q = np.empty((S, 4))
    q[0] = [0.1, -0.2, 0.3, 0.9]
    q[0] /= np.linalg.norm(q[0])
    for k in range(S - 1):
        q[k + 1] = M[k] @ q[k]
    return w, q


B_ECI = np.array([1.2e4, 2.0e3, 5.1e4])  # nT
S_ECI = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])


def _rich_rows(S: int, sun_every: int = 20):
    w, q = _rich_trajectory(S)
    qc = np.r_[np.full(3, (0.3 * DEG) ** 2), np.full(26, 1e-14)]
    phi, qt, qd = discretize(w, w, 0.005, qc)
    s_body = np.einsum("kij,j->ki", attitude_matrix(q), S_ECI)
    has_sun = (s_body[:, 2] > 0.2) & (np.arange(S) % sun_every == 0)
    rows = measurement_rows(q, paper_truth_calibration(), B_ECI, S_ECI, has_sun)
    return w, q, phi, qt, qd, has_sun, rows


P0_29 = np.diag(
    np.r_[
        np.full(3, (10 * DEG) ** 2), np.full(3, (2 * DEG) ** 2), np.full(3, (1 * DEG) ** 2),
        np.full(3, 0.02**2), np.full(3, (2 * DEG) ** 2), np.full(3, 0.01**2),
        np.full(3, (2 * DEG) ** 2), np.full(3, 300.0**2), np.full(3, (2 * DEG) ** 2), 10.0**2,
        50.0**2,
    ]
)  # fmt: skip


# ----------------------------------------------------------------------------- products


def test_transition_products_match_dense_products() -> None:
    rng = np.random.default_rng(0)
    S, n = 40, 29
    phi, qt, qd = _random_system(rng, S, n)
    T = transition_products(phi)
    Phi, _ = assemble(phi, qt, qd)
    acc = np.eye(n)
    for k in range(S):
        np.testing.assert_allclose(T[k], acc[:3], atol=1e-12 * max(1.0, np.abs(acc).max()))
        np.testing.assert_allclose(acc[3:], np.eye(n)[3:], atol=0)  # block form is kept
        acc = Phi[k] @ acc


def test_propagated_rows_match_dense() -> None:
    rng = np.random.default_rng(1)
    S, n = 25, 8
    phi, _, _ = _random_system(rng, S, n)
    H, st, _ = _random_rows(rng, S, n)
    dense = [np.eye(n)]
    for k in range(S - 1):
        P = np.eye(n)
        P[:3] = phi[k]
        dense.append(P @ dense[-1])
    G = propagated_rows(phi, H, st)
    ref = np.array([h @ dense[k] for h, k in zip(H, st)])
    np.testing.assert_allclose(G, ref, rtol=1e-12, atol=1e-12)
    # relative to a later start: Phi(t_k, t_s) = Phi(t_k, t_0) Phi(t_s, t_0)^-1
    s0 = 7
    sel = st >= s0
    G7 = propagated_rows(phi, H[sel], st[sel], start=s0)
    ref7 = np.array([h @ dense[k] @ np.linalg.inv(dense[s0]) for h, k in zip(H[sel], st[sel])])
    np.testing.assert_allclose(G7, ref7, rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError):
        propagated_rows(phi, H, st, start=s0)


# ----------------------------------------------------------------------------- Gramian


def test_gramian_forms_match_dense_sum() -> None:
    rng = np.random.default_rng(2)
    S, n = 30, 6
    phi, _, _ = _random_system(rng, S, n)
    H, st, r = _random_rows(rng, S, n)
    L = rng.normal(size=(n, n))
    P0 = L @ L.T + 0.5 * np.eye(n)
    win = (5, 24)
    res = observability_gramian(phi, H, st, r, P0, window=win)
    dense = {win[0]: np.eye(n)}
    for k in range(win[0], win[1]):
        P = np.eye(n)
        P[:3] = phi[k]
        dense[k + 1] = P @ dense[k]
    W = np.zeros((n, n))
    Wi = np.zeros((n, n))
    used = 0
    for h, k, rr in zip(H, st, r):
        if win[0] <= k < win[1]:
            g = h @ dense[k]
            W += np.outer(g, g)
            Wi += np.outer(g, g) / rr
            used += 1
    assert res.n_rows == used and res.window == win
    np.testing.assert_allclose(res.raw.matrix, W, rtol=1e-10)
    assert res.information is not None and res.normalised is not None
    np.testing.assert_allclose(res.information.matrix, Wi, rtol=1e-10)
    Ph = np.real(sqrtm(P0))
    np.testing.assert_allclose(res.normalised.matrix, Ph @ Wi @ Ph, rtol=1e-8, atol=1e-10)
    sv = np.linalg.svd(W, compute_uv=False)
    np.testing.assert_allclose(res.raw.singular_values, sv, rtol=1e-10)
    assert res.condition == pytest.approx(sv[0] / sv[-1], rel=1e-8)
    assert res.rank == n
    assert res.state_names == tuple(f"x{i}" for i in range(n))
    json.dumps(res.to_dict(include_matrix=True))


def test_small_system_rank_and_weakest_direction() -> None:
    rng = np.random.default_rng(3)
    S, n = 40, 5
    phi, _, _ = _random_system(rng, S, n)
    H, st, r = _random_rows(rng, S, n, max_per_step=1)
    names = ("a", "b", "c", "gyro", "tam")
    full = observability_gramian(phi, H, st, r, np.eye(n), names=names)
    assert full.rank == n and full.normalised is not None and full.normalised.rank == n
    # "gyro" (index 3): no sensor sees it and nothing couples it into the attitude
    H2, phi2 = H.copy(), phi.copy()
    H2[:, 3] = 0.0
    phi2[:, :, 3] = 0.0
    res = observability_gramian(phi2, H2, st, r, np.eye(n), names=names)
    for form in (res.raw, res.information, res.normalised):
        assert form is not None
        assert form.rank == n - 1 and form.rank_equilibrated == n - 1
        assert form.condition == np.inf or form.condition > 1e14
        name, weight = form.weakest[0].components[0]
        assert name == "gyro" and weight == pytest.approx(1.0, abs=1e-8)
    # with only its H column zeroed it is still observable through the attitude coupling
    assert observability_gramian(phi, H2, st, r).rank == n


def test_rich_29_state_gramian_full_rank_and_dropped_states() -> None:
    S = 1500
    _, _, phi, _, _, has_sun, rows = _rich_rows(S)
    assert has_sun.sum() > 20
    res = observability_gramian(phi, rows.H, rows.step, rows.R_diag, P0_29)
    assert res.state_names == STATE_NAMES
    assert res.rank_equilibrated == 29
    assert res.information is not None and res.information.rank_equilibrated == 29
    assert res.normalised is not None and res.normalised.rank == 29
    assert np.isfinite(res.condition_normalised)
    print(
        f"\nrich {S} steps: raw rank {res.rank} (equilibrated {res.rank_equilibrated}), "
        f"cond raw {res.condition:.3g}, normalised {res.condition_normalised:.3g}; weakest "
        f"{res.normalised.weakest[0].components}"
    )
    # lg_y: zero coupling into the attitude (phi columns) and zero H column -> unobservable
    j = STATE_NAMES.index("lg_y")
    phi2 = phi.copy()
    phi2[:, :, j] = 0.0
    H2 = rows.H.copy()
    H2[:, j] = 0.0
    r2 = observability_gramian(phi2, H2, rows.step, rows.R_diag, P0_29)
    assert r2.rank_equilibrated == 28
    assert r2.normalised is not None and r2.normalised.rank == 28
    name, w = r2.normalised.weakest[0].components[0]
    assert name == "lg_y" and abs(w) == pytest.approx(1.0, abs=1e-6)
    # b_z only enters through H (TAM bias)
    jb = STATE_NAMES.index("b_z")
    H3 = rows.H.copy()
    H3[:, jb] = 0.0
    r3 = observability_gramian(phi, H3, rows.step, rows.R_diag, P0_29)
    assert r3.normalised is not None and r3.normalised.rank == 28
    assert r3.normalised.weakest[0].components[0][0] == "b_z"
    # active mask: analysing only the first 6 states (6-state filter) of the lg_y-free system
    act = np.zeros(29, bool)
    act[:6] = True
    r6 = observability_gramian(phi2, H2, rows.step, rows.R_diag, P0_29, active=act)
    assert r6.state_names == STATE_NAMES[:6] and r6.raw.matrix.shape == (6, 6)


def test_measurement_rows_match_sensor_jacobians() -> None:
    rng = np.random.default_rng(4)
    S = 12
    q = rng.normal(size=(S, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    cal = paper_truth_calibration() + rng.normal(size=(S, 26)) * 1e-3
    B = rng.normal(size=(S, 3)) * 3e4
    Sv = rng.normal(size=(S, 3))
    Sv /= np.linalg.norm(Sv, axis=1, keepdims=True)
    sun = np.zeros(S, bool)
    sun[[1, 4, 5, 11]] = True
    tam = np.ones(S, bool)
    tam[[4, 7]] = False
    T0 = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    rows = measurement_rows(q, cal, B, Sv, sun, T0, has_tam=tam, sigma_tam=100.0, sigma_dss=2.0)
    assert rows.H.shape == (3 * tam.sum() + sun.sum(), 29)
    assert np.all(np.diff(rows.step) >= 0)
    for k in range(S):
        sel = rows.step == k
        Hk, sk, Rk = rows.H[sel], rows.sensor[sel], rows.R_diag[sel]
        nt, ns = 3 * int(tam[k]), int(sun[k])
        exp = np.zeros((0, 29))
        if tam[k]:
            exp = tam_jacobian(q[k], B[k], cal[k, CAL_MM], cal[k, CAL_B])
        if sun[k]:
            exp = np.concatenate([exp, dss_jacobian(q[k], Sv[k], cal[k, CAL_MS], T0)[None]])
        np.testing.assert_allclose(Hk, exp, rtol=1e-14)
        assert list(sk) == [0] * nt + [1] * ns
        np.testing.assert_allclose(Rk, [1e4] * nt + [4.0] * ns)


# ----------------------------------------------------------------------------- lower bound


def _batch_covariances(phi, qt, qd, H, st, r, P0, last: int | None = None) -> np.ndarray:
    """Independent oracle: invert the stacked information matrix of ``x_0 .. x_last``.

    ``J = prior(x_0) + sum_k [-Phi_k, I]^T Q_k^-1 [-Phi_k, I] + sum_i h_i^T h_i / r_i`` over
    the measurement rows of steps ``<= last``; returns the attitude blocks of ``J^-1``.
    """
    S, _, n = phi.shape
    last = S - 1 if last is None else last
    C = np.linalg.inv(_batch_information(phi, qt, qd, H, st, r, P0, last))
    return np.array([C[k * n : k * n + 3, k * n : k * n + 3] for k in range(last + 1)])


def _batch_information(phi, qt, qd, H, st, r, P0, last: int) -> np.ndarray:
    """The stacked information matrix ``J`` of ``x_0 .. x_last`` (see above)."""
    S, _, n = phi.shape
    N = last + 1
    Phi, Q = assemble(phi, qt, qd) if n == 29 else _assemble_any(phi, qt, qd)
    J = np.zeros((N * n, N * n))
    J[:n, :n] += np.linalg.inv(P0)
    for k in range(N - 1):
        M = np.hstack([-Phi[k], np.eye(n)])
        J[k * n : (k + 2) * n, k * n : (k + 2) * n] += M.T @ np.linalg.solve(Q[k], M)
    for h, k, rr in zip(H, st, r):
        if k <= last:
            J[k * n : (k + 1) * n, k * n : (k + 1) * n] += np.outer(h, h) / rr
    return J


def _assemble_any(phi, qt, qd):
    S, _, n = phi.shape
    Phi = np.broadcast_to(np.eye(n), (S, n, n)).copy()
    Phi[:, :3] = phi
    Q = np.zeros((S, n, n))
    Q[:, :3] = qt
    Q[:, 3:, :3] = np.swapaxes(qt[:, :, 3:], 1, 2)
    Q[:, np.arange(3, n), np.arange(3, n)] = qd
    return Phi, Q


def _mixed_units_system(rng: np.random.Generator, S: int, n: int) -> tuple:
    """A random system whose states have very different scales (like rad and nT): the
    system of ``_random_system`` / ``_random_rows`` in units ``x = diag(s) x'``
    (``Phi = S Phi' S^-1``, ``Q = S Q' S``, ``H = H' S^-1``) and a dense prior."""
    phi, qt, qd = _random_system(rng, S, n)
    H, st, r = _random_rows(rng, S, n)
    s = 10.0 ** rng.uniform(-2, 2, n)
    L = rng.normal(size=(n, n))
    P0 = (L @ L.T / n + 0.3 * np.eye(n)) * np.outer(s, s)
    phi = phi * s[None, :3, None] / s[None, None, :]
    qt = qt * s[None, :3, None] * s[None, None, :]
    qd = qd * s[None, 3:] ** 2
    return phi, qt, qd, H / s[None, :], st, r, P0


@pytest.mark.parametrize("every", [None, 1, 7, 1000])
def test_lower_bound_equals_batch_least_squares(every: int | None) -> None:
    S = 24
    phi, qt, qd, H, st, r, P0 = _mixed_units_system(np.random.default_rng(5), S, 29)
    lb = information_lower_bound(phi, qt, qd, H, st, r, P0, checkpoint_every=every)
    ref = _batch_covariances(phi, qt, qd, H, st, r, P0)
    scale = np.abs(ref).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(lb.P_att_smoothed / scale, ref / scale, atol=1e-9)
    # filter bound = marginal of x_k given the rows up to step k
    for k in (0, 5, 13, S - 1):
        fk = _batch_covariances(phi, qt, qd, H, st, r, P0, last=k)[k]
        np.testing.assert_allclose(lb.P_att_filtered[k], fk, rtol=1e-8, atol=1e-10 * scale[k, 0, 0])
    np.testing.assert_allclose(lb.P_att_smoothed[-1], lb.P_att_filtered[-1], rtol=1e-9)
    assert np.all(lb.sigma_smoothed <= lb.sigma_filtered * (1 + 1e-9))
    np.testing.assert_allclose(
        lb.sigma_total_smoothed**2, np.trace(ref, axis1=1, axis2=2), rtol=1e-8
    )


def test_forward_covariance_end_is_the_last_states_batch_marginal() -> None:
    """The whole ``P+`` at the last step = the marginal of ``x_{S-1}`` given all rows (batch
    least squares), in mixed units; the lower bound's ``P_filtered_end`` is the same matrix."""
    S, n = 20, 29
    phi, qt, qd, H, st, r, P0 = _mixed_units_system(np.random.default_rng(8), S, n)
    P_end = forward_covariance_end(phi, qt, qd, H, st, r, P0)
    C = np.linalg.inv(_batch_information(phi, qt, qd, H, st, r, P0, S - 1))
    ref = C[(S - 1) * n :, (S - 1) * n :]
    # compare as correlations and relative standard deviations (states span 1e-2 .. 1e2)
    d = np.sqrt(np.diag(ref))
    np.testing.assert_allclose(np.sqrt(np.diag(P_end)) / d, 1.0, rtol=1e-8)
    np.testing.assert_allclose(P_end / np.outer(d, d), ref / np.outer(d, d), atol=1e-9)
    lb = information_lower_bound(phi, qt, qd, H, st, r, P0)
    np.testing.assert_allclose(lb.P_filtered_end, P_end, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(P_end[:3, :3], lb.P_att_filtered[-1], rtol=1e-12)
    # the rows matter: without the last step's rows the covariance is larger
    keep = st < S - 1
    P_less = forward_covariance_end(phi, qt, qd, H[keep], st[keep], r[keep], P0)
    assert np.trace(P_less / np.outer(d, d)) > np.trace(P_end / np.outer(d, d))


def test_lower_bound_without_process_noise_matches_gramian() -> None:
    """With ``Q = 0``: ``P_{0|N} = (P0^-1 + W_info)^-1`` (the information-form Gramian)."""
    rng = np.random.default_rng(6)
    S, n = 60, 10
    phi, qt, qd = _random_system(rng, S, n, q_scale=0.0)
    H, st, r = _random_rows(rng, S, n, max_per_step=1)
    P0 = np.diag(rng.uniform(0.5, 4.0, n))
    lb = information_lower_bound(phi, qt, qd, H, st, r, P0)
    g = observability_gramian(phi, H, st, r, P0)
    assert g.information is not None
    P_0N = np.linalg.inv(np.linalg.inv(P0) + g.information.matrix)
    np.testing.assert_allclose(lb.P_att_smoothed[0], P_0N[:3, :3], rtol=1e-9)


def test_lower_bound_inactive_states_equal_reduced_system() -> None:
    """States with zero prior and zero process noise are known: same as removing them."""
    rng = np.random.default_rng(7)
    S, n, drop = 30, 12, [8, 10]
    phi, qt, qd = _random_system(rng, S, n)
    H, st, r = _random_rows(rng, S, n)
    keep = np.setdiff1d(np.arange(n), drop)
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    P0z = P0.copy()
    P0z[drop, drop] = 0.0
    qt_z, qd_z = qt.copy(), qd.copy()
    qt_z[:, :, drop] = 0.0
    qd_z[:, np.array(drop) - 3] = 0.0
    lb = information_lower_bound(phi, qt_z, qd_z, H, st, r, P0z)
    red = information_lower_bound(
        phi[:, :, keep],
        qt[:, :, keep],
        qd[:, keep[3:] - 3],
        H[:, keep],
        st,
        r,
        P0[np.ix_(keep, keep)],
    )
    np.testing.assert_allclose(lb.P_att_smoothed, red.P_att_smoothed, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(lb.P_att_filtered, red.P_att_filtered, rtol=1e-9, atol=1e-14)


def test_lower_bound_speed_60000_steps() -> None:
    S = 60000
    w, q = _rich_trajectory(S)
    qc = np.r_[
        np.full(3, (1.4 * DEG) ** 2),
        np.full(3, 1e-12),
        np.full(15, 1e-14),
        np.full(3, 25.0),
        np.full(5, 1e-14),
    ]
    phi, qt, qd = discretize(w, w, 0.005, qc)
    s_body = np.einsum("kij,j->ki", attitude_matrix(q), S_ECI)
    has_sun = (s_body[:, 2] > 0.3) & (np.arange(S) % 50 == 0)
    rows = measurement_rows(q, paper_truth_calibration(), B_ECI, S_ECI, has_sun)
    information_lower_bound(
        phi[:50], qt[:50], qd[:50], rows.H[:10], rows.step[:10] * 0, rows.R_diag[:10], P0_29
    )  # compile / load the kernels
    t0 = time.perf_counter()
    lb = information_lower_bound(phi, qt, qd, rows.H, rows.step, rows.R_diag, P0_29)
    dt = time.perf_counter() - t0
    sig = lb.sigma_total_smoothed / DEG
    print(
        f"\nlower bound, {S} steps, {rows.H.shape[0]} rows: {dt:.2f} s; smoothed total sigma "
        f"median {np.median(sig):.3f} deg, filter {np.median(lb.sigma_total_filtered) / DEG:.3f}"
    )
    assert np.all(np.isfinite(lb.P_att_smoothed))
    assert np.all(lb.sigma_total_smoothed <= lb.sigma_total_filtered * (1 + 1e-6))
    assert sig[0] < 10.0 * np.sqrt(3)  # data improve on the 10 deg prior
