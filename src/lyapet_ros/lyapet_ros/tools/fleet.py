"""``lyapet fleet``: N vehicles, each a plant_sim / trigger_monitor / traffic_meter trio in
its own ROS namespace (``/car1`` ... ``/carN``), on one DDS domain, in realtime.

The vehicles are spread round-robin over a few worker processes (``python -m
lyapet_ros.tools.fleet SPEC``), each with one rclpy Context and one executor for all of
its nodes, so N vehicles do not mean N interpreters. Every node reads the scenario's params
file; a vehicle's own initial state comes in as a constructor parameter override, and its
``/diagnostics`` is remapped into its namespace (the plant's run record and the health
records stay per vehicle). ``/clock`` is off: N plants would fight over one sim time. One
key authenticates the fleet; a vehicle's messages are signed with their full topic name,
so one vehicle's state replayed on another's topic is refused.

Each worker writes its vehicles' summaries and its CPU time as JSON; :func:`run_fleet`
joins them into the report (:func:`fleet_report`).
"""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.task import Future

from lyapet_plant_sim.core.numerics import one_thread, percentiles
from lyapet_plant_sim.core.process import child_setup
from lyapet_plant_sim.node.node_options import node_options
from lyapet_plant_sim.node.parameters import init
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_ros.core.dds_report import to_json
from lyapet_ros.core.delay import actuation_of
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import Scenario
from lyapet_ros.tools import interrupt
from lyapet_ros.tools.fleet_watch import LATE_TARGET, FleetWatch, worker_status, write_status
from lyapet_ros.tools.runner import RunError, RunOptions, make_executor, ros_arguments, run_key

__all__ = ["FleetOptions", "vehicle_x0", "run_fleet", "fleet_report", "worker_main"]

SPREAD = 0.2                          # x0 entries vary by up to +-20 % between vehicles
STATUS_EVERY_S = 1.0                  # a worker writes its vehicles' pace this often


@dataclass(frozen=True)
class FleetOptions:
    """How to run a fleet."""

    vehicles: int = 5
    processes: int = 2                # worker processes (the vehicles spread over them)
    seed: int = 0                     # the initial states' generator
    timeout: float = 900.0            # wall seconds before giving up
    executor: str = "events"


def vehicle_x0(x0: list[float], k: int, seed: int) -> list[float]:
    """Vehicle ``k``'s initial state (k = 1 is the scenario's own): every entry scaled by
    a factor in [1 - SPREAD, 1 + SPREAD] drawn from ``default_rng([seed, k])``."""
    if k == 1:
        return [float(v) for v in x0]
    u = np.random.default_rng([seed, k]).uniform(-1.0, 1.0, len(x0))
    return [float(v) for v in np.asarray(x0, dtype=float) * (1.0 + SPREAD * u)]


def _overrides(scenario: Scenario, options: RunOptions) -> dict:
    return {"scenario": scenario.name, "wait_for_subscribers": 2, "clock_mode": "realtime",
            "publish_clock": False, **scenario.ros_overrides(), **options.overrides}


def run_fleet(scenario: Scenario, fleet: FleetOptions,
              options: RunOptions = RunOptions(), progress: TextIO | None = None) -> dict:
    """Run the fleet; return :func:`fleet_report`. ``progress`` (e.g. ``sys.stderr``) is
    told at once when the fleet falls behind real time.

    Raises
    ------
    RunError
        When a worker fails or the fleet does not finish within ``fleet.timeout``.
    """
    n_proc = max(1, min(fleet.processes, fleet.vehicles))
    with run_key(options) as keyed, tempfile.TemporaryDirectory(prefix="lyapet-fleet-") as d:
        tmp = Path(d)
        args = ros_arguments(scenario, _overrides(scenario, keyed))
        procs = []
        wall0 = time.monotonic()
        try:
            for w in range(n_proc):
                cars = list(range(w + 1, fleet.vehicles + 1, n_proc))
                spec = {"args": args, "x0": scenario.run.x0, "seed": fleet.seed,
                        "vehicles": cars, "timeout": fleet.timeout,
                        "executor": fleet.executor, "wire": scenario.run.wire,
                        "out": str(tmp / f"w{w}.json"),
                        "status": str(tmp / f"w{w}.status.json")}
                (tmp / f"w{w}.spec.json").write_text(json.dumps(spec))
                err = open(tmp / f"w{w}.stderr", "w")
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "lyapet_ros.tools.fleet", str(tmp / f"w{w}.spec.json")],
                    stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, **keyed.env},
                    preexec_fn=child_setup()))
                err.close()
            watch = _wait(procs, tmp, wall0 + fleet.timeout + 30, fleet, progress)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
                    try:
                        p.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
        wall = time.monotonic() - wall0
        workers = [json.loads((tmp / f"w{w}.json").read_text()) for w in range(n_proc)]
    return fleet_report(scenario, fleet, workers, wall, watch.fell_behind)


