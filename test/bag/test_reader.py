"""BagReader on bags from independent writers, killed recorders and damaged files."""

from pathlib import Path
import struct

from diffdrive_ros.bag import (
    BagCorruptError, BagError, BagNotFoundError, BagReader, BagWarning, BagWriter,
    NotMcapError, StreamWriter, UnknownMessageTypeError)
from diffdrive_ros.bag.schema import message_definition
from geometry_msgs.msg import Twist, TwistStamped
from helpers import mcap_chunks
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

N = 300


def _twist(vx: float) -> bytes:
    t = Twist()
    t.linear.x = vx
    t.angular.z = -vx
    return serialize_message(t)


def _our_bag(path: Path, *, chunk_size: int = 2048, compression: str = 'none') -> Path:
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/chatter', 'std_msgs/msg/String')
        for i in range(N):
            w.write('/cmd_vel', _twist(float(i)), 1_000_000 * (i + 1))
            if i % 3 == 0:
                w.write('/chatter', serialize_message(String(data=f'm{i}')),
                        1_000_000 * (i + 1) + 1)
    return path


def _qos() -> object:
    from rosbags.interfaces import (
        Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
    inf = QosTime(9223372036, 854775807)
    return Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
               inf, inf, QosLiveliness.AUTOMATIC, inf, False)


@pytest.mark.parametrize('version', [8, 9])
def test_reads_rosbags_bag(tmp_path: Path, version: int) -> None:
    """A bag from rosbags' writer (v8 numeric or v9 named QoS) reads, QoS included."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types['geometry_msgs/msg/Twist']
    V = store.types['geometry_msgs/msg/Vector3']
    out = tmp_path / 'rb'
    with Writer(out, version=version, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/cmd_vel', T.__msgtype__, typestore=store,
                                offered_qos_profiles=[_qos()])
        for i in range(20):
            msg = T(linear=V(x=float(i), y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.5))
            w.write(conn, 100 + i, store.serialize_cdr(msg, T.__msgtype__))
    with BagReader(out) as bag:
        info = bag.topics['/cmd_vel']
        assert (info.type, info.count) == ('geometry_msgs/msg/Twist', 20)
        assert info.qos[0]['reliability'] == 'best_effort' and info.qos[0]['depth'] == 7
        batch = bag.read_twist('/cmd_vel')
        assert batch.linear[:, 0].tolist() == [float(i) for i in range(20)]
        assert batch.log_time_ns.tolist() == list(range(100, 120))
        assert bag.decode(next(iter(bag.messages()))).angular.z == 0.5


def test_reads_mcap_ros2_support_file(tmp_path: Path) -> None:
    """A bare zstd .mcap from mcap-ros2-support (no QoS, no rosbag2 record) reads."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    path = tmp_path / 'plain.mcap'
    with open(path, 'wb') as handle:
        w = Writer(handle, compression=CompressionType.ZSTD)
        sch = w.register_msgdef('geometry_msgs/msg/TwistStamped',
                                message_definition('geometry_msgs/msg/TwistStamped'))
        for i in range(25):
            w.write_message('/cmd_vel', sch, {
                'header': {'stamp': {'sec': i, 'nanosec': 5}, 'frame_id': 'base_link'},
                'twist': {'linear': {'x': 0.1 * i, 'y': 0.0, 'z': 0.0},
                          'angular': {'x': 0.0, 'y': 0.0, 'z': 0.2}}}, 1000 + i, 900 + i)
        w.finish()
    with BagReader(path) as bag:
        assert bag.metadata is None and bag.closed_cleanly
        info = bag.topics['/cmd_vel']
        assert (info.type, info.count, info.qos) == ('geometry_msgs/msg/TwistStamped', 25, ())
        batch = bag.read_twist('/cmd_vel')
        assert np.allclose(batch.linear[:, 0], 0.1 * np.arange(25))
        assert batch.stamp_ns.tolist() == [i * 10**9 + 5 for i in range(25)]
        assert batch.publish_time_ns[0] == 900
        msg = bag.decode(list(bag.messages())[3])
        assert isinstance(msg, TwistStamped) and msg.header.frame_id == 'base_link'


def test_reads_lz4_chunks(tmp_path: Path) -> None:
    """lz4 chunks written by the mcap library read back."""
    from mcap.writer import CompressionType, Writer

    path = tmp_path / 'lz4.mcap'
    with open(path, 'wb') as handle:
        w = Writer(handle, compression=CompressionType.LZ4, chunk_size=512)
        w.start(profile='ros2', library='test')
        sid = w.register_schema('geometry_msgs/msg/Twist', 'ros2msg',
                                message_definition('geometry_msgs/msg/Twist').encode())
        cid = w.register_channel('/cmd_vel', 'cdr', sid)
        for i in range(40):
            w.add_message(cid, log_time=i, data=_twist(float(i)), publish_time=i)
        w.finish()
    with BagReader(path) as bag:
        assert [m.data for m in bag.messages()] == [_twist(float(i)) for i in range(40)]


