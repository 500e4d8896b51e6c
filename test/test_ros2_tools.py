"""A ROS 2 user's first and second hours with the official tools: the workspace built with
colcon the usual way, then ``ros2 run ... --help``, ``ros2 launch`` of the shipped launch
file to a complete report, a Ctrl-C of ``ros2 launch`` mid-run after which every node
exits 0; a launch that stops when a node refuses its parameters or the plant's run fails,
every parameter a launch argument, three ``ros2 run`` that end with the run, and ``ros2``
set up as the README says (``source scripts/ros2-env.bash``). The tools are the official
Jazzy wheels in ``third_party/ros2-jazzy-tools``, installed by ``scripts/setup`` into
``.venv-ros2``."""
import json
import os
import signal
import subprocess
from dataclasses import fields
from pathlib import Path

import pytest

from lyapet_plant_sim.wire.auth import write_key
from lyapet_ros.core.node_config import ROS_PARAMETERS, RelayConfig, known_parameters
from lyapet_ros.core.result import RunResult
from lyapet_ros.meter.summary_text import status_line, traffic_lines

from conftest import CONFIG, ROOT
from test_callback_failures import _config as raising_config

TOOLS = ROOT / ".venv-ros2"
pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(not (TOOLS / "bin" / "ros2").exists(),
                                 reason="scripts/setup makes .venv-ros2")]
NODES = ("traffic_meter", "trigger_monitor", "plant_sim")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A colcon workspace of the repository (ws/src/lyapet), built by .venv-ros2's colcon,
    so that the installed scripts run with that environment's Python."""
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "lyapet"
    src.mkdir(parents=True)
    for part in ("src", "config"):
        subprocess.run(["cp", "-r", str(ROOT / part), str(src / part)], check=True)
    r = subprocess.run([str(TOOLS / "bin" / "colcon"), "build", "--base-paths", "src"],
                       cwd=ws, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PATH": f"{TOOLS / 'bin'}:{os.environ['PATH']}"})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return ws


def user_env() -> dict:
    """A user's environment: nothing of ROS set up (the README's set-up does it)."""
    return {k: v for k, v in os.environ.items()
            if k not in ("AMENT_PREFIX_PATH", "RMW_IMPLEMENTATION", "ROS_DISTRO")}


def ros2(ws: Path | None, *args, **kw) -> subprocess.Popen:
    """``ros2 ARGS`` in a shell set up as the README says (``source scripts/ros2-env.bash``,
    then the workspace's ``install/setup.bash``), as a user's terminal would be."""
    setup = f"source {ROOT / 'scripts' / 'ros2-env.bash'} && "
    if ws is not None:
        setup += f"source {ws}/install/setup.bash && "
    return subprocess.Popen(["bash", "-c", setup + "exec ros2 " + " ".join(args)],
                            env=user_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, **kw)


@pytest.mark.parametrize("pkg, exe", [("lyapet_plant_sim", "plant_sim"),
                                      ("lyapet_ros", "trigger_monitor"),
                                      ("lyapet_ros", "traffic_meter"),
                                      ("lyapet_ros", "lossy_relay")])
def test_ros2_run_help_prints_the_usage_and_every_parameter(workspace, pkg, exe):
    p = ros2(workspace, "run", pkg, exe, "--help")
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0, out
    assert out.startswith(f"usage: {exe} [--help] [--ros-args") and "Traceback" not in out
    assert "auth_key_file (default ''" in out and "auth_clock_skew" in out
    if exe == "plant_sim":
        assert "stall_timeout (default 30" in out and "model_params.v0" in out


def cleanly(out: str, node: str) -> bool:
    return any(f"[{node}-" in ln and "process has finished cleanly" in ln
               for ln in out.splitlines())


# the relay: t0, t1; the pendulum: a plant and CLF from a Python module, found by the
# name its package registers in the entry-point group lyapet.systems of the install space
@pytest.mark.parametrize("config, events", [("relay", 2), ("pendulum", 17)])
def test_ros2_launch_runs_a_scenario_to_a_complete_report(workspace, tmp_path, domain_id,
                                                          config, events):
    report, key = tmp_path / "report.json", tmp_path / "run.key"
    write_key(key)
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", f"config:={config}",
             f"report:={report}", f"auth_key_file:={key}")
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out[-3000:]
    rep = json.loads(report.read_text())
    assert rep["status"] == "complete" and rep["dds"]["tally_complete"], out[-3000:]
    assert rep["dds"]["authenticated"] and rep["n_events"] == events
    for node in NODES:                # the meter ends the run, launch stops the others
        assert cleanly(out, node), out[-3000:]


