"""
Tests of ``replay``: results against closed forms, round trips with independent tools, bad input.

Bags are written into ``tmp_path`` with the package's :class:`BagWriter`, with ``rosbags`` and
with ``mcap-ros2-support``, replayed in-process through :func:`replay.main` (the command-line
path) and read back with :class:`BagReader` and ``rosbags``.
"""

import math
from pathlib import Path
import re
import subprocess
import sys
from typing import Dict, List

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.geometry import wrap_angle
from helpers import mcap_chunks
import numpy as np
import pytest
from replay_helpers import final_pose, no_partial_output, NS, odometry, replay_refuses
from replay_helpers import run_replay, START_NS, twist_bag
from rosbags.typesys import get_typestore, Stores


# --------------------------------------------------------------------------- results

@pytest.mark.slow
def test_constant_command_ends_on_the_analytic_circle(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    """
    Constant (v, omega) for 60 s with the exact integrator ends on the circle of radius v/omega.

    Commands at 10 Hz from 0 to 59.5 s, ``cmd_vel_timeout`` 0.515 s: the last command is fresh
    at ticks up to 59.5 + 0.50 s (age 0.50 <= 0.515) and stale from 60.02 s, so the base drives
    exactly 60 s (the first tick has dt = 0) and the closed-form arc is
    x = R sin(omega T), y = R (1 - cos(omega T)).
    """
    v, w, T = 0.4, 0.25, 60.0
    times = np.arange(0, 596) * 0.1
    bag = twist_bag(tmp_path / 'in', times, np.full(596, v), np.full(596, w))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '-p',
                                 'integration_method:=exact', '-p', 'cmd_vel_timeout:=0.515'],
                                capsys)
    assert code == 0, err
    assert err == ''
    R = v / w
    expected = np.array([R * math.sin(w * T), R * (1 - math.cos(w * T)), wrap_angle(w * T)])
    pose = final_pose(tmp_path / 'out')
    assert np.hypot(*(pose[:2] - expected[:2])) < 1e-6
    assert abs(wrap_angle(pose[2] - expected[2])) < 1e-9
    odom = odometry(tmp_path / 'out')
    assert odom['v'][-1] == 0.0 and odom['omega'][-1] == 0.0  # at rest at the end
    # ticks at 50 Hz from the first command, stamped and logged at the tick time
    assert odom['stamp'][0] == START_NS
    assert np.all(np.diff(odom['stamp']) == 20_000_000)
    assert np.array_equal(odom['stamp'], odom['log'])
    assert 'final pose' in out and f'x={expected[0]:.4f}' in out


def test_output_follows_the_node_conventions(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """Frames (with prefix), covariance, joint names and /tf are built as base_node builds them."""
    bag = twist_bag(tmp_path / 'in', [0.0, 0.5], [0.2, 0.2], [0.1, 0.1])
    code, _, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '-p',
                               'tf_frame_prefix:=robot1', '-p', 'left_wheel_joint:=wl',
                               '-p', 'pose_covariance_diagonal:=[1, 2, 3, 4, 5, 6]'], capsys)
    assert code == 0, err
    with BagReader(tmp_path / 'out') as out:
        assert set(out.topics) == {'/cmd_vel', '/odom', '/joint_states', '/tf'}
        odom = out.decode(next(out.messages(['/odom'])))
        assert odom.header.frame_id == 'robot1/odom'
        assert odom.child_frame_id == 'robot1/base_link'
        assert list(np.asarray(odom.pose.covariance)[::7]) == [1, 2, 3, 4, 5, 6]
        assert list(np.asarray(odom.twist.covariance)[::7]) == [0.001] * 5 + [0.01]
        joints = out.decode(next(out.messages(['/joint_states'])))
        assert list(joints.name) == ['wl', 'right_wheel_joint']
        tf = list(out.messages(['/tf']))
        # decoded independently by rosbags' Jazzy type store (test_tf2_msgs: the built type)
        last_tf = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(
            tf[-1].data, 'tf2_msgs/msg/TFMessage').transforms[0]
        assert last_tf.header.frame_id == 'robot1/odom'
        assert last_tf.child_frame_id == 'robot1/base_link'
        last_odom = out.decode(list(out.messages(['/odom']))[-1])
        assert last_tf.transform.translation.x == last_odom.pose.pose.position.x
        assert last_tf.transform.rotation.z == last_odom.pose.pose.orientation.z


