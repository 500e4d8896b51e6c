"""The parameters the trigger monitor and the traffic meter share: the run, the monitor's
settings and the CLF design they evaluate."""
from __future__ import annotations

from rclpy.node import Node

from lyapet_plant_sim.config import RunConfig
from lyapet_plant_sim.ros.parameters import declare_dataclass, declare_run

from ..config import MonitorConfig
from ..designs import DESIGNS, CLFDesign, make_design

__all__ = ["declare_monitor"]


def declare_monitor(node: Node, mutable: tuple[str, ...] = ()
                    ) -> tuple[RunConfig, MonitorConfig, CLFDesign]:
    """Declare the run's, the monitor's and the design's parameters; return them validated.

    ``mutable`` names monitor settings that stay settable at run time.

    Raises
    ------
    ParameterError
        For an unknown model or design, a design that does not fit the model, or any
        parameter outside its range.
    """
    run, model, model_params = declare_run(node)
    config = MonitorConfig(**declare_dataclass(node, MonitorConfig, mutable=mutable))
    dvals = declare_dataclass(node, DESIGNS[config.design].params_type, prefix="design_params.")
    return run, config, make_design(config.design, model.name, model_params, dvals)
