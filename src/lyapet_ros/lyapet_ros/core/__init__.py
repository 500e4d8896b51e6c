"""The control core (ROS-free): rates gamma and Gamma, CLF designs, dwell times, the
triggering rules and strategies, run results and the certificate."""
