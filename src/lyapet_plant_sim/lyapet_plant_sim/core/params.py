"""Validated parameter dataclasses shared by the models, the designs and the nodes.

Every configurable number in lyapet lives in a frozen dataclass whose fields carry
their default, description and allowed range in ``field(metadata=...)`` (:func:`param`).
The same metadata is the one source of

* validation (``__post_init__`` through :func:`validate`), which raises
  :class:`ParameterError` naming the parameter, its value and what is allowed;
* the ROS 2 ``ParameterDescriptor`` of every node parameter
  (:mod:`lyapet_plant_sim.node.parameters`);
* the defaults, choices and help texts of the ``lyapet`` command line;
* the parameter tables of the README (``lyapet_ros.report.params_doc``, checked by a test).

The module is ROS-free.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "real_array",
    "ParameterError",
    "ParamInfo",
    "param",
    "documented",
    "validate",
    "param_infos",
    "param_info",
    "param_from",
    "from_mapping",
    "format_default",
    "node_usage",
]


class ParameterError(ValueError):
    """An invalid parameter: the message names it, its value and the allowed range.

    Parameters
    ----------
    name : str
        Parameter name as the user wrote it (e.g. ``"sigma"`` or ``"model_params.tau"``).
    value : object
        The rejected value.
    allowed : str
        Human-readable description of what is allowed, e.g. ``"0 < sigma < 1"``.
    """

    def __init__(self, name: str, value: Any, allowed: str):
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid parameter '{name}' = {_shown(value)}: allowed {allowed}")

    def __reduce__(self):                 # picklable: raised in worker processes too
        return type(self), (self.name, self.value, self.allowed)


def real_array(name: str, value: Any, allowed: str = "an array of real numbers"
               ) -> np.ndarray:
    """``value`` as a float array, or refused in one line naming ``name``: None, a string,
    ragged rows, complex or other non-numeric entries (numpy would raise its own error,
    or read None as NaN).

    Raises
    ------
    ParameterError
    """
    if value is None or isinstance(value, (str, bytes)):
        raise ParameterError(name, value, allowed)
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        raise ParameterError(name, value, allowed + " (rows of one length)") from None
    if arr.dtype.kind not in "biuf":
        raise ParameterError(name, value, allowed + (
            " (not complex)" if arr.dtype.kind == "c" else ""))
    return arr.astype(float)


def _shown(value: Any, limit: int = 300) -> str:
    """``repr(value)``, a long list cut to its first values and its length (an error
    naming a 200 x 200 matrix stays a line one can read)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(map(repr, value[:6])) + f", ... ({len(value)} values)]"
    return text[:limit] + "..."


@dataclass(frozen=True)
class ParamInfo:
    """Range and documentation of one dataclass field.

    ``low``/``high`` bound the value; ``low_open``/``high_open`` say whether the bound
    itself is excluded. ``choices`` restricts a string parameter. ``length`` fixes the
    length of a list parameter (``None``: any length); ``finite=False`` admits +-inf.
    ``item`` is the element type of a list parameter: ``"double"`` (a ROS
    ``DOUBLE_ARRAY``) or ``"string"`` (a ``STRING_ARRAY`` of distinct non-empty names).
    """

    name: str
    default: Any
    description: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None
    finite: bool = True
    item: str = "double"
    allowed_text: str = ""              # what is allowed, where a rule the type cannot say
    #                                     checks it (the dataclass's __post_init__)

    def allowed(self) -> str:
        """Describe the allowed values as one short phrase."""
        if self.allowed_text:
            return self.allowed_text
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if isinstance(self.default, bool):
            return "true or false"
        if isinstance(self.default, str):
            return "any string"
        is_list = isinstance(self.default, (tuple, list))
        var = "value" if is_list else self.name
        lo = "" if self.low == -math.inf else f"{self.low:g} {'<' if self.low_open else '<='} "
        hi = "" if self.high == math.inf else f" {'<' if self.high_open else '<='} {self.high:g}"
        core = f"{lo}{var}{hi}" if (lo or hi) else ""
        if is_list:
            n = f"{self.length} " if self.length is not None else ""
            if self.item == "string":
                return f"a list of {n}distinct non-empty names"
            return f"a list of {n}finite numbers" + (f", each {core}" if core else "")
        if isinstance(self.default, int):
            return "an integer" + (f", {core}" if core else "")
        return core or f"any finite {self.name}"

    def check(self, value: Any, name: str | None = None) -> Any:
        """Return ``value`` coerced to the field's type, or raise :class:`ParameterError`."""
        name = name or self.name
        if self.choices:
            if value not in self.choices:
                raise ParameterError(name, value, self.allowed())
            return value
        if isinstance(self.default, str):
            if not isinstance(value, str):
                raise ParameterError(name, value, "a string")
            return value
        if isinstance(self.default, bool):
            if not isinstance(value, bool):
                raise ParameterError(name, value, "true or false")
            return value
        if isinstance(self.default, int) and not isinstance(self.default, bool):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(name, value, self.allowed())
            self._check_range(float(value), name, value)
            return int(value)
        if isinstance(self.default, (tuple, list)):
            if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
                raise ParameterError(name, value, self.allowed())
            value = list(value)
            if self.item == "string":
                return self._check_names(value, name)
            if any(isinstance(v, (bool, int)) and not isinstance(v, float) for v in value):
                # rcl reads [40, 20, 0] as an integer array: refused for a double array
                raise ParameterError(name, value, self.allowed() + " (doubles: write 40.0, "
                                     "not 40)")
            try:
                seq = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ParameterError(name, value, self.allowed()) from None
            if self.length is not None and len(seq) != self.length:
                raise ParameterError(name, value, self.allowed())
            for v in seq:
                self._check_range(v, name, value)
            return seq
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, value, "a number, " + self.allowed())
        self._check_range(float(value), name, value)
        return float(value)

    def _check_names(self, value: list, name: str) -> tuple:
        ok = all(isinstance(v, str) and v.strip() == v and v for v in value)
        if (not ok or len(set(value)) != len(value)
                or (self.length is not None and len(value) != self.length)):
            raise ParameterError(name, value, self.allowed())
        return tuple(value)

    def _check_range(self, v: float, name: str, shown: Any) -> None:
        ok = (not math.isnan(v)) and (math.isfinite(v) or not self.finite)
        ok = ok and (v > self.low if self.low_open else v >= self.low)
        ok = ok and (v < self.high if self.high_open else v <= self.high)
        if not ok:
            raise ParameterError(name, shown, self.allowed())


