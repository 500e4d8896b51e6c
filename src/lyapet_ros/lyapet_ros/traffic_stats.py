"""Statistics of message streams, as ``ros2 topic hz`` and ``lyapet topic events`` show them.

Pure functions of arrival / stamp times (seconds); the ROS adapter is
:mod:`lyapet_ros.topic_tool`. ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["RateStats", "rate_stats", "format_rate", "text_histogram"]


@dataclass(frozen=True)
class RateStats:
    """Rate of a stream over its last ``window`` intervals (``ros2 topic hz`` semantics)."""

    rate: float          # 1 / mean interval [Hz]
    min: float           # shortest interval [s]
    max: float           # longest interval [s]
    std: float           # standard deviation of the intervals [s]
    window: int          # number of intervals used


def rate_stats(times: Sequence[float], window: int = 10000) -> RateStats | None:
    """Rate statistics of the last ``window`` intervals of ``times`` (None if < 2 times)."""
    t = np.asarray(times, dtype=float)[-(window + 1):]
    if t.size < 2:
        return None
    d = np.diff(t)
    mean = float(d.mean())
    return RateStats(rate=1.0 / mean if mean > 0 else float("inf"), min=float(d.min()),
                     max=float(d.max()), std=float(d.std()), window=int(d.size))


def format_rate(s: RateStats) -> str:
    """The two lines ``ros2 topic hz`` prints."""
    return (f"average rate: {s.rate:.3f}\n\tmin: {s.min:.3f}s max: {s.max:.3f}s std dev: "
            f"{s.std:.5f}s window: {s.window + 1}")


def text_histogram(values: Sequence[float], bins: int = 10, width: int = 40) -> str:
    """A log-spaced text histogram of positive values (inter-event times)."""
    v = np.asarray(values, dtype=float)
    v = v[v > 0]
    if v.size == 0:
        return "(no intervals yet)"
    lo, hi = float(v.min()), float(v.max())
    edges = (np.array([lo, hi * (1 + 1e-12)]) if lo == hi
             else np.geomspace(lo, hi * (1 + 1e-12), bins + 1))
    counts, _ = np.histogram(v, bins=edges)
    top = max(int(counts.max()), 1)
    lines = []
    for c, a, b in zip(counts, edges[:-1], edges[1:]):
        bar = "#" * int(round(width * c / top))
        lines.append(f"{a:10.4g} - {b:<10.4g} s | {bar} {c}")
    return "\n".join(lines)
