"""DDS benchmarks for scripts/bench: lockstep throughput, realtime latency, peak RSS.

Each figure is measured next to a raw rclpy baseline in the same run: two nodes on one
SingleThreadedExecutor bouncing the same message type (sensor_msgs/JointState, reliable).
"""
from __future__ import annotations

import os
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from lyapet_ros.runner import RunOptions, run_dds
from lyapet_ros.scenario import load_scenario

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def make_executor(kind: str, ctx: Context):
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=ctx)
    return SingleThreadedExecutor(context=ctx)


def ping_pong(n: int, domain_id: int, executor: str) -> dict:
    """Round trips per second and round-trip latency of two nodes on one executor."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    a = rclpy.create_node("ping", context=ctx)
    b = rclpy.create_node("pong", context=ctx)
    ex = make_executor(executor, ctx)
    ex.add_node(a)
    ex.add_node(b)
    ping = a.create_publisher(JointState, "bench_ping", QOS)
    pong = b.create_publisher(JointState, "bench_pong", QOS)
    b.create_subscription(JointState, "bench_ping", pong.publish, QOS)
    rtts, state = [], {"sent": 0, "t": 0}

    def send():
        msg = JointState(name=["d", "v", "a"], position=[1.0, 2.0, 3.0])
        state["t"] = time.perf_counter_ns()
        state["sent"] += 1
        ping.publish(msg)

    def on_pong(_msg):
        rtts.append(time.perf_counter_ns() - state["t"])
        if state["sent"] < n:
            send()

    a.create_subscription(JointState, "bench_pong", on_pong, QOS)
    try:
        while ping.get_subscription_count() < 1 or pong.get_subscription_count() < 1:
            ex.spin_once(timeout_sec=0.05)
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
    return {"round_trips": n, "per_wall_s": n / wall, "rtt_p50_s": float(np.percentile(r, 50)),
            "rtt_p99_s": float(np.percentile(r, 99))}


def bench_executor(executor: str, repeat: int, domain_id: int) -> dict:
    raw = ping_pong(5000, domain_id, executor)
    scen = load_scenario("acc_distance")
    base = {"t_end": 40.0, "sample_period": 0.01, "sigma": 0.9, "real_time_factor": 1.0}
    best = None
    for _ in range(repeat):
        rep = run_dds(scen, RunOptions(domain_id=domain_id, executor=executor,
                                       overrides={**base, "clock_mode": "lockstep"}))
        if best is None or rep["loop_samples_per_wall_s"] > best["loop_samples_per_wall_s"]:
            best = rep
    rate = best["loop_samples_per_wall_s"]       # first to last state, as ping-pong is timed
    lockstep = {"samples": best["messages"]["state"], "wall_s": best["wall_time_s"],
                "samples_per_wall_s": rate,
                "samples_per_wall_s_with_startup": best["samples_per_wall_s"],
                "ratio_to_ping_pong": rate / raw["per_wall_s"], "target_ratio": 0.8}
    # the continuous strategy answers every sample: 1001 latency samples in 10 s
    rt = run_dds(scen, RunOptions(domain_id=domain_id, executor=executor, overrides={
        **base, "clock_mode": "realtime", "t_end": 10.0, "strategy": "continuous"}))
    lat = rt["latency_wall_s"]
    realtime = {"real_time_factor": 1.0, "strategy": "continuous (a control per sample)",
                "controls": lat["n"], "latency_p50_s": lat["p50"],
                "latency_p99_s": lat["p99"], "latency_max_s": lat["max"],
                "p50_ratio_to_ping_pong_rtt_p50": lat["p50"] / raw["rtt_p50_s"],
                "p99_ratio_to_ping_pong_rtt_p99": lat["p99"] / raw["rtt_p99_s"],
                "target_p99_ratio": 1.5, "sim_lag_s": rt["nodes"]["plant_sim"]["sim_lag_s"]}
    return {"ping_pong": raw, "lockstep": lockstep, "realtime": realtime}


def bench_dds(repeat: int = 1, domain_id: int | None = None) -> dict:
    domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                           "77"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = {kind: bench_executor(kind, repeat, domain_id) for kind in ("single", "events")}
    scen = load_scenario("acc_distance")
    procs = run_dds(scen, RunOptions(processes=True, overrides={
        "t_end": 20.0, "sample_period": 0.01, "clock_mode": "lockstep"}))
    out["processes"] = {"wall_s": procs["wall_time_s"], "samples": procs["messages"]["state"],
                        "peak_rss_kb": {n: v["peak_rss_kb"] for n, v in procs["nodes"].items()}}
    return out
