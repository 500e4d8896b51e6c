"""Fitting the ROS 2 ecosystem: colcon install space, lyapet topic, MCAP, plots, --help."""
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from lyapet_ros.cli.main import build_parser
from lyapet_ros.meter.traffic_stats import format_rate, rate_stats
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import RunOptions, run_dds
from lyapet_ros.tools.topic import TopicTool

from conftest import BIN, ROOT


class Publisher:
    """A plain rclpy publisher (not lyapet's) in its own Context and thread."""

    def __init__(self, domain_id, topic, cls, qos, make, period=None, count=None,
                 wait_for_reader=False):
        self.wait_for_reader = wait_for_reader
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("plain_publisher", context=self.ctx)
        self.pub = self.node.create_publisher(cls, topic, qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.times, self.make, self.count = [], make, count
        if period is not None:
            self.node.create_timer(period, self.publish)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def publish(self):
        if self.count is not None and len(self.times) >= self.count:
            return
        if self.wait_for_reader and self.pub.get_subscription_count() == 0:
            return
        self.pub.publish(self.make(len(self.times)))
        self.times.append(time.monotonic())

    def _spin(self):
        while not self.stop:
            self.ex.spin_once(timeout_sec=0.01)

    def close(self):
        self.stop = True
        self.thread.join()
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        self.ex.shutdown()
        self.ctx.try_shutdown()


@pytest.fixture
def tool(domain_id):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    out = io.StringIO()
    t = TopicTool(ctx, out)
    yield t, out
    t.close()
    ctx.try_shutdown()


def joint(i):
    m = JointState(name=["a"], position=[float(i)])
    m.header.stamp.sec, m.header.stamp.nanosec = i, 250_000_000 * (i % 4)
    return m


@pytest.mark.ros
def test_topic_hz_counts_every_message_and_prints_its_statistics(domain_id, tool):
    t, out = tool
    pub = Publisher(domain_id, "plain_hz", JointState, 10, joint, period=0.02, count=60,
                    wait_for_reader=True)
    try:
        arrivals = t.hz("plain_hz", duration=6.0, window=30)
    finally:
        pub.close()
    assert len(arrivals) == len(pub.times) == 60        # reliable: none lost, none extra
    # the last report is the statistic of the last 30 intervals, printed as ros2 topic hz
    last = out.getvalue().strip().splitlines()[-2:]
    assert "\n".join(last) == format_rate(rate_stats(arrivals, 30))
    assert last[1].endswith("window: 31")


@pytest.mark.ros
def test_topic_events_counts_exactly_with_stamps(domain_id, tool):
    t, out = tool
    latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = Publisher(domain_id, "plain_events", JointState, latched, joint, period=0.05,
                    count=7)
    try:
        summary = t.events("plain_events", duration=3.0, live=False)
    finally:
        pub.close()
    assert summary["count"] == 7
    stamps = [joint(i).header.stamp.sec + joint(i).header.stamp.nanosec * 1e-9
              for i in range(7)]
    d = np.diff(stamps)
    st = summary["inter_arrival_by_stamp_s"]
    assert st["min"] == pytest.approx(d.min()) and st["max"] == pytest.approx(d.max())
    assert st["mean"] == pytest.approx(d.mean())
    assert "summary: 7 messages on /plain_events" in out.getvalue()


@pytest.mark.ros
@pytest.mark.parametrize("live", [0, 3])
def test_topic_events_started_late_marks_the_latched_history(domain_id, tool, live):
    """Started mid-run, the tool gets a transient-local writer's history in one burst: it
    is counted and its stamps used, but its arrival times (when the tool started) are not
    inter-arrival times of the traffic."""
    t, out = tool
    latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = Publisher(domain_id, "plain_latched", JointState, latched, joint, count=5 + live)
    for _ in range(5):
        pub.publish()                           # before the tool subscribes: history
    pub.wait_for_reader = True                  # the rest once the tool reads: live
    pub.node.create_timer(0.05, pub.publish)
    try:
        summary = t.events("plain_latched", duration=3.0, live=False)
    finally:
        pub.close()
    assert len(pub.times) == 5 + live
    assert summary["count"] == 5 + live and summary["history"] == 5
    assert summary["inter_arrival_by_stamp_s"]["min"] is not None    # every stamp counts
    by_arrival = summary["inter_arrival_by_arrival_s"]
    assert (by_arrival["min"] is None) == (live < 2)                 # the live ones only
    assert f"summary: {5 + live} messages on /plain_latched (5 of them latched history, " \
           "sent before this subscription: not in the by-arrival statistics)" in out.getvalue()


@pytest.mark.ros
def test_topic_echo_once_and_list(domain_id, tool):
    t, out = tool
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def diag(_i):
        m = DiagnosticArray()
        m.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="plain: check",
                                     values=[KeyValue(key="event_index", value="3")])]
        return m

    pub = Publisher(domain_id, "plain_diag", DiagnosticArray, latched, diag, count=1)
    pub.publish()
    try:
        assert t.echo("plain_diag", once=True, duration=10.0) == 1
        names = dict(t.list(wait=0.5))
    finally:
        pub.close()
    text = out.getvalue()
    assert "name: 'plain: check'" in text and "key: event_index" in text
    assert "value: '3'" in text or "value: 3" in text
    assert names["/plain_diag"] == ["diagnostic_msgs/msg/DiagnosticArray"]


