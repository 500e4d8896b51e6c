"""The robust event rule (lyapet's own, docs/robustness.md section 3): its constants from
their closed forms, the practical certificate under noise and disturbance within the
declared bounds, its guaranteed inter-event time, and the verdicts when the bounds are
exceeded or leave no guarantee."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.api import System, simulate
from lyapet_ros.cli.main import main
from lyapet_ros.core.robust import TAU_POINTS, DeclaredBounds, robust_constants, tightening
from lyapet_ros.offline.scenario import load_scenario

H, SIGMA = 0.01, 0.5


def scalar_constants(a, b, p, K, kappa, nb, wb, J, h=H, sigma=SIGMA):
    """The constants of eqs. (rob-eps)-(rob-ult) for x' = a x + b u + w, V = p x^2,
    u = K x, by hand in scalars (the module computes them with matrices)."""
    sp = math.sqrt(p)
    eps, delta = nb * sp, wb * sp
    lam = max(a, 0.0)
    r1 = math.exp(lam * h) * (eps + h * delta)
    rJ = math.exp(lam * J * h) * (eps + J * h * delta)
    rho = math.exp(lam * J * h) * (2 * eps + J * h * delta)
    Hs = 2 * p * a + sigma * kappa * p
    q = c = psi = phi_h = gam_h = -math.inf
    for tau in np.linspace(0.0, J * h, J * TAU_POINTS + 1):
        Phi = math.exp(a * tau)
        GamK = (math.expm1(a * tau) / a) * b * K
        Psi = Phi + GamK
        q = max(q, (Psi * Hs * Psi + 2 * Psi * p * b * K) / p)
        c = max(c, abs(Hs * Psi + p * b * K) / p)
        psi = max(psi, abs(Psi))
        if tau <= h * (1 + 1e-12):
            phi_h, gam_h = max(phi_h, abs(Phi)), max(gam_h, abs(GamK))
    A_ = -q
    bb = 2 * c * (r1 + rho) + 2 * psi * delta
    eta = max(Hs / p, 0.0)
    c0 = eta * rho**2 + 2 * abs(Hs / p) * rho * r1 + eta * r1**2 + 2 * (rho + r1) * delta
    s_reg = (bb + math.sqrt(bb * bb + 4 * A_ * c0)) / (2 * A_)
    s_ult = max(phi_h * (s_reg + eps) + gam_h * s_reg + h * math.exp(lam * h) * delta,
                psi * s_reg + rJ)
    return s_reg**2, s_ult**2


@pytest.fixture(scope="module")
def scalar():
    return System.linear([[0.5]], [[1.0]])          # unstable open loop, LQR design


@pytest.mark.parametrize("nb, wb, J", [(0.0, 0.05, 1), (0.0, 0.05, 3), (0.002, 0.0, 2),
                                       (0.002, 0.05, 2)])
def test_the_constants_are_the_closed_forms_of_a_scalar_plant(scalar, nb, wb, J):
    d = scalar.clf
    p, K = float(d.quadratic_form()[0, 0]), float(d.affine_loop().K[0, 0])
    c = robust_constants(d, H, SIGMA, DeclaredBounds((nb,), wb, 0.0, J))
    V_reg, V_ult = scalar_constants(0.5, 1.0, p, K, d.rate.kappa, nb, wb, J)
    assert c.V_reg == pytest.approx(V_reg, rel=1e-9)
    assert c.V_ult == pytest.approx(V_ult, rel=1e-9)
    assert c.useful and c.dwell == pytest.approx(J * H)


def test_a_constant_disturbance_settles_inside_the_ultimate_level(scalar):
    """x' = 0.5 x + u + w, w = 0.05 from t = 0: the loop's equilibrium under the
    continuous control, x = -w / (a + b K), has V below V_ult, and the run keeps
    V <= max(rate bound from any s, V_ult) everywhere."""
    d, w = scalar.clf, 0.05
    r = simulate(scalar, (1.0,), sample_period=H, t_end=20.0, sigma=SIGMA,
                 disturbance=f"step:{w}:0", disturbance_bound=w)
    K, p = float(d.affine_loop().K[0, 0]), float(d.quadratic_form()[0, 0])
    V_eq = p * (w / (0.5 + K)) ** 2
    assert V_eq < r.v_ult < r.V[0]
    assert r.certificate_held and r.rate_ok and r.guaranteed
    assert r.robust["exceeded"] == [] and r.robust["V_ult"] == r.v_ult
    assert np.max(r.V[r.t > 10.0]) <= r.v_ult
    # the paper's rule (sample-aware, no bounds declared) under the same disturbance
    # breaks the rate: V cannot follow the bound to 0
    plain = simulate(scalar, (1.0,), sample_period=H, t_end=20.0, sigma=SIGMA,
                     disturbance=f"step:{w}:0")
    assert plain.rate_ok is False and plain.robust is None


@pytest.fixture(scope="module")
def motor():
    return load_scenario("dc_motor_lqr").with_overrides(sigma=SIGMA, t_end=10.0)


def test_under_noise_within_its_bound_the_rule_keeps_the_practical_rate_and_its_dwell(motor):
    """Noise of 1e-3 rad and rad/s, 20 seeds: the paper's rule chatters and breaks the rate;
    the robust rule holds the practical certificate every time, fires a handful of
    events, and the ones fired above V_reg are at least J h apart."""
    noise = (1e-3, 1e-3)
    for seed in range(20):
        plain = motor.with_overrides(measurement_noise=noise, noise_seed=seed).reference()
        r = motor.with_overrides(measurement_noise=noise, noise_seed=seed,
                                 noise_bound=noise).reference()
        assert plain.rate_ok is False and plain.n_events > 300
        assert r.certificate_held and r.guaranteed and r.n_events < 10
        assert 0 < r.v_ult < 0.05 * r.V[0]
        V_hat = np.asarray(motor.design.V(motor.design.to_design(r.event_states)))
        above = np.flatnonzero(V_hat[1:] > r.robust["V_reg"]) + 1
        gaps = r.event_times[above] - r.event_times[above - 1]
        assert np.all(gaps >= r.robust["dwell_s"] - 1e-9)


def test_noise_beyond_the_declared_bound_is_not_guaranteed(motor):
    r = motor.with_overrides(measurement_noise=(1e-3, 1e-3), noise_bound=(1e-4, 1e-4)
                             ).reference()
    assert not r.guaranteed
    assert r.robust["exceeded"] == ["noise [0.001, 0.001] > noise_bound [0.0001, 0.0001]"]
    # the damping off by 0.05 /s: abs(f - f_model) = 0.05 abs(omega) met 0.04 at an event
    within = motor.with_overrides(disturbance="uniform:0.001", disturbance_bound=0.002,
                                  plant_model_params="A=[0,1,0,-10.06]",
                                  mismatch_bound=0.05).reference()
    assert within.robust["exceeded"] == [] and within.guaranteed and within.certificate_held
    over = motor.with_overrides(plant_model_params="A=[0,1,0,-10.06]", mismatch_bound=0.02
                                ).reference()
    assert not over.guaranteed
    assert over.robust["exceeded"][0].startswith("mismatch |f - f_model| reached 0.0")


def test_bounds_that_leave_no_guarantee_say_so_and_what_would_give_one():
    acc = load_scenario("acc_distance")                 # k = 1.01: slack 0.002 V
    r = acc.with_overrides(noise_bound=(0.01, 0.005, 0.005)).reference()
    assert r.robust["useful"] is False and not r.guaranteed
    assert "no sigma down to 0.1 does" in r.robust["why"]
    # the sample-aware rule ran instead: the events of the run without bounds
    np.testing.assert_array_equal(r.event_times, acc.reference().event_times)
    fast = acc.with_overrides(noise_bound=(0.01, 0.005, 0.005), sigma=0.5)
    fast = type(fast)(**{**fast.__dict__, "design_params": {**fast.design_params, "k": 2.0}})
    rf = fast.reference()
    assert rf.robust["useful"] and rf.v_ult < 0.01 * rf.V[0]


@pytest.mark.parametrize("settings, name", [
    (dict(strategy="petc", period=0.01), "noise_bound"),
    (dict(sampling="plain"), "noise_bound"),
])
def test_declared_bounds_are_refused_where_the_argument_does_not_apply(motor, settings, name):
    with pytest.raises(ParameterError) as e:
        motor.with_overrides(noise_bound=(1e-3, 1e-3), **settings).reference()
    assert e.value.name == name


def test_a_design_without_the_closed_forms_is_refused():
    anta = load_scenario("anta_tabuada").with_overrides(t_end=5.0, noise_bound=(1e-3, 1e-3))
    with pytest.raises(ParameterError, match="affine loop, a quadratic V"):
        anta.reference()


def test_the_tightening_bounds_the_margin_at_every_true_state_the_window_allows(motor):
    """eq. (rob-R): at a true state within r_1 of a predicted point z (in the P-norm),
    the event margin plus what the disturbance adds, 2 abs(x)_P delta_P, is at most
    m(z) + tightening(z): checked at 20,000 states on the ball's surface and inside."""
    d = motor.design
    c = robust_constants(d, H, SIGMA, DeclaredBounds((1e-3, 1e-3), 0.01, 0.0, 2))
    rng = np.random.default_rng(5)
    P = d.quadratic_form()
    w, U = np.linalg.eigh(P)
    Pih = (U / np.sqrt(w)) @ U.T
    for _ in range(20):
        z, u = rng.normal(size=2) * 0.3, rng.normal(size=1)
        v = rng.normal(size=(1000, 2))
        v *= (rng.uniform(size=(1000, 1)) ** 0.5 / np.linalg.norm(v, axis=1, keepdims=True))
        v[:100] /= np.linalg.norm(v[:100], axis=1, keepdims=True)      # on the surface
        X = z + c.r1 * v @ Pih
        V = d.V(X)
        worst = np.max(d.W(X, np.broadcast_to(u, (len(X), 1))) + SIGMA * d.gamma(V)
                       + 2 * np.sqrt(V) * c.delta_P)
        m_z = d.W(z, u) + SIGMA * d.gamma(d.V(z))
        bound = m_z + tightening(c, z[None], u, np.array([d.V(z)]))[0]
        assert m_z <= worst <= bound + 1e-12           # (the ball reaches past z itself)


