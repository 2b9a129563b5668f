"""
The world over ROS (nodes.world, shared by base_node and fleet_node): map, scan, initialpose, tf.

In-process nodes on the test's private context; a probe node subscribes as RViz, Nav2 or a
map_server would. The room's free interior is [-2.45, 2.45] x [-1.95, 1.95], so ranges from
known poses are closed forms. The console script is run once, for the exit code of bad input.
"""

import math
from pathlib import Path
import subprocess
import sys
from typing import Any, Dict, List

from diffdrive_ros.core.geometry import quaternion_to_yaw, yaw_to_quaternion
from diffdrive_ros.core.text import PEER_TEXT_LIMIT
from diffdrive_ros.core.world import compose, invert
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import PoseWithCovarianceStamped
from helpers import png_claiming, ros_env, spin_until
from nav_msgs.msg import OccupancyGrid, Odometry
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan

MAPS = Path(__file__).resolve().parents[2] / 'maps'
ROOM = str(MAPS / 'room.yaml')
BASE_NODE = Path(sys.executable).parent / 'base_node'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
pytestmark = pytest.mark.ros


def _pose(msg: Any) -> np.ndarray:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return np.array([p.x, p.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w))])


def _tf_pose(t: Any) -> np.ndarray:
    r = t.transform.rotation
    return np.array([t.transform.translation.x, t.transform.translation.y,
                     float(quaternion_to_yaw(r.x, r.y, r.z, r.w))])


def _initialpose(x: float, y: float, yaw: float, frame: str = 'map'
                 ) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame
    msg.pose.pose.position.x = x
    msg.pose.pose.position.y = y
    _, _, msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = (
        float(c) for c in yaw_to_quaternion(yaw))
    return msg


def _room_range(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore'):
        return np.minimum(2.45 / np.abs(np.cos(a)), 1.95 / np.abs(np.sin(a)))


def _last(got: Dict[str, List[Any]], key: str) -> Any:
    return got[key][-1] if got[key] else None


def test_base_node_under_a_namespace_publishes_map_scan_tf_and_takes_initialpose(
        context: Any, executor: Any, tf2_msgs: Any) -> None:
    """/r0/map latched, /r0/scan exact, map -> r0/odom beside odom -> base, initialpose jumps."""
    base = BaseNode(context=context, namespace='/r0', parameter_overrides=[
        Parameter('map', value=ROOM), Parameter('initial_pose', value=[0.5, -0.5, 0.3]),
        Parameter('scan.range_max', value=5.0), Parameter('footprint_radius', value=0.2)])
    probe = rclpy.create_node('world_probe', context=context)
    got: Dict[str, List[Any]] = {k: [] for k in ('map', 'scan', 'tf', 'static', 'odom', 'truth')}
    probe.create_subscription(OccupancyGrid, '/r0/map', got['map'].append, LATCHED)
    probe.create_subscription(LaserScan, '/r0/scan', got['scan'].append, 10)
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', got['tf'].append, QoSProfile(depth=100))
    probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', got['static'].append, LATCHED)
    probe.create_subscription(Odometry, '/r0/odom', got['odom'].append, 100)
    probe.create_subscription(Odometry, '/r0/ground_truth', got['truth'].append, 100)
    pose_pub = probe.create_publisher(PoseWithCovarianceStamped, '/r0/initialpose', 10)
    executor.add_node(base)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: all(got.values()), timeout=30)
        grid = got['map'][0]
        assert (grid.header.frame_id, grid.info.width, grid.info.height) == ('map', 100, 80)
        assert grid.info.resolution == pytest.approx(0.05)
        assert list(grid.data[:3]) == [100, 100, 100] and grid.data[100 * 40 + 50] == 0
        scan = got['scan'][-1]
        assert scan.header.frame_id == 'r0/base_scan' and len(scan.ranges) == 360
        a = scan.angle_min + scan.angle_increment * np.arange(360)
        # from (0.5, -0.5) heading 0.3 the walls are at 2.45 - 0.5 / 2.45 + 0.5 in x, ...
        phi = a + 0.3
        with np.errstate(divide='ignore'):
            ex = np.where(np.cos(phi) > 0, 1.95, 2.95) / np.abs(np.cos(phi))
            ey = np.where(np.sin(phi) > 0, 2.45, 1.45) / np.abs(np.sin(phi))
        expected = np.minimum(ex, ey)
        expected = np.where(expected > 5.0, np.inf, expected)
        np.testing.assert_allclose(np.array(scan.ranges), expected.astype(np.float32),
                                   rtol=1e-6, atol=1e-6)
        (static,) = got['static'][-1].transforms
        assert (static.header.frame_id, static.child_frame_id) == ('r0/base_link', 'r0/base_scan')
        frames = [(t.header.frame_id, t.child_frame_id) for t in got['tf'][-1].transforms]
        assert frames == [('r0/odom', 'r0/base_link'), ('map', 'r0/odom')]
        np.testing.assert_allclose(_tf_pose(got['tf'][-1].transforms[1]), 0.0, atol=1e-12)
        assert got['truth'][-1].header.frame_id == 'map'

        # initialpose: the body jumps, odometry stays, map -> odom takes the jump
        odom_before = _pose(got['odom'][-1])
        assert pose_pub.get_subscription_count() == 1
        pose_pub.publish(_initialpose(-1.0, 1.0, 2.0))

        def moved() -> bool:
            t = _last(got, 'truth')
            return t is not None and abs(_pose(t)[0] + 1.0) < 1e-9

        assert spin_until(executor, moved, timeout=30)
        odom_after = _pose(got['odom'][-1])
        np.testing.assert_allclose(odom_after, odom_before, atol=1e-12)  # no command: at rest
        assert spin_until(executor, lambda: abs(_tf_pose(got['tf'][-1].transforms[1])[2]) > 0.1)
        m2o = _tf_pose(got['tf'][-1].transforms[1])
        np.testing.assert_allclose(m2o, compose([-1.0, 1.0, 2.0], invert(odom_before)),
                                   atol=1e-9)
        np.testing.assert_allclose(m2o, base.world.map_to_odom()[0], atol=1e-12)
        # inside the wall, or in another frame: refused, nothing moves
        pose_pub.publish(_initialpose(2.45, 0.0, 0.0))
        pose_pub.publish(_initialpose(0.0, 0.0, 0.0, frame='odom'))
        count = len(got['truth'])
        assert spin_until(executor, lambda: len(got['truth']) > count + 10)
        np.testing.assert_allclose(_pose(got['truth'][-1]), [-1.0, 1.0, 2.0], atol=1e-9)
        np.testing.assert_allclose(base.world.map_to_odom()[0], m2o, atol=1e-12)
    finally:
        executor.remove_node(probe)
        executor.remove_node(base)
        probe.destroy_node()
        base.destroy_node()


