"""One-figure plots of a run result: states, V against its bound, control, events. ROS-free.

matplotlib is imported when a plot is drawn, not with this module (it is the slowest
import of the command line and only the plotting commands need it).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:         # a result draws itself with this module (RunResult.plot)
    from lyapet_ros.core.result import RunResult

__all__ = ["plot_report", "report_figure", "save_png", "plot_compare"]


def _pyplot():
    import matplotlib  # lazily: heavy, and needed only for plots
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_report(result: RunResult, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG with five panels, like the paper's Fig. 3 / Fig. 4
    (:func:`report_figure`)."""
    return save_png(report_figure(result, title), path)


def save_png(fig, path: str | Path) -> Path:
    """Write a figure as a PNG (the directory made as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, format=None if path.suffix else "png")
    return path


def report_figure(result: RunResult, title: str | None = None):
    """A matplotlib ``Figure`` with five panels: physical states; V(t) and
    Gamma^-1(Gamma(V0) - sigma t) (log scale); control (zero-order hold); event raster;
    histogram of inter-event times. Made without pyplot: no backend is chosen or changed
    (a notebook shows it as it is, a script saves it)."""
    from matplotlib.figure import Figure  # lazily: heavy, and needed only for plots
    t, p, V, bound = result.t, result.p, result.V, result.bound
    ev, u, t_end = result.event_times, result.controls, result.t_end

    fig = Figure(figsize=(8, 11), layout="constrained")
    ax = fig.subplots(5, 1)
    for i, name in enumerate(result.state_names):
        ax[0].plot(t, p[:, i], label=name)
    ax[0].set_ylabel("state")
    ax[0].legend(loc="best", fontsize=8)

    pos = V > 0
    ax[1].semilogy(t[pos], V[pos], label="V(x(t))")
    bpos = bound > 0
    ax[1].semilogy(t[bpos], bound[bpos], "--", label=r"$\Gamma^{-1}(\Gamma(V_0)-\sigma t)$")
    ax[1].set_ylabel("V")
    ax[1].legend(loc="best", fontsize=8)

    tt = np.append(ev, t_end)
    for j, name in enumerate(result.input_names if ev.size else ()):   # (no event: none)
        ax[2].step(tt, np.append(u[:, j], u[-1, j]), where="post", label=name)
    ax[2].set_ylabel("control")
    ax[2].legend(loc="best", fontsize=8)

    ax[3].eventplot(ev, lineoffsets=0.5, linelengths=0.8)
    ax[3].set_yticks([])
    ax[3].set_xlim(0, t_end)
    ax[3].set_ylabel(f"events ({ev.size})")
    ax[3].set_xlabel("t [s]")

    d = np.diff(ev)
    if d.size:
        ax[4].hist(d, bins=min(40, max(5, d.size)), log=d.size > 20)
    ax[4].set_xlabel("inter-event time [s]")
    ax[4].set_ylabel("count")

    fig.suptitle(title or f"{result.scenario}: {result.strategy} ({result.source})")
    return fig


def plot_compare(result: Mapping[str, Any], path: str | Path) -> Path:
    """Control messages per second of sim time per strategy (log scale) and the worst
    V/bound ratio, one PNG (a rate, since guaranteed variants with tiny periods are capped)."""
    plt = _pyplot()

    rows = [r for r in result["rows"] if r["control_messages"] is not None]
    labels = [r["variant"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(12, 0.45 * len(rows) + 1.5), constrained_layout=True)
    y = np.arange(len(rows))
    ax[0].barh(y, [r["messages_per_s"] for r in rows],
               color=["tab:orange" if r["practical"] else "tab:blue" for r in rows])
    ax[0].set_xscale("log")
    ax[0].set_yticks(y, labels, fontsize=8)
    ax[0].invert_yaxis()
    ax[0].set_xlabel("control messages per second of sim time")
    ax[1].barh(y, [r["max_ratio"] for r in rows])
    ax[1].axvline(1.0, color="k", lw=0.8)
    ax[1].set_yticks(y, [""] * len(rows))
    ax[1].invert_yaxis()
    ax[1].set_xlabel("worst V / bound")
    fig.suptitle(f"{result['scenario']}: strategies compared (orange: practical variants)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, format=None if Path(path).suffix else "png")
    plt.close(fig)
    return path
