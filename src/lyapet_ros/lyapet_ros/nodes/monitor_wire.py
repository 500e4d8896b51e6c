"""What the trigger monitor puts on the wire: controls, event and parameter records, the
acknowledgements on ``sim_sync`` and its health records, every one signed and answering
the plant session whose sample it concerns. The records are reused from one event to the
next; the acknowledgement, one per sample, the control and the event record go out as
CDR bytes (:class:`~lyapet_plant_sim.wire.sync_frame.SyncFrame`,
:class:`~lyapet_plant_sim.wire.codec.JointStateLayout`,
:func:`~lyapet_plant_sim.wire.status_frame.status_frame`), without a message object."""
from __future__ import annotations

from rclpy.node import Node

from lyapet_plant_sim.wire import records, topics
from lyapet_plant_sim.wire.codec import NO_CONTROL_NS
from lyapet_plant_sim.wire.diagnostics import Record, health, value_text
from lyapet_plant_sim.wire.signing import TAG_LENGTH, JointFrames, MessageAuth, status_body
from lyapet_plant_sim.wire.status_frame import status_frame
from lyapet_plant_sim.wire.sync_frame import SyncFrame

__all__ = ["MonitorWire"]


class MonitorWire:
    """The monitor's publishers and the messages it reuses.

    Parameters
    ----------
    node : Node
        The monitor node.
    auth : MessageAuth
        Signs every message.
    input_names : sequence of str
        The model's inputs.
    """

    def __init__(self, node: Node, auth: MessageAuth, input_names):
        self.auth, self.name = auth, node.get_name()
        self._control = topics.publisher(node, topics.CONTROL)
        self._events = topics.publisher(node, topics.EVENTS)
        self._sync = topics.publisher(node, topics.SYNC)
        self._diagnostics = topics.publisher(node, topics.DIAGNOSTICS)
        self._sync_frame = SyncFrame(self.name, TAG_LENGTH if auth.on else 0)
        self._controls = JointFrames.of(input_names, "effort", auth.on)
        self._event_name = records.record_name(self.name, records.EVENT)
        self._event_keys = records.event_keys(input_names)
        self._parameter = Record(records.record_name(self.name, records.PARAMETER),
                                 list(records.PARAMETER_KEYS))
        self.control_ns = NO_CONTROL_NS           # the last control's stamp, for the acks

    def control(self, t_ns: int, u, peer: str | None) -> None:
        """The control ``u`` stamped with the sample time ``t_ns`` that fired it."""
        self.control_ns = t_ns
        values = self._controls.layout.pack([float(v) for v in u])
        tag = self.auth.tag_bytes(topics.CONTROL, self._controls.body(t_ns, values), peer)
        self._control.publish(self._controls.layout.frame(t_ns, tag, values))

    def forget_control(self) -> None:
        """A sim reset: no control in force any more."""
        self.control_ns = NO_CONTROL_NS

    def event(self, t_ns: int, n: int, values: list, peer: str | None) -> None:
        """The record of event ``n`` at sim time ``t_ns`` (``values`` in the order of the
        event keys), level OK."""
        status = (0, self._event_name, f"event {n}", "",
                  [(k, value_text(v)) for k, v in zip(self._event_keys, values, strict=True)])
        tag = self.auth.tag_bytes(topics.EVENTS, status_body(t_ns, [status]), peer)
        self._events.publish(status_frame(t_ns, tag, *status))

    def parameter(self, stamp, change: records.ParameterRecord, peer: str | None) -> None:
        """sigma changed from ``change.t`` on."""
        self.auth.publish(self._events, topics.EVENTS, self._parameter.fill(
            stamp, f"sigma {change.previous:g} -> {change.sigma:g}", change.values()),
            peer=peer)

    def acknowledge(self, t_ns: int, peer: str | None) -> None:
        """Sample ``t_ns`` processed; the stamp of the last control in force goes with it
        (``time_ref``)."""
        f, ref = self._sync_frame, self.control_ns
        tag = self.auth.tag_bytes(topics.SYNC, f.body(t_ns, ref), peer)
        self._sync.publish(f.frame(t_ns, tag, ref))

    def health(self, stamp, message: str, rejected: dict, counts: dict) -> None:
        """One WARN health record with the monitor's counters."""
        self.auth.publish(self._diagnostics, topics.DIAGNOSTICS,
                          health(stamp, self.name, message, rejected, counts))
