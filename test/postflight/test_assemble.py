"""Tests of ``build_solution``: a simulated flight through the MEKF and the RTS smoother.

The flight is a 150 s CAPER-like flight with the truth-only field error switched off, and the
filter is given the truth model's noise levels (``s_tam = 190`` nT, the scenario's gyro noise),
so the filter's model matches the simulation and its 3-sigma bounds must hold.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocket_ads.attitude import error_vector
from rocket_ads.estimation import mekf
from rocket_ads.estimation.coordinates import to_model
from rocket_ads.estimation.smoother import rts_smooth
from rocket_ads.estimation.state import N_CAL
from rocket_ads.postflight.assemble import (
    build_solution,
    decimation_indices,
    extract_filter,
    gyro_noise_variance,
    positions_eci,
    rate_sigma,
)
from rocket_ads.sensors.gyro import corrected_rate
from rocket_ads.simulation import load_scenario, simulate

_DEG = np.pi / 180.0


def _matched_run(scenario: str, duration_s: float, seed: int) -> tuple[Any, ...]:
    """A flight without the field error, its filter (the truth's noise) and smoother:
    ``(flight, filter, held gyro, smoother)``."""
    sc = load_scenario(scenario, {"duration_s": duration_s, "field_error.enabled": False})
    fl = simulate(sc, seed=seed)
    cfg = mekf.FilterConfig(s_tam=190.0, s_v=np.asarray(sc.gyro.noise_deg_rt_s) * _DEG)
    filt = mekf.run_filter(mekf.prepare_inputs(fl), cfg)
    gyro = fl.gyro[filt.gyro_index]
    return fl, filt, gyro, rts_smooth(filt, gyro)


@pytest.fixture(scope="module")
def run() -> dict[str, Any]:
    fl, filt, gyro, smooth = _matched_run("caper", 150.0, 1)
    # no field error in this flight: the filter's and smoother's own covariances
    sol = build_solution(
        filt, smooth, gyro=gyro, truth=fl.truth, positions=fl, meta={"source": "test"},
        field_sigma_nT=0.0,
    )  # fmt: skip
    return {"flight": fl, "filt": filt, "smooth": smooth, "gyro": gyro, "sol": sol}


def _angle_deg(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """Total attitude error with SciPy (paper q = ROS x,y,z,w of body in ECI)."""
    r = Rotation.from_quat(q_true) * Rotation.from_quat(q_est).inv()
    return np.degrees(r.magnitude())


def test_shapes_and_gyro_selection(run: dict[str, Any]) -> None:
    filt, sol = run["filt"], run["sol"]
    g = np.flatnonzero(filt.is_gyro)
    n = g.size
    assert sol.n == n
    assert np.array_equal(sol.t_ns, filt.t_ns[g])
    for name, shape in (
        ("q_filt", (n, 4)), ("q_smooth", (n, 4)), ("sigma_filt", (n, 3)),
        ("sigma_smooth", (n, 3)), ("w_filt", (n, 3)), ("w_smooth", (n, 3)),
        ("P_att_filt", (n, 3, 3)), ("P_att_smooth", (n, 3, 3)), ("sigma_w_filt", (n, 3)),
        ("sigma_w_smooth", (n, 3)), ("pos_eci", (n, 3)),
    ):  # fmt: skip
        assert getattr(sol, name).shape == shape, name
    assert sol.cal_smooth.shape == (N_CAL,) and sol.cal_smooth_sigma.shape == (N_CAL,)
    assert sol.cal_constancy is not None and sol.cal_constancy.shape == (N_CAL,)
    assert sol.tam_nu.shape == (filt.tam_t_ns.size, 3)
    assert sol.dss_nu.shape == (filt.dss_t_ns.size,)
    assert np.array_equal(sol.tam_accepted, filt.tam_used)
    assert np.array_equal(sol.dss_accepted, filt.dss_used)


def test_filter_attitude_is_q_plus_at_gyro_steps(run: dict[str, Any]) -> None:
    filt, sol = run["filt"], run["sol"]
    # look the steps up by stamp (independent of the selection in build_solution)
    k = np.searchsorted(filt.t_ns, sol.t_ns)
    assert np.array_equal(filt.t_ns[k], sol.t_ns) and filt.is_gyro[k].all()
    np.testing.assert_array_equal(sol.q_filt, filt.q_plus[k])
    np.testing.assert_array_equal(sol.w_filt, filt.w_hat[k])
    np.testing.assert_allclose(
        sol.sigma_filt**2, np.stack([filt.P_plus[k, i, i] for i in range(3)], axis=1)
    )
    np.testing.assert_array_equal(sol.q_smooth, run["smooth"].q[k])


def test_smoother_beats_filter_and_bounds_hold(run: dict[str, Any]) -> None:
    fl, sol = run["flight"], run["sol"]
    t_from = int(np.min(fl.sun_t_ns)) + 5_000_000_000
    assert sol.meta["first_sun_t_ns"] == int(np.min(fl.sun_t_ns))
    # independent error computation (SciPy) at the matched stamps
    i = np.searchsorted(fl.truth.t_ns, sol.t_ns)
    assert np.array_equal(fl.truth.t_ns[i], sol.t_ns)
    m = sol.t_ns >= t_from
    e_f = _angle_deg(fl.truth.q[i][m], sol.q_filt[m])
    e_s = _angle_deg(fl.truth.q[i][m], sol.q_smooth[m])
    assert e_s.mean() < 0.8 * e_f.mean()
    assert e_s.mean() < 0.5  # deg
    st = sol.error_stats(t_from)
    assert st is not None
    assert st["smoother"]["mean_deg"] == pytest.approx(e_s.mean(), rel=1e-6)
    for which in ("filter", "smoother"):
        assert st[which]["inside_3sigma_all"] >= 0.95, (which, st[which])


def test_calibration_history_and_constancy(run: dict[str, Any]) -> None:
    filt, smooth, sol = run["filt"], run["smooth"], run["sol"]
    # ~10 Hz, last entry = the filter's final step
    assert sol.cal_filt_t_ns[-1] == filt.t_ns[-1]
    # reported in MODEL.md's coordinates (the filter holds the TAM bias as c = Sm b)
    cal_m, P_m = to_model(filt.cal_plus[-1], filt.P_plus[-1])
    assert P_m is not None
    np.testing.assert_array_equal(sol.cal_filt[-1], cal_m)
    np.testing.assert_allclose(sol.cal_filt_sigma[-1], np.sqrt(np.diag(P_m)[3:]))
    assert np.abs(sol.cal_filt[-1, 18:21] - filt.cal_plus[-1, 18:21]).max() > 0.0
    dt = np.diff(sol.cal_filt_t_ns[:-1]) * 1e-9
    assert np.median(dt) == pytest.approx(0.1, abs=1e-9)
    # smoothed calibration: the first step's value; random constants are constant
    np.testing.assert_array_equal(sol.cal_smooth, to_model(smooth.cal[0])[0])
    cc = sol.meta["calibration_constancy"]
    walk = np.asarray(cc["random_walk"])
    # the states the configuration gives a real random walk (TAM bias 5 nT/sqrt(s), the TAM
    # transverse roll/scale 3e-4/sqrt(s)) are flagged as walks, every other one as constant
    # (the DSS bias/scale have tiny walks whose flag depends on how well they are observed)
    qc_cal = mekf.FilterConfig(s_tam=190.0).qc()[3:]
    strong, negligible = qc_cal > 5e-8, qc_cal < 1e-13
    assert strong[18:21].all() and not strong[:9].any()
    assert walk[strong].all(), walk
    assert not walk[negligible].any(), walk
    assert np.all(sol.cal_constancy[~walk] < 0.05)
    assert cc["worst_constant"] < 0.05
    # smoothed calibration within 3 sigma of the truth on this matched-model flight
    nerr = (sol.cal_smooth - run["flight"].truth.calibration) / sol.cal_smooth_sigma
    assert np.mean(np.abs(nerr) < 3.0) >= 0.9


def test_rate_sigma_against_finite_difference_jacobian(run: dict[str, Any]) -> None:
    smooth, sol, gyro = run["smooth"], run["sol"], run["gyro"]
    k = np.flatnonzero(run["filt"].is_gyro)[::97]
    cal = smooth.cal[k]
    # J = d w / d cal[0:9] by central differences of the nonlinear rate model
    J = np.zeros((k.size, 3, 9))
    for j in range(9):
        h = 1e-6
        cp, cm = cal.copy(), cal.copy()
        cp[:, j] += h
        cm[:, j] -= h
        wp = corrected_rate(gyro[k], cp[:, 3:9], cp[:, 0:3])
        wm = corrected_rate(gyro[k], cm[:, 3:9], cm[:, 0:3])
        J[:, :, j] = (wp - wm) / (2 * h)
    P = smooth.P[k, 3:12, 3:12]
    var = np.einsum("kij,kjl,kil->ki", J, P, J)
    # plus the reading's white noise: s_v^2 per second at 20 Hz
    sc = load_scenario("caper", {})
    noise = (np.asarray(sc.gyro.noise_deg_rt_s) * _DEG) ** 2 * sc.rates.gyro_hz
    sel = np.searchsorted(sol.t_ns, smooth.t_ns[k])
    np.testing.assert_allclose(sol.sigma_w_smooth[sel], np.sqrt(var + noise), rtol=1e-6)
    # and against the smoother's own rate covariance (the calibration's part)
    C = smooth.rate_covariance()[k]
    np.testing.assert_allclose(
        sol.sigma_w_smooth[sel] ** 2 - noise, np.diagonal(C, axis1=1, axis2=2), rtol=1e-6
    )
    np.testing.assert_allclose(rate_sigma(P, gyro[k]) ** 2, var, rtol=1e-6)
    np.testing.assert_allclose(rate_sigma(P, gyro[k], noise) ** 2, var + noise, rtol=1e-6)
    # smoothed rate = the rate model with the smoothed calibration
    np.testing.assert_allclose(
        sol.w_smooth[sel], corrected_rate(gyro[k], cal[:, 3:9], cal[:, 0:3]), atol=1e-15
    )


def test_rate_sigma_is_the_rate_error(run: dict[str, Any]) -> None:
    """The published rate sigma describes the rate's error against the body's true rate: its
    sample-to-sample part is the reading's white noise, its flight-long part (one draw of the
    calibration error on one flight) lies within 3 sigma of the calibration's part."""
    fl, sol, filt = run["flight"], run["sol"], run["filt"]
    i = np.searchsorted(fl.truth.t_ns, sol.t_ns)
    assert np.array_equal(fl.truth.t_ns[i], sol.t_ns)
    noise = np.var(fl.gyro - fl.truth.w, axis=0)  # the reading's white noise, measured
    for w, sig in ((sol.w_filt, sol.sigma_w_filt), (sol.w_smooth, sol.sigma_w_smooth)):
        e = w - fl.truth.w[i]
        np.testing.assert_allclose(np.var(e, axis=0), noise, rtol=0.15)
        assert np.all(sig**2 >= 0.95 * noise)
        cal_part = np.sqrt(np.maximum(np.median(sig**2, axis=0) - noise, 0.0))
        assert np.all(np.abs(np.mean(e, axis=0)) < 3.0 * cal_part + 0.1 * np.sqrt(noise))
    # the noise part is what rate_sigma adds: the filter's s_v over the gyro interval
    np.testing.assert_allclose(
        gyro_noise_variance(filt.qc, sol.t_ns), filt.qc[0:3] / 0.05, rtol=1e-9
    )
    np.testing.assert_allclose(gyro_noise_variance(filt.qc, sol.t_ns), noise, rtol=0.05)


