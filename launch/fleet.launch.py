"""
Launch fleet_node (N simulated bases in one process) and a robot description per robot.

Usage on a ROS 2 Jazzy machine (every argument is in the table of docs/launch.md)::

    ros2 launch diffdrive_ros fleet.launch.py
    ros2 launch diffdrive_ros fleet.launch.py robots:='[a, b]' initial_poses:='[0, 0, 0, 0, 2, 0]'
    ros2 launch diffdrive_ros fleet.launch.py robots:='[r0, r1, r2, r3, r4]' layout_spacing:=2.0
    ros2 launch diffdrive_ros fleet.launch.py \
        robots:='robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: -1.0, y: 1.0, yaw: 1.57}'
    ros2 launch diffdrive_ros fleet.launch.py robots:="[$(seq -s, -f 'r%g' 1 1000)]" workers:=2 \
        description:=false

fleet_node gives each robot in ``robots`` a namespace under its own (``/robot1/odom``,
``/robot1/cmd_vel``...) and base_node's frame prefix (``robot1/odom -> robot1/base_link``), and
publishes every robot's transform in one ``/tf`` message. With ``description:=true`` each
robot gets a robot_state_publisher in its namespace, fed by its ``joint_states``, with the
xacro ``prefix`` that matches those frames.

``robots`` also takes Nav2's form, names with their poses, as Nav2's cloned multi-robot
bringup writes it (:func:`diffdrive_ros.params.robots.parse_robots`); ``initial_poses`` must
then stay empty. Robots listed without ``initial_poses`` stand on fleet_node's grid,
``layout_spacing`` apart;
poses that are given win, and a wrong count stops the launch before anything starts. So does
a missing robot_state_publisher or xacro with ``description:=true`` (one line naming it;
``description:=false`` runs without the descriptions).

``map:=FILE`` (a map_server YAML) gives the fleet one world: the map, collisions between the
robots and with the walls, scans, ``map -> odom``. It needs ``workers:=1``: robots in different
processes would each have a world of their own and pass through each other, so the launch
stops with one line instead. With ``map:=`` and no ``initial_poses``, fleet_node places the
robots in free space of the map itself (``docs/world.md``), rather than on the grid from (0, 0).

``workers:=K`` splits the one robot list over K ``fleet_node`` processes (``fleet_node_1`` ..
``fleet_node_K``, contiguous parts, :func:`diffdrive_ros.params.fleet.split_fleet`) where one
process cannot hold the rate: every robot keeps its topics, its frames, its pose (laid out on
the whole list) and its noise seed; each process publishes its own ``/tf`` message.
"""

import os

from ament_index_python.packages import get_package_share_directory
from diffdrive_ros.messages.frames import push_namespace, resolve_frame_prefix
from diffdrive_ros.params.fleet import fleet_layout, split_fleet
from diffdrive_ros.params.robots import parse_robots
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.tools.executables import DESCRIPTION, require
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, OpaqueFunction
from launch.substitutions import Command, FindExecutable, LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue
import yaml

PACKAGE = 'diffdrive_ros'


def _list(context: LaunchContext, name: str, kind: type, empty: bool = False) -> list:
    """Return a YAML list launch argument as a list of ``kind`` (``[]`` only if ``empty``)."""
    text = LaunchConfiguration(name).perform(context)
    value = yaml.safe_load(text)
    if not isinstance(value, list) or not (value or empty):
        raise ValueError(f"launch argument {name}:='{text}' is not a YAML list, e.g. [a, b]")
    return [kind(v) for v in value]


def launch_setup(context: LaunchContext) -> list:
    """
    Build fleet_node and one robot_state_publisher per robot once the arguments are known.

    Before anything starts: the robots are placed by fleet_node's own rule
    (:func:`diffdrive_ros.params.fleet.fleet_layout`: the poses given, or none for the grid
    ``layout_spacing`` apart) and fleet_node is given the result, so a wrong pose count stops
    the launch with fleet_node's one line; with ``description:=true`` robot_state_publisher
    and xacro must be installed (one line naming the missing one and ``description:=false``).
    """
    description = LaunchConfiguration('description').perform(context) == 'true'
    require('fleet.launch.py', DESCRIPTION if description else ())
    share = get_package_share_directory(PACKAGE)
    namespace = LaunchConfiguration('namespace').perform(context)
    fleet_ns = push_namespace(context.launch_configurations.get('ros_namespace', ''), namespace)
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    given = _list(context, 'initial_poses', float, True)
    try:
        robots, nav2_poses = parse_robots(LaunchConfiguration('robots').perform(context))
        if nav2_poses is not None:
            if given:
                raise ValueError("robots:= in Nav2's form gives the poses: leave "
                                 'initial_poses:=[] empty')
            given = nav2_poses
        spacing = float(LaunchConfiguration('layout_spacing').perform(context))
        _, poses = fleet_layout({'robots': robots, 'initial_poses': given,
                                 'layout_spacing': spacing})
        workers = int(LaunchConfiguration('workers').perform(context))
        parts = split_fleet(robots, poses, workers)
    except (ParameterError, ValueError) as err:
        raise ValueError(f'fleet.launch.py: {err}') from None
    map_file = LaunchConfiguration('map').perform(context)
    if map_file and workers > 1:
        raise ValueError(f'fleet.launch.py: map:={map_file} needs workers:=1 (robots in '
                         f'different processes would not collide: each would have its own '
                         f'world), got workers:={workers}')
    world = [{'map': os.path.abspath(map_file)}] if map_file else []  # '': params_file decides
    sim_time = {'use_sim_time': LaunchConfiguration('use_sim_time').perform(context) == 'true'}
    actions = [PushRosNamespace(namespace)]
    for k, (names, part) in enumerate(parts, start=1):
        # with map:= and no initial_poses, fleet_node places the robots in free space itself,
        # layout_spacing apart
        layout = {'layout_spacing': spacing} if map_file and not given \
            else {'initial_poses': part.ravel().tolist()}
        actions.append(Node(
            package=PACKAGE, executable='fleet_node',
            name='fleet_node' if workers == 1 else f'fleet_node_{k}', output='screen',
            parameters=[params_file, {'robots': names, **layout}, sim_time] + world))
    if description:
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
            description="Robot names (a YAML list), or Nav2's form with poses: "
                        "'robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: -1.0, y: 1.0}'; each "
                        'robot is a namespace and a frame prefix.'),
        DeclareLaunchArgument(
            'initial_poses', default_value='[]',
            description='x, y, yaw per robot (a YAML list, 3 values per robot); [] for a grid '
                        'layout_spacing apart.'),
        DeclareLaunchArgument(
            'layout_spacing', default_value='1.0',
            description='Distance between neighbours of the grid when initial_poses is [] (m).'),
        DeclareLaunchArgument(
            'workers', default_value='1',
            description='fleet_node processes sharing the robots (contiguous parts of robots).'),
        DeclareLaunchArgument(
            'map', default_value='',
            description="The fleet's map (a map_server YAML; relative to the working "
                        "directory), shared by every robot; empty: params_file's map, none by "
                        'default. Needs workers:=1.'),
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
