"""No unauthenticated message can crash, blind or steer a run (issue 17, items 1-4): each
attack on a real signed lockstep run. In every one the run is complete, its controls equal
the offline sampled reference exactly, every forged message is counted by kind at each
node that received it, and no callback raised. Memory and time under these floods are
measured by ``scripts/bench --only attacks``, not here."""
import json
import subprocess

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.plant_loop import SampledPlant
from lyapet_plant_sim.core.sampling import to_ns
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.auth import NO_PEER, NO_RUN, TAG_LENGTH, Key
from lyapet_plant_sim.wire.codec import JointStateLayout, time_to_ns
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference

from conftest import BIN
from conftest import SIGNED_T_END as T_END

pytestmark = [pytest.mark.ros]

STATE_NAMES = ("d", "v", "a")
DEEP = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)


def frame(names, stamp_ns: int, frame_id: bytes, values, field: str = "position") -> bytes:
    """A JointState's CDR bytes, with any frame id bytes, as any writer can put them on the
    wire."""
    return JointStateLayout(names, field, frame_id_length=len(frame_id)).frame(
        stamp_ns, frame_id, np.asarray(values, dtype="<f8").tobytes())


def non_ascii_tags(kid: str) -> list[bytes]:
    """Tags with the run's public key id and a MAC that is not hex ASCII: 32 'é' (122
    characters, 154 bytes: not the plant's layout) and 16 (122 bytes: the plant's layout,
    read on the fast path), as issue 17 found them crashing ``hmac.compare_digest``."""
    head = f"lyapet-hmac3:{kid}:{NO_RUN}:{'0' * 16}:{'0' * 15}1:{NO_PEER}:"
    return [(head + "é" * 32).encode(), (head + "é" * 16).encode()]


def rogue_publishers(r):
    """Raw writers on state and control (deep, so that DDS delivers all they send)."""
    rogue = r.node("rogue")
    return (rogue, rogue.create_publisher(JointState, "/state", DEEP),
            rogue.create_publisher(JointState, "/control", topics.CONTROL.qos))


def counted(node_rejections: dict, topic: str) -> int:
    return sum(node_rejections.get(topic, {}).values())


def test_non_ascii_and_malformed_tags_are_bad_signatures_and_cost_nothing_else(
        ros, key, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue, state_pub, control_pub = rogue_publishers(r)
    tags = non_ascii_tags(key[1].kid) + [
        b"lyapet-hmac3:" + b"z" * (TAG_LENGTH - 13),            # right length, not hex
        b"lyapet-hmac3:" + key[1].kid.encode() + b":" + b"0" * 40]   # wrong length
    sent, forged = [0], {t.decode() for t in tags}

    def on_state(s):                  # a forged state and control beside every real state
        if s.header.frame_id in forged:
            return                    # its own forgery, back from the topic
        t = time_to_ns(s.header.stamp)
        tag = tags[sent[0] % len(tags)]
        state_pub.publish(frame(STATE_NAMES, t + 5_000_000, tag, [90.0, 10.0, 0.0]))
        control_pub.publish(frame(("u",), t, tag, [4.0], "effort"))
        sent[0] += 1
    rogue.create_subscription(JointState, "/state", on_state, topics.STATE.qos)
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    n = sent[0]
    r.spin_until(lambda: sum(mon.rejected.values()) >= n and counted(
        plant.auth.stats()["rejected"], "control") >= n, what="every forgery counted")
    assert mon.rejected == {"bad_signature": n} and mon.resets == 0
    assert plant.auth.stats()["rejected"]["control"] == {"bad_signature": n}
    rep = assert_clean(meter, plant, mon)
    r.spin_until(lambda: counted(meter.auth.stats()["rejected"], "state") >= n,
                 what="the meter's count")
    assert rep.dds.foreign["state"] == {"bad_signature": n}
    assert rep.dds.messages.state == plant.k_final + 1 and n >= plant.k_final + 1
    assert rep.dds.cross_talk == {}            # the right key id, a malformed MAC
    assert mon.callback_errors == plant.callback_errors == meter.callback_errors == {}


def test_a_recording_of_an_earlier_run_with_the_same_key_file_is_refused(
        ros, key, signed_run, assert_clean):
    """Run A is recorded; run B (same key file, the deployment case) gets the recording
    before its own plant starts, so the first session its monitor sees is the replayed
    one: every replayed state and control is refused as ``replayed``."""
    a, (meter_a, mon_a, plant_a) = signed_run(ros, key[0])
    recorder = a.node("recorder")
    states, controls = [], []
    recorder.create_subscription(JointState, "/state", states.append, topics.STATE.qos)
    recorder.create_subscription(JointState, "/control", controls.append,
                                 topics.CONTROL.qos)
    a.spin_until(lambda: plant_a.done and meter_a.finished, what="run A")
    a.spin_until(lambda: len(controls) == mon_a.published, what="run A recorded")
    a.close()
    # run B starts after run A ended; with no clock skew to allow (one host), every
    # message of A was signed before B's nodes started
    r = ros(params=[f"auth_key_file:={key[0]}", f"t_end:={T_END}", "auth_clock_skew:=0.0"])
    meter, mon = r.add(TrafficMeter(context=r.ctx)), r.add(TriggerMonitor(context=r.ctx))
    rogue, state_pub, control_pub = rogue_publishers(r)
    r.spin_until(lambda: state_pub.get_subscription_count() >= 2, what="B's readers")
    for m in states[:500]:
        state_pub.publish(m)
    r.spin_until(lambda: mon.rejected.get("replayed", 0) == 500, what="the replay refused")
    assert mon.published == 0 and mon.samples == 0          # nothing computed from it
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 10, what="B under way")
    for m in controls:                                      # and its controls to B's plant
        control_pub.publish(m)
    r.spin_until(lambda: plant.done and meter.finished, what="run B")
    r.spin_until(lambda: counted(plant.auth.stats()["rejected"], "control") >= len(controls),
                 what="the replayed controls refused")
    assert plant.auth.stats()["rejected"]["control"] == {"replayed": len(controls)}
    assert mon.rejected == {"replayed": 500}
    rep = assert_clean(meter, plant, mon)
    assert rep.dds.foreign["state"] == {"replayed": 500}


