"""Exact (continuous-monitoring) offline runs of every strategy kind.

* margin strategies (event, tabuada, seuret): the first upward zero crossing of the
  strategy's margin after t_n, on a ``max_step`` scan of the ZOH flow refined by
  ``brentq`` (:func:`scan_interval`), or with ``solve_ivp`` terminal events
  (``locator="ivp"``, the reference implementation);
* scheduled strategies (self, periodic, predictive): updates at the scheduled times;
* petc: on its own check grid (the algorithm is sampled by definition);
* continuous: the closed loop x' = F(x, U(x)).

The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lyapet_plant_sim.flow import IntegrationError, ZohFlow, ZohPropagator

from .designs import CLFDesign
from .simulate import Recorder, SimConfig, SimResult, _simulate_sampled
from .strategies import Strategy

__all__ = ["simulate_exact", "scan_interval", "make_predictor"]

_SCAN_CHUNK = 256
Margin = Callable[[np.ndarray], np.ndarray]     # design states (..., d) -> margin (...)


def scan_interval(design: CLFDesign, flow: ZohFlow, margin: Margin, remaining: float,
                  step: float, tol: float) -> tuple[float | None, np.ndarray, np.ndarray]:
    """First upward zero crossing of ``margin`` along ``flow`` within ``remaining`` seconds.

    Scans offsets ``j * step`` (reusing cached transitions for affine plants), then
    refines the bracketing step with brentq to ``tol``. Returns ``(s, ts, ps)``: the
    crossing offset (None if none) and the scanned offsets and states before it.
    """
    J = int(math.ceil(remaining / step - 1e-9))
    offsets = step * np.arange(1, J + 1)
    offsets = offsets[offsets < remaining - 1e-12]
    ts, ps = [np.zeros(1)], [flow.x0[None, :]]
    found = -1
    for j0 in range(0, offsets.size, _SCAN_CHUNK):
        P = flow.states_after(offsets[j0:j0 + _SCAN_CHUNK])
        hit = np.flatnonzero(np.asarray(margin(design.to_design(P))) >= 0.0)
        keep = P.shape[0] if hit.size == 0 else int(hit[0])
        ts.append(offsets[j0:j0 + keep])
        ps.append(P[:keep])
        if hit.size:
            found = j0 + int(hit[0])
            break

    def g(s: float) -> float:
        return float(margin(design.to_design(flow.states_after(np.array([s]))[0])))

    if found >= 0:
        lo, hi = (offsets[found - 1] if found > 0 else 0.0), offsets[found]
    else:
        if g(remaining) < 0.0:
            return None, np.concatenate(ts), np.vstack(ps)
        lo, hi = (offsets[-1] if offsets.size else 0.0), remaining
    s = brentq(g, lo, hi, xtol=tol, rtol=4 * np.finfo(float).eps)
    return s, np.concatenate(ts), np.vstack(ps)


def make_predictor(design: CLFDesign, prop: ZohPropagator, sigma: float, horizon: float,
                   step: float = 0.01, tol: float = 1e-12):
    """predictor(t_n, p_n, u_n) -> predicted time of the next event of eq. (alg1).

    Integrates the model from (p_n, u_n) (the predictive strategy); ``inf`` when no event
    is predicted within ``horizon`` seconds.
    """
    def predictor(t_n: float, p_n: np.ndarray, u_n: np.ndarray) -> float:
        flow = prop.flow(p_n, u_n, t_n)
        s, _, _ = scan_interval(design, flow,
                                lambda X: design.trigger_margin(X, u_n, sigma),
                                horizon, step, tol)
        return math.inf if s is None else t_n + s
    return predictor


def simulate_exact(design: CLFDesign, strategy: Strategy, prop: ZohPropagator,
                   p0: np.ndarray, config: SimConfig) -> SimResult:
    """Dispatch an exact run by strategy kind (see the module docstring)."""
    kind = strategy.kind
    if kind == "periodic":
        res = _simulate_sampled(design, strategy, prop, p0,
                                replace(config, sample_period=strategy.period))
        return replace(res, source="offline-exact")
    if kind == "continuous":
        return _continuous(design, strategy, p0, config)
    if kind == "margin" and config.locator == "ivp":
        return _margin_ivp(design, strategy, p0, config)
    return _piecewise(design, strategy, prop, p0, config)


def _finite(design: CLFDesign, t: float, p: np.ndarray) -> np.ndarray:
    """``p`` if finite; a solver that produced NaN/Inf raises, never silently."""
    if not np.all(np.isfinite(p)):
        raise IntegrationError(f"{design.model.name}: non-finite state at t = {t}")
    return p


def _piecewise(design: CLFDesign, strategy: Strategy, prop: ZohPropagator, p0: np.ndarray,
               config: SimConfig) -> SimResult:
    rec = Recorder(design, strategy, config)
    t_n, p_n, status = 0.0, p0, "t_end"
    while True:
        u, frozen, stop = rec.event(t_n, p_n)
        if stop is not None and not frozen:
            rec.path([t_n], p_n)
            status = stop
            break
        flow = prop.flow(p_n, u, t_n)
        remaining = config.t_end - t_n
        x_n = design.to_design(p_n)
        if frozen:
            s = None
        elif strategy.kind == "margin":
            s, ts, ps = scan_interval(design, flow,
                                      lambda X: strategy.margin(design, X, u, x_n),
                                      remaining, config.max_step, config.event_tol)
        else:                                         # scheduled
            s = strategy.next_update(design, t_n, x_n, p_n, u) - t_n
            s = s if s < remaining else None
        if frozen or strategy.kind != "margin":
            end = remaining if s is None else s
            grid = config.max_step * np.arange(0, int(math.ceil(end / config.max_step)))
            ts, ps = grid, flow.states_after(grid)
        rec.path(t_n + ts, ps)
        if s is None:
            rec.path([config.t_end], flow.states_after(np.array([remaining])))
            status = "equilibrium" if frozen else "t_end"
            break
        t_n = t_n + s
        p_n = _finite(design, t_n, flow.states_after(np.array([s]))[0])
    return rec.result("offline-exact", status)


def _margin_ivp(design: CLFDesign, strategy: Strategy, p0: np.ndarray,
                config: SimConfig) -> SimResult:
    model, mp = design.model, design.model_params
    rec = Recorder(design, strategy, config)
    t_n, p_n, status = 0.0, p0, "t_end"
    while True:
        u, frozen, stop = rec.event(t_n, p_n)
        if stop is not None and not frozen:
            status = stop
            rec.path([t_n], p_n)
            break
        x_n = design.to_design(p_n)

        def margin(t: float, p: np.ndarray, u=u, x_n=x_n) -> float:
            return float(strategy.margin(design, design.to_design(p), u, x_n))

        margin.terminal, margin.direction = True, 1.0
        res = solve_ivp(lambda t, p, u=u: model.f(t, p, u, mp), (t_n, config.t_end), p_n,
                        method="DOP853", rtol=config.rtol, atol=config.atol,
                        max_step=config.max_step, events=None if frozen else margin)
        if res.status < 0:
            raise IntegrationError(f"{model.name}: solve_ivp failed after t = {t_n}: "
                                   f"{res.message}")
        rec.path(res.t, res.y.T)
        if frozen:
            status = "equilibrium"
            break
        if res.status == 0:      # reached t_end without an event
            break
        t_n = float(res.t_events[0][0])
        p_n = _finite(design, t_n, res.y_events[0][0].copy())
    return rec.result("offline-exact", status)


def _continuous(design: CLFDesign, strategy: Strategy, p0: np.ndarray,
                config: SimConfig) -> SimResult:
    model, mp = design.model, design.model_params

    def rhs(t: float, p: np.ndarray) -> np.ndarray:
        return model.f(t, p, design.U(design.to_design(p)), mp)

    grid = np.linspace(0.0, config.t_end, int(round(config.t_end / config.max_step)) + 1)
    res = solve_ivp(rhs, (0.0, config.t_end), p0, method="DOP853", rtol=config.rtol,
                    atol=config.atol, t_eval=grid)
    if res.status < 0:
        raise IntegrationError(f"{model.name}: closed-loop solve_ivp failed: {res.message}")
    rec = Recorder(design, strategy, config)
    rec.add_event(0.0, p0, design.U(design.to_design(p0)), False)
    rec.path(res.t, res.y.T)
    return rec.result("offline-continuous", "t_end")
