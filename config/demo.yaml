# Overrides for `make demo` (diffdrive_ros/tools/demo.py), applied on top of
# config/base.yaml (base_node) and config/figure_eight.yaml (trajectory_node):
#   base_node --ros-args --params-file config/base.yaml --params-file config/demo.yaml
#   trajectory_node --ros-args --params-file config/figure_eight.yaml \
#       --params-file config/demo.yaml -r odom:=ground_truth
# A figure-eight with feedback, the base starting 0.3 m off the reference's start (and facing
# 45 degrees away from it), and wheels 3% larger than the odometry believes, so there is
# something for the feedback to correct.
base_node:
  ros__parameters:
    initial_pose: [0.0, -0.3, 0.0]      # x m, y m, yaw rad; the reference starts at (0, 0)
    wheel_radius: 0.05                  # m, what odometry and inverse kinematics use
    true_wheel_radius: 0.0515           # m, the body's real wheels: 3% larger
trajectory_node:
  ros__parameters:
    trajectory: figure_eight
    mode: feedback
    figure_eight:
      size: 1.0                         # m
      period: 20.0                      # s, one lap: what the demo records
    start_delay: 0.0                    # s
    loop: true
