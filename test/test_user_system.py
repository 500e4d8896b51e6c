"""Plants and CLFs from a Python module (``model: python``): loading by module, file and
registered name, broadcasting or not, one-line refusals, estimates against closed forms,
and the check of the assumptions from the command line and in the monitor."""
import math
import textwrap

import numpy as np
import pytest

from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.user_system import load_system
from lyapet_ros.core import dwell
from lyapet_ros.core.assumptions import AssumptionError, check_assumptions
from lyapet_ros.examples.pendulum import Pendulum
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario

from conftest import CONFIG

#: the pendulum written point by point with math (no broadcasting), as many would write it
SCALAR_PENDULUM = '''
import math

class ScalarPendulum:
    state_names = ["theta", "omega"]
    input_names = ["torque"]
    gamma_nondecreasing = True

    def __init__(self, k1=4.0, k2=4.0, lam_scale=1.0):
        self.params = (1.0, 1.0, 0.1, 9.81)
        self.k1, self.k2 = k1, k2
        # P of A_cl'P + P A_cl = -I for A_cl = [[0, 1], [-k1, -k2]]
        p12 = 1.0 / (2.0 * k1)
        p22 = (1.0 + 2.0 * p12) / (2.0 * k2)
        p11 = k1 * p22 + k2 * p12
        self.P = ((p11, p12), (p12, p22))
        tr, det = p11 + p22, p11 * p22 - p12 * p12
        self.lam = lam_scale / (0.5 * (tr + math.sqrt(tr * tr - 4.0 * det)))

    def f(self, t, x, u, params):
        m, l, b, g = params
        return [x[1], -(g / l) * math.sin(x[0]) - b / (m * l * l) * x[1] + u[0] / (m * l * l)]

    def U(self, x):
        m, l, b, g = self.params
        v = -self.k1 * x[0] - self.k2 * x[1]
        return [m * l * l * ((g / l) * math.sin(x[0]) + b / (m * l * l) * x[1] + v)]

    def V(self, x):
        (a, b), (_, c) = self.P
        return a * x[0] ** 2 + 2 * b * x[0] * x[1] + c * x[1] ** 2

    def grad_V(self, x):
        (a, b), (_, c) = self.P
        return [2 * (a * x[0] + b * x[1]), 2 * (b * x[0] + c * x[1])]

    def gamma(self, v):
        return self.lam * v


def make(params=None):
    return ScalarPendulum(*params) if params is not None else ScalarPendulum()
'''


def write_module(tmp_path, text=SCALAR_PENDULUM, name="scalar_pendulum.py"):
    f = tmp_path / name
    f.write_text(textwrap.dedent(text))
    return f


def pendulum_config(tmp_path, entry, params="[4.0, 4.0, 1.0]", more=""):
    text = (CONFIG / "pendulum.yaml").read_text()
    text = text.replace("entry: pendulum ", f"entry: '{entry}' ")
    text = text.replace("params: [1.0, 1.0, 0.1, 9.81, 4.0, 4.0]", f"params: {params}")
    f = tmp_path / "mine.yaml"
    f.write_text(text + more)
    return f


# -- loading -----------------------------------------------------------------------------

@pytest.mark.parametrize("entry", ["pendulum", "lyapet_ros.examples.pendulum:make"])
def test_the_pendulum_loads_by_registered_name_and_by_module(entry):
    s = load_system(entry)
    assert isinstance(s.obj, Pendulum)
    assert s.state_names == ("theta", "omega") and s.input_names == ("torque",)
    assert s.u_bound == 50.0 and s.Gamma is not None
    X = np.array([[0.3, -0.2], [1.0, 2.0], [-2.0, 0.5]])
    np.testing.assert_array_equal(s.V(X), [s.V(x) for x in X])     # broadcasts


def test_a_module_that_takes_one_point_at_a_time_is_looped_and_agrees(tmp_path):
    entry = f"{write_module(tmp_path)}:make"
    mine, theirs = load_system(entry), load_system("pendulum")
    assert not mine._f_batched and mine._gamma_batched     # lam * v broadcasts by itself
    X = np.array([[0.3, -0.2], [1.0, 2.0], [-2.0, 0.5]])
    np.testing.assert_allclose(mine.V(X), theirs.V(X), rtol=1e-12)
    np.testing.assert_allclose(mine.U(X), theirs.U(X), rtol=1e-12)
    np.testing.assert_allclose(mine.f(0.0, X, mine.U(X)), theirs.f(0.0, X, theirs.U(X)),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mine.gamma(np.array([0.5, 2.0])),
                               theirs.gamma(np.array([0.5, 2.0])), rtol=1e-12)
    # the same run, event for event, from either (quadrature Gamma against closed form)
    a = load_scenario(str(pendulum_config(tmp_path, entry))).reference()
    b = load_scenario("pendulum").reference()
    assert a.n_events == b.n_events == 17  # the sample-aware rule (docs/rate.md)
    np.testing.assert_allclose(a.event_times, b.event_times, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.controls, b.controls, rtol=1e-9)


