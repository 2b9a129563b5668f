"""
``plot BAG``: trajectory and tracking figures from any bag with odometry.

Reads the bag with :mod:`diffdrive_ros.bag.reader`, turns the messages it finds into arrays
(:class:`Series`), computes the errors with :mod:`diffdrive_ros.core.analysis` and draws two
figures with matplotlib's Agg backend (no display needed):

- ``trajectory.png``: reference path and odometry (and ground truth, when recorded) on equal
  axes, with start and end markers and heading arrows;
- ``tracking.png``: cross-track and heading error (when there is a ``reference_path``), v and
  omega commanded (``cmd_vel``, when recorded) vs achieved (odometry), and wheel speeds (from
  ``joint_states``, when recorded). Panels only for what is in the bag.

Times are the messages' receive times (``log_time``), the one clock every topic of a bag
shares, in seconds from the first odometry message.
"""

import argparse
from contextlib import contextmanager
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import sys
import tempfile
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

from diffdrive_ros.core import analysis
from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.tools.bag_cli import bag_warnings
import numpy as np

#: Topics the figures use besides the odometry topic (names without the leading slash).
REFERENCE_PATH = 'reference_path'
REFERENCE_POSE = 'reference_pose'
CMD_VEL = 'cmd_vel'
JOINT_STATES = 'joint_states'
GROUND_TRUTH = 'ground_truth'

ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'


class PlotError(Exception):
    """A bag the figures cannot be drawn from; the message names the file and the problem."""


@dataclass
class Track:
    """
    A pose stream: times, poses and body twist.

    :param t: ``(N,)`` times, s.
    :param pose: ``(N, 3)`` poses ``[x, y, yaw]``.
    :param v: ``(N,)`` linear velocity (body x), m/s; NaN where not known.
    :param omega: ``(N,)`` angular velocity, rad/s; NaN where not known.
    """

    t: np.ndarray
    pose: np.ndarray
    v: np.ndarray
    omega: np.ndarray


@dataclass
class Series:
    """
    Everything the figures need, as arrays; optional parts are None when not in the bag.

    :param source: the bag's name, for titles and errors.
    :param odom_topic: the odometry topic judged (the primary track).
    :param odom: the primary track.
    :param others: the bag's other nav_msgs/Odometry topics (``ground_truth``, or ``odom`` when
        the primary is ``ground_truth``), drawn for comparison.
    :param path: ``(M, 2)`` reference polyline, the last ``reference_path`` received.
    :param path_yaw: ``(M,)`` reference headings at its vertices.
    :param reference: the ``reference_pose`` stream (the time-matched reference).
    :param cmd_t: command times, s.
    :param cmd: ``(K, 2)`` commanded ``[v, omega]``.
    :param wheel_t: joint state times, s.
    :param wheel_speeds: ``(J, 2)`` wheel speeds ``[left, right]``, rad/s.
    :param wheel_efforts: ``(J, 2)`` wheel torques ``[left, right]``, N m (NaN where absent).
    :param counts: messages per topic in the bag (topic names without the leading slash).
    """

    source: str
    odom_topic: str
    odom: Track
    others: Dict[str, Track] = field(default_factory=dict)
    path: Optional[np.ndarray] = None
    path_yaw: Optional[np.ndarray] = None
    reference: Optional[Track] = None
    cmd_t: Optional[np.ndarray] = None
    cmd: Optional[np.ndarray] = None
    wheel_t: Optional[np.ndarray] = None
    wheel_speeds: Optional[np.ndarray] = None
    wheel_efforts: Optional[np.ndarray] = None
    counts: Dict[str, int] = field(default_factory=dict)

    @property
    def start_time(self) -> float:
        """
        Return when tracking starts, on the series' time axis.

        That is when ``reference_pose`` first leaves its initial pose (the reference starts
        moving, after any start delay); without ``reference_pose``, the first command; without
        either, the first odometry message.
        """
        if self.reference is not None and self.reference.t.size > 1:
            moved = np.any(np.abs(self.reference.pose - self.reference.pose[0]) > 1e-9, axis=1)
            if np.any(moved):
                return float(self.reference.t[int(np.argmax(moved))])
        if self.cmd_t is not None and self.cmd_t.size:
            return float(max(self.cmd_t[0], self.odom.t[0]))
        return float(self.odom.t[0])


