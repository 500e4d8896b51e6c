"""Every resource bounded, every failure named (issue 17, items 5, 7, 8, 9 and 13): a dead
node process, a loop that stops being answered, a realtime start without u0, hostile
params files, offline runs that cannot cover their horizon, and one-line refusals."""
import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import certificate_verdict, format_comparison, rate_text
from lyapet_ros.tools.runner import RunOptions, run_dds

from conftest import BIN


def children(pid: int) -> list[tuple[int, str]]:
    """(pid, whole command line) of the processes ``pid`` started (from /proc: ``ps``
    cuts command lines to the terminal's width, 80 columns without one)."""
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]
                                        ) == pid:
                out.append((int(d.name), (d / "cmdline").read_bytes().replace(
                    b"\0", b" ").decode(errors="replace")))
        except (OSError, IndexError, ValueError):
            continue                              # gone meanwhile
    return out


# -- 5: a dead child, a stalled handshake, no u0 ------------------------------------------
@pytest.mark.ros
def test_a_killed_monitor_process_ends_the_run_failed_naming_it(
        tmp_path, ros, domain_id, wait_for_samples):
    out = tmp_path / "r.json"
    p = subprocess.Popen([str(BIN / "lyapet"), "run", "acc_distance", "--processes",
                          "--t-end", "300", "--json", str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        wait_for_samples(ros, n=50, timeout=120)                  # the loop is running
        monitor, = [c for c, args in children(p.pid) if "bin/trigger_monitor " in args]
        subprocess.run(["kill", "-KILL", str(monitor)], check=True)
        stdout, stderr = p.communicate(timeout=120)              # not the 900 s of before
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 1, stderr
    rep = json.loads(out.read_text())                            # what the meter had
    assert rep["status"] == "failed"
    assert rep["dds"]["failure"] == "trigger_monitor was killed by SIGKILL"
    # what the meter had: consistent books (the meter does not always book the states the
    # probe saw before the kill: in about 2 of 8 --processes runs it booked none, an open
    # bug noted in issue 19's closing note, found by CI)
    m, plant = rep["dds"]["messages"], rep["dds"]["nodes"]["plant_sim"]
    assert 0 <= m["state"] <= m["state_received"] < 30001 and m["rejected"] == 0
    assert m["state_received"] - m["state"] <= plant["resends"]    # sample 0 sent again
    assert "status failed (trigger_monitor was killed by SIGKILL)" in stdout


@pytest.mark.ros
def test_a_lockstep_handshake_that_stops_being_answered_ends_the_run(ros):
    r = ros(params=["t_end:=20.0", "stall_timeout:=1.0", "resend_after:=0.3"])
    meter, mon, plant = (r.add(TrafficMeter(context=r.ctx)), r.add(TriggerMonitor(
        context=r.ctx)), r.add(PlantSim(context=r.ctx)))
    r.spin_until(lambda: plant.k >= 100, what="the loop under way")
    r.remove(mon)                                        # stops answering, for good
    r.spin_until(lambda: plant.done and meter.finished, what="the run ended")
    assert plant.failed.startswith("the controller stopped answering: no acknowledgement "
                                   f"of sample {plant.k} for ")
    assert plant.k < plant.k_final and plant.resends >= 1
    rep = meter.result()
    assert rep.status == "failed" and rep.dds.failure == f"plant_sim: {plant.failed}"


@pytest.mark.ros
def test_a_realtime_plant_never_starts_its_clock_without_u0(ros):
    r = ros(params=["clock_mode:=realtime", "wait_for_subscribers:=0", "stall_timeout:=1.5",
                    "resend_after:=0.4"])
    plant = r.add(PlantSim(context=r.ctx))               # no controller on the domain
    r.spin_until(lambda: plant.done, what="the plant giving up")
    assert plant.failed.startswith("no control for sample 0 within stall_timeout = 1.5 s")
    assert plant.k == 0 and plant.pace.late == 0 and plant.resends >= 2   # sample 0 only
    assert plant.samples_published == 1


@pytest.mark.ros
def test_the_summary_names_a_broken_certificate_next_to_the_status(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, relay={"delay": 0.05}))
    assert rep.status == "complete" and not rep.bound_ok      # late controls break it
    verdict = certificate_verdict(rep)
    bad = np.flatnonzero(rep.ratio > 1.0)[0]
    # the rate on every interval includes the start t0: it is broken at least as much
    assert not rep.rate_ok and rep.rate.max_ratio >= rep.max_ratio * (1 - 1e-9)
    assert verdict == (f"CERTIFICATE BROKEN (V/bound {rep.max_ratio:.6f} at t = "
                       f"{rep.t[bad]:.6g} s; on every interval {rate_text(rep)})")
    assert format_comparison(rep, scen.reference(), None).splitlines()[-1] == (
        f"status complete; {verdict}")
    # without the delay, up to 15 s (the paper's plain sampled check first misses a
    # crossing of the margin at 15.94 s: docs/rate.md)
    held = run_dds(scen.with_overrides(t_end=15.0), RunOptions(domain_id=domain_id))
    assert held.rate_ok and certificate_verdict(held) == (
        f"certificate held (worst V/bound {held.max_ratio:.6f} from t0, "
        f"{held.rate.max_ratio:.6f} on every interval)")


# -- 7: params files no node needs -----------------------------------------------------
def laughs(levels=9) -> str:
    text = "/**:\n  ros__parameters:\n    l0: &a0 [x, x, x, x, x, x, x, x, x]\n"
    for i in range(1, levels):
        text += f"    l{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n"
    return text


@pytest.mark.slow
@pytest.mark.parametrize("name, text, needle", [
    ("laughs.yaml", laughs(), "laughs.yaml:4: aliases (*a0) are not allowed in params files"),
    ("brackets.yaml", "/**:\n  ros__parameters:\n    a: " + "[" * 5000 + "]" * 5000 + "\n",
     "brackets.yaml:3: nesting deeper than 32 levels"),
    ("mappings.yaml", "/**:\n  ros__parameters:\n    a: " + "{k: " * 2000 + "1" + "}" * 2000
     + "\n", "mappings.yaml:3: nesting deeper than 32 levels"),
    ("big.yaml", "/**:\n  ros__parameters:\n    scenario: '" + "x" * (2 << 20) + "'\n",
     "big.yaml: a params file of at most 1048576 bytes (this one has 2097193)"),
])
def test_hostile_params_files_are_one_line_at_once(tmp_path, name, text, needle):
    f = tmp_path / name
    f.write_text(text)
    for cmd in ([str(BIN / "lyapet"), "simulate", str(f)],
                [str(BIN / "plant_sim"), "--ros-args", "--params-file", str(f)]):
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and needle in lines[0], p.stderr[-500:]


# -- 8: offline budgets and signals --------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("strategy, status", [("self", "max_events"),
                                              ("periodic", "max_events"),
                                              ("continuous", "max_evaluations")])
