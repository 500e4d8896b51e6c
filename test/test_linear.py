"""The ``linear`` model and its designs (``lqr``, ``linear``): parameters, closed forms,
python-control cross-checks, the check of the assumptions, and the two examples over DDS."""
import math

import control
import numpy as np
import pytest

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core import dwell
from lyapet_ros.core.assumptions import (
    AssumptionError,
    check_assumptions,
    require_assumptions,
)
from lyapet_ros.core.design_registry import make_design
from lyapet_ros.core.designs import AntaTabuada
from lyapet_ros.core.rate import PowerRate
from lyapet_ros.offline.recorder import SimConfig
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.offline.simulate import simulate

MOTOR_A = [0.0, 1.0, 0.0, -10.01]
DOUBLE_A, DOUBLE_B = [0.0, 1.0, 0.0, 0.0], [0.0, 1.0]


def linear_params(A=DOUBLE_A, B=DOUBLE_B, **more):
    return get_model("linear").make_params({"A": A, "B": B, **more})


# -- the model ---------------------------------------------------------------------------

def test_the_linear_model_takes_its_sizes_and_names_from_its_parameters():
    p = linear_params(MOTOR_A, [0.0, 1.0], state_names=["theta", "omega"], input_names=["v"])
    model = get_model("linear").for_params(p)
    assert model.state_names == ("theta", "omega") and model.input_names == ("v",)
    np.testing.assert_array_equal(model.f(0.0, np.array([1.0, 2.0]), np.array([3.0]), p),
                                  [2.0, -20.02 + 3.0])
    # three inputs to a 2-state plant, default names
    p3 = linear_params([1.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    model3 = get_model("linear").for_params(p3)
    assert model3.state_names == ("x1", "x2") and model3.input_names == ("u1", "u2", "u3")
    np.testing.assert_array_equal(p3.B_matrix, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@pytest.mark.parametrize("values, name, says", [
    ({"A": [[0.0, 1.0], [0.0, 0.0]], "B": DOUBLE_B}, "model_params.A", "nested"),
    ({"A": [0.0, 1.0, 0.0], "B": [0.0]}, "model_params.A", "n*n numbers"),
    ({"A": [], "B": []}, "model_params.A", "n >= 1"),
    ({"A": DOUBLE_A, "B": [0.0, 1.0, 2.0]}, "model_params.B", "n = 2"),
    ({"A": DOUBLE_A, "B": DOUBLE_B, "input_names": ["a", "b"]}, "model_params.input_names",
     "m = 1"),
    ({"A": DOUBLE_A, "B": DOUBLE_B, "state_names": ["p", "p"]}, "model_params.state_names",
     "distinct"),
    ({"A": DOUBLE_A, "B": DOUBLE_B, "state_names": ["p", "v", "a"]}, "model_params.A",
     "state_names"),
    ({"A": [0.0, 1.0, 0.0, math.nan], "B": DOUBLE_B}, "model_params.A", "finite"),
])
def test_a_bad_linear_model_is_refused_naming_the_parameter(values, name, says):
    with pytest.raises(ParameterError) as e:
        get_model("linear").make_params(values)
    assert e.value.name == name and says in str(e.value)


def test_the_affine_form_is_the_cached_matrix_exponential_path():
    p = linear_params(MOTOR_A, [0.0, 1.0])
    prop = ZohPropagator(get_model("linear").for_params(p), p)
    assert prop.is_affine


# -- the designs -------------------------------------------------------------------------

def test_lqr_gives_the_gain_and_riccati_solution_of_python_control():
    A, B = np.array(MOTOR_A).reshape(2, 2), np.array([[0.0], [1.0]])
    Q, R = np.diag([100.0, 1.0]), np.array([[1.0]])
    d = make_design("lqr", "linear", linear_params(MOTOR_A, [0.0, 1.0]),
                    {"Q": Q.ravel().tolist(), "R": [1.0]})
    K, S, E = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(d.K, K, rtol=1e-10)
    np.testing.assert_allclose(d.P, S, rtol=1e-10)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A - B @ d.K)), np.sort(E), rtol=1e-10)
    # the certified rate: lambda* = lambda_min(P^-1 (Q + K'RK)), and gamma = lambda* V
    lam = float(np.min(np.linalg.eigvals(np.linalg.solve(S, Q + K.T @ R @ K)).real))
    assert d.lambda_star == pytest.approx(lam, rel=1e-10)
    assert d.gamma(1.0) == pytest.approx(lam, rel=1e-12)
    # V = x'Px, V' = 2Px, U = -Kx, W(x, U(x)) = -x'(Q + K'RK)x
    x = np.array([0.3, -1.7])
    assert d.V(x) == pytest.approx(x @ S @ x, rel=1e-12)
    np.testing.assert_allclose(d.grad_V(x), 2 * S @ x, rtol=1e-12)
    np.testing.assert_allclose(d.U(x), -K @ x, rtol=1e-12)
    assert d.W(x, d.U(x)) == pytest.approx(-x @ (Q + K.T @ R @ K) @ x, rel=1e-9)


