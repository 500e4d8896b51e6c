"""Delay between the sample that fires a control and the control taking effect.

Two things, both **lyapet's own extension** of the paper (argued in ``docs/delay.md``):

* :class:`NetworkDelay` -- the offline model of a sensor-to-actuator delay: control n,
  stamped t_n, arrives at t_n + d_n with d_n = delay + jitter w_n, w_n uniform on
  [-1, 1] from a seeded generator (netem's default distribution), eq. (d-net);
* :class:`DelayPlan` -- the delay-aware rule for a known bound d: with timestamped
  actuation (:mod:`lyapet_plant_sim.core.playout`, eq. (d-apply)) control n acts from
  t_n + D h; the rule runs on the state *predicted* at that time under the controls
  already sent (eq. (d-predict)), fires early when the margin of the control in force
  would reach 0 before a new one could act (eq. (d-fire)), and computes
  u_n = U(x_hat(t_n + D h)) (eq. (d-comp)).

:class:`Actuation` is what a run reports of it: when each control took effect.
The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.numerics import percentiles
from lyapet_plant_sim.core.params import param, validate
from lyapet_plant_sim.core.playout import playout_delay
from lyapet_plant_sim.core.sampling import sample_time

__all__ = ["NetworkDelay", "DelayPlan", "delay_plan", "Actuation", "actuation_of",
           "WINDOW_POINTS"]

#: eq. (d-fire): the margin is checked at this many points of each window
#: [t + D h, t + (D + 1) h]
WINDOW_POINTS = 4


@dataclass(frozen=True)
class NetworkDelay:
    """An offline sensor-to-actuator delay, eq. (d-net) (lyapet's extension)."""

    delay: float = param(0.0, "sensor-to-actuator delay of every control, offline [s]",
                         low=0.0)
    jitter: float = param(0.0, "uniform jitter of the offline delay: d_n in [delay - "
                          "jitter, delay + jitter], never below 0 [s]", low=0.0)
    delay_seed: int = param(0, "seed of the offline jitter", low=0)
    delay_trace: tuple = param((), "measured delays d_0, d_1, ... replayed in order instead "
                               "of delay +- jitter (cycled when the run has more controls) "
                               "[s]")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def on(self) -> bool:
        """Whether controls are delayed at all."""
        return self.delay > 0.0 or self.jitter > 0.0 or bool(self.delay_trace)

    def draws(self) -> np.random.Generator:
        """The generator of the jitter (one per run, seeded)."""
        return np.random.default_rng(self.delay_seed)

    def of(self, n: int, rng: np.random.Generator) -> float:
        """Control n's delay d_n (from the trace when there is one)."""
        if self.delay_trace:
            return max(float(self.delay_trace[n % len(self.delay_trace)]), 0.0)
        if self.jitter <= 0.0:
            return self.delay
        return max(self.delay + self.jitter * float(rng.uniform(-1.0, 1.0)), 0.0)


@dataclass(frozen=True)
class DelayPlan:
    """The delay-aware rule's view of the plant: the delay D h in force and the model
    that predicts across it (lyapet's extension, ``docs/delay.md``).

    Parameters
    ----------
    delay_bound : float
        The declared bound d on the sensor-to-actuator delay (0: none; the plan is then
        the sample-aware rule, which predicts over the next sample interval only).
    h : float
        The monitor's sample period.
    prop : ZohPropagator
        The plant's propagator (the model the prediction uses).
    robust : RobustConstants, optional
        The robust rule's constants (:mod:`lyapet_ros.core.robust`, docs/robustness.md):
        with declared bounds on noise, disturbance and mismatch the rule fires on the
        predicted margin tightened by what they can hide; None: the sample-aware rule.
    """

    delay_bound: float
    h: float
    prop: ZohPropagator = field(repr=False, compare=False)
    robust: Any = field(default=None, repr=False, compare=False)

    @property
    def D(self) -> int:
        """Samples between a control's stamp and its effect."""
        return int(round(self.d / self.h))

    @property
    def d(self) -> float:
        """D h, eq. (d-apply)."""
        return playout_delay(self.delay_bound, self.h)

    def predict(self, t: float, p: np.ndarray, schedule: tuple) -> np.ndarray:
        """The physical states at t + D h + j h / WINDOW_POINTS, j = 0 .. WINDOW_POINTS,
        from p = x(t) under ``schedule`` (eq. (d-predict)): ``(t_a, u)`` pairs in time
        order, the first in force at t, each acting from its t_a; the last one acts over
        the whole window."""
        h, prop = self.h, self.prop
        x, u = np.asarray(p, dtype=float), schedule[0][1]
        m_at = 0                                         # samples after t of the flow start
        for t_b, u_b in schedule[1:]:
            m = int(round((t_b - t) / h))
            if m > m_at:
                x = prop.flow(x, u, t + sample_time(m_at, h)).sample(m - m_at, h)
                m_at = m
            u = u_b
        offsets = sample_time(self.D - m_at, h) + (h / WINDOW_POINTS) * np.arange(
            WINDOW_POINTS + 1)
        return prop.flow(x, u, t + sample_time(m_at, h)).states_after(offsets)


def delay_plan(run: Any, design: Any, aware: bool = False, robust: Any = None
               ) -> DelayPlan | None:
    """The plan of a run's settings (a :class:`~lyapet_plant_sim.core.run_config.RunConfig`
    with ``delay_bound`` and ``sample_period``) for ``design``'s plant. With ``delay_bound``
    0 it is the sample-aware rule's (D = 0) when ``aware``
    (:func:`~lyapet_ros.core.trigger.sample_aware`), else
    None (the paper's rule as it stands); ``robust``: the robust rule's constants."""
    if run.delay_bound <= 0 and not aware:
        return None
    return DelayPlan(max(run.delay_bound, 0.0), run.sample_period,
                     ZohPropagator(design.model, design.model_params), robust)



@dataclass(frozen=True)
class Actuation:
    """When each control took effect (lyapet's extension, ``docs/delay.md``).

    Attributes
    ----------
    delay_bound : float
        The declared bound d (0: the paper's rule, no playout).
    applied_at : ndarray, shape (N,)
        t_n^a, the time control n took effect (nan: never, within the run).
    late : ndarray of bool, shape (N,)
        Control n came after its time t_n + D h (the delay-aware rule's guarantee does
        not cover the interval it governs).
    """

    delay_bound: float
    applied_at: np.ndarray
    late: np.ndarray

    def delays(self, event_times: np.ndarray) -> np.ndarray:
        """The actuation delays t_n^a - t_n."""
        return self.applied_at - np.asarray(event_times, dtype=float)[:self.applied_at.size]

    @property
    def late_controls(self) -> int:
        """How many controls came after their time."""
        return int(np.count_nonzero(self.late))

    def to_json(self, event_times: np.ndarray) -> dict:
        """Per control and summarised: ``applied_at``, ``late``, ``delay_s`` percentiles."""
        return {"delay_bound": self.delay_bound,
                "applied_at": [None if not math.isfinite(a) else float(a)
                               for a in self.applied_at],
                "late": [bool(x) for x in self.late], "late_controls": self.late_controls,
                "delay_s": percentiles(self.delays(event_times))}

    @classmethod
    def from_json(cls, data: dict) -> Actuation:
        """Back from :meth:`to_json`."""
        return cls(float(data["delay_bound"]),
                   np.array([math.nan if a is None else a for a in data["applied_at"]],
                            dtype=float), np.array(data["late"], dtype=bool))


def actuation_of(event_times: np.ndarray, applied: list, delay_bound: float) -> Actuation:
    """The :class:`Actuation` of a DDS run: the plant's ``[stamp, t_a, late]`` books
    (``PlantStats.actuation``) matched to the controls the meter saw, by stamp (ns)."""
    by_stamp = {int(round(s * 1e9)): (at, late) for s, at, late in applied}
    got = [by_stamp.get(int(round(t * 1e9)), (math.nan, False)) for t in event_times]
    return Actuation(delay_bound, np.array([g[0] for g in got], dtype=float),
                     np.array([g[1] for g in got], dtype=bool))
