"""
``replay BAG -o OUT``: run a bag's velocity commands through the simulated base, offline.

The commands of one topic (``geometry_msgs/Twist`` or ``TwistStamped``) go through
:func:`diffdrive_ros.core.base.simulate`, the core that ``base_node`` steps live: the same
parameters (:data:`diffdrive_ros.params.base.BASE_PARAMS`, the node's YAML via ``--params-file``,
``-p name:=value``), limits, timeout, saturation, integrator and model. The output is a rosbag2
MCAP bag with what the node publishes, built the way :class:`~diffdrive_ros.nodes.base_node.
BaseNode` builds it (frames with the resolved prefix, covariance diagonals, joint names):

================  =========================  =============================================
topic             type                       when
================  =========================  =============================================
``/odom``         nav_msgs/Odometry          every tick
``/joint_states`` sensor_msgs/JointState     every tick
``/tf``           tf2_msgs/TFMessage         every tick, when ``enable_odom_tf`` (encoded
                                             from its ``.msg`` text: no tf2_msgs needed)
``/ground_truth`` nav_msgs/Odometry          when the body can differ from the odometry
                                             (model dynamic, slip, noise, true geometry),
                                             or always with ``--ground-truth``
the input topic   as recorded                the input commands, copied byte for byte
================  =========================  =============================================

Timing (the bag's own clock). A command's time is its receive time (MCAP ``log_time``); for
TwistStamped it is ``header.stamp``, or the receive time when the stamp is zero, as in the node.
Ticks are ``t0 + k / publish_rate`` with ``t0`` the first command's time; the first tick
(``dt = 0``) starts at rest. They run to the later of the bag's last message (its receive time
moved onto the commands' clock by the median difference of receive time and stamp, so stamps in
sim time recorded with wall-clock receive times work) and the moment the base is at rest
again: the last command's time plus ``cmd_vel_timeout`` (or the last command's time if it is
zero and the timeout is off) plus the time the deceleration limits need to bring
the largest command to zero, plus two ticks. With the timeout off and a last command that is
not zero the base never stops, so the ticks end at the last message. For the dynamic model the
plant may still coast then; the tail is doubled (up to five times) until odometry and ground
truth are at rest. Messages are stamped (header and ``log_time``) with the tick time in
nanoseconds.

Commands the node would drop (a non-finite field, a velocity beyond
:data:`diffdrive_ros.core.limits.COMMAND_BOUND`) and records that do not decode are dropped
with a warning counting them; commands in another encapsulation than CDR_LE (PL_CDR...) are
refused by name. A bag whose commands would need more than ``--max-ticks`` ticks (default
:data:`MAX_TICKS`, 2.3 days at 50 Hz: a span of years is damage, not a plan) is refused with
the span and the largest gap named.

Everything is computed with numpy over the whole bag: the command records are decoded straight
out of the chunks, the outputs are encoded into fixed-layout records (their strings never
change) and written in bulk chunks, slab by slab. The output is written under a temporary name
and renamed when complete. Two runs give byte-identical message data.

Equivalent on a ROS machine: ``ros2 bag play BAG --clock`` into ``base_node --ros-args -p
use_sim_time:=true`` while ``ros2 bag record /odom /joint_states /tf /cmd_vel``, in real time.

Many bags (``replay runs/ -o DIR``: directories, globs, list files, see
:mod:`diffdrive_ros.tools.batch`) are replayed one output bag per input into ``DIR``, in local
worker processes (``--jobs``) or on a Dask cluster (``--scheduler``), with a per-bag table; a
bag that fails is reported and the others are written (exit status 2 if any failed).
"""

import argparse
from dataclasses import dataclass, field
from functools import partial
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple
import warnings

from diffdrive_ros.bag import cdr
from diffdrive_ros.bag import schema as schema_mod
from diffdrive_ros.bag.errors import BagError, UnknownMessageTypeError
from diffdrive_ros.bag.reader import BagReader, BagWarning, RawBatch, TopicInfo, TWIST_TYPES
from diffdrive_ros.bag.writer import BagWriter, COMPRESSIONS
from diffdrive_ros.core.base import BaseConfig, simulate
from diffdrive_ros.core.limits import command_problem, commands_ok
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.outputs import MessageEncoder
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.files import load_params_file, parse_assignment
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.tools import batch
from diffdrive_ros.tools.bag_cli import ArgumentParser, fail, run
import numpy as np

