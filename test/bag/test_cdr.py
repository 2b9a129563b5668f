"""The numpy CDR paths against rclpy's serializer (and rosbags' for TFMessage)."""

import struct

from builtin_interfaces.msg import Time
from diffdrive_ros.bag import cdr
from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState, LaserScan


def _twist() -> Twist:
    t = Twist()
    t.linear.x, t.linear.y, t.angular.z = 0.5, -0.125, 1.75
    return t


def _twist_stamped(frame: str = 'base_link') -> TwistStamped:
    t = TwistStamped()
    t.header.stamp = Time(sec=12, nanosec=345)
    t.header.frame_id = frame
    t.twist = _twist()
    return t


def _odometry() -> Odometry:
    o = Odometry()
    o.header.stamp = Time(sec=3, nanosec=7)
    o.header.frame_id = 'odom'
    o.child_frame_id = 'base_link'
    o.pose.pose.position.x = 1.25
    o.pose.pose.orientation.z, o.pose.pose.orientation.w = 0.6, 0.8
    o.pose.covariance = [float(i) for i in range(36)]
    o.twist.twist.angular.z = -0.5
    o.twist.covariance[35] = 9.0
    return o


def _joint_state() -> JointState:
    j = JointState()
    j.header.frame_id = 'base'
    j.name = ['left_wheel_joint', 'right_wheel_joint']
    j.position, j.velocity, j.effort = [1.0, 2.0], [0.5, -0.5], [0.0, 3.0]
    return j


def _encode(type_name: str, msg: object) -> bytes:
    """Our encoding of one message: the template of its fixed layout."""
    return cdr.FixedLayout(type_name, msg).template


@pytest.mark.parametrize('type_name,factory', [
    ('geometry_msgs/msg/Twist', _twist),
    ('geometry_msgs/msg/TwistStamped', _twist_stamped),
    ('nav_msgs/msg/Odometry', _odometry),
    ('sensor_msgs/msg/JointState', _joint_state),
    ('geometry_msgs/msg/TransformStamped', TransformStamped),
])
def test_layout_matches_rclpy(type_name: str, factory: object) -> None:
    """A layout's template is as long as rclpy's bytes and rclpy reads it back as the message."""
    msg = factory()
    ours = _encode(type_name, msg)
    assert len(ours) == len(serialize_message(msg))
    assert deserialize_message(ours, type(msg)) == msg


def test_twist_is_fully_byte_identical() -> None:
    """Twist has no padding at all: the bytes are exactly rclpy's."""
    assert _encode('geometry_msgs/msg/Twist', _twist()) == serialize_message(_twist())


def test_empty_sequences_decode_in_rclpy() -> None:
    """
    With empty float64 sequences rmw_fastrtps appends slack; ours is the exact data.

    rclpy reads our shorter encoding back to the same message.
    """
    j = JointState(name=['a'], position=[1.0])
    ours = _encode('sensor_msgs/msg/JointState', j)
    theirs = serialize_message(j)
    assert len(ours) <= len(theirs)
    assert deserialize_message(ours, JointState) == j


