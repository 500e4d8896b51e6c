"""Floods from writers without the key, for scripts/bench (``--only attacks``): issue 17's
attacks on a real ``lyapet run --processes`` (lockstep, acc_distance, 20 s), each against
an unattacked run alternated with it in the same bench run. Reported per attack, as the
range over the repetitions: the run's wall time and each node's peak RSS as ratios to the
unattacked run, whether the run was complete and identical to the offline reference, and
what the nodes counted. Targets: peak RSS within 1.5x, wall time within 2x.

The attacker is a process of its own on the run's domain (``python bench_attacks.py
--attacker KIND --kid KID``), publishing raw CDR frames as fast as the kind says:

* ``non_ascii``: states and controls whose tag has the run's key id and a MAC of non-ASCII
  characters, 300 a second each;
* ``million_names``: a JointState of 10^6 names (12 MB) on state and control, 2 a second;
* ``big_frame_id``: a 10 MB frame id on state and control, 2 a second;
* ``random_key_ids``: 2,000 states a second, each signed with a key id never seen before.

Each flood runs twice: as above, and with the attacker also subscribed to ``state`` (a
foreign reader the plant must not count as one of its own: a signed plant starts only once
its own monitor and meter have answered).
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lyapet_plant_sim.wire.codec import JointStateLayout

ATTACKS = ("non_ascii", "million_names", "big_frame_id", "random_key_ids")
NAMES = ("d", "v", "a")


def frame(names, stamp_ns: int, frame_id: bytes, values, field: str = "position") -> bytes:
    """A JointState's CDR bytes, with any frame id bytes, as any writer can put them on the
    wire."""
    return JointStateLayout(names, field, frame_id_length=len(frame_id)).frame(
        stamp_ns, frame_id, np.asarray(values, dtype="<f8").tobytes())


def attacker(kind: str, kid: str, subscribe: bool = False) -> None:
    """Publish the flood of ``kind`` until killed (``subscribe``: and read ``state``)."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from lyapet_plant_sim.wire import topics
    from lyapet_plant_sim.wire.auth import NO_PEER, NO_RUN, Key
    rclpy.init()
    node = rclpy.create_node("attacker")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    state = node.create_publisher(JointState, "state", qos)
    if subscribe:
        node.create_subscription(JointState, "state", lambda m: None, topics.QOS_STREAM_LIVE)
    control = node.create_publisher(JointState, "control", topics.CONTROL.qos)   # matches
    head = f"lyapet-hmac3:{kid}:{NO_RUN}:{'0' * 16}:{'0' * 15}1:{NO_PEER}:"
    if kind == "non_ascii":
        batch, period = [(state, frame(NAMES, 5_000_000, (head + "é" * 16).encode(),
                                       [0.0] * 3)),
                         (control, frame(("u",), 5_000_000, (head + "é" * 32).encode(), [0.0],
                                         "effort"))], 1 / 300
    elif kind == "million_names":
        names = [f"n{i}" for i in range(1_000_000)]
        batch, period = [(state, frame(names, 5_000_000, b"", np.zeros(len(names)))),
                         (control, frame(names, 5_000_000, b"", np.zeros(len(names)),
                                         "effort"))], 0.5
    elif kind == "big_frame_id":
        batch, period = [(state, frame(NAMES, 5_000_000, b"lyapet-hmac3:" + b"0" * 10_000_000,
                                       [0.0] * 3)),
                         (control, frame(("u",), 5_000_000, b"x" * 10_000_000, [0.0],
                                         "effort"))], 0.5
    else:
        frames = [frame(NAMES, 5_000_000, (f"lyapet-hmac3:{Key(b'%032d' % i).kid}:{NO_RUN}:"
                                           f"{'0' * 16}:{'0' * 15}1:{NO_PEER}:{'0' * 32}"
                                           ).encode(),
                        [0.0] * 3) for i in range(20_000)]
        batch, period = [(state, f) for f in frames], 0.01
    sent = [0]

    def send():                        # one period's share of the batch, round the batch
        n = 20 if kind == "random_key_ids" else len(batch)     # 2,000 a second
        for i in range(sent[0], sent[0] + n):
            pub, data = batch[i % len(batch)]
            pub.publish(data)
        sent[0] += n
    node.create_timer(period, send)
    rclpy.spin(node)


