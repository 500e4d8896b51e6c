"""The triggering logic of one sample, shared by the node, the offline simulators and the
predictor; home of the event rule's comparison (:func:`event_margin`).

:func:`step` is a pure function: given a configured :class:`Rule`, the loop state after
the previous sample and a new sample ``(t, p)``, it returns the new loop state and a
:class:`Decision`. The ``trigger_monitor`` node keeps the :class:`LoopState` between
messages; the offline simulator keeps it between loop iterations. Both call the same
function on the same numbers, so their events are identical. V(x) and gamma(V(x)) are
computed once per sample (:class:`Sample`) and handed to the rule.

Rules come in four families, each asked for what it owns:

* :class:`MarginRule` -- fires when its margin, a function of the state, reaches 0
  (the event rule, Seuret's and Tabuada's); the exact simulator locates the crossing;
* :class:`ScheduledRule` -- the next update time is fixed at an event (self-triggered,
  time-triggered, predictive);
* :class:`CheckedRule` -- a predicate checked on its own periodic grid (periodic
  event-triggered control);
* :class:`ContinuousRule` -- a new control at every sample.

The concrete rules and their registry are in :mod:`lyapet_ros.core.strategies`. The module is
ROS-free.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, NamedTuple

import numpy as np

from lyapet_ros.core.certificate import DecayBound
from lyapet_ros.core.delay import DelayPlan
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.rate import v_leave
from lyapet_ros.core.robust import robust_fires, tightening

__all__ = ["event_margin", "Rule", "MarginRule", "ScheduledRule", "CheckedRule",
           "ContinuousRule", "Sample", "LoopState", "Decision", "OutOfDomain", "observe",
           "step", "new_control", "rebase", "check_state", "sample_aware", "TIME_EPS"]

#: a scheduled update is due at the first sample t >= t_next - TIME_EPS (float grids)
TIME_EPS = 1e-9

_EMPTY = np.zeros(0)


def event_margin(W: Any, gamma_V: Any, sigma: float) -> tuple[Any, Any]:
    """The margin ``W(x, u_n) + sigma gamma(V(x))`` and whether the event fires.

    The next event t_{n+1} is the first time the margin reaches 0 from below, eq.
    (inf-u-sigma-eq-n). Broadcasts over arrays (the exact locator scans with it).

    Parameters
    ----------
    W : float or ndarray
        W(x, u_n) = V'(x) F(x, u_n), eq. (w), with the control held since t_n.
    gamma_V : float or ndarray
        gamma(V(x)).
    sigma : float
        The fraction of the rate kept, 0 < sigma < 1.

    Returns
    -------
    margin, fires
        The margin (its zero is the event) and the comparison.
    """
    margin = W + sigma * gamma_V
    return margin, margin >= 0.0   # eq. (alg1): fire when W(x, u_n) >= -sigma gamma(V(x))


class OutOfDomain(ValueError):
    """A sample the design cannot be evaluated at, or whose control is not finite.

    ``kind`` is the counter it goes to: ``out_of_domain`` (V, gamma(V), Gamma(V) or W not
    finite, or V beyond the range of Gamma) or ``non_finite_control`` (U(x) not finite).
    :func:`step` raises it before it changes anything, so no control is computed from
    such a sample.
    """

    def __init__(self, kind: str, detail: str):
        self.kind, self.detail = kind, detail
        super().__init__(f"{kind}: {detail}")

    def __reduce__(self):                 # picklable: raised in worker processes too
        return type(self), (self.kind, self.detail)


class Sample(NamedTuple):
    """The quantities of one sample, computed once: time, physical and design state,
    V(x) and gamma(V(x)); ``xs`` is x as a list of floats for the closed forms (None
    without them)."""

    t: float
    p: np.ndarray
    x: np.ndarray
    V: float
    gamma_V: float
    xs: list | None = None


def check_state(design: CLFDesign, p: np.ndarray) -> None:
    """Refuse a physical state at which V, gamma(V), Gamma(V) or U(x) is not finite (or
    Gamma(V) is beyond Gamma's range): :class:`OutOfDomain`."""
    s = observe(design, 0.0, np.asarray(p, dtype=float))
    Gamma = float(design.rate.Gamma(s.V)) if s.V > 0 else -math.inf
    if not (math.isfinite(s.V) and math.isfinite(s.gamma_V) and Gamma < design.rate.Gamma_high):
        raise OutOfDomain("out_of_domain", f"V = {s.V:g}, gamma(V) = {s.gamma_V:g}")
    u = np.asarray(design.U(s.x), dtype=float)
    if not np.isfinite(u).all():
        raise OutOfDomain("non_finite_control", f"U(x) = {u.tolist()}")


def observe(design: CLFDesign, t: float, p: np.ndarray) -> Sample:
    """The :class:`Sample` of the physical state ``p`` at time ``t``
    (:meth:`CLFDesign.point`)."""
    x, xs, V, gamma_V = design.point_lists(p)
    return Sample(float(t), p, x, V, gamma_V, xs)


@dataclass(frozen=True)
class LoopState:
    """What the monitor remembers between samples.

    Attributes
    ----------
    n : int
        Index of the last event (-1 before the first sample).
    t_n : float
        Time of the last event t_n.
    u_n, x_n : ndarray
        The held control u_n = U(x(t_n)) and the design state x(t_n).
    u_list : list or None
        u_n as a list of floats (the closed forms' argument, made once per event; None:
        from u_n when needed).
    t_next : float
        Scheduled rules: time of the next update.
    t_check : float
        Checked rules: time of the next check of the predicate.
    t_start : float
        Time of the first sample (and of the last sigma change: the grid of checked
        rules starts there).
    bound : DecayBound or None
        The certificate of eq. (conv-rate1) since the first sample.
    frozen : bool
        V(x(t_n)) = 0 was reached: u is frozen at U(0), and the next event fires only
        once V exceeds ``v_leave(v_zero)`` (the loop left the equilibrium).
    pending : bool
        An event deferred by ``min_inter_event`` is waiting.
    schedule : tuple of (float, ndarray)
        The delay-aware rule (:class:`~lyapet_ros.core.delay.DelayPlan`): the controls
        sent, as ``(t_a, u)`` with t_a the time each acts from, the one in force first.
    """

    n: int = -1
    t_n: float = float("nan")
    u_n: np.ndarray = field(default_factory=lambda: _EMPTY, compare=False)
    x_n: np.ndarray = field(default_factory=lambda: _EMPTY, compare=False)
    u_list: list | None = field(default=None, compare=False)
    t_next: float = math.inf
    t_check: float = math.inf
    t_start: float = float("nan")
    bound: DecayBound | None = field(default=None, compare=False)
    frozen: bool = False
    pending: bool = False
    schedule: tuple = field(default=(), compare=False)


class Decision(NamedTuple):
    """Outcome of one sample: the trigger quantities and, on an event, the new control.

    ``W`` is W(x, u_n) with the control held before this sample (``nan`` on the first
    sample) and ``threshold`` is -sigma gamma(V(x)); ``u`` is None between events.
    ``deferred`` marks a trigger held back by ``min_inter_event`` (a dwell-time violation);
    ``ratio`` is V(x(t)) / Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), the certificate;
    ``V_measured`` is V of the measured sample (``V`` is the predicted one's under the
    delay-aware rule), which the rate on every interval is checked with.
    """

    fire: bool
    V: float
    W: float
    threshold: float
    u: np.ndarray | None = None
    deferred: bool = False
    ratio: float = 1.0
    V_measured: float = math.nan


@dataclass(frozen=True)
class Rule(ABC):
    """A triggering rule configured for one design (built by :mod:`.strategies`).

    Attributes
    ----------
    design : CLFDesign
        The CLF, its feedback and the plant.
    sigma : float
        The fraction of the continuous-time rate the certificate keeps.
    v_zero : float
        V at or below it counts as V(x) = 0 (the control freezes at U(0)).
    min_inter_event : float
        Events closer than this are deferred to t_n + min_inter_event (0 = off).
    guaranteed : bool
        Whether the theory guarantees the decay bound for this configuration.
    note : str
        Where the rule's numbers come from, and any warning.
    """

    name: ClassVar[str] = ""
    label: ClassVar[str] = ""        # the rule's source, e.g. its equation in the paper

    design: CLFDesign = field(repr=False, compare=False)
    sigma: float = float("nan")
    v_zero: float = 0.0
    min_inter_event: float = 0.0
    guaranteed: bool = True
    note: str = ""

    def first(self, loop: LoopState, t: float) -> LoopState:
        """The loop state after the first sample at ``t`` (a checked rule sets its grid)."""
        return loop

    @abstractmethod
    def fires(self, s: Sample, W: float, loop: LoopState) -> tuple[bool, LoopState]:
        """Whether sample ``s`` triggers an event (W = W(x, u_n)); the rule may update
        its part of the loop state."""

    def next_update(self, t_n: float, x_n: np.ndarray, p_n: np.ndarray,
                    u_n: np.ndarray) -> float:
        """Time of the next update scheduled at an event at t_n (inf: none)."""
        return math.inf

    def dwell_bound(self, tau_min: float) -> float | None:
        """The dwell time the theory guarantees for this configuration, given tau_min(x0)
        of eq. (tau-min); None when it guarantees none."""
        return None


class MarginRule(Rule):
    """A rule that fires when its margin, a function of the state, reaches 0."""

    @abstractmethod
    def margin(self, X: np.ndarray, u_n: np.ndarray, x_n: np.ndarray,
               W: Any = None, gamma_V: Any = None) -> tuple[Any, Any]:
        """``(margin, fires)`` at design states ``X`` (broadcasts); ``W`` = W(X, u_n) and
        ``gamma_V`` = gamma(V(X)) when the caller has them already."""

    def fires(self, s: Sample, W: float, loop: LoopState) -> tuple[bool, LoopState]:
        return bool(self.margin(s.x, loop.u_n, loop.x_n, W=W, gamma_V=s.gamma_V)[1]), loop


class ScheduledRule(Rule):
    """A rule whose next update time is fixed at each event (:meth:`next_update`)."""

    def fires(self, s: Sample, W: float, loop: LoopState) -> tuple[bool, LoopState]:
        return s.t >= loop.t_next - TIME_EPS, loop

    @abstractmethod
    def next_update(self, t_n: float, x_n: np.ndarray, p_n: np.ndarray,
                    u_n: np.ndarray) -> float:
        """Time of the next update after an event at t_n."""


@dataclass(frozen=True)
class CheckedRule(Rule):
    """A predicate checked every ``period`` on its own grid from t_0; fires when false."""

    period: float = float("nan")

    def first(self, loop: LoopState, t: float) -> LoopState:
        return replace(loop, t_check=t + self.period)

    @abstractmethod
    def P(self, x: np.ndarray, u: np.ndarray, W: float | None = None,
          V: float | None = None) -> bool:
        """The predicate; the rule keeps u_n while it holds."""

    def fires(self, s: Sample, W: float, loop: LoopState) -> tuple[bool, LoopState]:
        if s.t < loop.t_check - TIME_EPS:
            return False, loop
        k = math.floor((s.t - loop.t_start) / self.period + TIME_EPS) + 1
        loop = replace(loop, t_check=loop.t_start + k * self.period)
        return not self.P(s.x, loop.u_n, W=W, V=s.V), loop


class ContinuousRule(Rule):
    """A new control at every sample: the continuous-time controller, sampled."""

    def fires(self, s: Sample, W: float, loop: LoopState) -> tuple[bool, LoopState]:
        return True, loop


def sample_aware(sampling: str, rule: Rule) -> bool:
    """Whether ``rule`` is checked sample-aware: ``sampling`` is ``aware`` and the rule has
    a margin to predict (event, tabuada, seuret; docs/rate.md)."""
    return sampling == "aware" and isinstance(rule, MarginRule)


def new_control(rule: Rule, x: np.ndarray, V: float | None = None, xs: list | None = None
                ) -> tuple[np.ndarray, bool]:
    """The control u_n = U(x(t_n)) computed at an event, and whether it is frozen.

    If V(x(t_n)) <= ``v_zero`` the system is at the equilibrium: u is frozen at U(0)
    (the pseudocode form of the algorithm, where x(t_n) = 0 stops it) until V exceeds
    ``v_leave(v_zero)`` (lyapet's reading in floating point: the open loop drifts). With ``xs`` (x
    as a list of floats) and an affine loop, U(x) = K x from its closed form
    (:class:`~lyapet_ros.core.point_forms.PointForms`).
    """
    d = rule.design
    V = float(d.V(x)) if V is None else V
    frozen = V <= rule.v_zero
    f = d.forms
    if xs is not None and f is not None and f.U is not None:
        return np.array(f.U([0.0] * len(xs) if frozen else xs)), frozen
    return np.asarray(d.U(np.zeros_like(x) if frozen else x), dtype=float), frozen


def step(rule: Rule, loop: LoopState, t: float, p: np.ndarray,
         plan: DelayPlan | None = None) -> tuple[LoopState, Decision]:
    """Process one sample of the physical state ``p = p(t)``.

    The first sample always fires (u_0 = U(x(t_0)), in force from t_0); later ones fire
    as the rule says. A trigger closer than ``min_inter_event`` to t_n is deferred to the
    first sample at or after t_n + min_inter_event (a dwell-time violation).

    With a ``plan`` (the delay-aware rule, lyapet's extension, ``docs/delay.md``) the rule
    runs on the sample predicted at t + D h, the time a control fired now would act from
    (eq. (d-predict)); a margin rule also fires when its margin would reach 0 within
    [t + D h, t + (D + 1) h], before a control fired at the next sample could act
    (eq. (d-fire)); and u_n = U(x_hat(t + D h)) (eq. (d-comp)). With D = 0 (a plan of
    ``delay_bound`` 0) this is the sample-aware rule (docs/rate.md): the rule runs on the
    sample itself and also fires when its margin would reach 0 before the next sample.
    Window points at the equilibrium (V <= v_zero) never fire. The certificate ratio is
    always the measured sample's.
    """
    s = observe(rule.design, t, p)
    if not (math.isfinite(s.V) and math.isfinite(s.gamma_V)):
        raise OutOfDomain("out_of_domain", f"V = {s.V:g}, gamma(V) = {s.gamma_V:g}")
    e, window = s, None                      # the sample the rule runs on
    deferred = False
    if loop.n < 0:
        fire, W = True, float("nan")
        rate = rule.design.rate
        bound = DecayBound.start(rate, s.t, s.V, rule.sigma)
        if not bound.Gamma0 < rate.Gamma_high:
            raise OutOfDomain("out_of_domain", f"Gamma(V) = {bound.Gamma0:g} with V = "
                              f"{s.V:g}: the bound needs Gamma(V) < {rate.Gamma_high:g}")
        loop = rule.first(replace(loop, t_start=s.t, bound=bound), s.t)
    else:
        if plan is not None:
            loop = replace(loop, schedule=_in_force(loop.schedule, s.t))
            e, window = _ahead(rule, plan, loop.schedule, s)
        W = rule.design.W_point(e.x, loop.u_n, e.xs, loop.u_list)
        if not math.isfinite(W):
            raise OutOfDomain("out_of_domain", f"W(x, u_n) = {W:g}")
        fire, loop = _fires(rule, e, W, loop, window, plan)
        fire = fire or loop.pending
        if fire and e.t - loop.t_n < rule.min_inter_event - TIME_EPS:
            deferred, fire = not loop.pending, False
            loop = replace(loop, pending=True)
    threshold = -rule.sigma * e.gamma_V
    c = None if plan is None else plan.robust
    v_ult = c.V_ult if c is not None and c.useful else 0.0
    ratio = loop.bound.ratio_at(s.t, s.V, rule.v_zero, v_ult)     # eq. (conv-rate1)
    if not fire:
        return loop, Decision(False, e.V, W, threshold, deferred=deferred, ratio=ratio,
                              V_measured=s.V)
    u, frozen = new_control(rule, e.x, e.V, e.xs)
    if not np.isfinite(u).all():
        raise OutOfDomain("non_finite_control", f"U(x) = {u.tolist()}")
    t_next = math.inf if frozen else rule.next_update(e.t, e.x, np.asarray(e.p, dtype=float),
                                                      u)
    loop = replace(loop, n=loop.n + 1, t_n=e.t, u_n=u, x_n=np.array(e.x, dtype=float),
                   u_list=u.tolist(),
                   t_next=t_next, frozen=frozen, pending=False,
                   schedule=() if plan is None else (*loop.schedule, (e.t, u)))
    return loop, Decision(True, e.V, W, threshold, u, ratio=ratio, V_measured=s.V)


def _fires(rule: Rule, e: Sample, W: float, loop: LoopState, window: np.ndarray | None,
           plan: DelayPlan | None = None) -> tuple[bool, LoopState]:
    """Whether the rule fires at the sample ``e`` (the loop's state may change with it):
    a loop frozen at the equilibrium once V exceeds ``v_leave(v_zero)``; otherwise the
    rule itself, and with a predicted ``window`` also a margin that would reach 0 within
    it, eq. (d-fire); with the robust rule's constants (``plan.robust``) its tightened
    margin and regularisation, eq. (rob-fire)."""
    if loop.frozen:                           # at the equilibrium until it drifts off
        return e.V > v_leave(rule.v_zero), loop
    if plan is not None and plan.robust is not None and window is not None:
        return _robust(rule, plan.robust, e, window, loop), loop
    fire, loop = rule.fires(e, W, loop)
    if window is not None and not fire and isinstance(rule, MarginRule):
        fire = _window_fires(rule, window, loop)                              # (d-fire)
    return fire, loop


def _robust(rule: Rule, c: Any, e: Sample, window: np.ndarray, loop: LoopState) -> bool:
    """The robust rule at the sample ``e`` (docs/robustness.md, eq. (rob-fire)): the event
    margin over the predicted window, tightened by what noise, disturbance and mismatch
    can hide (window points at the equilibrium left out, as the sample-aware rule does)."""
    d = rule.design
    V = np.asarray(d.V(window), dtype=float)
    m = np.asarray(rule.margin(window, loop.u_n, loop.x_n, gamma_V=d.gamma(V))[0],
                   dtype=float)
    R = m + tightening(c, window, loop.u_n, V)
    keep = V > rule.v_zero
    keep[0] = True
    return robust_fires(c, float(np.max(R[keep])), e.V, float(d.V(loop.x_n)), e.t, loop.t_n)


def _in_force(schedule: tuple, t: float) -> tuple:
    """``schedule`` from the control in force at ``t`` on (those it replaced dropped)."""
    i = 0
    while i + 1 < len(schedule) and schedule[i + 1][0] <= t + TIME_EPS:
        i += 1
    return schedule[i:]


def _window_fires(rule: MarginRule, window: np.ndarray, loop: LoopState) -> bool:
    """Whether the margin fires at a point of the predicted window away from the
    equilibrium (at V <= v_zero the rate holds with V = 0: no event for it)."""
    fires = np.asarray(rule.margin(window, loop.u_n, loop.x_n)[1], dtype=bool)
    if not fires.any():
        return False
    V = np.asarray(rule.design.V(window), dtype=float)
    return bool(np.any(fires & (V > rule.v_zero)))


def _ahead(rule: Rule, plan: DelayPlan, schedule: tuple, s: Sample
           ) -> tuple[Sample, np.ndarray]:
    """The sample predicted at t + D h, eq. (d-predict), and the design states of the
    window after it, eq. (d-fire); with D = 0 the sample itself and the window after it
    (the sample-aware rule)."""
    P = plan.predict(s.t, s.p, schedule)
    if not np.isfinite(P).all():
        raise OutOfDomain("out_of_domain", f"predicted state {P[0].tolist()}")
    if plan.D == 0:
        return s, rule.design.to_design(P)
    e = observe(rule.design, s.t + plan.d, P[0])
    if not (math.isfinite(e.V) and math.isfinite(e.gamma_V)):
        raise OutOfDomain("out_of_domain", f"predicted V = {e.V:g}")
    return e, rule.design.to_design(P)


def rebase(loop: LoopState, t: float, sigma: float) -> LoopState:
    """The loop state with ``sigma`` from the sample at ``t`` on: the certificate goes on
    piecewise, from the bound it had reached at ``t`` (:meth:`DecayBound.with_sigma`)."""
    if loop.n < 0 or loop.bound is None:
        return loop
    return replace(loop, t_start=t, bound=loop.bound.with_sigma(t, sigma))
