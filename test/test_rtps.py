"""The RTPS decoder behind ``dds.wire`` on synthetic captures with known contents: topics
mapped through SEDP, first transmissions against repairs, heartbeats, acknowledgements,
IP fragments reassembled, malformed input survived (issue 11, part 2). The comparison
with Wireshark's own dissector on real captures is in test_net.py."""
import struct

import pytest

from lyapet_ros.net import rtps
from lyapet_ros.report.wire import heaviest_topics, periodic_estimate, wire_rows

PREFIX_MON = bytes(range(1, 13))          # the monitor's participant
PREFIX_PLANT = bytes(range(21, 33))
CONTROL_WRITER = 0x00001503
CONTROL_READER = 0x00001704


def submessage(kind: int, body: bytes, flags: int = 0x01) -> bytes:
    e = "<" if flags & 0x01 else ">"
    return struct.pack(e + "BBH", kind, flags, len(body)) + body


def sn(n: int, e: str = "<") -> bytes:
    return struct.pack(e + "iI", n >> 32, n & 0xFFFFFFFF)


def data(writer: int, seq: int, payload: bytes, reader: int = 0, e: str = "<") -> bytes:
    body = struct.pack(e + "HH", 0, 16) + struct.pack(">II", reader, writer) + sn(seq, e)
    return submessage(rtps.DATA, body + payload, flags=0x05 if e == "<" else 0x04)


def heartbeat(writer: int, first: int, last: int) -> bytes:
    return submessage(rtps.HEARTBEAT, struct.pack(">II", 0, writer) + sn(first) + sn(last)
                      + struct.pack("<I", 1))


def acknack(reader: int, writer: int, base: int, bits: list[int]) -> bytes:
    word = sum(1 << (31 - b) for b in bits)
    nbits = max(bits) + 1 if bits else 0
    words = struct.pack("<I", word) if bits else b""
    return submessage(rtps.ACKNACK, struct.pack(">II", reader, writer) + sn(base)
                      + struct.pack("<I", nbits) + words + struct.pack("<I", 1))


def sedp(endpoint: bytes, topic: str) -> bytes:
    """A PL_CDR_LE publication announcement: endpoint GUID and topic name."""
    name = topic.encode() + b"\x00"
    name += b"\x00" * (-len(name) % 4)
    params = (struct.pack("<HH", 0x005A, 16) + endpoint
              + struct.pack("<HHI", 0x0005, 4 + len(name), len(topic) + 1) + name
              + struct.pack("<HH", 0x0001, 0))
    return b"\x00\x03\x00\x00" + params


def message(prefix: bytes, *subs: bytes) -> bytes:
    return b"RTPS\x02\x03\x01\x0f" + prefix + b"".join(subs)


def frame(src: str, dst: str, payload: bytes, ident: int = 1, frag: int = 0,
          udp: bool = True) -> bytes:
    body = (struct.pack(">HHHH", 40000, 7411, 8 + len(payload), 0) + payload) if udp else payload
    ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(body), ident, frag, 64, 17, 0,
                     bytes(int(x) for x in src.split(".")),
                     bytes(int(x) for x in dst.split(".")))
    return b"\x00" * 12 + b"\x08\x00" + ip + body


def pcap(frames: list[bytes]) -> bytes:
    out = struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)
    for i, f in enumerate(frames):
        out += struct.pack("<IIII", 100 + i, 0, len(f), len(f)) + f
    return out


MON, PLANT, METER = "10.213.0.2", "10.213.0.1", "10.213.0.3"
CONTROL_GUID = PREFIX_MON + struct.pack(">I", CONTROL_WRITER)
READER_GUID = PREFIX_PLANT + struct.pack(">I", CONTROL_READER)


