"""Messages to and from numpy: stamps as integer nanoseconds, JointState as named vectors.

Decoding never lets a bad message through: :func:`decode_joint_state` raises
:class:`BadMessage` with the counter (``kind``) the rejection goes to.
"""
from __future__ import annotations

import array
import math
import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState, TimeReference

__all__ = ["BadMessage", "decode_raw", "ns_to_time", "time_to_ns", "doubles", "state_msg",
           "control_msg", "decode_joint_state", "finite", "finite_floats", "sync_msg",
           "header_stamp_ns", "JointStateLayout", "NO_CONTROL", "NO_CONTROL_NS"]


_SMALL = 16          # arrays up to this size are checked as Python floats (faster)


class BadMessage(ValueError):
    """A message that must not be used; ``kind`` is the counter it goes to."""

    def __init__(self, kind: str, detail: str):
        self.kind, self.detail = kind, detail
        super().__init__(f"{kind}: {detail}")

    def __reduce__(self):
        return type(self), (self.kind, self.detail)


def decode_raw(data: bytes, msg_type: type, max_bytes: int):
    """The message of type ``msg_type`` serialised in ``data``, deserialised only when it
    is at most ``max_bytes`` long.

    Raises
    ------
    BadMessage
        ``oversized`` (longer than ``max_bytes``: nothing was allocated for it) or
        ``malformed`` (not the CDR of a ``msg_type``).
    """
    if len(data) > max_bytes:
        raise BadMessage("oversized", f"{len(data)} bytes, more than the {max_bytes} a "
                         f"{msg_type.__name__} of lyapet's carries")
    try:
        return deserialize_message(data, msg_type)
    except Exception as e:                    # a raw writer's bytes, not this type's CDR
        raise BadMessage("malformed", f"not a {msg_type.__name__} ({e})") from None


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


#: ``time_ref`` of an acknowledgement sent before any control was published
NO_CONTROL = Time(sec=-1, nanosec=0)
NO_CONTROL_NS = -1_000_000_000           # the same in nanoseconds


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
    return finite(arr, field)


def finite_floats(values: list, field: str) -> list:
    """``values`` (a list of floats) when every one is finite.

    Raises
    ------
    BadMessage
        ``non_finite`` (NaN or Inf in ``field``).
    """
    if not all(map(math.isfinite, values)):
        raise BadMessage("non_finite", f"{field} {values}")
    return values


def finite(arr: np.ndarray, field: str) -> np.ndarray:
    """``arr`` when every value is finite.

    Raises
    ------
    BadMessage
        ``non_finite`` (NaN or Inf in ``field``).
    """
    ok = (all(map(math.isfinite, arr.tolist())) if arr.size <= _SMALL    # a sample's few
          else bool(np.isfinite(arr).all()))                              # values: floats
    if not ok:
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
    arrays -- what ``plant_sim`` publishes -- so that a stream of them is read (and
    written) without a message object.

    The layout is computed from the CDR rules (XCDR1, little endian: each primitive
    aligned to its size, counted from the end of the 4-byte encapsulation header), not
    copied from a serialised template: the alignment padding is whatever the writer left
    (Fast CDR leaves it uninitialised), so :meth:`values` compares only the bytes that
    mean something, and :meth:`frame` writes zeros there. ``frame_id_length`` is the
    length of the frame id the frames carry (the signature tag when messages are signed;
    0 for none): its characters may differ from frame to frame, as the stamp and the
    values do. :meth:`values` returns the ``field`` values of a frame, or None when the
    frame is laid out otherwise (other names, another frame id length, other arrays): the
    caller then deserialises it. :meth:`frame_id` reads the frame id of a frame
    :meth:`values` took.
    """

    def __init__(self, names: Sequence[str], field: str = "position", frame_id_length: int = 0):
        self.n = n = len(names)
        tpl = bytearray(_CDR_LE + b"\x00\x00")
        fixed: list[tuple[int, int]] = []            # byte ranges that must match

        def put(data: bytes, align: int, meaningful: bool = True) -> int:
            tpl.extend(b"\x00" * (-(len(tpl) - 4) % align))
            at = len(tpl)
            tpl.extend(data)
            if meaningful:
                fixed.append((at, len(tpl)))
            return at

        put(b"\x00" * 8, 4, meaningful=False)                        # stamp sec, nanosec
        put(struct.pack("<I", frame_id_length + 1), 4)
        self._frame = (len(tpl), len(tpl) + frame_id_length)
        put(b"#" * frame_id_length, 1, meaningful=False)
        put(b"\x00", 1)                                               # its terminator
        put(struct.pack("<I", n), 4)
        for name in names:
            s = name.encode("utf-8")
            put(struct.pack("<I", len(s) + 1) + s + b"\x00", 4)
        for array_name in ("position", "velocity", "effort"):
            put(struct.pack("<I", n if array_name == field else 0), 4)
            if array_name == field and n:
                self.offset = put(b"\x00" * 8 * n, 8, meaningful=False)
        if not n:
            self.offset = len(tpl)
        self.end = len(tpl)
        #: a frame may carry up to 8 bytes of trailing padding (serialize_message does)
        self.size = self.end + 8
        self._tpl = bytes(tpl)
        merged: list[list[int]] = []
        for a, b in fixed:
            if merged and merged[-1][1] == a:
                merged[-1][1] = b
            else:
                merged.append([a, b])
        self._checks = [(a, b, self._tpl[a:b]) for a, b in merged]
        fa, fb = self._frame
        self._before_stamp = self._tpl[:4]
        self._between = self._tpl[12:fa]                # the frame id's length
        self._after_frame = self._tpl[fb:self.offset]
        self._after_values = self._tpl[self.offset + 8 * n:]
        self._floats = struct.Struct(f"<{n}d")

    def laid_out(self, data: bytes) -> bool:
        """Whether ``data`` is a frame of this layout (see :meth:`values`)."""
        if not self.end <= len(data) <= self.size or data[:2] != _CDR_LE:
            return False
        for a, b, want in self._checks:
            if data[a:b] != want:
                return False
        return True

    def values(self, data: bytes) -> np.ndarray | None:
        """The values of one frame, or None when its layout differs."""
        if not self.laid_out(data):
            return None
        return np.frombuffer(data, dtype="<f8", count=self.n, offset=self.offset).copy()

    def floats(self, data: bytes) -> list | None:
        """:meth:`values` as a list of floats (the monitor's per-sample path)."""
        if not self.laid_out(data):
            return None
        return list(self._floats.unpack_from(data, self.offset))

    def pack(self, values) -> bytes:
        """The field's values (floats) as the little-endian float64 bytes a frame carries."""
        return self._floats.pack(*values)

    def frame(self, stamp_ns: int, frame_id: str | bytes, values: bytes) -> bytes:
        """The frame of a message of this layout, as DDS delivers it (no trailing padding,
        zeros in the alignment padding): ``stamp_ns`` (>= 0), ``frame_id`` (ASCII text, or
        the bytes themselves, of the layout's length) and the field's values as
        little-endian float64 bytes. What ``plant_sim`` publishes, serialised without
        building a message."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        fid = frame_id if isinstance(frame_id, bytes) else frame_id.encode("ascii")
        return b"".join((self._before_stamp, _STAMP.pack(sec, nanosec), self._between, fid,
                         self._after_frame, values, self._after_values))

    def frame_id(self, data: bytes) -> bytes:
        """The frame id of a frame laid out as the template (see :meth:`values`), as the
        bytes on the wire (a tag is parsed as ASCII bytes: nothing is decoded here)."""
        a, b = self._frame
        return data[a:b]
