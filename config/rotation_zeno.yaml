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
trigger_monitor:
  ros__parameters:
    use_sim_time: true
traffic_meter:
  ros__parameters:
    use_sim_time: false   # it stamps arrivals on the steady clock, not on /clock
