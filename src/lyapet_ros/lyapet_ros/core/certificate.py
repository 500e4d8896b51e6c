"""The decay certificate of eq. (conv-rate1), in one place.

    V(x(t)) <= Gamma^-1( Gamma(V(x(t_0))) - int_{t_0}^t sigma(s) ds )

with sigma piecewise constant: the paper's bound for one sigma, and, when sigma is changed
while a run goes on (a ROS parameter of the monitor), the same bound on each piece,
starting from the value the previous piece had reached (lyapet's own extension: on each
piece the event rule keeps W <= -sigma_i gamma(V), so dV/dt <= -sigma_i gamma(V) and
d Gamma(V)/dt <= -sigma_i there; the argument in full: docs/piecewise_sigma.md).
:class:`DecayBound` is used by the offline recorder, the trigger monitor (per sample), the
traffic meter's books and the report; the ratio V / bound is :func:`decay_ratio` (down to
the numerical floor v_floor(v_zero)).

The module is ROS-free.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.rate import Rate, v_floor

__all__ = ["DecayBound", "decay_bound", "decay_ratio", "certificate"]


@dataclass(frozen=True)
class DecayBound:
    """Gamma^-1(Gamma(V(x(t_0))) - int_{t_0}^t sigma), sigma piecewise constant, eq.
    (conv-rate1) on each piece.

    Attributes
    ----------
    rate : Rate
        The CLF's rate (gamma, Gamma and its inverse).
    t0 : float
        Start of the certificate t_0.
    Gamma0 : float
        Gamma(V(x(t_0))); -inf when V(x(t_0)) = 0 (the bound is 0 throughout).
    starts : tuple of float
        Where each piece of sigma starts (ascending; the first is t_0).
    sigmas : tuple of float
        sigma on each piece, 0 < sigma < 1.
    Gammas : tuple of float
        Gamma of the bound at the start of each piece.
    """

    rate: Rate
    t0: float
    Gamma0: float
    starts: tuple[float, ...]
    sigmas: tuple[float, ...]
    Gammas: tuple[float, ...]

    @classmethod
    def start(cls, rate: Rate, t0: float, V0: float, sigma: float) -> DecayBound:
        """The certificate from V(x(t_0)) = ``V0`` with one ``sigma``."""
        Gamma0 = float(rate.Gamma(V0)) if V0 > 0.0 else -math.inf
        return cls(rate, float(t0), Gamma0, (float(t0),), (float(sigma),), (Gamma0,))

    @classmethod
    def piecewise(cls, rate: Rate, t0: float, Gamma0: float,
                  schedule: list[tuple[float, float]]) -> DecayBound:
        """The certificate from Gamma(V(x(t_0))) = ``Gamma0`` under a sigma ``schedule``
        of ``(from t, sigma)`` pairs, ascending, the first from -inf (or t_0)."""
        first = [s for tc, s in schedule if tc <= t0]
        bound = cls(rate, float(t0), Gamma0, (float(t0),), (float(first[-1]),), (Gamma0,))
        for tc, s in schedule:
            if tc > t0:
                bound = bound.with_sigma(tc, s)
        return bound

    @property
    def V0(self) -> float:
        """V(x(t_0))."""
        return float(self.rate.Gamma_inv(self.Gamma0)) if self.Gamma0 > -math.inf else 0.0

    @property
    def sigma(self) -> float:
        """sigma on the last piece."""
        return self.sigmas[-1]

    def with_sigma(self, t: float, sigma: float) -> DecayBound:
        """The bound with ``sigma`` from ``t`` on (``t`` at or after the last piece's
        start; a change before t_0 changes the first piece)."""
        t = max(float(t), self.t0)
        if t < self.starts[-1]:
            raise ValueError(f"a sigma change at t = {t} before the last one "
                             f"({self.starts[-1]})")
        if t == self.starts[-1]:
            return DecayBound(self.rate, self.t0, self.Gamma0, self.starts,
                              (*self.sigmas[:-1], float(sigma)), self.Gammas)
        G = self.Gammas[-1] - self.sigmas[-1] * (t - self.starts[-1])
        return DecayBound(self.rate, self.t0, self.Gamma0, (*self.starts, t),
                          (*self.sigmas, float(sigma)), (*self.Gammas, G))

    def Gamma_at(self, t) -> np.ndarray:
        """Gamma of the bound at ``t`` (t >= t_0; earlier times get Gamma(V(x(t_0))))."""
        t = np.maximum(np.asarray(t, dtype=float), self.t0)
        i = np.searchsorted(np.asarray(self.starts), t, side="right") - 1
        return (np.asarray(self.Gammas)[i]
                - np.asarray(self.sigmas)[i] * (t - np.asarray(self.starts)[i]))

    def bound(self, t) -> np.ndarray:
        """The bound on V(x(t)) (0 throughout when V(x(t_0)) = 0)."""
        t = np.asarray(t, dtype=float)
        if self.Gamma0 == -math.inf:
            return np.zeros_like(t)
        return np.asarray(self.rate.Gamma_inv(self.Gamma_at(t)), dtype=float)

    def ratio_at(self, t: float, V: float, v_zero: float) -> float:
        """V / max(bound(t), v_floor(v_zero)) for one sample (the monitor's per-sample
        check, without arrays): 0 when V <= v_zero; inf when V > 0 after the bound has
        reached 0 and there is no floor."""
        if V <= v_zero:
            return 0.0
        floor = v_floor(v_zero)
        if self.Gamma0 == -math.inf:
            return V / floor if floor > 0 else math.inf
        i = bisect.bisect_right(self.starts, t) - 1 if t > self.t0 else 0
        G = self.Gammas[i] - self.sigmas[i] * (max(t, self.t0) - self.starts[i])
        b = max(float(self.rate.Gamma_inv(G)), floor)
        return V / b if b > 0 else math.inf


def decay_bound(rate: Rate, V0: float, sigma: float, t):
    """Gamma^-1(Gamma(V(x(0))) - sigma t) for t >= 0, eq. (conv-rate1) with one sigma.

    Parameters
    ----------
    rate : Rate
        The CLF's rate function.
    V0 : float
        V(x(t_0)) at the start of the certificate.
    sigma : float
        Fraction of the continuous-time rate kept, 0 < sigma < 1.
    t : float or ndarray
        Time(s) since the start, t >= 0.
    """
    return DecayBound.start(rate, 0.0, V0, sigma).bound(t)


def decay_ratio(V: np.ndarray, bound: np.ndarray, v_zero: float) -> np.ndarray:
    """V / max(bound, v_floor(v_zero)), eq. (conv-rate1) down to the numerical floor;
    where that is 0 (``v_zero`` = 0 and the bound reached 0): 0 for V = 0, else inf."""
    V = np.asarray(V, dtype=float)
    den = np.maximum(np.asarray(bound, dtype=float), v_floor(v_zero))
    out = np.where(V <= v_zero, 0.0, np.inf)
    pos = den > 0
    out[pos] = V[pos] / den[pos]
    return out


def certificate(design: CLFDesign, sigma: float, t: np.ndarray,
                p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V(x(t)) and its bound Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), eq. (conv-rate1).

    ``t`` ascending with ``t[0]`` = t_0; ``p`` the physical states, shape ``(N, n)``.
    Both results have shape ``(N,)`` (empty for an empty trajectory).
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float).reshape(len(t), design.model.n_states)
    if not len(t):
        return np.zeros(0), np.zeros(0)
    V = np.asarray(design.V(design.to_design(p)), dtype=float)
    return V, DecayBound.start(design.rate, float(t[0]), float(V[0]), sigma).bound(t)
