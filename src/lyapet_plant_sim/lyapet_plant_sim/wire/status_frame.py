"""``diagnostic_msgs/DiagnosticArray`` records as CDR bytes, written and read without a
message object (the monitor's event records, one per event, and the meter reading them).

A DiagnosticArray is ``header`` (``stamp.sec`` int32, ``stamp.nanosec`` uint32,
``frame_id`` string) and a sequence of DiagnosticStatus: ``level`` (octet), ``name``,
``message`` and ``hardware_id`` (strings) and a sequence of KeyValue (``key``, ``value``
strings). In XCDR1 little endian (what Fast DDS carries) each primitive is aligned to its
size from the end of the 4-byte encapsulation header; a string is its uint32 length
(counting the terminating NUL), its bytes and the NUL; a sequence is its uint32 length and
its elements. :func:`status_frame` writes one (zeros in the padding, none at the end, as
rclpy hands a message to DDS); :func:`read_status_frame` reads any well-formed one back
and returns None for whatever it cannot vouch for (truncated, a length beyond the data, a
string without its NUL or with one inside, not UTF-8, more trailing bytes than padding),
so that the caller deserialises that with rclpy and refuses it there. The module is
ROS-free.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

__all__ = ["Status", "StatusFrame", "status_frame", "read_status_frame"]

_ENCAPSULATION = b"\x00\x01\x00\x00"      # CDR, little endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_NS = 1_000_000_000
_TRAILING_MAX = 8                          # a writer's padding at the end, at most


class Status(NamedTuple):
    """One DiagnosticStatus read from a frame (``values``: key/value pairs, in order)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: list


class StatusFrame(NamedTuple):
    """A DiagnosticArray read from its bytes."""

    stamp_ns: int
    frame_id: bytes
    status: list


def _string(out: list, at: int, text: bytes) -> int:
    """Append the CDR string ``text`` at payload offset ``at`` (after padding to 4)."""
    pad = -at % 4
    out.append(b"\x00" * pad + _U32.pack(len(text) + 1) + text + b"\x00")
    return at + pad + 4 + len(text) + 1


def status_frame(stamp_ns: int, frame_id: bytes, level: int, name: str, message: str,
                 hardware_id: str, values: list) -> bytes:
    """The CDR bytes of a one-status DiagnosticArray: ``values`` as (key, value) string
    pairs, ``frame_id`` as ASCII bytes (the tag)."""
    sec, nanosec = divmod(stamp_ns, _NS)
    out = [_ENCAPSULATION, _STAMP.pack(sec, nanosec)]
    at = _string(out, 8, frame_id)
    pad = -at % 4
    out.append(b"\x00" * pad + _U32.pack(1) + bytes((level,)))
    at += pad + 5
    for text in (name, message, hardware_id):
        at = _string(out, at, text.encode())
    pad = -at % 4
    out.append(b"\x00" * pad + _U32.pack(len(values)))
    at += pad + 4
    for key, value in values:
        at = _string(out, at, key.encode())
        at = _string(out, at, value.encode())
    return b"".join(out)


class _Reader:
    """A cursor over a frame's payload; every read raises ValueError past the end."""

    def __init__(self, data: bytes):
        self.data, self.at, self.end = data, 4, len(data)

    def _align(self, n: int) -> None:
        self.at += -(self.at - 4) % n

    def u32(self) -> int:
        self._align(4)
        if self.at + 4 > self.end:
            raise ValueError("truncated")
        (v,) = _U32.unpack_from(self.data, self.at)
        self.at += 4
        return v

    def octet(self) -> int:
        if self.at >= self.end:
            raise ValueError("truncated")
        self.at += 1
        return self.data[self.at - 1]

    def raw_string(self) -> bytes:
        n = self.u32()
        if n == 0 or self.at + n > self.end or self.data[self.at + n - 1] != 0:
            raise ValueError("a string without its NUL")
        s = self.data[self.at:self.at + n - 1]
        if b"\x00" in s:
            raise ValueError("a NUL inside a string")
        self.at += n
        return s

    def string(self) -> str:
        return self.raw_string().decode("utf-8")


def read_status_frame(data: bytes, max_items: int = 4096) -> StatusFrame | None:
    """The DiagnosticArray in ``data`` (little-endian CDR), or None when ``data`` is not
    exactly one (see the module docstring); at most ``max_items`` statuses and key/values
    in all (a length field cannot make the reader loop on what is not there)."""
    if len(data) < 4 + 16 or data[:2] != _ENCAPSULATION[:2]:
        return None
    r = _Reader(data)
    try:
        sec, nanosec = _STAMP.unpack_from(data, 4)
        r.at = 12
        frame_id = r.raw_string()
        statuses, items = [], 0
        for _ in range(r.u32()):
            items += 1
            if items > max_items:
                return None
            level = r.octet()
            name, message, hardware_id = r.string(), r.string(), r.string()
            values = []
            for _ in range(r.u32()):
                items += 1
                if items > max_items:
                    return None
                values.append((r.string(), r.string()))
            statuses.append(Status(level, name, message, hardware_id, values))
    except (ValueError, UnicodeDecodeError):
        return None
    if r.end - r.at > _TRAILING_MAX:
        return None
    return StatusFrame(sec * _NS + nanosec, frame_id, statuses)
