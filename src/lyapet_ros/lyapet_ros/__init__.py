"""lyapet_ros: the event-triggered CLF control core (ROS-free), its offline simulator, its
ROS 2 nodes and the ``lyapet`` command line, one layer per folder (README, "Layout")."""
