# base_node with the Lagrangian dynamics of the lecture note (ch. 2, eqs. 2.13-2.14 with errata):
# a 12 kg base whose wheel torques are limited, so a teleop step in cmd_vel becomes a
# torque-limited ramp instead of a jump. Odometry comes from the wheel encoders; ground_truth
# carries the true motion.
# Run: base_node --ros-args --params-file config/dynamic.yaml
/**:
  ros__parameters:
    model: dynamic                      # read-only
    wheel_radius: 0.05                  # m
    wheel_separation: 0.30              # m
    mass: 12.0                          # kg
    inertia: 0.4                        # kg m^2 about the centre
    max_wheel_torque: 0.6               # N m per wheel: at most 2 * 0.6 / (12 * 0.05) = 2 m/s^2
    wheel_friction: 0.005               # N m s/rad (viscous, the P term of eq. 2.1)
    velocity_time_constant: 0.1         # s
    max_wheel_speed: 30.0               # rad/s
    cmd_vel_timeout: 0.5                # s
    integration_method: trapezoidal
    # Realism, all seeded (seed is read-only): a little slip and encoder noise.
    left_wheel_slip: 0.0
    right_wheel_slip: 0.0
    encoder_noise_stddev: 0.0           # rad
    seed: 0
