# A damped pendulum held at the bottom by a feedback-linearising controller with a
# quadratic CLF: a nonlinear plant and CLF of one's own, from a Python module (lyapet's own
# example, not in the paper; the module: src/lyapet_ros/lyapet_ros/examples/pendulum.py,
# registered as 'pendulum' in the entry-point group lyapet.systems). The pendulum starts at
# 2.5 rad (143 degrees from the bottom), at rest. The paper's assumptions are checked on
# B(x0) before the run; the dwell-time constants are estimates.
/**:
  ros__parameters:
    scenario: pendulum
    model: python
    model_params:
      entry: pendulum             # or lyapet_ros.examples.pendulum:make, or a file.py:make
      params: [1.0, 1.0, 0.1, 9.81, 4.0, 4.0]   # m [kg], l [m], b [N m s], g, k1, k2
    x0: [2.5, 0.0]                # theta [rad], omega [rad/s]
    sample_period: 0.01
    t_end: 10.0
    design: python
    sigma: 0.8
    strategy: event
    clock_mode: lockstep
