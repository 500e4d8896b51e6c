"""The one ROS harness of the tests: DDS on loopback only, one ROS_DOMAIN_ID and one rclpy
Context per test, waits on conditions with a deadline (never fixed sleeps), and no callback
error anywhere: every node a test made in this process and every node of every run it
made (in-process or ``--processes``) must end with ``callback_errors`` empty, unless the
test is marked ``callback_errors`` (it injects the fault)."""
import itertools
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import rclpy.node
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from lyapet_plant_sim.node.parameters import init
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.auth import write_key
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference
from lyapet_ros.tools import runner

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
BIN = Path(sys.executable).parent

# domains 1..100 (LYAPET_TEST_DOMAINS=LO-HI narrows them, for suites run side by side),
# offset by the process id so that concurrent runs rarely meet
_LO, _HI = (int(x) for x in os.environ.get("LYAPET_TEST_DOMAINS", "1-100").split("-"))
_DOMAINS = itertools.count((os.getpid() * 7) % (_HI - _LO + 1))


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true",
                     help="also run the tests marked slow (scripts/test does)")


def pytest_collection_modifyitems(config, items):
    """Markers that cannot rot: a test on a ROS domain (the ``domain_id`` fixture) must be
    marked ``ros``; ``root`` tests are skipped without root, ``slow`` ones without
    ``--runslow`` (pytest's own idiom: ``pytest -m "not ros"`` is the fast lane)."""
    unmarked = [it.nodeid for it in items
                if "domain_id" in it.fixturenames and not it.get_closest_marker("ros")]
    if unmarked:
        raise pytest.UsageError("tests on a ROS domain not marked ros: " + ", ".join(unmarked))
    no_root = pytest.mark.skip(reason="network namespaces need root")
    no_slow = pytest.mark.skip(reason="slow: give --runslow (scripts/test does)")
    for it in items:
        if it.get_closest_marker("root") and os.geteuid() != 0:
            it.add_marker(no_root)
        if it.get_closest_marker("slow") and not config.getoption("--runslow"):
            it.add_marker(no_slow)


@pytest.fixture(autouse=True)
def ros_only_when_marked(request, monkeypatch):
    """A test not marked ``ros`` cannot start rclpy (the fast lane stays ROS-free)."""
    if request.node.get_closest_marker("ros"):
        return

    def refused(self, *a, **k):
        raise AssertionError(f"{request.node.nodeid} starts rclpy: mark it ros")
    monkeypatch.setattr(Context, "init", refused)


@pytest.fixture(autouse=True)
def no_callback_errors(request, monkeypatch):
    """Fail a test after which a node (in this process, or of a run's node processes)
    counted an exception in a callback, unless the test is marked ``callback_errors``."""
    nodes: list = []
    reports: list = []
    init = rclpy.node.Node.__init__

    def recording_init(self, *a, **k):
        init(self, *a, **k)
        nodes.append(self)            # kept (not weakly): the harness destroys nodes first
    monkeypatch.setattr(rclpy.node.Node, "__init__", recording_init)
    for name in ("collect", "_run_processes"):
        real = getattr(runner, name)

        def recorded(*a, _real=real, **k):
            res = _real(*a, **k)
            reports.append(res.dds.nodes)
            return res
        monkeypatch.setattr(runner, name, recorded)
    yield
    if request.node.get_closest_marker("callback_errors"):
        return
    errors = {n.get_fully_qualified_name(): n.callback_errors for n in nodes
              if getattr(n, "callback_errors", None)}
    for stats in reports:
        errors.update({name: s.callback_errors for name, s in stats.items()
                       if s.callback_errors})
    assert errors == {}, f"callback errors: {errors}"


@pytest.fixture
def key(tmp_path):
    """``(path, Key)``: a fresh key file of this test's own (mode 0600)."""
    f = tmp_path / "run.key"
    return f, write_key(f)


@pytest.fixture
def domain_id(monkeypatch) -> int:
    """A ROS_DOMAIN_ID of this test's own (also exported for child processes)."""
    d = _LO + next(_DOMAINS) % (_HI - _LO + 1)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    return d