def test_round_trip_fast_and_general_paths_agree(tmp_path: Path) -> None:
    """read_twist (numpy) equals decoding each message; read_raw returns the same bytes."""
    bag_dir = _our_bag(tmp_path / 'ours', compression='zstd')
    with BagReader(bag_dir) as bag:
        assert {k: v.count for k, v in bag.topics.items()} == {'/cmd_vel': N, '/chatter': 100}
        assert (bag.start_time_ns, bag.end_time_ns) == (1_000_000, N * 1_000_000)
        batch = bag.read_twist('/cmd_vel')
        msgs = list(bag.messages(['/cmd_vel']))
        assert batch.linear[:, 0].tolist() == [bag.decode(m).linear.x for m in msgs]
        assert batch.log_time_ns.tolist() == [m.log_time_ns for m in msgs]
        raw = bag.read_raw(['/chatter'])
        assert raw.message(2) == serialize_message(String(data='m6'))
        assert bag.lost_messages == 0 and bag.report() is None


def test_read_fields_equals_decoding_each_message(tmp_path: Path) -> None:
    """read_fields (numpy, one pass) gives decode's values; a bad record is marked, not raised."""
    from sensor_msgs.msg import JointState

    with BagWriter(tmp_path / 'fields', chunk_size=2048) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(N):
            w.write('/cmd_vel', _twist(float(i)), 1_000_000 * (i + 1))
            js = serialize_message(JointState(name=['l', 'r'][:i % 3], velocity=[0.5 * i]))
            w.write('/joint_states', js[:9] if i == 7 else js, 1_000_000 * (i + 1))
    with BagReader(tmp_path / 'fields') as bag:
        got = bag.read_fields({'/cmd_vel': ['linear.x'], '/joint_states': ['name', 'velocity']})
        msgs = list(bag.messages(['/cmd_vel']))
        assert got['/cmd_vel'].columns.values['linear.x'].tolist() == [
            bag.decode(m).linear.x for m in msgs]
        assert got['/cmd_vel'].log_time_ns.tolist() == [m.log_time_ns for m in msgs]
        joints = got['/joint_states']
        assert joints.type == 'sensor_msgs/msg/JointState'
        assert np.flatnonzero(~joints.columns.ok).tolist() == [7]
        for k, m in enumerate(bag.messages(['/joint_states'])):
            if k == 7:
                with pytest.raises(BagCorruptError):
                    bag.decode(m)
                continue
            msg = bag.decode(m)
            assert joints.columns.values['name'][k] == tuple(msg.name)
            assert joints.columns.values['velocity'][k, 0] == msg.velocity[0]
        with pytest.raises(BagError, match='no topic /odom'):
            bag.read_fields({'/odom': ['pose.pose.position.x']})


def test_unclosed_bag_reads_with_warning(tmp_path: Path) -> None:
    """A recorder killed after a flush: no summary, no metadata.yaml; flushed data reads."""
    out = tmp_path / 'killed'
    w = StreamWriter(out, chunk_size=10**6)
    w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
    for i in range(50):
        w.write('/cmd_vel', _twist(float(i)), i + 1)
    w.flush()
    for i in range(50, 60):
        w.write('/cmd_vel', _twist(float(i)), i + 1)  # never flushed: lost in the kill
    # Read now, the writer still open: the file holds what the OS would keep at a kill.
    with pytest.warns(BagWarning, match='not closed'):
        bag = BagReader(out)
    with bag:
        assert not bag.closed_cleanly
        assert bag.topics['/cmd_vel'].count == 50
        assert bag.read_twist('/cmd_vel').linear[:, 0].tolist() == [float(i) for i in range(50)]
    w.abort()


def _truncate(path: Path, frac: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * frac)])


def test_truncated_file_keeps_messages_before_damage(tmp_path: Path) -> None:
    """Cut in the middle: every message before the cut reads, the loss is counted."""
    bag_dir = _our_bag(tmp_path / 'cut')
    _truncate(bag_dir / 'cut_0.mcap', 0.5)
    with pytest.warns(BagWarning, match='truncated at byte'):
        bag = BagReader(bag_dir)
    with bag:
        msgs = list(bag.messages())
        assert 0 < len(msgs) < N + 100
        assert [bag.decode(m).linear.x for m in msgs if m.topic == '/cmd_vel'] == [
            float(i) for i in range(len([m for m in msgs if m.topic == '/cmd_vel']))]
        assert bag.lost_messages == N + 100 - len(msgs)
        assert 'messages lost' in bag.report() and 'cut_0.mcap' in bag.report()
    with pytest.raises(BagCorruptError, match=r'cut_0\.mcap: truncated at byte'):
        BagReader(bag_dir, strict=True)


