"""How ``plant_sim`` deals with the other nodes of its run: the start gate, the controller it
obeys, and the end of a run that cannot go on.

:class:`PeerIntake` holds these callbacks of
:class:`~lyapet_plant_sim.node.plant_sim.PlantSim` (a mixin of that one node class, kept in
its own module for size). On a signed run the plant

* sends sample 0 again (every :data:`~lyapet_plant_sim.core.plant_watch.START_RESEND_S`)
  until its monitor answered it and the run's traffic meters said ``ready`` on the peers
  channel (:mod:`lyapet_plant_sim.wire.peers`): whatever else subscribes to the states,
  the plant moves on only once its own readers take them;
* obeys one controller session (:class:`~lyapet_plant_sim.core.plant_watch.ControllerBinding`):
  a control of another session is held while the one followed is probed; an answer is a
  conflict (two live runs of one configuration with one key), none a restart;
* ends the run when a callback of its own fails, or when another node of the run says
  ``stop``, naming why, and tells the run what it saw itself.
"""
from __future__ import annotations

from time import monotonic_ns as steady_ns

from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.peers import ALIVE, PROBE, READY, STOP
from lyapet_plant_sim.wire.signing import Verified

__all__ = ["PeerIntake"]


class PeerIntake:
    """The run-facing side of ``plant_sim`` (mixed into the node class)."""

    def _resend_sample0(self) -> None:
        """Signed runs: sample 0 again, until the monitor and the meters answered it."""
        w = self.watch
        if self.done or (self.k > 0 if self.lockstep is not None else w.clock_started):
            self.destroy_timer(self._start_timer)
            return
        answered = (not w.waiting_for_u0 if self.lockstep is None
                    else self.lockstep.acked_ns == 0)
        if not (answered and w.gate_open):
            w.resends += 1
            self.wire.resend_state()

    def _on_peer(self, kind: str, text: str, v: Verified, stamp_ns: int) -> None:
        """A message of another node of the run on the peers channel."""
        if self.done:
            return
        w = self.watch
        if kind == STOP:
            self._fail(f"stopped by session {v.session} of this run: {text}")
        elif kind == READY and v.peer == self.session:
            if w.meter_ready(v.session):                    # the gate opened just now
                if self.lockstep is not None:
                    self._maybe_advance()
                elif w.clock_waits:
                    self._start_clock()
        elif kind == ALIVE and v.peer == self.session and w.binding.answered(v.session):
            self._fail(f"conflict on '{topics.CONTROL.name}': controller session "
                       f"{w.binding.candidate} sent a control while {v.session}, the "
                       "one followed, still answers: two live runs of one configuration "
                       "with one key file on this domain?", tell=True)

    def callback_failed(self, name: str, error: str) -> None:
        """An exception in one of the plant's callbacks (its dynamics raised, a bug): the
        loop cannot be trusted to go on, so the run ends now, naming it."""
        self._fail(f"{name}: {error}", tell=True)

    def stop_run(self, reason: str) -> None:
        """End the run from outside (the runner: another node of the run failed)."""
        self._fail(reason)

    def _bound(self, session: str, u, s_ns: int, message) -> bool:
        """Whether a signed control of ``session`` may be judged now (its controller's);
        a new session's is held while the one followed is asked whether it is there."""
        b = self.watch.binding
        verdict = b.admit(session, steady_ns())
        if verdict == "apply":
            return True
        if verdict == "conflict":
            self._fail(f"conflict on '{topics.CONTROL.name}': a third controller session "
                       f"{session} while {b.candidate} was on trial", tell=True)
            return False
        b.hold((u, s_ns, message))
        if verdict == "probe":
            self.wire.peers.say(PROBE, s_ns, peer=b.session)
        return False

    def _settle_controller(self) -> None:
        """A controller on trial whose predecessor did not answer in time is followed from
        now on (a restart): its held controls are judged, in order."""
        b = self.watch.binding
        for u, s_ns, message in b.settled(steady_ns()) or ():
            self.get_logger().warning(f"the controller {b.session} is followed from now "
                                      "on: the one before did not answer (a restart)")
            self._judge(u, s_ns, message, retry=False)