def _get(msg: Any, path: str) -> Any:
    """Follow a dotted field path through a decoded message object."""
    for name in path.split('.'):
        msg = getattr(msg, name)
    return msg


def _yaw(q: Any) -> float:
    """Yaw of a quaternion message (rotation about z; roll and pitch ignored)."""
    return quaternion_to_yaw(*(float(_get(q, k)) for k in ('x', 'y', 'z', 'w')))


def _pose2d(pose: Any) -> Tuple[float, float, float]:
    return (float(_get(pose, 'position.x')), float(_get(pose, 'position.y')),
            _yaw(_get(pose, 'orientation')))


def _twist2d(twist: Any) -> Tuple[float, float]:
    return (float(_get(twist, 'linear.x')), float(_get(twist, 'angular.z')))


def _name(topic: str) -> str:
    return topic.lstrip('/')


def _wheel_pair(names: Sequence[str], values: Sequence[float]) -> Tuple[float, float]:
    """Pick ``[left, right]`` out of a JointState by name ('left'/'right'), else by order."""
    left = right = None
    for i, n in enumerate(names):
        low = n.lower()
        if i < len(values):
            if 'left' in low and left is None:
                left = values[i]
            elif 'right' in low and right is None:
                right = values[i]
    if left is None or right is None:
        if len(values) < 2:
            return (math.nan, math.nan)
        left, right = values[0], values[1]
    return (float(left), float(right))


def _by_time(rows: Any) -> np.ndarray:
    """Rows as an array sorted by their first column (a bag is in file order, not time order)."""
    a = np.array(rows, dtype=float)
    return a[np.argsort(a[:, 0], kind='stable')]


#: The message types each kind of topic the figures use is read from.
TWIST_TYPES = ('geometry_msgs/msg/Twist', 'geometry_msgs/msg/TwistStamped')
PATH_TYPE = 'nav_msgs/msg/Path'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
_POSE_FIELDS = ('position.x', 'position.y', 'orientation.x', 'orientation.y', 'orientation.z',
                'orientation.w')
#: The fields :func:`load` decodes in bulk, per message type (a Path is decoded by rclpy).
FIELDS = {
    ODOMETRY_TYPE: tuple('pose.pose.' + f for f in _POSE_FIELDS)
    + ('twist.twist.linear.x', 'twist.twist.angular.z'),
    POSE_TYPE: tuple('pose.' + f for f in _POSE_FIELDS),
    'geometry_msgs/msg/Twist': ('linear.x', 'angular.z'),
    'geometry_msgs/msg/TwistStamped': ('twist.linear.x', 'twist.angular.z'),
    JOINT_STATE_TYPE: ('name', 'velocity', 'effort'),
}


def _kind(name: str, msgtype: str) -> Optional[str]:
    """Say what the figures make of a topic: a track, the path, the reference, commands..."""
    if msgtype == ODOMETRY_TYPE:
        return 'track'
    return {(REFERENCE_PATH, PATH_TYPE): 'path', (REFERENCE_POSE, POSE_TYPE): 'reference',
            (CMD_VEL, TWIST_TYPES[0]): 'cmd', (CMD_VEL, TWIST_TYPES[1]): 'cmd',
            (JOINT_STATES, JOINT_STATE_TYPE): 'wheels'}.get((name, msgtype))


def _path_poses(poses: Sequence[Any]) -> np.ndarray:
    """``(M, 3)`` ``[x, y, yaw]`` of a ``nav_msgs/Path``'s poses."""
    return np.array([_pose2d(_get(p, 'pose')) for p in poses], dtype=float)


@dataclass
class _Parts:
    """What the topics gave, as rows ``[t, ...]`` in any order, before :func:`_assemble`."""

    tracks: Dict[str, List[np.ndarray]] = field(default_factory=dict)  # [t, x, y, yaw, v, w]
    reference: List[np.ndarray] = field(default_factory=list)  # [t, x, y, yaw, nan, nan]
    cmd: List[np.ndarray] = field(default_factory=list)  # [t, v, omega]
    wheels: List[np.ndarray] = field(default_factory=list)  # [t, speed l, r, effort l, r]
    path: Optional[np.ndarray] = None
    path_time: float = -math.inf
    counts: Dict[str, int] = field(default_factory=dict)
    types: Dict[str, str] = field(default_factory=dict)

    def add_path(self, t: float, poses: Sequence[Any]) -> None:
        """Keep the last ``reference_path`` received (of two poses at least)."""
        if len(poses) >= 2 and t >= self.path_time:
            self.path_time = t
            self.path = _path_poses(poses)


