"""
Message encoding, ROS-free: what the nodes and replay publish, labelled and encoded once.

:mod:`.frames` (frame ids, joint names, covariances from parameters), :mod:`.outputs` (Odometry,
JointState and TFMessage encoded as CDR with numpy, for one robot or a fleet) and
:mod:`.fields` (stamps and yaw written into pre-built messages). Nothing here imports rclpy or a
message package; the nodes and replay both use it.
"""
