"""Settings of the trigger monitor (:class:`MonitorConfig`), the traffic meter
(:class:`MeterConfig`) and the lossy relay (:class:`RelayConfig`).

The module is ROS-free; the nodes declare one ROS parameter per field, and the command
line and the README take their defaults, choices and ranges from the same fields.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from lyapet_plant_sim.core.models import MODELS
from lyapet_plant_sim.core.params import param, param_from, validate
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig
from lyapet_ros.core.design_registry import DESIGNS
from lyapet_ros.core.robust import DeclaredBounds
from lyapet_ros.core.strategies import STRATEGIES, StrategyOptions

__all__ = ["MonitorConfig", "MeterConfig", "RelayConfig", "RELAY_RUN_FIELDS", "known_parameters",
           "ROS_PARAMETERS"]


@dataclass(frozen=True)
class MonitorConfig(StrategyOptions):
    """The monitor's design, strategy and checks (the design's own parameters are the
    ``design_params.*`` dataclass of the design)."""

    design: str = param("acc_backstepping", "CLF design", choices=tuple(DESIGNS))
    strategy: str = param("event", "triggering strategy", choices=tuple(STRATEGIES))
    sampling: str = param("aware", "how a margin rule (event, tabuada, seuret) is checked at "
                          "the samples: 'aware' also predicts the margin over the next "
                          "sample interval with the plant's model and fires at the last "
                          "sample before it would reach 0 (keeps the rate on every "
                          "interval, docs/rate.md); 'plain' is the paper's check of the "
                          "sample alone", choices=("aware", "plain"))
    noise_bound: tuple = param_from(DeclaredBounds, "noise_bound")
    disturbance_bound: float = param_from(DeclaredBounds, "disturbance_bound")
    mismatch_bound: float = param_from(DeclaredBounds, "mismatch_bound")
    robust_dwell: int = param_from(DeclaredBounds, "robust_dwell")
    certificate_tol: float = param(1e-6, "report a certificate violation when V exceeds "
                                   "its bound by more than this fraction", low=0.0)
    reset_jump: float = param(0.5, "a stamp this much older than the last one is a sim "
                              "reset (re-initialise); a smaller step back is stale [s]",
                              low=0.0, low_open=True)
    check_assumptions: bool = param(True, "before the run, check V > 0 and W(x, U(x)) <= "
                                    "-gamma(V(x)) (eq. (inf-u-gamma)) on a dense sample of "
                                    "B(x0); a failure exits 2 (false: a WARN)")
    allow_runtime_changes: bool = param(False, "let the parameter services change sigma "
                                        "while a signed run goes on (they are not "
                                        "authenticated: any node on the domain could); "
                                        "unsigned runs always allow it")
    exit_when_complete: bool = param(True, "console scripts: exit 0 once the run is over "
                                     "-- the meter when its books are closed (summary "
                                     "printed, report written), the monitor when it has "
                                     "answered the final sample, the plant has left and "
                                     "so have the run's other state readers (at most 10 s "
                                     "later); false: keep running for a next run")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class MeterConfig:
    """Settings of the traffic meter."""

    report: str = param("", "write the JSON report here when the run is over ('' = no)")
    settle_timeout: float = param(5.0, "after the final sample, wait this many wall seconds "
                                  "for missing controls and events before the run ends "
                                  "incomplete", low=0.0, low_open=True)
    record: str = param("", "record state, control, events and /clock to this MCAP file "
                        "('' = no)")
    trajectory_points: int = param(20000, "trajectory points kept per session in the report "
                                   "(every m-th sample, m doubling as needed; the certificate "
                                   "is checked on every sample)", low=100)

    def __post_init__(self) -> None:
        validate(self)


#: the ``/**`` settings the relay declares too (it signs its acknowledgements)
RELAY_RUN_FIELDS = ("auth_key_file", "auth_clock_skew")


@dataclass(frozen=True)
class RelayConfig:
    """Settings of the lossy relay."""

    loss: float = param(0.0, "probability of dropping a state message", low=0.0, high=1.0,
                        high_open=True)
    delay: float = param(0.0, "sim-time delay of every control [s]", low=0.0)
    seed: int = param(0, "seed of the drop sequence", low=0)

    def __post_init__(self) -> None:
        validate(self)


def known_parameters() -> set[str]:
    """Every parameter name a lyapet node declares (``model_params.*`` and
    ``design_params.*`` for every model and design), and rclpy's own."""
    names = {f.name for cls in (RunConfig, PlantConfig, MonitorConfig, MeterConfig,
                                        RelayConfig) for f in fields(cls)}
    names |= {f"model_params.{f.name}" for m in MODELS.values() for f in fields(m.params_type)}
    names |= {f"design_params.{f.name}" for d in DESIGNS.values()
              for f in fields(d.params_type)}
    return names | ROS_PARAMETERS


#: parameters rclpy declares on every node
ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
