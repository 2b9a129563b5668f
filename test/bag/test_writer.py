"""BagWriter: the rosbag2 MCAP layout, read back by us, the mcap library and rosbags."""

from pathlib import Path

from diffdrive_ros.bag import BagExistsError, BagReader, BagWriteError, BagWriter, cdr
from diffdrive_ros.bag.writer import Records, StreamWriter
from geometry_msgs.msg import Twist
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String
import yaml

TF_TEMPLATE = {'transforms': [{'header': {'frame_id': 'odom'}, 'child_frame_id': 'base_link'}]}


def _twist_bytes(vx: float) -> bytes:
    t = Twist()
    t.linear.x = vx
    return serialize_message(t)


def _write_sample(path: Path, writer: type = BagWriter, **options: object) -> None:
    with writer(path, **options) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        for i in range(10):
            w.write('/cmd_vel', _twist_bytes(float(i)), 1_000 + 100 * i, 990 + 100 * i)
        w.write('/tf', cdr.FixedLayout('tf2_msgs/msg/TFMessage', TF_TEMPLATE).template, 1_050)


WRITERS = pytest.mark.parametrize('writer', [BagWriter, StreamWriter])


@WRITERS
def test_layout_on_disk(tmp_path: Path, writer: type) -> None:
    """The bag is <dir>/<dir>_0.mcap plus metadata.yaml v9 with rosbag2's fields."""
    out = tmp_path / 'run1'
    _write_sample(out, writer)
    assert sorted(p.name for p in out.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    assert [p.name for p in tmp_path.iterdir()] == ['run1']  # no temporary left behind
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['message_count'] == 11 and info['ros_distro'] == 'jazzy'
    assert info['starting_time'] == {'nanoseconds_since_epoch': 1000}
    assert info['duration'] == {'nanoseconds': 900}
    assert info['files'][0]['path'] == 'run1_0.mcap' and info['files'][0]['message_count'] == 11
    assert (info['compression_format'], info['compression_mode']) == ('', '')
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    cmd = topics['/cmd_vel']
    assert cmd['message_count'] == 10
    assert cmd['topic_metadata']['type'] == 'geometry_msgs/msg/Twist'
    assert cmd['topic_metadata']['serialization_format'] == 'cdr'
    assert cmd['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert cmd['topic_metadata']['type_description_hash'].startswith('RIHS01_9c45bf16')


@WRITERS
def test_mcap_records_follow_rosbag2(tmp_path: Path, writer: type) -> None:
    """Profile ros2, ros2msg schemas, cdr channels with QoS and hash, log/publish times."""
    out = tmp_path / 'b'
    _write_sample(out, writer)
    with open(out / 'b_0.mcap', 'rb') as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas['geometry_msgs/msg/Twist'].encoding == 'ros2msg'
        assert schemas['tf2_msgs/msg/TFMessage'].data.startswith(
            b'geometry_msgs/TransformStamped[] transforms\n')
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            assert set(ch.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert yaml.safe_load(ch.metadata['offered_qos_profiles'])[0]['depth'] == 10
        times = [(m.log_time, m.publish_time) for _, c, m in reader.iter_messages()
                 if c.topic == '/cmd_vel']
        assert times[0] == (1000, 990) and times[-1] == (1900, 1890)
        (meta,) = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert yaml.safe_load(meta.metadata['serialized_metadata'])['message_count'] == 11


@WRITERS
def test_rosbags_reads_every_message(tmp_path: Path, writer: type) -> None:
    """The rosbags reader (independent) reads and deserializes every message, /tf included."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    out = tmp_path / 'b'
    _write_sample(out, writer, compression='zstd')
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        got = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in
               reader.messages()]
    assert len(got) == 11
    cmd = [m for topic, _, m in got if topic == '/cmd_vel']
    assert [m.linear.x for m in cmd] == [float(i) for i in range(10)]
    (tf,) = [m for topic, _, m in got if topic == '/tf']
    assert tf.transforms[0].child_frame_id == 'base_link'


@WRITERS
def test_zstd_round_trip(tmp_path: Path, writer: type) -> None:
    """Chunks compressed with zstd are written as 'zstd' and read back to the same bytes."""
    out = tmp_path / 'z'
    _write_sample(out, writer, compression='zstd')
    with open(out / 'z_0.mcap', 'rb') as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    assert {c.compression for c in chunks} == {'zstd'}
    with BagReader(out) as bag:
        data = [m.data for m in bag.messages(['/cmd_vel'])]
    assert data == [_twist_bytes(float(i)) for i in range(10)]


def test_write_batch_interleaves_by_time(tmp_path: Path) -> None:
    """write_batch merges topics by receive time and splits into several chunks."""
    n = 2000
    twist = np.tile(np.frombuffer(_twist_bytes(1.0), np.uint8), (n, 1))
    tf = cdr.FixedLayout('tf2_msgs/msg/TFMessage', TF_TEMPLATE)
    tfs = tf.encode_many(n, {'transforms[0].transform.translation.x': np.arange(n, dtype=float)})
    t_cmd = np.arange(n, dtype=np.int64) * 20
    t_tf = np.arange(n, dtype=np.int64) * 20 + 10
    out = tmp_path / 'batch'
    with BagWriter(out, chunk_size=16 * 1024) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        w.write_batch([('/tf', tfs, t_tf, None), ('/cmd_vel', twist, t_cmd, t_cmd + 1)])
    with BagReader(out) as bag:
        msgs = list(bag.messages())
        assert {k: v.count for k, v in bag.topics.items()} == {'/cmd_vel': n, '/tf': n}
    assert [m.log_time_ns for m in msgs] == sorted(np.concatenate([t_cmd, t_tf]).tolist())
    assert msgs[0].topic == '/cmd_vel' and msgs[0].publish_time_ns == 1
    assert msgs[1].data == bytes(tfs[0]) and msgs[3].data == bytes(tfs[1])
    with open(out / 'batch_0.mcap', 'rb') as handle:
        assert len(make_reader(handle).get_summary().chunk_indexes) > 5


def test_write_many_with_unequal_sizes(tmp_path: Path) -> None:
    """A list of differently sized messages takes the per-message path, same result."""
    out = tmp_path / 'var'
    blobs = [serialize_message(String(data='x' * i)) for i in range(5)]
    with BagWriter(out) as w:
        w.add_topic('/s', 'std_msgs/msg/String')
        w.write_many('/s', blobs, [5, 6, 7, 8, 9])
    with BagReader(out) as bag:
        assert [bag.decode(m).data for m in bag.messages()] == ['x' * i for i in range(5)]


def test_refuses_existing_output(tmp_path: Path) -> None:
    """An existing output is refused unless overwrite, which replaces it."""
    out = tmp_path / 'b'
    _write_sample(out)
    before = (out / 'b_0.mcap').read_bytes()
    with pytest.raises(BagExistsError, match=str(out)):
        BagWriter(out)
    assert (out / 'b_0.mcap').read_bytes() == before
    with BagWriter(out, overwrite=True) as w:
        w.add_topic('/only', 'std_msgs/msg/String')
    with BagReader(out) as bag:
        assert list(bag.topics) == ['/only']


def test_crash_leaves_no_partial_output(tmp_path: Path) -> None:
    """An exception inside the with block leaves neither the bag nor its temporary."""
    out = tmp_path / 'crash'
    with pytest.raises(RuntimeError):
        with BagWriter(out) as w:
            w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
            w.write('/cmd_vel', _twist_bytes(1.0), 1)
            assert w.mcap_path.exists() and not out.exists()
            raise RuntimeError('boom')
    assert list(tmp_path.iterdir()) == []


def test_bad_options_and_topics(tmp_path: Path) -> None:
    """Bad compression, unknown types and topics are errors naming the problem."""
    with pytest.raises(BagWriteError, match="compression 'gzip'"):
        BagWriter(tmp_path / 'x', compression='gzip')
    with BagWriter(tmp_path / 'y') as w:
        with pytest.raises(BagWriteError, match="unknown message type 'no_msgs/msg/T'"):
            w.add_topic('/t', 'no_msgs/msg/T')
        with pytest.raises(BagWriteError, match="topic '/nope' was not added"):
            w.write('/nope', b'', 0)
        w.add_topic('/s', 'std_msgs/msg/String')
        with pytest.raises(BagWriteError, match='negative timestamp'):
            w.write_many('/s', [b'\x00\x01\x00\x00\x01\x00\x00\x00\x00'], [-5])


def _mixed_bag(path: Path, **options: object) -> None:
    """Bulk batches (regular and irregular interleave), single writes, a late topic, flush."""
    n = 3000
    rng = np.random.default_rng(7)
    twist = np.tile(np.frombuffer(_twist_bytes(1.0), np.uint8), (n, 1))
    tf = cdr.FixedLayout('tf2_msgs/msg/TFMessage', TF_TEMPLATE)
    tfs = tf.encode_many(n, {'transforms[0].transform.translation.x': rng.random(n)})
    t_tf = np.arange(n, dtype=np.int64) * 20
    t_cmd = np.sort(rng.integers(0, 20 * n, n))  # irregular against the tf ticks
    with BagWriter(path, chunk_size=20_000, **options) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        w.write_batch([('/cmd_vel', twist, t_cmd, t_cmd + 1), ('/tf', tfs, t_tf, None)])
        w.write_batch([('/cmd_vel', twist, t_tf + 20 * n, None),
                       ('/tf', tfs, t_tf + 20 * n, None)])
        w.write('/cmd_vel', _twist_bytes(2.0), 40 * n)
        w.flush()
        w.add_topic('/s', 'std_msgs/msg/String')
        w.write_many('/s', [serialize_message(String(data='x' * i)) for i in range(50)],
                     40 * n + np.arange(50))


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_io_thread_writes_the_same_file(tmp_path: Path, compression: str) -> None:
    """With io_thread the file is byte for byte the one written without it."""
    (tmp_path / 'sync').mkdir()
    (tmp_path / 'io').mkdir()
    _mixed_bag(tmp_path / 'sync' / 'bag', compression=compression)
    _mixed_bag(tmp_path / 'io' / 'bag', compression=compression, io_thread=True)
    sync = (tmp_path / 'sync' / 'bag' / 'bag_0.mcap').read_bytes()
    assert (tmp_path / 'io' / 'bag' / 'bag_0.mcap').read_bytes() == sync
    with open(tmp_path / 'io' / 'bag' / 'bag_0.mcap', 'rb') as handle:
        reader = make_reader(handle, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages()) == 2 * 3000 + 2 * 3000 + 1 + 50
        assert len(reader.get_summary().chunk_indexes) > 10


#: Run in a child process: the file size limit makes a chunk write fail (EFBIG, as a full
#: disk gives ENOSPC) in the writer's I/O thread, without touching the writer's insides.
_FULL_DISK = """
import resource, signal, sys
import numpy as np
from diffdrive_ros.bag.writer import BagWriter
from geometry_msgs.msg import Twist
from rclpy.serialization import serialize_message
twist = np.tile(np.frombuffer(serialize_message(Twist()), np.uint8), (2000, 1))
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails, not kills
resource.setrlimit(resource.RLIMIT_FSIZE, (8192, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
try:
    with BagWriter(sys.argv[1], chunk_size=4096, io_thread=True) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write_many('/cmd_vel', twist, np.arange(len(twist)))
        w.flush()
except OSError as err:
    print('caller got', type(err).__name__, err)
"""


@pytest.mark.slow
def test_io_thread_error_reaches_the_caller(tmp_path: Path) -> None:
    """A write failing in the I/O thread is raised in the caller; no output is left."""
    import subprocess
    import sys

    out = tmp_path / 'full'
    proc = subprocess.run([sys.executable, '-c', _FULL_DISK, str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('caller got') and 'File too large' in proc.stdout, \
        proc.stdout + proc.stderr
    assert list(tmp_path.iterdir()) == []


class _TfRecords(Records):
    """TF messages with translation.x = the message number, built on demand."""

    def __init__(self, count: int) -> None:
        self.layout = cdr.FixedLayout('tf2_msgs/msg/TFMessage', TF_TEMPLATE)
        super().__init__(count, self.layout.size)
        self.calls = 0

    def fill(self, rows: slice, out: np.ndarray) -> None:
        self.calls += 1
        x = np.arange(rows.start, rows.stop, dtype=float)
        out[...] = self.layout.encode_many(len(x), {
            'transforms[0].transform.translation.x': x})


@pytest.mark.parametrize('cmd_times', ['regular', 'irregular', 'unsorted'])
@pytest.mark.slow
def test_records_on_demand_match_arrays(tmp_path: Path, cmd_times: str) -> None:
    """Records given as a Records object give the file written from the equal array."""
    n = 3000
    rng = np.random.default_rng(5)
    twist = np.tile(np.frombuffer(_twist_bytes(1.0), np.uint8), (n, 1))
    t_tf = np.arange(n, dtype=np.int64) * 20
    t_cmd = {'regular': t_tf, 'irregular': np.sort(rng.integers(0, 20 * n, n)),
             'unsorted': rng.integers(0, 20 * n, n)}[cmd_times]
    lazy = _TfRecords(n)
    for name, tf_data in (('array', lazy.array()), ('records', lazy)):
        (tmp_path / name).mkdir()
        with BagWriter(tmp_path / name / 'bag', chunk_size=20_000) as w:
            w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
            w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
            w.write_batch([('/cmd_vel', twist, t_cmd, None), ('/tf', tf_data, t_tf, None)])
    data = (tmp_path / 'array' / 'bag' / 'bag_0.mcap').read_bytes()
    assert (tmp_path / 'records' / 'bag' / 'bag_0.mcap').read_bytes() == data
    assert lazy.calls > 10  # filled chunk by chunk
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    with BagReader(tmp_path / 'records' / 'bag') as bag:
        tfs = [store.deserialize_cdr(m.data, m.type) for m in bag.messages(['/tf'])]
    assert [m.transforms[0].transform.translation.x for m in tfs] == list(range(n))


@pytest.mark.parametrize('chunk_crc', [True, False])
def test_chunk_crc_stored_or_zero(tmp_path: Path, chunk_crc: bool) -> None:
    """chunk_crc stores each chunk's CRC-32, or 0; the mcap library and rosbags read both."""
    import zlib

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2 import Reader

    out = tmp_path / 'b'
    n = 2000
    twist = np.tile(np.frombuffer(_twist_bytes(1.0), np.uint8), (n, 1))
    with BagWriter(out, chunk_size=8192, chunk_crc=chunk_crc, io_thread=True) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write_many('/cmd_vel', twist, np.arange(n))
        w.write('/cmd_vel', _twist_bytes(2.0), n)
    with open(out / 'b_0.mcap', 'rb') as handle:
        chunks = [r for r in StreamReader(handle, emit_chunks=True).records
                  if isinstance(r, Chunk)]
    assert len(chunks) > 5
    for chunk in chunks:
        assert chunk.uncompressed_crc == (zlib.crc32(chunk.data) if chunk_crc else 0)
    with open(out / 'b_0.mcap', 'rb') as handle:
        assert sum(1 for _ in make_reader(handle, validate_crcs=True).iter_messages()) == n + 1
    with Reader(out) as reader:
        assert sum(1 for _ in reader.messages()) == n + 1
    with BagReader(out) as bag:
        assert [m.data for m in bag.messages()][-1] == _twist_bytes(2.0)
