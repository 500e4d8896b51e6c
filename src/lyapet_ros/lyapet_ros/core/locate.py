"""Locating the first upward zero crossing of a margin along a zero-order-hold flow.

Used by the exact simulator for every margin rule and by the predictive rule. A crossing
inside one scan step can be missed (as with any event locator); ``step`` bounds that.
The module is ROS-free.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.optimize import brentq

from lyapet_plant_sim.core.flow import ZohFlow
from lyapet_ros.core.designs import CLFDesign

__all__ = ["Margin", "scan_interval"]

_SCAN_CHUNK = 256
_FIRST_CHUNK = 8
#: design states (..., d) -> (margin (...), fires (...)), as MarginRule.margin returns
Margin = Callable[[np.ndarray], tuple[Any, Any]]


def scan_interval(design: CLFDesign, flow: ZohFlow, margin: Margin, remaining: float,
                  step: float, tol: float) -> tuple[float | None, np.ndarray, np.ndarray]:
    """First offset at which ``margin`` fires along ``flow``, within ``remaining`` seconds.

    Scans offsets ``j * step`` (reusing cached transitions for affine plants), then
    refines the bracketing step with brentq on the margin to ``tol``. Returns
    ``(s, ts, ps)``: the crossing offset (None if none) and the scanned offsets and
    states before it.
    """
    J = int(math.ceil(remaining / step - 1e-9))
    offsets = step * np.arange(1, J + 1)
    offsets = offsets[offsets < remaining - 1e-12]
    ts, ps = [np.zeros(1)], [flow.x0[None, :]]
    found, j0, chunk = -1, 0, _FIRST_CHUNK
    while j0 < offsets.size:          # chunks of 8, 16, ... 256 offsets: an event within a
        P = flow.states_after(offsets[j0:j0 + chunk])       # few steps costs a few states
        hit = np.flatnonzero(margin(design.to_design(P))[1])
        keep = P.shape[0] if hit.size == 0 else int(hit[0])
        ts.append(offsets[j0:j0 + keep])
        ps.append(P[:keep])
        if hit.size:
            found = j0 + int(hit[0])
            break
        j0, chunk = j0 + chunk, min(2 * chunk, _SCAN_CHUNK)

    def g(s: float) -> float:
        return float(margin(design.to_design(flow.states_after(np.array([s]))[0]))[0])

    if found >= 0:
        lo, hi = (offsets[found - 1] if found > 0 else 0.0), offsets[found]
    else:
        at_end = design.to_design(flow.states_after(np.array([remaining]))[0])
        if not bool(margin(at_end)[1]):
            return None, np.concatenate(ts), np.vstack(ps)
        lo, hi = (offsets[-1] if offsets.size else 0.0), remaining
    if lo == 0.0 and g(0.0) >= 0.0:          # firing already at the event itself: the
        return 0.0, np.zeros(1), flow.x0[None, :]     # feedback does not achieve sigma gamma
    s = brentq(g, lo, hi, xtol=tol, rtol=4 * np.finfo(float).eps)
    return s, np.concatenate(ts), np.vstack(ps)
