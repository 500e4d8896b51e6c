"""Bad input, faults and Zeno over DDS: each case has a defined, asserted outcome."""
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from conftest import spin_until
from lyapet_plant_sim.plant_sim_node import PlantSim
from lyapet_plant_sim.ros_io import (QOS_CONTROL_PUB, QOS_CONTROL_SUB_METER, QOS_STATE,
                                     TOPIC_CONTROL, TOPIC_STATE, control_msg, diagnostic_values,
                                     state_msg, time_to_ns, to_ns)
from lyapet_ros.runner import RunOptions, compare_with_reference, run_dds
from lyapet_ros.scenario import load_scenario, strategy_for
from lyapet_ros.simulate import SimConfig, simulate
from lyapet_ros.traffic_meter_node import TrafficMeter
from lyapet_ros.trigger_monitor_node import TriggerMonitor

CONFIG = Path(__file__).resolve().parents[1] / "config"
BIN = Path(sys.executable).parent
NAMES = ("d", "v", "a")


class Ros:
    """An isolated Context with one executor; nodes are destroyed at the end."""

    def __init__(self, domain_id, config="acc_distance", params=()):
        self.ctx = Context()
        args = ["--ros-args", "--params-file", str(CONFIG / f"{config}.yaml")]
        for p in params:
            args += ["-p", p]
        rclpy.init(args=args, context=self.ctx, domain_id=domain_id)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    def remove(self, node):
        self.ex.remove_node(node)
        node.destroy_node()
        self.nodes.remove(node)

    def spin_until(self, pred, timeout=60.0, what="condition"):
        spin_until(self.ex, pred, timeout, what)

    def close(self):
        for n in list(self.nodes):
            self.remove(n)
        self.ex.shutdown()
        self.ctx.try_shutdown()


@pytest.fixture
def ros(domain_id):
    made = []

    def make(*a, **k):
        r = Ros(domain_id, *a, **k)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


def test_sim_reset_reinitialises_and_reordered_samples_are_rejected(ros):
    r = ros()
    mon = r.add(TriggerMonitor(context=r.ctx))
    probe = r.add(rclpy.create_node("probe", context=r.ctx))
    got = []
    probe.create_subscription(JointState, TOPIC_CONTROL, got.append, QOS_CONTROL_SUB_METER)
    pub = probe.create_publisher(JointState, TOPIC_STATE, QOS_STATE)
    r.spin_until(lambda: pub.get_subscription_count() >= 1, what="discovery")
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


def test_plant_holds_the_last_valid_control(ros):
    r = ros(params=["plant_sim:u_min:=[-3.0]", "plant_sim:u_max:=[3.0]",
                    "wait_for_subscribers:=1"])
    plant = r.add(PlantSim(context=r.ctx))
    # named like the configured controller, so only the content is judged here
    ctl = r.add(rclpy.create_node("trigger_monitor", context=r.ctx))
    pub = ctl.create_publisher(JointState, TOPIC_CONTROL, QOS_CONTROL_PUB)
    health = []
    ctl.create_subscription(DiagnosticArray, "/diagnostics",
                            lambda m: health.extend(m.status), 10)
    r.spin_until(lambda: pub.get_subscription_count() >= 1 and
                 plant.count_subscribers("/diagnostics") >= 1, what="discovery")
    pub.publish(control_msg(("u",), 0, np.array([1.25])))
    r.spin_until(lambda: plant.controls_applied == 1, what="a valid control")
    msgs = [control_msg(("u",), 0, np.array([v])) for v in (math.nan, math.inf, 7.0, -3.5)]
    msgs.append(control_msg(("u",), 0, np.array([0.5])))
    msgs[-1].effort = [0.5, 0.5]                               # wrong size
    for i, m in enumerate(msgs, 1):     # one at a time: the plant keeps only the latest
        pub.publish(m)
        r.spin_until(lambda: sum(plant.controls_rejected.values()) == i, what="a rejection")
    assert plant.controls_rejected == {"non_finite": 2, "out_of_limits": 2, "wrong_size": 1}
    assert plant.u.tolist() == [1.25] and plant.controls_applied == 1
    # each rejection is one WARN status on /diagnostics carrying every counter
    r.spin_until(lambda: len(health) == 5, what="the health records")
    assert {st.level for st in health} == {DiagnosticStatus.WARN}
    assert [st.message for st in health] == [
        f"control rejected: {k}" for k in ("non_finite", "non_finite", "out_of_limits",
                                           "out_of_limits", "wrong_size")]
    last = diagnostic_values(health[-1])
    assert last["rejected.non_finite"] == "2" and last["rejected.wrong_size"] == "1"
    assert last["controls_applied"] == "1" and last["u"] == "1.25"


