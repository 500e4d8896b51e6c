# The counterexample of Appendix B (eq. (system-polar)): a gamma-stabilizing CLF that violates
# Assumption 4, so the event strategy has no uniform dwell time and inter-event times shrink
# as |x| -> 0 (Zeno behaviour). Start at r* = 0.5 on the x1 axis.
/**:
  ros__parameters:
    scenario: rotation_zeno
    model: rotation
    x0: [0.5, 0.0]
    sample_period: 0.01
    t_end: 3.0
    design: rotation_counterexample
    sigma: 0.9
    strategy: event
    clock_mode: lockstep   # or realtime (then real_time_factor applies)
# Node sections (plant_sim:, trigger_monitor:, traffic_meter:) may follow. No node needs
# use_sim_time: the monitor's logic runs on the sim-time stamps of the samples it gets, and
# the meter times arrivals on the steady clock.