def test_fleet_robots_see_each_other_share_one_map_and_take_their_own_initialpose(
        context: Any, executor: Any, tf2_msgs: Any) -> None:
    """Under /site: a sees b as a disc, b sees a; one map; b/initialpose moves b only."""
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter('map', value=ROOM), Parameter('robots', value=['a', 'b']),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        Parameter('footprint_radius', value=0.25), Parameter('scan.noise_stddev', value=0.0)])
    probe = rclpy.create_node('world_probe', context=context)
    got: Dict[str, List[Any]] = {k: [] for k in ('map', 'a', 'b', 'tf', 'b_truth', 'a_truth')}
    probe.create_subscription(OccupancyGrid, '/site/map', got['map'].append, LATCHED)
    for r in ('a', 'b'):
        probe.create_subscription(LaserScan, f'/site/{r}/scan', got[r].append, 10)
        probe.create_subscription(Odometry, f'/site/{r}/ground_truth', got[f'{r}_truth'].append,
                                  10)
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', got['tf'].append, QoSProfile(depth=100))
    pose_pub = probe.create_publisher(PoseWithCovarianceStamped, '/site/b/initialpose', 10)
    executor.add_node(fleet)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: all(got.values()), timeout=30)
        assert len(got['map']) == 1
        a_scan, b_scan = got['a'][-1], got['b'][-1]
        assert (a_scan.header.frame_id, b_scan.header.frame_id) == ('site/a/base_scan',
                                                                    'site/b/base_scan')
        ang = a_scan.angle_min + a_scan.angle_increment * np.arange(len(a_scan.ranges))
        ahead = int(np.argmin(np.abs(ang)))
        behind = int(np.argmin(np.abs(np.abs(ang) - math.pi)))
        assert a_scan.ranges[ahead] == pytest.approx(0.75, abs=1e-6)  # b's disc
        assert b_scan.ranges[behind] == pytest.approx(0.75, abs=1e-6)  # a's disc
        assert a_scan.ranges[behind] == pytest.approx(2.45, abs=1e-6)  # the wall
        frames = [(t.header.frame_id, t.child_frame_id) for t in got['tf'][-1].transforms]
        assert frames == [('site/a/odom', 'site/a/base_link'), ('map', 'site/a/odom'),
                          ('site/b/odom', 'site/b/base_link'), ('map', 'site/b/odom')]
        pose_pub.publish(_initialpose(-1.0, 1.0, 0.0))
        assert spin_until(executor, lambda: abs(_pose(got['b_truth'][-1])[0] + 1.0) < 1e-9,
                          timeout=30)
        np.testing.assert_allclose(_pose(got['a_truth'][-1]), 0.0, atol=1e-12)
        np.testing.assert_allclose(fleet.world.map_to_odom()[1], [-2.0, 1.0, 0.0], atol=1e-12)
        # b now stands at (-1, 1); a's scan sees it there
        count = len(got['a'])
        assert spin_until(executor, lambda: len(got['a']) > count + 1)
        a_scan = got['a'][-1]
        beam = int(np.argmin(np.abs(ang - 3 * math.pi / 4)))
        d = math.sqrt(2.0) - 0.25
        assert a_scan.ranges[beam] == pytest.approx(d, abs=1e-3)
    finally:
        executor.remove_node(probe)
        executor.remove_node(fleet)
        probe.destroy_node()
        fleet.destroy_node()


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_a_frame_id_with_a_newline_forges_no_log_line(context: Any, executor: Any, capfd: Any,
                                                      kind: str) -> None:
    """An initialpose frame_id holding a newline is logged escaped, on one line, both nodes."""
    params = [Parameter('map', value=ROOM), Parameter('scan.rate', value=0.0)]
    node = BaseNode(context=context, parameter_overrides=params) if kind == 'base' else \
        FleetNode(context=context, parameter_overrides=params + [
            Parameter('robots', value=['a']), Parameter('initial_poses', value=[0.0, 0.0, 0.0])])
    probe = rclpy.create_node('forger', context=context)
    pub = probe.create_publisher(PoseWithCovarianceStamped,
                                 'initialpose' if kind == 'base' else '/a/initialpose', 10)
    forged = 'odom\n[ERROR] [1.0] [fleet_node]: FORGED LINE\x1b[2K' + 'x' * 5000
    executor.add_node(node)
    executor.add_node(probe)
    err: List[str] = []
    try:
        def refused() -> bool:
            pub.publish(_initialpose(0.0, 0.0, 0.0, frame=forged))
            err.append(capfd.readouterr().err)
            return 'initialpose refused' in ''.join(err)
        assert spin_until(executor, refused)
    finally:
        executor.remove_node(probe)
        executor.remove_node(node)
        probe.destroy_node()
        node.destroy_node()
    lines = ''.join(err).splitlines()
    assert not [line for line in lines if line.startswith('[ERROR]')], lines
    refusal = next(line for line in lines if 'initialpose refused' in line)
    assert "frame 'odom\\n[ERROR] [1.0] [fleet_node]: FORGED LINE\\x1b[2K" in refusal
    assert f'({len(forged) - PEER_TEXT_LIMIT} more characters)' in refusal and len(refusal) < 600


