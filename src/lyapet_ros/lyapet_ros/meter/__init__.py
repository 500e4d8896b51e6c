"""The traffic meter's books (ROS-free): per-stream columns, inter-arrival statistics and
the meter's summary."""