PROG = 'replay'
NODE_NAME = 'base_node'
#: Parameters every ROS node has; accepted in a params file and ignored.
ROS_NODE_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
#: Ticks encoded and written at once (each output array stays well under 32 MB).
SLAB_TICKS = 16384
#: Refuse bags whose commands would need more ticks than this (``--max-ticks`` allows more):
#: at 50 Hz, 10^7 ticks are 2.3 days, far more than any recording, and a bag that spans years
#: (a gap between two commands, stamps far from receive times) is damage, not a plan.
MAX_TICKS = 10_000_000
#: Show a progress bar (on a terminal) from this many ticks on.
PROGRESS_TICKS = 200_000
_REST = 1e-9
_MAX_TAIL_DOUBLINGS = 5


class ReplayError(BagError):
    """Replay cannot run on this input (no command topic, bad parameter...)."""


@dataclass
class ReplayResult:
    """What a replay did."""

    output: Path
    topic: str
    commands: int
    ticks: int
    start_ns: int
    end_ns: int
    distance: float
    final_pose: Tuple[float, float, float]
    lost_messages: int = 0
    written: Dict[str, int] = field(default_factory=dict)
    warnings: List[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        """Return the simulated time span, s."""
        return (self.end_ns - self.start_ns) / NS_PER_S

    def summary(self) -> str:
        """Return the lines printed after a replay."""
        x, y, yaw = self.final_pose
        lines = [
            f'replayed {self.commands} commands on {self.topic} over {self.duration:.3f} s '
            f'({self.ticks} ticks)',
            f'distance {self.distance:.3f} m, final pose x={x:.4f} m y={y:.4f} m '
            f'yaw={yaw:.4f} rad',
            'wrote ' + ', '.join(f'{t} ({n})' for t, n in self.written.items())
            + f' to {self.output}',
        ]
        if self.lost_messages:
            lines.append(f'{self.lost_messages} input messages lost to damage')
        return '\n'.join(lines)


# --------------------------------------------------------------------------- parameters

def load_parameters(params_file: Optional[str] = None,
                    assignments: Sequence[str] = ()) -> Dict[str, Any]:
    """
    Read base_node parameters as the node does: the YAML file, then ``-p`` overrides.

    :param params_file: a ROS 2 parameter YAML file (entries for ``base_node`` or ``/**``).
    :param assignments: ``name:=value`` overrides, applied after the file.
    :returns: every base parameter, typed and validated (once: :func:`replay` takes them as
        they are).
    :raises ParameterError: naming the parameter, the value and the allowed range.
    """
    raw: Dict[str, Any] = {}
    if params_file is not None:
        raw.update(load_params_file(params_file, NODE_NAME))
    for text in assignments:
        name, value = parse_assignment(text)
        raw[name] = value
    return resolve(BASE_PARAMS, {k: v for k, v in raw.items() if k not in ROS_NODE_PARAMETERS})


def realism_on(config: BaseConfig) -> bool:
    """Return True if the body can move unlike the odometry says (so ground truth matters)."""
    return (config.model != 'kinematic' or config.left_wheel_slip > 0
            or config.right_wheel_slip > 0 or config.encoder_noise_stddev > 0
            or not math.isnan(config.true_wheel_radius)
            or not math.isnan(config.true_left_wheel_radius)
            or not math.isnan(config.true_right_wheel_radius)
            or not math.isnan(config.true_wheel_separation))


# --------------------------------------------------------------------------- input

def find_command_topic(bag: BagReader, name: str) -> TopicInfo:
    """
    Return the command topic ``name`` (``cmd_vel`` matches ``/cmd_vel``) of a bag.

    :raises ReplayError: listing the bag's topics if there is none.
    :raises UnknownMessageTypeError: if its type is not Twist or TwistStamped, or not CDR.
    """
    candidates = [name] if name.startswith('/') else ['/' + name, name]
    for candidate in candidates:
        info = bag.topics.get(candidate)
        if info is not None:
            break
    else:
        have = ', '.join(f'{t.name} ({t.type})' for t in bag.topics.values()) or 'none'
        raise ReplayError(f"{bag.path}: no command topic '{name}' (topics: {have}); choose "
                          'one with --topic')
    if info.type not in TWIST_TYPES:
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{info.name}' has message type '{info.type}'; replay needs "
            f"{' or '.join(TWIST_TYPES)}")
    if info.serialization_format != 'cdr':
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{info.name}' is encoded as '{info.serialization_format}', "
            'not cdr')
    return info


@dataclass
class Commands:
    """The decoded commands of a bag, in file order."""

    raw: RawBatch
    time_ns: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    notes: List[str] = field(default_factory=list)  # commands dropped, and why


