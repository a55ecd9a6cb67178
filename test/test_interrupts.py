"""rocket_ads.interrupts: a signal inside ``deferred_interrupts`` is raised at its end."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from rocket_ads.interrupts import Interrupted, deferred_interrupts, interrupt_signals


def _wait_for_handler() -> None:
    for _ in range(1000):  # the handler runs between bytecodes of the main thread
        pass


def test_a_signal_inside_is_raised_when_the_outermost_block_ends() -> None:
    done = []
    with pytest.raises(Interrupted) as info, interrupt_signals():
        with deferred_interrupts():
            with deferred_interrupts():
                os.kill(os.getpid(), signal.SIGTERM)
                _wait_for_handler()
                os.kill(os.getpid(), signal.SIGINT)  # a second one: the first is raised
                _wait_for_handler()
                done.append("inner")
            done.append("outer")  # the inner block's end is not the outermost
        done.append("after")  # not reached
    assert done == ["inner", "outer"] and info.value.signum == signal.SIGTERM
    # nothing left pending: the next block runs through
    with interrupt_signals(), deferred_interrupts():
        _wait_for_handler()


def test_outside_a_block_the_signal_is_raised_at_once() -> None:
    done = []
    with pytest.raises(Interrupted), interrupt_signals():
        with deferred_interrupts():
            done.append(1)
        os.kill(os.getpid(), signal.SIGINT)
        _wait_for_handler()
        done.append(2)  # not reached
    assert done == [1]


def test_an_error_inside_after_the_signal() -> None:
    """The interrupt is still raised (the error as its context), and nothing stays pending."""
    with pytest.raises(Interrupted) as info, interrupt_signals(), deferred_interrupts():
        os.kill(os.getpid(), signal.SIGINT)
        _wait_for_handler()
        raise ValueError("inside")
    assert isinstance(info.value.__context__, ValueError)
    with interrupt_signals(), deferred_interrupts():
        _wait_for_handler()


def test_off_the_main_thread_it_is_a_no_op() -> None:
    """A worker thread inside a block does not hold the main thread's signals (nor raise)."""
    inside, release = threading.Event(), threading.Event()
    out: list[BaseException] = []

    def worker() -> None:
        try:
            with deferred_interrupts():
                inside.set()
                release.wait(10.0)
                raise RuntimeError("raised as usual")
        except RuntimeError as exc:
            out.append(exc)

    t = threading.Thread(target=worker)
    t.start()
    assert inside.wait(10.0)
    try:
        with pytest.raises(Interrupted), interrupt_signals():
            os.kill(os.getpid(), signal.SIGINT)  # while the worker is inside its block
            _wait_for_handler()
            pytest.fail("the signal was held by the worker's block")
    finally:
        release.set()
        t.join()
    assert len(out) == 1
