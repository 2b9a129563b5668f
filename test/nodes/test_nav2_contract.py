"""
Nav2's contract, point by point, for ``base_node`` and ``fleet_node`` (issue 27, section 1).

Nav2 is not on PyPI, so it cannot run here: a probe node subscribes, calls and publishes as the
Nav2 source cited in each test does (ros-navigation/navigation2, branches jazzy and main;
ros2/geometry2 for tf2_ros), with the same QoS profiles, topic and service names. Everything
runs in-process on the test's private context. The commands (``cmd_vel_type: auto`` following
Jazzy's Twist and Kilted's TwistStamped) are tested where they were already:
``test_base_node.py`` and ``test_fleet_node.py``.
"""

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Set, Tuple

from diffdrive_ros.core.geometry import yaw_to_quaternion
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from helpers import spin_until
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.srv import GetMap
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data,
                       qos_profile_system_default, QoSProfile, ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

MAPS = Path(__file__).resolve().parents[2] / 'maps'
ROOM = str(MAPS / 'room.yaml')
NS = 1_000_000_000
pytestmark = pytest.mark.ros

#: Nav2's map subscription: nav2_costmap_2d plugins/static_layer.cpp (``map_subscribe_
#: transient_local``: ``rclcpp::QoS(rclcpp::KeepLast(1)).transient_local().reliable()``), the
#: profile nav2_map_server map_server.cpp publishes with.
MAP_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The obstacle layer's scan subscription: nav2_costmap_2d plugins/obstacle_layer.cpp,
#: ``rmw_qos_profile_sensor_data`` with ``depth = 50``.
OBSTACLE_LAYER_QOS = QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST,
                                reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE)
#: tf2_ros include/tf2_ros/qos.hpp: DynamicListenerQoS is ``rclcpp::QoS(100)``.
DYNAMIC_LISTENER_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.VOLATILE)
#: tf2_ros include/tf2_ros/qos.hpp: StaticListenerQoS is ``rclcpp::QoS(100)``,
#: ``transient_local()``.
STATIC_LISTENER_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The topics whose stamps must follow ``/clock`` (the IMU helper adds ``imu`` here).
CLOCKED_TOPICS: Tuple[Tuple[str, Any], ...] = (('scan', LaserScan), ('odom', Odometry))
Pair = Tuple[str, str]


def _node(kind: str, context: Any, params: Sequence[Parameter], namespace: str = '/',
          robots: Sequence[str] = ('r1',), cli_args: Optional[List[str]] = None) -> Any:
    """Start base_node, or a fleet_node of ``robots``, with ``params``."""
    if kind == 'base':
        return BaseNode(context=context, namespace=namespace, parameter_overrides=list(params),
                        cli_args=cli_args)
    return FleetNode(context=context, namespace=namespace, cli_args=cli_args,
                     parameter_overrides=[Parameter('robots', value=list(robots)), *params])


def _robot_topic(kind: str, name: str) -> str:
    """Return the absolute topic of robot r1's ``name``: /name (base), /r1/name (fleet)."""
    return f'/{name}' if kind == 'base' else f'/r1/{name}'


@contextmanager
def _spinning(executor: Any, *nodes: Any) -> Iterator[None]:
    for node in nodes:
        executor.add_node(node)
    try:
        yield
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


def _pairs(msg: Any) -> List[Pair]:
    return [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]


def _stamp(header: Any) -> int:
    return header.stamp.sec * NS + header.stamp.nanosec


def _initialpose(x: float, y: float, yaw: float) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'map'
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    _, _, qz, qw = (float(c) for c in yaw_to_quaternion(yaw))
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, qw
    return msg


