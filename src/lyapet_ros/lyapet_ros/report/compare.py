"""``lyapet compare``: every strategy on one scenario, offline (and optionally over DDS).

The rows are the registered strategies' own (:meth:`variants` of each rule class, in
registry order): the event rule, the guaranteed and the practical variant of self /
periodic / petc (the practical ones at the scenario's sample period, flagged "no formal
guarantee"), predictive, the Tabuada and Seuret baselines where they apply, and the
continuous-time controller. Each rule states the dwell time the theory guarantees it.
Guaranteed variants whose period is far below the horizon are capped at ``max_events``
and say so in their status. The offline rows run in parallel worker processes (one per
core, numpy on one thread each, a process per row: :mod:`.parallel`), so a worker that dies
or a row that raises ends the comparison at once with :class:`~.parallel.WorkerFailed`
naming its strategy; a DDS run per row is made afterwards, one at a time, by the function
the caller passes (the command line passes the runner's), so this module stays ROS-free.
"""
from __future__ import annotations

import math
import os
import signal
from collections.abc import Callable

import numpy as np

from lyapet_plant_sim.core.flow import IntegrationError
from lyapet_plant_sim.core.numerics import one_thread
from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core import dwell
from lyapet_ros.core.result import RunResult, interval_stats, paper_metrics
from lyapet_ros.core.strategies import STRATEGIES, Variant, check_strategy
from lyapet_ros.offline.scenario import Scenario
from lyapet_ros.report.parallel import Job, run_parallel
from lyapet_ros.report.text import fmt, format_table

__all__ = ["variants", "compare", "format_markdown", "format_text"]

DdsRun = Callable[[Scenario], RunResult]


def variants(scen: Scenario) -> list[Variant]:
    """The rows for a scenario (baselines only where they apply to its design)."""
    d, h = scen.design, scen.run.sample_period
    tau_x0 = dwell.tau(d, d.to_design(scen.x0), scen.monitor.sigma)
    out = []
    for name, cls in STRATEGIES.items():
        try:
            check_strategy(name, d, scen.monitor)
        except ParameterError:                 # e.g. Tabuada's needs a linear closed loop
            continue
        out += cls.variants(h, tau_x0)
    return out


def _row(v: Variant, r: RunResult, dwell_bound: float | None, scen: Scenario) -> dict:
    continuous = r.source == "offline-continuous"
    horizon = float(r.t[-1])
    return {
        "variant": v.label, "strategy": v.strategy, "practical": v.practical,
        "guaranteed": r.guaranteed and not v.practical,
        "note": r.note, "status": r.status, "simulated_until": horizon,
        "control_messages": None if continuous else r.n_events,
        "messages_per_s": None if continuous or horizon == 0 else r.n_events / horizon,
        "inter_event": interval_stats(r.event_times),
        "first_event": paper_metrics(r.event_times, r.t_end)["first_event"],
        "bound_ok": r.bound_ok, "max_ratio": r.max_ratio,
        "rate_ok": r.rate_ok, "rate_max_ratio": None if r.rate is None else r.rate.max_ratio,
        "certificate_held": r.certificate_held,
        "final_norm_x": float(np.linalg.norm(scen.design.to_design(r.p[-1]))),
        "guaranteed_dwell_s": dwell_bound,
    }


def _offline_row(scen: Scenario, v: Variant, max_events: int) -> dict:
    """One row, offline; its dwell bound is NaN where the rule's is tau_min(x0) (filled in
    by :func:`compare`, which computes tau_min once)."""
    cfg = scen.sim_config(max_events=max_events, max_samples=max(20 * max_events, 100_000))
    rule = scen.strategy(strategy=v.strategy, **v.overrides)
    return _row(v, scen.simulate(cfg, rule), rule.dwell_bound(math.nan), scen)


def _worker_init() -> None:
    """A compare worker: numpy on one thread; a signal stops the parent, which ends the
    workers (Ctrl-C reaches the whole process group: the workers leave it to the parent)."""
    one_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _tau_min(scen: Scenario) -> float:
    d = scen.design
    return dwell.tau_min(d, d.to_design(scen.x0), scen.monitor.sigma)


