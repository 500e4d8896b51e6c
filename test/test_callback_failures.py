"""A callback error that stops the loop ends the run, naming the node and the error: a
plant whose dynamics raise mid-run, a monitor whose design raises -- in one process, in
node processes and in a fleet -- never a stall until the timeout."""
import json
import textwrap

import pytest

from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import RunOptions, run_dds

pytestmark = [pytest.mark.ros, pytest.mark.callback_errors]

#: a scalar plant x' = u under U(x) = -x with V = x^2 (gamma(V) = V); ``f`` raises
#: ZeroDivisionError past ``T_RAISE`` (only in node processes when ``NODES_ONLY``: the
#: offline reference of ``lyapet run`` runs in the command's own process and stays whole),
#: ``grad_V`` once the plant (in the same process) integrated past it when ``RAISE_IN`` is
#: ``grad_V``
MODULE = '''
import os

T_RAISE = 1.0
LAST_T = [0.0]                       # the latest time f was asked for, in this process
RAISE_IN = {raise_in!r}
NODES_ONLY = {nodes_only!r}


def _raise(t):
    if NODES_ONLY and not os.environ.get("LYAPET_STATS_OUT"):
        return
    if t > T_RAISE:
        1 / 0


class Scalar:
    state_names = ["x"]
    input_names = ["u"]

    def f(self, t, x, u, params):
        LAST_T[0] = max(LAST_T[0], t)
        if RAISE_IN == "f":
            _raise(t)
        return [u[0] + 0.0 * x[0]]

    def U(self, x):
        return [-x[0]]

    def V(self, x):
        return x[0] ** 2

    def grad_V(self, x):
        if RAISE_IN == "grad_V" and LAST_T[0] > T_RAISE:
            1 / 0
        return [2 * x[0]]

    def gamma(self, v):
        return v


def make(params=None):
    return Scalar()
'''


def _config(tmp_path, raise_in="f", nodes_only=False, t_end=3.0):
    mod = tmp_path / f"scalar_{raise_in}_{int(nodes_only)}.py"
    mod.write_text(textwrap.dedent(MODULE.format(raise_in=raise_in, nodes_only=nodes_only)))
    cfg = tmp_path / f"scalar_{raise_in}.yaml"
    cfg.write_text(textwrap.dedent(f"""\
        /**:
          ros__parameters:
            scenario: scalar
            model: python
            model_params:
              entry: '{mod}:make'
            x0: [1.0]
            sample_period: 0.01
            t_end: {t_end}
            design: python
            sigma: 0.5
            strategy: event
            check_assumptions: false
        """))
    return cfg


@pytest.mark.parametrize("executor", ["events", "single"])
def test_a_plant_whose_dynamics_raise_mid_run_ends_the_run_naming_it(tmp_path, domain_id,
                                                                     executor):
    scen = load_scenario(str(_config(tmp_path)))
    res = run_dds(scen, RunOptions(executor=executor, timeout=60))
    assert res.status == "failed"
    failure = res.dds.failure
    assert failure.startswith("plant_sim: ") and "ZeroDivisionError" in failure
    assert "\n" not in failure
    plant = res.dds.nodes["plant_sim"]
    # the flow is integrated ahead of the samples (dense output): it raises at or before
    # the first sample past T_RAISE, and the run stops there, long before t_end
    assert 1 < plant.samples_published <= 101 < scen.run.t_end / scen.run.sample_period
    assert plant.callback_errors and plant.failed.endswith("division by zero")


def test_a_monitor_whose_design_raises_ends_the_run_naming_it(tmp_path, domain_id):
    scen = load_scenario(str(_config(tmp_path, raise_in="grad_V")))
    res = run_dds(scen, RunOptions(timeout=60))
    assert res.status == "failed"
    mon = res.dds.nodes["trigger_monitor"]
    # the user's system names the function that raised and the error, in one line
    assert mon.failed.lstrip("/").startswith("state callback: "), mon.failed
    assert "grad_V raised ZeroDivisionError: division by zero" in mon.failed
    assert "\n" not in mon.failed
    assert "trigger_monitor" in res.dds.failure and "ZeroDivisionError" in res.dds.failure
    assert res.dds.nodes["plant_sim"].samples_published < 100


@pytest.mark.slow
@pytest.mark.parametrize("how", [["--processes"], ["--no-auth", "--processes"]])
def test_node_processes_end_the_run_in_one_line_when_the_plant_raises(tmp_path, domain_id,
                                                                     lyapet, how):
    out = tmp_path / "r.json"
    p = lyapet("run", str(_config(tmp_path, nodes_only=True)), *how, "--json", str(out),
               timeout=120)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout
    status = [ln for ln in p.stdout.splitlines() if ln.startswith("status failed")]
    assert len(status) == 1 and "ZeroDivisionError" in status[0], p.stdout
    rep = json.loads(out.read_text())
    assert rep["status"] == "failed" and "plant_sim" in rep["dds"]["failure"]


@pytest.mark.slow
def test_a_fleet_whose_plants_raise_ends_failed_not_at_its_timeout(tmp_path, domain_id,
                                                                   lyapet):
    out = tmp_path / "f.json"
    p = lyapet("fleet", str(_config(tmp_path, t_end=2.0)), "--vehicles", "2", "--json",
               str(out), timeout=120)
    assert p.returncode == 1, p.stderr + p.stdout
    assert "Traceback" not in p.stderr
    rep = json.loads(out.read_text())
    for car in rep["vehicles"]:
        assert car["status"] == "failed" and 1 < car["samples_published"] <= 101
    assert rep["aggregate"]["all_complete"] is False
