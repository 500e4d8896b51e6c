"""Text for people: summaries and tables of run results, and the check of a DDS run
against its offline reference. ROS-free. The lines about a DDS run's traffic are
:mod:`lyapet_ros.meter.summary_text`'s (the traffic meter prints them too).
"""
from __future__ import annotations

import math

import numpy as np

from lyapet_plant_sim.core.numerics import percentiles
from lyapet_ros.core.dds_report import DdsReport
from lyapet_ros.core.rate import FLOOR_FACTOR, v_floor
from lyapet_ros.core.result import RunResult, interval_stats, paper_metrics
from lyapet_ros.meter.summary_text import (
    TABLE_HEADER,
    certificate_verdict,
    fmt,
    format_table,
    rate_text,
    result_row,
    saturated_text,
    status_line,
    traffic_lines,
)

__all__ = ["fmt", "format_table", "format_summary", "actuation_lines", "compare_with_reference",
           "format_comparison", "certificate_verdict", "saturation_lines", "saturated_text",
           "rate_lines"]


def saturation_lines(r: RunResult) -> list[str]:
    """The actuator's saturation (docs/saturation.md): the limits, how many controls
    saturated and when saturated controls were in force (none when no control did, or
    the limits are not known)."""
    s = r.saturation
    if s is None or s.guaranteed:
        return []
    names = ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi in
                      zip(r.input_names, s.u_min, s.u_max))
    iv = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in s.intervals[:3].tolist())
    more = f" and {len(s.intervals) - 3} more" if len(s.intervals) > 3 else ""
    return [f"actuator limits {names}: {saturated_text(r)}; saturated controls in force "
            f"over {iv}{more} s ({s.time_s:.6g} s in all): the decay bound is not "
            f"guaranteed there nor after (docs/saturation.md)"]


def format_summary(r: RunResult) -> str:
    """A few human-readable lines for a result."""
    ie, pm = interval_stats(r.event_times), paper_metrics(r.event_times, r.t_end)
    state = ", ".join(f"{n}={v:.6g}" for n, v in zip(r.state_names, r.final_state))
    ctrl = ", ".join(f"{n}={v:.6g}" for n, v in zip(r.input_names, r.controls[-1]))
    sat = r.saturation
    if sat is not None and sat.saturated.size and sat.saturated[-1]:
        applied = np.clip(r.controls[-1], sat.u_min, sat.u_max)
        ctrl += " (saturated: applied as " + ", ".join(
            f"{n}={v:.6g}" for n, v in zip(r.input_names, applied)) + ")"
    h = r.sample_period
    return "\n".join([
        f"scenario {r.scenario}  strategy {r.strategy}  source {r.source}"
        + (f" (h = {h:g} s)" if h else "")
        + f"  sigma {r.sigma:g}  t_end {r.t_end:g} s  status {r.status}",
        f"control events {r.n_events}  first event after t0 {fmt(pm['first_event'])} s  "
        f"inter-event min {fmt(ie['min'])} / mean {fmt(ie['mean'])} / max {fmt(ie['max'])} "
        f"s  rate {fmt(pm['average_frequency_hz'])} Hz after t1",
        f"decay bound V <= Gamma^-1(Gamma(V0) - sigma t) held: {'yes' if r.bound_ok else 'NO'}"
        f" (worst V/bound {r.max_ratio:.9f} over {r.n_checked} states)"
        + ("" if r.floor_since is None else
           f"; from t = {r.floor_since:g} s the bound is under the ultimate level V_ult = "
           f"{r.v_ult:g} and V is judged against it" if r.v_ult > v_floor(r.v_zero) else
           f"; from t = {r.floor_since:g} s the bound is under the numerical floor "
           f"{v_floor(r.v_zero):g} = {FLOOR_FACTOR:g} v_zero and V is judged against the floor"
           + (" (control frozen at U(0): the equilibrium)" if r.status == "equilibrium"
              else ""))
        + ("" if sat is None or sat.guaranteed else f"; not guaranteed: {saturated_text(r)}"),
    ] + rate_lines(r) + [
        f"final state {state}  final control {ctrl}",
    ] + actuation_lines(r) + saturation_lines(r) + perturbation_lines(r) + robust_lines(r))


def robust_lines(r: RunResult) -> list[str]:
    """The robust rule's practical certificate: its ultimate level, and why it is not
    guaranteed when it is not (docs/robustness.md)."""
    c = r.robust
    if not c:
        return []
    V0 = float(r.V[0]) if r.V.size else math.nan
    head = (f"robust rule: V judged against max(rate bound, V_ult), V_ult = "
            f"{c['V_ult']:.6g} ({c['V_ult'] / V0:.3g} V(x0)); no event for the rate below "
            f"V_reg = {c['V_reg']:.6g}; events above it at least {c['dwell_s']:g} s apart"
            if c["useful"] else f"robust rule: not guaranteed, no useful guarantee "
            f"(the sample-aware rule ran instead): {c['why']}")
    lines = [head]
    if c["exceeded"]:
        lines.append("not guaranteed: the plant exceeded the declared bounds: "
                     + "; ".join(c["exceeded"]))
    return lines


