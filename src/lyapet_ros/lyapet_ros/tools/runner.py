"""The launch-free runner behind ``lyapet run``: plant_sim, trigger_monitor and
traffic_meter over DDS, in one process on one executor or as three OS processes.

Both forms pass the scenario file with ``--ros-args --params-file CONFIG`` (plus the
scenario's ``-p name:=value`` overrides), exactly as ``ros2 run`` would. A run is built
(:func:`build`), spun until the plant has published its last sample and the traffic meter
is finished (:func:`spin`), and collected (:func:`collect`): the meter's
:class:`~lyapet_ros.core.result.RunResult` with every node's ``stats()`` in ``dds.nodes``. In
``--processes`` mode each node writes its stats at exit (``LYAPET_STATS_OUT``), so both
forms give the same report.

Every run is authenticated with a key of its own (:func:`run_key`): a fresh random key in
a private temporary directory, handed to every node as ``auth_key_file`` and deleted when
the run ends, so that a second run on the same domain is foreign traffic to this one.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from lyapet_plant_sim.core.numerics import one_thread
from lyapet_plant_sim.core.params_file import ConfigError
from lyapet_plant_sim.core.process import (
    child_setup,
    private_dir,
    private_prefix,
    remove_stale_dirs,
    round_robin,
)
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.core.sampling import last_sample
from lyapet_plant_sim.node.main import STATS_ENV, params_file_error
from lyapet_plant_sim.node.node_options import node_options
from lyapet_plant_sim.node.parameters import init
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.wire.auth import write_key
from lyapet_ros.core.dds_report import node_stats
from lyapet_ros.core.delay import actuation_of
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.robust import declared, robust_for, with_robust
from lyapet_ros.core.saturation import plant_saturation
from lyapet_ros.nodes.lossy_relay import LossyRelay
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import Scenario
from lyapet_ros.tools import interrupt

__all__ = ["RunOptions", "RunError", "Loop", "build", "spin", "collect", "run_dds",
           "ros_arguments", "run_arguments", "relay_remaps", "make_executor", "run_key"]


class RunError(RuntimeError):
    """The DDS run did not finish (timeout, a node process failed)."""


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario over DDS."""

    processes: bool = False
    timeout: float | None = None               # wall seconds before giving up (None:
    #                                            default_timeout of the scenario's run)
    domain_id: int | None = None               # None: ROS_DOMAIN_ID from the environment
    overrides: dict = field(default_factory=dict)   # more -p name:=value for every node
    executor: str = "events"                   # "events" (rclpy's C++ EventsExecutor) or
    #                                            "single" (the SingleThreadedExecutor)
    progress: bool = False                     # print sim time / events / RTF to stderr
    relay: dict | None = None                  # lossy_relay parameters (loss, delay, seed)
    rt_priority: int = 0                       # > 0: run the nodes in SCHED_RR (chrt -r)
    auth_key_file: str | None = None           # None: a fresh key for this run; "": no
    #                                            authentication; else this key file
    node_prefix: dict = field(default_factory=dict)  # --processes: node -> argv prefix
    #                                            (``ip netns exec NS`` for lyapet net)
    env: dict = field(default_factory=dict)    # --processes: more environment for the nodes


def default_timeout(run: RunConfig) -> float:
    """Wall seconds a run may take before the runner gives up, from its horizon: two
    minutes of start-up and discovery, plus 20 ms per lockstep sample (a loop that keeps
    up takes under 1 ms) or twice the realtime run's wall time. A loop that stops being
    answered ends long before (the plant's ``stall_timeout``)."""
    if run.clock_mode == "lockstep":
        return 120.0 + 0.02 * (last_sample(run.t_end, run.sample_period) + 1)
    return 120.0 + 2.0 * run.t_end / run.real_time_factor


