"""The traffic meter's books of the state stream, ROS-free: sessions, missing samples, the
decay certificate on every state, and a trajectory of bounded size.

States come in batches (stamp, physical state, arrival) in arrival order. A stamp that
jumps back by ``reset_jump`` or more starts a new session (a plant restart, a sim reset);
a stamp not after the session's last one is a duplicate (a lockstep resend) and counted
apart. Per session the book keeps counts, the sample indices missing from ``0 .. K``, and
the certificate of eq. (conv-rate1) checked on every state, piecewise when sigma changed
during the run, both from the session's first state and restarted at every state (the rate
on every interval, :class:`~lyapet_ros.core.certificate.RateCheck`). Of the trajectory it
keeps every ``m``-th sample, ``m`` doubling whenever more than ``budget`` points would be
kept: memory stays bounded however long the run.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from lyapet_ros.core.certificate import DecayBound, RateCheck, VRounding, decay_ratio
from lyapet_ros.core.designs import CLFDesign

__all__ = ["Session", "StreamBook"]

_MAX_GAPS = 100                   # missing ranges kept per session (the count is exact)


@dataclass
class Session:
    """One run of the plant as the state stream showed it."""

    index: int
    first_ns: int
    first_arrival_ns: int
    last_ns: int = -1
    last_k: int = -1
    states: int = 0
    duplicates: int = 0
    missing: int = 0                        # samples missing between the first and last
    gaps: list = field(default_factory=list)   # [first k, last k] of each missing range
    Gamma0: float = math.nan                # Gamma(V) of the first state
    t0: float = math.nan
    max_ratio: float = 0.0
    step: int = 1                           # keep every step-th sample
    kept: list = field(default_factory=list)   # (k, t, p, V, bound)
    last_point: tuple | None = None         # the last state, always in the trajectory
    first_k: int = -1
    last_arrival_ns: int = -1
    out_of_domain: int = 0                  # states at which V cannot be evaluated
    rate: RateCheck | None = None           # the rate on every interval, on every state


#: how many digested states are kept by stamp (:meth:`StreamBook.state_at`)
RECENT = 20000


class StreamBook:
    """Books of one state stream (see the module docstring).

    Parameters
    ----------
    design : CLFDesign
        Maps states to design coordinates, V and the rate.
    h : float
        The sample period (sample k is stamped k h).
    sigma : float
        The certificate's sigma at the start.
    v_zero : float
        V at or below it counts as 0.
    reset_jump : float
        A stamp this much before the last one starts a new session [s].
    budget : int
        Trajectory points kept per session at most.
    v_ult : float
        The robust rule's ultimate level (docs/robustness.md): V is judged against
        max(bound, v_ult), the practical certificate (0: the paper's).
    """

    def __init__(self, design: CLFDesign, h: float, sigma: float, v_zero: float,
                 reset_jump: float, budget: int = 20000, v_ult: float = 0.0):
        self.design, self.h, self.v_zero, self.budget = design, h, v_zero, budget
        self.v_ult = v_ult
        self._dV = VRounding(design)                     # the rounding of each V
        self._reset_ns = int(round(reset_jump * 1e9))
        self.sigmas: list[tuple[float, float]] = [(-math.inf, sigma)]   # (from t, sigma)
        self._bounds: dict[int, DecayBound] = {}         # by session, for these sigmas
        self.sessions: list[Session] = []
        #: the last RECENT digested states by stamp (a control whose reader matched late
        #: arrives after its state was digested, and still finds it)
        self.recent: OrderedDict[int, np.ndarray] = OrderedDict()

    def sigma_from(self, t: float, sigma: float) -> None:
        """sigma changes to ``sigma`` for the states after ``t``."""
        self.sigmas.append((t, sigma))
        self.sigmas.sort()
        self._bounds.clear()

    def _bound(self, s: Session) -> DecayBound:
        """The certificate of session ``s`` under the sigma changes known so far."""
        if s.index not in self._bounds:
            self._bounds[s.index] = DecayBound.piecewise(self.design.rate, s.t0, s.Gamma0,
                                                         self.sigmas)
        return self._bounds[s.index]

    def add(self, stamps: np.ndarray, P: np.ndarray, arrivals: np.ndarray) -> None:
        """A batch of valid states (stamp ns, state, arrival ns), in arrival order."""
        start = 0
        last = self.sessions[-1].last_ns if self.sessions else None   # within the batch too
        for i, stamp in enumerate(stamps.tolist()):            # (Python ints: fast to walk)
            if last is None or stamp <= last - self._reset_ns:
                if i > start:
                    self._add(stamps[start:i], P[start:i], arrivals[start:i])
                self.sessions.append(Session(len(self.sessions), stamp, int(arrivals[i])))
                start = i
                last = stamp
            last = max(last, stamp)
        if start < len(stamps):
            self._add(stamps[start:], P[start:], arrivals[start:])

    def _add(self, stamps, P, arrivals) -> None:
        s = self.sessions[-1]
        # duplicates: not after the last stamp before them (the session's, then the batch's)
        before = np.maximum.accumulate(np.concatenate(([s.last_ns], stamps[:-1])))
        fresh = stamps > before
        s.duplicates += int((~fresh).sum())
        stamps, P, arrivals = stamps[fresh], P[fresh], arrivals[fresh]
        if not len(stamps):
            return
        t = stamps * 1e-9
        # a state far out of the domain gives V = inf (or nan): counted out of domain
        # below, with no warning on the way
        with np.errstate(over="ignore", invalid="ignore"):
            V = np.asarray(self.design.V(self.design.to_design(P)), dtype=float)
        rate = self.design.rate
        if math.isnan(s.Gamma0):               # the certificate starts at the first state
            s.t0 = float(t[0])                  # at which it can be evaluated
            s.Gamma0 = (float(rate.Gamma(V[0])) if math.isfinite(V[0]) and V[0] > 0
                        else -math.inf if V[0] == 0 else math.nan)
        ok = np.isfinite(V)
        if not math.isnan(s.Gamma0) and s.Gamma0 < rate.Gamma_high:
            bound = self._bound(s).bound(t)
        else:                                   # V(x(t_0)) out of the rate's range
            bound, ok = np.zeros_like(t), np.zeros_like(ok)
        s.out_of_domain += int((~ok).sum())
        if not math.isnan(s.Gamma0) and s.Gamma0 < rate.Gamma_high:
            if s.rate is None:
                s.rate = RateCheck(self._bound(s), self.v_zero, self.v_ult)
            s.rate.rebase(self._bound(s))       # (sigma may have changed since)
            with np.errstate(over="ignore", invalid="ignore"):
                dV = np.where(ok, self._dV(P, V), 0.0)
            s.rate.add(t, np.where(ok, V, np.nan), dV)
        ratio = np.where(ok, decay_ratio(np.where(ok, V, 0.0), bound, self.v_zero,
                                         self.v_ult), np.inf)
        s.max_ratio = max(s.max_ratio, float(ratio.max()))
        k = np.rint(t / self.h).astype(np.int64)
        self._gaps(s, k)
        if s.states == 0:
            s.first_k = int(k[0])
        s.states += len(stamps)
        s.last_ns, s.last_k = int(stamps[-1]), int(k[-1])
        s.last_arrival_ns = int(arrivals[-1])
        self._keep(s, k, t, P, V, bound)
        s.last_point = (int(k[-1]), float(t[-1]), P[-1], float(V[-1]), float(bound[-1]))
        for stamp, p in zip(stamps.tolist(), P, strict=True):
            self.recent[stamp] = p
        while len(self.recent) > RECENT:
            self.recent.popitem(last=False)

    def state_at(self, stamp_ns: int) -> np.ndarray | None:
        """The digested state stamped ``stamp_ns``, if it is among the recent ones."""
        return self.recent.get(stamp_ns)

    @staticmethod
    def _gaps(s: Session, k: np.ndarray) -> None:
        prev = np.concatenate([[s.last_k if s.states else k[0] - 1], k[:-1]])
        jumps = np.flatnonzero(k - prev > 1)
        for j in jumps:
            a, b = int(prev[j]) + 1, int(k[j]) - 1
            s.missing += b - a + 1
            if len(s.gaps) < _MAX_GAPS:
                s.gaps.append([a, b])

    def _keep(self, s: Session, k, t, P, V, bound) -> None:
        sel = np.flatnonzero(k % s.step == 0)
        s.kept.extend(zip(k[sel].tolist(), t[sel].tolist(), P[sel], V[sel].tolist(),
                          bound[sel].tolist(), strict=True))
        while len(s.kept) > self.budget:         # keep every 2 m-th sample from now on
            s.step *= 2
            s.kept = [e for e in s.kept if e[0] % s.step == 0]

    def trajectory(self, session: Session | None) -> tuple[np.ndarray, ...]:
        """(t, p, V, bound) of the points kept of ``session``, the last state included."""
        if session is None or not session.kept:
            n = self.design.model.n_states
            return np.zeros(0), np.zeros((0, n)), np.zeros(0), np.zeros(0)
        kept = session.kept
        if session.last_point is not None and kept[-1][0] != session.last_point[0]:
            kept = [*kept, session.last_point]
        t = np.array([e[1] for e in kept])
        p = np.array([e[2] for e in kept])
        return t, p, np.array([e[3] for e in kept]), np.array([e[4] for e in kept])