def test_tfmessage_matches_rosbags_serializer() -> None:
    """A TFMessage (no Python class here) encodes as rosbags' independent serializer does."""
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    tf = {'transforms': [
        {'header': {'stamp': {'sec': 1, 'nanosec': 2}, 'frame_id': 'odom'},
         'child_frame_id': 'base_link',
         'transform': {'translation': {'x': 1.0, 'y': 2.0, 'z': 0.0},
                       'rotation': {'x': 0.0, 'y': 0.0, 'z': 0.6, 'w': 0.8}}},
        {'header': {'frame_id': 'base_link'}, 'child_frame_id': 'wheel'}]}
    ours = _encode('tf2_msgs/msg/TFMessage', tf)
    types = store.types
    T = types['builtin_interfaces/msg/Time']
    H, V = types['std_msgs/msg/Header'], types['geometry_msgs/msg/Vector3']
    Q, X = types['geometry_msgs/msg/Quaternion'], types['geometry_msgs/msg/Transform']
    S, M = types['geometry_msgs/msg/TransformStamped'], types['tf2_msgs/msg/TFMessage']
    msg = M(transforms=[
        S(header=H(stamp=T(sec=1, nanosec=2), frame_id='odom'), child_frame_id='base_link',
          transform=X(translation=V(x=1.0, y=2.0, z=0.0), rotation=Q(x=0.0, y=0.0, z=0.6, w=0.8))),
        S(header=H(stamp=T(sec=0, nanosec=0), frame_id='base_link'), child_frame_id='wheel',
          transform=X(translation=V(x=0.0, y=0.0, z=0.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))),
    ])
    assert ours == bytes(store.serialize_cdr(msg, 'tf2_msgs/msg/TFMessage'))
    back = store.deserialize_cdr(ours, 'tf2_msgs/msg/TFMessage')
    assert back.transforms[1].transform.rotation.w == 1.0  # .msg default
    assert back.transforms[0].child_frame_id == 'base_link'


def test_fixed_layout_odometry_equals_single_encodes() -> None:
    """encode_many writes the same bytes as encoding each message on its own."""
    layout = cdr.FixedLayout('nav_msgs/msg/Odometry',
                             {'header': {'frame_id': 'odom'}, 'child_frame_id': 'base_link'})
    n = 5
    x = np.linspace(0.0, 1.0, n)
    cov = np.arange(36.0)[None, :] * np.ones((n, 1))
    recs = layout.encode_many(n, {'header.stamp.sec': np.arange(n), 'header.stamp.nanosec': 7,
                                  'pose.pose.position.x': x, 'pose.covariance': cov})
    assert recs.shape == (n, layout.size)
    for i in range(n):
        o = Odometry()
        o.header.frame_id, o.child_frame_id = 'odom', 'base_link'
        o.header.stamp = Time(sec=i, nanosec=7)
        o.pose.pose.position.x = float(x[i])
        o.pose.covariance = [float(c) for c in range(36)]
        assert bytes(recs[i]) == _encode('nav_msgs/msg/Odometry', o)
        assert deserialize_message(bytes(recs[i]), Odometry) == o


def test_fixed_layout_joint_state_and_tf() -> None:
    """Array leaves of JointState and nested leaves of TFMessage are written in place."""
    js = cdr.FixedLayout('sensor_msgs/msg/JointState',
                         {'name': ['l', 'r'], 'position': [0, 0], 'velocity': [0, 0]})
    recs = js.encode_many(2, {'position': [[1.0, 2.0], [3.0, 4.0]], 'velocity': 0.5})
    back = deserialize_message(bytes(recs[1]), JointState)
    assert back.name == ['l', 'r'] and list(back.position) == [3.0, 4.0]
    assert list(back.velocity) == [0.5, 0.5]
    tf = cdr.FixedLayout('tf2_msgs/msg/TFMessage', {'transforms': [
        {'header': {'frame_id': 'odom'}, 'child_frame_id': 'base_link'}]})
    recs = tf.encode_many(3, {'transforms[0].transform.translation.x': [1.0, 2.0, 3.0]})
    from rosbags.typesys import get_typestore, Stores

    d = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(bytes(recs[2]), 'tf2_msgs/msg/TFMessage')
    assert d.transforms[0].transform.translation.x == 3.0
    assert d.transforms[0].transform.rotation.w == 1.0


def test_fixed_layout_rejects_unknown_leaf_and_bad_shape() -> None:
    """A wrong leaf path or column shape is an error naming it."""
    layout = cdr.FixedLayout('geometry_msgs/msg/Twist')
    with pytest.raises(cdr.CdrError, match="'linear.w'"):
        layout.encode_many(2, {'linear.w': 1.0})
    with pytest.raises(cdr.CdrError, match="'linear.x'"):
        layout.encode_many(2, {'linear.x': [1.0, 2.0, 3.0]})


