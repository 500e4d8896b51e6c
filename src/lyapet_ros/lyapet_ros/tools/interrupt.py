"""SIGINT and SIGTERM as a request to stop (ROS-free).

Outside a DDS run the handler raises ``KeyboardInterrupt`` at once. While a run spins,
control is inside the executor's C++ loop, and an exception raised by a Python signal
handler there surfaces as pybind11's "Unable to convert call argument" ``RuntimeError``
instead; so in :func:`deferred` sections the handler only sets a flag, which the run loop
checks (every 20 ms) and turns into ``KeyboardInterrupt`` outside the executor.
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["install", "deferred", "requested", "raise_if_requested"]

_requested = threading.Event()
_deferring = 0


def _handler(signum, frame) -> None:
    if _deferring:
        _requested.set()
    else:
        raise KeyboardInterrupt


def install() -> None:
    """SIGTERM and SIGINT both stop the command, also when the process was started with
    SIGINT ignored (``cmd &`` in a non-interactive script): a ``kill -INT`` is meant."""
    _requested.clear()
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


@contextmanager
def deferred() -> Iterator[None]:
    """A section in which a signal only sets the flag (see the module docstring)."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1


def requested() -> bool:
    """A signal asked to stop."""
    return _requested.is_set()


def raise_if_requested() -> None:
    """``KeyboardInterrupt`` if a signal asked to stop."""
    if _requested.is_set():
        raise KeyboardInterrupt
