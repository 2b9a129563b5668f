"""
Tests of fleet replay against fleet_node's rules: robot names, seeds and start poses.

Regression (issue 16, point 7): fleet replay seeded each robot from its topic's full namespace
while ``fleet_node`` seeds it from its name relative to the node's namespace; every robot
started at the one ``initial_pose``; and a ``fleet_node`` parameter file (``robots``,
``initial_poses``) was refused. The live check (a recorded ``fleet_node`` run replayed with the
same file) is :mod:`test_live`.
"""

from pathlib import Path
from typing import List, Sequence

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.fleet import robot_seed
import numpy as np
import pytest
from replay_helpers import NS, odometry, replay_refuses, run_replay, START_NS

NOISE = ['-p', 'encoder_noise_stddev:=0.002', '-p', 'left_wheel_slip:=0.05']
POSES = {'r0': (1.0, 2.0, 0.5), 'r1': (-1.0, 0.0, 1.0)}


def site_bag(path: Path, namespace: str = '/site') -> Path:
    """Two robots, r0 and r1, in ``namespace``: Twist commands starting together at 20 Hz."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    rng = np.random.default_rng(16)
    with BagWriter(path) as writer:
        for name, n in (('r0', 60), ('r1', 90)):
            topic = f'{namespace.rstrip("/")}/{name}/cmd_vel'
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
            writer.write_many(topic, layout.encode_many(n, {
                'linear.x': rng.uniform(-0.5, 0.5, n), 'angular.z': rng.uniform(-1, 1, n)}),
                START_NS + np.arange(n, dtype=np.int64) * (NS // 20))
    return path


def fleet_params(path: Path, key: str = 'fleet_node', seed: int = 7) -> Path:
    """Write a fleet_node parameter file for r0 and r1 at :data:`POSES`."""
    poses = ', '.join(str(x) for name in ('r0', 'r1') for x in POSES[name])
    path.write_text(f'{key}:\n  ros__parameters:\n    robots: [r0, r1]\n'
                    f'    initial_poses: [{poses}]\n    seed: {seed}\n'
                    '    encoder_noise_stddev: 0.002\n    left_wheel_slip: 0.05\n')
    return path


def assert_robot_equals_alone(fleet: Path, bag: Path, tmp_path: Path, topic: str,
                              capsys: pytest.CaptureFixture, args: Sequence[str]) -> None:
    """Assert one robot of a fleet output equals its one-topic replay with ``args``."""
    alone = tmp_path / ('alone' + topic.replace('/', '_'))
    code, _, err = run_replay([str(bag), '-o', str(alone), '--topic', topic, *args], capsys)
    assert code == 0, err
    mine, ref = odometry(fleet, topic.rsplit('/', 1)[0] + '/odom'), odometry(alone)
    n = len(ref['stamp'])
    np.testing.assert_array_equal(mine['stamp'][:n], ref['stamp'])
    for key in ('x', 'y', 'yaw', 'v', 'omega'):
        np.testing.assert_allclose(mine[key][:n], ref[key], rtol=0, atol=1e-12)


def pose_args(name: str) -> List[str]:
    """Return ``-p initial_pose:=...`` for robot ``name``."""
    return ['-p', f'initial_pose:=[{", ".join(str(x) for x in POSES[name])}]']


@pytest.mark.slow
def test_robots_are_seeded_from_their_name_in_the_fleet_namespace(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """In /site, robot /site/r0 is r0, seeded robot_seed(seed, 'r0') as fleet_node seeds it."""
    bag = site_bag(tmp_path / 'in')
    fleet = tmp_path / 'fleet'
    code, out, err = run_replay([str(bag), '-o', str(fleet), '--topic', '/site/*/cmd_vel',
                                 '--namespace', '/site', '-p', 'seed:=7', *NOISE], capsys)
    assert code == 0, err
    assert 'of 2 robots (r0, r1)' in out
    for name in ('r0', 'r1'):
        assert_robot_equals_alone(fleet, bag, tmp_path, f'/site/{name}/cmd_vel', capsys,
                                  [*NOISE, '-p', f'seed:={robot_seed(7, name)}'])
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '--topic', '/site/*/cmd_vel',
                           '--namespace', '/other'], capsys)
    assert "namespace '/site/r0' is not inside the fleet's namespace '/other'" in line


@pytest.mark.parametrize('key', ['fleet_node', '/site/fleet_node', '/**'])
@pytest.mark.slow
def test_a_fleet_node_parameter_file_replays_its_robots_at_their_poses(
        tmp_path: Path, capsys: pytest.CaptureFixture, key: str) -> None:
    """
    ``--params-file`` of fleet_node: its robots, each at its pose and with its seed.

    Each robot equals its one-topic replay with that pose and seed, and its odometry starts at
    its pose.
    """
    bag = site_bag(tmp_path / 'in')
    params = fleet_params(tmp_path / 'fleet.yaml', key)
    fleet = tmp_path / 'fleet'
    code, out, err = run_replay([str(bag), '-o', str(fleet), '--params-file', str(params),
                                 '--namespace', '/site'], capsys)
    assert code == 0, err
    assert 'of 2 robots (r0, r1)' in out
    for name in ('r0', 'r1'):
        odom = odometry(fleet, f'/site/{name}/odom')
        x, y, yaw = POSES[name]
        assert (odom['x'][0], odom['y'][0], odom['yaw'][0]) == pytest.approx((x, y, yaw))
        assert_robot_equals_alone(fleet, bag, tmp_path, f'/site/{name}/cmd_vel', capsys,
                                  [*NOISE, *pose_args(name), '-p',
                                   f'seed:={robot_seed(7, name)}'])


def test_fleet_parameters_on_the_command_line_and_their_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``-p robots:=...`` replays those robots; a robot missing from the bag is one line."""
    bag = site_bag(tmp_path / 'in', '/')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'one'), '-p', 'robots:=[r1]',
                                 '-p', 'initial_poses:=[-1.0, 0.0, 1.0]'], capsys)
    assert code == 0, err
    assert 'of 1 robots (r1)' in out
    odom = odometry(tmp_path / 'one', '/r1/odom')
    assert (odom['x'][0], odom['y'][0]) == pytest.approx((-1.0, 0.0))
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '-p', 'robots:=[r0, r9]',
                           '-p', 'initial_poses:=[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]'], capsys)
    assert "no command topic '/r9/cmd_vel'" in line
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out'), '-p', 'robots:=[r0]',
                           '-p', 'initial_poses:=[0.0, 0.0, 0.0]', '--topic', '/r*/cmd_vel'],
                          capsys)
    assert "with fleet_node parameters, give the robots' one relative command topic" in line


