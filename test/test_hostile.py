"""A hostile but realistic user (issue 13): every bad input gets one line, every node
survives, every report tells the truth about what it saw. One test (or more) per defect."""
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from lyapet_plant_sim.core.sampling import to_ns
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire.codec import state_msg
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import certificate_verdict
from lyapet_ros.tools.runner import RunOptions, run_dds

from conftest import BIN, CONFIG

NAMES = ("d", "v", "a")


# -- 1, 2: no message crashes a node or reaches the integrator as nonsense -------------------
@pytest.mark.ros
def test_huge_and_infinite_states_are_refused_and_no_control_leaves_the_limits(ros):
    r = ros(params=["wait_for_subscribers:=1"])
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))          # lockstep, u within +-10 by default
    pub, got = r.monitor_probe()
    r.spin_until(lambda: mon.published >= 1 and plant.k >= 5, what="the loop")
    t = plant.t_of(plant.k) + 0.001
    for i, p in enumerate(([1e200, 20.0, 0.0], [1e308, 20.0, 0.0], [1e150, 20.0, 0.0])):
        pub.publish(state_msg(NAMES, to_ns(t + 1e-6 * i), np.array(p)))
    r.spin_until(lambda: mon.rejected.get("out_of_domain", 0) >= 2 and mon.published >= 2,
                 what="the refusals")
    assert mon.rejected["out_of_domain"] == 2               # V = inf for the first two
    assert all(np.isfinite(m.effort).all() for m in got)    # never a non-finite control
    r.spin_until(lambda: len(plant.plant.saturated) >= 1,
                 what="the plant saturating u ~ 1e150")
    assert abs(plant.u[0]) <= 10.0 and "out_of_limits" not in plant.gate.rejected
    assert mon.callback_errors == {} and plant.callback_errors == {}


