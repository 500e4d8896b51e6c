"""Scenarios: one ROS 2 params file drives both the offline simulator and the nodes.

A scenario file has node-keyed ``ros__parameters`` sections: ``/**`` (shared by every
node: ``scenario``, ``model``, ``model_params``, ``sample_period``, ``t_end``),
``plant_sim`` (``x0``, ``clock_mode``, ...) and ``trigger_monitor`` (``design``,
``design_params``, ``sigma``, ``strategy``). :func:`load_scenario` merges them into a
validated :class:`Scenario`. The module is ROS-free.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml
from lyapet_plant_sim.models import get_model
from lyapet_plant_sim.params import ParameterError, param, validate
from lyapet_plant_sim.plant_config import PlantConfig

from .designs import DESIGNS, CLFDesign, make_design
from .strategies import STRATEGIES

__all__ = ["ConfigError", "MonitorConfig", "MeterConfig", "Scenario", "load_scenario",
           "find_scenario",
           "scenario_dirs", "strategy_for"]



class ConfigError(ValueError):
    """A params file that cannot be read: the message names the file (and line)."""


@dataclass(frozen=True)
class MonitorConfig:
    """Settings of the trigger monitor (the design's own parameters live apart)."""

    design: str = param("acc_backstepping", "CLF design", choices=tuple(DESIGNS))
    sigma: float = param(0.9, "fraction of the continuous-time decay rate kept",
                         low=0.0, high=1.0, low_open=True, high_open=True)
    strategy: str = param("event", "triggering strategy", choices=STRATEGIES)
    v_zero: float = param(1e-20, "V at or below this counts as V(x) = 0", low=0.0)
    sigma_tilde: float = param(0.95, "petc: sigma~ in (sigma, 1) of the predicate P",
                               low=0.0, high=1.0, low_open=True, high_open=True)
    K: float = param(2.0, "petc: K > 1 of the predicate P", low=1.0, low_open=True)
    period: float = param(0.0, "periodic / petc period [s]; 0 = from the theory "
                          "(tau_min(x0) / inf of tau^0)", low=0.0)
    tau_scale: float = param(1.0, "self: next update at t_n + tau_scale tau(x_n) "
                             "(1 = the guaranteed rule)", low=0.0, low_open=True)
    min_inter_event: float = param(0.001, "events closer than this are deferred to "
                                   "t_n + min_inter_event and counted as dwell-time "
                                   "violations [s]; 0 = off", low=0.0)
    certificate_tol: float = param(1e-6, "report a certificate violation when V exceeds "
                                   "its bound by more than this fraction", low=0.0)
    reset_jump: float = param(0.5, "a stamp this much older than the last one is a sim "
                              "reset (re-initialise); a smaller step back is stale [s]",
                              low=0.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class MeterConfig:
    """Settings of the traffic meter."""

    scenario: str = param("", "scenario name written into the report")
    report: str = param("", "write the JSON report here when the run is complete ('' = no)")
    exit_when_complete: bool = param(False, "exit once the run is complete (console script)")
    record: str = param("", "record state, control, events and /clock to this MCAP file "
                        "('' = no)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: plant, design, initial state and horizon."""

    name: str
    path: Path
    plant: PlantConfig
    monitor: MonitorConfig
    model_params: Any
    design_params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def x0(self) -> np.ndarray:
        """Initial physical state."""
        return np.asarray(self.plant.x0, dtype=float)

    def make_design(self) -> CLFDesign:
        """The CLF design of this scenario, built for its plant model."""
        return make_design(self.monitor.design, self.plant.model, self.model_params,
                           self.design_params)

    def with_overrides(self, **values: Any) -> "Scenario":
        """A copy with plant / monitor fields replaced (``t_end``, ``sigma``, ...)."""
        plant_keys = {f.name for f in fields(PlantConfig)}
        mon_keys = {f.name for f in fields(MonitorConfig)}
        pv = {k: v for k, v in values.items() if k in plant_keys and v is not None}
        mv = {k: v for k, v in values.items() if k in mon_keys and v is not None}
        unknown = set(values) - plant_keys - mon_keys
        if unknown:
            raise TypeError(f"unknown overrides {sorted(unknown)}")
        return replace(self, plant=replace(self.plant, **pv),
                       monitor=replace(self.monitor, **mv))


def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: ./config, the source tree, the install share."""
    dirs = [Path.cwd() / "config", Path(__file__).resolve().parents[3] / "config"]
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]
    dirs += [Path(p) / "share" / "lyapet_ros" / "config" for p in prefixes if p]
    seen, out = set(), []
    for d in dirs:
        if d.is_dir() and d.resolve() not in seen:
            seen.add(d.resolve())
            out.append(d)
    return out


def find_scenario(name_or_path: str) -> Path:
    """Resolve a params-file path or a scenario name (``acc_distance``) to a file."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.suffix in (".yaml", ".yml") or os.sep in name_or_path:
        raise ConfigError(f"{name_or_path}: no such params file")
    for d in scenario_dirs():
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    known = sorted({f.stem for d in scenario_dirs() for f in d.glob("*.yaml")})
    raise ParameterError("scenario", name_or_path,
                         "a params file or one of " + ", ".join(map(repr, known)))


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(e, "problem", None) or str(e)
        raise ConfigError(f"{where}: malformed params YAML: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a params file maps node names to 'ros__parameters'")
    return data


def node_parameters(data: Mapping[str, Any], node: str, path: Path) -> dict:
    """Merged parameters that ``node`` gets from a params file (``/**`` first)."""
    out: dict = {}
    for key in ("/**", node, "/" + node):
        section = data.get(key)
        if section is None:
            continue
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ConfigError(f"{path}: section '{key}' has no 'ros__parameters' mapping")
        out.update(params)
    return out


def load_scenario(name_or_path: str) -> Scenario:
    """Load and validate a scenario params file.

    Raises
    ------
    ConfigError
        Unreadable or malformed file (the message names the file and line).
    ParameterError
        A parameter outside its allowed range (the message names it).
    """
    path = find_scenario(name_or_path)
    data = _read_yaml(path)
    plant_p = node_parameters(data, "plant_sim", path)
    mon_p = node_parameters(data, "trigger_monitor", path)
    plant_keys = {f.name for f in fields(PlantConfig)}
    mon_keys = {f.name for f in fields(MonitorConfig)}
    plant = PlantConfig(**{k: v for k, v in plant_p.items() if k in plant_keys})
    monitor = MonitorConfig(**{k: v for k, v in mon_p.items() if k in mon_keys})
    model = get_model(plant.model)
    model_params = model.make_params(plant_p.get("model_params") or {})
    model.check_state(plant.x0, "x0")
    scen = Scenario(name=str(plant_p.get("scenario", path.stem)), path=path, plant=plant,
                    monitor=monitor, model_params=model_params,
                    design_params=dict(mon_p.get("design_params") or {}))
    scen.make_design()   # validates design, design_params and the design-model fit
    return scen


def strategy_for(design: CLFDesign, x0: np.ndarray, config: MonitorConfig, t_end: float,
                 name: str | None = None, **overrides: Any):
    """The configured :class:`~lyapet_ros.strategies.Strategy` for a run from x0 (physical).

    ``name`` and ``overrides`` (period, tau_scale, sigma_t, K) replace the config's.
    """
    from lyapet_plant_sim.flow import ZohPropagator

    from .exact import make_predictor
    from .strategies import make_strategy

    name = name or config.strategy
    kw = dict(period=config.period, tau_scale=config.tau_scale, sigma_t=config.sigma_tilde,
              K=config.K, v_zero=config.v_zero, min_inter_event=config.min_inter_event)
    kw.update(overrides)
    predictor = None
    if name == "predictive":
        predictor = make_predictor(design, ZohPropagator(design.model, design.model_params),
                                   config.sigma, t_end)
    return make_strategy(name, design, design.to_design(np.asarray(x0, dtype=float)),
                         config.sigma, predictor=predictor, **kw)
