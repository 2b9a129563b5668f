# trajectory_node on a C2 cubic spline through waypoints, at 0.2 m/s with smooth start and stop.
# Run: trajectory_node --ros-args --params-file config/waypoints.yaml
# A nav_msgs/Path published on `path` replaces these waypoints at run time.
trajectory_node:
  ros__parameters:
    trajectory: waypoints
    waypoints:
      # x0, y0, x1, y1, ... (m); the first point is where base_node starts
      points: [0.0, 0.0, 1.0, 0.0, 2.0, 1.0, 2.0, 2.0, 1.0, 2.5, 0.0, 2.0]
      speed: 0.2              # m/s cruise
      ramp_time: 2.0          # s from rest to cruise speed, and back to rest
    loop: false               # stop at the last point
    start_delay: 1.0
    mode: feedback
    rate: 50.0
