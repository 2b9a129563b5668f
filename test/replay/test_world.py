"""Tests of replay/world.py: the world of a replay, its scan ticks and scans, with no ROS."""

from pathlib import Path

from diffdrive_ros.core.world import scan_turns, ScanConfig, World
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.params.world import WORLD_PARAMS
from diffdrive_ros.replay.commands import ReplayError
from diffdrive_ros.replay.world import cast_scans, make_world
from diffdrive_ros.world.mapfile import load_map
import numpy as np
import pytest

ROOM = Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml'
MS = 1_000_000


def _scan_ticks(ticks: np.ndarray) -> list:
    grid = load_map(ROOM)
    poses = [np.zeros((ticks.size, 3))]
    return cast_scans(World(grid, 0.27, 1, ScanConfig(rate=10.0)), poses, ticks)[0][0].tolist()


def test_scans_every_fifth_tick_of_50_hz_at_10_hz() -> None:
    """Regular 20 ms ticks and 100 ms scans: the first tick, then every fifth."""
    assert _scan_ticks(7 * MS + 20 * MS * np.arange(23)) == [0, 5, 10, 15, 20]
    # the grid is the clock's: ticks from 47 ms scan first at 107 ms
    assert _scan_ticks(47 * MS + 20 * MS * np.arange(23))[:2] == [0, 3]


def test_scans_follow_the_nodes_schedule_on_late_and_skipped_ticks() -> None:
    """Late ticks keep the scan grid; a tick late by more than a period catches up once."""
    # the scan times 0, 100, 200...: 0 at 0, 100 at 103, 200 at 230; 520 catches up (420,
    # 520]: 500; 600 at 610; 625 nothing (700 not yet).
    ticks = np.array([0, 50, 99, 103, 180, 230, 290, 520, 610, 625]) * MS
    assert _scan_ticks(ticks) == [0, 3, 5, 7, 8]


def _values(**overrides: object) -> dict:
    return resolve(WORLD_PARAMS, overrides)


def test_make_world_takes_the_nodes_parameters() -> None:
    """Radius, scan and seeds as the node gives them; the start poses checked."""
    grid = load_map(ROOM)
    world = make_world(_values(footprint_radius=0.2, **{'scan.range_max': 5.0}), grid,
                       ['a', 'b'], [1, 2], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert world.radius.tolist() == [0.2, 0.2] and world.scan_config.range_max == 5.0
    assert world.count == 2 and world.beam_angles.size == 360


@pytest.mark.parametrize('poses,words', [
    ([[2.4, 0.0, 0.0]], 'the robot: start pose [2.4, 0, 0] puts the body'),
    ([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]], 'r0: start pose [0, 0, 0] puts the body (radius 0.27 m) '
                                         'inside another robot, r1 (overlap 0.24 m)'),
])
def test_a_start_pose_inside_an_obstacle_is_refused(poses: list, words: str) -> None:
    """A body in a wall or in another robot: ReplayError naming the map and the robot."""
    names = [''] if len(poses) == 1 else ['r0', 'r1']
    with pytest.raises(ReplayError, match=r'in map room\.yaml: ') as err:
        make_world(_values(), load_map(ROOM), names, [0] * len(poses), poses, 'room.yaml')
    assert words in str(err.value)


def test_cast_scans_are_the_worlds_scans_in_tick_order() -> None:
    """
    Each robot's scan ticks are its own (staggered), cast from its true pose, noise in order.

    Two robots, 10 Hz on 50 Hz ticks: robot 0 at the first tick and every fifth, robot 1 half a
    period later (its scan times 50 and 150 ms, at the ticks of 60 and 160 ms). Failed before:
    every robot scanned at the same ticks.
    """
    grid = load_map(ROOM)
    scan = ScanConfig(noise_stddev=0.01)
    poses = [np.column_stack([np.linspace(-1, 0, 11), np.zeros(11), np.zeros(11)]),
             np.column_stack([np.linspace(1, 0.6, 11), np.ones(11), np.full(11, 3.0)])]
    ticks = 20 * MS * np.arange(11)
    index, ranges = cast_scans(World(grid, 0.27, 2, scan, [4, 5], tick_rate=50.0), poses,
                               ticks)
    assert [ix.tolist() for ix in index] == [[0, 5, 10], [3, 8]]
    assert [r.shape for r in ranges] == [(3, 360), (2, 360)]
    same = World(grid, 0.27, 2, scan, [4, 5])
    for k in range(11):
        for i in (0, 1):
            if k in index[i].tolist():
                row = index[i].tolist().index(k)
                got = same.scan(np.stack([p[k] for p in poses]), [i])[0]
                np.testing.assert_array_equal(ranges[i][row], got)


