"""Triggering strategies: the paper's four controllers on one CLF, and the baselines.

One class per rule, registered under its ``strategy`` name; each owns its margin or
schedule, the options it checks, the dwell time the theory guarantees for it and the rows
it adds to ``lyapet compare``. Adding a strategy touches this file only.

===========  ===============  ============================================================
strategy     family           rule
===========  ===============  ============================================================
event        margin           the event-triggered rule: fire when W(x, u_n) reaches
                              -sigma gamma(V(x)), eq. (inf-u-sigma-eq-n)
self         scheduled        eq. (alg2): t_{n+1} = t_n + tau(x_n) (``tau_scale`` x tau)
periodic     scheduled        eq. (alg2+): t_{n+1} = t_n + tau_*, tau_* <= tau_min(x0)
petc         checked          eq. (alg3): check P(x(kh), u_n), eq. (trigger-periodic), every h
predictive   scheduled        beyond the paper: integrate the model from (x_n, u_n) to the
                              predicted event and update then
tabuada      margin           Tabuada 2007, eq. (tabuada): |x(t_n) - x(t)| >= c |x(t)|
seuret       margin           Seuret-Prieur-Marchand 2013, eq. (marchand-trig):
                              fire when W(x, u_n) >= -sigma alpha_3(|x|)
continuous   continuous       u = U(x(t)) (a message every sample over DDS)
===========  ===============  ============================================================

Tabuada's threshold for a linear closed loop (:meth:`CLFDesign.affine_loop`, the ACC with
constant tau): F(x, U(x_n)) = A_cl x + B K e with e = x_n - x, so V'F <= -lambda |x|^2 +
|B K| |x| |e| where lambda = -lambda_max(sym A_cl) = k - 1. Requiring V'F <= -sigma
gamma(V) = -sigma (k - 1) |x|^2 gives the admissible threshold |e| <= c |x| with
c = (1 - sigma) lambda / |B K|: the same guaranteed rate as the event rule with that sigma.

The module is ROS-free.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.params import ParameterError, param, validate
from lyapet_ros.core import dwell
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.locate import scan_interval
from lyapet_ros.core.trigger import (
    CheckedRule,
    ContinuousRule,
    MarginRule,
    Rule,
    ScheduledRule,
    event_margin,
)

__all__ = ["STRATEGIES", "StrategyOptions", "Variant", "make_strategy", "check_strategy",
           "make_predictor"]

STRATEGIES: dict[str, type[Rule]] = {}


def _register(cls: type[Rule]) -> type[Rule]:
    STRATEGIES[cls.name] = cls
    return cls


@dataclass(frozen=True)
class StrategyOptions:
    """The settings of a triggering strategy (the monitor's, and the offline simulator's)."""

    sigma: float = param(0.9, "fraction of the continuous-time decay rate kept",
                         low=0.0, high=1.0, low_open=True, high_open=True)
    v_zero: float = param(1e-20, "V at or below this counts as V(x) = 0: the control "
                          "freezes at U(0)", low=0.0)
    sigma_tilde: float = param(0.95, "petc: sigma~ in (sigma, 1) of the predicate P",
                               low=0.0, high=1.0, low_open=True, high_open=True)
    K: float = param(2.0, "petc: K > 1 of the predicate P", low=1.0, low_open=True)
    period: float = param(0.0, "periodic / petc period [s]; 0 = from the theory "
                          "(tau_min(x0) / inf of tau^0)", low=0.0)
    tau_scale: float = param(1.0, "self: next update at t_n + tau_scale tau(x_n) "
                             "(1 = the guaranteed rule)", low=0.0, low_open=True)
    min_inter_event: float = param(0.001, "events closer than this are deferred to "
                                   "t_n + min_inter_event and counted as dwell-time "
                                   "violations [s]; 0 = off", low=0.0)

    def __post_init__(self) -> None:
        validate(self)


class Variant(NamedTuple):
    """One row of ``lyapet compare``: a strategy with its settings."""

    label: str
    strategy: str
    overrides: dict
    practical: bool = False


def _base(cls: type[Rule], design: CLFDesign, o: StrategyOptions, **kw: Any) -> dict:
    return dict(design=design, sigma=o.sigma, v_zero=o.v_zero,
                min_inter_event=o.min_inter_event, note=kw.pop("note", cls.label), **kw)


def _need_table(cls: type[Rule], design: CLFDesign, x0: np.ndarray | None,
                table: dwell.TauTable | None) -> dwell.TauTable:
    if table is not None:
        return table
    if x0 is None:
        raise ParameterError("x0", [], f"the initial state: strategy '{cls.name}' sizes "
                             f"B(x0) for its constants from it")
    return dwell.TauTable(design, float(design.V(x0)))


@_register
@dataclass(frozen=True)
class EventRule(MarginRule):
    """The event-triggered rule: u_n is held until the margin of :func:`event_margin`
    fires, eq. (inf-u-sigma-eq-n)."""

    name = "event"
    label = "event-triggered, W(x, u_n) >= -sigma gamma(V(x)), eq. (inf-u-sigma-eq-n)"

    def margin(self, X, u_n, x_n, W=None, gamma_V=None):
        d = self.design
        return event_margin(d.W(X, u_n) if W is None else W,
                            d.gamma(d.V(X)) if gamma_V is None else gamma_V, self.sigma)

    def fires(self, s, W, loop):
        # eq. (alg1) on the sample's floats (no margin of X to evaluate)
        return event_margin(W, s.gamma_V, self.sigma)[1], loop

    def dwell_bound(self, tau_min):
        return tau_min                      # Theorem 1: inter-event times >= tau_min(x0)

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        return cls(**_base(cls, design, o))

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("event", cls.name, {})]


@_register
@dataclass(frozen=True)
class SelfRule(ScheduledRule):
    """Self-triggered, eq. (alg2): the next update at t_n + tau_scale tau(x_n)."""

    name = "self"
    label = "eq. (alg2), self-triggered"
    tau_scale: float = 1.0
    table: Any = None

    def next_update(self, t_n, x_n, p_n, u_n):
        return t_n + self.tau_scale * self.table.tau(float(self.design.V(x_n)), self.sigma)

    def dwell_bound(self, tau_min):
        return tau_min if self.tau_scale <= 1.0 else None

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        table = _need_table(cls, design, x0, table)
        g = o.tau_scale <= 1.0
        note = (f"tau(x_n) ({table.kind}s on B(x0))" if g else
                f"{o.tau_scale:g} x tau(x_n): no formal guarantee")
        return cls(**_base(cls, design, o, note=note), tau_scale=o.tau_scale, table=table,
                   guaranteed=g and table.kind == "bound")

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("self (guaranteed)", cls.name, {"tau_scale": 1.0}),
                Variant(f"self (practical, tau scaled to h = {h:g} s)", cls.name,
                        {"tau_scale": h / tau_x0}, True)]


def _period(o: StrategyOptions, bound: float, kind: str, what: str) -> tuple[float, bool, str]:
    """The period to use, whether it is guaranteed, and the note, for a theory bound."""
    if o.period == 0.0:
        return bound, kind == "bound", f"period {bound:.3g} s = {what} ({kind})"
    if o.period <= bound:
        return o.period, kind == "bound", f"period {o.period:g} s <= {what} = {bound:.3g} s"
    return o.period, False, (f"WARNING: period {o.period:g} s exceeds {what} = {bound:.3g} s: "
                             f"no formal guarantee")


@_register
@dataclass(frozen=True)
class PeriodicRule(ScheduledRule):
    """Time-triggered, eq. (alg2+): t_{n+1} = t_n + tau_* with tau_* <= tau_min(x0)."""

    name = "periodic"
    label = "eq. (alg2+), time-triggered"
    period: float = float("nan")
    bound: float = float("nan")          # tau_min(x0)
    table: Any = None

    def next_update(self, t_n, x_n, p_n, u_n):
        return t_n + self.period

    def dwell_bound(self, tau_min):
        return self.period if self.period <= self.bound else None

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        table = _need_table(cls, design, x0, table)
        bound = table.tau(table.V[0], o.sigma)   # = tau_min(x0): tau is non-increasing in V
        period, ok, note = _period(o, bound, table.kind, "tau_min(x0)")
        return cls(**_base(cls, design, o, note=note), period=period, bound=bound,
                   table=table, guaranteed=ok)

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("periodic (guaranteed)", cls.name, {"period": 0.0}),
                Variant(f"periodic (practical, h = {h:g} s)", cls.name, {"period": h}, True)]


@_register
@dataclass(frozen=True)
class PetcRule(CheckedRule):
    """Periodic event-triggered, eq. (alg3): P(x(kh), u_n) of eq. (trigger-periodic) is
    checked every h; the control is recomputed when it is false."""

    name = "petc"
    label = "eq. (alg3), periodic event-triggered"
    sigma_t: float = float("nan")        # the options' sigma_tilde and K (set by build)
    K: float = float("nan")
    bound: float = float("nan")          # inf over B(x0) of tau^0
    table: Any = None

    def P(self, x, u, W=None, V=None):
        d = self.design
        V = float(d.V(x)) if V is None else V
        W = float(d.W(x, u)) if W is None else W
        if not W < -self.sigma_t * float(d.gamma(V)):
            return False
        g = np.linalg.norm(d.grad_V(x))
        F = np.linalg.norm(d.F(x, u))
        return bool((g * F + F * F) <= self.K * self.table.constants_for(V).M * abs(W))

    def dwell_bound(self, tau_min):
        return self.period if self.period <= self.bound else None

    @classmethod
    def check(cls, design: CLFDesign, o: StrategyOptions) -> None:
        if not o.sigma < o.sigma_tilde < 1.0:
            raise ParameterError("sigma_tilde", o.sigma_tilde,
                                 f"sigma = {o.sigma:g} < sigma_tilde < 1")

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        table = _need_table(cls, design, x0, table)
        bound = table.tau0(table.V[0], o.sigma, o.sigma_tilde, o.K)
        period, ok, note = _period(o, bound, table.kind, "inf tau^0 over B(x0)")
        return cls(**_base(cls, design, o, note=note), period=period, sigma_t=o.sigma_tilde,
                   K=o.K, bound=bound, table=table, guaranteed=ok)

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("petc (guaranteed)", cls.name, {"period": 0.0}),
                Variant(f"petc (practical, h = {h:g} s)", cls.name, {"period": h}, True)]


def make_predictor(design: CLFDesign, sigma: float, horizon: float, step: float = 0.01,
                   tol: float = 1e-12) -> Callable[[float, np.ndarray, np.ndarray], float]:
    """predictor(t_n, p_n, u_n) -> the time the event rule's margin will fire.

    Integrates the model from (p_n, u_n); ``inf`` when no event is predicted within
    ``horizon`` seconds.
    """
    prop = ZohPropagator(design.model, design.model_params)

    def margin(X: np.ndarray, u_n: np.ndarray):
        return event_margin(design.W(X, u_n), design.gamma(design.V(X)), sigma)

    def predictor(t_n: float, p_n: np.ndarray, u_n: np.ndarray) -> float:
        s, _, _ = scan_interval(design, prop.flow(p_n, u_n, t_n), lambda X: margin(X, u_n),
                                horizon, step, tol)
        return math.inf if s is None else t_n + s
    return predictor


@_register
@dataclass(frozen=True)
class PredictiveRule(ScheduledRule):
    """Beyond the paper: the event time predicted by integrating the model at each event."""

    name = "predictive"
    label = "beyond the paper: model-predicted event times"
    predictor: Any = None

    def next_update(self, t_n, x_n, p_n, u_n):
        return self.predictor(t_n, p_n, u_n)

    def dwell_bound(self, tau_min):
        return tau_min

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        return cls(**_base(cls, design, o), predictor=make_predictor(design, o.sigma, t_end))

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("predictive", cls.name, {})]


def _tabuada_threshold(design: CLFDesign, sigma: float) -> float:
    """Tabuada's c = (1 - sigma) lambda_min(Q) / (2 |P B K|) for V = x'Px with
    A_cl'P + P A_cl = -Q (c = (1 - sigma) lambda / |B K| for P = I / 2)."""
    loop, P = design.affine_loop(), design.quadratic_form()
    S = loop.A_cl.T @ P + P @ loop.A_cl
    lam = -float(np.max(np.linalg.eigvalsh(0.5 * (S + S.T))))
    return (1.0 - sigma) * lam / (2.0 * float(np.linalg.norm(P @ loop.B @ loop.K, 2)))


