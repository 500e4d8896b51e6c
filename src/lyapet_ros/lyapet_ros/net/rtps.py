"""What DDS put on the wire: RTPS decoded from a packet capture, tallied per ROS topic.

ROS-free and dependency-free (``struct`` only): :func:`read_pcap` reads the classic pcap
files the capture writes, :func:`parse_rtps` splits one UDP payload into its RTPS
submessages (OMG DDSI-RTPS 2.x, section 9.4), and :func:`tally` books them:

* DATA / DATA_FRAG by writer GUID, mapped to a topic through the discovery data itself
  (the SEDP publication and subscription announcements in the same capture carry every
  endpoint's GUID and topic name); ROS topics ``rt/x`` are booked as ``/x``, services
  (``rq/`` ``rr/``) together under ``services``;
* a sample's first transmission to a destination (``data_samples`` counts each writer's
  sequence numbers once, ``transmissions`` once per destination) and its **repairs**: the
  same sequence number sent again to the same destination (a reliable writer answering a
  negative acknowledgement, or a heartbeat-driven resend);
* HEARTBEAT, ACKNACK (and how many of them asked for a repair), GAP;
* the discovery traffic itself (SPDP, SEDP, the participant-message writer): the overhead.

A packet's on-wire bytes (Ethernet frame) go to the topic of its submessages, split evenly
when one datagram carries several topics.
"""
from __future__ import annotations

import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Packet", "Submessage", "read_pcap", "parse_rtps", "tally", "DATA", "DATA_FRAG",
           "HEARTBEAT", "ACKNACK", "GAP", "INFO_DST", "INFO_SRC", "SEDP_PUB", "SEDP_SUB"]

PAD, ACKNACK, HEARTBEAT, GAP, INFO_TS = 0x01, 0x06, 0x07, 0x08, 0x09
INFO_SRC, INFO_DST, NACK_FRAG, HEARTBEAT_FRAG = 0x0C, 0x0E, 0x12, 0x13
DATA, DATA_FRAG = 0x15, 0x16
#: builtin writers whose traffic is discovery (the SEDP ones also name every endpoint)
SPDP, SEDP_PUB, SEDP_SUB, PARTICIPANT_MSG = 0x000100C2, 0x000003C2, 0x000004C2, 0x000200C2
_PID_SENTINEL, _PID_TOPIC_NAME, _PID_ENDPOINT_GUID = 0x0001, 0x0005, 0x005A
_LINKTYPE_ETHERNET, _LINKTYPE_RAW, _LINKTYPE_LINUX_SLL = 1, 101, 113


@dataclass(frozen=True)
class Packet:
    """One captured UDP datagram: capture time [s] (of its last fragment), addresses, ports,
    on-wire length (every frame, headers included)."""

    t: float
    src: str
    dst: str
    sport: int
    dport: int
    wire_len: int
    payload: bytes
    frames: int = 1                   # Ethernet frames (IP fragments) it took


@dataclass(frozen=True)
class Submessage:
    """One RTPS submessage, with the GUID prefixes in force (RTPS header, INFO_SRC /
    INFO_DST) and, by kind, the fields lyapet books."""

    kind: int
    src_prefix: bytes
    dst_prefix: bytes | None
    reader_id: int = 0
    writer_id: int = 0
    seq: int = 0                      # DATA / DATA_FRAG writerSN; HEARTBEAT lastSN
    nacked: int = 0                   # ACKNACK: sequence numbers asked for again
    payload: bytes = b""              # DATA: the serialized payload (SEDP parsing)


