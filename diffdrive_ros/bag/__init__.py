"""rosbag2-compatible MCAP reading and writing; knows nothing of kinematics."""