def one_run(attack: str | None, key_file: Path, kid: str, domain_id: int,
            subscribe: bool = False) -> dict:
    from lyapet_ros.offline.scenario import load_scenario
    from lyapet_ros.report.text import compare_with_reference
    from lyapet_ros.tools.runner import RunError, RunOptions, run_dds
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0, clock_mode="lockstep")
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    proc = None if attack is None else subprocess.Popen(
        [sys.executable, __file__, "--attacker", attack, "--kid", kid,
         *(["--subscribe"] if subscribe else [])], env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0 if proc is None else 2.0)       # the flood is on before the run starts
        try:
            rep = run_dds(scen, RunOptions(processes=True, domain_id=domain_id,
                                           auth_key_file=str(key_file)))
        except RunError as e:                        # reported, not hidden: the range says
            return {"status": "did not finish", "error": str(e)[:300], "wall_s": math.inf,
                    "peak_rss_kb": {}, "identical": False}
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()
    nodes = rep.dds.nodes
    return {"wall_s": rep.dds.wall_time_s, "peak_rss_kb": rep.dds.processes["peak_rss_kb"],
            "status": rep.status,
            "identical": compare_with_reference(rep, scen.reference())["identical"],
            "monitor_rejected": getattr(nodes.get("trigger_monitor"), "rejected", None),
            "plant_rejected": getattr(nodes.get("plant_sim"), "controls_rejected", None),
            "meter_rejected": rep.dds.rejected, "meter_foreign": rep.dds.foreign,
            "cross_talk_entries": len(rep.dds.cross_talk),
            "callback_errors": {n: s.callback_errors for n, s in nodes.items()
                                if s.callback_errors}}


def bench_attacks(repeat: int = 3, domain_id: int | None = None) -> dict:
    """Every attack, with and without the attacker's state subscription, against an
    unattacked run, alternated ``repeat`` times."""
    from lyapet_plant_sim.wire.auth import write_key
    domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                           "78"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out: dict = {"targets": {"peak_rss_ratio": 1.5, "wall_ratio": 2.0}}
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "run.key"
        kid = write_key(key_file).kid
        for attack, subscribe in ((a, s) for a in ATTACKS for s in (False, True)):
            runs = []
            for _ in range(repeat):
                base = one_run(None, key_file, kid, domain_id)
                hit = one_run(attack, key_file, kid, domain_id, subscribe)
                runs.append({"baseline": base, "attacked": hit,
                             "wall_ratio": hit["wall_s"] / base["wall_s"],
                             "peak_rss_ratio": {n: hit["peak_rss_kb"].get(n, math.inf)
                                                / base["peak_rss_kb"][n]
                                                for n in base["peak_rss_kb"]}})
            walls = [r["wall_ratio"] for r in runs]
            rss = [max(r["peak_rss_ratio"].values()) for r in runs]
            ok = sum(r["attacked"]["status"] == "complete" and r["attacked"]["identical"]
                     for r in runs)
            out[attack + ("+subscriber" if subscribe else "")] = {
                "wall_ratio": [min(walls), max(walls)],
                "worst_peak_rss_ratio": [min(rss), max(rss)],
                "complete_and_identical": f"{ok} of {len(runs)}", "runs": runs}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--attacker", choices=ATTACKS)
    ap.add_argument("--kid", default="00000000")
    ap.add_argument("--subscribe", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    if a.attacker:
        attacker(a.attacker, a.kid, a.subscribe)
    else:
        import json
        print(json.dumps(bench_attacks(a.repeat), indent=1))