BAD = {
    "no module": ("no_such_module_anywhere:make", "importing no_such_module_anywhere raised"),
    "no factory": ("lyapet_ros.examples.pendulum:nothing", "has no callable 'nothing'"),
    "no name": ("nothing_registered", "entry-point group lyapet.systems"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_an_entry_that_does_not_load_is_refused_naming_it(case):
    entry, says = BAD[case]
    with pytest.raises(ParameterError) as e:
        get_model("python").make_params({"entry": entry})
    line = str(e.value)
    assert e.value.name == "model_params.entry" and entry in line and says in line
    assert "\n" not in line


BROKEN = {
    "a missing member": ("    def grad_V(self, x):", "    def gradV(self, x):",
                         "the object lacks grad_V"),
    "the wrong shape": ("        return [m * l * l * ((g / l)",
                        "        return [0.0, m * l * l * ((g / l)",
                        "U returned shape (2,), expected (1,)"),
    "a call that raises": ("    def V(self, x):\n", "    def V(self, x):\n        1 / 0\n",
                           "V([0.1, -0.137]) raised ZeroDivisionError"),
    "names that are not strings": ('input_names = ["torque"]', "input_names = [1]",
                                   "input_names must be a sequence of non-empty strings"),
    "a factory that raises": ("return ScalarPendulum(*params)", "raise RuntimeError('no')",
                              "the factory raised RuntimeError: no"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_an_object_that_breaks_the_protocol_is_refused_in_one_line(tmp_path, case):
    old, new, says = BROKEN[case]
    assert old in SCALAR_PENDULUM
    f = write_module(tmp_path, SCALAR_PENDULUM.replace(old, new), f"broken_{len(case)}.py")
    with pytest.raises(ParameterError) as e:
        get_model("python").make_params({"entry": f"{f}:make", "params": [4.0, 4.0, 1.0]})
    assert e.value.name == "model_params.entry" and says in str(e.value), str(e.value)


# -- estimates, against what the pendulum's closed forms say -----------------------------

def test_the_dwell_constants_are_estimates_that_match_the_closed_forms():
    scen = load_scenario("pendulum")
    d = scen.design
    c = dwell.dwell_constants(d, d.to_design(scen.x0))
    assert c.kind == "estimate"
    # kappa: the largest |df/dx| on B(x0) is at theta = 0 (cos = 1), inside B(x0)
    J = np.array([[0.0, 1.0], [-9.81, -0.1]])
    assert c.kappa == pytest.approx(np.linalg.norm(J, 2), rel=1e-6)
    # nu: V = x'Px, so V' = 2Px is Lipschitz with 2 lambda_max(P)
    assert c.nu == pytest.approx(2 * np.max(np.linalg.eigvalsh(d.system.obj.P)), rel=1e-6)
    # the rate is the module's closed form; Gamma^-1(Gamma(s)) = s
    assert d.rate.Gamma_inv(float(d.rate.Gamma(3.0))) == pytest.approx(3.0, rel=1e-12)


def test_the_sublevel_set_of_a_general_v_is_found_along_its_rays():
    from lyapet_ros.core import sublevel
    d = load_scenario("pendulum").design
    D = np.array([[1.0, 0.0], [0.0, 1.0], [math.sqrt(0.5), -math.sqrt(0.5)]])
    r = sublevel.level_radius(d, 2.0, D)
    np.testing.assert_allclose(d.V(r[:, None] * D), 2.0, rtol=1e-12)
    P = d.system.obj.P                                 # closed form of the ellipsoid
    np.testing.assert_allclose(r, np.sqrt(2.0 / np.einsum("ni,ij,nj->n", D, P, D)),
                               rtol=1e-12)


# -- the check of the assumptions --------------------------------------------------------

def test_a_rate_the_feedback_does_not_achieve_is_refused_with_the_worst_point(
        tmp_path, lyapet, one_line_exit_2):
    # lam_scale 1.5: gamma(V) = 1.5 lambda V, while W(x, U(x)) = -|x|^2 >= -lambda V on
    # the eigenvector of P's largest eigenvalue: there W / (-gamma) = 1 / 1.5
    f = pendulum_config(tmp_path, f"{write_module(tmp_path)}:make", "[4.0, 4.0, 1.5]")
    scen = load_scenario(str(f))
    c = check_assumptions(scen.design, scen.x0)
    assert not c.ok and c.excess == pytest.approx(1 - 1 / 1.5, abs=1e-3)
    w, v = np.linalg.eigh(np.array(scen.design.system.obj.P))
    cos = abs(c.x @ v[:, -1]) / np.linalg.norm(c.x)
    assert cos == pytest.approx(1.0, abs=1e-3)
    p = lyapet("simulate", str(f))
    one_line_exit_2(p, "is not gamma-stabilising on B(x0)")
    assert "W(x, U(x)) = " in p.stderr and "-gamma(V(x)) = " in p.stderr
    assert "theta=" in p.stderr and "--no-check runs anyway" in p.stderr
    p = lyapet("simulate", str(f), "--no-check")
    assert p.returncode == 0, p.stderr
    assert "warning: --no-check: design 'python' is not gamma-stabilising" in p.stderr


@pytest.mark.ros
def test_the_monitor_refuses_to_start_on_a_design_that_fails_the_check(tmp_path, ros):
    f = pendulum_config(tmp_path, f"{write_module(tmp_path)}:make", "[4.0, 4.0, 1.5]")
    r = ros(config="pendulum", params=[f"model_params.entry:={f.parent}/scalar_pendulum.py:make",
                                      "model_params.params:=[4.0, 4.0, 1.5]"])
    with pytest.raises(AssumptionError) as e:
        TriggerMonitor(context=r.ctx)
    assert "-p check_assumptions:=false runs anyway" in str(e.value)
    r2 = ros(config="pendulum", params=[
        f"model_params.entry:={f.parent}/scalar_pendulum.py:make",
        "model_params.params:=[4.0, 4.0, 1.5]", "check_assumptions:=false"])
    mon = r2.add(TriggerMonitor(context=r2.ctx))             # WARN, and it runs
    assert mon.design.name == "python"
