"""Exact (continuous-monitoring) offline runs, by rule family.

* margin rules (event, tabuada, seuret): the first upward zero crossing of the rule's
  margin after t_n, on a ``max_step`` scan of the ZOH flow refined by ``brentq``
  (:func:`lyapet_ros.core.locate.scan_interval`), or with ``solve_ivp`` terminal events
  (``locator="ivp"``, the reference implementation);
* scheduled rules (self, periodic, predictive): updates at the scheduled times;
* checked rules (petc): on their own check grid (the algorithm is sampled by definition,
  see :func:`lyapet_ros.offline.simulate.simulate`);
* the continuous rule: the closed loop x' = F(x, U(x)).

Each takes the actuator's ``limits`` (None: none): the plant integrates under sat(u), eq.
(sat) of docs/saturation.md, while the rule watches the control it computed. The module is
ROS-free.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import IntegrationError, ZohFlow, ZohPropagator
from lyapet_plant_sim.core.playout import Applied
from lyapet_ros.core.locate import scan_interval
from lyapet_ros.core.rate import v_leave
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.saturation import Saturation, saturated_intervals
from lyapet_ros.core.trigger import MarginRule, Rule
from lyapet_ros.offline.recorder import Recorder, SimConfig

__all__ = ["simulate_piecewise", "simulate_margin_ivp", "simulate_continuous",
           "simulate_delayed"]


def _finite(rule: Rule, t: float, p: np.ndarray) -> np.ndarray:
    """``p`` if finite; a solver that produced NaN/Inf raises, never silently."""
    if not np.all(np.isfinite(p)):
        raise IntegrationError(f"{rule.design.model.name}: non-finite state at t = {t}")
    return p


def _leaving(rule: Rule) -> Callable:
    """The margin of a loop frozen at the equilibrium: V(x) - v_leave(v_zero), which fires
    once the open loop has drifted off (see :func:`~lyapet_ros.core.trigger.new_control`)."""
    level = v_leave(rule.v_zero)

    def margin(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = np.asarray(rule.design.V(X), dtype=float) - level
        return g, g > 0.0
    return margin


def _next_event(rule: Rule, flow: ZohFlow, t_n: float, p_n: np.ndarray, u: np.ndarray,
                config: SimConfig, rec: Recorder, frozen: bool = False) -> float | None:
    """Record ``flow`` from the event (t_n, p_n) up to the next event; its offset, or None.
    A ``frozen`` loop's next event is where it leaves the equilibrium."""
    remaining = config.t_end - t_n
    x_n = rule.design.to_design(p_n)
    if frozen:
        s, ts, ps = scan_interval(rule.design, flow, _leaving(rule), remaining,
                                  config.max_step, config.event_tol)
    elif isinstance(rule, MarginRule):
        s, ts, ps = scan_interval(rule.design, flow, lambda X: rule.margin(X, u, x_n),
                                  remaining, config.max_step, config.event_tol)
    else:
        s = rule.next_update(t_n, x_n, p_n, u) - t_n
        s = s if s < remaining else None
        end = remaining if s is None else s
        ts = config.max_step * np.arange(0, int(math.ceil(end / config.max_step)))
        ps = flow.states_after(ts)
    rec.path(t_n + ts, ps)
    if s is None:
        rec.path([config.t_end], flow.states_after(np.array([remaining])))
    return s


def _event_loop(rule: Rule, p0: np.ndarray, config: SimConfig, scenario: str,
                advance: Callable, limits: ActuatorLimits | None = None) -> RunResult:
    """Event to event: ``advance(rec, t_n, p_n, u_n, frozen)`` records the trajectory up to
    the next event and returns its ``(t, p)``, or the status that ends the run."""
    rec = Recorder(rule, config, scenario, limits)
    t_n, p_n = 0.0, p0
    while True:
        u, frozen, stop = rec.event(t_n, p_n)
        if stop is not None:
            rec.path([t_n], p_n)
            return rec.result("offline-exact", stop)
        nxt = advance(rec, t_n, p_n, u, frozen)
        if isinstance(nxt, str):
            return rec.result("offline-exact", nxt)
        t_n, p_n = nxt[0], _finite(rule, nxt[0], nxt[1])