def test_ctrl_c_of_ros2_launch_mid_run_every_node_exits_0(
        workspace, tmp_path, ros, wait_for_samples):
    cfg = tmp_path / "long.yaml"
    cfg.write_text((CONFIG / "acc_distance.yaml").read_text().replace(
        "t_end: 40.0", "t_end: 600.0").replace("clock_mode: lockstep", "clock_mode: realtime"))
    assert "t_end: 600.0" in cfg.read_text()
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", f"config:={cfg}",
             f"report:={tmp_path / 'r.json'}", start_new_session=True)
    try:
        wait_for_samples(ros, n=20, timeout=120)                  # the run is on
        os.killpg(p.pid, signal.SIGINT)                          # Ctrl-C in the terminal
        out, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
    assert p.returncode == 0, out[-3000:]
    for node in NODES:
        assert cleanly(out, node), out[-3000:]
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "incomplete"


# -- a user's second hour ----------------------------------------------------------------
def error_lines(out: str, node: str) -> list[str]:
    """What node ``node`` said on stderr as launch shows it, its ``error:`` lines."""
    return [ln.split("] ", 1)[1] for ln in out.splitlines()
            if ln.startswith(f"[{node}-") and f"] {node}: error:" in ln]


def nodes_left(marker: str) -> list[str]:
    """Processes whose command line has ``marker`` (a node launch left behind)."""
    ps = subprocess.run(["ps", "-eww", "-o", "args"], capture_output=True, text=True).stdout
    return [ln for ln in ps.splitlines() if marker in ln and "ps -eww" not in ln]


@pytest.mark.parametrize("arg, refused", [
    ("config:=nosuch", {n: "{share}/nosuch.yaml: cannot read params file: No such file or "
                           "directory" for n in NODES}),
    ("sigma:=1.5", {n: "invalid parameter 'sigma' = 1.5: allowed 0 < sigma < 1"
                    for n in ("traffic_meter", "trigger_monitor")}),
])
def test_ros2_launch_stops_when_a_node_refuses_its_parameters_each_saying_why(
        workspace, domain_id, arg, refused):
    """A params file that does not exist, or a bad override: every node that cannot run
    says so in one line (never the plant's misleading x0, never a traceback), launch
    stops every other node at once and exits 1 naming the code."""
    share = workspace / "install" / "lyapet_ros" / "share" / "lyapet_ros" / "config"
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", arg)
    out, _ = p.communicate(timeout=180)
    assert p.returncode == 1, out[-3000:]
    assert "Traceback" not in out and "'x0'" not in out, out[-3000:]
    assert "exited with code 2" in out, out[-3000:]
    for node in NODES:
        want = refused.get(node)
        got = error_lines(out, node)
        assert got == ([f"{node}: error: {want.format(share=share)}"] if want else []), out
        if want is None:                  # stopped by launch while it started: exit 0
            assert cleanly(out, node), out[-3000:]
    assert nodes_left(str(workspace)) == []


def test_ros2_launch_exits_1_when_the_plants_run_fails(workspace, tmp_path, domain_id):
    # the plant's dynamics raise mid-run (past t = 1 s): the plant ends the run failed
    cfg = raising_config(tmp_path)
    report = tmp_path / "report.json"
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", f"config:={cfg}",
             "clock_mode:=realtime", f"report:={report}")
    out, _ = p.communicate(timeout=180)
    assert p.returncode == 1, out[-3000:]
    assert "Caught exception in launch (see debug for traceback): plant_sim exited with " \
           "code 1" in out, out[-3000:]
    assert json.loads(report.read_text())["status"] == "failed"
    assert cleanly(out, "traffic_meter") and cleanly(out, "trigger_monitor"), out[-3000:]