def series_from_messages(messages: Iterable[Tuple[str, str, int, Any]], *, source: str,
                         odom_topic: str = 'odom') -> Series:
    """
    Turn decoded bag messages into arrays.

    :param messages: ``(topic, type name, log_time in ns, decoded message)`` tuples in any
        order (type names as ``pkg/msg/Type``; messages as dicts or message objects).
    :param source: the bag's name, for messages.
    :param odom_topic: the odometry topic (nav_msgs/Odometry), with or without leading slash.
    :returns: the arrays.
    :raises PlotError: if the bag has no messages on the odometry topic.
    """
    parts = _Parts()
    for topic, msgtype, log_ns, msg in messages:
        name = _name(topic)
        parts.counts[name] = parts.counts.get(name, 0) + 1
        parts.types[name] = msgtype
        t = log_ns * 1e-9
        kind = _kind(name, msgtype)
        if kind == 'track':
            parts.tracks.setdefault(name, []).append(np.array(
                (t, *_pose2d(_get(msg, 'pose.pose')), *_twist2d(_get(msg, 'twist.twist')))))
        elif kind == 'path':
            parts.add_path(t, _get(msg, 'poses'))
        elif kind == 'reference':
            parts.reference.append(np.array((t, *_pose2d(_get(msg, 'pose')), math.nan,
                                             math.nan)))
        elif kind == 'cmd':
            twist = msg if msgtype == TWIST_TYPES[0] else _get(msg, 'twist')
            parts.cmd.append(np.array((t, *_twist2d(twist))))
        elif kind == 'wheels':
            names = list(_get(msg, 'name'))
            parts.wheels.append(np.array(
                (t, *_wheel_pair(names, list(_get(msg, 'velocity'))),
                 *_wheel_pair(names, list(_get(msg, 'effort'))))))
    return _assemble(parts, source, odom_topic)


def _assemble(parts: _Parts, source: str, odom_topic: str) -> Series:
    """Sort the rows by time into a :class:`Series`; times from the first odometry message."""
    want = _name(odom_topic)
    tracks = {name: np.vstack(rows) for name, rows in parts.tracks.items()}
    if want not in tracks:
        listed = ', '.join(f'/{n} ({parts.types[n]})' for n in sorted(parts.types)) or 'none'
        raise PlotError(f"{source}: no {ODOMETRY_TYPE} messages on topic '/{want}'; "
                        f'topics in the bag: {listed}')

    t0 = float(np.min(tracks[want][:, 0]))

    def track(rows: np.ndarray) -> Track:
        a = _by_time(rows)
        return Track(a[:, 0] - t0, a[:, 1:4], a[:, 4], a[:, 5])

    series = Series(source=source, odom_topic=want, odom=track(tracks.pop(want)),
                    others={n: track(rows) for n, rows in sorted(tracks.items())},
                    reference=track(np.vstack(parts.reference)) if parts.reference else None,
                    counts=parts.counts)
    if parts.path is not None:
        series.path, series.path_yaw = parts.path[:, :2], parts.path[:, 2]
    if parts.cmd:
        a = _by_time(np.vstack(parts.cmd))
        series.cmd_t, series.cmd = a[:, 0] - t0, a[:, 1:]
    if parts.wheels:
        a = _by_time(np.vstack(parts.wheels))
        series.wheel_t, series.wheel_speeds = a[:, 0] - t0, a[:, 1:3]
        efforts = a[:, 3:5]
        if np.any(np.nan_to_num(efforts) != 0.0):  # the dynamic model publishes torques
            series.wheel_efforts = efforts
    return series


