"""Functions the ``rocket-ads`` command calls (the same nodes, run in-process).

:func:`estimate` runs the player and the estimator nodes in one process -- one
``SingleThreadedExecutor`` on its own ``rclpy.Context`` with the safe ROS environment
(:func:`rocket_ads.ros_env.apply_safe_defaults`) -- or, with ``use_topics=False``, the
estimator's ``input_bag`` path (no player, no topics: the fast offline path; same
estimates).
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["PipelineError", "estimate", "load_params"]


class PipelineError(RuntimeError):
    """A pipeline run failed; the message names the bag / topic / stamp / problem."""


def load_params(
    params_file: str | os.PathLike[str] | None, node: str = "estimator"
) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` (or ``/**``) in a ROS 2 params file ({} if None).

    Raises:
        PipelineError: unreadable or malformed file.
    """
    if params_file is None:
        return {}
    import yaml

    try:
        data = yaml.safe_load(Path(params_file).read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise PipelineError(f"params file {params_file}: cannot read ({exc})") from exc
    if not isinstance(data, dict):
        raise PipelineError(f"params file {params_file}: not a mapping")
    out: dict[str, Any] = {}
    for key in ("/**", node, "/" + node):
        sec = data.get(key)
        if isinstance(sec, dict) and isinstance(sec.get("ros__parameters"), dict):
            out.update(sec["ros__parameters"])
    if not out and data:
        raise PipelineError(
            f"params file {params_file}: no '{node}: ros__parameters:' section (has {sorted(data)})"
        )
    return out


def _parameters(values: Mapping[str, Any]) -> list[Any]:
    from rclpy.parameter import Parameter

    out = []
    for k, v in values.items():
        if isinstance(v, tuple):
            v = list(v)
        if isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v):
            if not all(isinstance(x, bool) for x in v):
                v = [float(x) for x in v]
        out.append(Parameter(k, value=v))
    return out


def pilot_inputs(
    bag: str | os.PathLike[str],
    topics: Mapping[str, str],
    trajectory: Any = None,
    extend_s: float = 0.0,
    validation: Any = None,
) -> tuple[Any, Any]:
    """The samples for the two-pass start's pilot and the first pass, on the topic path.

    The bag's sensor topics screened as the direct path screens them before its run
    (:func:`rocket_ads.estimation.validation.screen_arrays` in log-time order, then
    :func:`rocket_ads.estimation.validation.track_inputs`: readings outside the position
    track and failing the scalar field check dropped), so both paths start from the same
    samples.  Nothing is logged: the run itself screens and reports every sample.

    Args:
        bag: input bag.
        topics: the estimator's topic names (``imu``, ``mag``, ``sun``, ``gps``) as remapped.
        trajectory: ``(t_ns, [lat, lon, alt] rows)`` of a trajectory file, used instead of
            the gps topic (which is then not read).
        extend_s: the reference's ballistic continuation (``position_extrapolation_s``).
        validation: the run's :class:`rocket_ads.estimation.validation.ValidationConfig`
            (default thresholds when ``None``).

    Returns:
        ``(inputs, flight)``: :class:`rocket_ads.estimation.mekf.FilterInputs` and the
        accepted samples as a :class:`rocket_ads.flight.FlightData` (with the IMU's declared
        ``gyro_variance``).

    Raises:
        Exception: whatever the bag, the screen or the reference raise (the caller falls back).
    """
    from dataclasses import replace

    import numpy as np

    from rocket_ads.bag_io import read_flight
    from rocket_ads.estimation.streaming import Rejections
    from rocket_ads.estimation.validation import (
        InputScreen,
        ValidationConfig,
        screen_flight,
        track_inputs,
    )
    from rocket_ads.reference import ReferenceModel

    log_t: dict[str, Any] = {}
    fl = read_flight(
        bag,
        imu=topics["imu"],
        mag=topics["mag"],
        sun=topics["sun"],
        gps=topics["gps"] if trajectory is None else "",
        required=("imu", "mag", "sun") + (("gps",) if trajectory is None else ()),
        log_times=log_t,
        undecodable=[],
    )
    if trajectory is not None:
        tt, llh = trajectory
        fl = replace(fl, pos_t_ns=tt, lat_deg=llh[:, 0], lon_deg=llh[:, 1], alt_m=llh[:, 2])
        log_t["gps"] = np.asarray(tt, dtype=np.int64)
    cfg = validation if validation is not None else ValidationConfig()
    names = {k: topics[t] for k, t in (("gyro", "imu"), ("mag", "mag"), ("sun", "sun"),
                                       ("gps", "gps")) if t in topics}  # fmt: skip
    screen = InputScreen(cfg, Rejections(None, names=names), names=names)  # (errors name them)
    kept = screen_flight(screen, fl, log_t)
    g, m, s, p = kept["gyro"], kept["mag"], kept["sun"], kept["gps"]
    accepted = replace(
        fl,
        gyro_t_ns=fl.gyro_t_ns[g],
        gyro=fl.gyro[g],
        mag_t_ns=fl.mag_t_ns[m],
        mag=fl.mag[m],
        sun_t_ns=fl.sun_t_ns[s],
        sun=fl.sun[s],
        pos_t_ns=fl.pos_t_ns[p],
        lat_deg=fl.lat_deg[p],
        lon_deg=fl.lon_deg[p],
        alt_m=fl.alt_m[p],
        truth=None,
    )
    reference = ReferenceModel(  # as the estimator's (position_extrapolation_s)
        accepted.pos_t_ns, accepted.lat_deg, accepted.lon_deg, accepted.alt_m, extend_s=extend_s
    )
    return track_inputs(accepted, reference, cfg.field_tolerance_nT), accepted


