# robot_localization fusing the base's wheel odometry and its IMU (the docs' Nav2 page, step 3).
#
# One file for both nodes (each reads its own section):
#   ros2 run diffdrive_ros base_node --ros-args --params-file config/ekf.yaml
#   ros2 run robot_localization ekf_node --ros-args --params-file config/ekf.yaml
#
# The base publishes odom (nav_msgs/Odometry, twist in base_link) and imu (sensor_msgs/Imu in
# imu_link, base_link -> imu_link on /tf_static) from the true body; the EKF owns
# odom -> base_link, so the base's own transform is off (enable_odom_tf: false). Slip or a
# miscalibrated wheel shows as a difference between odom's yaw rate and the gyro's, which the
# filter weighs by the covariances both messages carry.
#
# The ekf_filter_node section follows robot_localization's own template (ekf.yaml in the params
# folder of cra-ros-pkg/robot_localization, jazzy-devel): the 15-element *_config vectors are
# x, y, z, roll, pitch, yaw, vx, vy, vz, vroll, vpitch, vyaw, ax, ay, az. robot_localization is
# not installable on the machine this was written on: test/params/test_imu.py checks the names,
# topics and frames against the base's parameters, not a running filter.
base_node:
  ros__parameters:
    enable_odom_tf: false         # the EKF publishes odom -> base_link
    imu.rate: 50.0
    imu.frame_id: imu_link
    # at the centre: robot_localization takes ax as base_link's own (it rotates the IMU's
    # acceleration into base_link, and an offset x would add -omega^2 x to it); ay is not
    # fused, as its motion model has no centripetal v omega (cra-ros-pkg/robot_localization#494)
    imu.mount: [0.0, 0.0, 0.0]
    imu.orientation: true
    imu.gyro_noise: 0.005         # rad/s, white, per sample
    imu.gyro_bias: 0.002          # rad/s, turn-on
    imu.gyro_bias_walk: 0.0005    # rad/s per sqrt(s)
    imu.accel_noise: 0.05         # m/s^2
    imu.accel_bias: 0.02
    imu.accel_bias_walk: 0.001
    left_wheel_slip: 0.02         # something for the fusion to correct

ekf_filter_node:
  ros__parameters:
    frequency: 50.0
    sensor_timeout: 0.1
    two_d_mode: true              # a planar base: z, roll, pitch and their rates are zeroed
    publish_tf: true              # odom -> base_link (the base's is off, above)
    map_frame: map
    odom_frame: odom
    base_link_frame: base_link
    world_frame: odom             # continuous data only (wheels, IMU): the odom frame
    odom0: odom
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  false, false,   # vx
                   false, false, true,    # vyaw
                   false, false, false]
    odom0_differential: false
    odom0_relative: false
    odom0_queue_size: 10
    imu0: imu
    imu0_config: [false, false, false,
                  false, false, false,
                  false, false, false,
                  false, false, true,     # vyaw (the gyro)
                  true,  false, false]    # ax (the specific force on x)
    imu0_differential: false
    imu0_relative: false
    imu0_queue_size: 10
    # the base's accelerometer reads +g on z at rest (REP 145): remove it (the orientation,
    # roll = pitch = 0, tells the filter where "up" is)
    imu0_remove_gravitational_acceleration: true
    gravitational_acceleration: 9.80665   # the base's g (diffdrive_ros.core.imu)