def test_in_place_smoothing_needs_the_extract_and_matches(run: dict[str, Any]) -> None:
    filt, gyro, sol = run["filt"], run["gyro"], run["sol"]
    f2 = dataclasses.replace(filt, P_plus=filt.P_plus.copy())
    ex = extract_filter(f2, gyro, field_sigma_nT=0.0)
    s2 = rts_smooth(f2, gyro, in_place=True)
    assert s2.P is f2.P_plus
    with pytest.raises(ValueError, match="in_place"):
        build_solution(f2, s2, gyro=gyro)
    with pytest.raises(ValueError, match="field error of 0.0 nT"):
        build_solution(f2, s2, gyro=gyro, filter_extract=ex)  # the default considers 90 nT
    sol2 = build_solution(f2, s2, gyro=gyro, filter_extract=ex, truth=run["flight"].truth,
                          field_sigma_nT=0.0)  # fmt: skip
    for name in ("sigma_filt", "sigma_smooth", "sigma_w_filt", "sigma_w_smooth", "q_smooth",
                 "cal_filt_sigma", "cal_smooth", "cal_smooth_sigma", "P_att_filt"):  # fmt: skip
        np.testing.assert_allclose(getattr(sol2, name), getattr(sol, name), rtol=1e-12, atol=0)