def _wheel_columns(names: Sequence[Tuple[str, ...]], values: np.ndarray,
                   counts: np.ndarray) -> np.ndarray:
    """
    :func:`_wheel_pair` of many JointState messages at once: ``(n, 2)`` ``[left, right]``.

    The messages are grouped by their names and value count, the pair's columns found once
    per group.
    """
    out = np.full((len(names), 2), math.nan)
    groups: Dict[Tuple[Tuple[str, ...], int], List[int]] = {}
    for i, key in enumerate(zip(names, counts.tolist())):
        groups.setdefault(key, []).append(i)
    for (joint_names, count), rows in groups.items():
        left, right = _wheel_pair(joint_names, list(range(count)))
        if not math.isnan(left):
            out[rows] = values[rows][:, [int(left), int(right)]]
    return out


def _bulk_rows(kind: str, msgtype: str, t: np.ndarray, values: Dict[str, Any],
               counts: Dict[str, np.ndarray]) -> np.ndarray:
    """Return one topic's decoded fields (:data:`FIELDS`) as the rows of its kind."""
    fields = FIELDS[msgtype]
    if kind == 'wheels':
        return np.column_stack([t, _wheel_columns(values['name'], values['velocity'],
                                                  counts['velocity']),
                                _wheel_columns(values['name'], values['effort'],
                                               counts['effort'])])
    if kind == 'cmd':
        return np.column_stack([t, values[fields[0]], values[fields[1]]])
    x, y, qx, qy, qz, qw = (values[f].astype(float) for f in fields[:6])
    yaw = quaternion_to_yaw(qx, qy, qz, qw)
    if kind == 'reference':
        return np.column_stack([t, x, y, yaw, np.full_like(t, math.nan),
                                np.full_like(t, math.nan)])
    return np.column_stack([t, x, y, yaw, values[fields[6]], values[fields[7]]])


#: What rosidl's C type support prints on stderr when a damaged message does not deserialize.
_TYPESUPPORT_NOISE = frozenset({'sequence size exceeds remaining buffer'})


