"""The trigger monitor's decisions without DDS (core/monitor_loop.py), on the relay of the
integrator (V = x^2, U = -sgn x): exactly two events, t0 = 0 and t1 = |x0|; stale and
reset samples; certificate violations counted once per episode; a sigma change."""
import numpy as np
import pytest

from lyapet_ros.core.monitor_loop import MonitorLoop, Stale
from lyapet_ros.core.trigger import OutOfDomain
from lyapet_ros.offline.scenario import load_scenario

H_NS = 10**7


def relay_loop(**changes):
    scen = load_scenario("relay").with_overrides(**changes)
    return scen, MonitorLoop(scen.design, scen.monitor, scen.strategy())


def feed(m, ks, x):
    return [m.take(k * H_NS, np.array([xk])) for k, xk in zip(ks, x)]


def test_the_relay_fires_at_t0_and_at_abs_x0_and_the_counters_add_up():
    scen, m = relay_loop()
    ks = np.arange(301)                       # x(t) = 1.5 - t until 1.5, then 0 (u frozen)
    t = ks * 0.01
    x = np.maximum(1.5 - t, 0.0)
    out = feed(m, ks, x)
    fired = [k for k, o in zip(ks, out) if o.decision.fire]
    ref = scen.reference()
    assert fired == [0, 150] and list(np.round(ref.event_times, 6)) == [0.0, 1.5]
    assert m.published == 2 and m.samples == 301 and m.last_control_ns == 150 * H_NS
    assert m.counters()["certificate_violations"] == [] and m.resets == 0


def test_stale_samples_are_refused_and_a_jump_back_resets_the_loop():
    _, m = relay_loop()
    feed(m, [0, 1, 2], [1.5, 1.49, 1.48])
    with pytest.raises(Stale):
        m.admit(1 * H_NS, np.array([1.49]))          # reordered
    with pytest.raises(Stale):
        m.admit(2 * H_NS, np.array([1.48]))          # duplicate
    assert m.admit(3 * H_NS, np.array([1.47])) is None
    m.take(3 * H_NS, np.array([1.47]))
    feed(m, range(4, 100), np.linspace(1.46, 0.5, 96))
    assert m.admit(0, np.array([1.5])) == pytest.approx(0.99)    # 0.99 s back: a reset
    assert m.resets == 1 and m.loop.n == -1 and m.last_ns is None
    assert m.take(0, np.array([1.5])).decision.fire               # a fresh t0
    with pytest.raises(OutOfDomain):                               # no reset from garbage
        m.admit(-10 * 10**9, np.array([np.inf]))


def test_a_violation_is_counted_once_per_episode():
    _, m = relay_loop()
    m.take(0, np.array([1.0]))
    # the bound of V is (1 - 0.9 t)^2; V = 1 stays above it from the first step on
    out = feed(m, [1, 2, 3], [1.0, 1.0, 1.0])
    assert out[0].violation is not None and out[0].violation > 1.0
    assert out[1].violation is None and out[2].violation is None
    assert len(m.certificate_violations) == 1
    feed(m, [4], [0.0])                                  # back under the bound: over
    assert feed(m, [5], [1.0])[0].violation is not None
    assert len(m.certificate_violations) == 2


def test_a_sigma_change_rebases_the_certificate_from_the_last_sample():
    scen, m = relay_loop()
    feed(m, range(50), 1.5 - np.arange(50) * 0.01)
    new = scen.monitor.__class__(**{**scen.monitor.__dict__, "sigma": 0.5})
    rule = scen.strategy(sigma=0.5)
    assert m.change_rule(rule, new) == pytest.approx(0.49)
    assert m.loop.bound.starts[-1] == pytest.approx(0.49) and m.loop.bound.sigma == 0.5
    assert m.change_rule(rule, new) is None                     # the same sigma: no change
    assert m.sigma_changes == [(pytest.approx(0.49), 0.5)]
