"""``player``: replay any rosbag2 (MCAP or SQLite3) onto its topics, losslessly.

The publishing engine is :class:`ReplayNode`: it publishes any time-ordered
:class:`MessageSource` -- a bag (:class:`BagSource`, used by :class:`BagPlayer`) or in-memory
streams merged by stamp (:class:`StreamSource`, used by the simulator node) -- with the pacing
and flow control below.

Parameters (all declared with descriptors):

========================  ==========  ========================================================
``bag``                   string      bag folder or storage file (required)
``rate``                  number      real-time factor; ``0`` = as fast as possible (default 0)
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

Messages are published as the source's raw CDR bytes (``Publisher.publish(bytes)``), in time
order (a bag's log time); the message classes are imported from their ROS packages
(``sensor_msgs.msg`` ...); topics whose type is not importable are skipped with a warning.  At
the end the node logs the count per topic, checks them against the source's index (the bag
index), sets :attr:`ReplayNode.done` and completes :attr:`ReplayNode.done_future`
(``exit_code`` 0, or 1 on a source or delivery error).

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
callbacks short (buffer, then process in bulk).  The once-published topics of
:data:`LATCHED_TOPICS` (``truth/calibration``) are offered TRANSIENT_LOCAL
(``replay_qos(latched=True)``, as ``/tf_static``): a subscriber that joins after it was sent
and asks for TRANSIENT_LOCAL still receives it.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from rocket_ads.bag_io import (
    BagError,
    BagReader,
    FlightStream,
    TopicInfo,
    TopicNames,
    merge_order,
    normalize_topic,
)
from rocket_ads.nodes.ros_util import (
    clock_qos,
    declare,
    lean_pub_events,
    replay_qos,
    run_node,
    to_ros_time,
)

__all__ = [
    "BagPlayer",
    "PLAYER_PARAMETERS",
    "BagSource",
    "LATCHED_TOPICS",
    "MessageSource",
    "ReplayNode",
    "ReplaySettings",
    "StreamSource",
    "declare_replay_parameters",
    "message_class",
    "main",
]

_ZERO = Duration(seconds=0)

#: Topics published once per flight, offered TRANSIENT_LOCAL (names without leading slash).
LATCHED_TOPICS: frozenset[str] = frozenset({normalize_topic(TopicNames().truth_calibration)})

#: One message of a source: ``(topic info, time [ns], serialized CDR bytes)``.
Message = tuple[TopicInfo, int, bytes]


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


# --------------------------------------------------------------------------------------------
# Message sources
# --------------------------------------------------------------------------------------------


class MessageSource(Protocol):
    """A time-ordered source of serialized messages that :class:`ReplayNode` publishes.

    Attributes:
        description: what is played, for log and error lines (``bag PATH``, ``simulated
            imef (seed 1)``, ...).
        topics: the topics offered; ``TopicInfo.name`` is the topic published (a relative
            name is resolved in the node's namespace) and ``TopicInfo.count`` the number of
            messages a complete pass yields (checked at the end).
    """

    description: str

    @property
    def topics(self) -> Sequence[TopicInfo]:
        """The topics offered (see the class docstring)."""
        ...

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        """A fresh pass over the messages of ``topics`` (names as in :attr:`topics`).

        Yields:
            ``(topic info, time [ns], CDR bytes)`` in non-decreasing time; the time drives
            pacing and ``/clock``.  May raise :class:`~rocket_ads.bag_io.BagError`.
        """
        ...

    def close(self) -> None:
        """Release resources (idempotent)."""
        ...


class BagSource:
    """A rosbag2 as a :class:`MessageSource`: raw messages in log-time (storage) order.

    Args:
        path: bag folder or storage file.
        verify: before the first pass over a set of topics, read their storage once and
            check it (:meth:`BagReader.verify`: counts against the index, checksums), so a
            truncated or corrupt bag is refused before anything is published rather than
            played with a hole in it.

    Raises:
        BagError: the bag does not exist or cannot be opened.
    """

    def __init__(self, path: str, *, verify: bool = True) -> None:
        self.description = f"bag {path}"
        self.reader = BagReader(path)
        self.verify = bool(verify)
        self._verified: set[frozenset[str]] = set()

    @property
    def topics(self) -> Sequence[TopicInfo]:
        """The bag's topics with their index counts."""
        return list(self.reader.topics.values())

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        """Raw messages of ``topics`` in log-time order (see :meth:`BagReader.raw_messages`).

        Raises:
            BagError: with ``verify``, the storage of ``topics`` is truncated or corrupt.
        """
        if not topics:
            return iter(())
        key = frozenset(topics)
        if self.verify and key not in self._verified:
            self.reader.verify(list(topics))
            self._verified.add(key)
        return self.reader.raw_messages(list(topics))

    def close(self) -> None:
        """Close the bag."""
        self.reader.close()


class StreamSource:
    """In-memory per-topic streams, merged by stamp, as a :class:`MessageSource`.

    The merged order is :func:`~rocket_ads.bag_io.merge_order` (stamp, then stream position,
    then sample order): exactly the order :func:`~rocket_ads.bag_io.write_flight` stores the
    same streams in a bag.

    Args:
        streams: ``(topic, msgtype, t_ns (n,), raws)`` per topic, e.g. from
            :func:`~rocket_ads.bag_io.encode_flight`; topic names must be distinct.
        description: for log lines.

    Raises:
        ValueError: a duplicate topic, or stamp/message counts that differ.
    """

    def __init__(self, streams: Sequence[FlightStream], description: str = "memory") -> None:
        self.description = description
        self._streams = [FlightStream(*s) for s in streams]
        names = [s.topic for s in self._streams]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate topics in {names}")
        for s in self._streams:
            if len(s.t_ns) != len(s.raws):
                raise ValueError(f"{s.topic}: {len(s.t_ns)} stamps for {len(s.raws)} messages")
        self._infos = [TopicInfo(s.topic, s.msgtype, len(s.raws)) for s in self._streams]

    @property
    def topics(self) -> Sequence[TopicInfo]:
        """One :class:`TopicInfo` per stream (count = its length)."""
        return list(self._infos)

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        """The messages of ``topics``, merged by stamp."""
        keep = [k for k, s in enumerate(self._streams) if s.topic in set(topics)]
        streams = [self._streams[k] for k in keep]
        infos = [self._infos[k] for k in keep]
        which, index, stamps = merge_order(streams)
        raws = [s.raws for s in streams]
        for k, i, t in zip(which.tolist(), index.tolist(), stamps.tolist()):
            yield infos[k], t, raws[k][i]

    def close(self) -> None:
        """Nothing to release."""


# --------------------------------------------------------------------------------------------
# The publishing engine
# --------------------------------------------------------------------------------------------


@dataclass
class ReplaySettings:
    """How a :class:`ReplayNode` publishes (see the module docstring for each)."""

    rate: float = 0.0
    publish_clock: bool = False
    wait_count: int = 0
    wait_topics: Sequence[str] = ()
    wait_timeout: float = 10.0
    loop: bool = False
    batch: int = 1
    window: int = 1000
    ack_timeout: float = 30.0

    def __post_init__(self) -> None:
        if not self.rate >= 0:  # also rejects NaN
            raise ValueError(f"rate must be >= 0, got {self.rate}")
        self.batch = max(1, int(self.batch))
        self.window = max(1, int(self.window))


#: the parameters :class:`BagPlayer` declares (besides rclpy's own): ``rocket-ads estimate``
#: / ``process`` on the topic path run one in the estimator's context, so ``--ros-args -p``
#: names of these are known (test: the node declares exactly these)
PLAYER_PARAMETERS = (
    "bag", "topics", "verify", "rate", "publish_clock", "wait_for_subscribers", "wait_topics",
    "wait_timeout", "loop", "batch", "window", "ack_timeout",
)  # fmt: skip


def declare_replay_parameters(
    node: Node, *, rate_default: float = 0.0, with_loop: bool = True
) -> ReplaySettings:
    """Declare the publishing parameters (with descriptors) and return their values.

    Declares ``rate, publish_clock, wait_for_subscribers, wait_topics, wait_timeout, batch,
    window, ack_timeout`` and, with ``with_loop``, ``loop``.

    ``rate`` accepts an int or a double (``-p rate:=2`` and ``rate:=2.0`` alike).

    Raises:
        ValueError: ``rate`` not a number ``>= 0`` or ``wait_for_subscribers`` neither int nor
            bool.
    """
    rate_value = declare(
        node, "rate", float(rate_default),
        "real-time factor; 0 = as fast as possible, lossless (int or double)",
        dynamic_typing=True,
    )  # fmt: skip
    if isinstance(rate_value, bool) or not isinstance(rate_value, int | float):
        raise ValueError(f"rate must be a number >= 0, got {rate_value!r}")
    rate = float(rate_value)
    publish_clock = bool(
        declare(node, "publish_clock", False, "publish /clock from the message times")
    )
    wait = declare(
        node, "wait_for_subscribers", 0,
        "before playing, wait for this many subscribers on each wait topic (true = 1)",
        dynamic_typing=True,
    )  # fmt: skip
    wait_topics = declare(
        node, "wait_topics", [], "topics the subscriber wait applies to; empty = all",
        param_type=Parameter.Type.STRING_ARRAY,
    )  # fmt: skip
    wait_timeout = float(
        declare(node, "wait_timeout", 10.0, "seconds to wait for subscribers, then play")
    )
    loop = bool(declare(node, "loop", False, "start over at the end")) if with_loop else False
    batch = int(declare(node, "batch", 1, "rate 0: messages/topic/cycle"))
    window = int(declare(node, "window", 1000, "max unacknowledged messages per topic"))
    ack_timeout = float(
        declare(node, "ack_timeout", 30.0, "seconds without acknowledgement before failing")
    )
    if isinstance(wait, bool):
        wait_count = int(wait)
    elif isinstance(wait, int):
        wait_count = wait
    else:
        raise ValueError(f"wait_for_subscribers must be an int or bool, got {wait!r}")
    return ReplaySettings(
        rate=rate, publish_clock=publish_clock, wait_count=wait_count,
        wait_topics=list(wait_topics), wait_timeout=wait_timeout, loop=loop, batch=batch,
        window=window, ack_timeout=ack_timeout,
    )  # fmt: skip


class ReplayNode(Node):
    """A node that publishes a :class:`MessageSource` losslessly (the engine of the module
    docstring): pacing at a real-time factor or as fast as possible, ``/clock``, the
    subscriber wait, the acknowledgement window, the count summary and the done future.

    Subclasses declare their parameters, build a source and call :meth:`start_replay`.

    Args:
        node_name: node name.
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...);
            parameter services are off unless ``start_parameter_services=True`` (they add six
            services to every executor wait cycle, ~15% of the replay cost).

    Attributes:
        done: ``True`` once publishing has finished (or failed).
        done_future: completed with :attr:`exit_code` at the same moment.
        exit_code: 0 on success, 1 on a source or delivery error.
        counts: messages published per topic (names as in the source).
        settings: the :class:`ReplaySettings` in use (after :meth:`start_replay`).
    """

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(node_name, **kwargs)
        self.done = False
        self.done_future: Future = Future()
        self.exit_code = 0
        self.counts: dict[str, int] = {}
        self.settings = ReplaySettings()
        self._source: MessageSource | None = None
        self._timer: Any = None
        self._pubs: dict[str, Any] = {}
        self._infos: dict[str, TopicInfo] = {}

    def start_replay(
        self,
        source: MessageSource,
        settings: ReplaySettings,
        topics: Collection[str] | None = None,
    ) -> None:
        """Create the publishers and start publishing ``source`` from the executor.

        Args:
            source: the messages; owned (closed) by the node from now on.
            settings: pacing and flow control.
            topics: topics of the source to publish (leading ``/`` optional); ``None`` or
                empty = all.  Topics whose message type is not importable are skipped with a
                warning.

        Raises:
            BagError: a requested topic is not in the source.
        """
        self._source = source
        self.settings = settings
        infos = list(source.topics)
        if topics:
            want = {normalize_topic(t) for t in topics}
            missing = want - {normalize_topic(i.name) for i in infos}
            if missing:
                source.close()
                raise BagError(f"topics not in the {source.description}: {sorted(missing)}")
            infos = [i for i in infos if normalize_topic(i.name) in want]
        qos = replay_qos()
        latched = replay_qos(latched=True)
        for info in infos:
            try:
                cls = message_class(info.msgtype)
            except ImportError as exc:
                self.get_logger().warning(f"skipping {info.name} ({info.msgtype}): {exc}")
                continue
            q = latched if normalize_topic(info.name) in LATCHED_TOPICS else qos
            self._pubs[info.name] = self.create_publisher(
                cls, info.name, q, event_callbacks=lean_pub_events()
            )
            self._infos[info.name] = info
            self.counts[info.name] = 0
        self._clock_pub = None
        if settings.publish_clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = self.create_publisher(
                Clock, "/clock", clock_qos(), event_callbacks=lean_pub_events()
            )
        wt = {normalize_topic(t) for t in settings.wait_topics}
        self._wait_pubs = [p for n, p in self._pubs.items() if not wt or normalize_topic(n) in wt]

        self._it: Iterator[Message] | None = None
        self._next: Message | None = None
        self._phase = "wait" if settings.wait_count > 0 else "play"
        self._t_start = time.monotonic()
        self._last_progress = time.monotonic()
        self._wall0 = 0
        self._bag0 = 0
        self._last_clock = -(2**63)
        self._published = 0
        self._inflight: dict[str, int] = dict.fromkeys(self._pubs, 0)
        self._open_stream()
        period = 0.0 if settings.rate == 0 else 0.001
        self._timer = self.create_timer(period, self._tick)
        self.get_logger().info(
            f"playing {source.description}: {len(self._pubs)} topics, "
            f"{sum(i.count for i in self._infos.values())} messages, "
            f"rate {'max' if settings.rate == 0 else settings.rate}"
        )

    # -- stream -------------------------------------------------------------------------------
    def _open_stream(self) -> None:
        assert self._source is not None
        self._it = self._source.messages(list(self._pubs)) if self._pubs else iter(())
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
                elif time.monotonic() - self._last_progress > self.settings.ack_timeout:
                    self._fail(
                        f"subscribers did not acknowledge within {self.settings.ack_timeout} s"
                    )
        except BagError as exc:
            self._fail(str(exc))

    def _wait_tick(self) -> None:
        need = self.settings.wait_count
        lacking = [p.topic_name for p in self._wait_pubs if p.get_subscription_count() < need]
        elapsed = time.monotonic() - self._t_start
        if lacking and elapsed < self.settings.wait_timeout:
            return
        if lacking:
            self.get_logger().warning(
                f"after {self.settings.wait_timeout:.1f} s still fewer than {need} "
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
        window = self.settings.window
        full = sorted(n for n, k in self._inflight.items() if k >= window)
        if full:
            if time.monotonic() - self._last_progress > self.settings.ack_timeout:
                self._fail(
                    f"subscribers of {full} did not acknowledge for {self.settings.ack_timeout} "
                    "s; stopping instead of losing messages"
                )
            return
        self._last_progress = time.monotonic()
        if self.settings.rate == 0:
            self._publish_batch()
        else:
            self._publish_due()
        if self._next is None:
            if self.settings.loop:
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
            self._inflight[info.name] = max(self._inflight[info.name], self.settings.window)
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
        batch, window = self.settings.batch, self.settings.window
        while self._next is not None:
            name = self._next[0].name
            k = per.get(name, 0)
            if k >= batch:
                break
            per[name] = k + 1
            if self._inflight[name] >= window or not self._publish_one():
                break

    def _publish_due(self) -> None:
        elapsed = time.monotonic_ns() - self._wall0
        bag_now = self._bag0 + int(elapsed * self.settings.rate)
        self._publish_clock(bag_now)
        n = 0
        window = self.settings.window
        while self._next is not None and self._next[1] <= bag_now and n < 10_000:
            if self._inflight[self._next[0].name] >= window or not self._publish_one():
                break
            n += 1

    # -- end ----------------------------------------------------------------------------------
    def _fail(self, why: str) -> None:
        self.get_logger().error(f"{self.get_name()}: {why}")
        self._finish(1)

    def _finish(self, code: int) -> None:
        if self.done:
            return
        if code == 0 and not self.settings.loop:
            short = {n: (c, self._infos[n].count) for n, c in self.counts.items()
                     if c != self._infos[n].count}  # fmt: skip
            if short:
                self.get_logger().error(f"published counts differ from the source index: {short}")
                code = 1
        summary = ", ".join(f"{n}: {c}" for n, c in sorted(self.counts.items()))
        wall = time.monotonic() - self._t_start
        self.get_logger().info(
            f"done ({'ok' if code == 0 else 'FAILED'}): {self._published} messages in "
            f"{wall:.2f} s ({self._published / max(wall, 1e-9):.0f}/s); {summary}"
        )
        self.exit_code = code
        self.done = True
        if self._timer is not None:
            self._timer.cancel()
        if self._source is not None:
            self._source.close()
        if not self.done_future.done():
            self.done_future.set_result(code)

    def destroy_node(self) -> None:
        """Close the source and destroy the node."""
        if self._source is not None:
            self._source.close()
        super().destroy_node()


# --------------------------------------------------------------------------------------------
# The bag player
# --------------------------------------------------------------------------------------------


class BagPlayer(ReplayNode):
    """Replays a bag; see the module docstring for parameters and flow control.

    Args:
        node_name: node name (default ``player``).
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    Attributes:
        bag_path: the bag played.
        done, done_future, exit_code, counts: see :class:`ReplayNode` (counts keyed by topic
            as stored in the bag).
    """

    def __init__(self, node_name: str = "player", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.bag_path: str = declare(self, "bag", "", "rosbag2 folder or storage file to play")
        topics = declare(
            self, "topics", [], "topics to play; empty = all",
            param_type=Parameter.Type.STRING_ARRAY,
        )  # fmt: skip
        verify = declare(
            self, "verify", True,
            "read the bag once before playing and refuse it if truncated or corrupt "
            "(message counts against the index, checksums)",
        )  # fmt: skip
        settings = declare_replay_parameters(self, rate_default=0.0)
        if not self.bag_path:
            raise BagError("player: parameter 'bag' is not set")
        self.rate = settings.rate
        self.start_replay(BagSource(self.bag_path, verify=bool(verify)), settings, topics)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run rocket_ads player --ros-args -p bag:=FLIGHT``; returns the exit code."""
    code = run_node(lambda: BagPlayer(), args)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
