"""DDS benchmarks for scripts/bench: lockstep throughput, realtime latency, peak RSS, and
the timing-dependent figures that are not tests (realtime event counts against the offline
reference, ``lyapet topic hz`` against the publisher's own rate).

Each speed figure is measured next to a raw rclpy baseline in the same run: two nodes on
one executor bouncing the same message type (sensor_msgs/JointState, reliable).
"""
from __future__ import annotations

import os
import time
from collections import deque
from contextlib import nullcontext
from dataclasses import replace

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.numerics import one_thread
from lyapet_plant_sim.core.process import round_robin
from lyapet_ros.meter.traffic_stats import rate_stats
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import (
    RunOptions,
    build,
    collect,
    make_executor,
    run_arguments,
    run_dds,
    run_key,
    spin,
)
from lyapet_ros.tools.topic import TopicTool

from bench_floor import QOS, bare_loop


def ping_pong(n: int, domain_id: int, executor: str, period: float | None = None,
              raw: bool = False) -> dict:
    """Round trips per second and round-trip latency of two nodes on one executor.

    ``period`` None: back to back (the throughput baseline); otherwise one round trip
    every ``period`` seconds from a timer, the executor idle in between (the latency
    baseline of a realtime loop, whose process sleeps between samples too). ``raw``: the
    serialised message goes back and forth as bytes, as lyapet's frames do (no message
    object on either side), and the pong callback -- take one, publish one -- is timed:
    the floor of a lockstep callback without any of lyapet's work.
    """
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    a = rclpy.create_node("ping", context=ctx)
    b = rclpy.create_node("pong", context=ctx)
    ex = make_executor(executor, ctx)
    ex.add_node(a)
    ex.add_node(b)
    ping = a.create_publisher(JointState, "bench_ping", QOS)
    pong = b.create_publisher(JointState, "bench_pong", QOS)
    in_pong = [0]

    def on_ping(msg):
        t0 = time.perf_counter_ns()
        pong.publish(msg)
        in_pong[0] += time.perf_counter_ns() - t0
    b.create_subscription(JointState, "bench_ping", on_ping if raw else pong.publish, QOS,
                          raw=raw)
    rtts, state = [], {"sent": 0, "t": 0}
    frame = serialize_message(JointState(name=["d", "v", "a"], position=[1.0, 2.0, 3.0]))

    def send():
        if state["sent"] >= n:
            return
        msg = frame if raw else JointState(name=["d", "v", "a"], position=[1.0, 2.0, 3.0])
        state["t"] = time.perf_counter_ns()
        state["sent"] += 1
        ping.publish(msg)

    def on_pong(_msg):
        rtts.append(time.perf_counter_ns() - state["t"])
        if period is None:
            send()

    a.create_subscription(JointState, "bench_pong", on_pong, QOS, raw=raw)
    try:
        while ping.get_subscription_count() < 1 or pong.get_subscription_count() < 1:
            ex.spin_once(timeout_sec=0.05)
        if period is not None:
            a.create_timer(period, send)
        t0 = time.perf_counter()
        send()
        while len(rtts) < n:
            ex.spin_once(timeout_sec=1.0)
        wall = time.perf_counter() - t0
    finally:
        for nd in (a, b):
            ex.remove_node(nd)
            nd.destroy_node()
        ex.shutdown()
        ctx.try_shutdown()
    r = np.array(rtts[n // 10:]) * 1e-9          # drop the warm-up tenth
    out = {"round_trips": n, "period_s": period, "per_wall_s": n / wall,
           "rtt_p50_s": float(np.percentile(r, 50)), "rtt_p99_s": float(np.percentile(r, 99))}
    return {**out, "pong_callback_us": in_pong[0] / n * 1e-3} if raw else out


def lockstep_against_ping_pong(executor: str, repeat: int, domain_id: int,
                               rt_priority: int = 0) -> tuple[dict, object]:
    """The raw ping-pong, the bare loop (:func:`bench_floor.bare_loop`) and the lockstep
    loop in turn, ``repeat`` times: each ratio is of measurements a few seconds apart
    (this host's speed drifts by 2x within minutes), all scheduled alike
    (``rt_priority``). Returns the figures (the best of each, their ratio, every pair's
    ratio, the bare loop's against the same ping-pong) and the best lockstep run."""
    scen = load_scenario("acc_distance").with_overrides(clock_mode="lockstep")
    best, raw, ratios, bare = None, None, [], []
    for _ in range(repeat):
        with round_robin(rt_priority):          # the baselines scheduled as the loop is
            pp = ping_pong(5000, domain_id, executor)
            bare.append(bare_loop(5000, domain_id, executor)["per_wall_s"] / pp["per_wall_s"])
        rep = run_dds(scen, RunOptions(domain_id=domain_id, executor=executor,
                                       rt_priority=rt_priority))
        ratios.append(rep.dds.loop_samples_per_wall_s / pp["per_wall_s"])
        if raw is None or pp["per_wall_s"] > raw["per_wall_s"]:
            raw = pp
        if best is None or (rep.dds.loop_samples_per_wall_s
                            > best.dds.loop_samples_per_wall_s):
            best = rep
    rate = best.dds.loop_samples_per_wall_s   # first to last state, as ping-pong is timed
    published = best.dds.nodes["plant_sim"].samples_published
    return {"ping_pong": raw, "samples": published, "wall_s": best.dds.wall_time_s,
            "samples_per_wall_s": rate,
            "samples_per_wall_s_with_startup": published / best.dds.wall_time_s,
            "ratio_to_ping_pong": rate / raw["per_wall_s"],       # best against best
            "pair_ratios": ratios, "bare_loop_ratios": bare, "target_ratio": 0.9}, best


def bench_executor(executor: str, repeat: int, domain_id: int) -> dict:
    lockstep, _ = lockstep_against_ping_pong(executor, repeat, domain_id)
    raw = lockstep.pop("ping_pong")
    scen = load_scenario("acc_distance").with_overrides(clock_mode="lockstep")
    # the continuous strategy answers every sample: 1001 latency samples in 10 s
    rt = run_dds(scen.with_overrides(clock_mode="realtime", t_end=10.0, real_time_factor=1.0,
                                     strategy="continuous"),
                 RunOptions(domain_id=domain_id, executor=executor))
    lat = rt.dds.latency_wall_s
    lags = rt.dds.nodes["plant_sim"].sim_lag_s
    realtime = {"real_time_factor": 1.0, "strategy": "continuous (a control per sample)",
                "controls": lat["n"], "latency_p50_s": lat["p50"],
                "latency_p99_s": lat["p99"], "latency_max_s": lat["max"],
                "p50_ratio_to_ping_pong_rtt_p50": lat["p50"] / raw["rtt_p50_s"],
                "p99_ratio_to_ping_pong_rtt_p99": lat["p99"] / raw["rtt_p99_s"],
                "target_p99_ratio": 1.5,
                "sim_lag_s": {"p50": float(np.percentile(lags, 50)),
                              "p99": float(np.percentile(lags, 99))}}
    return {"ping_pong": raw, "lockstep": lockstep, "realtime": realtime}


#: the per-sample targets of issue 21 (wall microseconds in the callback, keyed run)
TARGET_MONITOR_STATE_US, TARGET_PLANT_SAMPLE_US = 40.0, 30.0


def callback_costs(executor: str, domain_id: int, t_end: float = 20.0) -> dict:
    """A lockstep run, keyed as ``lyapet run`` keys it, whose every callback is timed: wall
    microseconds per sample spent in each callback, in the executor between callbacks, and
    in all; the monitor's state callback and the plant's per-sample work (its
    ``sim_sync`` callback, which advances and publishes the next sample) against their
    targets, and both against the raw ping-pong's round trip in the same run; the floor
    is the callback of a ping-pong of frames (bytes in, the same bytes out: a DDS write);
    the bare monitor's and the bare plant's callbacks (:func:`bench_floor.bare_loop`: the
    tags, the closed forms, the frames and the writes, nothing else) are what the
    targets compare with."""
    scen = load_scenario("acc_distance").with_overrides(t_end=t_end, clock_mode="lockstep")
    raw = ping_pong(2000, domain_id, executor)
    frames = ping_pong(2000, domain_id, executor, raw=True)
    bare = bare_loop(2000, domain_id, executor)
    with run_key(RunOptions()) as keyed, one_thread():      # as run_dds runs the loop
        out = _timed_run(scen, keyed, executor, domain_id, 1e6 / raw["per_wall_s"])
    floor = frames["pong_callback_us"]
    return {**out, "frames_ping_pong_round_trip_us": 1e6 / frames["per_wall_s"],
            "floor_callback_us": floor,
            "monitor_state_above_floor_us": out["monitor_state_us"] - floor,
            "plant_sample_above_floor_us": out["plant_sample_us"] - floor,
            "bare_monitor_us": bare["monitor_us"], "bare_plant_us": bare["plant_us"],
            "bare_loop_round_trip_us": 1e6 / bare["per_wall_s"]}


def _timed_run(scen, keyed: RunOptions, executor: str, domain_id: int,
               round_trip_us: float) -> dict:
    ctx = Context()
    rclpy.init(args=run_arguments(scen, keyed), context=ctx, domain_id=domain_id)
    loop = build(RunOptions(executor=executor), ctx)
    spent: dict[str, list] = {}

    def timed(key, cb):
        acc = spent.setdefault(key, [0, 0])

        def wrapper(*args):
            t0 = time.perf_counter_ns()
            try:
                return cb(*args)
            finally:
                acc[0] += time.perf_counter_ns() - t0
                acc[1] += 1
        return wrapper
    for node in loop.nodes:
        for ent in (*node.subscriptions, *node.timers):
            ent.callback = timed(f"{node.get_name()}: {getattr(ent, 'topic_name', 'timer')}",
                                 ent.callback)
    try:
        t0 = time.perf_counter()
        spin(loop, timeout=300)
        wall = time.perf_counter() - t0
        res = collect(loop)
    finally:
        loop.close()
        ctx.try_shutdown()
    n = res.dds.messages.state
    per = {k: {"us_per_sample": v[0] / n * 1e-3, "calls": v[1]} for k, v in spent.items()}
    inside = sum(v[0] for v in spent.values()) / n * 1e-3
    monitor = per["trigger_monitor: /state"]["us_per_sample"]
    plant = per["plant_sim: /sim_sync"]["us_per_sample"]
    return {"samples": n, "authenticated": True, "callbacks": per,
            "in_callbacks_us_per_sample": inside,
            "total_us_per_sample": wall / n * 1e6,
            "executor_us_per_sample": wall / n * 1e6 - inside,
            "monitor_state_us": monitor, "monitor_state_target_us": TARGET_MONITOR_STATE_US,
            "plant_sample_us": plant, "plant_sample_target_us": TARGET_PLANT_SAMPLE_US,
            "ping_pong_round_trip_us": round_trip_us,
            "monitor_state_over_round_trip": monitor / round_trip_us,
            "plant_sample_over_round_trip": plant / round_trip_us}


def without_transport(domain_id: int, keyed: bool, t_end: float = 20.0, runs: int = 3
                      ) -> dict:
    """Wall microseconds per lockstep sample of the plant's and the monitor's Python alone:
    their callbacks called in turn on the frames they publish (captured, never written;
    the nodes discover each other first, as the plant's control gate asks the graph), the
    traffic meter left out. Best of ``runs``; the events against the offline reference."""
    scen = load_scenario("acc_distance").with_overrides(t_end=t_end, clock_mode="lockstep")
    best = []
    for _ in range(runs):
        with (run_key(RunOptions()) if keyed else nullcontext(RunOptions())) as opts, \
                one_thread():
            us, events = _callbacks_in_turn(scen, opts, domain_id)
        best.append(us)
    return {"authenticated": keyed, "us_per_sample": min(best), "runs": best,
            "events": events, "reference_events": scen.reference().n_events}


def _callbacks_in_turn(scen, opts: RunOptions, domain_id: int) -> tuple[float, int]:
    ctx = Context()
    # the meter is left out, so the plant waits for its monitor alone
    opts = replace(opts, overrides={**opts.overrides, "wait_for_subscribers": 1})
    rclpy.init(args=run_arguments(scen, opts), context=ctx, domain_id=domain_id)
    loop = build(RunOptions(), ctx)
    plant, monitor = loop.plant, loop.monitor
    try:
        sent: deque = deque()
        readers: dict[str, list] = {}
        for node in (plant, monitor):
            for sub in node.subscriptions:
                readers.setdefault(sub.topic_name, []).append(sub)
            for pub in node.publishers:
                pub.publish = (lambda name: lambda msg: sent.append((name, msg)))(
                    pub.topic_name)
        # the plant starts as it always does (once it sees its monitor in the graph) and
        # its first sample is captured; from there on nothing is spun
        deadline = time.monotonic() + 30.0
        while plant.k < 0:
            if time.monotonic() > deadline:
                raise RuntimeError("the plant did not start in 30 s")
            loop.executor.spin_once(timeout_sec=0.05)
        t0 = time.perf_counter()
        samples = 0
        while sent and not plant.done:
            name, msg = sent.popleft()
            samples += name == "/state"
            for sub in readers.get(name, ()):
                sub.callback(msg if sub.raw == isinstance(msg, bytes) else
                             deserialize_message(msg, sub.msg_type) if not sub.raw
                             else serialize_message(msg))
        return (time.perf_counter() - t0) / samples * 1e6, monitor.published
    finally:
        loop.close()
        ctx.try_shutdown()


def pacing(domain_id: int, rt_priority: int = 0) -> dict:
    """A realtime plant's schedule at real-time factors 1 and 10: late samples, missed
    ticks, the worst lateness and the factor achieved (the plant's own counts)."""
    out = {}
    for rtf, t_end in ((1.0, 10.0), (10.0, 20.0)):
        s = load_scenario("acc_distance").with_overrides(t_end=t_end, clock_mode="realtime",
                                                         real_time_factor=rtf)
        rep = run_dds(s, RunOptions(domain_id=domain_id, rt_priority=rt_priority))
        out[f"rtf_{rtf:g}"] = {"samples": rep.dds.nodes["plant_sim"].samples_published,
                              **(rep.dds.nodes["plant_sim"].pacing or {})}
    return out


def realtime_vs_reference(domain_id: int) -> dict:
    """Events of realtime runs at real-time factor 10 against the lockstep reference: the
    ~1 ms wall latency is ~10 ms of sim time there (timing-dependent, so not a test)."""
    out = {}
    for name in ("anta_tabuada", "acc_distance", "acc_speed"):
        s = load_scenario(name).with_overrides(t_end=20.0, clock_mode="realtime",
                                               real_time_factor=10.0)
        rep = run_dds(s, RunOptions(domain_id=domain_id))
        ref = s.reference()
        out[name] = {"events": rep.n_events, "reference_events": ref.n_events,
                     "relative_difference": abs(rep.n_events - ref.n_events) / ref.n_events,
                     "worst_ratio": rep.max_ratio}
    return out


def topic_hz(domain_id: int, period: float = 0.02, seconds: float = 4.0) -> dict:
    """``lyapet topic hz`` against the rate a plain 50 Hz publisher achieved (its own send
    times), measured in two threads of one process."""
    import threading

    pctx, tctx = Context(), Context()
    rclpy.init(context=pctx, domain_id=domain_id)
    rclpy.init(context=tctx, domain_id=domain_id)
    node = rclpy.create_node("plain_publisher", context=pctx)
    pub = node.create_publisher(JointState, "bench_hz", 10)
    sent, stop = [], threading.Event()
    node.create_timer(period, lambda: (pub.publish(JointState()),
                                       sent.append(time.monotonic())))
    ex = SingleThreadedExecutor(context=pctx)
    ex.add_node(node)

    def spin() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.01)
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    tool = TopicTool(tctx, out=open(os.devnull, "w"))
    try:
        arrivals = tool.hz("bench_hz", duration=seconds)
    finally:
        stop.set()
        th.join()
        tool.close()
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()
        pctx.try_shutdown()
        tctx.try_shutdown()
    got, ref = rate_stats(arrivals), rate_stats(sent[-len(arrivals):])
    return {"hz_rate": got.rate, "publisher_rate": ref.rate,
            "relative_error": abs(got.rate - ref.rate) / ref.rate, "window": got.window}


def bench_dds(repeat: int = 1, domain_id: int | None = None) -> dict:
    domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                           "77"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = {kind: bench_executor(kind, repeat, domain_id) for kind in ("single", "events")}
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0, clock_mode="lockstep")
    procs = run_dds(scen, RunOptions(processes=True))
    out["processes"] = {"wall_s": procs.dds.wall_time_s,
                        "samples": procs.dds.messages.state,
                        "peak_rss_kb": procs.dds.processes["peak_rss_kb"]}
    out["lockstep_rt_priority_10"] = {k: lockstep_against_ping_pong(k, repeat, domain_id,
                                                                     10)[0]
                                      for k in ("single", "events")}
    out["realtime_paced_ping_pong"] = {k: ping_pong(1000, domain_id, k, period=0.01)
                                       for k in ("single", "events")}
    out["callback_costs"] = {k: callback_costs(k, domain_id) for k in ("single", "events")}
    out["without_transport"] = {k: without_transport(domain_id, k == "keyed")
                                for k in ("keyed", "unkeyed")}
    out["pacing"] = pacing(domain_id)
    out["realtime_vs_reference"] = realtime_vs_reference(domain_id)
    out["topic_hz"] = topic_hz(domain_id)
    return out


