"""Delay (issue 19): the offline model of a sensor-to-actuator delay, the playout buffer of
timestamped actuation and lyapet's delay-aware rule (docs/delay.md), checked on numbers:
the relay sweep's V/bound, exact actuation delays, the continuous-time margin condition
along the trajectory and the undelayed trajectory reproduced."""
import json
import math

import numpy as np
import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.playout import Playout, playout_delay
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.core.delay import NetworkDelay, percentiles
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference
from lyapet_ros.tools.runner import RunOptions, run_dds

H = 0.01


def run(name="acc_distance", strategy="event", **kw):
    s = load_scenario(name)
    return s, s.simulate(s.sim_config(check_period=H, **kw), s.strategy(strategy=strategy))


def left_margins(scen, r):
    """W(x(t_k), u) + sigma gamma(V(x(t_k))) at every sample k >= 1, with u the control in
    force over [t_{k-1}, t_k] (the one the plant held up to the sample)."""
    d = scen.design
    at = r.actuation.applied_at if r.actuation is not None else r.event_times
    out = np.full(r.t.size, np.nan)
    for k in range(1, r.t.size):
        i = np.flatnonzero(at <= r.t[k - 1] + 1e-9)
        x = d.to_design(r.p[k])
        out[k] = d.W(x, r.controls[i[-1]]) + r.sigma * d.gamma(d.V(x))
    return out


# -- the playout buffer, eq. (d-apply) ---------------------------------------------------
def test_playout_delay_rounds_the_bound_up_to_the_sample_grid():
    assert playout_delay(0.0, H) == 0.0
    assert playout_delay(0.06, H) == pytest.approx(0.06, abs=1e-15)
    assert playout_delay(0.061, H) == pytest.approx(0.07, abs=1e-15)
    assert playout_delay(0.005, H) == pytest.approx(0.01, abs=1e-15)


def test_playout_holds_until_the_time_counts_late_and_drops_overtaken_controls():
    b = Playout(delay=0.05)
    b.add(0.0, [1.0], arrival=0.0, first=True)       # u0: due at t0 (the plant waits)
    w, = b.due(0.0)
    assert (w.stamp, w.late) == (0.0, False)
    b.add(1.0, [2.0], arrival=1.02)                  # in time: due at 1.05
    b.add(1.1, [3.0], arrival=1.2)                   # late: due on arrival, 1.2
    assert b.due(1.04) == [] and b.next_due() == pytest.approx(1.05)
    w, = b.due(1.05)
    assert (w.stamp, w.late) == (1.0, False)
    b.book(w, 1.05)
    w, = b.due(1.2)
    assert (w.stamp, w.late, w.u.tolist()) == (1.1, True, [3.0])
    b.book(w, 1.2)
    b.add(1.05, [9.0], arrival=1.3)                  # overtaken by 1.1: never applied
    assert b.due(2.0) == [] and b.stale == 1
    assert b.late == 1 and [a.delay for a in b.applied] == pytest.approx([0.05, 0.1])


def test_offline_jitter_is_uniform_seeded_and_never_negative():
    net = NetworkDelay(delay=0.01, jitter=0.02, delay_seed=7)
    rng = net.draws()
    d = np.array([net.of(n, rng) for n in range(20000)])
    assert d.min() == 0.0 and d.max() <= 0.03
    assert np.mean(d[d > 0] > 0.02) == pytest.approx(1 / 3, abs=0.02)     # (0.02, 0.03]
    rng2 = net.draws()
    assert [net.of(n, rng2) for n in range(5)] == d[:5].tolist()


@pytest.mark.parametrize("cls, name, value, allowed", [
    (RunConfig, "delay_bound", -0.1, "0 <= delay_bound <= 3600"),
    (NetworkDelay, "delay", -1.0, "0 <= delay"),
    (NetworkDelay, "jitter", -0.01, "0 <= jitter"),
])
def test_delay_parameters_are_refused_out_of_range_by_name(cls, name, value, allowed):
    with pytest.raises(ParameterError) as e:
        cls(**{name: value})
    assert e.value.name == name and e.value.allowed == allowed


