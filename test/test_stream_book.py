"""The traffic meter's books (ROS-free): sessions, duplicates, missing samples and the
certificate, checked against closed forms of the relay design on the integrator.

For the relay (V = x^2, gamma = 2 sqrt(v), so Gamma(v) = sqrt(v)) the bound of
eq. (lyap-fun-estimate) is V(t) <= (sqrt(V(t0)) - sigma (t - t0))^2: a state that follows
x(t) = x0 - sigma t sits exactly on it.
"""
import numpy as np
import pytest

from lyapet_ros.core.design_registry import make_design
from lyapet_ros.meter.stream_book import StreamBook

H = 0.01
NS = 10**7                                        # one sample period in ns


def book(sigma=0.5, reset_jump=0.5, budget=20000):
    design = make_design("relay", "integrator", {})
    return StreamBook(design, H, sigma, v_zero=1e-12, reset_jump=reset_jump, budget=budget)


def feed(b, ks, x, batches=1):
    """Samples ``ks`` (stamped k h) with states ``x``, in ``batches`` calls."""
    stamps = np.asarray(ks, dtype=np.int64) * NS
    P = np.asarray(x, dtype=float).reshape(-1, 1)
    for part in np.array_split(np.arange(len(stamps)), batches):
        b.add(stamps[part], P[part], stamps[part])


@pytest.mark.parametrize("batches", [1, 2, 7])
def test_a_restart_inside_one_batch_starts_a_session(batches):
    b = book()
    k1, k2 = np.arange(251), np.arange(401)       # a plant to t = 2.5 s, then a new one
    ks = np.concatenate([k1, k2])
    feed(b, ks, np.concatenate([1.0 - 0.1 * k1 * H, 1.0 - 0.1 * k2 * H]), batches)
    first, second = b.sessions
    assert (first.states, first.duplicates, first.first_k, first.last_k) == (251, 0, 0, 250)
    assert (second.states, second.duplicates, second.first_k, second.last_k) == (401, 0, 0, 400)


def test_a_resend_is_a_duplicate_and_a_small_step_back_is_not_a_session():
    b = book()
    ks = [0, 1, 2, 2, 3, 1, 4]                    # 2 resent; 1 again (a late resend)
    feed(b, ks, [1.0] * len(ks))
    (s,) = b.sessions
    assert (s.states, s.duplicates, s.missing) == (5, 2, 0)


def test_missing_samples_are_counted_exactly_with_their_ranges():
    b = book()
    ks = [k for k in range(100) if not (10 <= k <= 14 or k == 50)]
    feed(b, ks, np.ones(len(ks)), batches=3)
    (s,) = b.sessions
    assert s.missing == 6 and s.gaps == [[10, 14], [50, 50]]


def test_a_state_on_the_bound_has_ratio_one_and_a_slower_one_its_closed_form():
    sigma, k = 0.5, np.arange(101)
    t = k * H
    b = book(sigma)
    feed(b, k, 1.0 - sigma * t, batches=4)        # sqrt V = x0 - sigma t: on the bound
    assert b.sessions[0].max_ratio == pytest.approx(1.0, rel=1e-12)
    b = book(sigma)
    feed(b, k, 1.0 - 0.5 * sigma * t)             # half as fast: V / bound at t = 1 s
    assert b.sessions[0].max_ratio == pytest.approx((0.75 / 0.5) ** 2, rel=1e-12)


def test_a_sigma_change_makes_the_bound_piecewise():
    b = book(0.5)
    b.sigma_from(0.5, 0.25)                       # sigma 0.5 until t = 0.5 s, then 0.25
    k = np.arange(101)
    t = k * H
    x = np.where(t <= 0.5, 1.0 - 0.5 * t, 0.75 - 0.25 * (t - 0.5))   # on the piecewise bound
    feed(b, k, x)
    assert b.sessions[0].max_ratio == pytest.approx(1.0, rel=1e-12)


def test_the_trajectory_is_decimated_to_the_budget_and_keeps_the_last_state():
    b = book(sigma=0.1, budget=100)              # x on the bound: x0 - sigma t
    k = np.arange(1001)
    feed(b, k, 1.0 - 0.1 * k * H, batches=5)
    t, p, V, bound = b.trajectory(b.sessions[0])
    assert len(t) <= 101 and t[-1] == pytest.approx(10.0)
    assert np.allclose(V, p[:, 0] ** 2) and np.all(V <= bound * (1 + 1e-12))
