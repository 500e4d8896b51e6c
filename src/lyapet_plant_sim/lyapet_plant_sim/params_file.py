"""Reading ROS 2 params files (the scenario files under ``config/``) without ROS.

One reader for the command line and the nodes: both report an unreadable or malformed
file as one line naming the file and, for YAML errors, the line
(:class:`ConfigError`). The module is ROS-free.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "read_params_file", "node_parameters"]


class ConfigError(ValueError):
    """A params file that cannot be used: the message names the file (and line)."""


def read_params_file(path: str | Path) -> dict:
    """The YAML mapping of a params file.

    Raises
    ------
    ConfigError
        The file cannot be read, is not YAML (``FILE:LINE: malformed params YAML: ...``)
        or is not a mapping of node names.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read params file: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(e, "problem", None) or str(e)
        raise ConfigError(f"{where}: malformed params YAML: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a params file maps node names to 'ros__parameters'")
    return data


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