def simulate_piecewise(rule: Rule, prop: ZohPropagator, p0: np.ndarray, config: SimConfig,
                       scenario: str = "", limits: ActuatorLimits | None = None) -> RunResult:
    """Margin and scheduled rules: event to event along the ZOH flow (of sat(u_n))."""
    def advance(rec, t_n, p_n, u, frozen):
        flow = prop.flow(p_n, rec.sat(u), t_n)
        s = _next_event(rule, flow, t_n, p_n, u, config, rec, frozen)
        if s is None:
            return "equilibrium" if frozen else "t_end"
        return t_n + s, flow.states_after(np.array([s]))[0]
    return _event_loop(rule, p0, config, scenario, advance, limits)


def simulate_delayed(rule: Rule, prop: ZohPropagator, p0: np.ndarray, config: SimConfig,
                     scenario: str = "", limits: ActuatorLimits | None = None) -> RunResult:
    """Margin and scheduled rules under the offline delay, eq. (d-net) of docs/delay.md
    (lyapet's extension; the paper's rule, no ``delay_bound``): control n, computed at
    the event t_n, acts from t_n + d_n exactly, u_0 too (``u0_waits``: from t_0). The
    rule watches u_n, the last control it computed; the plant follows the controls in
    force. Segment by segment along the ZOH flow, split at each control's arrival."""
    d, net = rule.design, config.network
    rng, rec = net.draws(), Recorder(rule, config, scenario, limits)
    t, p = 0.0, np.asarray(p0, dtype=float)
    u_in = np.zeros(d.model.n_inputs)               # in force: 0 until u0 arrives
    waiting: list[tuple[float, float, np.ndarray]] = []   # (arrival, stamp, u), by arrival

    def fire(t_e: float, p_e: np.ndarray) -> tuple:
        u, frozen, stop = rec.event(t_e, p_e)
        n = len(rec.events) - 1
        at = t_e if n == 0 and config.u0_waits else t_e + net.of(n, rng)
        waiting.append((at, t_e, u))
        waiting.sort(key=lambda w: w[0])
        return u, d.to_design(p_e), frozen, stop

    u_n, x_n, frozen, stop = fire(t, p)
    while stop is None:
        while waiting and waiting[0][0] <= t + 1e-12:            # arrived: in force now
            _, stamp, u_in = waiting.pop(0)
            rec.took_effect(Applied(stamp, t, t > stamp + 1e-12))
        end = min(waiting[0][0] if waiting else math.inf, config.t_end)
        flow = prop.flow(p, rec.sat(u_in), t)
        if frozen:
            s, ts, ps = scan_interval(d, flow, _leaving(rule), end - t, config.max_step,
                                      config.event_tol)
        elif isinstance(rule, MarginRule):
            s, ts, ps = scan_interval(d, flow, lambda X, u=u_n, x=x_n: rule.margin(X, u, x),
                                      end - t, config.max_step, config.event_tol)
        else:
            s = rule.next_update(rec.events[-1], x_n, rec.states[-1], u_n) - t
            s = s if s < end - t else None
            top = end - t if s is None else s
            ts = config.max_step * np.arange(0, int(math.ceil(top / config.max_step)))
            ps = flow.states_after(ts)
        rec.path(t + ts, ps)
        if s is None:
            p = _finite(rule, end, flow.states_after(np.array([end - t]))[0])
            t = end
            if t >= config.t_end:
                rec.path([t], p)
                return rec.result("offline-exact", "equilibrium" if frozen else "t_end")
            continue
        t, p = t + s, _finite(rule, t + s, flow.states_after(np.array([s]))[0])
        u_n, x_n, frozen, stop = fire(t, p)
    rec.path([t], p)
    return rec.result("offline-exact", stop)


class _Budget(Exception):
    """The integrator's right-hand-side evaluations are spent (``max_evaluations``)."""


class _Counted:
    """A right-hand side that counts its evaluations against ``config.max_evaluations``
    (a chattering closed loop, such as the relay's, would otherwise integrate forever)."""

    def __init__(self, config: SimConfig):
        self.left = config.max_evaluations

    def __call__(self, f: Callable) -> Callable:
        def counted(t: float, p: np.ndarray) -> np.ndarray:
            self.left -= 1
            if self.left < 0:
                raise _Budget
            return f(t, p)
        return counted


