"""The offline simulator (ROS-free): the event loop, the exact event locator, the recorder
and the scenarios."""
