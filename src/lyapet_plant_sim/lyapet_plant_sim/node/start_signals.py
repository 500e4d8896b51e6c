"""SIGINT and SIGTERM while a node is still starting: held until its start-up checks are
done, then obeyed; and while it runs, one KeyboardInterrupt for any number of Ctrl-Cs.

``ros2 launch`` stops every node with SIGINT as soon as one of them exits. A node that is
still loading numpy, scipy and rclpy then would die with a ``KeyboardInterrupt``
traceback, and one whose parameters are wrong would never say so. The console scripts
(:mod:`.console`) call :func:`hold` before anything heavy is imported; :func:`run_node
<lyapet_plant_sim.node.main.run_node>` calls :func:`release` once the node is built (a
user error is still its one line and exit code 2) and exits 0 at once when a signal came
meanwhile. Once it runs, SIGINT raises one KeyboardInterrupt (:func:`interrupt_once`):
``ros2 launch`` sends its own SIGINT right after the terminal's Ctrl-C, and a second
KeyboardInterrupt landing while the node winds down would kill it (exit -2, a traceback)
before its report is written. The module imports nothing but the standard library.
"""
from __future__ import annotations

import signal
import time

__all__ = ["hold", "release", "held_for", "interrupt_once", "SIGNALS"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_held: list[int] = []
_held_at: list[float] = []            # when the first one came (time.monotonic)
_before: dict[int, object] = {}
_interrupted: list[int] = []


def _note(signum: int, _frame) -> None:
    _held.append(signum)
    if not _held_at:
        _held_at.append(time.monotonic())


def held_for() -> float:
    """How long the first signal held has been waiting [s] (0: none came)."""
    return time.monotonic() - _held_at[0] if _held_at and _before else 0.0


def hold() -> None:
    """From now until :func:`release`, SIGINT and SIGTERM are noted, not acted on."""
    for sig in SIGNALS:
        _before.setdefault(sig, signal.getsignal(sig))
        signal.signal(sig, _note)


def release() -> int | None:
    """Put back the handlers :func:`hold` found (none held: nothing changes); returns
    the first signal that came meanwhile, or None."""
    for sig, handler in _before.items():
        signal.signal(sig, handler)
    _before.clear()
    return _held[0] if _held else None


def _interrupt(signum: int, _frame) -> None:
    if not _interrupted:
        _interrupted.append(signum)
        raise KeyboardInterrupt


def interrupt_once() -> None:
    """From now on the first SIGINT raises KeyboardInterrupt and later ones do nothing
    (where SIGINT has Python's default handler; one ignored, as under ``cmd &``, stays
    ignored)."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt)