@contextmanager
def run_key(options: RunOptions) -> Iterator[RunOptions]:
    """``options`` with the run's ``auth_key_file`` among the overrides.

    With ``options.auth_key_file`` None (the default) that is a fresh random key, written
    with mode 0600 into a directory of mode 0700 made for this run, and removed with the
    directory when the ``with`` block ends (also on failure). An ``auth_key_file`` among
    ``options.overrides`` wins over both.
    """
    if options.auth_key_file is not None:
        yield replace(options, overrides={"auth_key_file": options.auth_key_file,
                                          **options.overrides})
        return
    remove_stale_dirs()                     # (a run killed with SIGKILL left its key)
    directory = private_dir("key")                          # mode 0700
    try:
        path = Path(directory) / "run.key"
        write_key(path)
        yield replace(options, overrides={"auth_key_file": str(path), **options.overrides})
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def ros_arguments(scenario: Scenario, overrides: dict) -> list[str]:
    """``--ros-args --params-file CONFIG -p name:=value ...``."""
    args = ["--ros-args", "--params-file", str(scenario.path)]
    for k, v in overrides.items():
        args += ["-p", f"{k}:={_yaml_value(v)}"]
    return args


def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    if v == "":
        return "''"                           # rcl reads an empty right-hand side as nothing
    return str(v)


def _overrides(scenario: Scenario, options: RunOptions) -> dict:
    return {"scenario": scenario.name, "wait_for_subscribers": 2,
            **scenario.ros_overrides(), **options.overrides}


def run_arguments(scenario: Scenario, options: RunOptions) -> list[str]:
    """The ROS arguments every node of a run gets (params file and overrides)."""
    return ros_arguments(scenario, _overrides(scenario, options))


def relay_remaps(relay: bool) -> tuple[list[str] | None, list[str] | None]:
    """Node arguments (monitor, plant) that put a lossy_relay between plant and monitor."""
    if not relay:
        return None, None
    return (["--ros-args", "-r", "state:=state_out"],
            ["--ros-args", "-r", "control:=control_out", "-r", "sim_sync:=sim_sync_out",
             "-p", "controller:=lossy_relay"])


@dataclass
class Loop:
    """The nodes of one in-process run on one executor."""

    plant: PlantSim
    monitor: TriggerMonitor
    meter: TrafficMeter
    executor: Executor
    others: list[Node] = field(default_factory=list)
    wall_s: float = float("nan")

    @property
    def nodes(self) -> list[Node]:
        """Every node, the control path first (the executor's order)."""
        return [self.plant, *self.others, self.monitor, self.meter]

    def close(self) -> None:
        """Remove and destroy every node, shut the executor down."""
        for n in self.nodes:
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown()


def make_executor(kind: str, ctx: Context) -> Executor:
    """rclpy's SingleThreadedExecutor (``single``) or the C++ EventsExecutor (``events``)."""
    return EventsExecutor(context=ctx) if kind == "events" else SingleThreadedExecutor(
        context=ctx)


def build(options: RunOptions, ctx: Context, wire: str = "standard") -> Loop:
    """The nodes of a run in ``ctx`` (initialised with the scenario's arguments), built
    with the constructor options of the run's ``wire`` set-up."""
    mon_args, plant_args = relay_remaps(options.relay is not None)

    def kw(overrides=()) -> dict:
        opts = node_options(wire)
        both = [*opts.pop("parameter_overrides", []), *overrides]
        return {"context": ctx, **opts, **({"parameter_overrides": both} if both else {})}
    meter = TrafficMeter(**kw())
    monitor = TriggerMonitor(cli_args=mon_args, **kw())
    plant = PlantSim(cli_args=plant_args, **kw())
    others = []
    if options.relay is not None:
        others.append(LossyRelay(**kw([Parameter(k, value=v)
                                       for k, v in options.relay.items()])))
    loop = Loop(plant, monitor, meter, make_executor(options.executor, ctx), others)
    for n in loop.nodes:
        loop.executor.add_node(n)
    return loop


