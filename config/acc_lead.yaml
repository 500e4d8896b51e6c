# ACC behind a lead whose speed is measured (lyapet's own model acc_lead): the distance
# case of acc_distance, with the lead's speed v_lead a fourth measured state in place of
# the constant v0. With a constant lead the run is acc_distance's; with a disturbance
# (the lead's acceleration, e.g. --disturbance lead_brake:3:20:1) the controller sees the
# lead slow down and answers (docs/robustness.md).
/**:
  ros__parameters:
    scenario: acc_lead
    model: acc_lead
    model_params:
      tau: 0.3          # driveline lag [s]
    x0: [40.0, 20.0, 0.0, 20.0]   # d [m], v [m/s], a [m/s^2], v_lead [m/s]
    sample_period: 0.01
    t_end: 40.0
    design: acc_lead_backstepping
    design_params:
      k: 1.01
      d0: 30.0          # desired gap [m]
    sigma: 0.9
    strategy: event
    clock_mode: lockstep
