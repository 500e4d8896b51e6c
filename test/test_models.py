"""Plant models, ZOH flows and CLF designs: the paper's identities, checked numerically."""
import numpy as np
import pytest

from lyapet_plant_sim.core.flow import FlowOptions, ZohPropagator
from lyapet_plant_sim.core.models import MODELS, get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core.design_registry import DESIGNS, make_design

RNG = np.random.default_rng(7)


def acc_design(**mp):
    m = get_model("acc")
    return make_design("acc_backstepping", "acc", m.make_params(mp), {"k": 1.01, "d0": 30.0})


def test_acc_closed_loop_is_the_paper_identity():
    # Section V-A: F(x, U(x)) = (x2 - k x1, x3 - k x2, x1 - k x3) and
    # V'F = -2(k-1)V - ((x1-x2)^2 + (x1-x3)^2 + (x2-x3)^2)/2
    d = acc_design()
    k = 1.01
    x = RNG.normal(size=(200, 3)) * 5
    F = d.F(x, d.U(x))
    x1, x2, x3 = x.T
    np.testing.assert_allclose(F, np.stack([x2 - k * x1, x3 - k * x2, x1 - k * x3], -1),
                               atol=1e-11)
    W = d.W(x, d.U(x))
    np.testing.assert_allclose(
        W, -2 * (k - 1) * d.V(x) - 0.5 * ((x1 - x2)**2 + (x1 - x3)**2 + (x2 - x3)**2),
        rtol=1e-10, atol=1e-10)
    assert np.all(W <= -d.gamma(d.V(x)) + 1e-12)


def test_acc_design_coordinates_match_physical_dynamics():
    # x = T(p): d/dt x computed from the physical model equals F(x, u) of eq. (vehi1),
    # also with a speed-dependent tau(v) table
    for mp in ({}, {"tau_table_v": [0.0, 15.0, 30.0], "tau_table_tau": [0.5, 0.3, 0.25]}):
        d = acc_design(**mp)
        p = np.column_stack([RNG.uniform(10, 50, 50), RNG.uniform(5, 28, 50),
                             RNG.normal(size=50)])
        u = RNG.normal(size=(50, 1))
        pdot = d.model.f(0.0, p, u, d.model_params)
        eps = 1e-6
        xdot = (d.to_design(p + eps * pdot) - d.to_design(p - eps * pdot)) / (2 * eps)
        np.testing.assert_allclose(xdot, d.F(d.to_design(p), u), rtol=1e-7, atol=1e-7)


def test_initial_conditions_of_section_VA():
    d = acc_design()
    k = 1.01
    np.testing.assert_allclose(d.to_design([40.0, 20.0, 0.0]), [10, 10 * k, 10 * k * k])
    np.testing.assert_allclose(d.to_design([30.0, 22.0, 0.0]), [0, -2, -4 * k])


def test_anta_tabuada_clf_inequality():
    # Section V-B: V'F(x, U(x)) = -x1^4 - x2^4 <= -gamma(V) with gamma(v) = v^2
    d = make_design("anta_tabuada", "anta_tabuada", get_model("anta_tabuada").make_params())
    x = RNG.normal(size=(500, 2))
    W = d.W(x, d.U(x))
    np.testing.assert_allclose(W, -x[:, 0]**4 - x[:, 1]**4, rtol=1e-12, atol=1e-14)
    assert np.all(W <= -d.gamma(d.V(x)))


def test_rotation_counterexample_identities():
    # Appendix B: V'F(x, U(x)) = -|x|^2 = -gamma(V), and Assumption 4 fails because
    # |F(x, U(x))|^2 = 2|x|^2 + 2|x| + 1 does not vanish as x -> 0
    d = make_design("rotation_counterexample", "rotation", get_model("rotation").make_params())
    x = RNG.normal(size=(300, 2))
    np.testing.assert_allclose(d.W(x, d.U(x)), -d.gamma(d.V(x)), rtol=1e-12)
    r = np.linalg.norm(x, axis=1)
    np.testing.assert_allclose(np.sum(d.F(x, d.U(x))**2, axis=1), 2 * r**2 + 2 * r + 1,
                               rtol=1e-12)
    np.testing.assert_array_equal(d.U(np.zeros(2)), [0.0, 0.0])


def test_relay_sign_is_stabilising():
    d = make_design("relay", "integrator", get_model("integrator").make_params())
    x = np.array([[-2.0], [-0.1], [0.3], [4.0]])
    np.testing.assert_allclose(d.W(x, d.U(x)), -d.gamma(d.V(x)))   # W = -2|x| = -gamma(V)
    assert float(d.U(np.zeros(1))[0]) == 0.0


@pytest.mark.parametrize("name", ["acc", "rotation", "integrator"])
def test_exact_affine_flow_matches_solve_ivp(name):
    m = get_model(name)
    mp = m.make_params()
    affine = ZohPropagator(m, mp)
    assert affine.is_affine
    x0 = RNG.normal(size=m.n_states) + (np.array([30.0, 20.0, 0.0]) if name == "acc" else 0)
    u = RNG.normal(size=m.n_inputs)
    ts = np.array([0.0, 0.013, 0.5, 2.0, 7.3])
    ref = ZohPropagator(m, mp, FlowOptions(rtol=1e-12, atol=1e-13), exact=False)
    assert not ref.is_affine
    np.testing.assert_allclose(affine.flow(x0, u, 1.0).states_at(1.0 + ts),
                               ref.flow(x0, u, 1.0).states_at(1.0 + ts), rtol=1e-9, atol=1e-10)


def test_flow_chunks_do_not_depend_on_query_order():
    m = get_model("anta_tabuada")
    prop = ZohPropagator(m, m.make_params(), FlowOptions(chunk=0.3))
    ts = np.linspace(0.0, 9.0, 37)
    a = np.array([prop.flow([0.1, 0.4], [-0.08], 0.0).state_at(t) for t in ts])
    f = prop.flow([0.1, 0.4], [-0.08], 0.0)
    b = np.array([f.state_at(t) for t in ts[::-1]])[::-1]
    np.testing.assert_array_equal(a, b)


def test_models_are_registered_with_named_components():
    assert MODELS["acc"].state_names == ("d", "v", "a")
    assert MODELS["rotation"].input_names == ("u1", "u2")
    assert {c.model_name for c in DESIGNS.values()} == set(MODELS)


@pytest.mark.parametrize("call, needle", [
    (lambda: get_model("boat"), "'model' = 'boat'"),
    (lambda: get_model("acc").make_params({"tau": -0.3}), "'model_params.tau' = -0.3"),
    (lambda: get_model("acc").make_params({"tau_table_v": [1.0, 0.5],
                                           "tau_table_tau": [0.3, 0.3]}), "tau_table_v"),
    (lambda: get_model("acc").make_params({"mass": 3}), "'model_params.mass'"),
    (lambda: get_model("acc").check_state([1.0, 2.0]), "'x0'"),
    (lambda: get_model("acc").check_state([1.0, float("nan"), 0.0]), "'x0'"),
    (lambda: make_design("anta_tabuada", "acc", get_model("acc").make_params()), "'design'"),
    (lambda: make_design("acc_backstepping", "acc", get_model("acc").make_params(),
                         {"k": 1.0}), "'design_params.k' = 1.0: allowed 1 < k"),
])
def test_bad_parameters_are_named(call, needle):
    with pytest.raises(ParameterError) as e:
        call()
    assert needle in str(e.value)