def _spin_until(executor, predicate, timeout: float = 60.0, what: str = "condition",
               step: float = 0.05) -> None:
    """Spin ``executor`` until ``predicate()`` holds; fail after ``timeout`` wall seconds
    (``step``: the longest wait for work of one spin)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        executor.spin_once(timeout_sec=step)


class Ros:
    """An isolated rclpy Context with one executor, initialised with a scenario's params
    file and ``-p`` overrides; the nodes added are destroyed at the end."""

    def __init__(self, domain_id: int, config: str = "acc_distance", params=()):
        self.ctx = Context()
        args = ["--ros-args", "--params-file", str(CONFIG / f"{config}.yaml")]
        for p in params:
            args += ["-p", p]
        init(args, context=self.ctx, domain_id=domain_id)
        self.ctx.lyapet_argv = args                # as the runner does: -p checks
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.nodes = []

    def node(self, name: str):
        """A plain rclpy node (a probe, a rogue) in this context, spun with the others."""
        return self.add(rclpy.create_node(name, context=self.ctx))

    def monitor_probe(self):
        """A probe that publishes states to the monitor and collects its controls:
        ``(publisher, controls received)``, once the monitor's subscription matched."""
        probe, got = self.node("probe"), []
        probe.create_subscription(JointState, topics.CONTROL.name, got.append,
                                  topics.QOS_LATCHED_HISTORY)
        pub = probe.create_publisher(JointState, topics.STATE.name, topics.STATE.qos)
        self.spin_until(lambda: pub.get_subscription_count() >= 1, what="monitor subscription")
        return pub, got

    def add(self, node):
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    def remove(self, node):
        self.ex.remove_node(node)
        node.destroy_node()
        self.nodes.remove(node)

    def spin_until(self, pred, timeout: float = 60.0, what: str = "condition") -> None:
        _spin_until(self.ex, pred, timeout, what)

    def close(self):
        for n in list(self.nodes):
            self.remove(n)
        self.ex.shutdown()
        self.ctx.try_shutdown()


@pytest.fixture
def ros(domain_id):
    """``ros(config="acc_distance", params=[...]) -> Ros``: harnesses closed at the end."""
    made = []

    def make(*a, **k):
        r = Ros(domain_id, *a, **k)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


# -- shared helpers, as fixtures -------------------------------------------------------
def _lyapet(*args, timeout=120, **kw):
    return subprocess.run([str(BIN / "lyapet"), *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def _one_line_exit_2(p, needle):
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and "[WARN]" not in ln]
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def _wait_for_samples(ros, n=10, timeout=60.0, nodes=()):
    """Wait (with a deadline) until the plant went ``n`` samples on: the run is on. The
    probe reads ``/clock`` (published before each state), not the state topic: a probe on
    the state topic would take one of the plant's ``wait_for_subscribers`` seats, and the
    plant could start before the meter matched (which then books no state). ``nodes``:
    node names that must be in the graph too (a node process the plant does not wait for,
    the meter, may still be starting when the samples are in)."""
    r = ros()
    probe, got = r.node("probe"), []
    probe.create_subscription(Clock, topics.CLOCK.name, got.append, topics.QOS_CLOCK)
    r.spin_until(lambda: len(got) >= n and set(nodes) <= set(probe.get_node_names()),
                 timeout=timeout, what=f"{n} states and the nodes {list(nodes)}")
    r.close()


def _scenario_file(tmp_path, replace=(), append=""):
    text = (CONFIG / "acc_distance.yaml").read_text()
    for a, b in replace:
        assert a in text
        text = text.replace(a, b)
    f = tmp_path / "s.yaml"
    f.write_text(text + append)
    return f


SIGNED_T_END = 20.0


def _signed_run(ros, key_file, *params, extra=()):
    """A lockstep acc_distance run with the key, its nodes built but not yet spun."""
    r = ros(params=[f"auth_key_file:={key_file}", f"t_end:={SIGNED_T_END}", *params])
    nodes = [r.add(TrafficMeter(context=r.ctx)), r.add(TriggerMonitor(context=r.ctx)),
             r.add(PlantSim(context=r.ctx))]
    return r, nodes


def _assert_clean(meter, plant, monitor):
    """The books of the run equal the offline sampled reference."""
    scen = load_scenario("acc_distance").with_overrides(t_end=SIGNED_T_END)
    ref, rep = scen.reference(), meter.result()
    assert compare_with_reference(rep, ref)["identical"]
    assert rep.status == "complete" and rep.dds.tally_complete
    assert rep.dds.messages.control == monitor.published == ref.n_events
    assert plant.gate.applied == ref.n_events
    assert rep.bound_ok and rep.dds.authenticated
    return rep


@pytest.fixture
def lyapet():
    """:func:`_lyapet` (a shared helper of the tests)."""
    return _lyapet


@pytest.fixture
def one_line_exit_2():
    """:func:`_one_line_exit_2` (a shared helper of the tests)."""
    return _one_line_exit_2


@pytest.fixture
def wait_for_samples():
    """:func:`_wait_for_samples` (a shared helper of the tests)."""
    return _wait_for_samples


@pytest.fixture
def scenario_file():
    """:func:`_scenario_file` (a shared helper of the tests)."""
    return _scenario_file


@pytest.fixture
def signed_run():
    """:func:`_signed_run` (a shared helper of the tests)."""
    return _signed_run


@pytest.fixture
def assert_clean():
    """:func:`_assert_clean` (a shared helper of the tests)."""
    return _assert_clean


@pytest.fixture
def spin_until():
    """:func:`_spin_until` (a shared helper of the tests)."""
    return _spin_until
