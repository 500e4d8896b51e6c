"""What the plant puts on the wire: its state frames (signed), ``/clock`` and its records on
``/diagnostics``, with the publishers they go out on."""
from __future__ import annotations

from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.codec import ns_to_time
from lyapet_plant_sim.wire.peers import PeerChannel
from lyapet_plant_sim.wire.signing import JointFrames, MessageAuth

__all__ = ["PlantWire", "CLOCK_RECHECK"]

#: samples between two questions whether ``/clock`` has readers
CLOCK_RECHECK = 10


class PlantWire:
    """The plant's publishers, and the layout of the controls it reads.

    States go out as CDR frames built from their layout (no message object to fill and
    convert); the last one is kept for a resend, which gets a new tag. Controls laid out
    as the monitor's frames (``controls``) are read the same way.

    Parameters
    ----------
    node : Node
        The plant node.
    auth : MessageAuth
        Signs states and records.
    state_names : list of str
        The model's states.
    input_names : list of str
        The model's inputs.
    publish_clock : bool
        Publish ``/clock`` (sim time) before each state.
    on_peer : callable
        The handler of the run's peers channel (signed runs: :attr:`peers`).
    truth : bool
        The published state is a noisy measurement: the true state goes out on
        ``state_true`` too (signed), for the traffic meter's verdicts.
    """

    def __init__(self, node: Node, auth: MessageAuth, state_names: list[str],
                 input_names: list[str], publish_clock: bool, on_peer=None,
                 truth: bool = False):
        self.auth, self.names = auth, list(state_names)
        self.peers = PeerChannel(node, auth, on_peer) if auth.on and on_peer else None
        self.state = topics.publisher(node, topics.STATE)
        self.state_true = topics.publisher(node, topics.STATE_TRUE) if truth else None
        self.diagnostics = topics.publisher(node, topics.DIAGNOSTICS)
        self.states = JointFrames.of(self.names, signed=auth.on)
        self.controls = JointFrames.of(input_names, "effort", auth.on)   # (read)
        self.last_state: tuple[int, bytes] | None = None
        self._clock_msg = ClockMsg()
        self._clock = topics.publisher(node, topics.CLOCK) if publish_clock else None
        self._clock_readers = 0
        self._clock_samples = CLOCK_RECHECK        # asked at the first sample

    def clock(self, t_ns: int) -> None:
        """``/clock`` at sim time ``t_ns`` (no reader: nothing serialised). Whether it has
        readers is asked every :data:`CLOCK_RECHECK` samples (the question costs more than
        the rest of a sample's /clock): a reader that joins misses at most that many."""
        if self._clock is None:
            return
        self._clock_samples += 1
        if self._clock_samples >= CLOCK_RECHECK:
            self._clock_samples = 0
            self._clock_readers = self._clock.get_subscription_count()
        if self._clock_readers:
            self._clock_msg.clock = ns_to_time(t_ns)
            self._clock.publish(self._clock_msg)

    def pack(self, values: list) -> bytes:
        """A state's values as the little-endian float64 bytes a frame carries."""
        return self.states.layout.pack(values)

    def send_state(self, t_ns: int, values: bytes) -> None:
        """Publish the state of sample time ``t_ns`` (``values``: little-endian float64),
        signed with the next tag, as the serialised JointState DDS carries."""
        tag = self.auth.tag_bytes(topics.STATE, self.states.body(t_ns, values))
        self.state.publish(self.states.layout.frame(t_ns, tag, values))
        self.last_state = (t_ns, values)

    def send_truth(self, t_ns: int, values: bytes) -> None:
        """Publish the true state of sample time ``t_ns`` on ``state_true`` (signed)."""
        tag = self.auth.tag_bytes(topics.STATE_TRUE, self.states.body(t_ns, values))
        self.state_true.publish(self.states.layout.frame(t_ns, tag, values))

    def resend_state(self) -> None:
        """The last state again, with a new tag."""
        self.send_state(*self.last_state)

    def record(self, msg) -> None:
        """A record on ``/diagnostics`` (signed)."""
        self.auth.publish(self.diagnostics, topics.DIAGNOSTICS, msg)

    def readers(self) -> int:
        """The state readers matched."""
        return self.state.get_subscription_count()

    def truth_readers(self) -> int:
        """The ``state_true`` readers matched (a plant without noise: as many as asked)."""
        if self.state_true is None:
            return 1 << 30
        return self.state_true.get_subscription_count()

    def wait_for_state_readers(self, seconds: float) -> None:
        """Wait until every state reader acknowledged what went out (at most ``seconds``)."""
        self.state.wait_for_all_acked(Duration(seconds=seconds))

    def flush_records(self, seconds: float = 1.0) -> None:
        """Wait until the records reached their readers (at most ``seconds``)."""
        self.diagnostics.wait_for_all_acked(Duration(seconds=seconds))
