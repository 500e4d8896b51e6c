"""Offline simulator of the triggering strategies (eq. (alg1) and its relatives).

Two modes:

``exact``
    Continuous monitoring (see :mod:`lyapet_ros.exact`): event-like strategies fire at the
    first upward zero crossing of their margin, located on a ``max_step`` scan of the
    zero-order-hold flow and refined by ``brentq`` (or with ``solve_ivp`` terminal events,
    ``locator="ivp"``); scheduled strategies update at their scheduled times.
``sampled``
    The trigger is checked only at ``t = k h``, with :func:`lyapet_ros.trigger.step`
    and :class:`lyapet_plant_sim.flow.ZohFlow` -- exactly what the ``trigger_monitor``
    node sees from a state stream of period ``h``. This is the DDS reference.

Both return a :class:`SimResult`. A solver failure raises
:class:`~lyapet_plant_sim.flow.IntegrationError`. The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from lyapet_plant_sim.flow import FlowOptions, ZohPropagator, last_sample
from lyapet_plant_sim.params import ParameterError, param, validate

from .designs import CLFDesign
from .rate import decay_bound
from .strategies import Strategy, make_strategy
from .trigger import initial_state, new_control, step

__all__ = ["SimConfig", "SimResult", "simulate", "certificate", "decay_ratio"]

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
    max_samples: int = param(2_000_000, "sampled runs: stop after this many samples",
                             low=1)
    min_inter_event: float = param(0.0, "stop when two events are closer than this [s] "
                                        "(Zeno guard; 0 = off)", low=0.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def mode(self) -> str:
        """``"exact"`` or ``"sampled"``."""
        return "sampled" if self.sample_period > 0 else "exact"

    @property
    def flow(self) -> FlowOptions:
        """The integrator settings."""
        return FlowOptions(rtol=self.rtol, atol=self.atol)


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
    strategy : Strategy
        The configured strategy.
    status : str
        Why the run ended: ``t_end``, ``equilibrium`` (V = 0 reached, u frozen),
        ``max_events`` or ``min_inter_event`` (Zeno guards), ``max_samples``
        (a sampled run cut short).
    """

    source: str
    config: SimConfig
    strategy: Strategy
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


def certificate(design: CLFDesign, sigma: float, t: np.ndarray,
                p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V(x(t)) and its bound Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), eq. (conv-rate1).

    Parameters
    ----------
    design : CLFDesign
        Maps the physical states to design coordinates and gives V and Gamma.
    sigma : float
        The rate fraction sigma of the certificate.
    t, p : ndarray
        Sample times (ascending, ``t[0]`` = t_0) and physical states, shape ``(N, n)``.

    Returns
    -------
    V, bound : ndarray
        Both of shape ``(N,)`` (empty for an empty trajectory).
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float).reshape(len(t), design.model.n_states)
    if not len(t):
        return np.zeros(0), np.zeros(0)
    V = np.asarray(design.V(design.to_design(p)), dtype=float)
    return V, np.asarray(decay_bound(design.rate, float(V[0]), sigma, t - t[0]), dtype=float)


def decay_ratio(V: np.ndarray, bound: np.ndarray, v_zero: float) -> np.ndarray:
    """V / bound, with 0/0 = 0 and V/0 = inf where the bound has reached 0."""
    V = np.asarray(V, dtype=float)
    bound = np.asarray(bound, dtype=float)
    out = np.where(V <= v_zero, 0.0, np.inf)
    pos = bound > 0
    out[pos] = V[pos] / bound[pos]
    return out


def simulate(design: CLFDesign, p0: Any, config: SimConfig,
             strategy: Strategy | None = None) -> SimResult:
    """Run a triggering strategy from the physical state ``p0`` over ``[0, config.t_end]``.

    Parameters
    ----------
    design : CLFDesign
        CLF, feedback and plant model.
    p0 : array_like
        Initial physical state x(0) of the plant model.
    config : SimConfig
        Horizon, sigma, mode and numerical settings.
    strategy : Strategy, optional
        Default: the event rule of eq. (alg1) with ``config.sigma``.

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
    from . import exact

    p0 = design.model.check_state(p0, "x0")
    prop = ZohPropagator(design.model, design.model_params, config.flow)
    if strategy is None:
        strategy = make_strategy("event", design, design.to_design(p0), config.sigma,
                                 v_zero=config.v_zero)
    if config.mode == "sampled":
        return _simulate_sampled(design, strategy, prop, p0, config)
    return exact.simulate_exact(design, strategy, prop, p0, config)


def stop_status(events: list[float], frozen: bool, config: SimConfig) -> str | None:
    """Why the run must end after the latest event, or None to go on."""
    if frozen:
        return "equilibrium"
    if len(events) >= config.max_events:
        return "max_events"
    if (len(events) > 1 and config.min_inter_event > 0
            and events[-1] - events[-2] < config.min_inter_event):
        return "min_inter_event"
    return None


class Recorder:
    """Accumulates events and trajectory pieces of one run."""

    def __init__(self, design: CLFDesign, strategy: Strategy, config: SimConfig):
        self.design, self.strategy, self.config = design, strategy, config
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
        return stop_status(self.events, frozen, self.config)

    def event(self, t: float, p: np.ndarray) -> tuple[np.ndarray, bool, str | None]:
        """Compute u_n at an exact event (t, p) and record it: (u_n, frozen, stop)."""
        u, frozen = new_control(self.design, self.strategy, self.design.to_design(p))
        return u, frozen, self.add_event(t, p, u, frozen)

    def path(self, t: Any, p: Any) -> None:
        self.t.append(np.asarray(t, dtype=float).reshape(-1))
        self.p.append(np.asarray(p, dtype=float).reshape(-1, self.design.model.n_states))

    def result(self, source: str, status: str) -> SimResult:
        t = np.concatenate(self.t)
        p = np.concatenate(self.p)
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        V, bound = certificate(self.design, self.config.sigma, t, p)
        return SimResult(source, self.config, self.strategy, np.array(self.events),
                         np.array(self.controls), np.array(self.states), t, p, V, bound, status)


def _simulate_sampled(design: CLFDesign, strategy: Strategy, prop: ZohPropagator,
                      p0: np.ndarray, config: SimConfig) -> SimResult:
    h = config.sample_period
    K = last_sample(config.t_end, h)
    if K < 1:
        raise ParameterError("sample_period", h, f"at most t_end = {config.t_end}")
    rec = Recorder(design, strategy, config)
    state, flow, k_n, status = initial_state(), None, 0, "t_end"
    if K + 1 > config.max_samples:
        K, status = config.max_samples - 1, "max_samples"
    ts, ps = np.arange(K + 1) * h, np.empty((K + 1, design.model.n_states))
    last = K
    for k in range(K + 1):
        t = k * h
        p = p0 if flow is None else flow.sample(k - k_n, h)
        ps[k] = p
        state, dec = step(design, strategy, state, t, p)
        if dec.fire:
            flow, k_n = prop.flow(p, dec.u, t), k
            stop = rec.add_event(t, p, dec.u, state.frozen)
            if stop == "equilibrium":
                status = stop if status == "t_end" else status
            elif stop is not None:
                status, last = stop, k
                break
    rec.path(ts[:last + 1], ps[:last + 1])
    return rec.result("offline-sampled", status)
