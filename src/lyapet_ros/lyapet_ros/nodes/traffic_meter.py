"""traffic_meter: measures the control traffic over DDS and keeps honest books of the run.

Subscribes to ``control``, ``events``, ``state``, the plant's run records on
``/diagnostics`` (and ``sim_sync`` once the final sample is in). Controls and event records
are kept as they come (compactly: a stamp, the values and the arrival time). Every reader
takes the serialised bytes and checks their size before anything is deserialised. The state
reader is not dispatched message by message: the meter takes what it holds in one batch
every :data:`POLL_S` (and before any other message of the meter, so that the books see
everything in arrival order), each state with the time DDS received it. Each is
authenticated before anything of it is booked (a forged one never becomes an arrival
time), its values read from the plant's frame layout, and digested in batches into a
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

import math
import sys
from time import monotonic_ns as steady_ns
from time import time_ns

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from lyapet_plant_sim.core.params import node_usage
from lyapet_plant_sim.core.wire_mode import is_lean
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import (
    declare_dataclass,
    record_node_arguments,
    run_identity,
)
from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.callbacks import timer
from lyapet_plant_sim.wire.codec import (
    BadMessage,
    decode_joint_state,
    decode_raw,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import diagnostic_values
from lyapet_plant_sim.wire.peers import READY, STOP, PeerChannel
from lyapet_plant_sim.wire.signing import AuthError, JointFrames, MessageAuth, Verified
from lyapet_plant_sim.wire.status_frame import read_status_frame
from lyapet_ros.core.dds_report import MeterStats
from lyapet_ros.core.node_config import MeterConfig
from lyapet_ros.core.result import RunResult, write_json
from lyapet_ros.core.robust import declared, robust_for, with_robust
from lyapet_ros.meter.books import MeterBooks
from lyapet_ros.meter.summary import session_controls, traffic
from lyapet_ros.meter.summary_text import format_meter_summary
from lyapet_ros.nodes.monitor_params import declare_monitor, monitor_usage_groups
from lyapet_ros.ros_io.bag import McapRecorder

__all__ = ["TrafficMeter", "main"]

DIGEST_LAG = 200              # frames left undigested until the end (late sigma records)
DIGEST_BATCH = 100            # ... digested (into the books' arrays) in batches of this many
POLL_S = 0.25                 # the state reader is taken (and checked) this often


class TrafficMeter(Node):
    """The traffic-meter node (see the module docstring): the books are
    :class:`~lyapet_ros.meter.books.MeterBooks` (``books``); the node reads the wire into
    them, decides nothing about the run itself, and writes the report."""

    def __init__(self, node_name: str = "traffic_meter", **kwargs):
        super().__init__(node_name, **kwargs)
        record_node_arguments(self, kwargs.get("cli_args"), kwargs.get("parameter_overrides"))
        self.run, self.monitor_config, self.design = declare_monitor(self)
        self.config = MeterConfig(**declare_dataclass(self, MeterConfig))
        mc = self.monitor_config
        self.robust = robust_for(self.design, declared(mc), mc.strategy, mc.sampling,
                                 mc.sigma, self.run.sample_period, self.run.delay_bound,
                                 self.run.x0)
        useful = self.robust is not None and self.robust.useful
        self.books = MeterBooks(self.design, self.run.sample_period, self.run.t_end,
                                mc, self.config, self._state_of,
                                rebuild_events=is_lean(self.run.wire, "no_events"),
                                v_ult=self.robust.V_ult if useful else 0.0)
        self.auth = MessageAuth(self, self.run.auth_key_file, self.run.auth_clock_skew,
                                run_identity(self))
        self._state_names = list(self.design.model.state_names)
        self._states = JointFrames.of(self._state_names, signed=self.auth.on)
        self._controls = JointFrames.of(self.design.model.input_names, "effort", self.auth.on)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.callback_errors: dict[str, int] = {}
        self.report_written = False
        self.summary_printed = False      # (the console script's, when the run is over)
        self.states_deserialised = 0    # frames not laid out as the plant's (slow path)
        # every reader takes bytes: a message is deserialised only once its size is known
        topics.subscription(self, topics.CONTROL, self._on_control, topics.QOS_LATCHED_ALL,
                            raw=True)
        topics.subscription(self, topics.EVENTS, self._on_events, topics.QOS_LATCHED_ALL,
                            raw=True)
        # taken in batches by _drain (see subscriptions); _on_state serves an executor
        # that dispatches it all the same
        self._state_sub = topics.subscription(self, topics.STATE, self._on_state,
                                              topics.QOS_STREAM, raw=True)
        # the true states of a plant whose published states are noisy measurements
        topics.subscription(self, topics.STATE_TRUE, self._on_truth, topics.QOS_STREAM,
                            raw=True)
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
        timer(self, POLL_S, self._watch_timer, "watch timer", self._steady)
        self._settle_timer = None      # made when the final sample is in
        # signed runs: the meter tells each plant session it takes its states (ready, for
        # each copy of sample 0: the plant starts only then), and hears of conflicts
        self.peers = PeerChannel(self, self.auth, self._on_peer) if self.auth.on else None

    # -- arrivals ---------------------------------------------------------------------
    @property
    def subscriptions(self):
        """The subscriptions an executor dispatches: all but the state reader, which the
        meter takes itself in batches (:meth:`_drain`): a stream of states then costs the
        executor one timer callback per :data:`POLL_S`, not one callback per state.
        Measured, ``lyapet fleet acc_distance --vehicles 100``, two runs each, interleaved:
        0.60 and 0.35 % of samples late at 1.50-1.59 % of a core per vehicle, against 4.7
        and 2.9 % late at 1.65-1.70 % with a callback per state (and worse than that with
        a batch every 50 ms: 1000 more timer callbacks a second in a worker of 50 meters).
        Every executor asks a node for this; the reader is the node's all the same, in the
        graph and destroyed with it."""
        polled = getattr(self, "_state_sub", None)
        return (s for s in super().subscriptions if s is not polled)

    def _now(self) -> int:
        return steady_ns()          # the same CLOCK_MONOTONIC as rclpy's STEADY_TIME

    def _on_state(self, data: bytes) -> None:
        """A state dispatched on its own (by an executor that does not ask
        :attr:`subscriptions`): the states before it, then it, arrived now."""
        self._drain()
        self._take_state(self._now(), data)

    def _drain(self) -> None:
        """Take every state the reader holds, in arrival order, each with the time DDS
        received it (on the meter's steady clock; the time it is taken when DDS gives
        none), check and book them -- before any other message of the meter is handled, so
        that the books see everything in arrival order -- and digest the books' pending
        states into their arrays once there are enough."""
        sub = self._state_sub
        with sub.handle:
            take = sub.handle.take_message
            # DDS stamps a reception on CLOCK_REALTIME: moved onto the steady clock
            to_steady = steady_ns() - time_ns()
            while (got := take(JointState, True)) is not None:
                data, info = got
                received = info.get("received_timestamp") or 0
                self._take_state(received + to_steady if received else self._now(), data)
        if len(self.books.pending) >= DIGEST_LAG + DIGEST_BATCH:   # (array work per batch)
            self.books.digest(keep=DIGEST_LAG)

    def _take_state(self, now: int, data: bytes) -> None:
        """One state that arrived at ``now``: authenticated (a forged stamp never reaches the
        books, not even as an arrival time), its values decoded later in batches."""
        got = self._states.read(data)
        if got is not None:                         # the plant's frame: its values' bytes
            stamp, tag, item, body = got            # (decoded with their batch)
            v = self._authentic(topics.STATE, tag=tag, body=body) if self.auth.on else True
        else:                                       # laid out otherwise: decode it now
            msg = self._decoded(topics.STATE, data)
            v = msg is not None and self._authentic(topics.STATE, msg)
            if v:
                self.states_deserialised += 1
                stamp = time_to_ns(msg.header.stamp)
                item = msg
        if not v:
            return
        if stamp == 0 and isinstance(v, Verified):     # a plant's sample 0: say ready
            self.peers.say(READY, stamp, peer=v.session)
        final = self.books.add_state(stamp, item, now)
        if self.books.writer_left:                 # a plant is back (a restart): not over
            self._cancel_settling()
        if final:
            if self._sync_sub is None:      # keep-all: another writer's latched acks on
                self._sync_sub = topics.subscription(    # the topic (another run) cannot
                    self, topics.SYNC, self._on_sync,    # push the final one out
                    topics.QOS_LATCHED_ALL, raw=True)
            self._maybe_finish()

    def _on_truth(self, data: bytes) -> None:
        """A true state (``state_true``, lyapet's own instrumentation): authenticated, and
        booked for the verdicts only, never as traffic."""
        got = self._states.read(data)
        if got is None:                             # not the plant's frame: not used
            self.books.refuse(topics.STATE_TRUE.name, "malformed")
            return
        stamp, tag, item, body = got
        if self.auth.on and not self._authentic(topics.STATE_TRUE, tag=tag, body=body):
            return
        self.books.add_truth(stamp, item, self._now())

    def _decoded(self, topic, data: bytes):
        """The message in ``data`` if it is of a size ``topic`` carries and decodes, else
        None (counted)."""
        try:
            return decode_raw(data, topic.type, topic.max_bytes)
        except BadMessage as e:
            self.books.refuse(topic.name, e.kind)
            return None

    def _framed(self, topic, frames: JointFrames, data: bytes) -> int | None:
        """The stamp of ``data``, a frame laid out as ``frames``, when it is authentic
        (always, without a key), else None (refused and counted by :meth:`_authentic`)."""
        stamp, tag, body = frames.parts(data)
        if self.auth.on and not self._authentic(topic, tag=tag, body=body):
            return None
        return stamp

    def _authentic(self, topic, msg=None, tag: str | bytes = "", body: bytes = b""
                   ) -> Verified | bool:
        """What ``msg`` (or the message with ``tag`` and canonical ``body``) says of its
        writer when it passes authentication (True without a key), else False; a message
        that fails is counted by topic and kind (``dds.foreign``), never booked. A second
        live session with this run's key is a conflict: the run's books cannot be trusted
        (status ``failed``), and every node of the run hears of it."""
        try:
            if msg is not None:
                v = self.auth.verify(topic, msg)
            else:
                v = self.auth.verify_tag(topic, tag, body)
            return True if v is None else v
        except AuthError as e:
            text = self.auth.alarm(topic.name, e)      # news is an ERROR, once
            if e.conflict and text is not None:
                self._conflict(text)
                self.peers.stop(0, f"traffic_meter: conflict on '{topic.name}': {text}")
            return False

    def _conflict(self, text: str) -> None:
        self.books.conflict(text, self._now())
        self._settle_timer_on()                        # over within settle_timeout
        self._maybe_finish()

    def _on_peer(self, kind: str, text: str, v: Verified, stamp_ns: int) -> None:
        """A message of another node of the run: a stop ends the run's books."""
        if kind == STOP:
            self._conflict(f"stopped by session {v.session} of this run: {text}")

    def _on_control(self, data: bytes) -> None:
        self._drain()
        now = self._now()
        values = self._controls.layout.floats(data)  # the monitor's frames: read in place
        if values is not None:
            stamp = self._framed(topics.CONTROL, self._controls, data)
            if stamp is None:
                return
            if not all(map(math.isfinite, values)):
                self.books.refuse(topics.CONTROL.name, "non_finite")
                return
            u = np.array(values)
        else:
            msg = self._decoded(topics.CONTROL, data)
            if msg is None or not self._authentic(topics.CONTROL, msg):
                return
            try:
                u = decode_joint_state(msg, list(self.design.model.input_names), "effort")
            except BadMessage as e:
                self.books.refuse(topics.CONTROL.name, e.kind)
                return
            stamp = time_to_ns(msg.header.stamp)
        self.books.add_control(stamp, u, now)
        self._maybe_finish()

    def _on_events(self, data: bytes) -> None:
        self._drain()
        f = read_status_frame(data) if len(data) <= topics.EVENTS.max_bytes else None
        if f is not None:                  # read in place (what the monitor writes)
            if self.auth.on and not self._authentic(topics.EVENTS, tag=f.frame_id,
                                                    body=f.body):
                return
            statuses = [(st.name, dict(st.values)) for st in f.status]
        else:
            msg = self._decoded(topics.EVENTS, data)
            if msg is None or not self._authentic(topics.EVENTS, msg):
                return
            statuses = [(st.name, diagnostic_values(st)) for st in msg.status]
        for name, values in statuses:
            if records.record_kind(name) == records.PARAMETER:      # sigma from t on
                change = records.ParameterRecord.decode(values)
                for book in (self.books.book, self.books.truth):
                    book.sigma_from(change.t, change.sigma)
                continue
            ev = records.EventRecord.decode(values)
            self.books.add_event(ev.event_index, ev.t_n, ev.controls_published, values,
                                 self._now())
        self._maybe_finish()

    def _on_diagnostics(self, data: bytes) -> None:
        self._drain()
        msg = self._decoded(topics.DIAGNOSTICS, data)
        runs = [] if msg is None else [st for st in msg.status
                                       if records.record_kind(st.name) == records.RUN]
        if not runs or not self._authentic(topics.DIAGNOSTICS, msg):
            return                              # only the plant's run records are used
        for st in runs:
            if (rec := records.RunRecord.decode(diagnostic_values(st))) is not None:
                self.books.add_run({**rec.values(), "message": st.message,
                                    "failed": st.level == DiagnosticStatus.ERROR},
                                   self._now())
                self._settle_timer_on()
        self._maybe_finish()

    def _on_sync(self, data: bytes) -> None:
        self._drain()
        msg = self._decoded(topics.SYNC, data)
        if msg is None or not self._authentic(topics.SYNC, msg):
            return
        if time_to_ns(msg.header.stamp) >= self.books.last_sample_ns:
            self.books.final_ack(time_to_ns(msg.time_ref), self._now())
            self._settle_timer_on()
            self._maybe_finish()

    # -- settling ---------------------------------------------------------------------
    def _settle_timer_on(self) -> None:
        """The books are settling: check every 0.1 s whether the run timed out."""
        if self.books.settling_since is not None and self._settle_timer is None:
            self._settle_timer = timer(self, 0.1, self._check_settled, "settle timer",
                                       self._steady)

    def _watch_timer(self) -> None:
        """Every :data:`POLL_S`: the states the reader holds are booked, and a plant that
        went away is noticed."""
        self._drain()
        if self.books.plant_gone(self._now(), lambda: self.count_publishers(
                self._state_sub.topic_name)):
            self.get_logger().warning("the plant's states stopped before the run's final "
                                      "records arrived: the run ends incomplete unless a "
                                      "plant is back within settle_timeout = "
                                      f"{self.config.settle_timeout:g} s")
            self.books.writer_left = True      # settle from now, unless states come again
            self.books.start_settling(self._now())          # (a restarted plant)
            self._settle_timer_on()

    def _cancel_settling(self) -> None:
        if self.books.cancel_settling() and self._settle_timer is not None:
            self.destroy_timer(self._settle_timer)
            self._settle_timer = None

    def _state_of(self, item: JointState) -> np.ndarray:
        """The physical state of an authentic pending state decoded into a message (the
        plant's frames are decoded by the books, their values' bytes in one batch).

        Raises
        ------
        BadMessage
            Wrong names or size, or not finite.
        """
        return decode_joint_state(item, self._state_names, "position")

    # -- the end of the run -----------------------------------------------------------
    @property
    def complete(self) -> bool:
        """Every sample, control and event record of the run has arrived (the books)."""
        return self.books.complete()

    @property
    def status(self) -> str:
        """``complete``, ``failed`` or ``incomplete`` (the books)."""
        return self.books.status

    @property
    def finished(self) -> bool:
        """The run is over for the meter (the books)."""
        return self.books.finished

    def _check_settled(self) -> None:
        self._drain()
        if self.books.give_up(self._now()):
            self.destroy_timer(self._settle_timer)
            self.get_logger().warning("run incomplete: states, controls or event records are "
                                      f"missing {self.config.settle_timeout:g} s after the "
                                      "final sample")
            self._maybe_finish()

    def _maybe_finish(self) -> None:
        b = self.books
        if self.config.report and not self.report_written and (
                b.timed_out or b.final_control_ns != -1 and b.complete() or b.plant_failed):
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

    def stats(self) -> MeterStats:
        """Counters of what the meter received (read by the runner and written at exit)."""
        self._drain()
        b = self.books
        return MeterStats(controls=len(b.ctl_stamps), events=len(b.ev_index),
                          states=b.states_received, rejected=b.rejected,
                          complete=b.complete(), callback_errors=dict(self.callback_errors),
                          states_deserialised=self.states_deserialised,
                          auth=self.auth.stats())

    def result(self) -> RunResult:
        """The run as DDS delivered it so far: its last session, with every session's books
        in ``dds.sessions``."""
        self._drain()
        books = self.books
        books.digest()
        d, mc, book = self.design, self.monitor_config, books.book
        session = book.sessions[-1] if book.sessions else None
        ctl = session_controls(books, session)
        truth = books.verdict_book is books.truth
        # the verdicts are on the plant's true states when it sent them (the published
        # ones, the monitor's view, are measurements)
        judged = books.truth.sessions[-1] if truth else session
        t, p, V, bound = books.verdict_book.trajectory(judged)
        n, m = d.model.n_states, d.model.n_inputs
        ev_states = [books.event_states.get(s, np.full(n, np.nan)) for s, _, _ in ctl]
        recorded = (None if self.recorder is None else
                    {"path": str(self.recorder.path), "messages": self.recorder.counts})
        res = RunResult(
            source="dds", scenario=self.run.scenario, strategy=mc.strategy, model=d.model.name,
            design=d.name, sigma=mc.sigma, v_zero=mc.v_zero, t_end=self.run.t_end,
            sample_period=self.run.sample_period,
            status=books.status,
            state_names=d.model.state_names, input_names=d.model.input_names,
            event_times=np.array([s * 1e-9 for s, _, _ in ctl]),
            controls=np.array([u for _, u, _ in ctl]).reshape(len(ctl), m),
            event_states=np.array(ev_states).reshape(len(ctl), n), t=t, p=p, V=V,
            bound=bound, dds=traffic(books, session, ctl, self.run, self.auth.stats(),
                                     recorded),
            checked=None if judged is None or judged.step == 1 else (judged.states,
                                                                     judged.max_ratio),
            rate=None if judged is None or judged.rate is None else judged.rate.verdict,
            perturbation=None if not truth or session is None else {
                "verdicts_on": "state_true", "measured": {
                "max_ratio": session.max_ratio, "rate_max_ratio": (
                    None if session.rate is None else session.rate.verdict.max_ratio)}},
            v_ult=books.v_ult)
        if self.robust is None:
            return res
        return with_robust(res, self.robust, declared(mc))       # (the plant's: the runner)

    def run_over(self) -> bool:
        """Whether the run is over for the meter's console script (its books are closed:
        :attr:`finished`); the first time, the report is written and the summary ``lyapet
        run`` prints about the traffic goes to stdout."""
        if not self.books.finished:
            return False
        if self.config.report and not self.report_written:
            self.write_report()
        if not self.summary_printed:
            self.summary_printed = True
            sessions = self.books.book.sessions
            wall = (self._now() - sessions[-1].first_arrival_ns) * 1e-9 if sessions else 0.0
            print(format_meter_summary(self.result(), self.run.scenario or "(unnamed)", wall)
                  + (f"\nreport: {self.config.report}" if self.config.report else ""),
                  flush=True)
        return True


def _finish(node: TrafficMeter) -> None:
    node.close_recorder()
    if node.config.report and not node.report_written:
        node.write_report()


def main(args=None) -> int:
    """Console script ``traffic_meter``: when the run is over it prints the summary and
    writes ``report`` (also at Ctrl-C), then exits 0 unless ``exit_when_complete`` is false."""
    return run_node("traffic_meter", TrafficMeter, args,
                    done=lambda n: n.run_over() and n.monitor_config.exit_when_complete,
                    on_exit=_finish, usage=lambda: node_usage(
                        "traffic_meter", __doc__.strip(), [*monitor_usage_groups(), (
                            MeterConfig, "", "traffic_meter", None)]))


if __name__ == "__main__":
    sys.exit(main())
