"""The 29-state MEKF: fast kernel vs numpy reference, convergence, stamps, covariance health.

The flights here are generated in the test from the sensors' truth models (an independent,
minimal truth simulation: exact quaternion propagation of a spinning, coning body, gyro /
TAM / DSS models with the MODEL.md section 10 calibration), so the filter is checked against
data it did not produce.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from rocket_ads.attitude import attitude_matrix, error_angle, error_vector, propagate
from rocket_ads.estimation import mekf
from rocket_ads.estimation.coordinates import to_model
from rocket_ads.estimation.discretization import assemble
from rocket_ads.estimation.state import CAL_MG, CAL_MM, CAL_MS, paper_truth_calibration
from rocket_ads.sensors import gyro as gyro_model
from rocket_ads.sensors import magnetometer as tam_model
from rocket_ads.sensors import sun_sensor as dss_model

T0_NS = 1_120_996_800_000_000_000  # 2005-07-10 12:00 UTC
CONFIG = Path(__file__).resolve().parents[2] / "config" / "estimator.yaml"
EXTRA: dict[str, np.ndarray] = {}  # truth details of the last synth_flight()


def synth_flight(
    duration: float = 20.0, rate: float = 100.0, seed: int = 0, spin_hz: float = 2.0
) -> tuple[mekf.FilterInputs, np.ndarray, np.ndarray, np.ndarray]:
    """A spinning, coning flight with gyro, TAM (shared stamps) and one DSS reading per spin.

    Returns:
        ``(inputs, t_ns, q_true, cal_true)``; ``q_true`` at the gyro stamps.
    """
    rng = np.random.default_rng(seed)
    dt_ns = int(round(1e9 / rate))
    dt = dt_ns * 1e-9
    n = int(duration * rate) + 1
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * dt_ns
    ts = np.arange(n) * dt
    spin = 2 * np.pi * spin_hz
    a = np.radians(8.0) * (1.0 + ts / duration)
    lam = 0.95 * spin
    wx = spin * (1.0 - 0.2 * ts / duration)
    w = np.stack([wx, a * np.cos(lam * ts), -a * np.sin(lam * ts)], 1)
    q = np.empty((n, 4))
    q[0] = [0.1, -0.2, 0.05, 1.0]
    q[0] /= np.linalg.norm(q[0])
    for k in range(n - 1):
        q[k + 1] = propagate(q[k], w[k], dt)
    cal = paper_truth_calibration()
    s_v = np.radians([0.3, 0.2, 0.2])
    eta = rng.standard_normal((n, 3)) * s_v / np.sqrt(dt)
    gyro = gyro_model.raw_rate(w, cal[CAL_MG], cal[0:3], eta)
    B_eci = np.array([12000.0, 30000.0, 38000.0]) + np.outer(ts, [5.0, -3.0, 2.0])
    v_tam = rng.standard_normal((n, 3)) * 190.0
    mag = tam_model.tam_predict(q, B_eci, cal[CAL_MM], cal[18:21]) + v_tam
    EXTRA.update(w=w, v_tam=v_tam, B_eci=B_eci, q=q, t_ns=t_ns)
    # sun 55 deg from the spin axis's mean direction
    ax = attitude_matrix(q[0]).T @ np.array([1.0, 0.0, 0.0])  # spin axis in ECI at start
    perp = np.cross(ax, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    S = np.cos(np.radians(55)) * ax + np.sin(np.radians(55)) * perp
    S_eci = np.broadcast_to(S, (n, 3))
    s = dss_model.sun_in_sensor(q, S_eci, cal[CAL_MS][:3], None, exact=True)
    sy = s[:, 1]
    cross = np.flatnonzero((np.sign(sy[:-1]) != np.sign(sy[1:])) & (s[:-1, 2] > 0))
    idx = np.where(np.abs(sy[cross]) <= np.abs(sy[cross + 1]), cross, cross + 1)
    xc = dss_model.centroid_from_sensor(s[idx], cal[25], cal[24])
    xc = xc + rng.standard_normal(idx.size) * 1.5
    keep = np.abs(xc) < dss_model.HALF_ARRAY_PX
    idx, xc = idx[keep], xc[keep]
    inputs = mekf.FilterInputs(
        gyro_t_ns=t_ns,
        gyro=gyro,
        mag_t_ns=t_ns.copy(),
        mag=mag,
        B_eci=B_eci,
        sun_t_ns=t_ns[idx],
        sun=xc,
        S_eci=np.array(S_eci[idx]),
    )
    return inputs, t_ns, q, cal


def _config(**kw: object) -> mekf.FilterConfig:
    # the synthetic flights have no reference-field error: the true TAM noise is the right R
    base: dict[str, object] = {
        "s_v": np.radians([0.3, 0.2, 0.2]), "s_tam": 190.0, "reinit_check_s": 0.0,
    }  # fmt: skip
    base.update(kw)
    return mekf.FilterConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def flight() -> tuple[mekf.FilterInputs, np.ndarray, np.ndarray, np.ndarray]:
    return synth_flight()


@pytest.fixture(scope="module")
def result(flight: tuple) -> mekf.FilterResult:
    return mekf.run_filter(flight[0], _config())


def _truth_at(t_ns: np.ndarray, q: np.ndarray, res: mekf.FilterResult) -> tuple:
    idx = np.searchsorted(t_ns, res.t_ns)
    ok = (idx < t_ns.size) & (t_ns[np.minimum(idx, t_ns.size - 1)] == res.t_ns)
    return idx[ok], ok


def test_converges_and_calibrates(flight: tuple, result: mekf.FilterResult) -> None:
    inputs, t_ns, q, cal = flight
    res = result
    assert res.init_t_ns == int(inputs.sun_t_ns.min())
    idx, ok = _truth_at(t_ns, q, res)
    err = np.degrees(error_angle(q[idx], res.q_plus[ok]))
    ts = (res.t_ns[ok] - res.t_ns[0]) * 1e-9
    late = err[ts > 10.0].mean()
    assert late < 0.5, late
    assert late < 0.5 * max(err[0], 1.0)
    # consistency: the attitude error is inside 3 sigma almost always after convergence
    ev = error_vector(q[idx], res.q_plus[ok])
    sig = res.sigma_plus[ok, 0:3]
    frac = np.mean(np.all(np.abs(ev[ts > 5.0]) < 3.5 * sig[ts > 5.0], axis=1))
    assert frac > 0.95, frac
    # calibration moves toward the truth: overall, and for every parameter the flight observes
    # well (final sigma below 30 % of the prior) the error at least halves
    # (in MODEL.md's coordinates: the filter holds the TAM bias as c = Sm b)
    cal_m, P_m = to_model(res.cal_plus[[0, -1]], res.P_plus[[0, -1]])
    sig_m = np.sqrt(np.diagonal(P_m, axis1=1, axis2=2))[:, 3:]
    sig0 = sig_m[0]
    cal_err0 = np.abs(to_model(res.cal_minus[0])[0] - cal)
    cal_err1 = np.abs(cal_m[1] - cal)
    assert np.sum((cal_err1 / sig0) ** 2) < 0.3 * np.sum((cal_err0 / sig0) ** 2)
    well = sig_m[1] < 0.3 * sig0
    assert well.sum() >= 8
    assert np.all(cal_err1[well] < 0.5 * cal_err0[well]), np.flatnonzero(well)
    # and the final calibration errors are mostly within 3 sigma
    ratio = cal_err1 / sig_m[1]
    assert np.sum(ratio < 3.0) >= 22, ratio
    # NIS near its expectation (3 for the TAM, 1 for the DSS)
    assert 2.0 < np.nanmean(res.tam_nis[res.tam_used]) < 4.5
    assert 0.3 < np.nanmean(res.dss_nis[res.dss_used]) < 3.0


def test_covariance_symmetric_positive_definite(result: mekf.FilterResult) -> None:
    P = result.P_plus
    assert np.all(np.isfinite(P))
    asym = np.abs(P - np.swapaxes(P, 1, 2)).max(axis=(1, 2)) / np.abs(P).max(axis=(1, 2))
    assert asym.max() < 1e-12
    for k in np.linspace(0, P.shape[0] - 1, 40).astype(int):
        d = np.sqrt(np.diag(P[k]))
        ev = np.linalg.eigvalsh(P[k] / np.outer(d, d))
        assert ev.min() > 0.0, (k, ev.min())


def test_prior_quaternion_is_exact_propagation(result: mekf.FilterResult) -> None:
    """q-_{k+1} = exp(1/2 Omega(w_hat+_k) dT) q+_k (attitude.propagate as the oracle)."""
    res = result
    k = np.arange(res.t_ns.size - 1)
    dt = np.diff(res.t_ns) * 1e-9
    qp = propagate(res.q_plus[k], res.w_hat[k], dt)
    np.testing.assert_allclose(qp, res.q_minus[k + 1], atol=1e-12)


def test_prior_rebuilt_from_structured_parts(flight: tuple) -> None:
    inputs = flight[0]
    # drop the TAM on most samples so steps without a measurement exist
    keep = np.arange(inputs.mag_t_ns.size) % 5 == 0
    thin = replace(inputs, mag_t_ns=inputs.mag_t_ns[keep], mag=inputs.mag[keep],
                   B_eci=inputs.B_eci[keep])  # fmt: skip
    res = mekf.run_filter(thin, _config())
    none = np.flatnonzero(res.step_dof[1:] == 0) + 1
    assert none.size > 100
    for k1 in none[:: max(1, none.size // 50)]:
        k = k1 - 1
        Phi, Q = assemble(res.phi_top[k], res.q_top[k], res.q_diag[k])
        Pm = Phi @ res.P_plus[k] @ Phi.T + Q
        np.testing.assert_allclose(res.P_plus[k1], Pm, rtol=1e-9, atol=1e-12 * np.abs(Pm).max())
        assert np.all(res.dx_plus[k1] == 0.0)


def _short(flight: tuple, seconds: float) -> mekf.FilterInputs:
    inputs = flight[0]
    t_end = int(inputs.sun_t_ns.min()) + int(seconds * 1e9)
    g = inputs.gyro_t_ns <= t_end
    return replace(
        inputs, gyro_t_ns=inputs.gyro_t_ns[g], gyro=inputs.gyro[g],
        mag_t_ns=inputs.mag_t_ns[g], mag=inputs.mag[g], B_eci=inputs.B_eci[g],
    )  # fmt: skip


def test_fast_kernel_equals_numpy_reference(flight: tuple) -> None:
    inputs = _short(flight, 4.0)
    # a TAM reading between gyro samples and one with no gyro sample at its stamp
    mt = inputs.mag_t_ns.copy()
    mt[150] += 3_000_000
    mt[200] += 7_000_000
    inputs = replace(inputs, mag_t_ns=mt)
    cases = (("raw", 0.0, 30.0, 0.0), ("neighbors", 0.0, 30.0, 0.0), ("raw", 1.0, 30.0, 0.0),
             ("raw", 1.0, 4.0, 0.5))  # fmt: skip
    for mode, plane, tam_gate, dss_gate in cases:
        cfg = _config(gyro_regressor=mode, tam_gate=tam_gate, dss_plane_window=plane,
                      dss_gate=dss_gate)  # fmt: skip
        fast = mekf.run_filter(inputs, cfg)
        ref = mekf.run_filter(inputs, cfg, reference=True)
        assert fast.t_ns.size == ref.t_ns.size > 400
        assert np.count_nonzero(fast.dss_used) >= 6
        if dss_gate > 0.0:
            # the tight gates reject readings of both sensors (the rejected-reading path)
            finite_dss = np.isfinite(fast.dss_nis)
            assert np.count_nonzero(~fast.tam_used) >= 5
            assert np.count_nonzero(~fast.dss_used & finite_dss) >= 2
        for name in ("q_minus", "q_plus", "w_hat"):
            np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=0, atol=1e-10)
        for name in ("cal_plus", "dx_plus", "phi_top", "q_top", "q_diag", "P_plus", "sens_plus",
                     "tam_nu", "tam_S", "dss_nu", "dss_S"):  # fmt: skip
            a, b = getattr(fast, name), getattr(ref, name)
            scale = np.abs(b).max(axis=0) + 1e-300
            assert np.nanmax(np.abs(a - b) / scale) < 1e-10, name
        np.testing.assert_array_equal(fast.gyro_index, ref.gyro_index)
        np.testing.assert_array_equal(fast.tam_used, ref.tam_used)
        if plane > 0.0:  # the plane rows are used (not a no-op)
            off = mekf.run_filter(inputs, cfg.with_changes(dss_plane_window=0.0))
            assert not np.allclose(off.P_plus[-1], fast.P_plus[-1], rtol=1e-3, atol=0)


def test_linearisation_rows(flight: tuple) -> None:
    """Rows at a given calibration (``Linearisation``): at the run's own a-priori calibration
    they are the plain run's; elsewhere the kernel equals the numpy reference and differs."""
    inputs = _short(flight, 4.0)
    cfg = _config(dss_plane_window=1.0)
    plain = mekf.run_filter(inputs, cfg)
    own = mekf.Linearisation(plain.t_ns, plain.cal_minus)
    same = mekf.run_filter(inputs, cfg, linearisation=own)
    for name in ("q_plus", "cal_plus", "P_plus", "tam_nu", "dss_nu"):
        np.testing.assert_allclose(
            getattr(same, name), getattr(plain, name), rtol=1e-12, atol=0, err_msg=name
        )
    # another point: 1 % of the final calibration off (rows only; predictions unchanged)
    other = mekf.Linearisation(plain.t_ns[:1], plain.cal_plus[-1:] * 1.01 + 1e-3)
    fast = mekf.run_filter(inputs, cfg, linearisation=other)
    ref = mekf.run_filter(inputs, cfg, reference=True, linearisation=other)
    for name in ("q_plus", "cal_plus", "P_plus", "tam_nu", "dss_nu", "tam_S"):
        a, b = getattr(fast, name), getattr(ref, name)
        scale = np.abs(b).max(axis=0) + 1e-300
        assert np.nanmax(np.abs(a - b) / scale) < 1e-10, name
    assert not np.allclose(fast.P_plus[-1], plain.P_plus[-1], rtol=1e-6, atol=0)
    # the innovation of the first TAM reading uses the estimate (identical a-priori state)
    np.testing.assert_allclose(fast.tam_nu[0], plain.tam_nu[0], rtol=1e-12)
    # DSS predictions are affine in m_s about the linearisation point: at a sun reading
    # whose step has no TAM update before it, nu = x~ - h(q-, ms_L) - H_ms (ms- - ms_L)
    ca = mekf.kernel_constants(cfg, 0.005)
    assert ca["de_off"] == 0.0
    keep = ~np.isin(inputs.mag_t_ns, inputs.sun_t_ns)  # no TAM reading at the sun stamps
    inputs = replace(inputs, mag_t_ns=inputs.mag_t_ns[keep], mag=inputs.mag[keep],
                     B_eci=inputs.B_eci[keep])  # fmt: skip
    fast = mekf.run_filter(inputs, cfg, linearisation=other)
    j = next(i for i in range(fast.dss_step.size) if fast.dss_step[i] not in fast.tam_step)
    k = int(fast.dss_step[j])
    q_m, ms_m, ms_l = fast.q_minus[k], fast.cal_minus[k, CAL_MS], other.cal[0, CAL_MS]
    s_eci = inputs.S_eci[np.searchsorted(inputs.sun_t_ns, fast.t_ns[k])]
    H_ms = dss_model.dss_jacobian(q_m, s_eci, ms_l, cfg.T0)[24:29]
    h_aff = float(dss_model.dss_predict(q_m, s_eci, ms_l, cfg.T0)) + H_ms @ (ms_m - ms_l)
    x_obs = inputs.sun[np.searchsorted(inputs.sun_t_ns, fast.t_ns[k])]
    np.testing.assert_allclose(fast.dss_nu[j], x_obs - h_aff, rtol=1e-9, atol=1e-9)
    h_run = float(dss_model.dss_predict(q_m, s_eci, ms_m, cfg.T0))
    assert abs((x_obs - h_run) - fast.dss_nu[j]) > 1e-6  # not the plain prediction


