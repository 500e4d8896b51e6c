"""What the real plant adds to the model: measurement noise, a disturbance and model
mismatch, offline (the plant simulator's own arithmetic)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.perturbation import Perturbation, noise_at, parse_disturbance
from lyapet_plant_sim.core.plant_loop import SampledPlant
from lyapet_ros.api import System, simulate
from lyapet_ros.core.result import RunResult
from lyapet_ros.offline.scenario import load_scenario

ACC_NOISE = (0.01, 0.005, 0.005)


@pytest.fixture(scope="module")
def acc():
    return load_scenario("acc_distance").with_overrides(t_end=20.0)


def same_run(a: RunResult, b: RunResult) -> None:
    np.testing.assert_array_equal(a.event_times, b.event_times)
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.p, b.p)


def test_a_plant_without_departures_is_the_model_to_the_bit(acc):
    assert not acc.perturbation.active
    plain = acc.reference()
    assert plain.perturbation is None
    # departures that are there but zero: w = 0, noise bounds 0, the model's own tau
    for zero in (dict(measurement_noise=(0.0, 0.0, 0.0)), dict(plant_model_params="tau=0.3")):
        same_run(acc.with_overrides(**zero).reference(), plain)
    # a disturbance of zero runs the augmented [u; w] propagator: the same to rounding
    r = acc.with_overrides(disturbance="step:0:0").reference()
    np.testing.assert_array_equal(r.event_times, plain.event_times)
    np.testing.assert_allclose(r.p, plain.p, rtol=0, atol=1e-9)


def test_noise_is_a_function_of_seed_and_sample_and_stays_in_its_bound():
    b = np.array(ACC_NOISE)
    for kind in ("uniform", "gaussian"):
        draws = np.array([noise_at(b, kind, 7, k) for k in range(4000)])
        assert np.all(np.abs(draws) <= b)
        np.testing.assert_array_equal(draws[123], noise_at(b, kind, 7, 123))   # any order
        assert not np.array_equal(draws[5], noise_at(b, kind, 8, 5))
        # uniform fills its bound (var b^2/3); gaussian: sd b/3, clipped at 3 sd
        var = (b**2 / 3) if kind == "uniform" else (b / 3) ** 2 * 0.973
        np.testing.assert_allclose(draws.var(axis=0), var, rtol=0.1)


def test_the_monitor_sees_the_measurement_and_the_verdict_is_on_the_truth(acc):
    noisy = acc.with_overrides(measurement_noise=ACC_NOISE, noise_seed=3)
    r = noisy.reference()
    again = noisy.reference()
    same_run(r, again)                                     # the same seed, the same run
    other = acc.with_overrides(measurement_noise=ACC_NOISE, noise_seed=4).reference()
    assert not np.array_equal(r.event_times, other.event_times)
    # each event's state is the measurement: truth + n_k with |n_k| within the bound
    k = np.rint(r.event_times / 0.01).astype(int)
    n = r.event_states - r.p[k]
    assert np.all(np.abs(n) <= np.array(ACC_NOISE) + 1e-12) and np.any(n != 0)
    np.testing.assert_array_equal(r.event_states[3], r.p[k[3]] + noise_at(
        np.array(ACC_NOISE), "uniform", 3, k[3]))
    # V is the true state's: the trajectory is the plant's
    np.testing.assert_array_equal(r.V, acc.design.V(acc.design.to_design(r.p)))
    assert r.perturbation["measurement_noise"] == list(ACC_NOISE)
    assert RunResult.from_json(json.loads(json.dumps(r.to_json()))).perturbation == (
        r.perturbation)


def test_noise_makes_the_papers_rule_chatter_and_breaks_the_rate(acc):
    """The chatter Borgers & Heemels (2014) predict for static rules: with 1 cm / 5 mm/s
    / 5 mm/s^2 of noise the event rule fires at consecutive samples, many times the
    messages, and the rate on every interval breaks while the bound from t0 holds."""
    plain = acc.with_overrides(t_end=40.0).reference()
    r = acc.with_overrides(measurement_noise=ACC_NOISE, t_end=40.0).reference()
    assert r.n_events > 4 * plain.n_events
    assert np.sum(np.isclose(np.diff(r.event_times), 0.01)) > 50
    assert r.bound_ok and r.rate_ok is False


def test_a_constant_disturbance_on_a_scalar_plant_follows_the_closed_form():
    """x' = a x + b u + w with u, w held: x(h) = e^{ah} x + (e^{ah} - 1)/a (b u + w)."""
    a, b, w, h = -0.7, 2.0, 0.3, 0.01
    model = get_model("linear")
    params = model.make_params({"A": (a,), "B": (b,)})
    model = model.for_params(params)
    pert = Perturbation.of(model, params, disturbance=f"step:{w}:0")
    plant = SampledPlant(ZohPropagator(model, params), [1.5], h, perturbation=pert)
    plant.advance(0)
    plant.hold(np.array([0.4]))
    x = 1.5
    for k in range(1, 301):
        x = np.exp(a * h) * x + np.expm1(a * h) / a * (b * 0.4 + w)
        assert plant.advance(k)[0] == pytest.approx(x, rel=1e-13, abs=1e-15)
    # and the general integrator (no affine form) agrees with the exact one
    num = SampledPlant(ZohPropagator(model, params, exact=False), [1.5], h,
                       perturbation=pert)
    num.advance(0)
    num.hold(np.array([0.4]))
    assert num.advance(300)[0] == pytest.approx(x, rel=1e-9)