def read_commands(bag: BagReader, info: TopicInfo) -> Commands:
    """
    Read and decode every command of ``info`` (numpy fast path over the chunks).

    A command the node would drop (a non-finite field, a velocity beyond
    :data:`~diffdrive_ros.core.limits.COMMAND_BOUND`) or a record that does not decode gets a
    NaN velocity, so :func:`simulate` drops it; :attr:`Commands.notes` says how many and why.

    :raises ReplayError: if no command could be read.
    :raises UnknownMessageTypeError: if no record is CDR_LE (PL_CDR and others are refused by
        name rather than decoded wrongly).
    """
    raw = bag.read_raw([info.name])
    stamped = info.type.endswith('TwistStamped')
    if len(raw.log_time_ns) == 0:
        raise ReplayError(f"{bag.path}: topic '{info.name}' has no readable messages")
    kinds = cdr.encapsulation_kinds(raw.data, raw.starts, raw.sizes)
    if not np.any(kinds == cdr.CDR_LE):
        common = int(np.bincount(kinds + 1).argmax()) - 1
        name = cdr.ENCAPSULATION_NAMES.get(common, 'not a CDR header')
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{info.name}': the messages are encoded as {name} "
            f'(header 00 {common & 0xff:02x}); replay parses only CDR_LE')
    linear, angular, stamp = cdr.twist_records(raw.data, raw.starts, raw.sizes, stamped,
                                               invalid='nan', kinds=kinds)
    times = raw.log_time_ns.astype(np.int64)
    if stamp is not None:
        times = np.where(stamp != 0, stamp, times)
    unreadable = int(np.count_nonzero(kinds != cdr.CDR_LE))
    good = np.isfinite(linear).all(axis=1) & np.isfinite(angular).all(axis=1)
    v = np.where(good, linear[:, 0], np.nan)
    omega = np.where(good, angular[:, 2], np.nan)
    refused = ~commands_ok(v, omega)
    notes = []
    if unreadable or np.any(refused):
        bad = int(np.count_nonzero(refused)) - unreadable
        if unreadable:
            notes.append(f"{bag.path}: topic '{info.name}': {unreadable} commands are not "
                         'CDR_LE or too short; dropped')
        if bad:
            first = int(np.argmax(refused & (kinds == cdr.CDR_LE)))
            why = command_problem(float(linear[first, 0]), float(angular[first, 2]))
            if why is None:
                why = 'non-finite field'
            notes.append(f"{bag.path}: topic '{info.name}': {bad} commands dropped as the "
                         f'node drops them (the first at {int(raw.log_time_ns[first])} ns: '
                         f'{why})')
    if stamp is not None:
        wild = _wild_stamps(raw.log_time_ns, stamp) & np.isfinite(v)
        if np.any(wild):
            v, omega = np.where(wild, np.nan, v), np.where(wild, np.nan, omega)
            first = int(np.argmax(wild))
            notes.append(f"{bag.path}: topic '{info.name}': {int(np.count_nonzero(wild))} "
                         'commands dropped: their header.stamp is further from their receive '
                         'time than the bag is long (the first at '
                         f'{int(raw.log_time_ns[first])} ns, stamped {int(stamp[first])} ns)')
    return Commands(raw, times, v, omega, notes)


#: A stamp may differ from its receive time (after the bag's median offset) by this much, or by
#: the command topic's receive-time span if longer (sim time at another rate drifts).
STAMP_SLACK_NS = 60 * NS_PER_S


def _wild_stamps(log_ns: np.ndarray, stamp_ns: np.ndarray) -> np.ndarray:
    """
    Return which non-zero stamps no clock could have given (a flipped bit, a garbage stamp).

    The offset between receive times and stamps is the median one (sim-time stamps recorded
    with wall-clock receive times have a large, steady offset); a stamp deviating from it by
    more than :data:`STAMP_SLACK_NS` and more than the bag's receive-time span is wild.
    """
    used = stamp_ns != 0
    if not np.any(used):
        return used
    diff = log_ns.astype(np.float64) - stamp_ns.astype(np.float64)
    offset = np.median(diff[used])
    span = float(log_ns.max() - log_ns.min())
    return used & (np.abs(diff - offset) > max(float(STAMP_SLACK_NS), span))


