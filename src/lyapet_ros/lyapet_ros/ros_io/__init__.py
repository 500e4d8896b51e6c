"""ROS message types by name and MCAP bags (writing and reading)."""
