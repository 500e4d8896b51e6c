"""The ROS 2 nodes of lyapet_ros, one class per module: ``trigger_monitor``,
``traffic_meter`` and ``lossy_relay``. Thin adapters: message to ndarray, call the core,
publish; they speak ROS only through :mod:`lyapet_plant_sim.ros` (the wire contract)."""