def test_reference_field_error_is_considered(run: dict[str, Any]) -> None:
    """With ``field_sigma_nT`` every covariance of the products gains the consider term of the
    smoother's (and, on the filter side, the filter's) field-offset sensitivity; the in-place
    path gives the same; a run without the sensitivity (a record from before it: NaN) gets
    nothing added and says so."""
    filt, smooth, gyro, sol0 = run["filt"], run["smooth"], run["gyro"], run["sol"]
    assert smooth.sens is not None and sol0.meta["reference_field_error"]["considered"] is False
    sol = build_solution(filt, smooth, gyro=gyro, truth=run["flight"].truth, field_sigma_nT=90.0)
    assert sol.meta["reference_field_error"] == {**sol.meta["reference_field_error"],
                                                 "sigma_nT": 90.0, "considered": True}  # fmt: skip
    k = np.searchsorted(filt.t_ns, sol.t_ns)
    for D, P, got in ((smooth.sens, smooth.P, sol.P_att_smooth),
                      (filt.sens_plus, filt.P_plus, sol.P_att_filt)):  # fmt: skip
        d = D[k, 0:3, :]
        want = P[k, 0:3, 0:3] + 90.0**2 * np.matmul(d, np.swapaxes(d, 1, 2))
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-18)
    # a real term: the attitude sigma grows by a few to tens of per cent, never shrinks
    ratio = sol.sigma_smooth / sol0.sigma_smooth
    assert ratio.min() >= 1.0 and 1.02 < np.median(ratio) < 2.0
    for name in ("cal_smooth_sigma", "cal_filt_sigma", "sigma_w_smooth", "sigma_w_filt"):
        assert np.all(getattr(sol, name) >= getattr(sol0, name) * (1 - 1e-12)), name
    assert np.any(sol.cal_smooth_sigma > 1.05 * sol0.cal_smooth_sigma)  # the TAM states
    # the in-place path: the same products
    f2 = dataclasses.replace(filt, P_plus=filt.P_plus.copy())
    ex = extract_filter(f2, gyro, field_sigma_nT=90.0)
    s2 = rts_smooth(f2, gyro, in_place=True)
    np.testing.assert_array_equal(f2.sens_plus, filt.sens_plus)  # not overwritten
    sol2 = build_solution(f2, s2, gyro=gyro, filter_extract=ex, field_sigma_nT=90.0)
    for name in ("sigma_filt", "sigma_smooth", "cal_filt_sigma", "cal_smooth_sigma"):
        np.testing.assert_allclose(getattr(sol2, name), getattr(sol, name), rtol=1e-12, atol=0)
    # no sensitivity (NaN, as a record written before it reads): the own covariances
    f3 = dataclasses.replace(filt, sens_plus=np.full_like(filt.sens_plus, np.nan))
    s3 = rts_smooth(f3, gyro)
    assert s3.sens is None
    sol3 = build_solution(f3, s3, gyro=gyro, field_sigma_nT=90.0)
    np.testing.assert_allclose(sol3.sigma_smooth, sol0.sigma_smooth, rtol=1e-12, atol=0)
    rfe = sol3.meta["reference_field_error"]
    assert rfe["considered"] is False and "no field sensitivity" in rfe["what"]
    with pytest.raises(ValueError, match="field_sigma_nT"):
        extract_filter(filt, gyro, field_sigma_nT=-1.0)