@pytest.mark.parametrize("graph", [
    lambda topic: [],                                          # matched, not listed yet
    lambda topic: [SimpleNamespace(node_name="_NODE_NAME_UNKNOWN_", node_namespace="/")],
], ids=["matched-before-listed", "name-unknown"])
def test_control_from_a_writer_the_graph_has_not_named_is_held_then_applied(ros, graph):
    r = ros(params=["wait_for_subscribers:=1"])
    plant = r.add(PlantSim(context=r.ctx))
    ctl = r.add(rclpy.create_node("trigger_monitor", context=r.ctx))
    pub = ctl.create_publisher(JointState, TOPIC_CONTROL, QOS_CONTROL_PUB)
    r.spin_until(lambda: pub.get_subscription_count() >= 1, what="discovery")
    plant.get_publishers_info_by_topic = graph        # the graph lags behind DDS matching
    pub.publish(control_msg(("u",), 0, np.array([1.25])))
    r.spin_until(lambda: plant.controls_held >= 1, what="the held control")
    assert plant.controls_applied == 0 and plant.u.tolist() == [0.0]
    del plant.get_publishers_info_by_topic           # the graph catches up
    r.spin_until(lambda: plant.controls_applied == 1, what="the retried control")
    assert plant.u.tolist() == [1.25] and plant.controls_rejected == {} and plant.controls_held == 1


def test_rogue_publisher_never_reaches_the_integrator(ros):
    r = ros(params=["clock_mode:=realtime", "real_time_factor:=10.0", "t_end:=4.0",
                    "wait_for_subscribers:=2"])
    rogue = r.add(rclpy.create_node("rogue", context=r.ctx))
    rpub = rogue.create_publisher(JointState, TOPIC_CONTROL, QOS_CONTROL_PUB)
    r.add(TrafficMeter(context=r.ctx))
    r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    applied = []
    orig = plant.prop.flow
    plant.prop.flow = lambda x, u, t0: (applied.append(float(u[0])), orig(x, u, t0))[1]
    sent = [0]

    def send():
        rpub.publish(control_msg(("u",), 0, np.array([99.0])))
        sent[0] += 1
    rogue.create_timer(0.02, send)
    r.spin_until(lambda: plant.done and sent[0] > 20, timeout=120, what="the run")
    assert plant.rogue_publishers == {"/rogue"}
    assert plant.controls_rejected.get("foreign_publisher", 0) >= 1
    assert 99.0 not in applied                       # not one rogue value was integrated


