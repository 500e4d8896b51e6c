"""Topics, QoS profiles and message conversions shared by the lyapet nodes.

Wire types are standard common_interfaces messages only:

========== ===================================== ===========================================
topic      type                                  content
========== ===================================== ===========================================
state      sensor_msgs/JointState                header.stamp = sim time t_k, name = state
                                                 names, position = physical state
control    sensor_msgs/JointState                header.stamp = t_n of the sample that
                                                 fired, name = input names, effort = u_n
events     diagnostic_msgs/DiagnosticArray       one status per event (index, t_n, V, W, ...)
sim_sync   sensor_msgs/TimeReference             lockstep plumbing (not traffic): sample
                                                 t_k processed, time_ref = last t_n
/clock     rosgraph_msgs/Clock                   sim time, published by plant_sim
========== ===================================== ===========================================

Topic names are relative, so ``--ros-args -r __ns:=/car1`` or ``-r control:=/u``
move them.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from sensor_msgs.msg import JointState, TimeReference

__all__ = [
    "TOPIC_STATE", "TOPIC_CONTROL", "TOPIC_EVENTS", "TOPIC_SYNC",
    "QOS_STATE", "QOS_STATE_METER", "QOS_CONTROL_PUB", "QOS_CONTROL_SUB_PLANT",
    "QOS_CONTROL_SUB_METER", "QOS_EVENTS", "QOS_SYNC", "QOS_SYNC_PUB", "QOS_SYNC_METER",
    "BadMessage", "to_ns", "ns_to_time", "time_to_ns",
    "state_msg", "control_msg", "decode_joint_state", "sync_msg",
    "diagnostic", "diagnostic_values", "health",
]

TOPIC_STATE = "state"
TOPIC_CONTROL = "control"
TOPIC_EVENTS = "events"
TOPIC_SYNC = "sim_sync"



def reliable(depth: int, latched: bool) -> QoSProfile:
    """Reliable keep-last QoS; ``latched`` = transient local (late joiners get the history)."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


QOS_STATE = reliable(100, latched=False)
# The traffic meter may fall behind the loop (its own process, a busy machine, a recorder):
# a keep-last-100 queue would then overwrite states it has not taken yet. It keeps 10000,
# so it receives every state without ever slowing the loop (keep-all would throttle it).
QOS_STATE_METER = reliable(10000, latched=False)
# Controls are latched: a plant that starts late still gets the last one. The plant keeps
# 10, not 1: a late joiner receives the writer's history in order, and a depth-1 queue
# lets a fresh control overwrite that history before the plant has taken it.
QOS_CONTROL_PUB = reliable(1000, latched=True)
QOS_CONTROL_SUB_PLANT = reliable(10, latched=True)
QOS_CONTROL_SUB_METER = QOS_CONTROL_PUB
QOS_EVENTS = reliable(1000, latched=True)
# The acknowledgements are latched (last 10): a plant or traffic meter whose subscription
# matched a moment late (discovery across processes) still gets them; a plant ignores
# acknowledgements of samples other than its current one.
QOS_SYNC_PUB = reliable(10, latched=True)
QOS_SYNC = QOS_SYNC_PUB
QOS_SYNC_METER = QOS_SYNC_PUB


class BadMessage(ValueError):
    """A message that must not be used; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, detail: str):
        self.kind = kind
        super().__init__(f"{kind}: {detail}")


def to_ns(t: float) -> int:
    """Sim time in seconds to integer nanoseconds (the resolution of a stamp)."""
    return int(round(t * 1e9))


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def _joint(names: Sequence[str], t_ns: int, field: str, values: np.ndarray) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_to_time(t_ns)
    msg.name = list(names)
    setattr(msg, field, [float(v) for v in values])
    return msg


def state_msg(names: Sequence[str], t_ns: int, p: np.ndarray) -> JointState:
    """The state message of sample time ``t_ns`` (values in ``position``)."""
    return _joint(names, t_ns, "position", p)


def control_msg(names: Sequence[str], t_ns: int, u: np.ndarray) -> JointState:
    """The control message u_n, stamped with the sample time t_n that fired it (``effort``)."""
    return _joint(names, t_ns, "effort", u)


def decode_joint_state(msg: JointState, names: Sequence[str], field: str) -> np.ndarray:
    """Values of ``field`` ('position' or 'effort') in the order of ``names``.

    Raises
    ------
    BadMessage
        ``wrong_names`` (missing/extra/duplicate names), ``wrong_size`` (values and names
        differ in length) or ``non_finite`` (NaN or Inf).
    """
    values = getattr(msg, field)
    got = msg.name
    if len(values) == len(names) and list(got) == list(names):     # the usual case
        arr = np.array(values, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise BadMessage("non_finite", f"{field} {arr.tolist()}")
        return arr
    values, got = list(values), list(got)
    if len(values) != len(got):
        raise BadMessage("wrong_size", f"{len(values)} {field} values for {len(got)} names")
    if sorted(got) != sorted(names) or len(set(got)) != len(got):
        raise BadMessage("wrong_names", f"names {got}, expected {list(names)}")
    index = {n: i for i, n in enumerate(got)}
    arr = np.array([values[index[n]] for n in names], dtype=float)
    if not np.all(np.isfinite(arr)):
        raise BadMessage("non_finite", f"{field} {arr.tolist()}")
    return arr


def sync_msg(sample_ns: int, last_control_ns: int | None, source: str) -> TimeReference:
    """Lockstep acknowledgement: sample ``sample_ns`` processed.

    ``time_ref`` is the stamp of the last control published (equal to the sample's
    stamp when this sample fired an event), or ``sec = -1`` when none was published yet.
    """
    msg = TimeReference()
    msg.header.stamp = ns_to_time(sample_ns)
    msg.time_ref = Time(sec=-1, nanosec=0) if last_control_ns is None else ns_to_time(
        last_control_ns)
    msg.source = source
    return msg


def diagnostic(stamp: Time, name: str, message: str, values: dict,
               level: bytes = DiagnosticStatus.OK,
               hardware_id: str = "") -> DiagnosticArray:
    """A one-status ``DiagnosticArray`` with ``values`` as key/value strings."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    st = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)
    st.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
    arr.status = [st]
    return arr


def health(stamp: Time, node: str, message: str, rejected: dict, counters: dict
           ) -> DiagnosticArray:
    """One WARN status ``<node>: health`` for /diagnostics: ``rejected.<kind>`` counts and
    the node's other counters, published on each incident."""
    values = {f"rejected.{k}": v for k, v in sorted(rejected.items())}
    values.update(counters)
    return diagnostic(stamp, f"{node}: health", message, values, DiagnosticStatus.WARN)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def diagnostic_values(status: DiagnosticStatus) -> dict:
    """Key/values of a status back as a dict of strings."""
    return {kv.key: kv.value for kv in status.values}
