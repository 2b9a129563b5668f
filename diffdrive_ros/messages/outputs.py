"""
The base's output messages as CDR records, many at once: many ticks (replay) or many robots.

``replay`` (a whole bag), ``fleet_node`` (a whole fleet every tick) and ``base_node`` (the
fleet case N = 1, through the nodes' one output path, ``nodes.outputs``) encode the same
messages with numpy into fixed-layout records (:mod:`diffdrive_ros.bag.cdr`). The labels come from
:class:`diffdrive_ros.messages.frames.OutputFrames`
and the values from the column functions below, so the three write identical messages:
``odom`` and ``ground_truth`` carry ``header.frame_id = prefix + odom_frame_id``,
``child_frame_id = prefix + base_frame_id`` (``prefix + footprint_frame_id`` when that is
set, :attr:`~diffdrive_ros.messages.frames.OutputFrames.child_frame`), the covariance
diagonals (ground truth: zero covariance) and the pose as ``z = sin(yaw / 2), w = cos(yaw /
2)``; ``joint_states`` names the two wheel joints, left first; ``/tf`` holds the transforms
odom -> base (that same child). ROS-free.

With a world (``map_frame`` given), ``/tf`` also carries each robot's map -> odom in the same
TFMessage (right after its odom -> base), ``ground_truth`` is labelled in ``map`` (the true body
lives there), and :class:`ScanEncoder` writes the robots' ``sensor_msgs/LaserScan``.
:class:`ImuEncoder` writes their ``sensor_msgs/Imu`` (with or without a world) from
:class:`diffdrive_ros.core.imu.ImuSamples`, live and in replay alike (:func:`imu_columns`).
"""

import copy
from dataclasses import replace
from functools import cached_property
import operator
import struct
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

from diffdrive_ros.bag import cdr
from diffdrive_ros.bag.records import Records
from diffdrive_ros.core.geometry import yaw_to_quaternion
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.frames import OutputFrames
import numpy as np

ODOMETRY = 'nav_msgs/msg/Odometry'
JOINT_STATE = 'sensor_msgs/msg/JointState'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
LASER_SCAN = 'sensor_msgs/msg/LaserScan'
IMU = 'sensor_msgs/msg/Imu'


def stamp_columns(prefix: str, stamp_ns: Any) -> Dict[str, Any]:
    """Return ``{prefix + 'stamp.sec': ..., prefix + 'stamp.nanosec': ...}`` of ns times."""
    return {prefix + 'stamp.sec': stamp_ns // NS_PER_S,
            prefix + 'stamp.nanosec': stamp_ns % NS_PER_S}


def odometry_columns(stamp_ns: Any, pose: np.ndarray, v: Any, omega: Any) -> Dict[str, Any]:
    """Return the Odometry leaves of ``(n, 3)`` poses and their twists (n ticks or robots)."""
    _, _, qz, qw = yaw_to_quaternion(pose[:, 2])
    columns = stamp_columns('header.', stamp_ns)
    columns.update({
        'pose.pose.position.x': pose[:, 0], 'pose.pose.position.y': pose[:, 1],
        'pose.pose.orientation.z': qz, 'pose.pose.orientation.w': qw,
        'twist.twist.linear.x': v, 'twist.twist.angular.z': omega})
    return columns


def joint_state_columns(stamp_ns: Any, angles: np.ndarray, speeds: np.ndarray,
                        efforts: np.ndarray) -> Dict[str, Any]:
    """Return the JointState leaves of ``(n, 2)`` wheel arrays ``[left, right]``."""
    columns = stamp_columns('header.', stamp_ns)
    columns.update({'position': angles, 'velocity': speeds, 'effort': efforts})
    return columns


def transform_columns(stamp_ns: Any, pose: np.ndarray, prefix: str = '') -> Dict[str, Any]:
    """Return the TransformStamped leaves (under ``prefix``) of ``(n, 3)`` poses."""
    _, _, qz, qw = yaw_to_quaternion(pose[:, 2])
    columns = stamp_columns(prefix + 'header.', stamp_ns)
    columns.update({
        prefix + 'transform.translation.x': pose[:, 0],
        prefix + 'transform.translation.y': pose[:, 1],
        prefix + 'transform.rotation.z': qz,
        prefix + 'transform.rotation.w': qw})
    return columns


# The scalar twins of the three column functions above, for one message of one robot (the
# N = 1 fast path of FleetEncoder, :class:`OnePacker`): the same leaves, in the same order, as
# a flat tuple of Python numbers. test/messages/test_outputs.py holds their bytes equal.


def odometry_values(stamp_ns: int, pose: Sequence[float], v: float, omega: float) -> tuple:
    """Return :func:`odometry_columns`' leaves of one pose ``(x, y, yaw)``, in its order."""
    x, y, yaw = pose
    _, _, qz, qw = yaw_to_quaternion(yaw)
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return sec, nanosec, x, y, qz, qw, v, omega