def test_twist_records_fast_path() -> None:
    """Many Twist / TwistStamped records (mixed frame id lengths) decode at once."""
    msgs = [_twist_stamped(f) for f in ('', 'a', 'base_link', 'odom_frame_x')]
    blobs = [serialize_message(m) for m in msgs]
    buf = np.frombuffer(b''.join(blobs), np.uint8)
    sizes = np.array([len(b) for b in blobs])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    lin, ang, stamp = cdr.twist_records(buf, starts, sizes, stamped=True)
    assert np.allclose(lin, [[0.5, -0.125, 0.0]] * 4) and np.allclose(ang[:, 2], 1.75)
    assert list(stamp) == [12 * 10**9 + 345] * 4
    plain = serialize_message(_twist()) * 3
    lin, ang, stamp = cdr.twist_records(np.frombuffer(plain, np.uint8), [0, 52, 104],
                                        [52, 52, 52], stamped=False)
    assert stamp is None and np.allclose(ang[:, 2], 1.75)


def test_twist_records_errors() -> None:
    """A big-endian header and short records are CdrErrors."""
    with pytest.raises(cdr.CdrError, match='not little-endian'):
        cdr.twist_records(np.zeros(52, np.uint8), [0], [52], stamped=False)
    with pytest.raises(cdr.CdrError, match='too short'):
        cdr.twist_records(np.zeros(30, np.uint8) + np.array([0, 1] + [0] * 28, np.uint8),
                          [0], [30], stamped=False)


def _big_endian(msg: TwistStamped) -> bytes:
    """Encode a TwistStamped as big-endian plain CDR (what rclpy also reads)."""
    text = msg.header.frame_id.encode() + b'\x00'
    head = struct.pack('>iII', msg.header.stamp.sec, msg.header.stamp.nanosec, len(text)) + text
    t = msg.twist
    return (b'\x00\x00\x00\x00' + head + bytes(-len(head) % 8)
            + struct.pack('>6d', t.linear.x, t.linear.y, t.linear.z,
                          t.angular.x, t.angular.y, t.angular.z))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=False), st.floats(allow_nan=False),
                          st.integers(0, 2 ** 31 - 1), st.integers(0, 10 ** 9 - 1),
                          st.text('abz_/', max_size=9), st.booleans()), min_size=1, max_size=8))
def test_twist_batch_reads_both_byte_orders_as_rclpy_does(rows: list) -> None:
    """Little- and big-endian records, mixed in one batch, decode to what rclpy reads."""
    blobs, expected = [], []
    for v, omega, sec, nsec, frame, big in rows:
        msg = TwistStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = sec, nsec, frame
        msg.twist.linear.x, msg.twist.angular.z = v, omega
        blobs.append(_big_endian(msg) if big else serialize_message(msg))
        back = deserialize_message(blobs[-1], TwistStamped)  # rclpy's reading of the record
        expected.append((back.twist.linear.x, back.twist.angular.z,
                         back.header.stamp.sec * 10 ** 9 + back.header.stamp.nanosec))
    sizes = np.array([len(b) for b in blobs])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    batch = cdr.twist_batch(np.frombuffer(b''.join(blobs), np.uint8), starts, sizes, True)
    assert not batch.status.any()
    assert list(zip(batch.linear[:, 0], batch.angular[:, 2], batch.stamp)) == expected


