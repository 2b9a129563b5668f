"""
Tests of the slab writer: every command is copied once, for one robot and for a fleet.

Regression (issue 16, point 1): fleet replay copied, into every slab after the first, only the
commands received within that slab's own ticks, so the commands received between the last tick
of one slab and the first tick of the next were lost: 489 of 500 per robot with 40-tick slabs,
39,998 of 40,000 per robot in a 400 s bag of two robots at 100 Hz with the real slab size.
The outputs are read back with rosbags, an independent reader.
"""

from pathlib import Path
from typing import Dict, List, Sequence

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.replay import write
import numpy as np
import pytest
from replay_helpers import NS, run_replay, START_NS

ROBOTS = ('robot1', 'robot2')


def commands_bag(path: Path, names: Sequence[str], count: int, rate: float,
                 jitter: float = 0.3) -> Dict[str, np.ndarray]:
    """
    Write ``count`` Twist commands per robot at ``rate``; return each topic's receive times.

    Each command is received ``jitter`` of a period after its grid point (off the ticks, as a
    real teleop's are), and every command is different (linear.x counts them).
    """
    layout = FixedLayout('geometry_msgs/msg/Twist')
    times = {}
    with BagWriter(path) as writer:
        for k, name in enumerate(names):
            topic = f'/{name}/cmd_vel' if name else '/cmd_vel'
            log = START_NS + np.round((np.arange(count) + jitter + 0.1 * k) * NS
                                      / rate).astype(np.int64)
            writer.add_topic(topic, 'geometry_msgs/msg/Twist')
            writer.write_many(topic, layout.encode_many(count, {
                'linear.x': 0.5 + 1e-6 * np.arange(count)}), log)
            times[topic] = log
    return times


def read_back(path: Path, topics: Sequence[str]) -> Dict[str, List[tuple]]:
    """Return the topics' messages as (log time, bytes), read with rosbags."""
    from rosbags.rosbag2 import Reader

    out: Dict[str, List[tuple]] = {topic: [] for topic in topics}
    with Reader(path) as reader:
        connections = [conn for conn in reader.connections if conn.topic in out]
        for conn, stamp, data in reader.messages(connections=connections):
            out.setdefault(conn.topic, []).append((stamp, bytes(data)))
    return out


def assert_every_command_copied(out: Path, source: Path, topics: Sequence[str]) -> None:
    """Assert the output holds each input command once, byte for byte, at its receive time."""
    copied, given = read_back(out, topics), read_back(source, topics)
    for topic in topics:
        assert len(copied[topic]) == len(given[topic]), topic
        assert sorted(copied[topic]) == sorted(given[topic]), topic


@pytest.mark.parametrize('names', [('',), ROBOTS], ids=['one robot', 'fleet'])
@pytest.mark.slow
def test_small_slabs_copy_every_command(tmp_path: Path, capsys: pytest.CaptureFixture,
                                        monkeypatch: pytest.MonkeyPatch,
                                        names: Sequence[str]) -> None:
    """With 40-tick slabs, 500 commands per robot at 50 Hz come out 500 (was 489 in a fleet)."""
    monkeypatch.setattr(write, 'SLAB_TICKS', 40)
    source = tmp_path / 'in'
    times = commands_bag(source, names, 500, 50.0)
    args = [str(source), '-o', str(tmp_path / 'out'), '-q']
    if len(names) > 1:
        args += ['--topic', '/robot*/cmd_vel']
    code, _, err = run_replay(args, capsys)
    assert code == 0, err
    assert_every_command_copied(tmp_path / 'out', source, list(times))


