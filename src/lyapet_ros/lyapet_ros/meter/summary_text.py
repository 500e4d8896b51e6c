"""The summary of a DDS run in words: the lines ``lyapet run`` prints about the traffic it
measured, which the traffic meter prints too when a run it watched is over. ROS-free; the
offline reference ``lyapet run`` puts beside them is :mod:`lyapet_ros.report.text`'s (the
nodes load no offline simulator).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from lyapet_ros.core.dds_report import DdsReport, to_json
from lyapet_ros.core.result import RunResult, interval_stats, paper_metrics

__all__ = ["fmt", "format_table", "certificate_verdict", "rate_text", "uncovered_text",
           "result_row",
           "TABLE_HEADER",
           "traffic_lines", "status_line", "format_meter_summary", "saturated_text"]

#: the columns of the traffic table (a DDS run, its offline reference)
TABLE_HEADER = ["", "control msgs", "first event [s]", "min [s]", "mean [s]", "max [s]",
                "decay bound held (worst V/bound)", "rate on every interval (worst)"]


def fmt(x: Any, spec: str = ".4g") -> str:
    """A number for a table: ``-`` for None, ``inf`` for infinities, else ``spec``."""
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "nan")
    return format(x, spec)


def format_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A plain aligned text table."""
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join([line, sep, *body])


def certificate_verdict(r: RunResult) -> str:
    """The decay certificate in words: held (the bound from t_0 of eq. (conv-rate1) and the
    rate on every interval) or BROKEN (which, where, and by how much), on how many states
    of the run it was checked when some are missing, not guaranteed when a control
    saturated, and every change of sigma at run time."""
    rate = rate_text(r)
    if r.certificate_held:
        out = f"certificate held (worst V/bound {r.max_ratio:.6f} from t0" + (
            f", {rate} on every interval)" if rate else ")")
    elif not r.bound_ok:
        bad = np.flatnonzero(r.ratio > 1.0) if r.ratio.size else []
        where = f" at t = {r.t[bad[0]]:.6g} s" if len(bad) else ""
        out = f"CERTIFICATE BROKEN (V/bound {r.max_ratio:.6f}{where}" + (
            f"; on every interval {rate})" if rate else ")")
    else:
        out = (f"CERTIFICATE BROKEN: the rate on every interval ({rate}; from t0 held, "
               f"worst V/bound {r.max_ratio:.6f})")
    missing = r.dds.missing.states if r.dds is not None else 0
    if missing:
        out += f", checked on {r.n_checked} states only ({missing} missing)"
    if r.saturation is not None and not r.saturation.guaranteed:
        out += f"; not guaranteed: {saturated_text(r)}"
    gaps = uncovered_text(r)
    if gaps:
        out += f"; not covered by the rule: {gaps}"
    changes = r.dds.sigma_changes if r.dds is not None else []
    if changes:
        out += "; sigma changed at run time: " + ", ".join(
            f"{s:g} from t = {t:.6g} s" for t, s in changes) + (
            f" (from {r.sigma:g}; the certificate is checked piecewise)")
    return out


def uncovered_text(r: RunResult) -> str:
    """Where lost state samples left the monitor's prediction short (``3 intervals after
    lost state samples, 0.04 s in all, from t = 1.23 s``; empty when none)."""
    mon = r.dds.nodes.get("trigger_monitor") if r.dds is not None else None
    gaps = getattr(mon, "uncovered", None) or []
    if not gaps:
        return ""
    total = sum(b - a for a, b in gaps)
    return (f"{len(gaps)} interval{'s' if len(gaps) > 1 else ''} after lost state samples, "
            f"{total:.6g} s in all, from t = {gaps[0][0]:.6g} s (docs/rate.md)")


def rate_text(r: RunResult) -> str:
    """The rate on every interval in a few words (``1.000365 at t = 31.96 s from s =
    31.95 s``; ``1.000000`` when held; empty when it was not checked)."""
    v = r.rate
    if v is None:
        return ""
    if v.ok or v.t is None:
        return f"{v.max_ratio:.6f}"
    return f"{fmt(v.max_ratio, '.6f')} at t = {v.t:.6g} s from s = {v.s:.6g} s"


def saturated_text(r: RunResult) -> str:
    """How many controls the actuator saturated, and from when (``2 of 7 controls
    saturated, from t = 0 s``)."""
    s = r.saturation
    first = s.first(r.event_times)
    return (f"{s.count} of {r.n_events} controls saturated"
            + ("" if first is None else f", from t = {first:g} s"))


def result_row(r: RunResult) -> list[str]:
    """A result's cells of :data:`TABLE_HEADER` (but the first)."""
    ie, pm = interval_stats(r.event_times), paper_metrics(r.event_times, r.t_end)
    held = f"{'yes' if r.bound_ok else 'NO'} ({r.max_ratio:.6f})"
    rate = ("-" if r.rate is None else
            f"{'yes' if r.rate.ok else 'NO'} ({fmt(r.rate.max_ratio, '.6f')})")
    return [str(r.n_events), fmt(pm["first_event"]), fmt(ie["min"]), fmt(ie["mean"]),
            fmt(ie["max"]), held, rate]


def _dds(run: RunResult) -> DdsReport:
    return run.dds if run.dds is not None else DdsReport(clock_mode="")


def traffic_lines(run: RunResult) -> list[str]:
    """The latency, the traffic against a periodic controller's, the message tally."""
    dds, out = _dds(run), []
    lat = dds.latency_wall_s
    if lat.get("n"):
        out.append(f"state-to-control latency (wall): p50 {lat['p50'] * 1e6:.0f} us, p99 "
                   f"{lat['p99'] * 1e6:.0f} us, max {lat['max'] * 1e6:.0f} us over "
                   f"{lat['n']} controls")
    msgs = dds.messages
    if msgs.state:
        out.append(f"control traffic: {msgs.control} messages in {run.t_end:g} s of "
                   f"sim time, {100.0 * msgs.control / msgs.state:.1f}% of the "
                   f"{msgs.state} a periodic controller at h = {run.sample_period:g} "
                   f"s would send")
    out.append(f"messages: {to_json(msgs)}; tally complete (published = received = "
               f"events): {dds.tally_complete}")
    return out


def status_line(run: RunResult) -> str:
    """The run's status (and why it failed) and the certificate's verdict."""
    dds = _dds(run)
    failure = f" ({dds.failure})" if dds.failure else ""
    return f"status {run.status}{failure}; {certificate_verdict(run)}"


def format_meter_summary(run: RunResult, scenario: str, wall_s: float) -> str:
    """What the traffic meter prints when the run is over: the lines ``lyapet run`` prints
    about the traffic (its heading, the DDS row of the table, latency, traffic, tally,
    status and certificate), without the offline reference beside them."""
    dds = _dds(run)
    head = (f"scenario {scenario}: {run.t_end:g} s of sim time over DDS (traffic_meter, "
            f"{dds.clock_mode}) in {wall_s:.2f} s wall")
    table = format_table(TABLE_HEADER, [[f"DDS ({dds.clock_mode})", *result_row(run)]])
    return "\n".join([head, table, *traffic_lines(run), status_line(run)])
