"""Ctrl-C and SIGTERM: where a run may be interrupted, and where it must not be.

The command line and the node mains run inside :func:`interrupt_signals`: SIGINT and SIGTERM
raise :class:`Interrupted` (a ``KeyboardInterrupt``) in the main thread, so cleanup runs and
the state record written so far is kept.  Python runs a signal's handler between any two
bytecodes, so without more care the exception could land in the middle of a bag write --
after a message's bytes and before the writer counts it, and the kept record's index then
disagrees with its file (the smoother refuses it).  Code that must finish once started runs
inside :func:`deferred_interrupts`: a signal that arrives there is held and raised when the
outermost such block ends (:class:`rocket_ads.record.RecordWriter` wraps each write in one).
:func:`signals_ignored` is for cleanup after an interrupt, which a second Ctrl-C must not cut
short.

No ROS here, so the record writer can use it; :mod:`rocket_ads.nodes.ros_util` re-exports it
for the nodes.  (Keep cleanup under :func:`signals_ignored` outside deferred blocks: a signal
held by an enclosing block is raised when that block ends, whatever ran in between.)
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import TracebackType
from typing import Any

__all__ = [
    "Interrupted",
    "deferred_interrupts",
    "interrupt_exit_code",
    "interrupt_signals",
    "signals_ignored",
]


class Interrupted(KeyboardInterrupt):
    """A ``KeyboardInterrupt`` raised by :func:`interrupt_signals` for ``signum``.

    Attributes:
        signum: the signal (SIGINT or SIGTERM).
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def interrupt_exit_code(exc: BaseException) -> int:
    """The shell's exit status for a run ended by ``exc``: ``128 + signal`` (130 for Ctrl-C
    and a plain ``KeyboardInterrupt``, 143 for SIGTERM)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


class _Deferral:
    """State of :func:`deferred_interrupts` (main thread only: signals are handled there)."""

    depth = 0
    pending: int | None = None


class deferred_interrupts:  # noqa: N801 - used like a function: ``with deferred_interrupts():``
    """Context manager: a signal handled by :func:`interrupt_signals` inside it is held, and
    :class:`Interrupted` is raised when the outermost block ends (nested blocks are one).

    A no-op outside the main thread (whose code a signal never interrupts) and outside
    :func:`interrupt_signals` (Python's own SIGINT handler still raises at once).  Cheap (a
    class, not a generator): the record writer enters one per message.
    """

    __slots__ = ("_main",)

    def __enter__(self) -> None:
        self._main = threading.current_thread() is threading.main_thread()
        if self._main:
            _Deferral.depth += 1

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self._main:
            return
        _Deferral.depth -= 1
        if _Deferral.depth == 0 and _Deferral.pending is not None:
            signum, _Deferral.pending = _Deferral.pending, None
            raise Interrupted(signum)


def _interrupt(signum: int, frame: Any) -> None:
    if _Deferral.depth > 0:
        if _Deferral.pending is None:
            _Deferral.pending = signum
        return
    raise Interrupted(signum)


@contextmanager
def interrupt_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` (a ``KeyboardInterrupt``) in the main
    thread while inside, so ``finally`` blocks and cleanup run (SIGTERM's default would end
    the process without them).

    Python's handler runs between bytecodes, so a callback is interrupted in Python code,
    never inside an rcl/DDS call, and inside :func:`deferred_interrupts` only at its end.  A
    signal the process was started ignoring (a background job of a non-interactive shell
    ignores SIGINT) stays ignored.  The previous handlers are restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():  # signals go to main
        yield
        return
    old = {
        sig: signal.signal(sig, _interrupt)
        for sig in (signal.SIGINT, signal.SIGTERM)
        if signal.getsignal(sig) is not signal.SIG_IGN
    }
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@contextmanager
def signals_ignored() -> Iterator[None]:
    """SIGINT and SIGTERM are ignored while inside: the cleanup after an interrupt (closing
    the record, removing or keeping folders) must not be cut short by a second Ctrl-C, which
    would leave a half-removed folder or an unclosed record.  The handlers are restored on
    exit.  A no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
