"""
The world side of ``base_node`` and ``fleet_node``: one helper, ``base_node`` is the case N = 1.

:func:`build_world` turns the parameters (:data:`diffdrive_ros.params.world.WORLD_PARAMS`) into
a :class:`diffdrive_ros.core.world.World`, or ``None`` when ``map`` and ``map_topic`` are empty:
then the nodes create nothing of this module and run exactly as without a world. With a world,
:class:`NodeWorld` owns, for one robot or N:

=============================  =====================================  ==========================
name                           type                                   note
=============================  =====================================  ==========================
``map``                        nav_msgs/OccupancyGrid                 the node's (one per fleet),
                                                                      transient-local, depth 1
``<robot>/scan``               sensor_msgs/LaserScan                  ``scan.rate``, raw CDR
``<robot>/initialpose`` (sub)  geometry_msgs/PoseWithCovarianceStamped  in ``map``, RViz's 2D
                                                                      Pose Estimate
``map_topic`` (sub)            nav_msgs/OccupancyGrid                 instead of the ``map`` file
``/tf_static``                 tf2_msgs/TFMessage                     base -> base_scan (mount)
``map_server/map`` (service)   nav_msgs/srv/GetMap                    the map, when it is ours
=============================  =====================================  ==========================

(``<robot>/`` is empty for ``base_node``; with ``tf_topic: tf`` the static transforms go on
``<robot>/tf_static``.) The map has one owner: with ``map_topic`` a map_server publishes it
and this node neither publishes ``map`` nor offers ``map_server/map``; with a ``map`` file
both are ours (nav2_loopback_sim asks ``map_server/map`` for its map, as Nav2's map_server
names the service: ``<node name>/map``). The collisions run inside the simulators' step
(the world is handed to :class:`~diffdrive_ros.core.base.BaseSimulator` and
:class:`~diffdrive_ros.core.fleet.FleetSimulator`); map -> odom goes out in the nodes' own
TFMessage (unless ``enable_map_tf`` is false). :meth:`NodeWorld.tick`, called after each
step, applies the ``initialpose`` requests received since the last tick, publishes the scans
that are due (staggered, :meth:`~diffdrive_ros.core.world.World.scans_due`: each robot at its
own phase, a share of the fleet per tick; the robots due in one
:meth:`~diffdrive_ros.core.world.World.scan` call, encoded with numpy by
:class:`~diffdrive_ros.messages.outputs.ScanEncoder`) and logs the contact count at most every
5 s when it changed.
"""

import array
from pathlib import Path
from typing import Any, Callable, List, Mapping, Optional, Sequence, Union

from diffdrive_ros.core import contact, raycast
from diffdrive_ros.core.geometry import quaternion_problem, quaternion_to_yaw, yaw_to_quaternion
from diffdrive_ros.core.scan_threads import ScanThreads, thread_count
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.core.world import scan_turns, START_LIMIT, World
from diffdrive_ros.messages.frames import MAP_FRAME, OutputFrames, robot_name, scan_frame
from diffdrive_ros.messages.outputs import ScanEncoder
from diffdrive_ros.nodes.common import RELIABLE_10
from diffdrive_ros.nodes.entities import create_subscriptions
from diffdrive_ros.nodes.outputs import LABELS, publish_static, static_topics
from diffdrive_ros.params.fleet import placement_fix, placement_pitch
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.params.world import scan_config, world_enabled
from diffdrive_ros.world.mapfile import load_map, MapError, origin_yaw_note, place_origin
from diffdrive_ros.world.occupancy import grid_from_occupancy, OccupancyError
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import LaserScan