def test_offline_runs_that_cannot_cover_their_horizon_end_with_a_status(strategy, status, lyapet):
    p = lyapet("simulate", "relay", "--strategy", strategy, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"status {status}" in p.stdout


@pytest.mark.slow
def test_a_petc_period_the_budget_cannot_cover_is_refused_with_the_theorys_period(
        lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("simulate", "relay", "--strategy", "petc", timeout=120),
                    "invalid parameter '--period'")


@pytest.mark.slow
def test_a_zeno_run_ends_at_its_event_budget():
    scen = load_scenario("rotation_zeno").with_overrides(t_end=5.0)
    res = scen.simulate(scen.sim_config(max_events=1000))
    assert res.status == "max_events" and res.n_events == 1000 and res.t[-1] < 5.0


@pytest.mark.slow
def test_lyapet_compare_and_its_workers_stop_on_sigterm():
    p = subprocess.Popen([str(BIN / "lyapet"), "compare", "relay"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(children(p.pid)) < 2:                    # the workers are at it
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.05)
    workers = [c for c, _ in children(p.pid)]
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err.strip().splitlines()[-1] == "lyapet: interrupted"
    deadline = time.monotonic() + 30
    while any(subprocess.run(["kill", "-0", str(w)], capture_output=True).returncode == 0
              for w in workers):
        assert time.monotonic() < deadline, "a compare worker lives on"
        time.sleep(0.05)


# -- 9: one line, exit 2 -------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["run", "acc_distance", "--auth-key-file", ""], "'--auth-key-file' = '': allowed a key"),
    (["compare", "acc_distance", "--t-end", "0.001"],
     "'--t-end' = 0.001: allowed at least the sample period h = 0.01 s"),
    (["fleet", "acc_distance", "--seed", "-1"], "'--seed' = -1: allowed S >= 0"),
    (["fleet", "acc_distance", "--t-end", "0.001"], "'--t-end' = 0.001: allowed at least"),
    (["fleet", "acc_distance", "--timeout", "0"], "'--timeout' = 0.0: allowed S > 0"),
    (["run", "acc_distance", "--timeout", "0"], "'--timeout' = 0.0: allowed S > 0"),
    (["run", "acc_distance", "--timeout", "-5"], "'--timeout' = -5.0: allowed S > 0"),
    (["net", "acc_distance", "--timeout", "0"], "'--timeout' = 0.0: allowed S > 0"),
    (["run", "acc_distance", "--t-end", "1", "--json", "/dev/full"],
     "'--json' = '/dev/full': allowed a writable file (No space left on device)"),
    (["simulate", "acc_distance", "--plot", "/dev/full"],
     "'--plot' = '/dev/full': allowed a writable file (No space left on device)"),
    (["net", "acc_distance", "--loss", "-1"], "'--loss' = -1.0: allowed 0 <= P < 1"),
])
def test_bad_options_are_one_line(args, needle, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet(*args), needle)


@pytest.mark.slow
def test_plot_writes_the_path_given_or_refuses_it(tmp_path, lyapet, one_line_exit_2):
    report = tmp_path / "r.json"
    assert lyapet("simulate", "relay", "--json", str(report)).returncode == 0
    one_line_exit_2(lyapet("plot", str(report), "--out", "/dev/full"),
                    "'--out' = '/dev/full': allowed a writable file")
    assert not (tmp_path / "dev").exists()
    out = tmp_path / "plot_without_suffix"
    p = lyapet("plot", str(report), "--out", str(out))
    assert p.returncode == 0 and p.stdout.strip() == f"plot: {out}"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not out.with_suffix(".png").exists()
