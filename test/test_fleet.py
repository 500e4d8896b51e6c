"""``lyapet fleet``: vehicles in ROS namespaces /car1 .. /carN on one DDS domain, each with
its own closed tally (issue 11, parts 4 and 5)."""
import json

import numpy as np
import pytest

from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.fleet import SPREAD, placement, vehicle_x0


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
    p, rep = _fleet(lyapet, tmp_path, "--vehicles", "5", "--t-end", "4", "--processes", "2",
                    "--seed", "3")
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
    assert agg["n_vehicles"] == 5 and agg["processes"] == 2
    assert agg["all_tallies_closed"] and agg["all_complete"]
    assert agg["control_messages"] == sum(c["n_events"] for c in cars)
    assert agg["state_messages"] == 5 * 401
    assert agg["control_per_s"] == pytest.approx(agg["control_messages"] / 4.0)
    assert agg["periodic_control_per_s"] == pytest.approx(5 / 0.01)
    assert agg["late_samples"] == sum(c["late_samples"] for c in cars)
    assert "car5" in p.stdout and "every vehicle complete: yes" in p.stdout
    # overload shows up as delay: every control's effect after its stamp (sim time), u0
    # in force from t0 (the plant starts its clock on it)
    q = agg["actuation_delay_s"]
    assert q["n"] == sum(len(c["actuation_delays_s"]) for c in cars)
    assert agg["control_messages"] - 5 <= q["n"] <= agg["control_messages"]
    assert all(c["actuation_delays_s"][0] == 0.0 for c in cars)
    assert 0.0 <= q["max"] < 1.0
    assert agg["late_controls"] == sum(c["late_controls"] for c in cars)
    assert "actuation delay (a control's effect after its stamp, sim time): p50" in p.stdout


def _fleet(lyapet, tmp_path, *args, timeout=300):
    """``lyapet fleet acc_distance ARGS --json``: the finished process and its report (no
    node of any worker counted a callback error: the harness sees only this process's)."""
    out = tmp_path / "fleet.json"
    p = lyapet("fleet", "acc_distance", *args, "--json", str(out), timeout=timeout)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["aggregate"]["callback_errors"] == {}
    assert all(set(c["callback_errors"]) == {"plant", "meter", "monitor"}
               for c in rep["vehicles"])
    return p, rep


@pytest.mark.ros
def test_a_lean_fleet_closes_every_tally_from_the_controls(tmp_path, domain_id, lyapet):
    # wire: lean in a fleet: no event records, the meters rebuild them from the controls
    _, rep = _fleet(lyapet, tmp_path, "--vehicles", "3", "--t-end", "3", "--processes", "2",
                    "--wire", "lean")
    assert rep["aggregate"]["all_tallies_closed"]
    for c in rep["vehicles"]:
        assert c["status"] == "complete" and c["messages"]["state"] == 301
        assert c["monitor_published"] == c["messages"]["control"] == c["n_events"] >= 1


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["--vehicles", "0"], "'--vehicles' = 0: allowed 1 <= N <= 500"),
    (["--processes", "0"], "'--processes' = 0: allowed P >= 1"),
    (["--loss", "0.1"], "'--loss' = 0.1: allowed a bed link: give --hosts K as well"),
    (["--hosts", "0"], "'--hosts' = 0: allowed 1 <= K <= min(N, 16) = 5"),
    (["--vehicles", "3", "--hosts", "4"], "'--hosts' = 4: allowed 1 <= K <= min(N, 16) = 3"),
    (["--hosts", "2", "--rate", "fast"], "'--rate' = 'fast': allowed a rate from 8kbit to 10gbit"),
])
def test_bad_fleet_options_are_one_line(args, needle, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("fleet", "acc_distance", *args), needle)


def test_a_fleet_behind_is_named_from_its_workers_numbers():
    from lyapet_ros.tools.fleet_watch import LATE_TARGET, MIN_SAMPLES, behind

    def status(samples, late, delay=0.0, t=1.0):
        return {"samples": samples, "late": late, "max_lateness_s": 0.25,
                "controls_applied": 3, "max_actuation_delay_s": delay, "sim_t": t,
                "sample_period": 0.01, "delay_bound": 0.0}
    assert behind([status(100, 0), status(100, 0)]) is None
    assert behind([status(50, 40)]) is None                 # too few samples to judge
    n = MIN_SAMPLES
    under = int(LATE_TARGET * 2 * n) - 1
    assert behind([status(n, under), status(n, 0)]) is None
    text = behind([status(n, under + 1, t=2.5), status(n, 0, t=2.0)])
    assert text == ("falling behind at sim t = 2.00 s: 1.0 % of samples late (target < "
                    "1 %), up to 0.25 s")
    late_u = behind([status(10, 0, delay=0.02)])            # a control a period late
    assert late_u.endswith("a control acted 0.02 s after its stamp (more than 0.01 s: "
                           "the period h)")
    allowed = dict(status(10, 0, delay=0.02), delay_bound=0.05)
    assert behind([allowed]) is None                       # within the delay bound
    # a control that acted at the next sample is one period after its stamp, not more
    assert behind([status(10, 0, delay=1.23 - 1.22)]) is None


@pytest.mark.ros
def test_a_fleet_that_cannot_keep_up_says_so_while_it_runs(tmp_path, domain_id, lyapet):
    # 10 vehicles on one process at 40 times real time: no two-core machine keeps up (for
    # 120 s of sim time: a run of 40 s was over, 2 s after its start, before a worker's
    # first status of the run, written once a wall second)
    p, rep = _fleet(lyapet, tmp_path, "--vehicles", "10", "--t-end", "120", "--processes",
                    "1", "--real-time-factor", "40", timeout=600)
    agg = rep["aggregate"]
    said = [ln for ln in p.stderr.splitlines() if ln.startswith("lyapet fleet: falling")]
    assert len(said) == 1, p.stderr                         # once, while it ran
    t_said = float(said[0].split("sim t = ")[1].split(" s")[0])
    assert t_said < 120.0                                   # before the horizon
    assert agg["kept_up"] is False and agg["fell_behind"] in said[0]
    assert agg["late_fraction"] >= 0.01
    assert "kept up with real time: NO (falling behind at sim t" in p.stdout


def test_placement_puts_whole_vehicles_on_a_machine_and_splits_them_across_hosts():
    # one machine: vehicle k's three nodes in worker (k - 1) mod P
    local = placement(5, 2)
    assert local[0] == [[1, "meter"], [1, "monitor"], [1, "plant"], [3, "meter"],
                        [3, "monitor"], [3, "plant"], [5, "meter"], [5, "monitor"],
                        [5, "plant"]]
    assert sorted(map(tuple, local[0] + local[1])) == sorted(
        (k, r) for k in range(1, 6) for r in ("meter", "monitor", "plant"))
    # across hosts: plant and meter on host (k - 1) mod K, the monitor on the next one
    bed = placement(5, 3, hosts=True)
    where = {(k, r): w for w, roles in enumerate(bed) for k, r in roles}
    assert len(where) == 15
    for k in range(1, 6):
        assert where[(k, "plant")] == where[(k, "meter")] == (k - 1) % 3
        assert where[(k, "monitor")] == k % 3 != where[(k, "plant")]
    assert placement(2, 1, hosts=True) == [[[1, "meter"], [1, "monitor"], [1, "plant"],
                                             [2, "meter"], [2, "monitor"], [2, "plant"]]]