def joint_state_values(stamp_ns: int, angles: Sequence[float], speeds: Sequence[float],
                       efforts: Sequence[float]) -> tuple:
    """Return :func:`joint_state_columns`' leaves of one base (``[left, right]`` each)."""
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return (sec, nanosec, *angles, *speeds, *efforts)


def transform_values(stamp_ns: int, pose: Sequence[float]) -> tuple:
    """Return :func:`transform_columns`' leaves of one pose ``(x, y, yaw)``, in its order."""
    x, y, yaw = pose
    _, _, qz, qw = yaw_to_quaternion(yaw)
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return sec, nanosec, x, y, qz, qw


class OnePacker:
    """
    Pack one message of a layout with one ``struct`` call: the N = 1 twin of its ``encode``.

    Each message a node publishes for one robot is its template with a few numbers written in
    (a stamp, a pose, a twist). :meth:`cdr.ScatterLayout.encode` writes them through a dict of
    columns, leaf by leaf; here one ``struct.Struct`` spans the whole message, the template's
    bytes between the numbers as ``s`` fields, so a message is one C call (a tenth of the
    Python a tick runs for one base). The same bytes (test/messages/test_outputs.py).

    :param layout: a layout of one message (``concat`` of one) or of one message of ``m``
        repeated parts (``repeated``: the transforms of one TFMessage).
    :param leaves: the leaves given, in the order of the values of :meth:`pack`.
    :raises ValueError: if the layout holds more than one message, or a leaf has no struct code.
    """

    def __init__(self, layout: cdr.ScatterLayout, leaves: Sequence[str]) -> None:
        """Compile the struct: the leaves' values in offset order, the template between."""
        if layout.starts.size != 2:
            raise ValueError('OnePacker: the layout holds more than one message')
        template = layout.template.tobytes()
        spots = []  # (offset, size, code, part, leaf position)
        width = 0  # values per part
        for name in leaves:
            offsets, dtype, k = layout.leaf(name)
            code = cdr.STRUCT_CODES[(dtype.kind, dtype.itemsize)]
            for part, offset in enumerate(offsets.tolist()):
                for e in range(k):
                    spots.append((offset + e * dtype.itemsize, dtype.itemsize, code, part,
                                  width + e))
            width += k
        count = len(spots)
        fmt, order, chunks, at = ['<'], [], [], 0
        for offset, size, code, part, position in sorted(spots):
            if offset < at:
                raise ValueError('OnePacker: two leaves overlap')
            if offset > at:
                fmt.append(f'{offset - at}s')
                order.append(count + len(chunks))
                chunks.append(template[at:offset])
            fmt.append(code)
            order.append(part * width + position)  # values are given part after part
            at = offset + size
        if at < len(template):
            fmt.append(f'{len(template) - at}s')
            order.append(count + len(chunks))
            chunks.append(template[at:])
        self._struct = struct.Struct(''.join(fmt))
        self._chunks = tuple(chunks)
        self._order = operator.itemgetter(*order)
        #: How many values :meth:`pack` takes.
        self.count = count

    def pack(self, values: tuple) -> bytes:
        """
        Return the message with ``values`` written in.

        :param values: each part's leaves in the order given, part after part (a flat tuple
            of :attr:`count` Python numbers).
        :raises struct.error: on a value the struct refuses (e.g. a stamp beyond int32).
        """
        return self._struct.pack(*self._order(values + self._chunks))


def odometry_layout(frames: OutputFrames, truth: bool = False,
                    frame: Optional[str] = None) -> cdr.FixedLayout:
    """Return the Odometry layout of one base (``truth``: zero covariances; ``frame``: header)."""
    pose_cov = [0.0] * 36 if truth else list(frames.pose_covariance)
    twist_cov = [0.0] * 36 if truth else list(frames.twist_covariance)
    return cdr.FixedLayout(ODOMETRY, {
        'header': {'frame_id': frame or frames.odom_frame},
        'child_frame_id': frames.child_frame,
        'pose': {'pose': {'orientation': {'w': 1.0}}, 'covariance': pose_cov},
        'twist': {'covariance': twist_cov},
    })


def joint_state_layout(frames: OutputFrames) -> cdr.FixedLayout:
    """Return the JointState layout of one base (two wheels)."""
    return cdr.FixedLayout(JOINT_STATE, {
        'name': list(frames.joints),
        'position': [0.0, 0.0], 'velocity': [0.0, 0.0], 'effort': [0.0, 0.0]})


