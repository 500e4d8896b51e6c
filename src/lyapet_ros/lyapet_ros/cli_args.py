"""Command-line options made from the parameter metadata (shared by the ``lyapet``
commands). ROS-free."""
from __future__ import annotations

import argparse
from typing import Any

from lyapet_plant_sim.params import param_info

__all__ = ["param_option"]


def param_option(p: argparse.ArgumentParser, flag: str, cls: type, name: str,
                  scenario: bool = False, **kw: Any) -> None:
    """An option for the parameter ``cls.name``: its help, type and choices from the
    metadata; ``scenario`` options default to the scenario file's value."""
    info = param_info(cls, name)
    kinds = {bool: None, int: int, float: float, str: str}
    kw.setdefault("type", kinds[type(info.default)])
    if info.choices:
        kw.setdefault("choices", info.choices)
    default = "the scenario's" if scenario else repr(info.default)
    kw.setdefault("default", None if scenario else info.default)
    p.add_argument(flag, help=f"{info.description}; allowed {info.allowed()} "
                              f"(default: {default})", **kw)
