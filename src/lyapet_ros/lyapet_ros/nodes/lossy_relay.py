"""lossy_relay: drops state messages and delays controls, seeded and deterministic.

Sits between plant_sim and trigger_monitor (no root privileges, no netem):

* ``state`` -> ``state_out``: each sample is dropped with probability ``loss`` (a seeded
  generator, so a run is reproducible); the relay acknowledges a dropped sample on
  ``sim_sync_out`` itself, so a lockstep plant goes on.
* ``control`` -> ``control_out``: a control stamped t_n is delivered at the first sample
  t_k >= t_n + ``delay`` (sim time) and acts from there. ``sim_sync`` -> ``sim_sync_out``
  tells the plant which control it must have applied before the next sample.

With ``loss`` = 0 and ``delay`` = 0 the relay is transparent: the run is identical to the
direct one. Start the monitor with ``-r state:=state_out`` and the plant with
``-r control:=control_out -r sim_sync:=sim_sync_out -p controller:=lossy_relay``.
"""
from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.core.params import node_usage
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.node.main import run_node
from lyapet_plant_sim.node.parameters import (
    declare_dataclass,
    record_node_arguments,
    run_identity,
)
from lyapet_plant_sim.wire import topics
from lyapet_plant_sim.wire.codec import BadMessage, decode_raw, sync_msg, time_to_ns
from lyapet_plant_sim.wire.signing import AuthError, MessageAuth
from lyapet_ros.core.dds_report import RelayStats
from lyapet_ros.core.node_config import RELAY_RUN_FIELDS, RelayConfig

__all__ = ["LossyRelay", "main"]


class LossyRelay(Node):
    """The lossy relay node (see the module docstring)."""

    def __init__(self, node_name: str = "lossy_relay", **kwargs):
        super().__init__(node_name, **kwargs)
        record_node_arguments(self, kwargs.get("cli_args"), kwargs.get("parameter_overrides"))
        self.callback_errors: dict[str, int] = {}
        self.config = RelayConfig(**declare_dataclass(self, RelayConfig))
        self._rng = np.random.default_rng(self.config.seed)
        run = declare_dataclass(self, RunConfig, only=RELAY_RUN_FIELDS)
        self.auth = MessageAuth(self, run["auth_key_file"], run["auth_clock_skew"],
                                run_identity(self))
        self._delay_ns = int(round(self.config.delay * 1e9))
        self._held: list[tuple[int, JointState]] = []    # (release at ns, control)
        self._released_ns: int | None = None
        self._seen_ns = -(2 ** 62)                      # newest control received
        self._pending_sync: list[TimeReference] = []
        self._last_state_ns = -1
        self._dropped_last = False         # the last sample was dropped
        self._peer: str | None = None      # the plant session the states come from
        self.refused = 0                   # messages too big, undecodable or unauthentic
        self.dropped = 0
        self.forwarded = 0
        self.delivered = 0
        self._state_out = topics.publisher(self, topics.STATE, name="state_out")
        self._control_out = topics.publisher(self, topics.CONTROL, name="control_out")
        self._sync_out = topics.publisher(self, topics.SYNC, name="sim_sync_out")
        for topic, take, qos in ((topics.STATE, self._on_state, topics.QOS_STREAM_LIVE),
                                 (topics.CONTROL, self._on_control, topics.QOS_LATCHED_HISTORY),
                                 (topics.SYNC, self._on_sync, None)):
            topics.subscription(self, topic, self._reader(topic, take), qos, raw=True)

    def _reader(self, topic, take):
        """A raw reader of ``topic`` that hands ``take`` the messages of a size lyapet's
        carry (the others are counted in :attr:`refused`)."""
        def read(data: bytes) -> None:
            try:
                msg = decode_raw(data, topic.type, topic.max_bytes)
            except BadMessage:
                self.refused += 1
                return
            take(msg)
        return read

    def _release_due(self, now_ns: int) -> None:
        keep = []
        for at, msg in self._held:
            if at <= now_ns:
                self._control_out.publish(msg)
                self._released_ns = time_to_ns(msg.header.stamp)
                self.delivered += 1
            else:
                keep.append((at, msg))
        self._held = keep

    def _on_control(self, msg: JointState) -> None:
        s = time_to_ns(msg.header.stamp)
        self._seen_ns = max(self._seen_ns, s)
        self._held.append((s + self._delay_ns, msg))
        self._release_due(self._last_state_ns)       # delay 0: straight through
        waiting, self._pending_sync = self._pending_sync, []
        for m in waiting:                             # acks that waited for this control
            self._on_sync(m, verified=True)

    def _on_state(self, msg: JointState) -> None:
        try:          # only the plant's states are relayed; the acks answer its session
            v = self.auth.verify(topics.STATE, msg)
        except AuthError:
            self.refused += 1
            return
        t = time_to_ns(msg.header.stamp)
        again = t == self._last_state_ns and (v is None or v.session == self._peer)
        self._peer = v.session if v is not None else None
        self._last_state_ns = t
        self._release_due(t)
        # a sample the plant sent again meets the fate of its first copy (no new draw: the
        # drop sequence stays the seed's, however often a sample is repeated)
        if again and self._dropped_last or not again and self.config.loss > 0 and (
                self._rng.random() < self.config.loss):
            self._dropped_last = True
            self.dropped += 0 if again else 1
            self._ack(t)
            return
        self._dropped_last = False
        self.forwarded += 1
        self._state_out.publish(msg)

    def _ack(self, t: int) -> None:
        """Acknowledge sample ``t`` to the plant, with the last control released (signed:
        the relay is the plant's acknowledging peer)."""
        m = sync_msg(t, self._released_ns, self.get_name())
        self.auth.publish(self._sync_out, topics.SYNC, m, peer=self._peer)

    def _on_sync(self, msg: TimeReference, verified: bool = False) -> None:
        if not verified:
            try:
                self.auth.verify(topics.SYNC, msg)
            except AuthError:
                return                      # counted in the verifier, never relayed
        if time_to_ns(msg.time_ref) > self._seen_ns:
            self._pending_sync.append(msg)            # its control has not arrived yet
            return
        t = time_to_ns(msg.header.stamp)
        self._release_due(self._last_state_ns)
        self._ack(t)


    def stats(self) -> RelayStats:
        """What the relay did (read by the runner and written at exit)."""
        return RelayStats(loss=self.config.loss, delay=self.config.delay,
                          seed=self.config.seed, dropped=self.dropped,
                          forwarded=self.forwarded, refused=self.refused,
                          delivered=self.delivered,
                          callback_errors=dict(self.callback_errors))


def main(args=None) -> int:
    """Console script ``lossy_relay``."""
    return run_node("lossy_relay", LossyRelay, args, usage=lambda: node_usage(
        "lossy_relay", __doc__.strip(), [(RunConfig, "", "the run", RELAY_RUN_FIELDS),
                                         (RelayConfig, "", "lossy_relay", None)]))


if __name__ == "__main__":
    sys.exit(main())
