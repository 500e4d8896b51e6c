"""Benchmarks of lyapet (not tests): JSON out, default out/bench.json.

``core``: wall time of the offline exact simulator on the three paper scenarios and,
measured in the same run, a plain solve_ivp-with-terminal-events loop at the same
event-time accuracy (1e-6 s against a tight reference). Target: ratio <= 0.5.
``dds`` (when the nodes exist): lockstep throughput against raw rclpy ping-pong (and the
bare loop's, ``bench_floor``: the floor of an authenticated sample), realtime latency
against ping-pong latency, the cost of each callback per sample, the realtime plant's
pacing, and peak RSS per node process. ``--busy N`` runs N CPU burners meanwhile
(and measures lockstep throughput and pacing only, unless ``--only`` says otherwise);
compare the ``busy`` figures with those of an idle run. ``compare``: the wall time of
``lyapet compare acc_distance``. ``machine`` records the host's Python and kernel-path
speed before and after (``python_probe_us``, ``udp_probe_us``).
"""
from __future__ import annotations

import argparse
import json
import platform
import socket
import subprocess
import sys
import time
import timeit
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from lyapet_ros.core.trigger import event_margin
from lyapet_ros.offline.scenario import load_scenario

from bench_attacks import bench_attacks
from bench_auth import bench_auth
from bench_dds import bench_busy, bench_dds, meter_memory
from bench_fleet import bench_fleet
from bench_sampling import bench_sampling

PAPER = ("acc_distance", "acc_speed", "anta_tabuada")
ACCURACY = 1e-6


def best_of(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def plain_loop(design, p0, sigma, t_end, rtol, atol, max_step=0.01):
    """The textbook implementation: one solve_ivp with a terminal event per interval."""
    model, mp = design.model, design.model_params
    t, p, events = 0.0, np.asarray(p0, float), [0.0]
    while t < t_end:
        u = design.U(design.to_design(p))

        def g(_t, y, u=u):
            x = design.to_design(y)
            return float(event_margin(design.W(x, u), design.gamma(design.V(x)), sigma)[0])
        g.terminal, g.direction = True, 1.0
        res = solve_ivp(lambda _t, y, u=u: model.f(_t, y, u, mp), (t, t_end), p,
                        rtol=rtol, atol=atol, max_step=max_step, events=g)
        if res.status != 1:
            break
        t, p = float(res.t_events[0][0]), res.y_events[0][0]
        events.append(t)
    return np.array(events)


def event_error(a: np.ndarray, ref: np.ndarray) -> float:
    if a.size != ref.size:
        return float("inf")
    return float(np.max(np.abs(a - ref)))


def bench_core(repeat: int) -> dict:
    rows, ours_total, plain_total = {}, 0.0, 0.0
    for name in PAPER:
        s = load_scenario(name)
        d, sigma, t_end = s.design, s.monitor.sigma, s.run.t_end
        ref = s.simulate(s.sim_config(locator="ivp", rtol=1e-13, atol=1e-14)).event_times
        t_ours, r = best_of(s.simulate, repeat)
        # loosest tolerance of the plain loop that still meets the accuracy target
        plain = None
        for rtol in (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11):
            ev = plain_loop(d, s.x0, sigma, t_end, rtol, rtol * 1e-2)
            if event_error(ev, ref) <= ACCURACY:
                plain = rtol
                break
        args = (d, s.x0, sigma, t_end, plain, plain * 1e-2)
        t_plain, ev = best_of(lambda args=args: plain_loop(*args), repeat)
        rows[name] = {"events": r.n_events, "ours_s": t_ours, "plain_s": t_plain,
                      "ratio": t_ours / t_plain, "ours_event_error_s": event_error(
                          r.event_times, ref), "plain_event_error_s": event_error(ev, ref),
                      "plain_rtol": plain}
        ours_total += t_ours
        plain_total += t_plain
    return {"scenarios": rows, "ours_total_s": ours_total, "plain_total_s": plain_total,
            "ratio_total": ours_total / plain_total, "target_ratio": 0.5,
            "event_time_accuracy_s": ACCURACY}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", default="out/bench.json", help="JSON output file")
    ap.add_argument("--repeat", type=int, default=3, help="best of N timings")
    ap.add_argument("--only", choices=("core", "dds", "compare", "memory", "auth", "attacks",
                                       "fleet", "sampling", "all"),
                    default="all", help="which benchmarks to run")
    ap.add_argument("--busy", type=int, default=0, metavar="N",
                    help="run N CPU burner processes during the benchmarks")
    args = ap.parse_args()
    result = {"machine": {"python": sys.version.split()[0], "platform": platform.platform()},
              "busy": args.busy}
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
               for _ in range(args.busy)]
    probe, kernel = {"before": python_probe_us()}, {"before": udp_probe_us()}
    try:
        run(args, result)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    result["machine"]["python_probe_us"] = {**probe, "after": python_probe_us()}
    result["machine"]["udp_probe_us"] = {**kernel, "after": udp_probe_us()}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


def python_probe_us() -> float:
    """Microseconds of a fixed pure-Python loop (100 additions, best of 5 x 20,000): how
    fast this host runs Python at the moment, to compare runs of different hours by (on
    this shared 2-core machine it moved between 2.6 and 5.4 us within one afternoon)."""
    return min(timeit.repeat("s = 0\nfor i in range(100): s += i", number=20000,
                             repeat=5)) / 20000 * 1e6


def udp_probe_us() -> float:
    """Microseconds of one 200-byte UDP datagram sent to and read back from a loopback
    socket (best of 5 x 5,000): what this host's kernel path costs at the moment, which the
    Python probe does not see (a DDS sample between processes is a few such calls; here,
    a Firecracker VM with user/kernel mitigations, 5.7-12.8 us, and a bare ``getppid``
    0.9 us)."""
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    with a, b:
        b.bind(("127.0.0.1", 0))
        to, msg = b.getsockname(), b"\0" * 200

        def once():
            for _ in range(5000):
                a.sendto(msg, to)
                b.recv(512)
        return min(timeit.repeat(once, number=1, repeat=5)) / 5000 * 1e6


def bench_compare() -> dict:
    """Wall time of ``lyapet compare acc_distance`` (offline, every strategy)."""
    t0 = time.perf_counter()
    subprocess.run([str(Path(sys.executable).parent / "lyapet"), "compare", "acc_distance"],
                   check=True, capture_output=True)
    return {"scenario": "acc_distance", "wall_s": time.perf_counter() - t0, "target_s": 15.0}


def run(args, result: dict) -> None:
    if args.only in ("core", "all") and not args.busy:
        result["core"] = bench_core(args.repeat)
    if args.only in ("dds", "all"):
        result["dds"] = bench_busy(args.repeat) if args.busy else bench_dds(args.repeat)
    if args.only in ("compare", "all"):
        result["compare"] = bench_compare()
    if args.only in ("memory", "all") and not args.busy:
        result["meter_memory"] = meter_memory()
    if args.only in ("auth", "all"):
        result["auth"] = bench_auth(args.repeat)
    if args.only in ("attacks", "all"):
        result["attacks"] = bench_attacks(args.repeat)
    if args.only in ("fleet", "all"):
        result["fleet"] = bench_fleet(min(args.repeat, 2))
    if args.only in ("sampling", "all"):
        result["sampling"] = bench_sampling(args.repeat)


if __name__ == "__main__":
    main()
