"""The launch-free runner behind ``lyapet run``: plant_sim, trigger_monitor and
traffic_meter over DDS, in one process on one executor or as three OS processes.

Both forms pass the scenario file with ``--ros-args --params-file CONFIG`` (plus
``-p name:=value`` overrides), exactly as ``ros2 run`` would. The run ends when the plant
has published its last sample and the traffic meter has every control and event record
of it; the report then carries the DDS measurements.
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .report import format_table
from .scenario import Scenario

__all__ = ["RunOptions", "RunError", "run_dds", "ros_arguments", "compare_with_reference",
           "format_comparison"]


class RunError(RuntimeError):
    """The DDS run did not complete (timeout, a node process failed)."""


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario over DDS."""

    processes: bool = False
    timeout: float = 600.0                     # wall seconds before giving up
    domain_id: int | None = None               # None: ROS_DOMAIN_ID from the environment
    overrides: dict = field(default_factory=dict)   # -p name:=value for every node
    executor: str = "single"                   # "single" (SingleThreadedExecutor) or "events"
    progress: bool = False                     # print sim time / events / RTF to stderr
    relay: dict | None = None                  # lossy_relay parameters (loss, delay, seed)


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
    return str(v)


def _overrides(scenario: Scenario, options: RunOptions) -> dict:
    base = {"scenario": scenario.name, "wait_for_subscribers": 2}
    base.update(options.overrides)
    return base


def run_dds(scenario: Scenario, options: RunOptions = RunOptions()) -> dict:
    """Run the three nodes on ``scenario``; return the traffic meter's report.

    Raises
    ------
    RunError
        If the run does not complete within ``options.timeout`` or a node fails.
    """
    if options.processes:
        return _run_processes(scenario, options)
    return _run_in_process(scenario, options)


def _run_in_process(scenario: Scenario, options: RunOptions) -> dict:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from lyapet_plant_sim.plant_sim_node import PlantSim

    from .traffic_meter_node import TrafficMeter
    from .traffic_stats import percentiles
    from .trigger_monitor_node import TriggerMonitor

    ctx = Context()
    kw = {} if options.domain_id is None else {"domain_id": options.domain_id}
    rclpy.init(args=ros_arguments(scenario, _overrides(scenario, options)), context=ctx, **kw)
    nodes, executor = [], None
    try:
        mon_args, plant_args = relay_remaps(options.relay is not None)
        meter = TrafficMeter(context=ctx)
        monitor = TriggerMonitor(context=ctx, cli_args=mon_args)
        plant = PlantSim(context=ctx, cli_args=plant_args)
        nodes = [plant, monitor, meter]   # executor order: the control path first
        relay = None
        if options.relay is not None:
            from .lossy_relay_node import LossyRelay
            relay = LossyRelay(context=ctx, parameter_overrides=_params(options.relay))
            nodes.insert(1, relay)
        if options.executor == "events":
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor(context=ctx)
        else:
            executor = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        wall0 = time.monotonic()
        deadline = wall0 + options.timeout
        next_progress = wall0 + 2.0
        while not (plant.done and meter.complete):
            if options.progress and time.monotonic() > next_progress:
                next_progress += 0.5
                t_sim = plant.t_of(max(plant.k, 0))
                rtf = t_sim / (time.monotonic() - wall0)
                sys.stderr.write(f"\rsim t = {t_sim:8.2f} / {plant.config.t_end:g} s  events "
                                 f"{monitor.published:6d}  real-time factor {rtf:6.1f}  ")
                sys.stderr.flush()
            if time.monotonic() > deadline:
                raise RunError(f"DDS run of {scenario.name} not complete after "
                               f"{options.timeout:g} s (plant at sample {plant.k} of "
                               f"{plant.K}, meter has {len(meter.controls)} controls)")
            executor.spin_once(timeout_sec=0.05)
        wall = time.monotonic() - wall0
        if options.progress and wall > 2.0:
            sys.stderr.write("\n")
        meter.close_recorder()
        report = meter.report()
        report["wall_time_s"] = wall
        report["samples_per_wall_s"] = plant.samples_published / wall if wall > 0 else None
        report["nodes"] = {
            "plant_sim": {"samples_published": plant.samples_published,
                          "controls_applied": plant.controls_applied,
                          "controls_rejected": dict(plant.controls_rejected),
                          "controls_held": plant.controls_held,
                          "sim_lag_s": percentiles(plant.control_lags)},
            "trigger_monitor": {"published": monitor.published, "samples": monitor.samples,
                                "rejected": dict(monitor.rejected), "resets": monitor.resets,
                                "dwell_violations": monitor.dwell_violations,
                                "certificate_violations": monitor.certificate_violations},
        }
        if relay is not None:
            report["nodes"]["lossy_relay"] = {**options.relay, "dropped": relay.dropped,
                                              "forwarded": relay.forwarded,
                                              "delivered": relay.delivered}
        return report
    finally:
        for n in nodes:
            if executor is not None:
                executor.remove_node(n)
            n.destroy_node()
        if executor is not None:
            executor.shutdown()
        ctx.try_shutdown()


def relay_remaps(relay: bool) -> tuple[list[str] | None, list[str] | None]:
    """Node arguments that put a lossy_relay between plant and monitor."""
    if not relay:
        return None, None
    return (["--ros-args", "-r", "state:=state_out"],
            ["--ros-args", "-r", "control:=control_out", "-r", "sim_sync:=sim_sync_out",
             "-p", "controller:=lossy_relay"])


def _params(values: dict) -> list:
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in values.items()]


