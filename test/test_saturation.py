"""Actuator limits (docs/saturation.md): a control outside [u_min, u_max] acts as
sat(u) = clip(u, u_min, u_max), in the plant node and in every offline simulator alike;
the reports count the saturated controls and say the decay bound is not guaranteed.

The closed forms are those of the scalar integrator x' = u under U(x) = -k x, V = x^2,
gamma(V) = 2 k V (the rate the loop certifies), with |u| <= L and k x0 > L: the saturated
plant ramps, x(t) = x0 - L t, while the monitor, which watches W(x, u_0) = -2 k x0 x with
u_0 = -k x0 as it computed it, fires when the margin x (sigma 2 k x - 2 k x0) crosses 0:
at x = 0, t_1 = x0 / L (the unsaturated loop gets there at t = 1 / k)."""
import json

import numpy as np
import pytest

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.plant_loop import SampledPlant
from lyapet_ros.api.system import System
from lyapet_ros.core.assumptions import check_limits, limits_warning
from lyapet_ros.core.result import RunResult
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.offline.simulate import simulate
from lyapet_ros.report.text import certificate_verdict, format_summary

from conftest import CONFIG

X0, L, K, SIGMA = 2.0, 0.5, 1.0, 0.9


def integrator(x0=X0, limit=L, **settings):
    """The scalar integrator's scenario under |u| <= limit."""
    sys_ = System.linear([[0.0]], [1.0], K=[[K]], P=[[1.0]], u_min=[-limit],
                         u_max=[limit], state_names=["x"], input_names=["u"],
                         name="integrator_sat")
    return sys_.scenario([x0], sigma=SIGMA, t_end=settings.pop("t_end", 6.0), **settings)


def motor_text() -> str:
    """dc_motor_lqr's params file with a 1 V supply (U(x0) = -10 V) and t_end 20 s."""
    text = (CONFIG / "dc_motor_lqr.yaml").read_text()
    for a, b in (("[-24.0]", "[-1.0]"), ("[24.0]", "[1.0]"), ("t_end: 10.0", "t_end: 20.0")):
        assert a in text
        text = text.replace(a, b)
    return text


@pytest.fixture
def motor(tmp_path):
    """``motor() -> Scenario``: dc_motor_lqr with the 1 V supply, from its own file (the
    nodes read the plant_sim section as the file gives it)."""
    f = tmp_path / "dc_motor_1v.yaml"
    f.write_text(motor_text())
    return lambda: load_scenario(str(f))


# -- the actuator -----------------------------------------------------------------------
def test_sat_clips_componentwise_and_leaves_a_control_inside_unchanged():
    lim = ActuatorLimits((-1.0, 0.0), (1.0, 2.0), ("a", "b"))
    u = np.array([0.1 + 0.2, 1.9999999999999998])
    assert not lim.saturates(u) and lim.sat(u).tolist() == u.tolist()   # the same floats
    assert lim.saturates(np.array([-3.0, 1.0]))
    assert lim.sat(np.array([-3.0, 5.0])).tolist() == [-1.0, 2.0]
    assert lim.saturates(np.array([[0.0, 1.0], [0.0, 2.5]])).tolist() == [False, True]
    assert lim.describe() == "a in [-1, 1], b in [0, 2]"


@pytest.mark.parametrize("name, bound", [("acc_distance", 10.0), ("relay", 10.0),
                                         ("anta_tabuada", 1000.0), ("pendulum", 50.0),
                                         ("dc_motor_lqr", 24.0)])
def test_the_limits_are_the_plants_its_parameters_or_the_models_u_bound(name, bound):
    lim = load_scenario(name).limits
    assert set(lim.u_min) == {-bound} and set(lim.u_max) == {bound}


@pytest.mark.parametrize("values, needle", [
    ({"u_min": [2.0], "u_max": [1.0]}, "invalid parameter 'u_min' = [2.0]: allowed u_min "
                                       "<= u_max = [1.0]"),
    ({"u_min": [-1.0, -2.0]}, "invalid parameter 'u_min' = [-1.0, -2.0]: allowed empty or "
                              "1 numbers (v)")])
def test_bad_limits_are_refused_when_the_file_is_loaded(tmp_path, values, needle):
    text = (CONFIG / "dc_motor_lqr.yaml").read_text().split("plant_sim:")[0]
    body = "".join(f"    {k}: {v}\n" for k, v in values.items())
    (tmp_path / "m.yaml").write_text(text + "plant_sim:\n  ros__parameters:\n" + body)
    with pytest.raises(ParameterError) as e:
        load_scenario(str(tmp_path / "m.yaml"))
    assert str(e.value) == needle


