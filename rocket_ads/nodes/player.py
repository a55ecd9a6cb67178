"""``player``: replay any rosbag2 (MCAP or SQLite3) onto its topics, losslessly.

Parameters (all declared with descriptors):

========================  ==========  ========================================================
``bag``                   string      bag folder or storage file (required)
``rate``                  double      real-time factor; ``0`` = as fast as possible (default 0)
``topics``                string[]    topics to play (leading ``/`` optional); empty = all
``publish_clock``         bool        publish ``/clock`` (rosgraph_msgs/Clock) from log times
``wait_for_subscribers``  int|bool    before playing, wait until every topic of
                                      ``wait_topics`` has this many subscribers (true = 1)
``wait_topics``           string[]    topics the wait applies to; empty = all played topics
``wait_timeout``          double      seconds to wait for subscribers, then play anyway (warn)
``loop``                  bool        start over at the end (default false)
``batch``                 int         at ``rate = 0``: messages per topic per executor cycle
``window``                int         at most this many unacknowledged messages per topic
``ack_timeout``           double      seconds a reliable subscriber may stay behind before
                                      the player gives up with an error (default 30)
========================  ==========  ========================================================

Messages are published as the bag's raw CDR bytes (``Publisher.publish(bytes)``), in log-time
order; the message classes are imported from their ROS packages (``sensor_msgs.msg`` ...);
topics whose type is not importable are skipped with a warning.  At the end the player logs
the count per topic, checks them against the bag index, sets :attr:`BagPlayer.done` and
completes :attr:`BagPlayer.done_future` (``exit_code`` 0, or 1 on a bag or delivery error).

Flow control -- what was measured (rmw_fastrtps_cpp of these wheels, rclpy 7.1, one process,
one SingleThreadedExecutor, 2 shared cores):

* A reliable publisher is never blocked by a slow subscriber, and a KEEP_LAST(10) reader kept
  10 of a 20,000-message burst: KEEP_LAST drops silently.  A KEEP_ALL reader holds about 5,000
  samples (Fast DDS default resource limits, not settable from rclpy); beyond that the writer
  history fills and ``publish`` raises ``RCLError: cannot publish data`` after blocking ~0.1 s,
  and samples a full *intra-process* reader rejected were never redelivered (the writer stayed
  un-acknowledged for 40 s).  Acknowledgements mean "stored in the reader's history", not
  "taken by the callback", so ``wait_for_all_acked`` alone cannot pace the publisher.
* An rclpy executor takes **one message per subscription per wait cycle**, whatever is
  queued.  So at ``rate = 0`` the player publishes at most ``batch`` (default 1) message per
  topic per timer tick, its timer being one more entity in the same wait cycles: a subscriber
  in the same executor then never falls behind.  With ``batch = 100`` a single-executor
  subscriber fell 5,000 behind within a second and the player stopped (see below) -- with
  KEEP_LAST it would have lost them silently.
* Across processes acknowledgements arrive with a delay, so waiting for *all* acks after each
  message ran at ~1 message per heartbeat (19 messages in 40 s).  The player therefore keeps a
  window: at most ``window`` (default 1000, well under the ~5,000-sample reader limit)
  messages per topic may be unacknowledged (``wait_for_all_acked(0)`` polled every tick);
  when a topic's window is full it publishes nothing and, after ``ack_timeout`` seconds
  without acknowledgement, stops with an error instead of losing data.
* Measured on 2 shared cores (numbers vary with load): one process, player + subscriber in
  one SingleThreadedExecutor, a 60,000-gyro-sample flight (66,660 messages on 4 topics)
  delivered complete, byte-identical and in order at 2,200-3,400 msg/s (CPU-bound at about
  3,500 msg/s: the rclpy wait-set rebuild per cycle).  Player and subscriber in two processes
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): 22,220 messages complete at ~2,000 msg/s with
  ``window`` 1000 (~800 msg/s with 200).  Dropping rclpy's default QoS-event handlers
  (:func:`~rocket_ads.nodes.ros_util.lean_pub_events`) and the player's parameter services
  roughly doubled the in-process rate.
* Across processes Fast DDS pads a payload to a multiple of 4 bytes (a 125-byte NavSatFix
  arrives as 128 bytes); the content is unchanged.

Subscribers must use :func:`rocket_ads.nodes.ros_util.replay_qos` (RELIABLE, KEEP_ALL,
VOLATILE), with ``event_callbacks=lean_sub_events()`` at high rates, and should keep their
callbacks short (buffer, then process in bulk).
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Iterator, Sequence
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from rocket_ads.bag_io import BagError, BagReader, TopicInfo, normalize_topic
from rocket_ads.nodes.ros_util import (
    clock_qos,
    declare,
    lean_pub_events,
    replay_qos,
    run_node,
    to_ros_time,
)

__all__ = ["BagPlayer", "message_class", "main"]

_ZERO = Duration(seconds=0)


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name`` (imported from ``pkg.msg``).

    Raises:
        ImportError: the package or type is not available in this Python environment.
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ImportError(f"not a ROS message type name: {msgtype!r}")
    pkg, kind, name = parts
    module = importlib.import_module(f"{pkg}.{kind}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{pkg}.{kind} has no message {name}") from None


class BagPlayer(Node):
    """Replays a bag; see the module docstring for parameters and flow control.

    Args:
        node_name: node name (default ``player``).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    Attributes:
        done: ``True`` once playback has finished (or failed).
        done_future: completed with :attr:`exit_code` at the same moment.
        exit_code: 0 on success, 1 on a bag or delivery error.
        counts: messages published per topic (as stored in the bag).
    """

    def __init__(self, node_name: str = "player", **kwargs: Any) -> None:
        # Parameter services add six services to every executor wait cycle (~15% of the
        # replay cost); the player takes its parameters at start, so they are off by default.
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(node_name, **kwargs)
        self.bag_path: str = declare(self, "bag", "", "rosbag2 folder or storage file to play")
        self.rate = float(
            declare(self, "rate", 0.0, "real-time factor; 0 = as fast as possible, lossless")
        )
        topics = declare(
            self, "topics", [], "topics to play; empty = all",
            param_type=Parameter.Type.STRING_ARRAY,
        )  # fmt: skip
        self.publish_clock = bool(
            declare(self, "publish_clock", False, "publish /clock from the bag's log times")
        )
        wait = declare(
            self, "wait_for_subscribers", 0,
            "before playing, wait for this many subscribers on each wait topic (true = 1)",
            dynamic_typing=True,
        )  # fmt: skip
        wait_topics = declare(
            self, "wait_topics", [], "topics the subscriber wait applies to; empty = all",
            param_type=Parameter.Type.STRING_ARRAY,
        )  # fmt: skip
        self.wait_timeout = float(
            declare(self, "wait_timeout", 10.0, "seconds to wait for subscribers, then play")
        )
        self.loop = bool(declare(self, "loop", False, "start over at the end of the bag"))
        self.batch = max(1, int(declare(self, "batch", 1, "rate 0: messages/topic/cycle")))
        self.window = max(
            1, int(declare(self, "window", 1000, "max unacknowledged messages per topic"))
        )
        self.ack_timeout = float(
            declare(self, "ack_timeout", 30.0, "seconds without acknowledgement before failing")
        )
        if self.rate < 0:
            raise ValueError(f"rate must be >= 0, got {self.rate}")
        if isinstance(wait, bool):
            self.wait_count = int(wait)
        elif isinstance(wait, int):
            self.wait_count = wait
        else:
            raise ValueError(f"wait_for_subscribers must be an int or bool, got {wait!r}")
        if not self.bag_path:
            raise BagError("player: parameter 'bag' is not set")

        self.done = False
        self.done_future: Future = Future()
        self.exit_code = 0
        self.counts: dict[str, int] = {}

        self._reader = BagReader(self.bag_path)
        infos = list(self._reader.topics.values())
        if topics:
            want = {normalize_topic(t) for t in topics}
            missing = want - {normalize_topic(i.name) for i in infos}
            if missing:
                self._reader.close()
                raise BagError(f"bag {self.bag_path}: topics not in the bag: {sorted(missing)}")
            infos = [i for i in infos if normalize_topic(i.name) in want]
        self._pubs: dict[str, Any] = {}
        self._infos: dict[str, TopicInfo] = {}
        qos = replay_qos()
        for info in infos:
            try:
                cls = message_class(info.msgtype)
            except ImportError as exc:
                self.get_logger().warning(f"skipping {info.name} ({info.msgtype}): {exc}")
                continue
            self._pubs[info.name] = self.create_publisher(
                cls, info.name, qos, event_callbacks=lean_pub_events()
            )
            self._infos[info.name] = info
            self.counts[info.name] = 0
        self._clock_pub = None
        if self.publish_clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = self.create_publisher(
                Clock, "/clock", clock_qos(), event_callbacks=lean_pub_events()
            )
        wt = {normalize_topic(t) for t in wait_topics}
        self._wait_pubs = [p for n, p in self._pubs.items() if not wt or normalize_topic(n) in wt]

        self._it: Iterator[tuple[TopicInfo, int, bytes]] | None = None
        self._next: tuple[TopicInfo, int, bytes] | None = None
        self._phase = "wait" if self.wait_count > 0 else "play"
        self._t_start = time.monotonic()
        self._last_progress = time.monotonic()
        self._wall0 = 0
        self._bag0 = 0
        self._last_clock = -(2**63)
        self._published = 0
        self._inflight: dict[str, int] = dict.fromkeys(self._pubs, 0)
        self._open_stream()
        period = 0.0 if self.rate == 0 else 0.001
        self._timer = self.create_timer(period, self._tick)
        self.get_logger().info(
            f"playing {self.bag_path}: {len(self._pubs)} topics, "
            f"{sum(i.count for i in self._infos.values())} messages, "
            f"rate {'max' if self.rate == 0 else self.rate}"
        )

    # -- stream -------------------------------------------------------------------------------
    def _open_stream(self) -> None:
        self._it = self._reader.raw_messages(list(self._pubs)) if self._pubs else iter(())
        self._advance()
        if self._next is not None:
            self._bag0 = self._next[1]
        self._wall0 = time.monotonic_ns()

    def _advance(self) -> None:
        assert self._it is not None
        self._next = next(self._it, None)

    # -- phases -------------------------------------------------------------------------------
    def _tick(self) -> None:
        if self.done:
            return
        try:
            if self._phase == "wait":
                self._wait_tick()
            elif self._phase == "play":
                self._play_tick()
            elif self._phase == "drain":
                if self._all_acked():
                    self._finish(0)
                elif time.monotonic() - self._last_progress > self.ack_timeout:
                    self._fail(f"subscribers did not acknowledge within {self.ack_timeout} s")
        except BagError as exc:
            self._fail(str(exc))

    def _wait_tick(self) -> None:
        lacking = [p.topic_name for p in self._wait_pubs
                   if p.get_subscription_count() < self.wait_count]  # fmt: skip
        elapsed = time.monotonic() - self._t_start
        if lacking and elapsed < self.wait_timeout:
            return
        if lacking:
            self.get_logger().warning(
                f"after {self.wait_timeout:.1f} s still fewer than {self.wait_count} "
                f"subscriber(s) on {lacking}; playing anyway"
            )
        self._phase = "play"
        self._wall0 = time.monotonic_ns()
        self._last_progress = time.monotonic()

    def _refresh_acks(self) -> None:
        """Reset the in-flight count of every publisher whose subscribers acknowledged all."""
        for name, k in self._inflight.items():
            if k and self._pubs[name].wait_for_all_acked(_ZERO):
                self._inflight[name] = 0

    def _all_acked(self) -> bool:
        self._refresh_acks()
        return not any(self._inflight.values())

    def _play_tick(self) -> None:
        self._refresh_acks()
        full = sorted(n for n, k in self._inflight.items() if k >= self.window)
        if full:
            if time.monotonic() - self._last_progress > self.ack_timeout:
                self._fail(
                    f"subscribers of {full} did not acknowledge for {self.ack_timeout} s; "
                    "stopping instead of losing messages"
                )
            return
        self._last_progress = time.monotonic()
        if self.rate == 0:
            self._publish_batch()
        else:
            self._publish_due()
        if self._next is None:
            if self.loop:
                self._open_stream()
                if self._next is None:
                    self._phase = "drain"
            else:
                self._phase = "drain"

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is not None and t_ns > self._last_clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub.publish(Clock(clock=to_ros_time(t_ns)))
            self._last_clock = t_ns

    def _publish_one(self) -> bool:
        """Publish the next message; ``False`` (message kept for later) when DDS refuses it."""
        assert self._next is not None
        info, _, raw = self._next
        try:
            self._pubs[info.name].publish(raw)
        except Exception as exc:  # noqa: BLE001 - RCLError "cannot publish data": history full
            self._inflight[info.name] = max(self._inflight[info.name], self.window)
            self.get_logger().warning(
                f"{info.name}: publish refused ({exc}); waiting for subscribers", once=True
            )
            return False
        self.counts[info.name] += 1
        self._published += 1
        self._inflight[info.name] += 1
        self._advance()
        return True

    def _publish_batch(self) -> None:
        per: dict[str, int] = {}
        if self._next is not None:
            self._publish_clock(self._next[1])
        while self._next is not None:
            name = self._next[0].name
            k = per.get(name, 0)
            if k >= self.batch:
                break
            per[name] = k + 1
            if self._inflight[name] >= self.window or not self._publish_one():
                break

    def _publish_due(self) -> None:
        elapsed = time.monotonic_ns() - self._wall0
        bag_now = self._bag0 + int(elapsed * self.rate)
        self._publish_clock(bag_now)
        n = 0
        while self._next is not None and self._next[1] <= bag_now and n < 10_000:
            if self._inflight[self._next[0].name] >= self.window or not self._publish_one():
                break
            n += 1

    # -- end ----------------------------------------------------------------------------------
    def _fail(self, why: str) -> None:
        self.get_logger().error(f"player: {why}")
        self._finish(1)

    def _finish(self, code: int) -> None:
        if self.done:
            return
        if code == 0 and not self.loop:
            short = {n: (c, self._infos[n].count) for n, c in self.counts.items()
                     if c != self._infos[n].count}  # fmt: skip
            if short:
                self.get_logger().error(f"published counts differ from the bag index: {short}")
                code = 1
        summary = ", ".join(f"{n}: {c}" for n, c in sorted(self.counts.items()))
        wall = time.monotonic() - self._t_start
        self.get_logger().info(
            f"done ({'ok' if code == 0 else 'FAILED'}): {self._published} messages in "
            f"{wall:.2f} s ({self._published / max(wall, 1e-9):.0f}/s); {summary}"
        )
        self.exit_code = code
        self.done = True
        self._timer.cancel()
        self._reader.close()
        if not self.done_future.done():
            self.done_future.set_result(code)

    def destroy_node(self) -> None:
        """Close the bag and destroy the node."""
        self._reader.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run rocket_ads player --ros-args -p bag:=FLIGHT``; returns the exit code."""
    code = run_node(lambda: BagPlayer(), args)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