def test_two_runs_give_identical_messages(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Replay is deterministic: the same messages, times and bytes, even with encoder noise."""
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0, 20, 150))
    bag = twist_bag(tmp_path / 'in', times, rng.uniform(-1, 1, 150), rng.uniform(-2, 2, 150))
    outs = []
    for name in ('a', 'b'):
        code, _, err = run_replay([str(bag), '-o', str(tmp_path / name), '-p',
                                   'encoder_noise_stddev:=0.01', '-p', 'left_wheel_slip:=0.1'],
                                  capsys)
        assert code == 0, err
        with BagReader(tmp_path / name) as out:
            outs.append([(m.topic, m.log_time_ns, m.publish_time_ns, m.data)
                         for m in out.messages()])
    assert len(outs[0]) > 4 * 1000
    assert outs[0] == outs[1]


@pytest.mark.slow
def test_rosbags_reads_every_message_of_the_output(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    """An independent reader (rosbags, with its Jazzy type store) decodes the whole output."""
    from rosbags.highlevel import AnyReader

    times = np.arange(0, 100) * 0.1
    bag = twist_bag(tmp_path / 'in', times, np.full(100, 0.5), np.full(100, -0.3))
    code, _, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--ground-truth'], capsys)
    assert code == 0, err
    counts: Dict[str, int] = {}
    last = {}
    with AnyReader([tmp_path / 'out'],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            last[conn.topic] = msg
        types = {c.topic: c.msgtype for c in reader.connections}
    with BagReader(tmp_path / 'out') as out:
        expected = {t.name: t.count for t in out.topics.values()}
    assert counts == expected
    assert counts['/cmd_vel'] == 100
    assert types['/tf'] == 'tf2_msgs/msg/TFMessage'
    ticks = counts['/odom']
    assert counts['/joint_states'] == counts['/tf'] == counts['/ground_truth'] == ticks
    pose = final_pose(tmp_path / 'out')
    assert last['/odom'].pose.pose.position.x == pose[0]
    assert last['/tf'].transforms[0].transform.translation.y == pose[1]
    assert last['/cmd_vel'].linear.x == 0.5


def _expected_pose(tmp_path: Path, name: str, times: np.ndarray, v: np.ndarray,
                   w: np.ndarray, capsys: pytest.CaptureFixture, **kwargs: object) -> np.ndarray:
    ref = twist_bag(tmp_path / f'{name}_ref', times, v, w, **kwargs)
    code, _, err = run_replay([str(ref), '-o', str(tmp_path / f'{name}_ref_out')], capsys)
    assert code == 0, err
    return final_pose(tmp_path / f'{name}_ref_out')


def test_a_bag_written_by_rosbags_replays(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A bag from rosbags' writer (MCAP storage, v9) replays like the same commands of ours."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    Twist = store.types['geometry_msgs/msg/Twist']
    Vector3 = store.types['geometry_msgs/msg/Vector3']
    times = np.arange(0, 40) * 0.1
    v = np.linspace(0.1, 0.6, 40)
    w = np.linspace(0.5, -0.5, 40)
    path = tmp_path / 'rosbags_bag'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/cmd_vel', 'geometry_msgs/msg/Twist', typestore=store)
        for t, vi, wi in zip(times, v, w):
            msg = Twist(linear=Vector3(x=float(vi), y=0.0, z=0.0),
                        angular=Vector3(x=0.0, y=0.0, z=float(wi)))
            writer.write(conn, START_NS + int(round(t * NS)),
                         store.serialize_cdr(msg, 'geometry_msgs/msg/Twist'))
    code, out, err = run_replay([str(path), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert 'replayed 40 commands on /cmd_vel' in out
    expected = _expected_pose(tmp_path, 'rb', times, v, w, capsys)
    assert np.array_equal(final_pose(tmp_path / 'out'), expected)
    assert np.hypot(*expected[:2]) > 0.5


def test_a_bag_written_by_mcap_ros2_support_replays(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    """A bare zstd .mcap from mcap-ros2-support (no QoS, no rosbag2 record) with TwistStamped."""
    from diffdrive_ros.bag.schema import message_definition
    from mcap_ros2.writer import Writer

    times = np.arange(0, 30) * 0.1
    v = np.full(30, 0.3)
    w = np.full(30, 0.2)
    path = tmp_path / 'plain.mcap'
    with open(path, 'wb') as stream:
        writer = Writer(stream)  # zstd chunks by default
        schema = writer.register_msgdef('geometry_msgs/msg/TwistStamped',
                                        message_definition('geometry_msgs/msg/TwistStamped'))
        for i, t in enumerate(times):
            log = START_NS + int(round(t * NS))
            stamp = 0 if i % 2 else log  # a zero stamp means "the receive time"
            writer.write_message('/cmd_vel', schema, {
                'header': {'stamp': {'sec': stamp // NS, 'nanosec': stamp % NS},
                           'frame_id': 'base_link'},
                'twist': {'linear': {'x': float(v[i]), 'y': 0.0, 'z': 0.0},
                          'angular': {'x': 0.0, 'y': 0.0, 'z': float(w[i])}}},
                log_time=log, publish_time=log)
        writer.finish()
    code, out, err = run_replay([str(path), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert 'replayed 30 commands' in out
    expected = _expected_pose(tmp_path, 'm2', times, v, w, capsys)
    assert np.array_equal(final_pose(tmp_path / 'out'), expected)
    with BagReader(tmp_path / 'out') as out_bag:
        assert out_bag.topics['/cmd_vel'].type == 'geometry_msgs/msg/TwistStamped'
        assert out_bag.topics['/cmd_vel'].count == 30


def test_stamped_commands_take_their_header_stamp(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    """Stamped commands (TwistStamped) take their time from header.stamp, not the receive time."""
    times = np.arange(0, 20) * 0.1
    log = START_NS + np.round(times * NS).astype(np.int64)
    bag = twist_bag(tmp_path / 'in', times, np.full(20, 0.5), np.zeros(20), stamped=True,
                    stamps=log - NS)
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    odom = odometry(tmp_path / 'out')
    # ticks start at the first stamp, 1 s before the first receive time
    assert odom['stamp'][0] == START_NS - NS
    # each command applies at its stamp, fresh: 1.9 s of commands plus the 0.5 s timeout
    assert odom['x'][-1] == pytest.approx(0.5 * (1.9 + 0.5), abs=0.5 * 0.021)


@pytest.mark.slow
def test_params_file_and_overrides_change_the_result(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    """
    ``--params-file`` and ``-p`` reach the core: a velocity limit caps the distance as predicted.

    Commands v = 1 m/s at 10 Hz from 0 to 9.9 s with a 0.505 s timeout: the base moves over
    the ticks up to 9.9 + 0.5 s, 10.4 s in all, so the distance is v_limit * 10.4 s.
    """
    times = np.arange(0, 100) * 0.1
    bag = twist_bag(tmp_path / 'in', times, np.ones(100), np.zeros(100))
    params = tmp_path / 'base.yaml'
    params.write_text('base_node:\n  ros__parameters:\n    use_sim_time: true\n'
                      '    linear:\n      x:\n        max_velocity: 0.2\n'
                      '    cmd_vel_timeout: 0.505\n')
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'file'), '--params-file',
                                 str(params)], capsys)
    assert code == 0, err
    assert final_pose(tmp_path / 'file')[0] == pytest.approx(0.2 * 10.4, abs=1e-9)
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'both'), '--params-file',
                                 str(params), '-p', 'linear.x.max_velocity:=0.5'], capsys)
    assert code == 0, err
    assert final_pose(tmp_path / 'both')[0] == pytest.approx(0.5 * 10.4, abs=1e-9)
    # an acceleration limit: 0.5 m/s^2 to 1 m/s takes 100 ticks of 0.02 s with v_k = 0.01 k
    # held over the tick before (sum 0.02 * 0.01 * k = 1.01 m instead of 2 m), then 1 m/s and
    # an instant stop: 10.4 s of motion lose 0.99 m
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'acc'), '-p',
                                 'linear.x.max_acceleration:=0.5', '-p',
                                 'cmd_vel_timeout:=0.505'], capsys)
    assert code == 0, err
    assert final_pose(tmp_path / 'acc')[0] == pytest.approx(10.4 - 0.99, abs=1e-9)


def test_dynamic_model_writes_ground_truth(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """With model dynamic, /ground_truth is written every tick, and the base comes to rest."""
    times = np.arange(0, 20) * 0.1
    bag = twist_bag(tmp_path / 'in', times, np.full(20, 0.5), np.full(20, 0.3))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'dyn'), '-p', 'model:=dynamic'],
                                capsys)
    assert code == 0, err
    with BagReader(tmp_path / 'dyn') as out_bag:
        assert out_bag.topics['/ground_truth'].count == out_bag.topics['/odom'].count
    truth = odometry(tmp_path / 'dyn', '/ground_truth')
    odom = odometry(tmp_path / 'dyn')
    assert np.array_equal(truth['stamp'], odom['stamp'])
    assert abs(truth['v'][-1]) < 1e-9 and abs(truth['omega'][-1]) < 1e-9
    assert truth['x'][-1] > 0.5
    # kinematic: odometry is the truth, so no ground_truth unless asked for
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'kin')], capsys)
    assert code == 0, err
    with BagReader(tmp_path / 'kin') as out_bag:
        assert '/ground_truth' not in out_bag.topics


def test_progress_bar_only_when_asked_or_on_a_terminal(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    """Without a terminal there is no bar; --progress forces one, on stderr."""
    bag = twist_bag(tmp_path / 'in', [0.0, 1.0], [0.1, 0.1], [0.0, 0.0])
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'a')], capsys)
    assert code == 0 and err == ''
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'b'), '--progress'], capsys)
    assert code == 0 and '100.0%' in err and '100.0%' not in out


# --------------------------------------------------------------------------- bad input


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A bag that does not exist: exit 2, the path named, no output."""
    line = replay_refuses([str(tmp_path / 'nope'), '-o', str(tmp_path / 'out')], capsys)
    assert str(tmp_path / 'nope') in line and 'no such file' in line
    assert no_partial_output(tmp_path, [])


def test_not_an_mcap(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A text file is refused as not MCAP."""
    (tmp_path / 'notes.mcap').write_text('hello, this is not a bag\n')
    line = replay_refuses([str(tmp_path / 'notes.mcap'), '-o', str(tmp_path / 'out')], capsys)
    assert 'notes.mcap' in line and 'not an MCAP' in line
    assert no_partial_output(tmp_path, ['notes.mcap'])


def _chunked_bag(tmp_path: Path) -> Path:
    times = np.arange(0, 300) * 0.02
    return twist_bag(tmp_path / 'in', times, np.full(300, 0.5), np.zeros(300),
                     chunk_size=2000)


def _chunks(bag: Path) -> list:
    """Return the chunk records of a bag's first file, in file order."""
    return mcap_chunks(bag / f'{bag.name}_0.mcap')


def test_corrupt_chunk_keeps_the_rest_or_fails_in_strict_mode(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A chunk failing its CRC is skipped with a count of lost messages; --strict refuses."""
    bag = _chunked_bag(tmp_path)
    mcap = bag / 'in_0.mcap'
    chunks = _chunks(bag)
    victim = chunks[len(chunks) // 2]
    offset, lost = victim.data_offset + 100, victim.count
    data = bytearray(mcap.read_bytes())
    data[offset] ^= 0xFF
    mcap.write_bytes(bytes(data))
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'strict'), '--strict'], capsys)
    assert 'in_0.mcap' in line and 'CRC' in line
    assert no_partial_output(tmp_path, ['in'])
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0
    assert f'{lost} messages lost' in err and err.startswith('replay: warning: ')
    with BagReader(tmp_path / 'out') as out_bag:
        assert out_bag.topics['/cmd_vel'].count == 300 - lost


def test_truncated_bag_keeps_messages_before_the_damage(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A file cut inside a chunk keeps every complete chunk before the cut; --strict refuses."""
    bag = _chunked_bag(tmp_path)
    mcap = bag / 'in_0.mcap'
    chunks = _chunks(bag)
    cut = chunks[5].offset + 50
    kept = sum(c.count for c in chunks[:5])
    mcap.write_bytes(mcap.read_bytes()[:cut])
    (bag / 'metadata.yaml').unlink()  # as a killed recorder leaves it
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'strict'), '--strict'], capsys)
    assert 'in_0.mcap' in line and 'truncated' in line
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert 'truncated' in err
    with BagReader(tmp_path / 'out') as out_bag:
        assert out_bag.topics['/cmd_vel'].count == kept