def test_linearisation_lookup_and_checks() -> None:
    cal = np.arange(3 * 26, dtype=float).reshape(3, 26)
    lin = mekf.Linearisation(np.array([10, 20, 30]), cal)
    got = lin.at(np.array([5, 10, 19, 20, 31]))
    np.testing.assert_array_equal(got, cal[[0, 0, 0, 1, 2]])
    with pytest.raises(ValueError, match="increase"):
        mekf.Linearisation(np.array([20, 10, 30]), cal)
    with pytest.raises(ValueError, match=r"\(L, 26\)"):
        mekf.Linearisation(np.array([10, 20]), cal)
    with pytest.raises(ValueError, match="finite"):
        mekf.Linearisation(np.array([10, 20, 30]), np.where(cal == 5.0, np.nan, cal))
    with pytest.raises(ValueError, match="relinearise"):
        mekf.FilterConfig(relinearise="yes")  # type: ignore[arg-type]


def test_measurement_between_gyro_samples(flight: tuple) -> None:
    inputs = _short(flight, 6.0)
    base = mekf.run_filter(inputs, _config())
    # a TAM reading at a gyro stamp in A; in B the same reading (same noise) is taken 4 ms
    # later, between gyro samples, from the truth propagated over those 4 ms
    j = 300
    mt = inputs.mag_t_ns.copy()
    mt[j] += 4_000_000
    assert EXTRA["t_ns"][j] == inputs.mag_t_ns[j]
    q_later = propagate(EXTRA["q"][j], EXTRA["w"][j], 0.004)
    cal = paper_truth_calibration()
    mag = inputs.mag.copy()
    mag[j] = tam_model.tam_predict(q_later, EXTRA["B_eci"][j], cal[CAL_MM], cal[18:21])
    mag[j] += EXTRA["v_tam"][j]
    moved = mekf.run_filter(replace(inputs, mag_t_ns=mt, mag=mag), _config())
    assert moved.t_ns.size == base.t_ns.size + 1
    k = int(np.flatnonzero(moved.t_ns == mt[j])[0])
    assert not moved.is_gyro[k] and moved.is_gyro[k - 1]
    # held rate: the sub-step keeps the previous gyro sample and its a-priori attitude is the
    # exact propagation over the 4 ms with that rate
    assert moved.gyro_index[k] == moved.gyro_index[k - 1]
    np.testing.assert_allclose(
        moved.q_minus[k], propagate(moved.q_plus[k - 1], moved.w_hat[k - 1], 0.004), atol=1e-13
    )
    assert moved.step_dof[k] == 3 and moved.step_dof[k - 1] == 0
    # before the reading both runs are identical; after it they differ, but only slightly
    kb = int(np.flatnonzero(base.t_ns == inputs.mag_t_ns[j])[0])
    np.testing.assert_array_equal(base.q_plus[:kb], moved.q_plus[:kb])
    g_after = np.flatnonzero(moved.t_ns > mt[j])[:50]
    b_after = g_after - 1
    d = np.degrees(error_angle(base.q_plus[b_after], moved.q_plus[g_after]))
    assert d.max() > 1e-6
    assert d.max() < 0.01
    # whereas stamping the later reading at the gyro sample (ignoring the 4 ms of spin, 2.9 deg)
    # visibly pulls the attitude
    wrong = mekf.run_filter(replace(inputs, mag=mag), _config())
    d_wrong = np.degrees(error_angle(base.q_plus[b_after], wrong.q_plus[b_after]))
    assert d_wrong.max() > 10 * d.max()


