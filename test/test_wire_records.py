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
