"""``lyapet topic``: list, echo, hz and events for any ROS 2 topic, with the PyPI packages
alone (the official ``ros2 topic`` of ``.venv-ros2`` works too: ``scripts/ros2-env.bash``).

Works against any publisher of a common_interfaces type, not only lyapet's: the type is
taken from the graph and the subscription QoS is matched to the publishers.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.validate_topic_name import validate_topic_name

from lyapet_ros.core.result import interval_stats
from lyapet_ros.meter.traffic_stats import format_rate, rate_stats, text_histogram
from lyapet_ros.report.text import fmt
from lyapet_ros.ros_io.msg_types import get_message_class, matching_qos, message_to_data, to_yaml

__all__ = ["TopicTool", "main_topic"]


class TopicTool:
    """A throw-away node with the helpers behind the ``lyapet topic`` verbs."""

    def __init__(self, context: Context, out: TextIO = sys.stdout):
        self.node = Node("lyapet_topic", context=context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.out = out
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()

    def spin_for(self, seconds: float, until: Callable[[], bool] = lambda: False) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def topic_type(self, topic: str, wait: float = 5.0) -> str:
        """The type of ``topic`` from the graph (waits up to ``wait`` s for discovery)."""
        full = self.node.resolve_topic_name(topic)
        end = time.monotonic() + wait
        while True:
            types = dict(self.node.get_topic_names_and_types()).get(full)
            if types:
                return types[0]
            if time.monotonic() > end:
                raise LookupError(f"topic {full} has no publisher (waited {wait:g} s)")
            self.spin_for(0.1)

    def list(self, wait: float = 2.0) -> list[tuple[str, list[str]]]:
        """Topics and types seen within ``wait`` seconds."""
        self.spin_for(wait)
        return sorted(self.node.get_topic_names_and_types())

    def subscribe(self, topic: str, cb: Callable) -> None:
        cls = get_message_class(self.topic_type(topic))
        qos = matching_qos(self.node, self.node.resolve_topic_name(topic))
        self.node.create_subscription(cls, topic, cb, qos)

    def echo(self, topic: str, once: bool = False, duration: float = float("inf")) -> int:
        n = [0]

        def cb(msg) -> None:
            n[0] += 1
            self.out.write(to_yaml(message_to_data(msg)) + "\n---\n")
            self.out.flush()

        self.subscribe(topic, cb)
        self.spin_for(duration, until=lambda: once and n[0] >= 1)
        return n[0]

    def hz(self, topic: str, window: int = 10000, duration: float = float("inf"),
           report_every: float = 1.0) -> list[float]:
        arrivals: list[float] = []
        self.subscribe(topic, lambda _m: arrivals.append(self.steady.now().nanoseconds * 1e-9))
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.spin_for(min(report_every, end - time.monotonic()))
            s = rate_stats(arrivals, window)
            if s is not None:
                self.out.write(format_rate(s) + "\n")
                self.out.flush()
        return arrivals

    def events(self, topic: str, duration: float = float("inf"), live: bool = True,
               report_every: float = 2.0) -> dict:
        """Count the messages on ``topic`` with their inter-arrival times, by header stamp
        and by arrival. A latched history (what a transient-local writer sent before this
        subscription, delivered in one burst when it matches) is counted and its stamps
        are used, but it is marked ``history`` and left out of the by-arrival statistics:
        its arrival times say when the tool started, not how the messages came. History is
        what its writer sent before the subscription was made (the writer's source stamp,
        on the hosts' real-time clocks)."""
        stamps: list[float] = []
        arrivals: list[float] = []
        history = [0]
        since = time.time_ns()                  # the writers' source stamps: real time

        def cb(msg, info) -> None:
            if (info.get("source_timestamp") or since) < since:
                history[0] += 1                     # sent before this subscription
            else:
                arrivals.append(self.steady.now().nanoseconds * 1e-9)
            h = getattr(msg, "header", None)
            if h is not None:
                stamps.append(h.stamp.sec + h.stamp.nanosec * 1e-9)

        self.subscribe(topic, cb)
        self._spin_events(duration, live, report_every, stamps, arrivals)
        summary = {"topic": self.node.resolve_topic_name(topic),
                   "count": len(arrivals) + history[0], "history": history[0],
                   "inter_arrival_by_stamp_s": interval_stats(stamps),
                   "inter_arrival_by_arrival_s": interval_stats(arrivals)}
        self._print_summary(summary, stamps)
        return summary

    def _spin_events(self, duration: float, live: bool, report_every: float,
                     stamps: list, arrivals: list) -> None:
        """Spin for ``duration`` (or until Ctrl-C), printing a live histogram."""
        end = time.monotonic() + duration
        try:
            while time.monotonic() < end:
                self.spin_for(min(report_every, end - time.monotonic()))
                n = max(len(stamps), len(arrivals))
                if live and n > 1:
                    self.out.write(f"{n} messages; inter-arrival (by stamp):\n"
                                   + text_histogram(_diff(stamps or arrivals)) + "\n")
                    self.out.flush()
        except KeyboardInterrupt:
            pass

    def _print_summary(self, summary: dict, stamps: list) -> None:
        past = summary["history"]
        note = (f" ({past} of them latched history, sent before this subscription: "
                f"not in the by-arrival statistics)" if past else "")
        self.out.write(f"summary: {summary['count']} messages on {summary['topic']}{note}\n"
                       f"  by header stamp: {_fmt(summary['inter_arrival_by_stamp_s'])}\n"
                       f"  by arrival:      {_fmt(summary['inter_arrival_by_arrival_s'])}\n")
        if len(stamps) > 1:
            self.out.write(text_histogram(_diff(stamps)) + "\n")
        self.out.flush()


def _diff(t: list[float]) -> list[float]:
    return [b - a for a, b in zip(t[:-1], t[1:])]


def _fmt(st: dict) -> str:
    if st["min"] is None:
        return fmt(None)
    return f"min {fmt(st['min'])} s, mean {fmt(st['mean'])} s, max {fmt(st['max'])} s"


def main_topic(args) -> int:
    """Run one ``lyapet topic`` verb (``args`` from the CLI parser)."""
    topic = getattr(args, "topic", None)
    if topic is not None:
        try:
            validate_topic_name(topic)
        except InvalidTopicNameException as e:
            reason = str(e).splitlines()[0].split(": ", 1)[-1]
            print(f"lyapet topic: error: '{topic}' is not a topic name: {reason}",
                  file=sys.stderr)
            return 2
    ctx = Context()
    rclpy.init(context=ctx, args=["--ros-args", *args.ros_args] if args.ros_args else None)
    tool = TopicTool(ctx)
    try:
        if args.verb == "list":
            for name, types in tool.list(wait=args.wait):
                print(f"{name} [{', '.join(types)}]" if args.show_types else name)
        elif args.verb == "echo":
            tool.echo(args.topic, once=args.once, duration=args.duration)
        elif args.verb == "hz":
            tool.hz(args.topic, window=args.window, duration=args.duration)
        else:
            tool.events(args.topic, duration=args.duration, live=not args.quiet)
    except KeyboardInterrupt:
        pass
    except LookupError as e:
        print(f"lyapet topic: error: {e}", file=sys.stderr)
        return 2
    finally:
        tool.close()
        ctx.try_shutdown()
    return 0
