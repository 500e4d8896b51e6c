"""The parameters the trigger monitor and the traffic meter share: the run, the monitor's
settings and the CLF design they evaluate."""
from __future__ import annotations

from dataclasses import fields as dataclass_fields

from rclpy.node import Node

from lyapet_plant_sim.core.models import MODELS
from lyapet_plant_sim.core.params_file import closest
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.node.parameters import declare_dataclass, declare_run, given_parameters
from lyapet_ros.core.assumptions import AssumptionError, require_assumptions
from lyapet_ros.core.design_registry import DESIGNS, make_design
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.node_config import MonitorConfig, known_parameters

__all__ = ["declare_monitor", "warn_unknown", "monitor_usage_groups"]

_MONITOR_FIELDS = tuple(f.name for f in dataclass_fields(MonitorConfig))


def declare_monitor(node: Node, mutable: tuple[str, ...] = (), check: bool = False
                    ) -> tuple[RunConfig, MonitorConfig, CLFDesign]:
    """Declare the run's, the monitor's and the design's parameters; return them validated.

    ``mutable`` names monitor settings that stay settable at run time -- on a signed run
    (``auth_key_file`` set) only with ``allow_runtime_changes``, since ROS's parameter
    services are not authenticated; with ``check`` the design is checked on B(x0)
    (:func:`~lyapet_ros.core.assumptions.require_assumptions`) unless
    ``check_assumptions`` is false (then a failure is a WARN).

    Raises
    ------
    ParameterError
        For an unknown model or design, a design that does not fit the model, any
        parameter outside its range, or (:class:`AssumptionError`) a design that fails
        the check.
    """
    run, model, model_params = declare_run(node)
    allow = declare_dataclass(node, MonitorConfig, only=("allow_runtime_changes",))
    if run.auth_key_file and not allow["allow_runtime_changes"]:
        mutable = ()
    config = MonitorConfig(**allow, **declare_dataclass(
        node, MonitorConfig, mutable=mutable,
        only=[n for n in _MONITOR_FIELDS if n != "allow_runtime_changes"]))
    dvals = declare_dataclass(node, DESIGNS[config.design].params_type, prefix="design_params.")
    warn_unknown(node)
    design = make_design(config.design, model.name, model_params, dvals)
    if check and run.x0:
        try:
            c = require_assumptions(design, run.x0, hint="-p check_assumptions:=false runs "
                                    "anyway" if config.check_assumptions else "")
            if c.skipped:
                node.get_logger().warning(f"the check of the assumptions is skipped: "
                                          f"{c.skipped}")
        except AssumptionError as e:
            if config.check_assumptions:
                raise
            node.get_logger().warning(f"check_assumptions is false: {e}")
    return run, config, design


def warn_unknown(node: Node) -> list[str]:
    """One WARN per parameter given to ``node`` (params file or ``-p``) that no lyapet node
    declares, naming the closest known one; returns the names."""
    known = known_parameters()
    unknown = sorted(k for k in given_parameters(node)
                     if k not in known and not k.startswith("qos_overrides."))
    for k in unknown:
        node.get_logger().warning(f"unknown parameter '{k}'{closest(k, known)}: no lyapet "
                                  f"node declares it, it is ignored")
    return unknown


def monitor_usage_groups() -> list:
    """The parameters the monitor and the meter declare, for ``--help``
    (:func:`~lyapet_plant_sim.core.params.node_usage`)."""
    groups = [(RunConfig, "", "the run (every node, the /** section)", None)]
    groups += [(m.params_type, "model_params.", f"model '{m.name}'", None)
               for m in MODELS.values()]
    groups += [(MonitorConfig, "", "the monitor's strategy and checks", None)]
    groups += [(d.params_type, "design_params.", f"design '{d.name}'", None)
               for d in DESIGNS.values()]
    return groups
