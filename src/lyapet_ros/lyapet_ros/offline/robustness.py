"""What the robust rule guarantees and what it delivers (``lyapet robustness``; lyapet's
own, docs/robustness.md): for the declared bounds, its constants; over a grid of actual
levels (multiples of the declared bounds, several seeds each), the sampled runs'
events, smallest inter-event time and worst practical rate; and the largest noise or
disturbance whose ultimate level stays within a V_ult asked for. The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from lyapet_ros.core.robust import declared, robust_constants
from lyapet_ros.offline.scenario import Scenario

__all__ = ["LEVELS", "constants_of", "level_grid", "tolerated"]

#: the actual levels tried, as multiples of the declared bounds
LEVELS = (0.0, 0.5, 1.0, 2.0)


def constants_of(scen: Scenario):
    """The robust rule's constants for the scenario's declared bounds, with V(x0)."""
    d = scen.design
    V0 = float(d.V(d.to_design(scen.x0)))
    return robust_constants(d, scen.run.sample_period, scen.monitor.sigma,
                            declared(scen.monitor), V0), V0


def _actual(scen: Scenario, level: float, seed: int) -> Scenario:
    """The scenario whose plant adds ``level`` times the declared bounds: uniform noise,
    and a uniform disturbance (drawn anew every 0.1 s)."""
    m = scen.monitor
    noise = tuple(level * b for b in m.noise_bound)
    w = level * m.disturbance_bound
    return scen.with_overrides(measurement_noise=noise if any(noise) else (),
                               noise_seed=seed, disturbance=f"uniform:{w:g}" if w > 0 else "",
                               disturbance_seed=seed)


def level_grid(scen: Scenario, levels=LEVELS, seeds: int = 3) -> list[dict]:
    """Per level: the runs' events, smallest inter-event time, worst practical rate, how
    many held the practical certificate, how many the theory guaranteed, and for the ACC
    the smallest gap (ranges over the seeds)."""
    rows = []
    acc = scen.run.model in ("acc", "acc_lead")
    for level in levels:
        runs = [_actual(scen, level, seed).reference() for seed in range(seeds)]
        gaps = [float(np.min(np.diff(r.event_times))) for r in runs if r.n_events > 1]
        rows.append({
            "level": level, "events": [min(r.n_events for r in runs),
                                       max(r.n_events for r in runs)],
            "min_inter_event": min(gaps) if gaps else None,
            "rate_max_ratio": max(r.rate.max_ratio for r in runs),
            "held": sum(r.certificate_held for r in runs),
            "guaranteed": sum(r.guaranteed for r in runs), "runs": len(runs),
            "min_gap": min(float(r.p[:, 0].min()) for r in runs) if acc else None})
    return rows


def tolerated(scen: Scenario, v_ult: float) -> dict:
    """The largest factor on the declared noise bounds, and separately on the declared
    disturbance bound, whose V_ult is at most ``v_ult`` (None: that bound is not declared;
    0: none is small enough)."""
    d, h, sigma = scen.design, scen.run.sample_period, scen.monitor.sigma
    b = declared(scen.monitor)

    def largest(make) -> float:
        lo, hi = 0.0, 1.0
        while robust_constants(d, h, sigma, make(hi)).V_ult <= v_ult and hi < 1e6:
            lo, hi = hi, 2.0 * hi
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if robust_constants(d, h, sigma, make(mid)).V_ult <= v_ult \
                else (lo, mid)
        return lo

    out = {"v_ult": v_ult, "noise_factor": None, "noise_bound": None,
           "disturbance_factor": None, "disturbance_bound": None}
    if any(b.noise_bound):
        f = largest(lambda s: replace(b, noise_bound=tuple(s * v for v in b.noise_bound),
                                      disturbance_bound=0.0, mismatch_bound=0.0))
        out.update(noise_factor=f, noise_bound=[f * v for v in b.noise_bound])
    if b.disturbance_bound > 0:
        f = largest(lambda s: replace(b, noise_bound=(), disturbance_bound=s
                                      * b.disturbance_bound, mismatch_bound=0.0))
        out.update(disturbance_factor=f, disturbance_bound=f * b.disturbance_bound)
    return out


def finite(v: float) -> float | None:
    """``v``, or None when it is not finite (JSON)."""
    return v if v is not None and math.isfinite(v) else None