def test_the_sampled_plant_ramps_under_a_saturated_control_and_books_it():
    m = get_model("integrator")
    h = 0.01
    plant = SampledPlant(ZohPropagator(m, m.make_params()), [X0], h,
                         limits=ActuatorLimits.of(m, [-L], [L]))
    plant.advance(0)
    plant.playout.add(0.0, np.array([-K * X0]), 0.0, first=True)
    (a,) = plant.play_at_sample()
    assert plant.u.tolist() == [-L] and plant.saturated == [a] and a.at == 0.0
    x = [plant.advance(k)[0] for k in range(1, 101)]
    np.testing.assert_allclose(x, X0 - L * h * np.arange(1, 101), rtol=0, atol=1e-13)
    plant.playout.add(1.0, np.array([0.25]), 1.0)          # inside: applied as it is
    plant.play_at_sample()
    assert plant.u.tolist() == [0.25] and len(plant.saturated) == 1


# -- the offline simulators, in closed form -----------------------------------------------
def worst_ratio() -> float:
    """max over t of V(t) / bound(t) = (1 - a t)^2 exp(b t), a = L / x0, b = sigma 2 k: at
    1 - a t* = 2 a / b."""
    a, b = L / X0, SIGMA * 2 * K
    return (2 * a / b) ** 2 * np.exp(b / a - 2.0)


@pytest.mark.parametrize("locator", ["scan", "ivp"])
def test_the_exact_event_rule_fires_when_the_saturated_ramp_reaches_zero(locator):
    scen = integrator()
    res = scen.simulate(scen.sim_config(locator=locator))
    assert res.n_events == 2 and res.status == "equilibrium"
    assert res.event_times[1] == pytest.approx(X0 / L, abs=1e-8)      # not 1 / k = 1
    assert res.controls[0].tolist() == [-K * X0]      # what the monitor computed and sent
    ramp = res.t <= X0 / L
    np.testing.assert_allclose(res.p[ramp, 0], X0 - L * res.t[ramp], rtol=0, atol=1e-9)
    s = res.saturation
    assert s.saturated.tolist() == [True, False] and s.count == 1
    np.testing.assert_allclose(s.intervals, [[0.0, X0 / L]], atol=1e-8)
    assert res.max_ratio == pytest.approx(worst_ratio(), rel=1e-4)     # 13.99: broken
    assert not res.bound_ok and not res.guaranteed
    free = System.linear([[0.0]], [1.0], K=[[K]], P=[[1.0]]).scenario([X0], sigma=SIGMA,
                                                                      t_end=6.0)
    r0 = free.simulate()                 # within +-1000: the paper's loop, held
    assert r0.event_times[1] == pytest.approx(1.0 / K) and r0.bound_ok and r0.guaranteed


def test_the_sampled_simulator_ramps_and_fires_at_the_first_sample_past_zero():
    scen = integrator(x0=X0 + 0.001, t_end=4.5, sampling="plain")   # the paper's check
    res = scen.reference()
    assert res.event_times[1] == pytest.approx(4.01, abs=1e-12)       # x_401 = -0.004
    k = np.arange(402)
    np.testing.assert_allclose(res.p[:402, 0], X0 + 0.001 - L * 0.01 * k, rtol=0, atol=1e-12)
    s = res.saturation
    assert s.count == 1 and s.saturated[0] and not s.saturated[1:].any()
    np.testing.assert_allclose(s.intervals, [[0.0, 4.01]], atol=1e-12)
    assert np.all(np.abs(res.controls[1:]) < L) and not res.guaranteed


def test_the_continuous_loop_saturates_until_k_x_is_within_the_limit():
    # x' = sat(-k x): x0 - L t until k x = L at t_s = (x0 - L / k) / L, then exponential
    scen = integrator(strategy="continuous")
    res = scen.simulate()
    t_s = (X0 - L / K) / L                                             # 3 s
    on = res.t <= t_s
    np.testing.assert_allclose(res.p[on, 0], X0 - L * res.t[on], rtol=0, atol=1e-8)
    after = res.t >= t_s
    np.testing.assert_allclose(res.p[after, 0], L / K * np.exp(-K * (res.t[after] - t_s)),
                               rtol=1e-7, atol=0)
    s = res.saturation
    assert s.count == 1 and s.intervals.shape == (1, 2) and s.intervals[0, 0] == 0.0
    assert s.intervals[0, 1] == pytest.approx(t_s, abs=0.011)           # on the 10 ms grid


