"""
Thin ROS 2 nodes: parameters, topics and timers; every computation is in the core.

The nodes' console scripts (``base_node``, ``ros2 run diffdrive_ros fleet_node``...) enter
through :mod:`diffdrive_ros.nodes.console`, which notes a stop signal from the first moment,
before rclpy, numpy and the node's module load. Importing this package does nothing else.
"""
