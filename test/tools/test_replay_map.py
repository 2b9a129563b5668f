"""
Tests of ``replay BAG --map FILE``: collisions applied offline, a scan per robot, map -> odom.

The room of ``maps/room.yaml`` has its free interior exactly [-2.45, 2.45] x [-1.95, 1.95], so a
robot of radius r driving along +x from the centre stops at x = 2.45 - r, and its scan's
forward beam then reads r.
"""

import math
from pathlib import Path
from typing import Any, Dict, List, Sequence

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.contact import BACKOFF
import numpy as np
import pytest
from replay_helpers import NS, odometry, replay_refuses, run_replay, START_NS, twist_bag
from rosbags.typesys import get_typestore, Stores

MAPS = Path(__file__).resolve().parents[2] / 'maps'
ROOM = str(MAPS / 'room.yaml')
RADIUS = 0.27  # footprint_radius's default


def _into_the_wall(path: Path) -> Path:
    """Drive +x at 0.3 m/s for 12 s (3.6 m: the wall is 2.18 m away), then rest."""
    t = np.arange(0.0, 14.0, 0.1)
    return twist_bag(path, t, np.where(t < 12.0, 0.3, 0.0), np.zeros(t.size))


def _scans(path: Path, topic: str = '/scan') -> List[Any]:
    with BagReader(path) as bag:
        return [bag.decode(m) for m in bag.messages([topic])]


def _tf(path: Path) -> List[Any]:
    store = get_typestore(Stores.ROS2_JAZZY)
    with BagReader(path) as bag:
        return [store.deserialize_cdr(m.data, 'tf2_msgs/msg/TFMessage')
                for m in bag.messages(['/tf'])]


@pytest.mark.slow
def test_a_robot_stops_at_the_wall_and_scans_it(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    """Contact at x = 2.45 - r (backed off 1 um), one contact, the forward beam reads r."""
    bag = _into_the_wall(tmp_path / 'in')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--map', ROOM],
                                capsys)
    assert code == 0, err
    assert 'contacts: 1' in out.splitlines()
    odom = odometry(tmp_path / 'out')
    assert odom['x'][-1] == pytest.approx(2.45 - RADIUS - BACKOFF, abs=1e-6)
    assert np.max(odom['x']) <= 2.45 - RADIUS
    scans = _scans(tmp_path / 'out')
    last = scans[-1]
    assert last.header.frame_id == 'base_scan' and len(last.ranges) == 360
    forward = int(round((0.0 - last.angle_min) / last.angle_increment))
    assert last.ranges[forward] == pytest.approx(RADIUS + BACKOFF, abs=1e-6)
    # at 10 Hz: stamps 100 ms apart, on the odometry's ticks, the first at the first tick
    stamps = np.array([s.header.stamp.sec * NS + s.header.stamp.nanosec for s in scans])
    assert stamps[0] == odom['stamp'][0] and set(np.diff(stamps).tolist()) == {NS // 10}
    assert set(stamps.tolist()) <= set(odom['stamp'].tolist())
    transforms = _tf(tmp_path / 'out')[-1].transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in transforms] == [
        ('odom', 'base_link'), ('map', 'odom')]
    assert transforms[1].transform.translation.x == 0.0


def test_without_a_map_nothing_changes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """No --map: the robot drives through where the wall would be; no scan, no map frame."""
    bag = _into_the_wall(tmp_path / 'in')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert 'contacts' not in out
    assert odometry(tmp_path / 'out')['x'][-1] == pytest.approx(3.6, abs=0.02)
    with BagReader(tmp_path / 'out') as bag:
        assert '/scan' not in bag.topics
    assert len(_tf(tmp_path / 'out')[-1].transforms) == 1


@pytest.mark.slow
def test_the_map_parameter_of_a_params_file_is_the_map(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    """base_node's parameters with map, footprint_radius and scan.*: replay drives there."""
    bag = _into_the_wall(tmp_path / 'in')
    params = tmp_path / 'base.yaml'
    params.write_text(f'base_node:\n  ros__parameters:\n    map: {ROOM}\n'
                      '    footprint_radius: 0.2\n    scan.rate: 5.0\n'
                      '    scan.frame_id: laser\n')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--params-file',
                                 str(params)], capsys)
    assert code == 0, err
    assert odometry(tmp_path / 'out')['x'][-1] == pytest.approx(2.25 - BACKOFF, abs=1e-6)
    scans = _scans(tmp_path / 'out')
    assert scans[-1].header.frame_id == 'laser'
    stamps = [s.header.stamp.sec * NS + s.header.stamp.nanosec for s in scans]
    assert set(np.diff(stamps).tolist()) == {NS // 5}


def _fleet_bag(path: Path, robots: Dict[str, Sequence[float]]) -> Path:
    """Each robot drives forward at v for 8 s (10 Hz Twist), then rests 2 s."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    t = np.arange(0.0, 10.0, 0.1)
    log = START_NS + np.round(t * NS).astype(np.int64)
    with BagWriter(path) as writer:
        for name in robots:
            writer.add_topic(f'/{name}/cmd_vel', 'geometry_msgs/msg/Twist')
        for k in range(t.size):
            for name, (v, w) in robots.items():
                moving = t[k] < 8.0
                writer.write_many(f'/{name}/cmd_vel', layout.encode_many(1, {
                    'linear.x': [v if moving else 0.0], 'angular.z': [w if moving else 0.0]}),
                    log[k:k + 1])
    return path


@pytest.mark.slow
def test_a_fleet_meets_head_on_and_the_robots_see_each_other(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Two robots facing each other stop at contact, 2 r apart; each scan sees the other."""
    bag = _fleet_bag(tmp_path / 'in', {'r0': (0.3, 0.0), 'r1': (0.3, 0.0)})
    params = tmp_path / 'fleet.yaml'
    params.write_text('fleet_node:\n  ros__parameters:\n    robots: [r0, r1]\n'
                      f'    initial_poses: [-1.0, 0.0, 0.0, 1.0, 0.0, {math.pi}]\n')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--params-file',
                                 str(params), '--map', ROOM], capsys)
    assert code == 0, err
    assert 'contacts: 2 (r0 1, r1 1)' in out
    last = {n: _scans(tmp_path / 'out', f'/{n}/scan')[-1] for n in ('r0', 'r1')}
    for name, scan in last.items():
        forward = int(round((0.0 - scan.angle_min) / scan.angle_increment))
        assert scan.ranges[forward] == pytest.approx(RADIUS, abs=1e-5), name
        assert scan.header.frame_id == f'{name}/base_scan'
    # odometry starts at each robot's start pose in map (map -> odom is the identity)
    final = {n: odometry(tmp_path / 'out', f'/{n}/odom') for n in ('r0', 'r1')}
    assert final['r0']['x'][-1] == pytest.approx(-RADIUS, abs=1e-5)
    assert final['r1']['x'][-1] == pytest.approx(RADIUS, abs=1e-5)