@pytest.mark.ros
def test_mcap_round_trip_has_every_control(domain_id, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    scen = load_scenario("acc_speed").with_overrides(t_end=5.0)
    path = tmp_path / "run.mcap"
    rep = run_dds(scen, RunOptions(domain_id=domain_id, overrides={"record": str(path)}))
    controls, counts = [], {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        for schema, channel, _msg, ros_msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if channel.topic == "/control":
                s = ros_msg.header.stamp
                controls.append((s.sec + s.nanosec * 1e-9, list(ros_msg.effort)))
    assert [c[0] for c in controls] == pytest.approx(rep.event_times.tolist(), abs=1e-9)
    np.testing.assert_array_equal([c[1] for c in controls], rep.controls)
    assert counts["/state"] == 501 and counts["/events"] == rep.n_events
    assert counts["/clock"] >= 1
    # the channel metadata rosbag2 writes: the writers' QoS (a replay offers /control
    # transient local again) and the type hash (REP 2011)
    qos = {t: yaml.safe_load(c.metadata["offered_qos_profiles"]) for t, c in channels.items()}
    assert qos["/control"] == [{
        "history": "keep_last", "depth": 1000, "reliability": "reliable",
        "durability": "transient_local", "deadline": INFINITE, "lifespan": INFINITE,
        "liveliness": "automatic", "liveliness_lease_duration": INFINITE,
        "avoid_ros_namespace_conventions": False}]
    assert qos["/state"][0]["durability"] == "volatile" and qos["/state"][0]["depth"] == 10000
    assert channels["/control"].metadata["topic_type_hash"] == (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e")
    assert channels["/events"].metadata["topic_type_hash"].startswith("RIHS01_")


INFINITE = {"sec": 9223372036, "nsec": 854775807}


@pytest.mark.slow
def test_colcon_build_of_src_alone_fails_and_says_why(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    shutil.copytree(ROOT / "src", ws / "src")                 # config/ left behind
    r = subprocess.run([str(BIN / "colcon"), "build", "--base-paths", "src"], cwd=ws,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "no scenario files in ../../config/*.yaml: put the whole lyapet repository " \
        "into the workspace" in r.stdout + r.stderr
    assert not (ws / "install" / "lyapet_ros" / "lib").exists()


@pytest.mark.ros
def test_colcon_build_and_run_from_the_install_space(domain_id, tmp_path):
    colcon = BIN / "colcon"
    ws = tmp_path / "ws"
    ws.mkdir()
    shutil.copytree(ROOT / "src", ws / "src")
    shutil.copytree(ROOT / "config", ws / "config")
    shutil.copy(ROOT / "config" / "relay.yaml", ws / "config" / "only_in_this_ws.yaml")
    r = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    inst = ws / "install"
    for f in ("lyapet_plant_sim/lib/lyapet_plant_sim/plant_sim",
              "lyapet_ros/lib/lyapet_ros/trigger_monitor",
              "lyapet_ros/lib/lyapet_ros/traffic_meter",
              "lyapet_ros/share/ament_index/resource_index/packages/lyapet_ros",
              "lyapet_plant_sim/share/ament_index/resource_index/packages/lyapet_plant_sim",
              "lyapet_ros/share/lyapet_ros/package.xml",
              "lyapet_ros/share/lyapet_ros/config/acc_distance.yaml",
              "lyapet_ros/share/lyapet_ros/config/anta_tabuada.yaml"):
        assert (inst / f).is_file(), f
    # run the three nodes from the install space, as `ros2 run` would start them
    cfg = inst / "lyapet_ros/share/lyapet_ros/config/relay.yaml"
    report = tmp_path / "meter.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    src = f"source {inst}/setup.bash && "
    procs = [subprocess.Popen(["bash", "-c", src + f"exec {inst}/lyapet_ros/lib/lyapet_ros/"
                               f"{cmd} --ros-args --params-file {cfg} {extra}"],
                              env=env, stderr=subprocess.PIPE, text=True)
             for cmd, extra in (("traffic_meter", f"-p report:={report} "
                                 "-p exit_when_complete:=true"),
                                ("trigger_monitor", ""),
                                ("../../../lyapet_plant_sim/lib/lyapet_plant_sim/plant_sim",
                                 "-p wait_for_subscribers:=2"))]
    try:
        assert procs[0].wait(timeout=120) == 0
        assert procs[2].wait(timeout=30) == 0
    except (AssertionError, subprocess.TimeoutExpired) as e:
        for p in procs:
            p.terminate()
        errs = [p.communicate(timeout=30)[1][-3000:] for p in procs]
        raise AssertionError("install-space run failed:\n" + "\n---\n".join(errs)) from e
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=30)
    rep = json.loads(report.read_text())
    assert rep["n_events"] == 2 and rep["event_times"] == pytest.approx([0.0, 1.5]), rep["dds"]
    which = subprocess.run(["bash", "-c", src + f"{sys.executable} -c 'import lyapet_ros; "
                            "print(lyapet_ros.__file__)'"], capture_output=True, text=True)
    assert str(inst) in which.stdout                     # the installed copy, not src/
    # a scenario name from any directory: the installed share, through the ament index
    by_name = subprocess.run(["bash", "-c", src + f"{inst}/lyapet_ros/lib/lyapet_ros/lyapet "
                              "simulate only_in_this_ws"], cwd=tmp_path, capture_output=True,
                             text=True, timeout=120)
    assert by_name.returncode == 0 and "status equilibrium" in by_name.stdout, by_name.stderr


@pytest.mark.slow
@pytest.mark.parametrize("name", ["acc_distance", "acc_speed", "anta_tabuada", "relay",
                                  "rotation_zeno"])
def test_plot_written_for_each_scenario(name, tmp_path):
    js, png = tmp_path / "r.json", tmp_path / "r.png"
    r = subprocess.run([str(BIN / "lyapet"), "simulate", name, "--json", str(js),
                        "--max-events", "300", "--max-step", "0.001"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(BIN / "lyapet"), "plot", str(js), "--out", str(png)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_every_command_lists_its_options_with_defaults():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        text = p.format_help()
        opts = [a for a in p._actions if a.option_strings and a.dest != "help"]
        for a in opts:
            assert a.option_strings[-1] in text, (name, a.dest)
        assert "(default:" in text or name == "topic" or not opts, name
    topic = sub.choices["topic"]
    verbs = next(a for a in topic._actions if a.dest == "verb")
    for name, p in verbs.choices.items():
        assert "(default:" in p.format_help(), name


@pytest.mark.ros
def test_progress_is_quiet_when_piped(domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    r = subprocess.run([str(BIN / "lyapet"), "run", "relay"], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stdout + r.stderr and "real-time factor" not in r.stderr