def assert_own_controls(plant, scen):
    """Every control the plant applied was U(x) of the plant's own state at its stamp:
    its trajectory replayed offline (the same SampledPlant) from x0 under the controls it
    applied, in lockstep order."""
    d = scen.design
    sim = SampledPlant(ZohPropagator(d.model, d.model_params), scen.x0, plant.run.sample_period)
    applied = list(plant.applied)              # may be none: a conflict seen at once
    i = 0
    for k in range(plant.k + 1):
        p = sim.advance(k)
        while i < len(applied) and applied[i][1] == to_ns(plant.t_of(k)):
            u = np.array(applied[i][2])
            assert np.allclose(u, d.U(d.to_design(p)), rtol=0, atol=1e-12), (k, u)
            sim.hold(u)
            i += 1
    assert i == len(applied)


def _both_runs(a, b, runs, spin_until) -> None:
    def both_done():                                     # one thread, both runs, in turn
        b.ex.spin_once(timeout_sec=0.002)
        return all(p.done and m.finished for m, _, p in runs)
    spin_until(a.ex, both_done, timeout=120, what="both runs ended", step=0.002)


def test_two_runs_of_other_configurations_with_one_key_file_never_cross(
        ros, key, signed_run, spin_until):
    """One key file, two configurations on one domain at once (another x0): each run's
    messages carry its run id, so every node refuses the other run's as ``foreign_run``
    (counted, never used) and both runs complete, equal to their offline references."""
    x0_b = (30.0, 22.0, 0.0)
    a, run_a = signed_run(ros, key[0])
    b, run_b = signed_run(ros, key[0], f"x0:=[{', '.join(map(str, x0_b))}]")
    _both_runs(a, b, (run_a, run_b), spin_until)
    scen = load_scenario("acc_distance").with_overrides(t_end=T_END)
    for (meter, mon, plant), s, other in ((run_a, scen, run_b),
                                          (run_b, scen.with_overrides(x0=x0_b), run_a)):
        assert plant.auth.run != other[2].auth.run
        ref, rep = s.reference(), meter.result()
        assert compare_with_reference(rep, ref)["identical"] and rep.status == "complete"
        assert plant.failed is None and mon.failed is None and rep.dds.tally_complete
        assert_own_controls(plant, s)
        for node in (meter, mon, plant):                 # every rejection a foreign run
            kinds = {k for t in node.auth.stats()["rejected"].values() for k in t}
            assert kinds == {"foreign_run"}, (node.get_name(), node.auth.stats())
            assert set(node.auth.stats()["foreign_runs"]) == {other[2].auth.run}
        assert set(mon.rejected) == {"foreign_run"} and mon.resets == 0


