"""lyapet_ros: event-triggered CLF control core (ROS-free) and its ROS 2 nodes."""