def test_twist_batch_refuses_each_bad_record_alone() -> None:
    """No header, another encapsulation, too short: refused with a reason; the rest decode."""
    good = serialize_message(_twist())
    blobs = [good, b'\x00\x01', b'\x00\x03\x00\x00' + good[4:], good[:30], b'\x07' * 52, good]
    sizes = np.array([len(b) for b in blobs])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    batch = cdr.twist_batch(np.frombuffer(b''.join(blobs), np.uint8), starts, sizes, False)
    assert batch.status.tolist() == [cdr.DECODED, cdr.NO_HEADER, cdr.ENCAPSULATION,
                                     cdr.TOO_SHORT, cdr.NO_HEADER, cdr.DECODED]
    assert batch.kinds[2] == 0x03
    assert batch.angular[[0, 5], 2].tolist() == [1.75, 1.75]
    assert np.isnan(batch.linear[1:5]).all() and batch.stamp is None
    # twist_records, what replay and the bag reader call, is unchanged: little-endian only
    lin, _, _ = cdr.twist_records(np.frombuffer(_big_endian(_twist_stamped()), np.uint8), [0],
                                  [len(_big_endian(_twist_stamped()))], True, invalid='nan')
    assert np.isnan(lin).all()


def _get(msg: object, path: str) -> object:
    for name in path.split('.'):
        msg = getattr(msg, name)
    return msg


_FIELD_CASES = {
    Odometry: ['header.stamp.sec', 'header.stamp.nanosec', 'header.frame_id', 'child_frame_id',
               'pose.pose.position.x', 'pose.pose.orientation.w', 'pose.covariance',
               'twist.twist.angular.z'],
    JointState: ['header.stamp.sec', 'name', 'position', 'velocity', 'effort'],
    TwistStamped: ['header.frame_id', 'twist.linear.x', 'twist.angular.z'],
}


def _random_message(cls: type, rng: np.random.Generator) -> object:
    msg = cls()
    msg.header.stamp = Time(sec=int(rng.integers(0, 2 ** 31)),
                            nanosec=int(rng.integers(0, 10 ** 9)))
    msg.header.frame_id = 'f' * int(rng.integers(0, 9))
    if cls is Odometry:
        msg.child_frame_id = 'c' * int(rng.integers(0, 9))
        msg.pose.pose.position.x, msg.pose.pose.orientation.w = rng.normal(size=2)
        msg.pose.covariance = rng.normal(size=36).tolist()
        msg.twist.twist.angular.z = float(rng.normal())
    elif cls is JointState:
        msg.name = ['j%d' % i * int(rng.integers(1, 4)) for i in range(int(rng.integers(0, 4)))]
        for name in ('position', 'velocity', 'effort'):
            setattr(msg, name, rng.normal(size=int(rng.integers(0, 4))).tolist())
    else:
        msg.twist.linear.x, msg.twist.angular.z = rng.normal(size=2)
    return msg


def _damaged(data: bytes, rng: np.random.Generator) -> bytes:
    """Leave a record intact, flip bits in it, cut it, or write a small length into it."""
    data = bytearray(data)
    how = int(rng.integers(0, 4))
    if how == 1:
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
    elif how == 2:
        del data[int(rng.integers(0, len(data))):]
    elif how == 3:
        at = int(rng.integers(0, len(data) - 4))
        data[at:at + 4] = int(rng.integers(0, 40)).to_bytes(4, 'little')
    return bytes(data)


@pytest.mark.parametrize('cls', list(_FIELD_CASES), ids=lambda c: c.__name__)
def test_field_reader_reads_what_rclpy_reads_and_refuses_what_it_refuses(cls: type) -> None:
    """
    On intact and damaged records, in one batch: the same fields, the same refusals.

    Damaged: bit flips, cuts, and small lengths written over strings and sequence counts
    (the damage that moves every later field), so alignment, string and sequence handling
    are all exercised; a record rclpy refuses (or that is not CDR_LE) must be refused.
    """
    rng = np.random.default_rng(7)
    blobs = [_damaged(serialize_message(_random_message(cls, rng)), rng) for _ in range(600)]
    sizes = np.array([len(b) for b in blobs])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    paths = _FIELD_CASES[cls]
    reader = cdr.FieldReader(f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}', paths)
    got = reader.read(np.frombuffer(b''.join(blobs), np.uint8), starts, sizes)
    refused = 0
    for i, blob in enumerate(blobs):
        try:
            msg = deserialize_message(blob, cls) if blob[:2] == b'\x00\x01' else None
        except RuntimeError:  # rclpy's RMWError
            msg = None
        assert bool(got.ok[i]) == (msg is not None), (i, blob.hex())
        if msg is None:
            refused += 1
            continue
        for path in paths:
            want, value = _get(msg, path), got.values[path][i]
            if isinstance(want, str):
                assert value == want
            elif path in got.counts:
                n = got.counts[path][i]
                assert tuple(value[:n]) == tuple(want) if path == 'name' else \
                    np.array_equal(value[:n], np.asarray(want, dtype=float), equal_nan=True)
            else:
                assert value == want or (np.isnan(value) and np.isnan(want)), path
    assert 100 < refused < 500  # both kinds of record are there


