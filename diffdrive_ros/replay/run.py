"""
Replay one bag: its commands through the core, on one timeline, into a new bag (the library).

:func:`replay` runs one command topic through what ``base_node`` steps; :func:`fleet_replay`
runs many (one robot per topic) through what ``fleet_node`` steps. Both are the same path
(:func:`_replay_robots`): read the commands (:mod:`.commands`), simulate every robot on one
timeline (:mod:`.timeline`), write the outputs slab by slab (:mod:`.write`), and report what
was dropped through one :class:`~.commands.Notes`. One robot is the fleet case with N = 1.

A fleet robot is named, seeded and placed as ``fleet_node`` does it: its name is its topic's
namespace relative to the fleet's ``namespace`` (``/site/robot3/cmd_vel`` in ``/site`` is
``robot3``), its seed :func:`diffdrive_ros.core.fleet.robot_seed` of that name, and with
``fleet_node`` parameters (``robots``, ``initial_poses``...: :data:`diffdrive_ros.params.fleet.
FLEET_PARAMS`) the robots are those of the ``robots`` list, each at its pose of
:func:`diffdrive_ros.params.fleet.fleet_layout`. With ``base_node`` parameters every robot
starts at ``initial_pose``.

With a map (``grid``, what ``replay --map`` reads) the robots drive in the world a node with that
``map`` builds (:mod:`.world`): collisions inside the step, a ``scan`` per robot, map -> odom on
``/tf``, and the contact count in the result.

Everything is computed with numpy over the whole bag: the command records are decoded straight
out of the chunks, the outputs encoded into fixed-layout records. Two runs give byte-identical
message data.
"""

from dataclasses import dataclass, field
from pathlib import Path
import sys
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple
import warnings

from diffdrive_ros.bag.reader import BagReader, BagWarning, TopicInfo, TWIST_TYPES
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.fleet import robot_seed
from diffdrive_ros.core.grid import Grid
from diffdrive_ros.core.imu import imu_series, ImuSamples
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.core.world import World
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.fleet import base_values, fleet_layout, placement_pitch
from diffdrive_ros.params.imu import imu_config, IMU_NAMES, IMU_PARAMS
from diffdrive_ros.params.spec import resolve, spec_map
from diffdrive_ros.params.world import WORLD_PARAMS
from diffdrive_ros.replay.commands import (find_command_topic, is_glob, match_topics,
                                           namespace_of, Notes, read_commands, ReplayError)
from diffdrive_ros.replay.timeline import MAX_TICKS, realism_on, Robot, simulate_robots
from diffdrive_ros.replay.world import cast_scans, make_world
from diffdrive_ros.replay.write import check_output, Progress, write_outputs
import numpy as np

PROG = 'replay'
#: Show a progress bar (on a terminal) from this many ticks on.
PROGRESS_TICKS = 200_000


@dataclass
class ReplayResult:
    """What a replay of one robot did."""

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
    #: Contacts with the map (with ``grid``; None without a map).
    contacts: Optional[int] = None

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
        if self.contacts is not None:
            lines.append(f'contacts: {self.contacts}')
        if self.lost_messages:
            lines.append(f'{self.lost_messages} input messages lost to damage')
        return '\n'.join(lines)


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
    #: Contacts per robot, in ``robots`` order (with ``grid``; None without a map).
    contacts: Optional[List[int]] = None

    def summary(self) -> str:
        """Return the lines printed after a fleet replay."""
        span = (self.end_ns - self.start_ns) / NS_PER_S
        total = sum(self.written.values())
        lines = [f'replayed {self.commands} commands of {len(self.robots)} robots '
                 f'({", ".join(self.robots)}) over {span:.3f} s ({self.ticks} ticks)',
                 f'wrote {total} messages on {len(self.written)} topics to {self.output}']
        if self.contacts is not None:
            lines.append(f'contacts: {sum(self.contacts)} ('
                         + ', '.join(f'{r} {c}' for r, c in zip(self.robots, self.contacts))
                         + ')')
        if self.lost_messages:
            lines.append(f'{self.lost_messages} input messages lost to damage')
        return '\n'.join(lines)


