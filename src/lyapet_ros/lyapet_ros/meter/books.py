"""The traffic meter's books (ROS-free): what arrived, in compact columns, and when the run
is over for the meter.

:class:`MeterBooks` is everything the ``traffic_meter`` node knows about a run: controls
(stamp, values, arrival), event records, the plant's run records and final
acknowledgement, refused messages by topic and kind, and the states, which wait in
``pending`` until :meth:`MeterBooks.digest` puts them into a
:class:`~lyapet_ros.meter.stream_book.StreamBook` in batches. It also decides when the run
is ``complete``, ``failed`` or given up on (``settle_timeout`` after the final sample).
Every arrival comes with its steady-clock time in ns: the books read no clock.
"""
from __future__ import annotations

import array
from collections import OrderedDict
from collections.abc import Callable, Mapping

import numpy as np

from lyapet_plant_sim.core.sampling import last_sample, sample_time, to_ns
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.node_config import MeterConfig, MonitorConfig
from lyapet_ros.meter.stream_book import StreamBook
from lyapet_ros.meter.traffic_stats import monitor_sessions

#: no state for this long [ns] before the meter asks the graph whether the plant left
QUIET_NS = 200_000_000

__all__ = ["MeterBooks", "RECORDS_KEPT"]

RECORDS_KEPT = 10000          # event records kept whole for the report
ARRIVALS_KEPT = 20000         # state arrival times kept by stamp (for latencies)


