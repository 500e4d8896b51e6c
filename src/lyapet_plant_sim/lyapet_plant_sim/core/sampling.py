"""Sampling arithmetic shared by the plant node, the monitor, the traffic meter and the
offline sampled simulator: sample ``k`` of a run sampled every ``h`` is at ``t_k = k h``.

Every component computes sample times and stamps with these functions, so that they agree
to the nanosecond. The module is ROS-free.
"""
from __future__ import annotations

import math

__all__ = ["sample_time", "last_sample", "to_ns", "SLACK"]

#: relative slack that keeps ``t_end = K h`` from losing its last sample to float division
SLACK = 1e-9


def sample_time(k: int, h: float) -> float:
    """t_k = k h: the sim time of sample ``k`` (computed from the integer ``k``, never
    accumulated, so that every component gets the same float)."""
    return k * h


def last_sample(t_end: float, h: float) -> int:
    """Index ``K`` of the last sample ``t_K = K h <= t_end``; samples are ``k = 0 .. K``."""
    return int(math.floor(t_end / h + SLACK))


def to_ns(t: float) -> int:
    """Sim time in seconds to integer nanoseconds (the resolution of a message stamp)."""
    return int(round(t * 1e9))
