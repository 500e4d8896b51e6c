"""What a node is built with before it can read its parameters: the constructor options of
the run's wire set-up (:mod:`lyapet_plant_sim.core.wire_mode`).

A node's parameter services and ``/rosout`` publisher exist from the moment the node does,
so the ``few_endpoints`` lever of ``wire: lean`` is decided from the arguments the process
was started with, read as rcl will read them: the ``wire`` value of the params files'
sections that apply to the node (``/**``, its name, its fully qualified name) and of ``-p``
(the last one wins), with the node's name and namespace as ``-r __node:=`` and
``-r __ns:=`` set them.
"""
from __future__ import annotations

from collections.abc import Sequence

from rclpy.parameter import Parameter

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.wire_mode import is_lean, levers
from lyapet_plant_sim.node.parameters import argv_parameters, ros_assignments

__all__ = ["node_options", "wire_given", "TYPE_DESCRIPTION_PARAM"]

TYPE_DESCRIPTION_PARAM = "start_type_description_service"


def node_options(wire: str) -> dict:
    """:class:`rclpy.node.Node` keyword arguments of the set-up ``wire``: with
    ``few_endpoints``, no parameter services, no ``/rosout`` and no type-description
    service (its parameter is an override); else none."""
    if not is_lean(wire, "few_endpoints"):
        return {}
    return {"start_parameter_services": False, "enable_rosout": False,
            "parameter_overrides": [Parameter(TYPE_DESCRIPTION_PARAM, value=False)]}


def wire_given(argv: Sequence[str], name: str, namespace: str = "/") -> str:
    """The ``wire`` set-up the node ``name`` will be given by ``argv`` (``standard`` when
    none is; an unreadable file or value is left to rcl and the node, which refuse it)."""
    remaps = dict(ros_assignments(argv, ("-r", "--remap")))
    name = remaps.get("__node", remaps.get("__name", name))
    fqn = remaps.get("__ns", namespace).rstrip("/") + "/" + name
    wire = argv_parameters(argv, name, fqn).get("wire", "standard")
    try:
        levers(wire)
    except ParameterError:
        return "standard"                     # refused by name when the node declares it
    return wire