def test_the_fleet_of_a_bag_is_every_namespace_with_the_command_topic_slashes_and_all(
        tmp_path: Path) -> None:
    """
    bag_fleet: ``/robot1/sub/cmd_vel`` is robot ``robot1/sub``, as fleet_node names it.

    fleet_node takes ``robots: [robot1, robot1/sub]`` (a relative name, single slashes:
    ``params.fleet.fleet_layout``) and gives the second ``/robot1/sub/cmd_vel``; a glob
    (``/robot[12]*/cmd_vel``: fnmatch's ``*`` takes slashes) picks it as that robot too.
    Not in the fleet: another command name, a topic that is not a Twist, and topics outside
    the fleet's namespace. (Pins the rule; it passed before the root fix too.)
    """
    from diffdrive_ros.bag.reader import BagReader
    from diffdrive_ros.params.fleet import fleet_layout
    from diffdrive_ros.replay.commands import match_topics
    from diffdrive_ros.replay.run import bag_fleet

    assert fleet_layout({'robots': ['robot1', 'robot1/sub', 'robot2']})[0][1] == 'robot1/sub'
    topics = {'/robot1/cmd_vel': 'geometry_msgs/msg/Twist',
              '/robot1/sub/cmd_vel': 'geometry_msgs/msg/TwistStamped',
              '/robot2/cmd_vel': 'geometry_msgs/msg/Twist',
              '/robot3/cmd_vel_nav': 'geometry_msgs/msg/Twist',
              '/robot4/cmd_vel': 'std_msgs/msg/String',
              '/site/r0/cmd_vel': 'geometry_msgs/msg/Twist'}
    with BagWriter(tmp_path / 'in') as writer:
        for topic, msgtype in topics.items():
            writer.add_topic(topic, msgtype)
    with BagReader(tmp_path / 'in') as bag:
        part = match_topics(bag, ['/robot[12]/cmd_vel'])
        assert [i.name for i in part] == ['/robot1/cmd_vel', '/robot2/cmd_vel']
        assert bag_fleet(bag, part, '/') == ['robot1', 'robot1/sub', 'robot2', 'site/r0']
        every = match_topics(bag, ['/robot[12]*/cmd_vel'])
        assert [i.name for i in every] == ['/robot1/cmd_vel', '/robot1/sub/cmd_vel',
                                           '/robot2/cmd_vel']
        assert bag_fleet(bag, match_topics(bag, ['/site/r0/cmd_vel']), '/site') == ['r0']
        assert bag_fleet(bag, match_topics(bag, ['/robot1/sub/cmd_vel']), '/robot1') == [
            'sub']


def test_the_root_command_topic_is_no_robot_of_a_fleet_in_the_root(tmp_path: Path) -> None:
    """
    bag_fleet in ``/``: ``/cmd_vel`` is not robot ``''``, as ``/site/cmd_vel`` is none in /site.

    fleet_node has no robot ``''`` (``fleet_layout`` refuses it); a ``/cmd_vel`` in the bag is
    a base_node's or a teleop's (teleop_twist_keyboard's default), with a world of its own.
    Failed before: the fleet's own namespace was left out by ``ns != inside.rstrip('/')``,
    which is ``''`` in the root, so ``''`` was counted, ranked first, and every robot of a
    partial replay scanned one turn late over one slot more. Picked, it stays in the fleet.
    """
    from diffdrive_ros.bag.reader import BagReader
    from diffdrive_ros.replay.commands import match_topics
    from diffdrive_ros.replay.run import bag_fleet

    with BagWriter(tmp_path / 'in') as writer:
        for topic in ('/cmd_vel', '/robot1/cmd_vel', '/robot2/cmd_vel', '/site/cmd_vel',
                      '/site/r0/cmd_vel'):
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
    with BagReader(tmp_path / 'in') as bag:
        assert bag_fleet(bag, match_topics(bag, ['/robot2/cmd_vel']), '/') == [
            'robot1', 'robot2', 'site', 'site/r0']
        assert bag_fleet(bag, match_topics(bag, ['/site/r0/cmd_vel']), '/site') == ['r0']
        assert bag_fleet(bag, match_topics(bag, ['/site/r0/cmd_vel']), '/site/') == ['r0']
        assert bag_fleet(bag, match_topics(bag, ['/cmd_vel', '/robot1/cmd_vel']), '/') == [
            '', 'robot1', 'robot2', 'site', 'site/r0']