def _rest_tail_ns(config: BaseConfig, cmds: Commands, last_ns: int) -> Optional[int]:
    """Return when the base is at rest after the last command (ns), or None if never."""
    finite = np.isfinite(cmds.v) & np.isfinite(cmds.omega)
    if not np.any(finite):
        return last_ns
    times = cmds.time_ns[finite]
    last = int(times.max())
    if config.cmd_vel_timeout > 0:
        stop = last + int(math.ceil(config.cmd_vel_timeout * NS_PER_S))
    else:
        final = np.argmax(np.where(times == last, np.arange(len(times)), -1))
        if cmds.v[finite][final] != 0.0 or cmds.omega[finite][final] != 0.0:
            return None
        stop = last
    ramp = 0.0
    for values, limits in ((cmds.v[finite], config.linear), (cmds.omega[finite], config.angular)):
        peak = float(np.max(np.abs(values)))
        if not math.isnan(limits.max_velocity):
            peak = min(peak, limits.max_velocity)
        if not math.isnan(limits.max_deceleration) and limits.max_deceleration > 0:
            ramp = max(ramp, peak / limits.max_deceleration)
        elif limits.max_deceleration == 0 and peak > 0:
            return None  # a zero deceleration limit never stops the base
    return stop + int(math.ceil(ramp * NS_PER_S))


def tick_times_ns(t0_ns: int, end_ns: int, rate: float, max_ticks: int = MAX_TICKS,
                  command_times_ns: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the ticks ``t0 + round(k * 1e9 / rate)`` ns for k = 0.. until the first >= end.

    :param max_ticks: refuse more ticks than this (0: no bound).
    :param command_times_ns: the command times, to name the largest gap in the error.
    :raises ReplayError: naming the span, if that would be more than ``max_ticks`` ticks.
    """
    period = NS_PER_S / rate
    span = max(0, end_ns - t0_ns)
    count = int(math.ceil(span / period)) + 1
    if max_ticks and count > max_ticks:
        gap = ''
        if command_times_ns is not None and len(command_times_ns) > 1:
            steps = np.diff(np.sort(command_times_ns).astype(np.float64))
            gap = f'; the largest gap between two commands is {_span_text(steps.max())}'
        raise ReplayError(
            f'the commands span {_span_text(span)} ({t0_ns} to {end_ns} ns): {count} ticks at '
            f'{rate:g} Hz, more than --max-ticks {max_ticks}{gap}. A bag spanning years is '
            'usually damage (a flipped bit in a time, stamps far from the receive times); '
            'pass --max-ticks with a larger bound (or 0) to replay it anyway')
    return t0_ns + np.round(np.arange(count, dtype=np.float64) * period).astype(np.int64)


def _span_text(ns: float) -> str:
    seconds = ns / NS_PER_S
    for unit, size in (('years', 365.25 * 86400), ('days', 86400), ('h', 3600)):
        if seconds >= size:
            return f'{seconds:.0f} s ({seconds / size:.1f} {unit})'
    return f'{seconds:.1f} s'


def usable_times(cmds: Commands) -> np.ndarray:
    """Return the times of the commands the base takes (all of them if it takes none)."""
    usable = np.isfinite(cmds.v) & np.isfinite(cmds.omega)
    return cmds.time_ns[usable] if np.any(usable) else cmds.time_ns


def command_span(config: BaseConfig, cmds: Commands, bag_end_ns: int,
                 rate: float) -> Tuple[int, int, int, Optional[int]]:
    """
    Return when the ticks of a command stream start and end, ns: ``(t0, end, tail, rest)``.

    ``t0`` is the first command, ``end`` the bag's last message on the commands' clock,
    ``tail`` the extra time until the base is at rest (plus two ticks), ``rest`` that moment
    (None if it never rests). The span is that of the commands the base takes (dropped ones
    do not stretch it).
    """
    times = usable_times(cmds)
    t0 = int(times.min())
    last_cmd = int(times.max())
    # the bag's last receive time on the commands' clock (stamps may be sim time while the
    # receive times are wall time, as when a sim-time stream is recorded)
    offset = int(np.median(cmds.raw.log_time_ns.astype(np.float64)
                           - cmds.time_ns.astype(np.float64)))
    end = max(last_cmd, bag_end_ns - offset)
    rest = _rest_tail_ns(config, cmds, last_cmd)
    margin = int(2 * NS_PER_S / rate)
    tail = 0 if rest is None else max(0, rest + margin - end)
    return t0, end, tail, rest


def run_simulation(config: BaseConfig, cmds: Commands, bag_end_ns: int, rate: float,
                   max_ticks: int = MAX_TICKS) -> Tuple[np.ndarray, Dict[str, np.ndarray]]:
    """
    Simulate the whole bag at once; return the tick times (ns) and :func:`simulate`'s arrays.

    Times are passed to the core in seconds relative to the first command, computed from
    integer nanoseconds, so long bags keep full resolution.

    :raises ReplayError: if the ticks would be more than ``max_ticks`` (0: no bound).
    """
    t0, end, tail, rest = command_span(config, cmds, bag_end_ns, rate)
    rel_cmd = (cmds.time_ns - t0) * 1e-9
    for attempt in range(_MAX_TAIL_DOUBLINGS + 1):
        ticks = tick_times_ns(t0, end + tail, rate, max_ticks, usable_times(cmds))
        out = simulate(config, rel_cmd, cmds.v, cmds.omega, (ticks - t0) * 1e-9)
        if rest is None or config.model == 'kinematic' or at_rest(out):
            break
        tail = 2 * tail + int(NS_PER_S)
    return ticks, out


def at_rest(out: Mapping[str, np.ndarray]) -> bool:
    """Return True if the last tick of :func:`simulate`'s arrays is at rest."""
    return all(abs(float(out[k][-1])) < _REST for k in ('v', 'omega', 'true_v', 'true_omega'))


# --------------------------------------------------------------------------- output

class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total = max(1, total)
        self.enabled = enabled
        self._last = -1.0
        self._start = time.monotonic()

    def update(self, done: int, what: str) -> None:
        if not self.enabled:
            return
        frac = min(1.0, done / self.total)
        now = time.monotonic()
        if frac < 1.0 and now - self._last < 0.1:
            return
        self._last = now
        width = 30
        bar = '#' * int(frac * width)
        sys.stderr.write(f'\r{PROG}: [{bar:<{width}}] {100 * frac:5.1f}% {what:<12}'
                         f' {now - self._start:6.1f} s')
        if frac >= 1.0:
            sys.stderr.write('\n')
        sys.stderr.flush()


def _output_topics(writer: BagWriter, info: TopicInfo, tf: bool, truth: bool) -> List[str]:
    reliable = schema_mod.qos_profile()
    topics = [info.name, '/odom', '/joint_states']
    clash = [t for t in ('/odom', '/joint_states', '/tf', '/ground_truth') if t == info.name]
    if clash:
        raise ReplayError(f"command topic '{info.name}' is an output topic of the base")
    writer.add_topic(info.name, info.type, qos=list(info.qos) or None,
                     definition=info.definition or None, type_hash=info.type_hash or None)
    writer.add_topic('/odom', 'nav_msgs/msg/Odometry', qos=[reliable])
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos=[reliable])
    if tf:
        writer.add_topic('/tf', 'tf2_msgs/msg/TFMessage', qos=[schema_mod.qos_profile(depth=100)])
        topics.append('/tf')
    if truth:
        writer.add_topic('/ground_truth', 'nav_msgs/msg/Odometry', qos=[reliable])
        topics.append('/ground_truth')
    return topics


