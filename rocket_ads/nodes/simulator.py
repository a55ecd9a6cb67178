"""``simulator``: simulate a truth-model flight (SCENARIOS.md) and publish it as live topics.

``ros2 run rocket_ads simulator --ros-args -p scenario:=imef -p rate:=1.0``

At start the node simulates the whole scenario
(:func:`~rocket_ads.simulation.simulate`, deterministic for a seed), serialises it with
:func:`~rocket_ads.bag_io.encode_flight` -- the same bytes ``rocket-ads simulate`` writes into
a bag -- and then publishes the INTERFACES.md topics, merged by stamp, with the lossless
engine of :mod:`rocket_ads.nodes.player` (:class:`~rocket_ads.nodes.player.ReplayNode`):

* inputs ``imu/data_raw`` (``sensor_msgs/Imu``), ``imu/mag`` (``sensor_msgs/MagneticField``,
  tesla), ``sun_sensor/centroid`` (``geometry_msgs/PointStamped``), ``gps/fix``
  (``sensor_msgs/NavSatFix``);
* with ``publish_truth``: ``truth/attitude`` (``QuaternionStamped``), ``truth/rate``
  (``Vector3Stamped``) at the gyro stamps and ``truth/calibration`` (``std_msgs/String``
  JSON) once at the first stamp.

Every ``header.stamp`` is the simulated UTC sample time (not the wall clock).  Publishing is
paced so that flight time advances at ``rate`` x wall time from the first sample
(``rate = 0``: as fast as possible, never losing a message to a subscriber using
:func:`~rocket_ads.nodes.ros_util.replay_qos`); with ``publish_clock`` the simulated time is
also published on ``/clock``.  Topic names are relative (a node namespace applies) and
remappable with ``--ros-args -r``.

Parameters (declared with descriptors):

========================  ==========  ========================================================
``scenario``              string      scenario name (``rich``, ``imef``, ``caper``) or a YAML
                                      file path (default ``imef``)
``seed``                  int         random seed; ``-1`` = the scenario file's (default)
``overrides``             string[]    ``key=value`` overrides, the syntax of
                                      ``rocket-ads simulate --set`` (e.g. ``duration_s=30``)
``rate``                  number      real-time factor (default 1.0); 0 = as fast as possible
``publish_truth``         bool        publish the truth topics (default true)
``publish_clock``         bool        publish ``/clock`` from the simulated time
``wait_for_subscribers``  int|bool    before publishing, wait for this many subscribers on
                                      each of ``wait_topics`` (true = 1; default 0)
``wait_topics``           string[]    topics the wait applies to; empty = all
``wait_timeout``          double      seconds to wait for subscribers, then publish anyway
``batch``, ``window``,    int, int,   flow control, as for the player
``ack_timeout``           double
========================  ==========  ========================================================

When everything is published (and acknowledged) the node logs the counts per topic and
completes :attr:`SimulatorNode.done_future`; ``main()`` returns its exit code (0, or 1 on a
delivery failure).  A bad scenario, override or parameter raises
:class:`~rocket_ads.simulation.ScenarioError` (a clear one-line error and exit code 1 from
``main()``); Ctrl-C ends the node quietly (exit code 130).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from rclpy.parameter import Parameter

from rocket_ads.bag_io import encode_flight
from rocket_ads.flight import FlightData
from rocket_ads.nodes.player import ReplayNode, StreamSource, declare_replay_parameters
from rocket_ads.nodes.ros_util import declare, run_node
from rocket_ads.simulation import Scenario, ScenarioError, load_scenario, parse_overrides, simulate

__all__ = ["SimulatorNode", "main"]


class SimulatorNode(ReplayNode):
    """Simulates a scenario at construction, then publishes it (see the module docstring).

    Args:
        node_name: node name (default ``simulator``).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    Attributes:
        scenario: the loaded :class:`~rocket_ads.simulation.Scenario` (overrides applied).
        flight: the simulated :class:`~rocket_ads.flight.FlightData` being published.
        sim_seconds: wall time the simulation took [s].
        done, done_future, exit_code, counts, settings: see
            :class:`~rocket_ads.nodes.player.ReplayNode` (counts keyed by topic name).

    Raises:
        ScenarioError: unknown scenario, malformed or unknown override, bad seed.
        ValueError: a bad publishing parameter (``rate < 0``, ...).
    """

    def __init__(self, node_name: str = "simulator", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        name = str(declare(self, "scenario", "imef", "scenario name or YAML file path"))
        seed = int(declare(self, "seed", -1, "random seed; -1 = the scenario file's"))
        pairs = declare(
            self, "overrides", [], "key=value scenario overrides (as rocket-ads simulate --set)",
            param_type=Parameter.Type.STRING_ARRAY,
        )  # fmt: skip
        publish_truth = bool(
            declare(self, "publish_truth", True, "publish truth/attitude, rate, calibration")
        )
        settings = declare_replay_parameters(self, rate_default=1.0, with_loop=False)
        if seed < -1:
            raise ScenarioError(f"simulator: seed must be >= 0 or -1 (the file's), got {seed}")

        try:
            self.scenario: Scenario = load_scenario(name, parse_overrides(list(pairs)))
        except FileNotFoundError as exc:
            raise ScenarioError(f"simulator: {exc}") from None
        except ScenarioError as exc:
            raise ScenarioError(f"simulator: scenario {name!r}: {exc}") from None

        t0 = time.monotonic()
        self.flight: FlightData = simulate(self.scenario, seed=None if seed == -1 else seed)
        self.sim_seconds = time.monotonic() - t0
        self._check_context()
        f = self.flight
        used_seed = f.meta.get("seed", self.scenario.seed if seed == -1 else seed)
        span = (int(f.gyro_t_ns[-1]) - int(f.gyro_t_ns[0])) * 1e-9 if len(f.gyro_t_ns) else 0.0
        t1 = time.monotonic()
        streams = encode_flight(f, truth=publish_truth)
        n_msgs = sum(len(s.raws) for s in streams)
        self.get_logger().info(
            f"simulated {self.scenario.name} (seed {used_seed}): {span:.1f} s of flight, "
            f"{len(f.gyro_t_ns)} gyro, {len(f.mag_t_ns)} TAM, {len(f.sun_t_ns)} sun, "
            f"{len(f.pos_t_ns)} position samples in {self.sim_seconds:.2f} s; "
            f"{n_msgs} messages encoded in {time.monotonic() - t1:.2f} s"
        )
        source = StreamSource(streams, f"simulated {self.scenario.name} (seed {used_seed})")
        self._check_context()
        self.start_replay(source, settings)

    def _check_context(self) -> None:
        """Stop quietly when Ctrl-C (rclpy's signal handler) shut the context down meanwhile."""
        if not self.context.ok():
            raise KeyboardInterrupt


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run rocket_ads simulator --ros-args -p scenario:=imef``; returns the exit code."""
    return run_node(lambda: SimulatorNode(), args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
