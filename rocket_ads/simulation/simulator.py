"""Truth-model flight simulator (paper section VII, SCENARIOS.md, MODEL.md sections 2 and 10).

:func:`simulate` turns a :class:`~rocket_ads.simulation.scenario.Scenario` into a
:class:`~rocket_ads.flight.FlightData` with truth.  Steps, on the gyro grid
``t_k = t_first + k / gyro_hz`` (int64 ns stamps, ``t_first = launch + clock_offset_s``):

1. **Trajectory** (:mod:`.trajectory`): ballistic, shaped to the apogee; positions in ``eci``
   at the gyro samples, geodetic at ``gps/fix`` (10 Hz) and TAM stamps.  The flight is cut at
   ``duration_s`` or where the descent reaches ``launch.min_alt_m``.
2. **Truth rate** ``w(t)`` [rad/s] from the motion profile (:func:`body_rates`):

   * ``rich``: ``w_i = A_i sin(2 pi f_i t + p_i)``;
   * ``spin_coning``: ``wx`` piecewise linear [rev/s], ``lambda = (1 - Ix/It) wx``,
     ``wy = a cos(Lambda)``, ``wz = -a sin(Lambda)``, ``Lambda(t) = p + int_0^t lambda dt``
     (integrated exactly: ``wx`` is piecewise linear).

3. **Truth attitude**: body x along the launch rail direction (in ``eci`` at the launch
   instant), body y at roll zero the horizontal ``[cos az, -sin az, 0]`` (ENU) to the right of
   the rail, then rolled about x by the initial roll; propagated
   ``q_{k+1} = prod_j exp(1/2 Omega(w(t_k + j dT/n)) dT/n) q_k`` (``n = truth.substeps``;
   ``n = 1`` is the paper's method) with :func:`rocket_ads.attitude.propagation_matrix` and a
   sequential numba loop.
4. **Gyro**: ``w~_k = gyro.raw_rate(w_k, m_g, beta, eta_k)``, ``eta_k ~ N(0, s_v^2 / dT)``
   (``s_v`` spectral density [rad/sqrt(s)]); the flight declares that per-sample variance
   (``FlightData.gyro_variance``, written to ``angular_velocity_covariance``) as an IMU
   driver declares its datasheet noise.
5. **TAM**: ``B~ = Sm (A(q) B_true + b) + v``, ``v ~ N(0, s_TAM^2 I3)`` through
   ``magnetometer.tam_predict``; ``B_true = IGRF_eci + bias + x_k`` (truth-only error, MODEL.md
   10: ``x_{k+1} = exp(-dT/tau) x_k + w_k``, ``std(w_k) = 0.4 nT``, at the gyro rate, ``x_0 = 0``).
   TAM stamps: the gyro stamps, or ``t_first + j / tam_hz``; off-grid TAM stamps take the truth
   attitude propagated from the previous gyro sample with that sample's rate (exact for
   ``substeps = 1``) and the field error of that sample.
6. **DSS**: ``s_k = sun_sensor.sun_in_sensor(q_k, S_eci(t_k), alpha_s, T0, exact=True)`` at
   every gyro sample; a crossing of the sensor plane is a sign change of ``s_y`` between
   samples ``k, k+1``; the reading is taken at the sample with the smaller ``|s_y|`` (the one
   nearest the crossing in linear interpolation) if ``t >= sun_from_s``,
   ``sun_sensor.visible(s, 0.5 |w| dT + margin)`` (in front, on the array, near the plane) and
   ``sun.sun_visible(r_eci, S_eci)`` (no Earth occultation).  Value:
   ``sun_sensor.centroid_from_sensor(s, de, bs) + v``, ``v ~ N(0, s_DSS^2)``.

Randomness: every source has its own stream ``Generator(PCG64(SeedSequence(seed,
spawn_key=(i,))))`` with the fixed keys of :data:`STREAMS` (``roll`` 0, ``gyro`` 1, ``tam`` 2,
``field`` 3, ``dss`` 4).  Draws are standard normals scaled by the noise level, made for every
sample (the DSS one for every gyro sample, used only at readings), so changing one noise level,
the sun geometry or a rate profile leaves the other sources' draws unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from rocket_ads.attitude import from_rotation, propagate, propagation_matrix
from rocket_ads.estimation.state import CAL_B, CAL_BETA, CAL_MG, CAL_MM, CAL_MS, N_CAL
from rocket_ads.flight import FlightData, Truth
from rocket_ads.reference import field as ref_field
from rocket_ads.reference import sun as ref_sun
from rocket_ads.sensors import gyro as gyro_model
from rocket_ads.sensors import magnetometer as tam_model
from rocket_ads.sensors import sun_sensor as dss_model
from rocket_ads.simulation.scenario import (
    FieldError,
    Motion,
    Scenario,
    first_sample_ns,
    launch_ns,
    scenario_to_dict,
)
from rocket_ads.simulation.trajectory import Trajectory, rail_cross_eci, shaped_trajectory

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

__all__ = [
    "STREAMS",
    "SimDetails",
    "body_rates",
    "truth_calibration",
    "calibration_overrides",
    "dss_mounting",
    "initial_attitude",
    "propagate_truth",
    "mean_rates",
    "field_error_process",
    "sample_stamps",
    "trajectory_for",
    "simulate",
    "simulate_with_details",
]

_DEG = np.pi / 180.0
_NS = 1_000_000_000

STREAMS: dict[str, int] = {"roll": 0, "gyro": 1, "tam": 2, "field": 3, "dss": 4}
"""Spawn keys of the independent random streams (see the module docstring)."""


def _rng(seed: int, stream: str) -> np.random.Generator:
    return np.random.Generator(
        np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(STREAMS[stream],)))
    )


# --------------------------------------------------------------------------------------------
# motion, calibration, attitude
# --------------------------------------------------------------------------------------------


def _pwl_integral(t: F64, kt: F64, kv: F64) -> F64:
    """Exact ``int_0^t v(s) ds`` of the piecewise-linear ``v`` through the knots ``(kt, kv)``,
    held constant before the first and after the last knot (``t >= 0``)."""
    nt = np.asarray(kt, dtype=np.float64)
    nv = np.asarray(kv, dtype=np.float64)
    if nt[0] > 0.0:
        nt = np.concatenate([[0.0], nt])
        nv = np.concatenate([[nv[0]], nv])
    seg = np.diff(nt)
    slopes = np.concatenate([np.diff(nv) / seg, [0.0]])  # zero slope after the last knot
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (nv[1:] + nv[:-1]) * seg)])

    def prim(x: F64) -> F64:
        i = np.clip(np.searchsorted(nt, x, side="right") - 1, 0, nt.size - 1)
        d = x - nt[i]
        return np.asarray(cum[i] + nv[i] * d + 0.5 * slopes[i] * d * d)

    tt = np.asarray(t, dtype=np.float64)
    return np.asarray(prim(tt) - prim(np.zeros(1))[0])


def coning_amplitude(motion: Motion, t_s: F64) -> F64:
    """Transverse-rate magnitude ``a(t)`` [rad/s] of a ``spin_coning`` profile, shape of ``t_s``."""
    c = motion.coning
    t = np.asarray(t_s, dtype=np.float64)
    kt, kv = np.asarray(c.t_s), np.asarray(c.deg_s)
    if c.law == "constant":
        a = np.full(t.shape, kv[0])
    elif c.law == "linear":
        a = np.interp(t, kt, kv)
    else:  # exponential: linear in log a between knots
        a = np.exp(np.interp(t, kt, np.log(kv)))
    return np.asarray(a * _DEG)


def spin_rate(motion: Motion, t_s: F64) -> F64:
    """Spin rate ``wx`` [rad/s] of a ``spin_coning`` profile (piecewise linear in rev/s)."""
    return np.asarray(
        np.interp(np.asarray(t_s, dtype=np.float64), motion.spin.t_s, motion.spin.rev_s) * 2 * np.pi
    )


def body_rates(motion: Motion, t_s: F64) -> F64:
    """Truth body rate [rad/s] at scenario times ``t_s`` [s], shape ``t_s.shape + (3,)``.

    ``rich``: ``w_i = A_i sin(2 pi f_i t + p_i)`` (``A`` in deg/s).  ``spin_coning``:
    ``wx(t)``, ``wy = a cos(Lambda)``, ``wz = -a sin(Lambda)``,
    ``Lambda = p + (1 - Ix/It) int_0^t wx dt``.
    """
    t = np.asarray(t_s, dtype=np.float64)
    out = np.empty(t.shape + (3,))
    if motion.type == "rich":
        r = motion.rich
        for i in range(3):
            out[..., i] = (
                r.amplitude_deg_s[i]
                * _DEG
                * np.sin(2 * np.pi * r.frequency_hz[i] * t + r.phase_deg[i] * _DEG)
            )
        return out
    wx = spin_rate(motion, t)
    spin_int = _pwl_integral(t.ravel(), np.asarray(motion.spin.t_s), np.asarray(motion.spin.rev_s))
    lam = motion.coning.phase_deg * _DEG + (1.0 - motion.ix_over_it) * 2 * np.pi * spin_int.reshape(
        t.shape
    )
    a = coning_amplitude(motion, t)
    out[..., 0] = wx
    out[..., 1] = a * np.cos(lam)
    out[..., 2] = -a * np.sin(lam)
    return out


def truth_calibration(sc: Scenario) -> F64:
    """The 26 true calibration parameters in state order and internal units
    (:mod:`rocket_ads.estimation.state`)."""
    cal = np.empty(N_CAL)
    cal[CAL_BETA] = np.asarray(sc.gyro.bias_deg_s) * _DEG
    cal[CAL_MG] = np.concatenate(
        [np.asarray(sc.gyro.misalignment_deg) * _DEG, np.asarray(sc.gyro.scale_e3) * 1e-3]
    )
    r = np.asarray(sc.tam.misalignment_deg) * _DEG  # rxy rxz ryz ryx rzx rzy
    lm = np.asarray(sc.tam.scale_e3) * 1e-3
    cal[CAL_MM] = [r[0], r[1], r[2], lm[0], lm[1], lm[2], r[3], r[4], r[5]]
    cal[CAL_B] = sc.tam.bias_nT
    d = sc.dss
    cal[CAL_MS] = [*(np.asarray(d.misalignment_deg) * _DEG), d.bias_px, d.scale_error_px]
    return cal


def calibration_overrides(cal: ArrayLike) -> dict[str, object]:
    """Scenario overrides that make :func:`truth_calibration` return ``cal`` (its inverse).

    Args:
        cal: the 26 calibration parameters in state order and internal units (rad, rad/s, 1,
            nT, px).

    Returns:
        Dotted-key overrides for :func:`~rocket_ads.simulation.scenario.load_scenario` in the
        scenario's units (deg, deg/s, 1e-3, nT, px; TAM misalignment in the file's
        ``rxy, rxz, ryz, ryx, rzx, rzy`` order).
    """
    c = np.asarray(cal, dtype=np.float64)
    if c.shape != (N_CAL,):
        raise ValueError(f"calibration must have {N_CAL} elements, got {c.shape}")
    d = np.degrees
    mm = c[CAL_MM]  # rxy rxz ryz lmx lmy lmz ryx rzx rzy
    ms = c[CAL_MS]
    return {
        "gyro.bias_deg_s": d(c[CAL_BETA]).tolist(),
        "gyro.misalignment_deg": d(c[CAL_MG][:3]).tolist(),
        "gyro.scale_e3": (c[CAL_MG][3:] * 1e3).tolist(),
        "tam.misalignment_deg": d(mm[[0, 1, 2, 6, 7, 8]]).tolist(),
        "tam.scale_e3": (mm[3:6] * 1e3).tolist(),
        "tam.bias_nT": c[CAL_B].tolist(),
        "dss.misalignment_deg": d(ms[:3]).tolist(),
        "dss.bias_px": float(ms[3]),
        "dss.scale_error_px": float(ms[4]),
    }


def dss_mounting(sc: Scenario) -> F64:
    """Nominal DSS mounting ``T0`` (sensor <- body), ``(3, 3)``: the exact 1-2-3 matrix of
    ``dss.mount_euler_deg`` (``sun_sensor.t_sb_exact(angles)``)."""
    return np.asarray(dss_model.t_sb_exact(np.asarray(sc.dss.mount_euler_deg) * _DEG))


def initial_attitude(rail_eci: F64, cross_eci: F64, roll_rad: float) -> F64:
    """Attitude with body x along ``rail_eci``, rolled by ``roll_rad`` about it.

    At roll zero body y is ``cross_eci`` (made orthogonal to the rail) and ``z = x x y``;
    ``y = cos r y0 + sin r z0``, ``z = -sin r y0 + cos r z0``.  ``A(q)`` has the body axes
    (in ECI) as rows.

    Returns:
        ``q`` (4,), scalar last.
    """
    x = rail_eci / np.linalg.norm(rail_eci)
    y0 = cross_eci - (cross_eci @ x) * x
    y0 = y0 / np.linalg.norm(y0)
    z0 = np.cross(x, y0)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    y = c * y0 + s * z0
    z = -s * y0 + c * z0
    a = np.stack([x, y, z])  # ECI -> body
    return from_rotation(Rotation.from_matrix(a.T))


@numba.njit(cache=True)
def _chain(q0: F64, phi: F64) -> F64:  # pragma: no cover - numba
    """``q_{k+1} = phi_k q_k`` (renormalised), ``phi (N-1, 4, 4)`` -> ``q (N, 4)``."""
    n = phi.shape[0] + 1
    q = np.empty((n, 4))
    q[0] = q0
    for k in range(n - 1):
        nn = 0.0
        for i in range(4):
            acc = 0.0
            for j in range(4):
                acc += phi[k, i, j] * q[k, j]
            q[k + 1, i] = acc
            nn += acc * acc
        nn = np.sqrt(nn)
        for i in range(4):
            q[k + 1, i] /= nn
    return q


def propagate_truth(
    q0: F64, motion: Motion, t_s: F64, substeps: int = 1, w: F64 | None = None
) -> F64:
    """Truth attitude at the sample times ``t_s`` (N,), starting from ``q0`` at ``t_s[0]``.

    ``q_{k+1} = prod_{j=n-1..0} exp(1/2 Omega(w(t_k + j h)) h) q_k``, ``h = (t_{k+1}-t_k)/n``.

    Args:
        q0: initial attitude (4,).
        motion: the rate profile (evaluated at the substeps).
        t_s: sample times [s] (N,).
        substeps: ``n >= 1``.
        w: rates at ``t_s`` (N, 3) if already computed (used when ``n = 1``).

    Returns:
        ``q`` (N, 4).
    """
    t = np.asarray(t_s, dtype=np.float64)
    dt = np.diff(t)
    if substeps == 1:
        wk = body_rates(motion, t[:-1]) if w is None else w[:-1]
        phi = propagation_matrix(wk, dt)
    else:
        h = dt / substeps
        phi = np.broadcast_to(np.eye(4), (t.size - 1, 4, 4)).copy()
        for j in range(substeps):
            pj = propagation_matrix(body_rates(motion, t[:-1] + j * h), h)
            phi = pj @ phi
    return np.asarray(_chain(np.asarray(q0, dtype=np.float64), np.ascontiguousarray(phi)))


def mean_rates(motion: Motion, t_s: F64, substeps: int, w: F64) -> F64:
    """The mean body rate over the interval that ends at each sample (``gyro.sampling:
    mean``): the mean of the truth's ``substeps`` sub-step rates of that interval (what
    :func:`propagate_truth` integrates); the first sample reads its own rate ``w[0]``.

    Args:
        motion: the rate profile; ``t_s``: sample times [s] ``(N,)``; ``substeps``: ``n >= 1``;
        w: rates at ``t_s`` ``(N, 3)``.

    Returns:
        ``(N, 3)``.
    """
    t = np.asarray(t_s, dtype=np.float64)
    out = np.array(w, dtype=np.float64, copy=True)
    h = np.diff(t) / substeps
    acc = np.zeros((t.size - 1, 3))
    for j in range(substeps):
        acc += w[:-1] if j == 0 else body_rates(motion, t[:-1] + j * h)
    out[1:] = acc / substeps
    return out


def field_error_process(n: int, dt: float, fe: FieldError, rng: np.random.Generator) -> F64:
    """Truth-only field error at ``n`` gyro samples [nT], (n, 3): ``bias + x_k`` with
    ``x_0 = 0``, ``x_{k+1} = exp(-dt/tau) x_k + w_k``, ``w_k ~ N(0, std^2)`` per ECI axis.
    Zero when disabled (the draws are made anyway so other streams are unaffected)."""
    z = rng.standard_normal((n, 3))
    if not fe.enabled:
        return np.zeros((n, 3))
    phi = np.exp(-dt / fe.gm_tau_s)
    w = fe.gm_std_nT * z
    x = np.empty((n, 3))
    x[0] = 0.0
    x[1:] = lfilter([1.0], [1.0, -phi], w[:-1], axis=0)
    return np.asarray(x + np.asarray(fe.bias_nT))


def sample_stamps(t_first_ns: int, rate_hz: float, duration_s: float) -> I64:
    """Stamps ``t_first + round(k * 1e9 / rate)`` for ``0 <= k / rate <= duration`` [ns]."""
    n = int(np.floor(duration_s * rate_hz + 1e-9)) + 1
    k = np.arange(n, dtype=np.int64)
    step = _NS / rate_hz
    if float(step).is_integer():
        return np.int64(t_first_ns) + k * np.int64(int(step))
    return np.int64(t_first_ns) + np.round(k * step).astype(np.int64)


def trajectory_for(sc: Scenario) -> Trajectory:
    """The scenario's ballistic trajectory, integrated to the scenario's end."""
    L = sc.launch
    return shaped_trajectory(
        launch_ns(sc),
        L.lat_deg,
        L.lon_deg,
        L.alt_m,
        L.elevation_deg,
        L.azimuth_deg,
        L.apogee_m,
        L.clock_offset_s + sc.duration_s + 1.0,
        L.min_alt_m,
    )


# --------------------------------------------------------------------------------------------
# the simulation
# --------------------------------------------------------------------------------------------


@dataclass
class SimDetails:
    """Intermediate truth arrays of a simulation (for tests and analysis).

    Attributes:
        trajectory: the :class:`~rocket_ads.simulation.trajectory.Trajectory`.
        r_eci: position at the gyro samples [m] (N, 3).
        sun_eci: sun unit vector at the gyro samples (N, 3).
        s_sensor: true sun vector in sensor axes at the gyro samples (N, 3).
        sun_index: gyro-sample index of every sun reading (K,).
        field_error: truth-only field error at the gyro samples [nT] (N, 3).
        mag_q: true attitude at the TAM stamps (M, 4).
        mag_b_igrf: IGRF field in ECI at the TAM stamps [nT] (M, 3).
        mag_b_true: ``B_true`` = IGRF + field error at the TAM stamps [nT] (M, 3).
        T0: DSS nominal mounting (3, 3).
        crossings: number of front+back plane crossings found (before the visibility tests).
        elapsed_s: wall time of the simulation.
    """

    trajectory: Trajectory
    r_eci: F64
    sun_eci: F64
    s_sensor: F64
    sun_index: I64
    field_error: F64
    mag_q: F64
    mag_b_igrf: F64
    mag_b_true: F64
    T0: F64
    crossings: int
    elapsed_s: float


def _field_at(t_ns: I64, traj: Trajectory, interp_hz: float | None) -> F64:
    """IGRF (ECI, nT) at the stamps, optionally through a cubic spline on a coarse grid."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    epoch = ref_field.resolve_epoch(t_ns[:1])
    span = (t_ns[-1] - t_ns[0]) * 1e-9
    if interp_hz is None or span * interp_hz + 1 >= t_ns.size:
        lat, lon, alt = traj.geodetic(t_ns)
        return np.asarray(ref_field.field_eci(t_ns, lat, lon, alt, epoch))
    n = max(int(np.ceil(span * interp_hz)) + 1, 4)
    grid = t_ns[0] + np.round(np.linspace(0.0, span, n) * 1e9).astype(np.int64)
    grid[-1] = t_ns[-1]
    lat, lon, alt = traj.geodetic(grid)
    b = ref_field.field_eci(grid, lat, lon, alt, epoch)
    tg = (grid - t_ns[0]) * 1e-9
    return np.asarray(CubicSpline(tg, b, axis=0)((t_ns - t_ns[0]) * 1e-9))


