"""The ROS 2 nodes of lyapet_ros, one class per module: ``trigger_monitor``,
``traffic_meter`` and ``lossy_relay``. Adapters: message to ndarray, call the core,
publish; they speak ROS through :mod:`lyapet_plant_sim.wire` (the wire contract)."""