def tf_layout(frames: Sequence[OutputFrames], map_frame: Optional[str] = None, *,
              odom: bool = True) -> cdr.FixedLayout:
    """
    Return the layout of one TFMessage holding odom -> base of each of ``frames``.

    With ``map_frame``, each robot's map -> odom follows its odom -> base (parts 2i, 2i + 1).
    ``odom`` False (``enable_odom_tf: false``, another node owns odom -> base): each robot's
    map -> odom alone (part i).
    """
    parts = []
    for f in frames:
        if odom:
            parts.append({'header': {'frame_id': f.odom_frame}, 'child_frame_id': f.child_frame,
                          'transform': {'rotation': {'w': 1.0}}})
        if map_frame is not None:
            parts.append({'header': {'frame_id': map_frame}, 'child_frame_id': f.odom_frame,
                          'transform': {'rotation': {'w': 1.0}}})
    return cdr.FixedLayout(TF_MESSAGE, {'transforms': parts})


def interleave(pose: np.ndarray, map_to_odom: np.ndarray) -> np.ndarray:
    """Return ``(2N, 3)`` rows odom -> base, map -> odom of each robot, as :func:`tf_layout`."""
    out = np.empty((2 * pose.shape[0], 3))
    out[0::2] = pose
    out[1::2] = map_to_odom
    return out


def static_tf_layout(parents: Sequence[str], children: Sequence[str]) -> cdr.FixedLayout:
    """Return the layout of one TFMessage of fixed transforms ``parents[i] -> children[i]``."""
    return cdr.FixedLayout(TF_MESSAGE, {'transforms': [{
        'header': {'frame_id': parent}, 'child_frame_id': child,
        'transform': {'rotation': {'w': 1.0}}} for parent, child in zip(parents, children)]})


def static_tf_records(parents: Sequence[str], children: Sequence[str], mount: Sequence[float],
                      stamp_ns: int) -> bytes:
    """
    Return one TFMessage of the fixed transforms ``parents[i] -> children[i]``, each ``mount``.

    :param parents: the parent frames.
    :param children: the child frames.
    :param mount: ``[x, y, yaw]`` of every child on its parent.
    :param stamp_ns: the stamp, ns.
    """
    layout = static_tf_layout(parents, children)
    pose = np.asarray(mount, dtype=float).reshape(1, 3)
    columns: Dict[str, Any] = {}
    for k in range(len(parents)):
        columns.update(transform_columns(stamp_ns, pose, f'transforms[{k}].'))
    return layout.encode_many(1, columns)[0].tobytes()


def laser_scan_layout(frame: str, scan: Any) -> cdr.FixedLayout:
    """
    Return the LaserScan layout of one robot's laser (no intensities).

    ``angle_max`` is the last beam's angle, so ``len(ranges) = round((angle_max - angle_min)
    / angle_increment) + 1``; ``scan_time`` is ``1 / rate``.

    :param frame: ``header.frame_id`` (:func:`.frames.scan_frame`).
    :param scan: the :class:`diffdrive_ros.core.world.ScanConfig`.
    """
    beams = scan.angles
    return cdr.FixedLayout(LASER_SCAN, {
        'header': {'frame_id': frame}, 'angle_min': float(beams[0]),
        'angle_max': float(beams[-1]), 'angle_increment': scan.angle_increment,
        'scan_time': 1.0 / scan.rate, 'range_min': scan.range_min,
        'range_max': scan.range_max, 'ranges': [0.0] * beams.size, 'intensities': []})


