"""The monitor's cost per sample, the paper's plain check against the sample-aware one
(docs/rate.md): MonitorLoop.take over the offline reference's samples, no DDS, best of
``repeat`` runs and their range; the ratio is aware / plain in the same run."""
from __future__ import annotations

import time

from lyapet_ros.core.delay import delay_plan
from lyapet_ros.core.monitor_loop import MonitorLoop
from lyapet_ros.core.trigger import sample_aware
from lyapet_ros.offline.scenario import load_scenario

SCENARIOS = ("acc_distance", "dc_motor_lqr", "pendulum")


def _per_sample_us(scen, samples: list, repeat: int) -> list[float]:
    """Microseconds per sample of each of ``repeat`` passes over ``samples``."""
    out = []
    for _ in range(repeat):
        rule = scen.strategy()
        plan = delay_plan(scen.run, scen.design, sample_aware(scen.monitor.sampling, rule))
        loop = MonitorLoop(scen.design, scen.monitor, rule, plan, scen.run.sample_period)
        t0 = time.perf_counter()
        for k, p in enumerate(samples):
            loop.take(k * round(scen.run.sample_period * 1e9), p)
        out.append((time.perf_counter() - t0) / len(samples) * 1e6)
    return out


def bench_sampling(repeat: int) -> dict:
    rows = {}
    for name in SCENARIOS:
        base = load_scenario(name)
        samples = [p.tolist() for p in base.reference().p]
        us = {s: _per_sample_us(base.with_overrides(sampling=s), samples, repeat)
              for s in ("plain", "aware")}
        rows[name] = {"samples": len(samples),
                      **{f"{s}_us": [min(v), max(v)] for s, v in us.items()},
                      "ratio_best": min(us["aware"]) / min(us["plain"])}
    return {"scenarios": rows, "repeat": repeat}
