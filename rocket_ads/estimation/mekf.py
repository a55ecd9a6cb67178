"""The 29-state multiplicative extended Kalman filter (MODEL.md sections 3-6, paper P-37..40).

State (error state, :mod:`rocket_ads.estimation.state`): ``x = [da, beta, m_g, m_m, b, m_s]``;
the estimate is the attitude quaternion ``q`` plus the 26 calibration parameters ``cal``.

One change of coordinates from MODEL.md (:mod:`rocket_ads.estimation.coordinates`): the three
TAM-bias slots hold the bias in output axes ``c = Sm b``, so the TAM rows are ``Sm [u x]``,
``Gamma_m(u)``, ``I3`` (``u = A(q) B_eci``) instead of ``Sm [u x]``, ``Gamma_m(u + b)``, ``Sm``:
the same measurement model, linear in ``(m_m, c)`` jointly.  In ``b`` the TAM axes' spin means
(``b_z + rzx (u_x + b_x)`` and the like) are curved in the poorly observed axial bias and
misalignments, and the EKF wrote those second-order terms into the estimate early in the
flight: matched-model Monte Carlo (IMEF, 25 runs, calibration drawn from the prior) filter /
smoother NEES 38.4 / 37.6 in ``b``, 35.6 / 31.7 in ``c`` (31.9 / 31.7 with the second-order
covariance of the conversion to ``b``), band 26.1-32.1; attitude accuracy unchanged (the
standard flights' mean errors within 0.002 deg).  The prior ``cal0``, ``P0`` is given in
MODEL.md's coordinates and converted (:meth:`FilterConfig.internal_prior`); ``FilterResult``
and the state record hold the internal coordinates, and every reported calibration goes
through :func:`rocket_ads.estimation.coordinates.to_model`.

Events and steps
----------------
The gyro, TAM and DSS stamps are merged into one sorted list of distinct stamps, the filter
*steps* (each sensor's samples are sorted by stamp first, so arrival order does not matter).
At step ``k`` (stamp ``t_k``):

1. the a-priori estimate ``q-_k, cal-_k`` and ``P-_k`` are at ``t_k``;
2. a gyro sample at ``t_k`` becomes the *held* rate ``w~`` (zero-order hold: the rate of the
   latest gyro sample at or before ``t``, the propagation of P-37);
3. every TAM reading at ``t_k`` (joint 3-row update), then every DSS reading at ``t_k``
   (1 row), is processed.  All rows are linearised at the a-priori estimate and processed
   sequentially, ``nu = z - h(x-) - H dx`` with ``dx`` the update accumulated so far at this
   step, which equals the joint update of P-38 with ``R = diag(s_DSS^2, s_TAM^2 I3)``:

       U = P H^T,  S = H U + R,  K = U S^-1,  dx += K nu,
       P <- P - K U^T - U K^T + K S K^T

   (the Joseph form ``(I-KH) P (I-KH)^T + K R K^T`` expanded, O(n^2 m): symmetric by
   construction and, like the Joseph form, insensitive to first order to errors in ``K``);
4. fold-in (P-39, 40): ``q+ = normalize(q- + 1/2 Xi(q-) dx[0:3])``, ``cal+ = cal- + dx[3:]``;
   ``w_hat+ = w~ + Gamma_g(w~) m_g+ - beta+``;
5. propagation to ``t_{k+1}`` with ``dT = (t_{k+1} - t_k) 1e-9`` and the held rate: the exact
   ``q-_{k+1} = exp(1/2 Omega(w_hat+) dT) q+_k`` (:func:`rocket_ads.attitude.propagation_matrix`)
   and ``P-_{k+1} = Phi_k P+_k Phi_k^T + Q_k`` with the structured ``Phi_k``, ``Q_k`` of
   :mod:`.discretization` (only rows 0-2 of ``Phi`` differ from the identity: 3 n^2 work).

A measurement between two gyro samples is thus processed at its own stamp, after a
propagation with the held rate.  Measurements after the last gyro stamp are dropped.

Start and re-initialisation
---------------------------
The filter starts at the first valid sun reading: :func:`initializer.initialize` with the TAM
reading nearest in time (rotated to the sun stamp with the held raw rate,
``b(t_s) = exp(-[w~ x] (t_s - t_m)) b(t_m)``) and the reference field at the TAM stamp.  The
initial covariance is diagonal per state group, except the attitude block, which is
``s_perp^2 I + (s_field^2 - s_perp^2) bb bb^T``: the start is known well across the measured
field direction ``bb`` and poorly about it (MODEL.md section 8).

During the first ``reinit_check_s`` seconds after a start (longer until the first window is
complete, up to ``WATCH_MAX`` times it: :func:`watching`), after every ``reinit_window`` sun
readings (non-overlapping windows, so the false-alarm rate per start stays near
``alpha x windows``) the combined NIS of the steps with a sun reading (TAM + DSS, 4 degrees of
freedom) is handed to :func:`initializer.bad_start` (windowed mean above the chi-square bound
``chi2.ppf(1 - reinit_alpha, 4 window) / window`` -- 6.24 for ``window = 20``,
``alpha = 1e-3`` -- or growing over three windows).  On a bad start the filter
re-initialises on the next sun reading and starts over from there (the result holds the
steps from the final start on); after ``max_reinit`` re-initialisations the last start is
kept.

Inactive states
---------------
``FilterConfig.active`` masks states out (e.g. the 6-state baseline
:meth:`FilterConfig.six_state`): they are held at their initial value (nominal zero) with zero
covariance and zero process noise, so their rows and columns of ``P`` stay exactly zero and no
update reaches them.  Consumers inverting ``P`` (the smoother) must use the active sub-block.

Implementations
---------------
The per-step loop is a ``numba`` kernel (``@njit(cache=True)``) calling the sensors' per-sample
kernels (``gyro.corrected_rate_1``, ``magnetometer.tam_predict_jac_1``,
``sun_sensor.dss_predict_jac_1``) and :func:`discretization.discretize_1`.
``run_filter(..., reference=True)`` runs a plain numpy loop (vectorised sensor models, dense
``Phi``/``Q`` from :func:`discretization.discretize`, the literal Joseph form) used as the test
oracle.

Memory per step (float64): ``P_plus`` 6728 B, ``sens_plus`` 696 B, ``phi_top`` and
``q_top`` 696 B each, ``q_diag`` 208 B, ``q/cal`` minus/plus 480 B, ``dx_plus`` 232 B,
``w_hat`` 24 B, stamps and indices 17 B: about 9.8 kB per step (0.46 GB for the 47,000 steps
of IMEF from first sun).

Units: rad, rad/s, nT, px throughout (with nT the covariance's condition number is ~1e13;
float64 and the Joseph-type update handle it without scaling).

Tuning notes (MODEL.md section 11) -- see :class:`FilterConfig` and ``config/estimator.yaml``:

* the reference field error of the truth model (50 nT bias + Gauss-Markov drift) is not in the
  filter's model: the TAM bias is given a random walk of 5 nT/sqrt(s) and the TAM ``R`` is
  inflated from 190 to 300 nT, which keeps the filter consistent and is markedly more
  accurate (the body-axes image of an ECI field error spins with the rocket);
* the TAM scale factors still absorb the field *magnitude* error: on the rich flight (where
  they are observed to ~1e-5) ``lm_x..lm_z`` end tens of sigma off the truth;
* the gyro scale and misalignment states multiply the noisy measured rate: when the per-sample
  gyro noise exceeds the transverse motion (IMEF before 240 s) the products
  ``Gamma_g(w~) m_g`` are dominated by noise; ``lg_y``, ``lg_z`` then drift along a nearly
  unobservable direction (measured on IMEF seed 1: to -0.19 vs +0.009/+0.012 true, -12 sigma,
  at 240 s; back within 1-3 sigma at 300 s after the coning grows).  The drift vanishes in a
  simulation with small transverse gyro noise and does not go away with a regressor that
  excludes the sample's own noise (``gyro_regressor`` ``previous`` / ``neighbors``).  It is
  errors in variables all the same, in the noise's *integral*: the columns carry the noise
  whose integral is the attitude's random walk.  A regressor from the first pass's smoothed
  attitude removes most of it (``gyro_regressor: smoothed``, postflight:
  :func:`rocket_ads.estimation.pilot.smoothed_regressor`; physical-gyro IMEF Monte Carlo
  filter NEES 341 -> 56, ``benchmarks/gyro_regressor.py``); the smoother's attitude was
  hardly affected by the drift (the biases compensate), and is not improved by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.attitude import (
    attitude_matrix,
    fold_in,
    normalize,
    propagate,
)
from rocket_ads.estimation import initializer as _init
from rocket_ads.estimation.coordinates import to_internal
from rocket_ads.estimation.discretization import assemble, discretize, discretize_1
from rocket_ads.estimation.state import (
    CAL_B,
    CAL_BETA,
    CAL_MG,
    CAL_MM,
    CAL_MS,
    MS,
    N_CAL,
    N_STATE,
)
from rocket_ads.estimation.validation import VALIDATION_PARAMS
from rocket_ads.flight import FlightData
from rocket_ads.sensors.gyro import (
    GYRO_SAMPLES,
    HOLE_VAR_CAP,
    bridge_rates,
    corrected_rate,
    corrected_rate_1,
    hold_change_density,
    interval_rates,
    lost_holes,
    measured_hole_variances,
)
from rocket_ads.sensors.magnetometer import (
    sm_matrix,
    tam_field_jac_1,
    tam_field_jacobian,
    tam_jacobian_output,
    tam_predict_jac_1,
    tam_predict_output,
)
from rocket_ads.sensors.sun_sensor import (
    E0_PX,
    dss_jacobian,
    dss_predict,
    dss_predict_jac_1,
    plane_jacobian,
    plane_predict,
    plane_predict_jac_1,
    plane_variance,
    sun_in_sensor,
    t_sb_exact,
)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

_MS0 = MS.start  # first DSS state (numba-friendly constant)

__all__ = [
    "FilterConfig",
    "FilterInputs",
    "FilterResult",
    "Linearisation",
    "StepArrays",
    "step_field_names",
    "InitAttempt",
    "FilterError",
    "prepare_inputs",
    "run_filter",
    "GYRO_REGRESSORS",
    "NODE_INPUT_PARAMS",
    "held_rates",
    "gyro_regressor",
    "kernel_constants",
    "BYTES_PER_STEP",
]

_DEG = math.pi / 180.0

#: Approximate memory of one filter step in a :class:`FilterResult` [bytes].
BYTES_PER_STEP = 8 * (29 * 29 + 29 * 3 + 3 * 29 * 2 + 26 + 2 * (4 + 26) + 29 + 3) + 8 + 8 + 1


class FilterError(RuntimeError):
    """The filter cannot run on these inputs (no usable start, bad arrays)."""


def _vec(n: int, *v: float) -> Any:
    arr = np.array(v, dtype=np.float64)
    return field(default_factory=lambda: np.broadcast_to(arr, (n,)).copy())


#: the values of :class:`FilterConfig` ``gyro_regressor``
GYRO_REGRESSORS = ("raw", "previous", "neighbors", "smoothed")


#: estimator node parameters that are neither :class:`FilterConfig` fields nor the input
#: validation's (``VALIDATION_PARAMS``) but may share its params file
#: (``config/estimator.yaml``): the node's inputs, outputs, topics and timing.
#: :meth:`FilterConfig.from_params` skips them (test: the node declares exactly these more).
NODE_INPUT_PARAMS: tuple[str, ...] = (
    "advance_every", "advance_period_s", "calibration_rate_hz", "calibration_topic",
    "diagnostics_period_s", "diagnostics_topic", "drain", "gps_topic", "idle_timeout_s",
    "imu_topic",
    "input_bag", "mag_topic", "odometry_rate_hz", "odometry_topic", "output_depth",
    "passthrough", "position_extrapolation_s", "position_lookahead", "pre_start_s", "qos",
    "record", "record_storage", "reference_field_sigma",
    "reorder_window_s", "start_q", "start_t_ns", "sun_topic", "trajectory_file",
    "truth_attitude_topic", "truth_calibration_topic", "truth_rate_topic",
    "use_imu_covariance", "use_sim_time",
)  # fmt: skip


@dataclass
class FilterConfig:
    """Tuning and model settings of the MEKF.  Internal units (rad, rad/s, nT, px).

    Every per-group value may be given as a scalar or as one value per element of the group.

    Attributes:
        s_v: gyro rate white noise ``sigma_v`` per axis [rad/sqrt(s)] (P-26), ``(3,)``.
        s_u: gyro-bias random walk [rad/s/sqrt(s)], ``(3,)``.
        s_g: gyro ``m_g`` random walk [rad/sqrt(s), 1/sqrt(s)], ``(6,)``.
        s_m: TAM ``m_m`` random walk [rad/sqrt(s), 1/sqrt(s)], ``(9,)``.  Default 3e-4 on
            ``ryz, rzy, lmy, lmz`` (1e-8 elsewhere): the transverse part of the ECI
            reference-field error spins with the transverse field in body axes, i.e. it
            is a TAM roll ``(ryz - rzy)/2`` and a transverse scale ``(lmy + lmz)/2`` that
            drift with the field error (MODEL.md section 11); the walk lets them follow
            instead of the attitude about the field (imef seeds 1-9: worst filter mean
            error 1.75 -> 1.39 deg, worst smoother 0.80 -> 0.68 deg; see
            ``config/estimator.yaml``).
        s_b: TAM-bias random walk [nT/sqrt(s)], ``(3,)`` (MODEL.md section 11: ~5 nT/sqrt(s)
            keeps the filter consistent despite the truth-only reference-field error).
        s_s: DSS ``m_s`` random walk [rad/sqrt(s) x3, px/sqrt(s) x2], ``(5,)``.
        s_tam: TAM measurement 1-sigma per axis [nT].  Default 300: the sensor's 190 nT
            inflated for the reference-field error of MODEL.md section 11 (its transverse
            part spins with the rocket in body axes, so the TAM-bias walk cannot absorb it);
            measured on seeds 1-3 it lowers the IMEF mean error from 1.52 to ~1.05 deg and
            also helps rich and caper.
        s_dss: DSS white noise [px].
        sig0_da_field: initial attitude 1-sigma about the measured field direction [rad].
        sig0_da: initial attitude 1-sigma across the field direction [rad].
        sig0_beta: initial gyro-bias 1-sigma [rad/s], ``(3,)``.
        sig0_mg: initial ``m_g`` 1-sigma [rad x3, 1 x3], ``(6,)``.
        sig0_mm: initial ``m_m`` 1-sigma [rad x3, 1 x3, rad x3], ``(9,)``.
        sig0_b: initial TAM-bias 1-sigma [nT], ``(3,)``.
        sig0_ms: initial ``m_s`` 1-sigma [rad x3, px x2], ``(5,)``.
        cal0: initial calibration estimate (state order), ``(26,)``; nominal zero.
        active: active-state mask, ``(29,)`` bool (attitude states must be active).
        T0: nominal DSS mounting (sensor <- body), ``(3, 3)``.
        e0: nominal pinhole height [px].
        tam_gate: reject a TAM reading whose NIS (3 dof) exceeds this; ``0`` disables.
        dss_gate: reject a DSS reading whose NIS (1 dof) exceeds this; ``0`` disables.
        reinit_check_s: how long after a start the NIS is watched [s]; ``0`` disables
            re-initialisation.
        reinit_window: sun readings per NIS window of :func:`initializer.bad_start`.
        reinit_alpha: false-alarm probability per window of the bad-start test.
        reinit_threshold: explicit windowed-mean NIS threshold (``0`` = the chi-square bound).
        max_reinit: maximum number of re-initialisations.
        init_margin_deg: plane-tolerance margin of the initializer [deg].
        init_grid_deg: ``phi`` grid spacing of the initializer [deg].
        gyro_regressor: the rate ``w_reg`` inside ``Gamma_g`` in ``w_hat = w~ +
            Gamma_g(w_reg) m_g - beta`` and in ``F``: ``"raw"`` (``w_reg = w~_k``, MODEL.md
            2.1 literally, the default), ``"previous"`` (``w~_{k-1}``) or ``"neighbors"``
            (``(w~_{k-1} + w~_{k+1})/2``).  The latter two make the regressor independent of
            the sample's own noise (the extra model error is ``Mg (w~_k - w_reg)``, ~2 % of the
            noise).  Measured on IMEF they do *not* remove the drift of ``lg_y``, ``lg_z``
            while the transverse rate is below the per-sample gyro noise (MODEL.md 11): that
            drift is driven by the realised transverse gyro noise (it vanishes when the
            simulated y/z noise is made small) along a nearly unobservable direction
            (``lg_y w~_y`` vs ``beta_y`` while ``w~_y`` is almost constant), and it is
            undone once the coning grows.  ``"smoothed"`` (postflight, with
            ``relinearise``): the first pass's clean reading, blended with the raw one by the
            reading's reliability (:func:`rocket_ads.estimation.pilot.smoothed_regressor`).
            The clean reading lacks the low-frequency part of the noise that the attitude
            integrates: the errors in variables are in the noise's integral, not in the
            sample, which is why ``previous`` / ``neighbors`` do not help.  The first pass's
            :class:`Linearisation` carries it; ``raw`` wherever none supplies it (the pilot,
            the first pass, a single pass, the live node).  It is the right model for white
            noise in the gyro's *output* (a physical rate gyro, the simulator's default
            ``gyro.noise_form: sensor``) and the wrong one for rate noise the body really
            undergoes (``process``, the matched-model Monte Carlo's), where MODEL.md's raw
            regressor is exact: IMEF 25 runs, calibration drawn from the prior, filter /
            smoother NEES 31.0 / 30.4 -> 355 / 53.  Hence off by default.
        gyro_sample: what a gyro reading stands for (:data:`rocket_ads.sensors.gyro.
            GYRO_SAMPLES`).  ``"hold"`` (default; the paper's P-37 and the standard simulated
            flights, whose truth is propagated that way): the reading's rate is held over
            the interval from its stamp to the next.  ``"instantaneous"``: the reading is the
            body rate at its stamp (a sampled continuous rate, as a real rocket's);
            ``"mean"``: the mean rate over the interval that ends at its stamp (a delta-angle
            or averaging IMU).  Those two hold the two-sample rate of
            :func:`rocket_ads.sensors.gyro.interval_rates` over each interval instead (the
            streaming filter takes a sample as final once its successor is).  The wrong
            choice shows in no innovation statistic on a spinner (the roll lag is absorbed
            by the TAM / DSS misalignment states) but costs degrees:
            ``benchmarks/gyro_sample.py``.  With either, the state record's and the
            products' ``w~`` and rates are the interval rates (the mean over ``[t_k,
            t_{k+1}]``).  Needs ``gyro_regressor`` ``raw`` or ``smoothed``.
        gyro_sample_max_dt_s: with ``"instantaneous"`` / ``"mean"``, a gyro interval longer
            than this is a gap and holds its reading [s].
        pilot_window_s: postflight two-pass start (:mod:`rocket_ads.estimation.pilot`): a
            pilot filter + smoother over this many seconds after the first valid sun reading
            gives the start attitude of the run; ``0`` = off (the initializer's start, the
            default here; ``config/estimator.yaml`` sets 60 s for ``rocket-ads estimate`` /
            ``process`` and the node's ``input_bag`` path; the live node ignores it).
        relinearise: postflight relinearised second pass
            (:func:`rocket_ads.estimation.pilot.filter_flight`): a first pass (filter + RTS
            smoother over the whole flight) gives the calibration at which the TAM, DSS and
            sun-plane rows of the run are evaluated (:class:`Linearisation`); the predictions,
            the attitude in the rows and the propagation stay at the running estimate.  Off
            here (a single pass); ``config/estimator.yaml`` and the node switch it on for
            ``rocket-ads estimate`` / ``process`` and the ``input_bag`` path (the live node
            cannot look ahead and ignores it).
        held_noise: the gyro noise of a held reading over a longer interval than the
            nominal one (a lost telemetry frame, a dropped sample): the reading's one sample
            of noise lasts the whole interval, so the gyro block of ``Q`` is the continuous
            model's times the factor of :func:`hold_noise_scale` (exactly 1 unless a reading
            is held longer than the nominal interval, so regular data gives MODEL.md 4's
            numbers to the bit).
            ``False`` = MODEL.md 4 literally, which makes the filter over-confident after
            losses (IMEF with 5 % of its readings lost in 50 ms bursts: smoother 1.42 deg,
            74 % in 3-sigma, against 0.55 deg, 98 %).
        gyro_bridge_s: the rate held over a hole in the gyro readings -- an interval longer
            than 1.5 nominal ones and at most this long [s] (lost telemetry frames) -- is the
            constant rate of the rotation a least-squares cubic through the readings on both
            sides gives over it (:func:`rocket_ads.sensors.gyro.bridge_rates`; the state
            record's and the products' ``w~`` at that step are that rate), instead of the
            last reading; ``0`` = hold the reading.  Regular data has no hole and gives the
            same numbers to the bit.  With holes it is what makes losses affordable on
            moving rates (``benchmarks/frame_losses.py``: CAPER with 5 % of its readings lost
            in 0.5 s bursts, smoother 2.84 -> 0.27 deg; RICH 128 -> 0.59 deg).  A hole of
            more than about 39 lost readings, where the fit's noise would be 6 times a held
            reading's, holds the reading.  The streaming
            filter then takes a gyro reading as final once the next
            :data:`rocket_ads.sensors.gyro.BRIDGE_NODES` + 1 readings are in.  With
            ``held_noise`` the attitude noise over a bridged hole also takes the bridge's
            error measured on trial holes before it
            (:func:`rocket_ads.sensors.gyro.hole_variances`).
        reacquire_deg: a gyro hole over which the attitude becomes more uncertain than
            this on some axis -- held over: by the rate's change measured before it;
            bridged: by the bridge's own error on its trial holes
            (:func:`rocket_ads.sensors.gyro.lost_holes`; RICH's roll oscillation over
            lost frames) -- is lost: at the first step after it the attitude is the
            initializer's at the first sun reading after it (:func:`reacquire_at` decides,
            :func:`fix_attitude` with the filter's calibration sets it), turned back with the
            gyro (:func:`back_to`; its covariance also the gyro's noise over the turn,
            :func:`back_variance`), the calibration kept, no correlation between them, and
            the transition across the hole gets :data:`RESET_VAR` on the attitude
            (:attr:`FilterResult.reacquired`).  No sun reading within
            :func:`reacquire_limit`: a lost stretch from the hole's end, without updates
            (:class:`LostStretch`), until a later sun reading re-acquires the attitude at
            its own step [deg]; ``0`` = never.
        dss_plane_window: the sun-plane pseudo-measurement
            (:func:`rocket_ads.sensors.sun_sensor.plane_predict`): after each used sun
            reading, a scalar update with ``0 = s_y + v``, ``v`` uniform over the sun's motion
            across the sensor plane in ``dss_plane_window`` gyro intervals (``1`` = the reading
            is stamped at the gyro sample nearest the crossing, as the simulator and the
            paper do); not in the paper's model (MODEL.md 5 has the centroid only, which sees
            the spin phase only to second order); ``0`` = off (MODEL.md's model).  Not in
            ``step_nis`` / ``step_dof`` nor in the DSS innovations (its update is in
            ``dx_plus`` and ``P_plus``).
        dss_plane_floor_deg: 1-sigma added to the plane pseudo-measurement [deg].
    """

    s_v: F64 = _vec(3, 1.4 * _DEG, 0.3 * _DEG, 0.3 * _DEG)
    s_u: F64 = _vec(3, 1e-7)
    s_g: F64 = _vec(6, 1e-8)
    s_m: F64 = _vec(9, 1e-8, 1e-8, 3e-4, 1e-8, 3e-4, 3e-4, 1e-8, 1e-8, 3e-4)
    s_b: F64 = _vec(3, 5.0)
    s_s: F64 = _vec(5, 1e-8, 1e-8, 1e-8, 1e-5, 1e-4)
    s_tam: float = 300.0
    s_dss: float = 1.5
    sig0_da_field: float = 10.0 * _DEG
    sig0_da: float = 3.0 * _DEG
    sig0_beta: F64 = _vec(3, 1.5 * _DEG)
    sig0_mg: F64 = _vec(6, 1.0 * _DEG, 1.0 * _DEG, 1.0 * _DEG, 0.02, 0.02, 0.02)
    sig0_mm: F64 = _vec(
        9, 2.0 * _DEG, 2.0 * _DEG, 2.0 * _DEG, 5e-3, 5e-3, 5e-3, 2.0 * _DEG, 2.0 * _DEG, 2.0 * _DEG
    )
    sig0_b: F64 = _vec(3, 300.0)
    sig0_ms: F64 = _vec(5, 1.0 * _DEG, 1.0 * _DEG, 1.0 * _DEG, 5.0, 40.0)
    cal0: F64 = _vec(26, 0.0)
    active: B8 = field(default_factory=lambda: np.ones(N_STATE, dtype=bool))
    T0: F64 = field(default_factory=lambda: np.eye(3))
    e0: float = E0_PX
    tam_gate: float = 0.0
    dss_gate: float = 0.0
    reinit_check_s: float = 20.0
    reinit_window: int = 20
    reinit_alpha: float = 1e-3
    reinit_threshold: float = 0.0
    max_reinit: int = 5
    init_margin_deg: float = 3.0
    init_grid_deg: float = 0.01
    gyro_regressor: str = "raw"
    gyro_sample: str = "hold"
    gyro_sample_max_dt_s: float = 0.25
    pilot_window_s: float = 0.0
    relinearise: bool = False
    dss_plane_window: float = 1.0
    dss_plane_floor_deg: float = 0.05
    held_noise: bool = True
    gyro_bridge_s: float = 2.0
    reacquire_deg: float = 30.0

    _SIZES = {
        "s_v": 3, "s_u": 3, "s_g": 6, "s_m": 9, "s_b": 3, "s_s": 5,
        "sig0_beta": 3, "sig0_mg": 6, "sig0_mm": 9, "sig0_b": 3, "sig0_ms": 5, "cal0": 26,
    }  # fmt: skip

    def __post_init__(self) -> None:
        for name, n in self._SIZES.items():
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.ndim == 0:
                v = np.full(n, float(v))
            if v.shape != (n,):
                raise ValueError(f"FilterConfig.{name} must have {n} elements, got {v.shape}")
            if not np.all(np.isfinite(v)) or (name != "cal0" and np.any(v < 0.0)):
                raise ValueError(f"FilterConfig.{name} must be finite and non-negative: {v}")
            setattr(self, name, v)
        act = np.asarray(self.active, dtype=bool).reshape(-1)
        if act.shape != (N_STATE,):
            raise ValueError(f"FilterConfig.active must have 29 elements, got {act.shape}")
        if not act[0:3].all():
            raise ValueError("FilterConfig.active: the attitude states 0-2 must be active")
        self.active = act
        if self.gyro_regressor not in GYRO_REGRESSORS:
            raise ValueError(
                f"FilterConfig.gyro_regressor must be one of {', '.join(GYRO_REGRESSORS)}, "
                f"got {self.gyro_regressor!r}"
            )
        if self.gyro_sample not in GYRO_SAMPLES:
            raise ValueError(
                f"FilterConfig.gyro_sample must be one of {', '.join(GYRO_SAMPLES)}, "
                f"got {self.gyro_sample!r}"
            )
        if self.gyro_sample != "hold" and self.gyro_regressor not in ("raw", "smoothed"):
            raise ValueError(
                f"FilterConfig.gyro_sample {self.gyro_sample!r} needs gyro_regressor 'raw' or "
                f"'smoothed', got {self.gyro_regressor!r}"
            )
        if not (math.isfinite(float(self.gyro_sample_max_dt_s)) and self.gyro_sample_max_dt_s > 0):
            raise ValueError(
                f"FilterConfig.gyro_sample_max_dt_s must be > 0, got {self.gyro_sample_max_dt_s}"
            )
        self.gyro_sample_max_dt_s = float(self.gyro_sample_max_dt_s)
        T0 = np.asarray(self.T0, dtype=np.float64)
        if T0.shape != (3, 3) or not np.allclose(T0 @ T0.T, np.eye(3), atol=1e-9):
            raise ValueError("FilterConfig.T0 must be a 3x3 rotation matrix")
        self.T0 = T0
        for name in ("relinearise", "held_noise"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(
                    f"FilterConfig.{name} must be true or false, got {getattr(self, name)!r}"
                )
            setattr(self, name, bool(getattr(self, name)))
        for name in ("pilot_window_s", "dss_plane_window", "dss_plane_floor_deg", "gyro_bridge_s",
                     "reacquire_deg"):  # fmt: skip
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"FilterConfig.{name} must be finite and >= 0")
        for name in ("s_tam", "s_dss", "sig0_da_field", "sig0_da", "e0"):
            if not (float(getattr(self, name)) > 0.0):
                raise ValueError(f"FilterConfig.{name} must be positive")

    # ------------------------------------------------------------------ derived arrays
    def qc(self) -> F64:
        """Process-noise spectral densities ``diag(Q~)`` (29,), zero on inactive states."""
        q = np.concatenate([self.s_v, self.s_u, self.s_g, self.s_m, self.s_b, self.s_s]) ** 2
        return np.where(self.active, q, 0.0)

    def p0_cal(self) -> F64:
        """Initial calibration variances (26,), zero on inactive states."""
        v = np.concatenate([self.sig0_beta, self.sig0_mg, self.sig0_mm, self.sig0_b, self.sig0_ms])
        return np.where(self.active[3:], v**2, 0.0)

    def p0(self, bb: ArrayLike | None = None) -> F64:
        """Initial covariance (29, 29).

        Attitude block ``s_perp^2 I + (s_field^2 - s_perp^2) bb bb^T`` with ``bb`` the unit
        measured field (body); ``bb = None`` gives ``s_field^2 I``.  Diagonal elsewhere.
        """
        P = np.zeros((N_STATE, N_STATE))
        if bb is None:
            P[0:3, 0:3] = self.sig0_da_field**2 * np.eye(3)
        else:
            u = np.asarray(bb, dtype=np.float64)
            u = u / np.linalg.norm(u)
            P[0:3, 0:3] = self.sig0_da**2 * np.eye(3) + (
                self.sig0_da_field**2 - self.sig0_da**2
            ) * np.outer(u, u)
        P[3:, 3:] = np.diag(self.p0_cal())
        return P

    def cal_init(self) -> F64:
        """Initial calibration estimate (26,) in MODEL.md's coordinates; inactive states are
        held at it."""
        return np.array(self.cal0, dtype=np.float64)

    def internal_prior(self, bb: ArrayLike | None = None) -> tuple[F64, F64]:
        """``(cal0, P0)`` in the filter's coordinates (TAM bias ``c = Sm b``,
        :func:`rocket_ads.estimation.coordinates.to_internal` of :meth:`cal_init` and
        :meth:`p0`): what the filter starts from."""
        cal, P = to_internal(self.cal_init(), self.p0(bb))
        assert P is not None
        return cal, P

    # ------------------------------------------------------------------ constructors
    @classmethod
    def six_state(cls, **kw: Any) -> FilterConfig:
        """The 6-state baseline: attitude + gyro bias; the other 23 parameters held at zero."""
        act = np.zeros(N_STATE, dtype=bool)
        act[0:6] = True
        kw.setdefault("active", act)
        return cls(**kw)

    def with_changes(self, **kw: Any) -> FilterConfig:
        """A copy with some fields replaced (validated)."""
        return replace(self, **kw)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> FilterConfig:
        """Build from a ROS params-file dict (``config/estimator.yaml``).

        Accepts the whole file (``{"estimator": {"ros__parameters": {...}}}``, or any single
        node name), the ``ros__parameters`` dict, or a flat dict of :class:`FilterConfig`
        fields.  Extra keys: ``mode`` (``"full"`` or ``"six_state"``), ``active`` as a list of
        29 booleans or 0/1, ``T0`` as 9 numbers (row-major) or 3x3, ``T0_euler_deg`` (1-2-3
        Euler angles ``[phi0, theta0, psi0]`` of the mounting, ``T0 = Rotation.from_euler(
        "xyz", angles, degrees=True).as_matrix().T``).  Unknown keys raise ``ValueError``
        except the estimator node's own parameters that share its params file: the input
        validation (:data:`rocket_ads.estimation.validation.VALIDATION_PARAMS`) and
        :data:`NODE_INPUT_PARAMS`, which are skipped.
        """
        p: dict[str, Any] = dict(params)
        if len(p) == 1:
            (only,) = p.values()
            if isinstance(only, dict):
                p = dict(only)
        if "ros__parameters" in p and isinstance(p["ros__parameters"], dict):
            p = dict(p["ros__parameters"])
        names = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {}
        mode = str(p.pop("mode", "full"))
        if mode not in ("full", "six_state"):
            raise ValueError(f"estimator parameter mode must be 'full' or 'six_state', got {mode}")
        euler = p.pop("T0_euler_deg", None)
        legacy = set(p.pop("ignore", None) or [])  # params files before stop 20 listed them
        for key, val in p.items():
            if key in NODE_INPUT_PARAMS or key in VALIDATION_PARAMS or key in legacy:
                continue
            if key not in names:
                raise ValueError(f"unknown estimator parameter {key!r}")
            if key == "T0":
                val = np.asarray(val, dtype=np.float64).reshape(3, 3)
            elif key == "active":
                val = np.asarray(val).astype(bool)
            kw[key] = val
        if euler is not None:
            from scipy.spatial.transform import Rotation

            rot = Rotation.from_euler("xyz", np.asarray(euler, dtype=float), degrees=True)
            kw["T0"] = rot.as_matrix().T
        if mode == "six_state":
            return cls.six_state(**kw)
        return cls(**kw)


@dataclass
class FilterInputs:
    """Sensor inputs and reference vectors, as arrays (each sensor with its own stamps).

    Attributes:
        gyro_t_ns: gyro stamps (int64 ns UTC), ``(N,)``; ``gyro``: raw rates [rad/s], ``(N, 3)``.
        mag_t_ns: TAM stamps ``(M,)``; ``mag``: raw readings [nT] ``(M, 3)``; ``B_eci``:
            reference field at the TAM stamps [nT], ``(M, 3)``.
        sun_t_ns: DSS stamps ``(K,)``; ``sun``: centroids [px] ``(K,)``; ``S_eci``: unit sun
            vector at the DSS stamps ``(K, 3)``; ``sun_ok``: optional validity ``(K,)``.
    """

    gyro_t_ns: I64
    gyro: F64
    mag_t_ns: I64
    mag: F64
    B_eci: F64
    sun_t_ns: I64
    sun: F64
    S_eci: F64
    sun_ok: B8 | None = None

    def __post_init__(self) -> None:
        self.gyro_t_ns = np.asarray(self.gyro_t_ns, dtype=np.int64).reshape(-1)
        self.mag_t_ns = np.asarray(self.mag_t_ns, dtype=np.int64).reshape(-1)
        self.sun_t_ns = np.asarray(self.sun_t_ns, dtype=np.int64).reshape(-1)
        self.gyro = np.asarray(self.gyro, dtype=np.float64).reshape(-1, 3)
        self.mag = np.asarray(self.mag, dtype=np.float64).reshape(-1, 3)
        self.B_eci = np.asarray(self.B_eci, dtype=np.float64).reshape(-1, 3)
        self.sun = np.asarray(self.sun, dtype=np.float64).reshape(-1)
        self.S_eci = np.asarray(self.S_eci, dtype=np.float64).reshape(-1, 3)
        n, m, k = self.gyro_t_ns.size, self.mag_t_ns.size, self.sun_t_ns.size
        for name, a, ln in (
            ("gyro", self.gyro, n),
            ("mag", self.mag, m),
            ("B_eci", self.B_eci, m),
            ("sun", self.sun, k),
            ("S_eci", self.S_eci, k),
        ):
            if a.shape[0] != ln:
                raise ValueError(f"FilterInputs.{name} has {a.shape[0]} rows, stamps {ln}")
        if self.sun_ok is not None:
            self.sun_ok = np.asarray(self.sun_ok, dtype=bool).reshape(-1)
            if self.sun_ok.size != k:
                raise ValueError("FilterInputs.sun_ok must match sun_t_ns")


def prepare_inputs(flight: FlightData, reference: Any = None) -> FilterInputs:
    """Filter inputs of a flight: reference field and sun at the sensor stamps.

    Args:
        flight: the flight's sensor arrays (and position track).
        reference: a ready :class:`rocket_ads.reference.ReferenceModel` (built from the
            flight's position samples when ``None``).

    Returns:
        :class:`FilterInputs`; ``sun_ok`` marks sun readings with the sun not occulted by the
        Earth.
    """
    if reference is None:
        from rocket_ads.reference import ReferenceModel

        reference = ReferenceModel(flight.pos_t_ns, flight.lat_deg, flight.lon_deg, flight.alt_m)
    B = reference.field_eci(flight.mag_t_ns) if flight.mag_t_ns.size else np.zeros((0, 3))
    if flight.sun_t_ns.size:
        S = reference.sun_eci(flight.sun_t_ns)
        ok = reference.sun_visible(flight.sun_t_ns) & np.isfinite(flight.sun)
    else:
        S = np.zeros((0, 3))
        ok = np.zeros(0, dtype=bool)
    return FilterInputs(
        gyro_t_ns=flight.gyro_t_ns,
        gyro=flight.gyro,
        mag_t_ns=flight.mag_t_ns,
        mag=flight.mag,
        B_eci=B,
        sun_t_ns=flight.sun_t_ns,
        sun=flight.sun,
        S_eci=S,
        sun_ok=ok,
    )


@dataclass(frozen=True)
class Linearisation:
    """Calibration at which the filter evaluates its measurement rows, per stamp.

    The filter's TAM, DSS and sun-plane Jacobians depend on the calibration; evaluated at the
    running estimate they take it while it is still far off early in the flight, and those
    linearisation errors stay in the estimate (Monte Carlo: the NEES of the final error is
    high against the covariance exact Jacobians give as well,
    :func:`rocket_ads.analysis.baselines.final_covariance_bound`).  A first pass's smoothed
    calibration is a better point (the iterated-filter idea, for the calibration only).

    The predictions are made affine in the calibration about the same point: the DSS and
    sun-plane predictions are ``h(q, m_s_lin) + H_ms (m_s - m_s_lin)`` with the running
    estimate's ``m_s`` and attitude, so the filter sees a measurement linear in ``m_s`` and
    the second-order terms of the running estimate's early errors (``de`` times the
    ``theta_s`` error, ``theta_s`` squared: ~1 px against a spin-mean combination known to
    0.04 px) are not written into the estimate.  The TAM prediction is affine in
    ``(m_m, c)`` already (the filter's ``c = Sm b``, :mod:`rocket_ads.estimation.coordinates`).
    Measured (matched-model Monte Carlo, 25 runs, calibration drawn from the prior): IMEF
    filter / smoother NEES 31.9 / 31.7 -> 31.0 / 30.4 (94 % / 100 % of the flight inside the
    band 26.1-32.1); the standard flights' mean errors within 0.02 deg per flight.

    With ``gyro_regressor="smoothed"`` it also carries the first pass's ``Gamma_g`` regressor
    per gyro sample (:func:`rocket_ads.estimation.pilot.smoothed_regressor`), which the batch
    and the streaming filter take for the samples it lists.

    Attributes:
        t_ns: stamps, increasing ``(L,)``.
        cal: calibration at each stamp (state order, the filter's coordinates) ``(L, 26)``.
        gyro_t_ns: gyro stamps of the regressor table, increasing ``(G,)``, or ``None``.
        gyro_reg: the regressor at those stamps [rad/s] ``(G, 3)``, or ``None``.
    """

    t_ns: I64
    cal: F64
    gyro_t_ns: I64 | None = None
    gyro_reg: F64 | None = None

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(np.asarray(self.t_ns, dtype=np.int64))
        c = np.ascontiguousarray(np.asarray(self.cal, dtype=np.float64))
        if t.ndim != 1 or t.size == 0 or c.shape != (t.size, N_CAL):
            raise ValueError("Linearisation: t_ns (L,) with L > 0 and cal (L, 26) required")
        if np.any(np.diff(t) < 0) or not np.all(np.isfinite(c)):
            raise ValueError("Linearisation: stamps must increase and cal be finite")
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "cal", c)
        if (self.gyro_t_ns is None) != (self.gyro_reg is None):
            raise ValueError("Linearisation: gyro_t_ns and gyro_reg go together")
        if self.gyro_t_ns is not None:
            gt = np.ascontiguousarray(np.asarray(self.gyro_t_ns, dtype=np.int64))
            gr = np.ascontiguousarray(np.asarray(self.gyro_reg, dtype=np.float64))
            if gt.ndim != 1 or gr.shape != (gt.size, 3):
                raise ValueError("Linearisation: gyro_t_ns (G,) and gyro_reg (G, 3) required")
            if np.any(np.diff(gt) <= 0) or not np.all(np.isfinite(gr)):
                raise ValueError(
                    "Linearisation: gyro stamps must strictly increase, the regressor be finite"
                )
            object.__setattr__(self, "gyro_t_ns", gt)
            object.__setattr__(self, "gyro_reg", gr)

    def regressor_at(self, t_ns: ArrayLike, raw: ArrayLike) -> F64:
        """The ``Gamma_g`` regressor of gyro samples with stamps ``t_ns`` ``(n,)`` and readings
        ``raw`` ``(n, 3)``: the table's where it lists the stamp, else ``raw``."""
        out = np.array(raw, dtype=np.float64, copy=True)
        if self.gyro_t_ns is None or self.gyro_reg is None or out.shape[0] == 0:
            return out
        t = np.asarray(t_ns, dtype=np.int64)
        i = np.clip(np.searchsorted(self.gyro_t_ns, t), 0, self.gyro_t_ns.size - 1)
        hit = self.gyro_t_ns[i] == t
        out[hit] = self.gyro_reg[i[hit]]
        return out

    def at(self, t_ns: ArrayLike) -> F64:
        """The calibration of the latest stamp at or before each of ``t_ns`` (the first
        before the first stamp), ``(S, 26)``."""
        i = np.searchsorted(self.t_ns, np.asarray(t_ns, dtype=np.int64), side="right") - 1
        return np.ascontiguousarray(self.cal[np.clip(i, 0, self.t_ns.size - 1)])


@dataclass
class InitAttempt:
    """One (re-)initialisation: stamp, initializer residual, and why it ended."""

    t_ns: int
    sun_index: int
    residual_px: float
    outcome: str  # "accepted", "bad start", "init failed"


@dataclass
class StepArrays:
    """The per-step and per-measurement arrays of a forward pass (``S`` steps).

    Shared by :class:`FilterResult`, the streaming driver's chunks and the state record's
    reader, so the field list is written once; see :class:`FilterResult` for each field.
    """

    t_ns: I64
    is_gyro: B8
    gyro_index: I64
    q_minus: F64
    cal_minus: F64
    q_plus: F64
    cal_plus: F64
    dx_plus: F64
    P_plus: F64
    sens_plus: F64
    phi_top: F64
    q_top: F64
    q_diag: F64
    w_hat: F64
    step_nis: F64
    step_dof: I64
    tam_t_ns: I64
    tam_step: I64
    tam_nu: F64
    tam_S: F64
    tam_nis: F64
    tam_used: B8
    dss_t_ns: I64
    dss_step: I64
    dss_nu: F64
    dss_S: F64
    dss_nis: F64
    dss_used: B8


def step_field_names() -> tuple[str, ...]:
    """The :class:`StepArrays` field names (what a chunk or record row carries)."""
    return tuple(f.name for f in fields(StepArrays))


@dataclass
class FilterResult(StepArrays):
    """Output of :func:`run_filter`: arrays over the ``S`` steps from the (final) start on.

    Attributes:
        t_ns: step stamps (int64 ns UTC), ``(S,)``.
        is_gyro: True where a gyro sample has this stamp, ``(S,)``.
        gyro_index: index (into the *input* gyro arrays) of the held gyro sample, ``(S,)``.
        q_minus, cal_minus: a-priori estimate at step k, ``(S, 4)``, ``(S, 26)``.
        q_plus, cal_plus: a-posteriori estimate at step k, ``(S, 4)``, ``(S, 26)``.
        dx_plus: the update ``K nu`` made at k (zero where none), ``(S, 29)``.
        P_plus: a-posteriori covariance, ``(S, 29, 29)``.
        sens_plus: a-posteriori sensitivity ``D = d(error)/dc`` of the error state to a
            constant offset ``c`` [nT] of the reference field in ECI (which the filter does
            not estimate; MODEL.md 10), ``(S, 29, 3)`` [rad/nT, ...]: a consider covariance
            ``P + sigma_c^2 D D^T`` bounds the error with a field error of ``sigma_c`` per
            axis.  Propagated ``D- = Phi D+``, updated ``D+ = D- - K (H D- + H_c)``
            (``H_c = Sm A(q)`` on TAM rows, 0 on sun rows); 0 at the start and, on the
            attitude rows, at a re-acquisition.  NaN in a record without it.
        phi_top: rows 0-2 of ``Phi_k`` (step k -> k+1; last row: ``[I3 0]``), ``(S, 3, 29)``.
        q_top: rows 0-2 of ``Q_k`` (last row zero), ``(S, 3, 29)``.
        q_diag: diagonal of the calibration block of ``Q_k``, ``(S, 26)``.
        w_hat: calibrated body rate after the update at k [rad/s], ``(S, 3)``.
        step_nis: total NIS of the updates at step k (``nan`` where none), ``(S,)``;
            ``step_dof``: their number of rows, ``(S,)``.
        tam_t_ns, tam_step, tam_nu (nT), tam_S (nT^2), tam_nis, tam_used: one entry per TAM
            reading processed (after the start), ``(M',)``, ``(M', 3)``, ``(M', 3, 3)``.
        dss_t_ns, dss_step, dss_nu (px), dss_S (px^2), dss_nis, dss_used: per DSS reading.
        active: active-state mask ``(29,)``.
        init_t_ns: stamp of the accepted start; init_residual_px: its initializer residual;
        n_reinit: number of re-initialisations; attempts: every start tried.
        qc: the process-noise spectral densities used ``(29,)``.
        reacquired: the attitudes re-acquired after lost gyro holes
            (``FilterConfig.reacquire_deg``).
        lost_stretches: the lost stretches (:class:`LostStretch`): no sun reading re-acquired the
            attitude within :func:`reacquire_limit` after their hole.
        not_reacquired: the lost holes ``(stamp before, after)`` no sun reading re-acquired
            before the next one (or the end).
    """

    active: B8
    init_t_ns: int
    init_residual_px: float
    n_reinit: int
    attempts: list[InitAttempt]
    qc: F64
    reacquired: list[Reacquisition] = field(default_factory=list)
    lost_stretches: list[LostStretch] = field(default_factory=list)
    not_reacquired: list[tuple[int, int]] = field(default_factory=list)

    @property
    def sigma_plus(self) -> F64:
        """A-posteriori 1-sigma of every state, ``(S, 29)``."""
        d = np.diagonal(self.P_plus, axis1=1, axis2=2)
        return np.sqrt(np.maximum(d, 0.0))

    @property
    def nbytes(self) -> int:
        """Memory held by the per-step arrays [bytes]."""
        return int(
            sum(
                getattr(self, f.name).nbytes
                for f in fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)
            )
        )


# ============================================================================ numba kernel


@numba.njit(cache=True)
def _quat_step(q: F64, w: F64, dt: float) -> None:  # pragma: no cover - numba
    """In place ``q <- exp(1/2 Omega(w) dT) q`` (closed form of attitude.propagation_matrix)."""
    n = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    half = 0.5 * n * dt
    c = math.cos(half)
    if half < 1e-6:
        s = 0.5 * dt * (1.0 - half * half / 6.0)
    else:
        s = math.sin(half) / n
    wx, wy, wz = w[0], w[1], w[2]
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    # Omega(w) q
    o0 = wz * q1 - wy * q2 + wx * q3
    o1 = -wz * q0 + wx * q2 + wy * q3
    o2 = wy * q0 - wx * q1 + wz * q3
    o3 = -wx * q0 - wy * q1 - wz * q2
    q[0] = c * q0 + s * o0
    q[1] = c * q1 + s * o1
    q[2] = c * q2 + s * o2
    q[3] = c * q3 + s * o3


@numba.njit(cache=True)
def _att_matrix(q: F64, A: F64) -> None:  # pragma: no cover - numba
    r0, r1, r2, q4 = q[0], q[1], q[2], q[3]
    d = q4 * q4 - (r0 * r0 + r1 * r1 + r2 * r2)
    A[0, 0] = d + 2.0 * r0 * r0
    A[0, 1] = 2.0 * r0 * r1 + 2.0 * q4 * r2
    A[0, 2] = 2.0 * r0 * r2 - 2.0 * q4 * r1
    A[1, 0] = 2.0 * r1 * r0 - 2.0 * q4 * r2
    A[1, 1] = d + 2.0 * r1 * r1
    A[1, 2] = 2.0 * r1 * r2 + 2.0 * q4 * r0
    A[2, 0] = 2.0 * r2 * r0 + 2.0 * q4 * r1
    A[2, 1] = 2.0 * r2 * r1 - 2.0 * q4 * r0
    A[2, 2] = d + 2.0 * r2 * r2


@numba.njit(cache=True)
def _update(
    P: F64,
    H: F64,
    nu: F64,
    r: float,
    m: int,
    dx: F64,
    S_out: F64,
    act: F64,
    gate: float,
    sens: F64,
    Hc: F64,
    hc: bool,
) -> float:  # pragma: no cover - numba
    """Joint update with ``m`` (1 or 3) rows ``H[:m]``, innovation ``nu[:m]``, ``R = r I``.

    ``dx += K nu``; ``P <- P - K U^T - U K^T + K S K^T``; returns the NIS (``S_out`` gets S).
    With ``gate > 0`` a reading whose NIS exceeds ``gate`` is rejected: ``P`` and ``dx`` are
    left untouched (the NIS and ``S`` are still returned).  The consider sensitivity ``sens``
    (29, 3) of the error to a reference-field offset: ``sens <- sens - K (H sens + Hc)``
    (``Hc`` (m, 3) the rows' derivative in the field, used where ``hc``; else 0).
    """
    n = P.shape[0]
    U = np.zeros((n, 3))
    for i in range(n):
        if act[i] == 0.0:
            continue
        for a in range(m):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * H[a, j]
            U[i, a] = acc
    S = np.zeros((3, 3))
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for j in range(n):
                acc += H[a, j] * U[j, b]
            S[a, b] = acc
        S[a, a] += r
    for a in range(m):
        for b in range(a):
            v = 0.5 * (S[a, b] + S[b, a])
            S[a, b] = v
            S[b, a] = v
    Si = np.zeros((3, 3))
    if m == 1:
        Si[0, 0] = 1.0 / S[0, 0]
    else:
        c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
        c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
        c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
        det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
        Si[0, 0] = c00 / det
        Si[1, 0] = c01 / det
        Si[2, 0] = c02 / det
        Si[0, 1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) / det
        Si[1, 1] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) / det
        Si[2, 1] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) / det
        Si[0, 2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) / det
        Si[1, 2] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) / det
        Si[2, 2] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) / det
    for a in range(m):
        for b in range(m):
            S_out[a, b] = S[a, b]
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += nu[a] * Si[a, b] * nu[b]
    if gate > 0.0 and nis > gate:
        return nis
    K = np.zeros((n, 3))
    KS = np.zeros((n, 3))
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += U[i, b] * Si[b, a]
            K[i, a] = acc
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += K[i, b] * S[b, a]
            KS[i, a] = acc
    for i in range(n):
        acc = 0.0
        for a in range(m):
            acc += K[i, a] * nu[a]
        dx[i] += acc
    G = np.zeros((3, 3))
    for a in range(m):
        for c in range(3):
            acc = Hc[a, c] if hc else 0.0
            for j in range(n):
                acc += H[a, j] * sens[j, c]
            G[a, c] = acc
    for i in range(n):
        for c in range(3):
            acc = 0.0
            for a in range(m):
                acc += K[i, a] * G[a, c]
            sens[i, c] -= acc
    for i in range(n):
        if act[i] == 0.0:
            continue
        for j in range(i, n):
            if act[j] == 0.0:
                continue
            acc = 0.0
            for a in range(m):
                acc += -K[i, a] * U[j, a] - U[i, a] * K[j, a] + KS[i, a] * K[j, a]
            v = P[i, j] + acc
            P[i, j] = v
            P[j, i] = v
    return nis


