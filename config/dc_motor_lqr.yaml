# A DC motor's shaft angle, held by LQR (lyapet's own example, not in the paper).
# theta' = omega, J omega' = -b omega + K i, with the armature's inductance neglected
# (L i' << R i): omega' = -(b/J + K^2/(J R)) omega + K/(J R) v. With J = 0.01 kg m^2,
# b = 0.1 N m s, K = 0.01 N m/A, R = 1 ohm: omega' = -10.01 omega + 1.0 v.
# The shaft starts 1 rad from its set point, at rest. design lqr: K and V = x'Px from the
# Riccati equation with Q = diag(100, 1), R = 1; gamma(V) = lambda* V with the largest
# rate the loop certifies (1.4597 /s here, computed at start-up).
/**:
  ros__parameters:
    scenario: dc_motor_lqr
    model: linear
    model_params:
      A: [0.0, 1.0, 0.0, -10.01]   # row-major 2 x 2
      B: [0.0, 1.0]                # row-major 2 x 1
      state_names: [theta, omega]  # [rad], [rad/s]
      input_names: [v]             # armature voltage [V]
    x0: [1.0, 0.0]
    sample_period: 0.01
    t_end: 10.0
    design: lqr
    design_params:
      Q: [100.0, 0.0, 0.0, 1.0]
      R: [1.0]
    sigma: 0.9
    strategy: event
    clock_mode: lockstep
plant_sim:
  ros__parameters:
    u_min: [-24.0]                 # a 24 V supply
    u_max: [24.0]
