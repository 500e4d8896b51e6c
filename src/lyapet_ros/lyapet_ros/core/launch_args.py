"""The launch file's arguments: every parameter a node of the run declares, so that
``ros2 launch lyapet_ros lyapet.launch.py t_end:=5 sigma:=0.5`` overrides the params file
as ``lyapet run`` options and ``-p`` do, and ``--show-args`` lists them with their
descriptions. The module is ROS-free (the launch file builds its arguments from it).
"""
from __future__ import annotations

from dataclasses import dataclass

from lyapet_plant_sim.core.models import MODELS
from lyapet_plant_sim.core.params import format_default, param_infos
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig, shared_parameter
from lyapet_ros.core.design_registry import DESIGNS
from lyapet_ros.core.node_config import MeterConfig, MonitorConfig

__all__ = ["Override", "overrides", "RUN_NODES"]

#: the nodes of a run, as the launch file starts them
RUN_NODES = ("traffic_meter", "trigger_monitor", "plant_sim")
_MONITORS = ("traffic_meter", "trigger_monitor")


@dataclass(frozen=True)
class Override:
    """A parameter the launch file takes as an argument: its name, the nodes that declare
    it, and what ``--show-args`` says of it."""

    name: str
    nodes: tuple[str, ...]
    description: str

    @property
    def given_to(self) -> tuple[str, ...]:
        """The nodes the launch file gives it to: a setting of the run's shared
        configuration goes to every node (each tag carries a digest of what its node was
        given: a setting only some nodes got would make the others another run), a node's
        own setting to the node that declares it."""
        return RUN_NODES if shared_parameter(self.name) else self.nodes


def _groups() -> list[tuple[type, str, tuple[str, ...], str]]:
    """(parameters, prefix, the nodes that declare them, for what) of a run's nodes."""
    out = [(RunConfig, "", RUN_NODES, "")]
    out += [(m.params_type, "model_params.", RUN_NODES, f"model '{m.name}'")
            for m in MODELS.values()]
    out += [(PlantConfig, "", ("plant_sim",), ""), (MonitorConfig, "", _MONITORS, "")]
    out += [(d.params_type, "design_params.", _MONITORS, f"design '{d.name}'")
            for d in DESIGNS.values()]
    return out + [(MeterConfig, "", ("traffic_meter",), "")]


def overrides(skip: tuple[str, ...] = ()) -> list[Override]:
    """Every parameter of the run's nodes, once (a name two designs share, such as
    ``design_params.rate``, says so), but those in ``skip``; in the order of the README's
    parameter table."""
    found: dict[str, tuple[tuple[str, ...], list[str], str]] = {}
    for cls, prefix, nodes, what in _groups():
        for info in param_infos(cls):
            name = prefix + info.name
            if name in skip:
                continue
            text = (f"{info.description}; allowed: {info.allowed()}; empty: the params "
                    f"file's value, else {format_default(info.default)}")
            _, whats, _ = found.setdefault(name, (nodes, [], text))
            if what:
                whats.append(what)
    out = []
    for name, (nodes, whats, text) in found.items():
        scope = f"{', '.join(nodes)}" + (f", {' or '.join(whats)}" if whats else "")
        out.append(Override(name, nodes, f"[{scope}] {text}"))
    return out
