"""Settings every node shares (:class:`RunConfig`, the params file's ``/**`` section) and the
plant simulator's own (:class:`PlantConfig`).

The module is ROS-free; the nodes declare one ROS parameter per field
(:func:`lyapet_plant_sim.node.parameters.declare_dataclass`).
"""
from __future__ import annotations

from dataclasses import dataclass

from lyapet_plant_sim.core.models import MODELS, get_model
from lyapet_plant_sim.core.params import param, validate
from lyapet_plant_sim.core.perturbation import DISTURBANCE_TEXT, NOISE_KINDS, parse_disturbance
from lyapet_plant_sim.core.wire_mode import WIRE_ALLOWED, check_wire

__all__ = ["RunConfig", "PlantConfig", "CLOCK_MODES", "NODE_LOCAL_PARAMETERS",
           "shared_parameter", "HANDOVER_S"]

CLOCK_MODES = ("lockstep", "realtime")
#: signed runs: how long a writer session must have been silent before a new one in its
#: role is followed (a restart) [s]; a new one that comes sooner is held meanwhile, and
#: one that answers while the old one still does is a conflict
HANDOVER_S = 0.5


@dataclass(frozen=True)
class RunConfig:
    """The run every node takes part in: scenario, plant model, initial state, sampling.

    Declared by every node (the ``/**`` section of a params file). The model's own
    parameters are the ``model_params.*`` dataclass of the model (:mod:`.models`).
    """

    scenario: str = param("", "scenario name, written into reports")
    model: str = param("acc", "plant model", choices=tuple(MODELS))
    x0: tuple = param((), "initial state in physical coordinates, one value per state; the "
                      "monitor sizes B(x0) for the scheduled strategies from it")
    sample_period: float = param(0.01, "sim seconds between published states h [s]",
                                 low=0.0, low_open=True)
    t_end: float = param(40.0, "sim time at which the run ends [s]", low=0.0, low_open=True)
    clock_mode: str = param("lockstep", "lockstep: the plant advances once the monitor has "
                            "processed each sample; realtime: it follows the steady clock",
                            choices=CLOCK_MODES)
    real_time_factor: float = param(1.0, "sim seconds per wall second (realtime mode)",
                                    low=0.0, low_open=True, high=1000.0)
    delay_bound: float = param(0.0, "lyapet's delay-aware rule (docs/delay.md): the known "
                               "bound on the sensor-to-actuator delay [s]; each control "
                               "acts from its stamp + this (rounded up to the sample "
                               "grid) and the monitor fires early and compensates for it; "
                               "0 = the paper's rule", low=0.0, high=3600.0)
    wire: str = param("standard", "the wire set-up (docs/network.md): 'standard' keeps every "
                      "ROS tool working; 'lean' is what a constrained control link can "
                      "carry (lyapet's own)", allowed_text=WIRE_ALLOWED)
    auth_key_file: str = param("", "file with the run's secret key (owner-only permissions): "
                               "state, control and the loop's plumbing are signed and "
                               "checked with it; empty: unauthenticated (lyapet run makes "
                               "a key per run)")
    auth_clock_skew: float = param(1.0, "how far the hosts' real-time clocks may differ "
                                   "[s]: a message that opens a writer session must be "
                                   "signed after the receiver started, less this",
                                   low=0.0, high=3600.0)

    def __post_init__(self) -> None:
        validate(self)
        check_wire(self.wire)
        if self.x0 and get_model(self.model).bind is None:  # a family: sized by its params
            object.__setattr__(self, "x0", tuple(get_model(self.model).check_state(
                self.x0, "x0").tolist()))


@dataclass(frozen=True)
class PlantConfig:
    """Settings of the plant simulator alone (``plant_sim``)."""

    publish_clock: bool = param(True, "publish /clock (rosgraph_msgs/Clock) at every sample")
    wait_for_subscribers: int = param(1, "start only when this many subscriptions to the "
                                      "state topic are matched", low=0, high=64)
    u_min: tuple = param((), "actuator lower limits, one per input: a control below acts "
                         "saturated, clip(u, u_min, u_max) (docs/saturation.md) (empty: "
                         "-u_bound of the model: 10 for acc and integrator, 1000 otherwise)")
    u_max: tuple = param((), "actuator upper limits, one per input (empty: +u_bound of the "
                         "model)")
    controller: str = param("trigger_monitor", "name of the only node allowed to publish "
                            "on the control topic ('' = accept any)")
    resend_after: float = param(1.0, "lockstep: re-publish the current sample when no "
                                "acknowledgement came for this many wall seconds (realtime: "
                                "sample 0, while u0 is awaited)", low=0.0, low_open=True)
    stall_timeout: float = param(30.0, "end the run (status failed, naming who stopped) "
                                 "when the controller has not answered for this many wall "
                                 "seconds: no acknowledgement (lockstep), or no u0 before "
                                 "the clock starts (realtime)", low=0.0, low_open=True)
    # what the real plant adds to the model (lyapet's own, docs/robustness.md)
    measurement_noise: tuple = param((), "bound of the measurement noise on each state "
                                     "component, in its units: the plant publishes x + n, "
                                     "|n_i| <= bound_i (empty: exact measurements)", low=0.0)
    noise_kind: str = param("uniform", "the noise's distribution: uniform on the bounds, "
                            "or gaussian (standard deviation bound / 3, clipped at the "
                            "bound)", choices=NOISE_KINDS)
    noise_seed: int = param(0, "seed of the measurement noise (sample k's noise depends "
                            "on the seed and k alone)", low=0)
    disturbance: str = param("", "an additive disturbance x' = f(x, u) + E w(t), held over "
                             "each sample interval (the ACC's w: the lead vehicle's speed "
                             "less v0)", allowed_text=DISTURBANCE_TEXT)
    disturbance_seed: int = param(0, "seed of a random disturbance (uniform)", low=0)
    plant_model_params: str = param("", "model mismatch: key=value,... of model_params "
                                    "the plant integrates with instead of the model's (a "
                                    "list in brackets: A=[0,1,-2,-3]) (empty: none)",
                                    allowed_text="key=value,... of model_params")

    def __post_init__(self) -> None:
        validate(self)
        parse_disturbance(self.disturbance, self.disturbance_seed)


#: the parameters that are not part of a run's identity (its run id, which every tag
#: carries): each node's own settings (the plant's, the traffic meter's and the lossy
#: relay's), the key's, and rclpy's own; everything else a node is given -- the
#: ``/**`` section and the ``-p`` overrides -- is the configuration the nodes of one run
#: share (a test keeps this list equal to the nodes' settings)
NODE_LOCAL_PARAMETERS = frozenset({
    # plant_sim (PlantConfig)
    "publish_clock", "wait_for_subscribers", "u_min", "u_max", "controller", "resend_after",
    "stall_timeout", "measurement_noise", "noise_kind", "noise_seed", "disturbance",
    "disturbance_seed", "plant_model_params",
    # traffic_meter (MeterConfig)
    "report", "exit_when_complete", "settle_timeout", "record", "trajectory_points",
    # lossy_relay (RelayConfig)
    "loss", "delay", "seed",
    # the key, and how far the hosts' clocks may differ
    "auth_key_file", "auth_clock_skew",
    # rclpy's own
    "use_sim_time", "start_type_description_service"})


def shared_parameter(name: str) -> bool:
    """Whether the parameter ``name`` is part of the configuration the nodes of a run
    share (:data:`NODE_LOCAL_PARAMETERS`; QoS overrides are each endpoint's own)."""
    return name not in NODE_LOCAL_PARAMETERS and not name.startswith("qos_overrides.")