# -- the paper's rule under delay ----------------------------------------------------------
@pytest.mark.parametrize("delay, ratio", [(0.01, 1.00018), (0.05, 1.0009)])
def test_a_delay_breaks_the_papers_certificate_on_acc_distance(delay, ratio):
    # the relay sweep measured the same worst V/bound over DDS (docs/loss_delay.md)
    _, r = run(delay=delay)
    assert not r.bound_ok and round(r.max_ratio, 5 if delay < 0.05 else 4) == ratio
    a = r.actuation
    assert a.delay_bound == 0.0 and a.late_controls == r.n_events
    assert a.delays(r.event_times) == pytest.approx(np.full(r.n_events, delay), abs=1e-9)


def test_no_delay_is_todays_run():
    _, r0 = run()
    _, r1 = run(delay=0.0, jitter=0.0, delay_bound=0.0)
    assert r1.actuation is None and r1.to_json() == r0.to_json()


# -- the delay-aware rule ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["acc_distance", "acc_speed"])
@pytest.mark.parametrize("delay, jitter, bound", [(0.05, 0.0, 0.06), (0.05, 0.01, 0.07)])
def test_the_delay_aware_event_rule_keeps_the_certificate_and_the_margin(name, delay,
                                                                         jitter, bound):
    s, r = run(name, delay=delay, jitter=jitter, delay_bound=bound)
    assert r.bound_ok and r.max_ratio <= 1.0 + 1e-12
    a = r.actuation
    assert a.late_controls == 0
    d = a.delays(r.event_times)
    assert d[0] == 0.0                                            # u0 from t0
    after = r.event_times + bound > r.t_end + 1e-9                # would act after t_end
    assert np.isnan(d[after]).all()
    assert d[1:][~after[1:]] == pytest.approx(np.full(np.count_nonzero(~after[1:]), bound),
                                               abs=1e-9)
    # eq. (d-fire): W(x, u) <= -sigma gamma(V) at every sample the prediction covers
    # (after the start-up window [t0, t0 + D h + h]) -- which the paper's own sampled
    # rule, undelayed, does not keep
    D = round(bound / H)
    m = left_margins(s, r)
    assert np.nanmax(m[D + 2:]) <= 1e-9
    _, r0 = run(name, sampling="plain")
    assert np.nanmax(left_margins(s, r0)) > 1e-3


def test_the_delay_aware_petc_reproduces_the_undelayed_trajectory():
    # PETC checks P at the predicted state x_hat(t + D h): with an exact model every
    # control acts at the sample and with the value the undelayed run has
    _, r0 = run(strategy="petc")
    _, r = run(strategy="petc", delay=0.04, jitter=0.01, delay_bound=0.05)
    assert r.n_events == r0.n_events == 139
    a = r.actuation
    assert a.late_controls == 0
    assert np.abs(a.applied_at - r0.event_times).max() < 1e-9
    assert np.abs(r.controls - r0.controls).max() < 1e-9
    assert np.abs(r.p - r0.p).max() < 1e-9
    assert r.bound_ok


def test_beyond_its_bound_the_rule_counts_late_controls():
    _, r = run(delay=0.05, jitter=0.02, delay_seed=3, delay_bound=0.06)
    a = r.actuation
    late = a.late
    assert 0 < a.late_controls < r.n_events
    d = a.delays(r.event_times)
    assert np.all(d[late] > 0.06 + 1e-9) and np.all(d[late] <= 0.07 + 1e-9)
    assert d[~late][1:] == pytest.approx(np.full(np.count_nonzero(~late) - 1, 0.06), abs=1e-9)
    q = a.to_json(r.event_times)
    assert q["late_controls"] == a.late_controls
    assert q["delay_s"] == percentiles(d)
    assert math.isclose(q["delay_s"]["max"], d.max())


def test_the_exact_simulator_delays_each_control_to_its_arrival():
    s = load_scenario("acc_distance")
    r0 = s.simulate(s.sim_config())
    # a vanishing delay with u0 from t0 is the undelayed exact run (84 events, the paper's)
    r = s.simulate(s.sim_config(delay=1e-12, u0_waits=True))
    assert r.n_events == r0.n_events == 84
    assert np.abs(r.event_times - r0.event_times).max() < 1e-9
    # u0 delayed: the sampled simulator's worst V/bound, on continuous monitoring
    for delay, ratio in ((0.01, 1.00018), (0.05, 1.0009)):
        r = s.simulate(s.sim_config(delay=delay))
        assert round(r.max_ratio, 5 if delay < 0.05 else 4) == ratio and not r.bound_ok
        a = r.actuation
        assert a.late_controls == r.n_events
        assert a.delays(r.event_times) == pytest.approx(np.full(r.n_events, delay), abs=1e-12)


