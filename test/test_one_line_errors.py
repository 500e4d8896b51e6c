"""Bad input is one line with the option or parameter, its value and what is allowed (or
the documented behaviour): margin's horizon, hostile reports for ``lyapet plot``, the
``lyapet net`` options, key files, linear plants and their designs, the Python API, and a
``--processes`` run past its timeout, which writes what it has."""
import json
import os

import numpy as np
import pytest

from lyapet_plant_sim.core.models import MAX_LINEAR_SIZE
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.wire.auth import load_key
from lyapet_ros import System, simulate
from lyapet_ros.cli.main import main
from lyapet_ros.core.result import RunResult
from lyapet_ros.offline.margin import _held
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import _logs


# -- lyapet margin -------------------------------------------------------------------------
@pytest.mark.slow
def test_a_margin_horizon_beyond_the_sample_budget_is_one_line(lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("margin", "acc_distance", "--t-end", "1e9"),
                    "'--t-end' = 1000000000.0: allowed t_end / sample_period <= 2000000 "
                    "(at most 20000 s)")


@pytest.mark.slow
def test_a_delay_under_which_the_loop_diverges_past_the_floats_did_not_hold():
    # 2 s of delay on the ACC distance loop: the gap grows to 1e136 m by t = 2000 s and V
    # overflows before 3000 s (the state leaves the design's domain: not held, no error)
    scen = load_scenario("acc_distance").with_overrides(t_end=3000.0)
    assert _held(scen, "event", 200, False) is False
    assert _held(scen.with_overrides(t_end=20.0), "event", 0, False) is True


@pytest.mark.slow
def test_margin_studies_each_strategy_once(lyapet):
    p = lyapet("margin", "relay", "--strategies", "event,event")
    assert p.returncode == 0, p.stderr
    rows = [ln for ln in p.stdout.splitlines() if ln.startswith("event ")]
    assert len(rows) == 1, p.stdout


# -- lyapet plot on hostile reports ----------------------------------------------------------
def _report():
    scen = load_scenario("relay")
    return scen.simulate().to_json()


def _hostile(case):
    r = json.loads(json.dumps(_report()))
    if case == "unknown key":
        r["bogus"] = 1
    elif case == "unknown nested key":
        r["trajectory"]["extra"] = []
    elif case == "ragged trajectory":
        r["trajectory"]["t"] = r["trajectory"]["t"][:-3]
    elif case == "controls of another length":
        r["controls"] = r["controls"][:1]
    elif case == "infinite horizon":
        r["t_end"] = float("inf")
    elif case == "names that are not text":
        r["state_names"] = [1]
    elif case == "not an object":
        r = [r]
    return r


HOSTILE = {"unknown key": "unknown keys ['bogus']",
           "unknown nested key": "unknown keys ['trajectory.extra']",
           "ragged trajectory": "trajectory t, p, V and bound of one length",
           "controls of another length": "event_times, controls and event_states of one "
                                         "length",
           "infinite horizon": "a finite t_end",
           "names that are not text": "state and input names are strings",
           "not an object": "a report is a JSON object, not list"}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_from_json_refuses_what_is_not_a_report(case):
    with pytest.raises((TypeError, ValueError), match=HOSTILE[case].replace("[", r"\[")):
        RunResult.from_json(_hostile(case))
    assert RunResult.from_json(_report()).n_events == 2          # the report itself reads


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(HOSTILE) + ["nested too deeply"])
def test_lyapet_plot_on_a_hostile_report_is_one_line(tmp_path, case, lyapet,
                                                     one_line_exit_2):
    f = tmp_path / "r.json"
    if case == "nested too deeply":
        f.write_text("[" * 100_000 + "]" * 100_000)
        needle = f"{f}: not a JSON report (nested too deeply)"
    else:
        f.write_text(json.dumps(_hostile(case)))
        needle = f"{f}: not a lyapet run report (keys or values of another schema: "
    p = lyapet("plot", str(f), "--out", str(tmp_path / "r.png"))
    one_line_exit_2(p, needle)
    assert not (tmp_path / "r.png").exists()


