"""The offline simulator: any strategy from an initial state, exact or sampled.

``exact`` (``check_period`` = 0)
    Continuous monitoring (:mod:`.exact`): margin rules fire at the first upward zero
    crossing of their margin, scheduled rules update at their scheduled times, a checked
    rule (petc) runs on its own grid, the continuous rule is the closed loop.
``sampled``
    The rule is consulted only at ``t_k = k h``, with :func:`lyapet_ros.core.trigger.step` and
    :class:`lyapet_plant_sim.core.plant_loop.SampledPlant` -- exactly what the
    ``trigger_monitor`` node sees from a state stream of period ``h``, and the same
    arithmetic the ``plant_sim`` node integrates with. This is the DDS reference.

With actuator limits (``limits``, the plant's: ``u_min`` / ``u_max``), every mode
integrates under sat(u_n) = clip(u_n, u_min, u_max), eq. (sat) of docs/saturation.md, as
``plant_sim`` does; the rule still watches W(x, u_n) with the control it computed.

With a ``perturbation`` (measurement noise, a disturbance, model mismatch:
:mod:`lyapet_plant_sim.core.perturbation`, lyapet's own), the sampled simulator integrates
the plant as it is and gives the rule only the measured y_k = x(t_k) + n_k, as
``plant_sim`` publishes it; the trajectory, V and every verdict are the true state's.
The exact simulators refuse one (noise lives on the sample grid).

Both return a :class:`~lyapet_ros.core.result.RunResult` whose ``source`` is
``offline-exact``, ``offline-sampled`` or ``offline-continuous``. A solver failure raises
:class:`~lyapet_plant_sim.core.flow.IntegrationError`. The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.perturbation import Perturbation
from lyapet_plant_sim.core.plant_loop import SampledPlant
from lyapet_plant_sim.core.playout import playout_delay
from lyapet_plant_sim.core.sampling import last_sample, sample_time
from lyapet_ros.core.delay import Actuation, DelayPlan
from lyapet_ros.core.delay_guard import check_startup
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.robust import declared, robust_for, with_robust
from lyapet_ros.core.strategies import StrategyOptions, make_strategy
from lyapet_ros.core.trigger import (
    CheckedRule,
    ContinuousRule,
    LoopState,
    MarginRule,
    Rule,
    ScheduledRule,
    sample_aware,
    step,
)
from lyapet_ros.offline.exact import (
    simulate_continuous,
    simulate_delayed,
    simulate_margin_ivp,
    simulate_piecewise,
)
from lyapet_ros.offline.recorder import Recorder, SimConfig

__all__ = ["simulate", "SimConfig"]


def simulate(design: CLFDesign, p0: Any, config: SimConfig, rule: Rule | None = None,
             scenario: str = "", limits: ActuatorLimits | None = None,
             perturbation: Perturbation | None = None) -> RunResult:
    """Run a triggering rule from the physical state ``p0`` over ``[0, config.t_end]``.

    Parameters
    ----------
    design : CLFDesign
        CLF, feedback and plant model.
    p0 : array_like
        Initial physical state x(0) of the plant model.
    config : SimConfig
        Horizon, mode and numerical settings.
    rule : Rule, optional
        The configured strategy; default: the event rule with default options.
    scenario : str
        Name written into the result.
    limits : ActuatorLimits, optional
        The actuator's limits: a control outside them acts as sat(u), eq. (sat), and the
        result's ``saturation`` says which did; None: no limits (``saturation`` None).
    perturbation : Perturbation, optional
        What the plant adds to the model (noise, disturbance, mismatch); sampled mode
        only. None: the plant is the model.

    Raises
    ------
    ParameterError
        If ``p0`` does not fit the model, or a perturbation is given without a sample
        period.
    IntegrationError
        If the ODE solver fails.
    """
    p0 = design.model.check_state(p0, "x0")
    prop = ZohPropagator(design.model, design.model_params, config.flow)
    if rule is None:
        rule = make_strategy("event", design, StrategyOptions())
    if perturbation is not None and not perturbation.active:
        perturbation = None
    if config.mode == "sampled":
        return _sampled(rule, prop, p0, config, scenario, limits, perturbation)
    if perturbation is not None:
        raise ParameterError("check_period", 0.0, "a sample period > 0 with measurement "
                             "noise, a disturbance or plant_model_params (the plant's "
                             "departures from the model are simulated on the sample grid)")
    return _exact(design, rule, prop, p0, config, scenario, limits)


def _exact(design: CLFDesign, rule: Rule, prop: ZohPropagator, p0, config: SimConfig,
           scenario: str, limits: ActuatorLimits | None) -> RunResult:
    """Continuous monitoring: the simulator each rule and delay set-up needs."""
    if (config.network.on or config.delay_bound > 0) and not isinstance(
            rule, (MarginRule, ScheduledRule)):
        raise ParameterError("check_period", 0.0, "a sample period > 0 with a delay or "
                             "delay_bound on a checked or continuous rule: those are "
                             "simulated on the sampled grid")
    if config.delay_bound > 0:
        return _delay_aware_exact(design, rule, prop, p0, config, scenario, limits)
    if config.network.on:
        return simulate_delayed(rule, prop, p0, config, scenario, limits)
    if isinstance(rule, CheckedRule):
        res = _sampled(rule, prop, p0, replace(config, check_period=rule.period), scenario,
                       limits)
        return res.with_(source="offline-exact")
    if isinstance(rule, ContinuousRule):
        return simulate_continuous(rule, p0, config, scenario, limits)
    if isinstance(rule, MarginRule) and config.locator == "ivp":
        return simulate_margin_ivp(rule, p0, config, scenario, limits)
    return simulate_piecewise(rule, prop, p0, config, scenario, limits)


def _delay_aware_exact(design: CLFDesign, rule: Rule, prop: ZohPropagator, p0,
                       config: SimConfig, scenario: str,
                       limits: ActuatorLimits | None) -> RunResult:
    """The delay-aware rule on continuous monitoring (lyapet's extension, docs/delay.md):
    with an exact model and every delay within d = ``delay_bound``, control n acts at
    exactly t_n + d and the prediction is the future, so the rule fires at s - d for each
    event s of the undelayed run, with u = U(x(s)): the same trajectory, each control
    sent d earlier (u0 at t0, the plant waits for it).

    Raises
    ------
    ParameterError
        A delay beyond d (late controls need the sampled simulator), or a first event
        before d (its control would have to be sent before t0).
    """
    d, net = config.delay_bound, config.network
    worst = (max(net.delay_trace[1:], default=0.0) if net.delay_trace
             else net.delay + net.jitter)
    if worst > d + 1e-12:
        raise ParameterError("delay_bound", d, f"at least the largest delay, {worst:g} s, "
                             "on continuous monitoring (late controls need --check-period)")
    r0 = simulate(design, p0, replace(config, delay=0.0, jitter=0.0, delay_trace=(),
                                      delay_bound=0.0), rule, scenario, limits)
    e = r0.event_times
    if e.size > 1 and e[1] < d - 1e-12:
        raise ParameterError("delay_bound", d, f"at most t1 = {e[1]:g} s, the first "
                             "event's time, on continuous monitoring (its control would "
                             "be sent before t0)")
    send = np.concatenate([e[:1], e[1:] - d])
    states = r0.event_states.copy()
    sat = (lambda u: u) if limits is None else limits.sat
    for n in range(1, e.size):           # the state when control n was sent, on its flow
        k = int(np.searchsorted(e, send[n], side="right")) - 1
        states[n] = prop.flow(r0.event_states[k], sat(r0.controls[k]), e[k]).state_at(
            send[n])
    return r0.with_(event_times=send, event_states=states,
                    actuation=Actuation(d, e.copy(), np.zeros(e.size, dtype=bool)))


def _sampled(rule: Rule, prop: ZohPropagator, p0, config: SimConfig,
             scenario: str, limits: ActuatorLimits | None = None,
             perturbation: Perturbation | None = None) -> RunResult:
    h = config.check_period
    K = last_sample(config.t_end, h)
    if K < 1:
        raise ParameterError("check_period", h, f"at most t_end = {config.t_end}")
    rec = Recorder(rule, config, scenario, limits)
    status = "t_end"
    if K + 1 > config.max_samples:
        K, status = config.max_samples - 1, "max_samples"
    plant = SampledPlant(prop, p0, h, playout_delay(config.delay_bound, h), limits,
                         perturbation)
    pert = plant.perturbation
    loop = LoopState()
    aware = sample_aware(config.sampling, rule)
    robust = robust_for(rule.design, declared(config), rule.name, config.sampling,
                        rule.sigma, h, config.delay_bound, p0)
    plan = (DelayPlan(config.delay_bound, h, prop, robust if robust and robust.useful
                      else None) if config.delay_bound > 0 or aware else None)
    check_startup(plan, rule.design, rule.sigma, p0)     # where the argument applies
    net, rng = config.network, config.network.draws()
    ts, ps = [], []
    for k in range(K + 1):
        p = plant.advance(k)
        t = sample_time(k, h)
        ts.append(t)
        ps.append(p)
        for a in plant.play_at_sample():        # eq. (d-apply): controls whose time came
            rec.took_effect(a)
        y = pert.measure(p, k)                  # what the monitor sees
        loop, dec = step(rule, loop, t, y, plan)
        if dec.fire:
            # u_0 acts from t_0 under the delay-aware rule (the plant starts its clock
            # once it has it); under the paper's rule it is delayed like every control,
            # unless u0_waits
            waits = loop.n == 0 and (config.delay_bound > 0 or config.u0_waits)
            d_n = net.of(loop.n, rng)
            plant.playout.add(t, dec.u, t if waits else t + d_n, first=loop.n == 0)
            for a in plant.play_at_sample():                 # no delay: in force now
                rec.took_effect(a)
            stop = rec.add_event(t, y, dec.u, loop.frozen)
            if stop is not None:
                status = stop
                break
    if status == "t_end" and loop.frozen:       # ended at the equilibrium, u frozen
        status = "equilibrium"
    rec.path(ts, ps)
    rec.saturated = [[a.stamp, a.at] for a in plant.saturated]    # as plant_sim books them
    res = rec.result("offline-sampled", status, robust)
    if robust is not None:
        res = with_robust(res, robust, declared(config), perturbation)
    return res if perturbation is None else res.with_(perturbation=perturbation.describe())