@dataclass
class _Run:
    robots: List[Robot]
    ticks: np.ndarray
    written: Dict[str, int]
    lost: int
    notes: List[str]
    contacts: Optional[List[int]] = None


def _replay_robots(bag_path: str, output: str, select: Callable[[BagReader], List[Robot]],
                   values: Mapping[str, Any], *, strict: bool, overwrite: bool,
                   compression: str, chunk_crc: bool, ground_truth: Optional[bool],
                   progress: Optional[bool], warn: Optional[Callable[[str], None]],
                   max_ticks: int, grid: Optional[Grid] = None, map_source: str = '',
                   place: Optional[Tuple[float, float]] = None,
                   fleet: Optional[List[str]] = None) -> _Run:
    """
    Read the robots ``select`` picks, simulate them on one timeline, write the output.

    ``place``: no start poses were given, so with a map the robots are placed as the nodes
    place them (:func:`.world.make_world`), with a note saying where. ``fleet``: the whole
    fleet the robots are part of (filled by ``select``; empty: the robots picked), for the
    scans' turns.
    """
    config = base_config(values)
    if grid is not None:  # the world's parameters: the node's, or their defaults
        names = {spec.name for spec in WORLD_PARAMS}
        values = {**values, **resolve(WORLD_PARAMS, {k: v for k, v in values.items()
                                                     if k in names})}
    # the IMU's parameters: the node's, or their defaults (it needs no world)
    values = {**values, **resolve(IMU_PARAMS, {k: v for k, v in values.items()
                                               if k in IMU_NAMES})}
    imu = imu_config(values)
    out_path, in_path = check_output(bag_path, output, overwrite, compression)
    notes = Notes(warn)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', BagWarning)
        with BagReader(in_path, strict=strict) as bag:
            robots = select(bag)
            bag_end = bag.end_time_ns
            lost = bag.lost_messages
            report = bag.report()
    for w in caught:
        if issubclass(w.category, BagWarning):
            notes.add(str(w.message))
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    if report:
        notes.add(report)
    for robot in robots:
        for text in robot.cmds.notes:
            notes.add(text)

    def new_world() -> World:
        nonlocal place
        names = [r.name for r in robots]
        world = make_world(values, grid, names, [int(r.seed) for r in robots],
                           [r.pose for r in robots], map_source or 'the map', place,
                           fleet or None)
        if world.start_poses is not None:  # placed once; the later runs start there too
            for robot, pose in zip(robots, world.start_poses.tolist()):
                robot.pose = tuple(pose)
            notes.add(f"map {map_source or 'the map'}: {world.placement_line(names)}")
        place = None
        return world

    if grid is not None:
        new_world()  # the start poses, checked before the simulation
    ticks, world = simulate_robots(config, robots, bag_end, values['publish_rate'],
                                   int(max_ticks), None if grid is None else new_world)
    contacts = None
    if world is not None:
        contacts = world.contacts.tolist()
        if world.scan_config is not None:
            index, ranges = cast_scans(world, [r.out['true_pose'] for r in robots], ticks)
            for robot, ticks_i, scans in zip(robots, index, ranges):
                robot.out['scan_index'] = ticks_i  # staggered: each robot's own scan ticks
                robot.out['scans'] = scans
    if imu is not None:  # the live nodes' samples (core.imu: the same core, a bag at once)
        index, samples = imu_series(imu, [int(r.seed) for r in robots], ticks,
                                    np.stack([r.out['true_pose'] for r in robots]),
                                    np.stack([r.out['true_v'] for r in robots]),
                                    np.stack([r.out['true_omega'] for r in robots]))
        for i, robot in enumerate(robots):
            robot.out['imu_index'] = index
            robot.out['imu'] = ImuSamples(*(part[i] for part in samples))
    truth = realism_on(config) if ground_truth is None else bool(ground_truth)
    show = (sys.stderr.isatty() and len(ticks) >= PROGRESS_TICKS) if progress is None \
        else progress
    with BagWriter(out_path, compression=compression, overwrite=overwrite,
                   chunk_crc=chunk_crc, io_thread=True) as writer:
        written = write_outputs(writer, values, robots, ticks, bool(values['enable_odom_tf']),
                                truth, Progress(PROG, len(ticks), show), world=world,
                                imu=imu)
    return _Run(robots, ticks, written, lost, notes.lines, contacts)