def test_a_multi_input_lqr_matches_python_control():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    Q, R = np.diag([1.0, 2.0, 3.0]), np.array([[2.0, 0.5], [0.5, 1.0]])
    d = make_design("lqr", "linear", linear_params(A.ravel().tolist(), B.ravel().tolist()),
                    {"Q": Q.ravel().tolist(), "R": R.ravel().tolist()})
    K, S, _ = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(d.K, K, rtol=1e-9)
    np.testing.assert_allclose(d.P, S, rtol=1e-9)
    assert d.model.input_names == ("u1", "u2")


def test_a_given_linear_design_certifies_its_closed_form_rate():
    # A_cl = [[0, 1], [-2, -3]], (A_cl)'P + P A_cl = -I: lambda* = 1 / lambda_max(P) = 3 - sqrt(5)
    d = load_scenario("double_integrator").design
    assert d.lambda_star == pytest.approx(3.0 - math.sqrt(5.0), rel=1e-12)
    A_cl = d.model_params.A_matrix - d.model_params.B_matrix @ d.K
    np.testing.assert_allclose(control.lyap(A_cl.T, np.eye(2)), d.P, rtol=1e-12)
    # exact dwell constants: kappa = |A|, nu = 2 lambda_max(P)
    c = dwell.exact_constants(d)
    assert c.kind == "bound" and c.kappa == pytest.approx(1.0)
    assert c.nu == pytest.approx(2.0 * (1.5 + math.sqrt(1.25)) / 2.0, rel=1e-12)


@pytest.mark.parametrize("values, name, says", [
    ({"K": [-1.0, 3.0], "P": [1.25, 0.25, 0.25, 0.25]}, "design_params.K", "Hurwitz"),
    ({"K": [2.0, 3.0], "P": [1.0, 0.0, 0.0, -1.0]}, "design_params.P", "positive definite"),
    ({"K": [2.0, 3.0], "P": [1.0, 0.5, 0.0, 1.0]}, "design_params.P", "symmetric"),
    ({"K": [2.0, 3.0], "P": [1.0, 0.0, 0.0, 0.01]}, "design_params.P", "W(x, U(x)) ="),
    ({"K": [2.0, 3.0, 1.0], "P": [1.0, 0.0, 0.0, 1.0]}, "design_params.K", "1*2 = 2"),
    ({"K": [2.0, 3.0], "P": [1.25, 0.25, 0.25, 0.25], "rate": 0.8}, "design_params.rate",
     "0.7639320225"),
])
def test_a_bad_given_design_is_refused_naming_the_parameter(values, name, says):
    with pytest.raises(ParameterError) as e:
        make_design("linear", "linear", linear_params(), values)
    assert e.value.name == name and says in str(e.value)


def test_a_plant_that_cannot_be_stabilised_is_refused_by_lqr():
    # x2 is uncontrollable and unstable: no gain stabilises it (the PBH test, before the
    # Riccati equation), named by what the user gave: B, not a Q or K never set
    with pytest.raises(ParameterError) as e:
        make_design("lqr", "linear", linear_params([0.0, 0.0, 0.0, 1.0], [1.0, 0.0]), {})
    assert e.value.name == "model_params.B"
    assert "(A, B) is not stabilisable (the mode lambda = 1 of A does not decay" in str(e.value)


def test_the_worst_direction_of_a_p_that_certifies_nothing_is_named():
    # P = diag(1, 0.01): x'(A_cl'P + P A_cl)x > 0 somewhere; the message gives that x
    with pytest.raises(ParameterError) as e:
        make_design("linear", "linear", linear_params(),
                    {"K": [2.0, 3.0], "P": [1.0, 0.0, 0.0, 0.01]})
    text = str(e.value)
    x = [float(v.split("=")[1]) for v in text.split("at x = (")[1].split(")")[0].split(", ")]
    P, Acl = np.diag([1.0, 0.01]), np.array([[0.0, 1.0], [-2.0, -3.0]])
    assert x @ P @ x == pytest.approx(1.0, rel=1e-5)
    assert x @ (Acl.T @ P + P @ Acl) @ np.array(x) > 0


# -- python-control: the same trajectory under the same piecewise-constant control -------

@pytest.mark.parametrize("name", ["dc_motor_lqr", "double_integrator"])
def test_the_trajectory_is_python_controls_forced_response(name):
    scen = load_scenario(name)
    res = scen.reference()
    d = scen.design
    sys = control.ss(d.model_params.A_matrix, d.model_params.B_matrix, np.eye(d.P.shape[0]),
                     0.0)
    t_ev = list(res.event_times) + [scen.run.t_end]
    x = scen.x0
    for n in range(res.n_events):                  # u_n held on [t_n, t_{n+1}]
        on = (res.t >= t_ev[n] - 1e-12) & (res.t <= t_ev[n + 1] + 1e-12)
        T = res.t[on]
        U = np.repeat(res.controls[n][:, None], T.size, axis=1)
        out = control.forced_response(sys, T - T[0], U, X0=x)
        np.testing.assert_allclose(out.states.T, res.p[on], rtol=1e-8, atol=1e-10)
        x = out.states[:, -1]
    assert res.n_events > 5


