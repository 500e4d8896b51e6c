"""One realtime clock for many plants of one process (``lyapet fleet``'s workers).

A realtime ``plant_sim`` paces itself with its own steady-clock timer. N plants in one
process mean N timers at arbitrary phases: the process wakes N times a period and does one
vehicle's sample each time, from cold caches -- measured here, a monitor's sample after such
a wake-up costs four to seven times what it costs in a busy process. A :class:`SharedTick`
is one timer for all of them: each plant that starts its clock joins it with its schedule
on the tick's phase (sample k due at a tick), and every tick publishes the samples due of
every plant in turn; their monitors and meters then take them one after another. Each
plant still keeps its own schedule, counts its own late samples and publishes on its own
topics.
"""
from __future__ import annotations

import os
from time import monotonic_ns as steady_ns

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from lyapet_plant_sim.wire.callbacks import guarded

__all__ = ["SharedTick"]


class SharedTick:
    """A steady-clock timer of period ``period_s`` that ticks every plant joined to it.

    The plants start together: the tick waits until ``expected`` plants have joined (each
    with u0 in force; then it is :attr:`ready`), or ``start_timeout_s`` after the first
    one, and -- given a ``start_file`` (a fleet whose processes start together) -- until
    that file exists, or ``start_timeout_s`` after it was ready; then it starts every
    waiting plant's schedule at that instant, so that no vehicle's samples fall late while
    the others are still starting. A plant that joins later starts on the
    tick's phase (the last tick at or before it joined). The timer is made on the node of
    the first plant that joins and removed when the last one leaves.

    Parameters
    ----------
    period_s : float
        Wall seconds between ticks: h / real_time_factor of the plants.
    expected : int
        The plants that will join (those of the process).
    start_timeout_s : float
        How long the first plant waits for the others (and the ready tick for the file).
    start_file : str, optional
        The file whose existence says: start.
    """

    def __init__(self, period_s: float, expected: int = 1, start_timeout_s: float = 10.0,
                 start_file: str | None = None):
        self.period_s, self.expected, self.start_file = period_s, expected, start_file
        self.ready = expected == 0
        self._ready_ns: int | None = None
        self.period_ns = int(round(period_s * 1e9))
        self.start_timeout_ns = int(start_timeout_s * 1e9)
        self.plants: list = []
        self.started = False
        self._ticks: dict[int, object] = {}       # each plant's guarded tick
        self._timer = self._owner = None
        self._first_ns: int | None = None         # when the first plant joined
        self._phase_ns = 0                        # the timer fires at phase + i period

    def join(self, plant: Node, now_ns: int) -> int | None:
        """``plant`` (its u0 in force) ticks from the start on. Returns its schedule's start
        when the tick runs already (the last tick at or before ``now_ns``); None while it
        waits for the others (the tick then starts its schedule, ``plant.pace``)."""
        self.plants.append(plant)
        self._ticks[id(plant)] = guarded(plant, "tick", plant.tick)
        if self._timer is None:
            self._owner, self._first_ns = plant, now_ns
            self._timer = plant.create_timer(self.period_s, self._on_tick,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._phase_ns = steady_ns()
        if self.started:
            return now_ns - (now_ns - self._phase_ns) % self.period_ns
        return None

    def leave(self, plant: Node) -> bool:
        """``plant`` is done (the timer goes with the last one); returns whether it had
        joined."""
        joined = plant in self.plants
        if joined:
            self.plants.remove(plant)
            del self._ticks[id(plant)]
        if not self.plants and self._timer is not None:
            self._owner.destroy_timer(self._timer)
            self._timer = self._owner = None
        return joined

    def _on_tick(self) -> None:
        if not self.started:
            now = steady_ns()
            if (len(self.plants) < self.expected
                    and now - self._first_ns < self.start_timeout_ns):
                return
            if self._ready_ns is None:
                self.ready, self._ready_ns = True, now
            if (self.start_file is not None and not os.path.exists(self.start_file)
                    and now - self._ready_ns < self.start_timeout_ns):
                return
            self.started, self._phase_ns = True, now   # the schedules start at this tick
            for plant in self.plants:
                plant.pace.start(now)
            return
        for plant in list(self.plants):
            self._ticks[id(plant)]()