def test_a_robots_scan_ticks_do_not_depend_on_the_order_of_the_robot_list() -> None:
    """
    The robots' turns follow their names, not their places in the list: live and replay agree.

    ``fleet_node`` lists ``robot1 .. robot10`` in the ``robots`` order; a glob replay
    (``--topic '/robot*/cmd_vel'``) finds them sorted as topics (``robot1, robot10, robot2``
    ..). Each named robot scans at the same ticks either way, in the natural order of the
    names (``robot2`` before ``robot10``). Failed before: the phases followed the list's
    index, so ``robot10`` scanned at the second phase in the replay and the last one live.
    """
    natural = [f'robot{i}' for i in range(1, 11)]
    listed = sorted(natural)
    assert listed != natural
    ticks = 20 * MS * np.arange(60)
    got = {}
    for names in (natural, listed):
        poses = [[3.0 * k - 15.0, 8.0, 0.0] for k in range(len(names))]
        world = make_world({**_values(), 'publish_rate': 50.0}, None, names, [0] * len(names),
                           poses)
        index, _ = cast_scans(world, [np.tile(p, (ticks.size, 1)) for p in poses], ticks)
        got[tuple(names)] = {name: ix.tolist() for name, ix in zip(names, index)}
    assert got[tuple(natural)] == got[tuple(listed)]
    plain = World(None, 0.2, 10, ScanConfig(), tick_rate=50.0)  # turns by index
    by_index, _ = cast_scans(plain, [np.zeros((ticks.size, 3))] * 10, ticks)
    assert [got[tuple(natural)][name] for name in natural] == [ix.tolist() for ix in by_index]
    assert scan_turns(['r' + '9' * 5000, 'r10', 'r9', 'r009x', 'r']) == [4, 3, 1, 2, 0]


def _robots_bag(path: Path, names: list, start_ns: int) -> Path:
    """Each robot drives forward at 0.1 m/s for 2 s (10 Hz Twist) from ``start_ns``."""
    from diffdrive_ros.bag.cdr import FixedLayout
    from diffdrive_ros.bag.writer import BagWriter

    layout = FixedLayout('geometry_msgs/msg/Twist')
    log = start_ns + 100 * MS * np.arange(20, dtype=np.int64)
    topics = [f'/{name}/cmd_vel' if name else '/cmd_vel' for name in names]  # '': the root's
    with BagWriter(path) as writer:
        for topic in topics:
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
        for k in range(log.size):
            for topic in topics:
                writer.write_many(topic, layout.encode_many(
                    1, {'linear.x': [0.1], 'angular.z': [0.0]}), log[k:k + 1])
    return path


def _live_scans(grid: object, fleet: list, ticks: list, before: int = 37) -> dict:
    """Return each robot's scan stamps from ``ticks[0]`` on, as a live ``fleet`` scans them."""
    world = World(grid, 0.27, len(fleet), ScanConfig(rate=10.0), tick_rate=50.0,
                  turns=scan_turns(fleet))
    due = {n: [] for n in fleet}
    for now in [ticks[0] - k * 20 * MS for k in range(before, 0, -1)] + ticks:
        for i in world.scans_due(now).tolist():
            if now >= ticks[0]:
                due[fleet[i]].append(now)
    return due


def _stamps(path: Path, topic: str) -> list:
    from diffdrive_ros.bag.reader import BagReader

    with BagReader(path) as bag:
        return [(lambda s: s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec)(
            bag.decode(m)) for m in bag.messages([topic])]