def test_corrupt_chunk_is_skipped_and_counted(tmp_path: Path) -> None:
    """A damaged chunk (CRC mismatch) loses its messages only; strict makes it an error."""
    bag_dir = _our_bag(tmp_path / 'bad')
    path = bag_dir / 'bad_0.mcap'
    data = bytearray(path.read_bytes())
    chunk = mcap_chunks(path)[1]
    data[chunk.data_offset + 40] ^= 0xFF
    path.write_bytes(bytes(data))
    with BagReader(bag_dir) as bag:
        with pytest.warns(BagWarning, match='damaged chunk'):
            msgs = list(bag.messages())
        assert bag.lost_messages == chunk.count > 0
        assert len(msgs) == N + 100 - chunk.count
    with BagReader(bag_dir, strict=True) as bag:
        with pytest.raises(BagCorruptError, match=r'bad_0\.mcap: damaged chunk .*CRC'):
            list(bag.messages())


def test_bad_inputs_name_file_and_problem(tmp_path: Path) -> None:
    """Missing path, non-MCAP file, empty directory, unknown topic."""
    with pytest.raises(BagNotFoundError, match='nothere: no such file'):
        BagReader(tmp_path / 'nothere')
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(NotMcapError, match=r'junk\.mcap: not an MCAP file'):
        BagReader(junk)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagNotFoundError, match='no .mcap file'):
        BagReader(tmp_path / 'empty')
    with BagReader(_our_bag(tmp_path / 'ok')) as bag:
        with pytest.raises(BagError, match=r'no topic /odom \(topics: /chatter, /cmd_vel\)'):
            bag.read_twist('/odom')
        with pytest.raises(BagError, match='not geometry_msgs/msg/Twist'):
            bag.read_twist('/chatter')


def test_decode_needs_the_installed_class(tmp_path: Path) -> None:
    """
    Decode gives rclpy messages only.

    A type not installed is unknown, with or without a schema in the bag; bytes that do not
    deserialize are a corrupt bag.
    """
    out = tmp_path / 'custom'
    with BagWriter(out) as w:
        w.add_topic('/thing', 'my_msgs/msg/Thing', definition='int32 a\nstring b\n',
                    type_hash='RIHS01_' + '0' * 64)
        w.add_topic('/mystery', 'other_msgs/msg/Mystery', definition='', type_hash='')
        w.write('/thing', b'\x00\x01\x00\x00' + struct.pack('<iI', 7, 3) + b'hi\x00', 1)
        w.write('/mystery', b'\x00\x01\x00\x00', 2)
    with BagReader(out) as bag:
        thing, mystery = list(bag.messages())
        with pytest.raises(UnknownMessageTypeError, match="'my_msgs/msg/Thing' is not install"):
            bag.decode(thing)
        with pytest.raises(UnknownMessageTypeError, match="'other_msgs/msg/Mystery'"):
            bag.decode(mystery)
    out = tmp_path / 'short'
    with BagWriter(out) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write('/cmd_vel', _twist(1.0)[:30], 1)
    with BagReader(out) as bag:
        with pytest.raises(BagCorruptError, match='/cmd_vel.*does not deserialize as geometry'):
            bag.decode(next(bag.messages()))


def test_topic_names_from_the_file_are_escaped_in_errors(tmp_path: Path) -> None:
    """A topic name holding a newline or ESC cannot forge a line in a BagError (peer_text)."""
    from mcap.writer import Writer

    forged = '/cmd_vel\n[ERROR] [fleet_node]: FORGED\x1b[2J\u202e'
    path = tmp_path / 'forged.mcap'
    with open(path, 'wb') as handle:
        w = Writer(handle)
        w.start(profile='ros2', library='test')
        sid = w.register_schema('std_msgs/msg/String', 'ros2msg',
                                message_definition('std_msgs/msg/String').encode())
        cid = w.register_channel(forged, 'cdr', sid)
        w.add_message(cid, log_time=1, data=serialize_message(String(data='x')), publish_time=1)
        w.finish()
    with BagReader(path) as bag:
        for call in (lambda: bag.read_twist('/nope'), lambda: bag.read_twist(forged)):
            with pytest.raises(BagError) as err:
                call()
            text = str(err.value)
            assert 'FORGED' in text and '\\n[ERROR]' in text, text
            assert not any(c in text for c in '\n\x1b\u202e'), text
