"""When the trigger monitor's part in a run is over (its console script then exits 0).

The monitor serves a run until it has answered its final sample and the plant that sent
it has left (a plant restarted mid-run is followed, not a reason to stop). It stays while
the run's other state readers -- the traffic meter -- are still there, so that they get
every control, event record and final acknowledgement it latched for them (a writer that
leaves takes its latched history with it), but at most :data:`LINGER_S` after the plant
left (a ``ros2 topic echo /state`` left open does not keep it). ROS-free: the node asks
the graph and hands the counts in.
"""
from __future__ import annotations

from collections.abc import Callable

__all__ = ["RunEnd", "LINGER_S"]

#: how long the monitor waits for the run's other state readers once the plant has left [s]
LINGER_S = 10.0


class RunEnd:
    """The monitor's end of a run.

    Parameters
    ----------
    final_ns : int
        The sim time of the run's final sample [ns].
    linger_s : float
        The longest wait for the other state readers after the plant left [s].
    """

    def __init__(self, final_ns: int, linger_s: float = LINGER_S):
        self.final_ns = final_ns
        self.linger_ns = int(linger_s * 1e9)
        self.plant_left_at: int | None = None     # steady ns the plant was seen gone

    def over(self, last_ns: int | None, now: int, plant_writers: Callable[[], int],
             other_readers: Callable[[], int]) -> bool:
        """Whether the run is over for the monitor: it has taken the final sample (its
        last sample is stamped ``last_ns``), no writer of states is left
        (``plant_writers()``) and no other state reader either (``other_readers()``), or
        the linger time has passed since the plant left. Cheap until the final sample."""
        if last_ns is None or last_ns < self.final_ns:
            self.plant_left_at = None              # (a sim reset: a new run)
            return False
        if self.plant_left_at is None:
            if plant_writers() > 0:
                return False
            self.plant_left_at = now
        return other_readers() == 0 or now - self.plant_left_at >= self.linger_ns
