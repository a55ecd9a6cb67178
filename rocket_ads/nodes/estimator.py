"""``estimator``: the forward MEKF as a ROS 2 node (streaming), with the state record.

Inputs (INTERFACES.md; names are parameters and remappable): ``imu/data_raw``
(sensor_msgs/Imu), ``imu/mag`` (sensor_msgs/MagneticField, tesla), ``sun_sensor/centroid``
(geometry_msgs/PointStamped), ``gps/fix`` (sensor_msgs/NavSatFix); converted with the
:mod:`rocket_ads.bag_io` per-message decoders and fed to
:class:`rocket_ads.estimation.streaming.StreamingFilter` (same estimates as the batch
:func:`mekf.run_filter`).  The truth topics (``truth/attitude``, ``truth/rate``,
``truth/calibration``) and ``gps/fix`` are copied into the record when present.

Timing.  Samples are buffered by the callbacks; every ``advance_every`` input samples (and
on a ``advance_period_s`` wall timer) the filter is advanced to ``latest stamp -
reorder_window_s``.  The TAM/DSS reference vectors need the position at their stamps: the
filter waits until ``gps/fix`` covers a stamp with ``position_lookahead`` samples beyond it
(:class:`streaming.StreamingReference`; at 10 Hz that is 2.4 s), so the output latency is
the reorder window plus that look-ahead, and ``reinit_check_s`` more for the first steps
after the start (they are held back until the start is accepted).  With ``trajectory_file`` (a
CSV of ``t, lat_deg, lon_deg, alt_m``, :func:`rocket_ads.telemetry.read_trajectory`) the
positions come from the file instead (INTERFACES.md): ``gps/fix`` is neither subscribed nor
required, and the file's positions go into the record as ``gps/fix`` messages.  A sample that
arrives after its stamp became final is rejected (``late``).  Every input sample first passes
the screen of :mod:`rocket_ads.estimation.validation` (non-finite, saturated, spike, off-array,
out-of-range, duplicate, out-of-order, stamp jump, scalar field check; gyro gaps flagged, and
fatal beyond ``max_gap_s``), on both the topic and the ``input_bag`` path with the same
decisions; messages that do not decode are rejected (``undecodable``), readings the NIS gates
(``tam_gate``, ``dss_gate``, node default 100) refuse are counted (``nis_gate``).  Each
rejection is logged (topic, stamp in ns and UTC, reason) and counted per topic and reason on
``diagnostics`` and in the record (``rejected``, ``rejection_examples``, ``gaps``; the
smoother's ``summary.json`` shows them under ``run.estimator.end``).

Outputs:

* ``ads/filtered/odometry`` (nav_msgs/Odometry) at ``odometry_rate_hz`` in stamp time (0 =
  every step): ``frame_id`` ``eci``, ``child_frame_id`` ``body``, orientation ``q+``, pose
  covariance rotational block ``A(q)^T P_att A(q)`` (ECI axes), position the interpolated
  ECI position with unknown variance (``pose.covariance[0] = -1``), twist angular ``w_hat``
  with ``diag(J P J^T) + s_v^2 / dT``, ``J = [-I3, Gamma_g(w~)]`` on states 3..11 (the
  calibration's part and the reading's white noise, :func:`rocket_ads.postflight.assemble.
  rate_sigma`), linear velocity unknown (``twist.covariance[0] = -1``)
  -- built with :func:`rocket_ads.postflight.products.odometry_covariances`.  Both covariances
  (and the calibration's sigmas below) are the filter's with the reference field's error
  considered, ``P + sigma^2 D D^T`` (``reference_field_sigma``, default 90 nT per ECI axis,
  0 = the filter's own ``P``; ``D`` = ``sens_plus``, :func:`rocket_ads.postflight.assemble.
  considered`), as in the postflight products.
* ``ads/calibration``: live as **std_msgs/String JSON** ``{"names", "values", "sigmas",
  "units", "stamp" (ns), "source": "filter"}`` (an ament_python package cannot provide rclpy
  type support for its custom ``rocket_ads/msg/Calibration``), at ``calibration_rate_hz``
  (>= 1 Hz, stamp time) and once at the end; in the record as the typed
  ``rocket_ads/msg/Calibration``.
* ``diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period_s`` and at the
  end: initialised / watching the start / waiting, NIS of the last window against its 95 %
  chi-square bounds, inputs received / accepted / rejected per topic and reason, gyro gaps
  (intervals above ``gap_s``).

With ``input_bag`` set the node does not subscribe: it reads the bag with
:func:`bag_io.read_flight` (the fast offline path of ``rocket-ads process``), evaluates the
reference over the whole track (:func:`mekf.prepare_inputs`) and runs the same streaming
filter and record writer, then completes :attr:`EstimatorNode.done_future`.

Start.  By default the filter starts from the initializer (MODEL.md section 8) on the first
valid sun reading.  ``start_t_ns`` / ``start_q`` give an explicit start instead.  With
``pilot_window_s > 0`` (node default 60 s) the ``input_bag`` path -- and
``rocket_ads.pipeline.estimate`` for both paths, i.e. ``rocket-ads estimate`` / ``process`` --
first runs the two-pass start's pilot (:mod:`rocket_ads.estimation.pilot`) on the screened
samples and starts from its smoothed attitude; a pilot that fails is logged and the
initializer is used.  The live topic path cannot look ahead and ignores ``pilot_window_s``.
With ``relinearise`` (node default true) the same paths then run a first pass from that
start (filter + smoother over the whole flight, :func:`rocket_ads.estimation.pilot.
first_pass_linearisation`) and the run evaluates its TAM, DSS and sun-plane rows at the first
pass's smoothed calibration (:class:`mekf.Linearisation`); a first pass that fails is logged
and the rows stay at the running estimate.  The live path ignores it too.
How the run started is in the summary and the record's ``end`` meta (``start``, with
``relinearised``).

Gyro noise.  A ``sensor_msgs/Imu`` driver may declare the per-sample gyro noise variance on
the diagonal of ``angular_velocity_covariance`` (REP-145; INTERFACES.md; the simulator does,
from its scenario).  With ``use_imu_covariance`` (default true) the filter's noise density
``s_v`` is then taken from the first IMU message that decodes, ``s_v = sqrt(var dT)`` with
``dT`` the median gyro interval (the whole flight on the ``input_bag`` path, the first
:data:`NOISE_MIN_INTERVALS` intervals on the topic path;
:func:`rocket_ads.sensors.gyro.noise_density`), and the ``s_v`` parameter is used only when
the messages declare none (a zero covariance means unknown).  The choice is made before the
start and is logged, and it appears in the summary and the record (``gyro_noise``); a
declared noise more than 10x from the parameter on some axis (a driver writing deg^2/s^2,
say) is used but warned about (``gyro_noise["warning"]``).  A start attempted before the
choice (a sun reading within the first intervals) keeps the parameter, with a warning.

QoS (``qos``): ``replay`` = RELIABLE / KEEP_ALL / VOLATILE (:func:`ros_util.replay_qos`,
lossless with the player), ``sensor`` = BEST_EFFORT / KEEP_LAST(10) for live sensors.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from rocket_ads import bag_io
from rocket_ads.bag_io import BagError
from rocket_ads.estimation.coordinates import BIAS_COORDINATES
from rocket_ads.estimation.mekf import FilterConfig
from rocket_ads.estimation.state import CAL_NAMES, CAL_UNITS
from rocket_ads.estimation.streaming import (
    POSITION_EXTRAPOLATION_S,
    PRE_START_S,
    StepChunk,
    StreamingFilter,
    StreamingReference,
)
from rocket_ads.estimation.validation import (
    VALIDATION_PARAMS,
    InputScreen,
    ValidationConfig,
    iso_stamp,
    rejection_warnings,
    screen_flight,
    track_inputs,
)
from rocket_ads.nodes.ros_util import (
    declare,
    interrupt_exit_code,
    interrupt_signals,
    lean_pub_events,
    lean_sub_events,
    replay_qos,
    sensor_qos,
    shutdown_quietly,
    signals_ignored,
    spin_interruptibly,
    start_ros,
    warn_undeclared,
)

__all__ = ["EstimatorNode", "EstimatorError", "FILTER_PARAMS", "main"]

_NS = 1_000_000_000


class EstimatorError(RuntimeError):
    """The estimator cannot produce a result (names the topic / stamp / problem)."""


_D = math.pi / 180.0
#: FilterConfig tuning parameters: name -> (description with units, kind); defaults come from
#: ``FilterConfig()`` (= config/estimator.yaml).
FILTER_PARAMS: dict[str, tuple[str, str]] = {
    "s_v": ("gyro rate white noise per axis [rad/sqrt(s)]", "array"),
    "s_u": ("gyro-bias random walk [rad/s/sqrt(s)]", "array"),
    "s_g": ("gyro m_g random walk [rad/sqrt(s) x3, 1/sqrt(s) x3]", "array"),
    "s_m": ("TAM m_m random walk [rad/sqrt(s) x3, 1/sqrt(s) x3, rad/sqrt(s) x3]", "array"),
    "s_b": ("TAM-bias random walk [nT/sqrt(s)]", "array"),
    "s_s": ("DSS m_s random walk [rad/sqrt(s) x3, px/sqrt(s) x2]", "array"),
    "s_tam": ("TAM white noise 1-sigma per axis [nT]", "double"),
    "s_dss": ("DSS centroid white noise 1-sigma [px]", "double"),
    "sig0_da_field": ("initial attitude 1-sigma about the measured field [rad]", "double"),
    "sig0_da": ("initial attitude 1-sigma across the field [rad]", "double"),
    "sig0_beta": ("initial gyro-bias 1-sigma [rad/s]", "array"),
    "sig0_mg": ("initial m_g 1-sigma [rad x3, 1 x3]", "array"),
    "sig0_mm": ("initial m_m 1-sigma [rad x3, 1 x3, rad x3]", "array"),
    "sig0_b": ("initial TAM-bias 1-sigma [nT]", "array"),
    "sig0_ms": ("initial m_s 1-sigma [rad x3, px x2]", "array"),
    "cal0": ("initial calibration estimate, 26 values in state order [internal units]", "array"),
    "T0_euler_deg": ("nominal DSS mounting T0 as 1-2-3 Euler angles [deg]", "array"),
    "e0": ("pinhole height [px]", "double"),
    "tam_gate": ("reject a TAM reading with NIS (3 dof) above this; 0 = off [1]", "double"),
    "dss_gate": ("reject a DSS reading with NIS (1 dof) above this; 0 = off [1]", "double"),
    "reinit_check_s": ("watch the NIS this long after a start; 0 = never re-init [s]", "double"),
    "reinit_window": ("sun readings per NIS window [1]", "int"),
    "reinit_alpha": ("false-alarm probability per window of the chi-square test [1]", "double"),
    "reinit_threshold": ("explicit windowed-mean NIS threshold; 0 = chi2 bound [1]", "double"),
    "max_reinit": ("at most this many re-initialisations [1]", "int"),
    "init_margin_deg": ("initializer's plane-tolerance margin [deg]", "double"),
    "init_grid_deg": ("initializer's phi grid [deg]", "double"),
    "gyro_regressor": (
        "rate in Gamma_g: raw, previous, neighbors or smoothed (the first pass's, postflight)",
        "string",
    ),
    "gyro_sample": (
        "what a gyro reading stands for: hold (the paper: its rate is held until the next "
        "sample; the standard simulations), instantaneous (the body rate at its stamp, a "
        "sampled continuous rate) or mean (the mean rate over the interval ending at its "
        "stamp, a delta-angle IMU); the last two hold each interval's two-sample rate",
        "string",
    ),
    "gyro_sample_max_dt_s": (
        "gyro_sample instantaneous/mean: a longer interval is a gap and holds its reading [s]",
        "double",
    ),
    "dss_plane_window": (
        "sun-plane pseudo-measurement: timing window of a reading in gyro intervals "
        "(1 = stamped at the sample nearest the crossing); 0 = off [1]",
        "double",
    ),
    "dss_plane_floor_deg": ("1-sigma added to the sun-plane pseudo-measurement [deg]", "double"),
    "pilot_window_s": (
        "two-pass start: pilot filter + smoother window after the first sun, input_bag path "
        "and rocket-ads estimate/process only; 0 = off [s]",
        "double",
    ),
    "relinearise": (
        "evaluate the TAM/DSS rows at the calibration of a first pass (filter + smoother over "
        "the whole flight), input_bag path and rocket-ads estimate/process only",
        "bool",
    ),
    "held_noise": (
        "gyro noise of a reading held over a longer interval than the nominal (lost samples) "
        "covers the whole interval; false = MODEL.md 4's continuous form",
        "bool",
    ),
    "gyro_bridge_s": (
        "a hole in the gyro readings (an interval over 1.5 nominal ones: lost frames) up to "
        "this long holds the rate of a cubic through the readings on both sides, not the "
        "last reading; the live path then waits for 5 more readings; 0 = hold [s]",
        "double",
    ),
    "reacquire_deg": (
        "a gyro hole over which the attitude becomes this uncertain on some axis (held: the "
        "rate's change measured before it; bridged: the bridge's error on trial holes) is "
        "lost: the attitude is re-acquired from the first sun reading after it, the steps "
        "after the hole wait for it (at most 10 s; then no updates until a sun reading "
        "re-acquires it); 0 = never [deg]",
        "double",
    ),
}


#: NIS gates of the node (and of config/estimator.yaml) where ``FilterConfig`` has them off:
#: a reading more than 10 sigma from the prediction is rejected (``nis_gate``), so a glint on
#: the sun sensor or a corrupted TAM reading that passes the scalar check does not kick the
#: attitude (measured: 1 % corrupted samples, CAPER 200 s, smoother mean error 0.628 deg
#: ungated vs 0.564 deg gated, clean 0.558 deg).  Set 0 to switch off.
NODE_GATES: dict[str, float] = {"tam_gate": 100.0, "dss_gate": 100.0}

#: Other node defaults that differ from ``FilterConfig`` (= config/estimator.yaml): the
#: postflight two-pass start (``estimation/pilot.py``; ``FilterConfig`` keeps the batch
#: ``run_filter`` a single pass).  Used by the ``input_bag`` path and ``rocket-ads
#: estimate`` / ``process``; the live topic path ignores it.
NODE_DEFAULTS: dict[str, Any] = {"pilot_window_s": 60.0, "relinearise": True}

#: 1990-01-01T00:00:00Z [ns]: a first stamp before it is a clock counting from boot, not UTC
UTC_FLOOR_NS = 631_152_000 * 1_000_000_000


#: the input topics (keys of ``EstimatorNode.topics``) that are read from bags
INPUT_TOPICS = ("imu", "mag", "sun", "gps", "truth_attitude", "truth_rate", "truth_calibration")

#: gyro intervals the topic path waits for before taking ``dT`` (their median) to turn a
#: declared ``angular_velocity_covariance`` into ``s_v`` (a few intervals can straddle a gap)
NOISE_MIN_INTERVALS = 16


def _filter_defaults() -> dict[str, Any]:
    cfg = FilterConfig()
    out: dict[str, Any] = {}
    for name in FILTER_PARAMS:
        if name == "T0_euler_deg":
            out[name] = [0.0, 0.0, 0.0]
            continue
        v = getattr(cfg, name)
        out[name] = [float(x) for x in v] if isinstance(v, np.ndarray) else v
    out.update(NODE_GATES)
    out.update(NODE_DEFAULTS)
    return out


class EstimatorNode(Node):
    """The estimator node; parameters in the module docstring and :data:`FILTER_PARAMS`.

    Args:
        node_name: default ``estimator`` (the params-file key).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    Attributes:
        filter: the :class:`StreamingFilter`.
        config: the :class:`FilterConfig` in use.
        done_future: completed (with the summary dict) when the run is finished.
        summary: the run summary once finished.
    """

    def __init__(self, node_name: str = "estimator", **kwargs: Any) -> None:
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(node_name, **kwargs)
        d = _filter_defaults()
        params: dict[str, Any] = {}
        for name, (desc, kind) in FILTER_PARAMS.items():
            if kind == "array":
                params[name] = declare(self, name, d[name], desc, dynamic_typing=True)
            else:
                params[name] = declare(self, name, d[name], desc, dynamic_typing=kind != "string")
        mode = declare(self, "mode", "full", "full (29 states) or six_state (attitude + bias)")
        params["mode"] = mode
        try:
            self.config = FilterConfig.from_params(
                {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in params.items()}
            )
        except ValueError as exc:
            raise EstimatorError(f"estimator parameters: {exc}") from exc
        self.mode = str(mode)
        self.use_imu_covariance = bool(
            declare(
                self,
                "use_imu_covariance",
                True,
                "take the gyro noise s_v from imu/data_raw angular_velocity_covariance when the "
                "messages declare one (REP-145); false: always the s_v parameter",
            )
        )
        #: how ``s_v`` was chosen (``summary["gyro_noise"]``); ``None`` until decided
        self.gyro_noise: dict[str, Any] | None = None
        # topic path: the first decodable IMU message's declared variance, stamps for dT
        self._imu_var: Any = None
        self._imu_var_seen = False
        self._imu_stamps: list[int] = []
        self.topics = {
            "imu": declare(self, "imu_topic", "imu/data_raw", "gyro input (sensor_msgs/Imu)"),
            "mag": declare(self, "mag_topic", "imu/mag", "TAM input (sensor_msgs/MagneticField)"),
            "sun": declare(
                self,
                "sun_topic",
                "sun_sensor/centroid",
                "DSS input (geometry_msgs/PointStamped, px)",
            ),
            "gps": declare(self, "gps_topic", "gps/fix", "positions (sensor_msgs/NavSatFix)"),
            "truth_attitude": declare(
                self, "truth_attitude_topic", "truth/attitude", "truth pass-through into the record"
            ),
            "truth_rate": declare(
                self, "truth_rate_topic", "truth/rate", "truth pass-through into the record"
            ),
            "truth_calibration": declare(
                self,
                "truth_calibration_topic",
                "truth/calibration",
                "truth pass-through into the record",
            ),
            "odometry": declare(
                self, "odometry_topic", "ads/filtered/odometry", "filter output (nav_msgs/Odometry)"
            ),
            "calibration": declare(
                self,
                "calibration_topic",
                "ads/calibration",
                "calibration output (std_msgs/String JSON)",
            ),
            "diagnostics": declare(
                self, "diagnostics_topic", "diagnostics", "health (diagnostic_msgs/DiagnosticArray)"
            ),
        }
        #: the input topics as remapped by ``--ros-args -r`` (the names to read from a bag or
        #: to name in messages); a topic that is not remapped keeps its parameter spelling
        self.bag_topics = dict(self.topics)
        for key in INPUT_TOPICS:
            resolved = self.resolve_topic_name(self.topics[key])
            if bag_io.normalize_topic(resolved) != bag_io.normalize_topic(self.topics[key]):
                self.bag_topics[key] = resolved
        self.trajectory_file = str(
            declare(
                self,
                "trajectory_file",
                "",
                "positions from this CSV file (columns t [UTC s], lat_deg, lon_deg, alt_m; "
                "rocket_ads.telemetry.read_trajectory) instead of the gps_topic; empty = topic",
            )
        )
        #: ``(t_ns, [lat, lon, alt] rows)`` of ``trajectory_file``, or ``None``
        self.trajectory: tuple[Any, Any] | None = None
        if self.trajectory_file:
            from rocket_ads.telemetry import TelemetryError, read_trajectory

            try:
                self.trajectory = read_trajectory(self.trajectory_file)
            except TelemetryError as exc:
                raise EstimatorError(f"estimator parameter trajectory_file: {exc}") from exc
        self.qos_name = str(declare(self, "qos", "replay", "replay (lossless) or sensor (live)"))
        if self.qos_name not in ("replay", "sensor"):
            raise EstimatorError(
                f"estimator parameter qos must be replay or sensor, not {self.qos_name!r}"
            )
        self.window_ns = int(
            float(
                declare(
                    self,
                    "reorder_window_s",
                    0.2,
                    "samples may arrive this late (stamp time) [s]",
                    dynamic_typing=True,
                )
            )
            * 1e9
        )
        odo_rate = float(
            declare(
                self,
                "odometry_rate_hz",
                10.0,
                "odometry publish rate in stamp time; 0 = every step [Hz]",
                dynamic_typing=True,
            )
        )
        cal_rate = float(
            declare(
                self,
                "calibration_rate_hz",
                1.0,
                "calibration publish rate in stamp time (>= 1) [Hz]",
                dynamic_typing=True,
            )
        )
        if odo_rate < 0:
            raise EstimatorError("estimator parameter odometry_rate_hz must be >= 0")
        if cal_rate < 1.0:
            raise EstimatorError("estimator parameter calibration_rate_hz must be >= 1")
        from rocket_ads.postflight.assemble import FIELD_SIGMA_NT

        fs = declare(
            self,
            "reference_field_sigma",
            FIELD_SIGMA_NT,
            "reference-field error considered in the published covariances [nT per ECI "
            "axis] (the filter does not estimate it; 0: the filter's own covariance)",
            dynamic_typing=True,
        )
        if isinstance(fs, bool) or not isinstance(fs, (int, float)):
            raise EstimatorError(
                f"estimator parameter reference_field_sigma must be a number of nT, got {fs!r}"
            )
        self.field_sigma = float(fs)
        if not (self.field_sigma >= 0.0 and math.isfinite(self.field_sigma)):
            raise EstimatorError(
                f"estimator parameter reference_field_sigma must be >= 0 nT, got {self.field_sigma}"
            )
        self.odo_period_ns = 0 if odo_rate == 0 else int(round(1e9 / odo_rate))
        self.cal_period_ns = int(round(1e9 / cal_rate))
        self.record_path = str(declare(self, "record", "", "state record bag folder; empty = none"))
        self.record_storage = str(declare(self, "record_storage", "mcap", "mcap or sqlite3"))
        #: the flight bag played to this node by rocket-ads (its meta's ``source_bag``)
        self.source_bag: str | None = None
        self.input_bag = str(
            declare(self, "input_bag", "", "read this bag directly instead of subscribing")
        )
        lookahead = int(
            declare(
                self,
                "position_lookahead",
                24,
                "gps samples beyond a stamp before it is processed [1]",
            )
        )
        self.idle_timeout_s = float(
            declare(
                self,
                "idle_timeout_s",
                0.0,
                "topic path: end the run (complete, as at the end of a bag) once no input "
                "message arrived for this long after the first one, e.g. when the player is "
                "done [s wall time]; 0 = run until Ctrl-C (which still processes what was "
                "received before closing the record)",
                dynamic_typing=True,
            )
        )
        self._t_last_input = time.monotonic()
        self._idle_checks = 0
        self.position_extrapolation_s = float(
            declare(
                self,
                "position_extrapolation_s",
                POSITION_EXTRAPOLATION_S,
                "when the position track ends before the sensors (starts after them), "
                "continue it this long on the ballistic arc of its last (first) 20 s "
                "(rocket_ads/reference/extrapolation.py; logged as a warning) so those "
                "magnetometer readings keep their reference field [s]; 0 = readings outside "
                "the track are rejected (no_position)",
                dynamic_typing=True,
            )
        )
        #: the position track's end and its extrapolation (the record's metas)
        self.position_track: dict[str, Any] | None = None
        self.advance_every = max(
            1,
            int(declare(self, "advance_every", 64, "advance the filter every N input samples [1]")),
        )
        adv_period = float(
            declare(
                self,
                "advance_period_s",
                0.1,
                "also advance on this wall-time period [s]",
                dynamic_typing=True,
            )
        )
        diag_period = float(
            declare(
                self,
                "diagnostics_period_s",
                1.0,
                "diagnostics publish period (wall time) [s]",
                dynamic_typing=True,
            )
        )
        self.gap_ns = int(
            float(
                declare(
                    self,
                    "gap_s",
                    0.1,
                    "a gyro interval above this is a gap [s]",
                    dynamic_typing=True,
                )
            )
            * 1e9
        )

        vdef = ValidationConfig()
        vparams: dict[str, Any] = {"gap_s": self.gap_ns * 1e-9}
        for name, desc in VALIDATION_PARAMS.items():
            if name == "gap_s":
                continue
            default = getattr(vdef, name)
            vparams[name] = declare(
                self, name, default, desc, dynamic_typing=not isinstance(default, int)
            )
        try:
            self.validation = ValidationConfig.from_params(vparams)
        except ValueError as exc:
            raise EstimatorError(f"estimator parameters: {exc}") from exc

        self.done = False
        self.done_future: Future = Future()
        self.exit_code = 0
        self.summary: dict[str, Any] = {}
        self.error: str | None = None
        self._t_wall0 = time.monotonic()
        self._n_in = 0
        self._last_gyro_t = -(2**63)
        self._next_odo = -(2**63)
        self._gyro_noise: np.ndarray | None = None  # per-sample gyro noise variance (3,)
        self._next_cal = -(2**63)
        self._last_chunk: StepChunk | None = None
        self._holes_written = (0, 0, 0)  # hole_var, reacquired, lost entries in "holes" metas
        self._nis_hist: dict[str, list[tuple[float, int]]] = {"tam": [], "dss": []}
        self.published = {"odometry": 0, "calibration": 0, "diagnostics": 0}
        self._first_stamp: int | None = None
        self._open_meta: dict[str, Any] | None = None  # the "open" meta until a stamp is known
        self._bag_exc: Exception | None = None
        self._raw: dict[str, list[bytes]] = {"imu": [], "mag": [], "sun": []}
        #: messages taken per subscription (``imu``, ``mag``, ``sun``, ``gps``, pass-through
        #: topic names), in arrival order
        self.delivered: dict[str, int] = {}
        #: True: the filter is advanced only by :meth:`advance_to` (a replay driver that knows
        #: what has been delivered, :class:`rocket_ads.pipeline.DeliveryHorizon`), not by
        #: ``latest stamp - reorder_window_s``
        self.external_horizon = False
        self._sub_of: dict[str, Any] = {}
        self.drain = bool(
            declare(self, "drain", True, "take every queued sensor message in one callback")
        )
        self.passthrough = bool(
            declare(self, "passthrough", True, "copy the truth topics into the record")
        )

        self.reference: Any = (
            None
            if self.input_bag
            else StreamingReference(lookahead, extend_s=self.position_extrapolation_s)
        )
        names = {
            "gyro": self.bag_topics["imu"],
            "mag": self.bag_topics["mag"],
            "sun": self.bag_topics["sun"],
            "gps": self.bag_topics["gps"],
        }
        pre_start_s = float(
            declare(
                self,
                "pre_start_s",
                PRE_START_S,
                "gyro before the first step kept in the record for the products (the smoother "
                "carries its start back over it; older samples are dropped) [s]; 0 = none",
                dynamic_typing=True,
            )
        )
        self.filter = StreamingFilter(
            self.config,
            self.reference,
            on_steps=self._on_steps,
            log=self.get_logger().info,
            validation=self.validation,
            names=names,
            pre_start_s=pre_start_s,
        )
        self.get_logger().info(
            f"gyro readings: {self.config.gyro_sample} ("
            + {
                "hold": "each held until the next sample, the paper's model; a real IMU "
                "sampling the rate at its stamps needs gyro_sample:=instantaneous, a "
                "delta-angle one gyro_sample:=mean",
                "instantaneous": "the rate at each stamp; intervals hold the two-sample rate",
                "mean": "the mean rate over the interval ending at each stamp; intervals hold "
                "the two-sample rate",
            }[self.config.gyro_sample]
            + ")"
        )
        #: how the start was chosen (``summary["start"]``)
        self.start_info: dict[str, Any] = {"method": "initializer"}
        start_t = int(
            declare(
                self,
                "start_t_ns",
                0,
                "explicit start stamp (UTC ns) with start_q instead of the initializer; "
                "0 = initializer (or the two-pass start, pilot_window_s) [ns]",
            )
        )
        start_q = declare(
            self,
            "start_q",
            [0.0, 0.0, 0.0, 1.0],
            "explicit start attitude, quaternion [x, y, z, w] (ECI -> body), with start_t_ns",
            dynamic_typing=True,
        )
        if start_t != 0:
            try:
                self.set_start(start_t, list(start_q), method="explicit")
            except ValueError as exc:
                raise EstimatorError(f"estimator parameters start_t_ns/start_q: {exc}") from exc
        self.gaps = self.filter.screen.gaps
        self._store = bag_io.typestore()
        self.recorder: Any = None
        if self.record_path:
            from rocket_ads.record import RecordWriter

            self.recorder = RecordWriter(self.record_path, storage=self.record_storage).open()
            self._write_meta("open")

        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from std_msgs.msg import String

        depth = int(
            declare(
                self,
                "output_depth",
                1000,
                "reliable KEEP_LAST depth of the output publishers (the steps held "
                "back during the start's NIS watch come out in one burst) [1]",
            )
        )
        out_qos = _output_qos(depth)
        self._pub_odo = self.create_publisher(
            Odometry, self.topics["odometry"], out_qos, event_callbacks=lean_pub_events()
        )
        self._pub_cal = self.create_publisher(
            String, self.topics["calibration"], out_qos, event_callbacks=lean_pub_events()
        )
        self._pub_diag = self.create_publisher(
            DiagnosticArray, self.topics["diagnostics"], 10, event_callbacks=lean_pub_events()
        )
        self._String = String
        self._subs: list[Any] = []
        if self.input_bag:
            self._bag_timer = self.create_timer(0.0, self._run_bag_once)
        else:
            if self.trajectory is not None:
                tt, llh = self.trajectory
                for k in range(tt.size):
                    self.filter.add_position(int(tt[k]), *(float(x) for x in llh[k]))
                self._record_trajectory()
            self._subscribe()
            self._adv_timer = self.create_timer(adv_period, self._advance)
        self._diag_timer = self.create_timer(diag_period, self._publish_diagnostics)

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self) -> None:
        from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
        from sensor_msgs.msg import Imu, MagneticField, NavSatFix
        from std_msgs.msg import String

        qos = replay_qos() if self.qos_name == "replay" else sensor_qos()
        ev = lean_sub_events()
        t = self.topics
        subs: list[tuple[Any, str, Any]] = [
            (Imu, t["imu"], self._raw_cb("imu")),
            (MagneticField, t["mag"], self._raw_cb("mag")),
            (PointStamped, t["sun"], self._raw_cb("sun")),
        ]
        if self.trajectory is None:
            subs.append((NavSatFix, t["gps"], self._draining("gps", self._on_gps)))
        if self.passthrough:
            subs += [
                (
                    QuaternionStamped,
                    t["truth_attitude"],
                    self._pass(t["truth_attitude"], "geometry_msgs/msg/QuaternionStamped"),
                ),
                (
                    Vector3Stamped,
                    t["truth_rate"],
                    self._pass(t["truth_rate"], "geometry_msgs/msg/Vector3Stamped"),
                ),
                (String, t["truth_calibration"], self._on_truth_cal),
            ]
        for typ, topic, cb in subs:
            sub = self.create_subscription(typ, topic, cb, qos, raw=True, event_callbacks=ev)
            self._subs.append(sub)
            kind = getattr(cb, "kind", None)
            if kind is not None:
                self._sub_of[kind] = sub

    @property
    def received(self) -> int:
        """Input messages received (all subscribed topics, pass-through included)."""
        return self._n_in

    def _raw_cb(self, kind: str) -> Any:
        """Sensor callback: buffer the raw CDR bytes (decoded in bulk by :meth:`_advance`)."""
        raw_lists = self._raw  # its lists are swapped out by _decode_raw: look up each time

        def one(raw: bytes) -> None:
            raw_lists[kind].append(raw)

        return self._draining(kind, one)

    def _draining(self, kind: str, one: Callable[[bytes], None]) -> Any:
        """A subscription callback that handles its message with ``one(raw)`` and then every
        other message already queued on the same subscription (``self._sub_of[kind]``).

        An executor takes one message per subscription and wait cycle, while the player (and a
        burst of live telemetry) delivers many per cycle on every topic: a callback that took
        one would let its queue grow until the reader's history limit, where the reliable
        replay stalls (seen on caper's 10 Hz ``gps/fix`` beside a 20 Hz gyro).  ``drain``
        false takes one per cycle.
        """
        subs = self._sub_of

        delivered = self.delivered

        def cb(raw: bytes) -> None:
            one(raw)
            n = 1
            sub = subs.get(kind)
            while sub is not None and self.drain and n < 4096:
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, True)
                except Exception:  # noqa: BLE001 - destroyed handle: nothing to drain
                    got = None
                if got is None:
                    break
                one(got[0])  # its errors propagate, as for the first message
                n += 1
            delivered[kind] = delivered.get(kind, 0) + n
            self._tick(n)

        cb.kind = kind  # type: ignore[attr-defined]
        return cb

    def _tick(self, n: int = 1) -> None:
        before = self._n_in
        self._n_in += n
        self._t_last_input = time.monotonic()
        if self._n_in // self.advance_every != before // self.advance_every:
            self._advance()
            # idle time is time without input, not the node's own processing (a long step,
            # numba's first compile): while it ran, messages may have queued up
            self._t_last_input = time.monotonic()

    def _decode_raw(self) -> None:
        """Decode the buffered raw sensor messages (vectorised CDR path of bag_io, with the
        per-message decoders as fallback) and hand them to the filter, topic by topic."""
        from geometry_msgs.msg import PointStamped
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Imu, MagneticField

        for kind, cls, dec in (
            ("imu", Imu, bag_io.imu_to_array),
            ("mag", MagneticField, bag_io.mag_to_array),
            ("sun", PointStamped, bag_io.sun_to_array),
        ):
            raws = self._raw[kind]
            if not raws:
                continue
            self._raw[kind] = []
            fast = bag_io._fast_decode(kind, raws)
            if fast is not None:
                t_arr, vals = fast
                if kind == "mag":
                    vals = vals * bag_io.NT_PER_TESLA
                items: Any = zip(t_arr.tolist(), vals)
            else:
                items = self._decode_each(kind, raws, cls, dec, deserialize_message)
            if kind == "imu":
                if self.gyro_noise is None:
                    items = list(items)
                    self._note_imu_noise(raws, [t for t, _ in items])
                for t, w in items:
                    self._note_stamp(t)
                    self.filter.add_gyro(t, w)
            elif kind == "mag":
                for t, b in items:
                    self._note_stamp(t)
                    self.filter.add_mag(t, b)
            else:
                for t, x in items:
                    self._note_stamp(t)
                    self.filter.add_sun(t, float(np.asarray(x).reshape(-1)[0]))

    def _decode_each(
        self, kind: str, raws: list[bytes], cls: Any, dec: Any, deserialize: Any
    ) -> list[tuple[int, Any]]:
        """Per-message decoding; a message that does not decode is rejected (``undecodable``)."""
        key = {"imu": "gyro"}.get(kind, kind)
        out = []
        for r in raws:
            try:
                out.append(dec(deserialize(r, cls)))
            except Exception as exc:  # noqa: BLE001 - any decoding failure is bad input
                self._undecodable(key, r, exc)
        return out

    def _undecodable(self, key: str, raw: bytes, exc: Exception) -> None:
        t = bag_io.raw_header_stamp(raw)
        self.filter.rejections.add(
            key, "undecodable", t, f"message does not decode ({type(exc).__name__}: {exc})"
        )
        if self.filter.screen is not None:
            self.filter.screen.received[key] += 1
        else:
            self.filter.received[key] += 1

    def _on_gps(self, raw: bytes) -> None:
        """One ``gps/fix`` message (see :meth:`_draining`): to the filter and the record."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import NavSatFix

        try:
            msg = deserialize_message(raw, NavSatFix)
            t, llh = bag_io.gps_to_array(msg)
        except Exception as exc:  # noqa: BLE001 - bad input, counted
            self._undecodable("gps", raw, exc)
            return
        if int(msg.status.status) < 0:
            if self.filter.screen is not None:
                self.filter.screen.received["gps"] += 1
            else:
                self.filter.received["gps"] += 1
            self.filter.rejections.add("gps", "no_fix", t, "NavSatFix status NO_FIX")
        else:
            self.filter.add_position(t, float(llh[0]), float(llh[1]), float(llh[2]))
        self._record_raw(self.topics["gps"], "sensor_msgs/msg/NavSatFix", t, raw)

    def _pass(self, topic: str, msgtype: str) -> Any:
        """Pass-through callback: the raw message into the record at its header stamp."""

        def one(raw: bytes) -> None:
            self._record_raw(topic, msgtype, bag_io.raw_header_stamp(raw), raw)

        return self._draining(topic, one)

    def _on_truth_cal(self, raw: bytes) -> None:
        t = self._first_stamp if self._first_stamp is not None else self.filter.latest_t_ns
        self._record_raw(self.topics["truth_calibration"], "std_msgs/msg/String", max(t, 0), raw)
        self._tick()

    def _note_stamp(self, t: int) -> None:
        if self._first_stamp is None:
            self._first_stamp = t
            if t > 0:  # (a bogus zero stamp would put the record's start back in 1970)
                self._flush_open_meta(t)

    def _epoch_hint(self) -> str | None:
        """What to say when every stamp is before 1990 (the latest one the filter took is):
        a clock counting from boot, not UTC.  One bogus early stamp does not count."""
        t = int(self.filter.latest_t_ns)
        if t <= -(2**62) or t >= UTC_FLOOR_NS:
            return None
        return (
            f"the stamps are before 1990 (the latest, {iso_stamp(t)}, {t} ns): header.stamp "
            "must be the UTC time of sampling (INTERFACES.md), not the time since boot; the "
            "IGRF epoch and the sun's position are taken from it"
        )

    def _record_trajectory(self) -> None:
        """The trajectory file's positions into the record, as ``gps/fix`` messages (the
        smoother takes the positions of its products from there)."""
        if self.trajectory is None:
            return
        tt, llh = self.trajectory
        raws = bag_io.encode_positions(tt, llh[:, 0], llh[:, 1], llh[:, 2])
        for k, raw in enumerate(raws):
            self._record_raw(self.topics["gps"], bag_io.MSGTYPES["gps"], int(tt[k]), raw)

    def _record_raw(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> None:
        rec = self.recorder
        if rec is None or rec.closed:
            return
        if not rec.has_topic(topic):
            rec.add_topic(topic, msgtype)
        rec.write_raw(topic, t_ns, raw)

    # ------------------------------------------------------------------ processing
    def _advance(self) -> None:
        if self.done:
            return
        idle = time.monotonic() - self._t_last_input
        if self.idle_timeout_s > 0 and self._n_in > 0 and idle > self.idle_timeout_s:
            # the source has stopped (a player that is done, the end of a flight's
            # telemetry): the end of the run, complete.  Only on the second idle check in a
            # row: the executor serves timers before subscriptions, so a message queued
            # behind this timer is taken (and resets the clock) before that check
            self._idle_checks += 1
            if self._idle_checks >= 2:
                self.get_logger().info(
                    f"no input for {idle:.1f} s (idle_timeout_s {self.idle_timeout_s:g}): "
                    "finishing the run"
                )
                self.finish_run()
                return
        else:
            self._idle_checks = 0
        t0 = time.monotonic()
        self._decode_raw()
        lat = self.filter.latest_t_ns
        if lat > -(2**62) and not self.external_horizon:
            self.filter.advance(lat - self.window_ns)
        if time.monotonic() - t0 > 0.5:  # long processing is not idle time either
            self._t_last_input = max(self._t_last_input, time.monotonic())

    def advance_to(self, until_t_ns: int) -> None:
        """Decode what is buffered and declare the stamps ``<= until_t_ns`` final (with
        :attr:`external_horizon`: the replay driver knows nothing older is still to come)."""
        if self.done:
            return
        self._decode_raw()
        self.filter.advance(int(until_t_ns))

    def _on_steps(self, c: StepChunk) -> None:
        if c.k0 == 0 and self.recorder is not None:
            self._write_meta("started")
        if self.recorder is not None:
            self.recorder.write_chunk(c)
            self._write_holes(int(c.t_ns[-1]))
        self._last_chunk = c
        for key, nis, used, dof in (
            ("tam", c.tam_nis, c.tam_used, 3),
            ("dss", c.dss_nis, c.dss_used, 1),
        ):
            ok = used & np.isfinite(nis)
            h = self._nis_hist[key]
            h.extend((float(v), dof) for v in nis[ok][-200:])
            del h[:-200]
        self._publish_odometry(c)
        self._publish_calibration(c)

    def _odometry_rows(self, c: StepChunk) -> np.ndarray:
        if self.odo_period_ns == 0:
            return np.arange(c.size)
        rows = []
        nxt = self._next_odo
        for i, t in enumerate(c.t_ns.tolist()):
            if t >= nxt:
                rows.append(i)
                nxt = t + self.odo_period_ns
        self._next_odo = nxt
        return np.asarray(rows, dtype=np.int64)

    def _publish_odometry(self, c: StepChunk) -> None:
        from rocket_ads.postflight.assemble import considered, gyro_noise_variance, rate_sigma
        from rocket_ads.postflight.products import odometry_cdr_batch, odometry_covariances

        tg = c.t_ns[np.asarray(c.is_gyro, dtype=bool)]
        if tg.size >= 2:  # the gyro interval of the white noise's per-sample variance
            self._gyro_noise = gyro_noise_variance(self.config.qc(), tg, self.config.gyro_sample)
        rows = self._odometry_rows(c)
        if rows.size == 0:
            return
        q = c.q_plus[rows]
        P = c.P_plus[rows]
        D = c.sens_plus[rows]  # the field error considered, as the products do
        sc = self.field_sigma
        sig_w = rate_sigma(considered(P[:, 3:12, 3:12], D[:, 3:12], sc), c.gyro[rows],
                           self._gyro_noise)  # fmt: skip
        pose, twist = odometry_covariances(q, considered(P[:, 0:3, 0:3], D[:, 0:3], sc), sig_w,
                                           None)  # fmt: skip
        pos = None
        if self.reference is not None and hasattr(self.reference, "position_eci"):
            try:
                pos = self.reference.position_eci(c.t_ns[rows])
            except ValueError:
                pos = None
        raws = odometry_cdr_batch(self._store, c.t_ns[rows], q, c.w_hat[rows], pos, pose, twist)
        for i in range(rows.size):
            data = raws[i].tobytes()
            self._pub_odo.publish(data)
            self._record_raw(
                self.topics["odometry"], "nav_msgs/msg/Odometry", int(c.t_ns[rows[i]]), data
            )
        self.published["odometry"] += int(rows.size)

    def _publish_calibration(self, c: StepChunk, force: bool = False) -> None:
        rows: list[int] = []
        nxt = self._next_cal
        for i, t in enumerate(c.t_ns.tolist()):
            if t >= nxt:
                rows.append(i)
                nxt = t + self.cal_period_ns
        self._next_cal = nxt
        if force and (not rows or rows[-1] != c.size - 1):
            rows.append(c.size - 1)
        for i in rows:
            self._send_calibration(int(c.t_ns[i]), c.cal_plus[i], c.P_plus[i], c.sens_plus[i])

    def _send_calibration(
        self, t_ns: int, cal: np.ndarray, P: np.ndarray, D: np.ndarray | None = None
    ) -> None:
        from rocket_ads.estimation.coordinates import to_model
        from rocket_ads.postflight.assemble import considered

        if D is not None:  # the field error considered, as the products do
            P = considered(P[None], D[None], self.field_sigma)[0]

        # MODEL.md's coordinates (the filter holds the TAM bias as c = Sm b)
        cal, Pm = to_model(cal, P)
        assert Pm is not None
        sig = np.sqrt(np.maximum(np.diagonal(Pm)[3:], 0.0))
        text = json.dumps(
            {
                "names": list(CAL_NAMES),
                "values": [float(v) for v in cal],
                "sigmas": [float(v) for v in sig],
                "units": list(CAL_UNITS),
                "stamp": int(t_ns),
                "source": "filter",
            }
        )
        self._pub_cal.publish(self._String(data=text))
        self.published["calibration"] += 1
        rec = self.recorder
        if rec is not None and not rec.closed:
            from rocket_ads.record import CALIBRATION_MSGTYPE, TOPIC_CALIBRATION

            T = self._store.types
            sec, nsec = divmod(int(t_ns), _NS)
            msg = T[CALIBRATION_MSGTYPE](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="body"
                ),
                names=list(CAL_NAMES),
                values=np.asarray(cal, dtype=np.float64),
                sigmas=sig,
                units=list(CAL_UNITS),
                source="filter",
            )
            if not rec.has_topic(TOPIC_CALIBRATION):
                rec.add_topic(TOPIC_CALIBRATION, CALIBRATION_MSGTYPE)
            rec.write_msg(TOPIC_CALIBRATION, t_ns, msg, CALIBRATION_MSGTYPE)

    # ------------------------------------------------------------------ diagnostics
    def status(self) -> dict[str, Any]:
        """The health facts published on ``diagnostics`` (JSON-ready)."""
        from rocket_ads.postflight.solution import nis_bounds

        sf = self.filter
        nis: dict[str, Any] = {}
        for key, dof in (("tam", 3), ("dss", 1)):
            h = self._nis_hist[key]
            if h:
                vals = np.array([v for v, _ in h])
                lo, hi = nis_bounds(vals.size, dof)
                nis[key] = {
                    "mean": float(vals.mean()),
                    "n": int(vals.size),
                    "dof": dof,
                    "lo": float(lo),
                    "hi": float(hi),
                }
        return {
            "phase": sf.phase,
            "initialised": sf.started,
            "steps": sf.steps_emitted,
            "nis": nis,
            "received": sf.received_counts,
            "accepted": dict(sf.accepted),
            "rejected": sf.rejections.as_dict(),
            "pending": sf.pending,
            "gaps": dict(self.gaps),
            "published": dict(self.published),
        }

    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = self.status()
        level = DiagnosticStatus.OK
        if st["phase"] == "wait":
            text = "waiting for a valid start (first sun reading)"
            level = DiagnosticStatus.WARN
        elif st["phase"] == "watch":
            text = "started; watching the NIS before accepting the start"
        elif self.done:
            text = "finished"
        else:
            text = "initialised, running"
        kv = [
            KeyValue(key="phase", value=st["phase"]),
            KeyValue(key="initialised", value=str(st["initialised"])),
            KeyValue(key="steps", value=str(st["steps"])),
            KeyValue(key="pending", value=str(st["pending"])),
            KeyValue(key="gyro_gaps", value=str(st["gaps"]["count"])),
            KeyValue(key="gyro_max_gap_s", value=f"{st['gaps']['max_s']:.3f}"),
        ]
        for key, v in st["nis"].items():
            kv.append(KeyValue(key=f"nis_{key}_mean", value=f"{v['mean']:.3f}"))
            kv.append(KeyValue(key=f"nis_{key}_bounds", value=f"{v['lo']:.3f}..{v['hi']:.3f}"))
            # above the bounds the innovations exceed what the noise model allows (a wrong
            # model or an overconfident filter): WARN.  Below them the measurement noise is
            # set conservatively, as the shipped s_tam is (300 nT for a 190 nT sensor, to
            # cover the reference-field error, MODEL.md 11): reported, not a fault
            verdict = "inside"
            if v["mean"] > v["hi"]:
                verdict = "above"
            elif v["mean"] < v["lo"]:
                verdict = "below"
            kv.append(KeyValue(key=f"nis_{key}_verdict", value=verdict))
            if verdict == "above":
                level = max(level, DiagnosticStatus.WARN)
                text += f"; {key} NIS above its 95% bounds"
        for topic in st["received"]:
            kv.append(KeyValue(key=f"{topic}_received", value=str(st["received"][topic])))
            kv.append(KeyValue(key=f"{topic}_accepted", value=str(st["accepted"][topic])))
        for topic, reasons in st["rejected"].items():
            for reason, n in reasons.items():
                kv.append(KeyValue(key=f"{topic}_rejected_{reason}", value=str(n)))
                level = max(level, DiagnosticStatus.WARN)
        if st["gaps"]["count"]:
            level = max(level, DiagnosticStatus.WARN)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [
            DiagnosticStatus(
                level=level,
                name="rocket_ads: estimator",
                message=text,
                hardware_id="rocket_ads",
                values=kv,
            )
        ]
        self._pub_diag.publish(arr)
        self.published["diagnostics"] += 1

    # ------------------------------------------------------------------ record meta
    def _note_track_start(
        self, source: str, start_ns: int, extension: Any, first_mag_ns: int
    ) -> None:
        """Log (WARN) and keep for the metas where the magnetometer readings start before the
        position track (a receiver that acquired late): how much of them the ballistic
        continuation before its start covers."""
        self._note_track_side(source, False, start_ns, extension, first_mag_ns)

    def _note_track_end(self, source: str, end_ns: int, extension: Any, last_mag_ns: int) -> None:
        """Log (WARN) and keep for the metas where the magnetometer readings outlast the
        position track: how much of them the ballistic continuation covers."""
        self._note_track_side(source, True, end_ns, extension, last_mag_ns)

    def _note_track_side(
        self, source: str, end: bool, edge_ns: int, extension: Any, mag_ns: int
    ) -> None:
        """:meth:`_note_track_end` (``end``) and :meth:`_note_track_start`: the magnetometer
        readings beyond that end of the track, the continuation's reach, the warning."""
        from rocket_ads.reference import EXTRAPOLATION_TOLERANCE_NS

        w = (
            {"verb": "ends", "rel": "before the last", "side": "after it", "part": "last",
             "back": "", "wrong": "under thrust or drag", "more": "later",
             "not": "a parachute), so it is not continued"}
            if end else
            {"verb": "starts", "rel": "after the first", "side": "before it", "part": "first",
             "back": " back", "wrong": "before burnout", "more": "earlier",
             "not": "a rocket on the pad) or their arc back is at once below the ground, so "
                    "it is not continued back"}
        )  # fmt: skip
        beyond_ns = (mag_ns - edge_ns) if end else (edge_ns - mag_ns)
        beyond_s = beyond_ns * 1e-9
        reach = (extension.t1_ns if end else extension.t0_ns) if extension is not None else None
        keys = ("end_ns", "extended_until_ns", "mag_after_end_s") if end else (
            "start_ns", "extended_from_ns", "mag_before_start_s")  # fmt: skip
        track = {} if end or self.position_track is None else self.position_track
        track.update(zip(keys, (edge_ns, None if reach is None else int(reach),
                                max(beyond_s, 0.0)), strict=True))  # fmt: skip
        self.position_track = track
        if beyond_ns <= EXTRAPOLATION_TOLERANCE_NS:
            return
        at = f"{edge_ns} ns ({iso_stamp(edge_ns)})"
        head = (
            f"{source}: the position track {w['verb']} at {at}, {beyond_s:.1f} s {w['rel']} "
            "magnetometer reading"
        )
        if reach is None:
            why = (
                "position_extrapolation_s is 0"
                if self.position_extrapolation_s <= 0
                else f"the track's {w['part']} 20 s are not ballistic (their acceleration is "
                f"not gravity within 1 m/s^2: thrust, drag, {w['not']}"
            )
            self.get_logger().warning(
                f"{head}, and {why}; the readings {w['side']} have no reference field and are "
                "rejected (no_position): give positions for the whole flight (a trajectory file)"
            )
            return
        covered = min(beyond_s, abs(int(reach) - edge_ns) * 1e-9)
        self.get_logger().warning(
            f"{head}; {covered:.1f} s of it use positions extrapolated{w['back']} on the "
            f"ballistic arc of the track's {w['part']} 20 s (position_extrapolation_s "
            f"{self.position_extrapolation_s:g} s; wrong {w['wrong']})"
            + (
                f"; {w['more']} readings are rejected (no_position)"
                if covered < beyond_s - EXTRAPOLATION_TOLERANCE_NS * 1e-9
                else ""
            )
        )

    def _note_track_gaps(self, source: str, gaps: list[dict[str, Any]]) -> None:
        """Log (WARN) and keep for the metas the position track's gaps over ``GAP_S`` (all
        of them in the metas; a warning where a ballistic arc fills one)."""
        track = self.position_track if self.position_track is not None else {}
        track["gaps"] = [dict(g) for g in gaps]
        self.position_track = track
        for g in gaps:
            if g["filled_from"] is None:
                continue
            a, b = int(g["start_ns"]), int(g["end_ns"])
            f0, f1 = (int(x) for x in g["fill_ns"])
            self.get_logger().warning(
                f"{source}: a gap of {(b - a) * 1e-9:.1f} s in the position track, from {a} ns "
                f"({iso_stamp(a)}) to {b} ns; the fixes after it are ballistic, those before "
                f"it are not (the rocket on the launcher, a boost): positions from "
                f"{iso_stamp(f0)} to {iso_stamp(f1)} ({(f1 - f0) * 1e-9:.0f} s) are the "
                f"ballistic arc of the fixes after it, back in time (wrong before burnout), "
                f"the rest of the gap the spline's (position_extrapolation_s "
                f"{self.position_extrapolation_s:g} s)"
            )

    def _write_meta(self, kind: str, **extra: Any) -> None:
        from rocket_ads.record import clean_json, config_to_dict

        rec = self.recorder
        if rec is None or rec.closed:
            return
        sf = self.filter
        # the flight bag this run read (absolute): input_bag, or the bag rocket-ads
        # estimate/process played to it; None for a live topic source
        source = str(Path(self.input_bag).resolve()) if self.input_bag else self.source_bag
        meta: dict[str, Any] = {
            "kind": kind,
            "config": config_to_dict(self.config),
            "mode": self.mode,
            "topics": dict(self.topics),
            "input_bag": self.input_bag or None,
            "source_bag": source,
            "position_track": self.position_track,
            "reorder_window_s": self.window_ns * 1e-9,
            "wall_s": time.monotonic() - self._t_wall0,
            **sf.summary(),
        }
        meta["gyro_noise"] = self.gyro_noise
        # what the record's TAM-bias slots hold (rocket_ads.estimation.coordinates)
        meta["tam_bias_coordinates"] = BIAS_COORDINATES
        if kind != "open":
            meta["gyro_reg0"] = None if sf.gyro_reg0 is None else sf.gyro_reg0.tolist()
        meta.update(extra)
        t = sf.latest_t_ns if sf.latest_t_ns > -(2**62) else (self._first_stamp or 0)
        if kind == "started" and sf.init_t_ns is not None:
            t = sf.init_t_ns
        if kind == "open" and t <= 0:
            # no stamp yet: written at the first sample's stamp (a message at log time 0 would
            # make the record bag start in 1970 for ros2 bag info / play)
            self._open_meta = clean_json(meta)
            return
        self._flush_open_meta(int(t))
        rec.write_meta(max(int(t), 0), clean_json(meta))

    def _write_holes(self, t_ns: int) -> None:
        """Write the gyro holes' noise and re-acquisitions found since the last chunk as a
        ``holes`` meta, so that a record without its ``end`` meta (an interrupted run, read
        with ``recover``) rebuilds the same transitions (record.read_record gathers them)."""
        from rocket_ads.record import clean_json

        rec, sf = self.recorder, self.filter
        if rec is None or rec.closed:
            return
        n_h, n_r, n_l = self._holes_written
        now = (len(sf.hole_var), len(sf.reacquired), len(sf.lost_stretches))
        if now == (n_h, n_r, n_l):
            return
        summ = sf.summary()
        meta = {"kind": "holes", "hole_var": summ["hole_var"][n_h:],
                "reacquired": summ["reacquired"][n_r:], "lost": summ["lost"][n_l:]}  # fmt: skip
        self._holes_written = now
        rec.write_meta(max(int(t_ns), 0), clean_json(meta))

    def _flush_open_meta(self, t_ns: int) -> None:
        """Write the deferred ``open`` meta at ``t_ns`` (once)."""
        meta, self._open_meta = self._open_meta, None
        rec = self.recorder
        if meta is not None and rec is not None and not rec.closed:
            rec.write_meta(max(int(t_ns), 0), meta)

    # ------------------------------------------------------------------ the end
    def finish_run(self, status: str = "ok") -> dict[str, Any]:
        """Finish the filter, publish the final calibration and diagnostics, close the record.

        Args:
            status: ``ok`` for a normal end, else why the run stopped (``interrupted``,
                ``failed: ...``); the record's ``end`` meta says ``complete`` only for ``ok``.

        Returns:
            The run summary.  Idempotent.
        """
        if self.done:
            return self.summary
        err: Exception | None = None
        # an interrupted run first processes what it has received (the samples still in the
        # reorder window and waiting for positions): nothing that arrived is lost; its record
        # still says complete: false (the source may not have ended)
        drain = status == "ok" or (status == "interrupted" and not self.filter.dirty)
        if status == "interrupted" and self.filter.dirty:
            self.get_logger().info(
                "interrupted inside the filter: the record keeps the steps emitted so far"
            )
        if drain:
            try:
                self._decode_raw()
                self.filter.finish()
                ref = self.reference
                # the topic path (process_bag notes the end of its whole-track model itself)
                end = ref.track_end_ns if isinstance(ref, StreamingReference) else None
                if end is not None and ref.count >= 2:
                    src = (
                        f"trajectory file {self.trajectory_file}"
                        if self.trajectory is not None
                        else f"topic {self.bag_topics['gps']!r}"
                    )
                    self._note_track_end(src, end, ref.extension, int(self.filter.last_mag_t_ns))
                    self._note_track_start(
                        src, int(ref.track_start_ns), ref.start_extension,
                        int(self.filter.first_mag_t_ns),
                    )  # fmt: skip
                    self._note_track_gaps(src, ref.gaps)
            except KeyboardInterrupt:  # a second Ctrl-C: close the record as it is
                status = "interrupted"
            except Exception as exc:  # noqa: BLE001 - still close the record below
                if status == "ok":
                    err = exc
                    status = f"failed: {type(exc).__name__}: {exc}"
        if self.gyro_noise is None:  # too few gyro samples (or none) to decide: the parameter
            self._noise_from_parameter(
                f"fewer than {NOISE_MIN_INTERVALS} gyro intervals to take dT from"
            )
        self.done = True
        c = self._last_chunk
        if c is not None and c.size:
            try:
                self._send_calibration(
                    int(c.t_ns[-1]), c.cal_plus[-1], c.P_plus[-1], c.sens_plus[-1]
                )
            except Exception:  # noqa: BLE001, S110 - publishing at shutdown may fail
                pass
        sf = self.filter
        summ = self.status()
        summ.update(sf.summary())
        summ["status"] = status
        summ["start"] = dict(self.start_info)
        summ["gyro_noise"] = None if self.gyro_noise is None else dict(self.gyro_noise)
        summ["gyro_sample"] = self.config.gyro_sample
        summ["complete"] = status == "ok" and sf.started
        summ["wall_s"] = time.monotonic() - self._t_wall0
        # a topic losing a noticeable share of its samples: said at the end, not only in the
        # INFO line of each rejection (the run goes on; the solution is the worse for it)
        summ["input_warnings"] = rejection_warnings(
            summ.get("received", {}), summ.get("rejected", {}), sf.rejections.names,
            sf.rejections.first,
        )  # fmt: skip
        if hint := self._epoch_hint():
            summ["input_warnings"].insert(0, hint)
        for line in summ["input_warnings"]:
            self.get_logger().warning(line)
        if (b := sf.bridged)["count"]:
            self.get_logger().info(
                f"{self.bag_topics['imu']}: {b['count']} holes in the gyro readings (lost "
                f"samples) bridged, the longest {b['max_s']:.3f} s, the first at "
                f"{b['first_t_ns']} ns (gyro_bridge_s {self.config.gyro_bridge_s:g} s)"
            )
        if not sf.started and status == "ok":
            n_sun = sf.accepted.get("sun", 0)
            summ["complete"] = False
            # the start needs a sun reading with the TAM readings around it: say which of
            # them were missing or rejected, and why (the most frequent reasons)
            why = []
            rejected = sf.rejections.counts
            for key in ("sun", "mag"):
                got = int(summ.get("received", {}).get(key, 0))
                top = sorted((rejected.get(key) or {}).items(), key=lambda kv: -kv[1])[:3]
                why.append(
                    f"{self.bag_topics[key]}: {got} received, {sf.accepted.get(key, 0)} accepted"
                    + (" (rejected: " + ", ".join(f"{r} {n}" for r, n in top) + ")" if top else "")
                )
            attempts = ", ".join(f"{a.outcome} at {a.t_ns} ns" for a in sf.attempts[:5])
            summ["status"] = status = (
                f"failed: no usable start ({n_sun} sun readings accepted, "
                f"{len(sf.attempts)} attempts{': ' + attempts if attempts else ''}; "
                + "; ".join(why)
                + ")"
            )
            if hint := self._epoch_hint():
                summ["status"] = status = status + "; " + hint
        rec = self.recorder
        if rec is not None and not rec.closed:
            try:
                self._write_meta(
                    "end",
                    status=status,
                    complete=summ["complete"],
                    published=dict(self.published),
                    gaps=dict(self.gaps),
                    start=dict(self.start_info),
                    input_warnings=summ["input_warnings"],
                )
            finally:
                rec.close()
            summ["record"] = {
                "path": str(rec.path),
                "steps": rec.steps,
                "bytes": _folder_bytes(rec.path),
                "counts": dict(rec.counts),
            }
            if rec.steps:
                summ["record"]["bytes_per_step"] = summ["record"]["bytes"] / rec.steps
        try:
            self._publish_diagnostics()
        except Exception:  # noqa: BLE001, S110
            pass
        self.summary = summ
        if err is not None or summ["status"] != "ok":
            self.exit_code = 1
            self.error = summ["status"]
        if not self.done_future.done():
            self.done_future.set_result(summ)
        if err is not None:
            raise err
        return summ

    # ------------------------------------------------------------------ input_bag path
    def _run_bag_once(self) -> None:
        self._bag_timer.cancel()
        try:
            self.process_bag()
        except Exception as exc:  # noqa: BLE001 - recorded, reported by main()/pipeline
            self.error = f"{type(exc).__name__}: {exc}"
            self.exit_code = 1
            if not self.done:
                self.finish_run(status=f"failed: {self.error}")
            if not self.done_future.done():
                self.done_future.set_result(self.summary)
            self._bag_exc = exc

    def set_start(self, t_ns: int, q: Any, method: str = "explicit", **info: Any) -> None:
        """Start the filter at ``t_ns`` with attitude ``q`` ([x, y, z, w]) instead of the
        initializer (before any input); ``method`` and ``info`` go to ``summary["start"]``."""
        self.filter.set_start(int(t_ns), np.asarray(q, dtype=np.float64))
        self.start_info = {"method": method, "t_ns": int(t_ns), "q": [float(x) for x in q]}
        self.start_info.update(info)
        self.get_logger().info(
            f"start: {method} at stamp {int(t_ns)} ns"
            + "".join(f", {k} {v}" for k, v in info.items() if not isinstance(v, (list, dict)))
        )

    def apply_gyro_noise(self, variance: Any, gyro_t_ns: Any, source: str) -> bool:
        """Choose the gyro noise density once, before the start (see the module doc).

        Args:
            variance: the IMU messages' declared per-sample variance per axis [rad^2/s^2]
                (``(3,)``) or ``None`` (not declared).
            gyro_t_ns: gyro stamps seen so far (the median positive interval is ``dT``).
            source: where ``variance`` came from (for the log and the summary).

        Returns:
            True once decided (now or before); False while ``dT`` is not known yet.
        """
        from rocket_ads.sensors.gyro import noise_density

        if self.gyro_noise is not None:
            return True
        deg = 180.0 / math.pi
        old = [float(x) * deg for x in self.config.s_v]
        if not self.use_imu_covariance or variance is None:
            why = "none declared" if self.use_imu_covariance else "use_imu_covariance is false"
            self._noise_from_parameter(why)
            self.get_logger().info(
                f"gyro noise: the s_v parameter, {', '.join(f'{x:.4g}' for x in old)} "
                f"deg/sqrt(s) ({source}: {why})"
            )
            return True
        t = np.sort(np.asarray(gyro_t_ns, dtype=np.int64))
        d = np.diff(t)
        d = d[d > 0]
        if d.size == 0:
            return False
        dt = float(np.median(d)) * 1e-9
        try:
            s_v = noise_density(variance, dt)
        except ValueError as exc:
            self.get_logger().warning(f"{source}: {exc}; using the s_v parameter")
            self._noise_from_parameter(str(exc))
            return True
        try:
            cfg = self.config.with_changes(s_v=s_v)
            self.filter.set_config(cfg)
        except (ValueError, RuntimeError) as exc:
            self.get_logger().warning(
                f"{source}: gyro noise {np.round(s_v * deg, 4).tolist()} deg/sqrt(s) not "
                f"applied ({exc}); using the s_v parameter"
            )
            self._noise_from_parameter(str(exc))
            return True
        self.config = cfg
        new = [float(x) * deg for x in s_v]
        self.gyro_noise = {
            "source": "imu_covariance",
            "topic": source,
            "variance": [float(x) for x in np.asarray(variance).reshape(-1)],
            "dt_s": dt,
            "s_v_deg_rt_s": new,
            "parameter_s_v_deg_rt_s": old,
        }
        ratio = np.asarray(new) / np.maximum(np.asarray(old), 1e-300)
        if np.any(ratio > 10.0) or np.any(ratio < 0.1):
            # e.g. a driver that fills the covariance in deg^2/s^2 (57x in s_v)
            self.get_logger().warning(
                f"{source}: the declared gyro noise differs from the s_v parameter by more "
                f"than 10x on some axis ({', '.join(f'{x:.3g}' for x in ratio)}x); check the "
                "driver's angular_velocity_covariance units (rad^2/s^2) or set "
                "use_imu_covariance:=false"
            )
            self.gyro_noise["warning"] = "declared noise differs from the parameter by > 10x"
        self.get_logger().info(
            f"gyro noise from {source} angular_velocity_covariance: s_v = "
            f"{', '.join(f'{x:.4g}' for x in new)} deg/sqrt(s) (dT {dt * 1e3:.4g} ms; the s_v "
            f"parameter, {', '.join(f'{x:.4g}' for x in old)}, is not used)"
        )
        return True

    def _noise_from_parameter(self, reason: str) -> None:
        """Record that ``s_v`` is the parameter's (``gyro_noise``), and why."""
        self.gyro_noise = {
            "source": "parameter",
            "reason": reason,
            "s_v_deg_rt_s": [float(x) * 180.0 / math.pi for x in self.config.s_v],
        }

    def _note_imu_noise(self, raws: list[bytes], stamps: Any) -> None:
        """Topic path: the declared variance of the first IMU message that decodes, applied
        once :data:`NOISE_MIN_INTERVALS` sample intervals give ``dT``."""
        if self.gyro_noise is not None or not raws:
            return
        if not self._imu_var_seen:
            from rclpy.serialization import deserialize_message
            from sensor_msgs.msg import Imu

            for raw in raws:
                try:
                    msg = deserialize_message(raw, Imu)
                except Exception:  # noqa: BLE001, S112 - the decoder reports bad messages
                    continue
                self._imu_var = bag_io.imu_gyro_variance(msg)
                self._imu_var_seen = True
                break
        self._imu_stamps.extend(int(t) for t in stamps)
        if len(self._imu_stamps) > NOISE_MIN_INTERVALS and self._imu_var_seen:
            self.apply_gyro_noise(self._imu_var, self._imu_stamps, self.bag_topics["imu"])
            self._imu_stamps = []

    def use_pilot_start(self, flight_inputs: Any) -> bool:
        """Two-pass start (``pilot_window_s > 0``, no explicit start): run the pilot filter +
        smoother on ``flight_inputs`` (:class:`mekf.FilterInputs`) and start from its smoothed
        attitude.  A pilot that fails is logged and the initializer is used.  True if used."""
        from rocket_ads.estimation.pilot import pilot_start

        w = float(self.config.pilot_window_s)
        if w <= 0.0 or self.start_info["method"] != "initializer":
            return False
        try:
            p = pilot_start(flight_inputs, self.config, w)
        except Exception as exc:  # noqa: BLE001 - the initializer's start still works
            self.get_logger().warning(
                f"two-pass start: the pilot over the first {w:g} s failed ({exc}); "
                "starting from the initializer"
            )
            self.start_info = {"method": "initializer", "pilot_error": str(exc)}
            return False
        self.set_start(
            p.t_ns,
            p.q,
            method="pilot",
            window_s=p.window_s,
            sigma_deg=round(p.sigma_deg, 4),
            pilot_steps=p.n_steps,
            pilot_reinit=p.n_reinit,
        )
        return True

    def use_relinearisation(self, flight_inputs: Any) -> bool:
        """Relinearised run (``relinearise``, no live use): the first pass on
        ``flight_inputs`` (:class:`mekf.FilterInputs`) -- the filter from this run's start and
        the RTS smoother, :func:`rocket_ads.estimation.pilot.first_pass_linearisation` --
        gives the calibration at which the run evaluates its measurement rows.  Call after
        the start is chosen.  A first pass that fails is logged and the rows stay at the
        estimate.  True if used."""
        from rocket_ads.estimation.pilot import first_pass_linearisation, relinearises

        if not relinearises(self.config):
            return False
        start = None
        if self.start_info["method"] != "initializer":
            start = (int(self.start_info["t_ns"]), np.asarray(self.start_info["q"], float))
        t0 = time.perf_counter()
        try:
            lin = first_pass_linearisation(flight_inputs, self.config, start)
        except Exception as exc:  # noqa: BLE001 - the rows at the estimate still work
            self.get_logger().warning(
                f"relinearise: the first pass failed ({exc}); the measurement rows stay at "
                "the running estimate"
            )
            self.start_info["relinearised"] = {"error": str(exc)}
            return False
        self.filter.linearisation = lin
        dt = time.perf_counter() - t0
        self.start_info["relinearised"] = {
            "first_pass_steps": int(lin.t_ns.size),
            "first_pass_s": round(dt, 2),
        }
        self.get_logger().info(
            f"relinearise: first pass over {lin.t_ns.size} steps in {dt:.1f} s; the measurement "
            "rows take its smoothed calibration"
        )
        return True

    def process_bag(self, progress: Any = None) -> dict[str, Any]:
        """The ``input_bag`` path: read the whole bag and run the filter (see module doc).

        The samples are screened first (:func:`validation.screen_arrays`, in the bag's
        log-time order: the same decisions as the streaming screen of the topic path), the
        reference is evaluated over the accepted position track, readings outside it are
        rejected (``no_position``), the scalar field check is applied, and the accepted samples
        are fed to the streaming filter in stamp order.
        """
        from rocket_ads.flight import FlightData
        from rocket_ads.reference import ReferenceModel

        path = self.input_bag
        t = self.bag_topics  # remapped names (--ros-args -r) of the bag's topics
        log_t: dict[str, np.ndarray] = {}
        undecodable: list[tuple[str, int, int, str]] = []
        flight = bag_io.read_flight(
            path,
            imu=t["imu"],
            mag=t["mag"],
            sun=t["sun"],
            gps=t["gps"] if self.trajectory is None else "",  # (not read with a trajectory)
            truth_attitude=t["truth_attitude"],
            truth_rate=t["truth_rate"],
            truth_calibration=t["truth_calibration"],
            required=("imu", "mag", "sun") + (() if self.trajectory else ("gps",)),
            log_times=log_t,
            undecodable=undecodable,
        )
        stamps0 = [int(a[0]) for a in (flight.gyro_t_ns, flight.mag_t_ns) if a.size]
        if stamps0 and min(stamps0) > 0:  # the record starts with the flight (also if the
            self._first_stamp = min(stamps0)  # screen below stops the run)
            self._flush_open_meta(self._first_stamp)
        if self.trajectory is not None:  # the file's positions, not the bag's gps topic
            tt, llh = self.trajectory
            flight = replace(flight, pos_t_ns=tt, lat_deg=llh[:, 0], lon_deg=llh[:, 1],
                             alt_m=llh[:, 2])  # fmt: skip
            log_t["gps"] = tt.copy()
        pos_name = f"trajectory file {self.trajectory_file}" if self.trajectory else (
            f"topic {t['gps']!r}")  # fmt: skip
        sf = self.filter
        rej = sf.rejections
        screen: InputScreen = sf.screen
        key_of = {bag_io.normalize_topic(t[k]): v for k, v in
                  (("imu", "gyro"), ("mag", "mag"), ("sun", "sun"), ("gps", "gps"))}  # fmt: skip
        for topic, i, lt, why in undecodable:
            key = key_of.get(bag_io.normalize_topic(topic), "gyro")
            screen.received[key] += 1
            if why == bag_io.NO_FIX:  # as on the topic path
                rej.add(key, "no_fix", lt, f"message {i} (log time {lt} ns): {why}")
                continue
            rej.add(
                key, "undecodable", lt, f"message {i} (log time {lt} ns) does not decode: {why}"
            )
        kept = screen_flight(screen, flight, log_t)
        g_i, m_i, s_i, p_i = kept["gyro"], kept["mag"], kept["sun"], kept["gps"]
        if p_i.size < 2:
            raise BagError(
                f"bag {path}: {pos_name}: {p_i.size} valid position samples "
                f"(of {flight.pos_t_ns.size}); at least two are needed"
            )
        p_t = flight.pos_t_ns[p_i]
        try:
            reference = ReferenceModel(
                p_t,
                flight.lat_deg[p_i],
                flight.lon_deg[p_i],
                flight.alt_m[p_i],
                extend_s=self.position_extrapolation_s,
            )
        except ValueError as exc:
            raise BagError(f"bag {path}: {pos_name}: {exc}") from exc
        last = [int(flight.mag_t_ns[m_i][-1])] if m_i.size else []
        self._note_track_end(pos_name, int(p_t[-1]), reference.extension, max(last, default=0))
        first = int(flight.mag_t_ns[m_i][0]) if m_i.size else int(p_t[0])
        self._note_track_start(pos_name, int(p_t[0]), reference.start_extension, first)
        self._note_track_gaps(pos_name, reference.gaps)
        clean = FlightData(
            gyro_t_ns=flight.gyro_t_ns[g_i],
            gyro=flight.gyro[g_i],
            mag_t_ns=flight.mag_t_ns[m_i],
            mag=flight.mag[m_i],
            sun_t_ns=flight.sun_t_ns[s_i],
            sun=flight.sun[s_i],
            pos_t_ns=p_t,
            lat_deg=flight.lat_deg[p_i],
            lon_deg=flight.lon_deg[p_i],
            alt_m=flight.alt_m[p_i],
            truth=flight.truth,
            meta=flight.meta,
        )
        try:  # readings outside the (continued) track, then the scalar field check
            inp_good = track_inputs(clean, reference, self.validation.field_tolerance_nT, rej)
        except ValueError as exc:
            raise BagError(f"bag {path}: topic {t['gps']!r}: {exc}") from exc
        m_in = clean.mag_t_ns[reference.covers(clean.mag_t_ns)]  # the readings in the track
        if clean.gyro_t_ns.size == 0 or m_in.size == 0:
            raise EstimatorError(
                f"bag {path}: no valid samples on {t['imu']!r} or {t['mag']!r} "
                f"(rejected: {rej.as_dict()})"
            )
        self.apply_gyro_noise(flight.gyro_variance, clean.gyro_t_ns, t["imu"])
        self.use_pilot_start(inp_good)
        self.use_relinearisation(inp_good)
        self.reference = reference
        sf.screen = None  # the samples below are screened already
        sf.reference = None
        if self._first_stamp is None:
            self._first_stamp = int(min(np.min(inp_good.gyro_t_ns), np.min(m_in)))
        self._flush_open_meta(self._first_stamp)
        self.copy_passthrough(path, gps=self.trajectory is None)
        self._record_trajectory()
        # all samples, in stamp order across topics (each topic in its storage order)
        inp = inp_good
        g_t, s_t = inp.gyro_t_ns, inp.sun_t_ns
        m_t, m_v, m_ref = inp.mag_t_ns, inp.mag, inp.B_eci
        stamps = np.concatenate([g_t, m_t, s_t])
        which = np.concatenate(
            [np.zeros(g_t.size, np.int8), np.ones(m_t.size, np.int8), np.full(s_t.size, 2, np.int8)]
        )
        index = np.concatenate([np.arange(g_t.size), np.arange(m_t.size), np.arange(s_t.size)])
        # within a topic keep the storage order (a backwards stamp is then rejected)
        order = np.lexsort((index, which, _topic_running_max(stamps, which)))
        sun_ok = inp.sun_ok if inp.sun_ok is not None else np.ones(s_t.size, bool)
        n = order.size
        step = max(1, n // 100)
        for j, k in enumerate(order.tolist()):
            kind, i = int(which[k]), int(index[k])
            if kind == 0:
                sf.add_gyro(int(g_t[i]), inp.gyro[i], index=int(g_i[i]))
            elif kind == 1:
                sf.add_mag(int(m_t[i]), m_v[i], m_ref[i])
            else:
                sf.add_sun(int(s_t[i]), float(inp.sun[i]), inp.S_eci[i], bool(sun_ok[i]))
            if j % 4096 == 4095:
                sf.advance(sf.latest_t_ns - self.window_ns)
            if progress is not None and j % step == 0:
                progress(j / n)
        sf.accepted["gps"] = int(p_i.size)
        sf.received.update(screen.received)
        return self.finish_run()

    def copy_passthrough(self, path: str | Path, gps: bool = False) -> dict[str, int]:
        """Copy the truth topics (and ``gps/fix`` with ``gps``) of a bag into the record.

        Used instead of the truth subscriptions when the bag is at hand (``input_bag`` and
        :func:`rocket_ads.pipeline.estimate`, which sets ``passthrough: false``).

        Returns:
            Messages copied per topic.
        """
        counts: dict[str, int] = {}
        if self.recorder is None:
            return counts
        keys = ["truth_attitude", "truth_rate", "truth_calibration"] + (["gps"] if gps else [])
        with bag_io.open_reader(path) as r:
            want = {}
            for key in keys:
                info = r.find_topic(self.bag_topics[key])
                if info is not None:
                    want[info.name] = self.topics[key]  # recorded under the canonical name
            for info, log_t, raw in r.raw_messages(list(want)):
                self._record_raw(want[info.name], info.msgtype, log_t, raw)
                counts[info.name] = counts.get(info.name, 0) + 1
        return counts

    def destroy_node(self) -> None:
        """Close the record (status ``interrupted`` if the run had not finished)."""
        if not self.done:
            try:
                self.finish_run(status="interrupted")
            except Exception:  # noqa: BLE001, S110
                pass
        super().destroy_node()


def _output_qos(depth: int) -> Any:
    """RELIABLE, KEEP_LAST(depth), VOLATILE: deep enough for the burst after the start."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def _topic_running_max(stamps: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Per-topic running maximum of the stamps (so a backwards stamp keeps its place)."""
    out = np.empty_like(stamps)
    for k in np.unique(which):
        sel = np.flatnonzero(which == k)
        out[sel] = np.maximum.accumulate(stamps[sel])
    return out


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run rocket_ads estimator [--ros-args ...]``; returns the exit code.

    SIGINT/SIGTERM end the run quietly: the record is closed (``status: interrupted``).
    rclpy's own signal handlers are not installed (``ros_util.init_ros``): the signal is a
    ``KeyboardInterrupt`` in the main thread, which closes the record and then the context.
    """
    from rocket_ads.ros_env import apply_safe_defaults

    apply_safe_defaults()
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    with interrupt_signals():
        failed = start_ros(args, "estimator: ")
        if failed is not None:
            return failed
        node: EstimatorNode | None = None
        code = 0
        executor = SingleThreadedExecutor()
        try:
            node = EstimatorNode(start_parameter_services=True)
            warn_undeclared(node)
            executor.add_node(node)
            spin_interruptibly(executor, node.done_future)  # idle_timeout_s ends a live run
            if node._bag_exc is not None:
                raise node._bag_exc
            code = node.exit_code
        except KeyboardInterrupt as exc:
            code = interrupt_exit_code(exc)  # 130 Ctrl-C, 143 SIGTERM
        except ExternalShutdownException:
            if node is not None:
                with signals_ignored():
                    node.finish_run(status="interrupted")
                code = node.exit_code
        except Exception as exc:  # noqa: BLE001 - one line for the user, no traceback
            print(f"estimator: error: {exc}", file=sys.stderr)
            code = 1
        finally:
            with signals_ignored():  # a second Ctrl-C must not leave the record unclosed
                if node is not None:
                    try:
                        if not node.done:
                            node.finish_run(status="interrupted")
                    except Exception as exc:  # noqa: BLE001
                        print(f"estimator: error: {exc}", file=sys.stderr)
                        code = code or 1
                    if node.error and code == 0:
                        print(f"estimator: error: {node.error}", file=sys.stderr)
                        code = 1
                shutdown_quietly(executor, node)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


_ = Parameter  # re-exported for parameter_overrides in callers
