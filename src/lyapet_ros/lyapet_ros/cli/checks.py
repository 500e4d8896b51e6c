"""The check of the paper's assumptions before a command runs a scenario (``--no-check``
to run anyway, with a warning). ROS-free."""
from __future__ import annotations

import argparse
import sys

from lyapet_ros.core.assumptions import limits_warning, require_assumptions
from lyapet_ros.offline.scenario import Scenario

__all__ = ["check_option", "checked", "warn_limits"]


def check_option(p: argparse.ArgumentParser) -> None:
    """``--no-check``: run even when the design fails the check on B(x0)."""
    p.add_argument("--no-check", action="store_true",
                   help="run even when the design fails the check of the paper's "
                        "assumptions on B(x0) (V > 0 and W(x, U(x)) <= -gamma(V(x)), eq. "
                        "(inf-u-gamma), on a dense sample): a WARN instead of exit 2 "
                        "(default: off)")


def checked(scen: Scenario, no_check: bool) -> Scenario:
    """The scenario once its design passed the check on B(x0); with ``no_check`` a failure
    is a warning and the nodes skip their own check (``check_assumptions: false``).

    Raises
    ------
    AssumptionError
        One line with the worst point, W and -gamma(V).
    """
    if not no_check:
        require_assumptions(scen.design, scen.x0, hint="--no-check runs anyway")
        return scen
    try:
        require_assumptions(scen.design, scen.x0)
    except ValueError as e:
        print(f"lyapet: warning: --no-check: {e}", file=sys.stderr)
    return scen.with_overrides(check_assumptions=False)


def warn_limits(scen: Scenario) -> None:
    """A warning, with the numbers, when the design's U leaves the actuator's limits at x0
    or on B(x0) (:func:`~lyapet_ros.core.assumptions.limits_warning`): there a control acts
    saturated (docs/saturation.md). Given once the offline run is done, so that a bad
    option stays one line."""
    text = limits_warning(scen.design, scen.x0, scen.limits)
    if text is not None:
        print(f"lyapet: warning: {text}", file=sys.stderr)
