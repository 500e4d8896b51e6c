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

from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.params import param, validate
from lyapet_plant_sim.ros_io import (QOS_CONTROL_PUB, QOS_CONTROL_SUB_METER, QOS_STATE,
                                     QOS_SYNC, QOS_SYNC_PUB, TOPIC_CONTROL, TOPIC_STATE,
                                     TOPIC_SYNC,
                                     sync_msg, time_to_ns)
from lyapet_plant_sim.ros_main import run_node
from lyapet_plant_sim.ros_params import declare_dataclass

__all__ = ["RelayConfig", "LossyRelay", "main"]


@dataclass(frozen=True)
class RelayConfig:
    """Settings of the lossy relay."""

    loss: float = param(0.0, "probability of dropping a state message", low=0.0, high=1.0,
                        high_open=True)
    delay: float = param(0.0, "sim-time delay of every control [s]", low=0.0)
    seed: int = param(0, "seed of the drop sequence", low=0)

    def __post_init__(self) -> None:
        validate(self)


class LossyRelay(Node):
    """The lossy relay node (see the module docstring)."""

    def __init__(self, node_name: str = "lossy_relay", **kwargs):
        super().__init__(node_name, **kwargs)
        self.config = RelayConfig(**declare_dataclass(self, RelayConfig))
        self._rng = np.random.default_rng(self.config.seed)
        self._delay_ns = int(round(self.config.delay * 1e9))
        self._held: list[tuple[int, JointState]] = []    # (release at ns, control)
        self._released_ns: int | None = None
        self._seen_ns = -(2 ** 62)                      # newest control received
        self._pending_sync: list[TimeReference] = []
        self._last_state_ns = -1
        self.dropped = 0
        self.forwarded = 0
        self.delivered = 0
        self._state_out = self.create_publisher(JointState, "state_out", QOS_STATE)
        self._control_out = self.create_publisher(JointState, "control_out", QOS_CONTROL_PUB)
        self._sync_out = self.create_publisher(TimeReference, "sim_sync_out", QOS_SYNC_PUB)
        self.create_subscription(JointState, TOPIC_STATE, self._on_state, QOS_STATE)
        self.create_subscription(JointState, TOPIC_CONTROL, self._on_control,
                                 QOS_CONTROL_SUB_METER)
        self.create_subscription(TimeReference, TOPIC_SYNC, self._on_sync, QOS_SYNC)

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
            self._on_sync(m)

    def _on_state(self, msg: JointState) -> None:
        t = time_to_ns(msg.header.stamp)
        self._last_state_ns = t
        self._release_due(t)
        if self.config.loss > 0 and self._rng.random() < self.config.loss:
            self.dropped += 1
            self._sync_out.publish(sync_msg(t, self._released_ns, self.get_name()))
            return
        self.forwarded += 1
        self._state_out.publish(msg)

    def _on_sync(self, msg: TimeReference) -> None:
        if time_to_ns(msg.time_ref) > self._seen_ns:
            self._pending_sync.append(msg)            # its control has not arrived yet
            return
        t = time_to_ns(msg.header.stamp)
        self._release_due(self._last_state_ns)
        self._sync_out.publish(sync_msg(t, self._released_ns, self.get_name()))


def main(args=None) -> int:
    """Console script ``lossy_relay``."""
    return run_node("lossy_relay", LossyRelay, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
