"""The rate on every interval (lyapet_ros.core.certificate.RateCheck): G(t) = Gamma(V(x(t)))
+ int sigma must not increase; checked in one pass, against closed forms."""
import contextlib
import io
import math

import numpy as np
import pytest

from lyapet_ros.cli.main import main
from lyapet_ros.core.certificate import (
    RATE_TOL,
    DecayBound,
    RateCheck,
    VRounding,
    decay_ratio,
    rate_check,
)
from lyapet_ros.core.monitor_loop import MonitorLoop
from lyapet_ros.core.rate import LinearRate, PowerRate, v_floor, v_leave
from lyapet_ros.meter.summary_text import certificate_verdict
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import format_summary

KAPPA, SIGMA, V0 = 2.0, 0.9, 4.0
RATE = LinearRate(KAPPA)


def check(t, V, sigma=SIGMA, rate=RATE, v_zero=0.0, schedule=None):
    bound = (DecayBound.start(rate, float(t[0]), float(V[0]), sigma) if schedule is None
             else DecayBound.piecewise(rate, float(t[0]), float(rate.Gamma(V[0])), schedule))
    c = RateCheck(bound, v_zero)
    return c, c.add(t, V)


@pytest.mark.parametrize("c", [SIGMA * KAPPA, KAPPA, 3.0])
def test_a_decay_at_least_as_fast_as_the_rate_holds_on_every_interval(c):
    """V = V0 exp(-c t) with c >= sigma kappa: G is non-increasing, every ratio <= 1."""
    t = np.linspace(0.0, 10.0, 2001)
    v, ratios = check(t, V0 * np.exp(-c * t))
    assert v.verdict.ok and v.verdict.max_ratio <= 1.0 + 1e-12 and v.verdict.n_checked == 2001
    assert np.all(ratios <= 1.0 + 1e-12)


def test_a_slower_decay_breaks_the_rate_by_the_closed_form_from_t0():
    """c < sigma kappa: the worst start is t_0 and the ratio at t is
    exp((sigma kappa - c) t), as the bound from t_0 says too."""
    c, t = 1.5, np.linspace(0.0, 5.0, 501)
    V = V0 * np.exp(-c * t)
    v, ratios = check(t, V)
    want = np.exp((SIGMA * KAPPA - c) * t)
    np.testing.assert_allclose(ratios[1:], want[1:], rtol=1e-12)
    assert v.verdict.t == 5.0 and v.verdict.s == 0.0 and not v.verdict.ok
    b = DecayBound.start(RATE, 0.0, V0, SIGMA).bound(t)
    np.testing.assert_allclose(decay_ratio(V, b, 0.0), want, rtol=1e-12)


def test_a_violation_the_bound_from_t0_hides_is_found_where_it_is():
    """V decays at the full rate kappa, then jumps up by r = 3 at t1 = 6 s: the bound from
    t_0 has the slack exp((1 - sigma) kappa t1) = e^1.2 = 3.32 > r and still holds, while
    restarted at the sample before t1 the rate breaks by exactly r exp(-(1 - sigma) kappa
    h)."""
    h, t1, r = 0.01, 6.0, 3.0
    t = np.round(np.arange(0.0, 10.0 + h / 2, h), 12)
    V = V0 * np.exp(-KAPPA * t) * np.where(t >= t1, r, 1.0)
    assert r < math.exp((1 - SIGMA) * KAPPA * t1)           # the slack hides it from t_0
    b = DecayBound.start(RATE, 0.0, V0, SIGMA).bound(t)
    assert decay_ratio(V, b, 0.0).max() <= 1.0
    v, _ = check(t, V)
    assert v.verdict.max_ratio == pytest.approx(r * math.exp(-(1 - SIGMA) * KAPPA * h),
                                                rel=1e-12)
    assert v.verdict.t == pytest.approx(t1) and v.verdict.s == pytest.approx(t1 - h)


def test_batches_give_the_verdict_of_one_pass():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.02, 3000))
    V = V0 * np.exp(-1.7 * t) * np.exp(0.05 * rng.standard_normal(3000))
    one, ratios = check(t, V)
    b = DecayBound.start(RATE, float(t[0]), float(V[0]), SIGMA)
    streamed = RateCheck(b, 0.0)
    cuts = [0, 777, 1554, 2331, 2990]
    parts = [streamed.add(t[a:b], V[a:b]) for a, b in zip(cuts, cuts[1:])]
    parts += [np.array([streamed.add_one(float(a), float(b))])     # one state at a time
              for a, b in zip(t[2990:], V[2990:])]
    np.testing.assert_array_equal(np.concatenate(parts), ratios)
    assert streamed.verdict.max_ratio == one.verdict.max_ratio
    assert (streamed.verdict.t, streamed.verdict.s) == (one.verdict.t, one.verdict.s)
    # brute force over every pair s <= t
    G = np.log(V) / KAPPA + SIGMA * (t - t[0])
    worst = max(math.exp(KAPPA * (G[j] - G[: j + 1].min())) for j in range(len(t)))
    assert one.verdict.max_ratio == pytest.approx(worst, rel=1e-9)


