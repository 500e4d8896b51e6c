"""What the network does to the theory (docs/network.md, generated): ``lyapet net`` runs of
the ACC distance scenario in realtime at real-time factor 1, over control-link rate x packet
loss x strategy, for the standard and the lean wire set-up, with the wires captured; the
lean set-up's levers one at a time; and the paper's rule against lyapet's delay-aware one
on the slow links.

Loss applies to both links (state and control); the rate limits the control link (the
monitor's egress: controls, event records, its acknowledgements of the state stream,
its discovery). The state stream is the same 100 samples per second whatever the strategy,
so limiting it would slow the strategies alike; what the strategy and the wire set-up
change is what the monitor's host sends. Needs root (network namespaces); each run builds
and removes its own bed.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.wire import heaviest_topics

LOSS = (0.0, 0.01, 0.05)
RATE = ("1mbit", "100kbit", "50kbit", "20kbit", "10kbit")
STRATEGY = (("event", ()), ("petc", ("--period", "0.01")), ("periodic", ("--period", "0.01")))
WIRES = ("standard", "lean")
#: the lean set-up built up one lever at a time (each row adds one)
LEVER_STEPS = ("standard", "state_best_effort", "state_best_effort+no_events",
               "state_best_effort+no_events+few_endpoints",
               "state_best_effort+no_events+few_endpoints+discovery_server",
               "state_best_effort+no_events+few_endpoints+discovery_server+one_copy_control",
               "lean")
#: lyapet's delay-aware rule on the slow links: a bound that covers serialisation and the
#: link's queue (a control of ~330 B takes 0.13 s at 20 kbit/s)
DELAY_BOUND = 0.3
LYAPET = str(Path(sys.executable).parent / "lyapet")
#: the standard set-up's Fast DDS heartbeat in the sweep: at the bed's default 20 ms the
#: reliability traffic alone fills a 100 kbit/s control link (lean's is 1 s)
HEARTBEAT_MS = 100
#: one ACKNACK frame on the wire: Ethernet 14 + IPv4 20 + UDP 8 + RTPS header 20 +
#: INFO_DST 16 + ACKNACK 28 (an empty bitmap) bytes
ACKNACK_FRAME = 106


def one_run(strategy: tuple, loss: float, rate: str, wire: str, t_end: float,
            timeout: float, delay_bound: float = 0.0) -> dict:
    """One ``lyapet net`` run; its report, or why there is none."""
    name, extra = strategy
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        cmd = [LYAPET, "net", "acc_distance", "--t-end", str(t_end), "--heartbeat",
               str(HEARTBEAT_MS), "--clock-mode", "realtime", "--real-time-factor", "1",
               "--strategy", name, *extra, "--wire", wire, "--delay-bound", str(delay_bound),
               "--loss", str(loss), "--json", str(out), "--timeout", str(timeout)]
        if rate:
            cmd += ["--rate-control", rate]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout + 120)
        if out.exists():                 # also a run that failed (exit 1): its report
            return json.loads(out.read_text())
        if p.returncode != 0:
            lines = p.stderr.strip().splitlines()
            why = next((ln.removeprefix("lyapet: error: ") for ln in lines
                        if ln.startswith("lyapet: error: ")), (lines or ["no output"])[-1])
            return {"error": f"exit {p.returncode}: {why[:100]}"}
        return {"error": f"exit 0 without a report: {p.stdout[-100:]}"}


def control_link(rep: dict) -> tuple[dict, float | None]:
    """The control link's capture (the monitor's egress) and its load in kbit/s over the
    run's wall time."""
    dds = rep["dds"]
    host = dds.get("wire", {}).get("capture", {}).get("hosts", {}).get("trigger_monitor", {})
    wall = dds.get("wall_time_s")
    return host, 8e-3 * host.get("bytes", 0) / wall if wall else None


