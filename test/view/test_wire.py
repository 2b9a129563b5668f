"""The view's struct-level CDR reads and its Path writer agree with rclpy's (de)serialisation."""

import math
import struct

from diffdrive_ros.view import wire
import pytest

FRAMES = ['odom', 'r1/odom', 'robot12/odom', '', 'ab', 'abc', 'abcde', 'abcdefg']


def _path(frame: str, stamp_ns: int, poses: list) -> object:
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    msg = Path()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    for stamp, values in poses:
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        p, q = pose.pose.position, pose.pose.orientation
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = values
        msg.poses.append(pose)
    return msg


@pytest.mark.parametrize('frame', FRAMES)
@pytest.mark.parametrize('capacity', [1, 3, 4])
def test_the_path_is_what_rclpy_decodes_while_the_ring_fills_wraps_and_clears(
        frame: str, capacity: int) -> None:
    """Every pose count, a full ring dropping the oldest, a clear: rclpy reads the same Path."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message

    buffer = wire.PathBuffer(frame.encode(), capacity)
    kept: list = []
    for n in range(3 * capacity + 2):
        if n == 2 * capacity + 1:
            buffer.clear()
            kept = []
        expected = _path(frame, 7_000_000_009, kept[-capacity:])
        data = buffer.encode(7_000_000_009)
        assert len(buffer) == len(expected.poses)
        assert len(data) == len(serialize_message(expected))
        assert deserialize_message(data, Path) == expected
        values = (n + 0.5, -n, 0.25, 0.0, 0.0, math.sin(n), math.cos(n))
        stamp = n * 1_000_000_000 + 3 * n
        kept.append((stamp, values))
        buffer.append(stamp, values)


@pytest.mark.parametrize('frame', FRAMES)
def test_odometry_and_joint_states_read_as_rclpy_reads_them(frame: str) -> None:
    """The stamp, the frame, the pose; the joint names and positions."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = frame, 'base_link' + frame
    odom.header.stamp.sec, odom.header.stamp.nanosec = 12, 345
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = 1.5, -2.0, 0.125, 0.1, 0.2, 0.3, 0.9
    odom.twist.twist.linear.x = 9.0
    data = serialize_message(odom)
    assert wire.stamp_ns(data) == 12_000_000_345
    assert wire.odometry_pose(data) == (12_000_000_345, frame.encode(),
                                        (1.5, -2.0, 0.125, 0.1, 0.2, 0.3, 0.9))
    js = JointState()
    js.header.frame_id = frame
    js.header.stamp.sec, js.header.stamp.nanosec = 3, 4
    js.name = ['left_wheel_joint', 'r']
    js.position, js.velocity = [0.7, -2.0], [1.0, 2.0]
    assert wire.joint_positions(serialize_message(js)) == (
        3_000_000_004, {'left_wheel_joint': 0.7, 'r': -2.0})


def test_big_endian_cdr_reads_too() -> None:
    """The encapsulation header says the byte order (a big-endian publisher is legal CDR)."""
    import struct

    frame = b'odom'
    data = (b'\x00\x00\x00\x00' + struct.pack('>iI', 5, 6) + struct.pack('>I', 5) + frame
            + b'\x00' + b'\x00' * 3 + struct.pack('>I', 2) + b'b\x00' + b'\x00' * 6
            + struct.pack('>7d', 1, 2, 3, 0, 0, 0, 1))
    assert wire.odometry_pose(data) == (5_000_000_006, frame, (1, 2, 3, 0, 0, 0, 1))


@pytest.mark.parametrize('data', [b'', b'\x00\x01', b'\x00\x07\x00\x00' + bytes(40),
                                  b'\x00\x01\x00\x00' + bytes(6),
                                  b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\x7f'])
def test_bytes_that_are_no_such_message_are_a_wire_error(data: bytes) -> None:
    """Truncated, no header, an absurd string length: WireError, which the view skips."""
    for read in (wire.stamp_ns, wire.odometry_pose, wire.joint_positions):
        if read is wire.stamp_ns and len(data) >= 12 and data[1] == 1:
            continue  # the stamp alone is there
        with pytest.raises(wire.WireError):
            read(data)


@pytest.mark.parametrize('stamp, fields', [
    (0, (0, 0)),
    (-1, (-1, 999_999_999)),
    ((2 ** 31 - 1) * 1_000_000_000 + 2 ** 32 - 1, (2 ** 31 - 1, 999_999_999)),  # issue 26
    (10 ** 30, (2 ** 31 - 1, 999_999_999)),
    (-10 ** 30, (-2 ** 31, 0)),
])
def test_stamps_are_written_within_what_builtin_interfaces_time_holds(
        stamp: int, fields: tuple) -> None:
    """Seconds an int32, 0 <= nanosec < 1e9: clamped, and packed without a struct.error."""
    assert wire.stamp_fields(stamp) == fields
    data = wire.pose_stamped(stamp, b'odom', (0.0,) * 7)
    assert data[:8] == struct.pack('<iI', *fields)
    assert wire.PathBuffer(b'odom', 2).encode(stamp)[4:12] == struct.pack('<iI', *fields)


def _joint_state(names: list, positions: list) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    js = JointState()
    js.name, js.position = names, positions
    return serialize_message(js)


def test_sizes_taken_from_a_message_are_bounded() -> None:
    """Frame ids and names past MAX_NAME_BYTES, joints past MAX_JOINTS: WireError, no copy."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    with pytest.raises(wire.WireError, match='more than 256'):
        wire.PathBuffer(b'x' * (wire.MAX_NAME_BYTES + 1), 1200)
    assert wire.PathBuffer(b'x' * wire.MAX_NAME_BYTES, 3).encode(0)
    odom = Odometry()
    odom.header.frame_id = 'f' * 200_000
    with pytest.raises(wire.WireError, match='200000 bytes'):
        wire.odometry_pose(serialize_message(odom))
    odom.header.frame_id, odom.child_frame_id = 'odom', 'c' * 200_000  # skipped, not kept
    assert wire.odometry_pose(serialize_message(odom))[1] == b'odom'
    many = wire.MAX_JOINTS + 1
    with pytest.raises(wire.WireError, match=f'{many} joint names'):
        wire.joint_positions(_joint_state(['j'] * many, []))
    with pytest.raises(wire.WireError, match=f'{many} joint positions'):
        wire.joint_positions(_joint_state([], [0.0] * many))
    with pytest.raises(wire.WireError, match='more than 256'):
        wire.joint_positions(_joint_state(['n' * 300], [0.0]))


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_values_that_are_not_finite_are_refused(bad: float) -> None:
    """A pose or a joint position that is not finite is no transform (tf2 refuses them too)."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    odom = Odometry()
    odom.pose.pose.orientation.z = bad
    with pytest.raises(wire.WireError, match='not finite'):
        wire.odometry_pose(serialize_message(odom))
    with pytest.raises(wire.WireError, match='not finite'):
        wire.joint_positions(_joint_state(['a', 'b'], [0.0, bad]))