def _command_records(raw: RawBatch) -> Optional[np.ndarray]:
    """Return the raw commands as an ``(n, size)`` array if they all have one size."""
    sizes = raw.sizes
    if len(sizes) and np.all(sizes == sizes[0]) and np.array_equal(
            raw.starts, np.arange(len(sizes), dtype=np.int64) * int(sizes[0])):
        return raw.data[:len(sizes) * int(sizes[0])].reshape(len(sizes), int(sizes[0]))
    return None


def _write(writer: BagWriter, encoder: MessageEncoder, info: TopicInfo, cmds: Commands,
           ticks: np.ndarray, out: Mapping[str, np.ndarray], tf: bool, truth: bool,
           progress: _Progress) -> Dict[str, int]:
    raw = cmds.raw
    records = _command_records(raw)
    cmd_log = raw.log_time_ns
    order = np.argsort(cmd_log, kind='stable')
    if not np.array_equal(order, np.arange(len(order))):
        cmd_log = cmd_log[order]
        if records is not None:
            records = records[order]
    cmd_pub = raw.publish_time_ns[order] if len(order) else raw.publish_time_ns
    finite = np.ones(len(ticks), dtype=bool)
    for key in ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts'):
        arr = out[key]
        finite &= np.isfinite(arr).all(axis=1) if arr.ndim > 1 else np.isfinite(arr)
    n = len(ticks)
    counts = {info.name: 0, '/odom': 0, '/joint_states': 0}
    if tf:
        counts['/tf'] = 0
    if truth:
        counts['/ground_truth'] = 0
    bounds = list(range(0, n, SLAB_TICKS)) + [n]
    # commands go with the slab whose ticks reach their receive time
    cmd_cut = np.searchsorted(cmd_log, ticks[np.array(bounds[1:-1], dtype=np.int64)],
                              side='right') if n > 1 else np.zeros(0, dtype=np.int64)
    cmd_cut = [0] + [int(c) for c in cmd_cut] + [len(cmd_log)]
    _write_slabs(writer, encoder, info, raw, records, order, cmd_log, cmd_pub, cmd_cut, bounds,
                 ticks, out, finite, tf, truth, counts, progress)
    return counts


