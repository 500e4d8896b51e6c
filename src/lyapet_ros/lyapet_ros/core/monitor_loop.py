"""The trigger monitor's decisions for one stream of samples (ROS-free).

:class:`MonitorLoop` takes authentic samples ``(t, x)`` in arrival order and keeps what
the monitor remembers between them: the loop state of :func:`~lyapet_ros.core.trigger.step`
(the held control, the certificate), the last stamp, and the counters the monitor
reports. A sample stamped at or before the last one is ``stale`` (reordered, duplicate),
unless it is ``reset_jump`` or more before it: then the sim was reset and the loop starts
afresh from that sample. A change of sigma at run time re-bases the certificate
(:func:`~lyapet_ros.core.trigger.rebase`). Besides the paper's certificate from t_0 the
loop checks the rate on every interval (:class:`~lyapet_ros.core.certificate.RateCheck`,
docs/rate.md) on the measured samples. The node publishes what the outcome says.
"""
from __future__ import annotations

from typing import NamedTuple

from lyapet_ros.core.certificate import RATE_TOL, RateCheck, VRounding
from lyapet_ros.core.delay import DelayPlan
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.core.trigger import Decision, LoopState, Rule, check_state, rebase, step

__all__ = ["MonitorLoop", "Outcome", "Stale"]


class Stale(ValueError):
    """A sample not after the last one (and not a reset): never used. ``repeat``: it has
    the last one's stamp (a plant that sent it again: counted, not an incident)."""

    kind = "stale"

    def __init__(self, message: str, repeat: bool = False):
        super().__init__(message)
        self.repeat = repeat


class Outcome(NamedTuple):
    """What one sample did: the decision of the rule, the time of the previous event, a
    certificate violation that starts here (its ratio, else None) and a violation of the
    rate on every interval that starts here (its ratio, else None)."""

    decision: Decision
    prev_t: float
    violation: float | None = None
    rate_violation: float | None = None


