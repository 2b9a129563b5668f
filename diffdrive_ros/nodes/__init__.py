"""Thin ROS 2 nodes: parameters, topics and timers; every computation is in the core."""