@numba.njit(cache=True)
def _kernel(
    k0: int,
    k1: int,
    step_t: I64,
    step_gyro: I64,
    gyro: F64,
    mag_lo: I64,
    mag_hi: I64,
    mag: F64,
    B_eci: F64,
    sun_lo: I64,
    sun_hi: I64,
    sun: F64,
    S_eci: F64,
    qc: F64,
    r_tam: float,
    r_dss: float,
    T0: F64,
    de_off: float,
    tam_gate: float,
    dss_gate: float,
    plane_dt: float,
    plane_floor: float,
    act: F64,
    gyro_reg: F64,
    q: F64,
    cal: F64,
    P: F64,
    w_meas: F64,
    held: I64,
    q_minus: F64,
    cal_minus: F64,
    q_plus: F64,
    cal_plus: F64,
    dx_plus: F64,
    P_plus: F64,
    phi_top: F64,
    q_top: F64,
    q_diag: F64,
    w_hat_out: F64,
    gyro_index: I64,
    step_nis: F64,
    step_dof: I64,
    tam_nu: F64,
    tam_S: F64,
    tam_nis: F64,
    tam_used: B8,
    dss_nu: F64,
    dss_S: F64,
    dss_nis: F64,
    dss_used: B8,
    lin_cal: F64,
    step_held_t: I64,
    hold_dt_ns: float,
    step_hole_var: F64,
    step_reset: B8,
    sens: F64,
    sens_plus: F64,
) -> None:  # pragma: no cover - numba
    """Run steps ``k0 .. k1-1``; ``q, cal, P, w_meas, held, sens`` carry the a-priori state
    in/out (``sens`` (29, 3): the error's sensitivity to a constant reference-field offset,
    :func:`_update`; ``sens_plus`` (S, 29, 3) gets it after each step's updates).

    ``lin_cal`` ``(S, 26)`` (or ``(0, 26)``: off) is the calibration at which the TAM, DSS and
    sun-plane rows are evaluated (:class:`Linearisation`); predictions use the estimate.
    """
    n = N_STATE
    lin = lin_cal.shape[0] > 0
    HD = np.zeros((3, n))
    msl = np.empty(5)
    S_last = step_t.shape[0] - 1
    A = np.empty((3, 3))
    H = np.zeros((3, n))
    nu = np.zeros(3)
    dx = np.zeros(n)
    Sm = np.zeros((3, 3))
    Hc = np.zeros((3, 3))
    St = np.zeros((3, 3))
    ms = np.empty(5)
    om = np.empty(3)
    qcs = qc.copy()  # qc with the held-reading noise scale on the gyro block
    scale_noise = hold_dt_ns > 0.0 and step_held_t.shape[0] > 0
    hole_noise = scale_noise and step_hole_var.shape[0] > 0
    resets = step_reset.shape[0] > 0
    for k in range(k0, k1):
        for i in range(4):
            q_minus[k, i] = q[i]
        for i in range(N_CAL):
            cal_minus[k, i] = cal[i]
        g = step_gyro[k]
        if g >= 0:
            held[0] = g
            for i in range(3):
                w_meas[i] = gyro[g, i]
        gyro_index[k] = held[0]
        for i in range(n):
            dx[i] = 0.0
        nis_tot = 0.0
        dof = 0
        have_meas = mag_hi[k] > mag_lo[k] or sun_hi[k] > sun_lo[k]
        if have_meas:
            _att_matrix(q, A)
        # ---- TAM (3 rows each)
        for j in range(mag_lo[k], mag_hi[k]):
            ok = True
            for i in range(3):
                if not np.isfinite(mag[j, i]) or not np.isfinite(B_eci[j, i]):
                    ok = False
            if not ok:
                tam_used[j] = False
                tam_nis[j] = np.nan
                continue
            if lin:
                h = tam_predict_jac_1(A, B_eci[j], cal[9:18], cal[18:21], HD)
                tam_predict_jac_1(A, B_eci[j], lin_cal[k, 9:18], lin_cal[k, 18:21], H)
                tam_field_jac_1(A, lin_cal[k, 9:18], Hc)
            else:
                h = tam_predict_jac_1(A, B_eci[j], cal[9:18], cal[18:21], H)
                tam_field_jac_1(A, cal[9:18], Hc)
            for a in range(3):
                acc = 0.0
                for c in range(n):
                    acc += H[a, c] * dx[c]
                nu[a] = mag[j, a] - h[a] - acc
                tam_nu[j, a] = nu[a]
            nis = _update(P, H, nu, r_tam, 3, dx, Sm, act, tam_gate, sens, Hc, True)
            used = not (tam_gate > 0.0 and nis > tam_gate)
            for a in range(3):
                for b in range(3):
                    tam_S[j, a, b] = Sm[a, b]
            tam_nis[j] = nis
            tam_used[j] = used
            if used:
                nis_tot += nis
                dof += 3
        # ---- DSS (1 row each)
        for j in range(sun_lo[k], sun_hi[k]):
            for i in range(3):
                ms[i] = cal[21 + i]
            ms[3] = cal[24]
            ms[4] = cal[25] + de_off
            Hrow = H[0]
            if lin:
                for i in range(3):
                    msl[i] = lin_cal[k, 21 + i]
                msl[3] = lin_cal[k, 24]
                msl[4] = lin_cal[k, 25] + de_off
                # affine in m_s about the linearisation point (see Linearisation)
                h1 = dss_predict_jac_1(A, S_eci[j], msl, T0, Hrow)
                for i in range(5):
                    h1 += Hrow[_MS0 + i] * (ms[i] - msl[i])
            else:
                h1 = dss_predict_jac_1(A, S_eci[j], ms, T0, Hrow)
            # predicted sun in front of the sensor (nominal mounting) and formula defined
            sz = 0.0
            for i in range(3):
                ui = A[i, 0] * S_eci[j, 0] + A[i, 1] * S_eci[j, 1] + A[i, 2] * S_eci[j, 2]
                sz += T0[2, i] * ui
            if not (np.isfinite(h1) and np.isfinite(sun[j]) and sz > 0.0):
                dss_used[j] = False
                dss_nis[j] = np.nan
                dss_nu[j] = np.nan
                continue
            acc = 0.0
            for c in range(n):
                acc += Hrow[c] * dx[c]
            nu[0] = sun[j] - h1 - acc
            dss_nu[j] = nu[0]
            nis = _update(P, H, nu, r_dss, 1, dx, Sm, act, dss_gate, sens, Hc, False)
            used = not (dss_gate > 0.0 and nis > dss_gate)
            dss_S[j] = Sm[0, 0]
            dss_nis[j] = nis
            dss_used[j] = used
            if used:
                nis_tot += nis
                dof += 1
            if used and plane_dt > 0.0:
                # plane pseudo-measurement: the reading's stamp is within +-plane_dt/2 of the
                # sun's crossing of the sensor plane, so s_y = 0 +- |ds_y/dt| plane_dt/2
                # (uniform: variance half^2/3), s = T_sb A(q) S_eci (see FilterConfig)
                for i in range(3):
                    om[i] = w_meas[i] - cal[i]
                sy, r_pl = plane_predict_jac_1(A, S_eci[j], ms, T0, om, plane_dt, plane_floor, Hrow)
                if lin:
                    sy, _ = plane_predict_jac_1(
                        A, S_eci[j], msl, T0, om, plane_dt, plane_floor, Hrow
                    )
                    for i in range(5):
                        sy += Hrow[_MS0 + i] * (ms[i] - msl[i])
                acc = 0.0
                for c in range(n):
                    acc += Hrow[c] * dx[c]
                nu[0] = -sy - acc
                _update(P, H, nu, r_pl, 1, dx, Sm, act, 0.0, sens, Hc, False)
        step_nis[k] = nis_tot if dof > 0 else np.nan
        step_dof[k] = dof
        # ---- fold in
        for i in range(n):
            if act[i] == 0.0:
                dx[i] = 0.0
            dx_plus[k, i] = dx[i]
        if dof > 0:
            r0, r1, r2, q4 = q[0], q[1], q[2], q[3]
            d0, d1, d2 = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
            # q + 1/2 Xi(q) da,  Xi(q) = [q4 I + [rho x]; -rho^T]
            n0 = r0 + q4 * d0 + (r1 * d2 - r2 * d1)
            n1 = r1 + q4 * d1 + (r2 * d0 - r0 * d2)
            n2 = r2 + q4 * d2 + (r0 * d1 - r1 * d0)
            n3 = q4 - (r0 * d0 + r1 * d1 + r2 * d2)
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
            q[0] = n0 / nn
            q[1] = n1 / nn
            q[2] = n2 / nn
            q[3] = n3 / nn
            for i in range(N_CAL):
                cal[i] += dx[3 + i]
        for i in range(4):
            q_plus[k, i] = q[i]
        for i in range(N_CAL):
            cal_plus[k, i] = cal[i]
        for i in range(n):
            for j in range(n):
                P_plus[k, i, j] = P[i, j]
            for c in range(3):
                sens_plus[k, i, c] = sens[i, c]
        # w_hat = w~ + Gamma_g(w_reg) m_g - beta  (w_reg = w~ for gyro_regressor="raw")
        w_reg = gyro_reg[held[0]]
        wh = corrected_rate_1(w_reg, cal[3:9], cal[0:3])
        for i in range(3):
            wh[i] += w_meas[i] - w_reg[i]
        for i in range(3):
            w_hat_out[k, i] = wh[i]
        # ---- propagate to k+1
        if k < S_last:
            dt = (step_t[k + 1] - step_t[k]) * 1e-9
            pt = phi_top[k]
            qt = q_top[k]
            if scale_noise:
                sc = hold_noise_scale(step_t[k], step_t[k + 1], step_held_t[k], hold_dt_ns)
                for i in range(3):
                    qcs[i] = qc[i] * sc
                    if hole_noise:
                        qcs[i] += hold_change_density(
                            step_t[k], step_t[k + 1], step_held_t[k], hold_dt_ns,
                            step_hole_var[k, i],
                        )  # fmt: skip
            if resets:
                for i in range(3):
                    if not scale_noise:
                        qcs[i] = qc[i]
                    if step_reset[k + 1] and dt > 0.0:  # the hole of a re-acquisition
                        qcs[i] += RESET_VAR / dt
            discretize_1(wh, gyro_reg[held[0]], dt, qcs, pt, qt, q_diag[k])
            _quat_step(q, wh, dt)
            # T = Phi_top P  (3 x n); Phi_top non-zero in columns 0..11
            T = np.zeros((3, n))
            for i in range(3):
                for l in range(12):
                    c = pt[i, l]
                    if c != 0.0:
                        for j in range(n):
                            T[i, j] += c * P[l, j]
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for l in range(12):
                        acc += T[i, l] * pt[j, l]
                    P[i, j] = acc
                for j in range(3, n):
                    P[i, j] = T[i, j]
                    P[j, i] = T[i, j]
            for i in range(3):
                for j in range(n):
                    P[i, j] += qt[i, j]
                for j in range(3, n):
                    P[j, i] += qt[i, j]
            for j in range(N_CAL):
                P[3 + j, 3 + j] += q_diag[k, j]
            # sens- = Phi sens+ (rows 0-2; the calibration rows unchanged)
            for i in range(3):
                for c in range(3):
                    acc = 0.0
                    for l in range(12):
                        acc += pt[i, l] * sens[l, c]
                    St[i, c] = acc
            for i in range(3):
                for c in range(3):
                    sens[i, c] = St[i, c]
            # exact symmetry of the attitude block
            for i in range(3):
                for j in range(i):
                    v = 0.5 * (P[i, j] + P[j, i])
                    P[i, j] = v
                    P[j, i] = v
        else:
            for i in range(3):
                for j in range(n):
                    phi_top[k, i, j] = 1.0 if i == j else 0.0
                    q_top[k, i, j] = 0.0
            for j in range(N_CAL):
                q_diag[k, j] = 0.0


