"""Triggering strategies: the paper's four controllers on one CLF, and the baselines.

===========  ===========  ==============================================================
strategy     kind         rule
===========  ===========  ==============================================================
event        margin       eq. (alg1): fire when W(x, u_n) >= -sigma gamma(V(x))
self         scheduled    eq. (alg2): t_{n+1} = t_n + tau(x_n) (``tau_scale`` x tau)
periodic     scheduled    eq. (alg2+): t_{n+1} = t_n + tau_*, tau_* <= tau_min(x0)
petc         periodic     eq. (alg3): check P(x(kh), u_n), eq. (trigger-periodic), every h
predictive   scheduled    beyond the paper: integrate the model from (x_n, u_n) to the
                          predicted event of eq. (alg1) and update then
tabuada      margin       Tabuada 2007, eq. (tabuada): |x(t_n) - x(t)| >= c |x(t)|
seuret       margin       Seuret-Prieur-Marchand 2013, eq. (marchand-trig):
                          fire when W(x, u_n) >= -sigma alpha_3(|x|)
continuous   continuous   u = U(x(t)) (a message every sample over DDS)
===========  ===========  ==============================================================

Tabuada's threshold for the linear ACC closed loop: with U(x) = K x (constant tau),
F(x, U(x_n)) = A_cl x + b K e with e = x_n - x, so V'F <= -lambda |x|^2 + |b K| |x| |e|
where lambda = -lambda_max(sym A_cl) = k - 1. Requiring V'F <= -sigma gamma(V) =
-sigma (k - 1) |x|^2 gives the admissible threshold |e| <= c |x| with
c = (1 - sigma) lambda / |b K|: the same guaranteed rate as eq. (alg1) with that sigma.

The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lyapet_plant_sim.params import ParameterError

from .designs import AccBackstepping, CLFDesign
from . import dwell

__all__ = ["STRATEGIES", "STRATEGY_NOTES", "Strategy", "TauTable", "check_strategy",
           "make_strategy"]

STRATEGIES = ("event", "self", "periodic", "petc", "predictive", "tabuada", "seuret",
              "continuous")

STRATEGY_NOTES = {
    "event": "eq. (alg1)",
    "self": "eq. (alg2), self-triggered",
    "periodic": "eq. (alg2+), time-triggered",
    "petc": "eq. (alg3), periodic event-triggered",
    "predictive": "beyond the paper: model-predicted event times",
    "tabuada": "Tabuada 2007, eq. (tabuada)",
    "seuret": "Seuret-Prieur-Marchand 2013, eq. (marchand-trig)",
    "continuous": "continuous-time controller u = U(x(t))",
}

_KIND = {"event": "margin", "tabuada": "margin", "seuret": "margin", "self": "scheduled",
         "periodic": "scheduled", "predictive": "scheduled", "petc": "periodic",
         "continuous": "continuous"}


class TauTable:
    """tau(x) and M(x) as functions of V(x), tabulated on a grid of sublevel sets.

    Valid when F(x, u) = f(x) + B u with a constant B (the Lipschitz constant of
    F(., u*) then does not depend on u*), as in every design here with constant tau:
    kappa, nu, M, rho over B(x*) depend on V(x*) only and grow with it, so the value
    on the next larger grid level is a conservative stand-in for any V in between.
    """

    def __init__(self, design: CLFDesign, V_max: float, levels: int = 25,
                 decades: float = 12.0):
        self.design = design
        n = len(design.coord_names)
        e1 = np.zeros(n)
        e1[0] = 1.0
        self.V = V_max * np.logspace(0.0, -decades, levels)          # decreasing
        self.constants = [dwell.dwell_constants(design, e1 * math.sqrt(v / design.V_scale))
                          for v in self.V]
        self.kind = "bound" if all(c.kind == "bound" for c in self.constants) else "estimate"

    def _index(self, V: float) -> int:
        # the smallest grid level >= V (conservative); V above the top is extrapolated
        i = int(np.searchsorted(-self.V, -V, side="right")) - 1
        return max(i, 0)

    def constants_for(self, V: float) -> dwell.DwellConstants:
        """Constants valid on B(x) for any x with V(x) = V."""
        return self.constants[self._index(V)]

    def tau(self, V: float, sigma: float) -> float:
        """tau(x) of eq. (tau-final) for V(x) = V."""
        if V <= 0:
            return math.inf
        c = self.constants_for(V)
        return (dwell.tau_tilde(c, sigma) if self.design.rate.is_nondecreasing
                else dwell.tau_hat(c, sigma))

    def tau0(self, V: float, sigma: float, sigma_t: float, K: float) -> float:
        """tau^0(x) of eqs. (tau2)/(tau2+) for V(x) = V."""
        e1 = np.zeros(len(self.design.coord_names))
        e1[0] = math.sqrt(V / self.design.V_scale)
        return dwell.tau0(self.design, e1, sigma, sigma_t, K, self.constants_for(V))


@dataclass(frozen=True)
class Strategy:
    """A configured strategy (see the module table). Built by :func:`make_strategy`.

    Attributes
    ----------
    period : float
        Update period (periodic) or check period h (petc); ``nan`` otherwise.
    guaranteed : bool
        Whether the theory guarantees the decay bound for this configuration.
    note : str
        Where the numbers come from, and any warning (e.g. a period beyond the bound).
    """

    name: str
    sigma: float
    v_zero: float = 1e-20
    period: float = float("nan")
    tau_scale: float = 1.0
    sigma_t: float = 0.95
    K: float = 2.0
    tabuada_c: float = float("nan")
    min_inter_event: float = 0.0
    guaranteed: bool = True
    note: str = ""
    table: Any = field(default=None, repr=False, compare=False)
    predictor: Any = field(default=None, repr=False, compare=False)

    @property
    def kind(self) -> str:
        """``margin``, ``scheduled``, ``periodic`` or ``continuous``."""
        return _KIND[self.name]

    # -- margin strategies: fire when margin >= 0 ---------------------------------------
    def margin(self, design: CLFDesign, x: np.ndarray, u_n: np.ndarray,
               x_n: np.ndarray, W: np.ndarray | None = None) -> np.ndarray:
        """The quantity whose upward zero crossing is the event (broadcasts over x).

        ``W`` = W(x, u_n), when the caller has it already (the per-sample monitor).
        """
        if self.name == "event":
            return design.trigger_margin(x, u_n, self.sigma, W=W)
        if self.name == "seuret":                          # eq. (marchand-trig)
            r = np.sqrt((np.asarray(x) ** 2).sum(axis=-1))
            return (design.W(x, u_n) if W is None else W) + self.sigma * design.alpha3(r)
        if self.name == "tabuada":
            e = np.sqrt(((np.asarray(x_n) - x) ** 2).sum(axis=-1))
            return e - self.tabuada_c * np.sqrt((np.asarray(x) ** 2).sum(axis=-1))
        raise ValueError(f"{self.name} has no margin")

    # -- scheduled strategies ----------------------------------------------------------
    def next_update(self, design: CLFDesign, t_n: float, x_n: np.ndarray, p_n: np.ndarray,
                    u_n: np.ndarray) -> float:
        """Time of the next update after an event at t_n (inf when none is scheduled)."""
        if self.name == "periodic":
            return t_n + self.period
        if self.name == "self":
            return t_n + self.tau_scale * self.table.tau(float(design.V(x_n)), self.sigma)
        if self.name == "predictive":
            return self.predictor(t_n, p_n, u_n)
        return math.inf

    # -- the periodic event-triggered predicate -------------------------------------------
    def P(self, design: CLFDesign, x: np.ndarray, u: np.ndarray) -> bool:
        """Predicate P(x, u) of eq. (trigger-periodic)."""
        V = float(design.V(x))
        W = float(design.W(x, u))
        if not W < -self.sigma_t * float(design.gamma(V)):
            return False
        g = np.linalg.norm(design.grad_V(x))
        F = np.linalg.norm(design.F(x, u))
        M = self.table.constants_for(V).M
        return (g * F + F * F) <= self.K * M * abs(W)


def _acc_tabuada_threshold(design: CLFDesign, sigma: float) -> float:
    ab = design._affine() if isinstance(design, AccBackstepping) else None
    if ab is None:
        raise ParameterError("strategy", "tabuada", "a design with a linear closed loop "
                             "(acc_backstepping with constant tau)")
    A, b = ab
    # U(x) = K x + U(0) for constant tau; recover K from the design itself
    n = A.shape[0]
    K = np.array([float(design.U(np.eye(n)[i])[0] - design.U(np.zeros(n))[0])
                  for i in range(n)])
    Acl = A + np.outer(b, K)
    lam = -float(np.max(np.linalg.eigvalsh(0.5 * (Acl + Acl.T))))
    return (1.0 - sigma) * lam / float(np.linalg.norm(np.outer(b, K), 2))


def check_strategy(name: str, design: CLFDesign, sigma: float, *, period: float = 0.0,
                   tau_scale: float = 1.0, sigma_t: float = 0.95, K: float = 2.0) -> None:
    """Refuse a strategy configuration that cannot work (before any state is known).

    Raises
    ------
    ParameterError
        Unknown strategy, sigma~ outside (sigma, 1), K <= 1, a negative period, a
        non-positive tau_scale, or a baseline that does not apply to the design.
    """
    if name not in STRATEGIES:
        raise ParameterError("strategy", name, "one of " + ", ".join(map(repr, STRATEGIES)))
    if not (sigma < sigma_t < 1.0):
        raise ParameterError("sigma_tilde", sigma_t, f"sigma = {sigma:g} < sigma_tilde < 1")
    if not K > 1.0:
        raise ParameterError("K", K, "K > 1")
    if not period >= 0.0 or not math.isfinite(period):
        raise ParameterError("period", period, "period >= 0 (0 = from the theory)")
    if not tau_scale > 0:
        raise ParameterError("tau_scale", tau_scale, "tau_scale > 0")
    if name == "tabuada":
        _acc_tabuada_threshold(design, sigma)


def make_strategy(name: str, design: CLFDesign, x0: np.ndarray, sigma: float, *,
                  period: float = 0.0, tau_scale: float = 1.0, sigma_t: float = 0.95,
                  K: float = 2.0, v_zero: float = 1e-20, predictor=None,
                  min_inter_event: float = 0.0) -> Strategy:
    """Configure a strategy for a run starting at x0 (design coordinates).

    ``period`` = 0 takes the period from the theory: tau_min(x0) (periodic) or
    inf over B(x0) of tau^0 (petc). A larger user period is allowed but flagged
    ``guaranteed=False`` with a note naming the bound it exceeds.

    Raises
    ------
    ParameterError
        Unknown strategy, sigma~ outside (sigma, 1), K <= 1, a negative period, or a
        baseline that does not apply to the design.
    """
    check_strategy(name, design, sigma, period=period, tau_scale=tau_scale, sigma_t=sigma_t,
                   K=K)
    if not min_inter_event >= 0.0:
        raise ParameterError("min_inter_event", min_inter_event, "min_inter_event >= 0")
    base = dict(name=name, sigma=sigma, v_zero=v_zero, sigma_t=sigma_t, K=K,
                tau_scale=tau_scale, min_inter_event=min_inter_event)
    V0 = float(design.V(np.asarray(x0, dtype=float)))
    if name in ("event", "seuret", "continuous"):
        return Strategy(**base, note=STRATEGY_NOTES[name])
    if name == "tabuada":
        c = _acc_tabuada_threshold(design, sigma)
        return Strategy(**base, tabuada_c=c, note=f"{STRATEGY_NOTES[name]}: |e| <= {c:.3g} |x|")
    if name == "predictive":
        if predictor is None:
            raise ValueError("predictive needs a predictor(t_n, p_n, u_n) -> t_next")
        return Strategy(**base, predictor=predictor, note=STRATEGY_NOTES[name])
    table = TauTable(design, V0)
    label = table.kind
    if name == "self":
        g = tau_scale <= 1.0
        note = (f"tau(x_n) ({label}s on B(x0))" if g else
                f"{tau_scale:g} x tau(x_n): no formal guarantee")
        return Strategy(**base, table=table, guaranteed=g and label == "bound", note=note)
    if name == "periodic":
        bound = table.tau(V0, sigma)             # = tau_min(x0): tau is non-increasing in V
        return _periodic(base, table, period, bound, f"tau_min(x0) ({label})")
    bound = table.tau0(V0, sigma, sigma_t, K)    # = inf over B(x0) of tau^0
    return _periodic(base, table, period, bound, f"inf tau^0 over B(x0) ({label})")


def _periodic(base: dict, table: TauTable, period: float, bound: float, what: str) -> Strategy:
    if period == 0.0:
        return Strategy(**base, table=table, period=bound,
                        guaranteed=table.kind == "bound", note=f"period {bound:.3g} s = {what}")
    ok = period <= bound
    note = (f"period {period:g} s <= {what} = {bound:.3g} s" if ok else
            f"WARNING: period {period:g} s exceeds {what} = {bound:.3g} s: "
            f"no formal guarantee")
    return Strategy(**base, table=table, period=period,
                    guaranteed=ok and table.kind == "bound", note=note)