def test_positions_eci_norm_matches_wgs84(run: dict[str, Any]) -> None:
    fl, sol = run["flight"], run["sol"]
    # at the position samples themselves the spline interpolates exactly; the ECEF -> ECI
    # rotation preserves the norm, so |r_eci| = |r_ecef(lat, lon, alt)| (WGS-84, written out)
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2 - f)
    lat, lon, h = np.radians(fl.lat_deg), np.radians(fl.lon_deg), fl.alt_m
    nn = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    r = np.stack([
        (nn + h) * np.cos(lat) * np.cos(lon),
        (nn + h) * np.cos(lat) * np.sin(lon),
        (nn * (1 - e2) + h) * np.sin(lat),
    ], axis=1)  # fmt: skip
    both, i_sol, i_pos = np.intersect1d(sol.t_ns, fl.pos_t_ns, return_indices=True)
    assert both.size > 100
    np.testing.assert_allclose(
        np.linalg.norm(sol.pos_eci[i_sol], axis=1), np.linalg.norm(r[i_pos], axis=1), rtol=1e-9
    )
    # out-of-span stamps: NaN and counted; the tuple (t, llh) form gives the same positions
    t = np.concatenate([sol.t_ns[:3], [fl.pos_t_ns[-1] + 5_000_000_000]])
    llh = np.stack([fl.lat_deg, fl.lon_deg, fl.alt_m], axis=1)
    p, n_out = positions_eci((fl.pos_t_ns, llh), t)
    assert n_out == 1 and np.isnan(p[-1]).all()
    np.testing.assert_allclose(p[:3], sol.pos_eci[:3], rtol=1e-12)
    assert sol.meta["positions"] == {"available": True, "n_outside_span": 0, "covariance": False}


