"""The shared ``main()`` of the lyapet console scripts (Jazzy form: ``rclpy.init`` and
``try: spin finally: destroy_node(); rclpy.try_shutdown()``).

User errors end the process with exit code 2 and one line on stderr: an invalid parameter
(named, with its value and range) or a params file that cannot be parsed (named, with the
line YAML reports). When the environment variable ``LYAPET_STATS_OUT`` names a file, the
node's ``stats()`` are written there as JSON at exit: that is how ``lyapet run
--processes`` collects the same per-node numbers it reads directly in one process.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions, install_signal_handlers

from lyapet_plant_sim.core.numerics import one_thread, quiet_overflow
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.params_file import (
    ConfigError,
    check_params_file,
    parse_value,
    read_params_file,
)
from lyapet_plant_sim.core.process import return_large_buffers
from lyapet_plant_sim.node import start_signals
from lyapet_plant_sim.node.node_options import node_options, wire_given
from lyapet_plant_sim.node.parameters import cli_overrides, init, params_files

__all__ = ["run_node", "params_file_error", "STATS_ENV"]

STATS_ENV = "LYAPET_STATS_OUT"


def params_file_error(argv: Sequence[str]) -> str | None:
    """Why rcl refused ``argv``, as one line: the first ``--params-file`` that is unreadable
    or malformed, or the first ``-p`` value rcl cannot read (None: neither)."""
    for f in params_files(argv):
        try:
            read_params_file(f)
        except ConfigError as e:
            return str(e)
    for _, name, text in cli_overrides(argv):
        try:
            parse_value(text)
        except ValueError as e:
            return f"-p {name}:={text}: {str(e).replace('the value:1: ', '')}"
    return None


@contextmanager
def _stderr_held() -> Iterator[list]:
    """Hold what C code writes to stderr meanwhile (rcl logs a parse error itself before
    it raises); the list gets the text, for the caller to show or to replace."""
    held: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            held.append(tmp.read().decode(errors="replace"))


def _write_stats(node: Node) -> None:
    path = os.environ.get(STATS_ENV)
    stats = getattr(node, "stats", None)
    if path and stats is not None:
        with open(path, "w") as f:
            json.dump(dataclasses.asdict(stats()), f)


def _process_settings() -> None:
    """numpy / scipy on one thread, no overflow warnings, large buffers returned."""
    one_thread()
    quiet_overflow()
    return_large_buffers()


def _wants_help(argv: Sequence[str]) -> bool:
    """``--help`` / ``-h`` among the node's own arguments (before any ``--ros-args``)."""
    own = list(argv[1:])
    if "--ros-args" in own:
        own = own[:own.index("--ros-args")]
    return "--help" in own or "-h" in own


def run_node(prog: str, make_node: Callable[..., Node], args: list | None = None,
             done: Callable[[Node], bool] = lambda n: False,
             on_exit: Callable[[Node], None] = lambda n: None,
             usage: Callable[[], str] | None = None,
             failed: Callable[[Node], bool] = lambda n: False) -> int:
    """Init rclpy, build the node (``make_node(**options)``: the options of the run's wire
    set-up, :mod:`.node_options`), spin until ``done(node)``, Ctrl-C or SIGTERM, clean up.

    Returns the exit code: 0 (also when stopped by SIGINT or SIGTERM, in every phase,
    however the process was started), 1 when ``failed(node)`` (the run could not go on),
    or 2 for a user error (printed as one line): an invalid parameter, a params file that
    cannot be read, a ``-p`` override of another type than declared. ``--help`` prints
    ``usage()`` and returns 0. A signal held while the node started (:mod:`.start_signals`:
    the console scripts hold them from their first line) is obeyed once the node is
    built: its user errors are still reported, then it exits 0 without spinning. numpy
    and scipy stay on one thread (:func:`lyapet_plant_sim.core.numerics.one_thread`);
    freed large buffers go back to the system
    (:func:`lyapet_plant_sim.core.process.return_large_buffers`).
    """
    argv = list(args if args is not None else sys.argv)
    if usage is not None and _wants_help(argv):
        print(usage())
        return 0
    _process_settings()
    error = _init(argv)
    if error is not None:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    node = None
    try:
        with _stoppable():                     # (a user's factory may loop)
            node = make_node(**node_options(wire_given(argv, prog)))   # wire: lean's nodes
        stopped = _started()                   # a signal while it started: stop now
        # one executor for the node's life (rclpy.spin_once(node) adds and removes the node
        # on the global executor at every call: a flood of forged messages, each a callback,
        # then costs a millisecond apiece); the C++ EventsExecutor, as lyapet run uses
        executor = EventsExecutor(context=node.context)
        executor.add_node(node)
        while stopped is None and rclpy.ok() and not done(node):
            executor.spin_once(timeout_sec=0.1)
    except ParameterError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:                       # rcl's errors (RCLError) derive from it
        if rclpy.ok():
            raise                              # not the shutdown racing a wait: a bug
    finally:
        # a second Ctrl-C (launch sends SIGINT, then SIGTERM) must not cut the report and
        # stats short, nor turn exit 0 into death by a signal: the node is finishing
        _ignore_interrupts()
        _close(node, on_exit)
        rclpy.try_shutdown()
    return 1 if node is not None and failed(node) else 0