def meter_memory(t_ends=(60.0, 600.0, 3600.0)) -> dict:
    """The traffic meter's peak RSS for lockstep runs of growing length (separate processes,
    as ``lyapet run --processes``): bounded memory means flat numbers up to a one-hour run."""
    out = {}
    for t_end in t_ends:
        scen = load_scenario("acc_distance").with_overrides(t_end=t_end, clock_mode="lockstep")
        res = run_dds(scen, RunOptions(processes=True, timeout=4 * 3600))
        out[f"t_end_{t_end:g}"] = {"states": res.dds.messages.state,
                                   "status": res.status,
                                   "wall_s": res.dds.wall_time_s,
                                   "peak_rss_kb": res.dds.processes["peak_rss_kb"]}
    return out


def bench_busy(repeat: int = 1, domain_id: int | None = None) -> dict:
    """With the machine busy (burners started by the caller): lockstep throughput against
    the raw ping-pong (pairs in turn) and the realtime plant's pacing."""
    domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                           "77"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = {}
    for prio in (0, 10):        # the normal scheduler, and SCHED_RR (lyapet run --rt-priority)
        out[f"rt_priority_{prio}"] = {
            "lockstep": {k: lockstep_against_ping_pong(k, repeat, domain_id, prio)[0]
                         for k in ("single", "events")},
            "pacing": pacing(domain_id, prio)}
    return out
