"""Offline simulator of the event-triggered algorithm, eq. (alg1).

Two modes:

``exact``
    Continuous monitoring: the next event is the first upward zero crossing of
    ``W(x(t), u_n) + sigma gamma(V(x(t)))`` after ``t_n``, eq. (inf-u-sigma-eq-n).
    Affine plants are propagated by matrix exponentials on a scan grid of
    ``max_step`` with the crossing refined by ``brentq``; other plants use
    ``solve_ivp`` terminal events with ``max_step`` bounded (crossings inside one
    step could otherwise be missed).
``sampled``
    The trigger is checked only at ``t = k h``, with :func:`lyapet_ros.trigger.step`
    and :class:`lyapet_plant_sim.flow.ZohFlow` -- exactly what the ``trigger_monitor``
    node sees from a state stream of period ``h``. This is the DDS reference.

Both return a :class:`SimResult`. A solver failure raises
:class:`~lyapet_plant_sim.flow.IntegrationError`. The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lyapet_plant_sim.flow import FlowOptions, IntegrationError, ZohPropagator
from lyapet_plant_sim.params import ParameterError, param, validate

from .designs import CLFDesign
from .rate import decay_bound
from .trigger import TriggerConfig, initial_state, new_control, step

__all__ = ["SimConfig", "SimResult", "simulate", "decay_ratio"]

RATIO_TOL = 1e-6


@dataclass(frozen=True)
class SimConfig:
    """Settings of one offline run."""

    sigma: float = param(0.9, "fraction of the continuous-time decay rate kept",
                         low=0.0, high=1.0, low_open=True, high_open=True)
    t_end: float = param(40.0, "simulated horizon [s]", low=0.0, low_open=True)
    sample_period: float = param(0.0, "trigger check period h [s]; 0 = exact (continuous)",
                                 low=0.0)
    max_step: float = param(0.01, "largest integration / event-scan step [s]",
                            low=0.0, low_open=True)
    rtol: float = param(1e-10, "relative tolerance of solve_ivp", low=0.0, low_open=True)
    atol: float = param(1e-12, "absolute tolerance of solve_ivp", low=0.0, low_open=True)
    event_tol: float = param(1e-12, "event-time tolerance of brentq [s]", low=0.0,
                             low_open=True)
    v_zero: float = param(1e-20, "V at or below this counts as V(x) = 0", low=0.0)
    locator: str = param("scan", "exact-event locator: 'scan' (ZOH flow on a max_step grid "
                         "+ brentq) or 'ivp' (solve_ivp terminal events)",
                         choices=("scan", "ivp"))
    max_events: int = param(100000, "stop after this many events (Zeno guard)", low=1)
    min_inter_event: float = param(0.0, "stop when two events are closer than this [s] "
                                        "(Zeno guard; 0 = off)", low=0.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def mode(self) -> str:
        """``"exact"`` or ``"sampled"``."""
        return "sampled" if self.sample_period > 0 else "exact"

    @property
    def trigger(self) -> TriggerConfig:
        """The event-rule settings."""
        return TriggerConfig(sigma=self.sigma, v_zero=self.v_zero)

    @property
    def flow(self) -> FlowOptions:
        """The integrator settings."""
        return FlowOptions(rtol=self.rtol, atol=self.atol, chunk=max(self.t_end, 1.0))


@dataclass(frozen=True)
class SimResult:
    """Outcome of one run.

    Attributes
    ----------
    source : str
        ``"offline-exact"`` or ``"offline-sampled"``.
    config : SimConfig
        The settings used.
    event_times : ndarray, shape (N,)
        t_0 = 0, t_1, ... (all events within the horizon).
    controls : ndarray, shape (N, m)
        u_n = U(x(t_n)).
    event_states : ndarray, shape (N, n)
        Physical plant state at each event.
    t, p : ndarray
        Trajectory: times (K,) and physical states (K, n); the scan grid and the
        events (exact) or the samples k h (sampled).
    V, bound : ndarray, shape (K,)
        V(x(t)) and Gamma^-1(Gamma(V(x_0)) - sigma t), eq. (conv-rate1).
    status : str
        Why the run ended: ``t_end``, ``equilibrium`` (V = 0 reached, u frozen),
        ``max_events`` or ``min_inter_event`` (Zeno guards).
    """

    source: str
    config: SimConfig
    event_times: np.ndarray
    controls: np.ndarray
    event_states: np.ndarray
    t: np.ndarray
    p: np.ndarray
    V: np.ndarray
    bound: np.ndarray
    status: str
    ratio: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ratio", decay_ratio(self.V, self.bound, self.config.v_zero))

    @property
    def n_events(self) -> int:
        """Number of events, t_0 included."""
        return int(self.event_times.size)

    @property
    def inter_event(self) -> np.ndarray:
        """Inter-event times t_{n+1} - t_n."""
        return np.diff(self.event_times)

    @property
    def max_ratio(self) -> float:
        """Worst V(t) / bound(t) over the recorded trajectory."""
        return float(np.max(self.ratio)) if self.ratio.size else 0.0

    @property
    def bound_ok(self) -> bool:
        """True when V stayed under the bound everywhere (ratio <= 1 + 1e-6)."""
        return self.max_ratio <= 1.0 + RATIO_TOL

    @property
    def final_state(self) -> np.ndarray:
        """Physical state at the end of the run."""
        return self.p[-1]

    @property
    def final_control(self) -> np.ndarray:
        """The control held at the end of the run."""
        return self.controls[-1]


def decay_ratio(V: np.ndarray, bound: np.ndarray, v_zero: float) -> np.ndarray:
    """V / bound, with 0/0 = 0 and V/0 = inf where the bound has reached 0."""
    V = np.asarray(V, dtype=float)
    bound = np.asarray(bound, dtype=float)
    out = np.where(V <= v_zero, 0.0, np.inf)
    pos = bound > 0
    out[pos] = V[pos] / bound[pos]
    return out


def simulate(design: CLFDesign, p0: Any, config: SimConfig) -> SimResult:
    """Run eq. (alg1) from the physical state ``p0`` over ``[0, config.t_end]``.

    Parameters
    ----------
    design : CLFDesign
        CLF, feedback and plant model.
    p0 : array_like
        Initial physical state x(0) of the plant model.
    config : SimConfig
        Horizon, sigma, mode and numerical settings.

    Returns
    -------
    SimResult

    Raises
    ------
    ParameterError
        If ``p0`` does not fit the model.
    IntegrationError
        If the ODE solver fails.
    """
    p0 = design.model.check_state(p0, "x0")
    prop = ZohPropagator(design.model, design.model_params, config.flow)
    if config.mode == "sampled":
        return _simulate_sampled(design, prop, p0, config)
    if config.locator == "ivp":
        return _simulate_exact_ivp(design, p0, config)
    return _simulate_exact_scan(design, prop, p0, config)


_SCAN_CHUNK = 256


def _stop_status(events: list[float], frozen: bool, config: SimConfig) -> str | None:
    """Why the run must end after the latest event, or None to go on."""
    if frozen:
        return "equilibrium"
    if len(events) >= config.max_events:
        return "max_events"
    if (len(events) > 1 and config.min_inter_event > 0
            and events[-1] - events[-2] < config.min_inter_event):
        return "min_inter_event"
    return None


class _Recorder:
    """Accumulates events and trajectory pieces."""

    def __init__(self, design: CLFDesign, config: SimConfig):
        self.design, self.config = design, config
        self.events: list[float] = []
        self.controls: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.p: list[np.ndarray] = []

    def add_event(self, t: float, p: np.ndarray, u: np.ndarray, frozen: bool) -> str | None:
        """Record an event; return the stop status or None."""
        self.events.append(float(t))
        self.controls.append(np.asarray(u, dtype=float))
        self.states.append(np.array(p, dtype=float))
        return _stop_status(self.events, frozen, self.config)

    def event(self, t: float, p: np.ndarray) -> tuple[np.ndarray, bool, str | None]:
        """Compute u_n at an exact event (t, p) and record it: (u_n, frozen, stop)."""
        u, frozen = new_control(self.design, self.config.trigger, self.design.to_design(p))
        return u, frozen, self.add_event(t, p, u, frozen)

    def path(self, t: Any, p: Any) -> None:
        self.t.append(np.asarray(t, dtype=float).reshape(-1))
        self.p.append(np.asarray(p, dtype=float).reshape(-1, self.design.model.n_states))

    def result(self, source: str, status: str) -> SimResult:
        t = np.concatenate(self.t)
        p = np.concatenate(self.p)
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        V = np.asarray(self.design.V(self.design.to_design(p)), dtype=float)
        bound = np.asarray(decay_bound(self.design.rate, float(V[0]), self.config.sigma,
                                       t - t[0]), dtype=float)
        return SimResult(source, self.config, np.array(self.events), np.array(self.controls),
                         np.array(self.states), t, p, V, bound, status)


def _simulate_sampled(design: CLFDesign, prop: ZohPropagator, p0: np.ndarray,
                      config: SimConfig) -> SimResult:
    h = config.sample_period
    K = int(math.floor(config.t_end / h + 1e-9))
    if K < 1:
        raise ParameterError("sample_period", h, f"at most t_end = {config.t_end}")
    rec = _Recorder(design, config)
    state, flow, k_n, status = initial_state(), None, 0, "t_end"
    ts, ps = np.arange(K + 1) * h, np.empty((K + 1, design.model.n_states))
    last = K
    for k in range(K + 1):
        t = k * h
        p = p0 if flow is None else flow.sample(k - k_n, h)
        ps[k] = p
        state, dec = step(design, config.trigger, state, t, design.to_design(p))
        if dec.fire:
            flow, k_n = prop.flow(p, dec.u, t), k
            stop = rec.add_event(t, p, dec.u, state.frozen)
            if stop == "equilibrium":
                status = stop
            elif stop is not None:
                status, last = stop, k
                break
    rec.path(ts[:last + 1], ps[:last + 1])
    return rec.result("offline-sampled", status)


def _first_crossing(design: CLFDesign, sigma: float, X: np.ndarray, u: np.ndarray) -> int:
    """Index of the first design state in ``X`` with margin >= 0, or -1."""
    g = design.trigger_margin(X, u, sigma)
    hit = np.flatnonzero(g >= 0.0)
    return int(hit[0]) if hit.size else -1


def _simulate_exact_scan(design: CLFDesign, prop: ZohPropagator, p0: np.ndarray,
                         config: SimConfig) -> SimResult:
    """Exact events by scanning the ZOH flow on a grid of ``max_step`` and refining by brentq.

    The flow is the exact matrix exponential (affine plants, transition matrices cached
    by offset and reused after every event) or DOP853 dense output (other plants), so
    the solver's steps are not tied to the scan grid.
    """
    sigma, d = config.sigma, config.max_step
    J = int(math.ceil(config.t_end / d - 1e-9))
    offsets = d * np.arange(1, J + 1)
    rec = _Recorder(design, config)
    t_n, p_n, status = 0.0, p0, "t_end"

    def margin_at(flow, s: float, u: np.ndarray) -> float:
        x = design.to_design(flow.states_after(np.array([s]))[0])
        return float(design.trigger_margin(x, u, sigma))

    while True:
        u, frozen, stop = rec.event(t_n, p_n)
        if stop is not None and not frozen:
            status = stop
            rec.path([t_n], p_n)
            break
        flow = prop.flow(p_n, u, t_n)
        remaining = config.t_end - t_n
        j_end = int(np.searchsorted(offsets, remaining - 1e-12))   # offsets < remaining
        # scan t_n + j d for the first margin >= 0 (none is sought once frozen)
        found, ts, ps = -1, [[t_n]], [p_n[None, :]]
        for j0 in range(0, j_end, _SCAN_CHUNK):
            j1 = min(j0 + _SCAN_CHUNK, j_end)
            P = flow.states_after(offsets[j0:j1])
            i = -1 if frozen else _first_crossing(design, sigma, design.to_design(P), u)
            keep = j1 - j0 if i < 0 else i
            ts.append(t_n + offsets[j0:j0 + keep])
            ps.append(P[:keep])
            if i >= 0:
                found = j0 + i
                break
        if found >= 0:
            lo, hi = (offsets[found - 1] if found > 0 else 0.0), offsets[found]
        else:
            p_end = flow.states_after(np.array([remaining]))[0]
            if frozen or margin_at(flow, remaining, u) < 0:
                ts.append([config.t_end])
                ps.append(p_end[None, :])
                rec.path(np.concatenate(ts), np.vstack(ps))
                status = "equilibrium" if frozen else "t_end"
                break
            lo, hi = (offsets[j_end - 1] if j_end else 0.0), remaining
        rec.path(np.concatenate(ts), np.vstack(ps))
        s = brentq(lambda s: margin_at(flow, s, u), lo, hi, xtol=config.event_tol,
                   rtol=4 * np.finfo(float).eps)
        t_n, p_n = t_n + s, flow.states_after(np.array([s]))[0]
        if not np.all(np.isfinite(p_n)):
            raise IntegrationError(f"{design.model.name}: non-finite state at t = {t_n}")
    return rec.result("offline-exact", status)


def _simulate_exact_ivp(design: CLFDesign, p0: np.ndarray, config: SimConfig) -> SimResult:
    model, mp, sigma = design.model, design.model_params, config.sigma
    rec = _Recorder(design, config)
    t_n, p_n, status = 0.0, p0, "t_end"
    while True:
        u, frozen, stop = rec.event(t_n, p_n)
        if stop is not None and not frozen:
            status = stop
            rec.path([t_n], p_n)
            break

        def margin(t: float, p: np.ndarray, u=u) -> float:
            return float(design.trigger_margin(design.to_design(p), u, sigma))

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
        t_n, p_n = float(res.t_events[0][0]), res.y_events[0][0].copy()
        if not np.all(np.isfinite(p_n)):
            raise IntegrationError(f"{model.name}: non-finite state at t = {t_n}")
    return rec.result("offline-exact", status)
