# acc_lead with lyapet's robust event rule (docs/robustness.md): a faster design (k = 2,
# gamma = 2 V) and sigma 0.5, told the bounds of the radar's noise (1 cm, 5 mm/s, 5 mm/s^2
# and 5 mm/s on the lead's speed) and of the lead's acceleration (0.5 m/s^2). Run it with
# what the real plant adds, e.g.
#   lyapet simulate acc_lead_robust --check-period 0.01 --noise 0.01,0.005,0.005,0.005 \
#     --disturbance lead_brake:0.5:10:4
/**:
  ros__parameters:
    scenario: acc_lead_robust
    model: acc_lead
    model_params:
      tau: 0.3
    x0: [34.0, 20.0, 0.0, 20.0]   # 4 m too far behind (u0 = 8.4, within +-10 m/s^2)
    sample_period: 0.01
    t_end: 30.0
    design: acc_lead_backstepping
    design_params:
      k: 2.0
      d0: 30.0
    sigma: 0.5
    strategy: event
    noise_bound: [0.01, 0.005, 0.005, 0.005]
    disturbance_bound: 0.5
    clock_mode: lockstep