def test_sigma_changes_are_integrated_piece_by_piece():
    """sigma 0.9 up to t = 2, then 0.3: V = V0 exp(-0.4 kappa t) breaks the rate before
    and keeps it after."""
    t = np.linspace(0.0, 4.0, 401)
    V = V0 * np.exp(-0.4 * KAPPA * t)
    v, ratios = check(t, V, schedule=[(-math.inf, 0.9), (2.0, 0.3)])
    assert v.verdict.t == pytest.approx(2.0) and v.verdict.s == 0.0
    assert v.verdict.max_ratio == pytest.approx(math.exp(KAPPA * (0.9 - 0.4) * 2.0), rel=1e-9)
    assert np.all(ratios[t > 2.0 + 1e-9] < ratios[t <= 2.0 + 1e-9].max())


def test_at_the_numerical_floor_v_is_judged_against_the_floor():
    """V reaches 0 (the equilibrium), then drifts at rounding level: judged against
    v_floor, not against a restarted bound of 0; a drift beyond the floor is a violation."""
    t = np.linspace(0.0, 2.0, 201)
    V = np.where(t < 1.0, V0 * np.exp(-KAPPA * t), 0.0)
    V[150:] = 1e-22                                       # noise under the floor
    v, _ = check(t, V, v_zero=1e-20)
    assert v.verdict.ok
    V[180] = 1e-15                                       # beyond 1e3 v_zero: broken
    v, _ = check(t, V, v_zero=1e-20)
    assert not v.verdict.ok and v.verdict.t == pytest.approx(t[180])


def test_a_finite_time_rate_has_its_own_gamma():
    """gamma = kappa V^a, a = 1/2: V(t) = (sqrt(V0) - kappa c t / 2)^2 with c >= sigma
    holds, c < sigma breaks by the closed form of Gamma."""
    rate = PowerRate(KAPPA, 0.5)
    t = np.linspace(0.0, 0.9, 91)
    for c, ok in ((1.0, True), (0.5, False)):
        V = (math.sqrt(V0) - KAPPA * c * t / 2) ** 2
        verdict = rate_check(DecayBound.start(rate, 0.0, V0, SIGMA), t, V, 0.0)
        assert verdict.ok == ok
        if not ok:
            want = (V[-1] / (math.sqrt(V0) - KAPPA * SIGMA * t[-1] / 2) ** 2)
            assert verdict.max_ratio == pytest.approx(want, rel=1e-9)


def test_one_state_at_a_time_gives_the_verdict_and_ratios_of_one_pass():
    """The monitor's per-sample path (floats only) against the batch: a decay with a
    violation, sigma changed mid-run, the floor and a non-finite V."""
    h = 0.01
    t = np.round(np.arange(0.0, 12.0 + h / 2, h), 12)
    V = V0 * np.exp(-KAPPA * t) * np.where(t >= 6.0, 3.0, 1.0)
    V[700] = np.nan
    V[900:] = 0.0
    schedule = [(-math.inf, SIGMA), (3.0, 0.5), (8.0, 0.95)]
    batch, ratios = check(t, V, v_zero=1e-12, schedule=schedule)
    one = RateCheck(batch.bound, 1e-12)
    got = np.array([one.add_one(a, b) for a, b in zip(t, V)])
    np.testing.assert_allclose(got, ratios, rtol=1e-12)
    assert one.verdict == batch.verdict
    assert math.isinf(one.verdict.max_ratio) and one.verdict.t == t[700]


def test_spent_at_is_spent_for_one_time():
    b = DecayBound.piecewise(RATE, 1.0, 0.5, [(-math.inf, 0.9), (2.0, 0.5), (4.0, 0.95)])
    for tt in (0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 10.0):
        assert b.spent_at(tt) == pytest.approx(float(b.spent(tt)), abs=1e-15)


# -- rounding, the simulators, the monitor and the words ---------------------------------

PAPER = ["acc_distance", "acc_speed", "anta_tabuada", "rotation_zeno"]