def test_a_replay_of_part_of_a_fleet_scans_each_robot_at_its_live_ticks(
        tmp_path: Path) -> None:
    """
    A live fleet of 4, a glob replay of 2 of them: their scan stamps are the live ones.

    The bag's first command is at 1700000000.737 s, not on a period boundary; the live node
    ticked from 37 ticks before it. The live stamps are the node's schedule
    (``World.scans_due`` of the 4 robots on its ticks); the replay of all 4 and of robots 2
    and 3 give the same. Failed before: the replay of 2 spread its phases over 2 robots (and
    the grid was anchored at the replay's first tick, 40 ms off the live node's).
    """
    from diffdrive_ros.replay.run import fleet_replay

    names = ['robot1', 'robot2', 'robot3', 'robot4']
    t0 = 1_700_000_000 * 1_000_000_000 + 737 * MS
    bag = _robots_bag(tmp_path / 'in', names, t0)
    grid = load_map(ROOM)
    got = {}
    for label, topics in (('all', ['/robot*/cmd_vel']), ('part', ['/robot[23]/cmd_vel'])):
        out = tmp_path / label
        result = fleet_replay(str(bag), str(out), topics=topics, grid=grid,
                              params=None, poses_given=False)
        got[label] = {n: _stamps(out, f'/{n}/scan') for n in result.robots}
        ticks = _stamps(out, '/robot2/odom')
    assert sorted(got['part']) == ['robot2', 'robot3']
    live = World(grid, 0.27, 4, ScanConfig(rate=10.0), tick_rate=50.0, turns=scan_turns(names))
    before = [ticks[0] - k * 20 * MS for k in range(37, 0, -1)]
    want = {n: [] for n in names}
    for now in before + ticks:
        for i in live.scans_due(now).tolist():
            if now >= ticks[0]:
                want[names[i]].append(now)
    for name in ('robot2', 'robot3'):
        assert got['part'][name] == want[name] and got['all'][name] == want[name], name
    assert got['all'] == want


def test_a_robot_name_with_a_slash_keeps_its_turn_in_a_replay_of_part_of_the_fleet(
        tmp_path: Path) -> None:
    """
    Live ``robots: [robot1, robot1/sub, robot2]``; a replay of robot1 and robot2 alone.

    fleet_node accepts a name with slashes (``params.fleet._NAME``: ``site1/robot1``) beside
    one that is its prefix, and its world ranks ``robot1/sub`` among the three; so
    ``/robot1/sub/cmd_vel`` in the bag is robot ``robot1/sub`` of the fleet
    (:func:`diffdrive_ros.replay.run.bag_fleet`) and robot2 keeps its turn 2 of 3 slots.
    Counting it out (the fleet as the single-token namespaces, robot1 and robot2) spreads
    their phases over 2 slots and moves robot2's scans off its live ticks.
    """
    from diffdrive_ros.replay.run import fleet_replay

    names = ['robot1', 'robot1/sub', 'robot2']
    t0 = 1_700_000_000 * 1_000_000_000 + 737 * MS
    bag = _robots_bag(tmp_path / 'in', names, t0)
    grid = load_map(ROOM)
    result = fleet_replay(str(bag), str(tmp_path / 'part'), topics=['/robot[12]/cmd_vel'],
                          grid=grid, params=None, poses_given=False)
    assert result.robots == ['robot1', 'robot2']
    got = {n: _stamps(tmp_path / 'part', f'/{n}/scan') for n in result.robots}
    ticks = _stamps(tmp_path / 'part', '/robot2/odom')
    live = _live_scans(grid, names, ticks)
    assert got == {n: live[n] for n in result.robots}
    assert got['robot2'] != _live_scans(grid, result.robots, ticks)['robot2']  # tells apart


def test_a_teleops_root_cmd_vel_is_not_counted_in_a_replay_of_part_of_the_fleet(
        tmp_path: Path) -> None:
    """
    A live fleet of 4 in ``/`` and a ``/cmd_vel`` in the bag: robots 2 and 3 keep their ticks.

    ``/cmd_vel`` is no robot of fleet_node (it has no robot ``''``): a teleop's, say
    (teleop_twist_keyboard's default topic). Failed before: bag_fleet counted it as robot
    ``''``, first in the ranks, so robot2 and robot3 scanned at turns 2 and 3 of 5 slots, not
    1 and 2 of 4.
    """
    from diffdrive_ros.replay.run import fleet_replay

    names = ['robot1', 'robot2', 'robot3', 'robot4']
    t0 = 1_700_000_000 * 1_000_000_000 + 737 * MS
    bag = _robots_bag(tmp_path / 'in', [''] + names, t0)
    grid = load_map(ROOM)
    result = fleet_replay(str(bag), str(tmp_path / 'part'), topics=['/robot[23]/cmd_vel'],
                          grid=grid, params=None, poses_given=False)
    assert result.robots == ['robot2', 'robot3']
    got = {n: _stamps(tmp_path / 'part', f'/{n}/scan') for n in result.robots}
    live = _live_scans(grid, names, _stamps(tmp_path / 'part', '/robot2/odom'))
    assert got == {n: live[n] for n in result.robots}