# ============================================================================ numpy reference


def _reference_steps(
    k0: int,
    k1: int,
    ev: _Events,
    ca: dict[str, Any],
    st: dict[str, Any],
    out: dict[str, Any],
) -> None:
    """Plain numpy twin of :func:`_kernel` (dense matrices, literal Joseph form)."""
    n = N_STATE
    cfg_arrays = ca
    qc = cfg_arrays["qc"]
    act = cfg_arrays["act"] > 0.0
    T0 = cfg_arrays["T0"]
    de_off = cfg_arrays["de_off"]
    q, cal, P, sens = st["q"], st["cal"], st["P"], st["sens"].copy()
    S_last = ev.step_t.size - 1
    for k in range(k0, k1):
        out["q_minus"][k] = q
        out["cal_minus"][k] = cal
        g = ev.step_gyro[k]
        if g >= 0:
            st["held"][0] = g
            st["w_meas"][:] = ev.gyro[g]
        out["gyro_index"][k] = st["held"][0]
        w_meas = st["w_meas"].copy()
        dx = np.zeros(n)
        nis_tot, dof = 0.0, 0
        m_m, b = cal[CAL_MM], cal[18:21]
        lc = ev.lin_cal[k] if ev.lin_cal.shape[0] else cal  # rows' calibration
        ms_l = lc[CAL_MS].copy()
        ms_l[4] += de_off
        for j in range(ev.mag_lo[k], ev.mag_hi[k]):
            if not (np.all(np.isfinite(ev.mag[j])) and np.all(np.isfinite(ev.B_eci[j]))):
                out["tam_used"][j] = False
                out["tam_nis"][j] = np.nan
                continue
            h = tam_predict_output(q, ev.B_eci[j], m_m, b)
            H = tam_jacobian_output(q, ev.B_eci[j], lc[CAL_MM], lc[18:21])
            nu = ev.mag[j] - h - H @ dx
            out["tam_nu"][j] = nu
            Pa = P.copy()
            Hc = tam_field_jacobian(q, lc[CAL_MM])
            dxa, nis, S, Pn, sn = _ref_update(Pa, H, nu, cfg_arrays["r_tam"], act, dx, sens, Hc)
            out["tam_S"][j] = S
            out["tam_nis"][j] = nis
            used = not (cfg_arrays["tam_gate"] > 0.0 and nis > cfg_arrays["tam_gate"])
            out["tam_used"][j] = used
            if used:
                P, dx, sens = Pn, dxa, sn
                nis_tot += nis
                dof += 3
        for j in range(ev.sun_lo[k], ev.sun_hi[k]):
            ms = cal[CAL_MS].copy()
            ms[4] += de_off
            Hr = dss_jacobian(q, ev.S_eci[j], ms_l, T0)[None, :]
            # affine in m_s about the rows' point (the running estimate without linearisation)
            h1 = float(dss_predict(q, ev.S_eci[j], ms_l, T0)) + float(Hr[0, MS] @ (ms - ms_l))
            sz = float((T0 @ attitude_matrix(q) @ ev.S_eci[j])[2])
            if not (np.isfinite(h1) and np.isfinite(ev.sun[j]) and sz > 0.0):
                out["dss_used"][j] = False
                out["dss_nis"][j] = np.nan
                out["dss_nu"][j] = np.nan
                continue
            nu = np.array([ev.sun[j] - h1]) - Hr @ dx
            out["dss_nu"][j] = nu[0]
            dxa, nis, S, Pn, sn = _ref_update(P.copy(), Hr, nu, cfg_arrays["r_dss"], act, dx, sens)
            out["dss_S"][j] = S[0, 0]
            out["dss_nis"][j] = nis
            used = not (cfg_arrays["dss_gate"] > 0.0 and nis > cfg_arrays["dss_gate"])
            out["dss_used"][j] = used
            if used:
                P, dx, sens = Pn, dxa, sn
                nis_tot += nis
                dof += 1
            if used and cfg_arrays["plane_dt"] > 0.0:
                s_sen = sun_in_sensor(q, ev.S_eci[j], ms[:3], T0)
                r_pl = float(
                    plane_variance(
                        s_sen,
                        w_meas - cal[CAL_BETA],
                        T0,
                        cfg_arrays["plane_dt"],
                        cfg_arrays["plane_floor"],
                    )
                )
                Hp = plane_jacobian(q, ev.S_eci[j], ms_l, T0)[None, :]
                sy = float(plane_predict(q, ev.S_eci[j], ms_l, T0)) + float(Hp[0, MS] @ (ms - ms_l))
                nu_p = np.array([-sy]) - Hp @ dx
                dx, _, _, P, sens = _ref_update(P.copy(), Hp, nu_p, r_pl, act, dx, sens)
        out["step_nis"][k] = nis_tot if dof else np.nan
        out["step_dof"][k] = dof
        dx = np.where(act, dx, 0.0)
        out["dx_plus"][k] = dx
        if dof:
            q = fold_in(q, dx[0:3])
            cal = cal + dx[3:]
        out["q_plus"][k] = q
        out["cal_plus"][k] = cal
        out["P_plus"][k] = P
        out["sens_plus"][k] = sens
        w_reg = ev.gyro_reg[int(st["held"][0])]
        wh = w_meas + (corrected_rate(w_reg, cal[CAL_MG], cal[CAL_BETA]) - w_reg)
        out["w_hat"][k] = wh
        if k < S_last:
            dt = (int(ev.step_t[k + 1]) - int(ev.step_t[k])) * 1e-9
            qck = qc
            if cfg_arrays.get("hold_dt_ns", 0.0) > 0.0 and ev.step_held_t.size:
                qck = qc.copy()
                qck[0:3] *= hold_noise_scale(
                    int(ev.step_t[k]), int(ev.step_t[k + 1]), int(ev.step_held_t[k]),
                    cfg_arrays["hold_dt_ns"],
                )  # fmt: skip
                if ev.step_hole_var.size:
                    for i in range(3):
                        qck[i] += hold_change_density(
                            int(ev.step_t[k]), int(ev.step_t[k + 1]), int(ev.step_held_t[k]),
                            cfg_arrays["hold_dt_ns"], float(ev.step_hole_var[k, i]),
                        )  # fmt: skip
            if ev.step_reset.size and ev.step_reset[k + 1] and dt > 0.0:
                qck = qck.copy()
                qck[0:3] += RESET_VAR / dt
            pt, qt, qd = discretize(wh, w_reg, dt, qck)
            out["phi_top"][k], out["q_top"][k], out["q_diag"][k] = pt, qt, qd
            Phi, Q = assemble(pt, qt, qd)
            q = normalize(propagate(q, wh, dt))
            P = Phi @ P @ Phi.T + Q
            P = 0.5 * (P + P.T)
            sens = Phi @ sens
        else:
            out["phi_top"][k] = np.eye(3, n)
            out["q_top"][k] = 0.0
            out["q_diag"][k] = 0.0
    st["q"][:] = q
    st["cal"][:] = cal
    st["P"][:] = P
    st["sens"][:] = sens


