"""The floor of an authenticated lockstep loop in CPython and rclpy, for scripts/bench.

Two nodes on one executor do only the work no lockstep sample of acc_distance can do
without, with lyapet's own wire pieces and closed forms and none of its bookkeeping:

* the *bare plant*, on an acknowledgement: read it (:func:`read_sync`), check its tag
  (:class:`Verifier`, the fast path), advance the state one sample (the plant's cached
  transition on floats, as :class:`SampledPlant` does), check that it is finite, pack,
  sign and write the next state frame;
* the *bare monitor*, on a state frame: read it, check its tag and that its values are
  finite, evaluate V, gamma(V) and W(x, u_0) from the design's :class:`PointForms`,
  compare W with -sigma gamma(V) (eq. (alg1)), sign and write the acknowledgement.

The held control is u_0 = U(x_0) for the whole run (no control messages: they are one
sample in a hundred), so the trajectory and the rule's verdicts have a closed form to be
checked against (:func:`offline`). What each callback costs in situ, and the loop's rate
against the message ping-pong in the same run, is what the per-sample targets and the
lockstep ratio of issue 21 can be set against.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.core.flow import ZohPropagator
from lyapet_plant_sim.core.plant_loop import SampledPlant
from lyapet_plant_sim.core.straight_line import matvec
from lyapet_plant_sim.wire.auth import Key, Signer, new_session
from lyapet_plant_sim.wire.signing import JointFrames
from lyapet_plant_sim.wire.sync_frame import SyncFrame, read_sync
from lyapet_plant_sim.wire.verifier import Verifier
from lyapet_ros.core.trigger import event_margin
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import make_executor

__all__ = ["QOS", "Bare", "bare_loop", "offline"]

_NS = 1_000_000_000
#: the baselines' QoS (the loop's topics are reliable, keep last 10 too)
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Bare:
    """What both bare nodes share: acc_distance's forms, transition, x0, u_0 and sigma."""

    def __init__(self, scenario: str = "acc_distance"):
        s = load_scenario(scenario)
        d = s.design
        self.forms, self.gamma_of, self.sigma = d.forms, d.rate.gamma_of, s.monitor.sigma
        self.h, self.names = s.run.sample_period, list(d.model.state_names)
        self.x0 = s.x0.tolist()
        self.u0 = self.forms.U(self.forms.x(self.x0))
        self.prop = ZohPropagator(d.model, d.model_params)
        self.step = matvec(self.prop.transitions(np.array([self.h]))[0])

    def fires(self, p: list) -> bool:
        """Whether W(x, u_0) >= -sigma gamma(V(x)) at the physical state ``p``, eq. (alg1),
        as the event rule compares them (:func:`event_margin`)."""
        xs, V = self.forms.xV(p)
        return event_margin(self.forms.W(xs, self.u0), self.gamma_of(V), self.sigma)[1]


def offline(n: int, bare: Bare | None = None) -> tuple[list, int]:
    """The bare loop's outcome without DDS, from the plant's own :class:`SampledPlant`
    under u_0: the state at sample ``n`` and how many of the samples 0..n meet the rule's
    condition."""
    bare = bare or Bare()
    plant = SampledPlant(bare.prop, bare.x0, bare.h)
    plant.hold(np.array(bare.u0))
    fired = 0
    for k in range(n + 1):
        fired += bare.fires(plant.advance(k).tolist())
    return plant.p.tolist(), fired