def test_monitor_restart_mid_run(ros):
    r = ros(params=["clock_mode:=realtime", "real_time_factor:=5.0", "t_end:=30.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: mon.published >= 3 and plant.t_of(plant.k) > 15.0, timeout=120,
                 what="events before the outage")
    before, u_before = mon.published, plant.u.copy()
    r.remove(mon)                                     # killed
    k0 = plant.k
    r.spin_until(lambda: plant.k > k0 + 100, what="the plant running alone")
    assert plant.u.tolist() == u_before.tolist()     # held the last control meanwhile
    outage_start = plant.t_of(k0)
    mon2 = r.add(TriggerMonitor(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.complete, timeout=120, what="the end")
    rep = meter.report()
    assert mon2.loop.t_start > outage_start          # a fresh t0 on its first sample
    sessions = rep["monitor_sessions"]
    assert len(sessions) == 2
    assert sessions[0]["published"] == before
    assert sessions[1]["first_event_s"] == pytest.approx(mon2.loop.t_start)
    assert sessions[0]["outage_after_s"] > 100 * 0.01
    assert rep["messages"]["control"] == before + mon2.published == rep["monitor_published"]
    assert rep["tally_complete"]


class ProbedPlant(PlantSim):
    """A plant that records (its sample index, (stamp ns, u)) of every control received."""

    def __init__(self, **kw):
        self.received = []
        super().__init__(**kw)

    def _on_control(self, msg):
        self.received.append((self.k, (time_to_ns(msg.header.stamp), tuple(msg.effort))))
        super()._on_control(msg)


def test_plant_restart_gets_the_last_control_and_the_loop_continues(ros):
    # acc_speed: the first event after t0 is at 1.55 s, so the last control of the first
    # plant's run (stamped > 0) cannot be mistaken for the restarted monitor's fresh u0
    r = ros(config="acc_speed", params=["t_end:=6.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 200 and mon.loop.n >= 1, what="the first plant")
    r.remove(plant)
    last = (to_ns(mon.loop.t_n), mon.loop.u_n)
    assert last[0] > 0
    plant2 = ProbedPlant(context=r.ctx)
    applied = []
    orig = plant2.prop.flow
    plant2.prop.flow = lambda x, u, t0: (applied.append((plant2.k, tuple(u.tolist()))),
                                         orig(x, u, t0))[1]
    r.add(plant2)
    # transient local: the writer's history arrives first, in order, and ends with its last
    # control; then the new run's controls start again from t = 0
    r.spin_until(lambda: len(plant2.received) >= 2, what="the latched history")
    stamps = [s_ns for _, (s_ns, _) in plant2.received]
    i = next((j for j in range(len(stamps) - 1) if stamps[j + 1] < stamps[j]), len(stamps) - 1)
    k_arrival, got = plant2.received[i]
    assert got == last and stamps[:i + 1] == sorted(stamps[:i + 1])
    r.spin_until(lambda: plant2.done and meter.complete, timeout=120, what="the loop")
    if k_arrival < 0:
        # landed before the first sample: held from the start, replaced by the fresh u0
        assert [u for k, u in applied if k < 0][-1] == last[1]
    else:
        # the new run had started: stamped after its next sample, refused, never integrated
        assert plant2.controls_rejected["future_stamp"] >= 1
    assert mon.resets == 1 and plant2.samples_published == 601
    assert meter.report()["tally_complete"]


def test_a_meter_that_lags_the_whole_run_still_receives_every_state(ros):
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
        assert meter.states == []
        spin_until(late, lambda: meter.complete, what="the meter catching up")
        rep = meter.report()
        assert rep["messages"]["state"] == plant.samples_published == 2001
        assert rep["tally_complete"] and rep["decay"]["n_checked"] == 2001
    finally:
        late.remove_node(meter)
        meter.destroy_node()
        late.shutdown()


def test_relay_is_transparent_and_deterministic(domain_id):
    scen = load_scenario("acc_speed").with_overrides(t_end=10.0)
    ov = {"t_end": 10.0}
    direct = run_dds(scen, RunOptions(domain_id=domain_id, overrides=ov))
    clean = run_dds(scen, RunOptions(domain_id=domain_id, overrides=ov,
                                     relay={"loss": 0.0, "delay": 0.0, "seed": 1}))
    assert compare_with_reference(clean, direct)["identical"]
    lossy = [run_dds(scen, RunOptions(domain_id=domain_id, overrides=ov,
                                      relay={"loss": 0.1, "delay": 0.05, "seed": 3}))
             for _ in range(2)]
    assert compare_with_reference(lossy[0], lossy[1])["identical"]
    assert lossy[0]["nodes"]["lossy_relay"]["dropped"] == lossy[1]["nodes"]["lossy_relay"][
        "dropped"] > 0
    for rep in (clean, *lossy):
        assert rep["tally_complete"]
    # a 50 ms control delay breaks the certificate, and the monitor says when and by how much
    cv = lossy[0]["nodes"]["trigger_monitor"]["certificate_violations"]
    assert cv and cv[0][1] > 1.0 and 0.0 < cv[0][0] <= 10.0


def test_zeno_over_dds_dwell_violations_are_deferred_and_counted(domain_id):
    scen = load_scenario("rotation_zeno").with_overrides(min_inter_event=0.03)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides={"min_inter_event": 0.03}))
    mon = rep["nodes"]["trigger_monitor"]
    assert mon["dwell_violations"] > 10 and rep["tally_complete"]
    assert min(np.diff(rep["event_times"])) >= 0.03 - 1e-9
    d = scen.make_design()
    r = simulate(d, scen.x0, SimConfig(t_end=3.0, sample_period=0.01),
                 strategy_for(d, scen.x0, scen.monitor, 3.0))
    np.testing.assert_allclose(rep["event_times"], r.event_times, atol=1e-9)


def test_malformed_params_yaml_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    sigma: [0.9\n    model: acc\n")
    for script in ("plant_sim", "trigger_monitor", "traffic_meter"):
        p = subprocess.run([str(BIN / script), "--ros-args", "--params-file", str(bad)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2
        assert f"{script}: error: {bad}:4: malformed params YAML" in p.stderr
