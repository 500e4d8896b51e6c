"""How ``plant_sim`` takes a control: read, authenticated, judged by the gate, applied.

:class:`ControlIntake` holds the control callbacks of
:class:`~lyapet_plant_sim.node.plant_sim.PlantSim` (a mixin of that one node class, kept in
its own module for size). A control laid out as the monitor's frames (the input names, the
values in ``effort``, a tag of the tag's length) is read from its CDR bytes; anything else
is deserialised, once it is of a control's size. Every control is authenticated before it
is judged, and judged (:class:`~lyapet_plant_sim.core.plant_loop.ControlGate`) before it
acts; a refused one is counted, logged and reported, and the last valid control stays in
force. A control outside the actuator's limits acts saturated (the plant's
:class:`~lyapet_plant_sim.core.plant_loop.SampledPlant`), with a WARN.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from time import monotonic_ns as steady_ns

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.plant_loop import Verdict
from lyapet_plant_sim.core.sampling import to_ns
from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.codec import (
    BadMessage,
    decode_joint_state,
    decode_raw,
    ns_to_time,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import diagnostic, health
from lyapet_plant_sim.wire.signing import AuthError

__all__ = ["ControlIntake"]


class ControlIntake:
    """The control side of ``plant_sim`` (mixed into the node class)."""

    def _on_control_data(self, data: bytes) -> None:
        """A control as DDS delivered it: read from its frame when it is laid out as the
        monitor's (the message object made only if it is held or reported), else
        deserialised, once it is of a control's size."""
        u = self.wire.controls.layout.floats(data)
        if u is None:
            try:
                msg = decode_raw(data, JointState, topics.CONTROL.max_bytes)
            except BadMessage as e:
                self._report(self.gate.refuse(e.kind, str(e)), None)
                return
            self._on_control(msg)
            return
        s_ns, tag, body = self.wire.controls.parts(data)

        def message() -> JointState:
            return decode_raw(data, JointState, topics.CONTROL.max_bytes)
        v = None
        if self.auth.on:
            try:       # signed controls answer this plant session, or are not for it
                v = self.auth.verify_tag(topics.CONTROL, tag, body, peer=self.session)
            except AuthError as e:
                self._auth_failed(topics.CONTROL.name, e, ns_to_time(s_ns))
                self._report(self.gate.refuse(e.kind, str(e)), message())
                return
        if not all(map(math.isfinite, u)):
            self._report(self.gate.refuse("non_finite", f"effort {u}"), message())
            return
        u = np.array(u)
        if v is None or self._bound(v.session, u, s_ns, message):
            self._judge(u, s_ns, message, retry=False)

    def _on_control(self, msg: JointState, retry: bool = False) -> None:
        s_ns, v = time_to_ns(msg.header.stamp), None
        if not retry:
            try:       # signed controls answer this plant session, or are not for it
                v = self.auth.verify(topics.CONTROL, msg,
                                     peer=self.session if self.auth.on else None)
            except AuthError as e:
                self._auth_failed(topics.CONTROL.name, e, msg.header.stamp)
                self._report(self.gate.refuse(e.kind, str(e)), msg)
                return
        try:
            u = decode_joint_state(msg, list(self.model.input_names), "effort")
        except BadMessage as e:
            self._report(self.gate.refuse(e.kind, str(e)), msg)
            return
        if v is None or self._bound(v.session, u, s_ns, lambda: msg):
            self._judge(u, s_ns, lambda: msg, retry)

    def _judge(self, u: np.ndarray, s_ns: int, message: Callable[[], JointState],
               retry: bool) -> None:
        """An authentic control ``u`` stamped ``s_ns`` through the gate (``message()``: it
        as a message, to hold or report)."""
        nxt = to_ns(self.t_of(self.k + 1)) if self.k >= 0 else None
        verdict = self.gate.judge(u, s_ns, nxt, retry=retry)
        if verdict.action == "apply":
            if verdict.new_rogues:
                self._report(verdict, message())
            self._apply(u, s_ns)
        elif verdict.action == "hold":
            msg = message()
            if self.held.hold(msg, steady_ns(), retry):
                self.get_logger().warning(
                    "control held for more than 2 s: a writer on the control topic is still "
                    "not named in the ROS graph (a non-ROS DDS writer?)",
                    throttle_duration_sec=5.0)
        else:
            self._report(verdict, message())

    def _apply(self, u: np.ndarray, s_ns: int) -> None:
        """A control that passed the gate goes into the playout buffer (eq. (d-apply) of
        docs/delay.md: it acts from its stamp + the delay bound, or when it came if later;
        u0 from t = 0); what is due now acts now."""
        self.counts.applied.append((self.k, s_ns, tuple(u.tolist())))
        if self.plant.limits.saturates(u):
            self._saturating(u)
        first, playout = s_ns == to_ns(self.t_of(0)), self.plant.playout
        if self.lockstep is not None:
            playout.add(s_ns * 1e-9, u, self.t_of(max(self.k, 0)), first)
            self.plant.play_at_sample()            # acts from the current sample, if due
            if self.k >= 0:
                self.lockstep.applied(s_ns, to_ns(self.t_of(self.k)))
            self._maybe_advance()
            return
        t0 = 0.0
        if self.watch.waiting_for_u0:
            if first:                              # u0: in force from t = 0 exactly
                playout.add(0.0, u, 0.0, first=True)
                self.plant.play_until(self.plant.t0)
                self.counts.control_lags.append(0.0)
                self._start_clock()
                return
        elif self.k >= 0:
            t0 = min(max(self._now_sim(), self.plant.t0), self.t_of(self.k + 1))
        self.counts.control_lags.append(t0 - s_ns * 1e-9)
        playout.add(s_ns * 1e-9, u, t0, first)
        self.plant.play_until(t0)

    def _saturating(self, u: np.ndarray) -> None:
        """A control outside the actuator's limits: applied saturated, eq. (sat) of
        docs/saturation.md (WARN, rate-limited, and a WARN status on /diagnostics)."""
        now, lim = steady_ns(), self.plant.limits
        sat = lim.sat(u).tolist()
        self._limits.log.warning("control saturated", now, lambda: (
            f"control saturated: u = {u.tolist()} outside {lim.describe()}, applied as "
            f"{sat}: the certificate is not guaranteed while it acts"))
        if self._limits.records.allow("saturated", now):
            self.wire.record(health(
                ns_to_time(to_ns(self.t_of(max(self.k, 0)))), self.get_name(),
                "control saturated", self.gate.rejected,
                {"saturated_before": len(self.plant.saturated),
                 "u": ", ".join(map(repr, u.tolist())), "applied_as": ", ".join(map(repr, sat))}))

    def _report(self, v: Verdict, msg: JointState | None) -> None:
        """Log and publish a refused control (WARN, rate-limited, one WARN status on
        /diagnostics with every counter); the last valid control stays in force. ``msg``
        is None for bytes that never became a message (oversized, malformed)."""
        if v.new_rogues and msg is not None:
            text = (f"second publisher(s) {sorted(self.gate.rogues)} on the control topic: "
                    + ("their messages are checked like every control (signed)"
                       if self.auth.on else "ignoring control messages while they are there"))
            (self.get_logger().warning if self.auth.on else self.get_logger().error)(text)
            self.wire.record(diagnostic(
                msg.header.stamp, records.record_name(self.get_name(), records.CONTROL_WRITER),
                text,
                {"allowed": self.config.controller, "foreign": ",".join(sorted(v.new_rogues))},
                DiagnosticStatus.WARN if self.auth.on else DiagnosticStatus.ERROR))
        if v.action == "apply":
            return
        now = steady_ns()
        self._limits.log.warning(f"control {v.kind}", now, lambda: (
            f"control rejected ({v.kind}), holding the last valid one: {v.detail[:200]}"))
        if not self._limits.records.allow(v.kind, now):
            return                             # a flood: the counters say how many
        s = self.stats()
        self.wire.record(health(
            ns_to_time(to_ns(self.t_of(max(self.k, 0)))), self.get_name(),
            f"control rejected: {v.kind}", self.gate.rejected,
            {k: getattr(s, k) for k in ("samples_published", "controls_applied",
                                        "controls_held", "resends")}
            | {"u": ", ".join(f"{x!r}" for x in self.u.tolist())}))

