"""The ``dds`` section of the traffic meter's result: what arrived, what is missing, and
the traffic statistics, from the meter's books (:class:`~lyapet_ros.meter.books.MeterBooks`;
ROS-free)."""
from __future__ import annotations

import numpy as np

from lyapet_plant_sim.core.numerics import percentiles
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.core.dds_report import DdsReport, Messages, Missing
from lyapet_ros.core.result import interval_stats
from lyapet_ros.meter.books import MeterBooks

__all__ = ["session_controls", "traffic", "session_books"]


def session_controls(meter: MeterBooks, session) -> list[tuple[int, tuple, int]]:
    """(stamp, u, arrival) of the controls of ``session``, by stamp: those that arrived
    after the previous session's last state (a session's u0 may arrive before its first
    state does)."""
    m = meter.n_u
    i = session.index if session is not None else 0
    start = meter.book.sessions[i - 1].last_arrival_ns if i > 0 else -1
    out = [(stamp, tuple(meter.ctl_values[i * m:(i + 1) * m]), arrival)
           for i, (stamp, arrival) in enumerate(zip(meter.ctl_stamps, meter.ctl_arrivals,
                                                    strict=True)) if arrival >= start]
    return sorted(out)


def _ranges(meter: MeterBooks, s) -> list[list[float]]:
    """The sim-time ranges of the samples missing from a session, at most 100."""
    h = meter.h
    gaps = ([[0, s.first_k - 1]] if s.first_k > 0 else []) + s.gaps
    if s.last_k < meter.k_final:
        gaps.append([s.last_k + 1, meter.k_final])
    return [[a * h, b * h] for a, b in gaps[:100]]


def session_books(meter: MeterBooks) -> list[dict]:
    """One entry per plant session the state stream showed."""
    out = []
    for s in meter.book.sessions:
        head = s.first_k if s.first_k > 0 else 0
        tail = max(meter.k_final - s.last_k, 0)
        out.append({"index": s.index, "first_t": s.first_ns * 1e-9, "last_t": s.last_ns * 1e-9,
                    "states": s.states, "duplicates": s.duplicates,
                    "out_of_domain": s.out_of_domain,
                    "missing_states": s.missing + head + tail,
                    "missing_ranges": _ranges(meter, s), "max_ratio": s.max_ratio,
                    "rate_max_ratio": None if s.rate is None else s.rate.verdict.max_ratio,
                    "trajectory_step": s.step})
    return out


#: how the meter books events when the monitor sends no event records (wire: lean)
REBUILT_EVENTS = ("from /control: one event per authentic control, t_n its stamp, the "
                  "monitor's count of controls published taken as the controls received "
                  "(reliable, in order: the plant's final acknowledgement names the last "
                  "control, so none is missing before it)")


def traffic(meter: MeterBooks, session, ctl: list, run: RunConfig, auth: dict,
            recorded: dict | None) -> DdsReport:
    """The ``dds`` section (the runner adds ``nodes``, ``processes`` and the wall time):
    the books, the run's clock, the authentication stats and the recording (None: none)."""
    sessions = meter.monitor_sessions()
    published = sum(x["published"] for x in sessions)
    n_ctl, n_ev = len(meter.ctl_stamps), len(meter.ev_index)
    books = session_books(meter)
    last = books[-1] if books else {"states": 0, "missing_states": meter.k_final + 1,
                                    "missing_ranges": []}
    span = ((session.last_arrival_ns - session.first_arrival_ns) * 1e-9
            if session is not None and session.states > 1 else 0.0)
    sim_span = (session.last_ns - session.first_ns) * 1e-9 if session is not None else 0.0
    return DdsReport(
        clock_mode=run.clock_mode, real_time_factor=run.real_time_factor,
        messages=Messages(control=n_ctl, events=n_ev, state=last["states"],
                          state_received=meter.states_received,
                          rejected=sum(n for kinds in meter.rejected.values()
                                       for n in kinds.values())),
        rejected={topic: dict(kinds) for topic, kinds in meter.rejected.items()},
        failure=meter.failure, conflicts=list(meter.conflicts),
        monitor_published=published, monitor_sessions=sessions,
        tally_complete=n_ctl == published == n_ev,
        missing=Missing(controls=max(published - n_ctl, 0), events=max(published - n_ev, 0),
                        states=last["missing_states"], state_ranges=last["missing_ranges"]),
        sessions=books, plant_runs=list(meter.plant_runs),
        # authentication: whether it was on, what failed it, by topic and kind (never
        # booked), other runs' key ids seen (cross-talk) and second writers
        authenticated=auth["authenticated"], foreign=auth["rejected"],
        cross_talk=auth["foreign_keys"], second_sessions=auth["second_sessions"],
        inter_arrival={"by_stamp_sim_s": interval_stats([c[0] * 1e-9 for c in ctl]),
                       "by_arrival_wall_s": interval_stats([c[2] * 1e-9 for c in ctl])},
        latency_wall_s=percentiles(np.frombuffer(meter.latency, dtype=float)
                                   if len(meter.latency) else []),
        u0_latency_wall_s=meter.u0_latency,
        # the loop's own pace: first to last state arrival (no discovery, no start-up)
        loop_samples_per_wall_s=(session.states - 1) / span if span > 0 else None,
        achieved_real_time_factor=sim_span / span if span > 0 else None,
        sigma_changes=[list(x) for x in meter.book.sigmas[1:]],
        event_records=list(meter.event_records),
        event_records_truncated=n_ev > len(meter.event_records),
        recorded=recorded, wire_setup=run.wire,
        rebuilt={"events": REBUILT_EVENTS} if meter.rebuild_events else {})