@pytest.mark.parametrize("name, n", [("acc_distance", 84), ("acc_speed", 139)])
def test_on_continuous_monitoring_the_delay_aware_rule_is_the_undelayed_run_sent_early(
        name, n):
    # with every delay within the bound the prediction is the future: each control acts
    # at the undelayed run's event and was sent delay_bound before it
    s = load_scenario(name)
    r0 = s.simulate(s.sim_config())
    r = s.simulate(s.sim_config(delay=0.05, jitter=0.01, delay_bound=0.06))
    assert r.n_events == r0.n_events == n and r.bound_ok
    np.testing.assert_allclose(r.event_times[1:], r0.event_times[1:] - 0.06, atol=1e-12)
    np.testing.assert_array_equal(r.actuation.applied_at, r0.event_times)
    np.testing.assert_array_equal(r.p, r0.p)
    assert r.actuation.late_controls == 0 and r.event_times[0] == 0.0
    # the state each control was sent from lies on the run's trajectory, under its bound
    V = s.design.V(s.design.to_design(r.event_states))
    assert np.all(np.diff(r.event_times) >= 0) and np.all(np.isfinite(V))


def test_on_continuous_monitoring_a_delay_beyond_the_bound_is_refused_by_name():
    s = load_scenario("acc_distance")
    with pytest.raises(ParameterError) as e:
        s.simulate(s.sim_config(delay=0.07, delay_bound=0.06))
    assert e.value.name == "delay_bound" and "the largest delay, 0.07 s" in e.value.allowed
    with pytest.raises(ParameterError) as e:
        s.simulate(s.sim_config(delay_bound=15.0))
    assert e.value.allowed.startswith("at most t1 = 14.09")


@pytest.mark.slow
def test_a_delay_on_a_checked_rule_needs_the_sampled_simulator(lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("simulate", "acc_distance", "--strategy", "petc", "--period",
                           "0.01", "--delay", "0.05"),
                    "invalid parameter 'check_period' = 0.0: allowed a sample period > 0 "
                    "with a delay or delay_bound on a checked or continuous rule")


@pytest.mark.slow
def test_lyapet_simulate_reports_the_actuation_delay(lyapet):
    p = lyapet("simulate", "acc_distance", "--check-period", "0.01", "--delay", "0.05",
               "--delay-bound", "0.06")
    assert p.returncode == 0, p.stderr
    assert "held: yes" in p.stdout
    assert ("actuation delay p50 0.06 / p99 0.06 / max 0.06 s over 94 controls; delay-aware "
            "rule (lyapet's extension), delay_bound 0.06 s; no late control") in p.stdout
    p = lyapet("simulate", "acc_distance", "--check-period", "0.01", "--delay", "0.05")
    assert "held: NO (worst V/bound 1.000900" in p.stdout


# -- over DDS ------------------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.parametrize("bound", [0.0, 0.06])
def test_over_dds_in_lockstep_a_run_is_its_offline_reference_with_its_actuation(domain_id,
                                                                                 bound):
    # the plant's playout buffer and the monitor's prediction are the offline simulator's:
    # the same controls act at the same samples, to the nanosecond and 1e-12
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0, delay_bound=bound)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert compare_with_reference(rep, ref)["identical"] and rep.status == "complete"
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    assert rep.bound_ok
    a = rep.actuation
    assert a.delay_bound == bound and a.late_controls == 0
    want = np.where(np.arange(rep.n_events) == 0, 0.0, playout_delay(bound, H))
    after = rep.event_times + bound > scen.run.t_end + 1e-9      # due after the run ended
    np.testing.assert_allclose(a.delays(rep.event_times)[~after], want[~after], atol=1e-9)
    assert np.isnan(a.applied_at[after]).all()
    if bound:
        np.testing.assert_allclose(a.applied_at, ref.actuation.applied_at, atol=1e-9)
        assert rep.n_events > load_scenario("acc_distance").with_overrides(
            t_end=20.0, sampling="plain").reference().n_events    # what it costs in events


# -- the params file's simulate section -------------------------------------------------
SIMULATE_DELAY = "simulate:\n  ros__parameters:\n    check_period: 0.01\n    delay: 0.05\n"


