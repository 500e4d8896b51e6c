"""A wall-clock limit on what a command does before its DDS run: loading the scenario (a
``model: python`` scenario runs the user's factory, which may never return) and the
offline reference. ``--timeout`` covers them too. ROS-free.

The limit is a ``SIGALRM`` timer whose handler raises :class:`DeadlinePassed` in the main
thread (a ``BaseException``: code that catches ``Exception`` does not swallow it). Code
that never returns to the interpreter (a C loop) or catches everything is stopped by a
backstop thread :data:`GRACE` seconds later, which prints the same one line and ends the
process with exit code 1.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

__all__ = ["DeadlinePassed", "Limit", "wall_limit", "timeout_limit", "GRACE", "START_LIMIT"]

#: seconds after the limit at which the backstop ends the process
GRACE = 5.0
#: wall seconds that what runs before a DDS run may take without --timeout (the start-up
#: allowance of the runner's default timeout)
START_LIMIT = 120.0


class DeadlinePassed(BaseException):
    """The command's wall-clock limit passed (the message says while doing what)."""


@dataclass
class Limit:
    """The running limit: what is being done (named in the error) and the time left."""

    seconds: float
    option: str
    phase: str = "starting"
    start: float = 0.0

    def left(self) -> float:
        """Seconds left, never below a millisecond (the timer fires at 0)."""
        return max(self.seconds - (time.monotonic() - self.start), 1e-3)

    def message(self) -> str:
        return f"{self.option} passed while {self.phase}"


def timeout_limit(timeout: float | None):
    """:func:`wall_limit` of a command's ``--timeout`` (None: :data:`START_LIMIT`)."""
    return wall_limit(timeout or START_LIMIT, f"--timeout {timeout:g} s" if timeout else
                      f"the {START_LIMIT:g} s start-up limit of the default timeout (give "
                      "--timeout)")


@contextmanager
def wall_limit(seconds: float, option: str) -> Iterator[Limit]:
    """Raise :class:`DeadlinePassed` in the main thread when ``seconds`` of wall time have
    passed inside the block (``option`` names the limit in the message, e.g. ``--timeout
    15 s``); set ``limit.phase`` to say what is being done."""
    limit = Limit(seconds, option, start=time.monotonic())

    def passed(signum, frame) -> None:
        raise DeadlinePassed(limit.message())

    def backstop() -> None:
        sys.stderr.write(f"lyapet: error: {limit.message()} (it did not stop)\n")
        sys.stderr.flush()
        os._exit(1)
    old = signal.signal(signal.SIGALRM, passed)
    guard = threading.Timer(seconds + GRACE, backstop)
    guard.daemon = True
    guard.start()
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield limit
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        guard.cancel()
        signal.signal(signal.SIGALRM, old)
