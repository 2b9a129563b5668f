# trajectory_node on a circle of radius 1 m at 0.25 rad/s (v = R Omega = 0.25 m/s), feedback on.
# Run: trajectory_node --ros-args --params-file config/circle.yaml
trajectory_node:
  ros__parameters:
    trajectory: circle
    circle:
      centre: [0.0, 1.0]      # m; with start_angle -pi/2 the circle starts at the origin
      radius: 1.0             # m
      angular_rate: 0.25      # rad/s
      direction: ccw          # ccw | cw (for cw start at the origin: centre [0, -1], start_angle pi/2)
      start_angle: -1.5707963267948966   # rad, polar angle of the first point about the centre
    loop: true
    start_delay: 1.0
    mode: feedback
    rate: 50.0