def _occupancy(width: int, height: int, data: List[int]) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = 'map'
    msg.info.width, msg.info.height, msg.info.resolution = width, height, 0.5
    msg.info.origin.position.x = -1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = data
    return msg


def test_a_map_topic_is_taken_a_malformed_one_refused_the_last_good_kept(
        context: Any, executor: Any) -> None:
    """map_topic: a good map becomes the grid; data of the wrong length is refused, kept."""
    base = BaseNode(context=context, parameter_overrides=[
        Parameter('map_topic', value='/ext_map'), Parameter('scan.rate', value=0.0)])
    probe = rclpy.create_node('map_server_probe', context=context)
    pub = probe.create_publisher(OccupancyGrid, '/ext_map', LATCHED)
    executor.add_node(base)
    executor.add_node(probe)
    try:
        assert base.world is not None and base.world.world.grid is None
        pub.publish(_occupancy(4, 2, [0] * 7))
        assert spin_until(executor, lambda: base.world.maps_refused == 1)
        assert base.world.world.grid is None
        pub.publish(_occupancy(4, 2, [0, 0, 0, 100, 0, 0, 0, 0]))
        assert spin_until(executor, lambda: base.world.maps_taken == 1)
        good = base.world.world.grid
        assert good.width == 4 and good.occupied[0, 3]
        pub.publish(_occupancy(4, 2, [0] * 9))
        assert spin_until(executor, lambda: base.world.maps_refused == 2)
        assert base.world.world.grid is good and base.world.maps_taken == 1
    finally:
        executor.remove_node(probe)
        executor.remove_node(base)
        probe.destroy_node()
        base.destroy_node()


@pytest.mark.parametrize('policy, yaw', [('ignore', 0.0), ('apply', 0.5)])
def test_a_yawed_map_is_placed_by_map_origin_yaw_from_a_file_and_a_topic(
        context: Any, executor: Any, tmp_path: Path, policy: str, yaw: float) -> None:
    """Origin yaw 0.5: the grid is at (x, y, 0) by default, as Nav2 plans; 'apply' keeps it."""
    (tmp_path / 'room.pgm').write_bytes((MAPS / 'room.pgm').read_bytes())
    text = (MAPS / 'room.yaml').read_text().replace('origin: [-2.5, -2.0, 0.0]',
                                                    'origin: [-2.5, -2.0, 0.5]')
    (tmp_path / 'yawed.yaml').write_text(text)
    overrides = [Parameter('map_origin_yaw', value=policy), Parameter('scan.rate', value=0.0)]
    base = BaseNode(context=context, parameter_overrides=overrides + [
        Parameter('map', value=str(tmp_path / 'yawed.yaml'))])
    try:
        assert base.world.world.grid.origin == (-2.5, -2.0, yaw)
    finally:
        base.destroy_node()
    fleet = FleetNode(context=context, parameter_overrides=overrides + [
        Parameter('map_topic', value='/ext_map')])
    probe = rclpy.create_node('map_server_probe', context=context)
    pub = probe.create_publisher(OccupancyGrid, '/ext_map', LATCHED)
    executor.add_node(fleet)
    executor.add_node(probe)
    try:
        msg = _occupancy(4, 2, [0] * 8)
        _, _, msg.info.origin.orientation.z, msg.info.origin.orientation.w = (
            float(c) for c in yaw_to_quaternion(0.5))
        pub.publish(msg)
        assert spin_until(executor, lambda: fleet.world.maps_taken == 1)
        assert fleet.world.world.grid.origin == pytest.approx((-1.0, 0.0, yaw))
    finally:
        executor.remove_node(probe)
        executor.remove_node(fleet)
        probe.destroy_node()
        fleet.destroy_node()


