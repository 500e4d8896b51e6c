"""The DDS part of a run's result, typed: :class:`DdsReport` (``RunResult.dds``) and the
``stats()`` of each node (:class:`PlantStats`, :class:`MonitorStats`, :class:`MeterStats`,
:class:`RelayStats`).

One JSON schema for every mode (one process, ``--processes``, ``lyapet net``, the fleet):
``to_json`` gives plain JSON types, ``from_json`` reads them back into the same classes
(unknown keys are an error: the schema is the classes). ``PlantStats`` lives in the base
package (:mod:`lyapet_plant_sim.core.plant_watch`), whose node fills it. The fields, their
types and what they mean are listed in ``docs/result_schema.md`` (generated from this module by
``scripts/docs``). The module is ROS-free.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass

from lyapet_plant_sim.core.params import documented
from lyapet_plant_sim.core.plant_watch import PlantStats

__all__ = ["Messages", "Missing", "DdsReport", "PlantStats", "MonitorStats", "MeterStats",
           "RelayStats", "NODE_STATS", "node_stats", "schema_rows", "to_json", "from_json"]


def to_json(obj) -> dict:
    """A report dataclass (nested ones included) as plain JSON types."""
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def from_json(cls: type, data: dict):
    """``cls`` (a report dataclass) from its JSON; unknown keys are an error."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
    hints = typing.get_type_hints(cls)
    return cls(**{k: _typed(hints[k], v) for k, v in data.items()})


def _plain(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_json(v)
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _typed(hint, v):
    for h in (typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)):
        if dataclasses.is_dataclass(h) and isinstance(v, dict):
            return from_json(h, v)
    return v


@dataclass
class MonitorStats:
    """``trigger_monitor``'s counters of a run."""

    published: int = documented("controls published (events)", 0)
    samples: int = documented("samples taken", 0)
    rejected: dict = documented("samples refused, by kind", factory=dict)
    resets: int = documented("sim resets seen", 0)
    dwell_violations: int = documented("events deferred by min_inter_event", 0)
    certificate_violations: list = documented("[t, V / bound] where a violation started",
                                        factory=list)
    rate_violations: list = documented(
        "[t, s, ratio] where a violation of the rate on every interval started: V(x(t)) "
        "above Gamma^-1(Gamma(V(x(s))) - sigma (t - s)) by ratio", factory=list)
    rate_max_ratio: float | None = documented(
        "the worst V(x(t)) / Gamma^-1(Gamma(V(x(s))) - sigma (t - s)) over the measured "
        "samples s <= t (null before any)", None)
    sigma_changes: list = documented("[from t, sigma] of each change at run time", factory=list)
    missed_samples: int = documented("samples never taken (a gap of more than h between two "
                                     "taken: lost on a best-effort state stream)", 0)
    longest_gap_samples: int = documented("the longest run of missed samples", 0)
    uncovered: list = documented(
        "[from, to] where missed samples left the sample-aware or delay-aware rule's "
        "prediction short: the rule's argument does not cover these intervals "
        "(docs/rate.md)", factory=list)
    callback_errors: dict = documented("exceptions in callbacks, by callback", factory=dict)
    auth: dict = documented("authentication counters", factory=dict)
    failed: str | None = documented("why the monitor stopped acting (a conflict, an error "
                                    "in a callback; None: it did not)", None)


@dataclass
class MeterStats:
    """``traffic_meter``'s counters of a run."""

    controls: int = documented("controls received", 0)
    events: int = documented("event records received", 0)
    states: int = documented("authentic states received", 0)
    rejected: dict = documented("messages refused for content or size, by topic and kind",
                          factory=dict)
    complete: bool = documented("every sample, control and event record arrived", False)
    callback_errors: dict = documented("exceptions in callbacks, by callback", factory=dict)
    states_deserialised: int = documented("states not laid out as the plant's frames", 0)
    auth: dict = documented("authentication counters", factory=dict)


@dataclass
class RelayStats:
    """``lossy_relay``'s counters of a run."""

    loss: float = documented("state drop probability", 0.0)
    delay: float = documented("sim-time delay of every control [s]", 0.0)
    seed: int = documented("seed of the drop sequence", 0)
    dropped: int = documented("states dropped", 0)
    forwarded: int = documented("states forwarded", 0)
    refused: dict = documented("messages refused, by kind", factory=dict)
    delivered: int = documented("controls delivered", 0)
    callback_errors: dict = documented("exceptions in callbacks, by callback", factory=dict)


#: the stats class of each node, by node name
NODE_STATS = {"plant_sim": PlantStats, "trigger_monitor": MonitorStats,
              "traffic_meter": MeterStats, "lossy_relay": RelayStats}


