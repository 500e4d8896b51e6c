"""A plant with its CLF design, built from Python (:class:`System`), and the scenario it
makes for a run. ROS-free."""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError, real_array
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig
from lyapet_ros.core.assumptions import AssumptionCheck, check_assumptions
from lyapet_ros.core.design_registry import make_design
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.offline.scenario import Scenario, load_scenario

__all__ = ["System", "params_file_text"]

API_PATH = Path("<python>")          # the path of a scenario made in Python, not read


@dataclass(frozen=True)
class System:
    """A plant and its CLF design: ``model`` with ``model_params``, ``design`` with
    ``design_params``, as a params file names them (README, "Parameters").

    Build one with :meth:`linear`, :meth:`from_module` or :meth:`from_scenario`; the
    constructor takes the names directly. Parameters are validated when the design is
    first built (:attr:`clf`), with the same one-line errors as a params file.

    Attributes
    ----------
    model, design : str
        The plant model and the design (``linear`` / ``lqr``, ``python`` / ``python``,
        or one of the paper's).
    model_params, design_params : mapping
        Their parameters.
    plant : mapping
        plant_sim settings (``u_min``, ``u_max``, ...).
    name : str
        The scenario name written into reports.
    """

    model: str
    design: str
    model_params: Mapping[str, Any] = field(default_factory=dict)
    design_params: Mapping[str, Any] = field(default_factory=dict)
    plant: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""

    @classmethod
    def linear(cls, A, B, *, Q=None, R=None, K=None, P=None, rate: float = 0.0,
               state_names: Sequence[str] = (), input_names: Sequence[str] = (),
               u_min: Sequence[float] = (), u_max: Sequence[float] = (),
               name: str = "linear", E=None) -> System:
        """x' = A x + B u with an LQR design (``Q``, ``R``; identities by default) or a
        given gain and CLF (``K`` and ``P``: U(x) = -K x, V = x'Px), docs/your_system.md.

        Parameters
        ----------
        A : array_like, shape (n, n)
        B : array_like, shape (n, m) (or (n,) for one input)
        Q, R : array_like, optional
            LQR weights (design ``lqr``).
        K, P : array_like, optional
            A given gain and quadratic CLF (design ``linear``); both or neither.
        rate : float
            gamma(V) = rate V; 0 takes the largest rate the loop certifies.
        E : array_like, shape (n, q), optional
            Where a disturbance enters, x' = A x + B u + E w (docs/robustness.md); default
            I.
        """
        A = np.atleast_2d(real_array("A", A, "an n x n array of real numbers"))
        B = real_array("B", B, "an n x m array of real numbers")
        B = B[:, None] if B.ndim == 1 else B
        mp = {"A": _flat(A), "B": _flat(B), "state_names": tuple(state_names),
              "input_names": tuple(input_names)}
        if E is not None:
            E = real_array("E", E, "an n x q array of real numbers")
            mp["E"] = _flat(E[:, None] if E.ndim == 1 else E)
        plant = {k: tuple(real_array(k, val).ravel()) for k, val in
                 (("u_min", u_min), ("u_max", u_max)) if len(val)}
        if (K is None) != (P is None):
            raise ParameterError("K" if K is None else "P", None, "K and P together (design "
                                 "linear), or neither (design lqr)")
        if K is not None:
            if Q is not None or R is not None:
                raise ParameterError("Q", Q, "no Q or R with a given K and P")
            dp = {"K": _flat(np.atleast_2d(real_array("K", K))), "P": _flat(real_array("P", P)),
                  "rate": _rate(rate)}
            return cls("linear", "linear", mp, dp, plant, name)
        dp = {"rate": _rate(rate), **{k: _flat(np.atleast_2d(real_array(k, v))) for k, v in
                                      (("Q", Q), ("R", R)) if v is not None}}
        return cls("linear", "lqr", mp, dp, plant, name)

    @classmethod
    def from_module(cls, entry: str, params: Sequence[float] = (), name: str = "") -> System:
        """The plant and CLF of a Python factory (``package.module:factory``,
        ``path/file.py:factory`` or a name in the entry-point group ``lyapet.systems``;
        docs/your_system.md); ``params`` go to the factory as one array."""
        params = tuple(real_array("params", params, "a list of real numbers").ravel())
        return cls("python", "python", {"entry": entry, "params": params},
                   {}, {}, name or entry.rpartition(":")[0].rpartition("/")[2] or entry)

    @classmethod
    def from_scenario(cls, name_or_path: str) -> System:
        """The system of a scenario params file (``config/*.yaml``) or name."""
        s = load_scenario(name_or_path)
        plant = {f.name: getattr(s.plant, f.name) for f in dataclasses.fields(s.plant)
                 if getattr(s.plant, f.name) != f.default}
        return cls(s.run.model, s.monitor.design, dataclasses.asdict(s.model_params),
                   dict(s.design_params), plant, s.name)

    @cached_property
    def clf(self) -> CLFDesign:
        """The design, built and validated (V, grad_V, U, gamma, W of the paper)."""
        mp = get_model(self.model).make_params(dict(self.model_params))
        return make_design(self.design, self.model, mp, dict(self.design_params))

    @property
    def state_names(self) -> tuple[str, ...]:
        """The plant's state names."""
        return self.clf.model.state_names

    @property
    def input_names(self) -> tuple[str, ...]:
        """The plant's input names."""
        return self.clf.model.input_names

    def check(self, x0) -> AssumptionCheck:
        """The check of V > 0 and W(x, U(x)) <= -gamma(V(x)) on B(x0)
        (:func:`lyapet_ros.core.assumptions.check_assumptions`)."""
        return check_assumptions(self.clf, np.asarray(x0, dtype=float))

    def scenario(self, x0, *, sigma: float = 0.9, strategy: str = "event",
                 t_end: float = 10.0, sample_period: float = 0.01, **settings: Any
                 ) -> Scenario:
        """The scenario of a run from ``x0``: ``settings`` are any other run, plant or
        monitor parameters (``clock_mode``, ``period``, ``tau_scale``, ...).

        Raises
        ------
        ParameterError
            A parameter outside its range, or an ``x0`` of the wrong size.
        """
        d = self.clf
        x0 = tuple(float(v) for v in d.model.check_state(x0, "x0"))
        values = {"sigma": sigma, "strategy": strategy, "t_end": t_end,
                  "sample_period": sample_period, **settings}
        pick = {}
        for cls in (RunConfig, PlantConfig, MonitorConfig):
            names = {f.name for f in dataclasses.fields(cls)}
            pick[cls] = {k: v for k, v in values.items() if k in names}
        unknown = set(values) - {k for p in pick.values() for k in p}
        if unknown:
            raise ParameterError(sorted(unknown)[0], values[sorted(unknown)[0]],
                                 "a run, plant or monitor parameter (README, 'Parameters')")
        name = self.name or self.model
        run = RunConfig(scenario=name, model=self.model, x0=x0, **pick[RunConfig])
        plant = PlantConfig(**{**self.plant, **pick[PlantConfig]})
        mon = MonitorConfig(design=self.design, **pick[MonitorConfig])
        return Scenario(name=name, path=API_PATH, run=run, plant=plant, monitor=mon,
                        model_params=d.model_params, design_params=dict(self.design_params))


def _rate(rate: Any) -> float:
    if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)):
        raise ParameterError("rate", rate, "a number, 0 <= rate")
    return float(rate)


def _flat(M) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(M, dtype=float).ravel())


def params_file_text(scen: Scenario) -> str:
    """The ROS 2 params file of a scenario (``/**`` and ``plant_sim`` sections): what the
    nodes read for a run made in Python. Defaults are left out (rcl reads no empty list)."""
    common: dict = {}
    for part in (scen.run, scen.monitor):
        common.update(_changed(part))
    common["model_params"] = _changed(scen.model_params)
    common["design_params"] = {k: _plain(v) for k, v in scen.design_params.items()}
    for key in ("model_params", "design_params"):
        if not common[key]:
            del common[key]
    data = {"/**": {"ros__parameters": common}}
    plant = _changed(scen.plant)
    if plant:
        data["plant_sim"] = {"ros__parameters": plant}
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def _changed(obj: Any) -> dict:
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
            if getattr(obj, f.name) != f.default}


def _plain(v: Any) -> Any:
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return v
