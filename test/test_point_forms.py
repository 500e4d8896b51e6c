"""The per-sample path of the core (CLFDesign.point, W_point, Rate.gamma_of and the scalar
Gamma^-1) against the array forms every other part of lyapet uses: the same numbers to
rounding, for every built-in design and for general quadratic forms."""
import numpy as np
import pytest

from lyapet_ros.core.designs import AffineLoop, PointForms
from lyapet_ros.core.rate import LinearRate, PowerRate
from lyapet_ros.offline.scenario import load_scenario

SCENARIOS = ["acc_distance", "acc_speed", "anta_tabuada", "rotation_zeno", "relay"]


@pytest.mark.parametrize("name", SCENARIOS)
def test_point_and_W_point_are_the_array_forms_to_rounding(name):
    scen = load_scenario(name)
    d = scen.design
    rng = np.random.default_rng(7)
    x0 = np.asarray(scen.x0, dtype=float)
    ps = x0 * rng.uniform(-1.5, 1.5, size=(200, x0.size))
    for p in ps:
        x, V, gV = d.point(p)
        np.testing.assert_allclose(x, d.to_design(p), rtol=1e-13, atol=1e-12)
        assert V == pytest.approx(float(d.V(d.to_design(p))), rel=1e-13, abs=1e-300)
        assert gV == pytest.approx(float(d.gamma(V)), rel=1e-13, abs=1e-300)
        assert d.point(tuple(p.tolist()))[1] == V          # a tuple of floats as well
        u = np.asarray(d.U(x), dtype=float) * rng.uniform(0.5, 1.5)
        W = float(d.W(x, u))
        assert d.W_point(x, u) == pytest.approx(W, rel=1e-11, abs=1e-9 * (1 + abs(W)))


def test_the_affine_designs_have_closed_forms_of_W():
    assert load_scenario("acc_distance").design.forms.M is not None       # constant tau
    assert load_scenario("anta_tabuada").design.forms.M is None           # nonlinear


def _random_forms(rng, n, m):
    """A random coordinate map, positive definite P and affine loop of n states, m inputs."""
    T, c = rng.normal(size=(n, n)), rng.normal(size=n)
    L = rng.normal(size=(n, n))
    P = L @ L.T + n * np.eye(n)
    loop = AffineLoop(rng.normal(size=(n, n)), rng.normal(size=(n, m)),
                      rng.normal(size=(m, n)))
    return T, c, P, loop


def test_general_quadratic_forms_against_numpy():
    rng = np.random.default_rng(3)
    for n, m in ((1, 1), (2, 1), (3, 2), (5, 3)):
        T, c, P, loop = _random_forms(rng, n, m)
        f = PointForms(T, c, P, loop)
        for _ in range(20):
            p, u = rng.normal(size=n), rng.normal(size=m)
            x = T @ p + c
            np.testing.assert_allclose(f.x(p.tolist()), x, rtol=1e-12, atol=1e-12)
            assert f.V(x.tolist()) == pytest.approx(x @ P @ x, rel=1e-12)
            W = (2 * P @ x) @ (loop.A @ x + loop.B @ u)
            assert f.W(x.tolist(), u.tolist()) == pytest.approx(W, rel=1e-10, abs=1e-10)


@pytest.mark.parametrize("rate", [LinearRate(0.02), LinearRate(2.0), PowerRate(1.0, 2.0),
                                  PowerRate(2.0, 0.5), PowerRate(1.5, 0.25)], ids=repr)
def test_the_scalar_rate_path_is_the_array_path(rate):
    v = np.array([0.0, 1e-300, 1e-12, 0.3, 1.0, 42.0, 1e6])
    for vi in v:
        assert rate.gamma_of(float(vi)) == pytest.approx(float(rate.gamma(vi)), rel=1e-14)
    for r in rate.Gamma(v[1:]):
        r = float(r)
        if r < rate.Gamma_high:
            assert rate.Gamma_inv(r) == pytest.approx(float(rate.Gamma_inv(np.array(r))),
                                                      rel=1e-13)
    assert np.isnan(PowerRate(1.0, 0.5).gamma_of(-1.0))      # as the array form: NaN


@pytest.mark.parametrize("n, m", [(1, 1), (3, 1), (4, 2), (12, 3)])
def test_the_written_out_forms_are_the_loops_bit_for_bit(n, m, monkeypatch):
    from lyapet_ros.core import point_forms
    rng = np.random.default_rng(n)
    T, c, P, loop = _random_forms(rng, n, m)
    fast = PointForms(T, c, P, loop)
    monkeypatch.setattr(point_forms, "UNROLL_MAX", 0)        # the same sums as loops
    slow = PointForms(T, c, P, loop)
    assert "for" not in fast.W.source and fast.W.source.count("*") > n * (n + m)
    for _ in range(50):
        p, u = rng.normal(size=n).tolist(), rng.normal(size=m).tolist()
        x = fast.x(p)
        assert x == slow.x(p) and fast.xV(p) == (x, slow.V(x)) and fast.V(x) == slow.V(x)
        assert fast.W(x, u) == slow.W(x, u)


def test_the_forms_above_the_unroll_size_are_loops_and_still_exact():
    from lyapet_ros.core.point_forms import UNROLL_MAX
    n = UNROLL_MAX + 3
    rng = np.random.default_rng(1)
    T, c, P = rng.normal(size=(n, n)), rng.normal(size=n), 2.0 * np.eye(n)
    f = PointForms(T, c, P, AffineLoop(np.eye(n), np.ones((n, 1)), np.ones((1, n))))
    assert not hasattr(f.W, "source")
    p = rng.normal(size=n)
    x = T @ p + c
    np.testing.assert_allclose(f.x(p.tolist()), x, rtol=1e-12)
    assert f.xV(p.tolist())[1] == pytest.approx(2.0 * x @ x, rel=1e-12)


def test_a_non_finite_coordinate_gives_nan_as_numpy_does():
    """Every term is kept: 0 * inf is NaN in the written-out form as in T @ p."""
    T = np.array([[1.0, 0.0], [0.0, 1.0]])
    f = PointForms(T, np.array([0.5, 0.0]), np.eye(2), None)
    x = f.x([1.0, np.inf])
    with np.errstate(invalid="ignore"):
        ref = T @ np.array([1.0, np.inf]) + [0.5, 0.0]
    assert np.isnan(x[0]) == np.isnan(ref[0]) and x[1] == ref[1] == np.inf


def test_matvec_is_the_matrix_product():
    from lyapet_plant_sim.core.straight_line import UNROLL_MAX, matvec
    rng = np.random.default_rng(5)
    for n in (1, 4, UNROLL_MAX, UNROLL_MAX + 2):
        A, z = rng.normal(size=(n, n)), rng.normal(size=n)
        np.testing.assert_allclose(matvec(A)(z.tolist()), A @ z, rtol=1e-12, atol=1e-14)
