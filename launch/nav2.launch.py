r"""
Launch the simulated base in a map with Nav2 on it: one robot, or a fleet with one Nav2 each.

Usage on a ROS 2 Jazzy machine with Nav2 (every argument is in the table of docs/launch.md;
docs/nav2.md goes through it step by step)::

    ros2 launch diffdrive_ros nav2.launch.py rviz:=true
    ros2 launch diffdrive_ros nav2.launch.py localization:=amcl rviz:=true
    ros2 launch diffdrive_ros nav2.launch.py ekf:=true
    ros2 launch diffdrive_ros nav2.launch.py map:=maps/warehouse.yaml \
        robots:='robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: 3.0, y: 1.0, yaw: 0.0}'

The base runs in Nav2's frame layout (``footprint_frame_id: base_footprint``: ``odom ->
base_footprint`` every tick, ``base_footprint -> base_link`` on ``tf_static``), with
unprefixed frames on ``tf`` and ``tf_static`` relative to its namespace, as Nav2's cloned
multi-robot bringup lays robots out; every node started here has ``/tf`` and ``/tf_static``
remapped to them. Nav2 comes from nav2_bringup's own ``navigation_launch.py`` (and
``localization_launch.py``), included as its ``bringup_launch.py`` includes them: the
namespace pushed around the include and passed to it, with ``config/nav2_params.yaml``.

Who owns what:

- ``localization:=sim``: the base is ground-truth localisation, as nav2_loopback_sim: it loads
  ``map``, publishes it on ``map`` and publishes ``map -> odom``.
- ``localization:=amcl``: localization_launch.py's map_server serves ``map`` from the same file
  and AMCL publishes ``map -> odom``; the base publishes neither (``enable_map_tf: false``) and
  one robot takes its walls from map_server's topic (``map_topic: map``), so ``map`` has one
  publisher. A fleet keeps the file for its one shared world, published on the fleet's own
  ``map``, while each robot's map_server publishes ``<robot>/map`` for its AMCL.
- ``use_sim_time:=true``: the base owns the clock (``publish_clock: true``) and every other node
  follows it.

``robots:=`` (Nav2's form, or our list with the grid; :func:`diffdrive_ros.params.robots
.parse_robots`) starts one fleet_node for all of them and one Nav2 per robot namespace.

Nothing starts unless everything the arguments ask for is installed: nav2_bringup and Nav2's
servers always, AMCL and map_server with ``localization:=amcl``, robot_state_publisher and xacro
with ``description:=true``, rviz2 with ``rviz:=true``, robot_localization with ``ekf:=true``.
A missing one stops the launch at once with one line naming it.
"""

import os
from pathlib import Path
import tempfile
from typing import Optional, Sequence

from ament_index_python.packages import get_package_share_directory
from diffdrive_ros.messages.frames import push_namespace
from diffdrive_ros.params.fleet import fleet_layout
from diffdrive_ros.params.robots import parse_robots
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.tools.executables import AMCL, DESCRIPTION, EKF, NAV2, require, RVIZ
from launch import LaunchContext, LaunchDescription
from launch.actions import (DeclareLaunchArgument, GroupAction, IncludeLaunchDescription,
                            OpaqueFunction)
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import Command, FindExecutable, LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace, SetParameter, SetRemap
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'diffdrive_ros'
NAV2_BRINGUP = 'nav2_bringup'
#: What Nav2's launch files remap for a robot in a namespace (nav2_bringup's
#: cloned_multi_tb3_simulation_launch.py and tb3_simulation_launch.py): a tree per namespace.
TF_REMAPS = (('/tf', 'tf'), ('/tf_static', 'tf_static'))
#: The base parameters that give Nav2's frame layout (docs/nav2.md; nav2_decisions).
NAV2_FRAMES = {'footprint_frame_id': 'base_footprint', 'tf_topic': 'tf',
               'tf_frame_prefix_enable': False}
#: The IMU rate that ekf:=true turns on (Hz), and the EKF's parameters (config/ekf.yaml).
EKF_IMU_RATE = 50.0


