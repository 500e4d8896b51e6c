"""Whether a fleet keeps up, said while it runs (``lyapet fleet``).

Each worker writes, about once a wall second, the pace of its vehicles so far
(:func:`worker_status`: samples published, samples late, the worst lateness, the controls
applied and their worst actuation delay, the sim time reached) to a small JSON file
(:func:`write_status`, replaced atomically). The parent reads them while it waits
(:class:`FleetWatch`) and says once, on stderr, as soon as the fleet falls behind: a
late fraction at or above the target once enough samples are in, or a control that acted
more than a sampling period (and the delay bound, if any) after its stamp. The same
verdict goes into the report (``aggregate.kept_up``, ``aggregate.fell_behind``).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from lyapet_plant_sim.core.playout import TIME_EPS

__all__ = ["LATE_TARGET", "MIN_SAMPLES", "worker_status", "write_status", "FleetWatch",
           "behind", "too_late", "too_delayed"]

#: a fleet keeps up while fewer than this fraction of its samples are late
LATE_TARGET = 0.01
#: samples (all vehicles) before a late fraction is judged
MIN_SAMPLES = 200


def too_late(samples: int, late: int) -> bool:
    """Whether ``late`` of ``samples`` misses the target (:data:`LATE_TARGET`)."""
    return late >= LATE_TARGET * samples


def too_delayed(delay: float, h: float, delay_bound: float = 0.0) -> bool:
    """Whether a control that acted ``delay`` after its stamp came later than a period
    ``h`` plus the delay the run allows by design (to the sim-time grid's rounding: one
    that acted at the next sample is not late)."""
    return h > 0 and delay > h + delay_bound + TIME_EPS


def worker_status(plants, sample_period: float, delay_bound: float = 0.0) -> dict:
    """The pace of one worker's plants so far (``delay_bound``: the actuation delay the
    run allows by design, lyapet's delay-aware rule)."""
    samples = late = applied = 0
    worst_late_ns, worst_delay, sim_t = 0, 0.0, None
    for p in plants:
        samples += p.samples_published
        late += p.pace.late
        worst_late_ns = max(worst_late_ns, p.pace.max_lateness_ns)
        acts = p.plant.playout.applied
        applied += len(acts)
        for a in acts[-50:]:                       # the recent ones (a status a second)
            worst_delay = max(worst_delay, a.at - a.stamp)
        t = p.t_of(max(p.k, 0))
        sim_t = t if sim_t is None else min(sim_t, t)
    return {"samples": samples, "late": late, "max_lateness_s": worst_late_ns * 1e-9,
            "controls_applied": applied, "max_actuation_delay_s": worst_delay,
            "sim_t": sim_t or 0.0, "sample_period": sample_period,
            "delay_bound": delay_bound}


def write_status(path: str | os.PathLike, status: dict) -> None:
    """Write ``status`` to ``path`` atomically (a reader never sees half a file)."""
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(status))
    os.replace(tmp, path)


def behind(statuses: list[dict]) -> str | None:
    """Why the fleet whose workers report ``statuses`` is behind, or None while it keeps
    up (too few samples yet also counts as keeping up)."""
    samples = sum(s["samples"] for s in statuses)
    late = sum(s["late"] for s in statuses)
    delay = max((s["max_actuation_delay_s"] for s in statuses), default=0.0)
    h = max((s["sample_period"] for s in statuses), default=0.0)
    bound = max((s.get("delay_bound", 0.0) for s in statuses), default=0.0)
    allowed = h + bound
    reasons = []
    if samples >= MIN_SAMPLES and too_late(samples, late):
        worst = max(s["max_lateness_s"] for s in statuses)
        reasons.append(f"{100 * late / samples:.1f} % of samples late (target < "
                       f"{100 * LATE_TARGET:g} %), up to {worst:.3g} s")
    if too_delayed(delay, h, bound):
        reasons.append(f"a control acted {delay:.3g} s after its stamp (more than "
                       f"{allowed:g} s: the period h" + (" and the delay bound" if allowed > h
                                                      else "") + ")")
    if not reasons:
        return None
    t = min(s["sim_t"] for s in statuses)
    return f"falling behind at sim t = {t:.2f} s: " + "; ".join(reasons)


class FleetWatch:
    """The parent's reader of the workers' status files; :meth:`poll` returns the verdict
    the first time the fleet is behind, and :attr:`fell_behind` keeps it."""

    def __init__(self, paths: list[Path]):
        self.paths = paths
        self.fell_behind: str | None = None

    def _read(self) -> list[dict] | None:
        statuses = []
        for p in self.paths:
            try:
                statuses.append(json.loads(Path(p).read_text()))
            except (OSError, ValueError):
                return None                     # a worker not started yet
        return statuses

    def poll(self) -> str | None:
        """The verdict when it is new, else None."""
        if self.fell_behind is not None:
            return None
        statuses = self._read()
        if statuses is None:
            return None
        self.fell_behind = behind(statuses)
        return self.fell_behind

    def all_ready(self) -> bool:
        """Whether every worker says its plants are ready to start their clocks."""
        statuses = self._read()
        return statuses is not None and all(s.get("ready") for s in statuses)

    def all_done(self) -> bool:
        """Whether every worker says its plants are done and its meters finished."""
        statuses = self._read()
        return statuses is not None and all(s.get("done") for s in statuses)
