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

The paper's promise is a *rate*, not only the bound from t_0: since the rule keeps
W(x, u_n) <= -sigma gamma(V(x)) at all times, the bound holds restarted from any time s,

    V(x(t)) <= Gamma^-1( Gamma(V(x(s))) - int_s^t sigma )   for all s <= t,

which (Gamma increasing) is one condition: G(t) = Gamma(V(x(t))) + int_{t_0}^t sigma is
non-increasing. :class:`RateCheck` checks it on every interval in one pass, with a running
minimum of G: the worst s for a t is where G was least so far, and the ratio there is
V(x(t)) / Gamma^-1(min_{s <= t} G(s) - int_{t_0}^t sigma), judged against the numerical
floor v_floor(v_zero) as the bound from t_0 is (lyapet's reading of eq. (conv-rate1);
docs/rate.md).

The module is ROS-free.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.rate import Rate, v_floor

__all__ = ["DecayBound", "decay_bound", "decay_ratio", "certificate", "RateCheck",
           "RateVerdict", "rate_check", "VRounding"]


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

    def spent(self, t) -> np.ndarray:
        """int_{t_0}^t sigma (0 before t_0): how far Gamma of the bound has fallen."""
        t = np.maximum(np.asarray(t, dtype=float), self.t0)
        starts, sigmas = np.asarray(self.starts), np.asarray(self.sigmas)
        ends = np.append(starts[1:], np.inf)
        lengths = np.clip(t[..., None] - starts, 0.0, ends - starts)
        return lengths @ sigmas

    def spent_at(self, t: float) -> float:
        """:meth:`spent` for one float ``t`` (the monitor's per-sample path, no arrays)."""
        t = max(float(t), self.t0)
        out, starts, sigmas = 0.0, self.starts, self.sigmas
        for i, a in enumerate(starts):
            if t <= a:
                break
            b = starts[i + 1] if i + 1 < len(starts) else math.inf
            out += sigmas[i] * (min(t, b) - a)
        return out

    def bound(self, t) -> np.ndarray:
        """The bound on V(x(t)) (0 throughout when V(x(t_0)) = 0)."""
        t = np.asarray(t, dtype=float)
        if self.Gamma0 == -math.inf:
            return np.zeros_like(t)
        return np.asarray(self.rate.Gamma_inv(self.Gamma_at(t)), dtype=float)

    def ratio_at(self, t: float, V: float, v_zero: float, v_ult: float = 0.0) -> float:
        """V / max(bound(t), v_floor(v_zero, v_ult)) for one sample (the monitor's
        per-sample check, without arrays): 0 when V <= v_zero; inf when V > 0 after the
        bound has reached 0 and there is no floor."""
        if V <= v_zero:
            return 0.0
        floor = v_floor(v_zero, v_ult)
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


def decay_ratio(V: np.ndarray, bound: np.ndarray, v_zero: float, v_ult: float = 0.0
                ) -> np.ndarray:
    """V / max(bound, v_floor(v_zero, v_ult)), eq. (conv-rate1) down to the numerical floor
    (or the robust rule's ultimate level ``v_ult``, eq. (rob-ult)); where that is 0
    (``v_zero`` = 0 and the bound reached 0): 0 for V = 0, else inf."""
    V = np.asarray(V, dtype=float)
    den = np.maximum(np.asarray(bound, dtype=float), v_floor(v_zero, v_ult))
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


class RateVerdict(NamedTuple):
    """The rate on every interval of a run (:class:`RateCheck`): the worst ratio
    V(x(t)) / Gamma^-1(Gamma(V(x(s))) - int_s^t sigma) over all checked s <= t, the t and
    the s where it was reached, and on how many states it was checked."""

    max_ratio: float
    t: float | None
    s: float | None
    n_checked: int

    @property
    def ok(self) -> bool:
        """Whether the rate held on every interval (to :data:`RATE_TOL`)."""
        return self.max_ratio <= 1.0 + RATE_TOL


#: V may exceed the restarted bound by this fraction (float noise) and still count as held
RATE_TOL = 1e-9


