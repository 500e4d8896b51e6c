"""``lyapet fleet``: N vehicles, each a plant_sim / trigger_monitor / traffic_meter trio in
its own ROS namespace (``/car1`` ... ``/carN``), on one DDS domain, in realtime.

The vehicles are spread round-robin over a few worker processes
(:mod:`~lyapet_ros.tools.fleet_worker`), each with one rclpy Context and one executor for
all of its nodes, so N vehicles do not mean N interpreters. Every node reads the scenario's
params file; a vehicle's own initial state comes in as a constructor parameter override,
and its ``/diagnostics`` is remapped into its namespace (the plant's run record and the
health records stay per vehicle). ``/clock`` is off: N plants would fight over one sim
time. One key authenticates the fleet; a vehicle's messages are signed with their full
topic name, so one vehicle's state replayed on another's topic is refused.

``--hosts K`` places the workers on the K hosts of a test bed (network namespaces on a
bridge, UDPv4, :mod:`lyapet_ros.net.netbed`), one worker per host, the plant and meter of
vehicle k on host ((k - 1) mod K) + 1 and its monitor on the next host, so that every
state and control crosses a link; each host's egress is captured and its bytes reported
per topic group.

Each worker writes its vehicles' summaries and its CPU time as JSON; :func:`run_fleet`
joins them into the report (:func:`fleet_report`).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from lyapet_plant_sim.core.numerics import percentiles
from lyapet_plant_sim.core.process import child_setup, private_prefix
from lyapet_ros.net.capture import Capture
from lyapet_ros.net.netbed import NetBed, NetConfig, fleet_hosts
from lyapet_ros.offline.scenario import Scenario
from lyapet_ros.tools.fleet_watch import FleetWatch, too_delayed, too_late
from lyapet_ros.tools.fleet_worker import SPREAD, vehicle_x0
from lyapet_ros.tools.runner import RunError, RunOptions, ros_arguments, run_key

__all__ = ["FleetOptions", "vehicle_x0", "placement", "run_fleet", "fleet_report",
           "topic_group", "SPREAD"]

ROLES = ("meter", "monitor", "plant")


@dataclass(frozen=True)
class FleetOptions:
    """How to run a fleet."""

    vehicles: int = 5
    processes: int = 2                # worker processes (the vehicles spread over them)
    seed: int = 0                     # the initial states' generator
    timeout: float = 900.0            # wall seconds before giving up
    executor: str = "events"
    hosts: int = 0                    # test-bed hosts (0: the workers on this machine)
    net: NetConfig = NetConfig()      # the bed's links (every host's egress alike)
    capture: bool = True              # capture each bed host's egress (wire bytes)


def placement(vehicles: int, workers: int, hosts: bool = False) -> list[list]:
    """The ``[k, role]`` pairs of each worker: whole vehicles round-robin; with ``hosts``
    (one worker per host) the plant and meter of vehicle k on worker (k - 1) mod K and its
    monitor on worker k mod K."""
    out: list[list] = [[] for _ in range(workers)]
    for k in range(1, vehicles + 1):
        w = (k - 1) % workers
        for role in ROLES:
            out[(w + 1) % workers if hosts and role == "monitor" else w].append([k, role])
    return out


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
    n_proc = fleet.hosts or max(1, min(fleet.processes, fleet.vehicles))
    with ExitStack() as stack:
        keyed = stack.enter_context(run_key(options))
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(
            prefix=private_prefix("fleet"))))     # (a SIGKILL's is removed by the next run)
        bed = cap = None
        if fleet.hosts:
            bed = stack.enter_context(NetBed(fleet.net, hosts=fleet_hosts(fleet.hosts)))
            if fleet.capture:
                cap = Capture(bed, bed.dir)
                cap.start()
        specs = _specs(scenario, fleet, keyed, tmp, n_proc)
        env = {**os.environ, **keyed.env, **(bed.env if bed else {})}
        prefixes = [bed.prefix(h) for h in bed.hosts] if bed else [[]] * n_proc
        wall0 = time.monotonic()
        watch = _run_workers(specs, tmp, env, prefixes, wall0 + fleet.timeout + 30,
                             lambda text: _say(progress, text, fleet, n_proc))
        wall = time.monotonic() - wall0
        workers = [json.loads((tmp / f"w{w}.json").read_text()) for w in range(n_proc)]
        where = {"net": bed.describe(), "wire": cap.report() if cap else None} if bed else {}
    return fleet_report(scenario, fleet, workers, wall, watch.fell_behind, **where)


def _specs(scenario: Scenario, fleet: FleetOptions, keyed: RunOptions, tmp: Path,
           n_proc: int) -> list[dict]:
    args = ros_arguments(scenario, _overrides(scenario, keyed))
    return [{"args": args, "x0": scenario.run.x0, "seed": fleet.seed, "roles": roles,
             "timeout": fleet.timeout, "executor": fleet.executor,
             "wire": scenario.run.wire, "out": str(tmp / f"w{w}.json"),
             "tick_period": scenario.run.sample_period / scenario.run.real_time_factor,
             "start_file": str(tmp / "start"),
             "status": str(tmp / f"w{w}.status.json"),
             "stop_file": str(tmp / "stop") if fleet.hosts else None}
            for w, roles in enumerate(placement(fleet.vehicles, n_proc, bool(fleet.hosts)))]


def _say(progress: TextIO | None, text: str, fleet: FleetOptions, n_proc: int) -> None:
    if progress is not None:
        print(f"lyapet fleet: {text}: {fleet.vehicles} vehicles on {n_proc} processes do "
              f"not keep real time (fewer vehicles, more --processes, or a real-time factor "
              f"below 1)", file=progress, flush=True)


def _run_workers(specs: list[dict], tmp: Path, env: dict, prefixes: list[list],
                 deadline: float, say: Callable[[str], None]) -> FleetWatch:
    """Start one process per spec and wait for all (see :func:`_wait`); stop what still
    runs on any exit."""
    procs = []
    try:
        for w, spec in enumerate(specs):
            path = tmp / f"w{w}.spec.json"
            path.write_text(json.dumps(spec))
            with open(tmp / f"w{w}.stderr", "w") as err:
                procs.append(subprocess.Popen(
                    [*prefixes[w], sys.executable, "-m", "lyapet_ros.tools.fleet_worker",
                     str(path)], stdout=subprocess.DEVNULL, stderr=err, env=env,
                    preexec_fn=child_setup()))
        return _wait(procs, tmp, deadline, say, specs[0]["stop_file"])
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _wait(procs: list, tmp: Path, deadline: float, say: Callable[[str], None],
          stop_file: str | None) -> FleetWatch:
    """Wait for every worker (a failure or the deadline raises :class:`RunError`), reading
    their status files meanwhile: once every worker's plants are ready, the start file is
    made (all clocks start together); the first time the fleet falls behind, ``say`` is
    told at once (:mod:`.fleet_watch`); with a ``stop_file``, it is made once every worker
    is done (across hosts a worker's monitors serve another host's plants till then)."""
    watch = FleetWatch([tmp / f"w{w}.status.json" for w in range(len(procs))])
    start = tmp / "start"
    while True:
        if not start.exists() and watch.all_ready():
            start.touch()                 # every worker's plants start their clocks now
        text = watch.poll()
        if text is not None:
            say(text)
        if stop_file is not None and watch.all_done():
            Path(stop_file).touch()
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


def topic_group(topic: str) -> str:
    """A topic's group across vehicles: ``/car7/state`` is ``state``."""
    return topic.rsplit("/", 1)[-1] or topic


