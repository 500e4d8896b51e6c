"""``diagnostic_msgs`` records of lyapet: event records, health incidents and node stats.

A ``DiagnosticStatus`` carries key/value strings; :func:`diagnostic_values` reads them
back. Health records (WARN, one per incident) and stats (OK) go to ``/diagnostics``, the
topic ``rqt_robot_monitor`` and the diagnostic aggregator read.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from lyapet_plant_sim.wire.records import HEALTH, record_name

__all__ = ["diagnostic", "health", "diagnostic_values", "value_text", "Record", "Burst",
           "LogLimit", "Limits"]


def diagnostic(stamp: Time, name: str, message: str, values: dict,
               level: bytes = DiagnosticStatus.OK,
               hardware_id: str = "") -> DiagnosticArray:
    """A one-status ``DiagnosticArray`` with ``values`` as key/value strings."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    st = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)
    st.values = [KeyValue(key=k, value=value_text(v)) for k, v in values.items()]
    arr.status = [st]
    return arr


def health(stamp: Time, node: str, message: str, rejected: dict, counters: dict
           ) -> DiagnosticArray:
    """One WARN status ``<node>: health``: ``rejected.<kind>`` counts and the node's other
    counters, published on each incident."""
    values = {f"rejected.{k}": v for k, v in sorted(rejected.items())}
    values.update(counters)
    return diagnostic(stamp, record_name(node, HEALTH), message, values,
                      DiagnosticStatus.WARN)


def value_text(v) -> str:
    """A record value as its key/value string (floats exactly, NaN as ``nan``)."""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def diagnostic_values(status: DiagnosticStatus) -> dict:
    """Key/values of a status back as a dict of strings."""
    return {kv.key: kv.value for kv in status.values}


class Record:
    """A one-status ``DiagnosticArray`` reused for every record with the same keys (the
    monitor's event records): only the stamp, the message and the values change, so no
    ``KeyValue`` is built per record."""

    def __init__(self, name: str, keys: list[str], level: bytes = DiagnosticStatus.OK):
        self.msg = DiagnosticArray()
        self._kv = [KeyValue(key=k) for k in keys]
        self._status = DiagnosticStatus(level=level, name=name, values=self._kv)
        self.msg.status = [self._status]

    def fill(self, stamp: Time, message: str, values: list) -> DiagnosticArray:
        """The record with these ``values``, in the order of the keys."""
        self.msg.header.stamp = stamp
        self._status.message = message
        for kv, v in zip(self._kv, values, strict=True):
            kv.value = value_text(v)
        return self.msg


class Burst:
    """At most ``n`` records per ``window_ns`` of the steady clock for each kind, so that a
    flood of bad messages does not become a flood on ``/diagnostics`` (the counters in the
    next record that passes still count every one)."""

    def __init__(self, n: int = 10, window_ns: int = 1_000_000_000):
        self.n, self.window_ns = n, window_ns
        self._seen: dict[str, tuple[int, int]] = {}      # kind -> (window start, count)

    def allow(self, kind: str, now_ns: int) -> bool:
        """Whether a record of ``kind`` may go out at ``now_ns``."""
        start, count = self._seen.get(kind, (now_ns, 0))
        if now_ns - start >= self.window_ns:
            start, count = now_ns, 0
        self._seen[kind] = (start, count + 1)
        return count < self.n


class LogLimit:
    """At most one log line per key and second, decided before the line is even formatted.

    rclpy's own ``throttle_duration_sec`` inspects the caller's frame on every call (0.6 ms
    a call measured here), which a flood of forged messages turns into a saturated core and
    a stalled loop; this costs a dictionary look-up. ``logger`` is the node's logger.
    """

    def __init__(self, logger, period_ns: int = 1_000_000_000):
        self._log = logger
        self._burst = Burst(n=1, window_ns=period_ns)

    def warning(self, key: str, now_ns: int, text) -> None:
        """Log ``text()`` (a callable: built only when it is logged) as a WARN, unless a
        line of ``key`` went out less than a period ago."""
        if self._burst.allow(key, now_ns):
            self._log.warning(text())


class Limits(NamedTuple):
    """A node's rate limits for a flood of bad messages: its health ``records`` (at most
    10 a second per kind) and its ``log`` lines (one a second per key)."""

    records: Burst
    log: LogLimit

    @classmethod
    def of(cls, logger) -> Limits:
        """Fresh limits for a node's ``logger``."""
        return cls(Burst(), LogLimit(logger))