@pytest.mark.ros
def test_a_state_at_the_start_far_out_of_domain_neither_crashes_nor_stalls(ros):
    # x0 = (40, 20, 1e200): V = inf at every sample; the monitor refuses each (no control),
    # acknowledges it, the plant runs to the end, and the meter still writes its books
    r = ros(params=["t_end:=1.0", "x0:=[40.0, 20.0, 1e200]", "settle_timeout:=1.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.finished, timeout=60, what="the end")
    assert mon.rejected["out_of_domain"] == 101 and mon.published == 0
    res = meter.result()
    assert res.dds.sessions[0]["out_of_domain"] == 101 and not res.bound_ok
    assert mon.callback_errors == {} and meter.callback_errors == {}


@pytest.mark.ros
@pytest.mark.callback_errors
def test_an_unexpected_exception_in_a_callback_is_counted_not_fatal(ros):
    r = ros()
    mon = r.add(TriggerMonitor(context=r.ctx))
    pub, got = r.monitor_probe()

    def broken(*_):
        raise RuntimeError("a bug")
    mon._process = broken                           # a bug in the node's own code
    pub.publish(state_msg(NAMES, 0, np.array([40.0, 20.0, 0.0])))
    r.spin_until(lambda: mon.callback_errors, what="the counted error")
    assert mon.callback_errors == {"state callback": 1} and got == []
    assert mon.context.ok()


# -- 3: honest books ------------------------------------------------------------------------
@pytest.mark.ros
def test_a_meter_that_joins_late_reports_the_samples_it_missed(ros):
    r = ros(params=["t_end:=4.0", "settle_timeout:=1.0", "wait_for_subscribers:=1"])
    r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 150, what="the loop before the meter")
    meter = r.add(TrafficMeter(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.finished, timeout=60, what="the end")
    res = meter.result()
    assert res.status == "incomplete"
    (a, b), *_ = res.dds.missing.state_ranges
    assert a == 0.0 and 1.0 <= b < 4.0                  # the samples before it joined
    assert res.dds.missing.states == 401 - res.dds.messages.state


@pytest.mark.ros
def test_a_paused_meter_process_loses_nothing_in_lockstep(ros, tmp_path, wait_for_samples):
    report = tmp_path / "meter.json"
    cfg = str(CONFIG / "acc_distance.yaml")
    common = ["--ros-args", "--params-file", cfg, "-p", "t_end:=100.0"]
    meter = subprocess.Popen([str(BIN / "traffic_meter"), *common, "-p", f"report:={report}",
                              "-p", "exit_when_complete:=true"], stderr=subprocess.DEVNULL)
    mon = subprocess.Popen([str(BIN / "trigger_monitor"), *common], stderr=subprocess.DEVNULL)
    # two readers of the state: the monitor and the meter (the probe reads /clock)
    plant = subprocess.Popen([str(BIN / "plant_sim"), *common, "-p", "wait_for_subscribers:=2"],
                             stderr=subprocess.DEVNULL)
    try:
        wait_for_samples(ros)
        meter.send_signal(signal.SIGSTOP)            # kill -STOP of the meter ...
        time.sleep(5.0)                              # ... for 5 s (the fault, not a sync)
        meter.send_signal(signal.SIGCONT)
        assert meter.wait(timeout=120) == 0 and plant.wait(timeout=60) == 0
    finally:
        for p in (meter, mon, plant):
            if p.poll() is None:
                p.kill()
                p.wait()
    rep = json.loads(report.read_text())
    assert rep["status"] == "complete", rep["dds"]["missing"]
    assert rep["dds"]["messages"]["state"] == 10001
    assert rep["dds"]["missing"]["states"] == 0


# -- 4: tracebacks instead of one line --------------------------------------------------------
@pytest.mark.slow
def test_a_params_file_that_is_not_text_is_one_line(tmp_path, lyapet, one_line_exit_2):
    g = tmp_path / "g.yaml"
    g.write_bytes(bytes(range(256)) * 8)
    one_line_exit_2(lyapet("simulate", str(g)), f"{g}: not a params file")
    p = subprocess.run([str(BIN / "plant_sim"), "--ros-args", "--params-file", str(g)],
                       capture_output=True, text=True, timeout=60)
    one_line_exit_2(p, f"{g}: not a params file")


@pytest.mark.slow
@pytest.mark.parametrize("replace, needle", [
    ((("      v0: 20.0          # platoon speed [m/s]\n      tau: 0.3          # "
       "driveline lag tau(v) [s]\n", ""), ("    model_params:\n", "    model_params: 5\n")),
     "'model_params' = 5: allowed a mapping"),
    ((("      k: 1.01\n      d0: 30.0          # desired gap [m]\n", ""),
      ("    design_params:\n", "    design_params: abc\n")), "'design_params' = 'abc'"),
    ((("x0: [40.0, 20.0, 0.0]", "x0: [40.0, 20.0, 1.0e308]"),), "'x0' = [40.0, 20.0, 1e+308]"),
    ((("x0: [40.0, 20.0, 0.0]", "x0: [40, 20.0, 0.0]"),), "a sequence must have elements of one "
     "type"),
])
def test_bad_scenario_values_are_one_line_for_simulate_and_run(
        tmp_path, replace, needle, lyapet, one_line_exit_2, scenario_file):
    f = scenario_file(tmp_path, replace)
    one_line_exit_2(lyapet("simulate", str(f)), needle)
    one_line_exit_2(lyapet("run", str(f)), needle)


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["simulate", "acc_distance", "--t-end", "1e9"], "'--t-end' = 1000000000.0: allowed "
     "t_end / max_step <= 2000000"),
    (["simulate", "acc_distance", "--json", "/tmp"], "'--json' = '/tmp': allowed a file path"),
    (["simulate", "acc_distance", "--plot", "x.badext"], "'--plot' = 'x.badext': allowed a "
     "file ending in .png"),
    (["run", "acc_distance", "--record", "/proc/x.mcap"], "'--record' = '/proc/x.mcap'"),
    (["topic", "echo", "bad name!!"], "'bad name!!' is not a topic name"),
    (["run", "acc_distance", "--rt-priority", "100"], "'--rt-priority' = 100"),
])
def test_bad_command_lines_are_one_line(args, needle, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet(*args), needle)