def test_a_delayed_saturated_control_ramps_from_its_arrival():
    scen = integrator()
    res = scen.simulate(scen.sim_config(delay=0.1))
    assert res.event_times[1] == pytest.approx(X0 / L + 0.1, abs=1e-8)
    np.testing.assert_allclose(res.saturation.intervals, [[0.1, X0 / L + 0.2]], atol=1e-8)


def test_the_delay_aware_exact_run_sends_early_on_the_saturated_flow():
    scen = integrator().with_overrides(delay_bound=0.1)
    res = scen.simulate()
    assert res.event_times[1] == pytest.approx(X0 / L - 0.1, abs=1e-8)
    assert res.event_states[1][0] == pytest.approx(L * 0.1, abs=1e-8)   # on the ramp
    assert res.saturation.count == 1


# -- unchanged inside the limits ----------------------------------------------------------
@pytest.mark.parametrize("name, t_end", [
    pytest.param("acc_distance", 15.0, marks=pytest.mark.slow), ("acc_speed", 10.0),
    ("anta_tabuada", 10.0), ("relay", 3.0),
    pytest.param("rotation_zeno", 1.0, marks=pytest.mark.slow),
    pytest.param("dc_motor_lqr", 10.0, marks=pytest.mark.slow), ("double_integrator", 10.0),
    ("pendulum", 5.0)])