def spin(loop: Loop, timeout: float, progress: bool = False) -> None:
    """Spin until the plant is done and the meter finished (complete or settled).

    The executor runs its own loop (``spin_until_future_complete``); a 20 ms timer of the
    runner's, on the meter node, completes the future when the run is over.

    Raises
    ------
    RunError
        When that takes more than ``timeout`` wall seconds.
    """
    plant, done, wall0 = loop.plant, Future(), time.monotonic()

    def check() -> None:
        # The deadline is checked here too: an executor with work queued at every turn
        # (lockstep) need not return from spin_until_future_complete at its timeout.
        if done.done():
            return
        if loop.monitor.failed is not None and not plant.done:   # (unsigned: no peers)
            plant.stop_run(f"trigger_monitor: {loop.monitor.failed}")
        if interrupt.requested() or plant.done and loop.meter.finished:
            done.set_result(True)
        elif time.monotonic() - wall0 > timeout:
            done.set_result(False)
    watch = loop.meter.create_timer(0.02, check)
    try:
        while not done.done() or done.result() is False:
            now = time.monotonic()
            if now - wall0 > timeout:
                raise RunError(f"DDS run not finished after {timeout:g} s (plant at sample "
                               f"{plant.k} of {plant.k_final}, meter has "
                               f"{len(loop.meter.books.ctl_stamps)} controls)")
            if progress and now - wall0 > 2.0:
                t_sim = plant.t_of(max(plant.k, 0))
                sys.stderr.write(f"\rsim t = {t_sim:8.2f} / {plant.run.t_end:g} s  events "
                                 f"{loop.monitor.published:6d}  real-time factor "
                                 f"{t_sim / (now - wall0):6.1f}  ")
                sys.stderr.flush()
            try:
                with interrupt.deferred():
                    loop.executor.spin_until_future_complete(done, timeout_sec=min(
                        0.5, max(timeout - (now - wall0), 0.01)))
            except Exception:
                interrupt.raise_if_requested()       # the context shut down by the signal
                raise
            interrupt.raise_if_requested()
    finally:
        loop.meter.destroy_timer(watch)
    loop.wall_s = time.monotonic() - wall0
    if progress and loop.wall_s > 2.0:
        sys.stderr.write("\n")


def collect(loop: Loop) -> RunResult:
    """The meter's result, with every node's stats and the wall time."""
    loop.meter.close_recorder()
    res = loop.meter.result()
    stats = {n.get_name(): n.stats() for n in loop.nodes}
    return with_actuation(res.with_(dds=replace(
        res.dds, nodes=stats, wall_time_s=loop.wall_s, processes={
            "mode": "in-process", "peak_rss_kb": {"lyapet": _peak_rss_kb(os.getpid())}})),
        loop.plant.run.delay_bound)


def with_actuation(res: RunResult, delay_bound: float) -> RunResult:
    """``res`` with when each control took effect and which acted saturated, from the
    plant's stats (unchanged when the plant's stats are not in: a plant that died); with
    the meter's event books rebuilt (``wire: lean``), checked against the monitor's own
    count (:func:`_counted`)."""
    plant = res.dds.nodes.get("plant_sim") if res.dds is not None else None
    if plant is None:
        return _counted(res)
    res = res.with_saturation(plant_saturation(res.event_times, plant, res.t_end))
    return _counted(res.with_(actuation=actuation_of(res.event_times, plant.actuation,
                                                     delay_bound)))


def _counted(res: RunResult) -> RunResult:
    """A run whose meter rebuilt its event books from the controls it received knows the
    controls the monitor published only from the monitor's stats: they replace the
    rebuilt count, and a control that never came makes the run incomplete."""
    dds = res.dds
    mon = dds.nodes.get("trigger_monitor") if dds is not None and dds.rebuilt else None
    if mon is None:
        return res
    n = dds.messages.control
    rebuilt = {**dds.rebuilt, "monitor_published": "from the monitor's stats "
               f"({mon.published}), not from the controls received ({n})"}
    missing = replace(dds.missing, controls=max(mon.published - n, 0),
                      events=max(mon.published - n, 0))
    dds = replace(dds, monitor_published=mon.published, tally_complete=mon.published == n,
                  missing=missing, rebuilt=rebuilt)
    status = "incomplete" if res.status == "complete" and mon.published != n else res.status
    return res.with_(dds=dds, status=status)