@pytest.mark.slow
def test_a_340_s_fleet_at_100_hz_keeps_all_34000_commands(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    """The real slab size: 34,000 commands per robot over 34,000 ticks (three slabs) all copied."""
    assert write.SLAB_TICKS < 34_000 // 2  # the run crosses two slab boundaries
    source = tmp_path / 'in'
    times = commands_bag(source, ROBOTS, 34_000, 100.0)
    code, out, err = run_replay([str(source), '-o', str(tmp_path / 'out'), '--topic',
                                 '/robot*/cmd_vel', '-p', 'publish_rate:=100.0'], capsys)
    assert code == 0, err
    assert 'replayed 68000 commands of 2 robots' in out
    assert_every_command_copied(tmp_path / 'out', source, list(times))


def _tf_pairs(path: Path, topic: str) -> List[List[tuple]]:
    """Return each message of a tf topic as its (parent, child) pairs, read back."""
    from diffdrive_ros.bag.reader import BagReader

    with BagReader(path) as bag:
        return [[(t.header.frame_id, t.child_frame_id) for t in bag.decode(msg).transforms]
                for msg in bag.messages([topic])]


@pytest.mark.parametrize('map_tf', [True, False], ids=['map_tf', 'amcl'])
def test_the_footprint_layout_and_map_tf_ownership_reach_the_output_bag(
        tmp_path: Path, capsys: pytest.CaptureFixture, map_tf: bool) -> None:
    """
    footprint_frame_id and enable_map_tf label replay's bag as the nodes label their topics.

    REP 105 as nav2_loopback_sim lays it out (its odom -> base_footprint,
    navigation2 nav2_loopback_sim/loopback_simulator.py): odom -> base_footprint on /tf,
    base_footprint -> base_link once on /tf_static (latched), odom's child base_footprint;
    with enable_map_tf false no map -> odom (AMCL's, nav2_amcl amcl_node.cpp).
    """
    source = tmp_path / 'in'
    commands_bag(source, [''], 20, 50.0)
    room = Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml'
    out = tmp_path / 'out'
    code, _, err = run_replay([str(source), '-o', str(out), '-q', '--map', str(room),
                               '-p', 'footprint_frame_id:=base_footprint',
                               '-p', f'enable_map_tf:={str(map_tf).lower()}'], capsys)
    assert code == 0, err
    expected = [('odom', 'base_footprint')] + ([('map', 'odom')] if map_tf else [])
    tf = _tf_pairs(out, '/tf')
    assert tf and all(pairs == expected for pairs in tf)
    assert _tf_pairs(out, '/tf_static') == [[('base_footprint', 'base_link'),
                                             ('base_link', 'base_scan')]]  # the map's scan
    assert {m['child'] for m in _odom_children(out)} == {'base_footprint'}


def _odom_children(path: Path) -> List[dict]:
    from diffdrive_ros.bag.reader import BagReader

    with BagReader(path) as bag:
        return [{'child': bag.decode(msg).child_frame_id} for msg in bag.messages(['/odom'])]


#: The IMU of the replay tests: a mount offset, noise of every kind, slip to tell it from odom.
IMU_ARGS = ['-p', 'imu.rate:=25.0', '-p', 'imu.mount:=[0.1, -0.05, 0.4]',
            '-p', 'imu.gyro_noise:=0.01', '-p', 'imu.gyro_bias:=0.02',
            '-p', 'imu.gyro_bias_walk:=0.001', '-p', 'imu.accel_noise:=0.1',
            '-p', 'imu.accel_bias:=0.05', '-p', 'imu.accel_bias_walk:=0.01',
            '-p', 'left_wheel_slip:=0.2', '-p', 'seed:=7', '--ground-truth']


def _imu_messages(path: Path, topic: str) -> list:
    """Return the output's Imu messages, read with rosbags and decoded by rclpy."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    return [deserialize_message(data, Imu) for _, data in read_back(path, [topic])[topic]]


@pytest.mark.parametrize('names', [('',), ROBOTS], ids=['one robot', 'fleet'])
def test_replay_writes_the_imu_the_live_core_gives_for_its_true_body(
        tmp_path: Path, capsys: pytest.CaptureFixture, names: Sequence[str]) -> None:
    """
    ``<ns>/imu`` is core.imu.Imu stepped tick by tick (the nodes' path) over the replay's body.

    The body is read back from ``ground_truth``; each robot's samples, with its seed (the
    fleet's robot_seed), match to rounding (the yaw read back from a quaternion); the gyro
    keeps the true omega while odometry's omega is wrong (left wheel slip). Failed before the
    IMU existed (no imu topic, no imu.* parameter).
    """
    import math

    from diffdrive_ros.core.fleet import robot_seed
    from diffdrive_ros.core.imu import Imu, ImuConfig
    from replay_helpers import odometry

    source = tmp_path / 'in'
    commands_bag(source, names, 150, 10.0)
    args = [str(source), '-o', str(tmp_path / 'out'), '-q', *IMU_ARGS]
    if len(names) > 1:
        args += ['--topic', '/robot*/cmd_vel']
    code, _, err = run_replay(args, capsys)
    assert code == 0, err
    config = ImuConfig(rate=25.0, mount=(0.1, -0.05, 0.4), gyro_noise=0.01, gyro_bias=0.02,
                       gyro_bias_walk=0.001, accel_noise=0.1, accel_bias=0.05,
                       accel_bias_walk=0.01)
    for name in names:
        ns = f'/{name}' if name else ''
        truth = odometry(tmp_path / 'out', f'{ns}/ground_truth')
        odom = odometry(tmp_path / 'out', f'{ns}/odom')
        msgs = _imu_messages(tmp_path / 'out', f'{ns}/imu')
        imu = Imu(config, [robot_seed(7, name) if name else 7])
        want = {}
        for k, now in enumerate(truth['stamp'].tolist()):
            got = imu.step(now, [[truth['x'][k], truth['y'][k], truth['yaw'][k]]],
                           [truth['v'][k]], [truth['omega'][k]])
            if got is not None:
                want[now] = got
        assert len(msgs) == len(want) >= 70            # 25 Hz of the 50 Hz ticks, 15 s
        for msg in msgs:
            now = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            w = want[now]
            assert msg.header.frame_id == (f'{name}/imu_link' if name else 'imu_link')
            g, a = msg.angular_velocity, msg.linear_acceleration
            np.testing.assert_allclose([g.x, g.y, g.z, a.x, a.y, a.z],
                                       np.r_[w.angular_velocity[0], w.linear_acceleration[0]],
                                       rtol=0, atol=1e-12)
            yaw = 2.0 * math.atan2(msg.orientation.z, msg.orientation.w)
            assert math.remainder(yaw - w.yaw[0], 2 * math.pi) == pytest.approx(0, abs=1e-12)
            assert msg.angular_velocity_covariance[0] == pytest.approx(0.01 ** 2 + 0.02 ** 2)
        turning = np.abs(truth['omega']).max()
        assert turning > 0.1 and np.abs(odom['omega']).max() < 1e-12   # slip: odom is blind


def test_the_imu_is_the_same_across_slab_boundaries(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """
    7-tick slabs (7 is prime to the 25 Hz samples of 50 Hz ticks) write the bytes one slab does.

    The IMU's derivatives and its walk are computed over the whole timeline before the slabs
    cut it (core.imu.imu_series), so the first tick of a slab differences against the last of
    the one before. A review test: it passes on main.
    """
    source = tmp_path / 'in'
    commands_bag(source, ROBOTS, 60, 10.0)
    got = {}
    for slab in (7, write.SLAB_TICKS):
        monkeypatch.setattr(write, 'SLAB_TICKS', slab)
        out = tmp_path / f'out{slab}'
        code, _, err = run_replay([str(source), '-o', str(out), '-q', '--topic',
                                   '/robot*/cmd_vel', *IMU_ARGS], capsys)
        assert code == 0, err
        got[slab] = read_back(out, [f'/{r}/imu' for r in ROBOTS])
    small, whole = got.values()
    assert small == whole and all(len(v) > 100 for v in whole.values())


def test_replay_writes_no_imu_by_default(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """imu.rate 0 (the default): the output has no imu topic, as before."""
    source = tmp_path / 'in'
    commands_bag(source, ('',), 20, 10.0)
    code, _, err = run_replay([str(source), '-o', str(tmp_path / 'out'), '-q'], capsys)
    assert code == 0, err
    assert read_back(tmp_path / 'out', ['/imu'])['/imu'] == []


def _static_poses(path: Path) -> Dict[tuple, tuple]:
    """Return (parent, child) -> (x, y, yaw) of every transform on /tf_static, read back."""
    import math

    from diffdrive_ros.bag.reader import BagReader

    with BagReader(path) as bag:
        return {(t.header.frame_id, t.child_frame_id): (
            t.transform.translation.x, t.transform.translation.y,
            2.0 * math.atan2(t.transform.rotation.z, t.transform.rotation.w))
            for msg in bag.messages(['/tf_static']) for t in bag.decode(msg).transforms}


@pytest.mark.parametrize('odom_tf', [True, False], ids=['odom_tf', 'ekf'])
def test_a_world_replay_latches_the_scan_frame_and_keeps_map_to_odom(
        tmp_path: Path, capsys: pytest.CaptureFixture, odom_tf: bool) -> None:
    """
    A map: base_link -> base_scan at scan.mount on /tf_static, and map -> odom on /tf.

    As the nodes: NodeWorld latches the scan's frame, and map -> odom stays with
    ``enable_odom_tf: false`` (robot_localization owns odom -> base_link). Before, the bag's
    scans were in a frame no transform reached (no /tf_static), and with the odom transform
    off the bag had no /tf at all.
    """
    source = tmp_path / 'in'
    commands_bag(source, [''], 20, 50.0)
    room = Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml'
    out = tmp_path / 'out'
    code, _, err = run_replay([str(source), '-o', str(out), '-q', '--map', str(room),
                               '-p', 'scan.mount:=[0.05, -0.02, 0.3]',
                               '-p', f'enable_odom_tf:={str(odom_tf).lower()}'], capsys)
    assert code == 0, err
    static = _static_poses(out)
    assert list(static) == [('base_link', 'base_scan')]
    assert static[('base_link', 'base_scan')] == pytest.approx((0.05, -0.02, 0.3))
    expected = ([('odom', 'base_link')] if odom_tf else []) + [('map', 'odom')]
    tf = _tf_pairs(out, '/tf')
    assert tf and all(pairs == expected for pairs in tf)
