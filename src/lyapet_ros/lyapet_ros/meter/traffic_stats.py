"""Statistics of message streams, as ``ros2 topic hz`` and ``lyapet topic events`` show them,
and the traffic meter's latency percentiles and monitor sessions.

Pure functions of arrival / stamp times (seconds) and event records; the ROS adapters are
:mod:`lyapet_ros.tools.topic` and :mod:`lyapet_ros.nodes.traffic_meter`. ROS-free.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["RateStats", "rate_stats", "format_rate", "text_histogram",
           "monitor_sessions"]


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


def monitor_sessions(events: list[dict]) -> list[dict]:
    """Split event records into monitor sessions (a restarted monitor counts from 0 again).

    A sim reset also starts a new session. Each session: first and last event time,
    controls published (from the monitor's own running count); between two sessions
    ``outage_after_s`` is the sim time from the last event of one to the first of the next
    (an upper bound of the outage, which began at some sample after that last event), or
    None after a sim reset (``sim_reset_after``: time went back).
    """
    out: list[dict] = []
    lo: list[int] = []
    for e in events:
        idx, t = int(e.get("event_index", 0)), float(e.get("t_n", "nan"))
        cp = int(e.get("controls_published", 0))     # the monitor's running count
        if not out or idx == 0:
            out.append({"first_event_s": t, "last_event_s": t, "published": 0})
            lo.append(cp)
        out[-1]["last_event_s"] = t
        # counts are consecutive within a session (a reset keeps counting, a restarted
        # process starts again at 1): published = highest - first + 1
        out[-1]["published"] = max(out[-1]["published"], cp - lo[-1] + 1)
    for a, b in zip(out[:-1], out[1:], strict=True):
        gap = b["first_event_s"] - a["last_event_s"]
        # a sim reset (time went back) is no outage: the next session starts afresh
        a["outage_after_s"] = gap if gap >= 0 else None
        a["sim_reset_after"] = gap < 0
    return out
