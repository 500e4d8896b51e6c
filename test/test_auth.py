"""Only the controller steers the plant (issue 12): every attack of the issue against a
signed lockstep run. In each, no forged message is applied, the run's controls equal the
offline sampled reference exactly, the tally closes and every rejection is counted by kind.
"""
import copy
import json
import os
import struct
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.auth import NO_RUN, AuthError, Key, Signer, new_session, write_key
from lyapet_plant_sim.wire.codec import state_msg, time_to_ns
from lyapet_plant_sim.wire.signing import MessageAuth, joint_body
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario

from conftest import SIGNED_T_END as T_END

OTHER_RUN = Key(b"the key of another lyapet run..!")


def forge(kind, names, stamp_ns, values, field, topic, kid):
    """A message as an attacker without the key can make it: no tag, another key's tag,
    or this run's (public) key id with a made-up MAC."""
    msg = JointState(name=list(names))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    setattr(msg, field, [float(x) for x in values])
    if kind == "foreign_key":
        body = joint_body(stamp_ns, msg.name, msg.position, msg.velocity, msg.effort)
        msg.header.frame_id = Signer(OTHER_RUN, topic, new_session(0)).sign(
            body, time.time_ns())
    elif kind == "made_up_mac":
        other = Signer(OTHER_RUN, topic, new_session(0)).sign(b"", time.time_ns())
        msg.header.frame_id = other.replace(OTHER_RUN.kid, kid, 1)
    return msg


def wait_all_rejected(r, node, topic, expected, what):
    def got():
        return node.auth.stats()["rejected"].get(topic, {})
    r.spin_until(lambda: sum(got().values()) >= sum(expected.values()), what=what)
    assert got() == expected


KINDS = ("unauthenticated", "foreign_key", "made_up_mac")


