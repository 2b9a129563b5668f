"""
``replay BAG -o OUT --topic '/robot*/cmd_vel'``: the commands of many robots, replayed at once.

Every command topic matched by a glob (or named by ``--topic`` given several times) is one robot,
in the namespace of its topic (``/robot3/cmd_vel`` is robot ``robot3``). All robots share one
tick timeline, ``t0 + k / publish_rate`` from the first command of any of them to the latest end
any of them needs (the rules of :mod:`.replay` per robot), and one run of
:func:`diffdrive_ros.core.fleet.simulate_fleet` steps them all: the core of ``fleet_node``, one
step per tick vectorised over the robots. Robot ``name`` is seeded as ``fleet_node`` seeds it
(:func:`diffdrive_ros.core.fleet.robot_seed`); every robot starts at ``initial_pose``.

The output has, per robot, ``<ns>/odom``, ``<ns>/joint_states`` (and ``<ns>/ground_truth`` as
in :mod:`.replay`) labelled as ``fleet_node`` labels them (frames ``robot3/odom``...), the input
commands copied byte for byte, and one ``/tf`` message per tick with every robot's transform.
A robot replayed alone (``--topic /robot3/cmd_vel -p seed:=<its seed>``) gets the same
numbers on the ticks both runs have, when its commands start with the fleet's (to rounding:
the one-topic replay integrates a kinematic run with cumulative sums, about 1e-14 m here).
"""

from dataclasses import dataclass, field
import fnmatch
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple
import warnings

from diffdrive_ros.bag import schema as schema_mod
from diffdrive_ros.bag.reader import BagReader, BagWarning, TopicInfo
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.base import BaseConfig
from diffdrive_ros.core.fleet import robot_seed, simulate_fleet
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.outputs import EncodedRecords, MessageEncoder, tf_layout
from diffdrive_ros.messages.outputs import transform_columns
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.tools.replay import (at_rest, check_output, command_span, Commands,
                                        find_command_topic, MAX_TICKS, read_commands,
                                        realism_on, ReplayError, SLAB_TICKS, tick_times_ns,
                                        usable_times)
import numpy as np

_GLOB = frozenset('*?[')
_MAX_TAIL_DOUBLINGS = 5


@dataclass
class Robot:
    """One replayed robot: its command topic, namespace, commands and results."""

    info: TopicInfo
    namespace: str
    cmds: Commands
    out: Dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Return the robot's name: its namespace without the leading slash."""
        return self.namespace.strip('/')


@dataclass
class FleetReplayResult:
    """What a fleet replay did."""

    output: Path
    robots: List[str]
    commands: int
    ticks: int
    start_ns: int
    end_ns: int
    lost_messages: int = 0
    written: Dict[str, int] = field(default_factory=dict)
    warnings: List[str] = field(default_factory=list)

    def summary(self) -> str:
        """Return the lines printed after a fleet replay."""
        span = (self.end_ns - self.start_ns) / NS_PER_S
        total = sum(self.written.values())
        lines = [f'replayed {self.commands} commands of {len(self.robots)} robots '
                 f'({", ".join(self.robots)}) over {span:.3f} s ({self.ticks} ticks)',
                 f'wrote {total} messages on {len(self.written)} topics to {self.output}']
        if self.lost_messages:
            lines.append(f'{self.lost_messages} input messages lost to damage')
        return '\n'.join(lines)


def match_topics(bag: BagReader, patterns: Sequence[str]) -> List[TopicInfo]:
    """
    Return the command topics that the names or globs match, sorted, each checked.

    A pattern without a leading ``/`` also matches with one (``robot*/cmd_vel``).

    :raises ReplayError: if a pattern matches nothing (listing the bag's topics) or two
        topics share a namespace.
    """
    names: List[str] = []
    for pattern in patterns:
        if _GLOB & set(pattern):
            full = pattern if pattern.startswith('/') else '/' + pattern
            found = sorted(t for t in bag.topics if fnmatch.fnmatchcase(t, full))
            if not found:
                have = ', '.join(bag.topics) or 'none'
                raise ReplayError(f"{bag.path}: no topic matches '{pattern}' (topics: {have})")
        else:
            found = [find_command_topic(bag, pattern).name]
        names.extend(t for t in found if t not in names)
    infos = [find_command_topic(bag, name) for name in sorted(names)]
    spaces: Dict[str, str] = {}
    for info in infos:
        ns = namespace_of(info.name)
        if ns in spaces:
            raise ReplayError(f"{bag.path}: topics '{spaces[ns]}' and '{info.name}' are in one "
                              f"namespace '{ns}': their outputs would clash")
        spaces[ns] = info.name
    return infos