def test_a_disturbance_is_held_at_the_midpoint_of_each_sample_interval():
    brake = parse_disturbance("lead_brake:3:20:1")
    assert brake.bound == 3.0
    assert brake.w(19.995, 1)[0] == 0.0
    assert brake.w(20.005, 1)[0] == pytest.approx(-0.015)
    assert brake.w(25.0, 1)[0] == -3.0
    u = parse_disturbance("uniform:0.5", seed=2)
    assert u.p == (0.5, 0.1) and u.bound == 0.5
    np.testing.assert_array_equal(u.w(0.01, 2), u.w(0.09, 2))       # held 0.1 s
    assert not np.array_equal(u.w(0.01, 2), u.w(0.11, 2))
    assert parse_disturbance("") is None


def test_a_braking_lead_closes_the_gap_the_fixed_v0_design_cannot_see(acc):
    """The ACC's disturbance is the lead's speed: braking at 3 m/s^2 for 1 s takes 1.5 m
    of gap in that second and 3 m in every second after it, which no event answers."""
    r = acc.with_overrides(disturbance="lead_brake:3:20:1", t_end=30.0).reference()
    plain = acc.with_overrides(t_end=30.0).reference()
    k = np.searchsorted(r.t, 20.0)
    drift = (plain.p[:, 0] - r.p[:, 0])[k:]
    assert drift[-1] > 20.0
    assert r.rate_ok is False and r.perturbation["disturbance_bound"] == 3.0


def test_a_mismatched_plant_is_integrated_with_its_own_parameters(acc):
    r = acc.with_overrides(plant_model_params="tau=0.45").reference()
    plain = acc.reference()
    assert r.n_events != plain.n_events
    assert r.perturbation["plant_model_params"] == "tau=0.45"
    lin = System.linear([[0.0, 1.0], [-2.0, -3.0]], [[0.0], [1.0]])
    x0 = (1.0, 0.0)
    base = simulate(lin, x0, sample_period=0.01, t_end=5.0)
    off = simulate(lin, x0, sample_period=0.01, t_end=5.0,
                   mismatch={"A": [0.0, 1.0, -2.2, -3.0]}, noise=(0.001, 0.001))
    assert off.perturbation["plant_model_params"] == "A=[0.0,1.0,-2.2,-3.0]"
    assert not np.array_equal(base.p, off.p)


@pytest.mark.parametrize("settings, name", [
    (dict(measurement_noise=(0.01, 0.005)), "measurement_noise"),
    (dict(measurement_noise=(0.01, -0.005, 0.0)), "measurement_noise"),
    (dict(disturbance="brake:3"), "disturbance"),
    (dict(disturbance="uniform:0.5:0"), "disturbance"),
    (dict(plant_model_params="mass=3"), "plant_model_params"),
    (dict(plant_model_params="tau=-1"), "plant_model_params: tau"),
])
def test_a_bad_departure_is_refused_by_name(acc, settings, name):
    with pytest.raises(ParameterError) as e:
        _ = acc.with_overrides(**settings).perturbation
    assert e.value.name == name


