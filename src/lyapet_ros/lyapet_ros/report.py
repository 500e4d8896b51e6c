"""JSON reports and text summaries of runs (offline or over DDS). ROS-free."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .scenario import Scenario
from .simulate import SimResult

__all__ = ["interval_stats", "paper_metrics", "run_report", "sim_report", "write_json",
           "format_summary",
           "format_table"]


def interval_stats(times: Sequence[float]) -> dict:
    """``{min, max, mean}`` of the differences of ``times`` (``None`` for fewer than two)."""
    d = np.diff(np.asarray(times, dtype=float))
    if d.size == 0:
        return {"min": None, "max": None, "mean": None}
    return {"min": float(d.min()), "max": float(d.max()), "mean": float(d.mean())}


def paper_metrics(event_times: Sequence[float], t_end: float) -> dict:
    """The event statistics Section V reports, with the definitions that reproduce them.

    * ``first_event``: t_1, the first event after t_0 = 0;
    * ``min_inter_event``: min over n of t_{n+1} - t_n (t_0 included);
    * ``max_inter_event_after_first``: max of t_{n+1} - t_n over n >= 1 (the silent
      stretch [t_0, t_1] excluded);
    * ``average_frequency_hz``: events after t_0 per second of [t_1, t_end].
    """
    t = np.asarray(event_times, dtype=float)
    out: dict[str, Any] = {"first_event": None, "min_inter_event": None,
                           "max_inter_event_after_first": None, "average_frequency_hz": None}
    if t.size >= 2:
        out["first_event"] = float(t[1])
        out["min_inter_event"] = float(np.diff(t).min())
        if t_end > t[1]:
            out["average_frequency_hz"] = float((t.size - 1) / (t_end - t[1]))
    if t.size >= 3:
        out["max_inter_event_after_first"] = float(np.diff(t[1:]).max())
    return out


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run_report(*, scenario: str, strategy: str, source: str, model: str, design: str,
               sigma: float, t_end: float, sample_period: float | None, status: str,
               state_names: Sequence[str], input_names: Sequence[str],
               event_times: Sequence[float], controls: np.ndarray, t: np.ndarray,
               p: np.ndarray, V: np.ndarray, bound: np.ndarray, v_zero: float) -> dict:
    """The JSON report of one run, offline or over DDS (one schema for both)."""
    from .simulate import RATIO_TOL, decay_ratio

    controls = np.asarray(controls, dtype=float).reshape(len(event_times), -1)
    ratio = decay_ratio(V, bound, v_zero)
    max_ratio = float(np.max(ratio)) if ratio.size else 0.0
    return {
        "scenario": scenario, "strategy": strategy, "source": source, "model": model,
        "design": design, "sigma": sigma, "t_end": t_end, "sample_period": sample_period,
        "status": status, "state_names": list(state_names), "input_names": list(input_names),
        "x0": np.asarray(p)[0].tolist() if len(p) else None,
        "event_times": [float(v) for v in event_times],
        "controls": controls.tolist(),
        "n_events": len(event_times),
        "inter_event": interval_stats(event_times),
        "paper_metrics": paper_metrics(event_times, t_end),
        "decay": {"bound_ok": bool(max_ratio <= 1.0 + RATIO_TOL),
                  "max_ratio": _finite(max_ratio), "n_checked": int(np.size(V))},
        "final_state": np.asarray(p)[-1].tolist() if len(p) else None,
        "final_control": controls[-1].tolist() if len(controls) else None,
        "trajectory": {"t": np.asarray(t).tolist(), "V": np.asarray(V).tolist(),
                       "bound": np.asarray(bound).tolist(), "p": np.asarray(p).tolist()},
    }


def sim_report(result: SimResult, scenario: Scenario) -> dict:
    """The JSON report of an offline run."""
    model = scenario.make_design().model
    cfg = result.config
    return run_report(
        scenario=scenario.name, strategy=result.strategy.name, source=result.source,
        model=scenario.plant.model, design=scenario.monitor.design, sigma=cfg.sigma,
        t_end=cfg.t_end, sample_period=cfg.sample_period if cfg.mode == "sampled" else None,
        status=result.status, state_names=model.state_names, input_names=model.input_names,
        event_times=result.event_times, controls=result.controls, t=result.t, p=result.p,
        V=result.V, bound=result.bound, v_zero=cfg.v_zero)


def write_json(report: Mapping[str, Any], path: str | Path) -> Path:
    """Write a report as JSON (creating parent directories)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1) + "\n")
    return path


def _fmt(x: Any, spec: str = ".4g") -> str:
    return "-" if x is None else format(x, spec)


def format_summary(report: Mapping[str, Any]) -> str:
    """A few human-readable lines for a report."""
    ie, pm, dec = report["inter_event"], report["paper_metrics"], report["decay"]
    names = report["state_names"]
    state = ", ".join(f"{n}={v:.6g}" for n, v in zip(names, report["final_state"]))
    ctrl = ", ".join(f"{n}={v:.6g}" for n, v in zip(report["input_names"],
                                                     report["final_control"]))
    h = report.get("sample_period")
    lines = [
        f"scenario {report['scenario']}  strategy {report['strategy']}  source "
        f"{report['source']}" + (f" (h = {h:g} s)" if h else "")
        + f"  sigma {report['sigma']:g}  t_end {report['t_end']:g} s  status {report['status']}",
        f"control events {report['n_events']}  first event after t0 "
        f"{_fmt(pm['first_event'])} s  inter-event min {_fmt(ie['min'])} / mean "
        f"{_fmt(ie['mean'])} / max {_fmt(ie['max'])} s  "
        f"rate {_fmt(pm['average_frequency_hz'])} Hz after t1",
        f"decay bound V <= Gamma^-1(Gamma(V0) - sigma t) held: "
        f"{'yes' if dec['bound_ok'] else 'NO'} (worst V/bound {_fmt(dec['max_ratio'], '.9f')}"
        f" over {dec['n_checked']} states)",
        f"final state {state}  final control {ctrl}",
    ]
    return "\n".join(lines)


def format_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A plain aligned text table."""
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join([line, sep, *body])