def test_a_params_files_simulate_section_sets_the_offline_delay(tmp_path, scenario_file):
    s = load_scenario(str(scenario_file(tmp_path, append=SIMULATE_DELAY)))
    assert s.warnings == () and dict(s.offline) == {"check_period": 0.01, "delay": 0.05}
    r = s.simulate(s.simulate_config())
    _, ref = run(delay=0.05)
    np.testing.assert_array_equal(r.event_times, ref.event_times)
    assert not r.bound_ok and r.max_ratio == pytest.approx(1.0009, abs=1e-4)
    # the command line's options override the file; unset ones (None) leave it
    r0 = s.simulate(s.simulate_config(delay=0.0, jitter=None))
    assert r0.bound_ok and r0.n_events == 94 and r0.actuation is None   # no delay modelled
    # the section does not reach the DDS reference nor the nodes' overrides
    assert s.reference().actuation is None and s.reference().n_events == 94   # sample-aware
    assert s.ros_overrides() == {}


def test_a_bad_or_unknown_simulate_setting_is_named(tmp_path, scenario_file, lyapet,
                                                     one_line_exit_2):
    bad = scenario_file(tmp_path, append=SIMULATE_DELAY.replace("0.05", "-0.05"))
    with pytest.raises(ParameterError, match="'delay' = -0.05: allowed 0 <= delay"):
        load_scenario(str(bad))
    one_line_exit_2(lyapet("simulate", str(bad)), "'delay' = -0.05")
    odd = scenario_file(tmp_path, append=SIMULATE_DELAY + "    delai: 0.1\n    t_end: 5.0\n")
    w = load_scenario(str(odd)).warnings
    assert len(w) == 2 and "'delai' in section 'simulate' (did you mean 'delay'?)" in w[0]
    assert "'t_end' in section 'simulate' (a setting of the run: give it in '/**')" in w[1]


@pytest.mark.slow
def test_lyapet_simulate_reads_the_section_and_its_options_override_it(tmp_path,
                                                                        scenario_file, lyapet):
    f = scenario_file(tmp_path, append=SIMULATE_DELAY)
    out = tmp_path / "r.json"
    p = lyapet("simulate", str(f), "--sampling", "plain", "--json", str(out))   # the paper's
    assert p.returncode == 0, p.stderr
    assert "held: NO (worst V/bound 1.0009" in p.stdout and "65 late controls" in p.stdout
    p = lyapet("simulate", str(f), "--delay", "0", "--sampling", "plain", "--json", str(out))
    assert p.returncode == 0 and "held: yes" in p.stdout, p.stderr
    assert json.loads(out.read_text())["n_events"] == 76


# -- lyapet margin -------------------------------------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (("--search-to", "0"), "'--search-to' = 0.0: allowed 0 < S <= 10"),
    (("--search-to", "11"), "'--search-to' = 11.0: allowed 0 < S <= 10"),
    (("--strategies", "event,zeno"), "'--strategies' = 'event,zeno': allowed a comma"),
    (("--strategies", ","), "'--strategies' = ',': allowed a comma"),
    (("--plot", "m.png"), "'--plot' = 'm.png': allowed no plot"),
])
def test_lyapet_margin_refuses_bad_options_by_name(lyapet, one_line_exit_2, args, needle):
    one_line_exit_2(lyapet("margin", "acc_distance", *args), needle)


@pytest.mark.slow
def test_lyapet_margin_finds_the_largest_delay_each_rule_held(lyapet, tmp_path):
    out = tmp_path / "m.json"
    p = lyapet("margin", "acc_distance", "--strategies", "event,petc", "--json", str(out))
    assert p.returncode == 0, p.stderr
    rows = {t["strategy"]: t for t in json.loads(out.read_text())["strategies"]}
    ev, pe = rows["event"], rows["petc"]
    # the bound from t0, u0 delayed: broken within the first sample; u0 in force from t0:
    # 0.78 s (0.89 s) -- acc_distance's slack, not the rules' tolerance
    assert ev["largest_delay"] == 0.0 and pe["largest_delay"] == 0.0
    assert ev["largest_delay_u0_waits"] == pytest.approx(0.78)
    assert pe["largest_delay_u0_waits"] == pytest.approx(0.89)
    # the rate on every interval: the sample-aware event rule holds with no delay and
    # breaks at one sample of it; the PETC at h is broken even without (docs/rate.md)
    assert ev["largest_delay_rate"] == ev["largest_delay_rate_u0_waits"] == 0.0
    assert pe["largest_delay_rate"] == pe["largest_delay_rate_u0_waits"] == -1.0
    assert (ev["events_paper"], ev["events_aware"], ev["aware_held"]) == (94, 94, True)
    assert (pe["events_paper"], pe["events_aware"], pe["aware_held"]) == (139, 139, False)
    assert pe["aware_rate_max_ratio"] == pytest.approx(1.00001, abs=2e-6)
    assert "< 0.01 s" in p.stdout and "broken at 0" in p.stdout and "94 (+0)" in p.stdout
    # the bisection's edges, checked directly: the bound held at 0.78 s, broken at 0.79 s;
    # the rate held at 0, broken at 0.01 s
    _, held = run(delay=0.78, u0_waits=True)
    _, broke = run(delay=0.79, u0_waits=True)
    assert held.bound_ok and not broke.bound_ok
    _, r0 = run(u0_waits=True)
    _, r1 = run(delay=0.01, u0_waits=True)
    assert r0.certificate_held and r1.bound_ok and not r1.rate_ok


