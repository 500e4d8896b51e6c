"""The records on ``events`` and ``/diagnostics`` have one home (``wire/records.py``): the
node writes them from its table, the meter reads them back through the same table."""
import math

from builtin_interfaces.msg import Time

from lyapet_plant_sim.wire import records
from lyapet_plant_sim.wire.diagnostics import Record, diagnostic, diagnostic_values, health


def test_an_event_record_round_trips_through_the_message():
    rec = Record(records.record_name("trigger_monitor", records.EVENT),
                 records.event_keys(["a", "b"]))
    msg = rec.fill(Time(sec=14, nanosec=90_000_000), "event 1",
                   [1, 14.09, 0.5, -0.25, -0.25, 0.5, 14.09, False, 2, 0.125, -1.5])
    (st,) = msg.status
    assert records.record_kind(st.name) == records.EVENT
    values = diagnostic_values(st)
    assert list(values) == [*records.EVENT_KEYS, "u.a", "u.b"]
    assert records.EventRecord.decode(values) == records.EventRecord(1, 14.09, 2)
    assert float(values["u.b"]) == -1.5 and values["frozen"] == "False"


def test_parameter_and_run_records_round_trip():
    change = records.ParameterRecord(3.25, 0.4, 0.5)
    rec = Record(records.record_name("trigger_monitor", records.PARAMETER),
                 list(records.PARAMETER_KEYS))
    (st,) = rec.fill(Time(), "sigma 0.5 -> 0.4", change.values()).status
    assert records.record_kind(st.name) == records.PARAMETER
    assert records.ParameterRecord.decode(diagnostic_values(st)) == change
    run = records.RunRecord("0123456789abcdef", 6001, 6000)
    (st,) = diagnostic(Time(), records.record_name("plant_sim", records.RUN), "run complete",
                       run.values()).status
    assert records.record_kind(st.name) == records.RUN
    assert records.RunRecord.decode(diagnostic_values(st)) == run
    assert records.RunRecord.decode({"session": "x"}) is None


def test_record_kinds_come_from_the_name_and_nothing_else():
    (st,) = health(Time(), "/car3/plant_sim", "control rejected: stale", {"stale": 2},
                   {}).status
    assert st.name == "/car3/plant_sim: health"
    assert records.record_kind(st.name) == records.HEALTH
    assert records.record_kind("plant_sim: control writer") == records.CONTROL_WRITER
    assert records.record_kind("no kind here") is None
    assert records.record_kind(": run") is None        # no node: not a lyapet record
    assert math.isnan(records.EventRecord.decode({}).t_n)


def _status_msg(stamp_ns, frame_id, name, message, hardware_id, values):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    msg = DiagnosticArray()
    msg.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    msg.header.frame_id = frame_id
    msg.status = [DiagnosticStatus(level=b"\x00", name=name, message=message,
                                   hardware_id=hardware_id,
                                   values=[KeyValue(key=k, value=v) for k, v in values])]
    return msg


def test_a_status_frame_is_what_rclpy_reads_and_writes():
    """The monitor's event record written as bytes deserialises to the same message, and
    the meter's reader reads rclpy's own serialisation of it as the bytes (and the same
    canonical body, so the tag checks either way)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    from lyapet_plant_sim.wire.signing import _body, status_body
    from lyapet_plant_sim.wire.status_frame import read_status_frame, status_frame
    for tag_length, name, message, hw, n in ((0, "m: event", "event 3", "", 10),
                                             (105, "trigger_monitor: event", "event 12", "", 11),
                                             (3, "é: x", "", "hw", 0)):
        values = [(f"key{i}", repr(i * 1.5) * (i % 3)) for i in range(n)]
        stamp, fid = 1_234_567_890_123, "t" * tag_length
        frame = status_frame(stamp, fid.encode(), 0, name, message, hw, values)
        ref = serialize_message(_status_msg(stamp, fid, name, message, hw, values))
        back = deserialize_message(frame, DiagnosticArray)
        assert back.header.frame_id == fid and back.status[0].name == name
        assert [(kv.key, kv.value) for kv in back.status[0].values] == values
        mine, theirs = read_status_frame(frame), read_status_frame(ref)
        assert mine == theirs and mine.stamp_ns == stamp and mine.frame_id == fid.encode()
        assert status_body(stamp, mine.status) == _body(back) == mine.body


def test_a_status_frame_that_is_not_one_is_not_read():
    from lyapet_plant_sim.wire.status_frame import read_status_frame, status_frame
    frame = status_frame(5, b"x" * 10, 1, "a: event", "m", "", [("k", "v"), ("k2", "v2")])
    assert all(read_status_frame(frame[:i]) is None for i in range(len(frame)))
    assert read_status_frame(frame + b"\x00" * 9) is None          # more than padding
    assert read_status_frame(frame.replace(b"k2", b"\xff\xfe")) is None   # not UTF-8
    at = frame.index(b"\x02\x00\x00\x00\x02\x00\x00\x00k\x00")      # the key/value count
    huge = frame[:at] + (10**6).to_bytes(4, "little") + frame[at + 4:]
    assert read_status_frame(huge) is None                       # (read until it ends)
    assert read_status_frame(frame, max_items=2) is None         # 1 status + 2 pairs > 2
