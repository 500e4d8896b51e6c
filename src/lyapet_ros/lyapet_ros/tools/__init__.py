"""ROS 2 tools: the launch-free runner behind ``lyapet run``, the fleet and the ``lyapet
topic`` verbs."""