def _write_slabs(writer: BagWriter, encoder: MessageEncoder,
                 info: TopicInfo, raw: RawBatch, records: Optional[np.ndarray],
                 order: np.ndarray, cmd_log: np.ndarray, cmd_pub: np.ndarray,
                 cmd_cut: List[int], bounds: List[int], ticks: np.ndarray,
                 out: Mapping[str, np.ndarray], finite: np.ndarray, tf: bool, truth: bool,
                 counts: Dict[str, int], progress: _Progress) -> None:
    for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        sel = slice(a, b)
        keep = finite[sel]
        stamps = ticks[sel]
        pose = out['pose'][sel]
        v, w = out['v'][sel], out['omega'][sel]
        angles, speeds = out['wheel_angles'][sel], out['wheel_speeds'][sel]
        efforts = out['wheel_efforts'][sel]
        if not keep.all():
            stamps, pose, v, w = stamps[keep], pose[keep], v[keep], w[keep]
            angles, speeds, efforts = angles[keep], speeds[keep], efforts[keep]
        items: List[Tuple[str, Any, np.ndarray, Any]] = []
        ca, cb = cmd_cut[s], cmd_cut[s + 1]
        if records is not None and cb > ca:
            items.append((info.name, records[ca:cb], cmd_log[ca:cb], cmd_pub[ca:cb]))
        # encoded straight into the output chunks
        items.append(('/odom', encoder.odometry(stamps, pose, v, w, lazy=True), stamps, None))
        items.append(('/joint_states', encoder.joint_states(stamps, angles, speeds, efforts,
                                                            lazy=True), stamps, None))
        if tf:
            items.append(('/tf', encoder.transforms(stamps, pose, lazy=True), stamps, None))
        if truth:
            tp = out['true_pose'][sel]
            tv, tw = out['true_v'][sel], out['true_omega'][sel]
            ok = np.isfinite(tp).all(axis=1) & np.isfinite(tv) & np.isfinite(tw)
            items.append(('/ground_truth', encoder.odometry(ticks[sel][ok], tp[ok], tv[ok],
                                                            tw[ok], truth=True, lazy=True),
                          ticks[sel][ok], None))
        slow = None
        if records is None and cb > ca:
            idx = order[ca:cb]
            slow = ([raw.message(int(i)) for i in idx], cmd_log[ca:cb], cmd_pub[ca:cb])
        # the writer's I/O thread checksums and writes the chunks while the next ones are
        # built (numpy, zlib and file writes release the GIL)
        writer.write_batch(items)
        if slow is not None:
            writer.write_many(info.name, *slow)
        for topic, data, _, _ in items:
            counts[topic] += len(data)
        if slow is not None:
            counts[info.name] += len(slow[0])
        progress.update(b, 'writing')


# --------------------------------------------------------------------------- replay

