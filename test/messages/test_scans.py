"""Tests of messages/scans.py: raw LaserScan records read with numpy, as rclpy writes them."""

import math
import struct

from diffdrive_ros.messages.scans import decode_scan
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import LaserScan


def _message(frame_id: str = 'robot1/base_scan', count: int = 7) -> LaserScan:
    msg = LaserScan()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    msg.header.frame_id = frame_id
    msg.angle_min, msg.angle_max, msg.angle_increment = -1.5, 1.5, 0.5
    msg.range_min, msg.range_max = 0.1, 8.0
    msg.ranges = [0.5, math.inf, -math.inf, 3.25, 7.0, math.nan, 1.0][:count]
    msg.intensities = [1.0] * count
    return msg


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'robot1/base_scan'])
def test_little_endian_records_from_rclpy(frame_id: str) -> None:
    """Every field the controller reads equals the message's, for each string padding."""
    msg = _message(frame_id)
    scan = decode_scan(serialize_message(msg))
    assert scan.stamp_ns == 12 * 1_000_000_000 + 345 and scan.frame_id == frame_id
    assert (scan.angle_min, scan.angle_increment) == (-1.5, 0.5)
    assert scan.range_min == pytest.approx(0.1, rel=1e-7) and scan.range_max == 8.0
    np.testing.assert_array_equal(scan.ranges, np.array(msg.ranges, dtype=np.float32))
    np.testing.assert_allclose(scan.angles, -1.5 + 0.5 * np.arange(7))


def _big_endian(msg: LaserScan) -> bytes:
    """Write the same message in CDR_BE, by hand."""
    name = msg.header.frame_id.encode() + b'\0'
    body = struct.pack('>iiI', msg.header.stamp.sec, msg.header.stamp.nanosec, len(name)) + name
    body += b'\0' * (-len(body) % 4)
    body += struct.pack('>7f', msg.angle_min, msg.angle_max, msg.angle_increment,
                        msg.time_increment, msg.scan_time, msg.range_min, msg.range_max)
    body += struct.pack(f'>I{len(msg.ranges)}f', len(msg.ranges), *msg.ranges)
    body += struct.pack(f'>I{len(msg.intensities)}f', len(msg.intensities), *msg.intensities)
    return b'\x00\x00\x00\x00' + body


def test_big_endian_records() -> None:
    """Plain CDR big-endian reads the same."""
    msg = _message()
    little, big = decode_scan(serialize_message(msg)), decode_scan(_big_endian(msg))
    assert little.stamp_ns == big.stamp_ns and little.frame_id == big.frame_id
    np.testing.assert_array_equal(little.ranges, big.ranges)
    assert little.range_max == big.range_max


@pytest.mark.parametrize('cut,words', [
    (b'', 'not plain CDR'), (b'\x00\x07\x00\x00' + bytes(40), 'not plain CDR'),
    (None, 'too short')])
def test_unreadable_records_are_refused_in_one_line(cut: bytes, words: str) -> None:
    """No header, another encapsulation, or fewer bytes than the counts say: ValueError."""
    data = serialize_message(_message())[:-40] if cut is None else cut
    with pytest.raises(ValueError, match=words):
        decode_scan(data)