def test_without_a_map_there_is_no_world(context: Any) -> None:
    """Without map and map_topic: no world object, no map, scan or initialpose entities."""
    base = BaseNode(context=context)
    fleet = FleetNode(context=context)
    try:
        assert base.world is None and base.simulator.world is None
        assert fleet.world is None and fleet.simulator.world is None
        names = {name for name, _ in base.get_topic_names_and_types()}
        assert not {'/map', '/scan', '/initialpose'} & names
    finally:
        base.destroy_node()
        fleet.destroy_node()


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_the_ready_line_names_the_map_its_size_and_the_scan_rate(
        context: Any, capfd: Any, kind: str) -> None:
    """Both nodes' ``ready`` line: the map's file name, cells and metres, the scan's rate."""
    from diffdrive_ros.world.mapfile import load_map

    grid = load_map(ROOM)
    params = [Parameter('map', value=ROOM), Parameter('scan.rate', value=7.5)]
    node = BaseNode(context=context, parameter_overrides=params) if kind == 'base' else \
        FleetNode(context=context, parameter_overrides=params + [
            Parameter('robots', value=['a', 'b']),
            Parameter('initial_poses', value=[-1.0, 0.0, 0.0, 1.0, 0.0, 0.0])])
    node.destroy_node()
    ready = [line for line in capfd.readouterr().err.splitlines() if f'{kind}_node ready' in line]
    assert len(ready) == 1
    size = (f'{grid.width} x {grid.height} cells of {grid.resolution:g} m '
            f'({grid.width * grid.resolution:g} x {grid.height * grid.resolution:g} m)')
    assert f'map {Path(ROOM).name}: {size}, scan 7.5 Hz' in ready[0], ready[0]
    assert str(MAPS) not in ready[0]


def test_the_ready_line_names_the_map_topic_and_no_scan(context: Any, capfd: Any) -> None:
    """With ``map_topic`` and ``scan.rate: 0``: the topic, no map yet, no scan."""
    base = BaseNode(context=context, parameter_overrides=[
        Parameter('map_topic', value='/ext_map'), Parameter('scan.rate', value=0.0)])
    base.destroy_node()
    ready = [line for line in capfd.readouterr().err.splitlines() if 'base_node ready' in line]
    assert len(ready) == 1 and ready[0].endswith(
        '; map from topic /ext_map (none yet), no scan'), ready


def test_the_ready_line_is_one_line_whatever_the_map_file_is_named(
        context: Any, capfd: Any, tmp_path: Path) -> None:
    """A map file named with a newline and an escape sequence: escaped, one line, no forgery."""
    import shutil

    name = 'a\n[ERROR] [base_node]: FORGED \x1b[31mred.yaml'
    shutil.copy(MAPS / 'room.pgm', tmp_path / 'room.pgm')
    (tmp_path / name).write_text((MAPS / 'room.yaml').read_text())
    base = BaseNode(context=context, parameter_overrides=[
        Parameter('map', value=str(tmp_path / name))])
    base.destroy_node()
    err = capfd.readouterr().err
    assert '\x1b' not in err
    lines = [line for line in err.splitlines() if 'FORGED' in line]
    assert len(lines) == 1 and 'base_node ready' in lines[0], lines
    assert 'map a\\n[ERROR] [base_node]: FORGED \\x1b[31mred.yaml: 100 x 80 cells' in lines[0]


def test_the_ready_line_names_the_map_topic_resolved_in_the_namespace(
        context: Any, executor: Any, capfd: Any) -> None:
    """
    A relative ``map_topic`` in namespace /ns is /ns/ext_map, the name to echo or remap.

    The ready line and the lines of the maps taken and refused say so.
    """
    base = BaseNode(context=context, namespace='/ns', parameter_overrides=[
        Parameter('map_topic', value='ext_map'), Parameter('scan.rate', value=0.0)])
    probe = rclpy.create_node('map_server_probe', context=context)
    pub = probe.create_publisher(OccupancyGrid, '/ns/ext_map', LATCHED)
    executor.add_node(base)
    executor.add_node(probe)
    try:
        pub.publish(_occupancy(4, 2, [0] * 7))
        assert spin_until(executor, lambda: base.world.maps_refused == 1)
        pub.publish(_occupancy(4, 2, [0] * 8))
        assert spin_until(executor, lambda: base.world.maps_taken == 1)
    finally:
        executor.remove_node(probe)
        executor.remove_node(base)
        probe.destroy_node()
        base.destroy_node()
    lines = capfd.readouterr().err.splitlines()
    ready = [line for line in lines if 'base_node ready' in line]
    assert len(ready) == 1 and ready[0].endswith(
        '; map from topic /ns/ext_map (none yet), no scan'), ready
    maps = [line for line in lines if 'map from /ns/ext_map' in line]
    assert len(maps) == 2 and 'refused' in maps[0] and '4 x 2 cells' in maps[1], lines