def _wait(procs: list, tmp: Path, deadline: float, fleet: FleetOptions,
          progress: TextIO | None) -> FleetWatch:
    """Wait for every worker (a failure or the deadline raises :class:`RunError`), reading
    their status files meanwhile: the first time the fleet falls behind, it is said on
    ``progress`` at once (:mod:`.fleet_watch`)."""
    watch = FleetWatch([tmp / f"w{w}.status.json" for w in range(len(procs))])
    while True:
        text = watch.poll()
        if text is not None and progress is not None:
            print(f"lyapet fleet: {text}: {fleet.vehicles} vehicles on {len(procs)} "
                  f"processes do not keep real time (fewer vehicles, more --processes, or "
                  f"a real-time factor below 1)", file=progress, flush=True)
        running = False
        for w, p in enumerate(procs):
            rc = p.poll()
            if rc is None:
                running = True
            elif rc != 0:
                raise RunError(f"fleet worker {w} exited with {rc}: "
                               f"{_tail(tmp / f'w{w}.stderr')}")
        if not running:
            return watch
        if time.monotonic() > deadline:
            w = next(i for i, p in enumerate(procs) if p.poll() is None)
            raise RunError(f"fleet worker {w} did not finish in time: "
                           f"{_tail(tmp / f'w{w}.stderr')}")
        time.sleep(0.2)       # the parent's own wall-clock poll (it runs no ROS loop)


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text()[-n:].strip()
    except OSError:
        return "(no output)"


def fleet_report(scenario: Scenario, fleet: FleetOptions, workers: list[dict],
                 wall_s: float, fell_behind: str | None = None) -> dict:
    """The fleet's report: every vehicle, and the aggregate against a periodic fleet;
    ``kept_up`` is whether the late fraction stayed under the target and no control
    acted more than a period late, ``fell_behind`` what was said while it ran."""
    cars = sorted((c for w in workers for c in w["vehicles"]), key=lambda c: c["index"])
    run = scenario.run
    h, t_end, n = run.sample_period, run.t_end, len(cars)
    controls = sum(c["messages"]["control"] for c in cars)
    states = sum(c["messages"]["state"] for c in cars)
    samples = sum(c["samples_published"] for c in cars)
    late = sum(c["late_samples"] for c in cars)
    delays = [d for c in cars for d in c["actuation_delays_s"]]
    cpu = sum(w["cpu_s"] for w in workers)
    return {
        "scenario": scenario.name, "strategy": scenario.monitor.strategy, "vehicles": cars,
        "aggregate": {
            "n_vehicles": n, "processes": len(workers), "t_end": t_end, "sample_period": h,
            "real_time_factor": run.real_time_factor, "wall_time_s": wall_s,
            "control_messages": controls, "state_messages": states,
            "control_per_s": controls / t_end, "state_per_s": states / t_end,
            "periodic_control_per_s": n / h,
            "control_fraction_of_periodic": controls / samples if samples else None,
            "late_samples": late, "samples_published": samples,
            "late_fraction": late / samples if samples else None,
            "kept_up": (samples > 0 and late < LATE_TARGET * samples
                        and max(delays, default=0.0) <= h + run.delay_bound),
            "fell_behind": fell_behind,
            "actuation_delay_s": percentiles(delays), "delay_bound": run.delay_bound,
            "late_controls": sum(c["late_controls"] for c in cars),
            "worst_v_over_bound": max(c["worst_v_over_bound"] for c in cars) if cars else None,
            "all_certificates_held": all(c["certificate_held"] for c in cars),
            "all_tallies_closed": all(c["tally_complete"] for c in cars),
            "cpu_s": cpu, "cpu_per_vehicle": cpu / wall_s / n if n and wall_s > 0 else None,
            "peak_rss_kb": {f"worker{i}": w["peak_rss_kb"] for i, w in enumerate(workers)}}}