# -- QoS -------------------------------------------------------------------------------------


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_nav2s_exact_profiles_receive_map_scan_odom_tf_and_tf_static(
        context: Any, executor: Any, tf2_msgs: Any, kind: str) -> None:
    """
    A probe with Nav2's QoS profiles, joined after the node published, gets every message.

    ``map``: nav2_costmap_2d plugins/static_layer.cpp (reliable, transient local, keep-last 1),
    subscribed after the map went out; ``scan``: SensorDataQoS (nav2_amcl src/amcl_node.cpp)
    and the obstacle layer's depth 50 (nav2_costmap_2d plugins/obstacle_layer.cpp); ``odom``:
    SystemDefaultsQoS (nav2_util odometry_utils.cpp, OdomSmoother); ``/tf`` and
    ``/tf_static``: tf2_ros include/tf2_ros/qos.hpp DynamicListenerQoS and StaticListenerQoS.
    """
    node = _node(kind, context, [Parameter('map', value=ROOM),
                                 Parameter('footprint_frame_id', value='base_footprint')])
    probe = rclpy.create_node('nav2_probe', context=context)
    first: List[Any] = []
    probe.create_subscription(Odometry, _robot_topic(kind, 'odom'), first.append, 10)
    with _spinning(executor, node, probe):
        assert spin_until(executor, lambda: bool(first), timeout=30)  # the node is running
        got: Dict[str, List[Any]] = {k: [] for k in ('map', 'scan', 'scan50', 'odom', 'tf',
                                                     'static')}
        probe.create_subscription(OccupancyGrid, '/map', got['map'].append, MAP_QOS)
        probe.create_subscription(LaserScan, _robot_topic(kind, 'scan'), got['scan'].append,
                                  qos_profile_sensor_data)
        probe.create_subscription(LaserScan, _robot_topic(kind, 'scan'), got['scan50'].append,
                                  OBSTACLE_LAYER_QOS)
        probe.create_subscription(Odometry, _robot_topic(kind, 'odom'), got['odom'].append,
                                  qos_profile_system_default)
        probe.create_subscription(tf2_msgs.TFMessage, '/tf', got['tf'].append,
                                  DYNAMIC_LISTENER_QOS)
        probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', got['static'].append,
                                  STATIC_LISTENER_QOS)
        prefix = '' if kind == 'base' else 'r1/'
        footprint = (f'{prefix}base_footprint', f'{prefix}base_link')

        def statics() -> Set[Pair]:
            return {p for msg in got['static'] for p in _pairs(msg)}

        # two writers latch on /tf_static (the base's frames, the world's scan mount), each
        # found by discovery in its own time: wait for the pair, not for a first message
        assert spin_until(executor, lambda: all(got.values()) and footprint in statics(),
                          timeout=30), ([k for k, v in got.items() if not v], statics())
        assert len(got['map']) == 1 and got['map'][0].info.width == 100


# -- frames (REP 105) ------------------------------------------------------------------------


def _collect_tree(executor: Any, probe: Any, tf2_msgs: Any, tf_topic: str, static_topic: str,
                  want: Set[Pair], timeout: float = 30.0) -> Tuple[List[Any], Set[Pair]]:
    """Subscribe as tf2_ros's listener does; return the /tf messages and the static pairs."""
    tf: List[Any] = []
    static: List[Any] = []
    probe.create_subscription(tf2_msgs.TFMessage, tf_topic, tf.append, DYNAMIC_LISTENER_QOS)
    probe.create_subscription(tf2_msgs.TFMessage, static_topic, static.append,
                              STATIC_LISTENER_QOS)

    def pairs() -> Set[Pair]:
        return {p for msg in tf for p in _pairs(msg)} | {p for msg in static
                                                         for p in _pairs(msg)}
    spin_until(executor, lambda: want <= pairs() and len(tf) > 2, timeout=timeout)
    return tf, {p for msg in static for p in _pairs(msg)}


def _assert_tree(pairs: Set[Pair], root: str) -> None:
    """Assert the pairs form one tree under ``root``: one parent per frame, all reach root."""
    parents: Dict[str, str] = {}
    for parent, child in pairs:
        assert parents.setdefault(child, parent) == parent, f'{child} has two parents'
    for child in parents:
        frame, seen = child, set()
        while frame in parents:
            assert frame not in seen, f'a loop through {frame}'
            seen.add(frame)
            frame = parents[frame]
        assert frame == root, f'{child} is under {frame}, not {root}'


