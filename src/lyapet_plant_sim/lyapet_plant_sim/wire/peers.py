"""The run's peers channel (``sim_peers``): how the signed nodes of one run find each other.

Every node of a signed run reads and writes the channel; each message is a
sensor_msgs/TimeReference whose ``source`` says what it is, signed like every other
message (so it binds the run's key, its configuration and the session it answers):

========== ============= ======================================================================
kind       from          meaning
========== ============= ======================================================================
ready      traffic_meter it takes the states of the plant session it answers (sent for each
                         copy of that session's sample 0): the plant may start
probe      plant_sim     a new controller session sent a control: is the one the plant
                         follows (the session answered) still there?
alive      trigger       yes, it is (the answer to a probe): two live controllers, a
           monitor       conflict
stop       any node      ``stop: <why>``: the run cannot go on -- two live runs of one
                         configuration share the key file (a conflict), or a node's loop
                         failed; every node of the run ends at once
========== ============= ======================================================================

``header.stamp`` is the sim time the message concerns; ``time_ref`` is 0. Without a key
the channel is not used (nothing on it could be trusted).
"""
from __future__ import annotations

from collections.abc import Callable

from rclpy.node import Node
from sensor_msgs.msg import TimeReference

from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.codec import ns_to_time
from lyapet_plant_sim.wire.signing import AuthError, MessageAuth, Verified
from lyapet_plant_sim.wire.sync_frame import read_sync, sync_body

__all__ = ["PeerChannel", "READY", "PROBE", "ALIVE", "STOP", "KINDS"]

READY, PROBE, ALIVE, STOP = "ready", "probe", "alive", "stop"
KINDS = (READY, PROBE, ALIVE, STOP)
_TEXT_MAX = 400                       # characters of a conflict's text that go out


class PeerChannel:
    """One node's end of the peers channel (signed runs only: ``auth.on``).

    Parameters
    ----------
    node : Node
        The node.
    auth : MessageAuth
        Signs what goes out, verifies what comes in (a message that fails is counted by
        the channel's verifier and never handed on).
    handler : callable
        ``handler(kind, text, verified, stamp_ns)`` for every authentic message of
        another session of the run (``kind`` one of :data:`KINDS`).
    """

    def __init__(self, node: Node, auth: MessageAuth,
                 handler: Callable[[str, str, Verified, int], None]):
        self.auth, self._handler = auth, handler
        self.stop_said = False
        self.refused = 0                       # not a TimeReference of the channel's size
        self._pub = topics.publisher(node, topics.PEERS)
        self._msg = TimeReference()
        topics.subscription(node, topics.PEERS, self._on_data, raw=True)

    def say(self, kind: str, stamp_ns: int = 0, peer: str | None = None,
            text: str = "") -> None:
        """Publish a ``kind`` message about sim time ``stamp_ns`` answering ``peer``."""
        m = self._msg
        m.header.stamp = ns_to_time(stamp_ns)
        m.time_ref = ns_to_time(0)
        m.source = f"{kind}: {text[:_TEXT_MAX]}" if text else kind
        self.auth.publish(self._pub, topics.PEERS, m, peer=peer)

    def stop(self, stamp_ns: int, text: str) -> None:
        """Tell every node of the run that it must end, and why (once per node)."""
        if not self.stop_said:
            self.stop_said = True
            self.say(STOP, stamp_ns, text=text)

    def _on_data(self, data: bytes) -> None:
        f = read_sync(data) if len(data) <= topics.PEERS.max_bytes else None
        if f is None:
            self.refused += 1
            return
        try:
            v = self.auth.verify_tag(topics.PEERS, f.frame_id, sync_body(
                f.stamp_ns, f.source, f.time_ref_ns))
        except AuthError:
            return                             # counted by the channel's verifier
        if v is None or v.session == self.auth.session:
            return                             # unsigned, or this node's own message
        kind, _, text = f.source.partition(": ")
        if kind in KINDS:
            self._handler(kind, text, v, f.stamp_ns)
