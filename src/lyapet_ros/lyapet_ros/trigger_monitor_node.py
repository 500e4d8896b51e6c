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

import math
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.params import ParameterError
from lyapet_plant_sim.plant_config import PlantConfig
from lyapet_plant_sim.ros_io import (QOS_CONTROL_PUB, QOS_EVENTS, QOS_STATE, QOS_SYNC,
                                     TOPIC_CONTROL, TOPIC_EVENTS, TOPIC_STATE, TOPIC_SYNC,
                                     BadMessage, control_msg, decode_joint_state, diagnostic,
                                     ns_to_time, sync_msg, time_to_ns, to_ns)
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
        self._final_ns = to_ns(math.floor(plant.t_end / plant.sample_period + 1e-9)
                               * plant.sample_period)
        self.loop = initial_state()
        self.published = 0
        self.samples = 0
        self.rejected: dict[str, int] = {}
        self._last_ns: int | None = None
        self._last_control_ns: int | None = None
        self._state_names = self.design.model.state_names
        self._input_names = self.design.model.input_names

        self._control_pub = self.create_publisher(JointState, TOPIC_CONTROL, QOS_CONTROL_PUB)
        self._events_pub = self.create_publisher(DiagnosticArray, TOPIC_EVENTS, QOS_EVENTS)
        self._sync_pub = self.create_publisher(TimeReference, TOPIC_SYNC, QOS_SYNC)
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

    def _reject(self, kind: str, detail: str) -> None:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        self.get_logger().warning(f"state sample rejected ({kind}): {detail}; no control "
                                  f"computed from it", throttle_duration_sec=1.0)

    def _on_state(self, msg: JointState) -> None:
        t_ns = time_to_ns(msg.header.stamp)
        try:
            p = decode_joint_state(msg, self._state_names, "position")
            if self._last_ns is not None and t_ns <= self._last_ns:
                raise BadMessage("stale", f"stamp {t_ns} ns is not after {self._last_ns} ns")
        except BadMessage as e:
            self._reject(e.kind, str(e))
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
    """Console script ``trigger_monitor`` (``ros2 run lyapet_ros trigger_monitor --ros-args ...``)."""
    rclpy.init(args=args)
    node = None
    try:
        node = TriggerMonitor()
        rclpy.spin(node)
    except ParameterError as e:
        print(f"trigger_monitor: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