@pytest.mark.parametrize('kind,world', [('base', True), ('base', False), ('fleet', True)])
def test_footprint_frame_id_gives_odom_to_base_footprint_and_a_latched_base_link(
        context: Any, executor: Any, tf2_msgs: Any, kind: str, world: bool) -> None:
    """
    footprint_frame_id: odom -> base_footprint each tick, base_footprint -> base_link latched.

    REP 105 as nav2_loopback_sim publishes it (navigation2 nav2_loopback_sim/
    loopback_simulator.py: base_frame_id base_footprint, odom -> base_footprint on /tf) and as
    Nav2's defaults read it (nav2_bringup params/nav2_params.yaml: AMCL's base_frame_id and the
    behaviour server's robot_base_frame base_footprint, the costmaps' base_link). Odometry's
    child is base_footprint; base_link keeps the scan (base_link -> base_scan). Under /r0 with
    the prefix, for base_node with and without a world, and for a fleet robot.
    """
    params = [Parameter('footprint_frame_id', value='base_footprint')]
    if world:
        params.append(Parameter('map', value=ROOM))
    node = _node(kind, context, params, namespace='/r0')
    p = 'r0/' if kind == 'base' else 'r0/r1/'
    want = {(f'{p}odom', f'{p}base_footprint'), (f'{p}base_footprint', f'{p}base_link')}
    if world:
        want |= {('map', f'{p}odom'), (f'{p}base_link', f'{p}base_scan')}
    probe = rclpy.create_node('tree_probe', context=context)
    odom: List[Odometry] = []
    probe.create_subscription(Odometry, '/r0/odom' if kind == 'base' else '/r0/r1/odom',
                              odom.append, 10)
    with _spinning(executor, node, probe):
        tf, static = _collect_tree(executor, probe, tf2_msgs, '/tf', '/tf_static', want)
        assert spin_until(executor, lambda: bool(odom))
        expected_tf = [(f'{p}odom', f'{p}base_footprint')] + ([('map', f'{p}odom')]
                                                              if world else [])
        assert all(_pairs(msg) == expected_tf for msg in tf)
        assert (f'{p}base_footprint', f'{p}base_link') in static
        assert (f'{p}odom', f'{p}base_link') not in static
        assert (odom[-1].header.frame_id, odom[-1].child_frame_id) == (f'{p}odom',
                                                                       f'{p}base_footprint')
        pairs = {q for msg in tf for q in _pairs(msg)} | static
        assert pairs == want
        _assert_tree(pairs, 'map' if world else f'{p}odom')


# -- who owns map -> odom --------------------------------------------------------------------


class StandInAmcl:
    """A node publishing map -> odom on /tf as nav2_amcl's amcl_node.cpp does (tf_broadcast)."""

    X = 0.125  # its estimate's x, so its transform is told apart from ours by value too

    def __init__(self, context: Any, tf2_msgs: Any) -> None:
        """Create the node and its /tf writer (tf2_ros's broadcaster QoS)."""
        self.node = rclpy.create_node('amcl', context=context)
        self.pub = self.node.create_publisher(tf2_msgs.TFMessage, '/tf', DYNAMIC_LISTENER_QOS)
        self.msg = tf2_msgs.TFMessage()
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = 'map', 'odom'
        t.transform.translation.x = self.X
        t.transform.rotation.w = 1.0
        self.msg.transforms = [t]

    def publish(self) -> None:
        """Send its map -> odom once."""
        self.pub.publish(self.msg)