def _init(argv: Sequence[str]) -> str | None:
    """Check the params files, then init rclpy (its signal handlers come once the node is
    built, :func:`_started`); None, or why the arguments are refused (one line)."""
    try:                       # what no params file needs is refused before rcl reads it
        for f in params_files(argv):
            check_params_file(f)
    except ConfigError as e:
        return str(e)
    try:
        with _stderr_held() as held:
            init(argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:                       # rcl refuses the arguments: one line
        return params_file_error(argv) or str(e)
    sys.stderr.write(held[0])
    return None


def _started() -> int | None:
    """The node is built: the signals held meanwhile are let go (the first one is
    returned), rclpy's handlers installed (SIGINT and SIGTERM end the spin; SIGINT raises
    one KeyboardInterrupt however many come, :func:`.start_signals.interrupt_once`)."""
    held = start_signals.release()
    start_signals.interrupt_once()
    install_signal_handlers(SignalHandlerOptions.ALL)
    return held


#: a signal held while the node is built stops the building after this long [s]: a node
#: whose parameters are wrong still says so (it is built in well under a second), one
#: whose factory loops or sleeps is stopped
STOP_GRACE_S = 2.0


@contextmanager
def _stoppable() -> Iterator[None]:
    """While the node is built (it may load a user's system: a factory that loops or
    sleeps), a SIGINT or SIGTERM held for :data:`STOP_GRACE_S` stops it: a watcher
    interrupts the main thread with SIGUSR1, whose handler here raises
    ``KeyboardInterrupt`` (a signal that was not held does so at once)."""
    def stop(signum, frame) -> None:
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGUSR1, stop)
    done = threading.Event()
    main = threading.main_thread().ident

    def watch() -> None:
        while not done.wait(0.05):
            if start_signals.held_for() > STOP_GRACE_S:
                signal.pthread_kill(main, signal.SIGUSR1)
                return
    watcher = threading.Thread(target=watch, name="lyapet-stoppable", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        done.set()
        watcher.join()
        signal.signal(signal.SIGUSR1, old)


def _ignore_interrupts() -> None:
    """Ignore SIGINT and SIGTERM from now on. A second Ctrl-C can land while the handler
    is being replaced (a terminal and launch both send one): that KeyboardInterrupt is
    absorbed and the replacement retried."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        while True:
            try:
                signal.signal(sig, signal.SIG_IGN)
                break
            except KeyboardInterrupt:
                continue


def _close(node: Node | None, on_exit: Callable[[Node], None]) -> None:
    """The node's last words (report, stats), then its destruction; the rcl errors of a
    context already shut down by a signal are not the user's problem."""
    if node is None:
        return
    for step in (on_exit, _write_stats, lambda n: n.destroy_node()):
        try:
            step(node)
        except RuntimeError:                   # rcl's errors once the context is down
            if node.context.ok():
                raise
