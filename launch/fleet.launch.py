"""
Launch fleet_node (N simulated bases in one process) and a robot description per robot.

Usage on a ROS 2 Jazzy machine (every argument is in the README's launch table)::

    ros2 launch diffdrive_ros fleet.launch.py
    ros2 launch diffdrive_ros fleet.launch.py robots:='[a, b]' initial_poses:='[0, 0, 0, 0, 2, 0]'

fleet_node gives each robot in ``robots`` a namespace under its own (``/robot1/odom``,
``/robot1/cmd_vel``...) and base_node's frame prefix (``robot1/odom -> robot1/base_link``), and
publishes every robot's transform in one ``/tf`` message. With ``description:=true`` each
robot gets a robot_state_publisher in its namespace, fed by its ``joint_states``, with the
xacro ``prefix`` that matches those frames.
"""

import os

from ament_index_python.packages import get_package_share_directory
from diffdrive_ros.messages.frames import push_namespace, resolve_frame_prefix
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, OpaqueFunction
from launch.substitutions import Command, FindExecutable, LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue
import yaml

PACKAGE = 'diffdrive_ros'


def _list(context: LaunchContext, name: str, kind: type) -> list:
    """Return a YAML list launch argument as a list of ``kind``."""
    text = LaunchConfiguration(name).perform(context)
    value = yaml.safe_load(text)
    if not isinstance(value, list) or not value:
        raise ValueError(f"launch argument {name}:='{text}' is not a YAML list, e.g. [a, b]")
    return [kind(v) for v in value]


def launch_setup(context: LaunchContext) -> list:
    """Build fleet_node and one robot_state_publisher per robot once the arguments are known."""
    share = get_package_share_directory(PACKAGE)
    namespace = LaunchConfiguration('namespace').perform(context)
    fleet_ns = push_namespace(context.launch_configurations.get('ros_namespace', ''), namespace)
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    robots = _list(context, 'robots', str)
    sim_time = {'use_sim_time': LaunchConfiguration('use_sim_time').perform(context) == 'true'}
    actions = [
        PushRosNamespace(namespace),
        Node(package=PACKAGE, executable='fleet_node', name='fleet_node', output='screen',
             parameters=[params_file, {
                 'robots': robots,
                 'initial_poses': _list(context, 'initial_poses', float),
             }, sim_time]),
    ]
    if LaunchConfiguration('description').perform(context) == 'true':
        xacro_file = os.path.join(share, 'urdf', 'diffdrive.urdf.xacro')
        for robot in robots:
            prefix = resolve_frame_prefix('', push_namespace(fleet_ns, robot))
            description = Command([
                FindExecutable(name='xacro'), ' ', xacro_file, ' prefix:=', prefix,
                ' params_file:=', params_file])
            actions.append(GroupAction([
                PushRosNamespace(robot),
                Node(package='robot_state_publisher', executable='robot_state_publisher',
                     name='robot_state_publisher', output='screen', parameters=[
                         {'robot_description': ParameterValue(description, value_type=str)},
                         sim_time]),
            ]))
    return [GroupAction(actions)]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; the nodes are built by :func:`launch_setup`."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description="fleet_node's namespace; the robots' namespaces are under it."),
        DeclareLaunchArgument(
            'robots', default_value='[robot1, robot2, robot3]',
            description='Robot names (a YAML list); each is a namespace and a frame prefix.'),
        DeclareLaunchArgument(
            'initial_poses', default_value='[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0]',
            description='x, y, yaw per robot (a YAML list, 3 values per robot).'),
        DeclareLaunchArgument(
            'params_file', default_value=os.path.join(config, 'base.yaml'),
            description='base_node parameters, applied to every robot (and the descriptions).'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', choices=['true', 'false'],
            description='Follow /clock (every node).'),
        DeclareLaunchArgument(
            'description', default_value='true', choices=['true', 'false'],
            description='Start a robot_state_publisher per robot (urdf/diffdrive.urdf.xacro).'),
        OpaqueFunction(function=launch_setup),
    ])