def _given(values: Mapping[str, Any], poses_given: Optional[bool]) -> bool:
    """Return whether ``initial_pose`` counts as given (``poses_given``, or not the default)."""
    if poses_given is not None:
        return poses_given
    return list(values['initial_pose']) != list(spec_map(BASE_PARAMS)['initial_pose'].default)


def replay(bag_path: str, output: str, *, topic: str = 'cmd_vel',
           params: Optional[Mapping[str, Any]] = None, strict: bool = False,
           overwrite: bool = False, compression: str = 'none', chunk_crc: bool = True,
           ground_truth: Optional[bool] = None, progress: Optional[bool] = None,
           warn: Optional[Callable[[str], None]] = None,
           max_ticks: int = MAX_TICKS, grid: Optional[Grid] = None,
           map_source: str = '', poses_given: Optional[bool] = None) -> ReplayResult:
    """
    Replay a bag's commands through the base and write the resulting bag.

    :param bag_path: input bag directory or ``.mcap`` file.
    :param output: output bag directory (written under a temporary name, then renamed).
    :param topic: the command topic (``cmd_vel`` matches ``/cmd_vel``).
    :param params: every base parameter, typed and validated, as
        :func:`diffdrive_ros.params.files.load_parameters` returns them (None: the defaults).
    :param strict: make damage in the input an error instead of a warning.
    :param overwrite: replace an existing output.
    :param compression: output chunk compression (``none``, ``zstd``, ``lz4``).
    :param chunk_crc: store the output chunks' CRC-32, as rosbag2 does (the default); False
        writes MCAP's 0, "not computed", which saves up to a quarter of a large replay's time
        but leaves bit flips in the output undetectable.
    :param ground_truth: write ``/ground_truth`` (None: when :func:`.timeline.realism_on`).
    :param progress: show a progress bar (None: on a terminal, for long bags).
    :param warn: called with each warning line (they are also in the result).
    :param max_ticks: refuse a bag needing more ticks than this (0: no bound); see
        :data:`.timeline.MAX_TICKS`.
    :param grid: a map to drive in (collisions, ``scan``; the world's parameters from
        ``params``, or their defaults); None: the empty plane.
    :param map_source: the map's file, for errors.
    :param poses_given: whether ``initial_pose`` was given (the node's rule: then a blocked one
        is an error; if not, with a map, the robot is placed as the node places it); None:
        given when it is not the default.
    :returns: what was done.
    :raises BagError: on bad input (missing file, not MCAP, damage in strict mode, no command
        topic, unknown type, existing output).
    :raises ParameterError: on a bad parameter.
    """
    values = resolve(BASE_PARAMS, {}) if params is None else params

    def select(bag: BagReader) -> List[Robot]:
        info = find_command_topic(bag, topic)
        return [Robot(info, '/', '', int(values['seed']), tuple(values['initial_pose']),
                      read_commands(bag, info))]
    given = _given(values, poses_given)
    run = _replay_robots(bag_path, output, select, values, strict=strict, overwrite=overwrite,
                         compression=compression, chunk_crc=chunk_crc,
                         ground_truth=ground_truth, progress=progress, warn=warn,
                         max_ticks=max_ticks, grid=grid, map_source=map_source,
                         place=None if given else placement_pitch(values))
    robot, ticks = run.robots[0], run.ticks
    pose = robot.out['pose']
    steps = np.diff(pose[:, :2], axis=0)
    distance = float(np.sum(np.hypot(steps[:, 0], steps[:, 1]))) if len(steps) else 0.0
    final = tuple(float(x) for x in pose[-1]) if len(pose) else tuple(values['initial_pose'])
    return ReplayResult(Path(output), robot.info.name, len(robot.cmds.time_ns), len(ticks),
                        int(ticks[0]), int(ticks[-1]), distance, final, run.lost, run.written,
                        run.notes, None if run.contacts is None else run.contacts[0])


