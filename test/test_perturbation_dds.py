"""The real plant over DDS: a seeded noisy, disturbed, mismatched plant gives the run the
offline sampled simulator gives, and the meter judges the true state."""
import numpy as np
import pytest

from lyapet_plant_sim.core.sampling import last_sample
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import RunOptions, run_dds

pytestmark = [pytest.mark.ros]


@pytest.mark.parametrize("processes", [False, True], ids=["in-process", "processes"])
def test_a_seeded_noisy_disturbed_mismatched_plant_is_the_offline_run_over_dds(
        domain_id, processes):
    scen = load_scenario("acc_distance").with_overrides(
        t_end=20.0, measurement_noise=(0.01, 0.005, 0.005), noise_seed=11,
        disturbance="uniform:0.05", disturbance_seed=2, plant_model_params="tau=0.33")
    ref = scen.reference()
    rep = run_dds(scen, RunOptions(domain_id=domain_id, processes=processes, timeout=300))
    assert rep.status == "complete" and rep.dds.tally_complete
    # the same events at the same stamps, the same controls, from the same measurements
    assert rep.n_events == ref.n_events > 10
    np.testing.assert_array_equal(np.round(rep.event_times * 1e9).astype(np.int64),
                                  np.round(ref.event_times * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep.controls, ref.controls, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.event_states, ref.event_states, rtol=0, atol=1e-12)
    # the meter's trajectory is the plant's true state (state_true), not what the
    # monitor saw; state_true is instrumentation: the state count is the samples'
    K = last_sample(scen.run.t_end, scen.run.sample_period)
    assert rep.dds.messages.state == K + 1 == rep.V.size
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    assert not np.allclose(rep.event_states, rep.p[np.rint(rep.event_times / 0.01)
                                                   .astype(int)], rtol=0, atol=1e-6)
    # the verdicts on the truth, as offline; the measured ones beside them
    assert rep.rate.max_ratio == pytest.approx(ref.rate.max_ratio, rel=1e-12)
    assert rep.max_ratio == pytest.approx(ref.max_ratio, rel=1e-12)
    assert rep.certificate_held == ref.certificate_held
    pert = rep.perturbation
    assert pert["verdicts_on"] == "state_true"
    assert pert["measurement_noise"] == [0.01, 0.005, 0.005]
    assert pert["plant_model_params"] == "tau=0.33"
    live = rep.dds.nodes["trigger_monitor"]       # the monitor judged what it saw
    assert pert["measured"]["rate_max_ratio"] == pytest.approx(live.rate_max_ratio,
                                                                rel=1e-9)
    assert rep.dds.foreign == {} and all(n.auth["rejected"] == {}
                                         for n in rep.dds.nodes.values()
                                         if hasattr(n, "auth"))


@pytest.mark.parametrize("declared_noise, held_by_bounds", [((1e-3, 1e-3), True),
                                                           ((1e-4, 1e-4), False)])
def test_the_robust_rule_over_dds_is_the_offline_run_with_its_practical_verdict(
        domain_id, declared_noise, held_by_bounds):
    scen = load_scenario("dc_motor_lqr").with_overrides(
        sigma=0.5, measurement_noise=(1e-3, 1e-3), noise_seed=4, noise_bound=declared_noise)
    ref = scen.reference()
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    assert rep.status == "complete"
    assert rep.n_events == ref.n_events < 10
    np.testing.assert_array_equal(np.round(rep.event_times * 1e9).astype(np.int64),
                                  np.round(ref.event_times * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep.controls, ref.controls, rtol=0, atol=1e-12)
    # the meter judges the true state against max(rate bound, V_ult), as offline
    assert rep.v_ult == ref.v_ult > 0
    assert rep.rate.max_ratio == pytest.approx(ref.rate.max_ratio, rel=1e-12)
    assert rep.certificate_held and ref.certificate_held
    assert rep.perturbation["verdicts_on"] == "state_true"
    # the noise beyond the declared bound: not guaranteed, here as offline
    assert rep.guaranteed is held_by_bounds is ref.guaranteed
    assert rep.robust["exceeded"] == ref.robust["exceeded"]
    assert rep.robust["V_ult"] == ref.robust["V_ult"]


def test_a_braking_lead_measured_over_dds_is_the_offline_run(domain_id):
    scen = load_scenario("acc_lead").with_overrides(t_end=20.0,
                                                    disturbance="lead_brake:3:8:4")
    ref = scen.reference()
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    assert rep.status == "complete" and rep.n_events == ref.n_events
    np.testing.assert_array_equal(np.round(rep.event_times * 1e9).astype(np.int64),
                                  np.round(ref.event_times * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    assert rep.p[-1, 3] == pytest.approx(8.0) and rep.p[:, 0].min() > 10.0
    assert rep.perturbation["disturbance"] == "lead_brake:3:8:4"