def _ref_update(
    P: F64, H: F64, nu: F64, r: float, act: B8, dx: F64, sens: F64, Hc: F64 | None = None
) -> tuple[F64, float, F64, F64, F64]:
    """Dense update with the literal Joseph form; returns ``(dx_new, nis, S, P_new,
    sens_new)``, ``sens_new = sens - K (H sens + Hc)`` (``Hc`` None: 0)."""
    n = P.shape[0]
    H = np.where(act[None, :], H, 0.0)
    R = r * np.eye(H.shape[0])
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(S, H @ P).T
    K[~act] = 0.0
    IKH = np.eye(n) - K @ H
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    Pn = 0.5 * (Pn + Pn.T)
    nis = float(nu @ np.linalg.solve(S, nu))
    G = H @ sens if Hc is None else H @ sens + Hc
    return dx + K @ nu, nis, S, Pn, sens - K @ G


# ============================================================================ driver


@dataclass
class _Events:
    step_t: I64
    step_gyro: I64
    gyro: F64
    gyro_reg: F64  # rate entering Gamma_g (see FilterConfig.gyro_regressor)
    gyro_orig: I64  # sorted gyro index -> input index
    mag_lo: I64
    mag_hi: I64
    mag: F64
    B_eci: F64
    mag_t: I64
    sun_lo: I64
    sun_hi: I64
    sun: F64
    S_eci: F64
    sun_t: I64
    sun_orig: I64
    sun_step: I64
    #: per-step linearisation calibration (:class:`Linearisation`), ``(S, 26)``; ``(0, 26)``
    #: evaluates the rows at the estimate
    lin_cal: F64 = field(default_factory=lambda: np.zeros((0, N_CAL)))
    #: stamp of the gyro reading held at each step (:func:`hold_noise_scale`), ``(S,)``;
    #: ``(0,)`` = no scaling
    step_held_t: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    #: the rate change ``D`` per axis over the (bridged) hole after the reading held at
    #: each step (:func:`rocket_ads.sensors.gyro.hole_variances`; 0 where none), ``(S, 3)``;
    #: ``(0, 3)`` = none
    step_hole_var: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    #: the steps at which the attitude is re-acquired after a lost hole (the transition
    #: into each gets ``RESET_VAR`` on the attitude), ``(S,)``; ``(0,)`` = none
    step_reset: B8 = field(default_factory=lambda: np.zeros(0, dtype=bool))
    #: the stamps of ``gyro`` (sorted), ``(N,)``
    gyro_t: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    #: the rate change ``D`` over the (bridged) hole after each reading of ``gyro``, ``(N,
    #: 3)``; ``(0, 3)`` = none
    gyro_hole_var: F64 = field(default_factory=lambda: np.zeros((0, 3)))


