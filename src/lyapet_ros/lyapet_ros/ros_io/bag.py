"""MCAP recording of ROS 2 topics in the ROS 2 profile (what ``ros2 bag record -s mcap`` writes).

Subscribes with ``raw=True`` so the CDR bytes from the wire are stored unchanged, with
a ``ros2msg`` schema per type (the ``.msg`` text and its dependencies) and, per channel,
the metadata rosbag2 (Jazzy) writes: ``offered_qos_profiles`` (the writer's QoS as
rosbag2's YAML, so that ``ros2 bag play`` offers ``/control`` transient local again) and
``topic_type_hash``. Files open in Foxglove Studio, PlotJuggler and ``ros2 bag info``.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from lyapet_plant_sim.wire import topics as wire
from lyapet_ros.ros_io.msg_types import msg_definition, type_hash, type_name

__all__ = ["McapRecorder", "offered_qos_yaml"]

#: rmw's infinite duration, as rosbag2 writes it
_INFINITE = "\n    sec: 9223372036\n    nsec: 854775807"


def offered_qos_yaml(qos: QoSProfile) -> str:
    """``offered_qos_profiles`` of one writer, in rosbag2's (Jazzy) YAML layout."""
    history = "keep_all" if qos.history == HistoryPolicy.KEEP_ALL else "keep_last"
    reliability = ("best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT
                   else "reliable")
    durability = ("transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                  else "volatile")
    return (f"- history: {history}\n  depth: {qos.depth}\n  reliability: {reliability}\n"
            f"  durability: {durability}\n  deadline:{_INFINITE}\n  lifespan:{_INFINITE}\n"
            f"  liveliness: automatic\n  liveliness_lease_duration:{_INFINITE}\n"
            f"  avoid_ros_namespace_conventions: false")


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
            channel = self._writer.register_channel(
                topic=full, message_encoding="cdr", schema_id=schemas[tname],
                metadata={"offered_qos_profiles": offered_qos_yaml(topic.qos),
                          "topic_type_hash": type_hash(tname)})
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
