"""ROS 2 tools of lyapet: the launch-free runner behind ``lyapet run``, the ``lyapet topic``
verbs and the MCAP recorder."""
