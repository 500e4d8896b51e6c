"""``lyapet robustness``: what the robust rule guarantees for declared bounds, and what it
delivers at actual levels around them (lyapet's own, docs/robustness.md)."""
from __future__ import annotations

import argparse
from collections.abc import Callable

from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.cli.outputs import write_output
from lyapet_ros.core.result import write_json
from lyapet_ros.offline.robustness import LEVELS, constants_of, finite, level_grid, tolerated
from lyapet_ros.report.text import format_table

__all__ = ["robustness_parser", "cmd_robustness"]


def robustness_parser(sub, scenario_args: Callable) -> None:
    """The ``lyapet robustness`` subcommand (``scenario_args`` adds CONFIG and its
    overrides, the declared bounds among them)."""
    r = sub.add_parser("robustness", help="the robust rule: its ultimate level for declared "
                                          "bounds, and runs at actual levels around them",
                       description="For the declared bounds (--noise-bound, "
                                   "--disturbance-bound, --mismatch-bound): the robust rule's "
                                   "ultimate level V_ult, its regularisation level and its "
                                   "guaranteed inter-event time; then offline sampled runs "
                                   "whose plant adds uniform noise and disturbance at "
                                   "multiples of the declared bounds, several seeds each.")
    scenario_args(r)
    r.add_argument("--levels", default=",".join(f"{v:g}" for v in LEVELS), metavar="LIST",
                   help="actual levels as multiples of the declared bounds "
                        "(default: %(default)s)")
    r.add_argument("--seeds", type=int, default=3, metavar="N",
                   help="seeds per level, 1 <= N <= 100 (default: 3)")
    r.add_argument("--v-ult", type=float, default=None, metavar="V",
                   help="also give the largest noise and disturbance bounds whose V_ult is "
                        "at most V (default: 0.1 V(x0))")


def _levels(text: str) -> list[float]:
    try:
        out = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        out = []
    if not out or any(not v >= 0 for v in out):
        raise ParameterError("--levels", text, "comma-separated multiples >= 0")
    return out


def cmd_robustness(args: argparse.Namespace, load: Callable) -> int:
    """``lyapet robustness``: constants, the level grid and the tolerated bounds
    (``load(args)`` gives the scenario with its overrides)."""
    if args.plot:
        raise ParameterError("--plot", args.plot, "no plot (lyapet robustness writes a "
                             "table and --json)")
    if not 1 <= args.seeds <= 100:
        raise ParameterError("--seeds", args.seeds, "1 <= N <= 100")
    levels = _levels(args.levels)
    scen = load(args)
    if not declared_any(scen):
        raise ParameterError("--noise-bound", list(scen.monitor.noise_bound), "declared "
                             "bounds: --noise-bound, --disturbance-bound or --mismatch-bound")
    c, V0 = constants_of(scen)
    v_ult = args.v_ult if args.v_ult is not None else 0.1 * V0
    if not v_ult > 0:
        raise ParameterError("--v-ult", args.v_ult, "V > 0")
    h = scen.run.sample_period
    print(f"scenario {scen.name}: h = {h:g} s, sigma {scen.monitor.sigma:g}, V(x0) = {V0:.6g}")
    if c.useful:
        print(f"declared bounds give V_ult = {c.V_ult:.6g} ({c.V_ult / V0:.3g} V(x0)); no "
              f"event for the rate below V_reg = {c.V_reg:.6g}; events above it at least "
              f"{c.dwell:g} s apart (J = {c.J})")
    else:
        print(f"declared bounds give no useful guarantee: {c.why}")
    rows = level_grid(scen, levels, args.seeds)
    acc = rows[0]["min_gap"] is not None             # an ACC: the smallest gap too
    table = [["level", "events", "min inter-event [s]", "worst rate (practical)",
              "held", "guaranteed"] + (["min gap [m]"] if acc else [])]
    for r in rows:
        table.append([f"{r['level']:g}", "-".join(dict.fromkeys(map(str, r["events"]))),
                      "-" if r["min_inter_event"] is None else f"{r['min_inter_event']:.3g}",
                      f"{r['rate_max_ratio']:.6g}", f"{r['held']} of {r['runs']}",
                      f"{r['guaranteed']} of {r['runs']}"]
                     + ([f"{r['min_gap']:.3g}"] if acc else []))
    print(format_table(table[0], table[1:]))
    tol = tolerated(scen, v_ult)
    for kind in ("noise", "disturbance"):
        f = tol[f"{kind}_factor"]
        if f is not None:
            print(f"V_ult <= {v_ult:.6g}: {kind} bounds up to {f:.3g} times the declared "
                  f"ones ({tol[f'{kind}_bound']})" if f > 0 else
                  f"V_ult <= {v_ult:.6g}: no {kind} bound is small enough at this sigma")
    if args.json:
        write_output(args.json, lambda p: write_json({
            "scenario": scen.name, "V0": V0, "constants": c.describe(),
            "levels": rows, "tolerated": {k: finite(v) if isinstance(v, float) else v
                                          for k, v in tol.items()}}, p))
        print(f"report: {args.json}")
    return 0


def declared_any(scen) -> bool:
    """Whether the scenario declares any bound."""
    m = scen.monitor
    return any(m.noise_bound) or m.disturbance_bound > 0 or m.mismatch_bound > 0
