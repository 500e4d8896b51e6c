# A double integrator p'' = u with a given gain and CLF (lyapet's own example, not in the
# paper). design linear: U(x) = -K x with K = [2, 3] (closed-loop poles -1 and -2) and
# V = x'Px with P = [[1.25, 0.25], [0.25, 0.25]], the solution of
# (A - BK)'P + P(A - BK) = -I. lyapet checks that A - BK is Hurwitz and P positive
# definite, and computes the rate they certify: lambda* = 1 / lambda_max(P) = 3 - sqrt(5).
/**:
  ros__parameters:
    scenario: double_integrator
    model: linear
    model_params:
      A: [0.0, 1.0, 0.0, 0.0]
      B: [0.0, 1.0]
      state_names: [p, v]
      input_names: [u]
    x0: [1.0, 0.0]
    sample_period: 0.01
    t_end: 20.0
    design: linear
    design_params:
      K: [2.0, 3.0]
      P: [1.25, 0.25, 0.25, 0.25]
    sigma: 0.8
    strategy: event
    clock_mode: lockstep
