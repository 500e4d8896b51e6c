"""Topics and QoS profiles of lyapet, the one table of what goes on the wire.

========== ================================ ===================================================
topic      type                             content
========== ================================ ===================================================
state      sensor_msgs/JointState           ``header.stamp`` = sim time t_k, ``name`` = state
                                            names, ``position`` = physical state
control    sensor_msgs/JointState           ``header.stamp`` = t_n of the sample that fired,
                                            ``name`` = input names, ``effort`` = u_n; only on
                                            events
events     diagnostic_msgs/DiagnosticArray  one status per event (index, t_n, V, W, ...)
sim_sync   sensor_msgs/TimeReference        lockstep plumbing (not traffic): sample t_k
                                            processed, ``time_ref`` = last control's t_n
/clock     rosgraph_msgs/Clock              sim time, published by plant_sim
/diagnostics diagnostic_msgs/DiagnosticArray health records (WARN/ERROR) and node stats
========== ================================ ===================================================

Names are relative (``--ros-args -r __ns:=/car1`` and ``-r control:=/u`` move them), except
``/clock`` and ``/diagnostics``, which are global by ROS convention.

QoS profiles are named by the role of the endpoint, not by the node that uses them.
"""
from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, TimeReference

__all__ = ["Topic", "reliable", "QOS_STREAM", "QOS_STREAM_RECORDER", "QOS_LATCHED_HISTORY",
           "QOS_LATCHED_LATEST", "QOS_DIAGNOSTICS", "QOS_CLOCK", "STATE", "CONTROL", "EVENTS",
           "SYNC", "CLOCK", "DIAGNOSTICS"]


def reliable(depth: int, latched: bool) -> QoSProfile:
    """Reliable keep-last QoS; ``latched`` = transient local (late joiners get the history)."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


#: a sample stream: its writer, and readers inside the loop (they keep up by construction)
QOS_STREAM = reliable(100, latched=False)
#: readers of a stream that may fall behind it and must lose nothing (the traffic meter, a
#: recorder): a keep-last-100 queue would overwrite samples not taken yet; keep-all would
#: throttle the writer
QOS_STREAM_RECORDER = reliable(10000, latched=False)
#: latched records (controls, events): their writers, and readers that need every record
#: ever written, also when they join late
QOS_LATCHED_HISTORY = reliable(1000, latched=True)
#: readers that need the latest few records in order (the plant's control reader: a late
#: joiner receives the writer's history in order, and a depth-1 queue would let a fresh
#: control overwrite it before it is taken), and the lockstep acknowledgements
QOS_LATCHED_LATEST = reliable(10, latched=True)
#: ``/diagnostics``, as rclpy's default publisher profile (reliable, volatile, depth 10)
QOS_DIAGNOSTICS = reliable(10, latched=False)
#: ``/clock``: reliable for readers that want it; the ``use_sim_time`` subscriptions rclpy
#: makes are best effort, depth 1, which a reliable writer serves too
QOS_CLOCK = reliable(10, latched=False)


@dataclass(frozen=True)
class Topic:
    """A topic of the wire contract: its name, message type and writer QoS."""

    name: str
    type: type
    qos: QoSProfile


STATE = Topic("state", JointState, QOS_STREAM)
CONTROL = Topic("control", JointState, QOS_LATCHED_HISTORY)
EVENTS = Topic("events", DiagnosticArray, QOS_LATCHED_HISTORY)
SYNC = Topic("sim_sync", TimeReference, QOS_LATCHED_LATEST)
CLOCK = Topic("/clock", Clock, QOS_CLOCK)
DIAGNOSTICS = Topic("/diagnostics", DiagnosticArray, QOS_DIAGNOSTICS)
