"""How an offline run is configured (:class:`SimConfig`) and recorded (:class:`Recorder`).

Shared by the sampled simulator (:mod:`.simulate`) and the exact ones (:mod:`.exact`).
The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import FlowOptions
from lyapet_plant_sim.core.params import param, param_from, validate
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.core.certificate import DecayBound, VRounding, certificate, rate_check
from lyapet_ros.core.delay import Actuation, NetworkDelay, actuation_of
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.saturation import Saturation, saturation_of
from lyapet_ros.core.trigger import Rule, new_control

__all__ = ["SimConfig", "Recorder"]


@dataclass(frozen=True)
class SimConfig:
    """Horizon, mode and numerics of one offline run (the strategy has its own options)."""

    t_end: float = param_from(RunConfig, "t_end", description="simulated horizon [s]")
    check_period: float = param(0.0, "the offline monitor checks the trigger at t = k H, "
                                "H this period [s] (the DDS run's sample period gives its "
                                "reference); 0 = exact (continuous monitoring)", low=0.0)
    max_step: float = param(0.01, "largest integration / event-scan step [s]",
                            low=0.0, low_open=True)
    rtol: float = param(1e-10, "relative tolerance of solve_ivp", low=0.0, low_open=True)
    atol: float = param(1e-12, "absolute tolerance of solve_ivp", low=0.0, low_open=True)
    event_tol: float = param(1e-12, "event-time tolerance of brentq [s]", low=0.0,
                             low_open=True)
    locator: str = param("scan", "exact-event locator: 'scan' (ZOH flow on a max_step grid "
                         "+ brentq) or 'ivp' (solve_ivp terminal events)",
                         choices=("scan", "ivp"))
    max_events: int = param(20000, "Zeno guard: end the run (status max_events) after "
                            "this many events", low=1)
    max_samples: int = param(2_000_000, "sampled runs: stop after this many samples "
                             "(status max_samples)", low=1)
    max_evaluations: int = param(100_000, "closed-loop (continuous) and ivp-locator runs: "
                                 "stop after this many right-hand-side evaluations of the "
                                 "integrator (status max_evaluations)", low=1)
    delay: float = param_from(NetworkDelay, "delay")
    jitter: float = param_from(NetworkDelay, "jitter")
    delay_seed: int = param_from(NetworkDelay, "delay_seed")
    delay_trace: tuple = param_from(NetworkDelay, "delay_trace")
    delay_bound: float = param_from(RunConfig, "delay_bound")
    sampling: str = param_from(MonitorConfig, "sampling")
    noise_bound: tuple = param_from(MonitorConfig, "noise_bound")
    disturbance_bound: float = param_from(MonitorConfig, "disturbance_bound")
    mismatch_bound: float = param_from(MonitorConfig, "mismatch_bound")
    robust_dwell: int = param_from(MonitorConfig, "robust_dwell")
    u0_waits: bool = param(False, "under delay, u0 acts from t0 (a plant that starts once it "
                           "has it, as plant_sim does in realtime); the delay-aware rule "
                           "always does")
    zeno_gap: float = param(0.0, "Zeno guard: end the run (status zeno_gap) when two "
                            "events are closer than this [s] (two at one instant end it "
                            "always); 0 = off", low=0.0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def mode(self) -> str:
        """``"exact"`` or ``"sampled"``."""
        return "sampled" if self.check_period > 0 else "exact"

    @property
    def network(self) -> NetworkDelay:
        """The offline sensor-to-actuator delay, eq. (d-net)."""
        return NetworkDelay(self.delay, self.jitter, self.delay_seed, self.delay_trace)

    @property
    def flow(self) -> FlowOptions:
        """The integrator settings."""
        return FlowOptions(rtol=self.rtol, atol=self.atol)


class Recorder:
    """Accumulates the events and trajectory pieces of one run into a :class:`RunResult`.

    ``limits``: the actuator's (None: none); a control outside them acts as sat(u), eq.
    (sat) of docs/saturation.md (:meth:`sat`), and the result says which did.
    """

    def __init__(self, rule: Rule, config: SimConfig, scenario: str = "",
                 limits: ActuatorLimits | None = None):
        self.rule, self.config, self.scenario, self.limits = rule, config, scenario, limits
        self.n_states = rule.design.model.n_states
        self.events: list[float] = []
        self.controls: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.p: list[np.ndarray] = []
        self.applied: list = []                  # [stamp, t_a, late], as the plant books
        #: [stamp, t_a] of the controls that acted saturated, as the plant books them (None:
        #: every control acted from its event; found from the controls and the limits)
        self.saturated: list | None = None
        self.saturation: Saturation | None = None   # given whole (the continuous rule)

    def add_event(self, t: float, p: np.ndarray, u: np.ndarray, frozen: bool) -> str | None:
        """Record an event; return why the run must end now, or None to go on (always
        for a ``frozen`` one: the loop goes on at the equilibrium until it drifts off)."""
        self.events.append(float(t))
        self.controls.append(np.asarray(u, dtype=float))
        self.states.append(np.array(p, dtype=float))
        if frozen:
            return None
        if len(self.events) >= self.config.max_events:
            return "max_events"
        ev, gap = self.events, self.config.zeno_gap
        if len(ev) > 1 and (ev[-1] == ev[-2] or (gap > 0 and ev[-1] - ev[-2] < gap)):
            return "zeno_gap"          # (two events at one instant: no progress, guard on)
        return None

    def sat(self, u: np.ndarray) -> np.ndarray:
        """The control the actuator applies for ``u``: sat(u), eq. (sat) (``u`` itself
        inside the limits, or without any)."""
        if self.limits is None or not self.limits.saturates(u):
            return u
        return self.limits.sat(u)

    def took_effect(self, a) -> None:
        """Control stamped ``a.stamp`` took effect at ``a.at``
        (:class:`~lyapet_plant_sim.core.playout.Applied`)."""
        self.applied.append([a.stamp, a.at, a.late])

    def actuation(self) -> Actuation | None:
        """When each control took effect (None: no delay in this run, every control acted
        at its event)."""
        cfg = self.config
        if not (cfg.network.on or cfg.delay_bound > 0):
            return None
        return actuation_of(np.array(self.events), self.applied, cfg.delay_bound)

    def saturation_books(self) -> Saturation | None:
        """Which controls acted saturated (None: no limits): the plant's books when it kept
        them, else each control that took effect (``applied``; every event when no delay
        was simulated) outside the limits."""
        if self.limits is None or self.saturation is not None:
            return self.saturation
        lim, events = self.limits, self.events
        applied = self.applied or [[t, t, False] for t in events]
        sat = self.saturated
        if sat is None:
            by_stamp = dict(zip(events, self.controls))
            sat = [[s, at] for s, at, *_ in applied if lim.saturates(by_stamp[s])]
        return saturation_of(lim.u_min, lim.u_max, np.array(events), applied, sat,
                             self.config.t_end)

    def event(self, t: float, p: np.ndarray) -> tuple[np.ndarray, bool, str | None]:
        """Compute u_n at an exact event (t, p) and record it: (u_n, frozen, stop)."""
        u, frozen = new_control(self.rule, self.rule.design.to_design(p))
        return u, frozen, self.add_event(t, p, u, frozen)

    def path(self, t: Any, p: Any) -> None:
        """Add a piece of trajectory (times and physical states)."""
        self.t.append(np.asarray(t, dtype=float).reshape(-1))
        self.p.append(np.asarray(p, dtype=float).reshape(-1, self.n_states))

    def result(self, source: str, status: str, robust: Any = None) -> RunResult:
        """The recorded run, sorted by time, with its certificate (the practical one, to
        the ultimate level, under the robust rule's constants ``robust``)."""
        t, p = np.concatenate(self.t), np.concatenate(self.p)
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        d, cfg = self.rule.design, self.config
        V, bound = certificate(d, self.rule.sigma, t, p)
        v_ult = 0.0 if robust is None or not robust.useful else robust.V_ult
        rate = (rate_check(DecayBound.start(d.rate, t[0], V[0], self.rule.sigma), t, V,
                           self.rule.v_zero, VRounding(d)(p, V), v_ult) if len(t) else None)
        m, saturation = d.model.n_inputs, self.saturation_books()
        return RunResult(
            source=source, scenario=self.scenario, strategy=self.rule.name,
            model=d.model.name, design=d.name, sigma=self.rule.sigma, v_zero=self.rule.v_zero,
            t_end=cfg.t_end, sample_period=cfg.check_period if cfg.mode == "sampled" else None,
            status=status, state_names=d.model.state_names, input_names=d.model.input_names,
            event_times=np.array(self.events), controls=np.array(self.controls).reshape(-1, m),
            event_states=np.array(self.states).reshape(-1, self.n_states), t=t, p=p, V=V,
            bound=bound, note=self.rule.note, actuation=self.actuation(),
            guaranteed=self.rule.guaranteed and (saturation is None or saturation.guaranteed),
            saturation=saturation, rate=rate, v_ult=v_ult)
