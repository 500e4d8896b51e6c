"""What the network does to the theory (docs/network.md, generated): ``lyapet net`` runs of
the ACC distance scenario in realtime at real-time factor 1, over packet loss x control-link
rate x strategy, with the wires captured.

Loss applies to both links (state and control); the rate limits the control link (the
monitor's egress: controls, event records, its acknowledgements of the state stream). The
state stream is the same 100 samples per second whatever the strategy, so limiting it would
slow the three strategies alike; what the strategy changes is what the controller sends.
Needs root (network namespaces); each run builds and removes its own bed.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from lyapet_ros.report.wire import heaviest_topics

LOSS = (0.0, 0.01, 0.05, 0.20)
RATE = ("", "1mbit", "100kbit", "20kbit")
STRATEGY = (("event", ()), ("petc", ("--period", "0.01")), ("periodic", ("--period", "0.01")))
LYAPET = str(Path(sys.executable).parent / "lyapet")
#: Fast DDS heartbeat of the sweep: at the bed's default 20 ms, the reliability traffic
#: alone (heartbeats, acknowledgements, the graph's ros_discovery_info) fills a 100 kbit/s
#: control link and the run does not complete, whatever the controller sends
HEARTBEAT_MS = 100


def one_run(strategy: tuple, loss: float, rate: str, t_end: float, timeout: float) -> dict:
    """One ``lyapet net`` run; its report, or why there is none."""
    name, extra = strategy
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        cmd = [LYAPET, "net", "acc_distance", "--t-end", str(t_end), "--heartbeat",
               str(HEARTBEAT_MS), "--clock-mode", "realtime", "--real-time-factor", "1",
               "--strategy", name, *extra,
               "--loss", str(loss), "--json", str(out), "--timeout", str(timeout)]
        if rate:
            cmd += ["--rate-control", rate]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout + 120)
        if p.returncode != 0 or not out.exists():
            lines = p.stderr.strip().splitlines()
            why = next((ln.removeprefix("lyapet: error: ") for ln in lines
                        if ln.startswith("lyapet: error: ")), (lines or ["no output"])[-1])
            return {"error": f"exit {p.returncode}: {why[:120]}"}
        return json.loads(out.read_text())


def row(strategy: str, loss: float, rate: str, rep: dict) -> str:
    """One table row."""
    head = f"| {strategy} | {100 * loss:g} % | {rate or 'unlimited'} "
    if "error" in rep:
        return head + f"| did not finish: {rep['error']} |" + " |" * 11
    dds, wire = rep["dds"], rep["dds"].get("wire", {})
    c = wire.get("/control", {})
    lat = dds.get("latency_wall_s") or {}
    ms = (lambda v: f"{1e3 * v:.1f}" if v is not None else "-")
    decay = rep["decay"]
    mon, kbit = _control_link(rep)
    return (head + f"| {dds['nodes'].get('trigger_monitor', {}).get('published', '-')} "
            f"| {dds['messages']['control']} | {c.get('data_samples', 0)} "
            f"| {c.get('repairs', 0)} | {c.get('packets', 0)} | {c.get('bytes', 0)} "
            f"| {kbit or 0:.0f} | {heaviest_topics(mon, 3) or '-'} "
            f"| {ms(lat.get('p50'))} / {ms(lat.get('p99'))} / {ms(lat.get('max'))} "
            f"| {decay['max_ratio']:.6f} | {'yes' if decay['bound_ok'] else 'NO'} "
            f"| {rep['status']} |")


def _control_link(rep: dict) -> tuple[dict, float | None]:
    """The control link's capture (the monitor's egress) and its load in kbit/s over the
    run's wall time."""
    dds = rep["dds"]
    host = dds.get("wire", {}).get("capture", {}).get("hosts", {}).get("trigger_monitor", {})
    wall = dds.get("wall_time_s")
    return host, 8e-3 * host.get("bytes", 0) / wall if wall else None