def test_the_ready_line_gives_the_scan_rate_the_ticks_allow(context: Any, capfd: Any) -> None:
    """``scan.rate`` above ``publish_rate``: one scan per tick at most, so the tick rate."""
    base = BaseNode(context=context, parameter_overrides=[
        Parameter('map', value=ROOM), Parameter('publish_rate', value=20.0),
        Parameter('scan.rate', value=50.0)])
    base.destroy_node()
    ready = [line for line in capfd.readouterr().err.splitlines() if 'base_node ready' in line]
    assert len(ready) == 1 and ready[0].endswith(
        ', scan 20 Hz (scan.rate 50 Hz: one scan per tick at most)'), ready


@pytest.mark.parametrize('overrides, words', [
    ({'map': '/nonexistent/map.yaml'}, ['map', '/nonexistent/map.yaml']),
    ({'map': ROOM, 'initial_pose': [2.4, 0.0, 0.0]}, ['initial_pose', 'inside an obstacle']),
    ({'map': ROOM, 'scan.angle_min': 1.0, 'scan.angle_max': 0.5}, ['scan.angle_max']),
    ({'map': ROOM, 'scan.angle_increment': 0.0}, ['scan.angle_increment']),
    ({'map': ROOM, 'map_topic': '/map'}, ['map_topic']),
])
def test_bad_world_parameters_are_refused_in_one_line(context: Any, overrides: dict,
                                                      words: List[str]) -> None:
    """A bad map file, a start pose in a wall, a bad scan: ParameterError naming the cause."""
    with pytest.raises(ParameterError) as err:
        BaseNode(context=context, parameter_overrides=[Parameter(k, value=v)
                                                       for k, v in overrides.items()])
    text = str(err.value)
    assert '\n' not in text
    for word in words:
        assert word in text


def test_fleet_start_poses_on_each_other_are_refused(context: Any) -> None:
    """Two robots whose discs overlap at the start: initial_poses is refused, naming one."""
    with pytest.raises(ParameterError, match='initial_poses.*a: start pose'):
        FleetNode(context=context, parameter_overrides=[
            Parameter('map', value=ROOM), Parameter('robots', value=['a', 'b']),
            Parameter('initial_poses', value=[0.0, 0.0, 0.0, 0.3, 0.0, 0.0])])


