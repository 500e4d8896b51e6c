"""Bad input, faults and Zeno over DDS: each case has a defined, asserted outcome."""
import math
import subprocess

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.plant_loop import Writers
from lyapet_plant_sim.core.sampling import to_ns
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.codec import control_msg, state_msg, time_to_ns
from lyapet_plant_sim.wire.diagnostics import diagnostic_values
from lyapet_ros.core.dds_report import Missing
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference
from lyapet_ros.tools.runner import Loop, RunOptions, collect, run_dds, spin

from conftest import BIN

NAMES = ("d", "v", "a")


@pytest.mark.ros
def test_sim_reset_reinitialises_and_reordered_samples_are_rejected(ros):
    r = ros()
    mon = r.add(TriggerMonitor(context=r.ctx))
    pub, got = r.monitor_probe()
    p = np.array([40.0, 20.0, 0.0])
    for t in (0.0, 0.01, 0.02, 0.01):            # the last one is reordered: rejected
        pub.publish(state_msg(NAMES, to_ns(t), p))
    r.spin_until(lambda: mon.rejected.get("stale") == 1, what="stale")
    assert mon.published == 1 and mon.resets == 0
    pub.publish(state_msg(NAMES, to_ns(5.0), p))
    pub.publish(state_msg(NAMES, to_ns(0.0), p))  # a jump back of 5 s: sim reset
    r.spin_until(lambda: len(got) == 2, what="the fresh t0 event")
    assert mon.resets == 1 and mon.loop.n == 0 and mon.loop.t_start == 0.0
    assert got[1].header.stamp.sec == 0 and got[1].header.stamp.nanosec == 0


@pytest.mark.ros
def test_plant_holds_the_last_valid_control_and_saturates_a_finite_one(ros):
    r = ros(params=["plant_sim:u_min:=[-3.0]", "plant_sim:u_max:=[3.0]",
                    "wait_for_subscribers:=1"])
    plant = r.add(PlantSim(context=r.ctx))
    # named like the configured controller, so only the content is judged here
    ctl = r.node("trigger_monitor")
    pub = ctl.create_publisher(JointState, topics.CONTROL.name, topics.CONTROL.qos)
    health = []
    ctl.create_subscription(DiagnosticArray, "/diagnostics",
                            lambda m: health.extend(m.status), 10)
    r.spin_until(lambda: pub.get_subscription_count() >= 1 and
                 plant.count_subscribers("/diagnostics") >= 1, what="discovery")
    # a finite control outside the limits is applied saturated, counted and reported
    pub.publish(control_msg(("u",), 0, np.array([7.0])))
    r.spin_until(lambda: plant.gate.applied == 1 and len(health) == 1, what="saturated")
    assert plant.u.tolist() == [3.0] and plant.gate.rejected == {}
    assert health[0].message == "control saturated"
    assert diagnostic_values(health[0])["applied_as"] == "3.0"
    st = plant.stats()
    assert st.saturated == [[0.0, 0.0]] and st.u_limits == [[-3.0], [3.0]]
    msgs = [control_msg(("u",), 0, np.array([v])) for v in (math.nan, math.inf)]
    msgs.append(control_msg(("u",), 0, np.array([0.5])))
    msgs[-1].effort = [0.5, 0.5]                               # wrong size
    for i, m in enumerate(msgs, 1):     # one at a time: the plant keeps only the latest
        pub.publish(m)
        r.spin_until(lambda i=i: sum(plant.gate.rejected.values()) == i, what="a rejection")
    assert plant.gate.rejected == {"non_finite": 2, "wrong_size": 1}
    assert plant.u.tolist() == [3.0] and plant.stats().controls_applied == 1
    # each rejection is one WARN status on /diagnostics carrying every counter
    r.spin_until(lambda: len(health) == 4, what="the health records")
    assert {st.level for st in health} == {DiagnosticStatus.WARN}
    assert [st.message for st in health[1:]] == [
        f"control rejected: {k}" for k in ("non_finite", "non_finite", "wrong_size")]
    last = diagnostic_values(health[-1])
    assert last["rejected.non_finite"] == "2" and last["rejected.wrong_size"] == "1"
    assert last["controls_applied"] == "1" and last["u"] == "3.0"


