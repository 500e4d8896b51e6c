"""Convergence rates: gamma, Gamma = int_1^s dv / gamma(v), its inverse and the bound.

A :class:`Rate` bundles the rate function ``gamma`` of a gamma-stabilizing CLF with
``Gamma`` of eq. (Gamma) and its inverse, extended by ``Gamma^-1(r) = 0`` for
``r <= Gamma_low`` when the lower limit is finite (finite-time convergence). The
decay certificate of eq. (conv-rate1) built on them is :mod:`lyapet_ros.core.certificate`.

Closed forms cover Examples 1-3 (``gamma = kappa v`` and ``gamma = kappa v^a``);
:class:`NumericRate` handles any other positive ``gamma`` by quadrature and root
finding. The module is ROS-free.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

__all__ = ["FLOOR_FACTOR", "LEAVE_FACTOR", "v_floor", "v_leave", "Rate", "LinearRate",
           "PowerRate", "NumericRate"]

#: the certificate's floor, in units of v_zero: once V(x(t_n)) <= v_zero the control is
#: frozen at U(0) (the equilibrium, status ``equilibrium``) and the loop runs open; V then
#: drifts at the numerical floor while the bound keeps falling, so V is judged against
#: max(bound, FLOOR_FACTOR v_zero): a drift beyond that floor is still a violation
FLOOR_FACTOR = 1e3

#: where a frozen loop leaves the equilibrium, in units of v_zero: once V exceeds
#: LEAVE_FACTOR v_zero an event fires and u = U(x) again, so that the open loop's drift
#: (a double integrator's position under a speed error of 1e-11 m/s) never reaches the floor
LEAVE_FACTOR = 100.0


def v_floor(v_zero: float, v_ult: float = 0.0) -> float:
    """The level under which V counts as at the equilibrium (``FLOOR_FACTOR`` v_zero), or
    the robust rule's ultimate level ``v_ult`` when that is higher (the practical
    certificate, docs/robustness.md)."""
    return max(FLOOR_FACTOR * v_zero, v_ult)


def v_leave(v_zero: float) -> float:
    """The level above which a loop frozen at the equilibrium fires again
    (``LEAVE_FACTOR`` v_zero, below :func:`v_floor`)."""
    return LEAVE_FACTOR * v_zero



class Rate(ABC):
    """Rate function gamma of a gamma-stabilizing CLF, eq. (inf-u-gamma)."""

    #: ``Gamma_low`` and ``Gamma_high``, the limits of Gamma at 0 and infinity.
    Gamma_low: float = -math.inf
    Gamma_high: float = math.inf

    @abstractmethod
    def gamma(self, v):
        """The rate function gamma(v), v >= 0 (broadcasts over arrays)."""

    @abstractmethod
    def Gamma(self, s):
        """Gamma(s) = int_1^s dv / gamma(v), s > 0, eq. (Gamma)."""

    @abstractmethod
    def _Gamma_inv_inner(self, r):
        """Gamma^-1(r) for Gamma_low < r < Gamma_high."""

    def gamma_of(self, v: float) -> float:
        """gamma(v) for one float v: the per-sample path (closed forms override it)."""
        return float(self.gamma(v))

    def _Gamma_inv_of(self, r: float) -> float:
        """Gamma^-1(r) for one float Gamma_low < r < Gamma_high (closed forms override)."""
        return float(self._Gamma_inv_inner(r))

    def Gamma_inv(self, r):
        """Gamma^-1(r), with Gamma^-1(r) = 0 for r <= Gamma_low (eq. (Gamma))."""
        if isinstance(r, float):                  # the per-sample path: no array work
            if r >= self.Gamma_high:
                raise ValueError(f"Gamma^-1 is defined below Gamma_high = {self.Gamma_high}")
            return 0.0 if r <= self.Gamma_low else self._Gamma_inv_of(r)
        r = np.asarray(r, dtype=float)
        if np.any(r >= self.Gamma_high):
            raise ValueError(f"Gamma^-1 is defined below Gamma_high = {self.Gamma_high}")
        out = np.zeros_like(r)
        inside = r > self.Gamma_low
        out[inside] = self._Gamma_inv_inner(r[inside])
        return out if out.ndim else float(out)

    @property
    def is_nondecreasing(self) -> bool:
        """True when gamma is non-decreasing (the tau~ branch of eq. (tau-final))."""
        return True

    def gamma_prime(self, v):
        """gamma'(v), for rho of eq. (tau1); the default is a central difference."""
        v = np.asarray(v, dtype=float)
        h = 1e-6 * np.maximum(1.0, np.abs(v))
        return (self.gamma(v + h) - self.gamma(np.maximum(v - h, 0.0))) / (
            v + h - np.maximum(v - h, 0.0))


@dataclass(frozen=True)
class LinearRate(Rate):
    """gamma(v) = kappa v (Example 1): Gamma(s) = ln(s) / kappa, exponential decay."""

    kappa: float

    def __post_init__(self) -> None:
        if not self.kappa > 0:
            raise ValueError(f"LinearRate: kappa must be > 0, got {self.kappa}")

    def gamma(self, v):
        return self.kappa * np.asarray(v, dtype=float)

    def Gamma(self, s):
        return np.log(np.asarray(s, dtype=float)) / self.kappa

    def _Gamma_inv_inner(self, r):
        return np.exp(self.kappa * r)

    def gamma_of(self, v: float) -> float:
        return self.kappa * v

    def _Gamma_inv_of(self, r: float) -> float:
        try:
            return math.exp(self.kappa * r)
        except OverflowError:                   # as np.exp: inf beyond the float range
            return math.inf

    def gamma_prime(self, v):
        return np.full(np.shape(v), self.kappa)