def test_field_reader_strings_and_bools_as_rclpy_reads_them() -> None:
    """A string ends at its first NUL, invalid UTF-8 is replaced; a bool byte but 0 is true."""
    from std_msgs.msg import Bool, String

    blobs = [serialize_message(String(data='ab')), b'\x00\x01\x00\x00\x03\x00\x00\x00a\x00c',
             b'\x00\x01\x00\x00\x03\x00\x00\x00\xffb\x00', b'\x00\x01\x00\x00\x00\x00\x00\x00',
             b'\x00\x01\x00\x00\x09\x00\x00\x00ab', b'\x00\x00\x00\x00\x03\x00\x00\x00ab\x00']
    sizes = np.array([len(b) for b in blobs])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    got = cdr.FieldReader('std_msgs/msg/String', ['data']).read(
        np.frombuffer(b''.join(blobs), np.uint8), starts, sizes)
    assert got.ok.tolist() == [True, True, True, True, False, False]
    assert got.values['data'] == [deserialize_message(b, String).data for b in blobs[:4]] + [
        '', '']
    flags = [b'\x00\x01\x00\x00' + bytes([v]) for v in (0, 1, 2, 255)]
    got = cdr.FieldReader('std_msgs/msg/Bool', ['data']).read(
        np.frombuffer(b''.join(flags), np.uint8), np.arange(4) * 5, np.full(4, 5))
    assert got.ok.all()
    assert got.values['data'].tolist() == [deserialize_message(f, Bool).data for f in flags]


def test_field_reader_refuses_what_it_cannot_read() -> None:
    """An unknown field, a field that is a message, a sequence of messages: one clear error."""
    with pytest.raises(cdr.CdrError, match="no field 'pose.nope'"):
        cdr.FieldReader('nav_msgs/msg/Odometry', ['pose.nope'])
    with pytest.raises(cdr.CdrError, match="no field 'pose.pose'"):
        cdr.FieldReader('nav_msgs/msg/Odometry', ['pose.pose'])
    with pytest.raises(cdr.CdrError, match='sequence of messages'):
        cdr.FieldReader('nav_msgs/msg/Path', ['header.frame_id'])