def test_two_live_runs_of_one_configuration_with_one_key_file_both_end_failed(
        ros, key, signed_run, spin_until):
    """One key file, one configuration, two runs at once: the same trust domain, the same
    run id, so neither can tell its nodes from the other's -- a conflict that ends both
    at once (status failed, the conflict named; neither hangs), and every control a plant
    applied was computed from its own states."""
    a, run_a = signed_run(ros, key[0])
    b, run_b = signed_run(ros, key[0])
    _both_runs(a, b, (run_a, run_b), spin_until)
    scen = load_scenario("acc_distance").with_overrides(t_end=T_END)
    for meter, mon, plant in (run_a, run_b):
        assert_own_controls(plant, scen)
        assert "conflict" in plant.failed and plant.k < plant.k_final
        spin_until(a.ex, lambda m=mon: b.ex.spin_once(timeout_sec=0.002) or (
            m.failed is not None), what="the monitor stopped", step=0.002)
        assert "conflict" in mon.failed
        rep = meter.result()
        assert rep.status == "failed" and "conflict" in rep.dds.failure


@pytest.mark.parametrize("attack", ["a million names", "a 10 MB frame id",
                                    "random key ids"])
def test_floods_from_writers_without_the_key_are_sized_before_use_and_bounded(
        ros, key, attack, signed_run, assert_clean):
    r, (meter, mon, plant) = signed_run(ros, key[0])
    rogue, state_pub, control_pub = rogue_publishers(r)
    diags = []
    rogue.create_subscription(DiagnosticArray, "/diagnostics", diags.append,
                              topics.QOS_DIAGNOSTICS)
    big_control = None
    if attack == "a million names":                # 12 MB of names: never deserialised
        names = [f"n{i}" for i in range(1_000_000)]
        flood = [frame(names, 5_000_000, b"", np.zeros(len(names)))] * 5
        big_control = frame(names, 5_000_000, b"", np.zeros(len(names)), "effort")
    elif attack == "a 10 MB frame id":
        flood = [frame(STATE_NAMES, 5_000_000, b"lyapet-hmac3:" + b"0" * 10_000_000,
                       [0.0, 0.0, 0.0])] * 5
        big_control = frame(("u",), 5_000_000, b"x" * 10_000_000, [0.0], "effort")
    else:                                          # 2,000 key ids, a tag each, each new
        flood = []
        for i in range(2000):
            kid = Key(b"%032d" % i).kid
            tag = f"lyapet-hmac3:{kid}:{NO_RUN}:{'0' * 16}:{'0' * 15}1:{NO_PEER}:{'0' * 32}"
            flood.append(frame(STATE_NAMES, 5_000_000 + i, tag.encode(), [0.0, 0.0, 0.0]))
    sent = {"state": 0, "control": 0}

    def burst():                                   # once the run is under way
        if plant.k < 100:
            return
        for m in flood[sent["state"]:sent["state"] + 250]:
            state_pub.publish(m)
            sent["state"] += 1
        if big_control is not None and sent["control"] < 5:
            control_pub.publish(big_control)
            sent["control"] += 1
    rogue.create_timer(0.01, burst)
    r.spin_until(lambda: plant.done and meter.finished and sent["state"] == len(flood),
                 what="the run")
    expected_kind = "bad_signature" if attack == "random key ids" else "oversized"
    n = sent["state"]
    r.spin_until(lambda: mon.rejected.get(expected_kind, 0) >= n,
                 what="every forgery at the monitor")
    # a flood on one executor can hold the loop past resend_after: a resent sample is
    # acknowledged and refused as stale, as a duplicate must be
    assert mon.rejected == {expected_kind: n, **({"stale": plant.resends} if plant.resends
                                                 else {})} and mon.resets == 0
    rep = assert_clean(meter, plant, mon)
    if attack == "random key ids":
        # every key id counted, 16 by name and the rest together; at most 9 ERROR lines
        # per node (8 key ids, then one saying more are counted only)
        assert sum(rep.dds.cross_talk.values()) == n and len(rep.dds.cross_talk) <= 17
        news = [st.message for d in diags for st in d.status
                if st.name == "trigger_monitor: health" and st.message.startswith("cross")]
        assert len(news) == 9 and "further ones are counted, not logged" in news[-1]
    records = [st for d in diags for st in d.status if st.name == "trigger_monitor: health"]
    assert len(records) <= 10 * (1 + len(flood) // 250) + 9      # rate-limited per kind
    if attack != "random key ids":
        r.spin_until(lambda: counted(meter.books.rejected, "state") >= n,
                     what="the meter's count")
        assert rep.dds.rejected["state"] == {"oversized": n}
        r.spin_until(lambda: plant.gate.rejected.get("oversized", 0) >= sent["control"],
                     what="the plant's count")
        assert plant.gate.rejected == {"oversized": sent["control"]}
    assert mon.callback_errors == plant.callback_errors == meter.callback_errors == {}


@pytest.mark.parametrize("same", [False, True], ids=["another configuration",
                                                     "the same configuration"])
def test_a_second_lyapet_run_with_the_key_file_of_a_running_one(
        ros, key, tmp_path, wait_for_samples, same):
    """Run A is under way when run B starts on the same domain with the same key file.
    Another configuration: every message of the other run is ``foreign_run`` at every node,
    and both runs complete, equal to their offline references. The same configuration:
    a conflict that ends both, and no plant ever applied a control that its own run's
    reference does not have (none of the other run's monitor acted)."""
    # A goes on long after B started and ended, and B lasts long enough (~10 s) for the two
    # runs' participants to discover each other even when a lost announcement makes that
    # wait for the next periodic one (seconds)
    t_end, b_end = "900", "100"
    a_out, b_out = tmp_path / "a.json", tmp_path / "b.json"
    common = ["run", "acc_distance", "--auth-key-file", str(key[0])]
    a = subprocess.Popen([str(BIN / "lyapet"), *common, "--t-end", t_end, "--json",
                          str(a_out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        wait_for_samples(ros, n=300)                         # A is under way
        b_args = ["--t-end", t_end] if same else ["--t-end", b_end, "--strategy", "periodic"]
        b = subprocess.run([str(BIN / "lyapet"), *common, *b_args, "--json", str(b_out)],
                           capture_output=True, text=True, timeout=180)
        assert same or a.poll() is None, "run A ended before run B: they did not overlap"
        a_stdout, a_stderr = a.communicate(timeout=180)
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
    scen = load_scenario("acc_distance")
    refs = (("A", scen.with_overrides(t_end=float(t_end)), a_out, a.returncode, a_stderr),
            ("B", scen.with_overrides(t_end=float(t_end) if same else float(b_end),
                                      **({} if same else {"strategy": "periodic"})),
             b_out, b.returncode, b.stderr))
    for run, s, out, rc, stderr in refs:
        rep = json.loads(out.read_text())
        plant = rep["dds"]["nodes"]["plant_sim"]
        if same:
            assert rc == 1 and rep["status"] == "failed", stderr
            assert "conflict" in rep["dds"]["failure"]
            ref = np.round(s.reference().event_times * 1e9).astype(np.int64)
            applied = np.round(np.array([a[0] for a in plant["actuation"]]) * 1e9)
            assert set(applied.astype(np.int64).tolist()) <= set(ref.tolist())
            assert plant["samples_published"] < s.run.t_end / s.run.sample_period
        else:
            assert rc == 0 and rep["status"] == "complete", stderr
            assert rep["comparison"]["check"]["identical"]
            for name, node in rep["dds"]["nodes"].items():
                kinds = {k for t in node["auth"]["rejected"].values() for k in t}
                assert kinds <= {"foreign_run"}, (name, node["auth"])
            assert set(rep["dds"]["foreign"]) and {k for t in rep["dds"]["foreign"].values()
                                                   for k in t} == {"foreign_run"}, (
                run, rep["dds"]["foreign"], {n: v["auth"] for n, v in rep["dds"]["nodes"].items()})