def node_stats(name: str, data: dict):
    """A node's ``stats()`` as its class (by the node's name), from their JSON."""
    return from_json(NODE_STATS[name], data)


@dataclass
class Messages:
    """What the meter booked of the run's last session."""

    control: int = documented("controls received", 0)
    events: int = documented("event records received", 0)
    state: int = documented("states of the last session booked", 0)
    state_received: int = documented("authentic states received (every session)", 0)
    rejected: int = documented("messages refused for content or size", 0)


@dataclass
class Missing:
    """What did not arrive."""

    controls: int = documented("controls the monitor published that never came", 0)
    events: int = documented("event records published that never came", 0)
    states: int = documented("samples of the horizon that never came", 0)
    state_ranges: list = documented("[from t, to t] of the missing samples (at most 100)",
                              factory=list)


@dataclass
class DdsReport:
    """The traffic a run put on DDS, as the traffic meter booked it, and what the runner
    adds (every node's stats, the processes, the wall time; ``lyapet net``: the bed and
    the wire)."""

    clock_mode: str = documented("lockstep or realtime", "lockstep")
    real_time_factor: float = documented("realtime: sim seconds per wall second", 1.0)
    messages: Messages = documented("what was booked", factory=Messages)
    rejected: dict = documented("messages refused for content or size, by topic and kind",
                          factory=dict)
    failure: str | None = documented("why the run failed (None: it did not)", None)
    conflicts: list = documented("evidence of a second live run with this key", factory=list)
    monitor_published: int = documented("controls the monitor says it published", 0)
    monitor_sessions: list = documented("the monitor's sessions, from its event records",
                                  factory=list)
    tally_complete: bool = documented("controls received = published = event records", False)
    missing: Missing = documented("what did not arrive", factory=Missing)
    sessions: list = documented("the books of every plant session the state stream showed",
                          factory=list)
    plant_runs: list = documented("the plant's run records", factory=list)
    authenticated: bool = documented("states and controls were signed and checked", False)
    foreign: dict = documented("messages that failed authentication, by topic and kind",
                         factory=dict)
    cross_talk: dict = documented("other runs' key ids seen, with counts", factory=dict)
    second_sessions: dict = documented("second writers with this run's key, by topic",
                                 factory=dict)
    inter_arrival: dict = documented("inter-event statistics by stamp (sim s) and arrival (wall s)",
                               factory=dict)
    latency_wall_s: dict = documented("state-to-control latency percentiles [wall s]",
                                factory=dict)
    u0_latency_wall_s: float | None = documented("wall seconds from sample 0's arrival at "
                                                 "the meter to u0's: what discovery and the "
                                                 "start-up queue cost", None)
    loop_samples_per_wall_s: float | None = documented("the loop's pace, first to last state",
                                                 None)
    achieved_real_time_factor: float | None = documented("sim span / wall span of the states",
                                                   None)
    sigma_changes: list = documented("[from t, sigma] of each change at run time", factory=list)
    event_records: list = documented("the first 10,000 event records, whole", factory=list)
    event_records_truncated: bool = documented("more event records came than were kept", False)
    recorded: dict | None = documented("the MCAP file written, with message counts", None)
    wire_setup: str = documented("the wire set-up: standard, lean or its levers "
                                 "(docs/network.md)", "standard")
    rebuilt: dict = documented("books the meter rebuilt from what crossed anyway, by book, "
                               "with how (wire: lean)", factory=dict)
    nodes: dict = documented("each node's stats (PlantStats, MonitorStats, ...), by name",
                       factory=dict)
    processes: dict | None = documented("mode (in-process, processes) and peak RSS per process",
                                  None)
    wall_time_s: float | None = documented("wall time of the run [s]", None)
    net: dict | None = documented("lyapet net: the bed (namespaces, links, impairments)", None)
    wire: dict | None = documented("lyapet net: what the captures saw on the wire", None)

    def to_json(self) -> dict:
        """The report as plain JSON types."""
        return to_json(self)

    @classmethod
    def from_json(cls, data: dict) -> DdsReport:
        """The report from its JSON (each node's stats as its class)."""
        report = from_json(cls, data)
        report.nodes = {n: node_stats(n, s) for n, s in report.nodes.items()}
        return report


def schema_rows(cls: type = DdsReport, prefix: str = "dds.") -> list[tuple[str, str, str]]:
    """``(field, type, meaning)`` of every field of ``cls`` and its nested classes, for
    the documented schema."""
    rows, hints = [], typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        name = (getattr(hint, "__name__", None) or str(hint).replace("typing.", "")
                ).replace(" | ", " or ")
        rows.append((prefix + f.name, name, f.metadata.get("doc", "")))
        if dataclasses.is_dataclass(hint):
            rows += schema_rows(hint, f"{prefix}{f.name}.")
    return rows
