"""Generic ROS 2 message handling for ``lyapet topic`` and the MCAP recorder.

Works for any message type whose Python package is importable (all of
common_interfaces here): type lookup by name, conversion to plain data for YAML-like
output, the ``.msg`` definition text with its dependencies (the ``ros2msg`` MCAP schema)
and a subscription QoS that matches the publishers on a topic.
"""
from __future__ import annotations

import importlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["get_message_class", "type_name", "message_to_data", "to_yaml",
           "msg_definition", "matching_qos"]

_BUILTIN = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
            "int32", "uint32", "int64", "uint64", "string", "wstring"}


def get_message_class(name: str):
    """The Python class of ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"not a message type name: {name!r}")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    return getattr(module, parts[2])


def type_name(cls) -> str:
    """``pkg/msg/Type`` of a message class."""
    pkg = cls.__module__.split(".")[0]
    return f"{pkg}/msg/{cls.__name__}"


def message_to_data(msg: Any) -> Any:
    """A message as nested dicts, lists and scalars (field order preserved)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: message_to_data(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ("array", "ndarray"):
        return [message_to_data(v) for v in msg]
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def to_yaml(data: Any, indent: int = 0) -> str:
    """YAML-like text, as ``ros2 topic echo`` prints it."""
    pad = "  " * indent
    if isinstance(data, dict):
        lines = []
        for k, v in data.items():
            if isinstance(v, dict) and v:
                lines.append(f"{pad}{k}:\n{to_yaml(v, indent + 1)}")
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                items = "\n".join(f"{pad}- " + to_yaml(x, indent + 1).lstrip() for x in v)
                lines.append(f"{pad}{k}:\n{items}")
            else:
                lines.append(f"{pad}{k}: {_scalar(v)}")
        return "\n".join(lines)
    return pad + _scalar(data)


def _scalar(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    if isinstance(v, str):
        return repr(v) if (v == "" or v.strip() != v or ":" in v) else v
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "{}"
    return str(v)


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in prefixes] + [Path(sys.prefix) / "share"]


def _msg_text(full: str) -> str:
    pkg, _, name = full.split("/")
    for share in _share_dirs():
        f = share / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    raise FileNotFoundError(f"no .msg definition for {full} under {_share_dirs()}")


def type_hash(full: str) -> str:
    """The ``RIHS01_...`` type hash of ``pkg/msg/Type`` (REP 2011), as rosidl generated it
    next to the ``.msg`` file (the ``topic_type_hash`` rosbag2 records)."""
    pkg, _, name = full.split("/")
    for share in _share_dirs():
        f = share / pkg / "msg" / f"{name}.json"
        if f.is_file():
            for h in json.loads(f.read_text())["type_hashes"]:
                if h["type_name"] == full:
                    return h["hash_string"]
    raise FileNotFoundError(f"no type hash for {full} under {_share_dirs()}")


def _deps(text: str, pkg: str) -> list[str]:
    """Non-builtin field types of a .msg text, as ``pkg/msg/Type`` (constants skipped)."""
    out = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1]:          # blank, comment or a constant
            continue
        base = tokens[0].split("[")[0].split("<=")[0]
        if base in _BUILTIN:
            continue
        if "/" in base:
            p, n = base.split("/")[0], base.split("/")[-1]
        elif base == "Header":
            p, n = "std_msgs", "Header"
        else:
            p, n = pkg, base
        out.append(f"{p}/msg/{n}")
    return out


def msg_definition(full: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Type``: its definition, then each dependency
    under a ``MSG: pkg/Type`` separator line (the layout ``ros2 bag record -s mcap`` writes)."""
    root = _msg_text(full)
    seen, order, todo = {full}, [], _deps(root, full.split("/")[0])
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(dep)
        order.append((dep, text))
        todo.extend(_deps(text, dep.split("/")[0]))
    sep = "=" * 80
    parts = [root.rstrip("\n")]
    for dep, text in order:
        p, _, n = dep.split("/")
        parts.append(f"{sep}\nMSG: {p}/{n}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def matching_qos(node: Node, topic: str, depth: int = 1000) -> QoSProfile:
    """A subscription QoS that connects to every publisher on ``topic`` and gets latched data:
    reliable / transient local only if all publishers offer it (as ``ros2 topic echo`` does)."""
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                                   for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                  for i in infos)
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)
