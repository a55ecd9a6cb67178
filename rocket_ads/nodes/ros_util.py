"""Helpers shared by the rclpy nodes: QoS profiles, stamp conversion, parameters, ``main()``.

QoS (measured with rmw_fastrtps_cpp, the RMW of these wheels; see :mod:`rocket_ads.nodes.player`
for the numbers):

* :func:`replay_qos` -- RELIABLE, KEEP_ALL, VOLATILE.  Every node that consumes replayed bag
  data (estimator, smoother, tests) subscribes with this profile.  A KEEP_LAST reader silently
  overwrites samples whenever its callback lags the publisher (a depth-10 reader kept 10 of a
  20,000-message burst); KEEP_ALL readers hold up to Fast DDS's default resource limit (about
  5,000 samples per reader) and the player paces itself so that limit is never reached.
* :func:`sensor_qos` -- BEST_EFFORT, KEEP_LAST(10): live sensors, where the newest sample
  matters more than completeness.
* :func:`clock_qos` -- BEST_EFFORT, KEEP_LAST(1) for ``/clock`` (rclcpp's ``ClockQoS``).
* ``replay_qos(latched=True)`` -- RELIABLE, KEEP_ALL, TRANSIENT_LOCAL: the publisher profile of
  a message published once (``truth/calibration``, like ``/tf_static``).  A subscriber that
  joins later and asks for TRANSIENT_LOCAL still gets it; VOLATILE subscribers (the plain
  :func:`replay_qos`) are compatible with it too.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

from rocket_ads.bag_io import split_stamp, stamp_ns
from rocket_ads.interrupts import (
    Interrupted,
    interrupt_exit_code,
    interrupt_signals,
    signals_ignored,
)

__all__ = [
    "replay_qos",
    "sensor_qos",
    "clock_qos",
    "lean_pub_events",
    "lean_sub_events",
    "to_ros_time",
    "from_ros_time",
    "declare",
    "undeclared_overrides",
    "warn_undeclared",
    "run_node",
    "init_ros",
    "start_ros",
    "interrupt_signals",
    "signals_ignored",
    "Interrupted",
    "interrupt_exit_code",
    "spin_interruptibly",
    "shutdown_quietly",
]


def replay_qos(latched: bool = False) -> Any:
    """RELIABLE + KEEP_ALL + VOLATILE: lossless replay (publishers and subscribers alike).

    Args:
        latched: TRANSIENT_LOCAL instead of VOLATILE (publishers of once-published topics:
            late subscribers asking for TRANSIENT_LOCAL get the message too).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def sensor_qos(depth: int = 10) -> Any:
    """BEST_EFFORT + KEEP_LAST(depth): live sensor streams."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def clock_qos() -> Any:
    """BEST_EFFORT + KEEP_LAST(1) for ``/clock``."""
    return sensor_qos(1)


def lean_pub_events() -> Any:
    """Publisher event callbacks without rclpy's default QoS-event handlers.

    rclpy attaches two event handlers (incompatible QoS, incompatible type) to every
    publisher and subscription; each is one more waitable that the executor rebuilds into its
    wait set on *every* cycle, which dominated the replay cost (measured: 20 waitables per
    cycle for a 4-topic player + subscriber, ~60% of the executor time).  High-rate replay
    endpoints pass ``event_callbacks=lean_pub_events()`` / ``lean_sub_events()``; the player's
    RELIABLE/KEEP_ALL publishers (VOLATILE, or TRANSIENT_LOCAL for ``truth/calibration``) are
    compatible with every subscriber profile they are meant for, so nothing useful is lost.
    """
    from rclpy.event_handler import PublisherEventCallbacks

    return PublisherEventCallbacks(use_default_callbacks=False)


def lean_sub_events() -> Any:
    """Subscription event callbacks without default handlers (see :func:`lean_pub_events`)."""
    from rclpy.event_handler import SubscriptionEventCallbacks

    return SubscriptionEventCallbacks(use_default_callbacks=False)


def to_ros_time(t_ns: int) -> Any:
    """int64 ns UTC -> ``builtin_interfaces/msg/Time`` (``0 <= nanosec < 1e9``)."""
    from builtin_interfaces.msg import Time

    sec, nsec = split_stamp(t_ns)
    return Time(sec=sec, nanosec=nsec)


def from_ros_time(stamp: Any) -> int:
    """``builtin_interfaces/msg/Time`` (or a header, or ``rclpy.time.Time``) -> int64 ns."""
    if hasattr(stamp, "nanoseconds"):  # rclpy.time.Time
        return int(stamp.nanoseconds)
    if hasattr(stamp, "stamp"):  # a Header
        return stamp_ns(stamp)
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def declare(
    node: Any,
    name: str,
    default: Any,
    description: str,
    *,
    dynamic_typing: bool = False,
    read_only: bool = False,
    param_type: Any = None,
) -> Any:
    """Declare a parameter with a descriptor and return its value.

    Args:
        node: the ``rclpy.node.Node``.
        name: parameter name.
        default: default value (its type is the parameter type unless ``dynamic_typing``).
        description: human-readable description (shown by ``ros2 param describe``).
        dynamic_typing: accept values of any type (e.g. ``bool`` or ``int``).
        read_only: the parameter cannot be changed after start.
        param_type: explicit ``rclpy.Parameter.Type`` (needed for empty-list defaults).
    """
    from rcl_interfaces.msg import ParameterDescriptor

    desc = ParameterDescriptor(
        description=description, dynamic_typing=dynamic_typing, read_only=read_only
    )
    if param_type is not None:
        from rclpy.exceptions import ParameterUninitializedException

        node.declare_parameter(name, param_type, desc)
        try:
            value = node.get_parameter(name).value
        except ParameterUninitializedException:
            return default
        return default if value is None else value
    return node.declare_parameter(name, default, desc).value


def undeclared_overrides(node: Any) -> list[str]:
    """Parameters given to ``node`` that it does not declare, sorted.

    They come from a params file (``--params-file``, its ``/**`` and node sections), ``-p
    name:=value`` or the ``parameter_overrides`` argument; rclpy drops them silently, so a
    misspelt name would otherwise leave the default in force unnoticed.
    """
    given = getattr(node, "_parameter_overrides", None) or {}
    return sorted(name for name in given if not node.has_parameter(name))


def warn_undeclared(node: Any) -> list[str]:
    """Log a warning for each of :func:`undeclared_overrides` and return them."""
    names = undeclared_overrides(node)
    for name in names:
        node.get_logger().warning(
            f"parameter {name!r} is not a parameter of node {node.get_name()!r}: ignored "
            "(misspelt, or meant for another node?)"
        )
    return names


def init_ros(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` of the default context without rclpy's own signal handlers.

    rclpy's SIGINT/SIGTERM handler shuts every context down from its signal thread, while
    the main thread may be inside a publish or a wait on the same context: rarely (once in
    a few hundred Ctrl-C here) that race ended the process with SIGSEGV during teardown.
    Without it, a signal is a Python exception in the main thread (see
    :func:`interrupt_signals`), and the context is shut down by that thread alone, after
    spinning stopped (:func:`shutdown_quietly`).

    Args:
        args: command-line arguments (``--ros-args ...``); default ``sys.argv``.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(
        args=list(args) if args is not None else sys.argv,
        signal_handler_options=SignalHandlerOptions.NO,
    )


def start_ros(args: Sequence[str] | None, prefix: str = "") -> int | None:
    """:func:`init_ros` for a ``main()``: None once initialised, else its exit code -- the
    shell's 130 / 143 for a signal meanwhile (inside :func:`interrupt_signals`), 2 for bad
    ``--ros-args`` (the error printed, after ``prefix``)."""
    try:
        init_ros(args)
    except KeyboardInterrupt as exc:
        return interrupt_exit_code(exc)
    except Exception as exc:  # noqa: BLE001 - e.g. malformed --ros-args
        print(f"{prefix}error: cannot initialise ROS: {exc}", file=sys.stderr)
        return 2
    return None


def spin_interruptibly(executor: Any, future: Any = None, period_s: float = 0.1) -> None:
    """Spin ``executor`` until ``future`` is done (forever without one) or the context ends.

    Each wait lasts at most ``period_s``, so a signal's Python handler (which only runs when
    the main thread is back in the interpreter) is seen within that time even when no
    callback is due.  An external shutdown of the context raises rclpy's
    ``ExternalShutdownException`` as ``executor.spin()`` would.

    Args:
        executor: an rclpy executor with its nodes added.
        future: an ``rclpy.task.Future``, or None to spin until shutdown.
        period_s: longest single wait [s].
    """
    from rclpy.executors import ExternalShutdownException

    context = executor.context
    while future is None or not future.done():
        if not context.ok():
            raise ExternalShutdownException
        executor.spin_once(timeout_sec=period_s)


def run_node(node_factory: Callable[[], Any], args: Sequence[str] | None = None) -> int:
    """Standard ``main()``: init rclpy, spin one node on a SingleThreadedExecutor, shut down.

    The node may expose ``done_future`` (an ``rclpy.task.Future``): spinning stops when it
    completes.  Its ``exit_code`` attribute (default 0) is returned.  Ctrl-C (SIGINT) and
    SIGTERM end the run quietly with the shell's exit status 130 / 143
    (:func:`interrupt_signals`; rclpy's own handlers are not installed, :func:`init_ros`);
    an external shutdown of an unfinished node gives 130.  Safe ROS defaults
    (:func:`rocket_ads.ros_env.apply_safe_defaults`) are applied before ``rclpy.init``.

    Args:
        node_factory: builds the node once rclpy is initialised.
        args: command-line arguments (``--ros-args ...``); default ``sys.argv``.

    Returns:
        The process exit code.
    """
    from rocket_ads.ros_env import apply_safe_defaults

    apply_safe_defaults()
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    with interrupt_signals():
        failed = start_ros(args)
        if failed is not None:
            return failed
        node = None
        code = 0
        executor = SingleThreadedExecutor()
        try:
            node = node_factory()
            warn_undeclared(node)
            executor.add_node(node)
            spin_interruptibly(executor, getattr(node, "done_future", None))
            code = int(getattr(node, "exit_code", 0))
        except KeyboardInterrupt as exc:
            code = interrupt_exit_code(exc)
        except ExternalShutdownException:
            # the context was shut down elsewhere: an unfinished node was interrupted
            done = node is not None and bool(getattr(node, "done", False))
            code = int(getattr(node, "exit_code", 0)) if done else 130
        except Exception as exc:  # noqa: BLE001 - report, do not dump a traceback at users
            if not rclpy.ok():  # the context went down mid-spin
                code = int(getattr(node, "exit_code", 0)) if getattr(node, "done", False) else 130
            else:
                print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
                code = 1
        finally:
            shutdown_quietly(executor, node)
    return code


def shutdown_quietly(executor: Any, node: Any) -> None:
    """End of a ``main()``: shut the executor down, destroy the node, shut rclpy down.

    Errors while tearing down are ignored, and so is a second Ctrl-C meanwhile (it would
    only skip the rest of the teardown): the run's exit code is already decided.
    """
    import rclpy

    steps: list[Callable[[], Any]] = [lambda: executor.shutdown(timeout_sec=1.0)]
    if node is not None:
        steps.append(node.destroy_node)
    steps.append(rclpy.try_shutdown)  # a no-op on a context already shut down
    for step in steps:
        try:
            step()
        except (Exception, KeyboardInterrupt):  # noqa: BLE001, S110
            pass
