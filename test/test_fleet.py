"""``lyapet fleet``: vehicles in ROS namespaces /car1 .. /carN on one DDS domain, each with
its own closed tally (issue 11, parts 4 and 5)."""
import json

import numpy as np
import pytest

from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.fleet import SPREAD, vehicle_x0


def test_initial_states_vary_deterministically_within_the_spread():
    x0 = load_scenario("acc_distance").run.x0
    assert vehicle_x0(x0, 1, 0) == list(x0)                 # car1 is the scenario's own
    cars = [vehicle_x0(x0, k, 7) for k in range(2, 12)]
    assert cars == [vehicle_x0(x0, k, 7) for k in range(2, 12)]     # same seed, same fleet
    assert cars != [vehicle_x0(x0, k, 8) for k in range(2, 12)]
    assert len({tuple(c) for c in cars}) == len(cars)
    ratio = np.array([c[:2] for c in cars]) / np.array(x0[:2])
    assert np.all(np.abs(ratio - 1.0) <= SPREAD) and np.all(np.array(cars)[:, 2] == 0.0)


@pytest.mark.ros
def test_a_five_vehicle_fleet_closes_every_tally(tmp_path, domain_id, lyapet):
    out = tmp_path / "fleet.json"
    p = lyapet("fleet", "acc_distance", "--vehicles", "5", "--t-end", "4", "--processes", "2",
               "--seed", "3", "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    cars, agg = rep["vehicles"], rep["aggregate"]
    x0 = load_scenario("acc_distance").run.x0
    assert [c["namespace"] for c in cars] == [f"/car{k}" for k in range(1, 6)]
    assert [c["x0"] for c in cars] == [vehicle_x0(x0, k, 3) for k in range(1, 6)]
    for c in cars:
        assert c["status"] == "complete" and c["tally_complete"], c
        # every state the plant published reached its own meter, every control the
        # monitor published was booked, once: one session per vehicle, nothing foreign
        assert c["samples_published"] == c["messages"]["state"] == 401
        assert c["monitor_published"] == c["messages"]["control"] == c["n_events"] >= 1
        assert c["second_sessions"] == [] and c["foreign"] == {} and \
            c["messages"]["rejected"] == 0
    assert agg["n_vehicles"] == 5 and agg["processes"] == 2 and agg["all_tallies_closed"]
    assert agg["control_messages"] == sum(c["n_events"] for c in cars)
    assert agg["state_messages"] == 5 * 401
    assert agg["control_per_s"] == pytest.approx(agg["control_messages"] / 4.0)
    assert agg["periodic_control_per_s"] == pytest.approx(5 / 0.01)
    assert agg["late_samples"] == sum(c["late_samples"] for c in cars)
    assert "car5" in p.stdout and "every tally closed: yes" in p.stdout
    # overload shows up as delay: every control's effect after its stamp (sim time), u0
    # in force from t0 (the plant starts its clock on it)
    q = agg["actuation_delay_s"]
    assert q["n"] == sum(len(c["actuation_delays_s"]) for c in cars)
    assert agg["control_messages"] - 5 <= q["n"] <= agg["control_messages"]
    assert all(c["actuation_delays_s"][0] == 0.0 for c in cars)
    assert 0.0 <= q["max"] < 1.0
    assert agg["late_controls"] == sum(c["late_controls"] for c in cars)
    assert "actuation delay (a control's effect after its stamp, sim time): p50" in p.stdout


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["--vehicles", "0"], "'--vehicles' = 0: allowed 1 <= N <= 500"),
    (["--processes", "0"], "'--processes' = 0: allowed P >= 1"),
])
def test_bad_fleet_options_are_one_line(args, needle, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("fleet", "acc_distance", *args), needle)