@pytest.mark.parametrize('text, problem', [
    ('image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n'
     'occupied_thresh: 0.65\nfree_thresh: 0.2\n', 'missing.pgm'),
    ('image: room.pgm\nresolution: -1\norigin: [0, 0, 0]\nnegate: 0\n'
     'occupied_thresh: 0.65\nfree_thresh: 0.2\n', 'resolution'),
    ('image: room.pgm\nresolution: 1' + '0' * 400 + '\norigin: [0, 0, 0]\nnegate: 0\n'
     'occupied_thresh: 0.65\nfree_thresh: 0.2\n', "field 'resolution' must be a finite"),
    ('image: bomb.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n'
     'occupied_thresh: 0.65\nfree_thresh: 0.2\n', 'bomb.png is 20000 x 20000 pixels'),
    ('image: room.pgm\nresolution: 1.0e-300\norigin: [0, 0, 0]\nnegate: 0\n'
     'occupied_thresh: 0.65\nfree_thresh: 0.2\n', "field 'resolution' must be a cell edge"),
])
@pytest.mark.slow
def test_the_console_script_exits_2_with_one_line_naming_the_map_file(
        tmp_path: Path, text: str, problem: str) -> None:
    """base_node -p map:=bad.yaml: exit 2, one stderr line with the file and the problem."""
    (tmp_path / 'room.pgm').write_bytes((MAPS / 'room.pgm').read_bytes())
    (tmp_path / 'bomb.png').write_bytes(png_claiming(20000, 20000))
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    proc = subprocess.run([str(BASE_NODE), '--ros-args', '-p', f'map:={bad}'], env=ros_env(),
                          text=True, capture_output=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr
    assert str(tmp_path) in lines[0] and problem in lines[0]


@pytest.mark.slow
def test_fleet_robots_driving_at_each_other_stop_at_contact_and_it_is_logged(
        context: Any, executor: Any, capfd: Any) -> None:
    """Head-on over cmd_vel: both stop with their discs touching (to 1 mm); a contact line."""
    from geometry_msgs.msg import Twist

    fleet = FleetNode(context=context, parameter_overrides=[
        Parameter('map', value=ROOM), Parameter('robots', value=['a', 'b']),
        Parameter('initial_poses', value=[-1.0, 0.0, 0.0, 1.0, 0.0, math.pi]),
        Parameter('footprint_radius', value=0.25), Parameter('scan.rate', value=0.0),
        Parameter('cmd_vel_type', value='twist')])
    probe = rclpy.create_node('drive_probe', context=context)
    truth: Dict[str, List[Any]] = {'a': [], 'b': []}
    pubs = {}
    for r in truth:
        probe.create_subscription(Odometry, f'/{r}/ground_truth', truth[r].append, 10)
        pubs[r] = probe.create_publisher(Twist, f'/{r}/cmd_vel', 10)
    executor.add_node(fleet)
    executor.add_node(probe)
    forward = Twist()
    forward.linear.x = 1.0

    def stopped() -> bool:
        for pub in pubs.values():
            pub.publish(forward)
        if not (truth['a'] and truth['b']):
            return False
        gap = _pose(truth['b'][-1])[0] - _pose(truth['a'][-1])[0]
        return gap < 0.5 + 1e-3 and fleet.world.world.contacts.sum() >= 2
    try:
        assert spin_until(executor, stopped, timeout=60)
        count = len(truth['a'])

        def pushed_on() -> bool:  # they keep pushing: nothing moves, nothing overlaps
            for pub in pubs.values():
                pub.publish(forward)
            return len(truth['a']) > count + 20
        assert spin_until(executor, pushed_on)
        a, b = _pose(truth['a'][-1]), _pose(truth['b'][-1])
        assert 0.5 - 1e-9 <= b[0] - a[0] <= 0.5 + 1e-3
        assert a[0] == pytest.approx(-0.25, abs=1e-3) and b[0] == pytest.approx(0.25, abs=1e-3)
    finally:
        executor.remove_node(probe)
        executor.remove_node(fleet)
        probe.destroy_node()
        fleet.destroy_node()
    assert 'contacts: 2 new, 2 in all; in contact now: a, b' in capfd.readouterr().err


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_the_last_contact_count_is_logged_when_the_node_stops(context: Any, executor: Any,
                                                              capfd: Any, kind: str) -> None:
    """
    A count that changed within 5 s of the last line is logged as the node stops, both nodes.

    The contacts are counted as the world counts them (``World.contacts``, one per robot):
    the first is logged at the next tick, the second is throttled while the node runs, and the
    log still ends with the total.
    """
    params = [Parameter('map', value=ROOM), Parameter('scan.rate', value=0.0)]
    node = BaseNode(context=context, parameter_overrides=params) if kind == 'base' else \
        FleetNode(context=context, parameter_overrides=params + [
            Parameter('robots', value=['a', 'b']),
            Parameter('initial_poses', value=[-1.0, 0.0, 0.0, 1.0, 0.0, 0.0])])
    probe = rclpy.create_node('contact_probe', context=context)
    odom: List[Any] = []
    probe.create_subscription(Odometry, 'odom' if kind == 'base' else '/a/odom', odom.append, 10)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        for _ in range(2):
            node.world.world.contacts[0] += 1
            seen = len(odom)
            assert spin_until(executor, lambda: len(odom) > seen + 5)
        running = capfd.readouterr().err
    finally:
        executor.remove_node(probe)
        executor.remove_node(node)
        probe.destroy_node()
        node.destroy_node()
    assert running.count('contacts: ') == 1 and 'contacts: 1 new, 1 in all' in running, running
    stopped = capfd.readouterr().err
    assert stopped.count('contacts: ') == 1 and 'contacts: 1 new, 2 in all' in stopped, stopped


def test_initialpose_refusals_say_why_absurd_off_the_map_or_which_robot(
        context: Any, executor: Any, capfd: Any) -> None:
    """
    A pose at x = 1e300, one off the map, one on robot a: each refused in one line, b stays.

    Before: 1e300 was accepted ("body moved to x=1e+300", a numpy RuntimeWarning), and a pose
    on a said "an obstacle or another robot" without naming a.
    """
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter('map', value=ROOM), Parameter('robots', value=['a', 'b']),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        Parameter('footprint_radius', value=0.25)])
    probe = rclpy.create_node('world_probe', context=context)
    truth: List[Any] = []
    probe.create_subscription(Odometry, '/site/b/ground_truth', truth.append, 100)
    pose_pub = probe.create_publisher(PoseWithCovarianceStamped, '/site/b/initialpose', 10)
    executor.add_node(fleet)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: truth and pose_pub.get_subscription_count() == 1,
                          timeout=30)
        for x in (1e300, 40.0, 0.3):
            pose_pub.publish(_initialpose(x, 0.0, 0.0))
        for q in ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1e300, 1e300)):  # no orientation: refused
            msg = _initialpose(-1.0, 0.0, 0.0)  # a clear place (before: accepted, yaw 0, 2.36)
            o = msg.pose.pose.orientation
            o.x, o.y, o.z, o.w = q
            pose_pub.publish(msg)
        err = ''

        def refused() -> bool:
            nonlocal err
            err += capfd.readouterr().err
            return err.count('b: initialpose refused') == 5
        assert spin_until(executor, refused, timeout=30), err
        assert 'b: initialpose refused: pose [1e+300, 0, 0] is beyond the bound of 1e+06 m' in err
        assert 'b: initialpose refused: pose [40, 0, 0] is outside the map (100 x 80 cells' in err
        assert 'b: initialpose refused: pose [0.3, 0, 0] puts the body (radius 0.25 m) inside ' \
            'another robot, a (overlap 0.2 m)' in err
        assert 'b: initialpose refused: orientation [0.0, 0.0, 0.0, 0.0] is not a unit ' \
            'quaternion (squared norm 0)' in err
        assert 'b: initialpose refused: orientation [0.0, 0.0, 1e+300, 1e+300] is not a unit ' \
            'quaternion (squared norm inf)' in err
        assert 'RuntimeWarning' not in err and 'body moved' not in err
        np.testing.assert_allclose(_pose(truth[-1]), [1.0, 0.0, 0.0], atol=1e-12)
    finally:
        executor.remove_node(probe)
        executor.remove_node(fleet)
        probe.destroy_node()
        fleet.destroy_node()