def perturbation_lines(r: RunResult) -> list[str]:
    """What the plant added to the model (none: the plant was the model)."""
    d = r.perturbation
    if not d:
        return []
    parts = []
    if d["measurement_noise"]:
        parts.append(f"measurement noise {d['noise_kind']} |n| <= ("
                     + ", ".join(f"{n}: {b:g}" for n, b in zip(r.state_names,
                                                               d["measurement_noise"]))
                     + f") seed {d['noise_seed']}")
    if d["disturbance"]:
        parts.append(f"disturbance {d['disturbance']} (|w| <= {d['disturbance_bound']:g})")
    if d["plant_model_params"]:
        parts.append(f"mismatch {d['plant_model_params']}")
    return ["plant departs from the model: " + "; ".join(parts)
            + "; the monitor saw the measurements, the verdicts are on the true state"]


def rate_lines(r: RunResult) -> list[str]:
    """The rate on every interval, V(x(t)) <= Gamma^-1(Gamma(V(x(s))) - sigma (t - s)) for
    every checked s <= t (docs/rate.md), and the certificate's verdict (both must hold)."""
    if r.rate is None:
        return []
    v = r.rate
    return [f"rate on every interval V(t) <= Gamma^-1(Gamma(V(s)) - sigma (t - s)) held: "
            f"{'yes' if v.ok else 'NO'} (worst {rate_text(r)} over {v.n_checked} states)"
            f"; certificate {'held' if r.certificate_held else 'BROKEN'}"]


def actuation_lines(r: RunResult) -> list[str]:
    """The actuation delay (t_n^a - t_n) of a delayed run, its late controls and, over
    DDS, when the controls reached the plant (none when every control acted at its
    event)."""
    a = r.actuation
    if a is None:
        return []
    q = a.to_json(r.event_times)["delay_s"]
    if a.delay_bound <= 0 and not (q["max"] or 0) > 0:
        return []                                     # every control acted at its event
    rule = (f"delay-aware rule (lyapet's extension), delay_bound {a.delay_bound:g} s"
            if a.delay_bound > 0 else "the paper's rule (no delay bound)")
    late = (f"{a.late_controls} late controls (after t_n + delay bound: the guarantee does not "
            f"cover the intervals they govern)" if a.late_controls else "no late control")
    lines = [f"actuation delay p50 {fmt(q['p50'])} / p99 {fmt(q['p99'])} / max "
             f"{fmt(q['max'])} s over {q['n']} controls; {rule}; {late}"]
    plant = r.dds.nodes.get("plant_sim") if r.dds is not None else None
    if plant is not None and plant.sim_lag_s:
        q = percentiles(plant.sim_lag_s[1:])                 # u0 is awaited, not late
        lines.append(f"arrival at the plant (sim time after the stamp): p50 {fmt(q['p50'])} "
                     f"/ p99 {fmt(q['p99'])} / max {fmt(q['max'])} s")
    return lines


def _saturation_comparison(run: RunResult, reference: RunResult) -> list[str]:
    """Saturated controls over DDS next to the offline reference (none when neither saw
    one)."""
    both = (run.saturation, reference.saturation)
    if all(s is None or s.guaranteed for s in both):
        return []
    dds, off = (("unknown" if s is None else saturated_text(r))
                for s, r in zip(both, (run, reference)))
    return [f"actuator saturation: DDS {dds}; offline {off} (docs/saturation.md)"]


def compare_with_reference(run: RunResult, reference: RunResult) -> dict:
    """A run's controls against the offline sampled reference: counts, stamps, values."""
    a_t = np.round(run.event_times * 1e9).astype(np.int64)
    b_t = np.round(reference.event_times * 1e9).astype(np.int64)
    same_count = a_t.size == b_t.size
    same_stamps = same_count and bool(np.all(a_t == b_t))
    du = (float(np.max(np.abs(run.controls - reference.controls)))
          if same_count and a_t.size else None)
    return {"same_count": same_count, "same_stamps": same_stamps, "max_abs_control_diff": du,
            "identical": bool(same_stamps and du is not None and du <= 1e-12)}


def format_comparison(run: RunResult, reference: RunResult, check: dict | None) -> str:
    """Table of the DDS-measured traffic next to the offline reference."""
    dds = run.dds if run.dds is not None else DdsReport(clock_mode="")
    rows = [[f"DDS ({dds.clock_mode})", *result_row(run)],
            [f"offline, h = {reference.sample_period:g} s", *result_row(reference)]]
    out = [format_table(TABLE_HEADER, rows)]
    if check is not None:
        out.append("DDS controls identical to the offline reference (count, stamps, values "
                   f"to 1e-12): {'yes' if check['identical'] else 'NO'} {check}")
    return "\n".join([*out, *traffic_lines(run), *_saturation_comparison(run, reference),
                      status_line(run)])
