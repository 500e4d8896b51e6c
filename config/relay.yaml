# Relay control of the integrator x' = u (remark after Remark 3): V = x^2, gamma(v) = 2 sqrt(v),
# U(x) = -sgn(x). Exactly two events: t0 = 0 and t1 = |x0|, after which u = U(0) = 0 is frozen.
/**:
  ros__parameters:
    scenario: relay
    model: integrator
    x0: [1.5]
    sample_period: 0.01
    t_end: 3.0
    design: relay
    sigma: 0.9
    strategy: event
    clock_mode: lockstep   # or realtime (then real_time_factor applies)
# Node sections (plant_sim:, trigger_monitor:, traffic_meter:) may follow. No node needs
# use_sim_time: the monitor's logic runs on the sim-time stamps of the samples it gets, and
# the meter times arrivals on the steady clock.