@dataclass(frozen=True)
class PowerRate(Rate):
    """gamma(v) = kappa v^a with a != 1 (Examples 2 and 3).

    Gamma(s) = (1 - s^(1-a)) / (kappa (a - 1)) and
    Gamma^-1(r) = (1 - kappa (a - 1) r)^(1 / (1 - a)). For a > 1, Gamma_high is
    1 / (kappa (a - 1)); for a < 1, Gamma_low = 1 / (kappa (a - 1)) is finite and
    V reaches 0 in finite time.
    """

    kappa: float
    a: float

    def __post_init__(self) -> None:
        if not (self.kappa > 0 and self.a > 0 and self.a != 1):
            raise ValueError(f"PowerRate: need kappa > 0, a > 0, a != 1; got {self}")
        limit = 1.0 / (self.kappa * (self.a - 1.0))
        object.__setattr__(self, "Gamma_high", limit if self.a > 1 else math.inf)
        object.__setattr__(self, "Gamma_low", limit if self.a < 1 else -math.inf)

    def gamma(self, v):
        return self.kappa * np.power(np.asarray(v, dtype=float), self.a)

    def Gamma(self, s):
        s = np.asarray(s, dtype=float)
        return (1.0 - np.power(s, 1.0 - self.a)) / (self.kappa * (self.a - 1.0))

    def _Gamma_inv_inner(self, r):
        return np.power(1.0 - self.kappa * (self.a - 1.0) * r, 1.0 / (1.0 - self.a))

    def gamma_of(self, v: float) -> float:
        if not v >= 0.0:                        # as np.power: NaN below 0 (and for NaN)
            return math.nan
        try:
            return self.kappa * v ** self.a
        except OverflowError:
            return math.inf

    def _Gamma_inv_of(self, r: float) -> float:
        # 1 - kappa (a - 1) r > 0 for Gamma_low < r < Gamma_high: a real power
        try:
            return (1.0 - self.kappa * (self.a - 1.0) * r) ** (1.0 / (1.0 - self.a))
        except OverflowError:
            return math.inf

    def gamma_prime(self, v):
        v = np.asarray(v, dtype=float)
        return self.kappa * self.a * np.power(v, self.a - 1.0)


class NumericRate(Rate):
    """Any continuous gamma > 0 on (0, inf): Gamma by quadrature, Gamma^-1 by brentq.

    Parameters
    ----------
    gamma : callable
        The rate function, scalar in, scalar out.
    nondecreasing : bool
        Whether gamma is known to be non-decreasing (selects the branch of eq. (tau-final)).
    """

    def __init__(self, gamma: Callable[[float], float], nondecreasing: bool = False):
        self._gamma = gamma
        self._nondecreasing = nondecreasing
        self.Gamma_low = self._limit(0.0)
        self.Gamma_high = self._limit(math.inf)

    @property
    def is_nondecreasing(self) -> bool:
        return self._nondecreasing

    def gamma(self, v):
        return np.vectorize(self._gamma, otypes=[float])(v)

    def _integral(self, a: float, b: float) -> float:
        # int_a^b dv / gamma(v) with v = e^w: the integrand e^w / gamma(e^w) is smooth
        # for power-law-like gamma, also near v = 0 where 1/gamma may be singular
        from scipy.integrate import quad  # loaded by the rates without a closed form
        if a <= 0.0 or b <= 0.0:
            raise ValueError("Gamma is defined for s > 0")
        val, _ = quad(lambda w: math.exp(w) / self._gamma(math.exp(w)), math.log(a),
                      math.log(b), limit=200, epsabs=1e-14, epsrel=1e-13)
        return val

    def _limit(self, end: float) -> float:
        # Gamma at 0 or infinity: integrate in decades and stop when the tail is tiny;
        # a divergent integral gives -inf / +inf.
        total, sign = 0.0, (-1.0 if end == 0.0 else 1.0)
        lo = 1.0
        for _ in range(60):
            hi = lo / 10.0 if end == 0.0 else lo * 10.0
            piece = self._integral(lo, hi)
            total += piece
            if abs(piece) <= 1e-12 * max(1.0, abs(total)):
                return total
            lo = hi
        return sign * math.inf

    def Gamma(self, s):
        return np.vectorize(lambda x: self._integral(1.0, x), otypes=[float])(s)

    def _Gamma_inv_inner(self, r):
        def one(rv: float) -> float:
            lo, hi = 1.0, 1.0
            while self._integral(1.0, lo) > rv:
                lo /= 2.0
            while self._integral(1.0, hi) < rv:
                hi *= 2.0
            return brentq(lambda s: self._integral(1.0, s) - rv, lo, hi, xtol=1e-15,
                          rtol=1e-13)
        return np.vectorize(one, otypes=[float])(r)