def _hosts_wire(wire: dict | None, placed: list[list], hosts: tuple) -> dict:
    """Per bed host: its worker's nodes and (captured) the bytes its egress carried per
    topic group."""
    out = {}
    for w, host in enumerate(hosts):
        st = wire["capture"]["hosts"].get(host, {}) if wire else {}
        groups: dict[str, int] = {}
        for topic, b in st.get("topics", {}).items():
            groups[topic_group(topic)] = groups.get(topic_group(topic), 0) + b
        out[host] = {"bytes": st.get("bytes"), "frames": st.get("frames"),
                     "topic_groups": dict(sorted(groups.items(), key=lambda kv: -kv[1])),
                     "nodes": {r: sum(1 for _, role in placed[w] if role == r)
                               for r in ROLES}}
    return out


def _cpu(workers: list[dict], wall_s: float, n: int) -> dict:
    """The workers' CPU seconds, and per vehicle the cores busy while the plants ran (the
    set-up and the tear-down left out) and over the whole wall time."""
    cpu = sum(w["cpu_s"] for w in workers)
    busy = [w["run_cpu_s"] / w["run_wall_s"] for w in workers
            if w.get("run_cpu_s") is not None and w["run_wall_s"] > 0]
    return {"cpu_s": cpu, "cpu_per_vehicle": sum(busy) / n if n and busy else None,
            "cpu_per_vehicle_with_setup": cpu / wall_s / n if n and wall_s > 0 else None}


