"""
The output bag of a replay: its topics and the one slab writer, for one robot or N.

Per robot, in its namespace (``/`` for one robot replayed as ``base_node``), what the node
publishes, labelled as the node labels it (frames with the resolved prefix, covariance
diagonals, joint names, :class:`diffdrive_ros.messages.outputs.MessageEncoder`):

=====================  =========================  ==========================================
topic                  type                       when
=====================  =========================  ==========================================
``<ns>/odom``          nav_msgs/Odometry          every tick
``<ns>/joint_states``  sensor_msgs/JointState     every tick
``<ns>/ground_truth``  nav_msgs/Odometry          when the body can differ from the odometry
                                                  (:func:`.timeline.realism_on`), or always
                                                  with ``--ground-truth``
the command topic      as recorded                the input commands, copied byte for byte
``/tf``                tf2_msgs/TFMessage         every tick, when ``enable_odom_tf`` (or a
                                                  map's map -> odom): one message with every
                                                  robot's transforms
``/tf_static``         tf2_msgs/TFMessage         one message at the first tick (latched):
                                                  every robot's base_footprint -> base_link
                                                  (``footprint_frame_id``), base -> the IMU
                                                  frame (the IMU), base -> the scan frame
                                                  at ``scan.mount`` (a map)
``<ns>/scan``          sensor_msgs/LaserScan      with a map (``replay --map``), at the ticks
                                                  the node scans at (:mod:`.world`)
``<ns>/imu``           sensor_msgs/Imu            with ``imu.rate`` > 0, at the ticks the node
                                                  samples at (:func:`diffdrive_ros.core.imu.
                                                  imu_series`, the live IMU's core), in
                                                  ``imu.frame_id``
=====================  =========================  ==========================================

With a map the outputs are labelled as a node with a world labels them: ``/tf`` carries each
robot's map -> odom after its odom -> base (the identity: a bag's replay has no
``initialpose``; none with ``enable_map_tf: false``, alone with ``enable_odom_tf: false``),
``ground_truth`` is in ``map``, and
the scans are in each robot's ``base_scan`` frame
(:func:`diffdrive_ros.messages.frames.scan_frame`).

Messages are stamped (header and ``log_time``) with the tick time in nanoseconds. The outputs
are encoded into fixed-layout records (their strings never change) and written in bulk chunks,
:data:`SLAB_TICKS` ticks at a time; each slab carries the commands received up to its last tick
(after the previous slab's), so every command is copied once, whatever the slab size. The output
is written under a temporary name and renamed when complete.
"""

from pathlib import Path
import sys
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.bag import schema as schema_mod
from diffdrive_ros.bag.errors import BagError
from diffdrive_ros.bag.reader import RawBatch
from diffdrive_ros.bag.writer import BagWriter, COMPRESSIONS
from diffdrive_ros.core.world import World
from diffdrive_ros.messages.frames import imu_frame, MAP_FRAME, scan_frame
from diffdrive_ros.messages.outputs import EncodedRecords, IMU, imu_columns, imu_layout
from diffdrive_ros.messages.outputs import LASER_SCAN, laser_scan_layout
from diffdrive_ros.messages.outputs import MessageEncoder, stamp_columns, static_tf_layout
from diffdrive_ros.messages.outputs import tf_layout
from diffdrive_ros.messages.outputs import transform_columns
from diffdrive_ros.replay.commands import ReplayError
from diffdrive_ros.replay.timeline import Robot
import numpy as np

#: Ticks encoded and written at once (each output array stays well under 32 MB).
SLAB_TICKS = 16384
_KEYS = ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts')
_TRUTH_KEYS = ('true_pose', 'true_v', 'true_omega')
_ODOMETRY = 'nav_msgs/msg/Odometry'


class Progress:
    """
    A one-line progress bar on stderr.

    :param prog: the program name it starts with.
    :param total: the ticks to write.
    :param enabled: draw it (False: do nothing).
    """

    def __init__(self, prog: str, total: int, enabled: bool) -> None:
        """Start the clock."""
        self.prog = prog
        self.total = max(1, total)
        self.enabled = enabled
        self._last = -1.0
        self._start = time.monotonic()

    def update(self, done: int, what: str) -> None:
        """Draw the bar at ``done`` ticks (at most ten times a second)."""
        if not self.enabled:
            return
        frac = min(1.0, done / self.total)
        now = time.monotonic()
        if frac < 1.0 and now - self._last < 0.1:
            return
        self._last = now
        width = 30
        bar = '#' * int(frac * width)
        sys.stderr.write(f'\r{self.prog}: [{bar:<{width}}] {100 * frac:5.1f}% {what:<12}'
                         f' {now - self._start:6.1f} s')
        if frac >= 1.0:
            sys.stderr.write('\n')
        sys.stderr.flush()