def test_field_reader_with_no_records_or_none_that_deserializes() -> None:
    """No records, or only refused ones: every field still has its shape (plot fuzz case 20)."""
    reader = cdr.FieldReader('sensor_msgs/msg/JointState', ['header.stamp.sec', 'name',
                                                            'position'])
    for blobs in ([], [b'\x00\x01\x00', b'\x00\x01\x00\x00\xff']):
        sizes = np.array([len(b) for b in blobs], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        got = reader.read(np.frombuffer(b''.join(blobs), np.uint8), starts[:len(blobs)], sizes)
        n = len(blobs)
        assert not got.ok.any() and got.ok.shape == (n,)
        assert got.values['header.stamp.sec'].shape == (n,)
        assert got.values['position'].shape[0] == n and got.counts['position'].tolist() == [0] * n
        assert got.values['name'] == [()] * n


def _numpy_encode(layout: cdr.ScatterLayout, columns: dict) -> np.ndarray:
    """ScatterLayout.encode's numpy path, leaf by leaf (the reference for the packed one)."""
    buf = layout.template.copy()
    for name, column in columns.items():
        layout._write(buf, name, column)
    return buf


def _odometry_layouts(count: int) -> cdr.ScatterLayout:
    return cdr.ScatterLayout.concat([cdr.FixedLayout('nav_msgs/msg/Odometry', {
        'header': {'frame_id': f'r{i}/odom'}, 'child_frame_id': 'base_link',
        'pose': {'covariance': [0.1 * i] * 36}}) for i in range(count)])


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=6,
                max_size=6), st.integers(0, 2 ** 31 - 1), st.integers(0, 10 ** 9 - 1))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_scatter_encode_packs_small_leaves_as_numpy_writes_them(
        values: list, sec: int, nanosec: int) -> None:
    """One base's odom (struct) and a fleet of three (numpy): the same bytes as numpy's path."""
    for count in (1, 3):
        layout = _odometry_layouts(count)
        pose = np.tile(np.array(values[:3]), (count, 1))
        columns = {'header.stamp.sec': sec, 'header.stamp.nanosec': nanosec,
                   'pose.pose.position.x': pose[:, 0], 'pose.pose.position.y': pose[:, 1],
                   'pose.pose.orientation.z': pose[:, 2],
                   'twist.twist.linear.x': np.full(count, values[3]),
                   'twist.twist.angular.z': values[4]}
        got, expected = layout.encode(columns), _numpy_encode(layout, columns)
        assert got.tobytes() == expected.tobytes()
        msg = deserialize_message(got.tobytes()[:int(layout.starts[1])], Odometry)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)


def test_scatter_encode_falls_back_to_numpy_where_struct_refuses() -> None:
    """A float32 beyond its range (inf in numpy), a bad shape, an unknown leaf: numpy's answers."""
    scan = cdr.ScatterLayout.concat([cdr.FixedLayout('sensor_msgs/msg/LaserScan', {
        'header': {'frame_id': 'laser'}, 'ranges': [0.0] * 3})])
    columns = {'range_max': 1e39, 'angle_min': -1.0, 'header.stamp.sec': 5}
    assert scan.encode(columns).tobytes() == _numpy_encode(scan, columns).tobytes()
    msg = deserialize_message(scan.encode(columns).tobytes(), LaserScan)
    assert msg.range_max == float('inf') and msg.angle_min == -1.0
    ranges = {'ranges': np.array([1.0, 2.0, 3.0])}  # 3 values: packed too
    assert scan.encode(ranges).tobytes() == _numpy_encode(scan, ranges).tobytes()
    with pytest.raises(ValueError):  # numpy's error for a wrong shape, as before
        scan.encode({'angle_min': [1.0, 2.0]})
    with pytest.raises(cdr.CdrError, match="no numeric field 'nope'"):
        scan.encode({'nope': 1.0})
    tf = cdr.ScatterLayout.repeated(cdr.FixedLayout('tf2_msgs/msg/TFMessage', {'transforms': [
        {'header': {'frame_id': 'a'}, 'child_frame_id': 'b'},
        {'header': {'frame_id': 'c'}, 'child_frame_id': 'd'}]}), 'transforms[{}].', 2)
    parts = {'header.stamp.sec': 7, 'transform.translation.x': np.array([1.5, -2.5])}
    assert tf.encode(parts).tobytes() == _numpy_encode(tf, parts).tobytes()


def test_encapsulation_names_follow_xtypes() -> None:
    """The kinds' names as DDS-XTYPES 1.3 and Fast CDR give them (0x08 delimited, 0x0a PL)."""
    from diffdrive_ros.bag.cdr import ENCAPSULATION_NAMES

    assert ENCAPSULATION_NAMES[0x08] == 'D_CDR2_BE' and ENCAPSULATION_NAMES[0x09] == 'D_CDR2_LE'
    assert ENCAPSULATION_NAMES[0x0a] == 'PL_CDR2_BE' and ENCAPSULATION_NAMES[0x0b] == 'PL_CDR2_LE'