def namespace_of(topic: str) -> str:
    """Return the namespace of a topic, e.g. ``/robot3`` for ``/robot3/cmd_vel``."""
    parent = topic.rsplit('/', 1)[0]
    return parent or '/'


def _simulate_all(config: BaseConfig, values: Mapping[str, Any], robots: List[Robot],
                  bag_end_ns: int, rate: float, max_ticks: int) -> np.ndarray:
    """Give every robot its results on one shared timeline; return the ticks (ns)."""
    spans = [command_span(config, r.cmds, bag_end_ns, rate) for r in robots]
    times = np.concatenate([usable_times(r.cmds) for r in robots])
    t0 = min(s[0] for s in spans)
    end = max(s[1] for s in spans)
    tail = max(max(0, s[1] + s[2] - end) for s in spans)
    moving = any(s[3] is not None for s in spans)
    seeds = [robot_seed(values['seed'], r.name) for r in robots]
    poses = np.tile(np.asarray(config.initial_pose, dtype=float), (len(robots), 1))
    commands = [((r.cmds.time_ns - t0) * 1e-9, r.cmds.v, r.cmds.omega) for r in robots]
    for _ in range(_MAX_TAIL_DOUBLINGS + 1):
        ticks = tick_times_ns(t0, end + tail, rate, max_ticks, times)
        outs = simulate_fleet(config, poses, seeds, commands, (ticks - t0) * 1e-9)
        for robot, out in zip(robots, outs):
            robot.out = out
        if not moving or config.model == 'kinematic' or all(at_rest(r.out) for r in robots):
            break
        tail = 2 * tail + NS_PER_S
    return ticks


def _finite(out: Mapping[str, np.ndarray], keys: Sequence[str]) -> np.ndarray:
    ok = np.ones(len(out['stamp']), dtype=bool)
    for key in keys:
        arr = out[key]
        ok &= np.isfinite(arr).all(axis=1) if arr.ndim > 1 else np.isfinite(arr)
    return ok


def _write(writer: BagWriter, values: Mapping[str, Any], robots: List[Robot], ticks: np.ndarray,
           tf: bool, truth: bool) -> Dict[str, int]:
    """Add the topics and write every robot's outputs and commands, slab by slab."""
    reliable = schema_mod.qos_profile()
    encoders = [MessageEncoder(values, r.namespace) for r in robots]
    inputs = {r.info.name for r in robots}
    counts: Dict[str, int] = {}
    for robot in robots:
        info = robot.info
        writer.add_topic(info.name, info.type, qos=list(info.qos) or None,
                         definition=info.definition or None, type_hash=info.type_hash or None)
        counts[info.name] = 0
        for topic in ('odom', 'joint_states') + (('ground_truth',) if truth else ()):
            name = f'{robot.namespace.rstrip("/")}/{topic}'
            if name in inputs:
                raise ReplayError(f"command topic '{name}' is an output topic of the fleet")
            msgtype = 'sensor_msgs/msg/JointState' if topic == 'joint_states' \
                else 'nav_msgs/msg/Odometry'
            writer.add_topic(name, msgtype, qos=[reliable])
            counts[name] = 0
    layout = tf_layout([e.frames for e in encoders]) if tf else None
    if tf:
        writer.add_topic('/tf', 'tf2_msgs/msg/TFMessage', qos=[schema_mod.qos_profile(depth=100)])
        counts['/tf'] = 0
    keys = ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts')
    finite = [_finite(r.out, keys) for r in robots]
    n = len(ticks)
    bounds = list(range(0, n, SLAB_TICKS)) + [n]
    for a, b in zip(bounds[:-1], bounds[1:]):
        items: List[Tuple[str, Any, np.ndarray, Any]] = []
        stamps_all = ticks[a:b]
        low = stamps_all[0] if a else np.iinfo(np.int64).min
        high = stamps_all[-1] if b < n else np.iinfo(np.int64).max
        for robot, enc, ok in zip(robots, encoders, finite):
            out, keep = robot.out, ok[a:b]
            stamps = stamps_all[keep]

            def rows(key: str) -> np.ndarray:
                return out[key][a:b][keep]
            ns = robot.namespace.rstrip('/')
            raw = robot.cmds.raw
            mine = np.flatnonzero((raw.log_time_ns > low) & (raw.log_time_ns <= high)) \
                if a else np.flatnonzero(raw.log_time_ns <= high)
            mine = mine[np.argsort(raw.log_time_ns[mine], kind='stable')]
            if mine.size:
                items.append((robot.info.name, [raw.message(int(i)) for i in mine],
                              raw.log_time_ns[mine], raw.publish_time_ns[mine]))
            items.append((f'{ns}/odom', enc.odometry(stamps, rows('pose'), rows('v'),
                                                     rows('omega'), lazy=True), stamps, None))
            items.append((f'{ns}/joint_states', enc.joint_states(
                stamps, rows('wheel_angles'), rows('wheel_speeds'), rows('wheel_efforts'),
                lazy=True), stamps, None))
            if truth:
                good = _finite(out, ('true_pose', 'true_v', 'true_omega'))[a:b]
                items.append((f'{ns}/ground_truth', enc.odometry(
                    stamps_all[good], out['true_pose'][a:b][good], out['true_v'][a:b][good],
                    out['true_omega'][a:b][good], truth=True, lazy=True), stamps_all[good],
                    None))
        if layout is not None:
            every = np.logical_and.reduce([ok[a:b] for ok in finite])
            columns: Dict[str, np.ndarray] = {}
            for i, robot in enumerate(robots):
                columns.update(transform_columns(stamps_all[every],
                                                 robot.out['pose'][a:b][every],
                                                 f'transforms[{i}].'))
            items.append(('/tf', EncodedRecords(layout, int(every.sum()), columns),
                          stamps_all[every], None))
        writer.write_batch(items)
        for topic, data, _, _ in items:
            counts[topic] += len(data)
    return counts


