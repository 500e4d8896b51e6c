"""Callbacks that cannot kill a node: every subscription and timer callback of lyapet runs
through :func:`guarded`, which counts an unexpected exception by callback (the node's
``callback_errors``, in its stats), logs the first one of each with its cause, and lets the
node go on. Exceptions raised while the context shuts down are dropped silently.
"""
from __future__ import annotations

import traceback
from collections.abc import Callable

from rclpy.node import Node

__all__ = ["guarded", "timer"]


def guarded(node: Node, name: str, callback: Callable) -> Callable:
    """``callback`` wrapped so that an exception is counted in ``node.callback_errors``."""
    def run(*args):
        try:
            return callback(*args)
        except Exception as e:          # a bug, or input nothing upstream refused
            if not node.context.ok():
                return None             # the context is going down: nothing to report
            errors = node.callback_errors   # every lyapet node keeps this dict
            errors[name] = errors.get(name, 0) + 1
            if errors[name] == 1:
                where = traceback.extract_tb(e.__traceback__)[-1]
                node.get_logger().error(
                    f"{name}: {type(e).__name__}: {e} (at {where.filename}:{where.lineno}); "
                    f"counted in callback_errors, the node goes on")
            return None
    return run


def timer(node: Node, period_s: float, callback: Callable, name: str, clock=None):
    """A timer on ``node`` whose callback is :func:`guarded`."""
    return node.create_timer(period_s, guarded(node, name, callback), clock=clock)
