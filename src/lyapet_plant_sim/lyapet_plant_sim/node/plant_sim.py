"""plant_sim: integrates a plant model under the last received control and publishes state.

A thin adapter over :mod:`lyapet_plant_sim.core.plant_loop`. Sample ``k`` has sim time
``t_k = k h`` and is published on ``state`` (sensor_msgs/JointState) after ``/clock``. In
``lockstep`` mode the plant publishes sample ``k + 1`` only once the monitor has
acknowledged sample ``k`` on ``sim_sync`` and any control it fired from sample ``k`` has
arrived; that control then acts on ``[t_k, t_{k+1})``, exactly as in the offline sampled
simulator. In ``realtime`` mode samples follow the steady clock scaled by
``real_time_factor`` and a control acts from the sim time it arrives.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Callable
from functools import cached_property
from time import monotonic_ns as steady_ns

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import TimeReference

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import IntegrationError, ZohPropagator
from lyapet_plant_sim.core.models import MODELS
from lyapet_plant_sim.core.params import node_usage
from lyapet_plant_sim.core.perturbation import Perturbation
from lyapet_plant_sim.core.plant_loop import (
    ControlGate,
    LockstepHandshake,
    Pace,
    SampledPlant,
    Writers,
)
from lyapet_plant_sim.core.plant_watch import (
    START_RESEND_S,
    CachedWriters,
    HeldControl,
    PlantCounts,
    PlantStats,
    PlantWatch,
)
from lyapet_plant_sim.core.playout import TIME_EPS, playout_delay
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig
from lyapet_plant_sim.core.sampling import last_sample, sample_time, to_ns
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import (
    declare_dataclass,
    declare_run,
    record_node_arguments,
    run_identity,
)
from lyapet_plant_sim.node.plant_controls import ControlIntake
from lyapet_plant_sim.node.plant_peers import PeerIntake
from lyapet_plant_sim.node.plant_wire import PlantWire
from lyapet_plant_sim.node.shared_tick import SharedTick
from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.callbacks import timer
from lyapet_plant_sim.wire.codec import (
    BadMessage,
    decode_raw,
    ns_to_time,
    time_to_ns,
)
from lyapet_plant_sim.wire.diagnostics import Limits, diagnostic
from lyapet_plant_sim.wire.signing import AuthError, MessageAuth
from lyapet_plant_sim.wire.sync_frame import SyncFields, read_sync, sync_body

__all__ = ["PlantSim", "main"]

#: how long the graph's names of the control writers are trusted (a new writer changes the
#: matched count and is looked up at once): signed, a writer's name only goes into a
#: report -- its controls are checked by their tags -- so a fleet's plants, whose graph is
#: large, ask it seldom
GRAPH_AGE_NS, SIGNED_GRAPH_AGE_NS = 1_000_000_000, 10_000_000_000
ACK_EVERY = 5000                   # lockstep: wait for every state reader every so often
ACK_WAIT_S = 30.0                  # ... for at most this long (a dead reader is let go)


class PlantSim(ControlIntake, PeerIntake, Node):
    """The plant-simulator node (see the module docstring): the loop is
    :class:`~lyapet_plant_sim.core.plant_loop.SampledPlant` (``plant``), the controls are
    judged by a :class:`~lyapet_plant_sim.core.plant_loop.ControlGate` (``gate``), the
    start-up and watchdog decisions are :class:`~lyapet_plant_sim.core.plant_watch.PlantWatch`
    (``watch``), the realtime schedule is a :class:`~lyapet_plant_sim.core.plant_loop.Pace`
    (``pace``); the node moves messages between them and the wire
    (:class:`~lyapet_plant_sim.node.plant_wire.PlantWire`).

    Parameters
    ----------
    node_name : str
        Node name (default ``plant_sim``).
    writers : callable, optional
        ``writers() -> Writers``: who writes on the control topic (default: the ROS graph
        and the subscription's matched count).
    ticker : SharedTick, optional
        Realtime: pace the samples on this
        :class:`~lyapet_plant_sim.node.shared_tick.SharedTick` (one timer for the plants of
        a process) instead of a timer of the plant's own.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    ParameterError
        For an invalid parameter (named, with its allowed range).
    """

    def __init__(self, node_name: str = "plant_sim",
                 writers: Callable[[], Writers] | None = None, ticker=None, **kwargs):
        super().__init__(node_name, **kwargs)
        record_node_arguments(self, kwargs.get("cli_args"), kwargs.get("parameter_overrides"))
        self.run, self.model, model_params = declare_run(self)
        self.config = PlantConfig(**declare_dataclass(self, PlantConfig))
        h, c = self.run.sample_period, self.config
        self.plant = SampledPlant(ZohPropagator(self.model, model_params), self.run.x0, h,
                                  playout_delay(self.run.delay_bound, h),
                                  ActuatorLimits.of(self.model, c.u_min, c.u_max),
                                  Perturbation.of(self.model, model_params,
                                                  c.measurement_noise, c.noise_kind,
                                                  c.noise_seed, c.disturbance,
                                                  c.disturbance_seed, c.plant_model_params))
        self.auth = MessageAuth(self, self.run.auth_key_file, self.run.auth_clock_skew,
                                run_identity(self))
        self._control_sub = topics.subscription(self, topics.CONTROL, self._on_control_data,
                                                topics.QOS_LATCHED_ALL, raw=True)
        self.gate = ControlGate(self.model.input_names, self.config.controller,
                                writers or CachedWriters(
                                    self._graph_writers, self._control_sub.get_publisher_count,
                                    steady_ns, SIGNED_GRAPH_AGE_NS if self.auth.on else
                                    GRAPH_AGE_NS),
                                signed=self.auth.on, namespace=self.get_namespace())
        self.lockstep = LockstepHandshake() if self.run.clock_mode == "lockstep" else None
        self.done = False
        self.failed: str | None = None          # why the plant stopped early, if it did
        self.callback_errors: dict[str, int] = {}
        self.counts = PlantCounts()
        # wall-clock pacing, watchdogs and timers run on the steady clock (time.monotonic_ns
        # is the same CLOCK_MONOTONIC as rclpy's STEADY_TIME); sim time is t_k = k h
        self.watch = PlantWatch(self.config.resend_after, self.config.stall_timeout)
        # signed: the run's own meters say they are ready (wait_for_subscribers counts
        # the monitor and the meters), the controller obeyed is bound to one session
        if self.auth.on:
            self.watch.meters_needed = max(self.config.wait_for_subscribers - 1, 0)
        self.pace = Pace(self.run.sample_period / self.run.real_time_factor)
        self.held = HeldControl()
        self._limits = Limits.of(self.get_logger())   # of health records and log lines
        self.wire = PlantWire(self, self.auth, list(self.model.state_names),
                              list(self.model.input_names),
                              self.config.publish_clock, self._on_peer,
                              truth=self.plant.perturbation.noise is not None)
        self._sync_sub = None
        if self.lockstep is not None:
            self._sync_sub = topics.subscription(self, topics.SYNC, self._on_sync,
                                                 topics.QOS_LATCHED_ALL, raw=True)
        self._tick = ticker       # realtime: its own timer, made at the start, or a SharedTick
        self._start_timer = timer(self, 0.01, self._try_start, "start timer", _steady())
        timer(self, 0.25, self._check_stall, "stall timer", _steady())

    # -- time ------------------------------------------------------------------------
    @property
    def k(self) -> int:
        """Index of the last published sample (-1 before the start)."""
        return self.plant.k

    @cached_property
    def k_final(self) -> int:
        """Index of the final sample."""
        return last_sample(self.run.t_end, self.run.sample_period)

    @property
    def u(self) -> np.ndarray:
        """The control in force."""
        return self.plant.u

    @property
    def session(self) -> str:
        """This run of the plant (its authentication session)."""
        return self.auth.session

    @property
    def samples_published(self) -> int:
        """Samples published so far."""
        return self.counts.samples_published

    @property
    def resends(self) -> int:
        """Samples published again (no acknowledgement, or waiting for u0)."""
        return self.watch.resends

    @property
    def applied(self):
        """The last controls applied, as (sample k, stamp ns, u)."""
        return self.counts.applied

    def t_of(self, k: int) -> float:
        """Sim time of sample ``k`` (the same float the offline simulator uses)."""
        return sample_time(k, self.run.sample_period)

    def _now_sim(self) -> float:
        """Realtime mode: sim time now, from the wall time since the start."""
        return self.pace.since_start(steady_ns()) * self.run.real_time_factor

    def _graph_writers(self) -> tuple:
        return tuple((i.node_namespace, i.node_name) for i in
                     self.get_publishers_info_by_topic(self._control_sub.topic_name))

    def stats(self) -> PlantStats:
        """Counters of the run so far (read by the runner and written at exit)."""
        c = self.counts
        return PlantStats(
            samples_published=c.samples_published, controls_applied=self.gate.applied,
            controls_rejected=dict(self.gate.rejected), controls_held=self.gate.held,
            resends=self.watch.resends, sync_rejected=dict(c.sync_rejected),
            foreign_publishers=sorted(self.gate.rogues), session=self.session,
            auth=self.auth.stats(), failed=self.failed,
            callback_errors=dict(self.callback_errors), sim_lag_s=list(c.control_lags),
            pacing=(self.pace.stats(self.t_of(max(self.k, 0)))
                    if self.run.clock_mode == "realtime" else None),
            actuation=[[a.stamp, a.at, a.late] for a in self.plant.playout.applied],
            stale_controls=self.plant.playout.stale,
            saturated=[[a.stamp, a.at] for a in self.plant.saturated],
            u_limits=[list(self.plant.limits.u_min), list(self.plant.limits.u_max)])

    # -- start and samples --------------------------------------------------------------
    def _try_start(self) -> None:
        # signed: whoever else subscribes, the run's own readers say they are there (the
        # monitor answers sample 0, the meters say ready): the graph only says when
        # sample 0 is worth sending
        need = min(self.config.wait_for_subscribers, 1) if self.auth.on else (
            self.config.wait_for_subscribers)
        ready = self.wire.readers() >= need
        # the true states of a noisy plant go to the meters, the state readers beyond the
        # monitor: matched before sample 0, so that none is lost
        ready = ready and self.wire.truth_readers() >= (
            self.config.wait_for_subscribers - 1)
        if self._sync_sub is not None:
            ready = ready and self.count_publishers(self._sync_sub.topic_name) >= 1
            # a controller is matched, so its latched last control (if any) is on its way
            ready = ready and self._control_sub.get_publisher_count() >= 1
        if not self.watch.ready(ready):    # ready for ~20 ms: a latched control has landed
            return
        self.destroy_timer(self._start_timer)     # out of every wait set from now on
        self.pace.start(steady_ns())
        if self.auth.on:                # sample 0 again until the run's readers answered
            self.watch.sample0_out(steady_ns())
            self._start_timer = timer(self, START_RESEND_S, self._resend_sample0,
                                      "start timer", _steady())
        if self.run.clock_mode == "realtime":
            # sim time starts once u0 = U(x(0)) is in force (no start-up transient under the
            # initial control): sample 0 goes out again every resend_after until it is, and
            # the run ends failed when stall_timeout passes without it
            self.watch.wait_for_u0(steady_ns())
        self._publish(0)

    def _start_clock(self) -> None:
        """Realtime: t = 0 is now; the samples follow the steady clock from here (once the
        run's own meters are there too)."""
        w = self.watch
        w.u0_in_force()
        if not w.gate_open:
            w.clock_waits = True
            return
        w.clock_waits, w.clock_started = False, True
        if isinstance(self._tick, SharedTick):   # on the shared tick's phase (it may wait
            start = self._tick.join(self, steady_ns())     # for the process's other plants)
            if start is not None:
                self.pace.start(start)
            return
        self.pace.start(steady_ns())
        self._tick = timer(self, self.pace.period_ns * 1e-9, self._on_tick, "tick",
                           _steady())

    def _publish(self, k: int) -> None:
        """Sample ``k``: the controls due before it act from their time (realtime), the
        plant moves to it, the controls due at it act from it; then it goes out."""
        try:
            if self.lockstep is None:
                self.plant.play_until(self.t_of(k) - 2 * TIME_EPS)
            p = self.plant.advance(k)
            if self.lockstep is None:
                self.plant.play_until(self.t_of(k))
            else:
                self.plant.play_at_sample()
        except IntegrationError as e:
            self._fail(f"the integrator failed before sample {k}: {e}")
            return
        values = p.tolist()
        if not all(map(math.isfinite, values)):
            self._fail(f"the state at sample {k} is not finite: {values}")
            return
        t_ns = to_ns(self.t_of(k))
        self.wire.clock(t_ns)
        if self.plant.perturbation.noise is not None:   # the monitor sees y_k = x_k + n_k
            self.wire.send_truth(t_ns, self.wire.pack(values))
            values = self.plant.perturbation.measure(p, k).tolist()
        self.wire.send_state(t_ns, self.wire.pack(values))
        self.watch.progress(steady_ns())
        self.counts.samples_published += 1
        if self.lockstep is not None and self.counts.samples_published % ACK_EVERY == 0:
            # a reader that has not acknowledged half the writer's history yet (a paused
            # traffic meter) would lose samples: wait for it, as long as it is alive
            self.wire.wait_for_state_readers(ACK_WAIT_S)

    def _finish_or_next(self) -> None:
        if self.done:
            return
        if self.k >= self.k_final:
            self._end()
        else:
            self._publish(self.k + 1)

    def _end(self) -> None:
        """The run is over: one record on /diagnostics says how many samples this session
        published (the traffic meter's books check against it)."""
        self.done = True
        tick = self._tick
        if isinstance(tick, SharedTick):
            if tick.leave(self):                  # (it had joined: the clock had started)
                self._check_pace(final=True)
        elif tick is not None:
            tick.cancel()
            self._check_pace(final=True)
        level = DiagnosticStatus.OK if self.failed is None else DiagnosticStatus.ERROR
        self.wire.record(diagnostic(
            ns_to_time(to_ns(self.t_of(max(self.k, 0)))),
            records.record_name(self.get_name(), records.RUN), self.failed or "run complete",
            records.RunRecord(self.session, self.counts.samples_published, self.k).values(),
            level))
        self.wire.flush_records()

    def _fail(self, reason: str, tell: bool = False) -> None:
        """The plant cannot go on (never a crash): an ERROR, and the run ends here; with
        ``tell`` (a conflict it saw, an error of its own) every node of the run hears why
        (the peers channel)."""
        if self.done:
            return
        if tell and self.wire.peers is not None:
            self.wire.peers.stop(to_ns(self.t_of(max(self.k, 0))), f"plant_sim: {reason}")
        self.failed = reason
        self.get_logger().error(f"stopping the run: {reason}")
        self._end()

    def tick(self) -> None:
        """Realtime: publish every sample that is due by now (the shared tick's call)."""
        self._on_tick()

    def _on_tick(self) -> None:
        """Realtime: publish every sample that is due by now (one, unless ticks were missed);
        samples are never skipped, a late one is counted."""
        due = self.pace.due(steady_ns(), self.k)
        self.pace.ticks_missed += max(due - 1, 0)
        for _ in range(due):
            if self.done:
                return
            if self.k < self.k_final:     # each sample stamped when it goes out: a catch-up
                self.pace.published(self.k + 1, steady_ns())   # burst is not free
            self._finish_or_next()
        self._check_pace()

    def _check_pace(self, final: bool = False) -> None:
        """Warn once when the run falls more than 5 % behind the requested factor."""
        achieved = self.pace.fell_behind(self.k, self.t_of(self.k), self.run.real_time_factor,
                                         final)
        if achieved is not None:
            self.get_logger().warning(
                f"real-time factor {achieved:.2f} achieved, {self.run.real_time_factor:g} "
                f"asked for: {self.pace.late} samples late so far (try lyapet run "
                f"--rt-priority on a busy machine)")

    # -- lockstep handshake ---------------------------------------------------------------
    def _check_stall(self) -> None:
        """Retry a control held until the graph names its writer; then what the watch says
        (:meth:`PlantWatch.check`): publish the current sample again (monitors reject the
        duplicate stamp as stale but acknowledge it; a fresh monitor takes it as its first
        sample), or end the run failed."""
        if (msg := self.held.take()) is not None:
            self._on_control(msg, retry=True)
        if self.done:
            return
        self._settle_controller()
        if self.k < 0:
            return
        alarm = self.watch.check(steady_ns(), self.k, self.lockstep is not None)
        if alarm is None:
            return
        if alarm.action == "fail":
            self._fail(alarm.text)
            return
        if not self.watch.waiting_for_u0:
            self.get_logger().warning(f"no acknowledgement of sample {self.k} for "
                                      f"{alarm.text} s: publishing it again",
                                      throttle_duration_sec=5.0)
        self.wire.resend_state()                                          # a new tag

    def _auth_failed(self, topic: str, e: AuthError, stamp) -> None:
        """A message that failed authentication: never used; news (cross-talk, a second
        controller) is an ERROR on the log and /diagnostics. Evidence of a second live run
        with this run's key (a second controller session still sending, or a live one
        answering another plant) ends the run: neither run can trust its loop."""
        text = self.auth.alarm(topic, e)
        if e.conflict and not self.done:
            self._fail(f"conflict on '{topic}': {e}", tell=True)
        if text is not None:
            name = records.record_name(self.get_name(), records.AUTHENTICATION)
            self.wire.record(diagnostic(stamp, name, text, {"topic": topic, "kind": e.kind},
                                        DiagnosticStatus.ERROR))
        elif topic != topics.CONTROL.name:           # controls are reported by _report
            self._limits.log.warning(topic, steady_ns(),
                                    lambda: f"{topic} message rejected ({e})")

    def _on_sync(self, data: bytes) -> None:
        """An acknowledgement as DDS delivered it: read from its CDR bytes when it is one
        (:func:`read_sync`), else deserialised (and refused there when it is not)."""
        f = read_sync(data) if len(data) <= topics.SYNC.max_bytes else None
        if f is None:
            try:
                msg = decode_raw(data, TimeReference, topics.SYNC.max_bytes)
            except BadMessage as e:
                rejected = self.counts.sync_rejected
                rejected[e.kind] = rejected.get(e.kind, 0) + 1
                why = str(e)
                self._limits.log.warning("sync", steady_ns(),
                                        lambda: f"acknowledgement rejected ({why})")
                return
            f = SyncFields(time_to_ns(msg.header.stamp), msg.header.frame_id,
                           time_to_ns(msg.time_ref), msg.source)
        try:
            self.auth.verify_tag(topics.SYNC, f.frame_id, sync_body(
                f.stamp_ns, f.source, f.time_ref_ns), self.session if self.auth.on else None)
        except AuthError as e:
            if e.kind == "other_session":              # served instead of this plant?
                self.watch.answered_another(e.detail)
            self._auth_failed(topics.SYNC.name, e, ns_to_time(f.stamp_ns))
            return
        self.lockstep.acknowledge(f.stamp_ns, f.time_ref_ns)
        self.watch.progress(steady_ns())
        self._maybe_advance()

    def _maybe_advance(self) -> None:
        if not self.done and self.k >= 0 and (self.k > 0 or self.watch.gate_open) and (
                self.lockstep.may_advance(to_ns(self.t_of(self.k)))):
            self._finish_or_next()


def _steady() -> Clock:
    return Clock(clock_type=ClockType.STEADY_TIME)


def usage() -> str:
    """``plant_sim --help``: the module's summary and every parameter the node declares."""
    groups = [(RunConfig, "", "the run (every node, the /** section)", None)]
    groups += [(m.params_type, "model_params.", f"model '{m.name}'", None)
               for m in MODELS.values()]
    groups += [(PlantConfig, "", "plant_sim", None)]
    return node_usage("plant_sim", __doc__.strip(), groups)


def main(args=None) -> int:
    """Console script ``plant_sim`` (``ros2 run lyapet_plant_sim plant_sim --ros-args ...``);
    exits 1 when the run failed (the reason is in its run record and on the log)."""
    return run_node("plant_sim", PlantSim, args, done=lambda n: n.done, usage=usage,
                    failed=lambda n: n.failed is not None)


if __name__ == "__main__":
    sys.exit(main())
