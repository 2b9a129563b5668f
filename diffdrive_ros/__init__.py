"""
diffdrive_ros: a simulated differential-drive base for ROS 2 Jazzy.

``diffdrive_ros.core`` is the numpy-only math (eqs. 1.1-2.14 of the lecture note: Phayuth,
*My Lecture Note: Mobile Robot*, 2023, with its errata; "the note" in the docstrings),
``diffdrive_ros.params`` the parameter tables, ``diffdrive_ros.bag`` reads and writes
rosbag2-compatible MCAP, ``diffdrive_ros.nodes`` holds the thin ROS nodes and
``diffdrive_ros.tools`` the command-line tools (replay, play, record, plot, demo).
"""

__version__ = '0.1.0'
