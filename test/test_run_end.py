"""The nodes started by hand end with the run: the traffic meter prints the summary
``lyapet run`` prints and writes its report, the monitor and the meter exit 0 once the
plant has finished, and ``exit_when_complete: false`` keeps them for a next run."""
import json
import signal
import subprocess

import pytest

from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire import topics
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.run_end import RunEnd
from lyapet_ros.meter.summary_text import status_line, traffic_lines
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor

from conftest import BIN, CONFIG

S = 1_000_000_000


def test_the_monitors_end_waits_for_the_final_sample_the_plant_and_the_other_readers():
    end = RunEnd(final_ns=3 * S, linger_s=10.0)
    plant, others = [1], [1]
    over = (lambda last, now: end.over(last, now, lambda: plant[0], lambda: others[0]))
    assert not over(None, 0) and not over(2 * S, 0)          # the final sample is to come
    assert not over(3 * S, 1 * S)                             # answered; the plant is there
    plant[0] = 0
    assert not over(3 * S, 2 * S)                             # the plant left; the meter not
    assert not over(3 * S, 11 * S)                            # ... 9 s later
    assert over(3 * S, 12 * S)                                # 10 s after the plant left
    others[0] = 0
    assert over(3 * S, 2 * S + 1)                             # the meter left: at once
    assert not over(0, 13 * S)                                # a sim reset: a next run
    plant[0], others[0] = 1, 1
    assert not over(3 * S, 20 * S)                            # its plant is there again


@pytest.mark.ros
def test_the_monitor_ends_once_the_plant_and_the_meter_have_left(ros, key):
    r = ros("relay", params=[f"auth_key_file:={key[0]}", "wait_for_subscribers:=2"])
    meter = r.add(TrafficMeter(context=r.ctx))
    mon = r.add(TriggerMonitor(context=r.ctx))
    plant = r.add(PlantSim(context=r.ctx))
    r.spin_until(lambda: plant.done and meter.finished, what="the run")
    assert not mon.run_over()                                # the plant is still there
    r.remove(plant)
    state = mon.resolve_topic_name(topics.STATE.name)
    r.spin_until(lambda: mon.count_publishers(state) == 0, what="the plant gone")
    assert not mon.run_over()                                # the meter still reads
    r.remove(meter)
    r.spin_until(mon.run_over, what="the monitor's end")


def _node(name, cfg, key, *params, **kw):
    return subprocess.Popen([str(BIN / name), "--ros-args", "--params-file", str(cfg),
                             "-p", f"auth_key_file:={key}", *params],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.communicate()


@pytest.mark.ros
def test_nodes_started_by_hand_exit_0_when_the_run_ends_and_the_meter_says_how_it_went(
        domain_id, tmp_path, key):
    """The README's three commands, signed with a key from keygen: when the plant has
    finished, the meter prints the traffic summary of ``lyapet run`` and writes its report,
    and the monitor and the meter exit 0 on their own."""
    cfg, report = CONFIG / "relay.yaml", tmp_path / "meter.json"
    meter = _node("traffic_meter", cfg, key[0], "-p", f"report:={report}")
    mon = _node("trigger_monitor", cfg, key[0])
    plant = _node("plant_sim", cfg, key[0], "-p", "wait_for_subscribers:=2")
    try:
        outs = {name: p.communicate(timeout=120) for name, p in
                (("plant_sim", plant), ("traffic_meter", meter), ("trigger_monitor", mon))}
    finally:
        _stop((meter, mon, plant))
    for name, p in (("plant_sim", plant), ("traffic_meter", meter), ("trigger_monitor", mon)):
        assert p.returncode == 0 and "Traceback" not in outs[name][1], (name, outs[name])
    res = RunResult.from_json(json.loads(report.read_text()))
    assert res.status == "complete" and res.dds.authenticated and res.n_events == 2
    out = outs["traffic_meter"][0].splitlines()
    assert out[0].startswith("scenario relay: 3 s of sim time over DDS (traffic_meter, "
                             "lockstep) in ")
    assert out[3].split() == ["DDS", "(lockstep)", "2", "1.5", "1.5", "1.5", "1.5", "yes",
                              "(1.000000)", "yes", "(1.000000)"]
    assert out[4:] == [*traffic_lines(res), status_line(res), f"report: {report}"]
    assert out[-2] == ("status complete; certificate held (worst V/bound 1.000000 from t0, "
                       "1.000000 on every interval)")


@pytest.mark.ros
def test_exit_when_complete_false_keeps_the_monitor_for_a_next_run(domain_id, key):
    cfg = CONFIG / "relay.yaml"
    mon = _node("trigger_monitor", cfg, key[0], "-p", "exit_when_complete:=false")
    try:
        for run in (1, 2):                         # two plants, one after the other
            plant = _node("plant_sim", cfg, key[0])
            out, err = plant.communicate(timeout=120)
            assert plant.returncode == 0, (run, err)     # every sample answered
            assert mon.poll() is None, run
        mon.send_signal(signal.SIGINT)
        _, err = mon.communicate(timeout=60)
    finally:
        _stop((mon,))
    assert mon.returncode == 0 and "Traceback" not in err, err


@pytest.mark.ros
def test_exit_when_complete_false_keeps_the_meter_and_the_monitor_leaves_within_10_s(
        domain_id, tmp_path, key):
    cfg, report = CONFIG / "relay.yaml", tmp_path / "meter.json"
    meter = _node("traffic_meter", cfg, key[0], "-p", f"report:={report}",
                  "-p", "exit_when_complete:=false")
    mon = _node("trigger_monitor", cfg, key[0])
    plant = _node("plant_sim", cfg, key[0], "-p", "wait_for_subscribers:=2")
    try:
        assert plant.wait(timeout=120) == 0
        # the monitor stays while the meter reads the run's states, at most 10 s
        assert mon.wait(timeout=60) == 0
        assert meter.poll() is None                 # kept, its books closed, its report in
        assert json.loads(report.read_text())["status"] == "complete"
        meter.send_signal(signal.SIGINT)
        out, err = meter.communicate(timeout=60)
    finally:
        _stop((meter, mon, plant))
    assert meter.returncode == 0 and "Traceback" not in err, err
    assert "status complete; certificate held" in out and f"report: {report}" in out
