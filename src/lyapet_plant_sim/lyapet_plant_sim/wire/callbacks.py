"""Callbacks that cannot kill a node: every subscription and timer callback of lyapet runs
through :func:`guarded`, which counts an unexpected exception by callback (the node's
``callback_errors``, in its stats) and logs the first one of each with its cause. The node
does not die; a node whose loop cannot go on after such an error (the plant, the monitor)
says so through its ``callback_failed(name, error)``, which ends the run with a status
naming the node and the error. Exceptions raised while the context shuts down are dropped
silently.
"""
from __future__ import annotations

import traceback
from collections.abc import Callable

from rclpy.node import Node

__all__ = ["guarded", "timer", "one_line"]


def one_line(text: str, limit: int = 300) -> str:
    """``text`` on one line, at most ``limit`` characters (for a status)."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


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
                    f"counted in callback_errors")
            failed = getattr(node, "callback_failed", None)
            if failed is not None:
                try:
                    failed(name, f"{type(e).__name__}: {one_line(str(e))}")
                except Exception as again:          # never out of the executor
                    node.get_logger().error(f"{name}: ending the run failed too: "
                                            f"{type(again).__name__}: {again}")
            return None
    return run


def timer(node: Node, period_s: float, callback: Callable, name: str, clock=None):
    """A timer on ``node`` whose callback is :func:`guarded`."""
    return node.create_timer(period_s, guarded(node, name, callback), clock=clock)