def summary(runs: list) -> list[str]:
    """Per control-link rate and strategy, over the loss levels: how many runs completed and
    kept the certificate, the worst p99 latency and the heaviest control-link load."""
    out = ["## Per link and strategy (over the four loss levels; computed from the table)", "",
           "| control link | strategy | runs complete | certificate held "
           "| worst p99 latency ms | control link kbit/s (max) |", "|---|---|---|---|---|---|"]
    for rate in RATE:
        for name, _ in STRATEGY:
            reps = [r for s, q, r in runs if s == name and q == rate]
            ok = [r for r in reps if "error" not in r]
            done = sum(r["status"] == "complete" for r in ok)
            held = sum(bool(r["decay"]["bound_ok"]) for r in ok)
            p99 = [(r["dds"].get("latency_wall_s") or {}).get("p99") for r in ok]
            p99 = [v for v in p99 if v is not None]
            kbit = [k for k in (_control_link(r)[1] for r in ok) if k is not None]
            out.append(f"| {rate or 'unlimited'} | {name} | {done} of {len(reps)} "
                       f"| {held} of {len(reps)} "
                       f"| {f'{1e3 * max(p99):.1f}' if p99 else '-'} "
                       f"| {f'{max(kbit):.0f}' if kbit else '-'} |")
    return out


def header(t_end: float) -> list[str]:
    """The page's title, set-up and column notes, and the table's head."""
    return [
        "# What the network does to the theory (generated by `scripts/network_sweep`; do "
        "not edit)", "",
        f"ACC distance scenario, {t_end:g} s of sim time in realtime at real-time factor "
        "1, h = 0.01 s, sigma = 0.9, on the `lyapet net` test bed: plant_sim, "
        "trigger_monitor and traffic_meter each in its own network namespace, Fast DDS over "
        "UDPv4 only, reliable QoS, the wires captured on every host and decoded (RTPS). "
        "Loss drops UDP packets at random on both links (nftables, in the bridge); the rate "
        "limits the control link (`tc tbf`, queue of up to 1 s). The state stream is the "
        "same for every strategy (100 samples/s, about 480 kbit/s to two readers), so only "
        "the control link is limited. Fast DDS runs the bed's profile with a "
        f"{HEARTBEAT_MS} ms heartbeat: at the bed's default 20 ms the reliability traffic "
        "alone (heartbeats, acknowledgements of the state stream, the ROS graph's "
        "`ros_discovery_info`) fills a 100 kbit/s control link and the run does not "
        "complete, whatever the controller sends.", "",
        "Columns: control messages the monitor published and the meter received; /control "
        "samples on the wire (first transmissions; each goes to two readers) and repairs "
        "(DDS reliable retransmissions); /control frames and bytes on the wire (samples, "
        "heartbeats, acknowledgements); the control link's load (everything the monitor's "
        "host sent, over the run's wall time) and its three heaviest topics by bytes "
        "(`discovery`: SPDP and SEDP, the DDS discovery; `ros_discovery_info`: the ROS "
        "graph); the state-to-control latency in wall "
        "milliseconds (p50 / p99 / max, the meter's clock, from the state a control answers "
        "to the control's arrival); the worst V / bound over every state the plant published "
        "and whether the decay certificate V <= Gamma^-1(Gamma(V0) - sigma t) held; the "
        "run's status (`incomplete`: records still missing when the run ended). The same "
        "loss through the ROS-level relay, in lockstep, is in [loss_delay.md]"
        "(loss_delay.md).", "",
        "| strategy | loss | control link | published | received | wire samples | repairs "
        "| frames | bytes | control link kbit/s | control link carried "
        "| latency ms (p50 / p99 / max) "
        "| worst V/bound | bound held | status |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/network.md")
    ap.add_argument("--json", default="out/network_sweep.json",
                    help="every run's report, to render again with --from")
    ap.add_argument("--from", dest="from_json", help="render --out from a saved --json")
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        t_end, runs = saved["t_end"], saved["runs"]
    else:
        t_end, runs = args.t_end, []
        for strategy in STRATEGY:
            for rate in RATE:
                for loss in LOSS:
                    rep = one_run(strategy, loss, rate, t_end, args.timeout)
                    runs.append({"strategy": strategy[0], "loss": loss, "rate": rate,
                                 "report": rep})
                    print(row(strategy[0], loss, rate, rep), flush=True)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"t_end": t_end, "runs": runs}))
    lines = header(t_end)
    lines += [row(r["strategy"], r["loss"], r["rate"], r["report"]) for r in runs]
    lines += ["", *summary([(r["strategy"], r["rate"], r["report"]) for r in runs])]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
