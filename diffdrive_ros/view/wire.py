"""
The few CDR fields the view reads, and the ``nav_msgs/msg/Path`` it writes, with ``struct`` only.

The view turns ``joint_states`` into wheel transforms and ``odom`` into tracks for every robot of
a fleet, thousands of messages a second: a full rclpy ``deserialize_message`` (and a Path of 1200
poses built as Python messages and serialised) cost hundreds of microseconds each, which starved
the fleet beside it. These read only the stamp, the joint positions and the pose, at the offsets
the XCDR1 rules give (alignment counted from after the 4-byte encapsulation header, either byte
order), and write a Path from the poses' CDR pieces, each encoded once when the pose is taken.
Truncated or malformed bytes raise :class:`WireError`, and so does content the view will not
keep: a frame id or joint name longer than ``MAX_NAME_BYTES``, more than ``MAX_JOINTS`` joints,
a pose or joint position that is not finite (tf2's ``BufferCore::setTransform`` refuses those
too). Every stamp written goes through :func:`stamp_fields`, so a stamp read as
``sec = 2**31 - 1, nanosec = 2**32 - 1`` is written as the latest time a
``builtin_interfaces/Time`` holds, never one that ``struct`` cannot pack. ROS-free.
"""

import math
import struct
from typing import Dict, Sequence, Tuple

from diffdrive_ros.core.units import NS_PER_S, STAMP_MAX_NS, STAMP_MIN_NS

Pose = Tuple[float, float, float, float, float, float, float]  # x y z, qx qy qz qw
#: The longest frame id or joint name the view keeps, bytes: a track holds its frame id once per
#: pose (``PATH_POSES``), so one Odometry with a 200 KB frame id would cost 240 MB.
MAX_NAME_BYTES = 256
#: The most joints of one ``JointState`` the view reads (a robot model has a few).
MAX_JOINTS = 256


def stamp_fields(stamp_ns: int) -> Tuple[int, int]:
    """
    Return ``(sec, nanosec)`` of a stamp, clamped to what ``builtin_interfaces/Time`` holds.

    A stamp read from a message is ``sec * 1e9 + nanosec`` whatever ``nanosec`` was (4294967295
    carries into the seconds); written back, ``nanosec`` is below 1e9 and ``sec`` an int32.

    :param stamp_ns: the stamp, ns.
    """
    return divmod(min(max(int(stamp_ns), STAMP_MIN_NS), STAMP_MAX_NS), NS_PER_S)


class WireError(ValueError):
    """Bytes that are not the expected message."""


class _Reader:
    """A cursor over one CDR payload."""

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[1] not in (0, 1):
            raise WireError('no CDR encapsulation header')
        self.data = data
        self.order = '<' if data[1] == 1 else '>'
        self.pos = 4

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def unpack(self, fmt: str, size: int, align: int) -> tuple:
        self.align(align)
        try:
            out = struct.unpack_from(self.order + fmt, self.data, self.pos)
        except struct.error as err:
            raise WireError(f'truncated: {err}') from err
        self.pos += size
        return out

    def string(self, keep: bool = True) -> bytes:
        """Return the next string's bytes (b'' if not ``keep``), at most ``MAX_NAME_BYTES``."""
        (length,) = self.unpack('I', 4, 4)
        end = self.pos + length
        if length < 1 or end > len(self.data):
            raise WireError('bad string length')
        if keep and length - 1 > MAX_NAME_BYTES:
            raise WireError(f'a name of {length - 1} bytes (more than {MAX_NAME_BYTES})')
        text = self.data[self.pos:end - 1] if keep else b''
        self.pos = end
        return text

    def stamp(self) -> int:
        sec, nanosec = self.unpack('iI', 8, 4)
        return sec * 1_000_000_000 + nanosec


_LE_STAMP = struct.Struct('<iI')


def stamp_ns(data: bytes) -> int:
    """Return the header stamp, ns, of a message that starts with a ``std_msgs/Header``."""
    if len(data) >= 12 and data[1] == 1:  # little-endian, the usual: no reader (every message)
        sec, nanosec = _LE_STAMP.unpack_from(data, 4)
        return sec * 1_000_000_000 + nanosec
    return _Reader(data).stamp()


