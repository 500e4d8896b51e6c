"""Node-level behaviour: parameters refused with their range, bad samples never used."""
import math
import subprocess

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.params import param_infos
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire.auth import TAG_LENGTH
from lyapet_plant_sim.wire.codec import JointStateLayout, state_msg
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor

from conftest import BIN, CONFIG

NAMES = ("d", "v", "a")


@pytest.mark.ros
def test_sigma_out_of_range_is_refused_at_run_time(ros):
    r = ros()
    mon = r.add(TriggerMonitor(context=r.ctx))
    res = mon.set_parameters([Parameter("sigma", value=1.5)])[0]   # the descriptor range
    assert not res.successful
    assert "sigma" in res.reason and "1.5" in res.reason and "Max: 1.0" in res.reason
    assert mon.get_parameter("sigma").value == 0.9 and mon.config.sigma == 0.9
    res = mon.set_parameters([Parameter("sigma", value=0.0)])[0]   # inside the ROS range
    assert not res.successful and "0 < sigma < 1" in res.reason
    assert mon.set_parameters([Parameter("sigma", value=0.5)])[0].successful
    assert mon.config.sigma == 0.5 and mon.rule.sigma == 0.5
    res = mon.set_parameters([Parameter("design", value="relay")])[0]
    assert not res.successful                       # read-only at run time
    assert mon.design.name == "acc_backstepping"


@pytest.mark.ros
def test_run_time_sigma_change_keeps_the_tabulated_constants(ros):
    # the self-triggered rule tabulates its constants over B(x0) when the node is built;
    # a sigma change reuses them (no heavy work in the parameter callback) and the new
    # tau(x) is the one the core computes for the new sigma
    r = ros(params=["strategy:=self"])
    mon = r.add(TriggerMonitor(context=r.ctx))
    table = mon.rule.table
    assert mon.set_parameters([Parameter("sigma", value=0.5)])[0].successful
    assert mon.rule.table is table and mon.rule.sigma == 0.5
    x0 = mon.design.to_design(np.array([40.0, 20.0, 0.0]))
    V0 = float(mon.design.V(x0))
    assert mon.rule.next_update(2.0, x0, None, None) == 2.0 + table.tau(V0, 0.5)
    assert table.tau(V0, 0.5) > table.tau(V0, 0.9)      # a slower rate allows longer gaps


@pytest.mark.ros
def test_bad_state_samples_never_produce_a_control(ros):
    r = ros()
    mon = r.add(TriggerMonitor(context=r.ctx))
    pub, got = r.monitor_probe()
    bad = [state_msg(NAMES, 0, np.array([40.0, math.nan, 0.0])),
           state_msg(NAMES, 0, np.array([40.0, math.inf, 0.0])),
           state_msg(("d", "v"), 0, np.array([40.0, 20.0])),
           state_msg(("d", "v", "jerk"), 0, np.array([40.0, 20.0, 0.0]))]
    for m in bad:
        pub.publish(m)
    r.spin_until(lambda: sum(mon.rejected.values()) == 4, what="4 rejections")
    assert mon.rejected == {"non_finite": 2, "wrong_names": 2}
    assert mon.published == 0 and got == []
    pub.publish(state_msg(NAMES, 0, np.array([40.0, 20.0, 0.0])))
    r.spin_until(lambda: len(got) == 1, what="the first control")
    u = mon.design.U(mon.design.to_design(np.array([40.0, 20.0, 0.0])))
    assert list(got[0].effort) == pytest.approx(u.tolist(), abs=1e-12)
    pub.publish(state_msg(NAMES, 0, np.array([40.0, 20.0, 0.0])))     # duplicate stamp
    r.spin_until(lambda: mon.rejected.get("stale") == 1, what="stale rejection")
    assert mon.published == 1


