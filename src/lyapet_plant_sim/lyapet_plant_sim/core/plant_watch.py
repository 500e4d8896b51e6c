"""The plant's start-up and watchdog logic (ROS-free), on the steady clock it is given.

:class:`PlantWatch` decides, from the times the node passes in (steady ns):

* **start**: the plant starts once it has been ready (its readers and, in lockstep, a
  controller matched) for ``READY_TICKS`` checks in a row -- a latched control has landed;
  a signed run moves past sample 0 only once the run's own traffic meters have said they
  take its states (``ready`` on the peers channel: whatever else subscribes), and ends
  failed when they have not within ``stall_timeout``;
* **u0** (realtime): sim time starts only once u0 = U(x(0)) is in force; until then sample
  0 goes out again every ``resend_after``, and without u0 within ``stall_timeout`` the run
  ends failed (it never runs under the initial control);
* **stall** (lockstep): a sample without acknowledgement for ``resend_after`` is
  published again (a monitor restarting, a lost message); none for ``stall_timeout``
  ends the run failed, naming the controller. When, meanwhile, authentic acknowledgements
  came that answer another plant session (``other_session``), a second live run with this
  key is being served instead of this one: the run ends at once, a conflict.

:class:`ControllerBinding` decides, for a signed run, which controller session the plant
obeys: the first one that answers, and a new one only once the one followed stayed silent
when asked (a restart); a new one while the old one still answers is a conflict.

:class:`PlantCounts` holds the plant's counters and the last controls applied,
:class:`CachedWriters` what the ROS graph says about the control topic's writers (asked
again only when it may have changed), :class:`HeldControl` a control held until the graph
names its writer.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from lyapet_plant_sim.core.params import documented
from lyapet_plant_sim.core.plant_loop import UNKNOWN_NODE, Writers
from lyapet_plant_sim.core.run_config import HANDOVER_S

__all__ = ["PlantWatch", "Alarm", "PlantCounts", "PlantStats", "CachedWriters",
           "HeldControl", "ControllerBinding", "READY_TICKS", "START_RESEND_S"]

READY_TICKS = 3          # checks in a row (every 10 ms) the plant must be ready to start
#: signed runs: sample 0 goes out again this often until the run's own monitor and meters
#: have answered it [s]
START_RESEND_S = 0.1


class Alarm(NamedTuple):
    """What the watch asks of the plant: ``resend`` the current sample, or ``fail`` the
    run with ``text``."""

    action: str
    text: str = ""


@dataclass
class ControllerBinding:
    """Which controller session a signed plant obeys (times in steady ns, passed in).

    The first session whose control arrives is followed. A control of another session is
    held while the one followed is probed (the plant asks it on the peers channel whether
    it is still there): an answer means two live controllers (a conflict: the run ends,
    the held controls never act); none within ``handover_ns`` means a restart, and the
    new session is followed from then on, its held controls first.

    Parameters
    ----------
    handover_ns : int
        How long the probe waits for an answer.
    held_max : int
        Controls held at most (the newest are kept).
    """

    handover_ns: int
    held_max: int = 64
    session: str | None = None            # the controller followed
    candidate: str | None = None          # a new session, while the old one is probed
    deadline: int = 0
    held: list = field(default_factory=list)

    def admit(self, session: str, now: int) -> str:
        """What to do with an authentic control of ``session``: ``apply`` it (the
        controller's), ``probe`` (the first control of a new session: held, and the one
        followed must be asked now), ``hold`` (the new session's, while asking), or
        ``conflict`` (a third session while one is on trial)."""
        if self.session is None or session == self.session:
            self.session = session
            return "apply"
        if self.candidate is None:
            self.candidate, self.deadline = session, now + self.handover_ns
            return "probe"
        return "hold" if session == self.candidate else "conflict"

    def hold(self, item) -> None:
        """Keep a control of the candidate until the probe's verdict."""
        self.held = [*self.held, item][-self.held_max:]

    def answered(self, session: str) -> bool:
        """The session followed answered a probe: is that a conflict (a new session is on
        trial)?"""
        return self.candidate is not None and session == self.session

    def settled(self, now: int) -> list | None:
        """When the probe went unanswered for ``handover_ns``: the candidate is followed
        from now on, and its held controls are returned (else None)."""
        if self.candidate is None or now < self.deadline:
            return None
        self.session, self.candidate = self.candidate, None
        held, self.held = self.held, []
        return held


@dataclass
class PlantWatch:
    """Start-up readiness, the realtime wait for u0 and the lockstep stall watchdog.

    Parameters
    ----------
    resend_after, stall_timeout : float
        Seconds (``PlantConfig``).
    """

    resend_after: float
    stall_timeout: float
    resends: int = 0
    ready_ticks: int = 0
    last_progress: int = 0              # steady ns of the last sample, ack or resend
    answered_at: int = 0                # steady ns of the last sample or ack
    u0_deadline: int | None = None      # realtime: waiting for u0 until then
    others_answered: str = ""           # how another plant session was acknowledged
    meters_needed: int = 0              # signed: the run's meters that must say ready
    meters_ready: set = field(default_factory=set)     # ... and the sessions that did
    start_deadline: int | None = None   # ... by then
    clock_waits: bool = False           # realtime: u0 is in force, the meters not ready
    clock_started: bool = False         # realtime: sim time runs
    #: signed: which controller session the plant obeys
    binding: ControllerBinding = field(default_factory=lambda: ControllerBinding(
        int(HANDOVER_S * 1e9)))

    @property
    def gate_open(self) -> bool:
        """Whether the run's own meters have said they are ready (signed runs)."""
        return len(self.meters_ready) >= self.meters_needed

    def meter_ready(self, session: str) -> bool:
        """A meter of the run (``session``) takes this plant's states; returns whether
        that opened the gate just now."""
        was = self.gate_open
        if len(self.meters_ready) < 64:
            self.meters_ready.add(session)
        return self.gate_open and not was

    def sample0_out(self, now: int) -> None:
        """Sample 0 went out for the first time: the meters must be ready in time."""
        self.start_deadline = now + int(self.stall_timeout * 1e9)

    def ready(self, now_ready: bool) -> bool:
        """One readiness check (every 10 ms): whether the plant may start now."""
        self.ready_ticks = self.ready_ticks + 1 if now_ready else 0
        return self.ready_ticks >= READY_TICKS

    def wait_for_u0(self, now: int) -> None:
        """Realtime start: sample 0 is out; u0 must be in force within stall_timeout."""
        self.u0_deadline = now + int(self.stall_timeout * 1e9)

    @property
    def waiting_for_u0(self) -> bool:
        """Realtime: sample 0 is out and u0 is not in force yet."""
        return self.u0_deadline is not None

    def u0_in_force(self) -> None:
        """u0 arrived: the clock starts."""
        self.u0_deadline = None

    def progress(self, now: int) -> None:
        """A sample went out or an acknowledgement came in."""
        self.last_progress = self.answered_at = now
        self.others_answered = ""

    def answered_another(self, detail: str) -> None:
        """An authentic acknowledgement answered another plant session than this one
        (``detail``: which, e.g. ``answers session A, not B``)."""
        self.others_answered = detail

    def check(self, now: int, k: int, lockstep: bool) -> Alarm | None:
        """The watchdog's verdict at ``now`` for the current sample ``k`` (every 0.25 s)."""
        if (not self.gate_open and self.start_deadline is not None
                and now > self.start_deadline):
            return Alarm("fail", f"{len(self.meters_ready)} of the {self.meters_needed} "
                                 "traffic meter(s) of this run said they take the states "
                                 f"within stall_timeout = {self.stall_timeout:g} s (signed "
                                 "runs start only once the run's own readers are there; "
                                 "wait_for_subscribers counts the monitor and the meters)")
        if self.u0_deadline is not None:
            if now > self.u0_deadline:
                return Alarm("fail", f"no control for sample 0 within stall_timeout = "
                                     f"{self.stall_timeout:g} s: the controller never "
                                     "answered, and the clock never started without u0 in "
                                     "force")
            return self._resend_if_idle(now)
        if not lockstep:
            return None
        silent = (now - self.answered_at) * 1e-9
        if silent >= self.stall_timeout:
            return Alarm("fail", f"the controller stopped answering: no acknowledgement of "
                                 f"sample {k} for {silent:.0f} s (lockstep, stall_timeout = "
                                 f"{self.stall_timeout:g} s)")
        alarm = self._resend_if_idle(now)
        if alarm is not None and self.others_answered:
            return Alarm("fail", f"conflict on 'sim_sync': no acknowledgement of sample {k} "
                                 f"for {alarm.text} s, while the acknowledgements "
                                 f"{self.others_answered.split(':')[0]}: two live runs with "
                                 "one key file on this domain?")
        return alarm

    def _resend_if_idle(self, now: int) -> Alarm | None:
        idle = (now - self.last_progress) * 1e-9
        if idle < self.resend_after:
            return None
        self.resends += 1
        self.last_progress = now
        return Alarm("resend", f"{idle:.1f}")


@dataclass
class PlantCounts:
    """The plant's counters of a run."""

    samples_published: int = 0
    sync_rejected: dict = field(default_factory=dict)   # acknowledgements refused, by kind
    control_lags: list = field(default_factory=list)    # realtime: sim time a control came late
    #: the last controls applied, as (sample k, stamp ns, u) -- for inspection
    applied: deque = field(default_factory=lambda: deque(maxlen=1000))


@dataclass
class CachedWriters:
    """``Writers`` of the control topic, for :class:`~.plant_loop.ControlGate`: the graph
    is asked again when the matched count changes, when it named every writer more than
    ``max_age_ns`` ago, and whenever some writer was not named yet (a graph query costs
    about 0.2 ms; controls can come every sample).

    Parameters
    ----------
    names : callable
        ``names() -> ((namespace, node), ...)``: the graph's writers of the topic.
    matched : callable
        ``matched() -> int``: the writers DDS matched.
    now : callable
        The steady clock in ns.
    """

    names: Callable[[], tuple]
    matched: Callable[[], int]
    now: Callable[[], int]
    max_age_ns: int = 1_000_000_000
    _last: Writers | None = None
    _at: int = 0

    def __call__(self) -> Writers:
        matched, now, w = self.matched(), self.now(), self._last
        if (w is None or w.matched != matched or now - self._at > self.max_age_ns
                or len(w.nodes) < matched or any(n == UNKNOWN_NODE for _, n in w.nodes)):
            w = self._last = Writers(tuple(self.names()), matched)
            self._at = now
        return w


@dataclass
class HeldControl:
    """A control held until the graph names its writer (a newer one replaces it)."""

    warn_after_ns: int = 2_000_000_000
    msg: Any = None
    since: int = 0

    def hold(self, msg: Any, now: int, retry: bool) -> bool:
        """Hold ``msg`` (again, when ``retry``); returns whether it has now been held for
        longer than ``warn_after_ns`` (worth a warning)."""
        self.msg = msg
        if not retry:
            self.since = now
            return False
        return now - self.since > self.warn_after_ns

    def take(self) -> Any:
        """The held control (None: none), no longer held."""
        msg, self.msg = self.msg, None
        return msg


@dataclass
class PlantStats:
    """``plant_sim``'s counters of a run."""

    samples_published: int = documented("samples published", 0)
    controls_applied: int = documented("controls applied", 0)
    controls_rejected: dict = documented("controls refused, by kind", factory=dict)
    controls_held: int = documented("controls held until the graph named their writer", 0)
    resends: int = documented("samples published again (no acknowledgement, or no u0 yet)", 0)
    sync_rejected: dict = documented("acknowledgements refused, by kind", factory=dict)
    foreign_publishers: list = documented("other writers seen on the control topic", factory=list)
    session: str = documented("the plant's authentication session", "")
    auth: dict = documented("authentication counters (accepted, rejected by kind, foreign keys)",
                      factory=dict)
    failed: str | None = documented("why the plant stopped early (None: it did not)", None)
    callback_errors: dict = documented("exceptions in callbacks, by callback", factory=dict)
    sim_lag_s: list = documented("realtime: sim time each control came late [s]", factory=list)
    pacing: dict | None = documented("realtime: late samples, missed ticks, the factor achieved",
                               None)
    actuation: list = documented("when each control took effect: [stamp, t_a, late] per "
                                 "control, sim seconds (docs/delay.md)", factory=list)
    stale_controls: int = documented("controls overtaken in the network by a newer one "
                                     "before their time: never applied", 0)
    saturated: list = documented("the controls that acted saturated, clip(u, u_min, u_max): "
                                 "[stamp, t_a] per control, sim seconds (docs/saturation.md)",
                                 factory=list)
    u_limits: list = documented("the actuator's limits [u_min, u_max], one value per input",
                                factory=list)
