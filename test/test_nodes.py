"""Node-level behaviour: parameters refused with their range, bad samples never used."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from conftest import spin_until
from lyapet_plant_sim.ros_io import (QOS_CONTROL_SUB_METER, QOS_STATE, TOPIC_CONTROL,
                                     TOPIC_STATE, state_msg)
from lyapet_ros.trigger_monitor_node import TriggerMonitor

CONFIG = Path(__file__).resolve().parents[1] / "config"
BIN = Path(sys.executable).parent


@pytest.fixture
def ros(domain_id):
    """An isolated rclpy Context on this test's domain, with the ACC scenario's parameters."""
    ctx = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(CONFIG / "acc_distance.yaml")],
               context=ctx, domain_id=domain_id)
    ex = SingleThreadedExecutor(context=ctx)
    nodes = []
    yield ctx, ex, nodes
    for n in nodes:
        ex.remove_node(n)
        n.destroy_node()
    ex.shutdown()
    ctx.try_shutdown()


def test_sigma_out_of_range_is_refused_at_run_time(ros):
    ctx, ex, nodes = ros
    mon = TriggerMonitor(context=ctx)
    nodes.append(mon)
    res = mon.set_parameters([Parameter("sigma", value=1.5)])[0]   # the descriptor range
    assert not res.successful
    assert "sigma" in res.reason and "1.5" in res.reason and "Max: 1.0" in res.reason
    assert mon.get_parameter("sigma").value == 0.9 and mon.config.sigma == 0.9
    res = mon.set_parameters([Parameter("sigma", value=0.0)])[0]   # inside the ROS range
    assert not res.successful and "0 < sigma < 1" in res.reason
    assert mon.set_parameters([Parameter("sigma", value=0.5)])[0].successful
    assert mon.config.sigma == 0.5
    res = mon.set_parameters([Parameter("design", value="relay")])[0]
    assert not res.successful                       # read-only at run time
    assert mon.design.name == "acc_backstepping"


def test_bad_state_samples_never_produce_a_control(ros):
    ctx, ex, nodes = ros
    mon = TriggerMonitor(context=ctx)
    probe = rclpy.create_node("probe", context=ctx)
    nodes += [mon, probe]
    got = []
    probe.create_subscription(JointState, TOPIC_CONTROL, got.append, QOS_CONTROL_SUB_METER)
    pub = probe.create_publisher(JointState, TOPIC_STATE, QOS_STATE)
    ex.add_node(mon)
    ex.add_node(probe)
    spin_until(ex, lambda: pub.get_subscription_count() >= 1, what="monitor subscription")
    names = ("d", "v", "a")
    bad = [state_msg(names, 0, np.array([40.0, math.nan, 0.0])),
           state_msg(names, 0, np.array([40.0, math.inf, 0.0])),
           state_msg(("d", "v"), 0, np.array([40.0, 20.0])),
           state_msg(("d", "v", "jerk"), 0, np.array([40.0, 20.0, 0.0]))]
    for m in bad:
        pub.publish(m)
    spin_until(ex, lambda: sum(mon.rejected.values()) == 4, what="4 rejections")
    assert mon.rejected == {"non_finite": 2, "wrong_names": 2}
    assert mon.published == 0 and got == []
    pub.publish(state_msg(names, 0, np.array([40.0, 20.0, 0.0])))
    spin_until(ex, lambda: len(got) == 1, what="the first control")
    u = mon.design.U(mon.design.to_design(np.array([40.0, 20.0, 0.0])))
    assert list(got[0].effort) == pytest.approx(u.tolist(), abs=1e-12)
    pub.publish(state_msg(names, 0, np.array([40.0, 20.0, 0.0])))     # duplicate stamp
    spin_until(ex, lambda: mon.rejected.get("stale") == 1, what="stale rejection")
    assert mon.published == 1


@pytest.mark.parametrize("script, args, needle", [
    ("trigger_monitor", ["-p", "sigma:=1.5"], "'sigma' = 1.5: allowed 0 < sigma < 1"),
    ("trigger_monitor", ["-p", "design:=anta_tabuada"], "'design' = 'anta_tabuada'"),
    ("trigger_monitor", ["-p", "design_params.k:=0.5"], "'design_params.k'"),
    ("plant_sim", ["-p", "plant_sim:x0:=[1.0, 2.0]"], "'x0' = [1.0, 2.0]: allowed 3 finite"),
    ("plant_sim", ["-p", "sample_period:=-0.01"], "'sample_period'"),
    ("plant_sim", ["-p", "model:=boat"], "'model' = 'boat'"),
    ("traffic_meter", ["-p", "sigma:=2.0"], "'sigma'"),
    ("trigger_monitor", ["-p", "strategy:=petc", "-p", "sigma_tilde:=0.5"],
     "'sigma_tilde' = 0.5: allowed sigma = 0.9 < sigma_tilde < 1"),
    ("trigger_monitor", ["-p", "strategy:=petc", "-p", "K:=1.0"], "'K' = 1.0"),
    ("trigger_monitor", ["-p", "strategy:=warp"], "'strategy' = 'warp'"),
    ("plant_sim", ["-p", "t_end:=0.0"], "'t_end' = 0.0"),
    ("trigger_monitor", ["-p", "period:=-1.0"], "'period' = -1.0"),
])
def test_console_scripts_exit_2_naming_the_parameter(domain_id, script, args, needle):
    proc = subprocess.run([str(BIN / script), "--ros-args", "--params-file",
                           str(CONFIG / "acc_distance.yaml"), *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr
