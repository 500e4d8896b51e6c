"""The per-sample triggering logic shared by the offline sampled simulator and the node.

:func:`step` is a pure function: given the design, the strategy, the loop state after the
previous sample and a new sample ``(t, p)``, it returns the new loop state and a
:class:`Decision`. The ``trigger_monitor`` node keeps the :class:`LoopState` between
messages; the offline simulator keeps it between loop iterations. Because both call
the same function on the same numbers, their events are identical.

The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from .designs import CLFDesign
from .strategies import Strategy

__all__ = ["LoopState", "Decision", "initial_state", "new_control", "step",
           "certificate_ratio", "TIME_EPS"]

#: a scheduled update is due at the first sample t >= t_next - TIME_EPS (float grids)
TIME_EPS = 1e-9


@dataclass(frozen=True)
class LoopState:
    """What the monitor remembers between samples.

    Attributes
    ----------
    n : int
        Index of the last event (-1 before the first sample).
    t_n : float
        Time of the last event t_n.
    u_n, x_n : tuple of float
        The held control u_n = U(x(t_n)) and the design state x(t_n).
    t_next : float
        Scheduled strategies: time of the next update.
    t_check : float
        petc: time of the next check of P.
    t_start, V_start : float
        Time and V(x) of the first sample (the start of the decay certificate).
    frozen : bool
        V(x(t_n)) = 0 was reached: u is frozen at U(0), no further event.
    """

    n: int = -1
    t_n: float = float("nan")
    u_n: tuple = ()
    x_n: tuple = ()
    t_next: float = math.inf
    t_check: float = math.inf
    t_start: float = float("nan")
    V_start: float = float("nan")
    Gamma_start: float = float("nan")   # Gamma(V_start), computed once per run
    frozen: bool = False
    pending: bool = False           # an event deferred by min_inter_event is waiting
    n_deferred: int = 0             # dwell-time violations (events deferred)


@dataclass(frozen=True)
class Decision:
    """Outcome of one sample: the trigger quantities and, on an event, the new control.

    ``W`` is W(x, u_n) with the control held before this sample (``nan`` on the first
    sample) and ``threshold`` is -sigma gamma(V(x)); ``u`` is None between events.
    ``deferred`` marks a trigger held back by ``min_inter_event`` (a dwell-time violation);
    ``ratio`` is V(x(t)) / Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), the certificate.
    """

    fire: bool
    V: float
    W: float
    threshold: float
    u: Optional[np.ndarray] = None
    deferred: bool = False
    ratio: float = 1.0


def initial_state() -> LoopState:
    """The loop state before the first sample."""
    return LoopState()


def new_control(design: CLFDesign, strategy: Strategy, x: np.ndarray,
                V: float | None = None) -> tuple[np.ndarray, bool]:
    """The control u_n = U(x(t_n)) computed at an event, and whether it is frozen.

    If V(x(t_n)) <= ``v_zero`` the system is at the equilibrium: u is frozen at U(0)
    and no further event is fired (eq. (alg1), pseudocode form).
    """
    V = float(design.V(x)) if V is None else V
    frozen = V <= strategy.v_zero
    u = design.U(np.zeros_like(x) if frozen else x)
    return np.asarray(u, dtype=float), frozen


def _fires(design: CLFDesign, s: Strategy, state: LoopState, t: float, x: np.ndarray,
           u_n: np.ndarray, W: float) -> tuple[bool, LoopState]:
    kind = s.kind
    if kind == "margin":
        return bool(s.margin(design, x, u_n, np.asarray(state.x_n), W=W) >= 0.0), state
    if kind == "scheduled":
        return t >= state.t_next - TIME_EPS, state
    if kind == "periodic":                      # petc: check P on its own grid
        if t < state.t_check - TIME_EPS:
            return False, state
        k = math.floor((t - state.t_start) / s.period + TIME_EPS) + 1
        state = replace(state, t_check=state.t_start + k * s.period)
        return not s.P(design, x, u_n), state
    return True, state                          # continuous: every sample


def step(design: CLFDesign, strategy: Strategy, state: LoopState, t: float,
         p: np.ndarray) -> tuple[LoopState, Decision]:
    """Process one sample of the physical state ``p = p(t)`` with ``strategy``.

    The first sample always fires (u_0 = U(x(t_0))). For the event rule, later samples
    fire when W(x, u_n) >= -sigma gamma(V(x)), the sampled form of eq.
    (inf-u-sigma-eq-n); the other strategies are in :mod:`lyapet_ros.strategies`. When an
    event finds V(x) <= ``v_zero`` the control is frozen at U(0) (eq. (alg1)).
    """
    x = design.to_design(p)
    V = float(design.V(x))
    threshold = -strategy.sigma * float(design.gamma(V))
    deferred = False
    if state.n < 0:
        fire, W = True, float("nan")
        state = replace(state, t_start=float(t), V_start=V,
                        Gamma_start=float(design.rate.Gamma(V)) if V > 0 else -math.inf,
                        t_check=float(t) + (strategy.period if strategy.kind == "periodic"
                                            else math.inf))
    else:
        u_n = np.asarray(state.u_n)
        W = float(design.W(x, u_n))
        fire, state = (False, state) if state.frozen else _fires(design, strategy, state,
                                                                 t, x, u_n, W)
        fire = fire or state.pending
        if fire and t - state.t_n < strategy.min_inter_event - TIME_EPS:
            # dwell-time violation: defer to the earliest allowed time t_n + min_inter_event
            deferred = not state.pending
            state = replace(state, pending=True,
                            n_deferred=state.n_deferred + (1 if deferred else 0))
            fire = False
    ratio = certificate_ratio(design, strategy, state, t, V)
    if not fire:
        return state, Decision(False, V, W, threshold, deferred=deferred, ratio=ratio)
    u, frozen = new_control(design, strategy, x, V)
    t_next = (strategy.next_update(design, float(t), x, np.asarray(p, dtype=float), u)
              if strategy.kind == "scheduled" and not frozen else math.inf)
    new = replace(state, n=state.n + 1, t_n=float(t), u_n=tuple(float(v) for v in u),
                  x_n=tuple(float(v) for v in x), t_next=t_next, frozen=frozen, pending=False)
    return new, Decision(True, V, W, threshold, u, ratio=ratio)


def certificate_ratio(design: CLFDesign, strategy: Strategy, state: LoopState, t: float,
                      V: float) -> float:
    """V(x(t)) / Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), eq. (conv-rate1).

    0 when V = 0, inf when V > 0 after the bound has reached 0 (finite-time rates).
    """
    if V <= strategy.v_zero:
        return 0.0
    if state.V_start <= 0.0:
        return math.inf
    # = decay_bound(rate, V_start, sigma, t - t_start), without Gamma(V_start) per sample
    b = float(design.rate.Gamma_inv(state.Gamma_start - strategy.sigma * (t - state.t_start)))
    return V / b if b > 0 else math.inf