def fleet_replay(bag_path: str, output: str, *, topics: Sequence[str],
                 params: Optional[Mapping[str, Any]] = None, strict: bool = False,
                 overwrite: bool = False, compression: str = 'none', chunk_crc: bool = True,
                 ground_truth: Optional[bool] = None, max_ticks: int = MAX_TICKS,
                 warn: Optional[Callable[[str], None]] = None) -> FleetReplayResult:
    """
    Replay the command topics of several robots of one bag on one timeline.

    :param bag_path: input bag directory or ``.mcap`` file.
    :param output: output bag directory (written under a temporary name, then renamed).
    :param topics: topic names or globs (``/robot*/cmd_vel``).
    :param params: base parameters shared by every robot; defaults otherwise.
    :param strict: make damage in the input an error instead of a warning.
    :param overwrite: replace an existing output.
    :param compression: output chunk compression.
    :param chunk_crc: store the output chunks' CRC-32.
    :param ground_truth: write ``<ns>/ground_truth`` (None: when the body can differ).
    :param max_ticks: refuse a bag needing more ticks than this (0: no bound).
    :param warn: called with each warning line (they are also in the result).
    :returns: what was done.
    :raises BagError: on bad input (as :func:`.replay.replay`, and topics that match nothing
        or share a namespace).
    :raises ParameterError: on a bad parameter.
    """
    values = resolve(BASE_PARAMS, {}) if params is None else params
    config = base_config(values)
    out_path, in_path = check_output(bag_path, output, overwrite, compression)
    notes: List[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', BagWarning)
        with BagReader(in_path, strict=strict) as bag:
            robots = [Robot(info, namespace_of(info.name), read_commands(bag, info))
                      for info in match_topics(bag, topics)]
            bag_end = bag.end_time_ns
            lost = bag.lost_messages
            report = bag.report()
    for w in caught:
        if issubclass(w.category, BagWarning) and str(w.message) not in notes:
            notes.append(str(w.message))
    if report:
        notes.append(report)
    if warn is not None:
        for text in notes:
            warn(text)
    ticks = _simulate_all(config, values, robots, bag_end, values['publish_rate'],
                          int(max_ticks))
    truth = realism_on(config) if ground_truth is None else bool(ground_truth)
    with BagWriter(out_path, compression=compression, overwrite=overwrite,
                   chunk_crc=chunk_crc, io_thread=True) as writer:
        written = _write(writer, values, robots, ticks, bool(values['enable_odom_tf']), truth)
    return FleetReplayResult(out_path, [r.name for r in robots],
                             sum(len(r.cmds.time_ns) for r in robots), len(ticks),
                             int(ticks[0]), int(ticks[-1]), lost, written, notes)