def joint_positions(data: bytes) -> Tuple[int, Dict[str, float]]:
    """Return the stamp (ns) and name -> position of a ``sensor_msgs/msg/JointState``."""
    r = _Reader(data)
    stamp = r.stamp()
    r.string(keep=False)  # frame_id
    (count,) = r.unpack('I', 4, 4)
    if count > MAX_JOINTS:
        raise WireError(f'{count} joint names (more than {MAX_JOINTS})')
    names = [r.string().decode('utf-8', 'replace') for _ in range(count)]
    (npos,) = r.unpack('I', 4, 4)
    if npos > MAX_JOINTS:
        raise WireError(f'{npos} joint positions (more than {MAX_JOINTS})')
    positions = r.unpack(f'{npos}d', 8 * npos, 8) if npos else ()
    if not all(map(math.isfinite, positions)):
        raise WireError('a joint position that is not finite')
    return stamp, dict(zip(names, positions))


def odometry_pose(data: bytes) -> Tuple[int, bytes, Pose]:
    """Return the stamp (ns), header frame id and pose of a ``nav_msgs/msg/Odometry``."""
    r = _Reader(data)
    stamp = r.stamp()
    frame = r.string()
    r.string(keep=False)  # child_frame_id
    pose = r.unpack('7d', 56, 8)
    if not all(map(math.isfinite, pose)):
        raise WireError('a pose that is not finite')
    return stamp, frame, pose


def _string(text: bytes) -> bytes:
    return struct.pack('<I', len(text) + 1) + text + b'\0'


def pose_stamped(stamp: int, frame: bytes, pose: Sequence[float]) -> bytes:
    """Return one ``geometry_msgs/msg/PoseStamped``, little-endian CDR, for an 8-aligned start."""
    head = struct.pack('<iI', *stamp_fields(stamp)) + _string(frame)
    pad = -len(head) % 8
    return head + bytes(pad) + struct.pack('<7d', *pose)


class PathBuffer:
    """
    A ``nav_msgs/msg/Path`` in one frame, its last ``capacity`` poses kept as CDR in a ring.

    Each pose is encoded once, when appended, for a start 8-aligned in the payload; every pose
    after the first of a Path starts so (a pose ends with its doubles), and all have one size, so
    :meth:`encode` copies the ring whole, and pads the first pose again when the Path's header
    puts it 4 bytes off.

    :param frame: the frame id of the Path and its poses, at most ``MAX_NAME_BYTES``.
    :param capacity: how many poses it keeps (the oldest go first).
    :raises WireError: for a longer frame id.
    """

    def __init__(self, frame: bytes, capacity: int) -> None:
        """Lay out the Path's header and the poses for ``frame``."""
        if len(frame) > MAX_NAME_BYTES:
            raise WireError(f'a frame id of {len(frame)} bytes (more than {MAX_NAME_BYTES})')
        self.frame = frame
        self.capacity = capacity
        self._pose_head = 8 + len(_string(frame))  # a pose's stamp and frame id
        self._count_at = self._pose_head + (-self._pose_head % 4)
        self._first_pad = -(self._count_at + 4 + self._pose_head) % 8
        self._size = len(pose_stamped(0, frame, (0.0,) * 7))
        self._ring = bytearray(capacity * self._size)
        self._start = 0
        self._count = 0

    def __len__(self) -> int:
        """Return how many poses it holds."""
        return self._count

    def clear(self) -> None:
        """Drop every pose."""
        self._start = self._count = 0

    def append(self, stamp: int, pose: Sequence[float]) -> None:
        """Add one pose (``x y z qx qy qz qw``) stamped ``stamp`` ns; the oldest goes if full."""
        at = (self._start + self._count) % self.capacity
        if self._count == self.capacity:
            self._start = (self._start + 1) % self.capacity
        else:
            self._count += 1
        self._ring[at * self._size:(at + 1) * self._size] = pose_stamped(stamp, self.frame, pose)

    def encode(self, stamp: int) -> bytes:
        """Return the Path's CDR, its header stamped ``stamp`` ns, little-endian."""
        head = bytearray(b'\x00\x01\x00\x00')
        head += struct.pack('<iI', *stamp_fields(stamp))
        head += _string(self.frame)
        head += bytes(self._count_at + 4 - len(head)) + struct.pack('<I', self._count)
        if not self._count:
            return bytes(head)
        size, first, end = self._size, self._start * self._size, self._start + self._count
        if end <= self.capacity:
            body = self._ring[first:end * size]
        else:
            body = self._ring[first:] + self._ring[:(end - self.capacity) * size]
        if self._first_pad != -self._pose_head % 8:
            head += body[:self._pose_head] + bytes(self._first_pad) + body[size - 56:size]
            del body[:size]
        return bytes(head + body)
