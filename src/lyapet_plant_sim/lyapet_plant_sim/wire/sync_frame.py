"""The lockstep acknowledgement (``sim_sync``, a sensor_msgs/TimeReference) as CDR bytes.

A TimeReference is ``header.stamp`` (int32 sec, uint32 nanosec), ``header.frame_id``
(string), ``time_ref`` (int32, uint32) and ``source`` (string). In XCDR1 little endian
(what Fast DDS carries) each primitive is aligned to its size from the end of the 4-byte
encapsulation header, and a string is its uint32 length (counting the terminating NUL),
its bytes and the NUL. :class:`SyncFrame` writes one such frame per sample without a
message object (the monitor's side); :func:`read_sync` reads any well-formed one back
(the plant's side), and returns None for whatever it cannot vouch for, so that the caller
deserialises that with rclpy and refuses it there as before.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

from lyapet_plant_sim.wire.auth import canonical

__all__ = ["SyncFrame", "SyncFields", "read_sync", "sync_body"]

_CDR_LE = b"\x00\x01\x00\x00"
_HEAD = struct.Struct("<iII")          # a Time (sec, nanosec) and the next string's length
_Q = struct.Struct("<q")
_NS = 1_000_000_000
#: Fast CDR pads a frame to a multiple of 4 bytes; more than this is not a writer's padding
_TRAILING_MAX = 8


def _pad4(n: int) -> int:
    """Bytes of padding after ``n`` bytes of payload to the next 4-byte boundary."""
    return -n % 4


_MIDS: dict[str, bytes] = {}          # the sources' part of the body, for the few in use
_MIDS_MAX = 16                        # (sources from the wire are attacker-chosen: bounded)


def sync_body(stamp_ns: int, source: str, time_ref_ns: int) -> bytes:
    """The canonical bytes a sync's tag covers:
    ``canonical(stamp_ns, (source,), (), (time_ref_ns,))``, as for the message itself
    (the source's part encoded once)."""
    mid = _MIDS.get(source)
    if mid is None:
        mid = canonical(0, (source,), (), (0,))[_Q.size:-_Q.size]
        if len(_MIDS) < _MIDS_MAX:
            _MIDS[source] = mid
    return b"".join((_Q.pack(stamp_ns), mid, _Q.pack(time_ref_ns)))


class SyncFields(NamedTuple):
    """The fields of one acknowledgement read from its bytes."""

    stamp_ns: int
    frame_id: bytes
    time_ref_ns: int
    source: str


class SyncFrame:
    """The acknowledgements of one writer: a fixed ``source`` and a frame id of a fixed
    length (the tag's, or 0 unsigned).

    Parameters
    ----------
    source : str
        The ``source`` field (the monitor's node name).
    frame_id_length : int
        Characters of every frame id (``TAG_LENGTH`` when signed, 0 when not).
    """

    def __init__(self, source: str, frame_id_length: int):
        self.source, self.frame_id_length = source, frame_id_length
        src = source.encode("utf-8")
        after_frame = 12 + frame_id_length + 1                  # payload bytes so far
        self._length = _HEAD.pack(0, 0, frame_id_length + 1)[8:]
        self._gap = b"\x00" + b"\x00" * _pad4(after_frame)     # NUL, then the padding
        self._source = struct.pack("<I", len(src) + 1) + src + b"\x00"  # no end padding

    def body(self, stamp_ns: int, time_ref_ns: int) -> bytes:
        """:func:`sync_body` of this writer's frame."""
        return sync_body(stamp_ns, self.source, time_ref_ns)

    def frame(self, stamp_ns: int, frame_id: str | bytes, time_ref_ns: int) -> bytes:
        """The CDR bytes of the TimeReference (zeros in the padding, none at the end, as
        rclpy's publisher hands them to DDS)."""
        fid = frame_id if isinstance(frame_id, bytes) else frame_id.encode("ascii")
        if len(fid) != self.frame_id_length:
            raise ValueError(f"a frame id of {len(fid)} bytes, not {self.frame_id_length}")
        sec, nanosec = divmod(stamp_ns, _NS)
        rsec, rnanosec = divmod(time_ref_ns, _NS)
        return b"".join((_CDR_LE, _HEAD.pack(sec, nanosec, self.frame_id_length + 1), fid,
                         self._gap, _HEAD.pack(rsec, rnanosec, 0)[:8], self._source))


def read_sync(data: bytes) -> SyncFields | None:
    """The fields of a TimeReference in little-endian CDR, or None when ``data`` is not
    exactly one (truncated, a length beyond the data, a string without its NUL or with
    one inside, a source that is not UTF-8, more trailing bytes than padding)."""
    end = len(data)
    if end < 4 + 12 or data[:2] != _CDR_LE[:2]:
        return None
    sec, nanosec, flen = _HEAD.unpack_from(data, 4)
    a = 16 + flen                                     # just past the frame id's NUL
    if flen == 0 or a > end or data[a - 1] != 0:
        return None
    b = a + _pad4(a - 4)
    if b + 12 > end:
        return None
    rsec, rnanosec, slen = _HEAD.unpack_from(data, b)
    c = b + 12 + slen
    if slen == 0 or c > end or data[c - 1] != 0 or end - c > _TRAILING_MAX:
        return None
    frame_id, source = data[16:a - 1], data[b + 12:c - 1]
    if b"\x00" in frame_id or b"\x00" in source:
        return None
    try:
        text = source.decode("utf-8")
    except UnicodeDecodeError:
        return None
    return SyncFields(sec * _NS + nanosec, frame_id, rsec * _NS + rnanosec, text)
