"""Launch-free integration tests: the nodes over DDS against the offline reference."""
import numpy as np
import pytest

from lyapet_plant_sim.core.sampling import last_sample
from lyapet_ros.core.result import RunResult
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference
from lyapet_ros.tools.runner import RunOptions, run_dds

pytestmark = [pytest.mark.ros]


def assert_same_as_reference(rep, ref, scen):
    # same count, same stamps (to the nanosecond), controls equal to 1e-12
    assert rep.n_events == ref.n_events
    np.testing.assert_array_equal(np.round(rep.event_times * 1e9).astype(np.int64),
                                  np.round(ref.event_times * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep.controls, ref.controls, rtol=0, atol=1e-12)
    assert compare_with_reference(rep, ref)["identical"]
    # every state the meter received is the offline sample, and the bound held on each
    K = last_sample(scen.run.t_end, scen.run.sample_period)
    assert rep.dds.messages.state == K + 1
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.event_states, ref.event_states, rtol=0, atol=1e-12)
    assert rep.bound_ok and rep.V.size == K + 1
    # the rate on every interval: the meter's books, the monitor's live check and the
    # offline reference agree (held or broken, the same worst ratio, where and from where)
    assert rep.rate.n_checked == ref.rate.n_checked == K + 1
    assert rep.rate.max_ratio == pytest.approx(ref.rate.max_ratio, rel=1e-12)
    assert (rep.rate.t, rep.rate.s) == (pytest.approx(ref.rate.t, abs=1e-9),
                                        pytest.approx(ref.rate.s, abs=1e-9))   # ns stamps
    assert rep.rate_ok == ref.rate_ok and rep.certificate_held == ref.certificate_held
    live = rep.dds.nodes["trigger_monitor"]
    assert live.rate_max_ratio == pytest.approx(ref.rate.max_ratio, rel=1e-9)
    assert (live.rate_violations == []) == ref.rate_ok
    # the tally: published by the monitor = received by the meter = event records
    assert rep.status == "complete" and rep.dds.tally_complete
    assert rep.dds.messages.control == rep.dds.monitor_published == \
        rep.dds.messages.events
    assert [int(e["event_index"]) for e in rep.dds.event_records] == list(range(rep.n_events))
    nodes = rep.dds.nodes
    assert nodes["trigger_monitor"].published == rep.n_events
    assert nodes["plant_sim"].controls_applied == rep.n_events
    assert nodes["plant_sim"].samples_published == K + 1
    # every control within the actuator's limits: none saturated, here and offline
    assert rep.saturation.guaranteed and ref.saturation.guaranteed
    assert nodes["plant_sim"].saturated == []
    # the meter read every state from its CDR bytes as DDS delivered them (the frame
    # without serialize_message's trailing padding), never through the slow full decode
    assert nodes["traffic_meter"].states_deserialised == 0
    # lyapet run signs every run with a key of its own; nothing failed authentication
    assert rep.dds.authenticated and rep.dds.foreign == {} == rep.dds.cross_talk
    assert all(n.auth["authenticated"] and n.auth["rejected"] == {}
               for n in nodes.values() if hasattr(n, "auth"))


def test_acc_distance_in_process_lockstep_equals_offline_sampled(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=30.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert ref.n_events == 63          # offline h = 0.01 s, 30 s, sample-aware
    assert_same_as_reference(rep, ref, scen)
    assert rep.dds.processes["mode"] == "in-process"


def test_acc_distance_three_processes_equals_offline_sampled(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=30.0)
    rep = run_dds(scen, RunOptions(processes=True, timeout=300))
    assert_same_as_reference(rep, scen.reference(), scen)
    assert set(rep.dds.nodes) == {"plant_sim", "trigger_monitor", "traffic_meter"}
    assert rep.dds.processes["mode"] == "processes"
    assert all(v > 0 for v in rep.dds.processes["peak_rss_kb"].values())
    # one schema in both modes: the report survives JSON and reads back equal
    back = RunResult.from_json(rep.to_json())
    assert back.to_json() == rep.to_json()


@pytest.mark.parametrize("name, events", [("dc_motor_lqr", 6), ("double_integrator", 26),
                                          ("pendulum", 17)])
def test_a_plant_of_ones_own_over_dds_equals_offline_sampled(domain_id, name, events):
    scen = load_scenario(name)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert ref.n_events == events
    assert_same_as_reference(rep, ref, scen)
    assert rep.state_names == scen.design.model.state_names


def test_anta_tabuada_over_dds_two_control_messages(domain_id):
    # 20 s cover both events (0 and 5.26 s, sample-aware) and 15 s of silence after the second; the
    # paper's 200 s add 18,000 lockstep samples and no event (the offline tests run them)
    scen = load_scenario("anta_tabuada").with_overrides(t_end=20.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=600))
    assert rep.dds.messages.control == 2 and rep.status == "complete"
    assert rep.event_times.tolist() == pytest.approx([0.0, 5.26])
    ref = scen.reference()
    assert compare_with_reference(rep, ref)["identical"]
    assert rep.bound_ok and rep.n_checked == 2001
    assert rep.rate_ok and rep.rate.max_ratio == ref.rate.max_ratio <= 1.0 + 1e-9