def per_event(rep: dict, after_discovery: bool = False) -> float | None:
    """Control-link bytes per control published (``after_discovery``: without DDS discovery
    and the ROS graph)."""
    host, _ = control_link(rep)
    n = rep["dds"]["nodes"].get("trigger_monitor", {}).get("published") or 0
    if not n or not host:
        return None
    b = host["bytes"] - (sum(host["topics"].get(t, 0) for t in ("discovery",
                                                                 "ros_discovery_info"))
                         if after_discovery else 0)
    return b / n


def data_frame(rep: dict) -> float | None:
    """The mean size of one /control DATA frame on the wire [bytes]."""
    c = rep["dds"].get("wire", {}).get("/control", {})
    return c["data_bytes"] / c["data_frames"] if c.get("data_frames") else None


def cells(rep: dict | None) -> str:
    """Completed, u0 delay, worst V/bound, bytes per event, what fills the link."""
    if rep is None:
        return "| | | | |"
    if "error" in rep:
        return f"| {_short(rep['error'])} | - | - | - | - "
    u0 = rep["dds"].get("u0_latency_wall_s")
    b = per_event(rep)
    done = {"complete": "yes"}.get(rep["status"], rep["status"])
    dec = rep["decay"]
    rate = (f" / {_ratio(dec['rate_max_ratio'], dec['rate_ok'])}"
            if "rate_max_ratio" in dec else "")
    verdict = ("- (failed)" if rep["status"] == "failed" else
               f"{_ratio(dec['max_ratio'], dec['bound_ok'])}{rate}")
    return (f"| {done} | {f'{u0:.2f}' if u0 is not None else '-'} | {verdict} "
            f"| {f'{b:.0f}' if b else '-'} | {heaviest_topics(control_link(rep)[0], 2) or '-'} ")


def _ratio(r: float | None, ok: bool) -> str:
    """A worst ratio in a cell, 4 decimals, more where a broken one would read 1.0000."""
    if r is None:
        return "inf NO"
    text = f"{r:.4f}"
    if not ok and text == "1.0000":
        text = f"{r:.7f}"
    return text + ("" if ok else " NO")


def rate_cells(rep: dict) -> str:
    """The worst V/bound from t0, on every interval, and whether the certificate held
    (both; ``NO (from t0: held)`` where only the bound's slack held). Reports from before
    the rate was checked show '-' there."""
    d = rep["decay"]
    if rep.get("status") == "failed":           # no verdict on a run that did not happen
        return "| - | - | - (failed) "
    if "rate_max_ratio" not in d:
        return f"| {d['max_ratio']:.6f} | - | {'yes' if d['bound_ok'] else 'NO'} "
    held = ("yes" if d["certificate_held"] else
            "NO (from t0: held)" if d["bound_ok"] else "NO")
    if rep.get("status") != "complete":
        held += " on what arrived"
    return f"| {d['max_ratio']:.6f} | {d['rate_max_ratio']:.6f} | {held} "


def _short(error: str) -> str:
    """A failed run in a table cell: did not fit (the timeout), or how it ended."""
    if "did not finish in time" in error:
        return "did not fit (timeout)"
    return error[:60]


def _failed_row(head: str, rep: dict, empty: int) -> str:
    """A table row of a run without a report: its first cells, why, ``empty`` blanks."""
    return f"| {head} | {_short(rep['error'])} |" + " |" * empty


def side_by_side(runs: list) -> list[str]:
    """One row per strategy, rate and loss: standard and lean."""
    by = {(r["strategy"], r["rate"], r["loss"], r["wire"], r["delay_bound"]): r["report"]
          for r in runs}
    head = ("| completed | u0 s | worst V/bound: from t0 / every interval | B/event "
            "| fills the link ")
    out = ["| strategy | control link | loss " + head.replace("| ", "| std: ", 1) +
           head.replace("| ", "| lean: ", 1) + "|", "|---" * 13 + "|"]
    for name, _ in STRATEGY:
        for rate in RATE:
            for loss in LOSS:
                if not any((name, rate, loss, w, 0.0) in by for w in WIRES):
                    continue
                out.append(f"| {name} | {rate} | {100 * loss:g} % "
                           + "".join(cells(by.get((name, rate, loss, w, 0.0))) for w in WIRES)
                           + "|")
    return out