@pytest.mark.slow
def test_plot_of_a_report_that_is_not_one_is_one_line(tmp_path, lyapet, one_line_exit_2):
    b = tmp_path / "b.json"
    b.write_bytes(b"\xff\xfe\x00binary")
    one_line_exit_2(lyapet("plot", str(b)), "not a JSON report")
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"trajectory": 3, "event_times": "x"}))
    one_line_exit_2(lyapet("plot", str(m)), "not a lyapet run report")


def _sigint_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # as `cmd &` in a script starts it


@pytest.mark.ros
@pytest.mark.parametrize("started", [None, _sigint_ignored], ids=["foreground", "with-&"])
def test_ctrl_c_on_lyapet_run_is_one_line_and_130(ros, started, wait_for_samples):
    p = subprocess.Popen([str(BIN / "lyapet"), "run", "acc_distance", "--t-end", "3000"],
                         stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                         preexec_fn=started)
    wait_for_samples(ros)
    p.send_signal(signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and "lyapet: interrupted" in err and "Traceback" not in err, err


# -- 5: one parser, one meaning ------------------------------------------------------------------
@pytest.mark.ros
def test_the_cli_reads_a_params_file_as_rcl_does(
        tmp_path, domain_id, lyapet, one_line_exit_2, scenario_file):
    f = scenario_file(tmp_path, [("sample_period: 0.01", "sample_period: 1e-2")])
    assert load_scenario(str(f)).run.sample_period == 0.01
    p = subprocess.run([str(BIN / "plant_sim"), "--ros-args", "--params-file", str(f),
                        "-p", "t_end:=-1.0"], capture_output=True, text=True, timeout=60)
    one_line_exit_2(p, "'t_end' = -1.0")           # it got past sample_period: 1e-2
    ints = scenario_file(tmp_path, [("x0: [40.0, 20.0, 0.0]", "x0: [40, 20, 0]")])
    needle = "(doubles: write 40.0, not 40)"
    one_line_exit_2(lyapet("simulate", str(ints)), needle)
    p = subprocess.run([str(BIN / "plant_sim"), "--ros-args", "--params-file", str(ints)],
                       capture_output=True, text=True, timeout=60)
    one_line_exit_2(p, needle)


# -- 6: -p of another type, unknown keys -----------------------------------------------------------
@pytest.mark.ros
def test_a_p_override_of_another_type_is_refused(domain_id, one_line_exit_2):
    p = subprocess.run([str(BIN / "trigger_monitor"), "--ros-args", "--params-file",
                        str(CONFIG / "acc_distance.yaml"), "-p", "sigma:=abc"],
                       capture_output=True, text=True, timeout=60)
    one_line_exit_2(p, "'sigma' = 'abc': allowed a number")


@pytest.mark.ros
def test_unknown_keys_are_warned_with_the_closest_name(tmp_path, ros, lyapet, scenario_file):
    f = scenario_file(tmp_path, [("    sigma: 0.9\n", "    sigmaa: 0.9\n    t_ned: 5.0\n")])
    p = lyapet("simulate", str(f))
    assert p.returncode == 0, p.stderr
    assert "unknown parameter 'sigmaa' in section '/**' (did you mean 'sigma'?)" in p.stderr
    assert "unknown parameter 't_ned' in section '/**' (did you mean 't_end'?)" in p.stderr
    r = ros(params=["sigmaa:=0.5"])
    from lyapet_ros.nodes.monitor_params import warn_unknown
    mon = r.add(TriggerMonitor(context=r.ctx))
    assert warn_unknown(mon) == ["sigmaa"]


# -- 7: a plant restart is a new session ----------------------------------------------------------
@pytest.mark.ros
def test_a_plant_restart_starts_a_new_session_in_the_report(ros):
    r = ros(config="acc_speed", params=["t_end:=4.0", "settle_timeout:=1.0",
                                        "wait_for_subscribers:=2"])
    meter = r.add(TrafficMeter(context=r.ctx))
    r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 250, what="the first plant")
    r.remove(plant)
    # a restarted plant process is seconds away from its predecessor; in one process it is
    # not, and the old writer's last samples could still be in flight: let them land first
    n = plant.samples_published
    r.spin_until(lambda: meter.books.states_received >= n, what="the first plant's samples")
    plant2 = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant2.done and meter.finished, timeout=60, what="the second run")
    res = meter.result()
    first, second = res.dds.sessions
    assert first["states"] >= 251 and second["states"] == 401 and second["missing_states"] == 0
    assert first["missing_ranges"][-1][1] == pytest.approx(4.0)    # the first ended early
    assert np.all(np.diff(res.event_times) > 0) and res.event_times[0] == 0.0
    assert res.dds.monitor_sessions[0]["sim_reset_after"] is True
    assert all(s.get("outage_after_s") is None or s["outage_after_s"] >= 0
               for s in res.dds.monitor_sessions)