def _join(namespace: str, name: str) -> str:
    return namespace.rstrip('/') + '/' + name.strip('/')


def bag_fleet(bag: BagReader, infos: Sequence[TopicInfo], namespace: str) -> List[str]:
    """
    Return the fleet a bag's robots came from: every robot with a command topic of that name.

    A glob replay may pick part of a fleet (``/robot[12]/cmd_vel``); the scans' turns are
    ranks among the whole fleet (:func:`diffdrive_ros.core.world.scan_turns` with ``fleet``),
    so the robots picked scan at their live ticks. The fleet is every robot in ``namespace``
    whose command topic has the name of a picked one (``cmd_vel``) and a command type.

    A robot is named as ``fleet_node`` names it, by its topic's whole namespace below the
    fleet's (:func:`relative_name`): ``fleet_node`` takes names with slashes
    (:func:`diffdrive_ros.params.fleet.fleet_layout`), so ``/robot1/sub/cmd_vel`` is robot
    ``robot1/sub``, and a glob picks it as that robot. The fleet's own namespace is none of
    its robots (``fleet_node`` has no robot ``''``): ``/cmd_vel`` in ``/`` is a base's or a
    teleop's, with a world of its own, unless it is picked.

    :param bag: the open bag.
    :param infos: the command topics picked.
    :param namespace: the fleet's namespace.
    :returns: the robots' names (those picked among them).
    """
    bases = {info.name.rsplit('/', 1)[-1] for info in infos}
    own = '/' + namespace.strip('/')
    inside = own.rstrip('/') + '/'
    names = {relative_name(namespace_of(info.name), namespace) for info in infos}
    for info in bag.topics.values():
        ns = namespace_of(info.name)
        if info.name.rsplit('/', 1)[-1] in bases and info.type in TWIST_TYPES and \
                ns.startswith(inside) and ns != own:
            names.add(ns[len(inside):])
    return sorted(names)


def relative_name(topic_namespace: str, namespace: str) -> str:
    """
    Return a robot's name: its topic's namespace relative to the fleet's, as fleet_node names it.

    :raises ReplayError: if the topic is not inside the fleet's namespace.
    """
    inside = namespace.rstrip('/') + '/'
    if not topic_namespace.startswith(inside) or topic_namespace == inside.rstrip('/'):
        raise ReplayError(f"namespace '{topic_namespace}' is not inside the fleet's namespace "
                          f"'{namespace}' (--namespace)")
    return topic_namespace[len(inside):]


