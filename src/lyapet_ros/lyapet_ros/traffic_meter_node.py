"""traffic_meter: measures the control traffic over DDS and writes the run's JSON report.

Subscribes to ``control``, ``events`` and ``state`` (and reads ``sim_sync`` only to know
when the monitor has processed the final sample). It records every message with its
stamp (sim time) and its arrival time on the steady clock, and builds the report of
:func:`lyapet_ros.report.run_report` with ``source: "dds"`` plus messages per topic,
inter-arrival times by stamp and by arrival, and state-to-control latency.
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.flow import last_sample
from lyapet_plant_sim.plant_config import PlantConfig
from lyapet_plant_sim.ros_io import (QOS_CONTROL_SUB_METER, QOS_EVENTS, QOS_STATE_METER,
                                     QOS_SYNC_METER,
                                     TOPIC_CONTROL, TOPIC_EVENTS, TOPIC_STATE, TOPIC_SYNC,
                                     BadMessage, decode_joint_state, diagnostic_values,
                                     time_to_ns, to_ns)
from lyapet_plant_sim.ros_main import run_node
from lyapet_plant_sim.ros_params import declare_dataclass

from .report import interval_stats, run_report, write_json
from .ros_design import declare_design
from .scenario import MeterConfig
from .simulate import certificate
from .traffic_stats import monitor_sessions, percentiles

__all__ = ["TrafficMeter", "main"]


class TrafficMeter(Node):
    """The traffic-meter node (see the module docstring)."""

    def __init__(self, node_name: str = "traffic_meter", **kwargs):
        super().__init__(node_name, **kwargs)
        self.monitor_config, self.design = declare_design(self)
        self.plant = PlantConfig(**declare_dataclass(
            self, PlantConfig, only=("sample_period", "t_end", "clock_mode",
                                     "real_time_factor")))
        self.config = MeterConfig(**declare_dataclass(self, MeterConfig))
        K = last_sample(self.plant.t_end, self.plant.sample_period)
        self.last_sample_ns = to_ns(K * self.plant.sample_period)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.controls: list[tuple[int, tuple, int]] = []    # stamp, u, arrival (ns)
        self.states: list[tuple[int, np.ndarray, int]] = []
        self.events: list[dict] = []
        self.rejected = 0
        self._state_arrival: dict[int, int] = {}
        self._final_control_ns: int | None = -1       # -1: final sync not seen yet
        self._last_state_seen = False
        self.report_written = False
        self.create_subscription(JointState, TOPIC_CONTROL, self._on_control,
                                 QOS_CONTROL_SUB_METER)
        self.create_subscription(DiagnosticArray, TOPIC_EVENTS, self._on_events, QOS_EVENTS)
        self.create_subscription(JointState, TOPIC_STATE, self._on_state, QOS_STATE_METER)
        # sim_sync acknowledges every lockstep sample; the meter needs only the final one,
        # so it subscribes when the last state has arrived (the acks are latched, last 10)
        self._sync_sub = None
        self.recorder = None
        if self.config.record:
            from rosgraph_msgs.msg import Clock as ClockMsg
            from rclpy.qos import QoSProfile, ReliabilityPolicy

            from .recorder import McapRecorder
            self.recorder = McapRecorder(self, self.config.record, [
                (TOPIC_STATE, JointState, QOS_STATE_METER),
                (TOPIC_CONTROL, JointState, QOS_CONTROL_SUB_METER),
                (TOPIC_EVENTS, DiagnosticArray, QOS_EVENTS),
                ("/clock", ClockMsg, QoSProfile(depth=1000,
                                                reliability=ReliabilityPolicy.BEST_EFFORT))])

    def close_recorder(self) -> None:
        """Finish the MCAP file, if recording."""
        if self.recorder is not None:
            self.recorder.close()

    def _now(self) -> int:
        return self._steady.now().nanoseconds

    def _decode(self, msg: JointState, names, field: str):
        """(stamp ns, values, arrival ns), or None for a malformed message (counted)."""
        try:
            values = decode_joint_state(msg, names, field)
        except BadMessage:
            self.rejected += 1
            return None
        return time_to_ns(msg.header.stamp), values, self._now()

    def _on_control(self, msg: JointState) -> None:
        got = self._decode(msg, self.design.model.input_names, "effort")
        if got is None:
            return
        stamp, u, now = got
        self.controls.append((stamp, tuple(u), now))
        self._maybe_finish()

    def _on_events(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.events.append(diagnostic_values(st))
        self._maybe_finish()

    def _on_state(self, msg: JointState) -> None:
        got = self._decode(msg, self.design.model.state_names, "position")
        if got is None:
            return
        stamp, _, now = got
        self.states.append(got)
        self._state_arrival.setdefault(stamp, now)
        if stamp >= self.last_sample_ns:
            self._last_state_seen = True
            if self._sync_sub is None:
                self._sync_sub = self.create_subscription(TimeReference, TOPIC_SYNC,
                                                          self._on_sync, QOS_SYNC_METER)
            self._maybe_finish()

    def _on_sync(self, msg: TimeReference) -> None:
        if time_to_ns(msg.header.stamp) >= self.last_sample_ns:
            ref = time_to_ns(msg.time_ref)
            self._final_control_ns = None if ref < 0 else ref
            self._maybe_finish()

    @property
    def complete(self) -> bool:
        """The final sample arrived and was processed, and every control and event record
        of the run has arrived."""
        if self._final_control_ns == -1 or not self._last_state_seen:
            return False
        stamps = {c[0] for c in self.controls}
        last_ok = self._final_control_ns is None or self._final_control_ns in stamps
        return last_ok and len(self.controls) == len(self.events)

    def _maybe_finish(self) -> None:
        if self.config.report and not self.report_written and self.complete:
            self.close_recorder()
            write_json(self.report(), self.config.report)
            self.report_written = True

    def report(self) -> dict:
        """The JSON report of what DDS delivered so far."""
        d, mc = self.design, self.monitor_config
        ctrl = sorted(self.controls)
        states = sorted(self.states, key=lambda s: s[0])
        ev_t = [c[0] * 1e-9 for c in ctrl]
        t = np.array([s[0] * 1e-9 for s in states])
        p = np.array([s[1] for s in states]).reshape(len(states), d.model.n_states)
        V, bound = certificate(d, mc.sigma, t, p)
        rep = run_report(
            scenario=self.config.scenario, strategy=mc.strategy, source="dds",
            model=d.model.name, design=d.name, sigma=mc.sigma, t_end=self.plant.t_end,
            sample_period=self.plant.sample_period,
            status="complete" if self.complete else "incomplete",
            state_names=d.model.state_names, input_names=d.model.input_names,
            event_times=ev_t, controls=np.array([c[1] for c in ctrl]), t=t, p=p, V=V,
            bound=bound, v_zero=mc.v_zero)
        latency = [(a - self._state_arrival[s]) * 1e-9 for s, _, a in ctrl
                   if s in self._state_arrival]
        arrivals = [s[2] for s in self.states]
        span = (max(arrivals) - min(arrivals)) * 1e-9 if len(arrivals) > 1 else 0.0
        sessions = monitor_sessions(self.events)
        published = sum(x["published"] for x in sessions)
        rep.update({
            "clock_mode": self.plant.clock_mode,
            "real_time_factor": self.plant.real_time_factor,
            "messages": {"control": len(ctrl), "events": len(self.events),
                         "state": len(states), "rejected": self.rejected},
            "monitor_published": published,
            "monitor_sessions": sessions,
            "tally_complete": len(ctrl) == published == len(self.events),
            "inter_arrival": {"by_stamp_sim_s": rep["inter_event"],
                              "by_arrival_wall_s": interval_stats([c[2] * 1e-9 for c in ctrl])},
            "latency_wall_s": percentiles(latency),
            # the loop's own pace: first to last state arrival (no discovery, no start-up)
            "loop_samples_per_wall_s": (len(arrivals) - 1) / span if span > 0 else None,
            "event_records": self.events,
            "recorded": (None if self.recorder is None else
                         {"path": str(self.recorder.path), "messages": self.recorder.counts}),
        })
        return rep


def _finish(node: "TrafficMeter") -> None:
    node.close_recorder()
    if node.config.report and not node.report_written:
        write_json(node.report(), node.config.report)


def main(args=None) -> int:
    """Console script ``traffic_meter``: writes ``report`` when complete or at Ctrl-C."""
    return run_node("traffic_meter", TrafficMeter, args,
                    done=lambda n: n.config.exit_when_complete and n.report_written,
                    on_exit=_finish)


if __name__ == "__main__":
    sys.exit(main())