# -- 8: signals ------------------------------------------------------------------------------------
@pytest.mark.ros
def test_sigterm_of_lyapet_run_processes_stops_every_node(ros, domain_id, wait_for_samples):
    t_end = f"{3000 + domain_id}.0"                  # marks this run's node processes
    p = subprocess.Popen([str(BIN / "lyapet"), "run", "acc_distance", "--t-end", t_end,
                          "--processes"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                         text=True)
    wait_for_samples(ros)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and "interrupted" in err
    ps = subprocess.run(["ps", "-eww", "-o", "args"], capture_output=True, text=True).stdout
    assert not [ln for ln in ps.splitlines() if f"t_end:={t_end}" in ln], ps


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_nodes_exit_0_on_signals_mid_run_however_started(ros, sig, wait_for_samples):
    common = ["--ros-args", "--params-file", str(CONFIG / "acc_distance.yaml"), "-p",
              "t_end:=3000.0"]
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))   # as `cmd &` in sh
    names = ("traffic_meter", "trigger_monitor", "plant_sim")
    procs = [subprocess.Popen([str(BIN / name), *common], stderr=subprocess.PIPE, text=True,
                              preexec_fn=ignore) for name in names]
    try:
        # mid-run: each node in the graph (the plant does not wait for the meter, which a
        # signal during its imports would kill as any Python process) and 200 samples on
        wait_for_samples(ros, n=200, nodes=names)
        for p in procs:
            p.send_signal(sig)
        outs = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0 and "Traceback" not in err, err[-2000:]


