<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>diffdrive_ros</name>
  <version>0.1.0</version>
  <description>
    A simulated differential-drive base for ROS 2 Jazzy: exact kinematics, trapezoidal odometry,
    optional Lagrangian dynamics, trajectory tracking and rosbag2-compatible MCAP replay.
  </description>
  <maintainer email="maintainers@users.noreply.github.com">diffdrive_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- The world: Pillow reads PNG maps (PGM maps need nothing more). The laser's ray caster
       and the contact kernels run compiled with numba where it imports (rosdep's
       python3-numba, or pip install numba; docs/world.md) and in numpy otherwise, with the
       same results: declared so that a colcon user gets the fast engines, never required. -->
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- The bag tools also need the mcap Python package (PyPI: pip install mcap), which has no
       rosdep key; rosbag2's MCAP plugin is not needed. -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Only for the launch files (ros2 launch); the executables do not need them. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>xacro</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <!-- Optional: /tf is published only where tf2_msgs is importable. -->
  <exec_depend>tf2_msgs</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>urdfdom_py</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
