"""Reading ROS 2 params files (the scenario files under ``config/``) as rcl reads them.

One reader for the command line and the nodes' error messages. Values get the types rcl's
parser gives them (``rcl_yaml_param_parser``), not PyYAML's, so that a file means the same
to ``lyapet simulate`` as to the nodes:

* an unquoted scalar is a bool if it is one of rcl's words (``true``, ``yes``, ``on``,
  ...), an integer if ``strtol`` reads all of it (``10``, ``0x1f``, ``017``), a double if
  ``strtod`` reads all of it without over- or underflow (``1e-2``, ``.5``, ``inf``), and a
  string otherwise; a quoted scalar is always a string;
* the elements of a sequence must all be of one type (rcl: "Sequence should be of same
  type"), so ``[40, 20.0, 0.0]`` is refused, naming the line.

An unreadable or malformed file is one line naming the file and, for YAML errors, the line
(:class:`ConfigError`). Before anything is built from it, a file is checked against what
no params file needs (:func:`check_params_text`): more than 1 MiB, nesting deeper than 32
levels, or an alias (``*name``: rcl refuses every one, "Will not support aliasing", so a
billion-laughs file is refused at its first alias, at once). The module is ROS-free.
"""
from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "read_params_file", "check_params_file", "check_params_text",
           "node_parameters", "flatten", "prefixed", "rcl_scalar", "parse_value", "closest",
           "MAX_FILE_BYTES", "MAX_DEPTH"]

#: the largest params file read (lyapet's are about 1 KB)
MAX_FILE_BYTES = 1 << 20
#: the deepest nesting of mappings and sequences read (a params file needs about 6)
MAX_DEPTH = 32