@pytest.mark.parametrize('kind', ['base', 'fleet'])
@pytest.mark.parametrize('ours', [True, False], ids=['sim_owns', 'amcl_owns'])
def test_exactly_one_publisher_of_map_to_odom_in_each_mode(
        context: Any, executor: Any, tf2_msgs: Any, kind: str, ours: bool) -> None:
    """
    enable_map_tf: true, ours is the one map -> odom; false, AMCL's is, and initialpose moves us.

    nav2_amcl src/amcl_node.cpp broadcasts map -> odom (``tf_broadcast``); nav2_loopback_sim/
    loopback_simulator.py publishes it itself when ``publish_map_odom_tf`` (ground truth) and
    still takes ``initialpose`` when not. Every /tf message holding map -> odom is counted by
    its writer: ours also holds odom -> base, the stand-in's holds only its own.
    """
    node = _node(kind, context, [Parameter('map', value=ROOM), Parameter('enable_map_tf',
                                                                         value=ours)],
                 robots=['r1'])
    odom_frame = 'odom' if kind == 'base' else 'r1/odom'
    probe = rclpy.create_node('owner_probe', context=context)
    writers: Dict[str, int] = {'sim': 0, 'amcl': 0}
    ours_seen: List[Any] = []

    def on_tf(msg: Any) -> None:
        pairs = _pairs(msg)
        mine = any(parent == odom_frame for parent, _ in pairs)
        if mine:
            ours_seen.append(msg)
        if ('map', odom_frame) in pairs or ('map', 'odom') in pairs:
            writers['sim' if mine else 'amcl'] += 1
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', on_tf, DYNAMIC_LISTENER_QOS)
    truth: List[Odometry] = []
    probe.create_subscription(Odometry, _robot_topic(kind, 'ground_truth'), truth.append, 10)
    amcl = None if ours else StandInAmcl(context, tf2_msgs)
    nodes = [node, probe] + ([] if amcl is None else [amcl.node])
    with _spinning(executor, *nodes):
        def enough() -> bool:
            if amcl is not None:
                amcl.publish()
            return len(ours_seen) > 20 and (ours or writers['amcl'] > 5)
        assert spin_until(executor, enough, timeout=30)
        publishers = probe.count_publishers('/tf')
        assert publishers == (1 if ours else 2)
        assert (writers['sim'] > 0) == ours and (writers['amcl'] > 0) == (not ours)
        if not ours:  # the body still moves; map -> odom stays AMCL's alone
            pose_pub = probe.create_publisher(PoseWithCovarianceStamped,
                                              _robot_topic(kind, 'initialpose'), 10)
            assert spin_until(executor, lambda: pose_pub.get_subscription_count() >= 1)
            pose_pub.publish(_initialpose(-1.0, 1.0, 0.5))
            assert spin_until(executor, lambda: bool(truth) and abs(
                truth[-1].pose.pose.position.x + 1.0) < 1e-9, timeout=30)
            count = len(ours_seen)
            assert spin_until(executor, lambda: len(ours_seen) > count + 5)
            assert writers['sim'] == 0


# -- who owns the map ------------------------------------------------------------------------


def _map_services(node: Any) -> List[str]:
    return [name for name, types in node.get_service_names_and_types()
            if 'nav_msgs/srv/GetMap' in types]


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_our_map_is_the_only_one_and_getmap_map_server_map_serves_it(
        context: Any, executor: Any, kind: str) -> None:
    """
    With a map file: one writer on map, and ``map_server/map`` (GetMap) returns the same grid.

    nav2_loopback_sim/loopback_simulator.py asks ``/map_server/map`` for its map; nav2_map_server
    src/map_server/map_server.cpp offers GetMap as ``<node name>/map`` and publishes ``map``.
    """
    node = _node(kind, context, [Parameter('map', value=ROOM)])
    probe = rclpy.create_node('map_probe', context=context)
    maps: List[OccupancyGrid] = []
    probe.create_subscription(OccupancyGrid, '/map', maps.append, MAP_QOS)
    client = probe.create_client(GetMap, '/map_server/map')
    with _spinning(executor, node, probe):
        assert client.wait_for_service(timeout_sec=30)
        future = client.call_async(GetMap.Request())
        assert spin_until(executor, lambda: future.done() and bool(maps), timeout=30)
        served, published = future.result().map, maps[0]
        assert (served.info.width, served.info.height) == (100, 80)
        assert served.header.frame_id == 'map'
        assert list(served.data) == list(published.data)
        assert served.info.origin == published.info.origin
        assert probe.count_publishers('/map') == 1


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_with_map_topic_the_map_server_is_the_one_map_writer(
        context: Any, executor: Any, kind: str) -> None:
    """
    map_topic: the map_server's map is taken, and we publish no map and offer no GetMap.

    The stand-in publishes as nav2_map_server src/map_server/map_server.cpp does (``map``,
    reliable, transient local, depth 1): never two writers on map.
    """
    server = rclpy.create_node('map_server', context=context)
    pub = server.create_publisher(OccupancyGrid, '/map', MAP_QOS)
    grid = OccupancyGrid()
    grid.header.frame_id = 'map'
    grid.info.resolution, grid.info.width, grid.info.height = 0.05, 40, 40
    grid.info.origin.position.x = grid.info.origin.position.y = -1.0
    grid.info.origin.orientation.w = 1.0
    grid.data = [0] * 1600
    pub.publish(grid)
    node = _node(kind, context, [Parameter('map_topic', value='/map')])
    with _spinning(executor, node, server):
        assert spin_until(executor, lambda: node.world.world.grid is not None, timeout=30)
        assert server.count_publishers('/map') == 1
        assert [i.node_name for i in server.get_publishers_info_by_topic('/map')] == \
            ['map_server']
        assert not [s for s in _map_services(server) if s.endswith('map_server/map')]


