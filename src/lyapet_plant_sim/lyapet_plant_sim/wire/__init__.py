"""The wire contract of lyapet: what goes over DDS between its nodes, in one place.

* :mod:`.topics` -- topic names, message types and QoS profiles (named by role);
* :mod:`.codec` -- messages to and from numpy arrays and integer-nanosecond stamps;
* :mod:`.auth` and :mod:`.signing` -- the HMAC tags of states and controls;
* :mod:`.diagnostics` -- ``diagnostic_msgs`` records (events, health, stats);
* :mod:`.callbacks` -- subscription callbacks that count their errors.

Everything on the wire is a standard common_interfaces message, so ``ros2 topic echo``,
``ros2 topic hz`` and ``ros2 bag record`` work unchanged.
"""