@_register
@dataclass(frozen=True)
class TabuadaRule(MarginRule):
    """Tabuada 2007, eq. (tabuada): fire when |e| = |x(t_n) - x(t)| reaches c |x(t)|."""

    name = "tabuada"
    label = "Tabuada 2007, eq. (tabuada)"
    c: float = float("nan")

    def margin(self, X, u_n, x_n, W=None, gamma_V=None):
        X = np.asarray(X)
        m = (np.sqrt(((x_n - X) ** 2).sum(axis=-1))
             - self.c * np.sqrt((X ** 2).sum(axis=-1)))
        return m, m >= 0.0                 # Tabuada's rule: |e| >= c |x|

    @classmethod
    def check(cls, design: CLFDesign, o: StrategyOptions) -> None:
        if design.affine_loop() is None or design.quadratic_form() is None:
            raise ParameterError("strategy", cls.name, "a design with a linear closed loop "
                                 "and a quadratic V (acc_backstepping with constant tau, "
                                 "lqr, linear)")

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        c = _tabuada_threshold(design, o.sigma)
        return cls(**_base(cls, design, o, note=f"{cls.label}: |e| <= {c:.3g} |x|"), c=c)

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("tabuada", cls.name, {})]


@_register
@dataclass(frozen=True)
class SeuretRule(MarginRule):
    """Seuret-Prieur-Marchand 2013, eq. (marchand-trig): the event rule's comparison with
    alpha_3(|x|) of eq. (iss1) in place of gamma(V(x))."""

    name = "seuret"
    label = "Seuret-Prieur-Marchand 2013, eq. (marchand-trig)"

    def margin(self, X, u_n, x_n, W=None, gamma_V=None):
        d = self.design
        r = np.sqrt((np.asarray(X) ** 2).sum(axis=-1))
        return event_margin(d.W(X, u_n) if W is None else W, d.alpha3(r), self.sigma)

    @classmethod
    def check(cls, design: CLFDesign, o: StrategyOptions) -> None:
        if design.quadratic_form() is None:
            raise ParameterError("strategy", cls.name, "a design with a quadratic V (alpha_3 "
                                 "of eq. (iss1) from it): not design 'python'")

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        return cls(**_base(cls, design, o))

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("seuret", cls.name, {})]