def _true(context: LaunchContext, name: str) -> bool:
    return LaunchConfiguration(name).perform(context) == 'true'


def _robots(context: LaunchContext) -> tuple:
    """Return ``(names, poses)`` of ``robots:=`` (poses None for the layout), or ``([], None)``."""
    text = LaunchConfiguration('robots').perform(context)
    if not text.strip():
        return [], None
    try:
        names, poses = parse_robots(text)
        fleet_layout({'robots': names, 'initial_poses': poses or []})
    except (ParameterError, ValueError) as err:
        raise ValueError(f'nav2.launch.py: {err}') from None
    return names, poses


def _scoped(namespace: str, actions: list) -> GroupAction:
    """Group ``actions`` in the absolute ``namespace`` ('' for the root) with the tf remaps."""
    pushed = [PushRosNamespace('/' + namespace)] if namespace else []
    return GroupAction(pushed + [SetRemap(src=a, dst=b) for a, b in TF_REMAPS] + actions)


def _rviz_config(bringup: str, namespace: str) -> str:
    """
    Return the RViz config for a robot in ``namespace`` ('' for the root).

    At the root nav2_bringup's ``nav2_default_view.rviz``, whose topics are absolute (``/scan``,
    ``/plan``...). In a namespace its ``nav2_namespaced_view.rviz`` with ``<robot_namespace>``
    replaced by the namespace, written to a temporary file, as nav2_bringup's rviz_launch.py
    does with nav2_common's ReplaceString (and cloned_multi_tb3_simulation_launch.py asks
    for this view).
    """
    views = os.path.join(bringup, 'rviz')
    if not namespace:
        return os.path.join(views, 'nav2_default_view.rviz')
    try:
        text = Path(views, 'nav2_namespaced_view.rviz').read_text()
    except OSError as err:
        raise ValueError(f'nav2.launch.py: nothing started: rviz:=true in namespace '
                         f'/{namespace} needs nav2_namespaced_view.rviz of nav2_bringup: '
                         f'{err.strerror}: {err.filename} (or rviz:=false)') from None
    handle, path = tempfile.mkstemp(prefix=namespace.replace('/', '_') + '_', suffix='.rviz')
    with os.fdopen(handle, 'w') as out:
        out.write(text.replace('<robot_namespace>', '/' + namespace))
    return path


def _nav2(bringup: str, namespace: str, arguments: dict, amcl: bool, map_file: str,
          map_remap: str, pose: Optional[Sequence[float]]) -> GroupAction:
    """
    Include nav2_bringup's launch files for one robot namespace, as its bringup_launch.py does.

    The namespace is pushed around the includes and passed to them (RewrittenYaml's root_key),
    absolute: a Nav2 whose launch file pushes it again (PushROSNamespace inside) gets the same
    namespace, not ``/robot1/robot1``. The costmaps' observation sources are ``/scan`` in the
    parameter file, as Nav2's, remapped here to ``<ns>/scan``: a relative ``scan`` would be
    resolved by Jazzy's costmap in its own namespace, ``<ns>/local_costmap/scan`` (navigation2
    issue #5745), and rcl expands both sides of a rule in the node's namespace, so both are
    absolute.

    :param arguments: the arguments both of Nav2's files declare (use_sim_time, params_file...).
    :param map_remap: where the robot's ``map`` is when the base owns it in another namespace
        (a fleet's); '' for none. The rule's left side is absolute, ``<ns>/map``: the costmaps
        read that name (nav2_costmap_2d costmap_2d_ros.cpp: ``map_topic`` defaults to the parent
        namespace + ``/map``), and rcl matches a relative ``map`` in the costmap node's own
        namespace (``<ns>/global_costmap/map``), which would miss it.
    :param pose: the robot's start pose ``[x, y, yaw]`` when the launch knows it (robots:= in
        Nav2's form): AMCL starts there (its ``set_initial_pose`` and ``initial_pose.*``,
        nav2_amcl's amcl_node.cpp), so nobody has to give each robot a 2D Pose Estimate.
    """
    prefix = '/' + namespace if namespace else ''
    actions = [SetRemap(src=prefix + '/map', dst=map_remap)] if map_remap else []
    if namespace:  # the costmaps' /scan (config/nav2_params.yaml): this robot's scan
        actions.append(SetRemap(src='/scan', dst=prefix + '/scan'))
    common = {'namespace': prefix, **arguments}
    if amcl:
        start = [] if pose is None else [SetParameter(name='set_initial_pose', value=True)] + [
            SetParameter(name=f'initial_pose.{k}', value=float(v))
            for k, v in zip(('x', 'y', 'yaw'), pose)]
        actions.append(GroupAction(start + [IncludeLaunchDescription(  # scoped: AMCL's only
            PythonLaunchDescriptionSource(os.path.join(bringup, 'launch',
                                                       'localization_launch.py')),
            launch_arguments={**common, 'map': map_file}.items())]))
    actions.append(IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(bringup, 'launch', 'navigation_launch.py')),
        launch_arguments=common.items()))
    return _scoped(namespace, actions)