def capture(tmp_path) -> list[rtps.Packet]:
    announce = message(PREFIX_MON, data(rtps.SEDP_PUB, 1, sedp(CONTROL_GUID, "rt/control")))
    announce_reader = message(PREFIX_PLANT, data(rtps.SEDP_SUB, 1,
                                                 sedp(READER_GUID, "rt/control")))
    frames = [frame(MON, "239.255.0.1", announce), frame(PLANT, MON, announce_reader)]
    for seq in (1, 2):                                      # two samples, two readers each
        for dst in (PLANT, METER):
            frames.append(frame(MON, dst, message(PREFIX_MON, data(CONTROL_WRITER, seq,
                                                                   b"\x00\x01\x00\x00u"))))
    frames.append(frame(PLANT, MON, message(PREFIX_PLANT, acknack(CONTROL_READER,
                                                                  CONTROL_WRITER, 2, [0]))))
    frames.append(frame(MON, PLANT, message(PREFIX_MON, data(CONTROL_WRITER, 2, b"u"),
                                            heartbeat(CONTROL_WRITER, 1, 2))))   # a repair
    frames.append(frame(PLANT, MON, message(PREFIX_PLANT, acknack(CONTROL_READER,
                                                                  CONTROL_WRITER, 3, []))))
    big = message(PREFIX_MON, data(CONTROL_WRITER, 3, b"x" * 2000))  # two IP fragments
    udp = struct.pack(">HHHH", 40000, 7411, 8 + len(big), 0) + big
    frames.append(frame(MON, PLANT, udp[:1480], ident=9, frag=0x2000, udp=False))
    frames.append(frame(MON, PLANT, udp[1480:], ident=9, frag=1480 // 8, udp=False))
    frames.append(frame(MON, PLANT, b"not rtps at all"))
    frames.append(frame(MON, PLANT, message(PREFIX_MON, data(0x00009903, 1, b"?"))))
    path = tmp_path / "c.pcap"
    path.write_bytes(pcap(frames))
    return list(rtps.read_pcap(path))


def test_topics_samples_repairs_and_reliability_traffic_are_booked(tmp_path):
    packets = capture(tmp_path)
    assert len(packets) == 12 and packets[9].frames == 2       # the fragments as one
    assert len(packets[9].payload) == len(message(PREFIX_MON, data(CONTROL_WRITER, 3,
                                                                   b"x" * 2000)))
    w = rtps.tally(packets)
    c = w["/control"]
    assert c["data_samples"] == 3                # sequence numbers 1, 2, 3 once each
    assert c["transmissions"] == 5               # 1, 2 to two readers, 3 to one
    assert c["repairs"] == 1                     # seq 2 to the plant again
    assert c["heartbeats"] == 1 and c["acknacks"] == 2 and c["acknacks_nacking"] == 1
    assert c["packets"] == 10 - 2 + 1            # frames: fragments count, SEDP does not
    assert w["discovery"]["data_samples"] == 2 and w["discovery"]["packets"] == 2
    assert w["unmapped"]["data_samples"] == 1    # a writer nobody announced
    assert sum(b["packets"] for b in w.values()) == 12 - 1 + 1   # not-RTPS is not booked


def test_bytes_are_the_frames_on_the_wire(tmp_path):
    packets = capture(tmp_path)
    sources: dict = {}
    w = rtps.tally(packets, sources)
    rtps_packets = [p for p in packets if rtps.parse_rtps(p.payload)]
    assert sum(b["bytes"] for b in w.values()) == sum(p.wire_len for p in rtps_packets)
    # each sender's link, topic by topic, adds up to the topics and to the sender's frames
    for topic, book in w.items():
        assert sum(s.get(topic, 0) for s in sources.values()) == pytest.approx(book["bytes"])
    for src, topics in sources.items():
        assert sum(topics.values()) == pytest.approx(
            sum(p.wire_len for p in rtps_packets if p.src == src))
    # a link's heaviest topics, as the per-link line prints them
    mon = sources[MON]
    top = sorted(mon.items(), key=lambda kv: -kv[1])
    link = {"bytes": sum(mon.values()), "topics": dict(top)}
    assert heaviest_topics(link, 1) == f"{top[0][0]} {100 * top[0][1] / link['bytes']:.0f} %"
    assert heaviest_topics(link, 99).count(" %") == len(top)
    assert heaviest_topics({"bytes": 0}, 3) == ""
    # the repair frame carries /control DATA and a heartbeat: all of it is /control's
    assert w["/control"]["data_frames"] == 7 and w["/control"]["data_bytes"] == sum(
        p.wire_len for p in rtps_packets
        if any(s.kind == rtps.DATA and s.writer_id == CONTROL_WRITER
               for s in rtps.parse_rtps(p.payload)))


def test_the_periodic_estimate_and_the_table_rows(tmp_path):
    w = rtps.tally(capture(tmp_path))
    est = periodic_estimate(w, 100)
    assert est["readers"] == pytest.approx(5 / 3)
    assert est["bytes"] == pytest.approx(100 * 5 / 3 * w["/control"]["data_bytes"] / 7)
    rows = wire_rows({**w, "capture": {}})
    assert list(rows) == ["/control", "ROS graph", "DDS discovery"]   # unmapped in the graph


def test_big_endian_submessages_and_ros_names():
    sub = data(CONTROL_WRITER, 7, b"", e=">")
    (s,) = rtps.parse_rtps(message(PREFIX_MON, sub))
    assert s.writer_id == CONTROL_WRITER and s.seq == 7
    assert rtps.parse_rtps(message(PREFIX_MON, data(CONTROL_WRITER, (5 << 32) + 3, b"")))[
        0].seq == (5 << 32) + 3
    assert rtps.ros_topic("rt/state") == "/state"
    assert rtps.ros_topic("rq/plant_sim/get_parametersRequest") == "services"
    assert rtps.ros_topic("ros_discovery_info") == "ros_discovery_info"


@pytest.mark.parametrize("cut", range(0, 60, 3))
def test_truncated_messages_keep_what_came_before(cut):
    whole = message(PREFIX_MON, heartbeat(CONTROL_WRITER, 1, 2), data(CONTROL_WRITER, 2, b"u"))
    subs = rtps.parse_rtps(whole[:20 + 4 + 28 + cut])
    assert [s.kind for s in subs] == [rtps.HEARTBEAT] + ([rtps.DATA] if cut >= 25 else [])


def test_what_is_not_a_pcap_is_refused(tmp_path):
    p = tmp_path / "x.pcap"
    p.write_bytes(b"\x0a\x0d\x0d\x0a" + b"\x00" * 40)             # pcapng
    with pytest.raises(ValueError, match="not a classic pcap"):
        list(rtps.read_pcap(p))
