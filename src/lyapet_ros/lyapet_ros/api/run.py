"""Runs of a :class:`~lyapet_ros.api.system.System` from Python: offline
(:func:`simulate`), every strategy side by side (:func:`compare`) and over DDS
(:func:`run_dds`, which loads ROS only when called)."""
from __future__ import annotations

import dataclasses
import tempfile
import warnings
from pathlib import Path
from typing import Any

from lyapet_plant_sim.core.process import private_prefix
from lyapet_ros.api.system import System, params_file_text
from lyapet_ros.core.assumptions import AssumptionError, require_assumptions
from lyapet_ros.core.result import RunResult
from lyapet_ros.offline.scenario import Scenario
from lyapet_ros.report import compare as _compare

__all__ = ["simulate", "compare", "run_dds"]

_SIM_OPTIONS = ("max_step", "locator", "max_events", "zeno_gap", "delay", "jitter",
                "delay_seed", "delay_trace")


def _perturbation(settings: dict) -> dict:
    """``noise`` (bounds per state) and ``mismatch`` (a mapping or ``key=value,...``) as
    the plant's ``measurement_noise`` and ``plant_model_params``."""
    if "noise" in settings:
        settings["measurement_noise"] = tuple(float(b) for b in settings.pop("noise"))
    if "mismatch" in settings:
        m = settings.pop("mismatch")
        settings["plant_model_params"] = m if isinstance(m, str) else ",".join(
            f"{k}=" + (f"[{','.join(repr(float(x)) for x in v)}]"
                       if isinstance(v, (list, tuple)) else repr(v)) for k, v in m.items())
    return settings


def _scenario(system: System, x0, check: bool, settings: dict) -> tuple[Scenario, dict]:
    """The scenario and the offline options among ``settings``, the design checked on
    B(x0) (a failure raises, or with ``check=False`` warns)."""
    settings = _perturbation(settings)
    offline = {k: settings.pop(k) for k in _SIM_OPTIONS if k in settings}
    scen = system.scenario(x0, **settings)
    try:
        require_assumptions(scen.design, scen.x0, hint="check=False runs anyway" if check
                            else "")
    except AssumptionError as e:
        if check:
            raise
        warnings.warn(f"check=False: {e}", stacklevel=3)
        scen = scen.with_overrides(check_assumptions=False)
    return scen, offline


def simulate(system: System, x0, *, sigma: float = 0.9, strategy: str = "event",
             t_end: float = 10.0, sample_period: float | None = None, check: bool = True,
             **settings: Any) -> RunResult:
    """An offline run of ``system`` from ``x0``.

    Parameters
    ----------
    system : System
    x0 : array_like
        Initial state (physical coordinates).
    sigma, strategy, t_end : optional
        The monitor's sigma and strategy, and the horizon [s].
    sample_period : float, optional
        None (default): exact event localisation; h > 0: the rule checked every h
        seconds, as the nodes do (the lockstep DDS reference).
    check : bool
        Check the paper's assumptions on B(x0) first (:class:`AssumptionError`); False
        warns instead.
    **settings
        Other run / monitor parameters (``period``, ``tau_scale``, ``delay_bound``, ...)
        and offline options (``max_events``, ``delay``, ``jitter``, ...). What the real
        plant adds (with a ``sample_period``): ``noise`` (one bound per state),
        ``noise_kind``, ``noise_seed``, ``disturbance`` (``"step:1.0:5"``, ...),
        ``disturbance_seed`` and ``mismatch`` (``{"tau": 0.33}``), as the plant
        parameters of docs/robustness.md.

    Returns
    -------
    RunResult
        Events, controls, the trajectory, V and its bound (``result.plot()`` draws it).
    """
    scen, offline = _scenario(system, x0, check, {"sigma": sigma, "strategy": strategy,
                                                  "t_end": t_end, **settings,
                                                  **({"sample_period": sample_period}
                                                     if sample_period else {})})
    if sample_period:
        offline["check_period"] = sample_period
    return scen.simulate(scen.sim_config(**offline))


def compare(system: System, x0, *, sigma: float = 0.9, t_end: float = 10.0,
            sample_period: float = 0.01, max_events: int = 5000, check: bool = True,
            workers: int | None = None) -> dict:
    """Every strategy of the paper (and the baselines) on ``system`` from ``x0``, offline:
    the result of ``lyapet compare`` (``rows``: messages, inter-event times, certificate,
    guaranteed dwell per strategy). ``lyapet_ros.report.compare.format_text`` prints it."""
    scen, _ = _scenario(system, x0, check, {"sigma": sigma, "t_end": t_end,
                                            "sample_period": sample_period})
    return _compare.compare(scen, max_events=max_events, workers=workers)


def run_dds(system: System, x0, *, sigma: float = 0.9, strategy: str = "event",
            t_end: float = 10.0, sample_period: float = 0.01, check: bool = True,
            processes: bool = False, domain_id: int | None = None,
            timeout: float | None = None, **settings: Any) -> RunResult:
    """A run over DDS: plant_sim, trigger_monitor and traffic_meter in this process (or
    three processes), as ``lyapet run`` does; the meter's result.

    The scenario is written to a params file the nodes read (a temporary directory,
    removed afterwards). ``settings`` are run / plant / monitor parameters
    (``clock_mode``, ``real_time_factor``, ...).

    Raises
    ------
    RunError
        When the run does not finish within ``timeout`` or a node fails.
    """
    from lyapet_ros.tools.runner import RunOptions  # loads ROS
    from lyapet_ros.tools.runner import run_dds as _run

    scen, _ = _scenario(system, x0, check, {"sigma": sigma, "strategy": strategy,
                                            "t_end": t_end, "sample_period": sample_period,
                                            **settings})
    with tempfile.TemporaryDirectory(prefix=private_prefix("api")) as d:
        path = Path(d) / f"{scen.name}.yaml"
        path.write_text(params_file_text(scen))
        scen = dataclasses.replace(scen, path=path, overridden=frozenset())
        return _run(scen, RunOptions(processes=processes, domain_id=domain_id,
                                     timeout=timeout))
