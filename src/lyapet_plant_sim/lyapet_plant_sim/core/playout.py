"""Timestamped actuation: controls wait in a playout buffer until their time (lyapet's
extension, ``docs/delay.md``, eq. (d-apply)).

With a declared bound ``delay_bound`` = d on the sensor-to-actuator delay, a control
stamped t_n (the sample that fired it) takes effect at

    t_n^a = max(t_n + D h, t_n + d_n),   D = ceil(d / h),                    (d-apply)

where d_n is its measured delay (its arrival): the delay in force is exactly D h whenever
the network delivers within it, and a control that arrives after its time is applied at
once and counted *late* (the guarantee of the delay-aware rule does not cover the
intervals it governs). ``delay_bound = 0`` is the paper's rule: a control acts when it
arrives. The first control u_0 acts from t_0 (the plant starts once it has it).

The buffer is shared by the ``plant_sim`` node and the offline sampled simulator, so both
apply the same control at the same sample. The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from lyapet_plant_sim.core.sampling import SLACK, sample_time

__all__ = ["playout_delay", "Playout", "Waiting", "Applied", "TIME_EPS"]

#: a control is due at the first sample t >= its time - TIME_EPS (float grids)
TIME_EPS = 1e-9


def playout_delay(delay_bound: float, h: float) -> float:
    """D h, the delay in force under timestamped actuation: ``delay_bound`` rounded up
    to the sample grid (0 for the paper's rule), eq. (d-apply)."""
    if delay_bound <= 0.0:
        return 0.0
    return sample_time(int(math.ceil(delay_bound / h - SLACK)), h)


@dataclass(frozen=True)
class Applied:
    """One control as it took effect: its stamp t_n, the time t_n^a it took effect, and
    whether it came after its time (late)."""

    stamp: float
    at: float
    late: bool

    @property
    def delay(self) -> float:
        """The actuation delay t_n^a - t_n."""
        return self.at - self.stamp


class Waiting(NamedTuple):
    """A control in the buffer: when it is due, its stamp, its value, and whether it came
    after its time."""

    due: float
    stamp: float
    u: np.ndarray
    late: bool


@dataclass
class Playout:
    """Controls waiting for their time, eq. (d-apply).

    Parameters
    ----------
    delay : float
        D h (:func:`playout_delay`); 0 = a control acts when it arrives.
    """

    delay: float = 0.0
    waiting: list = field(default_factory=list)      # Waiting, by due time
    applied: list = field(default_factory=list)      # Applied, in order
    last_stamp: float = -math.inf
    stale: int = 0                                   # older than the one in force: dropped

    def add(self, stamp: float, u: np.ndarray, arrival: float, first: bool = False
            ) -> None:
        """A control stamped ``stamp`` that arrived at sim time ``arrival``; ``first``:
        u_0, due at its stamp (a plant that waits for it passes ``arrival = stamp``). A
        control that arrived after it was due is late."""
        due = stamp if first else stamp + self.delay
        late = arrival > due + TIME_EPS
        self.waiting.append(Waiting(max(due, arrival), stamp, np.asarray(u, dtype=float),
                                    late))
        self.waiting.sort(key=lambda w: (w.due, w.stamp))

    def next_due(self) -> float:
        """When the next waiting control is due (inf: none waiting)."""
        return self.waiting[0].due if self.waiting else math.inf

    def due(self, t: float) -> list[Waiting]:
        """The controls due by ``t``, in order. A control older than the one in force
        (overtaken in the network) is dropped and counted ``stale``."""
        out = []
        while self.waiting and self.waiting[0].due <= t + TIME_EPS:
            w = self.waiting.pop(0)
            if w.stamp <= self.last_stamp:
                self.stale += 1
                continue
            self.last_stamp = w.stamp
            out.append(w)
        return out

    def book(self, w: Waiting, at: float) -> Applied:
        """Record that the control ``w`` took effect at ``at``."""
        a = Applied(w.stamp, at, w.late)
        self.applied.append(a)
        return a

    @property
    def late(self) -> int:
        """Controls that took effect after their time."""
        return sum(a.late for a in self.applied)