def aware(runs: list) -> list[str]:
    """The paper's rule against the delay-aware one, event strategy, no loss."""
    by = {(r["rate"], r["wire"], r["delay_bound"]): r["report"] for r in runs
          if r["strategy"] == "event" and r["loss"] == 0.0}
    out = ["| control link | wire | rule | completed | controls | late controls "
           "| actuation delay s (p50 / max) | worst V/bound from t0 | on every interval "
           "| held |", "|---" * 10 + "|"]
    for rate in RATE:
        for wire in WIRES:
            for bound in (0.0, DELAY_BOUND):
                rep = by.get((rate, wire, bound))
                if rep is None:
                    continue
                rule = f"delay-aware, bound {bound:g} s" if bound else "paper's"
                if "error" in rep:
                    out.append(_failed_row(f"{rate} | {wire} | {rule}", rep, 6))
                    continue
                act = rep.get("actuation") or {}
                d = act.get("delay_s") or {}
                fmt = (lambda v: f"{v:.3f}" if v is not None else "-")
                out.append(f"| {rate} | {wire} | {rule} | {rep['status']} "
                           f"| {rep['dds']['nodes']['trigger_monitor']['published']} "
                           f"| {act.get('late_controls', '-')} "
                           f"| {fmt(d.get('p50'))} / {fmt(d.get('max'))} "
                           f"{rate_cells(rep)}|")
    return out


def gaps(runs: list) -> list[str]:
    """Lean runs under loss: the samples the best-effort state stream lost, the longest run
    of them, against the check period the theory allows."""
    scen = load_scenario("acc_distance")
    h = scen.run.sample_period
    theory = scen.strategy(strategy="petc", period=0.0).period
    out = [f"The theory's PETC period on B(x0) for this scenario is H = {theory:.3g} s "
           f"(inf tau^0 over B(x0), the paper's bound), below h = {h:g} s itself: the "
           "sampled check at h is already beyond what that bound covers, and a gap of "
           f"(m + 1) h > H is not covered either. What the table shows is measured.", "",
           "| strategy | control link | loss | samples missed | longest run (samples) "
           "| longest check interval s | worst V/bound from t0 | on every interval | held |",
           "|---" * 9 + "|"]
    for r in runs:
        rep = r["report"]
        if r["wire"] != "lean" or r["loss"] == 0 or "error" in rep or r["delay_bound"]:
            continue
        mon = rep["dds"]["nodes"]["trigger_monitor"]
        m = mon.get("longest_gap_samples", 0)
        out.append(f"| {r['strategy']} | {r['rate']} | {100 * r['loss']:g} % "
                   f"| {mon.get('missed_samples', 0)} | {m} | {(m + 1) * h:g} "
                   f"{rate_cells(rep)}|")
    return out


def levers(runs: list) -> list[str]:
    """The lean set-up one lever at a time: what the control link carried, topic by topic."""
    steps = [(r["wire"], r["report"]) for r in runs if r.get("lever_step")]
    out = ["| set-up | completed | controls | control link bytes | saved by this lever "
           "| B/event | B/event after discovery | control link carried |", "|---" * 8 + "|"]
    before = None
    for wire, rep in steps:
        if "error" in rep:
            out.append(_failed_row(f"`{wire}`", rep, 6))
            continue
        host, _ = control_link(rep)
        saved = f"{before - host['bytes']}" if before else "-"
        before = host["bytes"]
        out.append(f"| `{wire}` | {rep['status']} "
                   f"| {rep['dds']['nodes']['trigger_monitor']['published']} | {host['bytes']} "
                   f"| {saved} | {per_event(rep):.0f} | {per_event(rep, True):.0f} "
                   f"| {heaviest_topics(host, 5)} |")
    return out