# -- the assumptions, checked on B(x0) ---------------------------------------------------

@pytest.mark.parametrize("name", ["acc_distance", "acc_speed", "anta_tabuada",
                                  "rotation_zeno", "relay", "dc_motor_lqr",
                                  "double_integrator"])
def test_every_shipped_design_passes_the_check(name):
    scen = load_scenario(name)
    c = check_assumptions(scen.design, scen.x0)
    linear = name in ("acc_distance", "acc_speed", "dc_motor_lqr", "double_integrator")
    assert c.ok and c.V_positive and c.exact == linear
    assert c.points == (0 if linear else 4096 + 1024 + 1)
    # the worst point lies in B(x0) (for the closed form: on its boundary)
    assert float(scen.design.V(c.x)) <= c.V_star * (1 + 1e-9)
    if linear:                     # the sample agrees with the eigenvalue, from below
        s = check_assumptions(scen.design, scen.x0, closed_form=False)
        assert s.points == 4096 + 1024 + 1 and s.ok
        assert c.excess - 0.03 <= s.excess <= c.excess + 1e-12
        assert float(scen.design.V(c.x)) == pytest.approx(c.V_star, rel=1e-12)


def test_the_closed_form_check_refuses_a_rate_above_the_certified_one():
    # the double integrator's loop certifies 3 - sqrt(5); claim 1.2 times that (bypassing
    # the design's own refusal): the worst direction is the pencil's top eigenvector
    d = load_scenario("double_integrator").design
    from lyapet_ros.core.rate import LinearRate
    d.rate = LinearRate(1.2 * d.lambda_star)
    c = check_assumptions(d, np.array([1.0, 0.0]))
    assert c.exact and not c.ok
    # W = -lambda* V and gamma = 1.2 lambda* V there: (W + gamma) / gamma = 0.2 / 1.2
    assert c.excess == pytest.approx(0.2 / 1.2, rel=1e-9)
    s = check_assumptions(d, np.array([1.0, 0.0]), closed_form=False)
    assert not s.ok and s.excess == pytest.approx(c.excess, abs=1e-3)
    with pytest.raises(AssumptionError, match="the worst direction, in closed form"):
        require_assumptions(d, np.array([1.0, 0.0]))


def test_a_rate_too_fast_for_the_feedback_is_refused_with_the_worst_point():
    # Anta-Tabuada with gamma(v) = 3 v^2: W(x, U(x)) = -(x1^4 + x2^4) against
    # -gamma(V) = -(3/4)|x|^4; the ratio W / (-gamma) is smallest (2/3) on the diagonals
    class TooFast(AntaTabuada):
        def _make_rate(self):
            return PowerRate(3.0, 2.0)
    scen = load_scenario("anta_tabuada")
    d = TooFast(scen.design.model_params, scen.design.params)
    c = check_assumptions(d, scen.x0)
    assert not c.ok
    assert c.excess == pytest.approx(1.0 / 3.0, abs=1e-3)
    assert abs(c.x[0]) == pytest.approx(abs(c.x[1]), rel=0.05)     # a diagonal
    assert c.W == pytest.approx(-(c.x ** 4).sum(), rel=1e-12)
    with pytest.raises(AssumptionError) as e:
        require_assumptions(d, scen.x0, hint="--no-check runs anyway")
    line = str(e.value)
    assert "not gamma-stabilising" in line and "x1=" in line and "W(x, U(x)) =" in line
    assert "\n" not in line and line.endswith("--no-check runs anyway")


def test_the_ellipsoid_of_a_general_p_is_sampled_inside_and_on_its_boundary():
    from lyapet_ros.core.sublevel import sobol_sample
    d = load_scenario("dc_motor_lqr").design
    X = sobol_sample(d, 2.0)
    V = d.V(X)
    assert V.max() == pytest.approx(2.0, rel=1e-12) and np.all(V <= 2.0 * (1 + 1e-12))
    assert np.sum(np.isclose(V, 2.0, rtol=1e-12)) >= 1024
    # tau_min of the event rule on the ellipsoid, from exact constants
    assert dwell.tau_min(d, d.to_design(load_scenario("dc_motor_lqr").x0), 0.9) > 0


# -- offline and over DDS ----------------------------------------------------------------

def test_the_motor_event_rule_holds_its_certificate_with_a_few_events():
    scen = load_scenario("dc_motor_lqr")
    res = simulate(scen.design, scen.x0, SimConfig(t_end=10.0), scen.strategy())
    assert res.bound_ok and res.n_events == 7
    assert np.all(np.abs(res.controls) <= 24.0)