def _holds_sigterm(pid: int) -> bool:
    """Whether process ``pid`` catches SIGTERM (Python itself does not: the console
    script's first line does, holding SIGINT and SIGTERM while the node loads)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            caught = next(int(ln.split()[1], 16) for ln in f if ln.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught & (1 << (signal.SIGTERM - 1)))


@pytest.mark.parametrize("script", ["plant_sim", "trigger_monitor", "traffic_meter",
                                    "lossy_relay"])
def test_a_node_stopped_while_it_loads_still_says_what_is_wrong(tmp_path, script):
    """What ``ros2 launch`` does when one node exits at start: SIGINT to the others while
    they load numpy, scipy and rclpy. A node holds the signal until its start-up checks
    are done: its one line and exit 2, not a KeyboardInterrupt traceback."""
    missing = tmp_path / "nosuch.yaml"
    p = subprocess.Popen([str(BIN / script), "--ros-args", "--params-file", str(missing)],
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _holds_sigterm(p.pid) and p.poll() is None:
            assert time.monotonic() < deadline, "the console script never held SIGTERM"
            time.sleep(0.002)                         # (polling /proc, not a sync)
        assert p.poll() is None, "the node exited before it held any signal"
        p.send_signal(signal.SIGINT)                  # launch's shutdown, while loading
        err = p.communicate(timeout=60)[1]
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 2 and "Traceback" not in err, err
    assert lines == [f"{script}: error: {missing}: cannot read params file: No such file "
                     "or directory"], err


@pytest.mark.ros
def test_a_node_stopped_while_it_starts_exits_0_without_spinning(ros, domain_id):
    p = subprocess.Popen([str(BIN / "trigger_monitor"), "--ros-args", "--params-file",
                          str(CONFIG / "acc_distance.yaml")], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _holds_sigterm(p.pid) and p.poll() is None:
            assert time.monotonic() < deadline, "the console script never held SIGTERM"
            time.sleep(0.002)                         # (polling /proc, not a sync)
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=60)[1]
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0 and "Traceback" not in err, err


def test_a_node_takes_one_keyboard_interrupt_however_many_ctrl_cs_come():
    """A terminal's Ctrl-C and launch's SIGINT come milliseconds apart: the second must not
    raise again while the node winds down (it did, now and then: exit -2, a traceback
    from the node's finally, the report never written)."""
    code = ("import os, signal, sys\n"
            "from lyapet_plant_sim.node import start_signals\n"
            "start_signals.interrupt_once()\n"
            "try:\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n"
            "    signal.pause()\n"
            "except KeyboardInterrupt:\n"
            "    for _ in range(3):\n"
            "        os.kill(os.getpid(), signal.SIGINT)   # no second KeyboardInterrupt\n"
            "    sum(range(10 ** 6))                       # (bytecodes for it to land on)\n"
            "    print('wound down')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0 and p.stdout == "wound down\n", p.stderr


# -- 9: the real-time factor achieved ----------------------------------------------------------
@pytest.mark.ros
def test_a_real_time_factor_out_of_reach_is_warned_and_reported(ros):
    r = ros(params=["clock_mode:=realtime", "real_time_factor:=1000.0", "t_end:=5.0",
                    "sample_period:=0.001", "settle_timeout:=1.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.finished, timeout=120, what="the run")
    # 1 us of wall time per sample (publish, sign, integrate) is out of reach, so the plant
    # falls behind; what is asserted is that it says so, and that plant and meter agree
    pacing = plant.stats().pacing
    achieved = pacing["achieved_real_time_factor"]
    assert plant.pace.warned == (achieved < 950) and plant.pace.warned
    assert pacing["late_samples"] > 0
    assert meter.result().dds.achieved_real_time_factor < 950


# -- 10: a run-time sigma change is in the report ------------------------------------------------
@pytest.mark.ros
def test_a_sigma_change_is_recorded_and_the_certificate_is_piecewise(ros):
    r = ros(params=["t_end:=30.0"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.k >= 1000, what="10 s of the run")
    assert mon.set_parameters([Parameter("sigma", value=0.5)])[0].successful
    t_c = mon.sigma_changes[-1][0]
    assert mon.loop.t_start == t_c                    # the certificate rebased at t_c
    assert mon.loop.bound.starts[-1] == t_c and mon.loop.bound.sigmas[-1] == 0.5
    r.spin_until(lambda: plant.done and meter.finished, timeout=60, what="the end")
    res = meter.result()
    assert res.dds.sigma_changes == [[t_c, 0.5]]
    # the summary says it next to the verdict, with when
    assert certificate_verdict(res).startswith("certificate held")
    assert f"sigma changed at run time: 0.5 from t = {t_c:.6g} s (from 0.9" in \
        certificate_verdict(res)
    later = [e for e in res.dds.event_records if float(e["t_n"]) > t_c]
    assert later and {e["sigma"] for e in later} == {"0.5"}
    assert res.bound_ok and mon.certificate_violations == []


# -- 11: bounded memory ----------------------------------------------------------------------------
@pytest.mark.ros
def test_the_meter_keeps_a_bounded_trajectory_but_checks_every_state(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=40.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id,
                                   overrides={"trajectory_points": 500}))
    assert rep.status == "complete" and rep.n_checked == 4001
    assert len(rep.t) <= 501 and rep.t[-1] == pytest.approx(40.0)
    ref = scen.reference()
    assert rep.max_ratio == pytest.approx(ref.max_ratio, rel=1e-12)
    assert rep.n_events == ref.n_events


# -- 12: the plot path printed is the path written ---------------------------------------------
@pytest.mark.slow
def test_plot_without_a_suffix_prints_the_file_it_wrote(tmp_path, lyapet):
    p = lyapet("simulate", "relay", "--plot", str(tmp_path / "x"))
    assert p.returncode == 0, p.stderr
    # the path as given (issue 17: never another one), a PNG
    assert f"plot: {tmp_path / 'x'}" in p.stdout.splitlines()
    assert (tmp_path / "x").read_bytes()[:4] == b"\x89PNG" and not (tmp_path / "x.png").exists()