# -- the clock -------------------------------------------------------------------------------


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_publish_clock_drives_a_sim_time_stack_and_every_stamp_follows_it(
        context: Any, executor: Any, tf2_msgs: Any, kind: str) -> None:
    """
    publish_clock: a use_sim_time node runs on our /clock; scan, odom and /tf stamps are on it.

    nav2_loopback_sim's clock_publisher.cpp drives Nav2 launched with ``use_sim_time: true``;
    every Nav2 node then reads stamps against that clock (tf2 lookups at the scan's stamp in
    nav2_costmap_2d plugins/obstacle_layer.cpp). Every stamp is a time /clock announced.
    """
    node = _node(kind, context, [Parameter('map', value=ROOM),
                                 Parameter('publish_clock', value=True),
                                 Parameter('speed_factor', value=4.0)])
    stack = rclpy.create_node('nav2_stack', context=context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    clock: Set[int] = set()
    stack.create_subscription(Clock, '/clock',
                              lambda m: clock.add(m.clock.sec * NS + m.clock.nanosec), 100)
    got: Dict[str, List[int]] = {name: [] for name, _ in CLOCKED_TOPICS}
    got['tf'] = []
    for name, msg_type in CLOCKED_TOPICS:
        stack.create_subscription(msg_type, _robot_topic(kind, name),
                                  lambda m, name=name: got[name].append(_stamp(m.header)),
                                  qos_profile_sensor_data)
    stack.create_subscription(tf2_msgs.TFMessage, '/tf', lambda m: got['tf'].extend(
        _stamp(t.header) for t in m.transforms), DYNAMIC_LISTENER_QOS)
    with _spinning(executor, node, stack):
        assert spin_until(executor, lambda: all(len(v) > 3 for v in got.values())
                          and stack.get_clock().now().nanoseconds > NS // 2, timeout=30)
        now = stack.get_clock().now().nanoseconds
        # the stack's time is a /clock message (its time source may take it before our probe)
        assert spin_until(executor, lambda: now in clock), (now, max(clock))
        assert now < 3600 * NS  # simulated time from 0, not the wall clock
        for name, stamps in got.items():
            off = sorted(set(stamps) - clock)
            assert not off, f'{name} stamps not announced on /clock: {off[:3]}'


# -- many robots, as Nav2's cloned multi-robot bringup --------------------------------------


@pytest.mark.parametrize('kind,map_tf', [('fleet', True), ('base', True), ('fleet', False)])
def test_each_namespace_has_a_complete_tree_of_unprefixed_frames_on_its_own_tf(
        context: Any, executor: Any, tf2_msgs: Any, kind: str, map_tf: bool) -> None:
    """
    Robots in /robot1 and /robot2, /tf remapped to tf: each tree complete, none shared.

    nav2_bringup launch/cloned_multi_tb3_simulation_launch.py starts each robot's Nav2 under
    its namespace with ``('/tf', 'tf'), ('/tf_static', 'tf_static')`` remapped and frames
    unprefixed (params/nav2_params.yaml's base_footprint, odom, map). The fleet does it with
    ``tf_topic: tf`` and ``tf_frame_prefix_enable: false``; base_node, one per namespace, with
    ``-r /tf:=tf -r /tf_static:=tf_static``. Each namespace's tree is map -> odom ->
    base_footprint -> base_link -> base_scan; its odom -> base_footprint is its own robot's
    pose; nothing reaches the global /tf or /tf_static. With ``enable_map_tf: false`` (an AMCL
    per namespace, as the cloned bringup's localization) the tree is the same without map ->
    odom.
    """
    shared = [Parameter('map', value=ROOM), Parameter('tf_frame_prefix_enable', value=False),
              Parameter('footprint_frame_id', value='base_footprint'),
              Parameter('enable_map_tf', value=map_tf)]
    poses = {'robot1': (-1.0, 0.5), 'robot2': (1.0, -0.5)}
    if kind == 'fleet':
        nodes = [_node('fleet', context, shared + [
            Parameter('tf_topic', value='tf'),
            Parameter('initial_poses', value=[-1.0, 0.5, 0.0, 1.0, -0.5, 0.0])],
            robots=list(poses))]
    else:
        nodes = [_node('base', context, shared + [Parameter('initial_pose', value=[x, y, 0.0])],
                       namespace=f'/{name}',
                       cli_args=['--ros-args', '-r', '/tf:=tf', '-r', '/tf_static:=tf_static'])
                 for name, (x, y) in poses.items()]
    want = {('odom', 'base_footprint'), ('base_footprint', 'base_link'),
            ('base_link', 'base_scan')} | ({('map', 'odom')} if map_tf else set())
    probe = rclpy.create_node('trees_probe', context=context)
    glob: List[Any] = []
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', glob.append, DYNAMIC_LISTENER_QOS)
    probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', glob.append,
                              STATIC_LISTENER_QOS)
    with _spinning(executor, *nodes, probe):
        for name, (x, y) in poses.items():
            tf, static = _collect_tree(executor, probe, tf2_msgs, f'/{name}/tf',
                                       f'/{name}/tf_static', want)
            pairs = {p for msg in tf for p in _pairs(msg)} | static
            assert pairs == want, name
            _assert_tree(pairs, 'map' if map_tf else 'odom')
            for msg in tf:
                (body,) = [t for t in msg.transforms if t.child_frame_id == 'base_footprint']
                assert (body.transform.translation.x, body.transform.translation.y) == \
                    pytest.approx((x, y)), name
        assert probe.count_publishers('/tf') == 0 and probe.count_publishers('/tf_static') == 0
        assert not glob


def test_a_new_base_frame_id_re_latches_base_footprint_to_it(
        context: Any, executor: Any, tf2_msgs: Any) -> None:
    """
    base_frame_id changed at run time: a listener joining later gets base_footprint -> it only.

    tf2_ros's static listener (include/tf2_ros/qos.hpp StaticListenerQoS) keeps what each
    latched writer holds, so the old transform's writer must go with the old label.
    """
    node = _node('base', context, [Parameter('footprint_frame_id', value='base_footprint')])
    probe = rclpy.create_node('relabel_probe', context=context)
    with _spinning(executor, node, probe):
        result = node.set_parameters([Parameter('base_frame_id', value='chassis')])[0]
        assert result.successful, result.reason
        static: List[Any] = []
        probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', static.append,
                                  STATIC_LISTENER_QOS)
        assert spin_until(executor, lambda: bool(static), timeout=30)
        assert spin_until(executor, lambda: probe.count_publishers('/tf_static') == 1)
        assert {p for msg in static for p in _pairs(msg)} == {('base_footprint', 'chassis')}
