"""The per-sample triggering logic shared by the offline sampled simulator and the node.

:func:`step` is a pure function: given the design, the rule, the loop state after the
previous sample and a new sample ``(t, x)``, it returns the new loop state and a
:class:`Decision`. The ``trigger_monitor`` node keeps the :class:`LoopState` between
messages; the offline simulator keeps it between loop iterations. Because both call
the same function on the same numbers, their events are identical.

The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from lyapet_plant_sim.params import param, validate

from .designs import CLFDesign

__all__ = ["TriggerConfig", "LoopState", "Decision", "initial_state", "new_control", "step"]


@dataclass(frozen=True)
class TriggerConfig:
    """Settings of the event rule, eq. (alg1)."""

    sigma: float = param(0.9, "fraction of the continuous-time decay rate kept",
                         low=0.0, high=1.0, low_open=True, high_open=True)
    v_zero: float = param(1e-20, "V at or below this counts as V(x) = 0 (freeze, eq. (alg1))",
                          low=0.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class LoopState:
    """What the monitor remembers between samples.

    Attributes
    ----------
    n : int
        Index of the last event (-1 before the first sample).
    t_n : float
        Time of the last event t_n.
    u_n : tuple of float
        The held control u_n = U(x(t_n)).
    t_start, V_start : float
        Time and V(x) of the first sample (the start of the decay certificate).
    frozen : bool
        V(x(t_n)) = 0 was reached: u is frozen at U(0), no further event.
    """

    n: int = -1
    t_n: float = float("nan")
    u_n: tuple = ()
    t_start: float = float("nan")
    V_start: float = float("nan")
    frozen: bool = False


@dataclass(frozen=True)
class Decision:
    """Outcome of one sample: the trigger quantities and, on an event, the new control.

    ``W`` is W(x, u_n) with the control held before this sample (``nan`` on the first
    sample) and ``threshold`` is -sigma gamma(V(x)); ``u`` is None between events.
    """

    fire: bool
    V: float
    W: float
    threshold: float
    u: Optional[np.ndarray] = None


def initial_state() -> LoopState:
    """The loop state before the first sample."""
    return LoopState()


def step(design: CLFDesign, config: TriggerConfig, state: LoopState, t: float,
         x: np.ndarray) -> tuple[LoopState, Decision]:
    """Process one sample ``x = x(t)`` (design coordinates) with the event rule, eq. (alg1).

    The first sample always fires (u_0 = U(x(t_0))). Later samples fire when
    W(x, u_n) >= -sigma gamma(V(x)), the sampled form of eq. (inf-u-sigma-eq-n). When an
    event finds V(x) <= ``v_zero`` the control is frozen at U(0), as in the pseudocode
    of eq. (alg1).
    """
    V = float(design.V(x))
    threshold = -config.sigma * float(design.gamma(V))
    if state.n < 0:
        fire, W = True, float("nan")
        state = replace(state, t_start=float(t), V_start=V)
    else:
        W = float(design.W(x, np.asarray(state.u_n)))
        fire = (not state.frozen) and W >= threshold
    if not fire:
        return state, Decision(False, V, W, threshold)
    u, frozen = new_control(design, config, x, V)
    new = replace(state, n=state.n + 1, t_n=float(t), u_n=tuple(float(v) for v in u),
                  frozen=frozen)
    return new, Decision(True, V, W, threshold, u)


def new_control(design: CLFDesign, config: TriggerConfig, x: np.ndarray,
                V: float | None = None) -> tuple[np.ndarray, bool]:
    """The control u_n = U(x(t_n)) computed at an event, and whether it is frozen.

    If V(x(t_n)) <= ``v_zero`` the system is at the equilibrium: u is frozen at U(0)
    and no further event is fired (eq. (alg1), pseudocode form).
    """
    V = float(design.V(x)) if V is None else V
    frozen = V <= config.v_zero
    u = design.U(np.zeros_like(x) if frozen else x)
    return np.asarray(u, dtype=float), frozen
