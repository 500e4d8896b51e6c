"""Configuration of the plant simulator (the ``plant_sim`` node's parameters).

The module is ROS-free; the node declares one ROS parameter per field.
"""
from __future__ import annotations

from dataclasses import dataclass

from .models import MODELS
from .params import param, validate

__all__ = ["PlantConfig", "CLOCK_MODES"]

CLOCK_MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class PlantConfig:
    """Settings of one plant simulation (the model's own parameters live apart)."""

    model: str = param("acc", "plant model", choices=tuple(MODELS))
    x0: tuple = param((), "initial state in physical coordinates (one value per state)")
    sample_period: float = param(0.01, "sim seconds between published states h [s]",
                                 low=0.0, low_open=True)
    t_end: float = param(40.0, "sim time at which the plant stops [s]", low=0.0,
                         low_open=True)
    clock_mode: str = param("lockstep", "lockstep: advance after the monitor processed "
                            "each sample; realtime: follow the wall clock",
                            choices=CLOCK_MODES)
    real_time_factor: float = param(1.0, "sim seconds per wall second (realtime mode)",
                                    low=0.0, low_open=True, high=1000.0)
    publish_clock: bool = param(True, "publish /clock (rosgraph_msgs/Clock) at every sample")
    u_min: tuple = param((), "actuator lower limits, one per input (empty: none)")
    u_max: tuple = param((), "actuator upper limits, one per input (empty: none)")
    controller: str = param("trigger_monitor", "name of the only node allowed to publish "
                            "on the control topic ('' = accept any)")
    resend_after: float = param(1.0, "lockstep: re-publish the current sample when no "
                                "acknowledgement came for this many wall seconds", low=0.0,
                                low_open=True)
    wait_for_subscribers: int = param(1, "start only when this many subscriptions to the "
                                      "state topic are matched", low=0, high=64)

    def __post_init__(self) -> None:
        validate(self)