@pytest.mark.ros
def test_through_the_relay_a_delay_is_the_offline_delay(domain_id):
    # the lossy_relay delivers a control at the first sample >= its stamp + delay, and the
    # offline model applies it at the first sample >= its arrival: the same run, with u0
    # delayed too (the relay sweep's V/bound of docs/loss_delay.md)
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300,
                                   relay={"loss": 0.0, "delay": 0.05, "seed": 1}))
    ref = scen.simulate(scen.sim_config(check_period=H, delay=0.05))
    assert compare_with_reference(rep, ref)["identical"]
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    assert rep.max_ratio == pytest.approx(ref.max_ratio, abs=1e-12) and not rep.bound_ok
    np.testing.assert_allclose(rep.actuation.applied_at, ref.actuation.applied_at, atol=1e-9)
    assert rep.actuation.late_controls == ref.actuation.late_controls == rep.n_events


@pytest.mark.slow
def test_a_measured_delay_trace_replays_offline(tmp_path, lyapet):
    # a report whose plant measured u0 at t0 and every other control 50 ms late is the
    # constant 50 ms delay with u0 from t0
    rep = tmp_path / "bed.json"
    rep.write_text(json.dumps({"dds": {"nodes": {"plant_sim": {
        "sim_lag_s": [0.0] + [0.05] * 500}}}}))
    s = load_scenario("acc_distance")
    trace = s.simulate(s.sim_config(check_period=H, delay_trace=(0.0,) + (0.05,) * 500))
    _, const = run(delay=0.05, u0_waits=True)
    np.testing.assert_array_equal(trace.event_times, const.event_times)
    np.testing.assert_array_equal(trace.p, const.p)
    out = tmp_path / "r.json"
    p = lyapet("simulate", "acc_distance", "--check-period", "0.01", "--delay-trace", str(rep),
               "--json", str(out))
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["event_times"] == const.event_times.tolist()


# -- where the argument applies: u0's start-up interval ----------------------------------
@pytest.mark.parametrize("bound", [2.5, 1.54])
def test_a_bound_u0_cannot_cover_is_refused_by_name(bound):
    """acc_speed: the margin of u0 reaches 0 at t1 = 1.545 s, and u0 is in force over
    [0, D h + h]: a bound with D h + h > t1 is not covered by docs/delay.md's argument
    (before, 2.5 s ran 'guaranteed' and broke the bound by 1.717)."""
    with pytest.raises(ParameterError, match=r"'delay_bound' = .*at most 1\.53 s from this "
                                             r"x0.*reaches 0 at t1 = 1\.54547 s"):
        run("acc_speed", delay=bound, delay_bound=bound)


def test_the_largest_bound_u0_covers_keeps_both_halves_of_the_certificate():
    _, r = run("acc_speed", delay=1.53, delay_bound=1.53)
    assert r.certificate_held and r.actuation.late_controls == 0


@pytest.mark.ros
def test_the_monitor_refuses_the_same_bound_at_start_up(ros):
    from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
    r = ros("acc_speed", params=["delay_bound:=2.5"])
    with pytest.raises(ParameterError, match="'delay_bound' = 2.5: allowed at most 1.53 s"):
        TriggerMonitor(context=r.ctx)


def test_lyapet_net_refuses_it_in_one_line_before_any_bed(lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("net", "acc_speed", "--t-end", "10", "--clock-mode", "realtime",
                           "--delay-bound", "2.5"), "'delay_bound' = 2.5: allowed at most")
