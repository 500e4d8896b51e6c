"""The shared ``main()`` of the lyapet console scripts (Jazzy form, rclpy.init + try/finally).

User errors end the process with exit code 2 and one line on stderr: an invalid parameter
(named, with its value and range) or a params file that cannot be parsed (named, with the
line YAML reports).
"""
from __future__ import annotations

import sys
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .params import ParameterError

__all__ = ["run_node", "params_file_error"]


def params_file_error(argv: Sequence[str]) -> str | None:
    """The first ``--params-file`` of ``argv`` that is unreadable or malformed, as one line."""
    import yaml

    argv = list(argv)
    for i, a in enumerate(argv[:-1]):
        if a == "--params-file":
            path = argv[i + 1]
            try:
                with open(path) as f:
                    yaml.safe_load(f)
            except OSError as e:
                return f"{path}: cannot read params file: {e.strerror}"
            except yaml.YAMLError as e:
                mark = getattr(e, "problem_mark", None)
                where = f"{path}:{mark.line + 1}" if mark is not None else path
                return f"{where}: malformed params YAML: {getattr(e, 'problem', None) or e}"
    return None


def run_node(prog: str, make_node: Callable[[], Node], args: Optional[list] = None,
             done: Callable[[Node], bool] = lambda n: False,
             on_exit: Callable[[Node], None] = lambda n: None) -> int:
    """Init rclpy, build the node, spin until ``done(node)`` or Ctrl-C, clean up.

    Returns the exit code: 0, or 2 for a user error (printed as one line).
    """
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
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
