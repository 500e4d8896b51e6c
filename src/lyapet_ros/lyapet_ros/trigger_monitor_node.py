"""trigger_monitor: evaluates W(x, u_n) against -sigma gamma(V(x)) and publishes u only on events.

A thin adapter over :func:`lyapet_ros.trigger.step`: each ``state`` message is decoded,
mapped to design coordinates and handed to the core. On the first sample and whenever
the trigger fires it publishes ``u_n = U(x)`` on ``control`` (stamped with the sample's
sim time) and one record on ``events``; nothing is published on ``control`` between
events. In lockstep mode every sample is acknowledged on ``sim_sync`` (simulation
plumbing, not traffic); in realtime mode only the final one is, so that the traffic meter
knows when the run is complete.
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.flow import last_sample
from lyapet_plant_sim.params import ParameterError
from lyapet_plant_sim.plant_config import PlantConfig
from lyapet_plant_sim.ros_io import (QOS_CONTROL_PUB, QOS_EVENTS, QOS_STATE, QOS_SYNC_PUB,
                                     TOPIC_CONTROL, TOPIC_EVENTS, TOPIC_STATE, TOPIC_SYNC,
                                     BadMessage, control_msg, decode_joint_state, diagnostic,
                                     health, ns_to_time, sync_msg, time_to_ns, to_ns)
from lyapet_plant_sim.ros_main import run_node
from lyapet_plant_sim.ros_params import declare_dataclass, refuse, validated_update

from .ros_design import declare_design
from .scenario import strategy_for
from .strategies import check_strategy
from .trigger import initial_state, step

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
        self.config, self.design = declare_design(self, mutable=("sigma",))
        plant = PlantConfig(**declare_dataclass(self, PlantConfig, only=(
            "sample_period", "t_end", "clock_mode")))
        self._check(self.config)
        self._t_end = plant.t_end
        self.strategy = None              # configured at the first sample (needs x0)
        self._x0 = None
        # lockstep: acknowledge every sample; realtime: only the final one (for the meter)
        self._sync_every = plant.clock_mode == "lockstep"
        self._final_ns = to_ns(last_sample(plant.t_end, plant.sample_period)
                               * plant.sample_period)
        self.loop = initial_state()
        self.published = 0
        self.samples = 0
        self.rejected: dict[str, int] = {}
        self.resets = 0
        self.dwell_violations = 0
        self.certificate_violations: list[tuple[float, float]] = []   # (t, V / bound)
        self._in_violation = False
        self._last_ns: int | None = None
        self._last_control_ns: int | None = None
        self._state_names = self.design.model.state_names
        self._input_names = self.design.model.input_names

        self._control_pub = self.create_publisher(JointState, TOPIC_CONTROL, QOS_CONTROL_PUB)
        self._events_pub = self.create_publisher(DiagnosticArray, TOPIC_EVENTS, QOS_EVENTS)
        self._sync_pub = self.create_publisher(TimeReference, TOPIC_SYNC, QOS_SYNC_PUB)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._sync_msg = sync_msg(0, None, self.get_name())
        self._no_control = self._sync_msg.time_ref          # sec = -1: none published yet
        self.create_subscription(JointState, TOPIC_STATE, self._on_state, QOS_STATE)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _check(self, c) -> None:
        check_strategy(c.strategy, self.design, c.sigma, period=c.period,
                       tau_scale=c.tau_scale, sigma_t=c.sigma_tilde, K=c.K)

    def _on_set_parameters(self, params):
        new, result = validated_update(self.config, params)
        if result.successful and new != self.config:
            try:
                self._check(new)
            except ParameterError as e:
                return refuse(e)
            self.config = new
            if self._x0 is not None:
                self.strategy = strategy_for(self.design, self._x0, new, self._t_end)
        return result

    def _health(self, message: str, stamp) -> None:
        """One WARN status on /diagnostics with every counter (published on each incident)."""
        self._diag_pub.publish(health(stamp, self.get_name(), message, self.rejected, {
            "samples": self.samples, "controls_published": self.published,
            "resets": self.resets, "dwell_violations": self.dwell_violations,
            "certificate_violations": len(self.certificate_violations)}))

    def _reject(self, kind: str, detail: str, stamp) -> None:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        self.get_logger().warning(f"state sample rejected ({kind}): {detail}; no control "
                                  f"computed from it", throttle_duration_sec=1.0)
        self._health(f"sample rejected: {kind}", stamp)

    def _reset(self, t_ns: int, stamp) -> None:
        """Sim reset (time jumped back): forget the loop; the next sample is a fresh t_0."""
        self.resets += 1
        self.get_logger().warning(f"sim time jumped back from {self._last_ns * 1e-9:.3f} s "
                                  f"to {t_ns * 1e-9:.3f} s: sim reset, re-initialising")
        self.loop = initial_state()
        self.strategy = None
        self._last_ns = None
        self._last_control_ns = None
        self._in_violation = False
        self._health("sim reset", stamp)

    def _on_state(self, msg: JointState) -> None:
        t_ns = time_to_ns(msg.header.stamp)
        try:
            p = decode_joint_state(msg, self._state_names, "position")
            if self._last_ns is not None and t_ns <= self._last_ns:
                if self._last_ns - t_ns >= self.config.reset_jump * 1e9:
                    self._reset(t_ns, msg.header.stamp)
                else:
                    raise BadMessage("stale", f"stamp {t_ns} ns is not after "
                                     f"{self._last_ns} ns (reordered or duplicate)")
        except BadMessage as e:
            self._reject(e.kind, str(e), msg.header.stamp)
        else:
            self._process(t_ns, p, msg)
        if self._sync_every or t_ns >= self._final_ns:
            m = self._sync_msg                  # reused: one allocation less per sample
            m.header.stamp = msg.header.stamp
            m.time_ref = self._no_control if self._last_control_ns is None else ns_to_time(
                self._last_control_ns)
            self._sync_pub.publish(m)

    def _process(self, t_ns: int, p, msg: JointState) -> None:
        self._last_ns = t_ns
        self.samples += 1
        if self.strategy is None:
            self._x0 = p
            self.strategy = strategy_for(self.design, p, self.config, self._t_end)
            log = self.get_logger().info if self.strategy.guaranteed else \
                self.get_logger().warning
            log(f"strategy {self.strategy.name}: {self.strategy.note}")
        prev_t = self.loop.t_n
        self.loop, dec = step(self.design, self.strategy, self.loop, t_ns * 1e-9, p)
        if dec.deferred:
            self.dwell_violations += 1
            self.get_logger().warning(
                f"dwell-time violation at t = {t_ns * 1e-9:.6f} s: event deferred to "
                f"t_n + min_inter_event = {self.loop.t_n + self.config.min_inter_event:.6f} s",
                throttle_duration_sec=1.0)
            self._health("dwell-time violation: event deferred", msg.header.stamp)
        bad = dec.ratio > 1.0 + self.config.certificate_tol
        if bad and not self._in_violation:
            self.certificate_violations.append((t_ns * 1e-9, dec.ratio))
            self.get_logger().warning(f"certificate violated at t = {t_ns * 1e-9:.6f} s: "
                                      f"V / bound = {dec.ratio:.6f}")
            self._health(f"certificate violated: V / bound = {dec.ratio:.6f}",
                         msg.header.stamp)
        self._in_violation = bad
        if not dec.fire:
            return
        self._control_pub.publish(control_msg(self._input_names, t_ns, dec.u))
        self._last_control_ns = t_ns
        self.published += 1
        values = {"event_index": self.loop.n, "t_n": self.loop.t_n, "V": dec.V, "W": dec.W,
                  "threshold": dec.threshold,
                  "dt_since_previous": self.loop.t_n - prev_t if self.loop.n > 0 else float("nan"),
                  "frozen": self.loop.frozen, "controls_published": self.published}
        values.update({f"u.{n}": float(v) for n, v in zip(self._input_names, dec.u)})
        self._events_pub.publish(diagnostic(msg.header.stamp, f"{self.get_name()}: event",
                                            f"event {self.loop.n}", values,
                                            DiagnosticStatus.OK))


def main(args=None) -> int:
    """Console script ``trigger_monitor``.

    Same as ``ros2 run lyapet_ros trigger_monitor --ros-args ...`` in a workspace.
    """
    return run_node("trigger_monitor", TriggerMonitor, args)


if __name__ == "__main__":
    sys.exit(main())