@dataclass
class RateCheck:
    """The rate on every interval, checked in one pass over states in time order (see the
    module docstring): G(t) = Gamma(V(x(t))) + int_{t_0}^t sigma must not increase.

    Feed it states with :meth:`add` (arrays of times and V, ascending, in as many batches
    as they come); :attr:`verdict` is the worst ratio so far and where.

    Parameters
    ----------
    bound : DecayBound
        The certificate from t_0: its rate (Gamma and its inverse) and its sigma schedule.
    v_zero : float
        V at or below it counts as 0; V is judged against max(bound, v_floor(v_zero)).
    v_ult : float
        The robust rule's ultimate level (docs/robustness.md): V is judged against
        max(bound, v_ult), the practical certificate (0: the paper's).
    """

    bound: DecayBound
    v_zero: float
    v_ult: float = 0.0
    min_G: float = math.inf           # the least G so far ...
    min_t: float | None = None        # ... and where
    worst: float = 0.0
    worst_t: float | None = None
    worst_s: float | None = None
    n: int = 0

    def add(self, t, V, dV=None) -> np.ndarray:
        """Check the states ``(t, V)`` (ascending times, after any checked before);
        returns their ratios: 1 where G reached a new least value (s = t is the worst
        start), V / Gamma^-1(min G - int sigma) elsewhere (judged against the floor), 0
        where V <= v_zero, inf where V is not finite.

        ``dV`` (optional, >= 0, the shape of ``V``) bounds the rounding error of each V
        (:class:`VRounding`): a start s then counts with V(s) + dV(s) and a later t with
        V(t) - dV(t), so that no violation is read from the last bits of V alone.
        """
        t, V = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (t, V))
        if not t.size:
            return np.zeros(0)
        dV = np.zeros_like(V) if dV is None else np.atleast_1d(np.asarray(dV, dtype=float))
        rate, S = self.bound.rate, self.bound.spent(t)
        fin = np.isfinite(V)
        V_hi, V_lo = V + dV, np.maximum(V - dV, 0.0)
        G = _G(rate, V_hi, fin) + S                      # nan: no start
        before = np.minimum.accumulate(np.concatenate(([self.min_G], G)))
        M, prev = before[1:], before[:-1]
        new = G < prev                                   # a new least G: the best start
        at = np.maximum.accumulate(np.where(new, np.arange(1, len(t) + 1), 0))
        s_of = np.concatenate(([t[0] if self.min_t is None else self.min_t], t))[at]
        ratio = np.where(fin, np.where(V <= self.v_zero, 0.0, 1.0), math.inf)
        late = np.flatnonzero(fin & ~new & (V > self.v_zero))   # after a lower G: judged
        if late.size:
            restarted = _Gamma_inv(rate, M[late] - S[late])
            ratio[late] = decay_ratio(V_lo[late], restarted, self.v_zero, self.v_ult)
        i = int(np.argmax(ratio))
        if ratio[i] > self.worst:
            self.worst, self.worst_t = float(ratio[i]), float(t[i])
            self.worst_s = float(s_of[i])
        self.min_G, self.min_t, self.n = float(M[-1]), float(s_of[-1]), self.n + len(t)
        return ratio

    def add_one(self, t: float, V: float, dV: float = 0.0) -> float:
        """:meth:`add` for one state, with floats only (the monitor's per-sample path): its
        ratio."""
        t, V = float(t), float(V)
        if self.min_t is None:
            self.min_t = t
        if not math.isfinite(V):
            ratio = math.inf
        else:
            rate, S = self.bound.rate, self.bound.spent_at(t)
            V_hi = V + dV
            G = float(rate.Gamma(V_hi)) + S if V_hi > 0.0 else -math.inf
            if G < self.min_G:                       # a new least G: the best start
                self.min_G, self.min_t = G, t
                ratio = 0.0 if V <= self.v_zero else 1.0
            elif V <= self.v_zero:
                ratio = 0.0
            else:
                r = self.min_G - S
                restarted = (math.inf if r >= rate.Gamma_high else
                             float(rate.Gamma_inv(float(r))))
                den = max(restarted, v_floor(self.v_zero, self.v_ult))
                ratio = max(V - dV, 0.0) / den if den > 0 else math.inf
        if ratio > self.worst:
            self.worst, self.worst_t, self.worst_s = ratio, t, self.min_t
        self.n += 1
        return ratio

    def rebase(self, bound: DecayBound) -> None:
        """The sigma schedule changed (a new piece from some t on): go on under ``bound``,
        whose pieces before that are the ones checked so far."""
        self.bound = bound

    @property
    def verdict(self) -> RateVerdict:
        """The worst ratio so far, where (t) and from where (s)."""
        return RateVerdict(self.worst, self.worst_t, self.worst_s, self.n)


def _G(rate: Rate, V: np.ndarray, fin: np.ndarray) -> np.ndarray:
    """Gamma(V) where V > 0 is finite, -inf where V <= 0, +inf where V is nan or inf."""
    pos = (V > 0.0) & fin
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inner = np.asarray(rate.Gamma(np.where(pos, V, 1.0)), dtype=float)
    return np.where(pos, inner, np.where(fin & (V <= 0.0), -math.inf, math.inf))


