# Homogeneous planar system of Anta and Tabuada (Section V-B, eq. (syst-anta), Fig. 4):
# x(0) = (0.1, 0.4), sigma = 0.9, 200 s. The paper reports two events, t0 = 0 and t1 ~ 5.26 s.
/**:
  ros__parameters:
    scenario: anta_tabuada
    model: anta_tabuada
    x0: [0.1, 0.4]
    sample_period: 0.01
    t_end: 200.0
    design: anta_tabuada
    sigma: 0.9
    strategy: event
    clock_mode: lockstep   # or realtime (then real_time_factor applies)
# Node sections (plant_sim:, trigger_monitor:, traffic_meter:) may follow. No node needs
# use_sim_time: the monitor's logic runs on the sim-time stamps of the samples it gets, and
# the meter times arrivals on the steady clock.