@_register
@dataclass(frozen=True)
class Continuous(ContinuousRule):
    """The continuous-time controller u = U(x(t)), the rate reference."""

    name = "continuous"
    label = "continuous-time controller u = U(x(t))"

    @classmethod
    def build(cls, design, o, x0=None, t_end=math.inf, table=None):
        return cls(**_base(cls, design, o))

    @classmethod
    def variants(cls, h, tau_x0):
        return [Variant("continuous", cls.name, {})]


def check_strategy(name: str, design: CLFDesign, options: StrategyOptions) -> None:
    """Refuse a strategy configuration that cannot work (cheap, before any run).

    Raises
    ------
    ParameterError
        An unknown strategy, or options the strategy refuses (sigma~ outside (sigma, 1)
        for petc, a design without a linear closed loop for tabuada).
    """
    cls = STRATEGIES.get(name)
    if cls is None:
        raise ParameterError("strategy", name, "one of " + ", ".join(map(repr, STRATEGIES)))
    check = getattr(cls, "check", None)
    if check is not None:
        check(design, options)


def make_strategy(name: str, design: CLFDesign, options: StrategyOptions,
                  x0: np.ndarray | None = None, t_end: float = math.inf,
                  table: dwell.TauTable | None = None) -> Rule:
    """Configure strategy ``name`` for a run from ``x0`` (design coordinates).

    The scheduled and periodic strategies tabulate their constants over B(x0) here
    (seconds for estimated constants): call it before a run, never per sample. ``table``
    reuses a table built earlier for the same design and x0 (a run-time sigma change).

    Raises
    ------
    ParameterError
        As :func:`check_strategy`, and ``x0`` missing for a strategy that needs it.
    """
    check_strategy(name, design, options)
    return STRATEGIES[name].build(design, options, x0, t_end, table)
