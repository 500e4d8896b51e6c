"""The console scripts of lyapet_ros's nodes: signals are held from their first line on
(:mod:`lyapet_plant_sim.node.start_signals`), so that a Ctrl-C while a node still loads
is no traceback, and a node ``ros2 launch`` stops while it starts still says what is wrong
with its parameters."""
from __future__ import annotations

from lyapet_plant_sim.node import start_signals

__all__ = ["trigger_monitor", "traffic_meter", "lossy_relay"]


def trigger_monitor() -> int:
    """Console script ``trigger_monitor``."""
    start_signals.hold()
    from lyapet_ros.nodes.trigger_monitor import main  # loaded with the signals held
    return main()


def traffic_meter() -> int:
    """Console script ``traffic_meter``."""
    start_signals.hold()
    from lyapet_ros.nodes.traffic_meter import main
    return main()


def lossy_relay() -> int:
    """Console script ``lossy_relay``."""
    start_signals.hold()
    from lyapet_ros.nodes.lossy_relay import main
    return main()