@contextmanager
def _typesupport_quiet() -> Iterator[None]:
    """
    Hold back the C type support's lines on file descriptor 2 while messages are decoded.

    A damaged message makes rosidl print ``sequence size exceeds remaining buffer`` there,
    beside the exception rclpy raises (and plot counts); other lines are passed on.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            for line in held.read().decode('utf-8', 'replace').splitlines():
                if line.strip() not in _TYPESUPPORT_NOISE:
                    sys.stderr.write(line + '\n')


def load(bag: str, odom_topic: str = 'odom') -> Series:
    """
    Read a bag (directory or ``.mcap``) into arrays, decoding only the topics the figures use.

    The fields of :data:`FIELDS` are decoded for all messages at once
    (:meth:`~diffdrive_ros.bag.reader.BagReader.read_fields`), ``reference_path`` message by
    message with rclpy; a message that does not deserialize is skipped and counted.

    :param bag: the bag.
    :param odom_topic: the odometry topic.
    :returns: the arrays.
    :raises PlotError: if the bag cannot be read or has no odometry on ``odom_topic``.
    """
    from diffdrive_ros.bag.errors import BagCorruptError, BagError
    from diffdrive_ros.bag.reader import BagReader

    skipped: Dict[str, int] = {}
    parts = _Parts()
    try:
        with bag_warnings('plot'), BagReader(bag) as reader, _typesupport_quiet():
            types = {name: info.type for name, info in reader.topics.items()}
            want = _name(odom_topic)
            if not any(_name(n) == want and t == ODOMETRY_TYPE for n, t in types.items()):
                listed = ', '.join(f'{n} ({types[n]})' for n in sorted(types)) or 'none'
                raise PlotError(f"{bag}: no {ODOMETRY_TYPE} topic '/{want}'; "
                                f'topics in the bag: {listed}')
            kinds = {n: k for n, t in types.items() if (k := _kind(_name(n), t)) is not None}
            bulk = reader.read_fields({n: FIELDS[types[n]] for n, k in kinds.items()
                                       if k != 'path'})
            for topic in sorted(bulk):
                batch = bulk[topic]
                ok = batch.columns.ok
                if not ok.all():
                    skipped[topic] = int(np.count_nonzero(~ok))
                if not ok.any():
                    continue
                name = _name(topic)
                parts.counts[name] = int(np.count_nonzero(ok))
                parts.types[name] = batch.type
                values = {k: v[ok] if isinstance(v, np.ndarray) else
                          [x for x, keep in zip(v, ok.tolist()) if keep]
                          for k, v in batch.columns.values.items()}
                counts = {k: c[ok] for k, c in batch.columns.counts.items()}
                rows = _bulk_rows(kinds[topic], batch.type, batch.log_time_ns[ok] * 1e-9,
                                  values, counts)
                if kinds[topic] == 'track':
                    parts.tracks.setdefault(name, []).append(rows)
                else:
                    {'reference': parts.reference, 'cmd': parts.cmd,
                     'wheels': parts.wheels}[kinds[topic]].append(rows)
            paths = [n for n, k in kinds.items() if k == 'path']
            for m in reader.messages(paths) if paths else ():
                try:
                    msg = reader.decode(m)
                except BagCorruptError:
                    skipped[m.topic] = skipped.get(m.topic, 0) + 1
                    continue
                name = _name(m.topic)
                parts.counts[name] = parts.counts.get(name, 0) + 1
                parts.types[name] = m.type
                parts.add_path(m.log_time_ns * 1e-9, _get(msg, 'poses'))
            series = _assemble(parts, bag, odom_topic)
            report = reader.report()
        if report:
            sys.stderr.write(f'plot: warning: {report}\n')
        for topic, n in sorted(skipped.items()):
            sys.stderr.write(f'plot: warning: {bag}: {n} messages on {topic} do not '
                             'deserialize; skipped\n')
        return series
    except BagError as err:
        raise PlotError(str(err)) from err


def track_projection(series: Series, track: Optional[Track]
                     ) -> Optional[analysis.Projection]:
    """
    Project a track onto the reference path.

    :param series: the arrays (its ``path`` is the reference).
    :param track: the track, e.g. ``series.odom``.
    :returns: the projection, or None without a usable reference path or track.
    """
    if track is None or series.path is None:
        return None
    try:
        return analysis.project(track.pose, series.path, series.path_yaw)
    except ValueError:
        return None


def metrics(series: Series, track: Optional[Track] = None,
            since: Optional[float] = None) -> Optional[analysis.TrackingMetrics]:
    """
    Tracking metrics of a track (default: the primary one) against the reference.

    Only the part from ``since`` on counts (default :attr:`Series.start_time`, the first
    command: before it the base waits at its start pose, which is not tracking). The final pose
    error is against the reference pose at the track's last time when the bag has
    ``reference_pose``, else against the nearest point of ``reference_path``.

    :param series: the arrays.
    :param track: the track to judge; default ``series.odom``.
    :param since: start of the judged interval, s on the series' time axis.
    :returns: the metrics, or None when the bag has no usable ``reference_path``.
    """
    track = series.odom if track is None else track
    since = series.start_time if since is None else since
    if series.path is None:
        return None
    keep = track.t >= since
    if not np.any(keep):
        keep = np.ones(track.t.shape, dtype=bool)
    final = None
    if series.reference is not None:
        final = analysis.interpolate_poses(track.t[-1:], series.reference.t,
                                           series.reference.pose)[0]
    try:
        return analysis.tracking_metrics(track.t[keep], track.pose[keep], series.path,
                                         series.path_yaw, final_reference=final)
    except ValueError:
        return None


def pyplot() -> Any:
    """Return matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


PRIMARY_COLOR = 'tab:blue'
OTHER_COLORS = ('tab:green', 'tab:olive', 'tab:cyan', 'tab:brown')
#: Robots past a palette's length come round to its colours again, with the next line style.
ROBOT_STYLES = ('-', '--', ':', '-.')


