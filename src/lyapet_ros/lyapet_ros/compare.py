"""``lyapet compare``: every strategy on one scenario, offline (and optionally over DDS).

Rows: the event rule, the guaranteed and the practical variant of self / periodic / petc
(the practical ones at the scenario's sample period, flagged "no formal guarantee"),
predictive, the Tabuada and Seuret baselines where they apply, and the continuous-time
controller. Guaranteed variants whose period is far below the horizon are capped at
``max_events`` and say so in their status. The module is ROS-free apart from the
optional DDS runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lyapet_plant_sim.params import ParameterError

from . import dwell
from .report import format_table, interval_stats, paper_metrics
from .scenario import Scenario, strategy_for
from .simulate import SimConfig, SimResult, simulate
from .strategies import check_strategy

__all__ = ["Variant", "variants", "compare", "format_markdown", "format_text"]


@dataclass(frozen=True)
class Variant:
    """One row of the comparison: a strategy with its settings."""

    label: str
    strategy: str
    overrides: dict
    practical: bool = False


def variants(scen: Scenario) -> list[Variant]:
    """The rows for a scenario (baselines only where they apply to its design)."""
    h = scen.plant.sample_period
    d = scen.make_design()
    tau0 = dwell.tau(d, d.to_design(scen.x0), scen.monitor.sigma)
    out = [Variant("event", "event", {}),
           Variant("self (guaranteed)", "self", {"tau_scale": 1.0}),
           Variant(f"self (practical, tau scaled to h = {h:g} s)", "self",
                   {"tau_scale": h / tau0}, True),
           Variant("periodic (guaranteed)", "periodic", {"period": 0.0}),
           Variant(f"periodic (practical, h = {h:g} s)", "periodic", {"period": h}, True),
           Variant("petc (guaranteed)", "petc", {"period": 0.0}),
           Variant(f"petc (practical, h = {h:g} s)", "petc", {"period": h}, True),
           Variant("predictive", "predictive", {}),
           Variant("tabuada", "tabuada", {}),
           Variant("seuret", "seuret", {}),
           Variant("continuous", "continuous", {})]
    try:
        check_strategy("tabuada", d, scen.monitor.sigma)
    except ParameterError:                      # Tabuada's rule needs a linear closed loop
        out = [v for v in out if v.strategy != "tabuada"]
    return out


def _row(v: Variant, r: SimResult, dwell_bound: float | None, design) -> dict:
    continuous = r.strategy.kind == "continuous"
    ie = interval_stats(r.event_times)
    pm = paper_metrics(r.event_times, r.config.t_end)
    horizon = float(r.t[-1])
    return {
        "variant": v.label, "strategy": v.strategy, "practical": v.practical,
        "guaranteed": bool(r.strategy.guaranteed) and not v.practical,
        "note": r.strategy.note, "status": r.status, "simulated_until": horizon,
        "control_messages": None if continuous else r.n_events,
        "messages_per_s": None if continuous or horizon == 0 else r.n_events / horizon,
        "inter_event": ie, "first_event": pm["first_event"],
        "bound_ok": bool(r.bound_ok), "max_ratio": r.max_ratio,
        "final_norm_x": float(np.linalg.norm(design.to_design(r.p[-1]))),
        "guaranteed_dwell_s": dwell_bound,
    }


def compare(scen: Scenario, max_events: int = 5000, dds: bool = False,
            dds_options: Any = None) -> dict:
    """Run every variant; return ``{"scenario", "rows": [...]}`` (one row per variant)."""
    d = scen.make_design()
    x0 = d.to_design(scen.x0)
    sigma = scen.monitor.sigma
    tmin = dwell.tau_min(d, x0, sigma)
    cfg = SimConfig(sigma=sigma, t_end=scen.plant.t_end, v_zero=scen.monitor.v_zero,
                    max_events=max_events, max_samples=max(20 * max_events, 100_000))
    rows = []
    for v in variants(scen):
        st = strategy_for(d, scen.x0, scen.monitor, scen.plant.t_end, name=v.strategy,
                          **v.overrides)
        r = simulate(d, scen.x0, cfg, st)
        bound = {"event": tmin, "self": tmin if not v.practical else None,
                 "predictive": tmin}.get(v.strategy)
        if v.strategy in ("periodic", "petc") and not v.practical:
            bound = st.period
        row = _row(v, r, bound, d)
        if dds:
            row["dds"] = _dds_row(scen, v, dds_options)
        rows.append(row)
    return {"scenario": scen.name, "sigma": sigma, "t_end": scen.plant.t_end,
            "sample_period": scen.plant.sample_period, "tau_min_x0": tmin,
            "dwell_constants": _constants(d, x0), "rows": rows}


def _constants(d, x0) -> dict:
    c = dwell.dwell_constants(d, x0)
    return {"kappa": c.kappa, "nu": c.nu, "M": c.M, "mu": c.mu, "rho": c.rho, "kind": c.kind}


def _dds_row(scen: Scenario, v: Variant, options: Any) -> dict:
    from .runner import RunOptions, run_dds

    o = options or RunOptions()
    ov = {"t_end": scen.plant.t_end, "sample_period": scen.plant.sample_period,
          "sigma": scen.monitor.sigma, "strategy": v.strategy, "clock_mode": "lockstep",
          "period": float(v.overrides.get("period", 0.0)),
          "tau_scale": float(v.overrides.get("tau_scale", 1.0))}
    rep = run_dds(scen, replace(o, overrides={**o.overrides, **ov}))
    ref = simulate(scen.make_design(), scen.x0, SimConfig(
        sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
        sample_period=scen.plant.sample_period),
        strategy_for(scen.make_design(), scen.x0, scen.monitor, scen.plant.t_end,
                     name=v.strategy, **v.overrides))
    return {"control_messages": rep["messages"]["control"],
            "offline_sampled_messages": ref.n_events,
            "bound_ok": rep["decay"]["bound_ok"], "max_ratio": rep["decay"]["max_ratio"],
            "tally_complete": rep["tally_complete"]}


def _f(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "inf"
    return format(x, spec)


HEADER = ["strategy", "control msgs", "msgs/s", "inter-event min / mean / max [s]",
          "first event [s]", "decay bound held (worst V/bound)", "final norm(x)",
          "guaranteed dwell [s]", "status"]


def _cells(row: dict) -> list[str]:
    ie = row["inter_event"]
    msgs = "continuous" if row["control_messages"] is None else str(row["control_messages"])
    held = f"{'yes' if row['bound_ok'] else 'NO'} ({row['max_ratio']:.6f})"
    if row["practical"]:
        held += ", no formal guarantee"
    elif not row["guaranteed"] and row["strategy"] in ("self", "periodic", "petc"):
        held += ", tau/h from estimated constants"
    status = row["status"] + ("" if row["status"] == "t_end" else
                              f" at t = {row['simulated_until']:.3g} s")
    cells = [row["variant"], msgs, _f(row["messages_per_s"]),
             f"{_f(ie['min'])} / {_f(ie['mean'])} / {_f(ie['max'])}", _f(row["first_event"]),
             held, _f(row["final_norm_x"]), _f(row["guaranteed_dwell_s"]), status]
    if "dds" in row:
        dd = row["dds"]
        cells.append(f"{dd['control_messages']} (offline h: {dd['offline_sampled_messages']})")
    return cells


def format_text(result: dict) -> str:
    """The comparison as an aligned text table."""
    rows = result["rows"]
    header = HEADER + (["DDS control msgs"] if rows and "dds" in rows[0] else [])
    head = (f"scenario {result['scenario']}  sigma {result['sigma']:g}  t_end "
            f"{result['t_end']:g} s  h = {result['sample_period']:g} s  tau_min(x0) = "
            f"{result['tau_min_x0']:.3g} s ({result['dwell_constants']['kind']}s: " +
            ", ".join(f"{k} = {result['dwell_constants'][k]:.4g}"
                      for k in ("kappa", "nu", "M", "mu")) + ")")
    return head + "\n" + format_table(header, [_cells(r) for r in rows])


def format_markdown(result: dict) -> str:
    """The comparison as a Markdown table (for the docs)."""
    rows = result["rows"]
    header = HEADER + (["DDS control msgs"] if rows and "dds" in rows[0] else [])
    c = result["dwell_constants"]
    lines = [f"### {result['scenario']}", "",
             f"sigma = {result['sigma']:g}, horizon {result['t_end']:g} s, sample period "
             f"h = {result['sample_period']:g} s. Dwell-time constants on B(x0) "
             f"({c['kind']}s): kappa = {c['kappa']:.4g}, nu = {c['nu']:.4g}, M = "
             f"{c['M']:.4g}, mu = {c['mu']:.4g}; tau_min(x0) = {result['tau_min_x0']:.3g} s.",
             "", "Generated by `lyapet compare " + result["scenario"] + " --dds --markdown ...` "
             "(`scripts/docs`); do not edit. Offline runs are exact (continuous monitoring) "
             "unless the strategy is sampled by definition; guaranteed variants whose period "
             "is far below the horizon are capped (status column). The DDS column is the "
             "lockstep run through the nodes at the scenario's state period h: a strategy "
             "can update at most once per state sample there, so a guaranteed period below h "
             "becomes one update per sample.",
             "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    lines += ["", "Notes: " + "; ".join(f"{r['variant']}: {r['note']}" for r in rows), ""]
    return "\n".join(lines)
