# Parameters of base_node: a small indoor differential-drive robot (about 10 kg, 10 cm wheels).
# Run: base_node --ros-args --params-file config/base.yaml
# Every name, range and meaning is declared once in diffdrive_ros/params/base.py (BASE_PARAMS);
# docs/parameters.md has the table.
/**:
  ros__parameters:
    # Geometry (eqs. 1.5-1.6)
    wheel_radius: 0.05                  # m
    wheel_separation: 0.30              # m, between the wheel contact points
    wheel_separation_multiplier: 1.0
    left_wheel_radius_multiplier: 1.0
    right_wheel_radius_multiplier: 1.0

    # Loop
    publish_rate: 50.0                  # Hz, read-only
    integration_method: trapezoidal     # euler | trapezoidal | exact
    cmd_vel_timeout: 0.5                # s; 0 disables the timeout
    cmd_vel_type: auto                  # auto | twist | twist_stamped, read-only

    # Limits: wheels and body (diff_drive_controller names)
    max_wheel_speed: 20.0               # rad/s (1 m/s rim speed)
    linear:
      x:
        max_velocity: 1.0               # m/s
        max_acceleration: 1.0           # m/s^2
        max_deceleration: 2.0           # m/s^2
    angular:
      z:
        max_velocity: 3.0               # rad/s
        max_acceleration: 3.0           # rad/s^2
        max_deceleration: 6.0           # rad/s^2

    # Frames and joints
    odom_frame_id: odom
    base_frame_id: base_link
    tf_frame_prefix_enable: true
    tf_frame_prefix: ''                 # empty: the node namespace (robot1/ under /robot1)
    enable_odom_tf: true
    left_wheel_joint: left_wheel_joint
    right_wheel_joint: right_wheel_joint
    pose_covariance_diagonal: [0.001, 0.001, 0.001, 0.001, 0.001, 0.01]
    twist_covariance_diagonal: [0.001, 0.001, 0.001, 0.001, 0.001, 0.01]
    initial_pose: [0.0, 0.0, 0.0]       # x m, y m, yaw rad

    # Dynamics and realism (off: the kinematic model)
    model: kinematic                    # kinematic | dynamic, read-only
    mass: 10.0                          # kg
    inertia: 0.5                        # kg m^2
    max_wheel_torque: 2.0               # N m
    wheel_friction: 0.0                 # N m s/rad
    left_wheel_slip: 0.0
    right_wheel_slip: 0.0
    encoder_noise_stddev: 0.0           # rad
    true_wheel_radius: .nan             # m; NaN: as believed
    true_wheel_separation: .nan         # m; NaN: as believed
    seed: 0
