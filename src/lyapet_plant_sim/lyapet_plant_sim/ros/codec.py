"""Messages to and from numpy: stamps as integer nanoseconds, JointState as named vectors.

Decoding never lets a bad message through: :func:`decode_joint_state` raises
:class:`BadMessage` with the counter (``kind``) the rejection goes to.
"""
from __future__ import annotations

import array
import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState, TimeReference

__all__ = ["BadMessage", "ns_to_time", "time_to_ns", "doubles", "state_msg", "control_msg",
           "decode_joint_state", "sync_msg", "header_stamp_ns", "JointStateLayout", "NO_CONTROL"]


class BadMessage(ValueError):
    """A message that must not be used; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, detail: str):
        self.kind = kind
        super().__init__(f"{kind}: {detail}")


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


#: ``time_ref`` of an acknowledgement sent before any control was published
NO_CONTROL = Time(sec=-1, nanosec=0)


def doubles(values: np.ndarray) -> array.array:
    """A float64 sequence field's value from an array: one copy, no per-element checks
    (the generated setters check each element of a list, not an ``array('d')``)."""
    return array.array("d", np.ascontiguousarray(values, dtype=float).tobytes())


def _joint(names: Sequence[str], t_ns: int, field: str, values: np.ndarray) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_to_time(t_ns)
    msg.name = list(names)
    setattr(msg, field, doubles(values))
    return msg


def state_msg(names: Sequence[str], t_ns: int, p: np.ndarray) -> JointState:
    """The state message of sample time ``t_ns`` (values in ``position``)."""
    return _joint(names, t_ns, "position", p)


def control_msg(names: Sequence[str], t_ns: int, u: np.ndarray) -> JointState:
    """The control message u_n, stamped with the sample time t_n that fired it (``effort``)."""
    return _joint(names, t_ns, "effort", u)


def decode_joint_state(msg: JointState, names: list[str], field: str) -> np.ndarray:
    """Values of ``field`` ('position' or 'effort') in the order of ``names`` (a list, as
    the message's ``name`` field is).

    Raises
    ------
    BadMessage
        ``wrong_names`` (missing/extra/duplicate names), ``wrong_size`` (values and names
        differ in length) or ``non_finite`` (NaN or Inf).
    """
    values = getattr(msg, field)
    got = msg.name
    if len(values) == len(names) and got == names:                 # the usual case
        arr = np.array(values, dtype=float)
    else:
        values, got = list(values), list(got)
        if len(values) != len(got):
            raise BadMessage("wrong_size", f"{len(values)} {field} values for {len(got)} "
                             f"names")
        if sorted(got) != sorted(names) or len(set(got)) != len(got):
            raise BadMessage("wrong_names", f"names {got}, expected {list(names)}")
        index = {n: i for i, n in enumerate(got)}
        arr = np.array([values[index[n]] for n in names], dtype=float)
    if not np.isfinite(arr).all():
        raise BadMessage("non_finite", f"{field} {arr.tolist()}")
    return arr


def sync_msg(sample_ns: int, last_control_ns: int | None, source: str) -> TimeReference:
    """Lockstep acknowledgement: sample ``sample_ns`` processed.

    ``time_ref`` is the stamp of the last control published (equal to the sample's
    stamp when this sample fired an event), or :data:`NO_CONTROL` when none was yet.
    """
    msg = TimeReference()
    msg.header.stamp = ns_to_time(sample_ns)
    msg.time_ref = NO_CONTROL if last_control_ns is None else ns_to_time(last_control_ns)
    msg.source = source
    return msg


_CDR_LE = b"\x00\x01"
_STAMP = struct.Struct("<iI")


def header_stamp_ns(data: bytes) -> int | None:
    """The ``header.stamp`` of a serialised message that starts with a std_msgs/Header,
    read without deserialising it (None when it is not little-endian CDR).

    CDR puts the 4-byte encapsulation (``00 01 00 00``: CDR, little endian) first, then
    the fields in order: ``stamp.sec`` (int32) and ``stamp.nanosec`` (uint32) at offset 4.
    """
    if len(data) < 12 or data[:2] != _CDR_LE:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


class JointStateLayout:
    """Where the values sit in the CDR bytes of a JointState with given names and no other
    arrays -- what ``plant_sim`` publishes -- so that a stream of them is read without
    deserialising each message.

    ``frame_id_length`` is the length of the frame id the frames carry (the signature tag
    when messages are signed; 0 for none): its characters may differ from frame to frame,
    everything else but the stamp and the values must be the template's bytes.
    :meth:`values` returns the ``field`` values of a frame, or None when the frame is laid
    out otherwise (other names, another frame id length, other arrays): the caller then
    deserialises it. :meth:`frame_id` reads the frame id of a frame :meth:`values` took.
    """

    _SENTINEL = 1.2345678901234567e-300

    def __init__(self, names: Sequence[str], field: str = "position", frame_id_length: int = 0):
        n = len(names)
        msg = JointState(name=list(names))
        msg.header.frame_id = "#" * frame_id_length
        setattr(msg, field, doubles(np.full(n, self._SENTINEL)))
        data = serialize_message(msg)
        mark = struct.pack("<d", self._SENTINEL)
        self.n, self.size = n, len(data)
        self.offset = data.index(mark)
        # bytes 4..12: the stamp; 12..16: the frame id's length, then its characters
        self._frame = (16, 16 + frame_id_length)
        self._head = data[12:16] + data[self._frame[1]:self.offset]
        self._tail_at = self.offset + 8 * n
        self._tail = data[self._tail_at:]
        self._prefix = data[:4]

    def values(self, data: bytes) -> np.ndarray | None:
        """The values of one frame, or None when its layout differs."""
        a, b = self._frame
        if (len(data) != self.size or data[:4] != self._prefix
                or data[12:16] + data[b:self.offset] != self._head
                or data[self._tail_at:] != self._tail):
            return None
        return np.frombuffer(data, dtype="<f8", count=self.n, offset=self.offset).copy()

    def frame_id(self, data: bytes) -> str:
        """The frame id of a frame laid out as the template (see :meth:`values`)."""
        a, b = self._frame
        return data[a:b].decode("utf-8", "replace")