class MonitorLoop:
    """The monitor's state between samples and its counters.

    Parameters
    ----------
    design : CLFDesign
        The CLF design (to check a state before a reset).
    config : MonitorConfig
        ``reset_jump`` and ``certificate_tol``.
    rule : Rule
        The triggering rule.
    plan : DelayPlan, optional
        lyapet's delay-aware rule (``docs/delay.md``); None: the paper's.
    sample_period : float, optional
        h: a sample taken more than h after the last one counts the samples in between as
        missed (a best-effort state stream loses some; 0: not counted).
    """

    def __init__(self, design: CLFDesign, config: MonitorConfig, rule: Rule,
                 plan: DelayPlan | None = None, sample_period: float = 0.0):
        self.design, self.config, self.rule, self.plan = design, config, rule, plan
        self.h = sample_period
        self._gap_ns = 1.5 * sample_period * 1e9    # a gap of more than this misses samples
        self.missed = self.longest_gap = 0     # samples never taken; the longest run
        #: (from, to) after a missed sample: no sample-aware or delay-aware window covered it
        self.uncovered: list[tuple[float, float]] = []
        self.loop = LoopState()
        self.last_ns: int | None = None
        self.last_control_ns: int | None = None
        self.published = self.samples = self.resets = self.dwell_violations = 0
        self.rejected: dict[str, int] = {}
        self.certificate_violations: list[tuple[float, float]] = []   # (t, V / bound)
        self.sigma_changes: list[tuple[float, float]] = []            # (from t, sigma)
        self.rate_violations: list[tuple[float, float, float]] = []   # (t, s, ratio)
        self.rate: RateCheck | None = None      # the rate on every interval, this session
        self._dV = VRounding(design)
        self._in_violation = self._in_rate_violation = False

    def refuse(self, kind: str) -> None:
        """Count a sample refused (content, authentication, stale, out of domain)."""
        self.rejected[kind] = self.rejected.get(kind, 0) + 1

    def admit(self, t_ns: int, p) -> float | None:
        """Whether a sample of sim time ``t_ns`` (ns) and state ``p`` may be taken: returns
        the last stamp's time [s] when it resets the loop (a sim reset), else None.

        Raises
        ------
        Stale
            Not after the last stamp and not a reset.
        OutOfDomain
            A reset from a state out of the design's domain.
        """
        if self.last_ns is None or t_ns > self.last_ns:
            return None
        if self.last_ns - t_ns < self.config.reset_jump * 1e9:
            raise Stale(f"stamp {t_ns} ns is not after {self.last_ns} ns (reordered or "
                        "duplicate)", repeat=t_ns == self.last_ns)
        check_state(self.design, p)               # no reset from a state out of domain
        last = self.last_ns * 1e-9
        self._reset()
        return last

    def take(self, t_ns: int, p) -> Outcome:
        """One admitted sample through the rule, eq. (alg1) and its kin.

        Raises
        ------
        OutOfDomain
            V, gamma(V), W or the control are not finite: everything stays as it was (no
            control, the stamp not taken as the last).
        """
        prev_t = self.loop.t_n
        self.loop, dec = step(self.rule, self.loop, t_ns * 1e-9, p, self.plan)
        if self.h > 0 and self.last_ns is not None and t_ns - self.last_ns > self._gap_ns:
            gap = round((t_ns - self.last_ns) * 1e-9 / self.h) - 1
            if gap > 0:
                self.missed += gap
                self.longest_gap = max(self.longest_gap, gap)
                if self.plan is not None:   # the last window ended one sample after it
                    self.uncovered.append((self.last_ns * 1e-9 + self.h, t_ns * 1e-9))
        self.last_ns = t_ns
        self.samples += 1
        self.dwell_violations += dec.deferred
        bad = dec.ratio > 1.0 + self.config.certificate_tol
        violation = dec.ratio if bad and not self._in_violation else None
        if violation is not None:
            self.certificate_violations.append((t_ns * 1e-9, dec.ratio))
        self._in_violation = bad
        if dec.fire:
            self.last_control_ns = t_ns
            self.published += 1
        return Outcome(dec, prev_t, violation, self._check_rate(t_ns * 1e-9, p, dec))

    def _check_rate(self, t: float, p, dec: Decision) -> float | None:
        """The rate on every interval at the measured sample: the ratio of a violation that
        starts here, else None."""
        if self.rate is None:
            c = None if self.plan is None else self.plan.robust    # the practical rate
            self.rate = RateCheck(self.loop.bound, self.rule.v_zero, 0.0 if c is None
                                  else c.V_ult)
        elif self.rate.bound is not self.loop.bound:      # sigma changed: a new piece
            self.rate.rebase(self.loop.bound)
        V = dec.V_measured
        r = self.rate.add_one(t, V, self._dV.at(p, V))
        bad = r > 1.0 + RATE_TOL
        started = bad and not self._in_rate_violation
        self._in_rate_violation = bad
        if not started:
            return None
        self.rate_violations.append((t, self.rate.min_t, r))
        return r

    def _reset(self) -> None:
        """Sim reset (time jumped back): forget the loop; the next sample is a fresh t_0."""
        self.resets += 1
        self.loop = LoopState()
        self.last_ns = self.last_control_ns = None
        self.rate = None
        self._in_violation = self._in_rate_violation = False

    def change_rule(self, rule: Rule, config: MonitorConfig) -> float | None:
        """A new rule (parameters changed at run time); returns the time sigma changes
        from when it did (the last sample's, 0 before any), else None."""
        before, self.rule, self.config = self.rule.sigma, rule, config
        if rule.sigma == before:
            return None
        t = self.last_ns * 1e-9 if self.last_ns is not None else 0.0
        self.loop = rebase(self.loop, t, rule.sigma)
        self.sigma_changes.append((t, rule.sigma))
        return t

    def counters(self) -> dict:
        """The counters the monitor reports."""
        return {"published": self.published, "samples": self.samples,
                "rejected": dict(self.rejected), "resets": self.resets,
                "dwell_violations": self.dwell_violations,
                "certificate_violations": [list(v) for v in self.certificate_violations],
                "rate_violations": [list(v) for v in self.rate_violations],
                "rate_max_ratio": self.rate.worst if self.rate is not None else None,
                "sigma_changes": [list(v) for v in self.sigma_changes],
                "missed_samples": self.missed, "longest_gap_samples": self.longest_gap,
                "uncovered": [list(v) for v in self.uncovered]}