@pytest.mark.ros
def test_control_held_for_a_lagging_graph_is_retried_and_applied(ros):
    # the graph look-up is injected: first it lags behind DDS matching, then catches up
    r = ros(params=["wait_for_subscribers:=1"])
    graph = {"w": Writers((), 1)}
    plant = r.add(PlantSim(context=r.ctx, writers=lambda: graph["w"]))
    ctl = r.node("trigger_monitor")
    pub = ctl.create_publisher(JointState, topics.CONTROL.name, topics.CONTROL.qos)
    r.spin_until(lambda: pub.get_subscription_count() >= 1, what="discovery")
    pub.publish(control_msg(("u",), 0, np.array([1.25])))
    r.spin_until(lambda: plant.gate.held >= 1, what="the held control")
    assert plant.gate.applied == 0 and plant.u.tolist() == [0.0]
    graph["w"] = Writers((("/", "trigger_monitor"),), 1)
    r.spin_until(lambda: plant.gate.applied == 1, what="the retried control")
    assert plant.u.tolist() == [1.25] and plant.gate.rejected == {} and plant.gate.held == 1


@pytest.mark.ros
def test_rogue_publisher_never_reaches_the_integrator(ros):
    r = ros(params=["clock_mode:=realtime", "real_time_factor:=10.0", "t_end:=4.0",
                    "wait_for_subscribers:=2"])
    rogue = r.node("rogue")
    rpub = rogue.create_publisher(JointState, topics.CONTROL.name, topics.CONTROL.qos)
    r.add(TrafficMeter(context=r.ctx))
    r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    sent = [0]

    def send():
        rpub.publish(control_msg(("u",), 0, np.array([99.0])))
        sent[0] += 1
    rogue.create_timer(0.02, send)
    r.spin_until(lambda: plant.done and sent[0] > 20, timeout=120, what="the run")
    assert plant.gate.rogues == {"/rogue"}
    assert plant.gate.rejected.get("foreign_publisher", 0) >= 1
    assert all(u != (99.0,) for _, _, u in plant.applied)   # not one rogue value integrated