class VRounding:
    """A bound on the rounding error of V(x) computed from a physical state p (lyapet's
    own; docs/rate.md). Near the equilibrium V is a difference of large numbers (a speed of
    20 m/s against its set point), and this is how far its last bits can move a ratio.

    With affine coordinates x = T p + c, each x_i is off by at most
    eps (n + 1) (|T| |p| + |c|)_i; to first order V is then off by |V'(x)| . dx, plus
    4 eps |V| for V's own evaluation. For a quadratic V = x' P x, |V'(x)| = 2 |P x| <=
    2 sqrt(lambda_max(P) V), which gives a closed form in |p| and V alone (the per-sample
    path: a few float operations):

        dV <= 2 eps (n + 1) sqrt(lambda_max(P) V) (|T|_F |p| + |c|) + 4 eps V.

    Other designs use V'(x) itself (none when V' raises or is not finite there: then only
    V's own evaluation is allowed for).

    Parameters
    ----------
    design : CLFDesign
        The design whose V is evaluated.
    """

    def __init__(self, design: CLFDesign):
        self.design = design
        eps, n = np.finfo(float).eps, design.model.n_states
        self._k = eps * (n + 1)
        self._eps4 = 4.0 * eps
        P, cmap = design.quadratic_form(), design.coordinate_map()
        self._closed = None
        if P is not None and cmap is not None:
            T, c = cmap
            self._closed = (2.0 * math.sqrt(max(float(np.max(np.linalg.eigvalsh(P))), 0.0)),
                            float(np.linalg.norm(T)), float(np.linalg.norm(c)))

    def at(self, p, V: float) -> float:
        """dV for one state ``p`` (a sequence of floats) whose V is ``V``."""
        if self._closed is None or not V >= 0.0:
            return float(self(np.asarray(p, dtype=float)[None], np.array([V]))[0])
        a, nT, nc = self._closed
        return (self._k * a * math.sqrt(V) * (nT * math.sqrt(math.fsum(q * q for q in p))
                                              + nc) + self._eps4 * V)

    def __call__(self, P: np.ndarray, V: np.ndarray) -> np.ndarray:
        """dV for the states ``P`` (shape ``(N, n)``) whose V are ``V`` (shape ``(N,)``)."""
        P, V = np.asarray(P, dtype=float), np.asarray(V, dtype=float)
        with np.errstate(over="ignore", invalid="ignore"):
            if self._closed is not None:
                a, nT, nc = self._closed
                return (self._k * a * np.sqrt(np.abs(V))
                        * (nT * np.linalg.norm(P, axis=-1) + nc) + self._eps4 * np.abs(V))
            d = self.design
            x, cmap = d.to_design(P), d.coordinate_map()
            if cmap is None:               # x from p by a map unknown here: as large as both
                dx = self._k * (np.abs(x) + np.abs(P).max(axis=-1, keepdims=True))
            else:
                T, c = cmap
                dx = self._k * (np.abs(P) @ np.abs(T).T + np.abs(c))
            try:                           # user code: a rounding allowance never stops a run
                grad = np.asarray(d.grad_V(x), dtype=float)
            except Exception:              # noqa: BLE001 (no allowance for V' then)
                grad = np.zeros_like(dx)
            spread = np.where(np.isfinite(grad), np.abs(grad), 0.0) * dx
            return spread.sum(axis=-1) + self._eps4 * np.abs(V)


def _Gamma_inv(rate: Rate, r: np.ndarray) -> np.ndarray:
    """Gamma^-1 of ``r`` (0 at -inf), inf where r reaches Gamma_high (no finite bound)."""
    out = np.full(r.shape, math.inf)
    inside = r < rate.Gamma_high
    out[inside] = np.asarray(rate.Gamma_inv(r[inside]), dtype=float)
    return out


def rate_check(bound: DecayBound, t: np.ndarray, V: np.ndarray,
               v_zero: float, dV: np.ndarray | None = None, v_ult: float = 0.0
               ) -> RateVerdict:
    """The rate on every interval of a trajectory ``(t, V)`` (ascending times) whose
    certificate from t_0 is ``bound``: :class:`RateCheck` in one batch (``dV``: the
    rounding of V, :class:`VRounding`; ``v_ult``: the practical certificate's level)."""
    check = RateCheck(bound, v_zero, v_ult)
    check.add(t, V, dV)
    return check.verdict
