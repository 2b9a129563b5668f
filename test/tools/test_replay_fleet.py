"""Tests of fleet replay: ``replay BAG --topic '/robot*/cmd_vel'`` equals each robot alone."""

from pathlib import Path
import re
from typing import Any, List

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.fleet import robot_seed
import numpy as np
import pytest
from replay_helpers import NS, odometry, replay_refuses, run_replay, START_NS
from rosbags.typesys import get_typestore, Stores

ROBOTS = ('robot1', 'robot2', 'robot3')
PARAMS = ['-p', 'encoder_noise_stddev:=0.002', '-p', 'left_wheel_slip:=0.05', '-p', 'seed:=3',
          '-p', 'linear.x.max_acceleration:=1.5']


def fleet_bag(path: Path) -> Path:
    """Three robots whose commands start together and end at different times, and a decoy."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    rng = np.random.default_rng(6)
    with BagWriter(path) as writer:
        for k, name in enumerate(ROBOTS + ('decoy',)):
            topic = f'/{name}/cmd_vel' if name != 'decoy' else '/decoy/teleop'
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
            n = 40 + 25 * k
            times = np.arange(n) * 0.1 + np.concatenate([[0.0], rng.uniform(0, 0.05, n - 1)])
            columns = {'linear.x': rng.uniform(-0.6, 0.6, n), 'angular.z': rng.uniform(-1, 1, n)}
            writer.write_many(topic, layout.encode_many(n, columns),
                              START_NS + np.round(times * NS).astype(np.int64))
    return path


def _joints(path: Path, topic: str) -> np.ndarray:
    with BagReader(path) as bag:
        rows = [list(m.position) + list(m.velocity) for m in
                (bag.decode(msg) for msg in bag.messages([topic]))]
    return np.array(rows)


def _tf(path: Path) -> List[Any]:
    """Return the /tf messages (tf2_msgs is not installed here: rosbags decodes them)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    with BagReader(path) as bag:
        return [store.deserialize_cdr(msg.data, 'tf2_msgs/msg/TFMessage')
                for msg in bag.messages(['/tf'])]


@pytest.mark.slow
def test_fleet_replay_equals_each_robot_alone(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    """A glob replays three robots at once; each equals its one-topic replay, seeded alike."""
    bag = fleet_bag(tmp_path / 'in')
    fleet = tmp_path / 'fleet'
    code, out, err = run_replay([str(bag), '-o', str(fleet), '--topic', '/robot*/cmd_vel',
                                 *PARAMS], capsys)
    assert code == 0, err
    assert 'of 3 robots (robot1, robot2, robot3)' in out
    with BagReader(fleet) as reader:
        topics = set(reader.topics)
    assert {'/robot2/odom', '/robot2/joint_states', '/robot2/ground_truth', '/tf',
            '/robot2/cmd_vel'} <= topics and '/decoy/teleop' not in topics
    stamps = None
    for name in ROBOTS:
        alone = tmp_path / name
        code, _, err = run_replay([str(bag), '-o', str(alone), '--topic', f'/{name}/cmd_vel',
                                   *PARAMS, '-p', f'seed:={robot_seed(3, name)}'], capsys)
        assert code == 0, err
        mine, ref = odometry(fleet, f'/{name}/odom'), odometry(alone)
        n = len(ref['stamp'])
        assert len(mine['stamp']) >= n
        np.testing.assert_array_equal(mine['stamp'][:n], ref['stamp'])
        for key in ('x', 'y', 'yaw', 'v', 'omega'):
            np.testing.assert_allclose(mine[key][:n], ref[key], rtol=0, atol=1e-12)
        truth, ref_truth = odometry(fleet, f'/{name}/ground_truth'), odometry(alone,
                                                                              '/ground_truth')
        np.testing.assert_allclose(truth['x'][:n], ref_truth['x'], rtol=0, atol=1e-12)
        np.testing.assert_allclose(_joints(fleet, f'/{name}/joint_states')[:n],
                                   _joints(alone, '/joint_states'), rtol=0, atol=1e-12)
        if stamps is None:
            stamps = mine['stamp']
        np.testing.assert_array_equal(mine['stamp'], stamps)  # one timeline for all
    tf = _tf(fleet)
    assert len(tf) == len(stamps)
    last = tf[-1].transforms
    assert [t.child_frame_id for t in last] == [f'{n}/base_link' for n in ROBOTS]
    assert [t.header.frame_id for t in last] == [f'{n}/odom' for n in ROBOTS]
    x3 = odometry(fleet, '/robot3/odom')['x']
    assert [m.transforms[2].transform.translation.x for m in tf] == list(x3)


@pytest.mark.slow
def test_repeated_topics_equal_the_glob(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--topic given twice replays those two robots, as the glob does for them."""
    bag = fleet_bag(tmp_path / 'in')
    both = tmp_path / 'both'
    code, out, err = run_replay([str(bag), '-o', str(both), '--topic', 'robot1/cmd_vel',
                                 '--topic', '/robot3/cmd_vel', '-q'], capsys)
    assert code == 0, err
    glob = tmp_path / 'glob'
    assert run_replay([str(bag), '-o', str(glob), '--topic', '/robot[13]/cmd_vel', '-q'],
                      capsys)[0] == 0
    for name in ('robot1', 'robot3'):
        a, b = odometry(both, f'/{name}/odom'), odometry(glob, f'/{name}/odom')
        np.testing.assert_array_equal(a['x'], b['x'])
    with BagReader(both) as reader:
        assert '/robot2/odom' not in reader.topics


def test_glob_matching_nothing_exits_2_with_one_line(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    """A glob that matches no topic names the pattern and lists the bag's topics."""
    bag = fleet_bag(tmp_path / 'in')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--topic',
                                 '/nobody*/cmd_vel', '--topic', '/robot1/cmd_vel'], capsys)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "'/nobody*/cmd_vel'" in lines[0]
    assert 'no topic matches' in lines[0] and '/robot2/cmd_vel' in lines[0]
    assert not (tmp_path / 'out').exists()


