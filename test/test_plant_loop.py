"""The plant's logic without DDS: the control gate (graph injected), the lockstep
handshake, and the sampled plant the node and the offline simulator share."""
import numpy as np
import pytest

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.plant_loop import (
    UNKNOWN_NODE,
    ControlGate,
    LockstepHandshake,
    Pace,
    SampledPlant,
    Writers,
)
from lyapet_ros.offline.scenario import load_scenario


class Graph:
    """A scripted graph: what ``writers()`` answers, changed by the test."""

    def __init__(self, *nodes, matched=None):
        self.set(*nodes, matched=matched)

    def set(self, *nodes, matched=None):
        self.w = Writers(tuple(nodes), len(nodes) if matched is None else matched)

    def __call__(self):
        return self.w


def gate(graph, **kw):
    return ControlGate(("u",), kw.get("controller", "trigger_monitor"), graph)


U = np.array([1.25])


def test_the_controllers_control_is_applied_and_counted():
    g = gate(Graph(("/", "trigger_monitor")))
    assert g.judge(U, 0, None).action == "apply"
    assert g.judge(U, 10, 20).action == "apply"
    assert g.applied == 2 and g.rejected == {} and g.held == 0


@pytest.mark.parametrize("lagging", [
    Graph(matched=1),                                  # DDS matched it, the graph lists none
    Graph(("/", UNKNOWN_NODE)),                        # listed before its node's name
], ids=["matched-before-listed", "name-unknown"])
def test_a_control_from_an_unnamed_writer_is_held_until_the_graph_names_it(lagging):
    g = gate(lagging)
    v = g.judge(U, 0, None)
    assert v.action == "hold" and g.held == 1 and g.applied == 0
    assert g.judge(U, 0, None, retry=True).action == "hold" and g.held == 1   # not twice
    lagging.set(("/", "trigger_monitor"))              # the graph catches up
    assert g.judge(U, 0, None, retry=True).action == "apply"
    assert g.held == 1 and g.applied == 1 and g.rejected == {}


def test_a_foreign_writer_makes_every_control_rejected_and_is_reported_once():
    graph = Graph(("/", "trigger_monitor"), ("/", "rogue"))
    g = gate(graph)
    v1, v2 = g.judge(U, 0, None), g.judge(U, 0, None)
    assert (v1.action, v1.kind, v1.new_rogues) == ("reject", "foreign_publisher",
                                                   frozenset({"/rogue"}))
    assert v2.action == "reject" and v2.new_rogues == frozenset()     # reported once
    assert g.rejected == {"foreign_publisher": 2} and g.rogues == {"/rogue"}
    graph.set(("/", "trigger_monitor"))                # the rogue has left
    assert g.judge(U, 0, None).action == "apply"


def test_content_and_stamps_are_judged_before_anything_is_applied():
    # a finite control however large passes: the actuator saturates it (SampledPlant)
    g = gate(Graph(("/", "trigger_monitor")))
    assert g.judge(np.array([7.0]), 0, None).action == "apply"
    assert g.judge(np.array([np.nan]), 0, None).kind == "non_finite"
    assert g.judge(np.array([-np.inf]), 0, None).kind == "non_finite"
    assert g.judge(U, 30, 20).kind == "future_stamp"   # stamped after the next sample
    assert g.judge(U, 20, 20).action == "apply"
    assert g.rejected == {"non_finite": 2, "future_stamp": 1} and g.applied == 2


def test_any_writer_is_accepted_without_a_configured_controller():
    assert gate(Graph(("/", "a"), ("/x", "b")), controller="").judge(U, 0, None).action == \
        "apply"


@pytest.mark.parametrize("kw, needle", [({"u_min": (1.0, 2.0)}, "'u_min'"),
                                         ({"u_max": (1.0, 2.0)}, "'u_max'"),
                                         ({"u_min": (2.0,), "u_max": (1.0,)}, "u_min <= u_max")])