_TRUE = {"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"}
_FALSE = {"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"}
_INT = re.compile(r"\s*[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
_YAML_SPECIAL = {".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan}
_YAML_SPECIAL.update({f"{s}{w}": (-math.inf if s == "-" else math.inf)
                      for s in ("", "+", "-") for w in (".inf", ".Inf", ".INF")})
_FLOAT = re.compile(r"\s*[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)",
                    re.IGNORECASE)
_INT64 = 2 ** 63


class ConfigError(ValueError):
    """A params file that cannot be used: the message names the file (and line)."""


def rcl_scalar(text: str, quoted: bool = False) -> Any:
    """The value rcl's parser gives the scalar ``text`` (bool, int, float or str)."""
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _INT.fullmatch(text):
        digits = text.strip().lstrip("+-")
        sign = -1 if text.strip().startswith("-") else 1
        base = 16 if digits[:2].lower() == "0x" else 8 if digits.startswith("0") else 10
        value = sign * int(digits, base) if digits not in ("0",) else 0
        if -_INT64 <= value < _INT64:                # strtol: ERANGE beyond int64
            return value
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    if _FLOAT.fullmatch(text):
        value = float(text)
        literal_inf = "inf" in text.lower()
        if math.isinf(value) and not literal_inf:
            return text                              # strtod: ERANGE (overflow)
        mantissa = re.split(r"[eE]", text)[0]
        if (abs(value) < 2.2250738585072014e-308 and not literal_inf
                and re.search(r"[1-9]", mantissa)):
            return text                              # strtod: ERANGE (underflow)
        return value
    return text


def check_params_text(text: str, where: str) -> None:
    """Refuse YAML that no params file needs, before it is composed into anything: more
    than :data:`MAX_FILE_BYTES`, nesting deeper than :data:`MAX_DEPTH`, or an alias.

    The check walks the parser's events (a flat stream: no recursion, no node is built),
    so it costs one pass whatever the file holds.

    Raises
    ------
    ConfigError
        ``WHERE:LINE: ...`` naming what is refused.
    yaml.YAMLError
        The text is not YAML (the caller names the line).
    """
    if len(text) > MAX_FILE_BYTES:
        raise ConfigError(f"{where}: a params file of at most {MAX_FILE_BYTES} bytes (this one "
                          f"has {len(text)})")
    depth = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(ev, yaml.AliasEvent):
            raise ConfigError(f"{where}:{ev.start_mark.line + 1}: aliases (*{ev.anchor}) are "
                              "not allowed in params files (rcl: 'Will not support aliasing')")
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                raise ConfigError(f"{where}:{ev.start_mark.line + 1}: nesting deeper than "
                                  f"{MAX_DEPTH} levels (a params file needs a handful)")
        elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


def parse_value(text: str) -> Any:
    """A ``-p name:=value`` value as rcl reads it (a YAML scalar or a flow sequence).

    Raises
    ------
    ValueError
        Not YAML, or YAML no params value needs (:func:`check_params_text`).
    """
    try:
        check_params_text(text, "the value")
    except ConfigError as e:
        raise ValueError(str(e)) from None
    node = yaml.compose(text, Loader=yaml.SafeLoader)
    return _convert(node, "the value") if node is not None else text


def _convert(node: yaml.Node, where: str) -> Any:
    if isinstance(node, yaml.ScalarNode):
        return rcl_scalar(node.value, quoted=node.style in ("'", '"'))
    if isinstance(node, yaml.SequenceNode):
        items = [_convert(n, where) for n in node.value]
        kinds = {_kind(v) for v in items}
        if len(kinds) > 1:
            line = node.start_mark.line + 1
            raise ValueError(f"{where}:{line}: a sequence must have elements of one type "
                             f"(rcl refuses {_show(node)}); write 40.0, not 40, for a double")
        return items
    if isinstance(node, yaml.MappingNode):
        return {_convert(k, where): _convert(v, where) for k, v in node.value}
    raise ValueError(f"{where}: unsupported YAML node")


def _kind(v: Any) -> str:
    return type(v).__name__


def _show(node: yaml.SequenceNode) -> str:
    return "[" + ", ".join(getattr(n, "value", "?") for n in node.value) + "]"


def read_params_file(path: str | Path) -> dict:
    """The mapping of a params file, with the value types rcl gives.

    Raises
    ------
    ConfigError
        The file cannot be read or decoded, is not YAML (``FILE:LINE: malformed params
        YAML: ...``), has a sequence of mixed types, or is not a mapping of node names.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        check_params_text(text, str(path))
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = _convert(node, str(path)) if node is not None else None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(e, "problem", None) or str(e)
        raise ConfigError(f"{where}: malformed params YAML: {problem}") from None
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a params file maps node names to 'ros__parameters'")
    return data


def _read_text(path: Path) -> str:
    """The text of a params file, its size checked before it is read."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(f"{path}: a params file of at most {MAX_FILE_BYTES} bytes "
                              f"(this one has {size})")
        with open(path, "rb") as f:             # a FIFO or a device: never past the limit
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read params file: {e.strerror}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{path}: a params file of at most {MAX_FILE_BYTES} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a params file: byte {e.start} is not UTF-8 "
                          f"text") from None


def check_params_file(path: str | Path) -> None:
    """What :func:`read_params_file` refuses before it builds anything (size, nesting,
    aliases), for a file rcl is about to read.

    Raises
    ------
    ConfigError
        One line naming the file (and line).
    """
    text = _read_text(Path(path))
    try:
        check_params_text(text, str(path))
    except yaml.YAMLError:
        pass                          # malformed: rcl's parse says where (params_file_error)


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict:
    """Nested parameter mappings as rcl sees them: ``{"model_params": {"v0": 20.0}}`` is
    the parameter ``model_params.v0``."""
    out: dict = {}
    for k, v in params.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def prefixed(flat: Mapping[str, Any], prefix: str) -> dict:
    """The parameters under ``prefix`` (``"model_params."``), without it."""
    return {k[len(prefix):]: v for k, v in flat.items() if k.startswith(prefix)}


def closest(name: str, known) -> str:
    """`` (did you mean 'x'?)`` for the known name closest to ``name``, or ``""``."""
    best = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
    return f" (did you mean '{best[0]}'?)" if best else ""


def node_parameters(data: Mapping[str, Any], node: str, path: str | Path) -> dict:
    """The parameters ``node`` gets from a params file: ``/**`` first, then its own section."""
    out: dict = {}
    for key in ("/**", node, "/" + node):
        section = data.get(key)
        if section is None:
            continue
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ConfigError(f"{path}: section '{key}' has no 'ros__parameters' mapping")
        out.update(params)
    return out
