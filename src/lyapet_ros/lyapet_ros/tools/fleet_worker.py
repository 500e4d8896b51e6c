"""One worker process of ``lyapet fleet`` (``python -m lyapet_ros.tools.fleet_worker SPEC``).

The spec names the nodes this worker runs, as ``[k, role]`` pairs (role ``plant``,
``monitor`` or ``meter`` of vehicle ``k``): on one machine a worker runs whole vehicles;
across the hosts of a test bed a vehicle's plant and meter are on one host and its monitor
on the next (:func:`~lyapet_ros.tools.fleet.placement`). All of a worker's nodes share one
rclpy Context and one executor, and its plants one realtime clock
(:class:`~lyapet_plant_sim.node.shared_tick.SharedTick`): they start together once all
have u0 in force, and each tick publishes every plant's sample, so that the worker wakes
once a period instead of once per vehicle (2.3-2.4 % of a core per vehicle at N = 40
instead of 3.3-3.5 %, measured over the whole wall time, set-up included). The worker is
done when its plants are done and its meters finished; with a ``stop_file`` in the spec
(across hosts: its monitors may still serve another host's plants) it then spins on until
that file exists.

Before it spins, what the set-up made is frozen out of the garbage collector
(``gc.freeze``): a full collection scanned it all, a 35-45 ms pause of every vehicle with
25 vehicles in a worker, measured.

About once a second it writes its vehicles' pace to ``status``
(:mod:`~lyapet_ros.tools.fleet_watch`, with ``done``); at the end it writes, to ``out``,
a summary per vehicle whose plant it ran, the controls each of its monitors published,
and its CPU time and peak RSS.
"""
from __future__ import annotations

import gc
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.task import Future

from lyapet_plant_sim.core.numerics import one_thread
from lyapet_plant_sim.node.node_options import node_options
from lyapet_plant_sim.node.parameters import init
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_plant_sim.node.shared_tick import SharedTick
from lyapet_ros.core.dds_report import to_json
from lyapet_ros.core.delay import actuation_of
from lyapet_ros.nodes.traffic_meter import TrafficMeter
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.tools import interrupt
from lyapet_ros.tools.fleet_watch import worker_status, write_status
from lyapet_ros.tools.runner import RunError, make_executor

__all__ = ["worker_main", "vehicle_x0", "SPREAD", "STATUS_EVERY_S"]

SPREAD = 0.2                          # x0 entries vary by up to +-20 % between vehicles
STATUS_EVERY_S = 1.0                  # a worker writes its vehicles' pace this often
_NODES = {"meter": TrafficMeter, "monitor": TriggerMonitor, "plant": PlantSim}


def vehicle_x0(x0: list[float], k: int, seed: int) -> list[float]:
    """Vehicle ``k``'s initial state (k = 1 is the scenario's own): every entry scaled by
    a factor in [1 - SPREAD, 1 + SPREAD] drawn from ``default_rng([seed, k])``."""
    if k == 1:
        return [float(v) for v in x0]
    u = np.random.default_rng([seed, k]).uniform(-1.0, 1.0, len(x0))
    return [float(v) for v in np.asarray(x0, dtype=float) * (1.0 + SPREAD * u)]


def _vehicle_summary(k: int, x0: list[float], plant: PlantSim, meter: TrafficMeter) -> dict:
    """What the plant and the meter of vehicle ``k`` say (its monitor's count is added by
    the parent, from whichever worker ran it)."""
    res = meter.result()
    stats = plant.stats()
    pacing = stats.pacing or {}
    act = actuation_of(res.event_times, stats.actuation, plant.run.delay_bound)
    delays = act.delays(res.event_times)
    return {"name": f"car{k}", "index": k, "namespace": f"/car{k}", "x0": x0,
            "status": res.status, "failure": res.dds.failure, "n_events": res.n_events,
            "event_times": list(res.event_times), "tally_complete": res.dds.tally_complete,
            "messages": to_json(res.dds.messages),
            "samples_published": plant.samples_published, "resends": plant.resends,
            "late_samples": pacing.get("late_samples", 0),
            "achieved_real_time_factor": pacing.get("achieved_real_time_factor"),
            "certificate_held": bool(res.certificate_held), "bound_held": bool(res.bound_ok),
            "worst_v_over_bound": res.max_ratio,
            "rate_max_ratio": None if res.rate is None else res.rate.max_ratio,
            "second_sessions": res.dds.second_sessions, "foreign": res.dds.foreign,
            # overload shows up as delay: when each control took effect after its stamp
            "actuation_delays_s": [float(d) for d in delays[np.isfinite(delays)]],
            "late_controls": act.late_controls,
            "callback_errors": {"plant": dict(plant.callback_errors),
                                "meter": dict(meter.callback_errors)}}


