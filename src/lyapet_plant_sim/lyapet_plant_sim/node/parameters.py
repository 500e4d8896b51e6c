"""ROS 2 parameters from the params dataclasses: declare with ranges, validate on set.

The nodes call :func:`declare_dataclass` once per config dataclass (and :func:`declare_run`
for the ``/**`` settings every node shares); the dataclass metadata
(:mod:`lyapet_plant_sim.core.params`) becomes a ``ParameterDescriptor`` with its description,
allowed range and read-only flag. Start-up errors surface as
:class:`~lyapet_plant_sim.core.params.ParameterError` (the console scripts turn them into one
line and exit code 2); run-time changes go through :func:`validated_update`.

rclpy has no public accessor for the arguments a Context was initialised with nor for a
node's parameter overrides, so lyapet keeps its own books, weakly keyed by the rclpy
objects (nothing is attached to them, no private attribute read): :func:`init` records a
Context's arguments, :func:`record_node_arguments` a node's ``cli_args`` and
``parameter_overrides``, and :func:`given_parameters` reads the overrides back from them
(params files, ``-p``, ``parameter_overrides``) as rcl applies them to the node.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import weakref
from collections.abc import Iterable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.context import Context
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from lyapet_plant_sim.core.models import PlantModel, get_model
from lyapet_plant_sim.core.params import ParameterError, ParamInfo, param_infos
from lyapet_plant_sim.core.params_file import ConfigError, flatten, parse_value, read_params_file
from lyapet_plant_sim.core.run_checks import check_run
from lyapet_plant_sim.core.run_config import RunConfig, shared_parameter
from lyapet_plant_sim.wire.auth import run_id

__all__ = ["declare_dataclass", "declare_run", "validated_update", "refuse", "cli_overrides",
           "declared", "init", "record_node_arguments", "given_parameters", "params_files",
           "run_identity"]

_CONTEXT_ARGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_NODE_ARGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_DECLARED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def init(args: Sequence[str] | None = None, context: Context | None = None, **kw) -> None:
    """``rclpy.init`` that also records the arguments for the ``-p`` checks and
    :func:`given_parameters` (the default context when ``context`` is None)."""
    rclpy.init(args=args, context=context, **kw)
    _CONTEXT_ARGS[context or rclpy.get_default_context()] = list(args or [])


def record_node_arguments(node: Node, cli_args: Sequence[str] | None = None,
                          parameter_overrides: Sequence[Parameter] | None = None) -> None:
    """Record what a node was constructed with (its ``cli_args`` and
    ``parameter_overrides``); every lyapet node calls it first thing."""
    _NODE_ARGS[node] = (list(cli_args or []), list(parameter_overrides or []))


def applies(section: str, name: str, fqn: str) -> bool:
    """Whether a params-file section (``/**``, a node name, a fully qualified name, with
    ``*`` for one name and ``**`` for any number) applies to the node ``name`` of fully
    qualified name ``fqn``, as in rcl."""
    want = [t for t in fqn.split("/") if t]
    key = [t for t in section.split("/") if t]
    if len(key) == 1 and key[0] not in ("*", "**") and not section.startswith("/"):
        return key[0] == name                  # a bare node name, any namespace

    def match(k: list, w: list) -> bool:
        if not k:
            return not w
        if k[0] == "**":
            return any(match(k[1:], w[i:]) for i in range(len(w) + 1))
        return bool(w) and k[0] in ("*", w[0]) and match(k[1:], w[1:])
    return match(key, want)


def given_parameters(node: Node) -> dict[str, Any]:
    """The parameter values given to ``node`` from outside: params files and ``-p`` in
    its context's and its own arguments, and ``parameter_overrides`` (later ones win)."""
    cli_args, overrides = _NODE_ARGS.get(node, ([], []))
    out: dict[str, Any] = {}
    for argv in (_CONTEXT_ARGS.get(node.context, []), cli_args):
        out.update(argv_parameters(argv, node.get_name(), node.get_fully_qualified_name()))
    out.update({p.name: p.value for p in overrides})
    return out


def run_identity(node: Node) -> str:
    """The run id of ``node`` (:func:`~lyapet_plant_sim.wire.auth.run_id`): a digest of
    the shared settings it was given (params files and ``-p``, its own settings left
    out), the same at every node of one run."""
    return run_id({k: v for k, v in given_parameters(node).items() if shared_parameter(k)})


def argv_parameters(argv: Sequence[str], name: str, fqn: str) -> dict[str, Any]:
    """The parameter values ``argv`` gives the node ``name`` (fully qualified ``fqn``):
    the params files' sections that apply to it, then its ``-p`` (later ones win; a file
    rcl refuses is left to rcl)."""
    out: dict[str, Any] = {}
    for f in params_files(argv):
        try:
            data = read_params_file(f)
        except ConfigError:
            continue                           # rcl refused it already
        for section, body in data.items():
            if applies(str(section), name, fqn) and isinstance(body, dict):
                out.update(flatten(body.get("ros__parameters") or {}))
    for target, pname, text in cli_overrides(argv):
        if target in (None, name, fqn):
            try:
                out[pname] = parse_value(text)
            except ValueError:
                out[pname] = text
    return out


def params_files(argv: Sequence[str]) -> list[str]:
    argv = list(argv)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]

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
    return given_parameters(node).get(name)


def declare_dataclass(node: Node, cls: type, prefix: str = "", read_only: bool = True,
                      only: Iterable[str] | None = None, mutable: Iterable[str] = ()) -> dict:
    """Declare one ROS parameter per field of ``cls``; return ``{field: value}``.

    ``only`` restricts the fields declared; fields in ``mutable`` stay settable at run
    time when ``read_only`` is set (the node then validates them in its callback).

    List fields are declared as ``DOUBLE_ARRAY`` or ``STRING_ARRAY`` (rclpy cannot infer
    the type of an empty default) and then given the dataclass default when nothing
    overrides them: a parameter without a value makes rclpy's GetParameters answer nothing
    at all, and ``ros2 param dump`` print ``ros__parameters: {}``. Values are not
    range-checked here beyond the descriptor: build the dataclass from the returned
    mapping to validate them.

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
    """A ``DOUBLE_ARRAY`` (``STRING_ARRAY`` for names) parameter that always has a value
    (the override, else the default); read-only afterwards if ``desc`` says so."""
    kind = (Parameter.Type.STRING_ARRAY if info.item == "string"
            else Parameter.Type.DOUBLE_ARRAY)
    value = node.declare_parameter(name, kind, _descriptor(info, read_only=False)).value
    if value is None:
        value = tuple(info.default) if info.item == "string" else tuple(
            float(x) for x in info.default)
        node.set_parameters([Parameter(name, kind, list(value))])
    if desc.read_only:
        desc.type = kind.value
        node.set_descriptor(name, desc)
    return tuple(value)


def declare_run(node: Node) -> tuple[RunConfig, PlantModel, Any]:
    """Declare the ``/**`` settings every node shares and the model's ``model_params.*``.

    Returns the validated :class:`RunConfig`, the plant model and its parameters.

    Raises
    ------
    ParameterError
        A setting outside its range, or a run no node can take part in
        (:func:`~lyapet_plant_sim.core.run_checks.check_run`: ``x0``, ``sample_period``).
    """
    run = RunConfig(**declare_dataclass(node, RunConfig))
    model = get_model(run.model)
    params = model.make_params(declare_dataclass(node, model.params_type,
                                                 prefix="model_params."))
    model = model.for_params(params)
    check_run(run, model)                  # the same checks for every node
    return run, model, params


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
    return _DECLARED.setdefault(node, {})


def ros_assignments(argv: Iterable[str], flags: tuple[str, ...]) -> list[tuple[str, str]]:
    """``(left, right)`` of every ``FLAG left:=right`` (``flags``: ``("-p", "--param")``,
    ``("-r", "--remap")``) in the ``--ros-args`` sections of ``argv``."""
    out, inside, it = [], False, iter(list(argv))
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a in flags:
            left, sep, right = next(it, "").partition(":=")
            if sep:
                out.append((left, right))
    return out


def cli_overrides(argv: Iterable[str]) -> list[tuple[str | None, str, str]]:
    """``(node or None, name, value text)`` of every ``-p [node:]name:=value`` in the
    ``--ros-args`` sections of ``argv``."""
    out = []
    for name, value in ros_assignments(argv, ("-p", "--param")):
        target, _, pname = name.rpartition(":")
        out.append((target or None, pname, value))
    return out


def _cli_values(node: Node) -> dict[str, str]:
    """The ``-p`` value texts for ``node`` in the arguments its context was initialised
    with (recorded by :func:`init`)."""
    argv = _CONTEXT_ARGS.get(node.context, [])
    return {name: text for target, name, text in cli_overrides(argv)
            if target in (None, node.get_name(), node.get_fully_qualified_name())}


def _check_cli(info: ParamInfo, name: str, text: str) -> None:
    try:
        value = parse_value(text)
    except ValueError as e:
        raise ParameterError(name, text, str(e)) from None
    info.check(value, name)