WAREHOUSE = str(MAPS / 'warehouse.yaml')


@pytest.mark.parametrize('which', ['base', 'fleet'])
def test_with_a_map_and_no_poses_the_robots_start_in_free_space(context: Any, capfd: Any,
                                                                which: str) -> None:
    """
    No initial_pose(s) in the warehouse: placed in free space, clear, logged in one line.

    Before: (0, 0) is inside the warehouse's wall: base_node and fleet_node (20 robots) exited 2.
    """
    if which == 'base':
        node = BaseNode(context=context, parameter_overrides=[Parameter('map', value=WAREHOUSE)])
        poses = np.array([node.simulator.config.initial_pose])
    else:
        names = [f'r{i}' for i in range(20)]
        node = FleetNode(context=context, parameter_overrides=[
            Parameter('map', value=WAREHOUSE), Parameter('robots', value=names)])
        poses = node.simulator.initial_poses
    try:
        world = node.simulator.world
        np.testing.assert_array_equal(poses, world.start_poses)
        assert world.start_problems(poses) == [] and world.clearances(poses).min() >= 0.27
        err = capfd.readouterr().err
        assert err.count('placed in free space') == 1
        if which == 'fleet':
            assert 'no start poses given: 20 robots placed in free space, 1 m apart' in err
    finally:
        node.destroy_node()


def test_an_initial_pose_set_at_run_time_counts_as_given(context: Any) -> None:
    """
    Placed in free space, then ``initial_pose := [0, 0, 0]`` at run time: refused (in the wall).

    Before: the value equals the default, so it did not count as given; the set succeeded and
    was silently ignored (reset_odometry kept returning to the placed pose). An accepted set
    stays given through later changes of other parameters.
    """
    node = BaseNode(context=context, parameter_overrides=[Parameter('map', value=WAREHOUSE)])
    try:
        placed = node.simulator.config.initial_pose
        assert placed != (0.0, 0.0, 0.0)
        result = node.set_parameters([Parameter('initial_pose', value=[0.0, 0.0, 0.0])])[0]
        assert not result.successful
        assert "'initial_pose'" in result.reason and 'inside an obstacle' in result.reason
        assert node.simulator.config.initial_pose == placed
        there = [2.0, 2.0, 0.5]
        assert node.set_parameters([Parameter('initial_pose', value=there)])[0].successful
        assert node.set_parameters([Parameter('cmd_vel_timeout', value=0.3)])[0].successful
        assert node.simulator.config.initial_pose == tuple(there)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('which', ['base', 'fleet'])
def test_a_map_with_no_room_names_what_fixes_it(context: Any, tmp_path: Path,
                                                which: str) -> None:
    """
    A map with no free place: one line naming the poses, footprint_radius (and the count).

    Before: it advised a smaller layout_spacing, which cannot help: the pitch already shrinks to
    its 0.6 m bound whatever layout_spacing is.
    """
    (tmp_path / 'full.pgm').write_bytes(b'P5\n40 40\n255\n' + bytes(1600))  # all occupied
    (tmp_path / 'full.yaml').write_text(
        'image: full.pgm\nmode: trinary\nresolution: 0.05\norigin: [-1.0, -1.0, 0.0]\n'
        'negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n')
    overrides = [Parameter('map', value=str(tmp_path / 'full.yaml'))]
    if which == 'fleet':
        overrides.append(Parameter('robots', value=['a', 'b']))
    with pytest.raises(ParameterError) as err:
        (BaseNode if which == 'base' else FleetNode)(context=context,
                                                     parameter_overrides=overrides)
    text = str(err.value)
    assert '\n' not in text and 'layout_spacing' not in text and 'footprint_radius' in text
    # one robot: no pitch, no '1 robots' (before: 'only 0 free places for 1 robots ... 0.6 m
    # apart')
    assert ('only 0 free places for 2 robots' in text) if which == 'fleet' \
        else 'no free place for a body of radius 0.27 m clear of the walls' in text
    assert ('give initial_poses' in text and 'fewer robots' in text) if which == 'fleet' \
        else 'give initial_pose,' in text