#: map_server's QoS for ``map``: reliable, transient-local, keep-last 1.
MAP_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The GetMap service of a map_server named ``map_server`` (nav2_map_server map_server.cpp:
#: ``<node name>/map``), which nav2_loopback_sim calls; relative to the node's namespace.
MAP_SERVICE = 'map_server/map'
_LOG_EVERY_NS = 5 * NS_PER_S
_POLL_HZ = 10.0

#: ``place(robot, pose)``: move robot i's true body (the simulator's ``place``).
Place = Callable[[int, np.ndarray], None]


def build_world(values: Mapping[str, Any], poses: Any, names: Sequence[str],
                seeds: Sequence[int], pose_parameter: str,
                previous: Optional[World] = None, given: bool = True,
                warn: Optional[Callable[[str], None]] = None) -> Optional[World]:
    """
    Build the world the parameters ask for, or ``None`` for none (``map`` and ``map_topic`` empty).

    The world's parameters are read-only, so a node builds it once (while its parameters are
    checked at start-up); at a later check ``previous`` is kept and only the poses are checked.

    :param values: the node's typed parameter values.
    :param poses: ``(N, 3)`` start poses (in ``map``).
    :param names: the robots' names, for messages (``''``: the node's own robot).
    :param seeds: the robots' noise seeds (scan noise draws a stream of its own from each).
    :param pose_parameter: the parameter the start poses come from, for the error.
    :param previous: the world built before, if any.
    :param given: whether the start poses were given (the parameter set); if not, there is a
        map file and a body is not clear at ``poses``, the robots are placed in free space
        (:meth:`World.place`, :attr:`World.start_poses`), the same places replay chooses.
    :param warn: the node's warning logger: the map file's origin yaw, once, if it is not 0
        (``map_origin_yaw``).
    :returns: the world.
    :raises ParameterError: one line naming the map file and its problem, a scan
        configuration the core refuses, ``map`` and ``map_topic`` both set, a start pose
        off the map, beyond the bound, or whose body overlaps an obstacle or another robot
        (saying which), or a map with no room for the robots placed.
    """
    if previous is not None:
        if not given and previous.start_poses is not None:
            poses = previous.start_poses
        _check_poses(previous, values, poses, names, pose_parameter)
        return previous
    if not world_enabled(values):
        return None
    if values['map'] and values['map_topic']:
        raise ParameterError('map_topic', values['map_topic'],
                             'must be empty when map (a file) is set: choose one source')
    scan = scan_config(values)
    grid = None
    if values['map']:
        try:
            grid = load_map(values['map'], unknown_occupied=values['unknown_occupied'],
                            origin_yaw=values['map_origin_yaw'], warn=warn)
        except MapError as err:
            raise ParameterError('map', values['map'], str(err)) from None
    world = World(grid, values['footprint_radius'], len(names), scan, seeds,
                  values['publish_rate'], scan_turns(names))
    if not given and grid is not None:
        try:
            poses = world.place(poses, *placement_pitch(values))
        except ValueError as err:
            raise ParameterError(pose_parameter, values.get(pose_parameter, ''),
                                 f"in map {values['map']}: {err}: "
                                 + placement_fix(pose_parameter, len(names)))
    _check_poses(world, values, poses, names, pose_parameter)
    contact.warm_up()  # numba's kernels now, not in the first contact's or scan's tick
    if scan is not None:
        raycast.warm_up()
    return world


def _check_poses(world: World, values: Mapping[str, Any], poses: Any, names: Sequence[str],
                 pose_parameter: str) -> None:
    problem = world.start_refusal(poses, [n or 'the robot' for n in names])
    if problem is not None:
        raise ParameterError(pose_parameter, values.get(pose_parameter, ''),
                             f"in map {values['map'] or values['map_topic']}: "
                             f'{problem}; change {pose_parameter}, or leave it '
                             'unset to place the robots in free space')


def occupancy_message(grid: Any, stamp_ns: int) -> OccupancyGrid:
    """
    Build the ``nav_msgs/OccupancyGrid`` of a grid, as map_server publishes it.

    :param grid: the :class:`diffdrive_ros.core.grid.Grid`.
    :param stamp_ns: the stamp (and ``info.map_load_time``), ns.
    """
    msg = OccupancyGrid()
    msg.header.frame_id = MAP_FRAME
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), NS_PER_S)
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = grid.resolution
    msg.info.width = grid.width
    msg.info.height = grid.height
    x, y, yaw = grid.origin
    msg.info.origin.position.x = x
    msg.info.origin.position.y = y
    _, _, qz, qw = yaw_to_quaternion(yaw)
    msg.info.origin.orientation.z = float(qz)
    msg.info.origin.orientation.w = float(qw)
    msg.data = array.array('b', grid.values.tobytes())
    return msg