def run_dds(scenario: Scenario, options: RunOptions = RunOptions()) -> RunResult:
    """Run the nodes on ``scenario``; return the traffic meter's result.

    Raises
    ------
    RunError
        If the run does not finish within ``options.timeout`` or a node fails.
    """
    if options.timeout is None:
        options = replace(options, timeout=default_timeout(scenario.run))
    with run_key(options) as keyed:
        if keyed.processes:
            return _perturbed(_run_processes(scenario, keyed), scenario)
        # numpy / scipy on the loop's thread only; SCHED_RR before rclpy starts its threads
        with one_thread(), round_robin(keyed.rt_priority) as refused:
            if refused:
                print(f"lyapet: warning: {refused}", file=sys.stderr)
            return _perturbed(_run_in_process(scenario, keyed), scenario)


def _perturbed(res: RunResult, scenario: Scenario) -> RunResult:
    """``res`` with what the plant added to the model (its settings, and what the meter
    said of the measured states), when it added anything."""
    pert = scenario.perturbation
    if not pert.active:
        return res
    res = res.with_(perturbation={**pert.describe(), **(res.perturbation or {})})
    if res.robust is None:
        return res
    c = robust_for(scenario.design, declared(scenario.monitor), scenario.monitor.strategy,
                   scenario.monitor.sampling, scenario.monitor.sigma,
                   scenario.run.sample_period, scenario.run.delay_bound, scenario.x0)
    return with_robust(res, c, declared(scenario.monitor), pert)


def _run_in_process(scenario: Scenario, options: RunOptions) -> RunResult:
    ctx = Context()
    kw = {} if options.domain_id is None else {"domain_id": options.domain_id}
    args = run_arguments(scenario, options)
    try:
        init(args, context=ctx, **kw)
    except Exception as e:                       # rcl refused the arguments
        raise ConfigError(params_file_error(args) or str(e)) from None
    loop = None
    try:
        loop = build(options, ctx, scenario.run.wire)
        spin(loop, options.timeout, options.progress)
        return collect(loop)
    finally:
        if loop is not None:
            loop.close()
        ctx.try_shutdown()


def console_script(name: str) -> str:
    """Path of one of the package console scripts (next to the running interpreter)."""
    cand = Path(sys.executable).parent / name
    if cand.exists():
        return str(cand)
    found = shutil.which(name)
    if found is None:
        raise RunError(f"console script '{name}' not found (is the package installed?)")
    return found


_NODES = ("traffic_meter", "trigger_monitor", "plant_sim")


def _start(scenario: Scenario, options: RunOptions, tmp: Path) -> dict:
    env = {**os.environ, **options.env}
    if options.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(options.domain_id)
    common = _overrides(scenario, options)
    procs = {}
    for name in _NODES:
        extra = {"report": str(tmp / "report.json"), "exit_when_complete": True} if (
            name == "traffic_meter") else {}
        if name == "trigger_monitor":       # stopped by the runner once the run is over
            extra = {"exit_when_complete": False}
        # stderr to a file: a pipe nobody reads could fill up and stall the node
        with open(tmp / f"{name}.stderr", "w") as err:
            procs[name] = subprocess.Popen(
                [*options.node_prefix.get(name, ()), console_script(name),
                 *ros_arguments(scenario, {**common, **extra})],
                env={**env, STATS_ENV: str(tmp / f"{name}.stats.json")},
                stdout=subprocess.DEVNULL, stderr=err, text=True,
                preexec_fn=child_setup(options.rt_priority))
    return procs


