"""The plant simulator's logic without ROS: the sampled plant, the control gate and the
lockstep handshake. The ``plant_sim`` node only moves messages in and out of these.

* :class:`SampledPlant` integrates the plant under zero-order-hold controls and gives the
  state at the samples ``t_k = k h``; the offline sampled simulator uses the same class, so
  the states the node publishes are the same floats the offline reference computes.
  A control outside the actuator's limits acts saturated, clip(u, u_min, u_max)
  (:class:`~lyapet_plant_sim.core.actuator.ActuatorLimits`, eq. (sat) of
  docs/saturation.md), and is counted.
* :class:`ControlGate` decides what happens to a received control: applied, rejected (by
  kind) or held until the ROS graph names its writer. The graph look-up is injected.
* :class:`LockstepHandshake` says when a lockstep plant may publish the next sample.
* :class:`Pace` keeps a realtime plant on its wall-clock schedule and counts late samples.

The module is ROS-free.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.perturbation import Perturbation
from lyapet_plant_sim.core.playout import Applied, Playout
from lyapet_plant_sim.core.sampling import sample_time
from lyapet_plant_sim.core.straight_line import matvec

__all__ = ["SampledPlant", "Writers", "Verdict", "ControlGate", "LockstepHandshake", "Pace",
           "UNKNOWN_NODE"]

#: the node name the ROS graph lists for a writer whose node it has not discovered yet
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


class SampledPlant:
    """The plant's state at the samples ``t_k = k h`` under zero-order-hold controls.

    An affine plant is propagated sample to sample with one cached transition matrix
    ``expm(M h)`` of the augmented state ``z = [x; u; 1]``, applied as straight-line
    arithmetic on floats (:func:`~lyapet_plant_sim.core.straight_line.matvec`). A control
    that arrives between two samples (realtime) acts from its arrival time rounded to
    ``h / SUBSTEPS``; the two transitions it needs (to the arrival and on to the next
    sample), over j substeps each, are the products of ``expm(M 2^b h / SUBSTEPS)`` over
    the bits b of j (at most 10 matrix-vector products; the 11 matrices made once). Other
    plants follow the flow from the last control change (dense output, asked by integer
    sample offset).

    Parameters
    ----------
    prop : ZohPropagator
        The plant's propagator.
    x0 : array_like
        The state at ``t_0 = 0`` (physical coordinates).
    h : float
        The sample period.
    delay : float
        Timestamped actuation (lyapet's extension): a control acts from its stamp + this
        (:func:`~lyapet_plant_sim.core.playout.playout_delay`; 0 = when it arrives). The
        controls wait in ``playout``.
    limits : ActuatorLimits, optional
        The actuator's limits: a control outside them acts as sat(u), eq. (sat), and is
        booked in :attr:`saturated`; None: every control acts as it came.
    perturbation : Perturbation, optional
        What the real plant adds to the model ``prop`` propagates (lyapet's own,
        :mod:`~lyapet_plant_sim.core.perturbation`): the plant integrates the mismatched
        parameters and the disturbance w_k held over sample interval k; its noise is
        for the caller (:meth:`Perturbation.measure`). None: the plant is the model.

    Attributes
    ----------
    saturated : list of Applied
        The controls that acted saturated, as :attr:`playout` booked them.
    """

    #: a realtime control acts from a multiple of h / SUBSTEPS after the last sample
    SUBSTEPS = 1024

    def __init__(self, prop: ZohPropagator, x0: Sequence[float], h: float,
                 delay: float = 0.0, limits: ActuatorLimits | None = None,
                 perturbation: Perturbation | None = None):
        self.perturbation = perturbation or Perturbation()
        if self.perturbation.active:
            prop = self.perturbation.propagator(prop.model, prop.params, prop.options,
                                                exact=prop.is_affine)
        disturbance = self.perturbation.w_of(h)
        self.prop, self.h, self.limits = prop, h, limits
        self.playout = Playout(delay)
        self.saturated: list[Applied] = []
        self.n = prop.model.n_states
        self.k = -1                                   # last sample advanced to
        self.p = np.array(x0, dtype=float)            # state at sample k (x0 before)
        self._w_of = disturbance
        self.w = disturbance(0) if disturbance is not None else np.zeros(0)  # w_k
        self.m = prop.model.n_inputs - self.w.size
        self.u = np.zeros(self.m)                     # the control in force
        self._z = [*self.p.tolist(), *self.u.tolist(), *self.w.tolist(), 1.0]  # affine:
        #                                               [x; u; w; 1] ...
        self._j = 0                                   # ... at t_k + j h / SUBSTEPS
        self._step = (matvec(prop.transitions(np.array([h]))[0]) if prop.is_affine
                      else None)
        self._pow2: list = []                        # matvec of expm(M 2^b h / SUBSTEPS)
        self.flow = prop.flow(self.p, self._uw(), 0.0)
        self._k_flow: int | None = 0                  # sample the flow starts on (None:
        #                                               between samples, realtime)

    def _uw(self) -> np.ndarray:
        """The propagator's input: u, or [u; w_k] when disturbed."""
        return self.u if self._w_of is None else np.concatenate([self.u, self.w])

    def advance(self, k: int) -> np.ndarray:
        """Move to sample ``k`` (not before the current one) and return its state."""
        if k > 0:
            self.p = self._affine_to(k) if self._step is not None else self._flow_to(k)
        self.k = k
        return self.p

    def _transition(self, substeps: int, z: list) -> list:
        """z moved on by ``substeps`` (0 .. SUBSTEPS) substeps: one factor per set bit."""
        if not self._pow2:
            self._pow2 = _power_transitions(self.prop, self.h, self.SUBSTEPS)
        b = 0
        while substeps:
            if substeps & 1:
                z = self._pow2[b](z)
            substeps >>= 1
            b += 1
        return z

    def _affine_to(self, k: int) -> np.ndarray:
        z = self._z
        for j in range(max(self.k, 0), k):
            z = self._step(z) if self._j == 0 else self._transition(
                self.SUBSTEPS - self._j, z)
            self._j = 0
            if self._w_of is not None:            # w_(j+1) holds over the next interval
                self.w = self._w_of(j + 1)
                z[self.n + self.m:-1] = self.w.tolist()
        self._z = z
        return np.array(z[:self.n])

    def _flow_to(self, k: int) -> np.ndarray:
        # flows that start on a sample are asked by integer offset, exactly as the offline
        # simulator asks them; realtime flows may start between samples
        if self._w_of is not None:                 # a new flow on every sample interval
            x = self.p
            for j in range(max(self.k, 0), k):
                x = self._flow_at(j + 1)
                self.w = self._w_of(j + 1)
                self.flow = self.prop.flow(x, self._uw(), sample_time(j + 1, self.h))
                self._k_flow = j + 1
            return x
        return self._flow_at(k)

    def _flow_at(self, k: int) -> np.ndarray:
        if self._k_flow is not None:
            return self.flow.sample(k - self._k_flow, self.h)
        return self.flow.state_at(sample_time(k, self.h))

    def _actuate(self, u: np.ndarray) -> bool:
        """``u`` becomes the control in force, as the actuator applies it: sat(u), eq.
        (sat). Whether it saturated."""
        u = np.asarray(u, dtype=float)
        saturated = self.limits is not None and self.limits.saturates(u)
        self.u = self.limits.sat(u) if saturated else u
        return saturated

    def hold(self, u: np.ndarray) -> bool:
        """Lockstep: ``u`` acts from the current sample on (from ``t_0`` before the start),
        saturated to the limits; whether it was."""
        saturated = self._actuate(u)
        self._z[self.n:self.n + self.m] = self.u.tolist()
        if self._step is None:
            k0 = max(self.k, 0)
            self.flow = self.prop.flow(self.p, self._uw(), sample_time(k0, self.h))
            self._k_flow = k0
        return saturated

    def hold_from(self, u: np.ndarray, t0: float) -> bool:
        """Realtime: ``u`` acts from sim time ``t0`` (not before the last change, not after
        the next sample), saturated to the limits; whether it was."""
        saturated = self._actuate(u)
        if self._step is not None:
            t_k = sample_time(max(self.k, 0), self.h)
            j = min(max(round((t0 - t_k) / (self.h / self.SUBSTEPS)), self._j), self.SUBSTEPS)
            if j > self._j:
                self._z = self._transition(j - self._j, self._z)
                self._j = j
            self._z[self.n:self.n + self.m] = self.u.tolist()
            return saturated
        self.flow = self.prop.flow(self.flow.state_at(t0), self._uw(), t0)
        self._k_flow = None
        return saturated

    def play_at_sample(self) -> list[Applied]:
        """Apply the controls due by the current sample t_k (eq. (d-apply)), each from
        t_k (lockstep and offline: a control acts on whole sampling intervals)."""
        t = sample_time(max(self.k, 0), self.h)
        out = []
        for w in self.playout.due(t):
            saturated = self.hold(w.u)
            out.append(self._book(w, t, saturated))
        return out

    def play_until(self, t: float) -> list[Applied]:
        """Realtime: apply the controls due by sim time ``t`` (before the next sample),
        each from its own time (not before the last change)."""
        out = []
        if not self.playout.waiting:          # (most samples: nothing due)
            return out
        for w in self.playout.due(t):
            saturated = self.hold_from(w.u, w.due)
            out.append(self._book(w, self.t0, saturated))
        return out

    def _book(self, w, at: float, saturated: bool) -> Applied:
        a = self.playout.book(w, at)
        if saturated:
            self.saturated.append(a)
        return a

    @property
    def t0(self) -> float:
        """Sim time from which the control in force acts."""
        if self._step is None:
            return self.flow.t0
        return sample_time(max(self.k, 0), self.h) + self._j * (self.h / self.SUBSTEPS)


_POW2: dict[tuple[bytes, float], list] = {}   # the plants of one process share them
_POW2_KEPT = 16


def _power_transitions(prop: ZohPropagator, h: float, substeps: int) -> list:
    """matvec of expm(M 2^b h / substeps) for b = 0 .. bit length of ``substeps`` - 1,
    made once per generator M and period (a fleet's plants of one scenario share them)."""
    key = (prop.M.tobytes(), h)
    got = _POW2.get(key)
    if got is None:
        d = h / substeps
        got = [matvec(prop.transitions(np.array([(1 << b) * d]))[0])
               for b in range(substeps.bit_length())]
        if len(_POW2) >= _POW2_KEPT:
            _POW2.clear()
        _POW2[key] = got
    return got


class Writers(NamedTuple):
    """What the ROS graph and DDS say about the writers of the control topic."""

    nodes: tuple[tuple[str, str], ...]   # (namespace, node name) of each listed writer
    matched: int                         # writers the subscription has matched (DDS)


class Verdict(NamedTuple):
    """What to do with one control: ``apply``, ``reject`` (counted as ``kind``) or ``hold``."""

    action: str
    kind: str = ""
    detail: str = ""
    new_rogues: frozenset = frozenset()   # foreign writers seen for the first time


@dataclass
class ControlGate:
    """Judges received controls (content, writer, stamp) and counts them. A finite control
    outside the actuator's limits is not refused: the plant applies it saturated
    (:class:`SampledPlant`, eq. (sat)); a non-finite one is (``non_finite``).

    Parameters
    ----------
    input_names : sequence of str
        The model's inputs (for messages).
    controller : str
        The only node allowed to write controls ('' = any): a name relative to
        ``namespace`` (``trigger_monitor``) or a fully qualified one (``/ns/monitor``).
    writers : callable
        ``writers() -> Writers``: the graph look-up, called for each control.
    signed : bool
        Controls are authenticated (checked before the gate): another writer on the
        topic is reported (:attr:`Verdict.new_rogues`) but no longer stops the controller's
        controls, and an unnamed writer holds nothing.
    namespace : str
        The plant's namespace.
    """

    input_names: Sequence[str]
    controller: str
    writers: Callable[[], Writers]
    signed: bool = False
    namespace: str = "/"
    rejected: dict = field(default_factory=dict)
    applied: int = 0
    held: int = 0
    rogues: set = field(default_factory=set)
    # the last graph answer judged, and what it said (the look-up's answer is reused)
    _judged: tuple = field(default=(None, (frozenset(), False)), init=False, repr=False,
                           compare=False)

    def refuse(self, kind: str, detail: str) -> Verdict:
        """Count a rejection of ``kind``."""
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return Verdict("reject", kind, detail)

    def judge(self, u: np.ndarray, stamp_ns: int, next_sample_ns: int | None,
              retry: bool = False) -> Verdict:
        """The verdict on a decoded control ``u`` stamped ``stamp_ns``.

        ``next_sample_ns`` is the stamp of the plant's next sample (None before the
        start): a control stamped later belongs to an earlier run. ``retry`` marks a
        held control judged again (it is not counted as held twice).
        """
        if not all(map(math.isfinite, u.tolist())):
            return self.refuse("non_finite", f"u = {u.tolist()}")
        rogue, unknown = self._foreign()
        if self.signed:
            verdict = self._stamp_verdict(stamp_ns, next_sample_ns)
            if not rogue <= self.rogues:
                new = frozenset(rogue - self.rogues)
                self.rogues |= rogue
                verdict = verdict._replace(new_rogues=new)
            return verdict
        if unknown and not rogue:
            # held, not dropped: judged again once the graph names every writer
            self.held += 0 if retry else 1
            return Verdict("hold", "unidentified_writer",
                           "a writer on the control topic is not named in the graph yet")
        if rogue:
            # rclpy on Jazzy gives no publisher GID per message, so a message cannot be
            # attributed: while another writer is on the topic no control is trusted
            new = frozenset(rogue - self.rogues)
            self.rogues |= rogue
            v = self.refuse("foreign_publisher", f"publishers {sorted(rogue)}")
            return v._replace(new_rogues=new)
        return self._stamp_verdict(stamp_ns, next_sample_ns)

    def _stamp_verdict(self, stamp_ns: int, next_sample_ns: int | None) -> Verdict:
        if next_sample_ns is not None and stamp_ns > next_sample_ns:
            return self.refuse("future_stamp", f"stamp {stamp_ns * 1e-9:.3f} s after the "
                               f"next sample {next_sample_ns * 1e-9:.3f} s")
        self.applied += 1
        return Verdict("apply")

    @property
    def controller_name(self) -> str:
        """The controller's fully qualified node name."""
        if self.controller.startswith("/"):
            return self.controller
        return f"{self.namespace.rstrip('/')}/{self.controller}"

    def _foreign(self) -> tuple[frozenset[str], bool]:
        """Writers other than the controller, and whether some writer is unidentified:
        discovery knows an endpoint before its node's name, and DDS may have matched a
        writer that the graph does not list yet."""
        if not self.controller:
            return frozenset(), False
        w = self.writers()
        if w is self._judged[0]:                  # the same answer as for the last one
            return self._judged[1]
        unknown = any(n == UNKNOWN_NODE for _, n in w.nodes) or w.matched > len(w.nodes)
        full = {f"{ns.rstrip('/')}/{n}" for ns, n in w.nodes if n != UNKNOWN_NODE}
        out = frozenset(full - {self.controller_name}), unknown
        self._judged = (w, out)
        return out


@dataclass
class LockstepHandshake:
    """When a lockstep plant may publish sample ``k + 1``: the monitor has acknowledged
    sample ``k`` and any control it fired from sample ``k`` has been applied."""

    acked_ns: int = -1       # last sample acknowledged
    needed_ns: int = -1      # stamp of the last control the monitor published
    applied_ns: int = -1     # stamp of the last control applied while running

    def acknowledge(self, sample_ns: int, last_control_ns: int) -> None:
        """The monitor processed ``sample_ns``; its last control is stamped
        ``last_control_ns`` (negative: none yet)."""
        self.acked_ns, self.needed_ns = sample_ns, last_control_ns

    def applied(self, stamp_ns: int, current_ns: int) -> None:
        """A control stamped ``stamp_ns`` was applied at sample ``current_ns`` (a control
        of an earlier run, stamped later, does not count)."""
        if stamp_ns <= current_ns:
            self.applied_ns = max(self.applied_ns, stamp_ns)

    def may_advance(self, current_ns: int) -> bool:
        """Whether the plant at sample ``current_ns`` may publish the next one."""
        if self.acked_ns != current_ns:
            return False                  # the monitor has not processed this sample yet
        return not (self.applied_ns < self.needed_ns <= current_ns)   # a control is on
        #                                                                its way


@dataclass
class Pace:
    """The wall-clock schedule of a realtime plant: sample ``k`` is due ``k`` periods after
    the start. Samples are published on time, or late and counted, never skipped.

    Times are integer steady-clock nanoseconds, passed in by the caller.
    """

    period_s: float                  # wall seconds per sample, h / real_time_factor
    start_ns: int | None = None
    late: int = 0                    # samples published more than one period after due
    ticks_missed: int = 0            # timer ticks that did not come (caught up later)
    max_lateness_ns: int = 0
    last_ns: int | None = None       # when the last sample went out
    warned: bool = False             # the run fell behind (said once)
    checked_k: int = 0               # the sample the pace was last checked at
    period_ns: int = field(init=False)   # the period in nanoseconds

    def __post_init__(self) -> None:
        self.period_ns = int(round(self.period_s * 1e9))

    def start(self, now_ns: int) -> None:
        """Sample 0 goes out now."""
        self.start_ns = self.last_ns = now_ns

    def since_start(self, now_ns: int) -> float:
        """Wall seconds since sample 0 (0 before the start)."""
        return 0.0 if self.start_ns is None else (now_ns - self.start_ns) * 1e-9

    def due(self, now_ns: int, k: int) -> int:
        """How many samples after ``k`` are due by ``now_ns`` (at least one per tick)."""
        behind = (now_ns - self.start_ns) // self.period_ns - k
        return max(int(behind), 1)

    def published(self, k: int, now_ns: int) -> None:
        """Sample ``k`` went out at ``now_ns``: count it late if it is."""
        lateness = now_ns - (self.start_ns + k * self.period_ns)
        self.max_lateness_ns = max(self.max_lateness_ns, lateness)
        self.late += lateness > self.period_ns
        self.last_ns = now_ns

    def fell_behind(self, k: int, sim_t: float, factor: float, final: bool = False
                    ) -> float | None:
        """The achieved real-time factor when the run at sample ``k`` (sim time ``sim_t``)
        first falls more than 5 % behind ``factor`` (checked every 100 samples and at the
        end), else None."""
        if self.warned or (k - self.checked_k < 100 and not final):
            return None
        self.checked_k = k
        achieved = self.stats(sim_t)["achieved_real_time_factor"]
        if achieved is not None and achieved < 0.95 * factor:
            self.warned = True
            return achieved
        return None

    def stats(self, sim_t: float) -> dict:
        """Late and missed counts, and the real-time factor achieved up to sim time ``sim_t``
        (the last sample published)."""
        wall = 0.0 if self.start_ns is None else (self.last_ns - self.start_ns) * 1e-9
        return {"late_samples": self.late, "ticks_missed": self.ticks_missed,
                "max_lateness_s": self.max_lateness_ns * 1e-9,
                "achieved_real_time_factor": sim_t / wall if wall > 0 else None}
