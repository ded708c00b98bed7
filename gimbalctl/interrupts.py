"""SIGINT, SIGTERM and SIGHUP as one exception, and stops that cannot be cut short.

:func:`handle_signals` (a context manager, main thread only) makes the three signals raise
:class:`Interrupted` (a KeyboardInterrupt carrying ``signum``; exit code 128 + signum: 130, 143, 129).
:func:`protected` marks a critical section (the controller's stop ramp): a signal arriving inside it is
remembered, not raised, so the stop finishes and the record is saved; ``pending()`` tells what came. Outside
:func:`handle_signals` (library use), :func:`protected` itself defers the signals for its duration. The
CLI process (:func:`install_handler` at start-up, ``handle_signals(keep_after=True)``, then
:func:`block_for_exit`) never dies by a signal nor changes the exit code it chose (docs/governor.md, Signals).
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

__all__ = ["Interrupted", "handle_signals", "install_handler", "protected", "pending", "block_for_exit", "SIGNALS"]

log = logging.getLogger(__name__)

SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM or SIGHUP) asked the process to stop; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


_depth = 0
_pending: list[int] = []


#: a signal within this long of the one raised is deferred like one inside the stop: the moment between
#: raising Interrupted and entering the stop's protected section is covered, and so is a stop that was over
#: at once (the host was late, so the servos stood at their last goal) when the second Ctrl-C comes
RAISE_GRACE_S = 0.5
_raised_at = -math.inf
#: set when a process's handle_signals(keep_after=True) block has ended: the process is on its way out
#: (report, exit), so no later signal raises, however long after the last it comes
_exiting = False


def _handler(signum: int, frame: Any) -> None:
    global _raised_at
    now = time.monotonic()
    if _exiting:
        _pending.append(signum)
        return
    if _depth > 0 or now - _raised_at < RAISE_GRACE_S:
        _pending.append(signum)
        log.warning("%s during the stop: the stop finishes first", signal.Signals(signum).name)
        return
    _raised_at = now
    raise Interrupted(signum)


def _clear_raised() -> None:
    global _raised_at
    _raised_at = -math.inf


def pending() -> list[int]:
    """The signals that arrived inside protected sections since the last handle_signals() began."""
    return list(_pending)


@contextlib.contextmanager
def handle_signals(keep_after: bool = False) -> Iterator[None]:
    """Install the handler for SIGINT, SIGTERM and SIGHUP for the duration (restoring the old ones).

    ``keep_after`` (a process on its way out once the block ends): the handler stays after the block,
    however it ends, and raises no more (whenever the next signal comes): a Ctrl-C during the report is
    remembered instead of raising out of it or killing the process with the default action. The caller
    then calls :func:`block_for_exit`."""
    global _exiting
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _handler) for s in SIGNALS}
    _pending.clear()
    _clear_raised()
    _exiting = False
    try:
        yield
    finally:
        if keep_after:
            _exiting = True
        else:
            for s, h in old.items():
                signal.signal(s, h)


def install_handler() -> None:
    """For a process's start-up, before :func:`handle_signals`: from now on the three signals raise
    :class:`Interrupted` (main thread only; nothing to restore: the process keeps it)."""
    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, _handler)


def block_for_exit() -> None:
    """For a process on its way out (the run over, any stop done, the report printed): ignore the three
    signals until it exits, so one more Ctrl-C cannot kill it by the signal instead of the exit code it chose.

    Ignoring (``SIG_IGN``) is process-wide and survives the interpreter's finalization, which puts the default
    action back for a Python handler. Blocking them in the main thread is not enough: the kernel then delivers
    the signal to another thread (the record writer, the serial port's), and the default action kills the
    process (returncode -2)."""
    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, signal.SIG_IGN)


@contextlib.contextmanager
def protected() -> Iterator[None]:
    """A section no signal interrupts: signals that arrive are remembered (``pending()``)."""
    global _depth
    installed = {}
    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            if signal.getsignal(s) is not _handler:
                installed[s] = signal.signal(s, _handler)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        for s, h in installed.items():
            signal.signal(s, h)
