"""
``sensor_msgs/LaserScan`` records read with numpy: raw CDR bytes in, stamp, beams and ranges out.

A node that takes scans raw (:mod:`diffdrive_ros.nodes.wander_node`) reads each record here,
with no message object. The layout is plain CDR (XCDR1) of either byte order, as rclpy writes
it: the encapsulation header (4 bytes), ``header.stamp`` (int32 sec, uint32 nanosec),
``header.frame_id`` (uint32 length with the NUL, the characters), padding to 4, seven float32
(``angle_min``, ``angle_max``, ``angle_increment``, ``time_increment``, ``scan_time``,
``range_min``, ``range_max``), then ``ranges`` and ``intensities`` as uint32 counts and float32
values.
"""

from typing import NamedTuple

import numpy as np

_LE, _BE = 1, 0  # the second byte of the encapsulation header: CDR_LE, CDR_BE


class ScanRecord(NamedTuple):
    """
    One LaserScan's fields that a controller needs.

    :param stamp_ns: ``header.stamp`` in ns.
    :param frame_id: ``header.frame_id``.
    :param angle_min: the first beam's angle, rad.
    :param angle_increment: the angle between beams, rad.
    :param range_min: shortest valid range, m.
    :param range_max: longest valid range, m.
    :param ranges: ``(B,)`` float64 ranges, m.
    """

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray

    @property
    def angles(self) -> np.ndarray:
        """Return the ``(B,)`` beam angles, ``angle_min + k angle_increment``."""
        return self.angle_min + self.angle_increment * np.arange(self.ranges.size)


def decode_scan(data: bytes) -> ScanRecord:
    """
    Decode one raw LaserScan record.

    :param data: the CDR bytes, as a raw subscription or a bag gives them.
    :returns: the record's fields.
    :raises ValueError: naming what is wrong: no CDR header, an encapsulation other than
        plain CDR, or a record shorter than its own counts say.
    """
    buf = memoryview(data)
    if len(buf) < 4 or buf[0] != 0 or buf[1] not in (_LE, _BE):
        raise ValueError('a LaserScan record is not plain CDR (no CDR_LE or CDR_BE header)')
    order = '<' if buf[1] == _LE else '>'
    body = np.frombuffer(buf, dtype=np.uint8, offset=4)
    u32, i32, f32 = np.dtype(order + 'u4'), np.dtype(order + 'i4'), np.dtype(order + 'f4')

    def need(end: int) -> None:
        if end > body.size:
            raise ValueError(f'a LaserScan record is too short ({len(buf)} bytes)')

    need(12)
    sec = int(body[0:4].view(i32)[0])
    nanosec = int(body[4:8].view(u32)[0])
    length = int(body[8:12].view(u32)[0])
    need(12 + length)
    frame_id = bytes(body[12:12 + max(length - 1, 0)]).decode('utf-8', 'replace')
    pos = (12 + length + 3) & ~3
    need(pos + 32)
    floats = body[pos:pos + 28].view(f32).astype(float)
    count = int(body[pos + 28:pos + 32].view(u32)[0])
    pos += 32
    need(pos + 4 * count)
    ranges = body[pos:pos + 4 * count].view(f32).astype(float)
    return ScanRecord(sec * 1_000_000_000 + nanosec, frame_id, float(floats[0]),
                      float(floats[2]), float(floats[5]), float(floats[6]), ranges)
