# Overrides for `make demo` (diffdrive_ros/tools/demo.py), applied on top of
# config/base.yaml (base_node) and config/figure_eight.yaml (trajectory_node):
#   base_node --ros-args --params-file config/base.yaml --params-file config/demo.yaml
#   trajectory_node --ros-args --params-file config/figure_eight.yaml \
#       --params-file config/demo.yaml -r odom:=ground_truth
# A figure-eight with feedback, the base starting 0.3 m to the right of the reference's start,
# and wheels 3% larger than the odometry believes, so there is something for the feedback to
# correct. The feedback closes on ground_truth (the remap above; see tools/demo.py for why).
base_node:
  ros__parameters:
    # x m, y m, yaw rad: 0.3 m to the right of the reference's start (the origin, heading +x)
    initial_pose: [0.0, -0.3, 0.0]
    wheel_radius: 0.05                  # m, what odometry and inverse kinematics use
    true_wheel_radius: 0.0515           # m, the body's real wheels: 3% larger
trajectory_node:
  ros__parameters:
    trajectory: figure_eight
    mode: feedback
    figure_eight:
      period: 20.0                      # s, one lap: what the demo records
    # The reference waits at its start this long, so every process has discovered the others
    # before it moves (DDS discovery of a new process takes a second or two on a busy machine).
    start_delay: 3.0                    # s