def check_output(bag_path: str, output: str, overwrite: bool,
                 compression: str) -> Tuple[Path, Path]:
    """
    Return the output and input paths, checked.

    An existing output is replaced only with ``overwrite`` and never when it is the input;
    the compression must be known.

    :raises BagError: naming the output and the problem.
    """
    out_path = Path(output)
    in_path = Path(bag_path)
    if out_path.exists():
        if not overwrite:
            raise BagError(f'{out_path}: output exists (use --overwrite to replace it)')
        if in_path.exists() and (out_path.resolve() == in_path.resolve()
                                 or out_path.resolve() in in_path.resolve().parents):
            raise BagError(f'{out_path}: output would replace the input bag')
    if compression not in COMPRESSIONS:
        raise BagError(f"{out_path}: compression '{compression}' is not one of "
                       f"{', '.join(COMPRESSIONS)}")
    return out_path, in_path


def _topic(robot: Robot, name: str) -> str:
    return f'{robot.namespace.rstrip("/")}/{name}'


def add_topics(writer: BagWriter, robots: Sequence[Robot], tf: bool,
               truth: bool, scans: bool = False, static: bool = False,
               imu: bool = False) -> Dict[str, int]:
    """
    Add every output topic and every robot's command topic; return them with zero counts.

    :param scans: add each robot's ``<ns>/scan`` (a map).
    :param static: add ``/tf_static`` (transient local, as tf2_ros's static broadcaster).
    :param imu: add each robot's ``<ns>/imu``.
    :raises ReplayError: if a command topic is one of the outputs.
    """
    outputs = {_topic(r, t) for r in robots
               for t in ('odom', 'joint_states', 'ground_truth', 'scan', 'imu')}
    outputs.update({'/tf', '/tf_static'})
    whose = 'base' if len(robots) == 1 else 'fleet'
    reliable = schema_mod.qos_profile()
    counts: Dict[str, int] = {}
    for robot in robots:
        info = robot.info
        if info.name in outputs:
            raise ReplayError(f"command topic '{info.name}' is an output topic of the {whose}")
        writer.add_topic(info.name, info.type, qos=list(info.qos) or None,
                         definition=info.definition or None, type_hash=info.type_hash or None)
        counts[info.name] = 0
        for name, msgtype in (('odom', _ODOMETRY), ('joint_states', 'sensor_msgs/msg/JointState'),
                              ('ground_truth', _ODOMETRY)):
            if name != 'ground_truth' or truth:
                writer.add_topic(_topic(robot, name), msgtype, qos=[reliable])
                counts[_topic(robot, name)] = 0
        if scans:
            writer.add_topic(_topic(robot, 'scan'), LASER_SCAN, qos=[reliable])
            counts[_topic(robot, 'scan')] = 0
        if imu:
            writer.add_topic(_topic(robot, 'imu'), IMU, qos=[reliable])
            counts[_topic(robot, 'imu')] = 0
    if tf:
        writer.add_topic('/tf', 'tf2_msgs/msg/TFMessage', qos=[schema_mod.qos_profile(depth=100)])
        counts['/tf'] = 0
    if static:
        writer.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage', qos=[schema_mod.qos_profile(
            durability='transient_local', depth=1)])
        counts['/tf_static'] = 0
    return counts


def _finite(out: Mapping[str, np.ndarray], keys: Sequence[str]) -> np.ndarray:
    ok = np.ones(len(out['stamp']), dtype=bool)
    for key in keys:
        arr = out[key]
        ok &= np.isfinite(arr).all(axis=1) if arr.ndim > 1 else np.isfinite(arr)
    return ok


def _command_records(raw: RawBatch) -> Optional[np.ndarray]:
    """Return the raw commands as an ``(n, size)`` array if they all have one size."""
    sizes = raw.sizes
    if len(sizes) and np.all(sizes == sizes[0]) and np.array_equal(
            raw.starts, np.arange(len(sizes), dtype=np.int64) * int(sizes[0])):
        return raw.data[:len(sizes) * int(sizes[0])].reshape(len(sizes), int(sizes[0]))
    return None


