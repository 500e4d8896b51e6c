"""How much delay each rule tolerates, offline (``lyapet margin``; lyapet's own study, see
``docs/delay.md``).

For each strategy, the largest sensor-to-actuator delay at which the rule's promise still
held on the sampled simulator: the rate on every interval (docs/rate.md), the rule's own
tolerance, and separately the bound from t0 of eq. (conv-rate1), which a scenario's slack
can keep long after the rate broke. It is found by bisection over the
sample grid (delays act on whole samples), so it is **empirical**: it assumes that a run
that holds at delay d also holds at every smaller delay, and it checks only this scenario
from its x0. Two cases are reported. In the first, u0 is delayed like every control (a
plant that starts at once). In the second, u0 is in force from t0 (a plant that waits for
it, as ``plant_sim`` does in realtime). For the delay-aware rule, the report gives the
delay bound it was designed for, whether it held at that delay, and the events it costs
against the paper's rule with no delay. The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass

from lyapet_plant_sim.core.sampling import sample_time
from lyapet_ros.core.trigger import OutOfDomain
from lyapet_ros.offline.scenario import Scenario

__all__ = ["Tolerance", "tolerance", "MARGIN_STRATEGIES"]

#: the strategies ``lyapet margin`` studies (those with a delay-aware form)
MARGIN_STRATEGIES = ("event", "petc", "periodic", "self")


@dataclass(frozen=True)
class Tolerance:
    """One strategy's delay tolerance on one scenario.

    Attributes
    ----------
    strategy : str
    largest_delay : float
        The largest delay on the sample grid at which the bound from t0 held, with u0
        delayed too (None: it held up to ``searched_to``; -1: broken even with no delay).
    largest_delay_u0_waits : float or None
        The same, with u0 in force from t0.
    largest_delay_rate, largest_delay_rate_u0_waits : float or None
        The same two for the rate on every interval (both halves of the certificate).
    searched_to : float
        The largest delay tried.
    events_paper : int
        Events of the paper's rule with no delay.
    delay_bound : float
        The bound the delay-aware rule was designed for.
    events_aware : int
        Events of the delay-aware rule with a delay equal to its bound.
    aware_held : bool
        Whether the certificate (the bound from t0 and the rate on every interval) held for
        the delay-aware rule at that delay.
    aware_rate_max_ratio : float
        Its worst ratio of the rate on every interval.
    """

    strategy: str
    largest_delay: float | None
    largest_delay_u0_waits: float | None
    searched_to: float
    events_paper: int
    delay_bound: float
    events_aware: int
    aware_held: bool
    largest_delay_rate: float | None = None
    largest_delay_rate_u0_waits: float | None = None
    aware_rate_max_ratio: float = 1.0


def _held(scen: Scenario, strategy: str, samples: int, u0_waits: bool,
          rate: bool = False) -> bool:
    """Whether the bound from t0 held at this delay (``rate``: the certificate, with the
    rate on every interval); a state that left the design's domain (V overflowed: the loop
    diverged under the delay) did not hold it."""
    h = scen.run.sample_period
    cfg = scen.sim_config(check_period=h, delay=sample_time(samples, h), delay_bound=0.0,
                          u0_waits=u0_waits)
    try:
        res = scen.simulate(cfg, scen.strategy(strategy=strategy))
        return res.certificate_held if rate else res.bound_ok
    except OutOfDomain:
        return False


def _largest(scen: Scenario, strategy: str, top: int, u0_waits: bool,
             rate: bool = False) -> int | None:
    """The largest number of samples of delay at which it held (:func:`_held`; bisection
    on [0, top]); None when it held at ``top``; -1 when it broke even at 0."""
    if _held(scen, strategy, top, u0_waits, rate):
        return None
    if not _held(scen, strategy, 0, u0_waits, rate):
        return -1
    lo, hi = 0, top                                   # held at lo, broke at hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if _held(scen, strategy, mid, u0_waits, rate) else (lo, mid)
    return lo


def tolerance(scen: Scenario, strategy: str, delay_bound: float, search_to: float
              ) -> Tolerance:
    """The delay tolerance of ``strategy`` on ``scen`` (see the module docstring).

    Parameters
    ----------
    scen : Scenario
    strategy : str
        One of :data:`MARGIN_STRATEGIES`.
    delay_bound : float
        The bound the delay-aware rule is designed for (and the delay it is run at), > 0.
    search_to : float
        The largest delay the bisection tries [s].
    """
    h = scen.run.sample_period
    top = max(int(round(search_to / h)), 1)
    found = [_largest(scen, strategy, top, w, r) for r in (False, True) for w in (False, True)]
    rule = scen.strategy(strategy=strategy)
    paper = scen.simulate(scen.sim_config(check_period=h, delay_bound=0.0), rule)
    aware = scen.simulate(scen.sim_config(check_period=h, delay=delay_bound,
                                          delay_bound=delay_bound), rule)
    as_s = [None if k is None else sample_time(k, h) if k >= 0 else -1.0 for k in found]
    return Tolerance(strategy, as_s[0], as_s[1], sample_time(top, h), paper.n_events,
                     delay_bound, aware.n_events, aware.certificate_held, as_s[2], as_s[3],
                     aware.rate.max_ratio)