@pytest.mark.ros
def test_monitor_restart_mid_run(ros):
    r = ros(params=["clock_mode:=realtime", "real_time_factor:=5.0", "t_end:=30.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: mon.published >= 3 and plant.t_of(plant.k) > 15.0, timeout=120,
                 what="events before the outage")
    r.spin_until(lambda: plant.gate.applied == mon.published, what="the last control in")
    before, u_before = mon.published, plant.u.copy()
    r.remove(mon)                                     # killed
    k0 = plant.k
    r.spin_until(lambda: plant.k > k0 + 100, what="the plant running alone")
    assert plant.u.tolist() == u_before.tolist()     # held the last control meanwhile
    outage_start = plant.t_of(k0)
    mon2 = r.add(TriggerMonitor(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.finished, timeout=120, what="the end")
    rep = meter.result().dds
    assert mon2.loop.t_start > outage_start          # a fresh t0 on its first sample
    sessions = rep.monitor_sessions
    assert len(sessions) == 2
    assert sessions[0]["published"] == before
    assert sessions[1]["first_event_s"] == pytest.approx(mon2.loop.t_start)
    assert sessions[0]["outage_after_s"] > 100 * 0.01
    assert rep.messages.control == before + mon2.published == rep.monitor_published
    assert rep.tally_complete and meter.complete


@pytest.mark.ros
def test_plant_restart_gets_the_last_control_and_the_loop_continues(ros):
    # acc_speed: the first event after t0 is at 1.55 s, so the last control of the first
    # plant's run (stamped > 0) cannot be mistaken for the restarted monitor's fresh u0
    r = ros(config="acc_speed", params=["t_end:=6.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 200 and mon.loop.n >= 1, what="the first plant")
    r.remove(plant)
    last = (to_ns(mon.loop.t_n), tuple(mon.loop.u_n.tolist()))
    assert last[0] > 0
    # a probe joining with the plant's control QoS sees what the new plant receives
    probe = r.node("probe")
    received = []
    probe.create_subscription(JointState, topics.CONTROL.name, lambda m: received.append(
        (time_to_ns(m.header.stamp), tuple(m.effort))), topics.QOS_LATCHED_LATEST)
    plant2 = r.add(PlantSim(context=r.ctx))
    # transient local: the writer's history arrives first, in order, and ends with its last
    # control; then the new run's controls start again from t = 0
    r.spin_until(lambda: len(received) >= 2, what="the latched history")
    stamps = [s for s, _ in received]
    i = next((j for j in range(len(stamps) - 1) if stamps[j + 1] < stamps[j]), len(stamps) - 1)
    assert received[i] == last and stamps[:i + 1] == sorted(stamps[:i + 1])
    r.spin_until(lambda: plant2.done and meter.finished, timeout=120, what="the loop")
    before_start = [(s, u) for k, s, u in plant2.applied if k < 0]
    if last in before_start:
        # landed before the first sample: held from the start, replaced by the fresh u0
        assert before_start[-1] == last
    else:
        # the new run had started: stamped after its next sample, refused
        assert plant2.gate.rejected["future_stamp"] >= 1
    # either way no control stamped after the sample it would act from was integrated
    # (the new run fires its own event at the same stamp later: that one is applied)
    assert all(s <= to_ns((k + 1) * 0.01) for k, s, _ in plant2.applied if k >= 0)
    assert mon.resets == 1 and plant2.samples_published == 601
    assert meter.result().dds.tally_complete


@pytest.mark.ros
def test_a_meter_that_lags_the_whole_run_still_receives_every_state(ros, spin_until):
    # the meter on an executor nobody spins until the loop is over: 2001 states queue up
    # for it (its own process on a busy machine, in the small); none may be overwritten
    r = ros(params=["t_end:=20.0"])
    meter = TrafficMeter(context=r.ctx)
    late = SingleThreadedExecutor(context=r.ctx)
    late.add_node(meter)
    try:
        r.add(TriggerMonitor(context=r.ctx))
        plant = r.add(PlantSim(context=r.ctx))
        r.spin_until(lambda: plant.done, what="the loop")
        assert meter.books.states_received == 0
        spin_until(late, lambda: meter.complete, what="the meter catching up")
        res = meter.result()
        assert res.dds.messages.state == plant.samples_published == 2001
        assert res.dds.tally_complete and res.V.size == 2001
    finally:
        late.remove_node(meter)
        meter.destroy_node()
        late.shutdown()


@pytest.mark.ros
def test_a_dropped_control_ends_the_run_incomplete_not_in_a_timeout(ros):
    # the meter reads controls through a filter that loses the third one: the run still
    # ends (settle_timeout after the final sample), with the missing control counted
    r = ros(params=["t_end:=20.0", "settle_timeout:=1.0", "wait_for_subscribers:=2"])
    filt = r.node("filter")
    fwd = filt.create_publisher(JointState, "control_metered", topics.CONTROL.qos)
    seen = [0]

    def forward(msg):
        seen[0] += 1
        if seen[0] != 3:
            fwd.publish(msg)
    filt.create_subscription(JointState, topics.CONTROL.name, forward,
                             topics.QOS_LATCHED_HISTORY)
    meter = r.add(TrafficMeter(context=r.ctx, cli_args=["--ros-args", "-r",
                                                       "control:=control_metered"]))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.nodes = [n for n in r.nodes if n not in (plant, mon, meter)]   # the loop owns them
    loop = Loop(plant, mon, meter, r.ex, [])
    spin(loop, timeout=120)
    res = collect(loop)
    for n in (plant, mon, meter):
        r.ex.remove_node(n)
        n.destroy_node()
    assert res.status == "incomplete" and res.dds.tally_complete is False
    assert res.dds.missing == Missing(controls=1, events=0, states=0, state_ranges=[])
    assert res.dds.monitor_published == mon.published == seen[0] == 25   # sample-aware
    assert res.dds.messages.control == 24 and meter.books.timed_out


@pytest.mark.ros
def test_relay_is_transparent_and_deterministic(domain_id):
    scen = load_scenario("acc_speed").with_overrides(t_end=10.0)
    direct = run_dds(scen, RunOptions(domain_id=domain_id))
    clean = run_dds(scen, RunOptions(domain_id=domain_id,
                                     relay={"loss": 0.0, "delay": 0.0, "seed": 1}))
    assert compare_with_reference(clean, direct)["identical"]
    lossy = [run_dds(scen, RunOptions(domain_id=domain_id,
                                      relay={"loss": 0.1, "delay": 0.05, "seed": 3}))
             for _ in range(2)]
    assert compare_with_reference(lossy[0], lossy[1])["identical"]
    relay = [rep.dds.nodes["lossy_relay"] for rep in lossy]
    assert relay[0].dropped == relay[1].dropped > 0
    assert relay[0].forwarded + relay[0].dropped == 1001
    for rep in (clean, *lossy):
        assert rep.dds.tally_complete and rep.status == "complete"
    # a 50 ms control delay breaks the certificate, and the monitor says when and by how much
    cv = lossy[0].dds.nodes["trigger_monitor"].certificate_violations
    assert cv and cv[0][1] > 1.0 and 0.0 < cv[0][0] <= 10.0


@pytest.mark.ros
def test_zeno_over_dds_dwell_violations_are_deferred_and_counted(domain_id):
    scen = load_scenario("rotation_zeno").with_overrides(min_inter_event=0.03)
    rep = run_dds(scen, RunOptions(domain_id=domain_id))
    assert rep.dds.nodes["trigger_monitor"].dwell_violations > 10
    assert rep.dds.tally_complete
    assert min(np.diff(rep.event_times)) >= 0.03 - 1e-9
    np.testing.assert_allclose(rep.event_times, scen.reference().event_times, atol=1e-9)


@pytest.mark.slow
def test_malformed_params_yaml_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    sigma: [0.9\n    model: acc\n")
    for script in ("plant_sim", "trigger_monitor", "traffic_meter"):
        p = subprocess.run([str(BIN / script), "--ros-args", "--params-file", str(bad)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2
        assert f"{script}: error: {bad}:4: malformed params YAML" in p.stderr


@pytest.mark.ros
def test_a_control_that_reaches_the_meter_after_its_state_was_digested_keeps_its_state(ros):
    # the meter's control reader can match the monitor's writer late (three processes):
    # the latched u0 then arrives after state 0 was digested; its event state must not be NaN
    r = ros(params=["wait_for_subscribers:=1"])
    meter = r.add(TrafficMeter(context=r.ctx))
    probe = r.node("probe")
    spub = probe.create_publisher(JointState, topics.STATE.name, topics.STATE.qos)
    cpub = probe.create_publisher(JointState, topics.CONTROL.name, topics.CONTROL.qos)
    r.spin_until(lambda: spub.get_subscription_count() >= 1 and
                 cpub.get_subscription_count() >= 1, what="the meter's readers")
    x0 = np.array([40.0, 20.0, 0.0])
    spub.publish(state_msg(("d", "v", "a"), 0, x0))
    spub.publish(state_msg(("d", "v", "a"), 10_000_000, x0 + 0.1))
    r.spin_until(lambda: len(meter.books.pending) == 2, what="two states")
    meter.books.digest()                                 # state 0 is in the books ...
    cpub.publish(control_msg(("u",), 0, np.array([0.5])))   # ... before its control
    r.spin_until(lambda: len(meter.books.ctl_stamps) == 1, what="the control")
    np.testing.assert_array_equal(meter.result().event_states, [x0])


@pytest.mark.ros
def test_a_plant_that_leaves_before_its_final_records_ends_the_run_incomplete(ros):
    # a saturated link: the plant is done and gone, its last samples and its run record
    # never arrive; the meter must still end (settle_timeout after the writer left)
    r = ros(params=["wait_for_subscribers:=1", "settle_timeout:=0.5", "t_end:=1.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    probe = r.node("plant_stand_in")
    pub = probe.create_publisher(JointState, topics.STATE.name, topics.STATE.qos)
    r.spin_until(lambda: pub.get_subscription_count() >= 1, what="the meter's reader")
    for k in range(3):
        pub.publish(state_msg(("d", "v", "a"), k * 10_000_000, np.array([40.0, 20.0, 0.0])))
    r.spin_until(lambda: meter.books.states_received == 3, what="three states")
    probe.destroy_publisher(pub)
    r.spin_until(lambda: meter.finished, what="the meter giving up")
    res = meter.result()
    assert meter.books.timed_out and res.status == "incomplete"
    assert res.dds.missing.states == 98                  # samples 3..100 of t_end 1 s