@pytest.mark.parametrize("name", ["acc_speed", "acc_distance", "dc_motor_lqr"])
def test_v_rounding_bounds_what_the_last_bits_of_p_do_to_v(name):
    """Near the equilibrium V is a difference of large numbers: states one ulp apart in
    each coordinate give V's that differ by no more than VRounding says, and the bound is
    not vacuous (within a few hundred of the spread seen)."""
    d = load_scenario(name).design
    T, c = d.coordinate_map()                       # x = T p + c
    rng = np.random.default_rng(7)
    dV = VRounding(d)
    ratios = []
    for scale in (1e-3, 1e-6, 1e-9):
        x = scale * rng.standard_normal((200, d.model.n_states))
        p = np.linalg.solve(T, (x - c).T).T         # physical states near the equilibrium
        V = np.asarray(d.V(d.to_design(p)), dtype=float)
        bound = dV(p, V)
        spread = np.zeros(len(p))
        for _ in range(20):
            q = p + p * np.finfo(float).eps * rng.choice([-1.0, 0.0, 1.0], p.shape)
            spread = np.maximum(spread, np.abs(np.asarray(d.V(d.to_design(q))) - V))
        assert np.all(spread <= bound)
        one = [dV.at(pi.tolist(), vi) for pi, vi in zip(p, V)]      # the monitor's path
        np.testing.assert_allclose(one, bound, rtol=1e-12)
        ratios.append(np.max(bound / np.maximum(spread, bound * 1e-6)))
    assert min(ratios) < 1e3


@pytest.mark.parametrize("name", PAPER)
def test_the_exact_simulator_keeps_the_rate_on_every_interval(name):
    """The paper's continuous rule, with events located exactly: G never increases,
    so the worst ratio restarted at every state is 1 to 1e-9 (V's rounding allowed for)."""
    s = load_scenario(name)
    r = s.simulate(s.sim_config())
    assert r.rate is not None and r.rate.n_checked == len(r.t) > 100
    assert r.rate.max_ratio <= 1.0 + 1e-9
    assert r.rate_ok and r.certificate_held
    assert r.to_json()["decay"]["rate_ok"] is True


def test_the_plain_sampled_check_breaks_the_rate_between_two_samples():
    """acc_distance checked every 0.01 s only (``sampling: plain``, the paper's check): from
    t0 the bound holds with its slack; restarted at the sample before, the margin crossed
    zero unseen breaks the rate."""
    s = load_scenario("acc_distance").with_overrides(sampling="plain")
    r = s.simulate(s.sim_config(check_period=0.01))
    assert r.bound_ok and not r.rate_ok and not r.certificate_held
    assert r.rate.max_ratio == pytest.approx(1.000365, abs=2e-6)
    assert r.rate.t == pytest.approx(31.96) and r.rate.s == pytest.approx(31.95)
    j = r.to_json()["decay"]
    assert (j["bound_ok"], j["rate_ok"], j["certificate_held"]) == (True, False, False)
    assert j["rate_t"] == pytest.approx(31.96) and j["rate_s"] == pytest.approx(31.95)
    words = certificate_verdict(r)
    assert words.startswith("CERTIFICATE BROKEN: the rate on every interval (1.000365 at "
                            "t = 31.96 s from s = 31.95 s; from t0 held")
    assert "rate on every interval V(t) <= Gamma^-1(Gamma(V(s)) - sigma (t - s)) held: NO" \
        in format_summary(r)


def test_the_monitor_counts_a_violation_of_the_rate_the_bound_from_t0_hides():
    """The relay (sqrt V falls at 1 per s, the bound at sigma = 0.9): x = 1.5 - t, then at
    t = 0.5 x jumps from 1.0 to 1.04, still under the bound 1.05 from t0. Restarted at
    s = 0.49 the bound is 1.01 - 0.9 * 0.01 = 1.001: ratio (1.04 / 1.001)^2, once."""
    scen = load_scenario("relay")
    m = MonitorLoop(scen.design, scen.monitor, scen.strategy())
    ks = np.arange(0, 80)
    x = np.where(ks < 50, 1.5 - ks * 0.01, 1.54 - ks * 0.01)
    out = [m.take(int(k) * 10**7, np.array([xk])) for k, xk in zip(ks, x)]
    assert all(o.violation is None for o in out)                      # from t0: held
    got = [(k, o.rate_violation) for k, o in zip(ks, out) if o.rate_violation is not None]
    assert len(got) == 1 and got[0][0] == 50
    assert got[0][1] == pytest.approx((1.04 / 1.001) ** 2, rel=1e-9)
    (t, s, ratio), = m.rate_violations
    assert (t, s) == (pytest.approx(0.5), pytest.approx(0.49)) and ratio == got[0][1]
    c = m.counters()
    assert c["rate_violations"] == [[t, s, ratio]] and c["rate_max_ratio"] == ratio
    assert c["certificate_violations"] == []


#: events of the sampled event rule (h = 0.01 s) checked plain and sample-aware
SAMPLED_EVENTS = {"acc_distance": (76, 94), "acc_speed": (128, 142),
                  "double_integrator": (22, 26), "pendulum": (16, 17),
                  "dc_motor_lqr": (7, 6), "relay": (2, 2)}