def test_a_missing_map_file_exits_2_with_one_line(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    """The map file names itself and its problem."""
    bag = _into_the_wall(tmp_path / 'in')
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '--map',
                           str(tmp_path / 'nope.yaml')], capsys)
    assert f"map file {tmp_path / 'nope.yaml'}: cannot be read" in line
    assert not (tmp_path / 'out').exists()


def test_a_start_pose_in_a_wall_exits_2_with_one_line(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    """initial_pose inside the wall: one line naming the map and the pose."""
    bag = _into_the_wall(tmp_path / 'in')
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '--map', ROOM,
                           '-p', 'initial_pose:=[2.4, 0.0, 0.0]'], capsys)
    assert f'in map {ROOM}: the robot: start pose [2.4, 0, 0]' in line
    assert not (tmp_path / 'out').exists()


@pytest.mark.slow
def test_a_yawed_map_is_placed_as_nav2_does_unless_map_origin_yaw_is_apply(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    The room with origin yaw pi/2: by default unrotated (the wall at 2.45 m), one warning.

    With ``-p map_origin_yaw:=apply`` the room turns about its corner (-2.5, -2) to
    x in [-6.5, -2.5]: (0, 0) is off it, so the robot, given no start pose, is placed in it.
    """
    (tmp_path / 'room.pgm').write_bytes((MAPS / 'room.pgm').read_bytes())
    text = (MAPS / 'room.yaml').read_text()
    (tmp_path / 'yawed.yaml').write_text(
        '\n'.join(f'origin: [-2.5, -2.0, {math.pi / 2!r}]' if line.startswith('origin:')
                  else line for line in text.splitlines()) + '\n')
    bag = _into_the_wall(tmp_path / 'in')
    yawed = str(tmp_path / 'yawed.yaml')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--map', yawed],
                                capsys)
    assert code == 0, err
    stop = 2.45 - RADIUS - BACKOFF
    assert odometry(tmp_path / 'out')['x'][-1] == pytest.approx(stop, abs=1e-6)
    warned = [line for line in err.splitlines() if 'origin yaw' in line]
    assert len(warned) == 1 and 'ignored' in warned[0] and 'Nav2' in warned[0]
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out2'), '--map', yawed,
                                 '-p', 'map_origin_yaw:=apply'], capsys)
    assert code == 0, err
    assert 'applied' in err
    # (0, 0) is off the turned room, so no start pose given: placed in its free space
    assert 'placed in free space' in err
    start = odometry(tmp_path / 'out2')
    assert -6.5 < start['x'][0] < -2.5 and -2.0 < start['y'][0] < 2.0


def test_with_a_map_and_no_start_pose_the_robot_starts_where_the_node_places_it(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    The warehouse's (0, 0) is inside its wall: replay places the robot as base_node does.

    Before: exit 2, "the robot: start pose [0, 0, 0] puts the body ... inside an obstacle".
    """
    from diffdrive_ros.core.world import World
    from diffdrive_ros.world.mapfile import load_map
    warehouse = str(MAPS / 'warehouse.yaml')
    t = np.arange(0.0, 1.0, 0.1)
    bag = twist_bag(tmp_path / 'in', t, np.zeros(t.size), np.zeros(t.size))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--map', warehouse],
                                capsys)
    assert code == 0, err
    world = World(load_map(warehouse), RADIUS)
    expected = world.place([[0.0, 0.0, 0.0]], 1.0, 0.6)[0]
    assert expected.tolist() != [0.0, 0.0, 0.0]
    x, y, yaw = expected.tolist()
    assert err.count('placed in free space') == 1
    assert f'no start pose given: placed in free space at [{x:g}, {y:g}, {yaw:g}]' in err
    odom = odometry(tmp_path / 'out')
    assert (odom['x'][0], odom['y'][0]) == (x, y)


def test_a_given_start_pose_in_a_wall_stays_an_error_even_the_default(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """-p initial_pose:=[0, 0, 0] in the warehouse is given: exit 2, as base_node does."""
    t = np.arange(0.0, 1.0, 0.1)
    bag = twist_bag(tmp_path / 'in', t, np.zeros(t.size), np.zeros(t.size))
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '--map',
                           str(MAPS / 'warehouse.yaml'), '-p', 'initial_pose:=[0.0, 0.0, 0.0]'],
                          capsys)
    assert 'the robot: start pose [0, 0, 0] puts the body (radius 0.27 m) inside an obstacle ' \
        'of the map' in line