def test_truth_at_the_solution_stamps(run: dict[str, Any]) -> None:
    fl, filt, smooth, gyro = run["flight"], run["filt"], run["smooth"], run["gyro"]
    tr = fl.truth
    rng = np.random.default_rng(3)
    perm = rng.permutation(tr.t_ns.size)
    # as a mapping in the record's form, shuffled, with a calibration holding a NaN
    cal = tr.calibration.copy()
    cal[5] = np.nan
    truth = {"truth/attitude": (tr.t_ns[perm], tr.q[perm]), "truth/calibration": cal}
    sol = build_solution(filt, smooth, gyro=gyro, truth=truth)
    assert sol.truth_cal is None  # incomplete calibration truth is dropped
    i_sol, q_true, n_interp = sol.truth_at_solution()
    assert i_sol.size == sol.n and n_interp == 0
    j = np.searchsorted(tr.t_ns, sol.t_ns[i_sol])
    np.testing.assert_array_equal(q_true, tr.q[j])
    # a truth sample that is no attitude (NaN, zero) is left out: its row is interpolated
    # from the neighbours (one gyro interval each side)
    q_bad = tr.q.copy()
    k = int(np.searchsorted(tr.t_ns, sol.t_ns[sol.n // 2]))
    q_bad[k] = np.nan
    q_bad[k + 3] = 0.0
    bad = build_solution(filt, smooth, gyro=gyro, truth={"t_ns": tr.t_ns, "q": q_bad})
    i_bad, q_b, n_bad = bad.truth_at_solution()
    assert i_bad.size == sol.n and n_bad == 2
    from rocket_ads.attitude import error_angle

    gone = np.isin(sol.t_ns, tr.t_ns[[k, k + 3]])
    assert np.degrees(error_angle(q_b[gone], tr.q[[k, k + 3]])).max() < 0.5
    assert bad.error_stats()["smoother"]["mean_deg"] is not None
    # truth entirely after the solution: no truth
    late = {"t_ns": tr.t_ns + (tr.t_ns[-1] - tr.t_ns[0]) + 10**9, "q": tr.q}
    assert not build_solution(filt, smooth, gyro=gyro, truth=late).has_truth
    # no truth
    sol0 = build_solution(filt, smooth, gyro=gyro)
    assert not sol0.has_truth and sol0.error_stats() is None and sol0.pos_eci is None


def test_meta_counts_and_caller_keys(run: dict[str, Any]) -> None:
    filt, sol = run["filt"], run["sol"]
    c = sol.meta["counts"]
    assert c["filter_steps"] == filt.t_ns.size
    assert c["gyro_steps"] == sol.n
    assert c["tam_used"] + c["tam_rejected"] == filt.tam_t_ns.size
    assert c["dss_used"] == int(filt.dss_used.sum())
    assert sol.meta["source"] == "test"
    assert sol.meta["init_t_ns"] == filt.init_t_ns
    assert sol.meta["init_attempts"][-1]["outcome"] == "accepted"


def test_mismatched_smoother_rejected(run: dict[str, Any]) -> None:
    filt, smooth, gyro = run["filt"], run["smooth"], run["gyro"]
    bad = dataclasses.replace(smooth, t_ns=smooth.t_ns + 1)
    with pytest.raises(ValueError, match="does not belong"):
        build_solution(filt, bad, gyro=gyro)
    with pytest.raises(ValueError, match="gyro"):
        build_solution(filt, smooth, gyro=gyro[:-1])


def test_decimation_indices() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.integers(1_000_000, 60_000_000, size=2000)).astype(np.int64) + 10**18
    idx = decimation_indices(t, 10.0)
    assert idx[0] == 0 and idx[-1] == t.size - 1
    assert np.all(np.diff(idx) > 0)
    # exactly one kept sample per 100 ms bin (the first of the bin), plus the last sample
    bins = (t - t[0]) // 100_000_000
    first_of_bin = np.flatnonzero(np.concatenate([[True], np.diff(bins) > 0]))
    expect = np.union1d(first_of_bin, [t.size - 1])
    np.testing.assert_array_equal(idx, expect)
    np.testing.assert_array_equal(decimation_indices(t[:5], 0.0), np.arange(5))
    assert decimation_indices(t[:1], 10.0).tolist() == [0]


def _fixes(cov_type: int, cov_enu: Any) -> list[bytes]:
    """NavSatFix CDR bytes of a short track at Andøya with the given covariance."""
    from rocket_ads import bag_io

    ts = bag_io.typestore()
    T = ts.types
    out = []
    for k in range(5):
        msg = T["sensor_msgs/msg/NavSatFix"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=1_120_996_800 + k, nanosec=0),
                frame_id="gps",
            ),
            status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=69.29 + 0.01 * k, longitude=16.02, altitude=1e4 * (k + 1),
            position_covariance=np.asarray(cov_enu, dtype=np.float64).reshape(9),
            position_covariance_type=cov_type,
        )  # fmt: skip
        out.append(bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/NavSatFix")))
    return out


def test_position_sigma_from_the_fix_covariance() -> None:
    """The fixes' ENU position_covariance rotated to ECI: the trace is kept, and an up-only
    variance lies along the local vertical (oracle: SciPy-free geometry, the ECI position)."""
    from rocket_ads.postflight.assemble import _usable_positions, position_sigma_eci

    assert _usable_positions(_fixes(0, np.zeros(9)), "gps/fix")["cov_enu"] is None  # type: ignore[index]
    pos = _usable_positions(_fixes(2, np.diag([4.0, 9.0, 16.0])), "gps/fix")
    assert pos is not None
    t = pos["t_ns"][0] + np.array([0, 500_000_000, 2_000_000_000, 3_999_999_999])
    sig = position_sigma_eci(pos, t)
    assert sig is not None
    np.testing.assert_allclose(np.sum(sig**2, axis=1), 29.0, rtol=1e-12)  # trace kept
    up = _usable_positions(_fixes(1, np.diag([0.0, 0.0, 25.0])), "gps/fix")
    sig_up = position_sigma_eci(up, t)
    r, _ = positions_eci(up, t)
    u = r / np.linalg.norm(r, axis=1, keepdims=True)  # geocentric up: within 0.2 deg of it
    np.testing.assert_allclose(sig_up, 5.0 * np.abs(u), atol=5.0 * np.radians(0.25))
    assert np.all(np.isnan(position_sigma_eci(pos, pos["t_ns"][-1:] + 10**9)))  # outside


def test_the_start_carried_back_is_honest() -> None:
    """IMEF, sun from 65 s: the 13,000 gyro samples before the start get the smoothed start
    carried back with the gyro; against the truth the error stays inside its 3-sigma bound
    (which grows backwards, mostly about the spin axis: the x gyro's noise over 65 s)."""
    from types import SimpleNamespace

    from rocket_ads.postflight.assemble import _pre_start

    fl, filt, _, smooth = _matched_run("imef", 85.0, 4)
    before = fl.gyro_t_ns < filt.t_ns[0]
    assert before.sum() > 12_000
    src = SimpleNamespace(pre_t_ns=fl.gyro_t_ns[before], pre_gyro=fl.gyro[before], qc=filt.qc)
    noise = gyro_noise_variance(filt.qc, filt.t_ns[filt.is_gyro])
    pre, meta = _pre_start(src, smooth, filt.t_ns, fl, fl.truth, noise)
    assert pre is not None and pre.n == before.sum() and meta["rows"] == pre.n
    i = np.searchsorted(fl.truth.t_ns, pre.t_ns)
    e = error_vector(fl.truth.q[i], pre.q)
    z = np.abs(e) / pre.sigma
    assert np.mean(np.all(z <= 3.0, axis=1)) >= 0.95
    assert meta["error_vs_truth"]["inside_3sigma"] == pytest.approx(np.mean(np.all(z <= 3, axis=1)))
    # the bound grows backwards and the error is a few degrees at launch, not a guess
    assert pre.sigma[0, 0] > pre.sigma[-1, 0]
    assert 1.0 < np.degrees(pre.sigma[0, 0]) < 30.0
    # the rate there is the calibrated reading with its sigma
    np.testing.assert_allclose(
        pre.w, corrected_rate(fl.gyro[before], smooth.cal[0, 3:9], smooth.cal[0, 0:3]), atol=1e-15
    )
    assert np.all(pre.sigma_w**2 >= noise)


def test_consider_term_makes_the_bounds_hold_under_the_field_error() -> None:
    """The standard RICH flight of seed 5 with the truth's reference-field error (MODEL.md 10)
    and the shipped configuration: the smoother's own 3-sigma bounds hold on 64 % of the steps
    (the field error's attitude effect does not average out); with the default 90 nT
    considered, on more than 95 % (filter: 86 % -> 98 %)."""
    from rocket_ads.analysis.montecarlo import shipped_config
    from rocket_ads.estimation.pilot import filter_flight

    sc = load_scenario("rich", {})
    fl = simulate(sc, seed=5)
    res, _ = filter_flight(mekf.prepare_inputs(fl), shipped_config(sc))
    gyro = fl.gyro[res.gyro_index]
    sm = rts_smooth(res, gyro)
    t_from = int(np.min(fl.sun_t_ns)) + 5_000_000_000
    own = build_solution(res, sm, gyro=gyro, truth=fl.truth, field_sigma_nT=0.0)
    st_own = own.error_stats(t_from)
    sol = build_solution(res, sm, gyro=gyro, truth=fl.truth)  # the default: 90 nT
    st = sol.error_stats(t_from)
    assert st_own is not None and st is not None
    assert st_own["smoother"]["inside_3sigma_all"] < 0.8
    assert st_own["filter"]["inside_3sigma_all"] < 0.9
    for which in ("filter", "smoother"):
        assert st[which]["inside_3sigma_all"] >= 0.95, (which, st[which])
    # for a modest widening: the mean attitude sigma by less than a third
    assert np.mean(sol.sigma_smooth) < 1.33 * np.mean(own.sigma_smooth)
