"""Authentication cost for scripts/bench (``--only auth``): what signing and verifying cost
per message, and lockstep throughput with authentication on and off, alternated in one
run so that both see the same machine (every figure as the range over the runs)."""
from __future__ import annotations

import os
import secrets
import time

import numpy as np

from lyapet_plant_sim.wire.auth import Key, Signer, new_session
from lyapet_plant_sim.wire.signing import joint_body
from lyapet_plant_sim.wire.verifier import Verifier
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.runner import RunOptions, run_dds

NAMES = ("d", "v", "a")


def _us_per_call(fn, args: list, repeat: int) -> list[float]:
    """Microseconds per call of ``fn(*a)`` over ``args``, one figure per repetition."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for a in args:
            fn(*a)
        out.append((time.perf_counter() - t0) / len(args) * 1e6)
    return out


def per_message(n: int = 20000, repeat: int = 5) -> dict:
    """Canonical encoding, tag and check of a state message (3 positions, as the plant
    publishes), in microseconds per message. The tags as a frame carries them (bytes: a
    verifier's fast path for the session's next message) and as a message object's
    ``frame_id`` (text: the full path)."""
    key = Key(secrets.token_bytes(32))
    rng = np.random.default_rng(1)
    states = [(k * 10_000_000, NAMES, rng.normal(size=3).tolist()) for k in range(n)]
    bodies = [joint_body(*s) for s in states]
    encode = _us_per_call(joint_body, states, repeat)
    sign, verify, verify_text = [], [], []
    for _ in range(repeat):
        now = time.time_ns()
        signer = Signer(key, "state", new_session(now * 1e-9))
        sign += _us_per_call(signer.sign_bytes, [(b, now + i) for i, b in enumerate(bodies)],
                             1)
        tags = [signer.sign_bytes(b, now + n + i) for i, b in enumerate(bodies)]
        verify += _us_per_call(Verifier(key, "state", now).verify, list(zip(tags, bodies)), 1)
        verify_text += _us_per_call(Verifier(key, "state", now).verify,
                                    [(t.decode(), b) for t, b in zip(tags, bodies)], 1)
    return {"messages": n, "encode_us": [min(encode), max(encode)],
            "sign_us": [min(sign), max(sign)], "verify_us": [min(verify), max(verify)],
            "verify_text_tag_us": [min(verify_text), max(verify_text)]}


def lockstep_on_off(repeat: int, domain_id: int) -> dict:
    """acc_distance lockstep (6,001 samples), authenticated (a fresh key per run, as
    ``lyapet run``) and not (``--no-auth``), alternated; samples per wall second."""
    scen = load_scenario("acc_distance").with_overrides(clock_mode="lockstep")
    runs: dict[str, list[float]] = {"on": [], "off": []}
    for _ in range(repeat):
        for name, key in (("on", None), ("off", "")):
            rep = run_dds(scen, RunOptions(domain_id=domain_id, auth_key_file=key))
            runs[name].append(rep.dds.loop_samples_per_wall_s)
    ratios = [a / b for a, b in zip(runs["on"], runs["off"])]
    return {"samples": int(scen.run.t_end / scen.run.sample_period) + 1,
            "samples_per_wall_s": runs, "ratio_on_to_off": [min(ratios), max(ratios)]}


def bench_auth(repeat: int = 3, domain_id: int | None = None) -> dict:
    domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                           "77"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return {"per_message": per_message(), "lockstep": lockstep_on_off(repeat, domain_id)}