#: the attitude variance per axis of the transition into a re-acquisition [rad^2]: what
#: the smoother sees of it (the attitude before it tells nothing of the one after)
RESET_VAR = 100.0


def _sorted(t: I64) -> NDArray[np.intp]:
    return np.argsort(t, kind="stable")


def gyro_regressor(gyro: ArrayLike, mode: str) -> F64:
    """The rate ``w_reg`` entering ``Gamma_g`` for each (time-sorted) gyro sample.

    ``"raw"``: ``w~_k`` (MODEL.md 2.1 literally); ``"previous"``: ``w~_{k-1}``;
    ``"neighbors"``: ``(w~_{k-1} + w~_{k+1}) / 2`` (one neighbour at the ends);
    ``"smoothed"``: ``w~_k`` here (the first pass's regressor comes in its
    :class:`Linearisation`).  See :class:`FilterConfig` ``gyro_regressor`` for why.

    Args:
        gyro: raw rates sorted by stamp, ``(N, 3)``.
        mode: one of the above.

    Returns:
        ``(N, 3)``.
    """
    g = np.asarray(gyro, dtype=np.float64)
    if mode not in GYRO_REGRESSORS:
        raise ValueError(
            f"gyro_regressor must be one of {', '.join(GYRO_REGRESSORS)}, got {mode!r}"
        )
    if mode in ("raw", "smoothed") or g.shape[0] < 2:
        return np.ascontiguousarray(g.copy())
    out = np.empty_like(g)
    if mode == "previous":
        out[1:] = g[:-1]
        out[0] = g[0]
    elif mode == "neighbors":
        out[1:-1] = 0.5 * (g[:-2] + g[2:])
        out[0] = g[1]
        out[-1] = g[-2]
    return out


def held_rates(inputs: FilterInputs, config: FilterConfig) -> FilterInputs:
    """The inputs with each gyro reading replaced by the rate the filter holds from its stamp.

    ``config.gyro_sample == "hold"``: the readings (``inputs`` itself unless a hole is
    bridged, ``config.gyro_bridge_s``: :func:`rocket_ads.sensors.gyro.bridge_rates`).
    ``"instantaneous"``, ``"mean"``: the two-sample rates of
    :func:`rocket_ads.sensors.gyro.interval_rates` over the readings in stamp order, holes
    bridged alike (the streaming filter computes the same, sample by sample, once each
    successor -- with the bridge, each of the next ``BRIDGE_NODES + 1`` -- is final).
    """
    return _held_rates(inputs, config)[0]


def _held_rates(inputs: FilterInputs, config: FilterConfig) -> tuple[FilterInputs, I64]:
    """:func:`held_rates` and the bridged holes (indices of the readings in stamp order)."""
    bridge = config.gyro_bridge_s > 0.0
    none = np.zeros(0, dtype=np.int64)
    if (config.gyro_sample == "hold" and not bridge) or inputs.gyro_t_ns.size < 2:
        return inputs, none
    og = _sorted(inputs.gyro_t_ns)
    t, raw = inputs.gyro_t_ns[og], inputs.gyro[og]
    w = interval_rates(t, raw, config.gyro_sample_max_dt_s, config.gyro_sample)
    holes = none
    if bridge:
        holes, rates = bridge_rates(t, raw, config.gyro_bridge_s, config.gyro_sample)
        if holes.size == 0 and config.gyro_sample == "hold":
            return inputs, none
        w[holes] = rates
    out = np.empty_like(inputs.gyro)
    out[og] = w
    return replace(inputs, gyro=out), holes


