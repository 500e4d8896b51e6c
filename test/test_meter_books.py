"""The traffic meter's books without DDS: when a run is complete, incomplete or failed,
settling after the final sample, a plant that is gone or back, and the dds section built
from the books. The relay on the integrator, t_end = 1 s, h = 0.01 s (101 samples)."""
import numpy as np
import pytest

from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.core.dds_report import DdsReport, Messages
from lyapet_ros.core.design_registry import make_design
from lyapet_ros.core.node_config import MeterConfig, MonitorConfig
from lyapet_ros.meter.books import MeterBooks
from lyapet_ros.meter.summary import session_controls, traffic

NS, SECOND = 10**7, 10**9                      # a sample period, a second of steady time
RUN = RunConfig(model="integrator", x0=(1.0,), t_end=1.0, sample_period=0.01)


class NotFinite(ValueError):
    kind = "non_finite"


def state_of(item):
    if not np.isfinite(item).all():
        raise NotFinite("nan")
    return item


def books(settle_timeout=5.0):
    design = make_design("relay", "integrator", {})
    return MeterBooks(design, 0.01, 1.0, MonitorConfig(design="relay", sigma=0.5),
                      MeterConfig(settle_timeout=settle_timeout), state_of)


def a_run(b, ks=range(101), controls=(0, 50), published=None, t0=0):
    """States k h (x = 1 - 0.5 t), two controls and their event records, the run record
    and the final acknowledgement; steady time 1 ms per sample from ``t0``."""
    for k in ks:
        b.add_state(k * NS, np.array([1.0 - 0.5 * k * 0.01]), t0 + k * 10**6)
    for n, k in enumerate(controls):
        b.add_control(k * NS, np.array([-1.0]), t0 + k * 10**6 + 500)
        b.add_event(n, k * 0.01, n + 1, {"event_index": str(n)}, t0 + k * 10**6 + 600)
    b.add_run({"session": "s", "samples_published": published or len(ks),
               "last_sample": 100, "message": "run complete", "failed": False}, t0 + SECOND)
    b.final_ack(controls[-1] * NS, t0 + SECOND)


def test_a_whole_run_is_complete_and_its_dds_section_adds_up():
    b = books()
    a_run(b)
    assert b.complete() and b.finished and b.status == "complete" and b.failure is None
    session = b.book.sessions[-1]
    ctl = session_controls(b, session)
    assert [c[0] for c in ctl] == [0, 50 * NS] and ctl[0][1] == (-1.0,)
    dds = traffic(b, session, ctl, RUN, {"authenticated": False, "rejected": {},
                                         "foreign_keys": {}, "second_sessions": {}}, None)
    assert dds.messages == Messages(control=2, events=2, state=101, state_received=101,
                                    rejected=0)
    assert dds.tally_complete and dds.missing.states == 0
    assert dds.latency_wall_s["n"] == 2 and dds.latency_wall_s["max"] == pytest.approx(500e-9)
    assert dds.loop_samples_per_wall_s == 100 / 0.1          # 100 intervals of 1 ms
    assert DdsReport.from_json(dds.to_json()) == dds          # one schema, through JSON


def test_a_missing_sample_is_incomplete_until_settle_timeout_then_given_up():
    b = books(settle_timeout=2.0)
    a_run(b, ks=[k for k in range(101) if k != 37], published=101)
    assert not b.complete() and b.status == "incomplete" and not b.finished
    assert b.settling_since == SECOND
    assert not b.give_up(SECOND + 2 * SECOND)                   # not yet: 2 s exactly
    assert b.give_up(SECOND + 2 * SECOND + 1) and b.timed_out and b.finished
    assert not b.give_up(10 * SECOND)                           # once
    session = b.book.sessions[-1]
    ranges = traffic(b, session, session_controls(b, session), RUN, {
        "authenticated": False, "rejected": {}, "foreign_keys": {},
        "second_sessions": {}}, None).missing.state_ranges
    assert np.allclose(ranges, [[0.37, 0.37]])


def test_a_failed_plant_or_a_conflict_fails_the_run():
    b = books()
    a_run(b)
    b.add_run({"session": "s", "samples_published": 101, "last_sample": 100,
               "message": "conflict on 'control': a second session", "failed": True}, 0)
    assert b.status == "failed" and b.failure.startswith("plant_sim: conflict")
    c = books()
    c.conflict("cross-talk: a second live run with this key", 5)
    assert c.status == "failed" and c.settling_since == 5 and not c.finished


def test_a_silent_plant_is_gone_and_a_plant_that_is_back_cancels_settling():
    b = books(settle_timeout=1.0)
    assert not b.plant_gone(10 * SECOND, lambda: 0)            # nothing came yet
    b.add_state(0, np.array([1.0]), 0)
    assert not b.plant_gone(SECOND // 2, lambda: 1)
    assert b.plant_gone(SECOND // 2, lambda: 0)                # no writer in the graph
    assert b.plant_gone(SECOND + 1, lambda: 1)                 # silent for settle_timeout
    b.writer_left = True
    assert b.start_settling(SECOND + 1) and not b.start_settling(SECOND + 2)
    assert b.cancel_settling() and b.settling_since is None and not b.writer_left


def test_a_state_that_cannot_be_used_is_counted_and_costs_no_other():
    b = books()
    for k, x in enumerate([1.0, np.nan, 0.99]):
        b.add_state(k * NS, np.array([x]), k)
    b.digest()
    assert b.rejected == {"state": {"non_finite": 1}}
    assert b.book.sessions[-1].states == 2 and b.states_received == 3


def test_frame_values_are_decoded_in_one_batch_and_a_non_finite_one_is_counted():
    # the plant's frames are booked as their values' bytes (little-endian float64): one
    # array per digest; a NaN among them is refused as non_finite, the others kept, in
    # order, beside a state that came as something else (decoded by state_of)
    b = books()
    xs = [1.0, np.nan, 0.98, 0.97]
    for k, x in enumerate(xs):
        b.add_state(k * NS, np.array([x], dtype="<f8").tobytes(), k)
    b.add_state(4 * NS, np.array([0.96]), 4)
    b.digest()
    assert b.rejected == {"state": {"non_finite": 1}}
    s = b.book.sessions[-1]
    assert s.states == 4 and s.last_k == 4 and s.missing == 1 and s.gaps == [[1, 1]]
    assert b.book.state_at(2 * NS).tolist() == [0.98] and b.book.state_at(NS) is None
