"""Scenarios: one ROS 2 params file drives both the offline simulator and the nodes.

A scenario file has node-keyed ``ros__parameters`` sections: ``/**`` (what every node
reads: the :class:`~lyapet_plant_sim.core.run_config.RunConfig` fields such as ``model``, ``x0``,
``sample_period`` and ``t_end``, ``model_params.*``, and the monitor's ``design``,
``design_params.*``, ``sigma`` and ``strategy``), sections of single nodes
(``plant_sim``, ``trigger_monitor``, ``traffic_meter``), and ``simulate``: the offline
simulator's own settings (:class:`~lyapet_ros.offline.recorder.SimConfig` fields such as
``check_period``, ``delay``, ``jitter``, ``delay_seed``), which no node reads.
:func:`load_scenario` reads it as the nodes would and validates it into a
:class:`Scenario`, which builds the offline runs
(:meth:`Scenario.simulate`, :meth:`Scenario.reference`) and the ``-p`` overrides that make
the nodes run the same scenario (:meth:`Scenario.ros_overrides`). The module is ROS-free.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.params_file import (
    ConfigError,
    closest,
    flatten,
    node_parameters,
    prefixed,
    read_params_file,
)
from lyapet_plant_sim.core.perturbation import Perturbation
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig
from lyapet_ros.core.design_registry import make_design
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.node_config import MonitorConfig, known_parameters
from lyapet_ros.core.result import RunResult
from lyapet_ros.core.strategies import make_strategy
from lyapet_ros.core.trigger import OutOfDomain, Rule, check_state
from lyapet_ros.offline.installed import installed_config_dirs
from lyapet_ros.offline.recorder import SimConfig
from lyapet_ros.offline.simulate import simulate

__all__ = ["Scenario", "load_scenario", "find_scenario", "scenario_dirs", "unknown_parameters",
           "OFFLINE_SECTION", "OFFLINE_PARAMETERS"]

_SECTIONS = (RunConfig, PlantConfig, MonitorConfig)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the run, the plant's and the monitor's settings.

    ``overridden`` names the settings changed by :meth:`with_overrides` (they become
    ``-p`` overrides for the nodes).
    """

    name: str
    path: Path
    run: RunConfig
    plant: PlantConfig
    monitor: MonitorConfig
    model_params: Any
    design_params: Mapping[str, Any] = field(default_factory=dict)
    overridden: frozenset = frozenset()
    warnings: tuple = ()                # unknown parameters of the file, one line each
    offline: Mapping[str, Any] = field(default_factory=dict)   # the ``simulate`` section

    @property
    def x0(self) -> np.ndarray:
        """Initial physical state."""
        return np.asarray(self.run.x0, dtype=float)

    @cached_property
    def design(self) -> CLFDesign:
        """The CLF design of this scenario, built for its plant model."""
        return make_design(self.monitor.design, self.run.model, self.model_params,
                           self.design_params)

    @cached_property
    def limits(self) -> ActuatorLimits:
        """The actuator's limits, as ``plant_sim`` applies them: ``u_min`` / ``u_max`` of
        the file (``plant_sim`` or ``/**``), an empty one the model's ``u_bound``."""
        return ActuatorLimits.of(self.design.model, self.plant.u_min, self.plant.u_max)

    @property
    def perturbation(self) -> Perturbation:
        """What the plant adds to the model, as ``plant_sim`` applies it: measurement
        noise, a disturbance, mismatch (lyapet's own; inactive by default)."""
        pc = self.plant
        return Perturbation.of(self.design.model, self.model_params, pc.measurement_noise,
                               pc.noise_kind, pc.noise_seed, pc.disturbance,
                               pc.disturbance_seed, pc.plant_model_params)

    def strategy(self, **changes: Any) -> Rule:
        """The configured strategy (``changes`` replace monitor settings: ``strategy``,
        ``period``, ``tau_scale``, ...)."""
        mon = replace(self.monitor, **changes)
        return make_strategy(mon.strategy, self.design, mon, self.design.to_design(self.x0),
                             self.run.t_end)

    def with_overrides(self, **values: Any) -> Scenario:
        """A copy with run / plant / monitor settings replaced (None values are skipped)."""
        values = {k: v for k, v in values.items() if v is not None}
        parts = {}
        for attr, cls in zip(("run", "plant", "monitor"), _SECTIONS):
            names = {f.name for f in fields(cls)}
            mine = {k: v for k, v in values.items() if k in names}
            parts[attr] = replace(getattr(self, attr), **mine)
        unknown = set(values) - {f.name for cls in _SECTIONS for f in fields(cls)}
        if unknown:
            raise TypeError(f"unknown overrides {sorted(unknown)}")
        new = replace(self, overridden=self.overridden | set(values), **parts)
        return new

    def sim_config(self, **options: Any) -> SimConfig:
        """Offline settings for this scenario's horizon (``options``: check_period, ...)."""
        m = self.monitor
        return SimConfig(**{"t_end": self.run.t_end, "delay_bound": self.run.delay_bound,
                            "sampling": m.sampling, "noise_bound": m.noise_bound,
                            "disturbance_bound": m.disturbance_bound,
                            "mismatch_bound": m.mismatch_bound,
                            "robust_dwell": m.robust_dwell, **options})

    def simulate_config(self, **options: Any) -> SimConfig:
        """The settings of ``lyapet simulate``: the file's ``simulate`` section, then
        ``options`` (None values are skipped: the command line's unset options)."""
        given = {k: v for k, v in options.items() if v is not None}
        return self.sim_config(**{**self.offline, **given})

    def simulate(self, config: SimConfig | None = None, rule: Rule | None = None) -> RunResult:
        """An offline run (exact unless ``config`` has a sample period), under the
        actuator's :attr:`limits` as the plant applies them."""
        return simulate(self.design, self.x0, config or self.sim_config(),
                        rule or self.strategy(), scenario=self.name, limits=self.limits,
                        perturbation=self.perturbation)

    def reference(self, rule: Rule | None = None, **options: Any) -> RunResult:
        """The offline sampled run at the scenario's sample period: what a lockstep DDS run
        must deliver, message for message."""
        return self.simulate(self.sim_config(check_period=self.run.sample_period, **options),
                             rule)

    def ros_overrides(self) -> dict:
        """``-p name:=value`` settings that make the nodes run this scenario: every setting
        :meth:`with_overrides` changed from the params file."""
        out = {}
        for part in (self.run, self.plant, self.monitor):
            for f in fields(part):
                if f.name in self.overridden:
                    out[f.name] = getattr(part, f.name)
        return out