def held_hole_variances(
    inputs: FilterInputs, config: FilterConfig, hold_dt_ns: float, bridged: ArrayLike
) -> F64 | None:
    """The rate change over each hole that the filter adds to its attitude noise, per reading
    in the inputs' order and axis, ``(N, 3)`` (0 where none), or None where there is none or
    ``config.held_noise`` is off (:func:`rocket_ads.sensors.gyro.hole_variances`).

    Args:
        inputs: the raw readings (not the held rates).
        config: the filter configuration.
        hold_dt_ns: the nominal gyro interval [ns].
        bridged: the bridged holes (indices of readings in stamp order, ``_held_rates``).
    """
    return _held_hole_variances(inputs, config, hold_dt_ns, bridged)[0]


def _held_hole_variances(
    inputs: FilterInputs, config: FilterConfig, hold_dt_ns: float, bridged: ArrayLike
) -> tuple[F64 | None, F64 | None]:
    """:func:`held_hole_variances`, and the same with only the ``D`` the trial holes measured
    (:func:`rocket_ads.sensors.gyro.measured_hole_variances`; what judges a bridged hole
    lost)."""
    if not config.held_noise or hold_dt_ns <= 0.0 or inputs.gyro_t_ns.size < 3:
        return None, None
    og = _sorted(inputs.gyro_t_ns)
    holes, D, measured = measured_hole_variances(
        inputs.gyro_t_ns[og], inputs.gyro[og], bridged, np.asarray(config.s_v) ** 2,
        config.gyro_sample,
    )  # fmt: skip
    if not np.any(D > 0.0):
        return None, None
    out = np.zeros((og.size, 3))
    out[og[holes]] = D
    meas = np.zeros((og.size, 3))
    meas[og[holes[measured]]] = D[measured]
    return out, meas


def _build_events(
    inp: FilterInputs,
    t_from: int,
    reg_mode: str = "raw",
    linearisation: Linearisation | None = None,
    gyro_reg: F64 | None = None,
    hole_var: F64 | None = None,
) -> _Events:
    """Merge the sensors' stamps from ``t_from`` on into sorted distinct steps.  The
    regressor: ``gyro_reg`` (in the inputs' gyro order), else the linearisation's table, else
    ``reg_mode``'s.  ``hole_var``: the bridged holes' rate change per reading (inputs' gyro
    order, :func:`held_hole_variances`)."""
    og = _sorted(inp.gyro_t_ns)
    gt = inp.gyro_t_ns[og]
    gyro = inp.gyro[og]
    t_end = int(gt[-1])
    om = _sorted(inp.mag_t_ns)
    mt = inp.mag_t_ns[om]
    keep_m = (mt >= t_from) & (mt <= t_end)
    om = om[keep_m]
    mt = mt[keep_m]
    ok = np.ones(inp.sun_t_ns.size, bool) if inp.sun_ok is None else inp.sun_ok
    os_ = _sorted(inp.sun_t_ns)
    st = inp.sun_t_ns[os_]
    keep_s = ok[os_] & (st >= t_from) & (st <= t_end)
    os_ = os_[keep_s]
    st = st[keep_s]
    keep_g = gt >= t_from
    steps = np.unique(np.concatenate([gt[keep_g], mt, st]))
    step_gyro = np.full(steps.size, -1, dtype=np.int64)
    gi = np.flatnonzero(keep_g)
    # duplicate gyro stamps: the last sample with a stamp wins (held rate)
    pos = np.searchsorted(steps, gt[gi])
    step_gyro[pos] = gi
    # the stamp of the reading held at each step (the last at or before it; the step itself
    # before the first reading, which the filter never propagates from)
    hi = np.searchsorted(gt, steps, side="right") - 1
    step_held_t = np.where(hi >= 0, gt[np.maximum(hi, 0)], steps).astype(np.int64)
    step_hole_var = np.zeros((0, 3))
    hv = np.zeros((0, 3))
    if hole_var is not None and np.any(hole_var > 0.0):
        hv = np.ascontiguousarray(np.asarray(hole_var, dtype=np.float64)[og])
        step_hole_var = np.where((hi >= 0)[:, None], hv[np.maximum(hi, 0)], 0.0)
    mag_lo = np.searchsorted(mt, steps, side="left").astype(np.int64)
    mag_hi = np.searchsorted(mt, steps, side="right").astype(np.int64)
    sun_lo = np.searchsorted(st, steps, side="left").astype(np.int64)
    sun_hi = np.searchsorted(st, steps, side="right").astype(np.int64)
    return _Events(
        step_t=steps.astype(np.int64),
        step_gyro=step_gyro,
        gyro=np.ascontiguousarray(gyro),
        gyro_reg=(
            np.ascontiguousarray(gyro_reg[og], dtype=np.float64)
            if gyro_reg is not None
            else linearisation.regressor_at(gt, gyro)
            if linearisation is not None and linearisation.gyro_reg is not None
            else gyro_regressor(gyro, reg_mode)
        ),
        gyro_orig=og.astype(np.int64),
        mag_lo=mag_lo,
        mag_hi=mag_hi,
        mag=np.ascontiguousarray(inp.mag[om]),
        B_eci=np.ascontiguousarray(inp.B_eci[om]),
        mag_t=mt.astype(np.int64),
        sun_lo=sun_lo,
        sun_hi=sun_hi,
        sun=np.ascontiguousarray(inp.sun[os_]),
        S_eci=np.ascontiguousarray(inp.S_eci[os_]),
        sun_t=st.astype(np.int64),
        sun_orig=os_.astype(np.int64),
        sun_step=np.searchsorted(steps, st).astype(np.int64),
        step_held_t=step_held_t,
        step_hole_var=np.ascontiguousarray(step_hole_var, dtype=np.float64),
        gyro_t=gt.astype(np.int64),
        gyro_hole_var=hv,
        lin_cal=np.zeros((0, N_CAL)) if linearisation is None else linearisation.at(steps),
    )


def _alloc(S: int, M: int, K: int) -> dict[str, Any]:
    n = N_STATE
    return {
        "q_minus": np.zeros((S, 4)),
        "cal_minus": np.zeros((S, N_CAL)),
        "q_plus": np.zeros((S, 4)),
        "cal_plus": np.zeros((S, N_CAL)),
        "dx_plus": np.zeros((S, n)),
        "P_plus": np.empty((S, n, n)),
        "sens_plus": np.zeros((S, n, 3)),
        "phi_top": np.zeros((S, 3, n)),
        "q_top": np.zeros((S, 3, n)),
        "q_diag": np.zeros((S, N_CAL)),
        "w_hat": np.zeros((S, 3)),
        "gyro_index": np.zeros(S, dtype=np.int64),
        "step_nis": np.full(S, np.nan),
        "step_dof": np.zeros(S, dtype=np.int64),
        "tam_nu": np.full((M, 3), np.nan),
        "tam_S": np.full((M, 3, 3), np.nan),
        "tam_nis": np.full(M, np.nan),
        "tam_used": np.zeros(M, dtype=bool),
        "dss_nu": np.full(K, np.nan),
        "dss_S": np.full(K, np.nan),
        "dss_nis": np.full(K, np.nan),
        "dss_used": np.zeros(K, dtype=bool),
    }


@numba.njit(cache=True)
def hold_noise_scale(t_k: int, t_next: int, t_held: int, hold_dt_ns: float) -> float:
    """Factor on the gyro white-noise density ``qc[0:3]`` for the step ``t_k -> t_next``.

    A held reading carries one sample of noise, of variance ``s_v^2 / dT`` (``dT`` the
    nominal interval ``hold_dt_ns``), over the whole interval until the next reading, so the
    attitude error it leaves after ``tau`` has variance ``s_v^2 tau^2 / dT``.  The continuous
    model of MODEL.md 4 gives ``s_v^2 tau``: the same after one nominal interval, but half of
    it after a lost sample and a tenth after ten.  The variance is taken as ``s_v^2 f(tau)``
    with ``f(tau) = tau`` up to ``dT`` (MODEL.md's model, so a step inside a nominal interval
    -- a TAM or sun reading between two gyro readings, a jittered stamp -- keeps it exactly)
    and ``tau^2 / dT`` beyond (the held sample), continuous at ``dT``; the step from ``tau1 =
    t_k - t_held`` to ``tau2 = t_next - t_held`` gets ``(f(tau2) - f(tau1)) / (tau2 - tau1)``,
    which this returns: 1 unless the hold outlasts ``dT``, never below 1, and the steps of a
    held interval ``H`` add up to ``s_v^2 H^2 / dT``.  ``hold_dt_ns <= 0``: 1 (no scaling).
    """
    if hold_dt_ns <= 0.0:
        return 1.0
    a = float(t_k - t_held)
    b = float(t_next - t_held)
    if b <= hold_dt_ns or b <= a:
        return 1.0
    fa = a if a <= hold_dt_ns else a * a / hold_dt_ns
    return (b * b / hold_dt_ns - fa) / (b - a)


def kernel_constants(cfg: FilterConfig, dt_gyro: float, hold_dt_ns: float = 0.0) -> dict[str, Any]:
    """The configuration as the step kernel takes it (one place for batch and streaming).

    Args:
        cfg: the filter configuration.
        dt_gyro: the gyro sample interval [s] (the sun-plane window is
            ``cfg.dss_plane_window * dt_gyro``; the streaming filter passes 0 until it knows it).
        hold_dt_ns: the same interval in ns, the unit of the held-reading noise scale
            (:func:`hold_noise_scale`); 0 = no scaling (MODEL.md 4 literally).

    Returns:
        ``qc`` (29,), ``r_tam``, ``r_dss`` (variances), ``T0`` (3, 3), ``de_off`` [px],
        ``tam_gate``, ``dss_gate``, ``plane_dt`` [s], ``plane_floor`` [rad], ``act`` (29,),
        ``hold_dt_ns``.
    """
    return {
        "hold_dt_ns": float(hold_dt_ns) if cfg.held_noise else 0.0,
        "qc": cfg.qc(),
        "r_tam": float(cfg.s_tam) ** 2,
        "r_dss": float(cfg.s_dss) ** 2,
        "T0": np.ascontiguousarray(cfg.T0),
        "de_off": float(cfg.e0 - E0_PX),
        "tam_gate": float(cfg.tam_gate),
        "dss_gate": float(cfg.dss_gate),
        "plane_dt": float(cfg.dss_plane_window) * float(dt_gyro),
        "plane_floor": math.radians(float(cfg.dss_plane_floor_deg)),
        "act": cfg.active.astype(np.float64),
    }


def _run_steps(
    k0: int,
    k1: int,
    ev: _Events,
    ca: dict[str, Any],
    st: dict[str, Any],
    out: dict[str, Any],
    reference: bool,
) -> None:
    if k1 <= k0:
        return
    if reference:
        _reference_steps(k0, k1, ev, ca, st, out)
        return
    _kernel(
        k0, k1, ev.step_t, ev.step_gyro, ev.gyro, ev.mag_lo, ev.mag_hi, ev.mag, ev.B_eci,
        ev.sun_lo, ev.sun_hi, ev.sun, ev.S_eci, ca["qc"], ca["r_tam"], ca["r_dss"], ca["T0"],
        ca["de_off"], ca["tam_gate"], ca["dss_gate"], ca["plane_dt"],
        ca["plane_floor"], ca["act"], ev.gyro_reg,
        st["q"], st["cal"], st["P"], st["w_meas"], st["held"],
        out["q_minus"], out["cal_minus"], out["q_plus"], out["cal_plus"], out["dx_plus"],
        out["P_plus"], out["phi_top"], out["q_top"], out["q_diag"], out["w_hat"],
        out["gyro_index"], out["step_nis"], out["step_dof"],
        out["tam_nu"], out["tam_S"], out["tam_nis"], out["tam_used"],
        out["dss_nu"], out["dss_S"], out["dss_nis"], out["dss_used"], ev.lin_cal,
        ev.step_held_t, ca.get("hold_dt_ns", 0.0), ev.step_hole_var,
        ev.step_reset, st["sens"], out["sens_plus"],
    )  # fmt: skip


