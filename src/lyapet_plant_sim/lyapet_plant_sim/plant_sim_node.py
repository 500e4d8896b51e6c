"""plant_sim: integrates a plant model under the last received control and publishes state.

A thin adapter over :class:`lyapet_plant_sim.flow.ZohPropagator`. Sample ``k`` has sim
time ``t_k = k h`` and is published on ``state`` (sensor_msgs/JointState) after
``/clock``. In ``lockstep`` mode the plant publishes sample ``k + 1`` only once the
monitor has acknowledged sample ``k`` on ``sim_sync`` and any control it fired from
sample ``k`` has arrived; that control then acts on ``[t_k, t_{k+1})``, exactly as in
the offline sampled simulator. In ``realtime`` mode samples follow the steady clock
scaled by ``real_time_factor`` and a control acts from the sim time it arrives.
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, TimeReference

from .flow import ZohPropagator, last_sample
from .models import get_model
from .params import ParameterError
from .plant_config import PlantConfig
from .ros_io import (QOS_CONTROL_SUB_PLANT, QOS_STATE, QOS_SYNC, TOPIC_CONTROL, TOPIC_STATE,
                     TOPIC_SYNC, BadMessage, decode_joint_state, diagnostic, health,
                     ns_to_time, state_msg, time_to_ns, to_ns)
from .ros_main import run_node
from .ros_params import declare_dataclass

__all__ = ["PlantSim", "main"]


class PlantSim(Node):
    """The plant-simulator node (see the module docstring).

    Parameters
    ----------
    node_name : str
        Node name (default ``plant_sim``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    ParameterError
        For an invalid parameter (named, with its allowed range).
    """

    def __init__(self, node_name: str = "plant_sim", **kwargs):
        super().__init__(node_name, **kwargs)
        self.config = PlantConfig(**declare_dataclass(self, PlantConfig))
        self.model = get_model(self.config.model)
        mvals = declare_dataclass(self, self.model.params_type, prefix="model_params.")
        self.model_params = self.model.make_params(mvals)
        if not self.config.x0:
            raise ParameterError("x0", [], f"{self.model.n_states} finite numbers "
                                 f"({', '.join(self.model.state_names)})")
        x0 = self.model.check_state(self.config.x0, "x0")
        m = self.model.n_inputs
        for name in ("u_min", "u_max"):
            lim = getattr(self.config, name)
            if lim and len(lim) != m:
                raise ParameterError(name, list(lim), f"empty or {m} numbers "
                                     f"({', '.join(self.model.input_names)})")
        self._u_lo = np.array(self.config.u_min or [-np.inf] * m)
        self._u_hi = np.array(self.config.u_max or [np.inf] * m)
        if np.any(self._u_lo > self._u_hi):
            raise ParameterError("u_min", list(self.config.u_min), "u_min <= u_max")
        self.prop = ZohPropagator(self.model, self.model_params)
        h = self.config.sample_period
        self.K = last_sample(self.config.t_end, h)
        if self.K < 1:
            raise ParameterError("sample_period", h, f"at most t_end = {self.config.t_end}")

        self.k = -1                       # index of the last published sample
        self.p = x0                       # state at sample k
        self.u = np.zeros(self.model.n_inputs)
        self.flow = self.prop.flow(x0, self.u, 0.0)
        self._k_flow = 0                  # sample at which the current flow starts
        self.done = False
        self.samples_published = 0
        self.controls_applied = 0
        self.controls_rejected: dict[str, int] = {}
        self.controls_held = 0            # held until the graph named their writer
        self.control_lags: list[float] = []   # realtime: sim time a control came late
        self.resends = 0
        self._acked_ns = -1               # last sample acknowledged on sim_sync
        self._needed_ns = -1              # stamp of the control that must be applied first
        self._applied_ns = -1             # stamp of the control applied last while running
        self.rogue_publishers: set[str] = set()
        self._last_progress = 0           # steady ns of the last sample or ack

        self._state_pub = self.create_publisher(JointState, TOPIC_STATE, QOS_STATE)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._state_msg = state_msg(self.model.state_names, 0, x0)   # reused per sample
        self._clock_msg = ClockMsg()
        self._clock_pub = (self.create_publisher(ClockMsg, "/clock", 10)
                           if self.config.publish_clock else None)
        self._control_sub = self.create_subscription(JointState, TOPIC_CONTROL,
                                                     self._on_control, QOS_CONTROL_SUB_PLANT)
        self._sync_sub = None
        if self.config.clock_mode == "lockstep":
            self._sync_sub = self.create_subscription(TimeReference, TOPIC_SYNC, self._on_sync,
                                                      QOS_SYNC)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall_k = 0                  # steady-clock ns when sample k went out
        self._ready_ticks = 0
        self._tick = None
        self._start_timer = self.create_timer(0.01, self._try_start, clock=self._steady)
        self._unidentified: JointState | None = None   # a control held for the graph
        self._held_since = 0              # steady ns when the held control first arrived
        self.create_timer(0.25, self._check_stall, clock=self._steady)

    # -- time ------------------------------------------------------------------------
    def t_of(self, k: int) -> float:
        """Sim time of sample ``k`` (the same float the offline simulator uses)."""
        return k * self.config.sample_period

    def _now_sim(self) -> float:
        """Realtime mode: sim time now, from the wall time since the last sample went out."""
        wall = (self._steady.now().nanoseconds - self._wall_k) * 1e-9
        return self.t_of(self.k) + wall * self.config.real_time_factor

    # -- start and samples --------------------------------------------------------------
    def _try_start(self) -> None:
        ready = self._state_pub.get_subscription_count() >= self.config.wait_for_subscribers
        if self._sync_sub is not None:
            ready = ready and self.count_publishers(self._sync_sub.topic_name) >= 1
            # a controller is matched, so its latched last control (if any) is on its way
            ready = ready and self._control_sub.get_publisher_count() >= 1
        self._ready_ticks = self._ready_ticks + 1 if ready else 0
        if self._ready_ticks < 3:          # ready for ~20 ms: a latched control has landed
            return
        self._start_timer.cancel()
        self._publish(0)
        if self.config.clock_mode == "realtime":
            period = self.config.sample_period / self.config.real_time_factor
            self._tick = self.create_timer(period, self._on_tick, clock=self._steady)

    def _publish(self, k: int) -> None:
        t = self.t_of(k)
        if k > 0:
            # lockstep flows start on a sample: ask by integer offset, as the offline
            # simulator does; realtime flows may start between samples
            self.p = (self.flow.sample(k - self._k_flow, self.config.sample_period)
                      if self._k_flow is not None else self.flow.state_at(t))
        self.k = k
        t_ns = to_ns(t)
        stamp = ns_to_time(t_ns)
        if self._clock_pub is not None:
            self._clock_msg.clock = stamp
            self._clock_pub.publish(self._clock_msg)
        self._state_msg.header.stamp = stamp
        self._state_msg.position = self.p.tolist()
        self._state_pub.publish(self._state_msg)
        self._wall_k = self._last_progress = self._steady.now().nanoseconds
        self.samples_published += 1

    def _finish_or_next(self) -> None:
        if self.k >= self.K:
            self.done = True
            if self._tick is not None:
                self._tick.cancel()
        else:
            self._publish(self.k + 1)

    def _on_tick(self) -> None:
        if not self.done:
            self._finish_or_next()

    # -- lockstep handshake ---------------------------------------------------------------
    def _check_stall(self) -> None:
        """Retry a control held until the graph names its writer; in lockstep, when no
        acknowledgement came for ``resend_after`` s (a monitor restarting, a lost message),
        publish the current sample again. Monitors reject the duplicate stamp as stale but
        acknowledge it; a fresh monitor takes it as its first sample."""
        if self._unidentified is not None:
            msg, self._unidentified = self._unidentified, None
            self._on_control(msg, retry=True)
        if self.done or self.k < 0 or self._sync_sub is None:
            return
        idle = (self._steady.now().nanoseconds - self._last_progress) * 1e-9
        if idle >= self.config.resend_after:
            self.resends += 1
            self.get_logger().warning(f"no acknowledgement of sample {self.k} for {idle:.1f} "
                                      f"s: publishing it again", throttle_duration_sec=5.0)
            self._last_progress = self._steady.now().nanoseconds
            self._state_pub.publish(self._state_msg)

    def _on_sync(self, msg: TimeReference) -> None:
        self._acked_ns = time_to_ns(msg.header.stamp)
        self._needed_ns = time_to_ns(msg.time_ref)
        self._last_progress = self._steady.now().nanoseconds
        self._maybe_advance()

    def _maybe_advance(self) -> None:
        if self.done or self.k < 0:
            return
        t_ns = to_ns(self.t_of(self.k))
        if self._acked_ns != t_ns:
            return                        # the monitor has not processed sample k yet
        if self._applied_ns < self._needed_ns <= t_ns:
            return                        # a control for this sample is on its way
        self._finish_or_next()

    # -- control ----------------------------------------------------------------------
    def _reject(self, kind: str, detail: str) -> None:
        """Count and report a refused control (WARN log, rate-limited, and one WARN status
        on /diagnostics with every counter); the last valid control stays in force."""
        self.controls_rejected[kind] = self.controls_rejected.get(kind, 0) + 1
        self.get_logger().warning(f"control rejected ({kind}), holding the last valid one: "
                                  f"{detail}", throttle_duration_sec=1.0)
        self._diag_pub.publish(health(
            ns_to_time(to_ns(self.t_of(max(self.k, 0)))), self.get_name(),
            f"control rejected: {kind}", self.controls_rejected,
            {"samples_published": self.samples_published,
             "controls_applied": self.controls_applied, "controls_held": self.controls_held,
             "resends": self.resends, "u": ", ".join(f"{v!r}" for v in self.u.tolist())}))

    def _foreign_publishers(self) -> tuple[set[str], bool]:
        """Nodes other than the configured controller publishing on the control topic, and
        whether some writer is not yet identified: discovery knows the endpoint before the
        node's name arrives, and the subscription may have matched a writer (DDS matching)
        that the graph does not list yet."""
        if not self.config.controller:
            return set(), False
        infos = self.get_publishers_info_by_topic(self._control_sub.topic_name)
        unknown = (any(i.node_name == "_NODE_NAME_UNKNOWN_" for i in infos)
                   or self._control_sub.get_publisher_count() > len(infos))
        return ({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos
                 if i.node_name not in (self.config.controller, "_NODE_NAME_UNKNOWN_")},
                unknown)

    def _on_control(self, msg: JointState, retry: bool = False) -> None:
        try:
            u = decode_joint_state(msg, self.model.input_names, "effort")
            if np.any(u < self._u_lo) or np.any(u > self._u_hi):
                raise BadMessage("out_of_limits", f"u = {u.tolist()} outside "
                                 f"[{self._u_lo.tolist()}, {self._u_hi.tolist()}]")
            rogue, unknown = self._foreign_publishers()
            if unknown and not rogue:
                # held, not dropped: retried on the next timer tick once the graph has
                # the writer's node name (a newer control replaces it)
                self._unidentified = msg
                now = self._steady.now().nanoseconds
                if not retry:
                    self.controls_held += 1
                    self._held_since = now
                elif now - self._held_since > 2e9:
                    self.get_logger().warning(
                        "control held for more than 2 s: a writer on the control topic is "
                        "still not named in the ROS graph (a non-ROS DDS writer?)",
                        throttle_duration_sec=5.0)
                return
            if rogue:
                # rclpy on Jazzy gives no publisher GID per message, so a message cannot be
                # attributed: while another writer is on the topic no control is trusted
                if not rogue <= self.rogue_publishers:
                    text = (f"second publisher(s) {sorted(rogue)} on the control topic: "
                            f"ignoring control messages while they are there")
                    self.get_logger().error(text)
                    self._diag_pub.publish(diagnostic(
                        msg.header.stamp, f"{self.get_name()}: control writer", text,
                        {"allowed": self.config.controller, "foreign": ",".join(sorted(rogue))},
                        DiagnosticStatus.ERROR))
                self.rogue_publishers |= rogue
                raise BadMessage("foreign_publisher", f"publishers {sorted(rogue)}")
        except BadMessage as e:
            self._reject(e.kind, str(e))
            return
        s_ns = time_to_ns(msg.header.stamp)
        if self.k >= 0 and s_ns > to_ns(self.t_of(self.k + 1)):
            # stamped after the next sample: a latched control of an earlier run
            self._reject("future_stamp", f"stamp {s_ns * 1e-9:.3f} s at sim time "
                         f"{self.t_of(self.k):.3f} s")
            return
        if self.config.clock_mode == "lockstep":
            t0 = self.t_of(max(self.k, 0))
            x_from = self.p                # the control acts from the current sample
            self._k_flow = max(self.k, 0)
        else:
            self._k_flow = None
            nxt = self.t_of(self.k + 1)
            t0 = min(max(self._now_sim(), self.flow.t0), nxt) if self.k >= 0 else 0.0
            x_from = self.flow.state_at(t0)
            self.control_lags.append(t0 - s_ns * 1e-9)
        self.u = u
        self.flow = self.prop.flow(x_from, u, t0)
        if self.k >= 0 and s_ns <= to_ns(self.t_of(self.k)):
            self._applied_ns = max(self._applied_ns, s_ns)   # (a latched control of an
        self.controls_applied += 1                           # earlier run does not count)
        if self.config.clock_mode == "lockstep":
            self._maybe_advance()


def main(args=None) -> int:
    """Console script ``plant_sim`` (``ros2 run lyapet_plant_sim plant_sim --ros-args ...``)."""
    return run_node("plant_sim", PlantSim, args,
                    done=lambda n: n.done)


if __name__ == "__main__":
    sys.exit(main())
