"""Dwell-time machinery, the strategies of Section III and the baselines, and compare."""
import math

import numpy as np
import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core import dwell
from lyapet_ros.core.strategies import STRATEGIES, StrategyOptions, make_strategy
from lyapet_ros.core.trigger import event_margin
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.offline.simulate import SimConfig, simulate
from lyapet_ros.report.compare import compare

RNG = np.random.default_rng(3)


def scen_design(name):
    s = load_scenario(name)
    return s, s.design


def held_margin(d, r, sigma):
    """W(x(t), u(t)) + sigma gamma(V(x(t))) on the recorded trajectory, u held between events."""
    idx = np.searchsorted(r.event_times, r.t, side="right") - 1
    X = d.to_design(r.p)
    return event_margin(d.W(X, r.controls[idx]), d.gamma(d.V(X)), sigma)[0]


def ball(n, R, m):
    v = RNG.normal(size=(m, n))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * R * RNG.uniform(0.01, 1, size=(m, 1))


def test_acc_constants_exact_match_numerical_estimates():
    s, d = scen_design("acc_distance")
    x0 = d.to_design(s.x0)
    exact = dwell.dwell_constants(d, x0)
    est = dwell.estimate_constants(d, x0)
    assert exact.kind == "bound" and est.kind == "estimate"
    A = d.affine_loop().A
    assert exact.kappa == pytest.approx(np.linalg.norm(A, 2))
    assert est.kappa == pytest.approx(exact.kappa, rel=1e-6)
    assert est.nu == pytest.approx(1.0, rel=1e-6)
    assert est.M == pytest.approx(exact.M, rel=1e-4)
    # eq. (def-mu) and eq. (tau) by hand
    mu = math.sqrt(math.e) * max(exact.kappa, 1.0 * (1 + exact.kappa * math.sqrt(math.e)))
    assert exact.mu == pytest.approx(mu)
    assert dwell.tau(d, x0, 0.9) == pytest.approx(
        min(0.1**2 / (mu**2 * exact.M**2), 1 / (1 + 2 * exact.kappa)))


@pytest.mark.slow
@pytest.mark.parametrize("name, R", [("acc_distance", 25.0), ("anta_tabuada", 0.5)])
def test_tau_is_uniformly_positive_on_a_compact_set(name, R):
    s, d = scen_design(name)
    pts = ball(len(d.coord_names), R, 12)
    taus = np.array([dwell.tau(d, x, 0.9) for x in pts])
    assert np.all(taus > 0)
    # uniformly: bounded below by tau on the enclosing sublevel set (tau_min, eq. tau-min)
    edge = np.zeros(len(d.coord_names))
    edge[0] = R
    t_edge = dwell.tau(d, edge, 0.9)
    assert t_edge > 0 and np.all(taus >= t_edge * (1 - 1e-6))
    assert dwell.tau_min(d, edge, 0.9) == pytest.approx(t_edge, rel=1e-6)


def test_P_holds_at_the_feedback_of_the_point_itself():
    # eq. (auxaux): P(x*, U(x*)) is true for every x* != 0
    s, d = scen_design("acc_distance")
    st = make_strategy("petc", d, StrategyOptions(sigma_tilde=0.95, K=1.5), d.to_design(s.x0))
    for x in ball(3, 17.0, 30):
        assert st.P(x, d.U(x))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["acc_distance", "anta_tabuada"])
@pytest.mark.parametrize("strategy", ["self", "periodic", "petc"])
def test_guaranteed_variants_keep_the_decay_bound(name, strategy):
    s, d = scen_design(name)
    st = s.strategy(strategy=strategy, period=0.0, tau_scale=1.0)
    r = s.simulate(s.sim_config(max_events=300, max_samples=3000), st)
    assert r.status in ("max_events", "max_samples")
    assert r.bound_ok and r.max_ratio <= 1 + 1e-6
    # Theorem 2 / 3: W(x(t), u_n) < -sigma gamma(V(x(t))) on the whole recorded run
    assert np.max(held_margin(d, r, 0.9)) < 0
    if strategy == "periodic":     # t_{n+1} - t_n = tau_* = tau_min(x0)
        np.testing.assert_allclose(np.diff(r.event_times), st.period, rtol=1e-9)
        assert st.period == pytest.approx(dwell.tau_min(d, d.to_design(s.x0), 0.9))


def test_practical_period_beyond_the_bound_is_flagged():
    s, d = scen_design("acc_distance")
    st = s.strategy(strategy="periodic", period=0.01)
    assert not st.guaranteed and "exceeds" in st.note and "no formal guarantee" in st.note


@pytest.mark.slow
def test_predictive_reproduces_event_times():
    s, d = scen_design("acc_speed")
    ev = s.simulate()
    pr = s.simulate(rule=s.strategy(strategy="predictive"))
    assert pr.n_events == ev.n_events
    np.testing.assert_allclose(pr.event_times, ev.event_times, atol=1e-9)
    # on the sample grid it fires at the first sample at or after its predicted time, as
    # the paper's plain check does (the sample-aware check fires a sample before)
    plain = s.with_overrides(sampling="plain")
    evs = plain.reference()
    prs = plain.reference(plain.strategy(strategy="predictive"))
    np.testing.assert_array_equal(prs.event_times, evs.event_times)


