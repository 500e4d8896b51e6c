"""lyapet from Python: your own linear plant and a pendulum from a module, offline, side by
side, and over DDS. Run it: ``.venv/bin/python docs/api_example.py [OUT_DIR]`` (the test
suite runs it too, docs/your_system.md)."""
import sys
from pathlib import Path

import numpy as np

from lyapet_ros import System, compare, run_dds, simulate
from lyapet_ros.report.compare import format_text

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out")
out.mkdir(parents=True, exist_ok=True)

# A DC motor's shaft angle (theta' = omega, omega' = -10.01 omega + v) under LQR: K and
# V = x'Px from the Riccati equation, gamma(V) = lambda* V with the certified rate
motor = System.linear([[0.0, 1.0], [0.0, -10.01]], [[0.0], [1.0]],
                      Q=np.diag([100.0, 1.0]), R=[[1.0]], state_names=["theta", "omega"],
                      input_names=["v"], u_min=[-24.0], u_max=[24.0], name="dc_motor")
print(f"K = {motor.clf.K}, certified rate lambda* = {motor.clf.lambda_star:.6g} /s")

# the exact event-triggered run, against periodic control at h = 0.01 s
exact = simulate(motor, [1.0, 0.0], sigma=0.9, t_end=10.0)
print(f"event-triggered: {exact.n_events} controls in 10 s (periodic at h = 0.01 s: 1001), "
      f"certificate held: {exact.bound_ok}")
exact.plot(out / "dc_motor.png")

# every strategy side by side
print(format_text(compare(motor, [1.0, 0.0], sigma=0.9, t_end=10.0)))

# the pendulum of lyapet_ros/examples/pendulum.py, registered as 'pendulum': sampled at
# h = 0.01 s offline, and the same over DDS, message for message
pendulum = System.from_module("pendulum", [1.0, 1.0, 0.1, 9.81, 4.0, 4.0])
ref = simulate(pendulum, [2.5, 0.0], sigma=0.8, t_end=10.0, sample_period=0.01)
dds = run_dds(pendulum, [2.5, 0.0], sigma=0.8, t_end=10.0, sample_period=0.01)
same = dds.n_events == ref.n_events and np.allclose(dds.controls, ref.controls, atol=1e-12)
print(f"pendulum: {ref.n_events} controls offline, {dds.n_events} over DDS, identical: {same}")
