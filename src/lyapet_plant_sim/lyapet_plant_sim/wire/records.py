"""The records lyapet's nodes put on ``events`` and ``/diagnostics``, in one table.

A record is a ``DiagnosticStatus`` named ``<node>: <kind>`` whose key/value strings are
the record's fields. The kinds:

* ``event`` (trigger_monitor, on ``events``): one per event of eq. (alg1) --
  :data:`EVENT_KEYS`, then ``u.<input>`` per input (:func:`event_keys`);
* ``parameter`` (trigger_monitor, on ``events``): sigma changed from ``t`` on --
  :data:`PARAMETER_KEYS`;
* ``run`` (plant_sim, on ``/diagnostics``): the session is over, with how many samples it
  published -- :data:`RUN_KEYS`;
* ``health`` (every node, WARN): one per incident, ``rejected.<kind>`` counts and the
  node's counters;
* ``authentication`` and ``control writer`` (plant_sim, ERROR / WARN): a refused message
  that is evidence of another run, a second control writer.

The module is ROS-free: it names and reads records; :mod:`.diagnostics` builds the
messages.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = ["EVENT", "PARAMETER", "RUN", "HEALTH", "AUTHENTICATION", "CONTROL_WRITER",
           "EVENT_KEYS", "PARAMETER_KEYS", "RUN_KEYS", "record_name", "record_kind",
           "event_keys", "EventRecord", "ParameterRecord", "RunRecord"]

EVENT, PARAMETER, RUN, HEALTH = "event", "parameter", "run", "health"
AUTHENTICATION, CONTROL_WRITER = "authentication", "control writer"

#: the keys of an event record (then ``u.<input>`` for each input)
EVENT_KEYS = ("event_index", "t_n", "V", "W", "threshold", "sigma", "dt_since_previous",
              "frozen", "controls_published")
#: the keys of a parameter record: sigma is ``sigma`` from ``t`` on (``previous`` before)
PARAMETER_KEYS = ("t", "sigma", "previous")
#: the keys of the plant's run record
RUN_KEYS = ("session", "samples_published", "last_sample")


def record_name(node: str, kind: str) -> str:
    """The status name of a ``kind`` record of ``node``: ``<node>: <kind>``."""
    return f"{node}: {kind}"


def record_kind(name: str) -> str | None:
    """The kind of a record from its status name (None: not a lyapet record name)."""
    node, sep, kind = name.rpartition(": ")
    return kind if sep and node else None


def event_keys(input_names: Sequence[str]) -> list[str]:
    """The keys of an event record for a plant with these inputs."""
    return [*EVENT_KEYS, *(f"u.{k}" for k in input_names)]


@dataclass(frozen=True)
class EventRecord:
    """What the meter reads of an event record."""

    event_index: int
    t_n: float
    controls_published: int

    @classmethod
    def decode(cls, values: Mapping[str, str]) -> EventRecord:
        """From the record's key/value strings (missing keys: 0, nan, 0)."""
        return cls(int(values.get("event_index", 0)), float(values.get("t_n", "nan")),
                   int(values.get("controls_published", 0)))


@dataclass(frozen=True)
class ParameterRecord:
    """sigma is ``sigma`` from sim time ``t`` on; ``previous`` before."""

    t: float
    sigma: float
    previous: float

    def values(self) -> list[float]:
        """The values in the order of :data:`PARAMETER_KEYS`."""
        return [self.t, self.sigma, self.previous]

    @classmethod
    def decode(cls, values: Mapping[str, str]) -> ParameterRecord:
        """From the record's key/value strings."""
        return cls(float(values["t"]), float(values["sigma"]),
                   float(values.get("previous", "nan")))


@dataclass(frozen=True)
class RunRecord:
    """The plant's last word of a session: how many samples it published."""

    session: str
    samples_published: int
    last_sample: int

    def values(self) -> dict:
        """The key/values of the record."""
        return {"session": self.session, "samples_published": self.samples_published,
                "last_sample": self.last_sample}

    @classmethod
    def decode(cls, values: Mapping[str, str]) -> RunRecord | None:
        """From the record's key/value strings (None: not a run record's values)."""
        if "samples_published" not in values:
            return None
        return cls(values.get("session", ""), int(values["samples_published"]),
                   int(values.get("last_sample", -1)))