def _certificates(cars: list[dict]) -> dict:
    """The fleet's certificates: the worst V/bound from t0, the worst ratio of the rate on
    every interval, and whether every vehicle's held (both)."""
    return {"worst_v_over_bound": max((c["worst_v_over_bound"] for c in cars), default=None),
            "worst_rate_ratio": max((c["rate_max_ratio"] for c in cars
                                     if c.get("rate_max_ratio") is not None), default=None),
            "all_certificates_held": all(c["certificate_held"] for c in cars)}


def fleet_report(scenario: Scenario, fleet: FleetOptions, workers: list[dict],
                 wall_s: float, fell_behind: str | None = None, net: dict | None = None,
                 wire: dict | None = None) -> dict:
    """The fleet's report: every vehicle, and the aggregate against a periodic fleet;
    ``kept_up`` is whether the late fraction stayed under the target and no control
    acted more than a period late, ``fell_behind`` what was said while it ran; across
    hosts, where each vehicle's nodes ran and each host's wire bytes per topic group."""
    monitors = {int(k): (m["published"], m["callback_errors"]) for w in workers
                for k, m in w.get("monitors", {}).items()}
    placed = placement(fleet.vehicles, len(workers), bool(fleet.hosts))
    hosts = fleet_hosts(fleet.hosts) if fleet.hosts else None
    cars = sorted((c for w in workers for c in w["vehicles"]), key=lambda c: c["index"])
    for c in cars:
        c["monitor_published"], errors = monitors.get(c["index"], (None, {}))
        c["callback_errors"]["monitor"] = errors
        if hosts:
            c["hosts"] = {role: hosts[w] for w, roles in enumerate(placed)
                          for k, role in roles if k == c["index"]}
    run = scenario.run
    h, t_end, n = run.sample_period, run.t_end, len(cars)
    controls = sum(c["messages"]["control"] for c in cars)
    samples = sum(c["samples_published"] for c in cars)
    late = sum(c["late_samples"] for c in cars)
    delays = [d for c in cars for d in c["actuation_delays_s"]]
    report = {"scenario": scenario.name, "strategy": scenario.monitor.strategy,
              "vehicles": cars, "aggregate": {
                  "n_vehicles": n, "processes": len(workers), "hosts": fleet.hosts or None,
                  "t_end": t_end, "sample_period": h,
                  "real_time_factor": run.real_time_factor, "wall_time_s": wall_s,
                  "control_messages": controls,
                  "state_messages": sum(c["messages"]["state"] for c in cars),
                  "control_per_s": controls / t_end,
                  "state_per_s": sum(c["messages"]["state"] for c in cars) / t_end,
                  "periodic_control_per_s": n / h,
                  "control_fraction_of_periodic": controls / samples if samples else None,
                  "late_samples": late, "samples_published": samples,
                  "late_fraction": late / samples if samples else None,
                  "kept_up": samples > 0 and not too_late(samples, late) and not
                  too_delayed(max(delays, default=0.0), h, run.delay_bound),
                  "fell_behind": fell_behind,
                  "actuation_delay_s": percentiles(delays), "delay_bound": run.delay_bound,
                  "late_controls": sum(c["late_controls"] for c in cars),
                  **_certificates(cars),
                  "all_tallies_closed": all(c["tally_complete"] for c in cars),
                  # every sample each plant was to publish, every control and event record
                  "all_complete": bool(cars) and all(c["status"] == "complete" for c in cars),
                  "failed": {c["name"]: c["failure"] for c in cars if c["status"] == "failed"},
                  "callback_errors": {f"{c['namespace']}/{role}": e for c in cars
                                      for role, e in c["callback_errors"].items() if e},
                  **_cpu(workers, wall_s, n),
                  "peak_rss_kb": {f"worker{i}": w["peak_rss_kb"]
                                  for i, w in enumerate(workers)}}}
    if hosts:
        report["net"], report["hosts_wire"] = net, _hosts_wire(wire, placed, hosts)
        report["wire"] = wire                 # per topic, all hosts' egress (None: no capture)
    return report