@pytest.mark.parametrize("check_period", [0.0, 0.01])
def test_runs_inside_the_limits_are_the_same_floats_as_without_them(name, t_end,
                                                                    check_period):
    scen = load_scenario(name).with_overrides(t_end=t_end)
    cfg, rule = scen.sim_config(check_period=check_period), scen.strategy()
    a = scen.simulate(cfg, rule)
    b = simulate(scen.design, scen.x0, cfg, rule, scenario=scen.name)      # no limits
    for f in ("event_times", "controls", "event_states", "t", "p", "V", "bound"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.saturation.count == 0 and a.saturation.guaranteed and b.saturation is None
    assert a.guaranteed == b.guaranteed and a.status == b.status


def test_the_continuous_rule_inside_the_limits_is_unchanged():
    scen = load_scenario("acc_speed").with_overrides(t_end=5.0, strategy="continuous")
    a = scen.simulate()
    b = simulate(scen.design, scen.x0, scen.sim_config(), scen.strategy())
    np.testing.assert_array_equal(a.p, b.p)
    assert a.saturation.guaranteed


# -- reports -------------------------------------------------------------------------------
def test_reports_say_how_many_controls_saturated_from_when_and_not_guaranteed(motor):
    res = motor().reference()
    assert res.n_events == 6 and res.saturation.count == 1
    verdict = certificate_verdict(res)
    assert verdict.startswith("CERTIFICATE BROKEN (V/bound 1629.505611 at t = 0.01 s; ")
    assert verdict.endswith("; not guaranteed: 1 of 6 controls saturated, from t = 0 s")
    text = format_summary(res)
    assert "; not guaranteed: 1 of 6 controls saturated, from t = 0 s" in text
    assert ("actuator limits v in [-1, 1]: 1 of 6 controls saturated, from t = 0 s; "
            "saturated controls in force over [0, 9.92] s (9.92 s in all)") in text
    data = json.loads(json.dumps(res.to_json()))
    assert data["guaranteed"] is False
    assert {k: data["saturation"][k] for k in ("u_min", "u_max", "controls_saturated",
                                               "first_stamp", "intervals", "guaranteed")
            } == {"u_min": [-1.0], "u_max": [1.0], "controls_saturated": 1,
                  "first_stamp": 0.0, "intervals": [[0.0, 9.92]], "guaranteed": False}
    back = RunResult.from_json(data)
    assert back.to_json() == res.to_json()
    held = load_scenario("dc_motor_lqr").reference()
    assert held.to_json()["saturation"]["controls_saturated"] == 0
    assert "saturat" not in format_summary(held) + certificate_verdict(held)


# -- the start-up check ------------------------------------------------------------------
def test_the_start_up_check_gives_u_x0_and_the_worst_point_of_b_x0_in_closed_form(motor):
    scen = motor()
    d = scen.design
    c = check_limits(d, scen.x0, scen.limits)
    V0, k = float(d.V(scen.x0)), d.K[0]
    sup = np.sqrt(V0 * k @ np.linalg.solve(d.P, k))        # max of |K x| on {V <= V0}
    assert c.exact and c.U_x0[0] == pytest.approx(-10.0) and not c.x0_inside
    assert abs(c.U[0]) == pytest.approx(sup, rel=1e-12) and c.excess == pytest.approx(sup - 1)
    assert float(d.V(c.x)) == pytest.approx(V0, rel=1e-12)           # on the boundary
    assert limits_warning(d, scen.x0, scen.limits) == (
        "actuator limits v in [-1, 1]: U(x0) = (v=-10) leaves them, so u0 acts saturated "
        "and the decay bound is not guaranteed (docs/saturation.md); on B(x0) = {V <= "
        f"V(x0)}} U reaches (v={c.U[0]:.6g}) at x = (theta={c.x[0]:.6g}, "
        f"omega={c.x[1]:.6g}), the worst direction, in closed form")
    assert limits_warning(d, scen.x0, load_scenario("dc_motor_lqr").limits) is None


def test_the_sampled_check_agrees_with_the_closed_form(monkeypatch, motor):
    scen = motor()
    d = scen.design
    exact = check_limits(d, scen.x0, scen.limits)
    monkeypatch.setattr(d, "affine_loop", lambda: None)
    sampled = check_limits(d, scen.x0, scen.limits)
    assert not sampled.exact and sampled.points == 1 + 4096 + 1024
    assert sampled.excess <= exact.excess + 1e-9
    assert sampled.excess == pytest.approx(exact.excess, rel=1e-4)


def test_the_start_up_check_warns_where_u0_is_inside_but_b_x0_is_not():
    scen = load_scenario("pendulum").with_overrides(u_min=(-5.0,), u_max=(5.0,))
    text = limits_warning(scen.design, scen.x0, scen.limits)
    assert text.startswith("actuator limits torque in [-5, 5]: U(x0) = (torque=-4.12899) is within "
                           "them, but the theory does not keep U there: on B(x0)")
    assert "the worst of 5121 points checked" in text


@pytest.mark.slow
def test_lyapet_simulate_warns_and_reports_the_saturation(tmp_path, lyapet):
    f = tmp_path / "m.yaml"
    f.write_text(motor_text())
    p = lyapet("simulate", str(f), "--check-period", "0.01", "--json", str(tmp_path / "r.json"))
    assert p.returncode == 0, p.stderr
    warn = [ln for ln in p.stderr.splitlines() if ln.startswith("lyapet: warning: actuator")]
    assert len(warn) == 1 and "U(x0) = (v=-10) leaves them" in warn[0]
    assert "not guaranteed: 1 of 6 controls saturated, from t = 0 s" in p.stdout
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["saturation"]["controls_saturated"] == 1 and rep["guaranteed"] is False


# -- over DDS ------------------------------------------------------------------------------
@pytest.mark.ros
def test_a_saturating_lockstep_run_completes_and_equals_the_offline_reference(domain_id,
                                                                            motor):
    # before, the plant refused u0 = -10 as out_of_limits and asked again until it stalled
    from lyapet_ros.report.text import compare_with_reference
    from lyapet_ros.tools.runner import RunOptions, run_dds

    scen = motor()
    ref = scen.reference()
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    assert rep.status == "complete" and rep.dds.tally_complete
    assert ref.n_events == rep.n_events == 6
    np.testing.assert_array_equal(np.round(rep.event_times * 1e9).astype(np.int64),
                                  np.round(ref.event_times * 1e9).astype(np.int64))
    np.testing.assert_allclose(rep.controls, ref.controls, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)      # every state
    assert compare_with_reference(rep, ref)["identical"]
    plant = rep.dds.nodes["plant_sim"]
    assert plant.controls_rejected == {} and plant.controls_applied == 6
    assert plant.saturated == [[0.0, 0.0]] and plant.u_limits == [[-1.0], [1.0]]
    assert rep.saturation.count == ref.saturation.count == 1
    assert rep.saturation.saturated.tolist() == ref.saturation.saturated.tolist()
    np.testing.assert_array_equal(rep.saturation.intervals, ref.saturation.intervals)
    assert rep.max_ratio == pytest.approx(ref.max_ratio, rel=1e-12) and not rep.bound_ok
    assert not rep.guaranteed and certificate_verdict(rep).endswith(
        "; not guaranteed: 1 of 6 controls saturated, from t = 0 s")
    assert RunResult.from_json(rep.to_json()).to_json() == rep.to_json()