def replay(bag_path: str, output: str, *, topic: str = 'cmd_vel',
           params: Optional[Mapping[str, Any]] = None, strict: bool = False,
           overwrite: bool = False, compression: str = 'none', chunk_crc: bool = True,
           ground_truth: Optional[bool] = None, progress: Optional[bool] = None,
           warn: Optional[Callable[[str], None]] = None,
           max_ticks: int = MAX_TICKS) -> ReplayResult:
    """
    Replay a bag's commands through the base and write the resulting bag.

    :param bag_path: input bag directory or ``.mcap`` file.
    :param output: output bag directory (written under a temporary name, then renamed).
    :param topic: the command topic (``cmd_vel`` matches ``/cmd_vel``).
    :param params: every base parameter, typed and validated, as :func:`load_parameters`
        returns them (None: the defaults).
    :param strict: make damage in the input an error instead of a warning.
    :param overwrite: replace an existing output.
    :param compression: output chunk compression (``none``, ``zstd``, ``lz4``).
    :param chunk_crc: store the output chunks' CRC-32, as rosbag2 does (the default); False
        writes MCAP's 0, "not computed", which saves up to a quarter of a large replay's time
        but leaves bit flips in the output undetectable.
    :param ground_truth: write ``/ground_truth`` (None: when :func:`realism_on`).
    :param progress: show a progress bar (None: on a terminal, for long bags).
    :param warn: called with each warning line (default: ignored).
    :param max_ticks: refuse a bag needing more ticks than this (0: no bound); see
        :data:`MAX_TICKS`.
    :returns: what was done.
    :raises BagError: on bad input (missing file, not MCAP, damage in strict mode, no command
        topic, unknown type, existing output).
    :raises ParameterError: on a bad parameter.
    """
    values = resolve(BASE_PARAMS, {}) if params is None else params
    config = base_config(values)
    out_path, in_path = check_output(bag_path, output, overwrite, compression)
    notes: List[str] = []

    def note(text: str) -> None:
        if text not in notes:
            notes.append(text)
            if warn is not None:
                warn(text)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', BagWarning)
        with BagReader(in_path, strict=strict) as bag:
            info = find_command_topic(bag, topic)
            cmds = read_commands(bag, info)
            bag_end = bag.end_time_ns
            lost = bag.lost_messages
            report = bag.report()
    for w in caught:
        if issubclass(w.category, BagWarning):
            note(str(w.message))
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    if report:
        note(report)
    for text in cmds.notes:
        note(text)
    rate = values['publish_rate']
    ticks, out = run_simulation(config, cmds, bag_end, rate, int(max_ticks))
    tf = bool(values['enable_odom_tf'])
    truth = realism_on(config) if ground_truth is None else bool(ground_truth)
    show = (sys.stderr.isatty() and len(ticks) >= PROGRESS_TICKS) if progress is None \
        else progress
    bar = _Progress(len(ticks), show)
    encoder = MessageEncoder(values)
    with BagWriter(out_path, compression=compression, overwrite=overwrite,
                   chunk_crc=chunk_crc, io_thread=True) as writer:
        _output_topics(writer, info, tf, truth)
        written = _write(writer, encoder, info, cmds, ticks, out, tf, truth, bar)
    pose = out['pose']
    steps = np.diff(pose[:, :2], axis=0)
    distance = float(np.sum(np.hypot(steps[:, 0], steps[:, 1]))) if len(steps) else 0.0
    final = tuple(float(x) for x in pose[-1]) if len(pose) else tuple(config.initial_pose)
    return ReplayResult(out_path, info.name, len(cmds.time_ns), len(ticks), int(ticks[0]),
                        int(ticks[-1]), distance, final, lost, written, notes)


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


# --------------------------------------------------------------------------- CLI