def test_lyapet_robustness_gives_the_constants_the_runs_and_the_tolerated_bounds(tmp_path,
                                                                                capsys):
    out = tmp_path / "r.json"
    assert main(["robustness", "dc_motor_lqr", "--noise-bound", "0.001,0.001", "--sigma",
                 "0.5", "--t-end", "5", "--seeds", "2", "--levels", "0,1,3",
                 "--v-ult", "1.0", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rep = json.loads(out.read_text())
    c = robust_constants(load_scenario("dc_motor_lqr").design, H, SIGMA,
                         DeclaredBounds((1e-3, 1e-3)))
    assert rep["constants"]["V_ult"] == pytest.approx(c.V_ult, rel=1e-12)
    assert f"V_ult = {c.V_ult:.6g}" in text
    assert [r["level"] for r in rep["levels"]] == [0.0, 1.0, 3.0]
    assert [r["guaranteed"] for r in rep["levels"]] == [2, 2, 0]   # 3x the bound: not
    assert all(r["held"] == 2 for r in rep["levels"][:2])
    # V_ult scales as the square of the noise: 1.0 is reached at sqrt(1.0 / V_ult) of it
    f = rep["tolerated"]["noise_factor"]
    assert f == pytest.approx(math.sqrt(1.0 / c.V_ult), rel=0.02)
    assert robust_constants(load_scenario("dc_motor_lqr").design, H, SIGMA,
                            DeclaredBounds((f * 1e-3, f * 1e-3))).V_ult <= 1.0


def test_with_a_delay_bound_the_robust_rule_runs_on_the_predicted_state(motor):
    """eq. (rob-delay): controls delayed 40 +- 10 ms, delay_bound 0.05 s, noise 1e-3 within
    its bound: the practical certificate holds with no late control; the delay-aware rule
    without declared bounds chatters and breaks the rate."""
    for seed in range(3):
        over = dict(measurement_noise=(1e-3, 1e-3), noise_seed=seed, delay_bound=0.05)
        r = motor.with_overrides(noise_bound=(1e-3, 1e-3), **over).reference(
            delay=0.04, jitter=0.01, delay_seed=seed)
        plain = motor.with_overrides(**over).reference(delay=0.04, jitter=0.01,
                                                       delay_seed=seed)
        assert r.actuation.late_controls == 0 and r.certificate_held and r.guaranteed
        assert r.n_events < 10 < 400 < plain.n_events and plain.rate_ok is False
    no_delay = robust_constants(motor.design, H, SIGMA, DeclaredBounds((1e-3, 1e-3)))
    assert no_delay.V_ult < r.v_ult            # the prediction's error adds to eps_P


def test_a_linear_system_carries_where_its_disturbance_enters():
    """System.linear(..., E=...): a disturbance on the second state only; E = I would
    also push the first."""
    A, B = [[0.0, 1.0], [-2.0, -3.0]], [[0.0], [1.0]]
    only_2nd = System.linear(A, B, E=[[0.0], [1.0]])
    both = System.linear(A, B)
    kw = dict(sample_period=H, t_end=3.0, disturbance="step:0.2:0")
    r2, rI = simulate(only_2nd, (0.0, 0.0), **kw), simulate(both, (0.0, 0.0), **kw)
    # at rest from x = 0: x1 is pushed only through x2 with E = e2 (x1 ~ t^2 at first)
    k = 5
    assert abs(r2.p[k, 0]) < 0.1 * abs(rI.p[k, 0])
    assert r2.p[k, 1] == pytest.approx(rI.p[k, 1], rel=0.1)
