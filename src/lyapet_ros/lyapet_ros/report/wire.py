"""The network tables, ROS-free: ``lyapet net``'s wire (what each topic put on the emulated
network, next to what the nodes counted and what a periodic controller would have sent) and
``lyapet fleet``'s vehicles with their aggregate."""
from __future__ import annotations

import math

from lyapet_ros.core.result import RunResult
from lyapet_ros.report.text import fmt, format_table

__all__ = ["LOOP_TOPICS", "GRAPH", "wire_rows", "periodic_estimate", "heaviest_topics",
           "format_wire",
           "format_fleet"]

#: the control loop's topics, in the table's order
LOOP_TOPICS = ("/state", "/control", "/events", "/sim_sync", "/diagnostics")
#: ROS's own traffic (graph cache, logging, parameters), booked together as "ROS graph"
GRAPH = ("ros_discovery_info", "/rosout", "/parameter_events", "/clock", "services")
_COUNTS = ("packets", "bytes", "data_samples", "transmissions", "repairs", "heartbeats",
           "acknacks", "acknacks_nacking", "gaps", "data_frames", "data_bytes")


def _sum(books: list[dict]) -> dict:
    return {k: sum(b.get(k, 0) for b in books) for k in _COUNTS}


def wire_rows(wire: dict) -> dict[str, dict]:
    """The loop's topics, ``ROS graph`` (:data:`GRAPH` and any other ROS topic) and
    ``DDS discovery``, from a report's ``dds.wire``."""
    topics = {k: v for k, v in wire.items() if k != "capture"}
    rows = {t: topics[t] for t in LOOP_TOPICS if t in topics}
    rest = [v for k, v in topics.items() if k not in rows and k != "discovery"]
    if rest:
        rows["ROS graph"] = _sum(rest)
    if "discovery" in topics:
        rows["DDS discovery"] = topics["discovery"]
    return rows


def periodic_estimate(wire: dict, n_samples: int) -> dict | None:
    """What a periodic controller at the same h would put on the same wire for
    ``/control``: one sample per state sample, to as many readers as this run's samples
    went to, each in a frame of the size measured here. Reliability traffic (heartbeats,
    acknowledgements) is not included: ``docs/network.md`` measures periodic runs whole."""
    c = wire.get("/control")
    if not c or not c["data_samples"] or not c["data_frames"]:
        return None
    readers = c["transmissions"] / c["data_samples"]
    frame = c["data_bytes"] / c["data_frames"]
    return {"samples": n_samples, "readers": readers, "frame_bytes": frame,
            "bytes": n_samples * readers * frame}


def heaviest_topics(host: dict, n: int) -> str:
    """A link's ``n`` heaviest topics by share of its bytes (``capture.hosts[h]``, whose
    ``topics`` are sorted heaviest first), e.g. ``"discovery 38 %, /control 16 %"``."""
    total = host.get("bytes") or 0
    return ", ".join(f"{t} {100 * b / total:.0f} %"
                     for t, b in list(host.get("topics", {}).items())[:n]) if total else ""


def format_wire(r: RunResult) -> str:
    """The wire table and the control cross-check of a ``lyapet net`` report."""
    wire = r.dds.wire
    if not wire:
        return ""
    n_events = r.dds.monitor_published or r.n_events
    rows = []
    for name, b in wire_rows(wire).items():
        per_event = b["bytes"] / n_events if n_events else math.nan
        rows.append([name, b["data_samples"], b["transmissions"], b["repairs"],
                     b["heartbeats"], b["acknacks"], b["packets"], b["bytes"],
                     fmt(per_event, ".0f")])
    out = [format_table(["on the wire", "samples", "transmissions", "repairs", "heartbeats",
                         "acknacks", "frames", "bytes", "bytes/event"], rows)]
    c = wire.get("/control", {})
    out.append(f"control samples: {c.get('data_samples', 0)} on the wire (first "
               f"transmissions), {r.dds.messages.control} received by the meter, "
               f"{n_events} published by the monitor")
    n = r.dds.messages.state
    est = periodic_estimate(wire, n)
    if est is not None:
        out.append(f"a periodic controller at h = {r.sample_period:g} s: {n} control samples "
                   f"x {est['readers']:g} readers x {est['frame_bytes']:.0f} B = "
                   f"{est['bytes']:.0f} B of /control (without its heartbeats and "
                   f"acknowledgements), against {c.get('bytes', 0)} B here")
    hosts = wire.get("capture", {}).get("hosts", {})
    wall = r.dds.wall_time_s
    for link, host in (("state", "plant_sim"), ("control", "trigger_monitor")):
        st = hosts.get(host, {})
        if st.get("bytes") and wall:
            top = heaviest_topics(st, 4)
            out.append(f"{link} link ({host}'s egress): {st['frames']} frames, {st['bytes']} "
                       f"B, {8e-3 * st['bytes'] / wall:.1f} kbit/s over the "
                       f"{wall:.1f} s of the run" + (f" ({top})" if top else ""))
    drops = [f"{h} {s['dropped']}" for h, s in hosts.items() if s.get("dropped")]
    if drops:
        out.append("WARNING: the capture itself dropped packets (" + ", ".join(drops) +
                   "): the wire counts are short")
    return "\n".join(out)


