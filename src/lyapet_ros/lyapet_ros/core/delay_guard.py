"""Where the delay-aware rule's argument applies (lyapet's own, ``docs/delay.md``).

Under the delay-aware rule with D = ceil(d / h) > 0, u_0 = U(x(t_0)) is in force over
[t_0, t_0 + (D + 1) h] whatever the monitor does: a control fired at the next sample acts
only from t_0 + (D + 1) h. The argument of ``docs/delay.md`` (section 3) needs the margin
of u_0, W(x, u_0) + sigma gamma(V(x)), to stay negative over that interval. This module
checks it before a run, from x_0 with the plant's model, so that a bound the argument does
not cover is refused by name instead of reported as guaranteed. ROS-free.
"""
from __future__ import annotations

import math

import numpy as np

from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core.delay import WINDOW_POINTS, DelayPlan
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.strategies import make_predictor

__all__ = ["check_startup"]


def check_startup(plan: DelayPlan | None, design: CLFDesign, sigma: float, p0,
                  t0: float = 0.0) -> None:
    """Refuse a delay bound whose start-up interval u_0 cannot cover.

    Parameters
    ----------
    plan : DelayPlan or None
        The run's plan; nothing is checked without one or with D = 0 (the sample-aware
        rule: its start-up interval is one sample, as for the paper's sampled rule).
    design : CLFDesign
    sigma : float
    p0 : array_like
        The physical initial state x(t_0).
    t0 : float

    Raises
    ------
    ParameterError
        Named ``delay_bound``: the margin of u_0 reaches 0 at t_1 < t_0 + (D + 1) h.
    """
    if plan is None or plan.D == 0:
        return
    h, span = plan.h, plan.d + plan.h
    p0 = np.asarray(p0, dtype=float)
    u0 = np.asarray(design.U(design.to_design(p0)), dtype=float)
    t1 = make_predictor(design, sigma, span, step=h / WINDOW_POINTS)(t0, p0, u0)
    if t1 - t0 >= span - 1e-9:
        return
    most = max(math.floor((t1 - t0) / h + 1e-9) - 1, 0) * h
    raise ParameterError(
        "delay_bound", plan.delay_bound,
        f"at most {most:g} s from this x0: u0 is in force over [t0, t0 + D h + h] = "
        f"[{t0:g}, {t0 + span:g}] s, and its margin W(x, u0) + sigma gamma(V(x)) reaches 0 "
        f"at t1 = {t1:.6g} s (docs/delay.md, section 3)")