@pytest.mark.ros
@pytest.mark.parametrize("namespace", ["/", "/evil"])
def test_forged_controls_stamped_like_real_states_are_never_applied(
        ros, key, namespace, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue = r.add(rclpy.create_node("trigger_monitor", namespace=namespace, context=r.ctx))
    pub = rogue.create_publisher(JointState, "/control", topics.CONTROL.qos)
    sent = {k: 0 for k in KINDS}

    def on_state(s):                     # a control for every state, 4 m/s^2, as it was
        kind = KINDS[sum(sent.values()) % 3]
        pub.publish(forge(kind, ("u",), time_to_ns(s.header.stamp), [4.0], "effort",
                          "control", key[1].kid))
        sent[kind] += 1
    rogue.create_subscription(JointState, "/state", on_state, topics.STATE.qos)
    diags = []
    rogue.create_subscription(DiagnosticArray, "/diagnostics", diags.append,
                              topics.QOS_DIAGNOSTICS)
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    expected = {"unauthenticated": sent["unauthenticated"],
                "bad_signature": sent["foreign_key"] + sent["made_up_mac"]}
    wait_all_rejected(r, plant, "control", expected, "every forged control at the plant")
    # on /diagnostics: WARN health records (at most 10 a second per kind), one ERROR for
    # the other key (cross-talk), a WARN (not an ERROR) for the second writer
    statuses = [(st.name, st.level, st.message) for d in diags for st in d.status]
    for kind in expected:
        assert ("plant_sim: health", b"\x01", f"control rejected: {kind}") in statuses
    assert [s for s in statuses if s[1] == b"\x02"] == [(
        "plant_sim: authentication", b"\x02", "cross-talk: messages on 'control' signed with "
        f"another key ({OTHER_RUN.kid}): another lyapet run on this ROS domain? They are "
        "rejected, never used")]
    assert len(statuses) < sum(expected.values()) / 4     # rate-limited (Burst, below)
    assert all(u != (4.0,) for _, _, u in plant.applied)
    rep = assert_clean(meter, plant, mon)
    wait_all_rejected(r, meter, "control", expected, "every forged control at the meter")
    assert plant.auth.stats()["foreign_keys"] == {OTHER_RUN.kid: sent["foreign_key"]}
    assert f"{namespace.rstrip('/')}/trigger_monitor" in plant.gate.rogues or \
        plant.gate.rogues == set()       # same name as the controller: only the tag tells
    assert sum(sent.values()) == plant.k_final + 1 and rep.dds.cross_talk == {
        OTHER_RUN.kid: sent["foreign_key"]}


@pytest.mark.ros
def test_fake_states_neither_reset_nor_steer_the_controller(ros, key, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue = r.node("fake_plant")
    pub = rogue.create_publisher(JointState, "/state", topics.STATE.qos)
    r.spin_until(lambda: pub.get_subscription_count() >= 2, what="monitor and meter")
    sent = {k: 0 for k in KINDS}

    mine = set()                          # the fakes come back to the rogue too

    def fake(kind, stamp_ns, x):
        msg = forge(kind, ("d", "v", "a"), stamp_ns, x, "position", "state", key[1].kid)
        mine.add(msg.header.frame_id)
        pub.publish(msg)
        sent[kind] += 1
    for kind in KINDS:                    # a fake start: far away, stamp 0
        fake(kind, 0, [100.0, 20.0, 0.0])

    def between(s):                       # a plausible state 5 ms after each real one
        d, v, a = s.position
        fake(KINDS[sum(sent.values()) % 3], time_to_ns(s.header.stamp) + 5_000_000,
             [d + 50.0, v - 5.0, a])
    rogue.create_subscription(JointState, "/state", lambda s: None if
                              s.header.frame_id in mine else between(s), topics.STATE.qos)
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    expected = {"unauthenticated": sent["unauthenticated"],
                "bad_signature": sent["foreign_key"] + sent["made_up_mac"]}
    r.spin_until(lambda: sum(mon.rejected.values()) >= sum(expected.values()),
                 what="every fake state at the monitor")
    assert mon.rejected == expected and mon.resets == 0
    rep = assert_clean(meter, plant, mon)
    assert rep.dds.messages.state == plant.k_final + 1          # no fake one booked
    assert rep.dds.foreign["state"] == expected
    assert sum(sent.values()) == 3 + plant.k_final + 1 and rep.max_ratio <= 1.0 + 1e-9


@pytest.mark.ros
@pytest.mark.parametrize("durability", [DurabilityPolicy.VOLATILE,
                                        DurabilityPolicy.TRANSIENT_LOCAL])
def test_a_second_control_writer_neither_stalls_lockstep_nor_refuses_the_controller(
        ros, key, durability, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
    silent = r.node("silent").create_publisher(JointState, "/control", qos)   # from the start
    late, sent = r.node("rogue"), [0]
    late_pub = [None]

    def on_state(s):
        k = plant.k
        if k == 500:                                     # a writer joins mid-run ...
            late_pub[0] = late.create_publisher(JointState, "/control", qos)
        if late_pub[0] is not None and k < 1200:
            late_pub[0].publish(forge("unauthenticated", ("u",), time_to_ns(s.header.stamp),
                                      [4.0], "effort", "control", key[1].kid))
            sent[0] += 1
        if k == 1200 and late_pub[0] is not None:        # ... and leaves again
            late.destroy_publisher(late_pub[0])
            late_pub[0] = None
    late.create_subscription(JointState, "/state", on_state, topics.STATE.qos)
    r.spin_until(lambda: plant.done and meter.finished, what="the run, never stalled")
    volatile = durability == DurabilityPolicy.VOLATILE
    assert silent.get_subscription_count() == (0 if volatile else 2)    # plant and meter
    assert_clean(meter, plant, mon)
    assert "/silent" in plant.gate.rogues                # reported, not obeyed
    delivered = plant.auth.stats()["rejected"].get("control", {})
    if volatile:                                         # cannot match a transient-local
        assert delivered == {}                           # reader: nothing arrives at all
    else:
        wait_all_rejected(r, plant, "control", {"unauthenticated": sent[0]}, "rejections")
    assert sent[0] == 700


@pytest.mark.ros
def test_two_runs_on_one_domain_are_cross_talk_to_each_other(
        ros, key, tmp_path, signed_run, assert_clean, spin_until):
    other_file = tmp_path / "other.key"
    other_key = write_key(other_file)
    a, (meter_a, mon_a, plant_a) = signed_run(ros, key[0])
    b, (meter_b, mon_b, plant_b) = signed_run(ros, other_file)

    def both_done():                                     # one thread, both runs, in turn
        b.ex.spin_once(timeout_sec=0.002)
        return all(p.done and m.finished for p, m in ((plant_a, meter_a), (plant_b, meter_b)))
    spin_until(a.ex, both_done, timeout=120, what="both runs", step=0.002)
    runs = ((meter_a, plant_a, mon_a, other_key, plant_b), (meter_b, plant_b, mon_b, key[1],
                                                            plant_a))
    for meter, plant, mon, other, other_plant in runs:
        rep = assert_clean(meter, plant, mon)
        assert set(rep.dds.cross_talk) == {other.kid}
        # the other run's states reached this meter (all but those sent before its reader
        # matched) and none was booked (assert_clean: K + 1 states)
        foreign = rep.dds.foreign["state"]
        assert set(foreign) == {"bad_signature"}
        assert other_plant.k_final // 2 < foreign["bad_signature"] <= other_plant.k_final + 1 + \
            other_plant.resends
        p = plant.auth.stats()
        assert set(p["foreign_keys"]) == {other.kid}
        assert p["rejected"]["control"] == {"bad_signature": mon.published}
        assert set(mon.rejected) == {"bad_signature"} and mon.resets == 0


@pytest.mark.ros
def test_a_replayed_or_tampered_genuine_control_is_rejected(ros, key, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue = r.node("recorder")
    pub = rogue.create_publisher(JointState, "/control", topics.CONTROL.qos)
    captured, sent = [], {"replayed": 0, "bad_signature": 0}

    def on_control(c):
        if c.header.frame_id.startswith("lyapet") and not captured:
            captured.append(copy.deepcopy(c))
    rogue.create_subscription(JointState, "/control", on_control, topics.CONTROL.qos)

    def on_state(s):
        if not captured or plant.k % 50:
            return
        pub.publish(captured[0])                              # the genuine message again
        tampered = copy.deepcopy(captured[0])
        tampered.effort = [tampered.effort[0] + 0.5]          # its tag, another value
        pub.publish(tampered)
        sent["replayed"] += 1
        sent["bad_signature"] += 1
    rogue.create_subscription(JointState, "/state", on_state, topics.STATE.qos)
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    wait_all_rejected(r, plant, "control", sent, "the replays at the plant")
    assert sent["replayed"] == plant.k_final // 50
    assert_clean(meter, plant, mon)
    assert plant.auth.stats()["foreign_keys"] == {}           # the right key, misused


@pytest.mark.ros
def test_a_flood_of_10000_forged_controls_changes_nothing(ros, key, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue = r.node("flood")                  # a writer deep enough to deliver every one
    pub = rogue.create_publisher(JointState, "/control", QoSProfile(
        depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    template = forge("made_up_mac", ("u",), 10_000_000, [4.0], "effort", "control",
                     key[1].kid)
    sent = [0]

    def burst():
        for _ in range(min(250, 10_000 - sent[0])):
            pub.publish(template)
            sent[0] += 1
    rogue.create_timer(0.01, burst)
    r.spin_until(lambda: plant.done and meter.finished and sent[0] == 10_000, what="the run")
    rep = assert_clean(meter, plant, mon)
    # every forged message DDS delivered was rejected as such; DDS itself drops what does
    # not fit a reader's queue (5,000 samples), the writer's problem, not the plant's
    for node in (plant, meter):
        got = node.auth.stats()["rejected"]["control"]
        assert set(got) == {"bad_signature"} and 1000 <= got["bad_signature"] <= 10_000
        assert node.auth.verifiers["control"].accepted == rep.n_events
    print("flood delivered", plant.auth.stats()["rejected"], meter.auth.stats()["rejected"])


@pytest.mark.ros
def test_a_second_monitor_with_the_key_ends_the_run_failed_with_a_conflict(ros, key, signed_run):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    mon2 = r.add(TriggerMonitor(context=r.ctx, cli_args=[
        "--ros-args", "-r", "__node:=trigger_monitor_2"]))
    r.spin_until(lambda: plant.done and meter.finished, what="the run, ended")
    stats = plant.auth.stats()
    sessions = {mon.auth.session, mon2.auth.session}
    assert len(stats["second_sessions"]) == 1 and set(stats["second_sessions"]) < sessions
    assert plant.failed.startswith("conflict on 'control'") or plant.failed.startswith(
        "conflict on 'sim_sync'")
    assert plant.k < plant.k_final                            # stopped at once, not at t_end
    rep = meter.result()
    assert rep.status == "failed" and rep.dds.failure == f"plant_sim: {plant.failed}"
    # until then both monitors computed the same controls: every control applied is the
    # reference's control of its stamp
    ref = load_scenario("acc_distance").with_overrides(t_end=T_END).reference()
    by_stamp = dict(zip(np.round(ref.event_times * 1e9).astype(np.int64).tolist(),
                        ref.controls[:, 0].tolist()))
    assert all(u == (by_stamp[s],) for _, s, u in plant.applied)


@pytest.mark.ros
def test_a_restarted_monitor_is_accepted_and_its_old_session_is_not(ros, key, signed_run):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue = r.node("recorder")
    pub = rogue.create_publisher(JointState, "/control", topics.CONTROL.qos)
    captured = []
    rogue.create_subscription(JointState, "/control", lambda c: captured.append(c),
                              topics.CONTROL.qos)
    r.spin_until(lambda: mon.published >= 5, what="five events")
    r.remove(mon)                                              # killed ...
    mon2 = r.add(TriggerMonitor(context=r.ctx))                # ... and restarted
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    assert plant.auth.verifiers["control"].current == mon2.auth.session
    old = [c for c in captured if mon.auth.session in c.header.frame_id]
    for c in old:
        pub.publish(c)
    wait_all_rejected(r, plant, "control", {"replayed": len(old)}, "the old session")
    assert len(old) >= 5 and plant.auth.stats()["second_sessions"] == []


@pytest.mark.ros
def test_a_key_file_others_can_read_is_refused_by_name(ros, key, tmp_path, lyapet, one_line_exit_2):
    os.chmod(key[0], 0o644)
    r = ros(params=[f"auth_key_file:={key[0]}"])
    with pytest.raises(Exception, match="auth_key_file.*only its owner.*0644"):
        PlantSim(context=r.ctx)
    p = lyapet("run", "acc_distance", "--t-end", "1", "--auth-key-file", str(key[0]))
    one_line_exit_2(p, "auth_key_file")


@pytest.mark.slow
def test_without_a_key_one_warning_and_the_report_says_unauthenticated(tmp_path, lyapet):
    out = tmp_path / "r.json"
    p = lyapet("run", "acc_distance", "--t-end", "2", "--no-auth", "--json", str(out))
    assert p.returncode == 0, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if "NOT authenticated" in ln]
    assert len(warnings) == 3                                  # one per node
    assert json.loads(out.read_text())["dds"]["authenticated"] is False


@pytest.mark.ros
def test_state_messages_stay_plain_joint_states(ros, key):
    """The tag is in header.frame_id: the message is an ordinary JointState to any tool."""
    x = np.array([40.0, 20.0, 0.0])
    msg = state_msg(("d", "v", "a"), 10_000_000, x)
    r = ros(params=[f"auth_key_file:={key[0]}"])
    a = MessageAuth(r.node("signer"), str(key[0]))
    a.sign(topics.STATE, msg)
    assert msg.header.frame_id.startswith(f"lyapet-hmac3:{key[1].kid}:{NO_RUN}:{a.session}:")
    assert list(msg.position) == x.tolist() and struct.calcsize("<d") == 8


@pytest.mark.ros
def test_without_a_key_a_foreign_control_still_ends_in_a_report(ros, tmp_path):
    """Unauthenticated, the meter cannot tell a foreign control from the monitor's: the
    tally does not close, and the run still ends (settle_timeout) with its report."""
    out = tmp_path / "report.json"
    r = ros(params=[f"t_end:={T_END}", "settle_timeout:=1.0", f"report:={out}"])
    meter, mon, plant = (r.add(TrafficMeter(context=r.ctx)), r.add(TriggerMonitor(
        context=r.ctx)), r.add(PlantSim(context=r.ctx)))
    rogue = r.node("rogue")
    r.spin_until(lambda: plant.k >= 100, what="the run under way")
    pub = rogue.create_publisher(JointState, "/control", topics.CONTROL.qos)
    pub.publish(forge("unauthenticated", ("u",), 1_000_000_000, [0.0], "effort", "control",
                      ""))
    r.spin_until(lambda: len(meter.books.ctl_stamps) > mon.published, what="the meter fooled")
    rogue.destroy_publisher(pub)          # unauthenticated, the plant holds while it exists
    r.spin_until(lambda: plant.done and meter.report_written, what="the report")
    rep = json.loads(out.read_text())
    assert rep["dds"]["authenticated"] is False and meter.books.timed_out
    assert rep["status"] == "incomplete" and rep["dds"]["tally_complete"] is False
    assert rep["dds"]["messages"]["control"] == mon.published + 1


@pytest.mark.ros
def test_a_key_from_keygen_signs_a_three_process_run(tmp_path, domain_id, lyapet, one_line_exit_2):
    f, out = tmp_path / "k", tmp_path / "r.json"
    p = lyapet("keygen", str(f))
    assert p.returncode == 0 and os.stat(f).st_mode & 0o777 == 0o600
    one_line_exit_2(lyapet("keygen", str(f)), "a file that does not exist yet")
    p = lyapet("run", "acc_distance", "--t-end", "5", "--processes", "--auth-key-file",
               str(f), "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["dds"]["authenticated"] and rep["dds"]["tally_complete"]
    assert {n["auth"]["authenticated"] for n in rep["dds"]["nodes"].values()} == {True}
    assert rep["comparison"]["check"]["identical"]


@pytest.mark.ros
def test_a_restarted_plant_is_a_new_session_the_monitor_follows(ros, key, signed_run):
    r, (meter, mon, plant) = signed_run(ros, key[0], "clock_mode:=realtime",
                                        "real_time_factor:=5.0")
    r.spin_until(lambda: plant.k > 100, what="the first plant under way")
    old = plant.auth.session
    r.remove(plant)                                             # killed ...
    plant2 = r.add(PlantSim(context=r.ctx))                     # ... and restarted
    r.spin_until(lambda: plant2.done and mon.resets == 1, what="the second run")
    v = mon.auth.verifiers["state"]
    assert v.current == plant2.auth.session != old
    # the second plant's first samples were held until the first had been silent for the
    # handover time (a restart, not a second live plant)
    assert set(mon.rejected) <= {"pending_session"} and plant2.failed is None
    # the controller's latched history answers the first plant: never applied to the
    # second (signed before it started, or answering another session), and no conflict
    refused = plant2.auth.stats()["rejected"].get("control", {})
    assert set(refused) <= {"replayed", "other_session"}
    assert plant2.gate.applied >= 1 and plant2.applied[0][1] == 0    # the fresh u0


def test_health_records_are_rate_limited_per_kind():
    from lyapet_plant_sim.wire.diagnostics import Burst
    b = Burst(n=10, window_ns=1_000_000_000)
    sent = [b.allow(kind, t) for t in range(0, 2_000_000_000, 1_000_000)
            for kind in ("unauthenticated", "bad_signature")]       # 2,000 of each in 2 s
    assert sum(sent) == 2 * 2 * 10                                   # 10 per kind per second
    assert b.allow("replayed", 0) and b.allow("unauthenticated", 2_000_000_000)


@pytest.mark.ros
def test_one_vehicles_state_is_a_bad_signature_on_another_vehicles_topic(ros, key):
    """A fleet shares one key; the namespace is inside every tag (``/car1/state``), so a
    state of /car1 replayed on /car2/state does not verify, while /car1's own does."""
    msg = state_msg(("d", "v", "a"), 10_000_000, np.array([40.0, 20.0, 0.0]))
    r = ros(params=[f"auth_key_file:={key[0]}"])
    car1, car2, car1_reader = (MessageAuth(r.add(rclpy.create_node(
        n, namespace=ns, context=r.ctx)), str(key[0])) for n, ns in (
        ("plant", "/car1"), ("monitor", "/car2"), ("monitor", "/car1")))
    assert car1.signed_name(topics.STATE) == "/car1/state"
    assert car1.signed_name(topics.DIAGNOSTICS) == "/diagnostics"
    car1.sign(topics.STATE, msg)
    assert car1_reader.verify(topics.STATE, msg).session == car1.session
    with pytest.raises(AuthError) as e:
        car2.verify(topics.STATE, msg)
    assert e.value.kind == "bad_signature"


@pytest.mark.ros
def test_on_a_signed_run_sigma_is_read_only_unless_the_params_file_allows_changes(ros, key):
    """The parameter services are not authenticated: on a signed run nothing on the domain
    may change what the guarantee rests on, unless the params file says so."""
    from rclpy.parameter import Parameter
    r1 = ros(params=[f"auth_key_file:={key[0]}"])
    mon = r1.add(TriggerMonitor(context=r1.ctx))
    res = mon.set_parameters([Parameter("sigma", value=1e-9)])[0]
    assert not res.successful and "read-only" in res.reason
    assert mon.config.sigma == mon.get_parameter("sigma").value == 0.9
    r = ros(params=[f"auth_key_file:={key[0]}", "allow_runtime_changes:=true"])
    mon2 = r.add(TriggerMonitor(context=r.ctx))
    assert mon2.set_parameters([Parameter("sigma", value=0.5)])[0].successful
    assert mon2.config.sigma == 0.5