def _find_sun_readings(
    s: F64,
    w: F64,
    dt: float,
    t_s: F64,
    r_eci: F64,
    sun_eci: F64,
    sun_from_s: float,
    margin_rad: float,
) -> tuple[I64, int]:
    """Indices of the gyro samples that carry a sun reading, and the raw crossing count."""
    sy = s[:, 1]
    pos = sy > 0.0
    k = np.nonzero(pos[:-1] != pos[1:])[0]
    if k.size == 0:
        return np.zeros(0, dtype=np.int64), 0
    j = np.where(np.abs(sy[k]) <= np.abs(sy[k + 1]), k, k + 1)
    j = np.unique(j)
    tol = 0.5 * np.linalg.norm(w[j], axis=-1) * dt + margin_rad
    ok = (t_s[j] >= sun_from_s) & dss_model.visible(s[j], tol)
    ok &= ref_sun.sun_visible(r_eci[j], sun_eci[j])
    return j[ok].astype(np.int64), int(k.size)


def simulate_with_details(
    scenario: Scenario, seed: int | None = None
) -> tuple[FlightData, SimDetails]:
    """:func:`simulate`, also returning the intermediate truth arrays (:class:`SimDetails`)."""
    t_start = time.perf_counter()
    sc = scenario
    sc.validate()
    seed = int(sc.seed if seed is None else seed)
    t_first = first_sample_ns(sc)
    t_launch = launch_ns(sc)

    traj = trajectory_for(sc)
    t_end_s = min(sc.duration_s, traj.end_s - sc.launch.clock_offset_s)
    if t_end_s <= 0:
        raise ValueError(
            f"scenario {sc.name!r}: the trajectory ends {traj.end_s:.1f} s after launch, before "
            f"the first sample (clock offset {sc.launch.clock_offset_s} s)"
        )
    truncated = t_end_s < sc.duration_s - 1e-9

    # Gyro grid and truth.
    gyro_t = sample_stamps(t_first, sc.rates.gyro_hz, t_end_s)
    t_s = np.asarray((gyro_t - t_first) * 1e-9, dtype=np.float64)
    n = gyro_t.size
    dt = 1.0 / sc.rates.gyro_hz
    w_true = body_rates(sc.motion, t_s)
    roll_rng = _rng(seed, "roll")
    roll_draw = float(roll_rng.uniform(0.0, 2 * np.pi))
    roll = roll_draw if sc.initial_roll_deg is None else sc.initial_roll_deg * _DEG
    L = sc.launch
    q0 = initial_attitude(
        traj.rail_eci, rail_cross_eci(t_launch, L.lat_deg, L.lon_deg, L.azimuth_deg), roll
    )
    cal = truth_calibration(sc)
    beta, m_g, m_m, b_tam, m_s = cal[CAL_BETA], cal[CAL_MG], cal[CAL_MM], cal[CAL_B], cal[CAL_MS]

    # Gyro (and, in the "process" noise form, the noise-driven truth rate).
    s_v = np.asarray(sc.gyro.noise_deg_rt_s) * _DEG
    eta = _rng(seed, "gyro").standard_normal((n, 3)) * (s_v / np.sqrt(dt))
    if sc.gyro.noise_form == "process":
        gyro_raw = gyro_model.raw_rate(w_true, m_g, beta, np.zeros_like(eta))
        w_true = w_true - eta
    else:
        w_read = w_true
        if sc.gyro.sampling == "mean":
            w_read = mean_rates(sc.motion, t_s, sc.truth.substeps, w_true)
        gyro_raw = gyro_model.raw_rate(w_read, m_g, beta, eta)
    q_true = propagate_truth(q0, sc.motion, t_s, sc.truth.substeps, w=w_true)

    # Positions at the gyro samples.
    r_eci = traj.r_eci(gyro_t)

    # Magnetometer.
    fe = field_error_process(n, dt, sc.field_error, _rng(seed, "field"))
    if sc.rates.tam_hz is None:
        mag_t = gyro_t
        mag_q = q_true
        k_mag = np.arange(n)
    else:
        mag_t = sample_stamps(t_first, sc.rates.tam_hz, t_end_s)
        k_mag = np.clip(np.searchsorted(gyro_t, mag_t, side="right") - 1, 0, n - 1)
        mag_q = propagate(q_true[k_mag], w_true[k_mag], (mag_t - gyro_t[k_mag]) * 1e-9)
    b_igrf = _field_at(mag_t, traj, sc.truth.field_interp_hz)
    b_true = b_igrf + fe[k_mag]
    v_tam = _rng(seed, "tam").standard_normal((mag_t.size, 3)) * sc.tam.noise_nT
    mag = tam_model.tam_predict(mag_q, b_true, m_m, b_tam) + v_tam

    # Sun sensor.
    T0 = dss_mounting(sc)
    sun_eci = ref_sun.sun_eci(gyro_t)
    s_sensor = dss_model.sun_in_sensor(q_true, sun_eci, m_s[:3], T0, exact=True)
    z_dss = _rng(seed, "dss").standard_normal(n)
    idx, crossings = _find_sun_readings(
        s_sensor, w_true, dt, t_s, r_eci, sun_eci, sc.dss.sun_from_s, sc.dss.plane_margin_deg * _DEG
    )
    sun_val = (
        dss_model.centroid_from_sensor(s_sensor[idx], m_s[4], m_s[3], dss_model.E0_PX)
        + sc.dss.noise_px * z_dss[idx]
    )

    # Position fixes.
    pos_t = sample_stamps(t_first, sc.rates.position_hz, t_end_s)
    lat, lon, alt = traj.geodetic(pos_t)

    elapsed = time.perf_counter() - t_start
    meta: dict[str, Any] = {
        "scenario": sc.name,
        "seed": seed,
        "scenario_dict": {**scenario_to_dict(sc), "seed": seed},  # reproduces this flight
        "counts": {
            "gyro": int(n),
            "mag": int(mag_t.size),
            "sun": int(idx.size),
            "pos": int(pos_t.size),
        },
        "launch_ns": int(t_launch),
        "first_stamp_ns": int(t_first),
        "duration_s": float(t_end_s),
        "truncated": bool(truncated),
        "initial_roll_deg": float(roll / _DEG),
        "rail_speed_mps": float(traj.rail_speed_mps),
        "apogee_m": float(traj.apogee_m),
        "apogee_s_after_launch": float(traj.apogee_s),
        "first_sun_s": float(t_s[idx[0]]) if idx.size else None,
        "first_sun_t_ns": int(gyro_t[idx[0]]) if idx.size else None,
        "random_streams": dict(STREAMS),
        "simulator_elapsed_s": float(elapsed),
    }
    flight = FlightData(
        gyro_t_ns=gyro_t,
        gyro=np.asarray(gyro_raw, dtype=np.float64),
        mag_t_ns=np.asarray(mag_t, dtype=np.int64),
        mag=np.asarray(mag, dtype=np.float64),
        sun_t_ns=gyro_t[idx],
        sun=np.asarray(sun_val, dtype=np.float64),
        pos_t_ns=pos_t,
        lat_deg=np.asarray(lat, dtype=np.float64),
        lon_deg=np.asarray(lon, dtype=np.float64),
        alt_m=np.asarray(alt, dtype=np.float64),
        truth=Truth(t_ns=gyro_t.copy(), q=q_true, w=w_true, calibration=cal),
        meta=meta,
        gyro_variance=gyro_model.sample_variance(s_v, dt),
    )
    details = SimDetails(
        trajectory=traj,
        r_eci=r_eci,
        sun_eci=sun_eci,
        s_sensor=s_sensor,
        sun_index=idx,
        field_error=fe,
        mag_q=mag_q,
        mag_b_igrf=b_igrf,
        mag_b_true=b_true,
        T0=T0,
        crossings=crossings,
        elapsed_s=elapsed,
    )
    return flight, details


def simulate(scenario: Scenario, seed: int | None = None) -> FlightData:
    """Simulate one truth-model flight.

    Args:
        scenario: the scenario (see :func:`~rocket_ads.simulation.scenario.load_scenario`).
        seed: overrides ``scenario.seed`` when given.

    Returns:
        :class:`~rocket_ads.flight.FlightData` with raw gyro ``(N, 3)`` [rad/s], TAM ``(M, 3)``
        [nT], sun centroids ``(K,)`` [px], 10 Hz geodetic fixes, :class:`Truth` (attitude and
        rate at the gyro stamps, the 26 calibration values) and ``meta`` (scenario name, seed,
        scenario dict, counts, trajectory facts).  Deterministic for a seed.
    """
    return simulate_with_details(scenario, seed)[0]