def format_fleet(report: dict) -> str:
    """The vehicles of a ``lyapet fleet`` report, one row each, and the aggregate."""
    a = report["aggregate"]
    rows = [[c["name"], ", ".join(f"{v:.4g}" for v in c["x0"]), c["n_events"],
             c["messages"]["state"], c["status"],
             f"{'yes' if c['certificate_held'] else 'NO'} ({c['worst_v_over_bound']:.6f}"
             f" from t0, {fmt(c.get('rate_max_ratio'), '.6f')} on every interval)",
             c["late_samples"]] for c in report["vehicles"]]
    late, q = a["late_fraction"], a["actuation_delay_s"]
    return "\n".join([
        f"fleet {report['scenario']} ({report['strategy']}): {a['n_vehicles']} vehicles in "
        f"{a['processes']} processes, {a['t_end']:g} s at real-time factor "
        f"{a['real_time_factor']:g}, {a['wall_time_s']:.1f} s wall",
        format_table(["vehicle", "x0", "events", "states", "status",
                      "certificate held (worst V/bound)", "late"], rows),
        f"control messages: {a['control_per_s']:.1f}/s for the fleet, against "
        f"{a['periodic_control_per_s']:.0f}/s periodic at h = {a['sample_period']:g} s "
        f"({100 * (a['control_fraction_of_periodic'] or 0):.2f} %); states "
        f"{a['state_per_s']:.0f}/s",
        f"late samples: {a['late_samples']} of {a['samples_published']} "
        f"({fmt(100 * late if late is not None else None, '.3f')} %); CPU "
        f"{fmt(a['cpu_per_vehicle'] and 100 * a['cpu_per_vehicle'], '.2f')} % of a core "
        f"per vehicle while running; every vehicle complete: "
        f"{'yes' if a['all_complete'] else 'NO'}; "
        f"every certificate held: {'yes' if a['all_certificates_held'] else 'NO'}",
        f"actuation delay (a control's effect after its stamp, sim time): p50 "
        f"{fmt(q['p50'])} / p99 {fmt(q['p99'])} / max {fmt(q['max'])} s over {q['n']} "
        f"controls; late controls {a['late_controls']}"
        + (f" (delay_bound {a['delay_bound']:g} s)" if a["delay_bound"] else ""),
        "kept up with real time: " + ("yes" if a.get("kept_up", True) else
                                      f"NO ({a.get('fell_behind') or 'late samples'})"),
        *_host_lines(report),
        *(f"{name} failed: {why}" for name, why in a.get("failed", {}).items())])


def _host_lines(report: dict) -> list[str]:
    """Across hosts: one line per bed host, its nodes and its egress bytes by topic group."""
    out = []
    for host, w in (report.get("hosts_wire") or {}).items():
        nodes = ", ".join(f"{n} {r}s" for r, n in w["nodes"].items() if n)
        groups = ", ".join(f"{g} {b:,}" for g, b in list(w["topic_groups"].items())[:5])
        out.append(f"{host}: {nodes}; sent {fmt(w['bytes'], ',')} B"
                   + (f" ({groups})" if groups else ""))
    return out