def param(default: Any, description: str, **limits: Any) -> Any:
    """Declare a dataclass field with its range (see :class:`ParamInfo` for the keywords)."""
    return field(default=default, metadata={"lyapet": dict(description=description, **limits)})


def documented(description: str, default: Any = dataclasses.MISSING,
               factory: Any = dataclasses.MISSING) -> Any:
    """A field of a record dataclass (a report, a node's stats -- not a parameter) with
    its meaning, for the generated schema (metadata ``doc``)."""
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata={"doc": description})
    return field(default=default, metadata={"doc": description})


def param_infos(cls_or_obj: Any) -> Iterator[ParamInfo]:
    """Yield the :class:`ParamInfo` of every declared field of a params dataclass."""
    for f in dataclasses.fields(cls_or_obj):
        meta = f.metadata.get("lyapet")
        if meta is not None:
            yield ParamInfo(name=f.name, default=f.default, **meta)


def param_info(cls_or_obj: Any, name: str) -> ParamInfo:
    """The :class:`ParamInfo` of field ``name`` of a params dataclass."""
    for info in param_infos(cls_or_obj):
        if info.name == name:
            return info
    raise KeyError(f"{cls_or_obj!r} has no parameter {name!r}")


def param_from(cls: type, name: str, **changes: Any) -> Any:
    """A field declared like ``cls.name`` (same default, description and range), with
    ``changes`` applied: one definition for a setting that two dataclasses share."""
    info = param_info(cls, name)
    meta = {k: getattr(info, k) for k in ("low", "high", "low_open", "high_open", "choices",
                                          "length", "finite", "item")}
    meta["description"] = info.description
    meta.update(changes)
    default = meta.pop("default", info.default)
    return param(default, meta.pop("description"), **meta)


def validate(obj: Any, prefix: str = "") -> None:
    """Check and coerce every field of a frozen params dataclass in place.

    Call from ``__post_init__``. ``prefix`` is prepended to names in error messages
    (``"model_params."`` for the ROS parameter namespace).
    """
    for info in param_infos(obj):
        value = info.check(getattr(obj, info.name), prefix + info.name)
        object.__setattr__(obj, info.name, value)


def from_mapping(cls: type, values: Mapping[str, Any], where: str = "") -> Any:
    """Build a params dataclass from a mapping, refusing unknown keys.

    Parameters
    ----------
    cls : type
        A dataclass made of :func:`param` fields.
    values : Mapping[str, Any]
        Values by field name; missing fields take their defaults.
    where : str
        Prefix for error messages (e.g. ``"model_params."``).
    """
    known = {f.name for f in dataclasses.fields(cls)}
    if not isinstance(values, Mapping):
        raise ParameterError(where.rstrip(".") or cls.__name__, values,
                             "a mapping of " + (", ".join(sorted(known)) or "nothing"))
    for key in values:
        if key not in known:
            raise ParameterError(where + key, values[key],
                                 "one of the known parameters " + ", ".join(sorted(known)))
    try:
        return cls(**dict(values))
    except ParameterError as e:
        raise ParameterError(where + e.name, e.value, e.allowed) from None


def format_default(v: Any) -> str:
    """A default as a params file writes it (``[40, 20, 0]``, ``true``, ``'acc'``, ``0.9``)."""
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(x if isinstance(x, str) else f"{x:g}" for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"'{v}'" if isinstance(v, str) else f"{v:g}" if isinstance(v, float) else str(v)


def node_usage(prog: str, summary: str,
               groups: list[tuple[type, str, str, tuple | None]]) -> str:
    """What a node prints for ``--help``: how it is started and every parameter it declares,
    from the dataclass metadata. ``groups``: (dataclass, name prefix, heading, the field
    names declared or None for all)."""
    out = [f"usage: {prog} [--help] [--ros-args [--params-file FILE] [-p NAME:=VALUE] "
           f"[-r FROM:=TO] ...]", "", summary, "",
           "Parameters (--ros-args -p NAME:=VALUE, or a params file):"]
    for cls, prefix, heading, only in groups:
        infos = [i for i in param_infos(cls) if only is None or i.name in only]
        if not infos:
            continue
        out += ["", f"  {heading}:"]
        for i in infos:
            out.append(f"    {prefix}{i.name} (default {format_default(i.default)}; allowed "
                       f"{i.allowed()})")
            out.append(f"        {i.description}")
    out += ["", "Exits 0 when the run is over or on Ctrl-C / SIGTERM, 2 with one line for an "
            "invalid parameter or params file."]
    return "\n".join(out)