class ScanEncoder:
    """
    Encode the LaserScans of the robots scanned at one time (float32 ranges, as the message has).

    The scans are staggered (:meth:`diffdrive_ros.core.world.World.scans_due`): a tick scans a
    share of the fleet, consecutive robots. :meth:`encode` writes the messages of those robots
    only, in one vectorised pass: the templates of consecutive robots whose messages have one
    shape (the same label lengths) copied as one slice, and their ranges written as one strided
    numpy assignment (a few per tick), the stamps as one.

    :param frames: each robot's scan frame.
    :param scan: the :class:`diffdrive_ros.core.world.ScanConfig` they share.
    """

    def __init__(self, frames: Sequence[str], scan: Any) -> None:
        """Build the layouts (one shape per frame length, :class:`LabelShapes`)."""
        shapes = LabelShapes(lambda labels: laser_scan_layout(labels[0], scan))
        layouts = [shapes([f]) for f in frames]
        self.layout = cdr.ScatterLayout.concat(layouts)
        self.count = len(layouts)
        self._template = self.layout.template
        self._starts = self.layout.starts
        self._sizes = np.diff(self._starts)
        # every offset is a multiple of 4 (CDR aligns the body; each message's size is one too),
        # so the stamps and ranges are words of the buffer viewed as 32-bit values
        self._stamp = np.array([layout.leaves['header.stamp.sec'][0] for layout in layouts],
                               dtype=np.int64) // 4
        self._ranges = np.array([layout.leaves['ranges'][0] for layout in layouts],
                                dtype=np.int64) // 4
        self._beams = scan.angles
        if np.any(self._sizes % 4) or layouts[0].template[1] != 1:
            raise ValueError('ScanEncoder: a LaserScan layout is not word-aligned CDR_LE')

    def encode(self, stamp_ns: int, ranges: np.ndarray,
               robots: Optional[Sequence[int]] = None) -> List[bytes]:
        """
        Return the messages of ``robots``, as bytes to publish, in the order of ``robots``.

        :param stamp_ns: the time the scans were taken, ns.
        :param ranges: ``(M, B)`` ranges, row k robot ``robots[k]``'s.
        :param robots: the robots scanned, sorted indices (None: all, in order).
        """
        sel = np.arange(self.count) if robots is None else np.asarray(robots, dtype=np.int64)
        if sel.size == 0:
            return []
        sizes = self._sizes[sel]
        ends = np.cumsum(sizes)
        begins = ends - sizes
        # groups of consecutive robots whose messages have one shape (their labels' lengths):
        # each group's templates are one slice, its ranges one strided assignment
        where = self._ranges[sel]
        cut = np.flatnonzero((np.diff(sel) != 1) | (np.diff(sizes) != 0)
                             | (np.diff(where) != 0)) + 1
        heads = np.concatenate([[0], cut]).tolist()
        tails = np.concatenate([cut, [sel.size]]).tolist()
        starts = self._starts
        picked = sel.tolist()
        buf = np.concatenate([self._template[starts[picked[a]]:starts[picked[b - 1] + 1]]
                              for a, b in zip(heads, tails)])
        words = buf.view('<u4')
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        at = begins // 4 + self._stamp[sel]
        words[at] = np.array(sec, dtype='<i4').view('<u4')
        words[at + 1] = nanosec
        values = np.asarray(ranges, dtype='<f4').reshape(sel.size, -1).view('<u4')
        beams = self._beams.size
        for a, b, begin, size, first in zip(heads, tails, begins[heads].tolist(),
                                            sizes[heads].tolist(), where[heads].tolist()):
            block = words[begin // 4:begin // 4 + (b - a) * (size // 4)].reshape(b - a, -1)
            block[:, first:first + beams] = values[a:b]
        blob = buf.tobytes()
        return [blob[a:b] for a, b in zip(begins.tolist(), ends.tolist())]


def imu_layout(frame: str, imu: Any) -> cdr.FixedLayout:
    """
    Return the Imu layout of one robot's IMU: its frame and covariances (REP 145).

    The covariances follow from the noise (:attr:`diffdrive_ros.core.imu.ImuConfig.gyro_variance`
    and ``accel_variance`` on the diagonals). The orientation is the true yaw, exact (zero
    covariance); with ``orientation`` False it is unknown: ``orientation_covariance[0] = -1``
    (sensor_msgs/Imu's convention) and the identity quaternion (a planar body: roll and pitch
    are 0, which is what gravity removal needs).

    :param frame: ``header.frame_id`` (:func:`.frames.imu_frame`).
    :param imu: the :class:`diffdrive_ros.core.imu.ImuConfig`.
    """
    def diagonal(value: float) -> List[float]:
        return [value, 0.0, 0.0, 0.0, value, 0.0, 0.0, 0.0, value]
    return cdr.FixedLayout(IMU, {
        'header': {'frame_id': frame}, 'orientation': {'w': 1.0},
        'orientation_covariance': [0.0] * 9 if imu.orientation else [-1.0] + [0.0] * 8,
        'angular_velocity_covariance': diagonal(imu.gyro_variance),
        'linear_acceleration_covariance': diagonal(imu.accel_variance)})


def imu_columns(stamp_ns: Any, samples: Any, orientation: bool = True) -> Dict[str, Any]:
    """
    Return the Imu leaves of ``(n,)`` samples (n robots or n ticks of one robot).

    :param stamp_ns: the stamps, ns.
    :param samples: :class:`diffdrive_ros.core.imu.ImuSamples` with one leading axis.
    :param orientation: write the yaw (False: the layout's identity stays).
    """
    columns = stamp_columns('header.', stamp_ns)
    gyro, accel = samples.angular_velocity, samples.linear_acceleration
    for k, axis in enumerate('xyz'):
        columns[f'angular_velocity.{axis}'] = gyro[..., k]
        columns[f'linear_acceleration.{axis}'] = accel[..., k]
    if orientation:
        _, _, qz, qw = yaw_to_quaternion(np.asarray(samples.yaw, dtype=float))
        columns['orientation.z'] = qz
        columns['orientation.w'] = qw
    return columns


class ImuEncoder:
    """
    Encode the Imu messages of N robots for one sample time.

    :param frames: each robot's IMU frame.
    :param imu: the :class:`diffdrive_ros.core.imu.ImuConfig` they share.
    """

    def __init__(self, frames: Sequence[str], imu: Any) -> None:
        """Build the layouts (one shape per frame length, :class:`LabelShapes`)."""
        self._orientation = imu.orientation
        shapes = LabelShapes(lambda labels: imu_layout(labels[0], imu))
        self.layout = cdr.ScatterLayout.concat([shapes([f]) for f in frames])

    def encode(self, stamp_ns: int, samples: Any) -> np.ndarray:
        """Return the N messages of ``(N,)`` samples in one buffer (cut with ``pick``)."""
        return self.layout.encode(imu_columns(stamp_ns, samples, self._orientation))


class EncodedRecords(Records):
    """
    Messages of a :class:`~diffdrive_ros.bag.cdr.FixedLayout` encoded as the writer asks for them.

    The same bytes as ``layout.encode_many(count, columns)``, written straight into the chunk
    being built.

    :param layout: the fixed layout (template and leaf offsets).
    :param count: number of messages.
    :param columns: leaf path -> ``(count,)`` or ``(count, k)`` array (every leaf given is
        a path of ``layout``).
    """

    def __init__(self, layout: cdr.FixedLayout, count: int,
                 columns: Mapping[str, np.ndarray]) -> None:
        """Keep the columns."""
        super().__init__(count, layout.size)
        self._template = np.frombuffer(layout.template, dtype=np.uint8)
        self._columns = []
        for path, column in columns.items():
            offset, dtype, k = layout.leaves[path]
            value = np.asarray(column).reshape(count, k)
            self._columns.append((offset, np.dtype(dtype), k, value))

    def fill(self, rows: slice, out: np.ndarray) -> None:
        """Write the template, then each column, for messages ``rows``."""
        out[...] = self._template
        for offset, dtype, k, value in self._columns:
            out[:, offset:offset + dtype.itemsize * k].view(dtype)[...] = value[rows]


class MessageEncoder:
    """
    Encode one base's output messages for many ticks at once (replay).

    :param params: the base parameters.
    :param namespace: the node namespace the frame prefix falls back to.
    :param map_frame: with a world, as :class:`FleetEncoder`'s (map -> odom in the TFMessage,
        ground truth in ``map``); ``None``: no world.
    :param map_tf: with a world, put map -> odom in the TFMessage (``enable_map_tf``).
    """

    def __init__(self, params: Mapping[str, Any], namespace: str = '/',
                 map_frame: Optional[str] = None, map_tf: bool = True) -> None:
        """Build the fixed layouts."""
        frames = OutputFrames.from_params(params, namespace)
        self.frames = frames
        self.odom_frame = frames.odom_frame
        self.base_frame = frames.child_frame
        self.map_frame = map_frame
        #: The map frame of the TFMessage's map -> odom (None: not published).
        self.tf_map_frame = map_frame if map_tf else None
        self.odom = odometry_layout(frames)
        self.truth = odometry_layout(frames, truth=True, frame=map_frame)
        self.joints = joint_state_layout(frames)
        self.tf = tf_layout([frames], self.tf_map_frame)

    @staticmethod
    def _records(layout: cdr.FixedLayout, count: int, columns: Dict[str, np.ndarray],
                 lazy: bool) -> Any:
        if lazy:
            return EncodedRecords(layout, count, columns)
        return layout.encode_many(count, columns)

    def odometry(self, stamp_ns: np.ndarray, pose: np.ndarray, v: np.ndarray,
                 omega: np.ndarray, truth: bool = False, lazy: bool = False) -> Any:
        """
        Return ``(n, size)`` Odometry records (``truth``: the ground-truth layout).

        ``lazy``: as :class:`EncodedRecords`, encoded when the writer copies them.
        """
        return self._records(self.truth if truth else self.odom, len(stamp_ns),
                             odometry_columns(stamp_ns, pose, v, omega), lazy)

    def joint_states(self, stamp_ns: np.ndarray, angles: np.ndarray, speeds: np.ndarray,
                     efforts: np.ndarray, lazy: bool = False) -> Any:
        """Return ``(n, size)`` JointState records (wheels ``[left, right]``; ``lazy``: idem)."""
        return self._records(self.joints, len(stamp_ns),
                             joint_state_columns(stamp_ns, angles, speeds, efforts), lazy)

    def transforms(self, stamp_ns: np.ndarray, pose: np.ndarray, lazy: bool = False,
                   map_to_odom: Optional[np.ndarray] = None) -> Any:
        """
        Return ``(n, size)`` TFMessage records with the transform odom -> base (``lazy``).

        With a ``map_frame`` (and ``map_tf``), ``map_to_odom`` ``(n, 3)`` is the second
        transform of each.
        """
        columns = transform_columns(stamp_ns, pose, 'transforms[0].')
        if self.tf_map_frame is not None:
            columns.update(transform_columns(stamp_ns, map_to_odom, 'transforms[1].'))
        return self._records(self.tf, len(stamp_ns), columns, lazy)


class LabelShapes:
    """
    The layouts of one message type for many robots, each laid out once per shape of labels.

    Robots' messages differ in their labels (frame ids, joint names) only; two robots whose
    labels have the same byte lengths share every offset, and their templates differ in the
    label bytes alone. ``build(labels)`` is laid out once per shape, twice in fact (with
    every label ``'a' * n`` and ``'b' * n``: the bytes that differ are the labels' bytes, in
    the order given), and each robot's template is that shape's with its own labels written
    in: the same bytes as ``build(labels)``, at a fraction of the cost for a fleet.

    :param build: lays the message out for labels given in the order they are encoded.
    """

    def __init__(self, build: Callable[[Sequence[str]], cdr.FixedLayout]) -> None:
        """Keep the builder."""
        self._build = build
        self._shapes: Dict[tuple, Any] = {}

    def __call__(self, labels: Sequence[str]) -> cdr.FixedLayout:
        """Return the layout of ``labels`` (as ``build(labels)``)."""
        raw = [label.encode('utf-8') for label in labels]
        key = tuple(len(data) for data in raw)
        shape = self._shapes.get(key)
        if shape is None:
            a, b = (self._build([char * n for n in key]) for char in 'ab')
            where = np.flatnonzero(np.frombuffer(a.template, dtype=np.uint8)
                                   != np.frombuffer(b.template, dtype=np.uint8))
            shape = self._shapes[key] = (a, where)
        layout, where = shape
        if where.size != sum(key):
            raise ValueError('LabelShapes: the labels are not those the layout holds, in order')
        template = np.frombuffer(layout.template, dtype=np.uint8).copy()
        template[where] = np.frombuffer(b''.join(raw), dtype=np.uint8)
        out = copy.copy(layout)
        out.template = template.tobytes()
        return out


class FleetEncoder:
    """
    Encode the outputs of N robots for one tick: N Odometry, N JointState, the transforms.

    The transforms are one TFMessage holding every robot (one tree), or N TFMessages of one
    transform each (:meth:`robot_transforms`, a tree per robot).

    Robot i is labelled as ``base_node`` in the namespace ``namespaces[i]`` labels itself. Each
    method returns one buffer; :meth:`split` cuts it into the N messages (bytes to publish).

    :param params: the base parameters every robot shares.
    :param namespaces: each robot's full namespace, e.g. ``/site1/robot7``.
    :param map_frame: with a world, the map frame: ``/tf`` carries map -> odom too and
        ``ground_truth`` is labelled in it; ``None``: no world.
    :param map_tf: with a world, put map -> odom on ``/tf`` (``enable_map_tf``); False:
        AMCL owns it, ``ground_truth`` is still labelled in the map.
    """

    def __init__(self, params: Mapping[str, Any], namespaces: Sequence[str],
                 map_frame: Optional[str] = None, map_tf: bool = True) -> None:
        """Build the layouts of every robot's odom and joint_states (the others when used)."""
        frames = [OutputFrames.from_params(params, ns) for ns in namespaces]
        self.frames = frames
        self.count = len(frames)
        self.map_frame = map_frame
        #: The map frame of map -> odom on ``/tf`` (None: not published).
        self.tf_map_frame = map_frame if map_tf else None
        # Each robot's labels in the order its message holds them (see LabelShapes).
        odom = LabelShapes(lambda labels: odometry_layout(self._relabel(*labels)))
        self.odom = cdr.ScatterLayout.concat([odom([f.odom_frame, f.child_frame])
                                              for f in frames])
        first = frames[0]
        joints = LabelShapes(lambda labels: joint_state_layout(replace(first,
                                                                       joints=tuple(labels))))
        self.joints = cdr.ScatterLayout.concat([joints(list(f.joints)) for f in frames])
        self._packers: Dict[str, OnePacker] = {}  # N = 1: each layout's, on first use

    def _relabel(self, odom: str, child: str) -> OutputFrames:
        return replace(self.frames[0], odom_frame=odom, base_frame=child, footprint_frame='')

    # The layouts a fleet may never use (ground truth has subscribers only now and then; one of
    # tf and robot_tf is in use) are laid out on first use: a tenth of a second for 1000.

    @cached_property
    def truth(self) -> cdr.ScatterLayout:
        """Return the ground-truth Odometry layout of every robot (labelled in the map)."""
        truth = LabelShapes(lambda labels: odometry_layout(self._relabel(*labels), truth=True))
        return cdr.ScatterLayout.concat([truth([self.map_frame or f.odom_frame, f.child_frame])
                                         for f in self.frames])

    @cached_property
    def tf(self) -> cdr.ScatterLayout:
        """Return the layout of the one TFMessage holding every robot's transforms."""
        parts = len(self.frames) * (1 if self.tf_map_frame is None else 2)
        return cdr.ScatterLayout.repeated(tf_layout(self.frames, self.tf_map_frame),
                                          'transforms[{}].', parts)

    @cached_property
    def map_tf(self) -> cdr.ScatterLayout:
        """Return the layout of the one TFMessage of every robot's map -> odom alone."""
        return cdr.ScatterLayout.repeated(tf_layout(self.frames, self.tf_map_frame, odom=False),
                                          'transforms[{}].', len(self.frames))

    @cached_property
    def robot_tf(self) -> cdr.ScatterLayout:
        """Return the layout of N TFMessages, robot i's transforms in the i-th."""
        # with a map: odom -> base, then map -> odom (the map frame is the same for all)
        map_frame = self.tf_map_frame
        robot_tf = LabelShapes(lambda labels: tf_layout([self._relabel(*labels[:2])],
                                                        map_frame))
        return cdr.ScatterLayout.concat([
            robot_tf([f.odom_frame, f.child_frame] + ([f.odom_frame] if map_frame else []))
            for f in self.frames])

    @cached_property
    def robot_map_tf(self) -> cdr.ScatterLayout:
        """Return the layout of N TFMessages, robot i's map -> odom alone in the i-th."""
        map_frame = self.tf_map_frame
        robot_tf = LabelShapes(lambda labels: tf_layout([self._relabel(labels[0], '')],
                                                        map_frame, odom=False))
        return cdr.ScatterLayout.concat([robot_tf([f.odom_frame]) for f in self.frames])

    @property
    def map_to_odom(self) -> bool:
        """Return whether the transforms carry map -> odom (a world, ``enable_map_tf``)."""
        return self.tf_map_frame is not None

    @staticmethod
    def split(layout: cdr.ScatterLayout, buf: np.ndarray) -> List[bytes]:
        """Return the messages of a buffer that ``layout`` encoded, as bytes."""
        blob = buf.tobytes()
        bounds = layout.starts.tolist()
        return [blob[a:b] for a, b in zip(bounds[:-1], bounds[1:])]

    @staticmethod
    def pick(layout: cdr.ScatterLayout, buf: np.ndarray, which: Sequence[int]) -> List[bytes]:
        """Return messages ``which`` of a buffer that ``layout`` encoded, as bytes (in order)."""
        blob = buf.tobytes()
        starts = layout.starts
        return [blob[starts[i]:starts[i + 1]] for i in which]

    def odometry(self, stamp_ns: int, pose: np.ndarray, v: np.ndarray, omega: np.ndarray,
                 truth: bool = False) -> np.ndarray:
        """Return the N Odometry messages of one tick (``truth``: ground-truth labels)."""
        return (self.truth if truth else self.odom).encode(
            odometry_columns(stamp_ns, pose, v, omega))

    def joint_states(self, stamp_ns: int, angles: np.ndarray, speeds: np.ndarray,
                     efforts: np.ndarray) -> np.ndarray:
        """Return the N JointState messages of one tick."""
        return self.joints.encode(joint_state_columns(stamp_ns, angles, speeds, efforts))

    def transforms(self, stamp_ns: int, pose: np.ndarray,
                   map_to_odom: Optional[np.ndarray] = None, odom: bool = True) -> bytes:
        """
        Return one TFMessage with every robot's odom -> base (and map -> odom, a world).

        ``odom`` False: map -> odom alone (``enable_odom_tf: false``, with a world).
        """
        if not odom:
            return self.map_tf.encode(transform_columns(stamp_ns, map_to_odom)).tobytes()
        if self.tf_map_frame is not None:
            pose = interleave(pose, map_to_odom)
        return self.tf.encode(transform_columns(stamp_ns, pose)).tobytes()

    def transforms_of(self, which: Sequence[int], stamp_ns: int, pose: np.ndarray,
                      map_to_odom: Optional[np.ndarray] = None, odom: bool = True) -> bytes:
        """
        Return one TFMessage with the transforms of robots ``which`` only (of the N rows).

        For a tick where some robots' outputs are not finite; laid out anew at each call.
        ``odom`` False: their map -> odom alone.
        """
        keep = np.asarray(which, dtype=np.intp)
        layout = tf_layout([self.frames[i] for i in keep.tolist()], self.tf_map_frame,
                           odom=odom)
        rows = map_to_odom[keep] if not odom else pose[keep] if self.tf_map_frame is None \
            else interleave(pose[keep], map_to_odom[keep])
        columns = {}
        for k in range(rows.shape[0]):
            columns.update(transform_columns(stamp_ns, rows[k:k + 1], f'transforms[{k}].'))
        return layout.encode_many(1, columns)[0].tobytes()

    def robot_transforms(self, stamp_ns: int, pose: np.ndarray,
                         map_to_odom: Optional[np.ndarray] = None,
                         odom: bool = True) -> np.ndarray:
        """
        Return N TFMessages, robot i's odom -> base in the i-th (cut with :meth:`split`).

        ``odom`` False: robot i's map -> odom alone (cut with :attr:`robot_map_tf`).
        """
        if not odom:
            return self.robot_map_tf.encode(transform_columns(stamp_ns, map_to_odom,
                                                              'transforms[0].'))
        columns = transform_columns(stamp_ns, pose, 'transforms[0].')
        if self.tf_map_frame is not None:
            columns.update(transform_columns(stamp_ns, map_to_odom, 'transforms[1].'))
        return self.robot_tf.encode(columns)

    # -- one robot (``base_node``, N = 1): the same messages, each one struct call ------------

    def _packer(self, name: str) -> OnePacker:
        """Return the :class:`OnePacker` of layout ``name`` (built on first use; N = 1)."""
        packer = self._packers.get(name)
        if packer is None:
            if self.count != 1:
                raise ValueError(f'FleetEncoder: {self.count} robots, the scalar path is N = 1')
            one = np.zeros((1, 3))
            if name in ('odom', 'truth'):
                leaves = list(odometry_columns(0, one, one[:, 0], one[:, 0]))
            elif name == 'joints':
                leaves = list(joint_state_columns(0, one[:, :2], one[:, :2], one[:, :2]))
            elif name in ('tf', 'map_tf'):  # the parts of one TFMessage, part after part
                leaves = list(transform_columns(0, one))
            else:  # robot_tf, robot_map_tf: transforms[0] (and [1]) of the one TFMessage
                parts = 2 if name == 'robot_tf' and self.tf_map_frame is not None else 1
                leaves = [leaf for k in range(parts)
                          for leaf in transform_columns(0, one, f'transforms[{k}].')]
            packer = self._packers[name] = OnePacker(getattr(self, name), leaves)
        return packer

    def odometry_one(self, stamp_ns: int, pose: Sequence[float], v: float, omega: float,
                     truth: bool = False) -> bytes:
        """
        Return the one robot's Odometry: :meth:`odometry`'s bytes for N = 1, one struct call.

        :param stamp_ns: the stamp, ns.
        :param pose: ``(x, y, yaw)``, Python floats.
        :param v: the linear velocity.
        :param omega: the angular velocity.
        :param truth: the ground-truth labels.
        """
        packer = self._packer('truth' if truth else 'odom')  # (ValueError: N > 1)
        try:
            return packer.pack(odometry_values(stamp_ns, pose, v, omega))
        except (struct.error, OverflowError, TypeError, ValueError):  # numpy's bytes then
            # (ValueError: math.sin of a yaw of +-inf, where np.sin gives NaN)
            return self.odometry(stamp_ns, np.array([pose], dtype=float), np.array([v]),
                                 np.array([omega]), truth).tobytes()

    def joint_states_one(self, stamp_ns: int, angles: Sequence[float], speeds: Sequence[float],
                         efforts: Sequence[float]) -> bytes:
        """Return the one robot's JointState: :meth:`joint_states`' bytes for N = 1."""
        try:
            return self._packer('joints').pack(
                joint_state_values(stamp_ns, angles, speeds, efforts))
        except (struct.error, OverflowError, TypeError):
            return self.joint_states(stamp_ns, np.array([angles], dtype=float),
                                     np.array([speeds], dtype=float),
                                     np.array([efforts], dtype=float)).tobytes()

    def transforms_one(self, stamp_ns: int, pose: Sequence[float],
                       map_to_odom: Optional[Sequence[float]] = None, odom: bool = True,
                       per_robot: bool = False) -> bytes:
        """
        Return the one robot's TFMessage: the bytes of :meth:`transforms` for N = 1.

        ``per_robot``: those of :meth:`robot_transforms` (``tf_topic: tf``), which for one
        robot are the same message, laid out by its own layout.

        :param stamp_ns: the stamp, ns.
        :param pose: odom -> base ``(x, y, yaw)``.
        :param map_to_odom: with a world, map -> odom ``(x, y, yaw)``.
        :param odom: False: map -> odom alone (``enable_odom_tf: false``).
        :param per_robot: the layout of :meth:`robot_transforms`.
        """
        if not odom:
            name = 'robot_map_tf' if per_robot else 'map_tf'
        else:
            name = 'robot_tf' if per_robot else 'tf'
        packer = self._packer(name)  # (ValueError: N > 1)
        try:
            if not odom:
                values = transform_values(stamp_ns, map_to_odom)
            elif self.tf_map_frame is not None:
                values = transform_values(stamp_ns, pose) + transform_values(stamp_ns,
                                                                             map_to_odom)
            else:
                values = transform_values(stamp_ns, pose)
            return packer.pack(values)
        except (struct.error, OverflowError, TypeError, ValueError):
            rows = np.array([pose], dtype=float)
            other = None if map_to_odom is None else np.array([map_to_odom], dtype=float)
            if per_robot:
                return self.robot_transforms(stamp_ns, rows, other, odom).tobytes()
            return self.transforms(stamp_ns, rows, other, odom)
