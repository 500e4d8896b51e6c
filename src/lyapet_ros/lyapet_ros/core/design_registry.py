"""Every CLF design by name (the ``design`` parameter), and building one for a model.

The paper's designs (:mod:`lyapet_ros.core.designs`), lyapet's quadratic designs for
the ``linear`` model (:mod:`lyapet_ros.core.linear_designs`) and the design of a system
from a Python module (:mod:`lyapet_ros.core.python_design`). The module is ROS-free.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lyapet_plant_sim.core.params import ParameterError, from_mapping
from lyapet_ros.core.designs import PAPER_DESIGNS, AccLeadBackstepping, CLFDesign
from lyapet_ros.core.linear_designs import GivenLinear, Lqr
from lyapet_ros.core.python_design import PythonDesign

__all__ = ["DESIGNS", "make_design"]

DESIGNS: dict[str, type[CLFDesign]] = {
    d.name: d for d in (*PAPER_DESIGNS, AccLeadBackstepping, Lqr, GivenLinear, PythonDesign)
}


def make_design(name: str, model_name: str, model_params: Any,
                values: Mapping[str, Any] | None = None) -> CLFDesign:
    """Build a design by name for a model, validating that the two fit.

    Raises
    ------
    ParameterError
        For an unknown design, a design built for another model, or a bad parameter
        (named ``design_params.<field>``).
    """
    cls = DESIGNS.get(name)
    if cls is None:
        raise ParameterError("design", name, "one of " + ", ".join(map(repr, DESIGNS)))
    if cls.model_name != model_name:
        fits = [d for d, c in DESIGNS.items() if c.model_name == model_name]
        raise ParameterError("design", name, f"a design for model '{model_name}': "
                             + (", ".join(map(repr, fits)) or "none exists"))
    params = from_mapping(cls.params_type, values or {}, where="design_params.")
    return cls(model_params, params)
