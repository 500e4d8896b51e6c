"""trigger_monitor: evaluates W(x, u_n) against -sigma gamma(V(x)) and publishes u only on events.

A thin adapter over :func:`lyapet_ros.core.trigger.step`: each ``state`` message is decoded
and handed to the core with the loop state. On the first sample and whenever the rule
fires it publishes ``u_n = U(x)`` on ``control`` (stamped with the sample's sim time) and
one record on ``events`` (none with ``wire: lean``, whose meter rebuilds them); nothing is
published on ``control`` between events. In lockstep
mode every sample is acknowledged on ``sim_sync`` (simulation plumbing, not traffic); in
realtime mode only the final one is, so that the traffic meter knows when the run is
complete. The strategy is configured when the node is built (the scheduled strategies
tabulate their constants over B(x0) then), never in a callback.
"""
from __future__ import annotations

import sys
from time import monotonic_ns as steady_ns

from rclpy.node import Node
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.params import ParameterError, node_usage
from lyapet_plant_sim.core.sampling import last_sample, sample_time, to_ns
from lyapet_plant_sim.core.wire_mode import is_lean
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import (
    record_node_arguments,
    refuse,
    run_identity,
    validated_update,
)
from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.codec import (
    BadMessage,
    decode_joint_state,
    decode_raw,
    finite_floats,
    ns_to_time,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import Limits
from lyapet_plant_sim.wire.peers import ALIVE, PROBE, STOP, PeerChannel
from lyapet_plant_sim.wire.signing import AuthError, JointFrames, MessageAuth, Verified
from lyapet_ros.core.dds_report import MonitorStats
from lyapet_ros.core.delay import delay_plan
from lyapet_ros.core.delay_guard import check_startup
from lyapet_ros.core.monitor_loop import MonitorLoop, Stale
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.core.robust import declared, robust_for
from lyapet_ros.core.run_end import RunEnd
from lyapet_ros.core.strategies import make_strategy
from lyapet_ros.core.trigger import Decision, LoopState, OutOfDomain, sample_aware
from lyapet_ros.nodes.monitor_params import declare_monitor, monitor_usage_groups
from lyapet_ros.nodes.monitor_wire import MonitorWire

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
        self.run, config, self.design = declare_monitor(self, mutable=("sigma",), check=True)
        rule = self._make_rule(config)
        robust = robust_for(self.design, declared(config), config.strategy, config.sampling,
                            config.sigma, self.run.sample_period, self.run.delay_bound,
                            self.run.x0)
        if robust is not None and not robust.useful:
            self.get_logger().warning(f"robust rule: not guaranteed, no useful guarantee "
                                      f"(the sample-aware rule runs instead): {robust.why}")
        plan = delay_plan(self.run, self.design, sample_aware(config.sampling, rule),
                          robust if robust is not None and robust.useful else None)
        if self.run.x0:                          # the delay-aware rule's start-up interval
            check_startup(plan, self.design, config.sigma, self.run.x0)
        self.monitor = MonitorLoop(self.design, config, rule, plan, self.run.sample_period)
        self.auth = MessageAuth(self, self.run.auth_key_file, self.run.auth_clock_skew,
                                run_identity(self))
        # health records of refused samples, and log lines (rate-limited)
        self._limits = Limits.of(self.get_logger())
        self.failed: str | None = None     # a conflict: the monitor acts on nothing more
        self.peers = PeerChannel(self, self.auth, self._on_peer) if self.auth.on else None
        self._state_names = list(self.design.model.state_names)
        rule = self.monitor.rule
        log = self.get_logger().info if rule.guaranteed else self.get_logger().warning
        log(f"strategy {rule.name}: {rule.note}")
        # lockstep: acknowledge every sample; realtime: only the final one (for the meter)
        self._sync_every = self.run.clock_mode == "lockstep"
        h = self.run.sample_period
        self._final_ns = to_ns(sample_time(last_sample(self.run.t_end, h), h))
        self.ending = RunEnd(self._final_ns)      # when the console script may exit
        self._peer: str | None = None      # the plant session of the sample in hand
        self.wire = MonitorWire(self, self.auth, self.design.model.input_names)
        # states arrive as CDR bytes: the plant's frames are read from their layout, any
        # other frame is decoded whole (and checked field by field)
        self._states = JointFrames.of(self._state_names, signed=self.auth.on)
        # wire: lean reads the stream best effort (no acknowledgements on the control link)
        self._records = not is_lean(self.run.wire, "no_events")
        topics.subscription(self, topics.STATE, self._on_state, topics.QOS_STREAM_BEST_EFFORT
                            if is_lean(self.run.wire, "state_best_effort")
                            else topics.QOS_STREAM_LIVE, raw=True)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # -- what the monitor knows (its MonitorLoop) -------------------------------------------
    @property
    def config(self) -> MonitorConfig:
        """The monitor's settings (sigma may change at run time)."""
        return self.monitor.config

    @property
    def rule(self):
        """The triggering rule in force."""
        return self.monitor.rule

    @property
    def loop(self) -> LoopState:
        """The loop state of the core (held control, certificate)."""
        return self.monitor.loop

    @property
    def published(self) -> int:
        """Controls published."""
        return self.monitor.published

    @property
    def samples(self) -> int:
        """Samples taken."""
        return self.monitor.samples

    @property
    def resets(self) -> int:
        """Sim resets seen."""
        return self.monitor.resets

    @property
    def rejected(self) -> dict:
        """Samples refused, by kind."""
        return self.monitor.rejected

    @property
    def sigma_changes(self) -> list:
        """(from t, sigma) of each change at run time."""
        return self.monitor.sigma_changes

    @property
    def certificate_violations(self) -> list:
        """(t, V / bound) where a violation started."""
        return self.monitor.certificate_violations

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
        """Apply a change rclpy has made (validated by :meth:`_validate_parameters`): the
        certificate goes on piecewise from the last sample with a new sigma, and a record
        on ``events`` says from when (the traffic meter checks the same pieces)."""
        new, _ = validated_update(self.config, params)
        if new == self.config:
            return
        before = self.rule.sigma
        t = self.monitor.change_rule(self._make_rule(new, getattr(self.rule, "table", None)),
                                     new)
        if t is not None:
            self.get_logger().info(f"sigma {before:g} -> {new.sigma:g} from t = {t:.6f} s")
            self.wire.parameter(ns_to_time(self.monitor.last_ns or 0),
                                records.ParameterRecord(t, new.sigma, before), self._peer)

    def stats(self) -> MonitorStats:
        """Counters of the run so far (read by the runner and written at exit)."""
        return MonitorStats(**self.monitor.counters(),
                            callback_errors=dict(self.callback_errors),
                            auth=self.auth.stats(), failed=self.failed)

    def _health(self, message: str, stamp) -> None:
        """One WARN status on /diagnostics with every counter (published on each incident)."""
        m = self.monitor
        counts = {"samples": m.samples, "controls_published": m.published,
                  "resets": m.resets, "dwell_violations": m.dwell_violations,
                  "certificate_violations": len(m.certificate_violations),
                  "rate_violations": len(m.rate_violations)}
        self.wire.health(stamp, message, m.rejected, counts)

    def _reject(self, kind: str, detail: str, stamp) -> None:
        """A sample refused for its content: counted, logged (throttled) and reported on
        /diagnostics (at most 10 records a second per kind; the counters count all)."""
        self.monitor.refuse(kind)
        now = steady_ns()
        self._limits.log.warning(kind, now, lambda: f"state sample rejected ({kind}): "
                                 f"{detail[:200]}; no control computed from it")
        if self._limits.records.allow(kind, now):
            self._health(f"sample rejected: {kind}", stamp)

    def _unauthentic(self, e: AuthError, stamp) -> None:
        """A state that failed authentication: counted by kind, never used, not
        acknowledged; news (another run's key, a second plant) is an ERROR."""
        self.monitor.refuse(e.kind)
        text = self.auth.alarm(topics.STATE.name, e)
        if e.conflict:
            self._stop(f"conflict on '{topics.STATE.name}': {e}", stamp, said=False)
        now = steady_ns()
        self._limits.log.warning(e.kind, now, lambda: f"state sample rejected ({e}); not used")
        if text is not None or self._limits.records.allow(e.kind, now):
            self._health(text or f"sample rejected: {e.kind}", stamp)

    def _on_peer(self, kind: str, text: str, v: Verified, stamp_ns: int) -> None:
        """A message of another node of the run: a probe of this monitor is answered (it is
        alive), a conflict ends what it does."""
        if kind == PROBE and v.peer == self.auth.session and self.failed is None:
            self.peers.say(ALIVE, stamp_ns, peer=v.session)
        elif kind == STOP:
            self._stop(f"stopped by session {v.session} of this run: {text}",
                       ns_to_time(stamp_ns), said=True)

    def callback_failed(self, name: str, error: str) -> None:
        """An exception in one of the monitor's callbacks (the design raised, a bug): no
        control can be trusted from it, so it stops, and the run ends, naming it."""
        self._stop(f"{name}: {error}", ns_to_time(self.monitor.last_ns or 0), said=False)

    def _stop(self, reason: str, stamp, said: bool) -> None:
        """The run cannot go on (two live runs of one configuration share the key, or an
        error here): no control is computed from now on; what this node saw goes to every
        node of the run."""
        if self.failed is not None:
            return
        self.failed = reason
        self.get_logger().error(f"stopping: {reason}")
        if not said and self.peers is not None:
            self.peers.stop(time_to_ns(stamp), f"trigger_monitor: {reason}")
        self._health(f"stopped: {reason}", stamp)

    def _on_state(self, data: bytes) -> None:
        """A state sample as DDS delivered it (serialised): its size checked, then
        authenticated, decoded and taken (nothing once the monitor stopped)."""
        if self.failed is not None:
            return
        layout = self._states.layout
        p = layout.floats(data)                    # None for any other layout or size
        if p is None:                              # not the plant's layout: decode it all
            try:
                msg = decode_raw(data, JointState, topics.STATE.max_bytes)
            except BadMessage as e:                # too big to look at, or not a JointState
                self._reject(e.kind, str(e), ns_to_time(self.monitor.last_ns or 0))
                return
            self._on_message(msg)
            return
        t_ns, tag, body = self._states.parts(data)
        try:
            v = self.auth.verify_tag(topics.STATE, tag, body)
        except AuthError as e:
            self._unauthentic(e, ns_to_time(t_ns))
            return
        self._peer = v.session if v is not None else None
        self._take(t_ns, lambda: finite_floats(p, "position"))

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
        try:
            p = decode()
            reset_from = self.monitor.admit(t_ns, p)
            if reset_from is not None:
                self._reset(reset_from, t_ns, ns_to_time(t_ns))
            self._process(t_ns, p)
        except Stale as e:
            if e.repeat:                          # the plant sent the last sample again:
                self.monitor.refuse(e.kind)       # counted, no incident (no record, no log)
            else:
                self._reject(e.kind, str(e), ns_to_time(t_ns))
        except (BadMessage, OutOfDomain) as e:
            self._reject(e.kind, str(e), ns_to_time(t_ns))
        if self._sync_every or t_ns >= self._final_ns:
            self.wire.acknowledge(t_ns, self._peer)

    def _reset(self, last_t: float, t_ns: int, stamp) -> None:
        """Sim reset (time jumped back): the loop starts afresh from this sample."""
        self.get_logger().warning(f"sim time jumped back from {last_t:.3f} s to "
                                  f"{t_ns * 1e-9:.3f} s: sim reset, re-initialising")
        self.wire.forget_control()
        self._health("sim reset", stamp)

    def _process(self, t_ns: int, p) -> None:
        """One valid sample through the core (:class:`OutOfDomain` leaves everything as it
        was: no control, no change of the loop, the stamp not taken as the last)."""
        out = self.monitor.take(t_ns, p)
        dec = out.decision
        if not (dec.deferred or dec.fire) and out.violation is None \
                and out.rate_violation is None:
            return                                # most samples: nothing to say
        stamp = ns_to_time(t_ns)
        if dec.deferred:
            self._limits.log.warning("dwell", steady_ns(), lambda: (
                f"dwell-time violation at t = {t_ns * 1e-9:.6f} s: event deferred to "
                f"t_n + min_inter_event = {self.loop.t_n + self.rule.min_inter_event:.6f} s"))
            self._health("dwell-time violation: event deferred", stamp)
        if out.violation is not None:
            self.get_logger().warning(f"certificate violated at t = {t_ns * 1e-9:.6f} s: "
                                      f"V / bound = {out.violation:.6f}")
            self._health(f"certificate violated: V / bound = {out.violation:.6f}", stamp)
        if out.rate_violation is not None:
            s, r = self.monitor.rate_violations[-1][1], out.rate_violation
            self._limits.log.warning("rate", steady_ns(), lambda: (
                f"rate on every interval violated at t = {t_ns * 1e-9:.6f} s: V / bound "
                f"restarted at s = {s:.6f} s = {r:.6f} (every one is counted: "
                f"rate_violations)"))
            self._health(f"rate on every interval violated: V / bound = "
                         f"{out.rate_violation:.6f} from s = {s:.6f} s", stamp)
        if dec.fire:
            self._publish_event(t_ns, dec, out.prev_t, stamp)

    def _publish_event(self, t_ns: int, dec: Decision, prev_t: float, stamp) -> None:
        """The control first (the loop waits for it), then the event record. The control
        answers the plant session whose sample fired it: a plant applies only controls
        meant for it (another run with the same key file, a restart)."""
        self.wire.control(t_ns, dec.u, self._peer)
        loop, n = self.loop, self.loop.n
        values = [n, loop.t_n, dec.V, dec.W, dec.threshold, self.rule.sigma,
                  loop.t_n - prev_t if n > 0 else float("nan"), loop.frozen,
                  self.published, *(float(v) for v in dec.u)]
        if self._records:                    # wire: lean: the meter rebuilds them
            self.wire.event(t_ns, n, values, self._peer)

    def run_over(self) -> bool:
        """The run is over for this monitor (:class:`~lyapet_ros.core.run_end.RunEnd`): it
        answered the final sample, the plant has left, and so have the run's other state
        readers (the traffic meter), or 10 s have passed since the plant left."""
        def state() -> str:
            return self.resolve_topic_name(topics.STATE.name)
        return self.ending.over(self.monitor.last_ns, steady_ns(),
                                lambda: self.count_publishers(state()),
                                lambda: self.count_subscribers(state()) - 1)


def main(args=None) -> int:
    """Console script ``trigger_monitor``: exits 0 once the run is over (:meth:`run_over
    <TriggerMonitor.run_over>`), unless ``exit_when_complete`` is false.

    Same as ``ros2 run lyapet_ros trigger_monitor --ros-args ...`` in a workspace.
    """
    return run_node("trigger_monitor", TriggerMonitor, args,
                    done=lambda n: n.config.exit_when_complete and n.run_over(),
                    usage=lambda: node_usage("trigger_monitor", __doc__.strip(),
                                             monitor_usage_groups()))


if __name__ == "__main__":
    sys.exit(main())
