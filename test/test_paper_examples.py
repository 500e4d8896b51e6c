"""The numbers Section V reports, reproduced by the offline simulator.

Definitions that make them match (see ``lyapet_ros.core.result.paper_metrics``): horizon
40 s for the ACC cases, "maximal time between events" excludes the silent stretch
[t0, t1], and "average frequency" counts the events after t0 per second of [t1, 40 s].
Each value is compared at the precision the paper prints.
"""
import numpy as np
import pytest

from lyapet_ros.core.result import paper_metrics
from lyapet_ros.core.trigger import event_margin
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.offline.simulate import SimConfig, simulate


def run(name, h=0.0, **kw):
    """The paper's rule; sampled (h > 0) with the paper's plain check of each sample."""
    s = load_scenario(name)
    return s.simulate(s.sim_config(check_period=h, **{"sampling": "plain", **kw}))


@pytest.fixture(scope="module")
def acc():
    return {(n, h): run(n, h) for n in ("acc_distance", "acc_speed") for h in (0.0, 0.01)}


def test_acc_distance_case_exact(acc):
    # "events are fired starting from t1 = 14.1 s, the maximal time elapsed between
    #  consecutive events is 6.38 s and the minimal time is 0.05 s; average 3.2 Hz"
    r = acc["acc_distance", 0.0]
    m = paper_metrics(r.event_times, 40.0)
    assert round(m["first_event"], 1) == 14.1
    assert round(m["max_inter_event_after_first"], 2) == 6.38
    assert round(m["min_inter_event"], 2) == 0.05
    assert round(m["average_frequency_hz"], 1) == 3.2
    assert r.n_events == 84


def test_acc_speed_case(acc):
    # "the first event occurs at t1 = 1.5 s, the maximal time between events is 8.6 s,
    #  the minimal time is 0.04 s. The average frequency of events is 3.6 Hz."
    exact = paper_metrics(acc["acc_speed", 0.0].event_times, 40.0)
    assert round(exact["first_event"], 1) == 1.5
    assert round(exact["max_inter_event_after_first"], 1) == 8.6
    assert round(exact["average_frequency_hz"], 1) == 3.6
    # the minimal time is where exact and sampled differ: exact localisation finds
    # 0.032 s, the 0.01 s sampled simulation gives the paper's 0.04 s
    assert exact["min_inter_event"] == pytest.approx(0.0317, abs=5e-4)
    sampled = paper_metrics(acc["acc_speed", 0.01].event_times, 40.0)
    assert round(sampled["min_inter_event"], 2) == 0.04
    assert sampled["first_event"] == pytest.approx(1.55)   # the next sample after 1.545 s
    assert round(sampled["max_inter_event_after_first"], 1) == 8.6


def test_acc_distance_case_sampled_differs_where_expected(acc):
    # the sampled run (h = 0.01 s) keeps t1 and coarsens the short gaps: min 0.06 s
    # (paper 0.05 s, matched by the exact run), so the paper's numbers come from exact
    # localisation for this case
    m = paper_metrics(acc["acc_distance", 0.01].event_times, 40.0)
    assert round(m["first_event"], 2) == 14.09
    assert m["min_inter_event"] == pytest.approx(0.06, abs=1e-9)


def test_exact_events_sit_on_the_trigger_surface(acc):
    # the event residual W(x, u_{n-1}) + sigma gamma(V(x)) is ~0 at every event t_n, n >= 1
    s = load_scenario("acc_speed")
    d = s.design
    r = acc["acc_speed", 0.0]
    X = d.to_design(r.event_states[1:])
    resid, _ = event_margin(d.W(X, r.controls[:-1]), d.gamma(d.V(X)), 0.9)
    scale = np.abs(d.W(X, r.controls[:-1]))
    assert np.all(np.abs(resid) <= 1e-6 * scale)


@pytest.mark.slow
def test_exact_locators_agree(acc):
    # matrix-exponential scan + brentq against solve_ivp terminal events
    ivp = run("acc_speed", locator="ivp")
    ref = acc["acc_speed", 0.0]
    assert ivp.n_events == ref.n_events
    np.testing.assert_allclose(ivp.event_times, ref.event_times, atol=1e-6)
    np.testing.assert_allclose(ivp.controls, ref.controls, rtol=1e-5, atol=1e-8)


@pytest.mark.slow
def test_anta_tabuada_two_events():
    # "During the first 200 s, only two events are detected at times t0 = 0 and
    #  t1 ~ 5.26, after which the control is fixed at u(t) ~ -6e-7."
    for r in (run("anta_tabuada"), run("anta_tabuada", locator="ivp")):
        assert r.n_events == 2
        assert r.event_times[1] == pytest.approx(5.2615, abs=1e-4)
        assert round(r.event_times[1], 2) == 5.26
        assert float(f"{r.controls[1, 0]:.0e}") == -6e-7
    sampled = run("anta_tabuada", 0.01)
    assert sampled.n_events == 2 and sampled.event_times[1] == pytest.approx(5.27)


@pytest.mark.parametrize("x0", [1.5, -0.7, 2.0])
def test_relay_two_events_at_abs_x0(x0):
    s = load_scenario("relay")
    r = simulate(s.design, [x0], SimConfig(t_end=3.0), s.strategy())
    assert r.n_events == 2
    assert r.event_times[1] == pytest.approx(abs(x0), abs=1e-9)
    np.testing.assert_array_equal(r.controls[:, 0], [-np.sign(x0), 0.0])
    assert r.status == "equilibrium"
    assert abs(r.final_state[0]) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("name,h", [("acc_distance", 0.0), ("acc_speed", 0.0),
                                    ("acc_distance", 0.01), ("acc_speed", 0.01),
                                    ("anta_tabuada", 0.0), ("anta_tabuada", 0.01),
                                    ("relay", 0.0), ("rotation_zeno", 0.0)])
def test_decay_bound_holds_on_the_whole_trajectory(name, h, acc):
    r = acc.get((name, h)) or run(name, h, max_events=3000, max_step=0.001
                                  if name == "rotation_zeno" else 0.01)
    assert r.max_ratio <= 1 + 1e-6, (name, h, r.max_ratio)
    assert r.bound_ok
    if h == 0.0:
        # continuous monitoring keeps W < 0, so V never increases (a sampled monitor
        # may let W turn positive for part of a period: no such guarantee there)
        assert np.all(np.diff(r.V) <= 1e-12 * np.maximum(r.V[:-1], 1e-300))


def test_zeno_guards_end_the_run_with_a_status():
    r = run("rotation_zeno", max_events=50, max_step=0.001)
    assert r.status == "max_events" and r.n_events == 50
    r = run("rotation_zeno", zeno_gap=0.01, max_step=0.001)
    assert r.status == "zeno_gap"
    assert r.inter_event[-1] < 0.01 <= r.inter_event[:-1].min()
