"""MCAP recording of ROS 2 topics in the ROS 2 profile (what ``ros2 bag record -s mcap`` writes).

Subscribes with ``raw=True`` so the CDR bytes from the wire are stored unchanged, with
a ``ros2msg`` schema per type (the ``.msg`` text and its dependencies). Files open in
Foxglove Studio, PlotJuggler and ``ros2 bag info``.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile

from lyapet_plant_sim.ros import topics as wire

from .msg_types import msg_definition, type_name

__all__ = ["McapRecorder"]


class McapRecorder:
    """Record ``(topic, reader qos)`` pairs of ``node`` into an MCAP file.

    Message log times are the arrival times on the system clock (as rosbag2 records);
    ``publish_time`` is the same. Call :meth:`close` to finish the file.
    """

    def __init__(self, node: Node, path: str | Path,
                 topics: Iterable[tuple[wire.Topic, QoSProfile]]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="lyapet")
        self._clock = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.counts: dict[str, int] = {}
        self._subs = []
        schemas: dict[str, int] = {}
        for topic, qos in topics:
            tname = type_name(topic.type)
            if tname not in schemas:
                schemas[tname] = self._writer.register_schema(
                    name=tname, encoding="ros2msg", data=msg_definition(tname).encode())
            full = node.resolve_topic_name(topic.name)
            channel = self._writer.register_channel(topic=full, message_encoding="cdr",
                                                    schema_id=schemas[tname])
            self.counts[full] = 0
            self._subs.append(wire.subscription(node, topic, self._make_cb(channel, full), qos,
                                                raw=True))
        self._closed = False

    def _make_cb(self, channel: int, topic: str):
        def cb(data: bytes) -> None:
            if self._closed:
                return
            now = self._clock.now().nanoseconds
            self._writer.add_message(channel_id=channel, log_time=now, publish_time=now,
                                     data=data, sequence=self.counts[topic])
            self.counts[topic] += 1
        return cb

    def close(self) -> None:
        """Finish the MCAP file (summary, index); later messages are dropped."""
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.close()