def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: ./config, then the scenario files the package
    installed (``share/lyapet_ros/config``: :func:`~.installed.installed_config_dirs`)."""
    out = [Path.cwd() / "config"] if (Path.cwd() / "config").is_dir() else []
    return out + [d for d in installed_config_dirs()
                  if not out or d.resolve() != out[0].resolve()]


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
    dirs = scenario_dirs()
    known = sorted({f.stem for d in dirs for f in d.glob("*.yaml")})
    if not known:
        raise ParameterError("scenario", name_or_path, "a params file (no scenario files "
                             "found: none in ./config, and share/lyapet_ros/config is not "
                             "installed)")
    raise ParameterError("scenario", name_or_path,
                         "a params file or one of " + ", ".join(map(repr, known)))


def _pick(cls: type, values: Mapping[str, Any]) -> Any:
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names})


def unknown_parameters(data: Mapping[str, Any], path: Path) -> list[str]:
    """One warning per parameter of the file that no lyapet node declares, naming the
    closest known one."""
    out = []
    for section, body in data.items():
        known = OFFLINE_PARAMETERS if section == OFFLINE_SECTION else known_parameters()
        params = body.get("ros__parameters") if isinstance(body, dict) else None
        for key in flatten(params or {}):
            if key not in known and not key.startswith("qos_overrides."):
                hint = (" (a setting of the run: give it in '/**')"
                        if section == OFFLINE_SECTION and key in known_parameters()
                        else closest(key, known))
                out.append(f"{path}: unknown parameter '{key}' in section '{section}'"
                           + hint)
    return out


#: the params-file section of the offline simulator (no node has this name)
OFFLINE_SECTION = "simulate"
#: what it may set: SimConfig's fields but the run's own (t_end, delay_bound: in ``/**``)
OFFLINE_PARAMETERS = frozenset(f.name for f in fields(SimConfig)) - {"t_end", "delay_bound"}


def _offline(data: Mapping[str, Any], path: Path, run: RunConfig) -> dict:
    """The ``simulate`` section's settings, validated (a bad value raises, naming it)."""
    body = data.get(OFFLINE_SECTION)
    if body is None:
        return {}
    params = body.get("ros__parameters") if isinstance(body, dict) else None
    if not isinstance(params, dict):
        raise ConfigError(f"{path}: section '{OFFLINE_SECTION}' has no 'ros__parameters' "
                          "mapping")
    out = {k: v for k, v in params.items() if k in OFFLINE_PARAMETERS}
    if isinstance(out.get("delay_trace"), list):
        out["delay_trace"] = tuple(out["delay_trace"])
    SimConfig(t_end=run.t_end, delay_bound=run.delay_bound, **out)
    return out


def _mapping(flat: Mapping[str, Any], prefix: str, model_or_design: str) -> dict:
    """The ``prefix`` parameters; a scalar where the mapping belongs is refused."""
    name = prefix.rstrip(".")
    if name in flat:
        raise ParameterError(name, flat[name], f"a mapping of the parameters of "
                             f"{model_or_design}")
    return prefixed(flat, prefix)


def load_scenario(name_or_path: str) -> Scenario:
    """Load and validate a scenario params file, reading each section as its node would
    (with rcl's value types); unknown parameters are in :attr:`Scenario.warnings`.

    Raises
    ------
    ConfigError
        Unreadable or malformed file (the message names the file and line).
    ParameterError
        A parameter outside its allowed range, or an initial state the design cannot be
        evaluated at (the message names it).
    """
    path = find_scenario(name_or_path)
    data = read_params_file(path)
    plant_p = flatten(node_parameters(data, "plant_sim", path))
    mon_p = flatten(node_parameters(data, "trigger_monitor", path))
    run = _pick(RunConfig, plant_p)
    model = get_model(run.model)
    model_params = model.make_params(_mapping(plant_p, "model_params.", f"model '{model.name}'"))
    model = model.for_params(model_params)
    if not run.x0:
        raise ParameterError("x0", [], f"{model.n_states} finite numbers in {path}")
    model.check_state(run.x0, "x0")
    monitor = _pick(MonitorConfig, mon_p)
    design_params = _mapping(mon_p, "design_params.", f"design '{monitor.design}'")
    scen = Scenario(name=run.scenario or path.stem, path=path, run=run,
                    plant=_pick(PlantConfig, plant_p), monitor=monitor,
                    model_params=model_params, design_params=design_params,
                    warnings=tuple(unknown_parameters(data, path)),
                    offline=_offline(data, path, run))
    try:   # validates design, design_params, the design-model fit, and x0 in the domain
        check_state(scen.design, scen.x0)
    except OutOfDomain as e:
        raise ParameterError("x0", list(run.x0), f"a state the design can be evaluated "
                             f"at ({e})") from None
    _ = scen.limits                  # u_min / u_max: one per input, u_min <= u_max
    _ = scen.perturbation            # noise bounds per state, mismatch keys of the model
    return scen
