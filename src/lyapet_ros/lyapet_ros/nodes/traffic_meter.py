"""traffic_meter: measures the control traffic over DDS and builds the run's result.

Subscribes to ``control``, ``events`` and ``state`` (and reads ``sim_sync`` only to know
when the monitor has processed the final sample). It records every message with its
stamp (sim time) and its arrival time on the steady clock -- the states as the serialised
bytes DDS delivered, with only their stamp read on arrival, so that the meter costs the
loop next to nothing and holds a state in about a hundred bytes -- and builds a
:class:`~lyapet_ros.result.RunResult` with ``source: "dds"`` whose ``dds`` section has the
messages per topic, the tally (published = received = event records), inter-arrival times
by stamp and by arrival, and the state-to-control latency. The run is over when every
control and event record is in (``complete``) or ``settle_timeout`` wall seconds after the
final sample with something missing (``incomplete``, with the missing counts).
"""
from __future__ import annotations

import sys
from time import monotonic_ns as steady_ns

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.ros import topics
from lyapet_plant_sim.ros.codec import BadMessage, decode_joint_state, header_stamp_ns, time_to_ns
from lyapet_plant_sim.ros.diagnostics import diagnostic_values
from lyapet_plant_sim.ros.main import run_node
from lyapet_plant_sim.ros.parameters import declare_dataclass
from lyapet_plant_sim.sampling import last_sample, sample_time, to_ns

from ..config import MeterConfig
from ..result import RunResult, certificate, interval_stats, write_json
from ..tools.mcap_recorder import McapRecorder
from ..traffic_stats import monitor_sessions, percentiles
from .monitor_params import declare_monitor

__all__ = ["TrafficMeter", "main"]