@pytest.mark.ros
@pytest.mark.parametrize("script, args, needle", [
    ("trigger_monitor", ["-p", "sigma:=1.5"], "'sigma' = 1.5: allowed 0 < sigma < 1"),
    ("trigger_monitor", ["-p", "design:=anta_tabuada"], "'design' = 'anta_tabuada'"),
    ("trigger_monitor", ["-p", "design_params.k:=0.5"], "'design_params.k'"),
    ("plant_sim", ["-p", "x0:=[1.0, 2.0]"], "'x0' = [1.0, 2.0]: allowed 3 finite"),
    ("plant_sim", ["-p", "sample_period:=-0.01"], "'sample_period'"),
    ("plant_sim", ["-p", "model:=boat"], "'model' = 'boat'"),
    ("traffic_meter", ["-p", "sigma:=2.0"], "'sigma'"),
    ("trigger_monitor", ["-p", "strategy:=petc", "-p", "sigma_tilde:=0.5"],
     "'sigma_tilde' = 0.5: allowed sigma = 0.9 < sigma_tilde < 1"),
    ("trigger_monitor", ["-p", "strategy:=petc", "-p", "K:=1.0"], "'K' = 1.0"),
    ("trigger_monitor", ["-p", "strategy:=warp"], "'strategy' = 'warp'"),
    ("plant_sim", ["-p", "t_end:=0.0"], "'t_end' = 0.0"),
    ("trigger_monitor", ["-p", "period:=-1.0"], "'period' = -1.0"),
])
def test_console_scripts_exit_2_naming_the_parameter(domain_id, script, args, needle):
    proc = subprocess.run([str(BIN / script), "--ros-args", "--params-file",
                           str(CONFIG / "acc_distance.yaml"), *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr


@pytest.mark.ros
def test_a_monitor_not_told_x0_is_refused_naming_x0_as_the_plant_is(domain_id, tmp_path):
    # x0 only in the plant's own section: the monitor (which sizes B(x0) for the scheduled
    # strategies and checks the assumptions on it) is refused as the plant would be
    text = (CONFIG / "acc_distance.yaml").read_text()
    x0 = next(ln for ln in text.splitlines() if ln.strip().startswith("x0:"))
    cfg = tmp_path / "no_x0.yaml"
    cfg.write_text(text.replace(x0 + "\n", "") + "plant_sim:\n  ros__parameters:\n" + x0 + "\n")
    proc = subprocess.run([str(BIN / "trigger_monitor"), "--ros-args", "--params-file",
                           str(cfg), "-p", "strategy:=self"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "'x0' = []: allowed 3 finite numbers (d, v, a)" in proc.stderr


SHARED_SECTION_ERRORS = [
    ("x0: [40.0, 20.0, 0.0]", "x0: []", "invalid parameter 'x0' = []: allowed 3 finite "
     "numbers (d, v, a)"),
    ("x0: [40.0, 20.0, 0.0]", "x0: [40.0, 20.0]",
     "invalid parameter 'x0' = [40.0, 20.0]: allowed 3 finite numbers (d, v, a)"),
    ("t_end: 40.0", "t_end: 0.005", "invalid parameter 'sample_period' = 0.01: allowed at "
     "most t_end = 0.005"),
]


@pytest.mark.ros
@pytest.mark.parametrize("old, new, line", SHARED_SECTION_ERRORS)
def test_every_node_refuses_the_shared_section_with_the_same_line(domain_id, tmp_path,
                                                                  old, new, line):
    """One check of the ``/**`` section for every node that declares it: none accepts a
    file another refuses (a monitor that took x0: [] and waited for a plant that never
    came)."""
    text = (CONFIG / "acc_distance.yaml").read_text()
    assert old in text
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text.replace(old, new))
    for script in ("plant_sim", "trigger_monitor", "traffic_meter"):
        proc = subprocess.run([str(BIN / script), "--ros-args", "--params-file", str(cfg)],
                              capture_output=True, text=True, timeout=60)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2, (script, proc.stderr)
        assert lines == [f"{script}: error: {line}"], (script, proc.stderr)


@pytest.mark.ros
def test_every_parameter_has_a_value_for_param_dump(ros):
    """What ``ros2 param dump`` does: ListParameters, then GetParameters of every name.
    One parameter without a value makes rclpy's answer empty, so every one needs one; each
    node has every ``/**`` setting the README lists for all nodes."""
    r = ros(params=["x0:=[35.0, 20.0, 0.0]"])
    nodes = [r.add(TriggerMonitor(context=r.ctx)), r.add(PlantSim(context=r.ctx)),
             r.add(TrafficMeter(context=r.ctx))]
    probe = r.node("param_dump")
    for node in nodes:
        client = AsyncParameterClient(probe, node.get_name())
        names = r_call(r, client.list_parameters()).result.names
        values = r_call(r, client.get_parameters(names)).values
        assert len(values) == len(names) > 15
        dump = {n: Parameter.from_parameter_msg(_msg(n, v)).value for n, v in zip(names, values)}
        assert all(v.type != 0 for v in values), node.get_name()      # 0: NOT_SET
        assert {f"{i.name}" for i in param_infos(RunConfig)} <= set(dump)
        assert list(dump["x0"]) == [35.0, 20.0, 0.0]                 # the override
        assert list(dump["model_params.tau_table_v"]) == []          # a default list
        assert dump["scenario"] == "acc_distance" and dump["real_time_factor"] == 1.0
        res = node.set_parameters([Parameter("x0", value=[1.0, 2.0, 3.0])])[0]
        assert not res.successful                                   # still read-only


def r_call(r, future):
    r.spin_until(future.done, what="a parameter service answer")
    return future.result()


def _msg(name, value):
    return ParameterMsg(name=name, value=value)


def test_the_state_layout_reads_frames_as_dds_delivers_them():
    """DDS delivers a JointState without the alignment padding serialize_message appends
    (204 bytes against 212 for a signed 3-state frame): both read, other layouts do not."""
    x = np.array([40.0, 20.0, -0.5])
    msg = state_msg(("d", "v", "a"), 1_230_000_000, x)
    msg.header.frame_id = "t" * TAG_LENGTH
    data = serialize_message(msg)
    layout = JointStateLayout(("d", "v", "a"), frame_id_length=TAG_LENGTH)
    assert layout.end == 204 and len(data) == 212
    np.testing.assert_array_equal(layout.values(data[:layout.end]), x)
    np.testing.assert_array_equal(layout.values(data), x)
    assert layout.frame_id(data[:layout.end]) == b"t" * TAG_LENGTH
    # the alignment padding is whatever the writer left there: it is not compared
    padded = bytearray(layout.frame(1_230_000_000, "t" * TAG_LENGTH, x.tobytes()))
    pads = [i for i in range(4, layout.end) if not any(
        a <= i < b for a, b, _ in layout._checks) and not (
        layout.offset <= i < layout.offset + 24 or 4 <= i < 12
        or layout._frame[0] <= i < layout._frame[1])]
    assert len(pads) == 1 + 2 + 2 + 2            # after the frame id, "d", "v" and "a"
    for i in pads:
        padded[i] = 0xAA
    np.testing.assert_array_equal(layout.values(bytes(padded)), x)
    padded[layout._checks[1][0]] ^= 1            # a meaningful byte: another layout
    assert layout.values(bytes(padded)) is None
    assert layout.values(data[:layout.end - 4]) is None          # an array cut off
    msg.velocity = [1.0]
    assert layout.values(serialize_message(msg)) is None         # another layout
    other = state_msg(("d", "w", "a"), 1_230_000_000, x)
    other.header.frame_id = "t" * TAG_LENGTH
    assert layout.values(serialize_message(other)) is None       # other names


def test_a_state_frame_built_from_the_layout_is_the_serialised_message():
    """plant_sim publishes states as frames built from the layout: byte for byte what
    serialize_message gives for the same JointState (without its trailing padding), and
    it deserialises to the same message."""
    x = np.array([40.25, 19.5, -0.125])
    msg = state_msg(("d", "v", "a"), 12_340_000_000, x)
    msg.header.frame_id = "lyapet-" + "t" * (TAG_LENGTH - 7)
    layout = JointStateLayout(("d", "v", "a"), frame_id_length=TAG_LENGTH)
    frame = layout.frame(12_340_000_000, msg.header.frame_id, x.astype("<f8").tobytes())
    data = serialize_message(msg)[:layout.end]
    assert len(frame) == len(data) and [i for i in range(len(data)) if frame[i] != data[i]
                                        and frame[i] != 0] == []   # differ in padding only
    back = deserialize_message(frame, JointState)
    assert back == msg
    np.testing.assert_array_equal(layout.values(frame), x)


@pytest.mark.parametrize("source", ["trigger_monitor", "m", "ab", "abc", "абв"])
@pytest.mark.parametrize("frame_id_length", [0, 1, 3, TAG_LENGTH])
def test_a_sync_frame_is_the_serialised_time_reference_and_reads_back(source,
                                                                      frame_id_length):
    """The monitor acknowledges each sample with a TimeReference built as CDR bytes: of the
    length serialize_message gives, deserialising to the same message, the same canonical
    bytes for the tag; read_sync reads both back to the same fields."""
    from sensor_msgs.msg import TimeReference

    from lyapet_plant_sim.wire.codec import ns_to_time
    from lyapet_plant_sim.wire.signing import _body
    from lyapet_plant_sim.wire.sync_frame import SyncFrame, read_sync
    f = SyncFrame(source, frame_id_length)
    fid = "lyapet-t"[:frame_id_length].ljust(frame_id_length, "t")
    for stamp, ref in ((123_456_789_012, -1_000_000_000), (5, 7), (0, 0)):
        msg = TimeReference(source=source)
        msg.header.stamp, msg.header.frame_id = ns_to_time(stamp), fid
        msg.time_ref = ns_to_time(ref)
        frame, data = f.frame(stamp, fid, ref), serialize_message(msg)
        assert len(frame) == len(data)
        assert deserialize_message(frame, TimeReference) == msg
        assert f.body(stamp, ref) == _body(msg)
        got = read_sync(frame)
        assert got == read_sync(data) == (stamp, fid.encode(), ref, source)


def test_read_sync_vouches_for_nothing_it_cannot_read():
    """Whatever is not exactly one TimeReference reads as None (the plant then deserialises
    it with rclpy and refuses it there): truncated, lengths beyond the data, strings
    without their NUL or with one inside, a source that is not UTF-8, trailing bytes."""
    from lyapet_plant_sim.wire.sync_frame import SyncFrame, read_sync
    good = SyncFrame("trigger_monitor", 5).frame(10, "abcde", 3)
    assert read_sync(good) is not None
    for cut in range(len(good)):
        assert read_sync(good[:cut]) is None
    bad = bytearray(good)
    bad[12] = 200                                  # the frame id's length beyond the data
    assert read_sync(bytes(bad)) is None
    bad = bytearray(good)
    bad[16 + 5] = ord("x")                         # the frame id's NUL overwritten
    assert read_sync(bytes(bad)) is None
    bad = bytearray(good)
    bad[17] = 0                                    # a NUL inside the frame id
    assert read_sync(bytes(bad)) is None
    assert read_sync(good + b"\x00" * 9) is None   # more than padding after it
    assert read_sync(b"\x01\x00" + good[2:]) is None                    # big endian
    latin = SyncFrame("trigger_monitor", 5).frame(10, "abcde", 3).replace(b"trigger", b"trig\xe9er")
    assert read_sync(latin) is None


@pytest.mark.ros
def test_the_meter_takes_its_states_in_batches_with_the_time_dds_received_them(ros):
    # no executor dispatches the meter's state reader, yet it is the node's (the graph
    # lists it); the meter takes what the reader holds when it gets round to it, and each
    # state arrived when DDS received it: here it takes them 100 ms after they came
    from time import monotonic_ns

    from lyapet_plant_sim.wire import topics
    r = ros()
    meter = TrafficMeter(context=r.ctx)            # on no executor: it takes when told
    try:
        assert meter._state_sub not in list(meter.subscriptions)
        assert len(list(meter.subscriptions)) >= 3               # control, events, records
        graph = dict(meter.get_subscriber_names_and_types_by_node(meter.get_name(),
                                                                  meter.get_namespace()))
        assert graph["/state"] == ["sensor_msgs/msg/JointState"]
        pub = r.node("probe").create_publisher(JointState, topics.STATE.name,
                                               topics.STATE.qos)
        r.spin_until(lambda: pub.get_subscription_count() >= 1, what="the meter's reader")
        sent = []
        for k in range(3):
            sent.append(monotonic_ns())
            pub.publish(state_msg(NAMES, k * 10_000_000, np.array([40.0, 20.0, 0.0])))
        r.spin_until(lambda: monotonic_ns() > sent[-1] + 100_000_000, what="100 ms on")
        assert meter.books.states_received == 0
        meter._drain()
        assert meter.books.states_received == 3
        arrivals = [meter.books._arrival_by_stamp[k * 10_000_000] for k in range(3)]
        assert arrivals == sorted(arrivals)
        for s_ns, a_ns in zip(sent, arrivals, strict=True):
            assert s_ns - 1_000_000 <= a_ns <= s_ns + 50_000_000   # when it came
    finally:
        meter.destroy_node()
