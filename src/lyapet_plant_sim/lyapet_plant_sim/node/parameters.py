"""ROS 2 parameters from the params dataclasses: declare with ranges, validate on set.

The nodes call :func:`declare_dataclass` once per config dataclass (and :func:`declare_run`
for the ``/**`` settings every node shares); the dataclass metadata
(:mod:`lyapet_plant_sim.core.params`) becomes a ``ParameterDescriptor`` with its description,
allowed range and read-only flag. Start-up errors surface as
:class:`~lyapet_plant_sim.core.params.ParameterError` (the console scripts turn them into one
line and exit code 2); run-time changes go through :func:`validated_update`.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from lyapet_plant_sim.core.models import PlantModel, get_model
from lyapet_plant_sim.core.params import ParameterError, ParamInfo, param_infos
from lyapet_plant_sim.core.params_file import parse_value
from lyapet_plant_sim.core.run_config import RunConfig

__all__ = ["declare_dataclass", "declare_run", "validated_update", "refuse", "cli_overrides",
           "declared", "ARGV_ATTR"]

_BIG = sys.float_info.max


def _descriptor(info: ParamInfo, read_only: bool) -> ParameterDescriptor:
    d = ParameterDescriptor(description=info.description,
                            additional_constraints="allowed: " + info.allowed(),
                            read_only=read_only)
    is_float = isinstance(info.default, float)
    if is_float:
        d.dynamic_typing = True     # accept 2 for 2.0; the dataclass coerces and checks
        if math.isfinite(info.low) or math.isfinite(info.high):
            d.floating_point_range = [FloatingPointRange(
                from_value=max(info.low, -_BIG), to_value=min(info.high, _BIG), step=0.0)]
    elif isinstance(info.default, int) and not isinstance(info.default, bool):
        if math.isfinite(info.low) or math.isfinite(info.high):
            d.integer_range = [IntegerRange(from_value=int(max(info.low, -2**63)),
                                            to_value=int(min(info.high, 2**63 - 1)), step=1)]
    return d


def _override(node: Node, name: str) -> Any:
    # rclpy keeps the --ros-args / params-file values here (no public accessor in Jazzy)
    p = getattr(node, "_parameter_overrides", {}).get(name)
    return p.value if p is not None else None


def declare_dataclass(node: Node, cls: type, prefix: str = "", read_only: bool = True,
                      only: Iterable[str] | None = None, mutable: Iterable[str] = ()) -> dict:
    """Declare one ROS parameter per field of ``cls``; return ``{field: value}``.

    ``only`` restricts the fields declared; fields in ``mutable`` stay settable at run
    time when ``read_only`` is set (the node then validates them in its callback).

    List fields are declared as ``DOUBLE_ARRAY`` (rclpy cannot infer the type of an empty
    default) and then given the dataclass default when nothing overrides them: a
    parameter without a value makes rclpy's GetParameters answer nothing at all, and
    ``ros2 param dump`` print ``ros__parameters: {}``. Values are not range-checked here
    beyond the descriptor:
    build the dataclass from the returned mapping to validate them.

    Raises
    ------
    ParameterError
        When rclpy rejects an override (wrong type or outside the descriptor range).
    """
    out = {}
    infos = declared(node)
    overrides = _cli_values(node)
    only = None if only is None else set(only)
    mutable = set(mutable)
    for info in param_infos(cls):
        if only is not None and info.name not in only:
            continue
        name = prefix + info.name
        infos[name] = info
        if name in overrides:                    # a -p rcl may have dropped: check it
            _check_cli(info, name, overrides[name])
        desc = _descriptor(info, read_only and info.name not in mutable)
        try:
            if isinstance(info.default, (tuple, list)):
                value = _declare_list(node, name, info, desc)
            else:
                value = node.declare_parameter(name, info.default, desc).value
        except (InvalidParameterTypeException, InvalidParameterValueException):
            given = _override(node, name)
            info.check(list(given) if isinstance(given, (list, tuple)) or type(
                given).__name__ == "array" else given, name)     # says what is wrong
            raise ParameterError(name, given, info.allowed()) from None
        except ParameterException as e:   # pragma: no cover - other rclpy refusals
            raise ParameterError(name, _override(node, name), str(e)) from None
        out[info.name] = value
    return out


def _declare_list(node: Node, name: str, info: ParamInfo, desc: ParameterDescriptor
                  ) -> tuple:
    """A ``DOUBLE_ARRAY`` parameter that always has a value (the override, else the
    default); read-only afterwards if ``desc`` says so."""
    value = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                   _descriptor(info, read_only=False)).value
    if value is None:
        value = tuple(float(x) for x in info.default)
        node.set_parameters([Parameter(name, Parameter.Type.DOUBLE_ARRAY, list(value))])
    if desc.read_only:
        desc.type = Parameter.Type.DOUBLE_ARRAY.value
        node.set_descriptor(name, desc)
    return tuple(value)


def declare_run(node: Node) -> tuple[RunConfig, PlantModel, Any]:
    """Declare the ``/**`` settings every node shares and the model's ``model_params.*``.

    Returns the validated :class:`RunConfig`, the plant model and its parameters.
    """
    run = RunConfig(**declare_dataclass(node, RunConfig))
    model = get_model(run.model)
    return run, model, model.make_params(declare_dataclass(node, model.params_type,
                                                           prefix="model_params."))


def validated_update(current: Any, params: Iterable[Parameter], prefix: str = ""
                     ) -> tuple[Any, SetParametersResult]:
    """Apply ROS parameter changes to a frozen dataclass, or refuse them with the reason.

    Returns the new dataclass (``current`` when refused) and the result for rclpy.
    Parameters that do not belong to ``current`` (other prefixes) are passed through.
    """
    names = {f.name for f in dataclasses.fields(current)}
    changes = {}
    for p in params:
        if p.name.startswith(prefix) and p.name[len(prefix):] in names:
            changes[p.name[len(prefix):]] = tuple(p.value) if isinstance(
                p.value, (list, tuple)) or type(p.value).__name__ == "array" else p.value
    if not changes:
        return current, SetParametersResult(successful=True)
    try:
        new = dataclasses.replace(current, **changes)
    except ParameterError as e:
        return current, refuse(ParameterError(prefix + e.name, e.value, e.allowed))
    return new, SetParametersResult(successful=True)


def refuse(error: ParameterError) -> SetParametersResult:
    """A refused ``set_parameters`` result carrying the error message."""
    return SetParametersResult(successful=False, reason=str(error))


def declared(node: Node) -> dict[str, ParamInfo]:
    """The parameters :func:`declare_dataclass` declared on ``node``, by full name."""
    return node.__dict__.setdefault("_lyapet_params", {})


def cli_overrides(argv: Iterable[str]) -> list[tuple[str | None, str, str]]:
    """``(node or None, name, value text)`` of every ``-p [node:]name:=value`` in the
    ``--ros-args`` sections of ``argv``."""
    out, inside, it = [], False, iter(list(argv))
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a in ("-p", "--param"):
            name, sep, value = next(it, "").partition(":=")
            if sep:
                target, _, pname = name.rpartition(":")
                out.append((target or None, pname, value))
    return out


ARGV_ATTR = "lyapet_argv"     # the arguments a Context was initialised with (set by lyapet)


def _cli_values(node: Node) -> dict[str, str]:
    """The ``-p`` value texts for ``node`` in the arguments its context was initialised
    with (the runner and the console scripts record them on the context)."""
    argv = getattr(node.context, ARGV_ATTR, None) or []
    return {name: text for target, name, text in cli_overrides(argv)
            if target in (None, node.get_name(), node.get_fully_qualified_name())}


def _check_cli(info: ParamInfo, name: str, text: str) -> None:
    try:
        value = parse_value(text)
    except ValueError as e:
        raise ParameterError(name, text, str(e)) from None
    info.check(value, name)