def minimum(runs: list) -> list[str]:
    """The physical minimum of one event on the wire, and how far lean is from it."""
    lean = [r["report"] for r in runs if r.get("lever_step") and r["wire"] == "lean"
            and "error" not in r["report"]]
    if not lean:
        return []
    rep = lean[0]
    frame = data_frame(rep)
    after = per_event(rep, True)
    return [f"One event's control is one DATA frame of {frame:.0f} B on the wire (Ethernet, "
            "IPv4, UDP and RTPS headers, the signed JointState); each reader answers it "
            f"with one ACKNACK of {ACKNACK_FRAME} B on its own link. The physical minimum "
            f"on the control link is one such frame per event ({frame:.0f} B, one copy for "
            f"both readers); with one copy per reader, as the standard wire sends it, "
            f"{2 * frame:.0f} B. Lean's control link carried {after:.0f} B per event after "
            f"discovery and the ROS graph ({after / frame:.2f} x the minimum), "
            f"{per_event(rep):.0f} B per event with them."]


def header(t_end: float) -> list[str]:
    """The page's title and set-up."""
    return [
        "# What the network does to the theory (generated by `scripts/network_sweep`; do "
        "not edit)", "",
        f"ACC distance scenario, {t_end:g} s of sim time in realtime at real-time factor "
        "1, h = 0.01 s, sigma = 0.9, on the `lyapet net` test bed: plant_sim, "
        "trigger_monitor and traffic_meter each in its own network namespace, Fast DDS over "
        "UDPv4 only, the wires captured on every host and decoded (RTPS). Loss drops UDP "
        "packets at random on both links (nftables, in the bridge); the rate limits the "
        "control link (`tc tbf` on the monitor's egress, a queue of up to 1 s). The state "
        "stream is the same for every strategy (100 samples/s), so only the control link is "
        f"limited. The standard set-up runs the bed's profile with a {HEARTBEAT_MS} ms "
        "heartbeat (at the bed's default 20 ms the reliability traffic alone fills a "
        "100 kbit/s control link); the lean set-up (`--wire lean`, lyapet's own, README "
        "\"A constrained control link\") is every lever below. A run that has not ended "
        "within the sweep's timeout did not fit.", ""]


def render(t_end: float, runs: list) -> str:
    """docs/network.md."""
    grid = [r for r in runs if not r.get("lever_step")]
    lines = header(t_end)
    lines += ["## The lean set-up, one lever at a time", "",
              "Event strategy, no loss, no rate limit; each row adds one lever to the row "
              "above. `control link bytes`: everything the monitor's host sent, discovery "
              "included; `B/event`: that over the controls published.", "",
              *levers(runs), "", *minimum(runs), ""]
    lines += ["## Standard against lean", "",
              "Per strategy, control-link rate and loss: whether the run completed (every "
              "state, control and record accounted for), u0's delay (wall seconds from "
              "sample 0's arrival to u0's at the meter: discovery and the start-up queue), "
              "the worst V / bound over every state the meter received, from t0 (the "
              "paper's V <= Gamma^-1(Gamma(V0) - sigma t)) and on every interval "
              "([rate.md](rate.md)), NO where it broke (a failed run gets no verdict; an "
              "incomplete one's is on what arrived), the control link's bytes "
              "per control published, and its two heaviest topics (`discovery`: SPDP and "
              "SEDP, or the discovery server's traffic; `ros_discovery_info`: the ROS graph; "
              "`/state`: the monitor's acknowledgements of the state stream).", "",
              *side_by_side(grid), ""]
    lines += ["## A lost state on a best-effort stream", "",
              "Lean's monitor reads the state stream best effort: a lost state is not "
              "repaired, it is a sample the rule never checked (counted in the monitor's "
              "`missed_samples`, the longest run in `longest_gap_samples`). The PETC reading "
              "of the paper: a rule checked at a subset of the samples is checked at "
              "irregular times, and the periodic event-triggered guarantee covers it while "
              "every interval between two checks stays within the period H the theory "
              "allows (the predicate P at a check bounds the decay over the next H, hence "
              "over any shorter interval). A run of m lost samples makes one interval of "
              "(m + 1) h.", "", *gaps(grid), ""]
    lines += aware_section(grid)
    return "\n".join(lines) + "\n"