class _CommandCopy:
    """One robot's input commands in receive-time order, cut into the slabs."""

    def __init__(self, robot: Robot, ticks: np.ndarray, bounds: Sequence[int]) -> None:
        raw = robot.cmds.raw
        self.topic = robot.info.name
        self.raw = raw
        self.records = _command_records(raw)
        self.log = raw.log_time_ns
        self.order = np.argsort(self.log, kind='stable')
        if not np.array_equal(self.order, np.arange(len(self.order))):
            self.log = self.log[self.order]
            if self.records is not None:
                self.records = self.records[self.order]
        self.pub = raw.publish_time_ns[self.order] if len(self.order) else raw.publish_time_ns
        # slab s takes the commands received up to the first tick of slab s + 1; the last
        # takes the rest
        inner = np.asarray(bounds[1:-1], dtype=np.int64)
        cuts = np.searchsorted(self.log, ticks[inner], side='right')
        self.cut = [0] + [int(c) for c in cuts] + [len(self.log)]

    def fast(self, s: int) -> Optional[Tuple[str, Any, np.ndarray, Any]]:
        """Return slab ``s``'s commands as one batch item, if they are fixed-size records."""
        a, b = self.cut[s], self.cut[s + 1]
        if self.records is None or b <= a:
            return None
        return self.topic, self.records[a:b], self.log[a:b], self.pub[a:b]

    def slow(self, s: int) -> Optional[Tuple[List[bytes], np.ndarray, np.ndarray]]:
        """Return slab ``s``'s commands as messages, if they are not fixed-size records."""
        a, b = self.cut[s], self.cut[s + 1]
        if self.records is not None or b <= a:
            return None
        return ([self.raw.message(int(i)) for i in self.order[a:b]], self.log[a:b],
                self.pub[a:b])


def _imu_item(robot: Robot, imu: Any, layout: Any, ticks: np.ndarray, a: int,
              b: int) -> Optional[Tuple[str, Any, np.ndarray, Any]]:
    """Return the batch item of a robot's IMU samples on ticks ``a .. b - 1`` (finite ones)."""
    index, samples = robot.out['imu_index'], robot.out['imu']
    rows = np.flatnonzero((index >= a) & (index < b))
    if rows.size:
        ok = np.isfinite(samples.angular_velocity[rows]).all(axis=1) \
            & np.isfinite(samples.linear_acceleration[rows]).all(axis=1) \
            & np.isfinite(samples.yaw[rows])
        rows = rows[ok]
    if not rows.size:
        return None
    stamp = ticks[index[rows]]
    part = type(samples)(*(field[rows] for field in samples))
    return (_topic(robot, 'imu'), EncodedRecords(layout, rows.size, imu_columns(
        stamp, part, imu.orientation)), stamp, None)


