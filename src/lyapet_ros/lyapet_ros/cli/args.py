"""Command-line options made from the parameter metadata (shared by the ``lyapet``
commands) and the checks of their values. ROS-free."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from lyapet_plant_sim.core.params import ParameterError, param_info

__all__ = ["param_option", "timeout_option", "check_timeout", "check_horizon", "delay_trace"]


def param_option(p: argparse.ArgumentParser, flag: str, cls: type, name: str,
                  scenario: bool = False, section: str = "", **kw: Any) -> None:
    """An option for the parameter ``cls.name``: its help, type and choices from the
    metadata; ``scenario`` options default to the scenario file's value, ``section``
    options to the value in that section of the file, else the field's default (unset:
    None)."""
    info = param_info(cls, name)
    kinds = {bool: None, int: int, float: float, str: str, tuple: float_list}
    kw.setdefault("type", kinds[type(info.default)])
    if info.choices:
        kw.setdefault("choices", info.choices)
    default = ("the scenario's" if scenario else
               f"the params file's {section} section, else {info.default!r}" if section
               else repr(info.default))
    kw.setdefault("default", None if scenario or section else info.default)
    p.add_argument(flag, help=f"{info.description}; allowed {info.allowed()} "
                              f"(default: {default})", **kw)


def float_list(text: str) -> tuple:
    """``B1,B2,...`` as a tuple of floats (argparse names the option when it fails)."""
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated numbers, not {text!r}") from None


def timeout_option(p: argparse.ArgumentParser) -> None:
    """``--timeout S`` of the commands that run nodes (default: from the horizon)."""
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after this many wall seconds, S > 0 (default: from the "
                        "horizon: 120 s plus 20 ms per lockstep sample, or twice the "
                        "realtime run's wall time)")


def check_timeout(value: float | None) -> None:
    """Refuse a ``--timeout`` that is not a positive number of seconds.

    Raises
    ------
    ParameterError
    """
    if value is not None and not value > 0:       # (NaN too)
        raise ParameterError("--timeout", value, "S > 0 seconds")


def check_horizon(t_end: float, h: float) -> None:
    """Refuse a horizon shorter than one sample period: a sampled run needs sample 1.

    Raises
    ------
    ParameterError
    """
    if t_end < h:
        raise ParameterError("--t-end", t_end, f"at least the sample period h = {h:g} s")


def delay_trace(path: str | None) -> tuple | None:
    """The arrival delays (``sim_lag_s``) a DDS report's plant measured, u0's first (no
    path: None)."""
    if not path:
        return None
    try:
        lag = json.loads(Path(path).read_text())["dds"]["nodes"]["plant_sim"]["sim_lag_s"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ParameterError("--delay-trace", path, "a lyapet run / lyapet net JSON report "
                             "with plant_sim's stats") from None
    if not lag:
        raise ParameterError("--delay-trace", path, "a report whose plant measured its "
                             "controls' arrival (a realtime run)")
    return tuple(float(x) for x in lag)