def test_no_command_topic_lists_the_topics(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Without the command topic the error lists the bag's topics; --topic picks another."""
    path = tmp_path / 'in'
    with BagWriter(path) as writer:
        writer.add_topic('/teleop/cmd', 'geometry_msgs/msg/Twist')
        writer.add_topic('/chatter', 'std_msgs/msg/String')
        layout = FixedLayout('geometry_msgs/msg/Twist')
        writer.write_many('/teleop/cmd', layout.encode_many(3, {'linear.x': 0.1}),
                          START_NS + np.arange(3) * 100_000_000)
    line = replay_refuses([str(path), '-o', str(tmp_path / 'out')], capsys)
    assert "no command topic 'cmd_vel'" in line
    assert '/teleop/cmd (geometry_msgs/msg/Twist)' in line and '/chatter' in line
    code, out, err = run_replay([str(path), '-o', str(tmp_path / 'out'), '--topic',
                                 '/teleop/cmd'], capsys)
    assert code == 0, err


def test_unknown_message_type(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A command topic that is not Twist / TwistStamped is refused, naming the type."""
    path = tmp_path / 'in'
    with BagWriter(path) as writer:
        writer.add_topic('/cmd_vel', 'custom_msgs/msg/Drive', definition='float64 speed\n',
                         type_hash='RIHS01_' + '0' * 64)
        writer.write('/cmd_vel', b'\x00\x01\x00\x00' + b'\x00' * 8, START_NS)
    line = replay_refuses([str(path), '-o', str(tmp_path / 'out')], capsys)
    assert "'custom_msgs/msg/Drive'" in line and 'Twist' in line
    assert no_partial_output(tmp_path, ['in'])


def test_existing_output_is_refused_unless_overwrite(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    """An existing output stays untouched without --overwrite; the input is never replaced."""
    bag = twist_bag(tmp_path / 'in', [0.0, 0.5], [0.2, 0.2], [0.0, 0.0])
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'keep.txt').write_text('mine')
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert 'output exists' in line and '--overwrite' in line
    assert (tmp_path / 'out' / 'keep.txt').read_text() == 'mine'
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out'), '--overwrite'], capsys)
    assert code == 0, err
    assert not (tmp_path / 'out' / 'keep.txt').exists()
    line = replay_refuses([str(bag), '-o', str(bag), '--overwrite'], capsys)
    assert 'replace the input' in line
    assert no_partial_output(tmp_path, ['in', 'out'])


@pytest.mark.parametrize('args, words', [
    (['-p', 'wheel_radius:=-1'], ["'wheel_radius'", '-1', '[0.001, 10]']),
    (['-p', 'integration_method:=rk4'], ["'integration_method'", 'euler, trapezoidal, exact']),
    (['-p', 'no_such_param:=1'], ["'no_such_param'", 'unknown parameter']),
    (['-p', 'wheel_radius'], ['name:=value']),
    (['--params-file', '/nonexistent/base.yaml'], ['/nonexistent/base.yaml', 'cannot be read']),
])
def test_bad_parameter(tmp_path: Path, capsys: pytest.CaptureFixture, args: List[str],
                       words: List[str]) -> None:
    """A bad parameter names the parameter, the value and the allowed range; nothing is written."""
    bag = twist_bag(tmp_path / 'in', [0.0, 0.5], [0.2, 0.2], [0.0, 0.0])
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out')] + args, capsys)
    for word in words:
        assert word in line
    assert no_partial_output(tmp_path, ['in'])


@pytest.mark.slow
def test_console_script_exits_2_in_one_line(tmp_path: Path) -> None:
    """The installed ``replay`` executable: exit 2, one line on stderr, no traceback."""
    exe = Path(sys.executable).with_name('replay')
    proc = subprocess.run([str(exe), str(tmp_path / 'missing'), '-o', str(tmp_path / 'out')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert len(proc.stderr.strip().splitlines()) == 1 and 'Traceback' not in proc.stderr


def _chunk_crcs(bag: Path) -> List[tuple]:
    """Return (stored CRC, CRC of the data) of every chunk, read with the mcap library."""
    import zlib

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(next(bag.glob('*.mcap')), 'rb') as handle:
        records = StreamReader(handle, emit_chunks=True).records
        return [(r.uncompressed_crc, zlib.crc32(r.data)) for r in records
                if isinstance(r, Chunk)]


@pytest.mark.slow
def test_chunk_crc_option(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Output chunks carry their CRC-32, or 0 ('not computed') with --no-chunk-crc."""
    from mcap.reader import make_reader

    bag = twist_bag(tmp_path / 'in', np.arange(3000) * 0.02, np.full(3000, 0.5),
                    np.full(3000, 0.2))
    plain, checked = tmp_path / 'plain', tmp_path / 'checked'
    assert run_replay([str(bag), '-o', str(plain), '-q', '--no-chunk-crc'], capsys)[0] == 0
    assert run_replay([str(bag), '-o', str(checked), '-q'], capsys)[0] == 0
    crcs = _chunk_crcs(plain)
    assert len(crcs) > 1 and {stored for stored, _ in crcs} == {0}
    crcs = _chunk_crcs(checked)
    assert len(crcs) > 1 and all(stored == actual != 0 for stored, actual in crcs)
    for out in (plain, checked):
        with open(next(out.glob('*.mcap')), 'rb') as handle:
            assert sum(1 for _ in make_reader(handle, validate_crcs=True).iter_messages()) > 9000
    np.testing.assert_array_equal(odometry(plain)['x'], odometry(checked)['x'])


def _messages(bag: Path) -> list:
    """Every message of a bag as (topic, log time, bytes), in file order."""
    with BagReader(bag) as reader:
        return [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]


@pytest.mark.slow
def test_many_bags_run_alike_locally_and_on_dask_and_a_bad_bag_fails_alone(
        tmp_path: Path, capsys: pytest.CaptureFixture, dask_scheduler: str) -> None:
    """
    A directory of bags: one output per input, the same bytes with 1 or 2 processes or Dask.

    The broken bag is one FAILED row of the table and the last line (exit 2); the others are
    written.
    """
    src = tmp_path / 'in'
    src.mkdir()
    t = np.arange(0, 2, 0.02)
    for k in range(3):
        twist_bag(src / f'run{k}', t, 0.2 + 0.1 * k + 0 * t, 0.3 + 0 * t)
    (src / 'broken').mkdir()
    (src / 'broken' / 'broken_0.mcap').write_bytes(b'definitely not mcap')
    results = []
    for extra in (['-j', '1'], ['-j', '2'], ['--scheduler', dask_scheduler]):
        out = tmp_path / f'out{len(results)}'
        code, text, err = run_replay([str(src), '-o', str(out)] + extra, capsys)
        assert code == 2
        assert err.splitlines()[-1] == (f'replay: error: 1 of 4 bags failed (see the table); '
                                        f'the others were written to {out}')
        rows = [line.split()[:2] for line in text.splitlines()[2:]]
        assert rows == [['broken', 'FAILED'], ['run0', 'ok'], ['run1', 'ok'], ['run2', 'ok']]
        assert sorted(p.name for p in out.iterdir()) == ['run0', 'run1', 'run2']
        results.append([_messages(out / f'run{k}') for k in range(3)])
    assert results[0] == results[1] == results[2]
    single = tmp_path / 'single'
    assert run_replay([str(src / 'run1'), '-o', str(single)], capsys)[0] == 0
    assert _messages(single) == results[0][1]


def test_many_bags_from_globs_and_list_files(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """Globs and list files name the inputs; two inputs of one name are refused up front."""
    t = np.arange(0, 1, 0.02)
    (tmp_path / 'other').mkdir()
    for name in ('a', 'b', 'other/a'):
        twist_bag(tmp_path / name, t, 0.2 + 0 * t, 0 * t)
    listing = tmp_path / 'bags.txt'
    listing.write_text('a\nb\n')
    code, text, _ = run_replay([str(listing), '-o', str(tmp_path / 'out'), '-j', '1'], capsys)
    assert code == 0 and sorted(p.name for p in (tmp_path / 'out').iterdir()) == ['a', 'b']
    code, _, err = run_replay([str(tmp_path / '*'), str(tmp_path / 'other'), '-o',
                               str(tmp_path / 'out2')], capsys)
    assert code == 2 and 'would both write' in err and err.count('\n') == 1
    assert not (tmp_path / 'out2').exists()


# --------------------------------------------------------------------------- hostile input

def _message_times(mcap: Path) -> List[int]:
    """Return the byte offsets of the log_time fields of the messages in uncompressed chunks."""
    import struct

    data = mcap.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        if op == 0x06:
            (name_len,) = struct.unpack_from('<I', data, pos + 9 + 28)
            inner, end = pos + 9 + 32 + name_len + 8, pos + 9 + length
            while inner + 9 <= end:
                iop, ilen = struct.unpack_from('<BQ', data, inner)
                if iop == 0x05:
                    out.append(inner + 9 + 6)
                inner += 9 + ilen
        if op == 0x02:
            break
        pos += 9 + length
    return out


def test_one_flipped_time_bit_is_dropped_not_obeyed(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    """
    One flipped bit (bit 50 of a receive time, in a bag without chunk CRCs) costs one command.

    Before: that command sat 13 days after the others and replay ran past 60 s for ~56
    million ticks. Now the time contradicts its chunk's range: dropped, counted, warned.
    """
    n = 3000
    bag = twist_bag(tmp_path / 'in', np.arange(n) * 0.02, np.full(n, 0.5), np.zeros(n),
                    chunk_size=16 * 1024, chunk_crc=False)
    mcap = bag / 'in_0.mcap'
    data = bytearray(mcap.read_bytes())
    at = _message_times(mcap)[n // 2]
    data[at + 6] ^= 1 << 2  # bit 50 of the little-endian uint64
    mcap.write_bytes(bytes(data))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert '1 messages at byte' in err and "outside their chunk's time range" in err
    assert 'replayed 2999 commands' in out
    ticks = int(out.split('(')[1].split(' ticks')[0])
    assert ticks < n + 100


def test_span_beyond_max_ticks_is_refused_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    Two well-formed commands received three years apart: refused, naming the span; --max-ticks.

    (Stamps three years apart on commands received 20 ms apart are not believed: they take
    their receive times, see test_commands.py.)
    """
    year = 365.25 * 86400
    bag = twist_bag(tmp_path / 'in', [0.0, 3 * year], [0.5, 0.0], [0.0, 0.0])
    line = replay_refuses([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert re.search(r'the commands span 9467280\d s \(3\.0 years\)', line), line
    assert 'more than --max-ticks 10000000' in line and 'largest gap' in line
    assert no_partial_output(tmp_path, ['in'])
    short = twist_bag(tmp_path / 'short', np.arange(500) * 0.02, np.full(500, 0.5),
                      np.zeros(500))
    line = replay_refuses([str(short), '-o', str(tmp_path / 'o1'), '--max-ticks', '100'], capsys)
    assert 'more than --max-ticks 100' in line
    code, out, err = run_replay([str(short), '-o', str(tmp_path / 'o2'), '--max-ticks',
                                 '1000'], capsys)
    assert code == 0, err
    assert replay_refuses([str(short), '-o', str(tmp_path / 'o3'), '--max-ticks', '-1'],
                          capsys).endswith('--max-ticks -1: must be >= 0')


def test_overflowing_command_is_dropped_with_a_warning(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A 1e308 command is dropped as the node drops it; every output stays finite."""
    times = np.arange(100) * 0.02
    v = np.full(100, 0.5)
    v[50] = 1e308
    bag = twist_bag(tmp_path / 'in', times, v, np.zeros(100))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert '1 commands dropped as the node drops them' in err
    assert 'linear.x=1e+308 is beyond the bound of 10000' in err
    odom = odometry(tmp_path / 'out')
    assert all(np.all(np.isfinite(col)) for col in odom.values())
    assert np.all(np.abs(odom['v']) <= 0.5)


def test_pl_cdr_commands_are_refused_by_name(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """Commands in PL_CDR (XCDR1 parameter lists) are refused, not decoded as plain CDR."""
    path = tmp_path / 'in'
    body = FixedLayout('geometry_msgs/msg/Twist').template[4:]
    with BagWriter(path) as writer:
        writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        writer.write_many('/cmd_vel', [b'\x00\x03\x00\x00' + body] * 3, [1, 2, 3])
    line = replay_refuses([str(path), '-o', str(tmp_path / 'out')], capsys)
    assert 'encoded as PL_CDR_LE (header 00 03); replay parses only CDR_LE' in line