def write_outputs(writer: BagWriter, values: Mapping[str, Any], robots: Sequence[Robot],
                  ticks: np.ndarray, tf: bool, truth: bool,
                  progress: Optional[Progress] = None,
                  slab_ticks: Optional[int] = None,
                  world: Optional[World] = None, imu: Any = None) -> Dict[str, int]:
    """
    Add the topics and write every robot's outputs and commands, slab by slab.

    :param writer: the open output bag.
    :param values: every base parameter (frames, covariances, joint names), and with a
        ``world`` its parameters (``scan.frame_id``).
    :param robots: the robots, simulated (:attr:`Robot.out` on ``ticks``; with a world
        also ``scan_index``, the scan ticks, and ``scans``, their ranges).
    :param ticks: the tick times, ns.
    :param tf: write ``/tf``.
    :param truth: write ``<ns>/ground_truth``.
    :param progress: the progress bar, if any.
    :param slab_ticks: ticks per slab (None: :data:`SLAB_TICKS`).
    :param world: the robots' world (a map), or None.
    :param imu: the robots' :class:`~diffdrive_ros.core.imu.ImuConfig` (their samples in
        ``out['imu_index']`` and ``out['imu']``), or None.
    :returns: the messages written per topic.
    """
    scan = world.scan_config if world is not None else None
    imu_layouts = [imu_layout(imu_frame(values, r.namespace), imu) for r in robots] \
        if imu is not None else []
    map_frame = MAP_FRAME if world is not None else None
    map_tf = bool(values.get('enable_map_tf', True))
    encoders = [MessageEncoder(values, r.namespace, map_frame, map_tf) for r in robots]
    statics = [pair for e in encoders for pair in e.frames.static_pairs()]
    static_poses = [np.zeros(3)] * len(statics)
    if imu is not None:  # base -> the IMU frame at imu.mount, as the nodes latch it
        statics += [(e.frames.base_frame, imu_frame(values, r.namespace))
                    for e, r in zip(encoders, robots)]
        static_poses += [np.asarray(imu.mount, dtype=float)] * len(robots)
    if scan is not None:  # base -> the scan frame at scan.mount, as NodeWorld latches it
        statics += [(e.frames.base_frame, scan_frame(values, r.namespace))
                    for e, r in zip(encoders, robots)]
        static_poses += [np.asarray(scan.mount, dtype=float)] * len(robots)
    tf_map = encoders[0].tf_map_frame
    # enable_odom_tf false (an EKF owns odom -> base): a world's map -> odom goes alone
    odom_tf, tf = tf, tf or tf_map is not None
    counts = add_topics(writer, robots, tf, truth, scan is not None, bool(statics),
                        imu is not None)
    layout = tf_layout([e.frames for e in encoders], tf_map, odom=odom_tf) if tf else None
    scan_layouts = [laser_scan_layout(scan_frame(values, r.namespace), scan) for r in robots] \
        if scan is not None else []
    finite = [_finite(r.out, _KEYS) for r in robots]
    good_truth = [_finite(r.out, _TRUTH_KEYS) for r in robots] if truth else []
    every = np.logical_and.reduce(finite) if len(robots) > 1 else finite[0]
    n = len(ticks)
    size = SLAB_TICKS if slab_ticks is None else int(slab_ticks)
    bounds = list(range(0, n, max(1, size))) + [n]
    copies = [_CommandCopy(r, ticks, bounds) for r in robots]
    if statics and n:  # the fixed frames, once, as the nodes latch them
        static = static_tf_layout([p for p, _ in statics], [c for _, c in statics])
        columns = {}
        for k, pose in enumerate(static_poses):
            columns.update(transform_columns(ticks[:1], pose[None, :], f'transforms[{k}].'))
        writer.write_many('/tf_static', static.encode_many(1, columns), ticks[:1])
        counts['/tf_static'] += 1
    for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        items: List[Tuple[str, Any, np.ndarray, Any]] = []
        slow = []
        slab = ticks[a:b]
        for i, (robot, enc, copy) in enumerate(zip(robots, encoders, copies)):
            out = robot.out
            keep = finite[i][a:b]
            whole = bool(keep.all())
            stamps = slab if whole else slab[keep]

            def rows(key: str) -> np.ndarray:
                return out[key][a:b] if whole else out[key][a:b][keep]
            item = copy.fast(s)
            if item is not None:
                items.append(item)
            messages = copy.slow(s)
            if messages is not None:
                slow.append((copy.topic,) + messages)
            # encoded straight into the output chunks
            items.append((_topic(robot, 'odom'), enc.odometry(
                stamps, rows('pose'), rows('v'), rows('omega'), lazy=True), stamps, None))
            items.append((_topic(robot, 'joint_states'), enc.joint_states(
                stamps, rows('wheel_angles'), rows('wheel_speeds'), rows('wheel_efforts'),
                lazy=True), stamps, None))
            if truth:
                ok = good_truth[i][a:b]
                items.append((_topic(robot, 'ground_truth'), enc.odometry(
                    slab[ok], out['true_pose'][a:b][ok], out['true_v'][a:b][ok],
                    out['true_omega'][a:b][ok], truth=True, lazy=True), slab[ok], None))
            if scan is not None:
                index = out['scan_index']
                rows_k = np.flatnonzero((index >= a) & (index < b))
                if rows_k.size:
                    stamp = ticks[index[rows_k]]
                    columns = stamp_columns('header.', stamp)
                    columns['ranges'] = out['scans'][rows_k]
                    items.append((_topic(robot, 'scan'), EncodedRecords(
                        scan_layouts[i], rows_k.size, columns), stamp, None))
            if imu is not None:
                item = _imu_item(robot, imu, imu_layouts[i], ticks, a, b)
                if item is not None:
                    items.append(item)
        if layout is not None:
            ok = every[a:b]
            columns = {}
            parts = int(odom_tf) + int(tf_map is not None)
            for i, robot in enumerate(robots):
                if odom_tf:
                    columns.update(transform_columns(slab[ok], robot.out['pose'][a:b][ok],
                                                     f'transforms[{parts * i}].'))
                if tf_map is not None:  # map -> odom, the identity (no initialpose)
                    fixed = np.broadcast_to(world.map_to_odom[i], (int(ok.sum()), 3))
                    columns.update(transform_columns(
                        slab[ok], fixed, f'transforms[{parts * i + int(odom_tf)}].'))
            items.append(('/tf', EncodedRecords(layout, int(ok.sum()), columns), slab[ok],
                          None))
        # the writer's I/O thread checksums and writes the chunks while the next ones are
        # built (numpy, zlib and file writes release the GIL)
        writer.write_batch(items)
        for topic, data, _, _ in items:
            counts[topic] += len(data)
        for topic, messages, log, pub in slow:
            writer.write_many(topic, messages, log, pub)
            counts[topic] += len(messages)
        if progress is not None:
            progress.update(b, 'writing')
    return counts