@pytest.mark.parametrize("name", sorted(SAMPLED_EVENTS))
def test_the_sample_aware_rule_keeps_the_rate_on_every_interval(name):
    """The default sampled check predicts the margin over the next sample interval with
    the plant's model and fires at the last sample before it would reach 0: with the
    model exact, G never increases from sample to sample (1 to 1e-9), where the plain
    check of the same samples breaks it (but on the two that never come near 0)."""
    s = load_scenario(name)
    plain = s.with_overrides(sampling="plain")
    a, p = (x.simulate(x.sim_config(check_period=0.01)) for x in (s, plain))
    assert (p.n_events, a.n_events) == SAMPLED_EVENTS[name]
    assert a.rate.max_ratio <= 1.0 + 1e-9 and a.certificate_held
    assert p.rate_ok == (name in ("dc_motor_lqr", "relay"))
    # where both rules agree on an event, the aware one fires at the same sample or before
    assert a.event_times[1] <= p.event_times[1] + 1e-12


def test_the_cli_says_which_sampled_check_ran():
    """``--sampling plain`` is the paper's check; the default holds on acc_distance."""
    out = {}
    for how in ([], ["--sampling", "plain"]):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["simulate", "acc_distance", "--check-period", "0.01", *how]) == 0
        out[bool(how)] = buf.getvalue()
    assert "rate on every interval V(t) <= Gamma^-1(Gamma(V(s)) - sigma (t - s)) held: yes" \
        in out[False] and "control events 94 " in out[False]
    assert "held: NO (worst 1.000365 at t = 31.96 s from s = 31.95 s" in out[True] \
        and "control events 76 " in out[True]


def test_a_lost_state_sample_is_marked_as_an_interval_the_rule_did_not_cover():
    """The sample-aware window at t covers [t, t + h]; with the sample at t + h lost the
    monitor next sees t + 2 h, and (t + h, t + 2 h] was predicted by nobody: counted as
    uncovered, said in the verdict. Without a plan (plain) nothing is predicted, so
    nothing is marked beyond the missed sample itself."""
    from lyapet_ros.core.delay import delay_plan
    from lyapet_ros.core.trigger import sample_aware
    scen = load_scenario("acc_distance").with_overrides(t_end=2.0)
    ref = scen.reference()
    for sampling in ("aware", "plain"):
        s = scen.with_overrides(sampling=sampling)
        rule = s.strategy()
        plan = delay_plan(s.run, s.design, sample_aware(sampling, rule))
        m = MonitorLoop(s.design, s.monitor, rule, plan, s.run.sample_period)
        for k, p in enumerate(ref.p):
            if k not in (50, 120, 121):
                m.take(k * 10**7, p)
        assert m.missed == 3 and m.longest_gap == 2
        want = [[0.5, 0.51], [1.2, 1.22]] if sampling == "aware" else []
        got = m.counters()["uncovered"]
        assert len(got) == len(want)
        if want:
            np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("check_period", [None, 0.01], ids=["exact", "sampled"])
def test_a_loop_frozen_at_the_equilibrium_fires_again_once_it_drifts_off(check_period):
    """On acc_distance V reaches v_zero at about 95 s; the open loop under U(0) then drifts
    (a speed error of ~3e-11 m/s moves the gap), and V would pass the floor 1000 v_zero at
    about 200 s with no event (the rate on every interval 30.8 at 600 s). The loop fires
    again where V exceeds v_leave = 100 v_zero, so the rate holds on every interval over
    300 s; each event after a frozen one is where V crossed v_leave (exact: at it; sampled:
    the first sample above it)."""
    s = load_scenario("acc_distance").with_overrides(t_end=300.0)
    r = s.simulate(s.sim_config(**({} if check_period is None else
                                   {"check_period": check_period})))
    assert r.rate.max_ratio <= 1.0 + RATE_TOL and r.certificate_held
    d, v_zero = s.design, r.v_zero
    V_ev = np.asarray(d.V(d.to_design(np.asarray(r.event_states))), dtype=float)
    frozen = np.flatnonzero(V_ev[:-1] <= v_zero)
    assert frozen.size >= 3 and frozen[0] > 0 and 90 < r.event_times[frozen[0]] < 100
    left = V_ev[frozen + 1]
    if check_period is None:
        assert left == pytest.approx(v_leave(v_zero), rel=1e-6)
    else:
        assert np.all(left > v_leave(v_zero))
        assert np.all(left < 1.01 * v_leave(v_zero))   # the drift is slow: the first sample
    assert np.max(r.V[r.t > r.event_times[frozen[0]]]) < v_floor(v_zero)
