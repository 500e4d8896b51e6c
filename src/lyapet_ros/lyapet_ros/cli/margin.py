"""``lyapet margin``: how much delay each rule tolerates, offline (lyapet's own study,
``docs/delay.md``)."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import asdict

from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.cli.outputs import write_output
from lyapet_ros.core.result import write_json
from lyapet_ros.offline.margin import MARGIN_STRATEGIES, tolerance
from lyapet_ros.report.text import format_table

__all__ = ["margin_parser", "cmd_margin"]


def margin_parser(sub, scenario_args: Callable) -> None:
    """The ``lyapet margin`` subcommand (``scenario_args`` adds CONFIG and its overrides)."""
    m = sub.add_parser("margin", help="how much delay each rule tolerates (offline, "
                                      "empirical)",
                       description="Per strategy, the largest sensor-to-actuator delay at "
                                   "which the rate on every interval held on the sampled "
                                   "simulator (the rule's tolerance), and separately the "
                                   "bound from t0 (the scenario's slack too); bisection on "
                                   "the sample grid: empirical, this scenario from its x0; "
                                   "with u0 delayed and with u0 in force from t0; and "
                                   "lyapet's delay-aware rule at its delay bound: whether "
                                   "it held and the events it costs.")
    scenario_args(m)
    m.add_argument("--search-to", type=float, default=2.0, metavar="S",
                   help="the largest delay tried, 0 < S <= 10 [s] (default: 2)")
    m.add_argument("--strategies", default=",".join(MARGIN_STRATEGIES), metavar="LIST",
                   help="comma-separated strategies (default: %(default)s)")


def cmd_margin(args: argparse.Namespace, load: Callable) -> int:
    """``lyapet margin``: the table of :func:`~lyapet_ros.offline.margin.tolerance` per
    strategy (``load(args)`` gives the scenario with its overrides)."""
    if args.plot:
        raise ParameterError("--plot", args.plot, "no plot (lyapet margin writes a table and "
                             "--json)")
    if not 0 < args.search_to <= 10:
        raise ParameterError("--search-to", args.search_to, "0 < S <= 10")
    names = list(dict.fromkeys(s for s in args.strategies.split(",") if s))   # each once
    bad = [s for s in names if s not in MARGIN_STRATEGIES]
    if bad or not names:
        raise ParameterError("--strategies", args.strategies, "a comma-separated list of "
                             + ", ".join(MARGIN_STRATEGIES))
    scen = load(args)
    bound = scen.run.delay_bound or 0.05
    h = scen.run.sample_period
    budget = scen.sim_config(check_period=h).max_samples     # every run is sampled at h
    if scen.run.t_end / h > budget:
        raise ParameterError("--t-end", scen.run.t_end, f"t_end / sample_period <= {budget} "
                             f"(at most {budget * h:g} s)")
    print(f"scenario {scen.name}: h = {h:g} s, t_end {scen.run.t_end:g} s; delays tried on "
          f"the sample grid up to {args.search_to:g} s (empirical: bisection, this x0)")
    rows, out = [], []
    for name in names:
        t = tolerance(scen, name, bound, args.search_to)
        out.append(t)
        rows.append([name, _tol(t.largest_delay_rate, h),
                     _tol(t.largest_delay_rate_u0_waits, h), _tol(t.largest_delay, h),
                     _tol(t.largest_delay_u0_waits, h), str(t.events_paper),
                     f"{t.delay_bound:g}",
                     f"{t.events_aware} ({t.events_aware - t.events_paper:+d})",
                     ("yes" if t.aware_held else "NO") + f" ({t.aware_rate_max_ratio:.6f})"])
    print(format_table(["strategy", "rate held to delay", "... u0 from t0",
                        "bound from t0 held to", "... u0 from t0", "events (no delay)",
                        "delay_bound (lyapet)", "events at that delay",
                        "certificate held (rate)"], rows))
    if args.json:
        write_output(args.json, lambda p: write_json({"scenario": scen.name,
                     "sample_period": h, "search_to": args.search_to,
                     "strategies": [asdict(t) for t in out]}, p))
        print(f"report: {args.json}")
    return 0


def _tol(d: float | None, h: float) -> str:
    if d is None:
        return "all tried"
    if d < 0:
        return "broken at 0"
    return f"{d:g} s" if d > 0 else f"< {h:g} s"