def console_script(name: str) -> str:
    """Path of one of the package console scripts (next to the running interpreter)."""
    cand = Path(sys.executable).parent / name
    if cand.exists():
        return str(cand)
    found = shutil.which(name)
    if found is None:
        raise RunError(f"console script '{name}' not found (is the package installed?)")
    return found


def _run_processes(scenario: Scenario, options: RunOptions) -> dict:
    env = dict(os.environ)
    if options.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(options.domain_id)
    with tempfile.TemporaryDirectory(prefix="lyapet-run-") as tmp:
        report_path = Path(tmp) / "report.json"
        common = _overrides(scenario, options)
        meter_args = ros_arguments(scenario, {**common, "report": str(report_path),
                                              "exit_when_complete": True})
        args = ros_arguments(scenario, common)
        procs: dict[str, subprocess.Popen] = {}
        rss: dict[str, int] = {}
        try:
            for name, extra in (("traffic_meter", meter_args), ("trigger_monitor", args),
                                ("plant_sim", args)):
                # stderr to a file: a pipe nobody reads could fill up and stall the node
                err = open(Path(tmp) / f"{name}.stderr", "w+")
                procs[name] = subprocess.Popen([console_script(name), *extra], env=env,
                                               stdout=subprocess.DEVNULL, stderr=err,
                                               text=True)
                err.close()
            wall0 = time.monotonic()
            deadline = wall0 + options.timeout
            for name in ("plant_sim", "traffic_meter"):
                _wait(procs, name, deadline, Path(tmp), rss)
            procs["trigger_monitor"].send_signal(signal.SIGINT)
            wall = time.monotonic() - wall0
            _wait(procs, "trigger_monitor", time.monotonic() + 20, Path(tmp), rss)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
        if not report_path.exists():
            raise RunError("the traffic meter wrote no report")
        report = json.loads(report_path.read_text())
    report["nodes"] = {n: {"peak_rss_kb": v} for n, v in rss.items()}
    report["wall_time_s"] = wall
    return report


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


def _wait(procs: dict, name: str, deadline: float, log_dir: Path, rss: dict) -> None:
    """Wait for ``procs[name]`` to exit, polling every child's VmHWM into ``rss`` (kB)."""
    proc = procs[name]
    while True:
        for n, p in procs.items():
            rss[n] = max(rss.get(n, 0), _peak_rss_kb(p.pid))
        pid, status = os.waitpid(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            if proc.returncode not in (0, -signal.SIGINT):
                err = _tail(log_dir / f"{name}.stderr", 2000).strip()
                raise RunError(f"{name} exited with {proc.returncode}: {err}")
            return
        if time.monotonic() > deadline:
            logs = "\n".join(f"--- {n} stderr:\n" + _tail(log_dir / f"{n}.stderr")
                             for n in procs)
            raise RunError(f"{name} did not finish in time\n{logs}")
        time.sleep(0.02)


def compare_with_reference(report: dict, reference: dict) -> dict:
    """DDS controls against the offline sampled reference: counts, stamps, values."""
    a_t = np.round(np.asarray(report["event_times"]) * 1e9).astype(np.int64)
    b_t = np.round(np.asarray(reference["event_times"]) * 1e9).astype(np.int64)
    same_count = a_t.size == b_t.size
    same_stamps = same_count and bool(np.all(a_t == b_t))
    du = (float(np.max(np.abs(np.asarray(report["controls"]) - np.asarray(
        reference["controls"])))) if same_count and a_t.size else None)
    return {"same_count": same_count, "same_stamps": same_stamps, "max_abs_control_diff": du,
            "identical": bool(same_stamps and du is not None and du <= 1e-12)}


def _row(rep: dict) -> list[str]:
    ie, pm = rep["inter_event"], rep["paper_metrics"]     # run_report computed both
    f = (lambda x: "-" if x is None else f"{x:.4g}")
    dec = rep["decay"]
    return [str(rep["n_events"]), f(pm["first_event"]), f(ie["min"]), f(ie["mean"]),
            f(ie["max"]), f"{'yes' if dec['bound_ok'] else 'NO'} ({dec['max_ratio']:.6f})"]


def format_comparison(report: dict, reference: dict, check: dict | None) -> str:
    """Table of the DDS-measured traffic next to the offline reference."""
    header = ["", "control msgs", "first event [s]", "min [s]", "mean [s]", "max [s]",
              "decay bound held (worst V/bound)"]
    mode = report.get("clock_mode", "")
    rows = [[f"DDS ({mode})", *_row(report)],
            [f"offline, h = {reference['sample_period']:g} s", *_row(reference)]]
    out = [format_table(header, rows)]
    if check is not None:
        out.append("DDS controls identical to the offline reference (count, stamps, values "
                   f"to 1e-12): {'yes' if check['identical'] else 'NO'} {check}")
    lat = report.get("latency_wall_s", {})
    if lat.get("n"):
        out.append(f"state-to-control latency (wall): p50 {lat['p50'] * 1e6:.0f} us, p99 "
                   f"{lat['p99'] * 1e6:.0f} us, max {lat['max'] * 1e6:.0f} us over "
                   f"{lat['n']} controls")
    msgs = report.get("messages", {})
    if msgs.get("state"):
        out.append(f"control traffic: {msgs['control']} messages in {report['t_end']:g} s of "
                   f"sim time, {100.0 * msgs['control'] / msgs['state']:.1f}% of the "
                   f"{msgs['state']} a periodic controller at h = {report['sample_period']:g} "
                   f"s would send")
    out.append(f"messages: {msgs}; tally complete (published = received = events): "
               f"{report.get('tally_complete')}")
    return "\n".join(out)