def test_tabuada_threshold_and_its_guarantee():
    s, d = scen_design("acc_distance")
    st = s.strategy(strategy="tabuada")
    # c = (1 - sigma)(k - 1) / |b K| for the linear ACC loop (module docstring)
    b = np.array([0.0, 0.0, -1.0 / 0.3])
    K = d.U(np.eye(3)).ravel() - d.U(np.zeros(3))[0]
    assert st.c == pytest.approx(0.1 * 0.01 / np.linalg.norm(np.outer(b, K), 2))
    r = simulate(d, s.x0, SimConfig(t_end=10.0), st)
    assert r.bound_ok and np.max(held_margin(d, r, 0.9)) <= 1e-12


def test_seuret_and_continuous_baselines_run():
    s, d = scen_design("anta_tabuada")
    se = s.simulate(rule=s.strategy(strategy="seuret"))
    # mu = sigma alpha_3(|x|) with alpha_3(r) = r^4/2 is less strict than sigma gamma(V)
    # = sigma r^4/4, so Seuret's rule fires no later than eq. (alg1) here
    assert se.n_events == 2 and se.event_times[1] < 5.2615
    co = s.simulate(rule=s.strategy(strategy="continuous"))
    assert co.source == "offline-continuous" and co.bound_ok


def test_strategy_configuration_errors_are_named():
    s, d = scen_design("acc_distance")
    x0 = d.to_design(s.x0)
    with pytest.raises(ParameterError, match="'sigma_tilde' = 0.8"):
        make_strategy("petc", d, StrategyOptions(sigma_tilde=0.8), x0)
    with pytest.raises(ParameterError, match="'K' = 1.0"):
        make_strategy("petc", d, StrategyOptions(K=1.0), x0)
    with pytest.raises(ParameterError, match="'strategy' = 'magic'"):
        make_strategy("magic", d, StrategyOptions(), x0)
    sa, da = scen_design("anta_tabuada")
    with pytest.raises(ParameterError, match="'strategy' = 'tabuada'"):
        make_strategy("tabuada", da, StrategyOptions(), da.to_design(sa.x0))
    # sigma~ is petc's: another strategy does not refuse it (it never uses it)
    assert make_strategy("event", d, StrategyOptions(sigma=0.99), x0).sigma == 0.99


@pytest.mark.parametrize("r_star", [0.5, 0.2, 0.1, 0.05])
def test_appendix_b_first_inter_event_bound(r_star):
    s, d = scen_design("rotation_zeno")
    r = simulate(d, [r_star, 0.0], SimConfig(t_end=3.0, max_events=400, max_step=1e-3))
    bound = (r_star * math.sqrt(1 + r_star**2) * math.atan(r_star)
             / (r_star * math.sqrt(1 + r_star**2) + 1 - r_star**2))
    assert 0 < r.inter_event[0] <= bound
    assert r.status == "max_events"          # Zeno: the guard ends the run, with a status
    assert r.bound_ok


@pytest.mark.slow
def test_appendix_b_inter_event_times_shrink_with_r():
    s, d = scen_design("rotation_zeno")
    firsts = [simulate(d, [r, 0.0], SimConfig(t_end=1.0, max_events=3, max_step=1e-4))
              .inter_event[0] for r in (0.5, 0.2, 0.1, 0.05, 0.02)]
    assert np.all(np.diff(firsts) < 0)
    r = simulate(d, [0.5, 0.0], SimConfig(t_end=3.0, max_events=2000, max_step=1e-3,
                                          zeno_gap=1e-3))
    assert r.status == "zeno_gap" and r.inter_event[-1] < 1e-3


@pytest.mark.slow
def test_compare_has_one_row_per_strategy_with_the_individual_numbers():
    s = load_scenario("acc_distance").with_overrides(t_end=10.0)
    res = compare(s, max_events=100)
    names = [r["strategy"] for r in res["rows"]]
    assert names == ["event", "self", "self", "periodic", "periodic", "petc", "petc",
                     "predictive", "tabuada", "seuret", "continuous"]
    assert list(dict.fromkeys(names)) == list(STRATEGIES)      # the registry's order
    for row in res["rows"]:
        if row["strategy"] in ("event", "tabuada", "petc"):
            kw = {"period": 0.01} if row["practical"] else {}
            r = s.simulate(s.sim_config(max_events=100, max_samples=100_000),
                           s.strategy(strategy=row["strategy"], **kw))
            assert row["control_messages"] == r.n_events, row["variant"]
            assert row["max_ratio"] == pytest.approx(r.max_ratio)
    # each rule states its own guaranteed dwell time
    bound = {r["variant"]: r["guaranteed_dwell_s"] for r in res["rows"]}
    tmin = res["tau_min_x0"]
    assert bound["event"] == bound["self (guaranteed)"] == bound["predictive"] == \
        pytest.approx(tmin)
    assert bound["periodic (guaranteed)"] == pytest.approx(tmin)     # tau_* = tau_min(x0)
    assert 0 < bound["petc (guaranteed)"] < tmin   # inf tau^0 < tau_min (sigma~ < 1, K > 1)
    for v in ("periodic (practical, h = 0.01 s)", "petc (practical, h = 0.01 s)", "tabuada",
              "seuret", "continuous"):
        assert bound[v] is None, v