@pytest.mark.parametrize("name, t_end, events, keeps_rate", [
    ("acc_speed", 20.0, 67, True), ("rotation_zeno", 1.0, 101, False)])
def test_the_other_paper_scenarios_over_dds_equal_the_sample_aware_reference(
        domain_id, name, t_end, events, keeps_rate):
    """Under the default sample-aware check: identical to the offline reference, and the
    rate on every interval kept -- but on the Zeno counterexample, which has no dwell
    time: there the aware rule fires at every sample and the rate still breaks."""
    scen = load_scenario(name).with_overrides(t_end=t_end)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert ref.n_events == events
    if keeps_rate:
        assert_same_as_reference(rep, ref, scen)
    else:
        assert compare_with_reference(rep, ref)["identical"]
        assert rep.rate.max_ratio == pytest.approx(ref.rate.max_ratio, rel=1e-12)
    assert rep.rate_ok is keeps_rate and ref.rate_ok is keeps_rate


@pytest.mark.parametrize("name", ["anta_tabuada", "acc_distance"])
def test_realtime_run_accounts_for_every_event(domain_id, name):
    # realtime: a control acts from the sim time it reaches the plant, so the event
    # pattern may differ from the reference (see README), but every message is accounted
    # for and every control comes from a sample the plant published
    scen = load_scenario(name).with_overrides(t_end=20.0, clock_mode="realtime",
                                              real_time_factor=10.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=120))
    nodes = rep.dds.nodes
    assert rep.status == "complete" and rep.dds.tally_complete
    assert nodes["plant_sim"].controls_applied == rep.n_events
    assert nodes["trigger_monitor"].published == rep.n_events
    assert nodes["plant_sim"].samples_published == 2001
    assert len(nodes["plant_sim"].sim_lag_s) == rep.n_events
    assert rep.dds.latency_wall_s["n"] == rep.n_events
    samples = set(np.round(rep.t * 1e9).astype(np.int64))
    assert set(np.round(rep.event_times * 1e9).astype(np.int64)) <= samples
    np.testing.assert_array_equal(rep.event_times[0], 0.0)


@pytest.mark.parametrize("strategy, extra", [("petc", {"period": 0.01}),
                                             ("predictive", {}),
                                             ("self", {"tau_scale": 20000.0})])
def test_other_strategies_over_dds_equal_their_offline_reference(domain_id, strategy, extra):
    scen = load_scenario("acc_speed").with_overrides(t_end=10.0, strategy=strategy, **extra)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert rep.strategy == strategy and ref.strategy == strategy
    assert_same_as_reference(rep, ref, scen)


def test_a_run_out_of_time_says_how_far_it_got(domain_id):
    from lyapet_ros.tools.runner import RunError
    # 10^6 samples: no machine steps them in 0.5 s, so the run is out of time on any CI.
    scen = load_scenario("acc_distance").with_overrides(t_end=10000.0)
    with pytest.raises(RunError, match=r"not finished after 0.5 s \(plant at sample -?\d+ of "
                                       r"\d+, meter has \d+ controls\)"):
        run_dds(scen, RunOptions(domain_id=domain_id, timeout=0.5))