def _rot_body(b: F64, w: F64, dt: float) -> F64:
    """Body components of a fixed inertial vector after ``dt``: ``exp(-[w x] dt) b``."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(-w * dt).apply(b))


def _initial_state(
    ev: _Events, inp: FilterInputs, cfg: FilterConfig, j_sun: int, dt_gyro: float, k: int
) -> tuple[dict[str, Any], float]:
    """Initialise at sorted sun reading ``j_sun`` (step ``k``); returns state and residual."""
    t_s = int(ev.sun_t[j_sun])
    gsorted_t = inp.gyro_t_ns[ev.gyro_orig]
    g = int(np.searchsorted(gsorted_t, t_s, side="right")) - 1
    if g < 0:
        raise _init.InitializationError("no gyro sample at or before the sun reading")
    w = ev.gyro[g]
    mt_all = inp.mag_t_ns
    ok_m = np.all(np.isfinite(inp.mag), axis=1) & np.all(np.isfinite(inp.B_eci), axis=1)
    if not ok_m.any():
        raise _init.InitializationError("no valid TAM reading")
    cand = np.flatnonzero(ok_m)
    m = int(cand[np.argmin(np.abs(mt_all[cand] - t_s))])
    b_body = _rot_body(inp.mag[m], w, (t_s - int(mt_all[m])) * 1e-9)
    res = _init.initialize(
        b_body,
        inp.B_eci[m],
        ev.S_eci[j_sun],
        float(ev.sun[j_sun]),
        w,
        dt_gyro,
        T0=cfg.T0,
        e0=cfg.e0,
        grid_deg=cfg.init_grid_deg,
        margin_deg=cfg.init_margin_deg,
    )
    cal0, P0 = cfg.internal_prior(b_body)
    st = {
        "q": np.array(res.q, dtype=np.float64),
        "cal": cal0,
        "P": P0,
        "w_meas": np.array(w, dtype=np.float64),
        "held": np.array([g], dtype=np.int64),
        "sens": np.zeros((N_STATE, 3)),
    }
    return st, float(res.residual_px)


#: the oldest TAM reading a re-acquisition takes, before its sun reading [ns]
_REACQUIRE_TAM_NS = 100_000_000


@dataclass
class Reacquisition:
    """The attitude re-acquired after a lost gyro hole (``FilterConfig.reacquire_deg``).

    Attributes:
        t_ns: the step at which the attitude was set: the hole's end (the first gyro
            reading after it), or, for a late one (after a :class:`LostStretch`), its sun
            reading's.
        t_sun_ns: the sun reading the attitude was re-acquired from.
        hole_t_ns: the stamp of the last gyro reading before the hole.
        hole_s: the hole's length [s].
        residual_px: the initializer's pixel residual.
    """

    t_ns: int
    hole_t_ns: int
    hole_s: float
    residual_px: float
    t_sun_ns: int = -1


@dataclass
class SunFix:
    """The readings a re-acquisition's attitude comes from (:func:`reacquire_at`): the sun
    reading (stamp ``t_s``, centroid ``x_px``, ``S_eci``), the TAM reading before it (raw
    ``b``, stamp ``t_mag``, ``B_eci``) and the gyro rate held at ``t_s`` (``w``, as the
    filter holds it: the reading, or a bridged hole's or an interval's rate; uncalibrated)."""

    t_s: int
    x_px: float
    S_eci: F64
    b: F64
    t_mag: int
    B_eci: F64
    w: F64


def reacquire_at(
    t_s: int, x_px: float, S_eci: F64, mag_t: I64, mag: F64, B_eci: F64, w: F64,
    cfg: FilterConfig, dt_gyro: float, t_min: int,
) -> tuple[F64, F64, float, SunFix]:  # fmt: skip
    """The attitude and its covariance block (3, 3) at sun reading ``t_s`` from the last TAM
    reading at or before it (at most ``_REACQUIRE_TAM_NS`` older and not before ``t_min``,
    the hole's end; turned to ``t_s`` with the held rate ``w``) by the initializer (MODEL.md
    8, the calibration errors zero) -- what decides a re-acquisition; the pixel residual and
    the readings used (:func:`fix_attitude` sets the attitude from them with the filter's
    calibration).

    Raises:
        rocket_ads.estimation.initializer.InitializationError: no such TAM reading, or the
            initializer finds no admissible attitude.
    """
    m = int(np.searchsorted(mag_t, t_s, side="right")) - 1
    while m >= 0 and not (np.all(np.isfinite(mag[m])) and np.all(np.isfinite(B_eci[m]))):
        m -= 1
    if m < 0 or t_s - int(mag_t[m]) > _REACQUIRE_TAM_NS or int(mag_t[m]) < t_min:
        raise _init.InitializationError("no TAM reading just before the sun reading")
    fix = SunFix(
        int(t_s), float(x_px), np.array(S_eci, dtype=np.float64), np.array(mag[m], np.float64),
        int(mag_t[m]), np.array(B_eci[m], dtype=np.float64), np.array(w, dtype=np.float64),
    )  # fmt: skip
    q, P3, resid = fix_attitude(fix, None, cfg, dt_gyro)
    return q, P3, resid, fix


def fix_attitude(
    fix: SunFix, cal: F64 | None, cfg: FilterConfig, dt_gyro: float
) -> tuple[F64, F64, float]:
    """The initializer's attitude (MODEL.md 8), its covariance block (3, 3) and pixel
    residual from a re-acquisition's readings, with the calibration ``cal`` (internal
    coordinates, ``(26,)``) applied to them -- the TAM reading ``Sm^-1 (B~ - c)``, the rate
    ``w~ + Gamma_g(w~) m_g - beta``, the centroid less ``bs`` with the pinhole height ``e0 +
    de`` and the mounting ``T_sb(alpha_s) T0`` (the filter's, ``t_sb_exact``) -- or none
    (``None``).  With the filter's
    calibration the re-acquired attitude is far closer (RICH with lost PCM frames: 0.2-1.6
    deg against 1-11 deg on most of them).

    Raises:
        rocket_ads.estimation.initializer.InitializationError: no admissible attitude.
    """
    b, w, x, e0, T0 = fix.b, fix.w, fix.x_px, cfg.e0, cfg.T0
    if cal is not None:
        b = np.asarray(np.linalg.solve(sm_matrix(cal[CAL_MM]), b - cal[CAL_B]), np.float64)
        w = corrected_rate(w, cal[CAL_MG], cal[CAL_BETA])
        ms = cal[CAL_MS]
        x, e0, T0 = x - float(ms[3]), e0 + float(ms[4]), t_sb_exact(ms[0:3], T0)
    b_body = _rot_body(b, w, (fix.t_s - fix.t_mag) * 1e-9)
    res = _init.initialize(
        b_body, fix.B_eci, fix.S_eci, float(x), w, dt_gyro, T0=T0, e0=e0,
        grid_deg=cfg.init_grid_deg, margin_deg=cfg.init_margin_deg,
    )  # fmt: skip
    _, P0 = cfg.internal_prior(b_body)
    return (
        np.array(res.q, dtype=np.float64),
        np.ascontiguousarray(P0[0:3, 0:3]),
        float(res.residual_px),
    )


def calibrated_fix(
    found: tuple[int, F64, F64, float, SunFix], cal: F64, cfg: FilterConfig, dt_gyro: float
) -> tuple[F64, F64, float]:
    """A re-acquisition's attitude, covariance block and residual with the filter's
    calibration ``cal`` at the step it is set (:func:`fix_attitude`); the uncalibrated
    ``found`` one where that finds no admissible attitude."""
    try:
        return fix_attitude(found[4], cal, cfg, dt_gyro)
    except _init.InitializationError:
        return found[1], found[2], found[3]


#: how long after a lost hole's end a re-acquisition may wait for its sun reading [ns]
REACQUIRE_MAX_NS = 10_000_000_000


def find_reacquisition(
    hole_end: int,
    limit_ns: int,
    sun_t: I64, sun: F64, S_eci: F64,
    mag_t: I64, mag: F64, B_eci: F64,
    gyro_t: I64, gyro: F64,
    cfg: FilterConfig,
    dt_gyro: float,
    start_ns: int | None = None,
) -> tuple[int, F64, F64, float, SunFix] | None:  # fmt: skip
    """The re-acquisition after a lost hole ending at ``hole_end``: the first sun reading at
    or after it and before ``limit_ns`` (:func:`reacquire_limit`: the next lost hole's
    start, or ``REACQUIRE_MAX_NS`` after; :func:`late_limit`) where :func:`reacquire_at`
    succeeds, with the held rate ``gyro`` of the last gyro reading at or before it
    (``gyro_t`` sorted).  ``start_ns``: try the sun readings from
    this stamp on (those before it failed already; a streaming caller's).

    Returns:
        ``(t_sun, q_sun, P3, residual, readings)`` (:func:`reacquire_at`) or None.
    """
    j = int(np.searchsorted(sun_t, hole_end if start_ns is None else start_ns, side="left"))
    while j < sun_t.size and int(sun_t[j]) < limit_ns:
        t_s = int(sun_t[j])
        g = int(np.searchsorted(gyro_t, t_s, side="right")) - 1
        if g >= 0:
            try:
                q, P3, resid, fix = reacquire_at(
                    t_s,
                    float(sun[j]),
                    S_eci[j],
                    mag_t,
                    mag,
                    B_eci,
                    gyro[g],
                    cfg,
                    dt_gyro,
                    hole_end,
                )
            except _init.InitializationError:
                pass
            else:
                return t_s, q, P3, resid, fix
        j += 1
    return None


def back_to(gyro_t: I64, gyro: F64, t_b: int, t_s: int, q_s: F64, cal: F64) -> F64:
    """The attitude at ``t_b`` (a gyro stamp) that the held gyro rates (calibrated with
    ``cal``: ``w~ + Gamma_g(w~) m_g - beta``) turn into ``q_s`` at ``t_s >= t_b``: each
    reading of ``[t_b, t_s]`` held to the next (the last to ``t_s``), undone from ``t_s``."""
    lo = int(np.searchsorted(gyro_t, t_b, side="left"))
    hi = int(np.searchsorted(gyro_t, t_s, side="right"))
    q = np.array(q_s, dtype=np.float64)
    t_end = int(t_s)
    for g in range(hi - 1, lo - 1, -1):
        w = corrected_rate(gyro[g], cal[CAL_MG], cal[CAL_BETA])
        q = normalize(propagate(q, w, -(t_end - int(gyro_t[g])) * 1e-9))
        t_end = int(gyro_t[g])
    return q


def back_variance(
    gyro_t: I64, hole_var: F64, t_b: int, t_s: int, qc3: F64, hold_dt_ns: float
) -> float:
    """The attitude variance [rad^2] (the largest axis') that turning an attitude back from
    ``t_s`` to ``t_b`` with the held gyro rates (:func:`back_to`) adds: over each reading's
    interval ``H`` of ``[t_b, t_s)`` the gyro's white noise ``qc3 H`` (``qc3 H^2 / dT`` over
    a held interval longer than ``dT = hold_dt_ns``, as :func:`hold_noise_scale`) and over a
    bridged hole its error ``min(D (H - dT)^2, HOLE_VAR_CAP)`` (``hole_var`` per reading,
    ``(N, 3)``, or ``(0, 3)``) -- the filter's own noise over those intervals (not the
    calibration's uncertainty over the turn, which it leaves out)."""
    lo = int(np.searchsorted(gyro_t, t_b, side="left"))
    hi = int(np.searchsorted(gyro_t, t_s, side="left"))
    var = np.zeros(3)
    dT = float(hold_dt_ns) * 1e-9
    for g in range(lo, hi):
        t_next = int(gyro_t[g + 1]) if g + 1 < gyro_t.size else int(t_s)
        H = (min(t_next, int(t_s)) - int(gyro_t[g])) * 1e-9
        var += qc3 * H * (max(1.0, H / dT) if dT > 0.0 else 1.0)
        if hole_var.shape[0] > g and np.any(hole_var[g] > 0.0):
            var += np.minimum(hole_var[g] * max(H - dT, 0.0) ** 2, HOLE_VAR_CAP)
    return float(np.max(var))


def reacquire_limit(lost: list[tuple[int, int]], n: int) -> int:
    """The last stamp (exclusive) a re-acquisition after lost hole ``n`` may take its sun
    reading at: up to the next lost hole's start (the gyro cannot turn it back across that
    hole), at most ``REACQUIRE_MAX_NS`` after its own end."""
    lim = lost[n][1] + REACQUIRE_MAX_NS
    return min(lim, lost[n + 1][0] + 1) if n + 1 < len(lost) else lim


def reset_state(st: dict[str, Any], q: F64, P3: F64) -> None:
    """Set the attitude and its covariance block (the cross terms with the calibration 0);
    the attitude rows of the field-offset sensitivity 0."""
    st["q"][:] = q
    P = st["P"]
    P[0:3, :] = 0.0
    P[:, 0:3] = 0.0
    P[0:3, 0:3] = P3
    if "sens" in st:  # the fix's own dependence on the field is not modelled
        st["sens"][0:3] = 0.0


def set_reacquired(
    st: dict[str, Any],
    found: tuple[int, F64, F64, float, SunFix],
    t_r: int,
    gyro_t: I64,
    gyro: F64,
    hole_var: F64,
    cfg: FilterConfig,
    ca: dict[str, Any],
    dt_gyro: float,
) -> float:
    """Set the state at step ``t_r`` to the re-acquisition ``found``
    (:func:`find_reacquisition`; batch and streaming alike): the attitude the held rates
    ``gyro`` (at the sorted stamps ``gyro_t``) turn into the initializer's at its sun reading,
    both with the filter's calibration ``st["cal"]`` (:func:`calibrated_fix`,
    :func:`back_to`); the attitude covariance block the initializer's (the larger of its
    axes, all axes) plus the gyro's noise over the turn (:func:`back_variance`, ``hole_var``
    per reading), no correlation with the calibration (:func:`reset_state`).

    Returns:
        The initializer's pixel residual.
    """
    t_s = found[0]
    q_s, P3, resid = calibrated_fix(found, st["cal"], cfg, dt_gyro)
    q_b = back_to(gyro_t, gyro, t_r, t_s, q_s, st["cal"])
    v_b = back_variance(gyro_t, hole_var, t_r, t_s, ca["qc"][0:3], ca.get("hold_dt_ns", 0.0))
    reset_state(st, q_b, (float(np.max(np.diag(P3))) + v_b) * np.eye(3))
    return resid


def late_limit(lost: list[tuple[int, int]], n: int) -> int:
    """The last stamp (exclusive) a late re-acquisition after lost hole ``n`` may take its
    sun reading at: the next lost hole's start (none: no limit)."""
    return lost[n + 1][0] + 1 if n + 1 < len(lost) else _NO_LIMIT


_NO_LIMIT = np.iinfo(np.int64).max


@dataclass
class LostStretch:
    """Steps after a lost gyro hole that no sun reading re-acquired within
    :func:`reacquire_limit`: the transition into the first gets ``RESET_VAR`` on the attitude
    and the filter makes no update from it (the attitude is not known, its covariance says
    so) until the next re-acquisition -- the late one at a sun reading after the limit
    (:attr:`FilterResult.reacquired`, its ``t_ns`` that reading's) or the next lost hole's.

    Attributes:
        t_ns: the first step without an attitude (the hole's end).
        hole_t_ns: the stamp of the last gyro reading before the hole.
        hole_s: the hole's length [s].
    """

    t_ns: int
    hole_t_ns: int
    hole_s: float


@dataclass
class _HolePlan:
    """What the filter does at lost hole ``hole``: ``kb`` the step of its end; ``found`` the
    re-acquisition (:func:`find_reacquisition`) within :func:`reacquire_limit`, set at
    ``kb``; else (a lost stretch from ``kb``) ``late`` the one after it, set at its sun
    reading's step ``ks``, and ``k_stop`` where the stretch ends (``ks``, the next hole's
    end step or the last step + 1)."""

    hole: tuple[int, int]
    kb: int
    found: tuple[int, F64, F64, float, SunFix] | None
    late: tuple[int, F64, F64, float, SunFix] | None = None
    ks: int = -1
    k_stop: int = -1


def plan_reacquisitions(
    lost: list[tuple[int, int]], ev: _Events, cfg: FilterConfig, dt_gyro: float
) -> list[_HolePlan]:
    """The re-acquisitions and lost stretches after each lost hole (:class:`_HolePlan`); they
    depend on the readings alone, not on the filter's state."""
    plans: list[_HolePlan] = []
    S = int(ev.step_t.size)
    args = (ev.sun_t, ev.sun, ev.S_eci, ev.mag_t, ev.mag, ev.B_eci, ev.gyro_t, ev.gyro, cfg,
            dt_gyro)  # fmt: skip
    for n, hole in enumerate(lost):
        kb = int(np.searchsorted(ev.step_t, hole[1], side="left"))
        lim = reacquire_limit(lost, n)
        found = find_reacquisition(hole[1], lim, *args)
        plan = _HolePlan(hole, kb, found)
        if found is None:
            nxt = late_limit(lost, n)
            if lim < nxt:
                plan.late = find_reacquisition(hole[1], nxt, *args, start_ns=lim)
            if plan.late is not None:
                plan.ks = int(np.searchsorted(ev.step_t, plan.late[0], side="left"))
                plan.k_stop = plan.ks
            elif n + 1 < len(lost):
                plan.k_stop = int(np.searchsorted(ev.step_t, lost[n + 1][1], side="left"))
            else:
                plan.k_stop = S
        plans.append(plan)
    return plans


def _run_reacquiring(
    k: int,
    k_end: int,
    ev: _Events,
    ca: dict[str, Any],
    st: dict[str, Any],
    out: dict[str, Any],
    reference: bool,
    plans: list[_HolePlan],
    k_att: int,
    done: dict[str, list[Any]],
    cfg: FilterConfig,
    dt_gyro: float,
) -> None:
    """:func:`_run_steps` from ``k`` to ``k_end`` with the re-acquisitions and lost stretches
    (:func:`plan_reacquisitions`) of the lost holes ending after the attempt's start
    ``k_att``.  A re-acquisition at the first step after its hole, or a late one at its sun
    reading's step, sets the state there (:func:`set_reacquired`); the transition into it
    gets ``RESET_VAR`` (the smoother does not carry the attitude across it).  A lost
    stretch: the transition into its first step gets ``RESET_VAR`` and its steps make no
    update (``ev.mag_hi``, ``ev.sun_hi`` emptied).  ``done``: ``reacquired``
    (:class:`Reacquisition`), ``lost`` (:class:`LostStretch`) and ``not_reacquired``
    (holes) appended as they are passed."""
    if not plans:
        _run_steps(k, k_end, ev, ca, st, out, reference)
        return
    if ev.step_reset.size != ev.step_t.size:
        ev.step_reset = np.zeros(ev.step_t.size, dtype=bool)
    # (step, order, plan): the stretches' starts and the attitudes set, in step order
    marks: list[tuple[int, int, _HolePlan]] = []
    for p in plans:
        if p.kb <= k_att:
            continue
        if p.found is not None:
            marks.append((p.kb, 1, p))
        else:
            marks.append((p.kb, 0, p))
            if p.late is not None:
                marks.append((p.ks, 1, p))
    marks.sort(key=lambda m: (m[0], m[1]))
    for kr, kind, p in marks:
        if kr <= k or kr > k_end:  # (kr == k_end: the state is set at the segment's end)
            continue
        t_a, t_b = p.hole
        ev.step_reset[kr] = True
        _run_steps(k, kr, ev, ca, st, out, reference)
        k = kr
        if kind == 0:  # a lost stretch from kr: no updates
            ev.mag_hi[kr : p.k_stop] = ev.mag_lo[kr : p.k_stop]
            ev.sun_hi[kr : p.k_stop] = ev.sun_lo[kr : p.k_stop]
            done["lost"].append(LostStretch(int(ev.step_t[kr]), t_a, (t_b - t_a) * 1e-9))
            if p.late is None:
                done["not_reacquired"].append((t_a, t_b))
            continue
        found = p.found if p.found is not None else p.late
        assert found is not None
        t_r = int(ev.step_t[kr])
        resid = set_reacquired(st, found, t_r, ev.gyro_t, ev.gyro, ev.gyro_hole_var, cfg, ca,
                               dt_gyro)  # fmt: skip
        done["reacquired"].append(Reacquisition(t_r, t_a, (t_b - t_a) * 1e-9, resid, found[0]))
    _run_steps(k, k_end, ev, ca, st, out, reference)


def lost_gyro_holes(
    inputs: FilterInputs,
    config: FilterConfig,
    bridged: ArrayLike,
    hole_var: F64 | None = None,
) -> list[tuple[int, int]]:
    """The gyro holes across which the attitude is lost (``reacquire_deg``): held ones by
    their rate's change, bridged ones by the bridge's error as their trial holes measured it
    (``hole_var``, :func:`_held_hole_variances`' second; None: never); ``(stamp before,
    stamp after)`` each
    (:func:`rocket_ads.sensors.gyro.lost_holes`)."""
    if config.reacquire_deg <= 0.0 or inputs.gyro_t_ns.size < 3:
        return []
    og = _sorted(inputs.gyro_t_ns)
    t = inputs.gyro_t_ns[og]
    bv = None
    if hole_var is not None:
        b = np.asarray(bridged, dtype=np.int64)
        bv = (b, hole_var[og][b])
    idx = lost_holes(t, inputs.gyro[og], bridged, np.asarray(config.s_v) ** 2,
                     math.radians(config.reacquire_deg), bridged_var=bv)  # fmt: skip
    return [(int(t[i]), int(t[i + 1])) for i in idx]


#: the watch after a start waits for its first window of sun NIS values up to this many
#: ``reinit_check_s`` (:func:`watching`)
WATCH_MAX = 3


def watching(dt_ns: int, n_seen: int, check_ns: int, window: int) -> bool:
    """Whether a sun reading ``dt_ns`` after a start is watched (the bad-start test): within
    ``reinit_check_s`` (``check_ns``), or, until ``window`` sun steps were seen (their NIS
    collected, or their reading unused: :func:`watch_nis`), within ``WATCH_MAX`` times it.
    A slow spinner has fewer than ``reinit_window`` sun readings in ``reinit_check_s``
    (CAPER: about 14 in 20 s), so the watch never tested: a first sun reading stamped 0.3 s
    late started CAPER 108 deg off in roll for the whole flight.

    Args:
        dt_ns: the reading's stamp after the start [ns].
        n_seen: sun steps counted so far.
        check_ns: ``reinit_check_s`` [ns].
        window: ``reinit_window``.
    """
    return dt_ns <= check_ns or (n_seen < window and dt_ns <= WATCH_MAX * check_ns)


def watch_nis(step_nis: float, step_dof: int, dss_used: bool) -> tuple[float | None, bool]:
    """What a sun step adds to the bad-start watch: ``(nis, unused)`` -- the step's combined
    NIS (TAM + DSS, 4 dof) or ``None`` (fewer degrees of freedom), and whether its DSS
    reading went unused after a TAM update (rejected by the NIS gate, or put behind the
    sensor by the state).  A start 108 deg off in roll (CAPER, the first sun reading stamped
    0.3 s late) had every later sun reading behind the sensor: the NIS test saw none of
    them; :func:`unused_bad` does."""
    if step_dof >= 4 and np.isfinite(step_nis):
        return float(step_nis), False
    return None, bool(step_dof == 3 and not dss_used and np.isfinite(step_nis))


def unused_bad(n_unused: int, n_nis: int, window: int) -> bool:
    """A bad start by its unused sun readings: at least half a window of them, and more
    than the used ones (a glint or a reading grazing the field of view on a good start is
    one among many used; a review's clean seeds 1-50: at most 2 in a window)."""
    return n_unused >= max(1, window // 2) and n_unused > n_nis


def run_filter(
    inputs: FilterInputs,
    config: FilterConfig | None = None,
    init: tuple[int, ArrayLike] | None = None,
    reference: bool = False,
    linearisation: Linearisation | None = None,
    gyro_reg: ArrayLike | None = None,
) -> FilterResult:
    """Run the MEKF over a flight (batch API).

    Args:
        inputs: sensor arrays and reference vectors (any order within each sensor).
        config: tuning; default :class:`FilterConfig()`.
        init: optional explicit start ``(t_ns, q0)``: start at stamp ``t_ns`` (rounded to the
            first step at or after it) with attitude ``q0`` instead of the initializer; no
            re-initialisation.
        reference: run the plain numpy reference loop instead of the numba kernel.
        linearisation: evaluate the measurement rows at this calibration instead of the
            running estimate (:class:`Linearisation`; ``config.relinearise`` is not read
            here, :func:`rocket_ads.estimation.pilot.filter_flight` makes the first pass).
        gyro_reg: the rate ``w_reg`` inside ``Gamma_g`` (in ``w_hat`` and ``F``) for each gyro
            sample, in the order of ``inputs.gyro`` ``(N, 3)`` [rad/s], instead of the
            linearisation's table (``gyro_regressor="smoothed"``) or
            ``config.gyro_regressor``'s (``rts_smooth`` takes the transitions from the
            result, so it needs nothing more).

    Returns:
        :class:`FilterResult`.

    Raises:
        FilterError: no gyro data, or no sun reading gives a usable start.
        ValueError: ``gyro_reg`` not finite or not of the gyro's shape.
    """
    cfg = FilterConfig() if config is None else config
    if inputs.gyro_t_ns.size < 2:
        raise FilterError("run_filter: need at least two gyro samples")
    if not np.all(np.isfinite(inputs.gyro)):
        raise FilterError("run_filter: non-finite gyro samples (reject them before the filter)")
    raw_inputs = inputs
    inputs, bridged = _held_rates(inputs, cfg)
    reg: F64 | None = None
    if gyro_reg is not None:
        reg = np.asarray(gyro_reg, dtype=np.float64)
        if reg.shape != inputs.gyro.shape or not np.all(np.isfinite(reg)):
            raise ValueError(
                f"run_filter: gyro_reg must be finite with the gyro's shape "
                f"{inputs.gyro.shape}, got {reg.shape}"
            )
    gt_sorted = np.sort(inputs.gyro_t_ns)
    dgt = np.diff(gt_sorted)
    hold_ns = float(np.median(dgt[dgt > 0])) if np.any(dgt > 0) else 0.0
    dt_gyro = hold_ns * 1e-9
    ca = kernel_constants(cfg, dt_gyro, hold_ns)
    hole_var, measured_var = _held_hole_variances(raw_inputs, cfg, hold_ns, bridged)
    lost = lost_gyro_holes(raw_inputs, cfg, bridged, measured_var)
    attempts: list[InitAttempt] = []

    if init is not None:
        t0 = int(init[0])
        ev = _build_events(inputs, t0, cfg.gyro_regressor, linearisation, reg, hole_var)
        if ev.step_t.size == 0:
            raise FilterError("run_filter: no data after the given start")
        g = int(np.searchsorted(gt_sorted, ev.step_t[0], side="right")) - 1
        if g < 0:
            raise FilterError("run_filter: no gyro sample at or before the given start")
        cal0, P0 = cfg.internal_prior(None)
        st = {
            "q": normalize(np.asarray(init[1], dtype=np.float64)),
            "cal": cal0,
            "P": P0,
            "w_meas": ev.gyro[g].copy(),
            "held": np.array([g], dtype=np.int64),
            "sens": np.zeros((N_STATE, 3)),
        }
        out = _alloc(ev.step_t.size, ev.mag_t.size, ev.sun_t.size)
        done = _new_done()
        plans = plan_reacquisitions(lost, ev, cfg, dt_gyro)
        _run_reacquiring(
            0, ev.step_t.size, ev, ca, st, out, reference, plans, 0, done, cfg, dt_gyro
        )
        attempts.append(InitAttempt(int(ev.step_t[0]), -1, float("nan"), "accepted"))
        res0 = _result(ev, out, 0, cfg, ca, attempts, float("nan"))
        _set_done(res0, done)
        return res0

    ok = np.ones(inputs.sun_t_ns.size, bool) if inputs.sun_ok is None else inputs.sun_ok
    good = ok & np.isfinite(inputs.sun) & np.all(np.isfinite(inputs.S_eci), axis=1)
    if not good.any():
        raise FilterError("run_filter: no valid sun reading to start from")
    t_first = int(np.min(inputs.sun_t_ns[good]))
    inputs_ok = replace(inputs, sun_ok=good)
    ev = _build_events(inputs_ok, t_first, cfg.gyro_regressor, linearisation, reg, hole_var)
    out = _alloc(ev.step_t.size, ev.mag_t.size, ev.sun_t.size)
    S_all = ev.step_t.size
    check_ns = int(cfg.reinit_check_s * 1e9)
    j = 0  # candidate start (sorted sun index)
    n_reinit = 0
    final_k = -1
    final_res = float("nan")
    plans = plan_reacquisitions(lost, ev, cfg, dt_gyro)
    mag_hi0, sun_hi0 = ev.mag_hi.copy(), ev.sun_hi.copy()
    done = _new_done()
    while j < ev.sun_t.size:
        k_start = int(ev.sun_step[j])
        try:
            st, resid = _initial_state(ev, inputs_ok, cfg, j, dt_gyro, k_start)
        except _init.InitializationError:
            attempts.append(InitAttempt(int(ev.sun_t[j]), int(ev.sun_orig[j]), float("nan"),
                                        "init failed"))  # fmt: skip
            j += 1
            continue
        # the first sun reading of this attempt is j; watch the NIS for check_ns
        t_start = int(ev.step_t[k_start])
        k = k_start
        bad_at = -1
        # this attempt's lost stretches and resets only
        done = _new_done()
        ev.mag_hi[:], ev.sun_hi[:] = mag_hi0, sun_hi0
        if ev.step_reset.size:
            ev.step_reset[:] = False
        if check_ns > 0 and n_reinit < cfg.max_reinit:
            jj = j
            hist: list[float] = []
            n_unused = 0
            while jj < ev.sun_t.size and watching(
                int(ev.sun_t[jj]) - t_start, len(hist) + n_unused, check_ns, cfg.reinit_window
            ):
                ks = int(ev.sun_step[jj])
                _run_reacquiring(
                    k, ks + 1, ev, ca, st, out, reference, plans, k_start, done, cfg, dt_gyro
                )
                k = ks + 1
                v, unused = watch_nis(out["step_nis"][ks], out["step_dof"][ks],
                                      out["dss_used"][jj])  # fmt: skip
                if v is not None:
                    hist.append(v)
                n_unused += unused
                if unused and unused_bad(n_unused, len(hist), cfg.reinit_window):
                    bad_at = jj
                    break
                if hist and len(hist) % cfg.reinit_window == 0:
                    thr = cfg.reinit_threshold if cfg.reinit_threshold > 0.0 else None
                    if _init.bad_start(
                        np.array(hist), window=cfg.reinit_window, threshold=thr, dof=4,
                        alpha=cfg.reinit_alpha,
                    ):  # fmt: skip
                        bad_at = jj
                        break
                # skip sun readings sharing this step
                jj += 1
                while jj < ev.sun_t.size and int(ev.sun_step[jj]) == ks:
                    jj += 1
        if bad_at >= 0:
            attempts.append(InitAttempt(t_start, int(ev.sun_orig[j]), resid, "bad start"))
            n_reinit += 1
            nxt = bad_at + 1
            while nxt < ev.sun_t.size and int(ev.sun_step[nxt]) == int(ev.sun_step[bad_at]):
                nxt += 1
            j = nxt
            continue
        _run_reacquiring(k, S_all, ev, ca, st, out, reference, plans, k_start, done, cfg, dt_gyro)
        attempts.append(InitAttempt(t_start, int(ev.sun_orig[j]), resid, "accepted"))
        final_k = k_start
        final_res = resid
        break
    if final_k < 0:
        raise FilterError(
            f"run_filter: no usable start ({len(attempts)} attempts: "
            + ", ".join(a.outcome for a in attempts[:10])
            + ")"
        )
    res = _result(ev, out, final_k, cfg, ca, attempts, final_res)
    res.n_reinit = n_reinit
    _set_done(res, done)
    return res


def _new_done() -> dict[str, list[Any]]:
    return {"reacquired": [], "lost": [], "not_reacquired": []}


def _set_done(res: FilterResult, done: dict[str, list[Any]]) -> None:
    res.reacquired = done["reacquired"]
    res.lost_stretches = done["lost"]
    res.not_reacquired = done["not_reacquired"]


def _result(
    ev: _Events,
    out: dict[str, Any],
    k0: int,
    cfg: FilterConfig,
    ca: dict[str, Any],
    attempts: list[InitAttempt],
    resid: float,
) -> FilterResult:
    sl = slice(k0, None)
    m0 = int(ev.mag_lo[k0])
    s0 = int(ev.sun_lo[k0])
    gi = ev.gyro_orig[out["gyro_index"][sl]]
    return FilterResult(
        t_ns=ev.step_t[sl].copy(),
        is_gyro=ev.step_gyro[sl] >= 0,
        gyro_index=gi.astype(np.int64),
        q_minus=out["q_minus"][sl],
        cal_minus=out["cal_minus"][sl],
        q_plus=out["q_plus"][sl],
        cal_plus=out["cal_plus"][sl],
        dx_plus=out["dx_plus"][sl],
        P_plus=out["P_plus"][sl],
        sens_plus=out["sens_plus"][sl],
        phi_top=out["phi_top"][sl],
        q_top=out["q_top"][sl],
        q_diag=out["q_diag"][sl],
        w_hat=out["w_hat"][sl],
        step_nis=out["step_nis"][sl],
        step_dof=out["step_dof"][sl],
        tam_t_ns=ev.mag_t[m0:].copy(),
        tam_step=(np.searchsorted(ev.step_t, ev.mag_t[m0:]) - k0).astype(np.int64),
        tam_nu=out["tam_nu"][m0:],
        tam_S=out["tam_S"][m0:],
        tam_nis=out["tam_nis"][m0:],
        tam_used=out["tam_used"][m0:],
        dss_t_ns=ev.sun_t[s0:].copy(),
        dss_step=(ev.sun_step[s0:] - k0).astype(np.int64),
        dss_nu=out["dss_nu"][s0:],
        dss_S=out["dss_S"][s0:],
        dss_nis=out["dss_nis"][s0:],
        dss_used=out["dss_used"][s0:],
        active=cfg.active.copy(),
        init_t_ns=int(ev.step_t[k0]),
        init_residual_px=resid,
        n_reinit=0,
        attempts=attempts,
        qc=ca["qc"].copy(),
    )