def test_the_exact_simulator_refuses_departures_that_live_on_the_sample_grid(acc):
    with pytest.raises(ParameterError, match="check_period"):
        acc.with_overrides(measurement_noise=ACC_NOISE).simulate()


def test_with_the_lead_measured_a_constant_lead_is_the_papers_run():
    """acc_lead: the lead's speed is a measured state; with it constant the coordinates
    are eq. (vehi1)'s and the run is acc_distance's."""
    a = load_scenario("acc_distance").reference()
    b = load_scenario("acc_lead").reference()
    np.testing.assert_array_equal(a.event_times, b.event_times)
    np.testing.assert_allclose(b.controls, a.controls, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.p[:, :3], a.p, rtol=0, atol=1e-9)
    assert np.all(b.p[:, 3] == 20.0) and b.rate_ok


@pytest.mark.parametrize("brake", ["lead_brake:3:20:1", "lead_brake:3:20:5",
                                   "lead_brake:6:10:3"])
def test_a_braking_lead_never_closes_the_gap_when_its_speed_is_measured(brake):
    """The lead brakes (3 m/s^2 for 1 and 5 s, 6 m/s^2 for 3 s): the design that holds
    v0 fixed collides; the one that measures the lead's speed keeps a gap of metres,
    within the actuator's limits, and ends following the lead."""
    lead = load_scenario("acc_lead").with_overrides(disturbance=brake).reference()
    fixed = load_scenario("acc_distance").with_overrides(disturbance=brake).reference()
    A, T0, D = (float(v) for v in brake.split(":")[1:])
    assert lead.p[-1, 3] == pytest.approx(20.0 - A * D)        # the lead's speed, measured
    assert fixed.p[:, 0].min() < 0 < 10.0 < lead.p[:, 0].min()
    assert lead.saturation.guaranteed
    assert lead.p[-1, 1] == pytest.approx(lead.p[-1, 3], abs=0.5)   # following it


SCALAR_WITH_E = '''
import numpy as np

class Scalar:
    state_names, input_names = ["x"], ["u"]
    E = [[2.0], ]          # the disturbance enters twice over

    def f(self, t, x, u, params):
        return -x + u
    def V(self, x):
        return x[..., 0] ** 2
    def grad_V(self, x):
        return 2.0 * x
    def U(self, x):
        return -x
    def gamma(self, v):
        return 2.0 * np.asarray(v)

def make():
    return Scalar()
'''


def test_a_python_plant_says_where_its_disturbance_enters(tmp_path):
    """The factory's E: x' = -x + u + E w with u = 0 held and w = 0.1 from x(0) = 0 is
    x(t) = E w (1 - e^-t), twice what E = I would give."""
    (tmp_path / "scalar_e.py").write_text(SCALAR_WITH_E)
    sysE = System.from_module(f"{tmp_path / 'scalar_e.py'}:make")
    model, params = sysE.clf.model, sysE.clf.model_params
    pert = Perturbation.of(model, params, disturbance="step:0.1:0")
    np.testing.assert_array_equal(pert.E, [[2.0]])
    plant = SampledPlant(ZohPropagator(model, params), [0.0], 0.01, perturbation=pert)
    plant.advance(0)
    assert plant.advance(100)[0] == pytest.approx(0.2 * (1 - math.exp(-1.0)), rel=1e-8)
    (tmp_path / "bad_e.py").write_text(SCALAR_WITH_E.replace("E = [[2.0], ]",
                                                             "E = [[2.0, 1.0], [1.0, 1.0]]"))
    with pytest.raises(ParameterError, match=r"E has shape \(2, 2\), not \(1, q\)"):
        _ = System.from_module(f"{tmp_path / 'bad_e.py'}:make").clf


def test_a_python_plant_started_at_its_equilibrium_is_checked_without_a_sample(tmp_path):
    """B(x0) = {0}: nothing to sample; the run starts (it used to stop on an empty
    sample's argmax)."""
    (tmp_path / "scalar_e.py").write_text(SCALAR_WITH_E)
    s = System.from_module(f"{tmp_path / 'scalar_e.py'}:make")
    r = simulate(s, (0.0,), sample_period=0.01, t_end=1.0)
    assert r.n_events == 1 and r.certificate_held
