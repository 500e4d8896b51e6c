# ACC, speed case (Section V-A, Fig. 3 bottom): the vehicle keeps the gap d(0) = d0 but
# is 2 m/s too fast: v(0) = v0 + 2, a(0) = 0, i.e. x(0) = (0, -2, -4k).
# One ROS 2 params file drives the offline simulator (lyapet simulate) and the nodes.
/**:
  ros__parameters:
    scenario: acc_speed
    model: acc
    model_params:
      v0: 20.0          # platoon speed [m/s]
      tau: 0.3          # driveline lag tau(v) [s]
    x0: [30.0, 22.0, 0.0]   # d [m], v [m/s], a [m/s^2]
    sample_period: 0.01 # state stream period h [s]
    t_end: 40.0         # horizon [s] (the paper's reported statistics are over 40 s)
    design: acc_backstepping
    design_params:
      k: 1.01
      d0: 30.0          # desired gap [m]
    sigma: 0.9
    strategy: event
    clock_mode: lockstep   # or realtime (then real_time_factor applies)
# Node sections (plant_sim:, trigger_monitor:, traffic_meter:) may follow. No node needs
# use_sim_time: the monitor's logic runs on the sim-time stamps of the samples it gets, and
# the meter times arrivals on the steady clock.