@pytest.mark.slow
def test_fleet_span_beyond_max_ticks_is_refused_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """One robot's commands three years apart: the fleet is refused, naming the span."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    year = 365.25 * 86400
    path = tmp_path / 'in'
    with BagWriter(path) as writer:
        for name, offsets in (('robot1', np.arange(50) * 0.02), ('robot2', [0.0, 3 * year])):
            topic = f'/{name}/cmd_vel'
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
            n = len(offsets)
            writer.write_many(topic, layout.encode_many(n, {'linear.x': np.full(n, 0.3)}),
                              START_NS + np.round(np.asarray(offsets) * NS).astype(np.int64))
    topics = ['--topic', '/robot*/cmd_vel']
    line = replay_refuses([str(path), '-o', str(tmp_path / 'out'), *topics], capsys)
    assert re.search(r'the commands span 9467280\d s \(3\.0 years\)', line), line
    assert 'more than --max-ticks 10000000' in line and 'largest gap' in line
    assert not (tmp_path / 'out').exists()
    short = fleet_bag(tmp_path / 'short')
    line = replay_refuses([str(short), '-o', str(tmp_path / 'o1'), *topics, '--max-ticks', '100'],
                          capsys)
    assert 'more than --max-ticks 100' in line and 'at 50 Hz' in line
    assert not (tmp_path / 'o1').exists()
    code, out, err = run_replay([str(short), '-o', str(tmp_path / 'o2'), *topics,
                                 '--max-ticks', '1000'], capsys)
    assert code == 0, err
    assert 'robots (robot1, robot2, robot3)' in out


def test_fleet_absurd_command_is_dropped_for_its_robot(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A 1e308 command of robot2 is dropped by the core; robot2 and robot1 stay finite."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    path = tmp_path / 'in'
    times = START_NS + np.arange(100) * 20_000_000
    with BagWriter(path) as writer:
        for name in ('robot1', 'robot2'):
            v = np.full(100, 0.5)
            if name == 'robot2':
                v[50] = 1e308
            writer.add_topic(f'/{name}/cmd_vel', 'geometry_msgs/msg/Twist')
            writer.write_many(f'/{name}/cmd_vel', layout.encode_many(100, {'linear.x': v}),
                              times)
    code, out, err = run_replay([str(path), '-o', str(tmp_path / 'out'), '--topic',
                                 '/robot*/cmd_vel'], capsys)
    assert code == 0, err
    # said, for robot2 only (fleet replay used to drop it silently)
    assert "topic '/robot2/cmd_vel': 1 commands dropped as the node drops them" in err
    assert 'linear.x=1e+308 is beyond the bound' in err and 'robot1' not in err
    assert 'replayed 200 commands of 2 robots' in out
    with BagReader(tmp_path / 'out') as bag:  # the dropped command is still copied
        assert bag.topics['/robot2/cmd_vel'].count == 100
    one = odometry(tmp_path / 'out', '/robot1/odom')
    two = odometry(tmp_path / 'out', '/robot2/odom')
    assert all(np.all(np.isfinite(col)) for col in list(one.values()) + list(two.values()))
    # robot2 holds 0.5 m/s through the dropped command: the same track as robot1, which is
    # 0.5 m/s from the first tick to the last command plus the 0.5 s timeout
    np.testing.assert_array_equal(two['stamp'], one['stamp'])
    for key in ('x', 'y', 'yaw', 'v'):
        np.testing.assert_allclose(two[key], one[key], rtol=0, atol=1e-12)
    assert set(np.round(two['v'], 12)) <= {0.0, 0.5}
    assert two['x'][-1] == pytest.approx(0.5 * (99 * 0.02 + 0.5), abs=0.5 * 0.021)