def _build(spec: dict, ctx: Context) -> tuple[dict[tuple[int, str], object], SharedTick]:
    """The worker's nodes by (vehicle, role), meters first (they must not miss a state),
    and its plants' shared tick."""
    remap = ["--ros-args", "-r", "/diagnostics:=diagnostics"]
    nodes = {}
    order = {"meter": 0, "monitor": 1, "plant": 2}
    tick = SharedTick(spec["tick_period"], sum(r == "plant" for _, r in spec["roles"]),
                      start_file=spec.get("start_file"))
    for k, role in sorted(spec["roles"], key=lambda r: (r[0], order[r[1]])):
        x0 = vehicle_x0(spec["x0"], k, spec["seed"])
        opts = node_options(spec["wire"])                       # wire: lean's nodes
        overrides = [Parameter("x0", value=x0), *opts.pop("parameter_overrides", [])]
        if role == "plant":
            opts["ticker"] = tick
        nodes[(k, role)] = _NODES[role](context=ctx, namespace=f"/car{k}", cli_args=remap,
                                        parameter_overrides=overrides, **opts)
    return nodes, tick


def _spin(spec: dict, nodes: dict, tick: SharedTick, ctx: Context) -> dict:
    """Spin the nodes until done (and, with a stop file, until it exists); the status says
    at once when the plants are all ready to start (``ready``) and when they are done.
    Returns the process's CPU and wall seconds from the plants' start to their end (to
    within the 50 ms of the check; None without plants)."""
    running = {"run_cpu_s": None, "run_wall_s": None}
    if not nodes:
        return running
    plants = [n for (_, r), n in nodes.items() if r == "plant"]
    meters = [n for (_, r), n in nodes.items() if r == "meter"]
    stop = Path(spec["stop_file"]) if spec.get("stop_file") else None
    executor = make_executor(spec["executor"], ctx)
    for node in nodes.values():
        executor.add_node(node)
    done, said, was = Future(), [-STATUS_EVERY_S], [(False, False)]
    started: list = []                  # (CPU, wall) when the plants' clocks started

    def check() -> None:
        local = all(p.done for p in plants) and all(m.finished for m in meters)
        if plants and tick.started and not started:
            started.append((time.process_time(), time.monotonic()))
        if started and running["run_cpu_s"] is None and all(p.done for p in plants):
            running["run_cpu_s"] = time.process_time() - started[0][0]
            running["run_wall_s"] = time.monotonic() - started[0][1]
        now = (local, tick.ready)
        if time.monotonic() - said[0] >= STATUS_EVERY_S or now != was[0]:
            said[0], was[0] = time.monotonic(), now     # (ready, done: said at once)
            h, bound = (plants[0].run.sample_period, plants[0].run.delay_bound) if (
                plants) else (0.0, 0.0)
            write_status(spec["status"], {**worker_status(plants, h, bound), "done": local,
                                          "ready": tick.ready})
        if not done.done() and (interrupt.requested() or local and (
                stop is None or stop.exists())):
            done.set_result(True)
    next(iter(nodes.values())).create_timer(0.05, check)
    deadline = time.monotonic() + spec["timeout"]
    while not done.done() and time.monotonic() < deadline:
        with interrupt.deferred():
            executor.spin_until_future_complete(done, timeout_sec=0.5)
        interrupt.raise_if_requested()
    if not done.done():
        raise RunError("the fleet did not finish in time")
    return running


def worker_main(spec_path: str) -> int:
    """One worker: build its nodes in one Context, spin them on one executor until done,
    write the summaries."""
    spec = json.loads(Path(spec_path).read_text())
    interrupt.install()
    ctx = Context()
    init(spec["args"], context=ctx)
    nodes: dict = {}
    with one_thread():
        try:
            nodes, tick = _build(spec, ctx)
            # what the set-up made lives as long as the run: out of the collector's sight,
            # so that no full collection (35-45 ms with 25 vehicles) stalls every vehicle
            gc.collect()
            gc.freeze()
            running = _spin(spec, nodes, tick, ctx)
            usage = resource.getrusage(resource.RUSAGE_SELF)
            out = {"vehicles": [_vehicle_summary(k, vehicle_x0(spec["x0"], k, spec["seed"]),
                                                 n, nodes[(k, "meter")])
                                for (k, r), n in nodes.items() if r == "plant"],
                   "monitors": {str(k): {"published": n.published,
                                         "callback_errors": dict(n.callback_errors)}
                                for (k, r), n in nodes.items() if r == "monitor"},
                   "cpu_s": usage.ru_utime + usage.ru_stime, **running,
                   "peak_rss_kb": usage.ru_maxrss}
            Path(spec["out"]).write_text(json.dumps(out))
        finally:
            for node in nodes.values():
                node.destroy_node()
            ctx.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1]))
