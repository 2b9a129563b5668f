"""
Launch the simulated base, its trajectory node, its robot description and RViz (ROS 2 Jazzy).

Usage on a ROS 2 Jazzy machine (every argument is in the table of docs/launch.md)::

    ros2 launch diffdrive_ros sim.launch.py
    ros2 launch diffdrive_ros sim.launch.py rviz:=true
    ros2 launch diffdrive_ros sim.launch.py namespace:=robot1 trajectory:=circle
    ros2 launch diffdrive_ros sim.launch.py trajectory:=none use_sim_time:=true
    ros2 launch diffdrive_ros sim.launch.py map:=maps/warehouse.yaml trajectory:=none

Nothing starts unless every executable the arguments ask for is installed: without
robot_state_publisher the launch stops at once with one line saying so (``description:=false``
runs without the description), and the same for rviz2 with ``rviz:=true``.

Everything starts in ``namespace`` (PushRosNamespace, so a parent launch file's namespace
applies too). Frames follow base_node's rule: under ``/robot1`` the base publishes
``robot1/odom -> robot1/base_link``, trajectory_node uses ``robot1/odom``, the description's
links are ``robot1/...`` (xacro ``prefix:=robot1/``) and RViz's fixed frame is ``robot1/odom``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from diffdrive_ros.messages.frames import push_namespace, resolve_frame_prefix
from diffdrive_ros.tools.executables import DESCRIPTION, require, RVIZ
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, OpaqueFunction
from launch.substitutions import Command, FindExecutable, LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'diffdrive_ros'
SHAPES = ('line', 'circle', 'figure_eight', 'sine', 'waypoints')


def _true(context: LaunchContext, name: str) -> bool:
    return LaunchConfiguration(name).perform(context) == 'true'


def launch_setup(context: LaunchContext) -> list:
    """
    Build the nodes once the arguments are known (the frame prefix is computed from them).

    First check that robot_state_publisher and xacro (``description:=true``) and rviz2
    (``rviz:=true``) are installed: if one is not, nothing starts, and the one-line error says
    which and the argument that does without it.
    """
    require('sim.launch.py', (DESCRIPTION if _true(context, 'description') else ())
            + (RVIZ if _true(context, 'rviz') else ()))
    share = get_package_share_directory(PACKAGE)
    namespace = LaunchConfiguration('namespace').perform(context)
    prefix = resolve_frame_prefix('', push_namespace(
        context.launch_configurations.get('ros_namespace', ''), namespace))
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    sim_time = {'use_sim_time': _true(context, 'use_sim_time')}
    map_file = LaunchConfiguration('map').perform(context)
    world = [{'map': os.path.abspath(map_file)}] if map_file else []  # '': params_file decides
    actions = [
        PushRosNamespace(namespace),
        Node(package=PACKAGE, executable='base_node', name='base_node', output='screen',
             parameters=[params_file, sim_time, *world]),
    ]
    trajectory = LaunchConfiguration('trajectory').perform(context)
    if trajectory != 'none':
        params = [os.path.abspath(LaunchConfiguration('trajectory_params_file').perform(context))]
        if trajectory != 'file':
            params.append({'trajectory': trajectory})
        actions.append(Node(
            package=PACKAGE, executable='trajectory_node', name='trajectory_node',
            output='screen', parameters=[*params, sim_time]))
    if _true(context, 'description'):
        xacro_file = os.path.join(share, 'urdf', 'diffdrive.urdf.xacro')
        description = Command([
            FindExecutable(name='xacro'), ' ', xacro_file, ' prefix:=', prefix,
            ' params_file:=', params_file])
        actions.append(Node(
            package='robot_state_publisher', executable='robot_state_publisher',
            name='robot_state_publisher', output='screen',
            parameters=[{'robot_description': ParameterValue(description, value_type=str)},
                        sim_time]))
    if _true(context, 'rviz'):
        actions.append(Node(
            package='rviz2', executable='rviz2', name='rviz2', output='screen',
            arguments=['-d', os.path.join(share, 'rviz', 'diffdrive.rviz'),
                       '-f', prefix + 'odom'],
            parameters=[sim_time]))
    return [GroupAction(actions)]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; the nodes are built by :func:`launch_setup`."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='Namespace of every node; frames get its prefix (robot1/odom).'),
        DeclareLaunchArgument(
            'params_file', default_value=os.path.join(config, 'base.yaml'),
            description='base_node parameter file (also read by the robot description).'),
        DeclareLaunchArgument(
            'trajectory_params_file', default_value=os.path.join(config, 'figure_eight.yaml'),
            description='trajectory_node parameter file.'),
        DeclareLaunchArgument(
            'trajectory', default_value='file', choices=['none', 'file', *SHAPES],
            description='none: no trajectory_node; file: the shape in trajectory_params_file; '
                        'or a shape name.'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', choices=['true', 'false'],
            description='Follow /clock (every node).'),
        DeclareLaunchArgument(
            'description', default_value='true', choices=['true', 'false'],
            description='Start robot_state_publisher with urdf/diffdrive.urdf.xacro.'),
        DeclareLaunchArgument(
            'rviz', default_value='false', choices=['true', 'false'],
            description='Start RViz with rviz/diffdrive.rviz.'),
        DeclareLaunchArgument(
            'map', default_value='',
            description="base_node's map (a map_server YAML; relative to the working "
                        "directory); empty: params_file's map, none by default."),
        OpaqueFunction(function=launch_setup),
    ])