AWARE_HEADING = "## The paper's rule and the delay-aware one on the slow links"


def aware_section(runs: list) -> list[str]:
    """The page's last section: the paper's rule against the delay-aware one."""
    return [AWARE_HEADING, "",
            "Event strategy, no loss. A slow link is a delay: serialising one control "
            "takes 0.13 s at 20 kbit/s and a burst of events queues. The delay-aware rule "
            f"(lyapet's extension, [delay.md](delay.md)) with delay_bound = {DELAY_BOUND:g} s "
            "holds each control until its stamp + the bound; a control later than that is "
            "late (the guarantee does not cover the intervals it governs). 'held' is the "
            "certificate: the bound from t0 and the rate on every interval "
            "([rate.md](rate.md)); `NO (from t0: held)` is a run whose bound from t0 held "
            "by its slack only.", "", *aware(runs), ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/network.md")
    ap.add_argument("--json", default="out/network_sweep.json",
                    help="every run's report, to render again with --from")
    ap.add_argument("--from", dest="from_json", help="render --out from a saved --json")
    ap.add_argument("--wire", choices=("standard", "lean", "both"), default="both",
                    help="the wire set-ups of the grid (default: both)")
    ap.add_argument("--redo", action="store_true",
                    help="with --from: run again the runs that ended without a report "
                         "(not the ones that did not fit), and save them")
    ap.add_argument("--only", choices=("aware",),
                    help="aware: run only the paper's rule against the delay-aware one on "
                         "the slow links, and replace that section of --out")
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--timeout", type=float, default=60.0,
                    help="wall seconds a run may take before it did not fit (default: 60)")
    args = ap.parse_args()
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        t_end, runs = saved["t_end"], saved["runs"]
        for r in runs if args.redo else ():
            err = r["report"].get("error", "")
            if err and "did not finish in time" not in err:
                strategy = next(s for s in STRATEGY if s[0] == r["strategy"])
                r["report"] = one_run(strategy, r["loss"], r["rate"], r["wire"], t_end,
                                      args.timeout, r["delay_bound"])
                print(f"{r['strategy']} {r['rate']} {r['loss']:g} {r['wire']}: "
                      f"{cells(r['report'])}", flush=True)
        if args.redo:
            Path(args.from_json).write_text(json.dumps({"t_end": t_end, "runs": runs}))
    else:
        t_end, runs = args.t_end, []
        wires = WIRES if args.wire == "both" else (args.wire,)

        def go(strategy, loss, rate, wire, bound=0.0, step=False) -> None:
            rep = one_run(strategy, loss, rate, wire, t_end, args.timeout, bound)
            runs.append({"strategy": strategy[0], "loss": loss, "rate": rate, "wire": wire,
                         "delay_bound": bound, "lever_step": step, "report": rep})
            print(f"{strategy[0]} {rate or 'unlimited'} {loss:g} {wire} {bound:g}: "
                  f"{cells(rep)}", flush=True)
        if args.only == "aware":
            for rate in RATE:
                for wire in wires:
                    for bound in (0.0, DELAY_BOUND):
                        go(STRATEGY[0], 0.0, rate, wire, bound)
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({"t_end": t_end, "runs": runs}))
            path = Path(args.out)
            head = path.read_text().split(AWARE_HEADING, 1)[0]
            path.write_text(head + "\n".join(aware_section(runs)) + "\n")
            print(f"wrote the last section of {path}")
            return
        for wire in LEVER_STEPS:
            go(STRATEGY[0], 0.0, "", wire, step=True)
        for strategy in STRATEGY:
            for rate in RATE:
                for loss in LOSS:
                    for wire in wires:
                        go(strategy, loss, rate, wire)
        for rate in RATE:
            for wire in wires:
                go(STRATEGY[0], 0.0, rate, wire, DELAY_BOUND)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"t_end": t_end, "runs": runs}))
    Path(args.out).write_text(render(t_end, runs))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
