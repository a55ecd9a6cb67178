"""``smoother``: the RTS smoother over an estimator state record; writes the postflight products.

    ros2 run rocket_ads smoother --ros-args -p record:=RECORD -p out:=DIR

Parameters (declared with descriptors):

=====================  ========  ===========================================================
``record``             string    the estimator's state record bag (required)
``out``                string    the products folder ``DIR`` (required; replaced atomically)
``publish``            bool      after smoothing, publish ``ads/filtered/odometry`` and
                                 ``ads/smoothed/odometry`` (RELIABLE, KEEP_ALL; default false)
``plots``              bool      render the PNG plots (default true)
``bag_storage``        string    storage of ``DIR/solution``: ``mcap`` (default) or ``sqlite3``
``in_place``           bool      memory saving (default true): the smoother writes its
                                 covariance over the record's ``P_plus``; the filter's
                                 sigmas are taken first (``assemble.extract_filter``)
``calibration_rate``   double    rate of the filter calibration history [Hz] (default 10)
``reference_field_sigma`` double  reference-field error considered in every covariance of
                                 the products [nT per ECI axis] (default 90; 0: the filter's
                                 and smoother's own; ``assemble.considered``)
``publish_batch``      int       messages per topic per executor cycle when publishing (50)
``publish_window``     int       unacknowledged messages per topic at most (1000)
``ack_timeout``        double    seconds a reliable subscriber may lag before giving up
=====================  ========  ===========================================================

Work, one stage per timer tick (so the executor stays responsive between stages): read the
record (:func:`rocket_ads.record.read_record`), take the filter-side products, run
:func:`rocket_ads.estimation.smoother.rts_smooth`, assemble the
:class:`~rocket_ads.postflight.solution.PostflightSolution`
(:func:`rocket_ads.postflight.assemble.build_solution`), write every product with
:func:`rocket_ads.postflight.products.write_products` (atomic: ``DIR`` is replaced only when
everything is written), then optionally publish the odometry.  Progress is logged in
fractions (and handed to an optional ``progress`` callback); a summary line ends the run.

At the end :attr:`SmootherNode.done` is set and :attr:`SmootherNode.done_future` completed
with :attr:`SmootherNode.exit_code` (0, or 1 with :attr:`SmootherNode.error` naming the
record, topic and stamp where the reader/smoother gave them), as the player does.

The odometry messages are the products' own (``products.odometry_cdr_batch``: the same bytes
as in ``DIR/solution``), published raw.  ``ads/calibration`` is not published: its message
type (``rocket_ads/msg/Calibration``) is embedded in the bags but not generated as an rclpy
class by this ament_python package.  Publishing is paced like the player's replay: at most
``publish_batch`` messages per topic per cycle, and at most ``publish_window`` of them per
topic unacknowledged (so KEEP_ALL readers never overflow, and a subscriber in another process,
whose acknowledgements come late, is not served one message per acknowledgement).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future

from rocket_ads.nodes.ros_util import (
    declare,
    lean_pub_events,
    replay_qos,
    run_node,
    spin_interruptibly,
    undeclared_overrides,
)

__all__ = ["SmootherNode", "SmoothingError", "SMOOTHER_PARAMETERS", "run_smoother", "main"]

Progress = Callable[[float], None]
_ZERO = Duration(seconds=0)

#: the parameters :class:`SmootherNode` declares (besides rclpy's own, ``use_sim_time``):
#: ``rocket-ads process`` passes its ``--ros-args -p`` to the estimator and the smoother, so
#: a name is known if either declares it (test: the node declares exactly these)
SMOOTHER_PARAMETERS = ("record", "out", "publish", "plots", "bag_storage", "in_place",
                       "calibration_rate", "reference_field_sigma", "publish_batch",
                       "publish_window", "ack_timeout")  # fmt: skip

#: Share of the whole run each stage takes (for the progress fraction; measured on imef).
_WEIGHTS = {"read": 0.30, "smooth": 0.15, "assemble": 0.10, "write": 0.45}


def _number(node: Node, name: str, default: float, description: str) -> float:
    """A double parameter that also takes an integer (``-p name:=0``, which rclpy types as
    INTEGER and would refuse for a DOUBLE parameter).

    Raises:
        ValueError: the value is not a number (names the parameter).
    """
    v = declare(node, name, default, description, dynamic_typing=True)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"smoother: parameter {name} must be a number, got {v!r}")
    return float(v)


class SmoothingError(RuntimeError):
    """The smoother could not process the record (the message says which record and why)."""


class SmootherNode(Node):
    """Smooths a state record and writes the products; see the module docstring.

    Args:
        node_name: node name (default ``smoother``).
        progress: optional callback receiving the completed fraction in ``[0, 1]``.
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    Attributes:
        done: ``True`` once the run has finished (or failed).
        done_future: completed with :attr:`exit_code` at the same moment.
        exit_code: 0 on success, 1 on failure.
        error: the failure message, or ``None``.
        summary: the content of ``summary.json`` after a successful run.
        out_dir: the products folder.
        published: odometry messages published per topic.
    """

    def __init__(
        self, node_name: str = "smoother", *, progress: Progress | None = None, **kwargs: Any
    ) -> None:
        super().__init__(node_name, **kwargs)
        self.record_path = str(declare(self, "record", "", "estimator state record bag"))
        #: False: the record is temporary (rocket-ads process), summary.json names no path
        self.record_kept = True
        self.out_path = str(declare(self, "out", "", "postflight products folder"))
        self.publish = bool(
            declare(self, "publish", False, "publish the filtered and smoothed odometry")
        )
        self.plots = bool(declare(self, "plots", True, "render the PNG plots"))
        self.bag_storage = str(
            declare(self, "bag_storage", "mcap", "storage of DIR/solution: mcap or sqlite3")
        )
        self.in_place = bool(
            declare(
                self, "in_place", True,
                "smooth over the record's P_plus (memory saving; filter sigmas taken first)",
            )
        )  # fmt: skip
        self.cal_rate = _number(
            self, "calibration_rate", 10.0, "filter calibration history rate [Hz]"
        )
        from rocket_ads.postflight.assemble import FIELD_SIGMA_NT

        self.field_sigma = _number(
            self, "reference_field_sigma", FIELD_SIGMA_NT,
            "reference-field error considered in every covariance of the products [nT per "
            "ECI axis] (the filter does not estimate it; 0: the filter's own covariances)",
        )  # fmt: skip
        self.publish_batch = max(
            1, int(declare(self, "publish_batch", 50, "publish: messages/topic/cycle"))
        )
        self.publish_window = max(
            1,
            int(
                declare(
                    self,
                    "publish_window",
                    1000,
                    "publish: at most this many unacknowledged messages per topic (the "
                    "player's window: well under a KEEP_ALL reader's ~5000-sample limit)",
                )
            ),
        )
        self.ack_timeout = _number(
            self, "ack_timeout", 30.0, "seconds without acknowledgement before failing"
        )
        self.done = False
        self.done_future: Future = Future()
        self.exit_code = 0
        self.error: str | None = None
        self.summary: dict[str, Any] | None = None
        self.out_dir = Path(self.out_path)
        self.published: dict[str, int] = {}
        self._progress_cb = progress
        self._last_logged = -1
        self._t0 = time.perf_counter()
        self._times: dict[str, float] = {}
        self._stage = "read"
        self._state: dict[str, Any] = {}
        self._pubs: list[Any] = []
        self._topics: list[str] = []

        problems = []
        if not self.record_path:
            problems.append("parameter 'record' (the state record bag) is not set")
        if not self.out_path:
            problems.append("parameter 'out' (the products folder) is not set")
        if not (self.field_sigma >= 0.0 and np.isfinite(self.field_sigma)):
            problems.append(f"reference_field_sigma must be >= 0 nT, got {self.field_sigma}")
        if self.bag_storage not in ("mcap", "sqlite3"):
            problems.append(f"bag_storage must be 'mcap' or 'sqlite3', got {self.bag_storage!r}")
        if self.out_path and self.record_path:
            from rocket_ads.postflight.products import OutputDirError, check_out_dir

            try:
                check_out_dir(self.out_path, [self.record_path])
            except OutputDirError as exc:
                problems.append(str(exc))
        if problems:
            raise ValueError("smoother: " + "; ".join(problems))
        if self.publish:
            from nav_msgs.msg import Odometry

            from rocket_ads.postflight.products import TOPIC_FILTERED, TOPIC_SMOOTHED

            qos = replay_qos()
            self._pubs = [
                self.create_publisher(Odometry, t, qos, event_callbacks=lean_pub_events())
                for t in (TOPIC_FILTERED, TOPIC_SMOOTHED)
            ]
        self._timer = self.create_timer(0.0, self._tick)
        self.get_logger().info(f"smoothing {self.record_path} -> {self.out_path}")

    # -- progress -----------------------------------------------------------------------------
    def _stage_progress(self, stage: str) -> Progress:
        start = 0.0
        for k, w in _WEIGHTS.items():
            if k == stage:
                break
            start += w
        width = _WEIGHTS[stage]

        def cb(frac: float) -> None:
            self._report(start + width * min(max(float(frac), 0.0), 1.0))

        return cb

    def _report(self, frac: float) -> None:
        if self._progress_cb is not None:
            self._progress_cb(frac)
        pct = int(frac * 10) * 10
        if pct > self._last_logged:
            self._last_logged = pct
            self.get_logger().info(f"progress {pct:3d} % ({self._stage})")

    # -- stages -------------------------------------------------------------------------------
    def _tick(self) -> None:
        if self.done:
            return
        stage = self._stage
        t = time.perf_counter()
        try:
            getattr(self, "_do_" + stage)()
        except Exception as exc:  # noqa: BLE001 - every failure becomes one clear message
            self._fail(stage, exc)
            return
        if stage != "publish":
            self._times[stage] = time.perf_counter() - t

    def _do_read(self) -> None:
        from rocket_ads.record import read_record

        rec = read_record(self.record_path)
        self._state["rec"] = rec
        if not getattr(rec, "complete", True) or getattr(rec, "recovered", False):
            why = (getattr(rec, "meta", None) or {}).get("reason", "")
            self.get_logger().warning(
                f"record {self.record_path} is incomplete"
                + (" (recovered after an interruption)" if getattr(rec, "recovered", False) else "")
                + (f": {why}" if why else "")
                + f"; smoothing its {rec.t_ns.shape[0]} steps"
            )
        self._stage_progress("read")(1.0)
        self._stage = "smooth"

    def _do_smooth(self) -> None:
        from rocket_ads.estimation.smoother import rts_smooth
        from rocket_ads.postflight.assemble import extract_filter, record_inputs

        rec = self._state["rec"]
        inputs = record_inputs(rec)
        self._state["inputs"] = inputs
        gyro = inputs["gyro"]
        self._state["extract"] = extract_filter(
            rec, gyro, cal_rate_hz=self.cal_rate, field_sigma_nT=self.field_sigma
        )
        self._state["smooth"] = rts_smooth(rec, gyro, in_place=self.in_place)
        self._stage_progress("smooth")(1.0)
        self._stage = "assemble"

    def _do_assemble(self) -> None:
        from rocket_ads.postflight.assemble import build_solution

        rec = self._state["rec"]
        inputs = self._state.pop("inputs")
        meta = inputs["meta"]
        if self.record_kept:
            meta.setdefault("record", str(Path(self.record_path).resolve()))
        else:  # rocket-ads process without --record: do not point at a deleted folder
            meta["record"] = None
            meta["record_note"] = (
                "temporary state record of rocket-ads process, removed after the run "
                "(--record DIR keeps it)"
            )
        meta["smoother"] = {"in_place": self.in_place, "node": self.get_name()}
        meta["run_times_s"] = dict(meta.get("run_times_s") or {})
        meta["run_times_s"].update({f"smoother_{k}": v for k, v in self._times.items()})
        self._state["solution"] = build_solution(
            rec,
            self._state.pop("smooth"),
            gyro=inputs["gyro"],
            truth=inputs["truth"],
            positions=inputs["positions"],
            meta=meta,
            filter_extract=self._state.pop("extract"),
            cal_rate_hz=self.cal_rate,
            field_sigma_nT=self.field_sigma,
        )
        self._stage_progress("assemble")(1.0)
        self._stage = "write"

    def _do_write(self) -> None:
        from rocket_ads.postflight.products import write_products

        sol = self._state["solution"]
        self._state.pop("rec", None)  # the record's arrays are no longer needed
        sol.meta["run_times_s"]["smoother_assemble"] = self._times.get("assemble", 0.0)
        out = write_products(
            sol,
            self.out_path,
            bag_storage=self.bag_storage,
            plots=self.plots,
            progress=self._stage_progress("write"),
            inputs=[self.record_path],
        )
        self.out_dir = out
        with open(out / "summary.json", encoding="utf-8") as fh:
            self.summary = json.load(fh)
        self._report(1.0)
        self._log_summary()
        if self.publish:
            self._prepare_publish(sol)
            self._stage = "publish"
        else:
            self._state.clear()
            self._finish(0)

    # -- publishing ---------------------------------------------------------------------------
    def _prepare_publish(self, sol: Any) -> None:
        from rocket_ads.postflight.products import (
            TOPIC_FILTERED,
            TOPIC_SMOOTHED,
            odometry_cdr_batch,
            odometry_covariances,
            solution_typestore,
        )

        ts = solution_typestore()
        payloads = []
        for which, q, w, sw in (
            ("filter", sol.q_filt, sol.w_filt, sol.sigma_w_filt),
            ("smoother", sol.q_smooth, sol.w_smooth, sol.sigma_w_smooth),
        ):
            pose, twist = odometry_covariances(q, sol.P_att(which), sw, sol.pos_sigma)
            payloads.append(odometry_cdr_batch(ts, sol.t_ns, q, w, sol.pos_eci, pose, twist))
        pre = sol.pre
        if pre is not None and pre.n:  # the smoothed topic begins before the start (the bag's)
            pose, twist = odometry_covariances(pre.q, pre.P_att, pre.sigma_w, pre.pos_sigma)
            head = odometry_cdr_batch(ts, pre.t_ns, pre.q, pre.w, pre.pos_eci, pose, twist)
            payloads[1] = np.concatenate([head, payloads[1]])
        self._state.clear()
        self._state["payloads"] = payloads
        self._state["next"] = 0
        self._state["last_progress"] = time.monotonic()
        self.published = {TOPIC_FILTERED: 0, TOPIC_SMOOTHED: 0}
        self._topics = [TOPIC_FILTERED, TOPIC_SMOOTHED]

    def _do_publish(self) -> None:
        now = time.monotonic()
        inflight = self._state.setdefault("inflight", [0] * len(self._pubs))
        for k, pub in enumerate(self._pubs):  # acknowledged all: nothing in flight
            if inflight[k] and pub.wait_for_all_acked(_ZERO):
                inflight[k] = 0
        room = self.publish_window - max(inflight)
        if room <= 0 or (self._state.get("draining") and max(inflight)):
            # the window is full (across processes acknowledgements come late: waiting for
            # every one after each message gave 0.3 messages/s), or the end is waiting for
            # the last acknowledgements
            if now - self._state["last_progress"] > self.ack_timeout:
                raise TimeoutError(
                    f"subscribers did not acknowledge the odometry for {self.ack_timeout} s; "
                    "stopping instead of losing messages"
                )
            return
        self._state["last_progress"] = now
        payloads = self._state["payloads"]
        n = max(pay.shape[0] for pay in payloads)
        i = self._state["next"]
        listeners = any(p.get_subscription_count() > 0 for p in self._pubs)
        batch = min(self.publish_batch, room) if listeners else 1000
        j = min(n, i + batch)
        for k in range(i, j):
            for m, (pub, pay, name) in enumerate(zip(self._pubs, payloads, self._topics)):
                if k < pay.shape[0]:
                    pub.publish(pay[k].tobytes())
                    self.published[name] += 1
                    inflight[m] += 1
        self._state["next"] = j
        if j >= n:
            self._state["draining"] = True
            if all(p.wait_for_all_acked(_ZERO) for p in self._pubs):
                self._state.clear()
                self.get_logger().info(
                    "published "
                    + ", ".join(f"{self.published[t]} messages on {t}" for t in self._topics)
                )
                self._finish(0)

    # -- end ----------------------------------------------------------------------------------
    def _log_summary(self) -> None:
        s = self.summary or {}
        st = s.get("error_statistics") or {}
        nis = s.get("nis") or {}
        samples = s.get("samples", {})
        parts = [f"{samples.get('n_gyro', '?')} gyro samples"]
        if samples.get("n_pre_start"):
            parts[0] += f" (+{samples['n_pre_start']} before the start, carried back)"
        if st:
            f = (st.get("filter") or {}).get("mean_deg")
            m = (st.get("smoother") or {}).get("mean_deg")
            if f is not None and m is not None:
                parts.append(f"mean attitude error filter {f:.3f} deg, smoother {m:.3f} deg")
        for k in ("tam", "dss"):
            v = (nis.get(k) or {}).get("mean_nis")
            if v is not None:
                parts.append(f"{k.upper()} NIS {v:.2f}")
        wall = time.perf_counter() - self._t0
        self.get_logger().info(
            f"products in {self.out_dir}: " + ", ".join(parts) + f" ({wall:.1f} s)"
        )
        from rocket_ads.postflight.solution import TRUTH_MAX_GAP, nis_warning

        warn = nis_warning(nis)
        if warn:
            self.get_logger().warning(warn)
        tc = samples.get("truth") or {}
        if samples.get("has_truth") and tc.get("rows_in_truth_span_without", 0) > 0:
            self.get_logger().warning(
                f"truth/attitude: {tc['rows_in_truth_span_without']} rows inside the truth's "
                f"span have no truth (no truth sample at the row's stamp, and the truth "
                f"samples around it more than {TRUTH_MAX_GAP:g} gyro intervals apart); the "
                f"error statistics are over the {tc['rows_with_truth']} rows with truth"
            )

    def _fail(self, stage: str, exc: BaseException) -> None:
        msg = str(exc) or type(exc).__name__
        if self.record_path not in msg:
            msg = f"record {self.record_path}: {msg}"
        self.error = f"smoother ({stage}): {type(exc).__name__}: {msg}"
        self.get_logger().error(self.error)
        self._state.clear()
        self._finish(1)

    def _finish(self, code: int) -> None:
        if self.done:
            return
        self.exit_code = code
        self.done = True
        self._timer.cancel()
        if not self.done_future.done():
            self.done_future.set_result(code)


def run_smoother(
    record: str | Path,
    out_dir: str | Path,
    *,
    plots: bool = True,
    publish: bool = False,
    progress: Progress | None = None,
    context: Any = None,
    bag_storage: str = "mcap",
    in_place: bool = True,
    ros_args: Sequence[str] = (),
    other_params: Collection[str] = (),
    record_kept: bool = True,
) -> dict[str, Any]:
    """Smooth a state record and write the products, through an in-process executor.

    Creates (unless given) and initialises an ``rclpy.Context`` with the safe environment
    defaults (:func:`rocket_ads.ros_env.apply_safe_defaults`), a :class:`SmootherNode` and a
    ``SingleThreadedExecutor``, spins until the node is done and shuts everything down.

    Args:
        record: the estimator's state record bag.
        out_dir: the products folder (replaced atomically on success).
        plots: render the PNG plots.
        publish: also publish the odometry topics.
        progress: optional callback receiving the completed fraction in ``[0, 1]``.
        context: an initialised ``rclpy.Context`` to use (left running); default: a new one,
            shut down at the end.
        bag_storage: storage of ``DIR/solution``.
        in_place: let the smoother overwrite the record's ``P_plus`` (memory saving).
        ros_args: ROS arguments for a new context (``["--ros-args", "-r", ...]``).
        other_params: parameter names of ``ros_args`` (``-p name:=value``) that other nodes
            of the command declare; any other name the smoother does not declare is an
            error (rclpy would drop it silently).
        record_kept: False when the caller deletes ``record`` afterwards (``rocket-ads
            process`` without ``--record``): ``summary.json`` then names no record path.

    Returns:
        The content of ``summary.json``.

    Raises:
        SmoothingError: the record could not be smoothed (the message names the record and,
            where known, the topic and stamp); nothing in ``out_dir`` was changed.
    """
    from rocket_ads.ros_env import apply_safe_defaults

    apply_safe_defaults()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    own = context is None
    ctx = rclpy.Context() if own else context
    if own:
        try:
            rclpy.init(args=["rocket-ads", *ros_args] if ros_args else [], context=ctx)
        except Exception as exc:  # UnknownROSArgsError, RCLError on a bad remap rule, ...
            raise SmoothingError(f"ROS arguments {' '.join(ros_args)!r}: {exc}") from exc
    node: SmootherNode | None = None
    executor = SingleThreadedExecutor(context=ctx)
    try:
        params = [
            Parameter("record", value=str(record)),
            Parameter("out", value=str(out_dir)),
            Parameter("plots", value=bool(plots)),
            Parameter("publish", value=bool(publish)),
            Parameter("bag_storage", value=str(bag_storage)),
            Parameter("in_place", value=bool(in_place)),
        ]
        try:
            node = SmootherNode(
                context=ctx,
                parameter_overrides=params,
                progress=progress,
                start_parameter_services=False,
            )
        except ValueError as exc:
            raise SmoothingError(str(exc)) from None
        node.record_kept = bool(record_kept)
        unknown = [n for n in undeclared_overrides(node) if n not in other_params]
        if unknown:
            raise SmoothingError(
                f"parameter(s) {', '.join(map(repr, unknown))} (--ros-args -p): not parameters "
                f"of the smoother node ({', '.join(SMOOTHER_PARAMETERS)}); misspelt?"
            )
        executor.add_node(node)
        spin_interruptibly(executor, node.done_future)  # Ctrl-C seen between callbacks
        if node.exit_code != 0 or node.summary is None:
            raise SmoothingError(node.error or f"record {record}: smoothing failed")
        return node.summary
    finally:
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if own and ctx.ok():
            rclpy.shutdown(context=ctx)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run rocket_ads smoother --ros-args -p record:=R -p out:=D``; the exit code."""
    return run_node(lambda: SmootherNode(), args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