class NodeWorld:
    """
    The world's topics of one node, for robots ``robots`` (``['']`` for ``base_node``).

    :param node: the node (clock, logger; holds ``map`` and ``map_topic``).
    :param world: the core world (also given to the simulator).
    :param robots: robot names relative to the node (``''``: the node's own robot).
    :param namespaces: each robot's full namespace (frame prefixes).
    :param params: the node's parameter values.
    :param place: moves a robot's true body (``initialpose`` accepted).
    :param io: the hidden node of ``fleet_node`` that holds per-robot entities, polled at the
        tick, or one such node per robot; ``None``: per-robot entities on ``node``, with
        callbacks.
    """

    def __init__(self, node: Node, world: World, robots: Sequence[str],
                 namespaces: Sequence[str], params: Mapping[str, Any], place: Place,
                 io: Union[None, Node, Sequence[Node]] = None) -> None:
        """Create the publishers and subscriptions, publish the map and the static frames."""
        self.world = world
        self.robots = list(robots)
        self._node = node
        self._io = io
        self._place = place
        self._clock = node.get_clock()
        self._logger = node.get_logger()
        owners = [node] * len(self.robots) if io is None \
            else [io] * len(self.robots) if isinstance(io, Node) else list(io)
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._map_source = params['map'] or params['map_topic']
        self._map_file = bool(params['map'])
        #: Maps taken from ``map_topic``, and refused (malformed), so far.
        self.maps_taken = 0
        self.maps_refused = 0
        self._unknown_occupied = params['unknown_occupied']
        self._origin_yaw = params['map_origin_yaw']
        self._yaw_warned = False
        self._tick_rate = params['publish_rate']
        if params['map_topic']:  # a map_server publishes it: no map of our own
            sub = node.create_subscription(OccupancyGrid, params['map_topic'], self._on_map,
                                           MAP_QOS)
            self._map_source = sub.topic_name  # resolved in the node's namespace
        else:
            self._map_pub = node.create_publisher(OccupancyGrid, 'map', MAP_QOS,
                                                  event_callbacks=quiet)
            self._map_msg = occupancy_message(world.grid, self._clock.now().nanoseconds)
            self._map_pub.publish(self._map_msg)
            self._map_service = node.create_service(GetMap, MAP_SERVICE, self._on_get_map)
        #: The ``initialpose`` requests not yet applied: (robot, pose, frame).
        self._requests: List[tuple] = []
        self._pose_subs = []
        for i, name in enumerate(self.robots):
            topic = robot_name(name, 'initialpose')
            if io is None:
                self._pose_subs.append(node.create_subscription(
                    PoseWithCovarianceStamped, topic,
                    lambda msg, i=i: self._requests.append((i, msg)), RELIABLE_10,
                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False)))
            else:  # raw, taken by hand: an empty take costs a third of a message take's
                self._pose_subs.append(create_subscriptions(
                    owners[i], PoseWithCovarianceStamped, [topic], RELIABLE_10)[0])
        self._pose_takes = [sub.handle.take_message for sub in self._pose_subs]
        self._poll_every = max(1, int(params['publish_rate'] / _POLL_HZ))
        self._ticks = 0
        scan = world.scan_config
        self._scan_pubs: List[Any] = []
        self._namespaces = list(namespaces)
        self._owners = owners
        self._static_pubs: List[Any] = []
        self._scan_counts: List[Any] = []
        if scan is not None:
            writers = [owners[i].create_publisher(LaserScan, robot_name(name, 'scan'),
                                                  RELIABLE_10, event_callbacks=quiet).handle
                       for i, name in enumerate(self.robots)]
            self._scan_pubs = [writer.publish_raw for writer in writers]
            self._scan_counts = [writer.get_subscription_count for writer in writers]
            self._label_scans(params)
        #: The tick's scan casts, shared with ``scan.threads - 1`` worker threads.
        self.casts = ScanThreads(world, thread_count(params['scan.threads'], len(self.robots))
                                 if scan is not None else 1)
        self._logged_contacts = 0
        self._last_log = None
        self._true_poses: Optional[np.ndarray] = None
        if world.start_poses is not None:
            self._logger.info(f'map {self._map_source}: {world.placement_line(self.robots)}')

    def _on_get_map(self, request: Any, response: Any) -> Any:
        """Answer GetMap with the map we publish (nav2_map_server's ``map_server/map``)."""
        response.map = self._map_msg
        return response

    def _label_scans(self, params: Mapping[str, Any]) -> None:
        """
        Label the scans (each robot's frame, prefixed like base_link) and latch base -> scan.

        Every robot's base -> base_scan is published latched, without robot_state_publisher;
        a relabel destroys the old writers and latches anew (as the outputs' own).
        """
        frames = [scan_frame(params, ns) for ns in self._namespaces]
        self._scans = ScanEncoder(frames, self.world.scan_config)
        for owner, pub in self._static_pubs:
            owner.destroy_publisher(pub)
        bases = [OutputFrames.from_params(params, ns).base_frame for ns in self._namespaces]
        mount = np.asarray(self.world.scan_config.mount, dtype=float)[None, :]
        self._static_pubs = publish_static(
            self._owners, static_topics(self.robots, params['tf_topic']),
            [[(b, f)] for b, f in zip(bases, frames)], [mount] * len(bases),
            self._clock.now().nanoseconds)

    def relabel(self, params: Mapping[str, Any], changed: Any) -> None:
        """
        Relabel the scans if a changed parameter is a label (:data:`.outputs.LABELS`).

        :param params: the node's parameter values, the change applied.
        :param changed: the names of the changed parameters.
        """
        if self.world.scan_config is not None and LABELS & set(changed):
            self._label_scans(params)

    def describe(self) -> str:
        """
        Say what the world is, for the nodes' ``ready`` line: the map, its size, the scan.

        For example ``map warehouse.yaml: 620 x 420 cells of 0.05 m (31 x 21 m), scan 10 Hz``;
        with ``map_topic``, the topic resolved in the node's namespace (and the map taken so
        far, if any). The map file is named by its file name (the parameter holds the whole
        path), escaped (:func:`~diffdrive_ros.core.text.peer_text`): a name with a newline or
        an escape sequence stays in the one line. The scan rate is the one published: at most
        one scan per tick (:meth:`~diffdrive_ros.core.world.World.scans_due`), so a
        ``scan.rate`` above ``publish_rate`` gives ``publish_rate``, and the line says so. More
        than one thread casting the scans (``scan.threads``, auto by default) is said too:
        ``scan 10 Hz on 2 threads``.
        """
        grid = self.world.grid
        source = f'map {peer_text(Path(self._map_source).name)}' if self._map_file \
            else f'map from topic {self._map_source}'
        if grid is None:
            size = ' (none yet)'
        else:
            size = (f': {grid.width} x {grid.height} cells of {grid.resolution:g} m '
                    f'({grid.width * grid.resolution:g} x {grid.height * grid.resolution:g} m)')
        scan = self.world.scan_config
        if scan is None:
            return source + size + ', no scan'
        threads = '' if self.casts.threads == 1 else f' on {self.casts.threads} threads'
        if scan.rate > self._tick_rate:
            return source + size + (f', scan {self._tick_rate:g} Hz (scan.rate {scan.rate:g} '
                                    'Hz: one scan per tick at most)') + threads
        return source + size + f', scan {scan.rate:g} Hz{threads}'

    # -- the map topic -------------------------------------------------------------------------

    def _on_map(self, msg: OccupancyGrid) -> None:
        """Take a map_server's map; a malformed one is refused and the last good one kept."""
        o = msg.info.origin
        yaw = float(quaternion_to_yaw(o.orientation.x, o.orientation.y, o.orientation.z,
                                      o.orientation.w))
        origin = (o.position.x, o.position.y, yaw)
        try:
            grid = grid_from_occupancy(msg.data, msg.info.width, msg.info.height,
                                       msg.info.resolution,
                                       place_origin(origin, self._origin_yaw),
                                       unknown_occupied=self._unknown_occupied)
        except OccupancyError as err:
            self.maps_refused += 1
            self._logger.warning(f'map from {self._map_source} refused: {err}; keeping the '
                                 + ('last good map' if self.world.grid is not None
                                    else 'empty plane until a good one arrives'))
            return
        note = origin_yaw_note(self._map_source, yaw, self._origin_yaw)
        if note is not None and not self._yaw_warned:  # once, as for a map file
            self._yaw_warned = True
            self._logger.warning(note)
        self.world.set_grid(grid)
        self.maps_taken += 1
        self._logger.info(f'map from {self._map_source}: {grid.width} x {grid.height} cells '
                          f'at {grid.resolution:g} m')
        if self._true_poses is not None:
            for problem in self.world.start_problems(self._true_poses,
                                                     [n or 'the robot' for n in self.robots],
                                                     limit=START_LIMIT):
                self._logger.warning(f'map from {self._map_source}: {problem}; it may move '
                                     'out, not deeper')

    # -- the tick ------------------------------------------------------------------------------

    def map_to_odom(self) -> np.ndarray:
        """Return the ``(N, 3)`` map -> odom transforms to publish."""
        return self.world.map_to_odom

    def reset(self, robots: Any) -> None:
        """
        Put map -> odom back to the identity for robots reset to their start (reset_odometry).

        :param robots: indices.
        """
        m = self.world.map_to_odom.copy()
        m[robots] = 0.0
        self.world.map_to_odom = m

    def tick(self, now: int, out: Any, meanwhile: Optional[Callable[[], None]] = None) -> None:
        """
        After a step: apply ``initialpose`` requests, cast and publish due scans, log contacts.

        The due scans are cast from the new poses (after the ``initialpose`` requests), on
        ``scan.threads`` threads (:class:`~diffdrive_ros.core.scan_threads.ScanThreads`):
        the workers start, ``meanwhile`` runs on this thread (the node publishes its odometry,
        joint states and tf, map -> odom included), then this thread casts what is left and
        publishes the scans. So the messages, their stamps and their order are the same with
        one thread or several. A worker's exception is logged in one line, once; the scans are
        then cast on this thread alone.

        :param now: the tick time, ns.
        :param out: the step's :class:`~diffdrive_ros.core.base.StepOutput` (one robot or N).
        :param meanwhile: what the node does while the workers cast (its outputs), or None.
        """
        self._ticks += 1
        if self._io is not None:
            self._poll_poses()
        true_poses = np.atleast_2d(out.true_pose)
        if self._requests:
            true_poses = self._teleport(true_poses, np.atleast_2d(out.pose))
        self._true_poses = true_poses
        due = self.world.scans_due(now) if self._scan_pubs else ()
        if len(due):  # the robots whose turn it is (staggered), in one cast and one encoding
            self.casts.start(true_poses, due)
        try:
            if meanwhile is not None:
                meanwhile()
        finally:
            ranges = self.casts.finish() if len(due) else None
            failure = self.casts.take_failure()
            if failure is not None:
                self._logger.error(f'scan thread: {failure}; the scans are cast on the '
                                   "tick's thread alone from now on")
        if len(due):
            # every due robot is cast (its noise draws as in replay, read or not); only those
            # whose writer a reader matches now are encoded and written (a count costs a
            # fifteenth of a write; a reader that comes gets the robot's next scan)
            counts = self._scan_counts
            read = [k for k, i in enumerate(due.tolist()) if counts[i]() > 0]
            if read:
                sel = due[read] if len(read) < len(due) else due
                rows = ranges[read] if len(read) < len(due) else ranges
                for i, msg in zip(sel.tolist(), self._scans.encode(now, rows, sel)):
                    self._scan_pubs[i](msg)
        self._log_contacts(now)

    def _poll_poses(self) -> None:
        """
        Take the waiting ``initialpose`` requests of a share of the robots, in turn.

        Each robot's every few ticks (about :data:`_POLL_HZ`), the robots spread over the
        ticks (as the reset services are), not all of them on one tick.
        """
        takes = self._pose_takes
        every = self._poll_every
        share = -(-len(takes) // every)
        first = (self._ticks % every) * share
        for i in range(first, min(len(takes), first + share)):
            got = takes[i](PoseWithCovarianceStamped, True)
            while got is not None:
                self._requests.append((i, deserialize_message(got[0],
                                                              PoseWithCovarianceStamped)))
                got = takes[i](PoseWithCovarianceStamped, True)

    def _teleport(self, true_poses: np.ndarray, odom: np.ndarray) -> np.ndarray:
        requests, self._requests = self._requests, []
        true_poses = true_poses.copy()
        for i, msg in requests:
            who = f'{self.robots[i]}: ' if self.robots[i] else ''
            frame = msg.header.frame_id
            if frame not in ('', MAP_FRAME):
                self._logger.warning(f'{who}initialpose refused: frame '
                                     f"'{peer_text(frame)}' is not '{MAP_FRAME}'")
                continue
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            pose = np.array([p.x, p.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w))])
            problem = quaternion_problem(q.x, q.y, q.z, q.w) or self.world.teleport(
                i, pose, true_poses, odom[i], names=[n or 'the robot' for n in self.robots])
            if problem is not None:
                self._logger.warning(f'{who}initialpose refused: {problem}')
                continue
            self._place(i, pose)
            true_poses[i] = pose
            x, y, yaw = pose.tolist()
            self._logger.info(f'{who}initialpose: body moved to x={x:g} y={y:g} yaw={yaw:g}; '
                              'odometry continues, map -> odom absorbs the jump')
        return true_poses

    def finish(self) -> None:
        """
        Log the contact count once more if it changed since the last line (the node stops).

        The ticks log a changed count at most every 5 s; this line makes the log end with the
        run's final count, so a tool reading it (``demo --world``) need not wait 5 s for it.
        The scan workers end (:meth:`~diffdrive_ros.core.scan_threads.ScanThreads.close`).
        """
        self.casts.close()
        self._log_contacts(None)

    def _log_contacts(self, now: Optional[int]) -> None:
        """Log a changed contact count, at most every 5 s of node time (``now=None``: now)."""
        total = int(self.world.contacts.sum())
        if total == self._logged_contacts:
            return
        if now is not None and self._last_log is not None \
                and now - self._last_log < _LOG_EVERY_NS:
            return
        touching = [self.robots[i] or 'the robot'
                    for i in np.flatnonzero(self.world.touching).tolist()]
        shown = ', '.join(touching[:5]) + (f' and {len(touching) - 5} more'
                                           if len(touching) > 5 else '')
        self._logger.info(f'contacts: {total - self._logged_contacts} new, {total} in all'
                          + (f'; in contact now: {shown}' if touching else ''))
        self._logged_contacts = total
        self._last_log = now
