"""The defects real ROS 2 tools and users found (issue 12, part 4), one test each."""
import json
import re

import numpy as np
import pytest

from lyapet_ros.core.certificate import decay_ratio
from lyapet_ros.core.rate import FLOOR_FACTOR
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import RunOptions, run_dds


@pytest.mark.slow
def test_sigma_tilde_is_checked_only_for_the_strategy_that_uses_it(lyapet, one_line_exit_2):
    p = lyapet("simulate", "acc_distance", "--sigma", "0.99", "--t-end", "2")
    assert p.returncode == 0, p.stderr
    one_line_exit_2(lyapet("simulate", "acc_distance", "--sigma", "0.99", "--t-end", "2",
                           "--strategy", "petc"),
                    "'sigma_tilde' = 0.95: allowed sigma = 0.99 < sigma_tilde < 1")


def test_the_certificate_is_judged_against_the_numerical_floor():
    v_zero = 1e-20
    floor = FLOOR_FACTOR * v_zero
    V = np.array([1.0, 0.5, 0.5 * floor, 2 * floor, 0.0, 5e-21])
    bound = np.array([1.0, 1.0, 1e-30, 1e-30, 0.0, 0.0])
    np.testing.assert_allclose(decay_ratio(V, bound, v_zero), [1.0, 0.5, 0.5, 2.0, 0.0, 5e-4])
    # without a floor (v_zero = 0): V > 0 after the bound reached 0 is a violation
    assert decay_ratio(np.array([1e-30]), np.array([0.0]), 0.0).tolist() == [np.inf]


@pytest.mark.slow
@pytest.mark.parametrize("t_end", ["55", "60"])
def test_after_the_equilibrium_freeze_no_false_violation(tmp_path, t_end, lyapet, scenario_file):
    # k 1.5, tau 0.5: V(x(t_n)) <= v_zero at t = 52.8 s, the control freezes at U(0), V
    # drifts at ~1e-20 while the bound falls under 1e-21 (the report said max_ratio 45)
    f = scenario_file(tmp_path, replace=[("k: 1.01", "k: 1.5"), ("tau: 0.3 ", "tau: 0.5 ")])
    out = tmp_path / "r.json"
    p = lyapet("simulate", str(f), "--t-end", t_end, "--json", str(out))
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["status"] == "equilibrium"
    d = rep["decay"]
    assert d["bound_ok"] and d["max_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert d["floor"] == pytest.approx(1e-17) and 50.0 < d["floor_since"] < 51.0
    V = np.array(rep["trajectory"]["V"])
    if t_end == "60":
        assert 1e-20 < V[-1] < 1e-17             # the drift is there, under the floor
    assert "judged against the floor (control frozen at U(0)" in p.stdout


@pytest.mark.ros
def test_a_realtime_run_starts_its_clock_once_u0_is_in_force(domain_id):
    # u0 used to reach the plant after the first sample: "certificate violated at t = 0.01 s:
    # V / bound = 1.000180" on every realtime run
    scen = load_scenario("acc_distance").with_overrides(
        t_end=2.0, clock_mode="realtime", real_time_factor=4.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=120))
    nodes = rep.dds.nodes
    assert nodes["trigger_monitor"].certificate_violations == []
    assert rep.bound_ok and rep.max_ratio <= 1.0 + 1e-9
    assert nodes["plant_sim"].sim_lag_s[0] == 0.0        # u0 acted from t = 0 exactly
    # then the run is the offline sampled reference up to the realtime lag of later events
    ref = scen.reference()
    np.testing.assert_allclose(rep.p[:2], ref.p[:2], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_help_gives_each_default_once(lyapet):
    p = lyapet("run", "--help")
    assert p.returncode == 0 and "(default: None)" not in p.stdout
    options = re.split(r"\n  (?=-)", p.stdout.split("options:", 1)[1])
    assert len(options) > 15
    options = [o for o in options if o.strip() and not o.startswith("-h,")]
    assert [o for o in options if o.count("(default:") != 1] == []