def simulate_margin_ivp(rule: MarginRule, p0: np.ndarray, config: SimConfig,
                        scenario: str = "", limits: ActuatorLimits | None = None
                        ) -> RunResult:
    """Margin rules with ``solve_ivp`` terminal events (the reference locator); the run
    ends with status ``max_evaluations`` when the evaluation budget is spent."""
    model, mp, d = rule.design.model, rule.design.model_params, rule.design
    budget = _Counted(config)

    def advance(rec, t_n, p_n, u, frozen):
        x_n = d.to_design(p_n)

        def margin(t: float, p: np.ndarray) -> float:
            return float(rule.margin(d.to_design(p), u, x_n)[0])

        leave = _leaving(rule)

        def leaving(t: float, p: np.ndarray) -> float:
            return float(leave(d.to_design(p)[None])[0][0])

        margin.terminal, margin.direction = True, 1.0
        leaving.terminal, leaving.direction = True, 1.0
        u_a = rec.sat(u)                                  # what the actuator applies
        try:
            res = solve_ivp(budget(lambda t, p: model.f(t, p, u_a, mp)), (t_n, config.t_end),
                            p_n, method="DOP853", rtol=config.rtol, atol=config.atol,
                            max_step=config.max_step, events=leaving if frozen else margin)
        except _Budget:
            rec.path([t_n], p_n)
            return "max_evaluations"
        if res.status < 0:
            raise IntegrationError(f"{model.name}: solve_ivp failed after t = {t_n}: "
                                   f"{res.message}")
        rec.path(res.t, res.y.T)
        if res.status == 0:      # reached t_end without an event
            return "equilibrium" if frozen else "t_end"
        return float(res.t_events[0][0]), res.y_events[0][0].copy()
    return _event_loop(rule, p0, config, scenario, advance, limits)


_SEGMENT = 50            # grid points per solve_ivp call of the closed loop


def simulate_continuous(rule: Rule, p0: np.ndarray, config: SimConfig,
                        scenario: str = "", limits: ActuatorLimits | None = None
                        ) -> RunResult:
    """The continuous rule: the closed loop x' = F(x, sat(U(x))) (a single 'event' at t_0),
    integrated in segments of the ``max_step`` grid; when the evaluation budget is spent
    the run ends with status ``max_evaluations`` and the segments done so far."""
    d = rule.design
    model, mp = d.model, d.model_params
    rec = Recorder(rule, config, scenario, limits)
    rhs = _Counted(config)(lambda t, p: model.f(t, p, rec.sat(d.U(d.to_design(p))), mp))
    grid = np.linspace(0.0, config.t_end, int(round(config.t_end / config.max_step)) + 1)
    rec.add_event(0.0, p0, d.U(d.to_design(p0)), False)
    rec.path([0.0], p0)
    status, p = "t_end", np.asarray(p0, dtype=float)
    for a in range(0, grid.size - 1, _SEGMENT):
        seg = grid[a:a + _SEGMENT + 1]
        try:
            res = solve_ivp(rhs, (seg[0], seg[-1]), p, method="DOP853", rtol=config.rtol,
                            atol=config.atol, t_eval=seg)
        except _Budget:
            status = "max_evaluations"
            break
        if res.status < 0:
            raise IntegrationError(f"{model.name}: closed-loop solve_ivp failed: "
                                   f"{res.message}")
        rec.path(res.t[1:], res.y.T[1:])
        p = res.y[:, -1]
    rec.saturation = _closed_loop_saturation(rec)
    return rec.result("offline-continuous", status)


def _closed_loop_saturation(rec: Recorder) -> Saturation | None:
    """Where the continuous rule's feedback left the limits: the stretches of the recorded
    grid from each state at which U(x) did to the next; its one control counts as
    saturated when it ever did (None: no limits)."""
    if rec.limits is None:
        return None
    d, t = rec.rule.design, np.concatenate(rec.t)
    out = np.atleast_1d(rec.limits.saturates(d.U(d.to_design(np.concatenate(rec.p)))))
    grid = [[s, s] for s in t.tolist()]
    iv = saturated_intervals(grid, [g for g, o in zip(grid, out) if o], rec.config.t_end)
    return Saturation(rec.limits.u_min, rec.limits.u_max, np.array([bool(out.any())]), iv)
