"""The network test bed (ROS-free): namespaces and links, packet capture and the RTPS
decoder that reads it."""
