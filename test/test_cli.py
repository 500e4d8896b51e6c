"""The lyapet command line: user errors are one line and exit code 2, never a traceback."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lyapet_plant_sim.core.flow import IntegrationError, ZohPropagator
from lyapet_plant_sim.core.models import NoParams, PlantModel

BIN = Path(sys.executable).parent


def lyapet(*args, timeout=120):
    return subprocess.run([str(BIN / "lyapet"), *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["simulate", "/no/such/file.yaml"], "/no/such/file.yaml: no such params file"),
    (["simulate", "no_such_scenario"], "'scenario' = 'no_such_scenario'"),
    (["simulate", "acc_distance", "--sigma", "1.5"], "'sigma' = 1.5: allowed 0 < sigma < 1"),
    (["simulate", "acc_distance", "--t-end", "-1"], "'t_end' = -1.0"),
    (["simulate", "acc_distance", "--check-period", "-0.01"], "'check_period' = -0.01"),
    (["simulate", "acc_distance", "--strategy", "petc", "--period", "-1"], "'period' = -1.0"),
    (["simulate", "anta_tabuada", "--strategy", "tabuada"], "'strategy' = 'tabuada'"),
    (["run", "acc_distance", "--sigma", "0"], "'sigma' = 0.0"),
    (["compare", "nope"], "'scenario' = 'nope'"),
    (["plot", "/no/report.json"], "/no/report.json: cannot read"),
    (["simulate", "acc_distance", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_user_errors_are_one_line_exit_2(args, needle, lyapet):
    p = lyapet(*args)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_malformed_scenario_names_file_and_line(tmp_path, lyapet):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    model: acc\n    x0: [1, 2\n")
    p = lyapet("simulate", str(bad))
    assert p.returncode == 2 and f"{bad}:5: malformed params YAML" in p.stderr


@pytest.mark.slow
def test_simulate_writes_the_report_schema(tmp_path, lyapet):
    out = tmp_path / "r.json"
    p = lyapet("simulate", "relay", "--json", str(out))
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    for key in ("scenario", "strategy", "source", "sigma", "t_end", "event_times", "n_events",
                "inter_event", "decay", "final_state", "final_control"):
        assert key in rep
    assert rep["source"] == "offline-exact" and rep["n_events"] == 2
    assert rep["event_times"] == pytest.approx([0.0, 1.5])
    assert set(rep["inter_event"]) == {"min", "max", "mean"}
    assert set(rep["decay"]) >= {"bound_ok", "max_ratio"}


def test_solver_failure_raises():
    # x' = x^2 + u from x0 = 1 escapes to infinity at t = 1: the solver must not hide it
    blowup = PlantModel("blowup", ("x",), ("u",), NoParams,
                        lambda t, x, u, p: x * x + u, None, "finite escape time")
    flow = ZohPropagator(blowup, NoParams()).flow([1.0], [0.0], 0.0)
    assert flow.state_at(0.5)[0] == pytest.approx(2.0, rel=1e-8)
    with pytest.raises(IntegrationError, match="blowup"):
        flow.state_at(2.0)