def bare_loop(n: int, domain_id: int, executor: str) -> dict:
    """``n`` lockstep samples of the bare plant and the bare monitor over DDS (reliable,
    keep last 10, as the loop's topics): the rate, the wall microseconds per sample in
    each callback, the last state, the rule's verdicts and both verifiers' counts."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        return _run(n, ctx, executor, Bare())
    finally:
        ctx.try_shutdown()


def _run(n: int, ctx: Context, executor: str, bare: Bare) -> dict:
    key, now = Key(os.urandom(32)), time.time_ns()
    plant_s, monitor_s = new_session(now * 1e-9), new_session(now * 1e-9 + 1e-6)
    states = (Signer(key, "/state", plant_s), Verifier(key, "/state", now - _NS))
    acks = (Signer(key, "/sim_sync", monitor_s), Verifier(key, "/sim_sync", now - _NS))
    frames, sync = JointFrames.of(bare.names), SyncFrame("bare_monitor", len(
        states[0].sign_bytes(b"", now)))
    layout, n_x = frames.layout, len(bare.x0)
    plant = rclpy.create_node("bare_plant", context=ctx)
    monitor = rclpy.create_node("bare_monitor", context=ctx)
    ex = make_executor(executor, ctx)
    state_pub = plant.create_publisher(JointState, "bare_state", QOS)
    ack_pub = monitor.create_publisher(TimeReference, "bare_sync", QOS)
    ns = {"plant": 0, "monitor": 0}
    at = {"k": 0, "z": [*bare.x0, *bare.u0, 1.0], "fired": 0, "done": False}
    clock = time.perf_counter_ns

    def send(k: int, p: list) -> None:
        t_ns, values = round(k * bare.h * _NS), layout.pack(p)
        tag = states[0].sign_bytes(frames.body(t_ns, values), time.time_ns())
        state_pub.publish(layout.frame(t_ns, tag, values))

    def on_state(data: bytes) -> None:
        t0 = clock()
        p = layout.floats(data)
        t_ns, tag, body = frames.parts(data)
        states[1].verify(tag, body)
        if all(map(math.isfinite, p)):            # no verdict on an invalid state
            at["fired"] += bare.fires(p)
        tag = acks[0].sign_bytes(sync.body(t_ns, 0), time.time_ns(), plant_s)
        ack_pub.publish(sync.frame(t_ns, tag, 0))
        ns["monitor"] += clock() - t0

    def on_sync(data: bytes) -> None:
        t0 = clock()
        f = read_sync(data)
        acks[1].verify(f.frame_id, sync.body(f.stamp_ns, f.time_ref_ns), plant_s)
        if at["k"] < n:
            at["k"] += 1
            at["z"] = z = bare.step(at["z"])
            if not all(map(math.isfinite, z)):    # no state out that is not a number
                raise RuntimeError(f"the state at sample {at['k']} is not finite")
            send(at["k"], z[:n_x])
        else:
            at["done"] = True
        ns["plant"] += clock() - t0

    monitor.create_subscription(JointState, "bare_state", on_state, QOS, raw=True)
    plant.create_subscription(TimeReference, "bare_sync", on_sync, QOS, raw=True)
    for node in (plant, monitor):
        ex.add_node(node)
    try:
        wall = _spin(ex, lambda: (state_pub.get_subscription_count() > 0
                                  and ack_pub.get_subscription_count() > 0),
                     lambda: send(0, bare.x0), lambda: at["done"])
    finally:
        for node in (plant, monitor):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown()
    return {"samples": n + 1, "per_wall_s": (n + 1) / wall,
            "monitor_us": ns["monitor"] / (n + 1) * 1e-3,
            "plant_us": ns["plant"] / (n + 1) * 1e-3,
            "last_state": at["z"][:n_x], "fired": at["fired"],
            "accepted": {"state": states[1].accepted, "sim_sync": acks[1].accepted},
            "rejected": {"state": dict(states[1].rejected),
                         "sim_sync": dict(acks[1].rejected)}}


def _spin(ex, matched, start, done, timeout: float = 120.0) -> float:
    """Spin ``ex`` until both writers have their reader (``matched()``), then ``start()``
    the loop and spin until ``done()``: the wall seconds from the start."""
    while not matched():
        ex.spin_once(timeout_sec=0.05)
    t0 = time.perf_counter()
    start()
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise RuntimeError(f"the bare loop did not finish in {timeout:g} s")
        ex.spin_once(timeout_sec=1.0)
    return time.perf_counter() - t0