class MeterBooks:
    """The books of one run as the meter saw it.

    Parameters
    ----------
    design : CLFDesign
        Maps states to V and its bound.
    h, t_end : float
        The run's sample period and horizon.
    monitor : MonitorConfig
        sigma, v_zero and reset_jump of the certificate.
    config : MeterConfig
        settle_timeout and the trajectory budget.
    state_of : callable
        The physical state of a pending item that is not bytes (what :meth:`add_state`
        was given: a message); raises a ValueError with a ``kind`` for one that must not be
        used.
    rebuild_events : bool
        The monitor sends no event records (``wire: lean``): each authentic control books
        the event it answers (index, t_n = its stamp, the count published so far).
    v_ult : float
        The robust rule's ultimate level: the practical certificate's (0: the paper's).
    """

    def __init__(self, design: CLFDesign, h: float, t_end: float, monitor: MonitorConfig,
                 config: MeterConfig, state_of: Callable, rebuild_events: bool = False,
                 v_ult: float = 0.0):
        self.h, self.settle_timeout_ns = h, config.settle_timeout * 1e9
        self.rebuild_events = rebuild_events      # wire: lean sends no event records
        self._state_of = state_of
        self.k_final = last_sample(t_end, h)              # the index of the final sample
        self.last_sample_ns = to_ns(sample_time(self.k_final, h))
        self.v_ult = v_ult
        self.book = StreamBook(design, h, monitor.sigma, monitor.v_zero,
                               monitor.reset_jump, config.trajectory_points, v_ult)
        #: the plant's true states under measurement noise (``state_true``): the
        #: verdicts are theirs when there are any (:attr:`verdict_book`)
        self.truth = StreamBook(design, h, monitor.sigma, monitor.v_zero,
                                monitor.reset_jump, config.trajectory_points, v_ult)
        self.truth_pending: list[tuple] = []
        self.n_u, self.n_x = design.model.n_inputs, design.model.n_states
        self.ctl_stamps, self.ctl_arrivals = array.array("q"), array.array("q")
        self.ctl_values = array.array("d")            # n_u per control
        self.ev_index, self.ev_t, self.ev_published = (array.array("q"), array.array("d"),
                                                       array.array("q"))
        self.ev_arrivals = array.array("q")
        self.event_records: list[dict] = []           # the first RECORDS_KEPT, whole
        self.latency = array.array("d")               # state-to-control, wall seconds
        self.u0_latency: float | None = None           # ... of u0 (sample 0's control)
        self.event_states: dict[int, np.ndarray] = {}
        self._ctl_set: set = set()
        self.pending: list[tuple] = []   # undigested states: (stamp, values or msg, arrival)
        self._arrival_by_stamp: OrderedDict[int, int] = OrderedDict()
        self.states_received = 0
        self.last_state_at = 0                         # steady ns of the last authentic one
        self.last_state_seen = False
        self.rejected: dict[str, dict[str, int]] = {}  # by topic and kind (content, size)
        self.conflicts: list[str] = []                 # a second live run with this key
        self.plant_runs: list[dict] = []               # the plant's run records
        self.final_control_ns: int | None = -1         # -1: final sync not seen yet
        self.settling_since: int | None = None         # steady ns the run ended at
        self.writer_left = False        # settling because the state writer left
        self.timed_out = False

    # -- arrivals -----------------------------------------------------------------------
    def add_state(self, stamp: int, item, now: int) -> bool:
        """An authentic state (its values as little-endian float64 bytes, or a message), to
        decode at digest time; returns whether it is the final sample (or later)."""
        self.pending.append((stamp, item, now))
        self.states_received += 1
        self.last_state_at = now
        arrivals = self._arrival_by_stamp
        if stamp not in arrivals:
            arrivals[stamp] = now
            if len(arrivals) > ARRIVALS_KEPT:
                arrivals.popitem(last=False)
        if stamp >= self.last_sample_ns:
            self.last_state_seen = True
        return stamp >= self.last_sample_ns

    def add_truth(self, stamp: int, item, now: int) -> None:
        """An authentic true state (``state_true``), to decode at digest time."""
        self.truth_pending.append((stamp, item, now))

    @property
    def verdict_book(self) -> StreamBook:
        """The book the certificate is read from: the true states when the plant sent
        them (its published states are measurements), else the published ones."""
        return self.truth if self.truth.sessions else self.book

    def add_control(self, stamp: int, u: np.ndarray, now: int) -> None:
        """An authentic control u (its stamp is the state's it answers)."""
        self.ctl_stamps.append(stamp)
        self.ctl_arrivals.append(now)
        self.ctl_values.extend(u.tolist())
        if (p := self.book.state_at(stamp)) is not None:   # digested before it came
            self.event_states.setdefault(stamp, p)
        if stamp in self._arrival_by_stamp:
            self.latency.append((now - self._arrival_by_stamp[stamp]) * 1e-9)
            if stamp == 0 and self.u0_latency is None:
                self.u0_latency = self.latency[-1]
        if self.rebuild_events:                  # the event this control says happened
            n = len(self.ctl_stamps)
            self.add_event(n - 1, stamp * 1e-9, n, {"event_index": str(n - 1),
                           "t_n": repr(stamp * 1e-9), "rebuilt": "from /control"}, now)

    def add_event(self, index: int, t_n: float, published: int, values: Mapping[str, str],
                  now: int) -> None:
        """An event record of the monitor (kept whole while fewer than RECORDS_KEPT)."""
        self.ev_index.append(index)
        self.ev_t.append(t_n)
        self.ev_published.append(published)
        self.ev_arrivals.append(now)
        if len(self.event_records) < RECORDS_KEPT:
            self.event_records.append(dict(values))

    def add_run(self, run: dict, now: int) -> None:
        """The plant's run record of a session (its samples published, failed or not)."""
        self.plant_runs.append(run)
        self.start_settling(now)

    def final_ack(self, ref_ns: int, now: int) -> None:
        """The plant's acknowledgement of the final sample: the stamp of the control in
        force (negative: none)."""
        self.final_control_ns = None if ref_ns < 0 else ref_ns
        self.start_settling(now)

    def refuse(self, topic: str, kind: str) -> None:
        """Count a message refused for its content or size (never booked)."""
        book = self.rejected.setdefault(topic, {})
        book[kind] = book.get(kind, 0) + 1

    def conflict(self, text: str, now: int) -> None:
        """A second live run with this run's key: the books cannot be trusted."""
        self.conflicts.append(text)
        self.start_settling(now)

    # -- settling -------------------------------------------------------------------------
    def start_settling(self, now: int) -> bool:
        """The run is over (final acknowledgement, run record, conflict, plant gone): from
        now on ``settle_timeout`` to complete; returns whether settling starts now."""
        if self.settling_since is not None:
            return False
        self.settling_since = now
        return True

    def cancel_settling(self) -> bool:
        """A plant is back (a restart): the run is not over, unless it is finished; returns
        whether settling was cancelled."""
        self.writer_left = False
        if self.finished or self.complete():
            return False
        self.settling_since = None
        return True

    def plant_gone(self, now: int, writers: Callable[[], int]) -> bool:
        """Whether the plant is gone before its final records came: no authentic state for
        settle_timeout (a flooding writer keeps the graph's count up; a live plant sends at
        least every resend_after), or ``writers()`` (the state writers in the graph) is 0."""
        if self.settling_since is not None or not self.states_received:
            return False
        quiet = now - self.last_state_at
        # the graph is asked only once the states paused (a query costs more the larger
        # the graph: a fleet's meters asking four times a second each was a core's tenth)
        return quiet > self.settle_timeout_ns or (quiet > QUIET_NS and writers() == 0)

    def give_up(self, now: int) -> bool:
        """Time out the run if settle_timeout has passed since it ended with something
        missing; returns whether it timed out now."""
        if (self.settling_since is not None and not self.finished
                and now - self.settling_since > self.settle_timeout_ns):
            self.timed_out = True
            return True
        return False

    # -- digesting states -----------------------------------------------------------------
    def digest(self, keep: int = 0, topic: str = "state") -> None:
        """Decode the pending states (all but the newest ``keep``) into the book, and the
        pending true states into theirs; each one on its own (one that raises ValueError
        -- its ``kind`` -- is counted and costs no other)."""
        if self.truth_pending:
            batch, self.truth_pending = self.truth_pending, []
            self._digest(batch, "state_true", self.truth, events=False)
        n = len(self.pending) - keep
        if n <= 0:
            return
        batch, self.pending = self.pending[:n], self.pending[n:]
        self._digest(batch, topic, self.book)

    def _digest(self, batch: list, topic: str, book: StreamBook, events: bool = True
                ) -> None:
        n = len(batch)
        stamps, items, arrivals = zip(*batch)
        refused: set[int] = set()
        if all(type(item) is bytes for item in items):   # the plant's frames: one array
            P = np.frombuffer(b"".join(items), dtype="<f8").reshape(n, self.n_x).copy()
        else:
            P = np.full((n, self.n_x), np.nan)
            for i, item in enumerate(items):
                try:
                    P[i] = (np.frombuffer(item, dtype="<f8") if type(item) is bytes
                            else self._state_of(item))
                except ValueError as e:
                    self.refuse(topic, getattr(e, "kind", "malformed"))
                    refused.add(i)
        ok = np.isfinite(P).all(axis=1)
        if not ok.all():
            for i in np.flatnonzero(~ok).tolist():
                if i not in refused:
                    self.refuse(topic, "non_finite")
            keep = ok.tolist()
            stamps = [s for s, good in zip(stamps, keep, strict=True) if good]
            arrivals = [a for a, good in zip(arrivals, keep, strict=True) if good]
            P = P[ok]
        if not stamps:
            return
        controls = self._control_stamp_set() if events else ()
        for i, stamp in enumerate(stamps):
            if stamp in controls:
                self.event_states.setdefault(stamp, P[i].copy())
        book.add(np.array(stamps, dtype=np.int64), P, np.array(arrivals, dtype=np.int64))

    def _control_stamp_set(self) -> set:
        if len(self._ctl_set) != len(self.ctl_stamps):
            self._ctl_set = set(self.ctl_stamps)
        return self._ctl_set

    # -- the end of the run ---------------------------------------------------------------
    def monitor_sessions(self) -> list[dict]:
        """The monitor's sessions, from its event records."""
        return monitor_sessions([{"event_index": i, "t_n": t, "controls_published": c}
                                 for i, t, c in zip(self.ev_index, self.ev_t,
                                                    self.ev_published, strict=True)])

    def complete(self) -> bool:
        """The final sample arrived and was processed, the plant said how many samples it
        published, and every sample, control and event record of the run has arrived."""
        if self.final_control_ns == -1 or not self.last_state_seen or not self.plant_runs:
            return False
        if self.final_control_ns is not None and self.final_control_ns not in set(
                self.ctl_stamps):
            return False
        n_ctl = len(self.ctl_stamps)
        if not n_ctl == len(self.ev_index) == sum(s["published"]
                                                   for s in self.monitor_sessions()):
            return False
        self.digest()
        s = self.book.sessions[-1] if self.book.sessions else None
        if self.truth.sessions:                 # every true state in too, once each
            tr = self.truth.sessions[-1]
            if not (tr.first_k == 0 and tr.last_k == self.k_final and tr.missing == 0):
                return False
        return (s is not None and s.states == self.plant_runs[-1]["samples_published"]
                and s.missing == 0 and s.first_k == 0)

    @property
    def plant_failed(self) -> bool:
        """The plant's last run record says it stopped early."""
        return bool(self.plant_runs) and self.plant_runs[-1].get("failed", False)

    @property
    def failure(self) -> str | None:
        """Why the run failed: the plant's run record says it stopped early (an integrator
        failure, a conflict, a controller that stopped answering), or the meter saw a
        second live run with this run's key; None otherwise."""
        if self.plant_failed:
            return f"plant_sim: {self.plant_runs[-1]['message']}"
        return self.conflicts[0] if self.conflicts else None

    @property
    def finished(self) -> bool:
        """The run is over for the meter: complete, failed at the plant, or given up on
        settle_timeout after the final sample (or after a conflict)."""
        return self.plant_failed or self.complete() or self.timed_out

    @property
    def status(self) -> str:
        """``complete``, ``failed`` (see :attr:`failure`) or ``incomplete``."""
        if self.failure is not None:
            return "failed"
        return "complete" if self.complete() else "incomplete"
