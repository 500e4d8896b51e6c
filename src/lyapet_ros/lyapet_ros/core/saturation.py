"""Which controls the actuator saturated, and the intervals they governed (lyapet's own,
``docs/saturation.md``).

A control u_n outside the actuator's limits acts as sat(u_n) = clip(u_n, u_min, u_max),
eq. (sat) (:class:`~lyapet_plant_sim.core.actuator.ActuatorLimits`). The event rule watches
W(x, u_n) = V'(x) F(x, u_n), eq. (w), while the plant follows F(x, sat(u_n)): on an
interval a saturated control governs, eq. (inf-u-sigma0) is not guaranteed, and neither is
the bound of eq. (conv-rate1) from there on. :class:`Saturation` says which controls
saturated and when; a run with any is reported ``not guaranteed``. Its certificate is
still checked on the true trajectory. The module is ROS-free.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Saturation", "saturation_of", "saturated_intervals", "plant_saturation"]


@dataclass(frozen=True)
class Saturation:
    """The actuator's limits and the controls of a run it saturated.

    Attributes
    ----------
    u_min, u_max : tuple of float
        The limits, one per input.
    saturated : ndarray of bool, shape (N,)
        Control n (in the order of the run's events) acted saturated.
    intervals : ndarray, shape (k, 2)
        [from, to) of each stretch of time a saturated control was in force, merged.
    """

    u_min: tuple
    u_max: tuple
    saturated: np.ndarray
    intervals: np.ndarray

    @property
    def count(self) -> int:
        """How many controls acted saturated."""
        return int(np.count_nonzero(self.saturated))

    @property
    def guaranteed(self) -> bool:
        """No control saturated: the actuator applied every one as it was computed."""
        return self.count == 0 and self.intervals.size == 0

    @property
    def time_s(self) -> float:
        """How long a saturated control was in force [s]."""
        return float(np.sum(self.intervals[:, 1] - self.intervals[:, 0])) if len(
            self.intervals) else 0.0

    def first(self, event_times: np.ndarray) -> float | None:
        """The stamp t_n of the first control that saturated (None: none did)."""
        idx = np.flatnonzero(self.saturated)
        return float(np.asarray(event_times)[idx[0]]) if idx.size else None

    def to_json(self, event_times: np.ndarray) -> dict:
        """The limits, the count, the first saturated control's stamp and the intervals."""
        return {"u_min": list(self.u_min), "u_max": list(self.u_max),
                "controls_saturated": self.count, "first_stamp": self.first(event_times),
                "saturated": [bool(x) for x in self.saturated],
                "intervals": self.intervals.tolist(), "time_s": self.time_s,
                "guaranteed": self.guaranteed}

    @classmethod
    def from_json(cls, data: dict) -> Saturation:
        """Back from :meth:`to_json`."""
        return cls(tuple(data["u_min"]), tuple(data["u_max"]),
                   np.array(data["saturated"], dtype=bool),
                   np.array(data["intervals"], dtype=float).reshape(-1, 2))


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def saturated_intervals(applied: Sequence, saturated: Sequence, t_end: float) -> np.ndarray:
    """[from, to) of the time saturated controls were in force, merged: each saturated
    control from its t^a to the next control's t^a (the end of the run for the last; a
    control replaced at the instant it took effect governed nothing).

    Parameters
    ----------
    applied : sequence of (stamp, t_a, ...)
        Every control as it took effect, in order.
    saturated : sequence of (stamp, t_a)
        The ones that acted saturated.
    t_end : float
        The end of the run.
    """
    sat = {_ns(s) for s, *_ in saturated}
    out: list[list[float]] = []
    for i, (stamp, at, *_) in enumerate(applied):
        to = applied[i + 1][1] if i + 1 < len(applied) else t_end
        if _ns(stamp) not in sat or not to > at:
            continue
        if out and out[-1][1] >= at:
            out[-1][1] = max(out[-1][1], to)
        else:
            out.append([float(at), float(to)])
    return np.array(out, dtype=float).reshape(-1, 2)


def saturation_of(u_min: Sequence[float], u_max: Sequence[float], event_times: np.ndarray,
                  applied: Sequence, saturated: Sequence, t_end: float) -> Saturation:
    """The :class:`Saturation` of a run: the plant's books of the controls that took
    effect (``applied``, ``[stamp, t_a, ...]``) and of those that acted saturated
    (``saturated``, ``[stamp, t_a]``) matched to the run's events by stamp (ns), as the
    offline simulators and ``plant_sim`` (``PlantStats.saturated``) keep them."""
    sat = {_ns(s) for s, *_ in saturated}
    flags = np.array([_ns(t) in sat for t in np.asarray(event_times, dtype=float)],
                     dtype=bool)
    return Saturation(tuple(map(float, u_min)), tuple(map(float, u_max)), flags,
                      saturated_intervals(list(applied), saturated, t_end))


def plant_saturation(event_times: np.ndarray, plant, t_end: float) -> Saturation | None:
    """The :class:`Saturation` of a DDS run from the plant's stats (``PlantStats``: its
    ``u_limits``, ``actuation`` and ``saturated`` books); None when they have no limits."""
    if not plant.u_limits:
        return None
    u_min, u_max = plant.u_limits
    return saturation_of(u_min, u_max, event_times, plant.actuation, plant.saturated, t_end)