def launch_setup(context: LaunchContext) -> list:
    """
    Build the base (or fleet), the descriptions, RViz, the EKF and one Nav2 per namespace.

    First, before anything is built: everything the arguments ask for must be installed
    (:func:`diffdrive_ros.tools.executables.require`) and ``robots:=`` must parse; else one
    line says what is wrong and nothing starts.
    """
    amcl = LaunchConfiguration('localization').perform(context) == 'amcl'
    description, rviz = _true(context, 'description'), _true(context, 'rviz')
    ekf = _true(context, 'ekf')
    require('nav2.launch.py', NAV2 + (AMCL if amcl else ()) + (DESCRIPTION if description else ())
            + (RVIZ if rviz else ()) + (EKF if ekf else ()))
    robots, poses = _robots(context)
    share = get_package_share_directory(PACKAGE)
    bringup = get_package_share_directory(NAV2_BRINGUP)
    namespace = push_namespace(context.launch_configurations.get('ros_namespace', ''),
                               LaunchConfiguration('namespace').perform(context)).strip('/')
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    map_file = os.path.abspath(LaunchConfiguration('map').perform(context))
    sim = _true(context, 'use_sim_time')
    sim_time = {'use_sim_time': sim}
    # the base owns the clock with use_sim_time:=true; AMCL owns map -> odom with amcl
    base = {**NAV2_FRAMES, 'publish_clock': sim, 'enable_map_tf': not amcl}
    if ekf:  # robot_localization publishes odom -> base_footprint from odom and imu
        base.update({'enable_odom_tf': False, 'imu.rate': EKF_IMU_RATE})
    # the mode decides the base's map source, whatever params_file says (both set: refused)
    if amcl and not robots:  # one robot: map_server's map, so that map has one publisher
        base.update({'map_topic': 'map', 'map': ''})
    else:
        base.update({'map': map_file, 'map_topic': ''})
    arguments = {
        'use_sim_time': 'true' if sim else 'false',
        'params_file': os.path.abspath(LaunchConfiguration('nav2_params_file').perform(context)),
        'autostart': LaunchConfiguration('autostart').perform(context),
        'use_composition': 'False', 'use_respawn': 'False',
    }
    if robots:
        layout = {'initial_poses': poses} if poses else {}
        sim_node = Node(package=PACKAGE, executable='fleet_node', name='fleet_node',
                        output='screen', parameters=[params_file, base, {'robots': robots},
                                                     layout])
        fleet_map = '/' + '/'.join(p for p in (namespace, 'map') if p)
        spaces = ['/'.join(p for p in (namespace, r) if p) for r in robots]
        actions = [_scoped(namespace, [sim_node])]
    else:
        sim_node = Node(package=PACKAGE, executable='base_node', name='base_node',
                        output='screen', parameters=[params_file, base])
        fleet_map = ''
        spaces = [namespace]
        actions = []
    # a fleet's one map is on the fleet's namespace: each robot's Nav2 (and RViz) reads it there
    map_remap = fleet_map if robots and not amcl else ''
    for k, space in enumerate(spaces):
        here = [] if robots else [sim_node]
        if description:
            xacro_file = os.path.join(share, 'urdf', 'diffdrive.urdf.xacro')
            urdf = Command([FindExecutable(name='xacro'), ' ', xacro_file, ' prefix:=', '',
                            ' params_file:=', params_file])
            here.append(Node(
                package='robot_state_publisher', executable='robot_state_publisher',
                name='robot_state_publisher', output='screen',
                parameters=[{'robot_description': ParameterValue(urdf, value_type=str)},
                            sim_time]))
        if ekf:
            here.append(Node(
                package='robot_localization', executable='ekf_node', name='ekf_filter_node',
                output='screen', parameters=[os.path.join(share, 'config', 'ekf.yaml'),
                                             # Nav2's layout: odom's child is base_footprint
                                             {'base_link_frame': 'base_footprint'},
                                             sim_time]))
        if rviz:  # the view's map is <space>/map: the fleet's one map when the fleet owns it
            own_map = '/' + space + '/map' if space else '/map'
            here.append(Node(
                package='rviz2', executable='rviz2', name='rviz2', output='screen',
                arguments=['-d', _rviz_config(bringup, space)],
                parameters=[sim_time],
                remappings=[(own_map, map_remap or own_map), ('/goal_pose', 'goal_pose'),
                            ('/clicked_point', 'clicked_point'),
                            ('/initialpose', 'initialpose')]))
        actions.append(_scoped(space, here))
        pose = poses[3 * k:3 * k + 3] if robots and poses else None
        actions.append(_nav2(bringup, space, arguments, amcl, map_file, map_remap, pose))
    return [GroupAction(actions)]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; :func:`launch_setup` builds the nodes and includes Nav2."""
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument(
            'namespace', default_value='',
            description="The robot's namespace (Nav2's too); with robots:=, the fleet's, the "
                        "robots' namespaces are under it."),
        DeclareLaunchArgument(
            'robots', default_value='',
            description='Empty: one robot (base_node). Else a fleet_node and one Nav2 per '
                        "robot: Nav2's form 'robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={...}' "
                        'or a YAML list of names (placed in free space of the map).'),
        DeclareLaunchArgument(
            'localization', default_value='sim', choices=['sim', 'amcl'],
            description='sim: the base publishes map -> odom (ground truth); amcl: '
                        "nav2_bringup's localization launch (map_server and AMCL)."),
        DeclareLaunchArgument(
            'map', default_value=os.path.join(share, 'maps', 'room.yaml'),
            description='The map (a map_server YAML; relative to the working directory): the '
                        "base's walls and Nav2's map."),
        DeclareLaunchArgument(
            'params_file', default_value=os.path.join(share, 'config', 'base.yaml'),
            description='base_node (fleet_node) parameter file (also read by the description).'),
        DeclareLaunchArgument(
            'nav2_params_file', default_value=os.path.join(share, 'config', 'nav2_params.yaml'),
            description="Nav2's parameter file (params_file of nav2_bringup's launch files)."),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', choices=['true', 'false'],
            description='The base publishes /clock and every other node follows it.'),
        DeclareLaunchArgument(
            'autostart', default_value='true', choices=['true', 'false'],
            description="Nav2's lifecycle managers bring the servers up at once."),
        DeclareLaunchArgument(
            'description', default_value='true', choices=['true', 'false'],
            description='Start a robot_state_publisher per robot (urdf/diffdrive.urdf.xacro).'),
        DeclareLaunchArgument(
            'rviz', default_value='false', choices=['true', 'false'],
            description="Start RViz with nav2_bringup's view, one per robot (in a namespace its "
                        'nav2_namespaced_view.rviz for that namespace).'),
        DeclareLaunchArgument(
            'ekf', default_value='false', choices=['true', 'false'],
            description='robot_localization fuses odom and imu (config/ekf.yaml) and publishes '
                        'odom -> base_footprint; the base turns its own off and its IMU on.'),
        OpaqueFunction(function=launch_setup),
    ])