def test_ros2_launch_show_args_lists_every_parameter_of_the_nodes(workspace):
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", "--show-args")
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0, out
    shown = {ln.strip()[1:-2] for ln in out.splitlines()
             if ln.startswith("    '") and ln.endswith("':")}
    relay_only = {f.name for f in fields(RelayConfig)}
    assert shown == (known_parameters() - ROS_PARAMETERS - relay_only) | {"config",
                                                                         "namespace"}
    assert "[traffic_meter, trigger_monitor] fraction of the continuous-time decay rate " \
           "kept; allowed: 0 < sigma < 1; empty: the params file's value, else 0.9" in out


def test_ros2_launch_overrides_any_parameter_from_the_command_line(workspace, tmp_path,
                                                                    domain_id):
    report, key = tmp_path / "report.json", tmp_path / "run.key"
    write_key(key)
    p = ros2(workspace, "launch", "lyapet_ros", "lyapet.launch.py", "config:=relay",
             "t_end:=2", "sigma:=0.5", "clock_mode:=realtime", "real_time_factor:=4.0",
             "'x0:=[1.2]'", f"auth_key_file:={key}", f"report:={report}")
    out, _ = p.communicate(timeout=180)
    assert p.returncode == 0, out[-3000:]
    rep = json.loads(report.read_text())
    assert rep["status"] == "complete" and rep["dds"]["authenticated"], out[-3000:]
    assert rep["t_end"] == 2.0 and rep["sigma"] == 0.5                  # the meter's
    assert rep["dds"]["clock_mode"] == "realtime" and rep["x0"] == [1.2]
    assert rep["dds"]["messages"]["state"] == 201                        # the plant's
    assert float(rep["dds"]["event_records"][0]["sigma"]) == 0.5        # the monitor's


def test_three_ros2_run_as_the_readme_shows_end_with_the_run(workspace, tmp_path,
                                                              domain_id):
    """The README's three ``ros2 run``: when the plant has finished, the meter prints the
    summary ``lyapet run`` prints and writes its report, and all three exit 0."""
    report, key = tmp_path / "meter.json", tmp_path / "run.key"
    write_key(key)
    cfg = workspace / "install" / "lyapet_ros" / "share" / "lyapet_ros" / "config" / "relay.yaml"
    common = f"--ros-args --params-file {cfg} -p auth_key_file:={key}"
    procs = {"trigger_monitor": ros2(workspace, "run lyapet_ros trigger_monitor", common),
             "traffic_meter": ros2(workspace, "run lyapet_ros traffic_meter", common,
                                   f"-p report:={report}"),
             "plant_sim": ros2(workspace, "run lyapet_plant_sim plant_sim", common,
                               "-p wait_for_subscribers:=2")}
    try:
        outs = {name: p.communicate(timeout=180)[0] for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    for name, p in procs.items():
        assert p.returncode == 0 and "Traceback" not in outs[name], (name, outs[name])
    res = RunResult.from_json(json.loads(report.read_text()))
    assert res.status == "complete" and res.dds.authenticated
    out = outs["traffic_meter"]
    assert "scenario relay: 3 s of sim time over DDS (traffic_meter, lockstep) in " in out
    for line in [*traffic_lines(res), status_line(res), f"report: {report}"]:
        assert line in out.splitlines(), out


@pytest.mark.parametrize("args, says", [
    ("interface show sensor_msgs/msg/JointState", "std_msgs/Header header"),
    ("pkg prefix sensor_msgs", str(TOOLS)),
    ("interface package diagnostic_msgs", "diagnostic_msgs/msg/DiagnosticArray"),
])
def test_the_readmes_set_up_makes_the_official_ros2_work_as_on_a_ros_install(args, says):
    plain = subprocess.run([str(TOOLS / "bin" / "ros2"), *args.split()], env=user_env(),
                           capture_output=True, text=True, timeout=120)
    assert plain.returncode != 0                    # the wheels alone: no ament prefix
    p = ros2(None, args)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0 and says in out, out
