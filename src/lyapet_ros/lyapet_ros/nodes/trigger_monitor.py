"""trigger_monitor: evaluates W(x, u_n) against -sigma gamma(V(x)) and publishes u only on events.

A thin adapter over :func:`lyapet_ros.core.trigger.step`: each ``state`` message is decoded
and handed to the core with the loop state. On the first sample and whenever the rule
fires it publishes ``u_n = U(x)`` on ``control`` (stamped with the sample's sim time) and
one record on ``events``; nothing is published on ``control`` between events. In lockstep
mode every sample is acknowledged on ``sim_sync`` (simulation plumbing, not traffic); in
realtime mode only the final one is, so that the traffic meter knows when the run is
complete. The strategy is configured when the node is built (the scheduled strategies
tabulate their constants over B(x0) then), never in a callback.
"""
from __future__ import annotations

import sys
from time import monotonic_ns as steady_ns

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.params import ParameterError, node_usage
from lyapet_plant_sim.core.sampling import last_sample, sample_time, to_ns
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import record_node_arguments, refuse, validated_update
from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.codec import (
    NO_CONTROL,
    BadMessage,
    JointStateLayout,
    control_msg,
    decode_joint_state,
    decode_raw,
    doubles,
    finite,
    header_stamp_ns,
    ns_to_time,
    sync_msg,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import Burst, LogLimit, Record, health
from lyapet_plant_sim.wire.signing import TAG_LENGTH, AuthError, MessageAuth, joint_body
from lyapet_ros.core.strategies import make_strategy
from lyapet_ros.core.trigger import Decision, LoopState, OutOfDomain, check_state, rebase, step
from lyapet_ros.nodes.monitor_params import declare_monitor, monitor_usage_groups

__all__ = ["TriggerMonitor", "main"]


class TriggerMonitor(Node):
    """The trigger-monitor node (see the module docstring).

    Parameters
    ----------
    node_name : str
        Node name (default ``trigger_monitor``).
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    ParameterError
        For an invalid parameter (named, with its allowed range).
    """

    def __init__(self, node_name: str = "trigger_monitor", **kwargs):
        super().__init__(node_name, **kwargs)
        record_node_arguments(self, kwargs.get("cli_args"), kwargs.get("parameter_overrides"))
        self.callback_errors: dict[str, int] = {}
        self.run, self.config, self.design = declare_monitor(self, mutable=("sigma",))
        self.rule = self._make_rule(self.config)
        self.auth = MessageAuth(self, self.run.auth_key_file, self.run.auth_clock_skew)
        self._burst = Burst()                 # health records of unauthentic states
        self._log = LogLimit(self.get_logger())   # and log lines of refused samples
        self._state_names = list(self.design.model.state_names)
        log = self.get_logger().info if self.rule.guaranteed else self.get_logger().warning
        log(f"strategy {self.rule.name}: {self.rule.note}")
        # lockstep: acknowledge every sample; realtime: only the final one (for the meter)
        self._sync_every = self.run.clock_mode == "lockstep"
        h = self.run.sample_period
        self._final_ns = to_ns(sample_time(last_sample(self.run.t_end, h), h))
        self.loop = LoopState()
        self.published = self.samples = self.resets = self.dwell_violations = 0
        self.rejected: dict[str, int] = {}
        self.certificate_violations: list[tuple[float, float]] = []   # (t, V / bound)
        self.sigma_changes: list[tuple[float, float]] = []            # (from t, sigma)
        self._in_violation = False
        self._last_ns: int | None = None
        self._last_control_ns: int | None = None
        self._last_control_time = NO_CONTROL                  # its stamp, for the acks
        self._peer: str | None = None      # the plant session of the sample in hand
        self._control_pub = topics.publisher(self, topics.CONTROL)
        self._events_pub = topics.publisher(self, topics.EVENTS)
        self._sync_pub = topics.publisher(self, topics.SYNC)
        self._diag_pub = topics.publisher(self, topics.DIAGNOSTICS)
        self._sync_msg = sync_msg(0, None, self.get_name())     # reused per sample
        names = self.design.model.input_names
        self._control_msg = control_msg(names, 0, np.zeros(len(names)))   # reused per event
        self._event_record = Record(records.record_name(self.get_name(), records.EVENT),
                                    records.event_keys(names))
        self._parameter_record = Record(records.record_name(self.get_name(),
                                                            records.PARAMETER),
                                        list(records.PARAMETER_KEYS))
        # states arrive as CDR bytes: the plant's frames are read from their layout, any
        # other frame is decoded whole (and checked field by field)
        self._layout = JointStateLayout(self._state_names, frame_id_length=(
            TAG_LENGTH if self.auth.on else 0))
        topics.subscription(self, topics.STATE, self._on_state, topics.QOS_STREAM_LIVE,
                            raw=True)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _make_rule(self, config, table=None):
        x0 = self.design.to_design(self.run.x0) if self.run.x0 else None
        return make_strategy(config.strategy, self.design, config, x0, self.run.t_end,
                             table=table)

    def _validate_parameters(self, params):
        """Accept or refuse a change (nothing changes here: rclpy may still refuse it)."""
        new, result = validated_update(self.config, params)
        if result.successful and new != self.config:
            try:      # cheap: the constants tabulated at start-up are reused
                self._make_rule(new, getattr(self.rule, "table", None))
            except ParameterError as e:
                return refuse(e)
        return result

    def _apply_parameters(self, params):
        """Apply a change rclpy has made (validated by :meth:`_validate_parameters`)."""
        new, _ = validated_update(self.config, params)
        if new != self.config:
            rule = self._make_rule(new, getattr(self.rule, "table", None))
            if rule.sigma != self.rule.sigma:
                self._sigma_changed(self.rule.sigma, rule.sigma)
            self.rule, self.config = rule, new

    def _sigma_changed(self, before: float, after: float) -> None:
        """The certificate goes on piecewise from the last sample with the new sigma; a
        record on ``events`` says from when (the traffic meter checks the same pieces)."""
        t = self._last_ns * 1e-9 if self._last_ns is not None else 0.0
        self.loop = rebase(self.loop, t, after)
        self.sigma_changes.append((t, after))
        self.get_logger().info(f"sigma {before:g} -> {after:g} from t = {t:.6f} s")
        stamp = ns_to_time(self._last_ns or 0)
        self.auth.publish(self._events_pub, topics.EVENTS, self._parameter_record.fill(
            stamp, f"sigma {before:g} -> {after:g}",
            records.ParameterRecord(t, after, before).values()), peer=self._peer)

    def stats(self) -> dict:
        """Counters of the run so far (read by the runner and written at exit)."""
        return {"published": self.published, "samples": self.samples,
                "rejected": dict(self.rejected), "resets": self.resets,
                "dwell_violations": self.dwell_violations,
                "certificate_violations": [list(v) for v in self.certificate_violations],
                "sigma_changes": [list(v) for v in self.sigma_changes],
                "callback_errors": dict(self.callback_errors), "auth": self.auth.stats()}

    def _health(self, message: str, stamp) -> None:
        """One WARN status on /diagnostics with every counter (published on each incident)."""
        s = self.stats()
        counts = {"samples": s["samples"], "controls_published": s["published"],
                  "resets": s["resets"], "dwell_violations": s["dwell_violations"],
                  "certificate_violations": len(s["certificate_violations"])}
        self.auth.publish(self._diag_pub, topics.DIAGNOSTICS,
                          health(stamp, self.get_name(), message, self.rejected, counts))

    def _reject(self, kind: str, detail: str, stamp) -> None:
        """A sample refused for its content: counted, logged (throttled) and reported on
        /diagnostics (at most 10 records a second per kind; the counters count all)."""
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        now = steady_ns()
        self._log.warning(kind, now, lambda: f"state sample rejected ({kind}): "
                          f"{detail[:200]}; no control computed from it")
        if self._burst.allow(kind, now):
            self._health(f"sample rejected: {kind}", stamp)

    def _reset(self, t_ns: int, stamp) -> None:
        """Sim reset (time jumped back): forget the loop; the next sample is a fresh t_0."""
        self.resets += 1
        self.get_logger().warning(f"sim time jumped back from {self._last_ns * 1e-9:.3f} s "
                                  f"to {t_ns * 1e-9:.3f} s: sim reset, re-initialising")
        self.loop = LoopState()
        self._last_ns = self._last_control_ns = None
        self._last_control_time = NO_CONTROL
        self._in_violation = False
        self._health("sim reset", stamp)

    def _unauthentic(self, e: AuthError, stamp) -> None:
        """A state that failed authentication: counted by kind, never used, not
        acknowledged; news (another run's key, a second plant) is an ERROR."""
        self.rejected[e.kind] = self.rejected.get(e.kind, 0) + 1
        text = self.auth.alarm(topics.STATE.name, e)
        now = steady_ns()
        self._log.warning(e.kind, now, lambda: f"state sample rejected ({e}); not used")
        if text is not None or self._burst.allow(e.kind, now):
            self._health(text or f"sample rejected: {e.kind}", stamp)

    def _on_state(self, data: bytes) -> None:
        """A state sample as DDS delivered it (serialised): its size checked, then
        authenticated, decoded and taken."""
        layout = self._layout
        p = layout.values(data)                    # None for any other layout or size
        if p is None:                              # not the plant's layout: decode it all
            try:
                msg = decode_raw(data, JointState, topics.STATE.max_bytes)
            except BadMessage as e:                # too big to look at, or not a JointState
                self._reject(e.kind, str(e), ns_to_time(self._last_ns or 0))
                return
            self._on_message(msg)
            return
        t_ns = header_stamp_ns(data)
        a = layout.offset
        try:
            v = self.auth.verify_tag(topics.STATE, layout.frame_id(data), joint_body(
                t_ns, self._state_names, data[a:a + 8 * layout.n]))
        except AuthError as e:
            self._unauthentic(e, ns_to_time(t_ns))
            return
        self._peer = v.session if v is not None else None
        self._take(t_ns, lambda: finite(p, "position"))

    def _on_message(self, msg: JointState) -> None:
        """A state decoded whole (another layout than the plant's frames)."""
        try:
            v = self.auth.verify(topics.STATE, msg)
        except AuthError as e:
            self._unauthentic(e, msg.header.stamp)
            return
        self._peer = v.session if v is not None else None
        self._take(time_to_ns(msg.header.stamp),
                   lambda: decode_joint_state(msg, self._state_names, "position"))

    def _take(self, t_ns: int, decode) -> None:
        """An authentic sample of sim time ``t_ns``; ``decode()`` gives its state or raises
        :class:`BadMessage`. Acknowledged on ``sim_sync`` whatever came of it."""
        stamp = ns_to_time(t_ns)
        try:
            p = decode()
            if self._last_ns is not None and t_ns <= self._last_ns:
                if self._last_ns - t_ns < self.config.reset_jump * 1e9:
                    raise BadMessage("stale", f"stamp {t_ns} ns is not after "
                                     f"{self._last_ns} ns (reordered or duplicate)")
                check_state(self.design, p)        # no reset from a state out of domain
                self._reset(t_ns, stamp)
            self._process(t_ns, p, stamp)
        except (BadMessage, OutOfDomain) as e:
            self._reject(e.kind, str(e), stamp)
        if self._sync_every or t_ns >= self._final_ns:
            m = self._sync_msg
            m.header.stamp = stamp
            m.time_ref = self._last_control_time
            self.auth.publish(self._sync_pub, topics.SYNC, m, peer=self._peer)

    def _process(self, t_ns: int, p, stamp) -> None:
        """One valid sample through the core (:class:`OutOfDomain` leaves everything as it
        was: no control, no change of the loop, the stamp not taken as the last)."""
        prev_t = self.loop.t_n
        self.loop, dec = step(self.rule, self.loop, t_ns * 1e-9, p)
        self._last_ns = t_ns
        self.samples += 1
        if dec.deferred:
            self.dwell_violations += 1
            self._log.warning("dwell", steady_ns(), lambda: (
                f"dwell-time violation at t = {t_ns * 1e-9:.6f} s: event deferred to "
                f"t_n + min_inter_event = {self.loop.t_n + self.rule.min_inter_event:.6f} s"))
            self._health("dwell-time violation: event deferred", stamp)
        self._check_certificate(t_ns, dec, stamp)
        if dec.fire:
            self._publish_event(t_ns, dec, prev_t, stamp)

    def _check_certificate(self, t_ns: int, dec: Decision, stamp) -> None:
        bad = dec.ratio > 1.0 + self.config.certificate_tol
        if bad and not self._in_violation:
            self.certificate_violations.append((t_ns * 1e-9, dec.ratio))
            self.get_logger().warning(f"certificate violated at t = {t_ns * 1e-9:.6f} s: "
                                      f"V / bound = {dec.ratio:.6f}")
            self._health(f"certificate violated: V / bound = {dec.ratio:.6f}", stamp)
        self._in_violation = bad

    def _publish_event(self, t_ns: int, dec: Decision, prev_t: float, stamp) -> None:
        """The control first (the loop waits for it), then the event record; both messages
        are reused from one event to the next."""
        self._last_control_ns, self._last_control_time = t_ns, ns_to_time(t_ns)
        self._control_msg.header.stamp = self._last_control_time
        self._control_msg.effort = doubles(dec.u)
        # the control answers the plant session whose sample fired it: a plant applies
        # only controls meant for it (another run with the same key file, a restart)
        self.auth.publish(self._control_pub, topics.CONTROL, self._control_msg,
                          peer=self._peer)
        self.published += 1
        n = self.loop.n
        values = [n, self.loop.t_n, dec.V, dec.W, dec.threshold, self.rule.sigma,
                  self.loop.t_n - prev_t if n > 0 else float("nan"), self.loop.frozen,
                  self.published, *(float(v) for v in dec.u)]
        self.auth.publish(self._events_pub, topics.EVENTS,
                          self._event_record.fill(stamp, f"event {n}", values), peer=self._peer)


def main(args=None) -> int:
    """Console script ``trigger_monitor``.

    Same as ``ros2 run lyapet_ros trigger_monitor --ros-args ...`` in a workspace.
    """
    return run_node("trigger_monitor", TriggerMonitor, args, usage=lambda: node_usage(
        "trigger_monitor", __doc__.strip(), monitor_usage_groups()))


if __name__ == "__main__":
    sys.exit(main())
