"""The wire contract of lyapet: what goes over DDS between its nodes, in one place.

Both packages' nodes (``plant_sim`` here, ``trigger_monitor``, ``traffic_meter`` and
``lossy_relay`` in ``lyapet_ros``) take everything that concerns the wire from here:

* :mod:`.topics` -- topic names, message types and QoS profiles (named by role);
* :mod:`.codec` -- messages to and from numpy arrays and integer-nanosecond stamps;
* :mod:`.diagnostics` -- ``diagnostic_msgs`` records (events, health, stats);
* :mod:`.parameters` -- ROS parameters declared from the params dataclasses;
* :mod:`.main` -- the console scripts' ``main`` (exit codes, one-line errors).

Everything on the wire is a standard common_interfaces message, so ``ros2 topic echo``,
``ros2 topic hz`` and ``ros2 bag record`` work unchanged.
"""
