"""The plant's start-up, watchdog and pacing decisions without DDS (plant_watch.py,
Pace): the times are steady nanoseconds the test passes in."""
from lyapet_plant_sim.core.plant_loop import UNKNOWN_NODE, Pace
from lyapet_plant_sim.core.plant_watch import (
    READY_TICKS,
    Alarm,
    CachedWriters,
    HeldControl,
    PlantWatch,
)

S = 10**9


def test_the_plant_starts_after_being_ready_for_consecutive_checks():
    w = PlantWatch(resend_after=1.0, stall_timeout=30.0)
    assert [w.ready(r) for r in (True, True, False, True, True)] == [False] * 5
    assert w.ready(True) and READY_TICKS == 3


def test_realtime_waits_for_u0_resending_sample_0_then_fails_without_it():
    w = PlantWatch(resend_after=1.0, stall_timeout=5.0)
    w.progress(0)
    w.wait_for_u0(0)
    assert w.waiting_for_u0 and w.check(S // 2, 0, lockstep=False) is None
    assert w.check(S, 0, lockstep=False) == Alarm("resend", "1.0") and w.resends == 1
    assert w.check(S + S // 2, 0, lockstep=False) is None      # resent a moment ago
    alarm = w.check(5 * S + 1, 0, lockstep=False)
    assert alarm.action == "fail" and "no control for sample 0 within" in alarm.text
    w.u0_in_force()
    assert not w.waiting_for_u0 and w.check(100 * S, 0, lockstep=False) is None


def test_lockstep_resends_an_unanswered_sample_and_fails_after_stall_timeout():
    w = PlantWatch(resend_after=1.0, stall_timeout=3.0)
    w.progress(0)
    assert w.check(S - 1, 7, lockstep=True) is None
    assert w.check(S, 7, lockstep=True).action == "resend"
    assert w.check(2 * S, 7, lockstep=True).action == "resend" and w.resends == 2
    w.progress(2 * S + 1)                                        # an acknowledgement
    assert w.check(3 * S, 8, lockstep=True) is None
    alarm = w.check(5 * S + 1, 8, lockstep=True)
    assert alarm.action == "fail" and "no acknowledgement of sample 8 for 3 s" in alarm.text


def test_acknowledgements_for_another_plant_while_none_for_this_one_are_a_conflict():
    w = PlantWatch(resend_after=1.0, stall_timeout=30.0)
    w.progress(0)
    w.answered_another("answers session aaaa, not bbbb")
    w.progress(S // 2)                  # this plant answered too (a restart's echo): fine
    assert w.check(S, 3, lockstep=True) is None
    w.answered_another("answers session aaaa, not bbbb")
    alarm = w.check(2 * S, 3, lockstep=True)
    assert alarm.action == "fail" and alarm.text.startswith("conflict on 'sim_sync'")
    assert "answers session aaaa" in alarm.text


def test_the_graph_is_asked_again_only_when_it_may_have_changed():
    asked, matched, now = [], [1], [0]

    def names():
        asked.append(now[0])
        return ((("/", UNKNOWN_NODE),) if len(asked) == 1 else (("/", "trigger_monitor"),))
    w = CachedWriters(names, lambda: matched[0], lambda: now[0])
    assert w().nodes == (("/", UNKNOWN_NODE),)
    assert w().nodes == (("/", "trigger_monitor"),) and len(asked) == 2   # unknown: again
    now[0] = S // 2
    w()
    assert len(asked) == 2                                       # cached
    matched[0] = 2
    w()
    assert len(asked) == 3                                       # the matched count moved
    matched[0] = 1
    w()
    now[0] = 3 * S
    w()
    assert len(asked) == 5                                       # older than a second


def test_a_held_control_warns_once_held_too_long_and_is_taken_once():
    held = HeldControl(warn_after_ns=2 * S)
    assert not held.hold("u1", 0, retry=False)
    assert not held.hold("u1", 2 * S, retry=True) and held.hold("u1", 2 * S + 1, retry=True)
    assert held.take() == "u1" and held.take() is None


def test_the_pace_warns_once_when_more_than_5_percent_behind():
    pace = Pace(period_s=0.001)                   # h = 0.01 s at real-time factor 10
    pace.start(0)
    pace.published(100, 150 * 10**6)              # 100 samples = 1 s of sim in 0.15 s wall
    assert pace.fell_behind(99, 1.0, 10.0) is None                # checked every 100
    assert abs(pace.fell_behind(100, 1.0, 10.0) - 1.0 / 0.15) < 1e-9 and pace.warned
    assert pace.fell_behind(1000, 1.0, 10.0, final=True) is None  # once
