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
sim_peers  sensor_msgs/TimeReference        how the nodes of a run find each other (not
                                            traffic; signed runs only): ``source`` =
                                            ``ready``, ``probe``, ``alive`` or
                                            ``conflict: ...`` (:mod:`.peers`)
/clock     rosgraph_msgs/Clock              sim time, published by plant_sim
/diagnostics diagnostic_msgs/DiagnosticArray health records (WARN/ERROR) and node stats
========== ================================ ===================================================

Names are relative (``--ros-args -r __ns:=/car1`` and ``-r control:=/u`` move them), except
``/clock`` and ``/diagnostics``, which are global by ROS convention.

QoS profiles are named by the role of the endpoint, not by the node that uses them.
Endpoints are made with :func:`publisher` and :func:`subscription`, which install no QoS
event handlers: rclpy's default ones (incompatible QoS, incompatible type) are two
waitables per endpoint that every wait of a Python executor gathers, checks and adds again;
lyapet's loop has no use for them (``ros2 topic info -v`` shows every endpoint's QoS).
"""
from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.wire.callbacks import guarded

__all__ = ["Topic", "reliable", "QOS_STREAM", "QOS_STREAM_LIVE", "QOS_STREAM_BEST_EFFORT",
           "QOS_LATCHED_HISTORY", "QOS_LATCHED_LATEST", "QOS_LATCHED_ALL", "QOS_DIAGNOSTICS",
           "QOS_CLOCK", "QOS_PEERS", "STATE", "STATE_TRUE", "CONTROL", "EVENTS", "SYNC",
           "PEERS", "CLOCK", "DIAGNOSTICS",
           "publisher", "subscription"]


def reliable(depth: int | None, latched: bool) -> QoSProfile:
    """Reliable QoS, keep-last ``depth`` (keep-all for None); ``latched`` = transient local
    (late joiners get the history)."""
    return QoSProfile(depth=depth or 1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_ALL if depth is None else
                      HistoryPolicy.KEEP_LAST)


#: a sample stream's writer, and its readers that must lose nothing (the traffic meter, a
#: recorder) though they may fall behind or match late: a reliable writer repairs a reader
#: only from its own history, so the history is deep (a reader across processes may match
#: the writer a few hundred samples after the writer matched it); keep-all would throttle
#: the writer on a stalled reader
QOS_STREAM = reliable(10000, latched=False)
#: readers inside the loop, which take each sample as it comes (the monitor, a relay):
#: keep-all, because a reliable reader that drops a sample from a full keep-last queue
#: (a burst of another writer's samples) waits for that sample before it hands on any
#: later one of the same writer, and inside one process nothing repairs it: the loop
#: would stall for good
QOS_STREAM_LIVE = reliable(None, latched=False)
#: the monitor's state reader with ``wire: lean`` (``state_best_effort``): nothing
#: acknowledged, a lost sample is not repaired (it is a sample not checked, counted);
#: keep-all, so that no sample that did arrive is dropped from the queue
QOS_STREAM_BEST_EFFORT = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                                    durability=DurabilityPolicy.VOLATILE,
                                    history=HistoryPolicy.KEEP_ALL)
#: latched records (controls, events): their writers, and readers that need every record
#: ever written, also when they join late
QOS_LATCHED_HISTORY = reliable(1000, latched=True)
#: the lockstep acknowledgements' writer: a late joiner gets the latest few, in order
QOS_LATCHED_LATEST = reliable(10, latched=True)
#: readers of latched records that must not lose one to a flood of forged messages (the
#: plant's control and acknowledgement readers, the meter's control and event readers):
#: keep-all, so that a burst from another writer cannot push a genuine record out of the
#: queue before it is taken and checked (keep-last would, whatever its depth)
QOS_LATCHED_ALL = reliable(None, latched=True)
#: the run's peers channel: every node of the run writes and reads it; reliable and
#: volatile (a record of the past is no news), readers keep-all so that a flood of forged
#: messages cannot push a genuine one out of the queue
QOS_PEERS = reliable(None, latched=False)
#: ``/diagnostics``, as rclpy's default publisher profile (reliable, volatile, depth 10)
QOS_DIAGNOSTICS = reliable(10, latched=False)
#: ``/clock``: reliable for readers that want it; the ``use_sim_time`` subscriptions rclpy
#: makes are best effort, depth 1, which a reliable writer serves too
QOS_CLOCK = reliable(10, latched=False)


@dataclass(frozen=True)
class Topic:
    """A topic of the wire contract: its name, message type, writer QoS, and the largest
    serialised message a lyapet reader takes from it (``max_bytes``: anything larger is
    refused as ``oversized`` before it is deserialised, so that a writer on the domain
    cannot make a reader allocate what it likes)."""

    name: str
    type: type
    qos: QoSProfile
    max_bytes: int
    #: a stream whose writer sends again what went unanswered (states, acknowledgements):
    #: a new writer session is followed once the one before fell silent (a restart),
    #: and held until then (:data:`~lyapet_plant_sim.wire.auth.HANDOVER_S`)
    handover: bool = False


#: a JointState of up to 64 named values carries fewer bytes than this (with its tag)
_JOINT_BYTES = 8192
STATE = Topic("state", JointState, QOS_STREAM, _JOINT_BYTES, handover=True)
#: the plant's true state under measurement noise (lyapet's own): instrumentation for the
#: traffic meter's verdicts, which the monitor never reads
STATE_TRUE = Topic("state_true", JointState, QOS_STREAM, _JOINT_BYTES)
CONTROL = Topic("control", JointState, QOS_LATCHED_HISTORY, _JOINT_BYTES)
EVENTS = Topic("events", DiagnosticArray, QOS_LATCHED_HISTORY, 16384)
SYNC = Topic("sim_sync", TimeReference, QOS_LATCHED_LATEST, 1024, handover=True)
PEERS = Topic("sim_peers", TimeReference, QOS_PEERS, 1024)
CLOCK = Topic("/clock", Clock, QOS_CLOCK, 64)
#: other nodes' diagnostics share the topic; lyapet reads only its run records
DIAGNOSTICS = Topic("/diagnostics", DiagnosticArray, QOS_DIAGNOSTICS, 65536)


def publisher(node: Node, topic: Topic, qos: QoSProfile | None = None,
              name: str | None = None) -> Publisher:
    """A publisher on ``topic`` (its writer QoS unless ``qos``; ``name`` renames the topic,
    e.g. a relay's output), without QoS event handlers."""
    return node.create_publisher(topic.type, name or topic.name, qos or topic.qos,
                                 event_callbacks=PublisherEventCallbacks(
                                     use_default_callbacks=False))


def subscription(node: Node, topic: Topic, callback, qos: QoSProfile | None = None,
                 raw: bool = False, name: str | None = None) -> Subscription:
    """A subscription to ``topic`` with the reader QoS ``qos`` (default: the writer's),
    without QoS event handlers, its callback :func:`~.callbacks.guarded`; ``raw``
    delivers the serialised bytes, ``name`` renames."""
    topic_name = name or topic.name
    callback = guarded(node, f"{topic_name} callback", callback)
    return node.create_subscription(topic.type, topic_name, callback, qos or topic.qos,
                                    raw=raw, event_callbacks=SubscriptionEventCallbacks(
                                        use_default_callbacks=False))