class TrafficMeter(Node):
    """The traffic-meter node (see the module docstring)."""

    def __init__(self, node_name: str = "traffic_meter", **kwargs):
        super().__init__(node_name, **kwargs)
        self.run, self.monitor_config, self.design = declare_monitor(self)
        self.config = MeterConfig(**declare_dataclass(self, MeterConfig))
        h = self.run.sample_period
        self.last_sample_ns = to_ns(sample_time(last_sample(self.run.t_end, h), h))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.controls: list[tuple[int, tuple, int]] = []    # stamp, u, arrival (ns)
        self.states: list[tuple[int, bytes, int]] = []      # stamp, CDR bytes, arrival
        self.events: list[dict] = []
        self.rejected = 0
        self._decoded: list[tuple[int, np.ndarray, int]] = []   # valid states, decoded
        self._n_decoded = 0                                 # frames decoded so far
        self._final_control_ns: int | None = -1       # -1: final sync not seen yet
        self._final_seen_at: int | None = None         # steady ns of the final sync
        self._last_state_seen = False
        self.timed_out = False
        self.report_written = False
        topics.subscription(self, topics.CONTROL, self._on_control, topics.QOS_LATCHED_HISTORY)
        topics.subscription(self, topics.EVENTS, self._on_events, topics.QOS_LATCHED_HISTORY)
        topics.subscription(self, topics.STATE, self._on_state, topics.QOS_STREAM,
                            raw=True)
        # sim_sync acknowledges every lockstep sample; the meter needs only the final one,
        # so it subscribes when the last state has arrived (the acks are latched, last 10)
        self._sync_sub = None
        self.recorder = None
        if self.config.record:
            self.recorder = McapRecorder(self, self.config.record, [
                (topics.STATE, topics.QOS_STREAM),
                (topics.CONTROL, topics.QOS_LATCHED_HISTORY),
                (topics.EVENTS, topics.QOS_LATCHED_HISTORY),
                (topics.CLOCK, topics.QOS_STREAM)])
        self._settle_timer = None      # made when the final sample is in

    def close_recorder(self) -> None:
        """Finish the MCAP file, if recording."""
        if self.recorder is not None:
            self.recorder.close()

    def _now(self) -> int:
        return steady_ns()          # the same CLOCK_MONOTONIC as rclpy's STEADY_TIME

    def _decode(self, msg: JointState, names, field: str):
        """(stamp ns, values, arrival ns), or None for a malformed message (counted)."""
        try:
            values = decode_joint_state(msg, names, field)
        except BadMessage:
            self.rejected += 1
            return None
        return time_to_ns(msg.header.stamp), values, self._now()

    def _on_control(self, msg: JointState) -> None:
        got = self._decode(msg, list(self.design.model.input_names), "effort")
        if got is not None:
            self.controls.append((got[0], tuple(got[1]), got[2]))
            self._maybe_finish()

    def _on_events(self, msg: DiagnosticArray) -> None:
        self.events.extend(diagnostic_values(st) for st in msg.status)
        self._maybe_finish()

    def _on_state(self, data: bytes) -> None:
        now = self._now()
        stamp = header_stamp_ns(data)
        if stamp is None:                           # not little-endian CDR: decode it all
            stamp = time_to_ns(deserialize_message(data, JointState).header.stamp)
        self.states.append((stamp, data, now))
        if stamp >= self.last_sample_ns:
            self._last_state_seen = True
            if self._sync_sub is None:
                self._sync_sub = topics.subscription(self, topics.SYNC, self._on_sync)
            self._maybe_finish()

    def _on_sync(self, msg: TimeReference) -> None:
        if time_to_ns(msg.header.stamp) >= self.last_sample_ns:
            ref = time_to_ns(msg.time_ref)
            self._final_control_ns = None if ref < 0 else ref
            if self._final_seen_at is None:
                self._final_seen_at = self._now()
                self._settle_timer = self.create_timer(0.1, self._check_settled,
                                                       clock=self._steady)
            self._maybe_finish()

    def _published(self) -> int:
        return sum(s["published"] for s in monitor_sessions(self.events))

    @property
    def complete(self) -> bool:
        """The final sample arrived and was processed, and every control and event record
        the monitor published has arrived."""
        if self._final_control_ns == -1 or not self._last_state_seen:
            return False
        last_ok = (self._final_control_ns is None
                   or self._final_control_ns in {c[0] for c in self.controls})
        return last_ok and len(self.controls) == len(self.events) == self._published()

    @property
    def finished(self) -> bool:
        """The run is over for the meter: complete, or given up on after settle_timeout."""
        return self.complete or self.timed_out

    def _check_settled(self) -> None:
        if (not self.finished and self._final_seen_at is not None
                and self._now() - self._final_seen_at > self.config.settle_timeout * 1e9):
            self.timed_out = True
            self.destroy_timer(self._settle_timer)
            self.get_logger().warning("run incomplete: controls or event records are missing "
                                      f"{self.config.settle_timeout:g} s after the final sample")
            self._maybe_finish()

    def _maybe_finish(self) -> None:
        if self.config.report and not self.report_written and self.finished:
            self.write_report()

    def write_report(self) -> None:
        """Finish the recording and write the JSON report (once)."""
        self.close_recorder()
        write_json(self.result().to_json(), self.config.report)
        self.report_written = True

    def stats(self) -> dict:
        """Counters of what the meter received (read by the runner and written at exit)."""
        return {"controls": len(self.controls), "events": len(self.events),
                "states": len(self.states), "rejected": self.rejected,
                "complete": self.complete}

    def decoded_states(self) -> list[tuple[int, np.ndarray, int]]:
        """(stamp ns, state, arrival ns) of every valid state received so far, in arrival
        order; each frame is decoded once (an invalid one is counted as rejected)."""
        names = list(self.design.model.state_names)
        for _, data, arrival in self.states[self._n_decoded:]:
            msg = deserialize_message(data, JointState)
            try:
                p = decode_joint_state(msg, names, "position")
            except BadMessage:
                self.rejected += 1
            else:
                self._decoded.append((time_to_ns(msg.header.stamp), p, arrival))
        self._n_decoded = len(self.states)
        return self._decoded

    def result(self) -> RunResult:
        """The run as DDS delivered it so far."""
        d, mc = self.design, self.monitor_config
        ctrl = sorted(self.controls)
        states = sorted(self.decoded_states(), key=lambda s: s[0])
        t = np.array([s[0] * 1e-9 for s in states])
        p = np.array([s[1] for s in states]).reshape(len(states), d.model.n_states)
        V, bound = certificate(d, mc.sigma, t, p)
        by_stamp = {s[0]: s[1] for s in states}
        ev_states = [by_stamp.get(c[0], np.full(d.model.n_states, np.nan)) for c in ctrl]
        return RunResult(
            source="dds", scenario=self.run.scenario, strategy=mc.strategy, model=d.model.name,
            design=d.name, sigma=mc.sigma, v_zero=mc.v_zero, t_end=self.run.t_end,
            sample_period=self.run.sample_period,
            status="complete" if self.complete else "incomplete",
            state_names=d.model.state_names, input_names=d.model.input_names,
            event_times=np.array([c[0] * 1e-9 for c in ctrl]),
            controls=np.array([c[1] for c in ctrl]).reshape(len(ctrl), d.model.n_inputs),
            event_states=np.array(ev_states).reshape(len(ctrl), d.model.n_states), t=t, p=p,
            V=V, bound=bound, dds=self._traffic(ctrl))

    def _traffic(self, ctrl: list) -> dict:
        first_arrival: dict[int, int] = {}
        for stamp, _, arrival in self._decoded:
            first_arrival.setdefault(stamp, arrival)
        latency = [(a - first_arrival[s]) * 1e-9 for s, _, a in ctrl if s in first_arrival]
        arrivals = [s[2] for s in self._decoded]
        span = (max(arrivals) - min(arrivals)) * 1e-9 if len(arrivals) > 1 else 0.0
        sessions = monitor_sessions(self.events)
        published = sum(x["published"] for x in sessions)
        return {
            "clock_mode": self.run.clock_mode, "real_time_factor": self.run.real_time_factor,
            "messages": {"control": len(ctrl), "events": len(self.events),
                         "state": len(self._decoded), "rejected": self.rejected},
            "monitor_published": published, "monitor_sessions": sessions,
            "tally_complete": len(ctrl) == published == len(self.events),
            "missing": {"controls": max(published - len(ctrl), 0),
                        "events": max(published - len(self.events), 0)},
            "inter_arrival": {"by_stamp_sim_s": interval_stats([c[0] * 1e-9 for c in ctrl]),
                              "by_arrival_wall_s": interval_stats([c[2] * 1e-9 for c in ctrl])},
            "latency_wall_s": percentiles(latency),
            # the loop's own pace: first to last state arrival (no discovery, no start-up)
            "loop_samples_per_wall_s": (len(arrivals) - 1) / span if span > 0 else None,
            "event_records": self.events,
            "recorded": (None if self.recorder is None else
                         {"path": str(self.recorder.path), "messages": self.recorder.counts}),
            "nodes": {}, "processes": None, "wall_time_s": None,
        }


def _finish(node: TrafficMeter) -> None:
    node.close_recorder()
    if node.config.report and not node.report_written:
        node.write_report()


def main(args=None) -> int:
    """Console script ``traffic_meter``: writes ``report`` when the run is over or at Ctrl-C."""
    return run_node("traffic_meter", TrafficMeter, args,
                    done=lambda n: n.config.exit_when_complete and n.report_written,
                    on_exit=_finish)


if __name__ == "__main__":
    sys.exit(main())
