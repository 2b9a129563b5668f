"""
diffdrive_ros: a simulated differential-drive base for ROS 2 Jazzy.

``diffdrive_ros.core`` is the numpy-only math (lecture note eqs. 1.1-2.14), ``diffdrive_ros.bag``
reads and writes rosbag2-compatible MCAP, ``diffdrive_ros.nodes`` holds the thin ROS nodes and
``diffdrive_ros.tools`` the command-line tools (replay, play, record, plot, demo).
"""

__version__ = '0.1.0'