def fleet_replay(bag_path: str, output: str, *, topics: Sequence[str] = ('cmd_vel',),
                 params: Optional[Mapping[str, Any]] = None, namespace: str = '/',
                 strict: bool = False, overwrite: bool = False, compression: str = 'none',
                 chunk_crc: bool = True, ground_truth: Optional[bool] = None,
                 progress: Optional[bool] = None, max_ticks: int = MAX_TICKS,
                 warn: Optional[Callable[[str], None]] = None, grid: Optional[Grid] = None,
                 map_source: str = '', poses_given: Optional[bool] = None) -> FleetReplayResult:
    """
    Replay the command topics of several robots of one bag on one timeline.

    :param bag_path: input bag directory or ``.mcap`` file.
    :param output: output bag directory (written under a temporary name, then renamed).
    :param topics: with ``base_node`` parameters, topic names or globs
        (``/robot*/cmd_vel``), one robot each; with ``fleet_node`` parameters, the one
        command topic of every robot, relative (``cmd_vel``: ``<namespace>/<robot>/cmd_vel``).
    :param params: ``base_node`` parameters (every robot starts at ``initial_pose``) or
        ``fleet_node`` ones (with ``robots``: each robot starts at its pose of
        :func:`~diffdrive_ros.params.fleet.fleet_layout`), typed and validated, as
        :func:`diffdrive_ros.params.files.load_parameters` returns them; None: the base
        defaults.
    :param namespace: the namespace ``fleet_node`` ran in; robots are named relative to it.
    :param strict: make damage in the input an error instead of a warning.
    :param overwrite: replace an existing output.
    :param compression: output chunk compression.
    :param chunk_crc: store the output chunks' CRC-32.
    :param ground_truth: write ``<ns>/ground_truth`` (None: when the body can differ).
    :param progress: show a progress bar (None: on a terminal, for long bags).
    :param max_ticks: refuse a bag needing more ticks than this (0: no bound).
    :param warn: called with each warning line (they are also in the result).
    :param grid: a map the fleet drives in (collisions with it and each other, ``scan``);
        None: the empty plane.
    :param map_source: the map's file, for errors.
    :param poses_given: with ``base_node`` parameters, whether ``initial_pose`` was given (as
        :func:`replay`); ``fleet_node``'s are given when ``initial_poses`` is not empty.
    :returns: what was done.
    :raises BagError: on bad input (as :func:`replay`, and topics that match nothing, share a
        namespace or lie outside ``namespace``).
    :raises ParameterError: on a bad parameter.
    """
    values = resolve(BASE_PARAMS, {}) if params is None else params
    layout = fleet_layout(values) if 'robots' in values else None
    base = base_values(values) if layout is not None else values
    ns = '/' + namespace.strip('/')
    fleet: List[str] = []  # a glob's whole fleet in the bag, for the scans' turns

    def select(bag: BagReader) -> List[Robot]:
        if layout is not None:
            names, poses = layout
            if len(topics) != 1 or is_glob(topics[0]) or topics[0].startswith('/'):
                raise ReplayError(f"--topic {' '.join(topics)}: with fleet_node parameters, "
                                  "give the robots' one relative command topic (default "
                                  'cmd_vel)')
            infos = [find_command_topic(bag, _join(_join(ns, name), topics[0]))
                     for name in names]
        else:
            infos = match_topics(bag, topics)
            names = [relative_name(namespace_of(i.name), ns) for i in infos]
            fleet.extend(bag_fleet(bag, infos, ns))
            poses = np.tile(np.asarray(values['initial_pose'], dtype=float), (len(infos), 1))
        return [Robot(info, namespace_of(info.name), name, robot_seed(base['seed'], name),
                      tuple(float(x) for x in pose), read_commands(bag, info))
                for info, name, pose in zip(infos, names, poses)]
    given = bool(values['initial_poses']) if layout is not None else _given(values, poses_given)
    run = _replay_robots(bag_path, output, select, base, strict=strict, overwrite=overwrite,
                         compression=compression, chunk_crc=chunk_crc,
                         ground_truth=ground_truth, progress=progress, warn=warn,
                         max_ticks=max_ticks, grid=grid, map_source=map_source,
                         place=None if given else placement_pitch(values), fleet=fleet)
    robots, ticks = run.robots, run.ticks
    return FleetReplayResult(Path(output), [r.name for r in robots],
                             sum(len(r.cmds.time_ns) for r in robots), len(ticks),
                             int(ticks[0]), int(ticks[-1]), run.lost, run.written, run.notes,
                             run.contacts)


def replay_item(item: Tuple[str, str], **options: Any) -> ReplayResult:
    """Replay ``item = (bag, output)`` with :func:`replay`'s keyword options (batch work)."""
    return replay(item[0], item[1], **options)