@pytest.mark.parametrize('overrides, words', [
    ({'map': WAREHOUSE, 'initial_pose': [0.0, 0.0, 0.0]},
     ["'initial_pose'", 'inside an obstacle of the map', 'leave it unset']),
    ({'initial_pose': [1e300, 0.0, 0.0]}, ["'initial_pose'", '[-1e+06, 1e+06]']),
    ({'robots': ['a'], 'initial_poses': [0.0, 1e300, 0.0]},
     ["'initial_poses'", '[-1e+06, 1e+06]']),
])
def test_a_start_pose_given_but_blocked_or_absurd_names_its_parameter(
        context: Any, overrides: dict, words: List[str]) -> None:
    """A given pose stays an error, one line naming the parameter that fixes it."""
    node = FleetNode if 'robots' in overrides else BaseNode
    with pytest.raises(ParameterError) as err:
        node(context=context, parameter_overrides=[Parameter(k, value=v)
                                                   for k, v in overrides.items()])
    text = str(err.value)
    assert '\n' not in text
    for word in words:
        assert word in text, text


@pytest.mark.parametrize('node', ['base', 'fleet'])
def test_a_new_frame_prefix_relabels_the_scan_and_its_static_frame(
        context: Any, executor: Any, tf2_msgs: Any, node: str) -> None:
    """
    tf_frame_prefix changed at run time: scan's frame_id and base -> base_scan follow odom's.

    Before, odom and /tf moved to ``yard/...`` while the scan stayed in ``base_scan`` under
    the old ``base_link`` on /tf_static: a frame no longer in the robot's tree.
    """
    if node == 'base':
        sim = BaseNode(context=context, parameter_overrides=[Parameter('map', value=ROOM)])
        topic, prefix = '/scan', 'yard/'
    else:
        sim = FleetNode(context=context, parameter_overrides=[
            Parameter('map', value=ROOM), Parameter('robots', value=['a']),
            Parameter('initial_poses', value=[0.0, 0.0, 0.0])])
        topic, prefix = '/a/scan', 'yard/a/'
    probe = rclpy.create_node('scan_relabel_probe', context=context)
    frames: List[str] = []
    statics: List[Any] = []
    probe.create_subscription(LaserScan, topic, lambda m: frames.append(m.header.frame_id), 10)
    executor.add_node(sim)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: bool(frames), timeout=30)
        sim.set_parameters([Parameter('tf_frame_prefix', value='yard/~')
                            if node == 'fleet' else Parameter('tf_frame_prefix', value='yard')])
        assert spin_until(executor, lambda: frames[-1] == prefix + 'base_scan', timeout=30), \
            frames[-1]
        probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', statics.append, LATCHED)
        assert spin_until(executor, lambda: any(
            t.child_frame_id == prefix + 'base_scan' for m in statics for t in m.transforms),
            timeout=30), [t.child_frame_id for m in statics for t in m.transforms]
        (t,) = [t for m in statics for t in m.transforms
                if t.child_frame_id == prefix + 'base_scan']
        assert t.header.frame_id == prefix + 'base_link'
    finally:
        executor.remove_node(sim)
        executor.remove_node(probe)
        probe.destroy_node()
        sim.destroy_node()


@pytest.mark.parametrize('node', ['base', 'fleet'])
def test_a_scan_no_reader_matches_is_cast_but_neither_encoded_nor_written(
        context: Any, executor: Any, node: str) -> None:
    """
    Robot ``b`` has a scan reader, ``a`` none: ``b``'s scans are written, ``a``'s only cast.

    The cast keeps the noise streams as replay draws them (read or not); the encoding and the
    write (about 5 us a robot) wait for a reader, as odom's do. The base, a fleet of one: its
    scans are encoded once a reader comes. Failed before: every due robot was encoded and
    written, read or not.
    """
    if node == 'fleet':
        sim = FleetNode(context=context, parameter_overrides=[
            Parameter('map', value=ROOM), Parameter('robots', value=['a', 'b']),
            Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
            Parameter('scan.rate', value=50.0)])
        topics, read = ['/b/scan'], {1}
    else:
        sim = BaseNode(context=context, parameter_overrides=[
            Parameter('map', value=ROOM), Parameter('scan.rate', value=50.0)])
        topics, read = [], set()
    encoded: List[List[int]] = []
    cast: List[List[int]] = []
    world = sim.world
    encode, scan_plan = world._scans.encode, world.world.scan_plan

    def encode_spy(stamp: int, ranges: Any, robots: Any) -> Any:
        encoded.append(np.asarray(robots).tolist())
        return encode(stamp, ranges, robots)

    def scan_spy(poses: Any, robots: Any = None, *args: Any, **kwargs: Any) -> Any:
        cast.append(np.asarray(robots).tolist())  # a tick's cast (World.scan_plan)
        return scan_plan(poses, robots, *args, **kwargs)

    world._scans.encode, world.world.scan_plan = encode_spy, scan_spy
    probe = rclpy.create_node('scan_reader_probe', context=context)
    got: List[Any] = []
    for topic in topics:
        probe.create_subscription(LaserScan, topic, got.append, 10)
    executor.add_node(sim)
    executor.add_node(probe)
    try:
        if topics:
            assert spin_until(executor, lambda: len(got) >= 3, timeout=30.0)
        else:
            assert spin_until(executor, lambda: len(cast) >= 10, timeout=30.0)
    finally:
        executor.remove_node(probe)
        executor.remove_node(sim)
        probe.destroy_node()
        sim.destroy_node()
    assert cast and all(robots for robots in cast)
    assert {i for robots in encoded for i in robots} == read
