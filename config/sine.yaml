# trajectory_node on a sine wave y = 0.3 sin(2 pi x / 3), x' = 0.2 m/s, for two wavelengths.
# Run: trajectory_node --ros-args --params-file config/sine.yaml
trajectory_node:
  ros__parameters:
    trajectory: sine
    sine:
      amplitude: 0.3          # m
      wavelength: 3.0         # m
      speed: 0.2              # m/s along x
    # The sine leaves the origin at atan(2 pi A / lambda) = 32 degrees; turn it to start along +x.
    offset: [0.0, 0.0, -0.5609821161086238]
    loop: true
    start_delay: 1.0
    mode: feedback
    rate: 50.0
