"""traffic_meter: measures the control traffic over DDS and keeps honest books of the run.

Subscribes to ``control``, ``events``, ``state``, the plant's run records on
``/diagnostics`` (and ``sim_sync`` once the final sample is in). Controls and event records
are kept as they come (compactly: a stamp, the values and the arrival time). Every reader
takes the serialised bytes and checks their size before anything is deserialised. States are
authenticated on arrival (a forged one never becomes an arrival time), their values read
from the plant's frame layout, and digested in batches into a
:class:`~lyapet_ros.meter.stream_book.StreamBook`, each on its own: sessions (a plant
restart starts one), missing samples, the certificate on every state (piecewise when sigma
changed) and a trajectory of bounded size -- so the meter costs the loop next to nothing
and its memory does not grow with the run.

A session is ``complete`` when the plant's record says how many samples it published and
every one of them, every control and every event record the monitor published has
arrived; ``settle_timeout`` wall seconds after the final sample with something missing,
the run ends ``incomplete`` with the missing counts and time ranges.
"""
from __future__ import annotations

import array
import sys
from collections import OrderedDict
from time import monotonic_ns as steady_ns

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.params import node_usage
from lyapet_plant_sim.core.sampling import last_sample, sample_time, to_ns
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import declare_dataclass, record_node_arguments
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.callbacks import timer
from lyapet_plant_sim.wire.codec import (
    BadMessage,
    JointStateLayout,
    decode_joint_state,
    decode_raw,
    finite,
    header_stamp_ns,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import diagnostic_values
from lyapet_plant_sim.wire.signing import TAG_LENGTH, AuthError, MessageAuth, joint_body
from lyapet_ros.core.node_config import MeterConfig
from lyapet_ros.core.result import RunResult, write_json
from lyapet_ros.meter.stream_book import StreamBook
from lyapet_ros.meter.summary import monitor_sessions_of, session_controls, traffic
from lyapet_ros.nodes.monitor_params import declare_monitor, monitor_usage_groups
from lyapet_ros.ros_io.bag import McapRecorder

__all__ = ["TrafficMeter", "main"]

DIGEST_LAG = 200              # frames left undigested until the end (late sigma records)
RECORDS_KEPT = 10000          # event records kept whole for the report


class TrafficMeter(Node):
    """The traffic-meter node (see the module docstring)."""

    def __init__(self, node_name: str = "traffic_meter", **kwargs):
        super().__init__(node_name, **kwargs)
        record_node_arguments(self, kwargs.get("cli_args"), kwargs.get("parameter_overrides"))
        self.run, self.monitor_config, self.design = declare_monitor(self)
        self.config = MeterConfig(**declare_dataclass(self, MeterConfig))
        h = self.run.sample_period
        self.K = last_sample(self.run.t_end, h)
        self.last_sample_ns = to_ns(sample_time(self.K, h))
        mc = self.monitor_config
        self.book = StreamBook(self.design, h, mc.sigma, mc.v_zero, mc.reset_jump,
                               self.config.trajectory_points)
        self.auth = MessageAuth(self, self.run.auth_key_file, self.run.auth_clock_skew)
        self._state_names = list(self.design.model.state_names)
        self._layout = JointStateLayout(self._state_names,
                                        frame_id_length=TAG_LENGTH if self.auth.on else 0)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.callback_errors: dict[str, int] = {}
        self._init_books()
        # every reader takes bytes: a message is deserialised only once its size is known
        topics.subscription(self, topics.CONTROL, self._on_control, topics.QOS_LATCHED_ALL,
                            raw=True)
        topics.subscription(self, topics.EVENTS, self._on_events, topics.QOS_LATCHED_ALL,
                            raw=True)
        self._state_sub = topics.subscription(self, topics.STATE, self._on_state,
                                              topics.QOS_STREAM, raw=True)
        topics.subscription(self, topics.DIAGNOSTICS, self._on_diagnostics,
                            topics.reliable(100, latched=False), raw=True)
        self._sync_sub = None          # made when the last state is in (acks are latched)
        self.recorder = None
        if self.config.record:
            self.recorder = McapRecorder(self, self.config.record, [
                (topics.STATE, topics.QOS_STREAM),
                (topics.CONTROL, topics.QOS_LATCHED_HISTORY),
                (topics.EVENTS, topics.QOS_LATCHED_HISTORY),
                (topics.CLOCK, topics.QOS_STREAM)])
        timer(self, 0.25, self._digest_timer, "digest timer", self._steady)
        self._settle_timer = None      # made when the final sample is in

    def _init_books(self) -> None:
        n_u = self.design.model.n_inputs
        self.ctl_stamps, self.ctl_arrivals = array.array("q"), array.array("q")
        self.ctl_values = array.array("d")            # n_u per control
        self.n_u = n_u
        self.ev_index, self.ev_t, self.ev_published = (array.array("q"), array.array("d"),
                                                       array.array("q"))
        self.ev_arrivals = array.array("q")
        self.event_records: list[dict] = []           # the first RECORDS_KEPT, whole
        self.latency = array.array("d")               # state-to-control, wall seconds
        self.event_states: dict[int, np.ndarray] = {}
        self._ctl_set: set = set()
        self.pending: list[tuple] = []   # undigested states: (stamp, values or msg, arrival)
        self._arrival_by_stamp: OrderedDict[int, int] = OrderedDict()
        self.states_received = 0
        self._last_state_at = 0                        # steady ns of the last authentic one
        self.rejected: dict[str, dict[str, int]] = {}  # by topic and kind (content, size)
        self.conflicts: list[str] = []                 # a second live run with this key
        self.plant_runs: list[dict] = []              # the plant's run records
        self._final_control_ns: int | None = -1       # -1: final sync not seen yet
        self._final_seen_at: int | None = None
        self._writer_left = False       # settling because the state writer left
        self._last_state_seen = False
        self.timed_out = False
        self.report_written = False
        self.states_deserialised = 0    # frames not laid out as the plant's (slow path)

    # -- arrivals ---------------------------------------------------------------------
    def _now(self) -> int:
        return steady_ns()          # the same CLOCK_MONOTONIC as rclpy's STEADY_TIME

    def _on_state(self, data: bytes) -> None:
        """A state as DDS delivered it: authenticated now (a forged stamp never reaches the
        books, not even as an arrival time), decoded later in batches."""
        now = self._now()
        p = self._layout.values(data)
        if p is not None:
            stamp = header_stamp_ns(data)
            a = self._layout.offset
            if self.auth.on and not self._authentic(
                    topics.STATE, tag=self._layout.frame_id(data),
                    body=joint_body(stamp, self._state_names, data[a:a + 8 * self._layout.n])):
                return
            item = p                                # its values, read once
        else:                                       # laid out otherwise: decode it now
            msg = self._decoded(topics.STATE, data)
            if msg is None or not self._authentic(topics.STATE, msg):
                return
            self.states_deserialised += 1
            stamp = time_to_ns(msg.header.stamp)
            item = msg
        self.pending.append((stamp, item, now))
        self.states_received += 1
        self._last_state_at = now
        if self._writer_left:                      # a plant is back (a restart): not over
            self._cancel_settling()
        arrivals = self._arrival_by_stamp
        if stamp not in arrivals:
            arrivals[stamp] = now
            if len(arrivals) > 20000:
                arrivals.popitem(last=False)
        if stamp >= self.last_sample_ns:
            self._last_state_seen = True
            if self._sync_sub is None:      # keep-all: another writer's latched acks on
                self._sync_sub = topics.subscription(    # the topic (another run) cannot
                    self, topics.SYNC, self._on_sync,    # push the final one out
                    topics.QOS_LATCHED_ALL, raw=True)
            self._maybe_finish()

    def _refuse(self, topic: str, kind: str) -> None:
        """Count a message refused for its content or size (never booked)."""
        book = self.rejected.setdefault(topic, {})
        book[kind] = book.get(kind, 0) + 1

    def _decoded(self, topic, data: bytes):
        """The message in ``data`` if it is of a size ``topic`` carries and decodes, else
        None (counted)."""
        try:
            return decode_raw(data, topic.type, topic.max_bytes)
        except BadMessage as e:
            self._refuse(topic.name, e.kind)
            return None

    def _authentic(self, topic, msg=None, tag: str | bytes = "", body: bytes = b"") -> bool:
        """Whether ``msg`` (or the message with ``tag`` and canonical ``body``) passes
        authentication (always, without a key); a message that fails is counted by topic
        and kind (``dds.foreign``), never booked. A second live session with this run's
        key is a conflict: the run's books cannot be trusted (status ``failed``)."""
        try:
            if msg is not None:
                self.auth.verify(topic, msg)
            else:
                self.auth.verify_tag(topic, tag, body)
            return True
        except AuthError as e:
            text = self.auth.alarm(topic.name, e)      # news is an ERROR, once
            if e.conflict and text is not None:
                self.conflicts.append(text)
                self._start_settling()                 # over within settle_timeout
            return False

    def _on_control(self, data: bytes) -> None:
        msg = self._decoded(topics.CONTROL, data)
        if msg is None or not self._authentic(topics.CONTROL, msg):
            return
        try:
            u = decode_joint_state(msg, list(self.design.model.input_names), "effort")
        except BadMessage as e:
            self._refuse(topics.CONTROL.name, e.kind)
            return
        stamp, now = time_to_ns(msg.header.stamp), self._now()
        self.ctl_stamps.append(stamp)
        self.ctl_arrivals.append(now)
        self.ctl_values.extend(u.tolist())
        if (p := self.book.state_at(stamp)) is not None:   # digested before it came
            self.event_states.setdefault(stamp, p)
        if stamp in self._arrival_by_stamp:
            self.latency.append((now - self._arrival_by_stamp[stamp]) * 1e-9)
        self._maybe_finish()

    def _on_events(self, data: bytes) -> None:
        msg = self._decoded(topics.EVENTS, data)
        if msg is None or not self._authentic(topics.EVENTS, msg):
            return
        for st in msg.status:
            values = diagnostic_values(st)
            if st.name.endswith(": parameter"):      # sigma changed from t on
                self.book.sigma_from(float(values["t"]), float(values["sigma"]))
                continue
            self.ev_index.append(int(values.get("event_index", 0)))
            self.ev_t.append(float(values.get("t_n", "nan")))
            self.ev_published.append(int(values.get("controls_published", 0)))
            self.ev_arrivals.append(self._now())
            if len(self.event_records) < RECORDS_KEPT:
                self.event_records.append(values)
        self._maybe_finish()

    def _on_diagnostics(self, data: bytes) -> None:
        msg = self._decoded(topics.DIAGNOSTICS, data)
        runs = [] if msg is None else [st for st in msg.status if st.name.endswith(": run")]
        if not runs or not self._authentic(topics.DIAGNOSTICS, msg):
            return                              # only the plant's run records are used
        for st in runs:
            if "samples_published" in (v := diagnostic_values(st)):
                self.plant_runs.append({"session": v.get("session", ""),
                                        "samples_published": int(v["samples_published"]),
                                        "last_sample": int(v.get("last_sample", -1)),
                                        "message": st.message,
                                        "failed": st.level == DiagnosticStatus.ERROR})
                self._start_settling()
        self._maybe_finish()

    def _on_sync(self, data: bytes) -> None:
        msg = self._decoded(topics.SYNC, data)
        if msg is None or not self._authentic(topics.SYNC, msg):
            return
        if time_to_ns(msg.header.stamp) >= self.last_sample_ns:
            ref = time_to_ns(msg.time_ref)
            self._final_control_ns = None if ref < 0 else ref
            self._start_settling()
            self._maybe_finish()

    def _start_settling(self) -> None:
        """The run is over (the final acknowledgement or the plant's run record is in):
        from now on ``settle_timeout`` wall seconds to complete."""
        if self._final_seen_at is None:
            self._final_seen_at = self._now()
            self._settle_timer = timer(self, 0.1, self._check_settled, "settle timer",
                                       self._steady)

    # -- digesting states -------------------------------------------------------------
    def _digest_timer(self) -> None:
        self.digest(keep=DIGEST_LAG)
        if self._final_seen_at is not None or not self.states_received:
            return
        # the plant is gone before its final records reached us (a saturated link, a crash):
        # what is still on its way dies with its writer. Gone: no state writer in the graph,
        # or no authentic state for settle_timeout (another writer on the topic -- a flood
        # -- keeps the graph's count up; a live plant sends at least every resend_after)
        silent = self._now() - self._last_state_at > self.config.settle_timeout * 1e9
        if silent or self.count_publishers(self._state_sub.topic_name) == 0:
            self.get_logger().warning("the plant's states stopped before the run's final "
                                      "records arrived: the run ends incomplete unless a "
                                      "plant is back within settle_timeout = "
                                      f"{self.config.settle_timeout:g} s")
            self._writer_left = True      # settle from now, unless states come again
            self._start_settling()        # (a restarted plant)

    def _cancel_settling(self) -> None:
        self._writer_left = False
        if self._settle_timer is not None and not self.finished:
            self.destroy_timer(self._settle_timer)
            self._settle_timer, self._final_seen_at = None, None

    def digest(self, keep: int = 0) -> None:
        """Decode the pending states (all but the newest ``keep``) into the book; each one
        on its own (an undecodable one is counted and costs no other)."""
        n = len(self.pending) - keep
        if n <= 0:
            return
        batch, self.pending = self.pending[:n], self.pending[n:]
        stamps, P, arrivals = [], [], []
        for stamp, item, arrival in batch:
            try:
                p = self._state_of(item)
            except BadMessage as e:
                self._refuse(topics.STATE.name, e.kind)
                continue
            stamps.append(stamp)
            P.append(p)
            arrivals.append(arrival)
            if stamp in self._control_stamp_set():
                self.event_states.setdefault(stamp, p)
        if stamps:
            self.book.add(np.array(stamps, dtype=np.int64), np.array(P),
                          np.array(arrivals, dtype=np.int64))

    def _state_of(self, item) -> np.ndarray:
        """The physical state of an authentic pending state (the values read from its frame,
        or the message it was decoded into).

        Raises
        ------
        BadMessage
            Wrong names or size, or not finite.
        """
        if isinstance(item, JointState):
            return decode_joint_state(item, self._state_names, "position")
        return finite(item, "position")

    def _control_stamp_set(self) -> set:
        if len(self._ctl_set) != len(self.ctl_stamps):
            self._ctl_set = set(self.ctl_stamps)
        return self._ctl_set

    # -- the end of the run -----------------------------------------------------------
    def _published(self) -> int:
        return sum(s["published"] for s in monitor_sessions_of(self))

    @property
    def complete(self) -> bool:
        """The final sample arrived and was processed, the plant said how many samples it
        published, and every sample, control and event record of the run has arrived."""
        if self._final_control_ns == -1 or not self._last_state_seen or not self.plant_runs:
            return False
        if self._final_control_ns is not None and self._final_control_ns not in set(
                self.ctl_stamps):
            return False
        n_ctl = len(self.ctl_stamps)
        if not n_ctl == len(self.ev_index) == self._published():
            return False
        self.digest()
        s = self.book.sessions[-1] if self.book.sessions else None
        return (s is not None and s.states == self.plant_runs[-1]["samples_published"]
                and s.missing == 0 and s.first_k == 0)

    @property
    def failure(self) -> str | None:
        """Why the run failed: the plant's run record says it stopped early (an integrator
        failure, a conflict, a controller that stopped answering), or this meter saw a
        second live run with this run's key; None otherwise."""
        if self.plant_runs and self.plant_runs[-1].get("failed"):
            return f"plant_sim: {self.plant_runs[-1]['message']}"
        return self.conflicts[0] if self.conflicts else None

    @property
    def status(self) -> str:
        """``complete``, ``failed`` (see :attr:`failure`) or ``incomplete``."""
        if self.failure is not None:
            return "failed"
        return "complete" if self.complete else "incomplete"

    @property
    def finished(self) -> bool:
        """The run is over for the meter: complete, failed at the plant, or given up on
        settle_timeout after the final sample (or after a conflict)."""
        failed = bool(self.plant_runs) and self.plant_runs[-1].get("failed", False)
        return failed or self.complete or self.timed_out

    def _check_settled(self) -> None:
        if (not self.finished and self._final_seen_at is not None
                and self._now() - self._final_seen_at > self.config.settle_timeout * 1e9):
            self.timed_out = True
            self.destroy_timer(self._settle_timer)
            self.get_logger().warning("run incomplete: states, controls or event records are "
                                      f"missing {self.config.settle_timeout:g} s after the "
                                      "final sample")
            self._maybe_finish()

    def _maybe_finish(self) -> None:
        if self.config.report and not self.report_written and (
                self.timed_out or self._final_control_ns != -1 and self.complete
                or self.plant_runs and self.plant_runs[-1].get("failed")):
            self.write_report()

    def close_recorder(self) -> None:
        """Finish the MCAP file, if recording."""
        if self.recorder is not None:
            self.recorder.close()

    def write_report(self) -> None:
        """Finish the recording and write the JSON report (once)."""
        self.close_recorder()
        write_json(self.result().to_json(), self.config.report)
        self.report_written = True

    def stats(self) -> dict:
        """Counters of what the meter received (read by the runner and written at exit)."""
        return {"controls": len(self.ctl_stamps), "events": len(self.ev_index),
                "states": self.states_received, "rejected": self.rejected,
                "complete": self.complete, "callback_errors": dict(self.callback_errors),
                "states_deserialised": self.states_deserialised,
                "auth": self.auth.stats()}

    def result(self) -> RunResult:
        """The run as DDS delivered it so far: its last session, with every session's books
        in ``dds.sessions``."""
        self.digest()
        d, mc, book = self.design, self.monitor_config, self.book
        session = book.sessions[-1] if book.sessions else None
        t, p, V, bound = book.trajectory(session)
        ctl = session_controls(self, session)
        n, m = d.model.n_states, d.model.n_inputs
        ev_states = [self.event_states.get(s, np.full(n, np.nan)) for s, _, _ in ctl]
        return RunResult(
            source="dds", scenario=self.run.scenario, strategy=mc.strategy, model=d.model.name,
            design=d.name, sigma=mc.sigma, v_zero=mc.v_zero, t_end=self.run.t_end,
            sample_period=self.run.sample_period,
            status=self.status,
            state_names=d.model.state_names, input_names=d.model.input_names,
            event_times=np.array([s * 1e-9 for s, _, _ in ctl]),
            controls=np.array([u for _, u, _ in ctl]).reshape(len(ctl), m),
            event_states=np.array(ev_states).reshape(len(ctl), n), t=t, p=p, V=V,
            bound=bound, dds=traffic(self, session, ctl),
            checked=None if session is None or session.step == 1 else (session.states,
                                                                       session.max_ratio))


def _finish(node: TrafficMeter) -> None:
    node.close_recorder()
    if node.config.report and not node.report_written:
        node.write_report()


def main(args=None) -> int:
    """Console script ``traffic_meter``: writes ``report`` when the run is over or at Ctrl-C."""
    return run_node("traffic_meter", TrafficMeter, args,
                    done=lambda n: n.config.exit_when_complete and n.report_written,
                    on_exit=_finish, usage=lambda: node_usage(
                        "traffic_meter", __doc__.strip(), [*monitor_usage_groups(), (
                            MeterConfig, "", "traffic_meter", None)]))


if __name__ == "__main__":
    sys.exit(main())
