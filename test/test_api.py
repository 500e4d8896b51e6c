"""The Python API: System.linear / from_module / from_scenario, simulate, compare, run_dds,
result.plot, against the command line's runs of the same params files."""
import subprocess
import sys

import numpy as np
import pytest

import lyapet_ros
from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros import System, simulate
from lyapet_ros.api.system import params_file_text
from lyapet_ros.core.assumptions import AssumptionError
from lyapet_ros.offline.scenario import load_scenario

from conftest import ROOT

MOTOR = dict(A=[[0.0, 1.0], [0.0, -10.01]], B=[[0.0], [1.0]], Q=np.diag([100.0, 1.0]),
             R=[[1.0]], state_names=["theta", "omega"], input_names=["v"])


def test_the_public_names_are_exported_and_load_lazily():
    assert set(lyapet_ros.__all__) == {"System", "simulate", "compare", "run_dds"}
    out = subprocess.run([sys.executable, "-c", "import sys, lyapet_ros; print("
                          "'lyapet_ros.api' in sys.modules)"], capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "False"                     # the nodes do not pay for it
    with pytest.raises(AttributeError):
        lyapet_ros.no_such_name       # noqa: B018


def test_a_linear_system_in_python_runs_as_its_params_file_does():
    mine = simulate(System.linear(**MOTOR, u_min=[-24.0], u_max=[24.0]), [1.0, 0.0],
                    sigma=0.9, t_end=10.0)
    theirs = load_scenario("dc_motor_lqr").simulate()
    assert mine.n_events == theirs.n_events == 7
    np.testing.assert_array_equal(mine.event_times, theirs.event_times)
    np.testing.assert_array_equal(mine.controls, theirs.controls)
    assert mine.state_names == ("theta", "omega") and mine.bound_ok


def test_sampled_simulate_is_the_lockstep_reference():
    s = System.from_scenario("double_integrator")
    mine = simulate(s, [1.0, 0.0], sigma=0.8, t_end=20.0, sample_period=0.01)
    ref = load_scenario("double_integrator").reference()
    assert mine.n_events == ref.n_events == 26  # the sample-aware rule (docs/rate.md)
    np.testing.assert_array_equal(mine.controls, ref.controls)


def test_a_given_gain_and_clf_and_their_refusals():
    s = System.linear([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], K=[[2.0, 3.0]],
                      P=[[1.25, 0.25], [0.25, 0.25]])
    assert s.design == "linear" and s.clf.lambda_star == pytest.approx(3 - 5 ** 0.5)
    with pytest.raises(ParameterError, match="K and P together"):
        System.linear([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], K=[[2.0, 3.0]])
    with pytest.raises(ParameterError, match="design_params.K"):
        _ = System.linear([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], K=[[-2.0, 3.0]],
                          P=np.eye(2)).clf
    with pytest.raises(ParameterError, match="x0"):
        simulate(s, [1.0, 0.0, 0.0])
    with pytest.raises(ParameterError, match="no_such_setting"):
        simulate(s, [1.0, 0.0], no_such_setting=1.0)


def test_a_module_system_that_fails_the_check_is_refused_unless_told(tmp_path):
    from test_user_system import write_module
    s = System.from_module(f"{write_module(tmp_path)}:make", [4.0, 4.0, 1.5])
    with pytest.raises(AssumptionError, match="check=False runs anyway"):
        simulate(s, [2.5, 0.0], sample_period=0.01)
    with pytest.warns(UserWarning, match="not gamma-stabilising"):
        res = simulate(s, [2.5, 0.0], sample_period=0.01, check=False)
    assert res.n_events > 0


def test_the_params_file_written_for_the_nodes_reads_back_the_same(tmp_path):
    for s in (System.linear(**MOTOR, u_min=[-24.0], u_max=[24.0], name="motor"),
              System.from_module("pendulum", [1.0, 1.0, 0.1, 9.81, 4.0, 4.0])):
        scen = s.scenario([1.0, 0.0], sigma=0.85, t_end=5.0, clock_mode="realtime")
        f = tmp_path / f"{scen.name}.yaml"
        f.write_text(params_file_text(scen))
        back = load_scenario(str(f))
        assert (back.run, back.plant, back.monitor) == (scen.run, scen.plant, scen.monitor)
        assert back.model_params == scen.model_params
        assert back.design.name == scen.design.name and back.warnings == ()


def test_result_plot_draws_a_figure_and_writes_a_png(tmp_path):
    res = load_scenario("double_integrator").simulate()
    fig = res.plot()
    assert len(fig.axes) == 5 and fig.axes[0].get_legend_handles_labels()[1] == ["p", "v"]
    path = tmp_path / "r.png"
    res.plot(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_compare_from_python_gives_the_command_lines_rows():
    res = lyapet_ros.compare(System.from_scenario("double_integrator"), [1.0, 0.0],
                             sigma=0.8, t_end=20.0, workers=2)
    rows = {r["variant"]: r for r in res["rows"]}
    assert rows["event"]["control_messages"] == 25
    assert res["dwell_constants"]["kind"] == "bound"


@pytest.mark.ros
def test_run_dds_from_python_equals_the_offline_reference(domain_id):
    s = System.from_module("pendulum", [1.0, 1.0, 0.1, 9.81, 4.0, 4.0])
    rep = lyapet_ros.run_dds(s, [2.5, 0.0], sigma=0.8, t_end=10.0, domain_id=domain_id,
                             timeout=300)
    ref = simulate(s, [2.5, 0.0], sigma=0.8, t_end=10.0, sample_period=0.01)
    assert rep.n_events == ref.n_events == 17 and rep.dds.tally_complete   # sample-aware
    np.testing.assert_allclose(rep.controls, ref.controls, rtol=0, atol=1e-12)


@pytest.mark.ros
@pytest.mark.slow
def test_the_docs_example_runs(tmp_path, domain_id):
    p = subprocess.run([sys.executable, str(ROOT / "docs" / "api_example.py"), str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "event-triggered: 7 controls in 10 s" in p.stdout
    assert "pendulum: 17 controls offline, 17 over DDS, identical: True" in p.stdout
    assert (tmp_path / "dc_motor.png").stat().st_size > 0