def test_bad_limits_are_refused(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        ActuatorLimits.of(get_model("integrator"), **kw)


def test_lockstep_waits_for_the_ack_and_for_the_control_it_announces():
    hs = LockstepHandshake()
    assert not hs.may_advance(0)                       # sample 0 not acknowledged
    hs.acknowledge(0, 0)                               # processed, fired a control at 0
    assert not hs.may_advance(0)                       # ... which has not been applied
    hs.applied(0, 0)
    assert hs.may_advance(0)
    hs.acknowledge(10, 0)                              # sample 10: no new control
    assert hs.may_advance(10) and not hs.may_advance(20)
    hs.applied(50, 20)                                 # a latched control of another run
    assert hs.applied_ns == 0


def test_sampled_plant_gives_the_offline_reference_states():
    # the plant node integrates with SampledPlant; replaying the reference's events
    # through it gives its states bit for bit
    s = load_scenario("acc_speed").with_overrides(t_end=5.0)
    ref = s.reference()
    m = get_model("acc")
    plant = SampledPlant(ZohPropagator(m, s.model_params), s.x0, 0.01)
    ev = {round(t * 100): u for t, u in zip(ref.event_times, ref.controls)}
    states = []
    for k in range(501):
        states.append(plant.advance(k).copy())
        if k in ev:
            plant.hold(ev[k])
    np.testing.assert_array_equal(np.array(states), ref.p)


def test_pace_counts_late_samples_and_missed_ticks():
    pace = Pace(period_s=0.001)                       # 1 ms per sample
    pace.start(1_000_000_000)
    ms = 1_000_000
    assert pace.due(1_000_000_000 + 1 * ms, 0) == 1   # one tick, one sample
    pace.published(1, 1_000_000_000 + 1 * ms)
    assert pace.due(1_000_000_000 + 5 * ms, 1) == 4   # three ticks missed: catch up
    for k in range(2, 6):
        pace.published(k, 1_000_000_000 + 5 * ms)
    assert pace.late == 2                               # samples 2 and 3 (> 1 ms late)
    assert pace.max_lateness_ns == 3 * ms
    s = pace.stats(sim_t=5 * 0.01)                    # h = 10 ms at factor 10
    assert s["achieved_real_time_factor"] == pytest.approx(10.0)
    assert s["late_samples"] == 2 and s["max_lateness_s"] == pytest.approx(0.003)


def test_realtime_control_acts_from_its_arrival_rounded_to_a_substep():
    # x' = u: a control arriving 0.3 h after sample 0 acts for 0.7 h until sample 1
    m = get_model("integrator")
    h = 0.01
    plant = SampledPlant(ZohPropagator(m, m.make_params()), [0.0], h)
    plant.advance(0)
    plant.hold_from(np.array([1.0]), 0.3 * h + 1e-9)
    j = round(0.3 * SampledPlant.SUBSTEPS)
    assert plant.t0 == pytest.approx(j * h / SampledPlant.SUBSTEPS)
    assert plant.advance(1)[0] == pytest.approx((SampledPlant.SUBSTEPS - j) * h
                                                 / SampledPlant.SUBSTEPS, rel=1e-12)
    assert plant.advance(2)[0] == pytest.approx(h + (SampledPlant.SUBSTEPS - j) * h
                                       / SampledPlant.SUBSTEPS, rel=1e-12)


def test_a_substep_transition_is_the_matrix_exponential_over_its_span():
    """j substeps as the product of the power-of-two transitions over j's bits."""
    from scipy.linalg import expm
    m = get_model("acc")
    prop, h = ZohPropagator(m, m.make_params()), 0.01
    plant = SampledPlant(prop, [40.0, 20.0, 0.0], h)
    z = [40.0, 20.0, -0.5, 0.3, 1.0]
    for j in (0, 1, 2, 3, 511, 512, 700, 1023, SampledPlant.SUBSTEPS):
        want = expm(prop.M * (j * h / SampledPlant.SUBSTEPS)) @ np.array(z)
        np.testing.assert_allclose(plant._transition(j, z), want, rtol=1e-12, atol=1e-12)


def test_round_robin_is_set_for_the_block_and_restored():
    import os

    from lyapet_plant_sim.core.process import round_robin
    before = os.sched_getscheduler(0)
    with round_robin(5) as refused:
        if refused is None:                           # root (CI): really in SCHED_RR
            assert os.sched_getscheduler(0) == os.SCHED_RR
            assert os.sched_getparam(0).sched_priority == 5
        else:
            assert "needs root or CAP_SYS_NICE" in refused
    assert os.sched_getscheduler(0) == before
    with round_robin(0) as refused:                   # 0: the normal scheduler, untouched
        assert refused is None and os.sched_getscheduler(0) == before


class _FakePlant:
    """What SharedTick uses of a plant_sim node: create_timer, destroy_timer, tick and
    its pace."""

    def __init__(self):
        from lyapet_plant_sim.core.plant_loop import Pace
        self.pace, self.ticks, self.timers, self.callback_errors = Pace(0.01), 0, [], {}
        self.context = None

    def create_timer(self, period, callback, clock=None):
        self.timers.append(callback)
        return callback

    def destroy_timer(self, timer):
        self.timers.remove(timer)

    def tick(self):
        self.ticks += 1


def test_a_shared_tick_starts_its_plants_together_and_ticks_each_once(monkeypatch):
    from lyapet_plant_sim.node import shared_tick
    monkeypatch.setattr(shared_tick, "steady_ns", lambda: 3_000)
    tick = shared_tick.SharedTick(0.01, expected=2)
    a, b = _FakePlant(), _FakePlant()
    assert tick.join(a, 1_000) is None                 # waits for the other plant
    tick._on_tick()
    assert not tick.started and a.ticks == 0 and a.pace.start_ns is None
    assert tick.join(b, 2_000) is None and len(a.timers) == 1 and not b.timers
    tick._on_tick()                                    # both in: their schedules start
    assert tick.started and a.pace.start_ns == b.pace.start_ns == tick._phase_ns
    assert a.ticks == b.ticks == 0
    for _ in range(3):
        tick._on_tick()
    assert a.ticks == b.ticks == 3
    c = _FakePlant()                                   # a late joiner: on the tick's phase
    start = tick.join(c, tick._phase_ns + 5 * tick.period_ns + 1234)
    assert start == tick._phase_ns + 5 * tick.period_ns
    for p in (a, b, c):
        tick.leave(p)
    assert not a.timers and tick._timer is None        # the timer went with the last one


def test_a_shared_tick_starts_without_a_plant_that_never_comes(monkeypatch):
    from lyapet_plant_sim.node import shared_tick
    now = [0]
    monkeypatch.setattr(shared_tick, "steady_ns", lambda: now[0])
    tick = shared_tick.SharedTick(0.01, expected=3, start_timeout_s=1.0)
    a = _FakePlant()
    tick.join(a, 0)
    now[0] = 999_000_000
    tick._on_tick()
    assert not tick.started
    now[0] = 1_000_000_000
    tick._on_tick()
    assert tick.started and a.pace.start_ns == 1_000_000_000


def test_a_shared_tick_with_a_start_file_waits_for_it_once_ready(monkeypatch, tmp_path):
    from lyapet_plant_sim.node import shared_tick
    now = [0]
    monkeypatch.setattr(shared_tick, "steady_ns", lambda: now[0])
    start = tmp_path / "start"
    tick = shared_tick.SharedTick(0.01, expected=1, start_timeout_s=1.0,
                                  start_file=str(start))
    a = _FakePlant()
    tick.join(a, 0)
    tick._on_tick()
    assert tick.ready and not tick.started              # ready: the parent may say go
    start.touch()
    now[0] = 10_000_000
    tick._on_tick()
    assert tick.started and a.pace.start_ns == 10_000_000


def test_a_run_directory_whose_owner_is_gone_is_removed_by_the_next_sweep(tmp_path):
    # a SIGKILL leaves no finally: the next lyapet command removes what the dead process
    # left (its key above all), nothing of a live owner's and nothing else
    import subprocess
    import sys

    from lyapet_plant_sim.core.process import private_prefix, remove_stale_dirs
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    gone = tmp_path / f"lyapet-key-{pid}-abc123"
    gone.mkdir()
    (gone / "run.key").write_text("secret")
    mine = tmp_path / f"{private_prefix('run')}xyz"          # this process: alive
    mine.mkdir()
    other = tmp_path / f"lyapet-key-{pid}"                   # not a private dir's name
    other.mkdir()
    plain = tmp_path / f"lyapet-fleet-{pid}-file"
    plain.write_text("")                                     # a file, not a directory
    assert remove_stale_dirs(tmp_path) == [gone.name]
    assert not gone.exists() and mine.exists() and other.exists() and plain.exists()
    assert remove_stale_dirs(tmp_path) == []
