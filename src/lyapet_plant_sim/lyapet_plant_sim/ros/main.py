"""The shared ``main()`` of the lyapet console scripts (Jazzy form: ``rclpy.init`` and
``try: spin finally: destroy_node(); rclpy.try_shutdown()``).

User errors end the process with exit code 2 and one line on stderr: an invalid parameter
(named, with its value and range) or a params file that cannot be parsed (named, with the
line YAML reports). When the environment variable ``LYAPET_STATS_OUT`` names a file, the
node's ``stats()`` are written there as JSON at exit: that is how ``lyapet run
--processes`` collects the same per-node numbers it reads directly in one process.
"""
from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from ..numerics import one_thread
from ..params import ParameterError
from ..params_file import ConfigError, read_params_file

__all__ = ["run_node", "params_file_error", "STATS_ENV"]

STATS_ENV = "LYAPET_STATS_OUT"


def params_file_error(argv: Sequence[str]) -> str | None:
    """The first ``--params-file`` of ``argv`` that is unreadable or malformed, as one line."""
    argv = list(argv)
    for i, a in enumerate(argv[:-1]):
        if a == "--params-file":
            try:
                read_params_file(argv[i + 1])
            except ConfigError as e:
                return str(e)
    return None


def _write_stats(node: Node) -> None:
    path = os.environ.get(STATS_ENV)
    stats = getattr(node, "stats", None)
    if path and stats is not None:
        with open(path, "w") as f:
            json.dump(stats(), f)


def run_node(prog: str, make_node: Callable[[], Node], args: list | None = None,
             done: Callable[[Node], bool] = lambda n: False,
             on_exit: Callable[[Node], None] = lambda n: None) -> int:
    """Init rclpy, build the node, spin until ``done(node)`` or Ctrl-C, clean up.

    Returns the exit code: 0, or 2 for a user error (printed as one line). numpy and
    scipy stay on one thread (:func:`lyapet_plant_sim.numerics.one_thread`).
    """
    one_thread()
    try:
        rclpy.init(args=args)
    except Exception as e:                       # rcl refuses the arguments
        reason = params_file_error(args if args is not None else sys.argv) or str(e)
        print(f"{prog}: error: {reason}", file=sys.stderr)
        return 2
    node = None
    try:
        node = make_node()
        while rclpy.ok() and not done(node):
            rclpy.spin_once(node, timeout_sec=0.1)
    except ParameterError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            on_exit(node)
            _write_stats(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
