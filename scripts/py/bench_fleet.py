"""Fleet scaling for scripts/bench (``--only fleet``): ``lyapet fleet`` at real-time factor 1
for a growing number of vehicles, event-triggered and periodic (h = 0.01 s), each size run
``repeat`` times. Reported per size and strategy: the range over the runs of late samples
(%), CPU per vehicle (% of a core), control and state messages per second; and the largest
N at which every event-triggered run kept late samples under 1 % (the target: 50 on this
2-core machine). A late sample is one the plant published more than one period after it
was due (``pacing.late_samples``)."""
from __future__ import annotations

from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.tools.fleet import FleetOptions, run_fleet

SIZES = (5, 10, 20, 30, 40, 50, 60, 70, 80, 100, 120)
LATE_TARGET = 0.01


def _range(values: list[float]) -> list[float]:
    return [min(values), max(values)]


def _largest_holding(rows: dict) -> int:
    """The largest N up to which every size, in every run, kept late samples under the
    target (a size that holds beyond one that missed does not count)."""
    largest = 0
    for n in sorted(rows):
        if rows[n]["late_percent"][1] >= 100 * LATE_TARGET:
            break
        largest = n
    return largest


def bench_fleet(repeat: int, t_end: float = 10.0, sizes: tuple = SIZES) -> dict:
    """Run the sweep; stop growing a strategy's fleet once a size misses the target in
    every run (a larger one cannot do better)."""
    scen = load_scenario("acc_distance")
    out: dict = {"scenario": "acc_distance", "t_end": t_end, "real_time_factor": 1.0,
                 "late_target": LATE_TARGET, "sizes": {}}
    for strategy, period in (("event", 0.0), ("periodic", 0.01)):
        run = scen.with_overrides(t_end=t_end, strategy=strategy, period=period,
                                  clock_mode="realtime", real_time_factor=1.0)
        rows = {}
        for n in sizes:
            aggs = [run_fleet(run, FleetOptions(vehicles=n, processes=2))["aggregate"]
                    for _ in range(repeat)]
            rows[n] = {
                "runs": repeat,
                "late_percent": _range([100 * a["late_fraction"] for a in aggs]),
                "cpu_percent_per_vehicle": _range([100 * a["cpu_per_vehicle"] for a in aggs]),
                "control_per_s": _range([a["control_per_s"] for a in aggs]),
                "state_per_s": _range([a["state_per_s"] for a in aggs]),
                "periodic_control_per_s": aggs[0]["periodic_control_per_s"],
                "tallies_closed": all(a["all_tallies_closed"] for a in aggs),
                "certificates_held": all(a["all_certificates_held"] for a in aggs)}
            print(f"fleet {strategy} N={n}: {rows[n]}", flush=True)
            if min(a["late_fraction"] for a in aggs) > 5 * LATE_TARGET:
                break
        out["sizes"][strategy] = rows
        out[f"largest_n_{strategy}"] = _largest_holding(rows)
    return out


def merge_fleet(benches: list[dict]) -> dict:
    """Several invocations' ``fleet`` sections as one: per size, the range over every run,
    ``runs`` counted, flags and-ed; the largest N over the merged rows and per invocation."""
    out = {k: benches[0][k] for k in ("scenario", "t_end", "real_time_factor", "late_target")}
    out["sizes"] = {}
    for strategy in ("event", "periodic"):
        rows: dict = {}
        for b in benches:
            for n, row in b["sizes"].get(strategy, {}).items():
                m = rows.setdefault(int(n), {"runs": 0, "tallies_closed": True,
                                             "certificates_held": True})
                m["runs"] += row.get("runs", 2)     # (rows of older outputs: 2 runs)
                for k in ("late_percent", "cpu_percent_per_vehicle", "control_per_s",
                          "state_per_s"):
                    lo, hi = m.get(k, row[k])
                    m[k] = [min(lo, row[k][0]), max(hi, row[k][1])]
                m["periodic_control_per_s"] = row["periodic_control_per_s"]
                m["tallies_closed"] &= row["tallies_closed"]
                m["certificates_held"] &= row["certificates_held"]
        out["sizes"][strategy] = dict(sorted(rows.items()))
        out[f"largest_n_{strategy}"] = _largest_holding(out["sizes"][strategy])
        out[f"largest_n_{strategy}_per_invocation"] = [b[f"largest_n_{strategy}"]
                                                       for b in benches]
    return out


def plot_fleet(fleet: dict, path: str) -> None:
    """Control messages per second against N (the range over the runs), event-triggered
    against periodic, with the periodic ideal N / h and the state stream."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for strategy, style in (("event", "o-"), ("periodic", "s-")):
        rows = fleet["sizes"].get(strategy, {})
        n = [int(k) for k in rows]
        lo = [r["control_per_s"][0] for r in rows.values()]
        hi = [r["control_per_s"][1] for r in rows.values()]
        ax.plot(n, [(a + b) / 2 for a, b in zip(lo, hi)], style,
                label=f"{strategy}: control messages/s")
        ax.fill_between(n, lo, hi, alpha=0.3)
        missed = [(k, (a + b) / 2) for k, a, b, r in zip(n, lo, hi, rows.values())
                  if r["late_percent"][1] >= 100 * fleet["late_target"]]
        if missed:
            ax.plot(*zip(*missed), "rx", ms=10, mew=2)
    ax.plot([], [], "rx", ms=10, mew=2, label="a run with >= 1 % late samples")
    sizes = sorted({int(k) for rows in fleet["sizes"].values() for k in rows})
    h = 0.01
    ax.plot(sizes, [n / h for n in sizes], "k--", lw=0.8, label="periodic ideal N / h")
    ax.set_xlabel("vehicles N")
    ax.set_ylabel("messages per second (fleet)")
    ax.set_yscale("log")
    ax.set_title(f"lyapet fleet acc_distance, real-time factor 1, {fleet['t_end']:g} s")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    import json
    import sys

    # bench_fleet.py OUT1.json [OUT2.json ...] PLOT.png: the runs of every invocation merged
    benches = [json.load(open(path))["fleet"] for path in sys.argv[1:-1]]
    plot_fleet(merge_fleet(benches) if len(benches) > 1 else benches[0], sys.argv[-1])