def _run_processes(scenario: Scenario, options: RunOptions) -> RunResult:
    remove_stale_dirs()
    with tempfile.TemporaryDirectory(prefix=private_prefix("run")) as tmp_name:
        tmp = Path(tmp_name)
        rss: dict[str, int] = {}
        procs = {}
        try:
            procs = _start(scenario, options, tmp)
            wall0 = time.monotonic()
            failure = _supervise(procs, wall0 + options.timeout, tmp, rss)
            wall = time.monotonic() - wall0
            for name in ("trigger_monitor", "traffic_meter", "plant_sim"):
                if procs[name].poll() is None:        # the others stop on SIGINT, and the
                    procs[name].send_signal(signal.SIGINT)   # meter writes what it has
            for name in procs:
                _wait(procs, name, time.monotonic() + 20, rss)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
        if not (tmp / "report.json").exists():
            raise RunError((f"{failure}: the traffic meter wrote no report" if failure else
                            "the traffic meter wrote no report") + _logs(procs, tmp))
        res = RunResult.from_json(json.loads((tmp / "report.json").read_text()))
        stats = {n: node_stats(n, json.loads((tmp / f"{n}.stats.json").read_text()))
                 for n in _NODES if (tmp / f"{n}.stats.json").exists()}
    dds = replace(res.dds, nodes=stats, wall_time_s=wall,
                  processes={"mode": "processes", "peak_rss_kb": rss})
    res = with_actuation(res.with_(dds=dds), scenario.run.delay_bound)
    if failure is not None:
        return res.with_(status="failed", dds=replace(dds, failure=failure))
    return res


def _exit_text(name: str, code: int) -> str:
    if code < 0:
        return f"{name} was killed by {signal.Signals(-code).name}"
    return f"{name} exited with code {code}"


def _supervise(procs: dict, deadline: float, log_dir: Path, rss: dict) -> str | None:
    """Wait until the plant and the meter have exited; None when both ended as they should,
    else why the run failed: a node that died or exited early (noticed within 20 ms,
    named with its signal or exit code), or the deadline passed (the nodes still
    running named; the caller stops them and the meter writes what it has)."""
    # how the plant and the meter may end (a plant that failed exits 1; the meter's report
    # says why); any other exit, and any exit of the monitor before them, is a failure
    ending = {"plant_sim": (0, 1, -signal.SIGINT), "traffic_meter": (0, -signal.SIGINT)}
    while True:
        for n, p in procs.items():
            rss[n] = max(rss.get(n, 0), _peak_rss_kb(p.pid))
            code = p.poll()
            if code is not None and code not in ending.get(n, ()):
                err = _tail(log_dir / f"{n}.stderr", 600).strip() if code > 0 else ""
                return _exit_text(n, code) + (f" (stderr: ...{err[-300:]})" if err else "")
        if all(procs[n].poll() is not None for n in ending):
            return None
        if time.monotonic() > deadline:
            running = ", ".join(n for n in procs if procs[n].poll() is None)
            return f"the run did not finish in time (still running: {running})"
        time.sleep(0.02)


def _logs(procs: dict, log_dir: Path) -> str:
    """The tail of every node's stderr that has something in it (none: "")."""
    tails = {n: _tail(log_dir / f"{n}.stderr").strip() for n in procs}
    return "".join(f"\n--- {n} stderr:\n{t}" for n, t in tails.items()
                   if t and t != "(none)")


def _peak_rss_kb(pid: int) -> int:
    """VmHWM (peak resident set) of a live process, in kB (0 when gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text()[-n:]
    except OSError:
        return "(none)"


def _wait(procs: dict, name: str, deadline: float, rss: dict) -> None:
    """Wait for ``procs[name]`` to exit (killed after ``deadline``), polling every child's
    VmHWM into ``rss`` (kB)."""
    proc = procs[name]
    while proc.poll() is None:
        for n, p in procs.items():
            rss[n] = max(rss.get(n, 0), _peak_rss_kb(p.pid))
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            break
        time.sleep(0.02)