def robot_style(i: int, colors: Sequence[str]) -> Tuple[str, str]:
    """
    Return robot i's (0-based) colour and line style in a picture of many robots.

    The fleet's and the world's pictures share it: distinct for the first ``4 * len(colors)``.

    :param i: the robot's index.
    :param colors: the picture's palette.
    """
    k = len(colors)
    return colors[i % k], ROBOT_STYLES[(i // k) % len(ROBOT_STYLES)]


def _short(source: str) -> str:
    """Shorten a bag path to its last two components, for titles."""
    return '/'.join(Path(source).parts[-2:])


def _label(topic: str) -> str:
    return {'odom': 'odometry (/odom)', GROUND_TRUTH: 'ground truth (/ground_truth)'}.get(
        topic, '/' + topic)


def _tracks(series: Series) -> List[Tuple[str, Track, str]]:
    out = [(series.odom_topic, series.odom, PRIMARY_COLOR)]
    for i, (name, track) in enumerate(series.others.items()):
        out.append((name, track, OTHER_COLORS[i % len(OTHER_COLORS)]))
    return out


def _arrows(ax: Any, track: Track, color: str, count: int = 14, zorder: int = 4) -> None:
    n = track.pose.shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(count, n)).astype(int))
    p = track.pose[idx]
    ax.quiver(p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2]), color=color,
              angles='xy', scale=25, width=0.005, zorder=zorder)