@pytest.mark.slow
def test_a_report_without_events_plots(tmp_path, lyapet):
    r = _report()
    r.update(event_times=[], controls=[], event_states=[], n_events=0)
    f = tmp_path / "r.json"
    f.write_text(json.dumps(r))
    p = lyapet("plot", str(f), "--out", str(tmp_path / "r.png"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"


# -- lyapet run and net options -------------------------------------------------------------
@pytest.mark.slow
def test_a_blank_auth_key_file_is_named_as_given(lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("run", "relay", "--auth-key-file", " "),
                    "'--auth-key-file' = ' ': allowed a key file")


@pytest.mark.parametrize("args, line", [
    (["--delay-seed", "-1"], "'--delay-seed' = -1: allowed an integer, 0 <= S"),
    (["--rate-control", "1000000gbit"], "'--rate-control' = '1000000gbit': allowed a rate "
                                        "from 8kbit to 10gbit"),
    (["--rate", "4kbit"], "'--rate' = '4kbit': allowed a rate from 8kbit to 10gbit"),
])
def test_lyapet_net_options_are_checked_before_anything_runs(args, line, monkeypatch,
                                                             capsys):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)   # (a valid line would stop at root)
    assert main(["net", "acc_distance", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lyapet: error: invalid parameter {line}")


def test_the_largest_rate_passes_the_checks(monkeypatch, capsys):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert main(["net", "acc_distance", "--rate-control", "10gbit", "--delay-seed", "7"]) == 2
    assert "lyapet net needs root" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ros
def test_a_processes_run_past_its_timeout_writes_what_it_has(tmp_path, domain_id, lyapet):
    out = tmp_path / "r.json"
    # 600 s of lockstep over three processes take minutes; 20 s of wall time do not
    p = lyapet("run", "acc_distance", "--processes", "--t-end", "600", "--timeout", "20",
               "--json", str(out), timeout=180)
    assert p.returncode == 1, p.stderr
    rep = json.loads(out.read_text())
    assert rep["status"] == "failed"
    assert rep["dds"]["failure"] == ("the run did not finish in time (still running: "
                                     "traffic_meter, trigger_monitor, plant_sim)")
    assert rep["dds"]["messages"]["state"] < 60001
    assert "stderr:" not in p.stderr


def test_only_node_logs_with_something_in_them_are_shown(tmp_path):
    (tmp_path / "plant_sim.stderr").write_text("")
    (tmp_path / "trigger_monitor.stderr").write_text("  \n")
    (tmp_path / "traffic_meter.stderr").write_text("[WARN] late\n")
    procs = dict.fromkeys(("plant_sim", "trigger_monitor", "traffic_meter", "lossy_relay"))
    assert _logs(procs, tmp_path) == "\n--- traffic_meter stderr:\n[WARN] late"
    assert _logs({"plant_sim": None}, tmp_path) == ""


# -- key files ------------------------------------------------------------------------------
def test_a_huge_key_file_is_refused_without_reading_it(tmp_path):
    f = tmp_path / "big.key"
    with open(f, "wb") as out:
        out.truncate(300 * 2**20)                      # 300 MB (sparse)
    f.chmod(0o600)
    with pytest.raises(ParameterError) as e:
        load_key(f)
    assert e.value.name == "auth_key_file" and str(e.value).endswith(
        f"allowed a key file of at most 4096 bytes (this one has {300 * 2**20})")
    f.write_text("k" * 4096)
    assert len(load_key(f).kid) == 8                    # the largest one reads


# -- linear plants, their designs, and the Python API ----------------------------------------
def test_a_linear_plant_above_the_documented_size_is_refused():
    n = MAX_LINEAR_SIZE + 1
    with pytest.raises(ParameterError) as e:
        _ = System.linear(-np.eye(n), np.eye(n)[:, :1]).clf
    assert str(e.value) == ("invalid parameter 'model_params.A' = [-1.0, -0.0, -0.0, -0.0, "
                            f"-0.0, -0.0, ... ({n * n} values)]: allowed at most 50 states "
                            f"(this A has n = {n})")
    assert System.linear(-np.eye(3), np.eye(3)[:, :1]).clf.lambda_star > 0


def test_a_zero_state_weight_is_named_as_q():
    with pytest.raises(ParameterError) as e:
        _ = System.linear([[0, 1], [0, -10.01]], [[0], [1]], Q=[[0, 0], [0, 0]]).clf
    assert e.value.name == "design_params.Q"
    assert "the Riccati solution P is singular" in str(e.value)


@pytest.mark.parametrize("A, B", [([[2.0]], [[0.0]]), ([[1.0, 0.0], [0.0, -1.0]],
                                                       [[0.0], [0.0]])])
def test_an_unstable_plant_no_input_reaches_is_not_stabilisable(A, B):
    with pytest.raises(ParameterError) as e:
        _ = System.linear(A, B).clf
    assert e.value.name == "model_params.B" and "is not stabilisable" in str(e.value)


MOTOR = System.linear([[0, 1], [0, -10.01]], [[0], [1]], Q=[[100, 0], [0, 1]], R=[[1]])
API = {
    "A as text": (lambda: System.linear("abc", [[0], [1]]), "'A' = 'abc': allowed an n x n "
                  "array of real numbers"),
    "ragged A": (lambda: System.linear([[0, 1], [0]], [[0], [1]]), "'A' = [[0, 1], [0]]: "
                 "allowed an n x n array of real numbers (rows of one length)"),
    "complex A": (lambda: System.linear([[0, 1j], [0, -1]], [[0], [1]]),
                  "(not complex)"),
    "Q as text": (lambda: System.linear([[0, 1], [0, -1]], [[0], [1]], Q="x"),
                  "'Q' = 'x': allowed an array of real numbers"),
    "a rate as text": (lambda: System.linear([[0, 1], [0, -1]], [[0], [1]], rate="x"),
                       "'rate' = 'x': allowed a number, 0 <= rate"),
    "x0 None": (lambda: simulate(MOTOR, None), "'x0' = None: allowed 2 finite numbers"),
    "x0 as text": (lambda: simulate(MOTOR, "ab"), "'x0' = 'ab': allowed 2 finite numbers"),
    "ragged x0": (lambda: simulate(MOTOR, [[1], [1, 2]]), "(rows of one length)"),
    "complex x0": (lambda: simulate(MOTOR, [1j, 0]), "'x0' = [1j, 0]: allowed 2 finite "
                   "numbers (x1, x2) (not complex)"),
    "params as text": (lambda: System.from_module("pendulum", "abc"),
                       "'params' = 'abc': allowed a list of real numbers"),
}


@pytest.mark.parametrize("case", sorted(API))
def test_the_api_refuses_what_is_not_real_numbers_in_one_line(case):
    call, says = API[case]
    with pytest.raises(ParameterError) as e:
        _ = call().clf
    assert says in str(e.value) and "\n" not in str(e.value)
