"""Gamma, Gamma^-1 and the decay bound: closed forms (Examples 1-3) against quadrature."""
import math

import numpy as np
import pytest

from lyapet_ros.core.certificate import decay_bound
from lyapet_ros.core.rate import LinearRate, NumericRate, PowerRate

CASES = [LinearRate(0.02), LinearRate(2.0), PowerRate(1.0, 2.0), PowerRate(0.5, 3.0),
         PowerRate(2.0, 0.5), PowerRate(1.5, 0.25)]


@pytest.mark.parametrize("rate", CASES, ids=repr)
def test_closed_form_matches_quadrature(rate):
    num = NumericRate(lambda v: float(rate.gamma(v)))
    s = np.array([1e-3, 0.05, 0.5, 1.0, 2.0, 7.5])
    np.testing.assert_allclose(num.Gamma(s), rate.Gamma(s), rtol=1e-9, atol=1e-10)
    assert num.Gamma_low == pytest.approx(rate.Gamma_low, rel=1e-8) if math.isfinite(
        rate.Gamma_low) else num.Gamma_low == -math.inf
    assert num.Gamma_high == pytest.approx(rate.Gamma_high, rel=1e-8) if math.isfinite(
        rate.Gamma_high) else num.Gamma_high == math.inf
    r = rate.Gamma(s)
    np.testing.assert_allclose(rate.Gamma_inv(r), s, rtol=1e-12)
    np.testing.assert_allclose(num.Gamma_inv(r), s, rtol=1e-9)


def test_example1_exponential_bound():
    # eq. (es-clf) with sigma: V(t) <= V(0) exp(-sigma kappa t)
    rate = LinearRate(0.02)
    t = np.linspace(0, 100, 11)
    np.testing.assert_allclose(decay_bound(rate, 3.7, 0.9, t), 3.7 * np.exp(-0.9 * 0.02 * t),
                               rtol=1e-12)


def test_example2_polynomial_bound():
    # eq. (aux2): V(t) <= (V0^(1-a) + sigma t kappa (a-1))^(1/(1-a)); Anta-Tabuada (kappa=1, a=2)
    rate = PowerRate(1.0, 2.0)
    V0, t = 0.085, np.linspace(0, 200, 9)
    np.testing.assert_allclose(decay_bound(rate, V0, 0.9, t), 1.0 / (1.0 / V0 + 0.9 * t),
                               rtol=1e-12)


def test_example3_finite_time_bound_reaches_zero():
    # kappa = 2, a = 1/2 (relay): V(t) <= (sqrt(V0) - sigma t)^2, zero for t >= sqrt(V0)/sigma
    rate = PowerRate(2.0, 0.5)
    assert rate.Gamma_low == pytest.approx(-1.0)
    V0, sigma = 2.25, 0.9
    t_zero = math.sqrt(V0) / sigma
    t = np.array([0.0, 0.5, 1.0, t_zero - 1e-9, t_zero, t_zero + 1.0, 10.0])
    expected = np.maximum(math.sqrt(V0) - sigma * t, 0.0) ** 2
    np.testing.assert_allclose(decay_bound(rate, V0, sigma, t), expected, atol=1e-15)
    assert decay_bound(rate, V0, sigma, t_zero + 1.0) == 0.0
    num = NumericRate(lambda v: 2.0 * math.sqrt(v), nondecreasing=True)
    np.testing.assert_allclose(decay_bound(num, V0, sigma, t), expected, atol=1e-9)


def test_numeric_rate_for_a_gamma_without_closed_form():
    # gamma(v) = v + v^3: Gamma(s) = ln s - ln(1 + s^2)/2 + ln 2 / 2 (partial fractions)
    num = NumericRate(lambda v: v + v**3)
    s = np.array([0.1, 1.0, 3.0])
    exact = np.log(s) - 0.5 * np.log1p(s**2) + 0.5 * math.log(2.0)
    np.testing.assert_allclose(num.Gamma(s), exact, rtol=1e-10, atol=1e-12)
    assert num.Gamma_low == -math.inf
    assert num.Gamma_high == pytest.approx(0.5 * math.log(2.0), rel=1e-8)


def test_gamma_inv_refuses_beyond_upper_limit():
    with pytest.raises(ValueError, match="Gamma_high"):
        PowerRate(1.0, 2.0).Gamma_inv(1.0)


def test_a_piecewise_sigma_bound_is_the_closed_form_on_each_piece():
    """gamma = kappa v: the bound is V0 exp(-kappa int sigma), continuous at each change;
    built change by change or from the schedule, the same bound; the per-sample ratio of
    the monitor equals the vector ratio of the meter and the recorder."""
    from lyapet_ros.core.certificate import DecayBound, decay_ratio
    rate, V0, t0 = LinearRate(0.5), 4.0, 1.0
    b = DecayBound.start(rate, t0, V0, 0.9).with_sigma(3.0, 0.5).with_sigma(6.0, 0.7)
    t = np.array([1.0, 2.0, 3.0, 4.5, 6.0, 10.0])
    integral = np.array([0.0, 0.9, 1.8, 1.8 + 0.75, 1.8 + 1.5, 1.8 + 1.5 + 2.8])
    np.testing.assert_allclose(b.bound(t), V0 * np.exp(-0.5 * integral), rtol=1e-12)
    assert b.sigma == 0.7 and b.V0 == pytest.approx(V0, rel=1e-15)
    again = DecayBound.piecewise(rate, t0, float(rate.Gamma(V0)),
                                 [(-math.inf, 0.9), (3.0, 0.5), (6.0, 0.7)])
    np.testing.assert_allclose(again.bound(t), b.bound(t), rtol=1e-15)
    eps = 1e-9                                     # continuous at the changes
    for tc in (3.0, 6.0):
        assert b.bound(tc - eps) == pytest.approx(b.bound(tc + eps), rel=1e-8)
    V = b.bound(t) * np.array([0.5, 1.0, 1.0 + 1e-12, 2.0, 0.0, 1.0])
    np.testing.assert_allclose([b.ratio_at(ti, Vi, 1e-12) for ti, Vi in zip(t, V)],
                               decay_ratio(V, b.bound(t), 1e-12), rtol=1e-12)
    with pytest.raises(ValueError, match="before the last one"):
        b.with_sigma(5.0, 0.5)
    zero = DecayBound.start(rate, 0.0, 0.0, 0.9)     # V(x(t_0)) = 0: bound 0 throughout
    assert zero.bound(np.array([0.0, 5.0])).tolist() == [0.0, 0.0] and zero.V0 == 0.0