def plot_trajectory(series: Series, out: Path) -> Path:
    """
    Draw the reference and the odometry paths on equal axes, with start, end and headings.

    The primary track is drawn bold, the bag's other odometry topics (ground truth) on top of
    it, thinner and dashed: where they coincide, both show.

    :param series: the arrays.
    :param out: the PNG to write.
    :returns: ``out``.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=110)
    if series.path is not None:
        ax.plot(series.path[:, 0], series.path[:, 1], '--', color='0.35', lw=1.6,
                label='reference_path', zorder=2)
    # The primary track first, wide and solid; the others on top, thinner and dashed, so a
    # track that coincides with the primary one (ground truth of a replay without noise)
    # still shows, as dashes along it, and a track apart from it reads as before.
    for i, (name, track, color) in enumerate(_tracks(series)):
        p = track.pose
        z = 3 + 4 * i
        ax.plot(p[:, 0], p[:, 1], color=color, lw=2.6 if i == 0 else 1.4,
                ls='-' if i == 0 else (0, (5, 3)), label=_label(name), zorder=z)
        _arrows(ax, track, color, zorder=z + 1)
        ax.plot(*p[0, :2], 'o', color=color, ms=10 if i == 0 else 6, mfc='white', mew=2,
                zorder=z + 2)
        ax.plot(*p[-1, :2], 's', color=color, ms=9 if i == 0 else 5, zorder=z + 2)
    ax.plot([], [], 'o', color='k', mfc='white', mew=2, ls='none', label='start')
    ax.plot([], [], 's', color='k', ls='none', label='end')
    ax.plot([], [], marker=r'$\rightarrow$', ms=14, color='k', ls='none', label='heading')
    m = metrics(series)
    title = f'{_short(series.source)}: {series.odom.t[-1]:.1f} s of /{series.odom_topic}'
    if m is not None:
        title += (f'; cross-track RMS {m.rms_cross_track * 100:.1f} cm,'
                  f' max {m.max_cross_track * 100:.1f} cm')
    ax.set_title(title, fontsize=10)
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, out)
    plt.close(fig)
    return out


def plot_tracking(series: Series, out: Path) -> Path:
    """
    Draw errors, commanded vs achieved twist and wheel speeds over time: one panel each.

    The error panels need ``reference_path``, the commanded curves ``cmd_vel`` and the wheel
    panel ``joint_states``; what the bag lacks is left out.

    :param series: the arrays.
    :param out: the PNG to write.
    :returns: ``out``.
    """
    plt = pyplot()
    projected = [(name, track, color, track_projection(series, track))
                 for name, track, color in _tracks(series)]
    projected = [row for row in projected if row[3] is not None]
    panels = ['cross', 'heading'] if projected else []
    panels += ['v', 'omega']
    if series.wheel_t is not None:
        panels.append('wheels')
    if series.wheel_efforts is not None:
        panels.append('efforts')
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.0 * len(panels) + 0.7), dpi=110,
                             sharex=True, squeeze=False)
    for ax, panel in zip(axes[:, 0], panels):
        if panel in ('cross', 'heading'):
            for i, (name, track, color, proj) in enumerate(projected):
                y = proj.cross_track * 100.0 if panel == 'cross' else np.degrees(
                    proj.heading_error)
                ax.plot(track.t, y, color=color, lw=1.4 if i == 0 else 1.0, label=_label(name))
            ax.set_ylabel('cross-track\n[cm]' if panel == 'cross' else 'heading error\n[deg]')
        elif panel in ('v', 'omega'):
            k = 0 if panel == 'v' else 1
            if series.cmd_t is not None:
                ax.step(series.cmd_t, series.cmd[:, k], where='post', color='tab:orange',
                        lw=1.2, label='commanded (cmd_vel)')
            for i, (name, track, color) in enumerate(_tracks(series)):
                ax.plot(track.t, track.v if k == 0 else track.omega, color=color,
                        lw=1.2 if i == 0 else 0.9, label='achieved, ' + _label(name))
            ax.set_ylabel('v [m/s]' if k == 0 else 'omega\n[rad/s]')
        else:
            values = series.wheel_speeds if panel == 'wheels' else series.wheel_efforts
            ax.plot(series.wheel_t, values[:, 0], color='tab:purple', label='left')
            ax.plot(series.wheel_t, values[:, 1], color='tab:red', label='right')
            ax.set_ylabel('wheel speed\n[rad/s]' if panel == 'wheels' else 'wheel torque\n[N m]')
        ax.grid(True, alpha=0.3)
        ax.axhline(0.0, color='0.6', lw=0.6)
        ax.legend(loc='upper right', fontsize=7)
    axes[-1, 0].set_xlabel('time [s]')
    axes[0, 0].set_title(f'{_short(series.source)}: tracking', fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, out)
    plt.close(fig)
    return out


def _save(fig: Any, out: Path) -> None:
    """Save a figure under a temporary name, then rename: never a half-written PNG."""
    tmp = out.with_name(f'.{out.name}.partial-{os.getpid()}')
    try:
        fig.savefig(tmp, format=out.suffix.lstrip('.') or 'png')
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_figures(series: Series, out_dir: Path) -> Tuple[Path, Path]:
    """
    Write ``trajectory.png`` and ``tracking.png`` into a directory.

    :param series: the arrays.
    :param out_dir: the directory (created if needed).
    :returns: the two paths.
    """
    out_dir = Path(out_dir)
    return (plot_trajectory(series, out_dir / 'trajectory.png'),
            plot_tracking(series, out_dir / 'tracking.png'))


def summary_lines(series: Series) -> List[str]:
    """
    Describe what was plotted, one fact per line.

    :param series: the arrays.
    """
    lines = [f'odometry       /{series.odom_topic}: {series.odom.t.size} messages over '
             f'{series.odom.t[-1]:.2f} s']
    m = metrics(series)
    if m is None:
        lines.append('reference      none (no reference_path): no tracking errors')
    else:
        lines.append(f'cross-track    RMS {m.rms_cross_track:.4f} m, '
                     f'max {m.max_cross_track:.4f} m')
        lines.append(f'heading        RMS {math.degrees(m.rms_heading):.2f} deg, '
                     f'max {math.degrees(m.max_heading):.2f} deg')
    return lines


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run ``plot BAG [-o DIR] [--topic ODOM_TOPIC]``.

    :param argv: the arguments (default ``sys.argv[1:]``).
    :returns: the exit code: 0, or 2 on a bag that cannot be plotted.
    """
    parser = argparse.ArgumentParser(
        prog='plot', description='Draw trajectory.png and tracking.png from a bag with odometry.')
    parser.add_argument('bag', help='bag directory or .mcap file')
    parser.add_argument('-o', '--out', default=None,
                        help='output directory (default: the bag directory, or next to the .mcap)')
    parser.add_argument('--topic', default='odom', help='odometry topic (default: odom)')
    parser.add_argument('--no-figures', dest='figures', action='store_false',
                        help='print the metrics only, draw nothing')
    args = parser.parse_args(argv)
    bag = Path(args.bag)
    out = Path(args.out) if args.out else (bag if bag.is_dir() else bag.parent)
    try:
        series = load(str(bag), args.topic)
    except PlotError as err:
        print('plot: error: ' + ' '.join(str(err).split()), file=sys.stderr)
        return 2
    try:
        paths = write_figures(series, out) if args.figures else ()
    except OSError as err:
        print(f'plot: cannot write figures into {out}: {err.strerror or err}', file=sys.stderr)
        return 2
    for line in summary_lines(series):
        print(line)
    for p in paths:
        print(f'wrote          {p}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
