"""The check of the paper's assumptions before a command runs a scenario (``--no-check``
to run anyway, with a warning). ROS-free."""
from __future__ import annotations

import argparse
import sys

from lyapet_ros.core.assumptions import require_assumptions
from lyapet_ros.offline.scenario import Scenario

__all__ = ["check_option", "checked"]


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
