"""Declare the design-side ROS parameters of a node and build its CLF design.

Shared by ``trigger_monitor`` and ``traffic_meter``: ``model`` and ``model_params.*``
(usually from the params file's ``/**`` section), the :class:`MonitorConfig` fields and
``design_params.*`` of the chosen design.
"""
from __future__ import annotations

from rclpy.node import Node

from lyapet_plant_sim.models import get_model
from lyapet_plant_sim.plant_config import PlantConfig
from lyapet_plant_sim.ros_params import declare_dataclass

from .designs import DESIGNS, CLFDesign, make_design
from .scenario import MonitorConfig

__all__ = ["declare_design"]


def declare_design(node: Node, mutable: tuple[str, ...] = ()) -> tuple[MonitorConfig, CLFDesign]:
    """Declare the parameters and return the validated config and design.

    Raises
    ------
    ParameterError
        For an unknown model or design, a design that does not fit the model, or any
        parameter outside its range.
    """
    model_name = declare_dataclass(node, PlantConfig, only=("model",))["model"]
    model = get_model(model_name)
    mp = model.make_params(declare_dataclass(node, model.params_type, prefix="model_params."))
    config = MonitorConfig(**declare_dataclass(node, MonitorConfig, mutable=mutable))
    design_cls = DESIGNS[config.design]
    dvals = declare_dataclass(node, design_cls.params_type, prefix="design_params.")
    return config, make_design(config.design, model_name, mp, dvals)
