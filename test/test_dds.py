"""Launch-free integration tests: the nodes over DDS against the offline reference."""
import numpy as np
import pytest

from lyapet_ros.report import sim_report
from lyapet_ros.runner import RunOptions, compare_with_reference, run_dds
from lyapet_ros.scenario import load_scenario
from lyapet_ros.simulate import SimConfig, simulate


def reference(scen):
    r = simulate(scen.make_design(), scen.x0, SimConfig(
        sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
        sample_period=scen.plant.sample_period))
    return sim_report(r, scen)


def overrides(scen, **extra):
    return {"t_end": scen.plant.t_end, "sample_period": scen.plant.sample_period,
            "clock_mode": scen.plant.clock_mode,
            "real_time_factor": scen.plant.real_time_factor, **extra}


def assert_same_as_reference(rep, ref, scen):
    # same count, same stamps (to the nanosecond), controls equal to 1e-12
    assert rep["n_events"] == ref["n_events"]
    stamps = np.round(np.array(rep["event_times"]) * 1e9).astype(np.int64)
    np.testing.assert_array_equal(
        stamps, np.round(np.array(ref["event_times"]) * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep["controls"], ref["controls"], rtol=0, atol=1e-12)
    assert compare_with_reference(rep, ref)["identical"]
    # every state the meter received is the offline sample, and the bound held on each
    K = int(round(scen.plant.t_end / scen.plant.sample_period))
    assert rep["messages"]["state"] == K + 1
    np.testing.assert_allclose(rep["trajectory"]["p"], ref["trajectory"]["p"], rtol=0,
                               atol=1e-12)
    assert rep["decay"]["bound_ok"] and rep["decay"]["n_checked"] == K + 1
    # the tally: published by the monitor = received by the meter = event records
    assert rep["tally_complete"]
    assert rep["messages"]["control"] == rep["monitor_published"] == rep["messages"]["events"]
    assert [int(e["event_index"]) for e in rep["event_records"]] == list(range(rep["n_events"]))


def test_acc_distance_in_process_lockstep_equals_offline_sampled(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=30.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides=overrides(scen),
                                   timeout=300))
    ref = reference(scen)
    assert ref["n_events"] == 50          # offline h = 0.01 s, 30 s
    assert_same_as_reference(rep, ref, scen)
    assert rep["nodes"]["trigger_monitor"]["published"] == rep["n_events"]
    assert rep["nodes"]["plant_sim"]["controls_applied"] == rep["n_events"]


def test_acc_distance_three_processes_equals_offline_sampled(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=30.0)
    rep = run_dds(scen, RunOptions(processes=True, overrides=overrides(scen), timeout=300))
    assert_same_as_reference(rep, reference(scen), scen)
    assert set(rep["nodes"]) == {"plant_sim", "trigger_monitor", "traffic_meter"}
    assert all(v["peak_rss_kb"] > 0 for v in rep["nodes"].values())


def test_anta_tabuada_over_dds_two_control_messages(domain_id):
    scen = load_scenario("anta_tabuada")
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides=overrides(scen),
                                   timeout=600))
    assert rep["messages"]["control"] == 2
    assert rep["event_times"] == pytest.approx([0.0, 5.27])
    assert rep["decay"]["bound_ok"]


def test_realtime_run_completes_close_to_reference(domain_id):
    scen = load_scenario("anta_tabuada").with_overrides(t_end=20.0, clock_mode="realtime",
                                                        real_time_factor=10.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides=overrides(scen),
                                   timeout=120))
    ref = reference(scen)
    assert abs(rep["n_events"] - ref["n_events"]) <= 0.05 * ref["n_events"]
    assert rep["tally_complete"]
    lag = rep["nodes"]["plant_sim"]["sim_lag_s"]
    assert lag["n"] == rep["n_events"]
    # each control acts no earlier than the sample it was computed from
    assert lag["p50"] >= 0.0
    assert rep["latency_wall_s"]["n"] == rep["n_events"]


def test_acc_realtime_run_accounts_for_every_event(domain_id):
    # the ~1 ms wall state-to-control latency is ~10 ms of sim time at rtf 10: the event
    # pattern shifts (see README), but no control message may go missing
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0, clock_mode="realtime",
                                                        real_time_factor=10.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides=overrides(scen),
                                   timeout=120))
    assert rep["tally_complete"]
    assert rep["nodes"]["plant_sim"]["controls_applied"] == rep["n_events"]
    assert rep["nodes"]["trigger_monitor"]["published"] == rep["n_events"]
    assert rep["nodes"]["plant_sim"]["samples_published"] == 2001


@pytest.mark.parametrize("strategy, extra", [("petc", {"period": 0.01}),
                                             ("predictive", {}),
                                             ("self", {"tau_scale": 20000.0})])
def test_other_strategies_over_dds_equal_their_offline_reference(domain_id, strategy, extra):
    from lyapet_ros.scenario import strategy_for
    scen = load_scenario("acc_speed").with_overrides(t_end=10.0, strategy=strategy, **extra)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300, overrides=overrides(
        scen, strategy=strategy, period=scen.monitor.period, tau_scale=scen.monitor.tau_scale)))
    d = scen.make_design()
    r = simulate(d, scen.x0, SimConfig(sigma=0.9, t_end=10.0, sample_period=0.01),
                 strategy_for(d, scen.x0, scen.monitor, 10.0))
    ref = sim_report(r, scen)
    assert rep["strategy"] == strategy and ref["strategy"] == strategy
    assert_same_as_reference(rep, ref, scen)