def compare(scen: Scenario, max_events: int = 5000, dds: DdsRun | None = None,
            workers: int | None = None) -> dict:
    """Run every variant; return ``{"scenario", "rows": [...], ...}`` (one row per variant).

    ``workers`` processes (default: one per core) run the offline rows and tau_min(x0);
    ``dds(scenario) -> RunResult``, when given, also runs each variant over DDS.
    """
    vs = variants(scen)
    n = workers or os.cpu_count() or 1
    # an interrupt, an error or a dead worker ends every worker, never waits on one
    tmin, *rows = run_parallel(
        [Job("tau_min(x0)", _tau_min, (scen,))]
        + [Job(f"strategy {v.label!r}", _offline_row, (scen, v, max_events)) for v in vs],
        n, init=_worker_init, user_errors=(IntegrationError,))
    for row in rows:
        b = row["guaranteed_dwell_s"]
        if b is not None and math.isnan(b):
            row["guaranteed_dwell_s"] = tmin
    if dds is not None:
        for v, row in zip(vs, rows, strict=True):
            row["dds"] = _dds_row(scen.with_overrides(strategy=v.strategy, **v.overrides), dds)
    d, x0 = scen.design, scen.design.to_design(scen.x0)
    c = dwell.dwell_constants(d, x0)
    return {"scenario": scen.name, "sigma": scen.monitor.sigma, "t_end": scen.run.t_end,
            "sample_period": scen.run.sample_period, "tau_min_x0": tmin,
            "dwell_constants": {"kappa": c.kappa, "nu": c.nu, "M": c.M, "mu": c.mu,
                                "rho": c.rho, "kind": c.kind}, "rows": rows}


def _dds_row(scen: Scenario, dds: DdsRun) -> dict:
    rep = dds(scen.with_overrides(clock_mode="lockstep"))
    ref = scen.reference()
    return {"control_messages": rep.dds.messages.control,
            "offline_sampled_messages": ref.n_events,
            "bound_ok": rep.bound_ok, "max_ratio": rep.max_ratio,
            "rate_ok": rep.rate_ok,
            "rate_max_ratio": None if rep.rate is None else rep.rate.max_ratio,
            "tally_complete": rep.dds.tally_complete}


HEADER = ["strategy", "control msgs", "msgs/s", "inter-event min / mean / max [s]",
          "first event [s]", "decay bound held (worst V/bound)",
          "rate on every interval (worst)", "final norm(x)",
          "guaranteed dwell [s]", "status"]


def _cells(row: dict) -> list[str]:
    ie = row["inter_event"]
    msgs = "continuous" if row["control_messages"] is None else str(row["control_messages"])
    held = f"{'yes' if row['bound_ok'] else 'NO'} ({row['max_ratio']:.6f})"
    rate = ("-" if row["rate_ok"] is None else
            f"{'yes' if row['rate_ok'] else 'NO'} ({fmt(row['rate_max_ratio'], '.6f')})")
    if row["practical"]:
        held += ", no formal guarantee"
    elif not row["guaranteed"] and row["guaranteed_dwell_s"] is not None:
        held += ", tau/h from estimated constants"
    status = row["status"] + ("" if row["status"] == "t_end" else
                              f" at t = {row['simulated_until']:.3g} s")
    f = (lambda x: fmt(x, ".3g"))
    cells = [row["variant"], msgs, f(row["messages_per_s"]),
             f"{f(ie['min'])} / {f(ie['mean'])} / {f(ie['max'])}", f(row["first_event"]),
             held, rate, f(row["final_norm_x"]), f(row["guaranteed_dwell_s"]), status]
    if "dds" in row:
        dd = row["dds"]
        cells.append(f"{dd['control_messages']} (offline h: {dd['offline_sampled_messages']})")
    return cells


def _header(result: dict) -> list[str]:
    rows = result["rows"]
    return HEADER + (["DDS control msgs"] if rows and "dds" in rows[0] else [])


def format_text(result: dict) -> str:
    """The comparison as an aligned text table."""
    c = result["dwell_constants"]
    head = (f"scenario {result['scenario']}  sigma {result['sigma']:g}  t_end "
            f"{result['t_end']:g} s  h = {result['sample_period']:g} s  tau_min(x0) = "
            f"{result['tau_min_x0']:.3g} s ({c['kind']}s: " +
            ", ".join(f"{k} = {c[k]:.4g}" for k in ("kappa", "nu", "M", "mu")) + ")")
    return head + "\n" + format_table(_header(result), [_cells(r) for r in result["rows"]])


def format_markdown(result: dict) -> str:
    """The comparison as a Markdown table (for the docs)."""
    header, c = _header(result), result["dwell_constants"]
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
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in result["rows"]]
    lines += ["", "Notes: " + "; ".join(f"{r['variant']}: {r['note']}" for r in result["rows"]),
              ""]
    return "\n".join(lines)