def read_pcap(path: str | Path) -> Iterator[Packet]:
    """The UDP/IPv4 datagrams of a classic pcap file (Ethernet, raw IP or Linux cooked),
    IP fragments reassembled (a datagram's ``frames`` and ``wire_len`` count them all).

    Raises
    ------
    ValueError
        If the file is not a pcap capture.
    """
    data = Path(path).read_bytes()
    if len(data) < 24:
        raise ValueError(f"{path}: not a pcap file (too short)")
    magic = data[:4]
    if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1"):
        end = "<"
    elif magic in (b"\xa1\xb2\xc3\xd4", b"\xa1\xb2\x3c\x4d"):
        end = ">"
    else:
        raise ValueError(f"{path}: not a classic pcap file (magic {magic.hex()})")
    frac = 1e-9 if magic in (b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d") else 1e-6
    linktype = struct.unpack_from(end + "I", data, 20)[0]
    partial: dict[tuple, _Fragments] = {}
    off = 24
    while off + 16 <= len(data):
        sec, sub, incl, orig = struct.unpack_from(end + "IIII", data, off)
        frame = data[off + 16:off + 16 + incl]
        off += 16 + incl
        ip = _ip_offset(frame, linktype)
        if ip is None or len(frame) < ip + 20 or frame[ip] >> 4 != 4 or frame[ip + 9] != 17:
            continue                                   # not UDP over IPv4
        ihl = (frame[ip] & 0x0F) * 4
        total, ident, frag = struct.unpack_from(">HHH", frame, ip + 2)
        src = ".".join(str(b) for b in frame[ip + 12:ip + 16])
        dst = ".".join(str(b) for b in frame[ip + 16:ip + 20])
        body = frame[ip + ihl:ip + total]
        t = sec + sub * frac
        if frag & 0x3FFF:                              # a fragment: more (0x2000) or offset
            key = (src, dst, ident)
            f = partial.setdefault(key, _Fragments(t))
            f.add((frag & 0x1FFF) * 8, body, not frag & 0x2000, orig)
            if not f.complete():
                continue
            del partial[key]
            body, orig, frames, t = f.datagram(), f.wire_len, f.frames, f.t
        else:
            frames = 1
        if len(body) >= 8:
            sport, dport, ulen = struct.unpack_from(">HHH", body, 0)
            yield Packet(t, src, dst, sport, dport, orig, bytes(body[8:ulen]), frames)


def _ip_offset(frame: bytes, linktype: int) -> int | None:
    """Where the IPv4 header starts in a frame (None: not IPv4)."""
    if linktype == _LINKTYPE_ETHERNET:
        ip = 18 if frame[12:14] == b"\x81\x00" else 14    # one VLAN tag
        return ip if frame[ip - 2:ip] == b"\x08\x00" else None
    if linktype == _LINKTYPE_LINUX_SLL:
        return 16 if frame[14:16] == b"\x08\x00" else None
    if linktype == _LINKTYPE_RAW:
        return 0
    raise ValueError(f"unsupported pcap link type {linktype}")


@dataclass
class _Fragments:
    """The fragments of one IP datagram seen so far."""

    t: float
    parts: dict = field(default_factory=dict)
    size: int | None = None
    wire_len: int = 0
    frames: int = 0

    def add(self, offset: int, body: bytes, last: bool, orig: int) -> None:
        self.parts[offset] = body
        self.wire_len += orig
        self.frames += 1
        if last:
            self.size = offset + len(body)

    def complete(self) -> bool:
        if self.size is None:
            return False
        have = 0
        for off in sorted(self.parts):
            if off > have:
                return False
            have = max(have, off + len(self.parts[off]))
        return have >= self.size

    def datagram(self) -> bytes:
        out = bytearray(self.size)
        for off, body in self.parts.items():
            out[off:off + len(body)] = body
        return bytes(out)


def _sn(b: bytes, off: int, e: str) -> int:
    high, low = struct.unpack_from(e + "iI", b, off)
    return (high << 32) | low


def parse_rtps(payload: bytes) -> list[Submessage]:
    """The submessages of one RTPS message (empty when ``payload`` is not RTPS).

    A truncated or malformed submessage ends the message (what came before it is kept).
    """
    if len(payload) < 20 or payload[:4] != b"RTPS":
        return []
    src, dst = payload[8:20], None
    out: list[Submessage] = []
    off = 20
    while off + 4 <= len(payload):
        kind, flags = payload[off], payload[off + 1]
        e = "<" if flags & 0x01 else ">"
        length = struct.unpack_from(e + "H", payload, off + 2)[0]
        body = off + 4
        end = len(payload) if length == 0 and kind not in (PAD, INFO_TS) else body + length
        if end > len(payload):
            break
        sub = payload[body:end]
        off = end
        if kind == INFO_SRC and len(sub) >= 20:
            src = sub[8:20]
        elif kind == INFO_DST and len(sub) >= 12:
            dst = sub[:12]
        elif kind in (DATA, DATA_FRAG) and len(sub) >= 20:
            rd, wr = struct.unpack_from(">II", sub, 4)
            data = b""
            if kind == DATA:
                q = struct.unpack_from(e + "H", sub, 2)[0]
                start = 4 + q
                if flags & 0x02:                        # inline QoS before the payload
                    start = _skip_parameters(sub, start, e)
                data = sub[start:] if start is not None else b""
            out.append(Submessage(kind, src, dst, rd, wr, _sn(sub, 12, e), payload=data))
        elif kind == HEARTBEAT and len(sub) >= 28:
            rd, wr = struct.unpack_from(">II", sub, 0)
            out.append(Submessage(kind, src, dst, rd, wr, _sn(sub, 16, e)))
        elif kind == ACKNACK and len(sub) >= 20:
            rd, wr = struct.unpack_from(">II", sub, 0)
            nbits = struct.unpack_from(e + "I", sub, 16)[0]
            words = struct.unpack_from(e + f"{min((nbits + 31) // 32, 8)}I", sub, 20) if (
                len(sub) >= 20 + 4 * ((nbits + 31) // 32)) else ()
            nacked = sum(bin(w).count("1") for w in words)
            out.append(Submessage(kind, src, dst, rd, wr, _sn(sub, 8, e), nacked=nacked))
        elif kind == GAP and len(sub) >= 16:
            rd, wr = struct.unpack_from(">II", sub, 0)
            out.append(Submessage(kind, src, dst, rd, wr, _sn(sub, 8, e)))
    return out


def _skip_parameters(b: bytes, off: int, e: str) -> int | None:
    """Offset just past a ParameterList's sentinel (None when it runs off the end)."""
    while off + 4 <= len(b):
        pid, length = struct.unpack_from(e + "HH", b, off)
        off += 4 + length
        if pid == _PID_SENTINEL:
            return off
    return None


def _endpoint(payload: bytes) -> tuple[bytes, str] | None:
    """(endpoint GUID, topic name) of an SEDP announcement's serialized payload."""
    if len(payload) < 4 or payload[:2] not in (b"\x00\x02", b"\x00\x03"):
        return None                                    # PL_CDR_BE / PL_CDR_LE only
    e = "<" if payload[1] == 0x03 else ">"
    off, guid, topic = 4, None, None
    while off + 4 <= len(payload):
        pid, length = struct.unpack_from(e + "HH", payload, off)
        value = payload[off + 4:off + 4 + length]
        off += 4 + length
        if pid & 0x3FFF == _PID_SENTINEL:
            break
        if pid & 0x3FFF == _PID_ENDPOINT_GUID and len(value) >= 16:
            guid = value[:16]
        elif pid & 0x3FFF == _PID_TOPIC_NAME and len(value) >= 4:
            n = struct.unpack_from(e + "I", value, 0)[0]
            topic = value[4:4 + n].rstrip(b"\x00").decode("utf-8", "replace")
    return (guid, topic) if guid is not None and topic is not None else None


def ros_topic(dds_topic: str) -> str:
    """``rt/state`` -> ``/state``; services (``rq/``, ``rr/``) -> ``services``."""
    if dds_topic.startswith("rt/"):
        return "/" + dds_topic[3:]
    if dds_topic.startswith(("rq/", "rr/")):
        return "services"
    return dds_topic


def _builtin(entity: int) -> bool:
    return entity & 0xC0 == 0xC0


@dataclass
class _Book:
    packets: float = 0.0
    bytes: float = 0.0
    data_samples: int = 0
    transmissions: int = 0
    repairs: int = 0
    heartbeats: int = 0
    acknacks: int = 0
    acknacks_nacking: int = 0
    gaps: int = 0
    data_frames: float = 0.0          # frames carrying this topic's DATA, and their bytes
    data_bytes: float = 0.0
    seen: set = field(default_factory=set, repr=False)
    sent: set = field(default_factory=set, repr=False)

    def to_json(self) -> dict:
        return {"packets": round(self.packets), "bytes": round(self.bytes),
                "data_samples": self.data_samples, "transmissions": self.transmissions,
                "repairs": self.repairs, "heartbeats": self.heartbeats,
                "acknacks": self.acknacks, "acknacks_nacking": self.acknacks_nacking,
                "gaps": self.gaps, "data_frames": round(self.data_frames),
                "data_bytes": round(self.data_bytes)}


def tally(packets: Iterable[Packet], by_source: dict | None = None) -> dict:
    """Per-topic wire counts of ``packets`` (all hosts' captures, each host's egress).

    Returns ``{"/control": {...}, "/state": {...}, ..., "discovery": {...},
    "unmapped": {...}}`` (``unmapped``: user endpoints whose announcement the capture
    missed), each with packets (frames), bytes, data_samples, transmissions, repairs,
    heartbeats, acknacks, acknacks_nacking, gaps, and data_frames / data_bytes (the frames
    that carried the topic's samples, first transmissions and repairs). When given,
    ``by_source`` is filled with ``{source address: {topic: bytes}}``: what each sender's
    link carried, topic by topic.
    """
    decoded = [(p, parse_rtps(p.payload)) for p in packets]
    topics: dict[bytes, str] = {}
    for _, subs in decoded:
        for s in subs:
            if s.kind == DATA and s.writer_id in (SEDP_PUB, SEDP_SUB):
                ep = _endpoint(s.payload)
                if ep is not None:
                    topics[ep[0]] = ros_topic(ep[1])
    books: dict[str, _Book] = defaultdict(_Book)
    for p, subs in decoded:
        names = []
        for s in subs:
            name = _topic_of(s, topics)
            names.append(name)
            b = books[name]
            if s.kind in (DATA, DATA_FRAG):
                sample = (s.src_prefix, s.writer_id, s.seq)
                to = (sample, p.dst, p.dport)
                if sample not in b.seen:
                    b.seen.add(sample)
                    b.data_samples += 1
                if to in b.sent:
                    b.repairs += 1
                else:
                    b.sent.add(to)
                    b.transmissions += 1
            elif s.kind == HEARTBEAT:
                b.heartbeats += 1
            elif s.kind == ACKNACK:
                b.acknacks += 1
                b.acknacks_nacking += s.nacked > 0
            elif s.kind == GAP:
                b.gaps += 1
        carries_data = {n for n, s in zip(names, subs, strict=True)
                        if s.kind in (DATA, DATA_FRAG)}
        for name in set(names):
            share = names.count(name) / len(names)
            b = books[name]
            b.packets += share * p.frames
            b.bytes += share * p.wire_len
            if by_source is not None:
                src = by_source.setdefault(p.src, {})
                src[name] = src.get(name, 0.0) + share * p.wire_len
            if name in carries_data:
                b.data_frames += share * p.frames
                b.data_bytes += share * p.wire_len
    return {k: v.to_json() for k, v in sorted(books.items())}


def _topic_of(s: Submessage, topics: dict[bytes, str]) -> str:
    """The topic of a submessage: the writer's (DATA, HEARTBEAT, GAP, from the source
    participant) or the reader's (ACKNACK, which a reader sends)."""
    if s.kind == ACKNACK:
        entity, guid = s.reader_id, s.src_prefix + struct.pack(">I", s.reader_id)
    else:
        entity, guid = s.writer_id, s.src_prefix + struct.pack(">I", s.writer_id)
    if _builtin(entity) or _builtin(s.writer_id):
        return "discovery"
    return topics.get(guid, "unmapped")