def test_out_of_order_arrival_gives_identical_results(flight: tuple) -> None:
    inputs = _short(flight, 5.0)
    rng = np.random.default_rng(3)
    pg = rng.permutation(inputs.gyro_t_ns.size)
    pm = rng.permutation(inputs.mag_t_ns.size)
    ps = rng.permutation(inputs.sun_t_ns.size)
    shuffled = mekf.FilterInputs(
        gyro_t_ns=inputs.gyro_t_ns[pg], gyro=inputs.gyro[pg],
        mag_t_ns=inputs.mag_t_ns[pm], mag=inputs.mag[pm], B_eci=inputs.B_eci[pm],
        sun_t_ns=inputs.sun_t_ns[ps], sun=inputs.sun[ps], S_eci=inputs.S_eci[ps],
    )  # fmt: skip
    a = mekf.run_filter(inputs, _config())
    b = mekf.run_filter(shuffled, _config())
    for name in ("t_ns", "q_plus", "cal_plus", "P_plus", "dx_plus", "tam_nis", "dss_nis"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # gyro_index refers to the caller's arrays
    np.testing.assert_array_equal(inputs.gyro_t_ns[a.gyro_index], shuffled.gyro_t_ns[b.gyro_index])


def test_six_state_is_a_configuration(flight: tuple) -> None:
    inputs = _short(flight, 6.0)
    cfg = mekf.FilterConfig.six_state(s_v=np.radians([0.3, 0.2, 0.2]), reinit_check_s=0.0)
    cfg = cfg.with_changes(s_tam=190.0)
    assert cfg.active[:6].all() and not cfg.active[6:].any()
    res = mekf.run_filter(inputs, cfg)
    assert np.all(res.cal_plus[:, 3:] == 0.0)
    assert np.all(res.P_plus[:, 6:, :] == 0.0) and np.all(res.P_plus[:, :, 6:] == 0.0)
    assert np.all(res.dx_plus[:, 6:] == 0.0)
    assert np.any(res.cal_plus[-1, 0:3] != 0.0)


def test_params_file_and_from_params() -> None:
    doc = yaml.safe_load(CONFIG.read_text())
    cfg = mekf.FilterConfig.from_params(doc)
    assert cfg.s_tam == doc["estimator"]["ros__parameters"]["s_tam"]
    np.testing.assert_allclose(cfg.s_v, np.radians([1.4, 0.3, 0.3]))
    np.testing.assert_allclose(cfg.T0, np.eye(3))
    assert cfg.active.all()
    six = mekf.FilterConfig.from_params({"mode": "six_state", "s_b": 2.0})
    assert six.active.sum() == 6 and np.all(six.s_b == 2.0)
    with pytest.raises(ValueError, match="unknown estimator parameter"):
        mekf.FilterConfig.from_params({"s_tamm": 1.0})
    with pytest.raises(ValueError):
        mekf.FilterConfig(s_v=[1.0, 2.0])
    # the mounting from Euler angles (SciPy convention of the scenario files)
    cfg2 = mekf.FilterConfig.from_params({"T0_euler_deg": [0.0, 0.0, 90.0]})
    np.testing.assert_allclose(cfg2.T0 @ np.array([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0], atol=1e-12)


def test_start_skips_invalid_sun_and_reinit_mechanism(flight: tuple) -> None:
    inputs = _short(flight, 12.0)
    ok = np.ones(inputs.sun_t_ns.size, bool)
    ok[0] = False
    res = mekf.run_filter(replace(inputs, sun_ok=ok), _config())
    assert res.init_t_ns == int(inputs.sun_t_ns[1])
    # a threshold no NIS window can meet forces a re-initialisation after every window
    cfg = _config(reinit_check_s=10.0, reinit_window=3, reinit_threshold=1e-9, max_reinit=2)
    forced = mekf.run_filter(inputs, cfg)
    assert forced.n_reinit == 2
    assert [a.outcome for a in forced.attempts] == ["bad start", "bad start", "accepted"]
    assert forced.init_t_ns > int(inputs.sun_t_ns[5])
    assert forced.t_ns[0] == forced.init_t_ns and forced.dss_t_ns[0] == forced.init_t_ns
    # a good start with the default chi-square test is accepted
    good = mekf.run_filter(inputs, _config(reinit_check_s=10.0, reinit_window=5))
    assert good.n_reinit == 0


def test_memory_per_step(result: mekf.FilterResult) -> None:
    per_step = result.nbytes / result.t_ns.size
    assert result.P_plus[0].nbytes == 6728
    assert 8500 < per_step < 12000
    assert mekf.BYTES_PER_STEP == pytest.approx(9809, abs=200)


def test_explicit_gyro_regressor_is_the_configured_one(flight: tuple) -> None:
    """``run_filter(gyro_reg=...)`` puts the given rates in ``Gamma_g``: passing the
    ``"previous"`` mode's regressors reproduces that mode bit for bit (and differs from raw);
    the raw reading itself reproduces the default; bad shapes and values are refused."""
    inputs = flight[0]
    prev = mekf.gyro_regressor(inputs.gyro, "previous")
    ref = mekf.run_filter(inputs, _config(gyro_regressor="previous"))
    got = mekf.run_filter(inputs, _config(), gyro_reg=prev)
    raw = mekf.run_filter(inputs, _config(), gyro_reg=inputs.gyro)
    default = mekf.run_filter(inputs, _config())
    for name in ("q_plus", "cal_plus", "P_plus", "phi_top"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
        assert np.array_equal(getattr(raw, name), getattr(default, name)), name
    assert not np.array_equal(got.phi_top, default.phi_top)
    with pytest.raises(ValueError, match="gyro_reg"):
        mekf.run_filter(inputs, _config(), gyro_reg=inputs.gyro[1:])
    bad = inputs.gyro.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="gyro_reg"):
        mekf.run_filter(inputs, _config(), gyro_reg=bad)


def test_gyro_sample_configuration_is_checked() -> None:
    with pytest.raises(ValueError, match="gyro_sample must be one of"):
        mekf.FilterConfig(gyro_sample="midpoint")
    with pytest.raises(ValueError, match="needs gyro_regressor"):
        mekf.FilterConfig(gyro_sample="instantaneous", gyro_regressor="neighbors")
    with pytest.raises(ValueError, match="gyro_sample_max_dt_s"):
        mekf.FilterConfig(gyro_sample_max_dt_s=0.0)


@pytest.mark.parametrize(
    ("substeps", "sampling", "right"),
    [(1, "instantaneous", "hold"), (20, "instantaneous", "instantaneous"), (20, "mean", "mean")],
)
def test_gyro_sample_must_match_what_the_readings_are(
    substeps: int, sampling: str, right: str
) -> None:
    """A CAPER-like spinner (1 rev/s at 20 Hz, 18 deg per sample), 80 s.  With the truth held
    over each interval (substeps 1, the paper) ``hold`` is the right model; with a truth close
    to continuous motion (20 sub-steps) ``instantaneous`` is when the gyro reads the rate at
    its stamps, ``mean`` when it reads the mean over the interval before them; each wrong
    model costs degrees (the roll lag of half or a whole sample)."""
    from rocket_ads.analysis.montecarlo import truth_at_steps
    from rocket_ads.simulation import load_scenario, simulate

    over = {"duration_s": 80.0, "truth.substeps": substeps, "gyro.sampling": sampling}
    fl = simulate(load_scenario("caper", over), seed=4)
    inp = mekf.prepare_inputs(fl)
    err = {}
    for mode in ("hold", "instantaneous", "mean"):
        cfg = mekf.FilterConfig(s_v=np.radians(0.2), gyro_sample=mode, reinit_check_s=0.0)
        res = mekf.run_filter(inp, cfg)
        rows = np.flatnonzero(res.is_gyro)
        late = rows[res.t_ns[rows] >= res.t_ns[0] + 30 * 10**9]
        q_true, _, _ = truth_at_steps(fl, res.t_ns[late])
        err[mode] = float(np.degrees(error_angle(q_true, res.q_plus[late])).mean())
    assert err[right] < 1.0, err
    assert all(e > 3.0 * err[right] for m, e in err.items() if m != right), err


def test_reacquisition_fix_takes_the_filters_calibration(flight: tuple) -> None:
    """mekf.fix_attitude: the initializer's attitude from a re-acquisition's readings with the
    calibration applied (TAM ``Sm^-1 (B~ - c)``, the calibrated rate, the DSS bias, scale and
    mounting) -- with the true one, an order of magnitude closer to the truth than with the
    calibration errors zero (MODEL.md 8, what reacquire_at decides with); a zero calibration
    gives reacquire_at's attitude to the bit."""
    from rocket_ads.estimation.coordinates import to_internal

    inp, t, q, cal = flight
    cfg = _config()
    cal_int, _ = to_internal(cal)
    raw, fixed = [], []
    for j in range(5, inp.sun_t_ns.size, 3):
        ts = int(inp.sun_t_ns[j])
        g = int(np.searchsorted(inp.gyro_t_ns, ts, side="right")) - 1
        q_r, _, _, fix = mekf.reacquire_at(
            ts, float(inp.sun[j]), inp.S_eci[j], inp.mag_t_ns, inp.mag, inp.B_eci,
            inp.gyro[g], cfg, 0.01, ts - 50_000_000,
        )  # fmt: skip
        assert fix.t_s == ts and fix.t_mag <= ts
        q_0, _, _ = mekf.fix_attitude(fix, np.zeros(mekf.N_CAL), cfg, 0.01)
        assert np.array_equal(q_0, q_r)
        q_c, _, _ = mekf.fix_attitude(fix, cal_int, cfg, 0.01)
        k = int(np.searchsorted(t, ts))
        raw.append(float(np.degrees(error_angle(q[k], q_r))))
        fixed.append(float(np.degrees(error_angle(q[k], q_c))))
    assert len(raw) >= 8
    assert np.mean(raw) > 1.5  # several degrees (the calibration errors)
    assert np.mean(fixed) < 0.2 * np.mean(raw) and max(fixed) < 1.0


def test_back_variance_is_the_filters_noise_over_the_turn() -> None:
    """mekf.back_variance: the gyro's white noise over each reading's interval (s_v^2 H, held
    over a longer one s_v^2 H^2 / dT as hold_noise_scale), and over a bridged hole its error
    min(D (H - dT)^2, HOLE_VAR_CAP); the largest axis."""
    dT = 5_000_000
    t = np.arange(0, 200, dtype=np.int64) * dT
    t[101:] += 3 * dT  # a 4 dT interval after reading 100
    qc3 = np.array([1e-4, 2e-4, 3e-4])
    hv = np.zeros((t.size, 3))
    none = np.zeros((0, 3))
    t_b, t_s = int(t[10]), int(t[50]) + dT // 2  # (a part of the last interval)
    v = mekf.back_variance(t, none, t_b, t_s, qc3, float(dT))
    assert v == pytest.approx(3e-4 * (t_s - t_b) * 1e-9, rel=1e-12)
    t_b, t_s = int(t[90]), int(t[110])
    H = 4 * dT * 1e-9
    white = 3e-4 * (19 * dT * 1e-9 + H * 4)
    assert mekf.back_variance(t, none, t_b, t_s, qc3, float(dT)) == pytest.approx(white, rel=1e-12)
    assert mekf.back_variance(t, none, t_b, t_s, qc3, 0.0) == pytest.approx(
        3e-4 * (t_s - t_b) * 1e-9, rel=1e-12
    )
    hv[100] = [1e-3, 5e4, 1e-3]  # the bridged hole's D: its y axis capped
    v = mekf.back_variance(t, hv, t_b, t_s, qc3, float(dT))
    dv = np.minimum(hv[100] * (H - dT * 1e-9) ** 2, gyro_model.HOLE_VAR_CAP)
    assert dv[1] == gyro_model.HOLE_VAR_CAP
    assert v == pytest.approx(float(np.max(qc3 * (19 * dT * 1e-9 + H * 4) + dv)), rel=1e-12)
    assert mekf.back_variance(t, hv, t_b, t_b, qc3, float(dT)) == 0.0


def test_field_sensitivity_against_reruns(flight: tuple) -> None:
    """``sens_plus``, the error's sensitivity to a constant ECI offset of the reference field,
    against central differences of whole reruns with ``B_eci`` moved +-15 nT on each axis:
    the filter's and, through ``rts_smooth``, the smoother's (attitude and calibration).
    Kernel and numpy reference agree on it in ``test_fast_kernel_equals_numpy_reference``."""
    from rocket_ads.estimation.smoother import rts_smooth

    inputs = flight[0]
    cfg = _config()
    res = mekf.run_filter(inputs, cfg)
    sm = rts_smooth(res)
    assert sm.sens is not None
    k = res.t_ns >= res.t_ns[0] + 5_000_000_000  # after the start's transient
    d = 15.0
    for axis in range(3):
        off = np.zeros(3)
        off[axis] = d
        runs = [
            mekf.run_filter(replace(inputs, B_eci=inputs.B_eci + s * off), cfg) for s in (1, -1)
        ]
        assert all(np.array_equal(r.t_ns, res.t_ns) for r in runs)
        sms = [rts_smooth(r) for r in runs]
        # error = truth - estimate and the field's error c = truth's field - reference = -offset,
        # so the error moves by -D offset and the estimate by +D offset
        for q_p, q_m, cal_p, cal_m, D in (
            (runs[0].q_plus, runs[1].q_plus, runs[0].cal_plus, runs[1].cal_plus, res.sens_plus),
            (sms[0].q, sms[1].q, sms[0].cal, sms[1].cal, sm.sens),
        ):
            num = error_vector(q_p, q_m)[k] / (2 * d)
            pred = D[k, 0:3, axis]
            assert np.sqrt(np.mean(num**2)) > 1e-6  # rad per nT: a real effect
            rel = np.sqrt(np.mean((num - pred) ** 2) / np.mean(num**2))
            # linearised: the gain's own dependence on the offset (times the innovations) is
            # left out; measured 3-14 % rms on the attitude, 1-3.5 % on the calibration
            assert rel < 0.25, (axis, rel)
            dcal = (cal_p - cal_m)[k] / (2 * d)
            np.testing.assert_allclose(dcal, D[k, 3:, axis], rtol=0,
                                       atol=0.08 * np.abs(dcal).max())  # fmt: skip