def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(
        prog=PROG, description='Replay the velocity commands of a rosbag2 MCAP bag through the '
        'simulated base (offline) and write odom, joint_states and /tf to a new bag.')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='input bag directory or .mcap file; or many: bags, directories '
                        'of bags, glob patterns, list files')
    parser.add_argument('-o', '--output', required=True,
                        help='output bag directory; for many bags, the directory that '
                        'receives one output bag per input, named as the input')
    parser.add_argument('--topic', action='append', metavar='TOPIC',
                        help='command topic, Twist or TwistStamped (default cmd_vel); for one '
                        "bag, a glob such as '/robot*/cmd_vel', or --topic given several "
                        'times, replays a fleet: <ns>/odom, <ns>/joint_states per robot and '
                        'one /tf')
    parser.add_argument('--params-file', metavar='FILE',
                        help="base_node parameter YAML (entries for base_node or '/**')")
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override one base_node parameter (repeatable)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--strict', action='store_true',
                        help='fail on a damaged input instead of keeping what is readable')
    parser.add_argument('--no-chunk-crc', dest='chunk_crc', action='store_false',
                        help='store 0 ("not computed") instead of a CRC-32 of every output '
                        'chunk: up to a quarter faster on large bags, no corruption check')
    parser.add_argument('--compression', choices=COMPRESSIONS, default='none',
                        help='output chunk compression (default none, as rosbag2)')
    parser.add_argument('--ground-truth', action='store_true', default=None,
                        help='always write /ground_truth (default: when slip, noise, a true '
                        'geometry or the dynamic model make it differ from odom)')
    batch.add_batch_arguments(parser, work='replay', progress_default=(
        f'on a terminal, for bags of {PROGRESS_TICKS} ticks or more'))
    parser.add_argument('--max-ticks', type=int, default=MAX_TICKS, metavar='N',
                        help=f'refuse a bag whose commands need more than N ticks (default '
                        f'{MAX_TICKS}: 2.3 days at 50 Hz; 0: no bound)')
    parser.add_argument('-q', '--quiet', action='store_true', help='print no summary')
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``replay``; bad input exits 2 with one line."""
    return run(PROG, _main, argv)


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    if args.max_ticks < 0:
        fail(PROG, f'--max-ticks {args.max_ticks}: must be >= 0')
    try:
        values = load_parameters(args.params_file, args.param)
    except ParameterError as err:
        fail(PROG, str(err))
    topics = args.topic or ['cmd_vel']
    fleet = len(topics) > 1 or any(c in topics[0] for c in '*?[')
    if not batch.single_bag(args.bags):
        if fleet:
            fail(PROG, f'--topic {" --topic ".join(topics)}: a fleet replay takes one bag, '
                 f'got {len(args.bags)} inputs')
        args.topic = topics[0]
        return _main_many(args, values)
    if fleet:
        from diffdrive_ros.tools.fleet_replay import fleet_replay

        try:
            result = fleet_replay(args.bags[0], args.output, topics=topics, params=values,
                                  strict=args.strict, overwrite=args.overwrite,
                                  compression=args.compression, chunk_crc=args.chunk_crc,
                                  ground_truth=args.ground_truth, max_ticks=args.max_ticks)
        except ParameterError as err:
            fail(PROG, str(err))
    else:
        try:
            result = replay(args.bags[0], args.output, topic=topics[0], params=values,
                            strict=args.strict, overwrite=args.overwrite,
                            compression=args.compression, chunk_crc=args.chunk_crc,
                            ground_truth=args.ground_truth,
                            progress=args.progress, max_ticks=args.max_ticks)
        except ParameterError as err:
            fail(PROG, str(err))
    for text in result.warnings:  # after success: a failure prints its one error line only
        sys.stderr.write(f'{PROG}: warning: {text}\n')
    if not args.quiet:
        print(result.summary())
    return 0


def replay_item(item: Tuple[str, str], **options: Any) -> ReplayResult:
    """Replay ``item = (bag, output)`` with :func:`replay`'s keyword options (batch work)."""
    return replay(item[0], item[1], **options)


def summary_table(outcomes: Sequence[Any]) -> str:
    """Return the per-bag table of a batch replay."""
    rows = []
    for o in outcomes:
        name = batch.bag_name(Path(o.item[0]))
        if not o.ok:
            rows.append([name, 'FAILED', '', '', '', '', '', '', '', o.error])
            continue
        r = o.value
        x, y, yaw = r.final_pose
        rows.append([name, 'ok', r.commands, r.ticks, f'{r.duration:.2f}', f'{r.distance:.3f}',
                     f'{x:.4f}', f'{y:.4f}', f'{yaw:.4f}', str(r.output)])
    return batch.format_table(['bag', 'status', 'commands', 'ticks', 'duration_s',
                               'distance_m', 'x_m', 'y_m', 'yaw_rad', 'output / error'], rows)


def _main_many(args: argparse.Namespace, values: Mapping[str, Any]) -> int:
    bags = batch.expand_inputs(args.bags)
    out_dir = Path(args.output)
    names: Dict[str, Path] = {}
    for bag in bags:
        name = batch.bag_name(bag)
        if name in names:
            fail(PROG, f'{bag} and {names[name]} would both write {out_dir / name}: rename '
                 'one or replay them separately')
        names[name] = bag
    if out_dir.exists() and not out_dir.is_dir():
        fail(PROG, f'{out_dir}: not a directory (many bags need an output directory)')
    out_dir.mkdir(parents=True, exist_ok=True)
    items = [(str(bag), str(out_dir / batch.bag_name(bag))) for bag in bags]
    work = partial(replay_item, topic=args.topic, params=values, strict=args.strict,
                   overwrite=args.overwrite, compression=args.compression,
                   chunk_crc=args.chunk_crc, ground_truth=args.ground_truth, progress=False,
                   max_ticks=args.max_ticks)
    outcomes = batch.run_batch(work, items, prog=PROG, jobs=args.jobs, scheduler=args.scheduler,
                               progress=args.progress)
    for o in outcomes:
        for text in (o.value.warnings if o.ok else []):
            sys.stderr.write(f'{PROG}: warning: {o.item[0]}: {text}\n')
    if not args.quiet:
        print(summary_table(outcomes))
    failed = [o for o in outcomes if not o.ok]
    if failed:
        fail(PROG, f'{len(failed)} of {len(outcomes)} bags failed (see the table); the others '
             f'were written to {out_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
