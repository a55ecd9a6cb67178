"""rocket_ads.nodes.ros_util: signal handling and spinning of the nodes' ``main()``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future

from rocket_ads.nodes.ros_util import (
    Interrupted,
    interrupt_exit_code,
    interrupt_signals,
    spin_interruptibly,
)


@pytest.fixture
def ctx() -> Iterator[rclpy.Context]:
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    yield context
    context.try_shutdown()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_signals_raise_and_restore(signum: int) -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt) as info, interrupt_signals():
        os.kill(os.getpid(), signum)
        for _ in range(1000):  # the handler runs between bytecodes of this thread
            pass
    assert isinstance(info.value, Interrupted) and info.value.signum == signum
    assert interrupt_exit_code(info.value) == {signal.SIGINT: 130, signal.SIGTERM: 143}[signum]
    assert interrupt_exit_code(KeyboardInterrupt()) == 130
    assert {s: signal.getsignal(s) for s in before} == before


def test_interrupt_signals_leave_an_ignored_signal_ignored() -> None:
    # a background job of a non-interactive shell starts with SIGINT ignored
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupt_signals():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


def test_spin_interruptibly_until_future(ctx: rclpy.Context) -> None:
    node = Node("spin_future", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    future = Future()
    ticks = []

    def tick() -> None:
        ticks.append(1)
        if len(ticks) == 3:
            future.set_result(True)

    node.create_timer(0.01, tick)
    spin_interruptibly(ex, future, period_s=0.05)
    assert future.done() and len(ticks) == 3
    ex.shutdown()
    node.destroy_node()


def test_spin_interruptibly_external_shutdown(ctx: rclpy.Context) -> None:
    node = Node("spin_shutdown", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    node.create_timer(0.02, lambda: ctx.shutdown())
    with pytest.raises(ExternalShutdownException):
        spin_interruptibly(ex, period_s=0.05)  # no future: only the shutdown ends it
    assert not ctx.ok()
    ex.shutdown()
    node.destroy_node()


def test_init_ros_installs_no_rclpy_handlers(subprocess_env: dict[str, str]) -> None:
    # rclpy's handlers shut contexts down from another thread (a teardown race); init_ros
    # leaves signals to Python.  Global process state: checked in a fresh interpreter.
    code = (
        "import signal; from rocket_ads.nodes.ros_util import init_ros; init_ros([]);"
        "from rclpy.signals import get_current_signal_handlers_options as g;"
        "print(g(), signal.getsignal(signal.SIGINT) is signal.default_int_handler);"
        "import rclpy; rclpy.shutdown()"
    )
    pr = subprocess.run([sys.executable, "-c", code], env=subprocess_env, capture_output=True,
                        text=True, timeout=60)  # fmt: skip
    assert pr.returncode == 0, pr.stderr
    assert pr.stdout.split() == ["SignalHandlerOptions.NO", "True"], pr.stdout
