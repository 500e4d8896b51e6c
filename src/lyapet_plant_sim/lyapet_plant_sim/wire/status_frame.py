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
_Q = struct.Struct("<q")                  # the canonical bytes' lengths and ints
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
    """A DiagnosticArray read from its bytes; ``body`` is its canonical bytes
    (:func:`~lyapet_plant_sim.wire.signing.status_body` of its statuses, made from the
    strings as they came)."""

    stamp_ns: int
    frame_id: bytes
    status: list
    body: bytes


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


def _raw_string(data: bytes, at: int, end: int) -> tuple[bytes, int]:
    """The CDR string at payload offset ``at`` (aligned to 4 first) and the offset after
    it; ValueError past ``end``, without its NUL or with one inside."""
    at += -(at - 4) % 4
    if at + 4 > end:
        raise ValueError("truncated")
    (n,) = _U32.unpack_from(data, at)
    stop = at + 3 + n                      # the NUL's offset
    if n == 0 or stop >= end or data[stop] != 0:
        raise ValueError("a string without its NUL")
    s = data[at + 4:stop]
    if b"\x00" in s:
        raise ValueError("a NUL inside a string")
    return s, stop + 1


def _count(data: bytes, at: int, end: int) -> tuple[int, int]:
    """The uint32 at ``at`` (aligned to 4 first) and the offset after it."""
    at += -(at - 4) % 4
    if at + 4 > end:
        raise ValueError("truncated")
    return _U32.unpack_from(data, at)[0], at + 4


def read_status_frame(data: bytes, max_items: int = 4096) -> StatusFrame | None:
    """The DiagnosticArray in ``data`` (little-endian CDR), or None when ``data`` is not
    exactly one (see the module docstring); at most ``max_items`` statuses and key/values
    in all (a length field cannot make the reader loop on what is not there)."""
    end = len(data)
    if end < 4 + 16 or data[:2] != _ENCAPSULATION[:2]:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    stamp_ns = sec * _NS + nanosec
    body, ints = [_Q.pack(stamp_ns)], []             # the canonical bytes, as they come
    try:
        frame_id, at = _raw_string(data, 12, end)
        n_status, at = _count(data, at, end)
        ints.append(n_status)
        statuses, items = [], 0
        for _ in range(n_status):
            items += 1
            if items > max_items or at >= end:
                return None
            level, at = data[at], at + 1
            texts = []
            for _ in range(3):                       # name, message, hardware_id
                raw, at = _raw_string(data, at, end)
                texts.append(raw)
                body += (b"s", _Q.pack(len(raw)), raw)
            n_values, at = _count(data, at, end)
            ints += (level, n_values)
            values = []
            for _ in range(n_values):
                items += 1
                if items > max_items:
                    return None
                key, at = _raw_string(data, at, end)
                value, at = _raw_string(data, at, end)
                body += (b"s", _Q.pack(len(key)), key, b"s", _Q.pack(len(value)), value)
                values.append((key.decode(), value.decode()))
            name, message, hardware_id = (t.decode() for t in texts)
            statuses.append(Status(level, name, message, hardware_id, values))
    except (ValueError, UnicodeDecodeError):
        return None
    if end - at > _TRAILING_MAX:
        return None
    for i in ints:
        body += (b"i", _Q.pack(i))
    return StatusFrame(stamp_ns, frame_id, statuses, b"".join(body))
