# trajectory_node on a figure-eight (the lemniscate of Gerono), feedback on.
# Run: trajectory_node --ros-args --params-file config/figure_eight.yaml
#      (with base_node, whose odometry then traces the eight).
# Every name, range and meaning is declared once in diffdrive_ros/params/trajectory.py
# (TRAJECTORY_PARAMS); docs/parameters.md has the table.
trajectory_node:
  ros__parameters:
    trajectory: figure_eight
    figure_eight:
      size: 1.0               # m: x = a sin(wt) in [-1, 1], y = a sin(wt) cos(wt) in [-0.5, 0.5]
      period: 30.0            # s for one eight; path speed 0.14 .. 0.30 m/s
    # The eight leaves its crossing point heading +45 degrees; turning the shape frame by
    # -45 degrees makes it start at the origin heading +x, where base_node starts.
    offset: [0.0, 0.0, -0.7853981633974483]   # x m, y m, yaw rad
    loop: true
    reverse: false
    start_delay: 1.0          # s
    mode: feedback            # feedforward | feedback
    gains:
      k_x: 2.0                # 1/s
      k_y: 16.0               # 1/m^2
      k_theta: 8.0            # 1/m (2 sqrt(k_y): critically damped)
    odom_timeout: 0.5         # s
    rate: 50.0                # Hz, read-only
    frame_id: odom
    base_frame_id: base_link
    tf_frame_prefix_enable: true
    tf_frame_prefix: ''       # empty: the node namespace, as base_node (robot1/odom under /robot1)
    cmd_vel_type: twist       # twist | twist_stamped, read-only
    path_points: 500