# -- the worker process ------------------------------------------------------------------
def _vehicle_summary(k: int, x0: list[float], plant, monitor, meter) -> dict:
    res = meter.result()
    stats = plant.stats()
    pacing = stats.pacing or {}
    act = actuation_of(res.event_times, stats.actuation, plant.run.delay_bound)
    delays = act.delays(res.event_times)
    return {"name": f"car{k}", "index": k, "namespace": f"/car{k}", "x0": x0,
            "status": res.status, "n_events": res.n_events,
            "event_times": list(res.event_times), "tally_complete": res.dds.tally_complete,
            "messages": to_json(res.dds.messages), "monitor_published": monitor.published,
            "samples_published": plant.samples_published,
            "late_samples": pacing.get("late_samples", 0),
            "achieved_real_time_factor": pacing.get("achieved_real_time_factor"),
            "certificate_held": bool(res.bound_ok), "worst_v_over_bound": res.max_ratio,
            "second_sessions": res.dds.second_sessions, "foreign": res.dds.foreign,
            # overload shows up as delay: when each control took effect after its stamp
            "actuation_delays_s": [float(d) for d in delays[np.isfinite(delays)]],
            "late_controls": act.late_controls}


def worker_main(spec_path: str) -> int:
    """One worker: build its vehicles' nodes in one Context, spin them on one executor
    until every plant is done and every meter finished, write the summaries."""
    spec = json.loads(Path(spec_path).read_text())
    interrupt.install()
    ctx = Context()
    init(spec["args"], context=ctx)
    remap = ["--ros-args", "-r", "/diagnostics:=diagnostics"]
    trios, nodes = [], []
    with one_thread():
        try:
            for k in spec["vehicles"]:
                x0 = vehicle_x0(spec["x0"], k, spec["seed"])
                opts = node_options(spec["wire"])               # wire: lean's nodes
                kw = {"context": ctx, "namespace": f"/car{k}", "cli_args": remap, **opts,
                      "parameter_overrides": [Parameter("x0", value=x0),
                                              *opts.get("parameter_overrides", [])]}
                meter, monitor, plant = TrafficMeter(**kw), TriggerMonitor(**kw), PlantSim(**kw)
                trios.append((k, x0, plant, monitor, meter))
                nodes += [plant, monitor, meter]
            executor = make_executor(spec["executor"], ctx)
            for node in nodes:
                executor.add_node(node)
            done = Future()

            plants = [p for _, _, p, _, _ in trios]
            said = [time.monotonic()]

            def check() -> None:
                if not done.done() and (interrupt.requested() or all(
                        p.done and m.finished for _, _, p, _, m in trios)):
                    done.set_result(True)
                if time.monotonic() - said[0] >= STATUS_EVERY_S:      # the pace so far
                    said[0] = time.monotonic()
                    write_status(spec["status"], worker_status(
                        plants, plants[0].run.sample_period, plants[0].run.delay_bound))
            nodes[0].create_timer(0.05, check)
            deadline = time.monotonic() + spec["timeout"]
            while not done.done() and time.monotonic() < deadline:
                with interrupt.deferred():
                    executor.spin_until_future_complete(done, timeout_sec=0.5)
                interrupt.raise_if_requested()
            if not done.done():
                raise RunError("the fleet did not finish in time")
            usage = resource.getrusage(resource.RUSAGE_SELF)
            out = {"vehicles": [_vehicle_summary(k, x0, p, mon, m)
                                for k, x0, p, mon, m in trios],
                   "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_kb": usage.ru_maxrss}
            Path(spec["out"]).write_text(json.dumps(out))
        finally:
            for node in nodes:
                node.destroy_node()
            ctx.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1]))
