"""A ROS 2 user's first hour with the official tools (issue 17, items 10-12): the workspace
built with colcon the usual way, then ``ros2 run ... --help``, ``ros2 launch`` of the
shipped launch file to a complete report, and a Ctrl-C of ``ros2 launch`` mid-run after
which every node exits 0. The tools are the official Jazzy wheels in
``third_party/ros2-jazzy-tools``, installed by ``scripts/setup`` into ``.venv-ros2``."""
import json
import os
import signal
import subprocess
from pathlib import Path

import pytest

from lyapet_plant_sim.wire.auth import write_key

from conftest import CONFIG, ROOT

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


def ros2(ws: Path, *args, **kw) -> subprocess.Popen:
    """``ros2 ARGS`` in a shell that sourced the workspace, as a user's terminal would."""
    env = {**os.environ, "PATH": f"{TOOLS / 'bin'}:{os.environ['PATH']}",
           "AMENT_PREFIX_PATH": str(TOOLS), "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    cmd = f"source {ws}/install/setup.bash && exec ros2 " + " ".join(args)
    return subprocess.Popen(["bash", "-c", cmd], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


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
@pytest.mark.parametrize("config, events", [("relay", 2), ("pendulum", 16)])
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
