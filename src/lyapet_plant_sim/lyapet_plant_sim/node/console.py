"""The ``plant_sim`` console script: signals are held from its first line on
(:mod:`.start_signals`), so that a Ctrl-C while the node still loads is no traceback."""
from __future__ import annotations

from lyapet_plant_sim.node import start_signals

__all__ = ["plant_sim"]


def plant_sim() -> int:
    """Console script ``plant_sim`` (:func:`lyapet_plant_sim.node.plant_sim.main`)."""
    start_signals.hold()
    from lyapet_plant_sim.node.plant_sim import main  # loaded with the signals held
    return main()