class DeliveryHorizon:
    """The stamp up to which every played sensor message has reached the estimator.

    The player publishes each topic in log-time order and a topic's messages arrive in that
    order, so once ``n`` messages of a topic have been delivered, the undelivered ones have
    stamps ``>= suffix_min[n]``.  The minimum of that over the topics, less one, is a horizon
    no later message can fall behind: driving the estimator's ``advance`` by it (instead of
    ``latest stamp - reorder_window_s``) makes a replay lossless whatever the bag's log times
    (recorded from a slow link, topics logged seconds apart) and however late the executor
    serves a topic.

    Args:
        bag: the bag.
        topics: ``{key: topic}`` of the played sensor topics (key as in
            ``EstimatorNode.delivered``).
    """

    def __init__(self, bag: str | os.PathLike[str], topics: Mapping[str, str]) -> None:
        import numpy as np

        from rocket_ads.bag_io import open_reader, raw_header_stamp

        with open_reader(bag) as r:
            infos = {k: r.require(t) for k, t in topics.items()}
            by_name = {info.name: k for k, info in infos.items()}
            stamps: dict[str, list[int]] = {k: [] for k in topics}
            for info, _, raw in r.raw_messages(list(by_name)):
                stamps[by_name[info.name]].append(raw_header_stamp(raw))
        self.suffix_min: dict[str, Any] = {}
        for k, st in stamps.items():
            a = np.asarray(st, dtype=np.int64)
            smin = np.empty(a.size + 1, dtype=np.int64)
            smin[-1] = np.iinfo(np.int64).max
            if a.size:
                smin[:-1] = np.minimum.accumulate(a[::-1])[::-1]
            self.suffix_min[k] = smin

    def until(self, delivered: Mapping[str, int]) -> int:
        """The horizon [ns] for the per-topic delivered counts (``int64`` max when all are)."""
        import numpy as np

        h = np.iinfo(np.int64).max
        for k, smin in self.suffix_min.items():
            n = min(int(delivered.get(k, 0)), smin.size - 1)
            h = min(h, int(smin[n]))
        return h if h == np.iinfo(np.int64).max else h - 1


