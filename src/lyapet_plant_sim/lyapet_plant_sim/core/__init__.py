"""The ROS-free core of the base package: parameters, models, flows, sampling, the plant's
loop logic and process settings. Imports no ROS package."""