def estimate(
    bag: str | os.PathLike[str],
    record: str | os.PathLike[str],
    params_file: str | os.PathLike[str] | None = None,
    progress: Callable[[float], None] | None = None,
    use_topics: bool = True,
    overrides: Mapping[str, Any] | None = None,
    timeout_s: float = 60.0,
    player_batch: int = 16,
    ros_args: Sequence[str] = (),
    other_params: Collection[str] = (),
) -> dict[str, Any]:
    """Player + estimator over ``bag``; writes the state record ``record``.

    Args:
        bag: input bag (INTERFACES.md topics).
        record: record folder to create.
        params_file: ROS params file with an ``estimator:`` section (``config/estimator.yaml``).
        progress: called with the fraction done (0..1); default: a line on stderr.
        use_topics: run the player and go through ROS topics (default); ``False`` = the
            estimator reads the bag itself (``input_bag``).
        overrides: extra estimator parameters (win over the params file).
        timeout_s: fail if no message arrives for this long while the player still sends.
        player_batch: the player's messages per topic per executor cycle; the estimator's
            callbacks drain their queues, so it keeps pace (measured lossless, see the
            benchmark), and :class:`DeliveryHorizon` keeps the replay independent of it.
        ros_args: ROS arguments for the nodes' context (``["--ros-args", "-r",
            "imu/data_raw:=/rocket/gyro", ...]``): remapped input topics are read from the bag
            under their remapped names.

    Returns:
        The estimator's run summary (counts, rejections, start, record size, ``wall_s``,
        ``messages`` played).

    Raises:
        PipelineError / BagError / EstimatorError: naming the bag, topic, stamp and problem;
        the record written so far is closed and kept (``end`` meta ``complete: false``).
    """
    from rocket_ads.ros_env import apply_safe_defaults

    apply_safe_defaults()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from rocket_ads.bag_io import GPS_HINT, MSGTYPES, BagError, BagReader, normalize_topic
    from rocket_ads.estimation.pilot import relinearises
    from rocket_ads.nodes.estimator import EstimatorNode

    bag = Path(bag)
    record = Path(record)
    if progress is None:
        progress = _stderr_progress("estimate")
    params = load_params(params_file)
    params.update(overrides or {})
    params["record"] = str(record)
    if not use_topics:
        params["input_bag"] = str(bag)
    else:
        # the truth topics are copied from the bag straight into the record (they are not
        # estimator inputs; playing them would double the messages through the executor)
        params.setdefault("passthrough", False)
    if not bag.exists():
        raise BagError(f"bag {bag}: does not exist")
    t0 = time.monotonic()
    ctx = rclpy.Context()
    try:
        rclpy.init(context=ctx, args=["rocket-ads", *ros_args] if ros_args else [])
    except Exception as exc:  # UnknownROSArgsError, RCLError on a bad remap rule, ...
        raise PipelineError(f"ROS arguments {' '.join(ros_args)!r}: {exc}") from exc
    ex = SingleThreadedExecutor(context=ctx)
    est: EstimatorNode | None = None
    player: Any = None
    try:
        est = EstimatorNode(context=ctx, parameter_overrides=_parameters(params))
        est.source_bag = str(bag.resolve())  # in the record's metas (summary.json run facts)
        # rclpy would drop an undeclared name silently and run on the default: a name from
        # the params file or an option, or one of ros_args' -p that no node of the command
        # declares, stops the run (nothing was read yet: no record is left behind either)
        from rocket_ads.nodes.player import PLAYER_PARAMETERS
        from rocket_ads.nodes.ros_util import undeclared_overrides

        known = set(other_params) | (set(PLAYER_PARAMETERS) if use_topics else set())
        unknown = [k for k in params if not est.has_parameter(k)]
        unknown += [k for k in undeclared_overrides(est) if k not in params and k not in known]
        if unknown:
            est.finish_run(status="failed: unknown parameters")
            shutil.rmtree(record, ignore_errors=True)
            raise PipelineError(
                f"estimator parameter(s) {', '.join(map(repr, unknown))} (params file, option "
                "or --ros-args -p): not parameters of the estimator node (misspelt? the names "
                "are those of config/estimator.yaml)"
            )
        ex.add_node(est)
        if not use_topics:
            summary = est.process_bag(progress=progress)
        else:
            from rocket_ads.nodes.player import BagPlayer

            with BagReader(bag) as r:
                names = {normalize_topic(n): info for n, info in r.topics.items()}
                # a required topic missing or of another type is fatal (the subscription
                # would never receive it)
                # (with a trajectory file the positions come from it: gps/fix is not played)
                sensors = ["imu", "mag", "sun"] + ([] if est.trajectory else ["gps"])
                for key in sensors:
                    r.require(est.bag_topics[key], MSGTYPES[key], GPS_HINT if key == "gps" else "")
                keys = list(sensors)
                if est.passthrough:
                    keys += ["truth_attitude", "truth_rate", "truth_calibration"]
                wanted = [est.bag_topics[k] for k in keys]  # as remapped (--ros-args -r)
                play = [
                    names[normalize_topic(t)].name for t in wanted if normalize_topic(t) in names
                ]
                for key in sensors:
                    if normalize_topic(est.bag_topics[key]) not in names:
                        raise BagError(
                            f"bag {bag}: required topic {est.bag_topics[key]!r} missing "
                            f"(has: {', '.join(sorted(names))})"
                            + (GPS_HINT if key == "gps" else "")
                        )
                r.verify(play)  # truncated or corrupt storage: refused before the run
            total = sum(names[normalize_topic(t)].count for t in play)
            # the estimator finalises what every topic has delivered (see DeliveryHorizon)
            horizon = DeliveryHorizon(bag, {k: est.bag_topics[k] for k in sensors})
            est.external_horizon = True
            want_pilot = est.config.pilot_window_s > 0 and est.start_info["method"] == "initializer"
            if want_pilot or relinearises(est.config):
                try:
                    pilot_in, pilot_fl = pilot_inputs(
                        bag,
                        est.bag_topics,
                        est.trajectory,
                        extend_s=est.position_extrapolation_s,
                        validation=est.validation,
                    )
                except Exception as exc:  # noqa: BLE001 - the run itself reports bad input
                    est.get_logger().warning(
                        f"two-pass start / relinearise: cannot read the bag's samples for "
                        f"them from {bag} ({exc}); "
                        + ("starting from the initializer, " if want_pilot else "")
                        + "measurement rows at the running estimate"
                    )
                    if want_pilot:  # an explicit start stays as it is
                        est.start_info = {"method": "initializer", "pilot_error": str(exc)}
                    if relinearises(est.config):
                        est.start_info["relinearised"] = {"error": str(exc)}
                else:
                    # the pilot and the first pass run with the run's configuration: the
                    # IMU's declared gyro noise is applied first (the node would apply it
                    # from the first messages)
                    est.apply_gyro_noise(pilot_fl.gyro_variance, pilot_fl.gyro_t_ns,
                                         est.bag_topics["imu"])  # fmt: skip
                    if want_pilot:
                        est.use_pilot_start(pilot_in)
                    est.use_relinearisation(pilot_in)
            player = BagPlayer(
                context=ctx,
                parameter_overrides=[
                    Parameter("bag", value=str(bag)),
                    Parameter("topics", value=play),
                    Parameter("wait_for_subscribers", value=1),
                    Parameter("wait_topics", value=play),
                    Parameter("wait_timeout", value=10.0),
                    Parameter("batch", value=int(player_batch)),
                    Parameter("verify", value=False),  # done above
                ],
            )
            ex.add_node(player)
            if not est.passthrough:
                est.copy_passthrough(bag)
            last_n, last_t, last_h, n_adv = -1, time.monotonic(), -(2**63), 0
            while True:
                ex.spin_once(timeout_sec=0.02)
                n = est.received
                if n - n_adv >= est.advance_every or (player.done and n != n_adv):
                    n_adv = n
                    h = horizon.until(est.delivered)
                    if h > last_h:
                        est.advance_to(h)
                        last_h = h
                if player.done and n >= total:
                    break
                now = time.monotonic()
                if n != last_n:
                    last_n, last_t = n, now
                    progress(min(0.99, n / max(total, 1)))
                elif now - last_t > timeout_s:
                    raise PipelineError(
                        f"bag {bag}: the estimator received {n} of {total} messages and "
                        f"nothing for {timeout_s:.0f} s (player "
                        f"{'done' if player.done else 'still sending'})"
                    )
                if player.done and player.exit_code != 0 and now - last_t > 2.0:
                    raise PipelineError(
                        f"bag {bag}: the player failed (exit {player.exit_code}) after "
                        f"{n} of {total} messages; see its log"
                    )
            if player.exit_code != 0:
                raise PipelineError(f"bag {bag}: the player failed (exit {player.exit_code})")
            summary = est.finish_run()
            summary["messages"] = total
            summary["player_batch"] = int(player_batch)
        progress(1.0)
        if summary.get("status") != "ok":
            raise PipelineError(f"bag {bag}: estimator {summary.get('status')}")
        summary["pipeline_wall_s"] = time.monotonic() - t0
        #: what the command's estimator (and player) declare: ``run_process`` checks the
        #: smoother's ``--ros-args -p`` names against them
        summary["node_parameters"] = sorted(
            set(est._parameters) | (set(PLAYER_PARAMETERS) if use_topics else set())
        )
        return summary
    except BaseException as exc:
        if est is not None and not est.done:
            why = (
                "interrupted"
                if isinstance(exc, KeyboardInterrupt)
                else (f"failed: {type(exc).__name__}: {exc}")
            )
            try:
                est.finish_run(status=why)
            except Exception:  # noqa: BLE001, S110 - the original error is reported
                pass
        raise
    finally:
        for node in (player, est):
            if node is not None:
                try:
                    ex.remove_node(node)
                    node.destroy_node()
                except Exception:  # noqa: BLE001, S110
                    pass
        try:
            ex.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001, S110
            pass
        if ctx.ok():
            rclpy.shutdown(context=ctx)


def _stderr_progress(prefix: str) -> Callable[[float], None]:
    state = {"t": 0.0, "pct": -1}

    def show(frac: float) -> None:
        now = time.monotonic()
        pct = int(100 * max(0.0, min(1.0, frac)))
        if frac < 1.0 and (now - state["t"] < 0.5 or pct == state["pct"]):
            return
        state["t"], state["pct"] = now, pct
        end = "\n" if frac >= 1.0 else "\r"
        print(f"{prefix}: {pct:3d} %", end=end, file=sys.stderr, flush=True)

    return show
