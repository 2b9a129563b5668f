"""
The one output path of ``base_node`` and ``fleet_node``: ``base_node`` is the case N = 1.

:class:`NodeOutputs` owns, for one robot or N, the writers of each robot's odometry and wheel
states and the transforms, and publishes a tick's :class:`~diffdrive_ros.core.base.StepOutput`
through them:

=========================  =====================  ============================================
name                       type                   note
=========================  =====================  ============================================
``<robot>/odom``           nav_msgs/Odometry      odometry pose and twist (eqs. 1.5, 1.10/1.11)
``<robot>/joint_states``   sensor_msgs/JointState wheel angle, speed, effort (left first)
``<robot>/ground_truth``   nav_msgs/Odometry      the true body; only while a reader is there
``tf_topic`` (``/tf``)     tf2_msgs/TFMessage     one message, every robot's odom -> base
``<robot>/tf``             tf2_msgs/TFMessage     ``tf_topic: tf``: a tree per robot
``<robot>/imu``            sensor_msgs/Imu        ``imu.rate`` > 0: the true body
                                                  (:mod:`diffdrive_ros.core.imu`)
``/tf_static``             tf2_msgs/TFMessage     latched, in one message per topic:
                                                  ``footprint_frame_id`` set: base_footprint
                                                  -> base_link; with the IMU: base ->
                                                  ``imu.frame_id`` (``<robot>/tf_static``
                                                  with ``tf_topic: tf``)
=========================  =====================  ============================================

(``<robot>/`` is empty for ``base_node``, whose topics are in its own namespace.) Every message
is encoded as CDR for all robots at once by
:class:`~diffdrive_ros.messages.outputs.FleetEncoder` (numpy, no message object per robot) and
published as bytes, so an output is written once for both nodes, and a base costs less than
filling and serialising rclpy messages (``bench/base_node.py``). With a world, each robot's
map -> odom goes in the same TFMessage, right after its odom -> base (REP 105), unless
``enable_map_tf`` is false (AMCL owns it); with ``enable_odom_tf`` false (robot_localization
owns odom -> base) it goes alone; and ``ground_truth`` is labelled in ``map``. With
``footprint_frame_id`` (Nav2's and nav2_loopback_sim's layout), odom's child is the footprint
frame and the footprint -> base_link identity is latched once (:func:`publish_static`).

The publishers have no QoS event handlers (they never enter an executor's wait set). A writer
no reader matches is not written to (volatile QoS: the message would reach no one): each
robot's writers are asked for readers at every tick up to :data:`ASKED_PER_TICK` robots, and
beyond that about once a second, a share of the robots each tick (2 us a writer). The tf
writers (one, or one per robot with ``tf_topic: tf``) are asked at every tick, as tf2 listeners
come and go: a listener gets the next tick's transforms, and with none the TFMessage, all N
robots' (30 to 200 kB for 300 to 1000 robots in a world), is neither encoded nor written.

The IMU (``imu.rate`` > 0) is stepped at every tick, read or not (its derivatives need every
tick and its noise draws one sample after another, as replay's), and its messages are encoded
and written only for writers a reader matches. It works with and without a world, so its
static transform is published here, for both nodes and both tf layouts.

A robot whose state became non-finite (the core put it back at its last finite pose) is named
in one error line (its IMU forgets its previous tick, as after a reset: no deceleration
spike), and a tick whose output is not finite publishes nothing for that robot; the others
publish as usual.
"""

import math
from typing import Any, List, Mapping, Optional, Sequence

from diffdrive_ros.core.imu import Imu as ImuModel
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.frames import frame_problem, imu_frame, robot_name
from diffdrive_ros.messages.outputs import FleetEncoder, ImuEncoder, static_tf_layout
from diffdrive_ros.messages.outputs import transform_columns
from diffdrive_ros.nodes.common import RELIABLE_10, TF_QOS
from diffdrive_ros.nodes.entities import create_publishers
from diffdrive_ros.params.imu import imu_config
from diffdrive_ros.params.spec import ParameterError
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState

try:  # tf2_msgs is not on PyPI; on a full ROS machine it is there.
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the machine
    TFMessage = None

#: Parameters that change labels (frames, joints, covariances): the encoder is rebuilt.
LABELS = frozenset({'odom_frame_id', 'base_frame_id', 'tf_frame_prefix_enable',
                    'tf_frame_prefix', 'left_wheel_joint', 'right_wheel_joint',
                    'pose_covariance_diagonal', 'twist_covariance_diagonal'})
#: Robots whose writers are asked for readers at every tick; more are asked in turn, each
#: about once a second (:meth:`NodeOutputs.look_for_readers`).
ASKED_PER_TICK = 50
_THROTTLE_S = 5.0
#: tf2_ros's StaticBroadcasterQoS (tf2_ros/qos.hpp): reliable, transient local, keep-last 1.
STATIC_TF_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def check_frames(values: Mapping[str, Any], namespace: str, world: Any) -> None:
    """
    Refuse output frames that cannot form a tf tree (empty, or a frame its own parent).

    The check of both nodes' ``check_parameters`` (:func:`.frames.frame_problem`), at start
    and at every change.

    :param values: the parameter values, the change applied.
    :param namespace: a robot's full namespace.
    :param world: the core world (its scan has a frame), or None.
    :raises ParameterError: naming the parameter.
    """
    sensors = (['imu'] if imu_config(values) is not None else []) + (
        ['scan'] if world is not None and world.scan_config is not None else [])
    problem = frame_problem(values, namespace, sensors)
    if problem is not None:
        raise ParameterError(problem[0], values[problem[0]], problem[1])


def static_topics(robots: Sequence[str], tf_topic: str) -> List[str]:
    """
    Return the static tf topic of each robot: ``<robot>/tf_static`` with ``tf_topic: tf``.

    Otherwise every robot's is ``/tf_static`` (one tree), as tf2_ros's static broadcaster's.

    :param robots: robot names relative to the node (``''``: the node's own).
    :param tf_topic: the ``tf_topic`` parameter.
    """
    if tf_topic == 'tf':
        return [robot_name(name, 'tf_static') for name in robots]
    return ['/tf_static'] * len(robots)


def publish_static(owners: Sequence[Node], topics: Sequence[str],
                   pairs: Sequence[Sequence[tuple]], poses: Sequence[np.ndarray],
                   now: int) -> List[Any]:
    """
    Latch fixed transforms as tf2_ros's StaticTransformBroadcaster does: one message a topic.

    Robot i's transforms ``pairs[i]`` (``(parent, child)``, poses ``poses[i]`` ``(k, 3)``) go
    on ``topics[i]``; the robots sharing a topic share its one message.

    :param owners: the node holding each robot's writers.
    :param topics: each robot's static topic (:func:`static_topics`).
    :param pairs: each robot's ``(parent, child)`` frames.
    :param poses: each robot's ``(k, 3)`` poses ``[x, y, yaw]``.
    :param now: the stamp, ns.
    :returns: ``(owner, publisher)`` of each topic (kept alive by the caller: a latched
        message lives with its writer).
    """
    merged: dict = {}
    for owner, topic, robot_pairs, robot_poses in zip(owners, topics, pairs, poses):
        entry = merged.setdefault(topic, (owner, [], []))
        entry[1].extend(robot_pairs)
        entry[2].extend(np.asarray(robot_poses, dtype=float).reshape(-1, 3))
    pubs = []
    for topic, (owner, topic_pairs, topic_poses) in merged.items():
        if not topic_pairs or TFMessage is None:
            continue
        layout = static_tf_layout([a for a, _ in topic_pairs], [b for _, b in topic_pairs])
        columns: dict = {}
        for k, pose in enumerate(topic_poses):
            columns.update(transform_columns(now, pose[None, :], f'transforms[{k}].'))
        pub = create_publishers(owner, TFMessage, [topic], STATIC_TF_QOS)[0]  # no handlers
        pub.publish(layout.encode_many(1, columns)[0].tobytes())
        pubs.append((owner, pub))
    return pubs


def _rows(out: Any) -> tuple:
    """Return a step output's published fields with a leading robot axis (one robot or N)."""
    return (np.atleast_2d(out.pose), np.atleast_1d(out.v), np.atleast_1d(out.omega),
            np.atleast_2d(out.wheel_angles), np.atleast_2d(out.wheel_speeds),
            np.atleast_2d(out.wheel_efforts))


def _truth_rows(out: Any) -> tuple:
    return np.atleast_2d(out.true_pose), np.atleast_1d(out.true_v), np.atleast_1d(out.true_omega)


class NodeOutputs:
    """
    The output writers of robots ``robots`` and the encoder that fills them.

    :param node: the node (logger, ``params``: ``enable_odom_tf`` is read at each tick).
    :param robots: robot names relative to the node (``['']`` for ``base_node``).
    :param namespaces: each robot's full namespace (the frame prefixes follow it).
    :param params: the node's parameter values.
    :param map_frame: with a world, the map frame (map -> odom in the TFMessage, ground truth
        labelled in it); None: no world.
    :param owners: the node that holds each robot's writers (``fleet_node``'s hidden I/O
        nodes; ``base_node`` itself); ``None``: ``node`` for every robot.
    :param tf_owner: the node that holds the one ``tf_topic`` writer (default: the first
        owner).
    :param seeds: each robot's noise seed (the IMU's streams); default: ``seed`` for each
        (``base_node``).
    """

    def __init__(self, node: Node, robots: Sequence[str], namespaces: Sequence[str],
                 params: Mapping[str, Any], map_frame: Optional[str] = None,
                 owners: Optional[Sequence[Node]] = None,
                 tf_owner: Optional[Node] = None,
                 seeds: Optional[Sequence[int]] = None) -> None:
        """Build the encoder and create every robot's writers."""
        self._node = node
        self._logger = node.get_logger()
        self.robots = list(robots)
        self.namespaces = list(namespaces)
        self.map_frame = map_frame
        n = len(self.robots)
        owners = [node] * n if owners is None else list(owners)
        self._owners = owners
        #: With a world, whether map -> odom is ours (``enable_map_tf``; false: AMCL's).
        self.map_tf = bool(params.get('enable_map_tf', True))
        #: The CDR encoder of every output (:class:`FleetEncoder`); rebuilt by :meth:`relabel`.
        self.encoder = FleetEncoder(params, self.namespaces, map_frame, self.map_tf)

        def writers(msg_type: Any, topic: str, qos: Any = RELIABLE_10) -> List[Any]:
            return [create_publishers(owners[i], msg_type, [robot_name(name, topic)], qos)[0]
                    for i, name in enumerate(self.robots)]

        self.odom_pubs = writers(Odometry, 'odom')
        self.joint_pubs = writers(JointState, 'joint_states')
        self.truth_pubs = writers(Odometry, 'ground_truth')
        # The raw publish of each handle, bound once: Publisher.publish(bytes) calls it after a
        # type check, a few microseconds per message that add up over N robots every tick.
        self._send_odom = [pub.handle.publish_raw for pub in self.odom_pubs]
        self._send_joints = [pub.handle.publish_raw for pub in self.joint_pubs]
        self._send_truth = [pub.handle.publish_raw for pub in self.truth_pubs]
        self._counts = [(odom.handle.get_subscription_count, joints.handle.get_subscription_count,
                         truth.handle.get_subscription_count)
                        for odom, joints, truth in zip(self.odom_pubs, self.joint_pubs,
                                                       self.truth_pubs)]
        # whose writers a reader matches, as masks: a tick picks them with one numpy call
        self._odom_read = np.zeros(n, dtype=bool)
        self._joints_read = np.zeros(n, dtype=bool)
        self._truth_wanted = np.zeros(n, dtype=bool)
        self._asked = 0  # the next robot whose writers look_for_readers asks
        self._per_second = max(1, int(round(params['publish_rate'])))
        #: ``tf_topic: tf``: a TFMessage per robot on ``<robot>/tf``; else one on ``tf_topic``.
        self.tf_per_robot = params['tf_topic'] == 'tf'
        self.tf_pubs: List[Any] = []
        if TFMessage is not None:
            self.tf_pubs = writers(TFMessage, 'tf', TF_QOS) if self.tf_per_robot \
                else create_publishers(tf_owner or owners[0], TFMessage, [params['tf_topic']],
                                       TF_QOS)
        elif params['enable_odom_tf']:
            self._logger.info(
                'tf2_msgs is not importable: odom -> base is not published on '
                f"{params['tf_topic']} ("
                + ('odom carries' if n == 1 else 'each odom carries') + ' the same pose)')
        self._send_tf = [pub.handle.publish_raw for pub in self.tf_pubs]
        # The tf writers are asked for readers at every tick (look_for_readers): a TFMessage
        # no reader would get is neither encoded nor written.
        self._tf_counts = [pub.handle.get_subscription_count for pub in self.tf_pubs]
        self._tf_read = np.zeros(len(self.tf_pubs), dtype=bool)
        self._recoveries = np.zeros(n, dtype=np.int64)
        #: Robots recovered since the last recovery line (its throttle held them back).
        self._unreported = np.zeros(n, dtype=bool)
        self._recovered_at = (0, np.zeros(3))  # the first such tick, and the base's pose
        self._alone = self.robots == ['']  # base_node: its robot is not named
        imu = imu_config(params)
        #: The robots' IMUs (:class:`diffdrive_ros.core.imu.Imu`), None with ``imu.rate: 0``.
        self.imu = None if imu is None else ImuModel(
            imu, [params['seed']] * n if seeds is None else list(seeds))
        self._imu_read = np.zeros(n, dtype=bool)
        self._imu_counts: List[Any] = []
        if self.imu is not None:
            self.imu_pubs = writers(Imu, 'imu')
            self._send_imu = [pub.handle.publish_raw for pub in self.imu_pubs]
            self._imu_counts = [pub.handle.get_subscription_count for pub in self.imu_pubs]
            self._label_imu(params)
        self._static_topics = static_topics(self.robots, params['tf_topic'])
        self._static_pubs: List[Any] = []
        self._publish_static()

    def describe(self) -> str:
        """
        Describe the IMU for the ready line: ``''`` without one, else its published rate.

        At most one sample per tick (:class:`~diffdrive_ros.core.stamps.RateSchedule`), so an
        ``imu.rate`` above ``publish_rate`` gives ``publish_rate``, and the line says so (as
        the scan's, :meth:`diffdrive_ros.nodes.world.NodeWorld.describe`).
        """
        if self.imu is None:
            return ''
        rate, tick = self.imu.config.rate, self._node.params['publish_rate']
        if rate > tick:
            return f'; imu {tick:g} Hz (imu.rate {rate:g} Hz: one sample per tick at most)'
        return f'; imu {rate:g} Hz'

    def _label_imu(self, params: Mapping[str, Any]) -> None:
        """Label the IMU's messages (the frame of each robot, prefixed like base_link)."""
        self._imu_frames = [imu_frame(params, ns) for ns in self.namespaces]
        self.imu_encoder = ImuEncoder(self._imu_frames, self.imu.config)

    def _publish_static(self) -> None:
        """
        Latch each robot's fixed frames, one message per static topic (tf2_ros's broadcaster).

        footprint -> base_link (REP 105) if the layout has one, and base -> the IMU frame at
        ``imu.mount`` with the IMU; a relabel destroys the old writers and latches anew.
        """
        for owner, pub in self._static_pubs:
            owner.destroy_publisher(pub)
        pairs = [list(f.static_pairs()) for f in self.frames]
        poses = [np.zeros((len(p), 3)) for p in pairs]
        if self.imu is not None:
            mount = np.asarray(self.imu.config.mount, dtype=float).reshape(1, 3)
            for i, f in enumerate(self.frames):
                pairs[i].append((f.base_frame, self._imu_frames[i]))
                poses[i] = np.vstack([poses[i], mount])
        self._static_pubs = publish_static(
            self._owners, self._static_topics, pairs, poses,
            self._node.get_clock().now().nanoseconds) if any(pairs) else []

    def forget(self, robots: Sequence[int]) -> None:
        """
        Tell the IMU that robots ``robots`` were reset to rest (no acceleration spike).

        :param robots: indices.
        """
        if self.imu is not None:
            self.imu.forget(robots)

    @property
    def frames(self) -> Any:
        """Return each robot's :class:`~diffdrive_ros.messages.frames.OutputFrames`."""
        return self.encoder.frames

    def relabel(self, params: Mapping[str, Any], changed: Any) -> None:
        """
        Rebuild the encoder if a changed parameter is a label (:data:`LABELS`).

        :param params: the node's parameter values, the change applied.
        :param changed: the names of the changed parameters.
        """
        if LABELS & set(changed):
            self.encoder = FleetEncoder(params, self.namespaces, self.map_frame, self.map_tf)
            if self.imu is not None:
                self._label_imu(params)
            self._publish_static()

    def look_for_readers(self) -> None:
        """
        Ask a share of the writers whether a reader matches them, in turn.

        Every robot's at each tick up to :data:`ASKED_PER_TICK` robots, else each robot's
        about once a second.
        """
        if self._alone:  # base_node: its one robot's writers, each tick
            odom, joints, truth = self._counts[0]
            self._odom_read[0] = odom() > 0
            self._joints_read[0] = joints() > 0
            self._truth_wanted[0] = truth() > 0
            if self._imu_counts:
                self._imu_read[0] = self._imu_counts[0]() > 0
            if self._tf_counts:
                self._tf_read[0] = self._tf_counts[0]() > 0
            return
        n = len(self.robots)
        share = n if n <= ASKED_PER_TICK else min(n, -(-n // self._per_second))
        first = self._asked
        self._asked = (first + share) % n
        for k in range(first, first + share):
            i = k % n
            odom, joints, truth = self._counts[i]
            self._odom_read[i] = odom() > 0
            self._joints_read[i] = joints() > 0
            self._truth_wanted[i] = truth() > 0
        if self._imu_counts:
            counts, read = self._imu_counts, self._imu_read
            for k in range(first, first + share):
                read[k % n] = counts[k % n]() > 0
        # the tf writers at every tick (tf2 listeners come and go; each gets the next tick's)
        self._tf_read[:] = [count() > 0 for count in self._tf_counts]

    def _who(self, mask: np.ndarray) -> str:
        return ', '.join(self.robots[i] or 'the robot' for i in np.flatnonzero(mask).tolist())

    def publish(self, out: Any, now: int, recoveries: Any,
                map_to_odom: Optional[np.ndarray] = None) -> None:
        """
        Publish one tick: odom, joint_states, the transforms and (with readers) ground truth.

        :param out: the step's :class:`~diffdrive_ros.core.base.StepOutput`, of one robot
            (scalars) or N (arrays).
        :param now: the tick time, ns (every stamp).
        :param recoveries: the simulator's count of recoveries from a non-finite state, per
            robot (or the one count); a count that grew is reported.
        :param map_to_odom: with a world, the ``(N, 3)`` map -> odom transforms.
        """
        if self._alone:  # base_node: the scalar twin (the same writes)
            self._publish_one(out, now, recoveries, map_to_odom)
            return
        pose, v, omega, angles, speeds, efforts = _rows(out)
        self._take_recoveries(np.atleast_1d(recoveries), now, pose[0])
        enc = self.encoder
        finite = (np.isfinite(pose).all(axis=1) & np.isfinite(v) & np.isfinite(omega)
                  & np.isfinite(angles).all(axis=1) & np.isfinite(speeds).all(axis=1)
                  & np.isfinite(efforts).all(axis=1))
        every = bool(finite.all())
        if not every:
            self._logger.error(f'simulator produced a non-finite value for '
                               f'{self._who(~finite)}; nothing published for them this tick',
                               throttle_duration_sec=_THROTTLE_S)
        # Only the messages of writers a reader matches are cut out and sent (none encoded if
        # no robot's has a reader).
        which = np.flatnonzero(self._odom_read & finite).tolist()
        if which:
            send = self._send_odom
            for i, data in zip(which, enc.pick(enc.odom, enc.odometry(now, pose, v, omega),
                                               which)):
                send[i](data)
        which = np.flatnonzero(self._joints_read & finite).tolist()
        if which:
            send = self._send_joints
            for i, data in zip(which, enc.pick(enc.joints, enc.joint_states(
                    now, angles, speeds, efforts), which)):
                send[i](data)
        # enable_odom_tf false (an EKF owns odom -> base): map -> odom, if ours, goes alone
        odom = bool(self._node.params['enable_odom_tf'])
        tf_read = self._tf_read
        if self._send_tf and (odom or enc.map_to_odom) and tf_read.any():
            if self.tf_per_robot:
                which = np.flatnonzero(tf_read & finite).tolist()
                if which:
                    send = self._send_tf
                    for i, data in zip(which, enc.pick(
                            enc.robot_tf if odom else enc.robot_map_tf,
                            enc.robot_transforms(now, pose, map_to_odom, odom), which)):
                        send[i](data)
            elif every:
                self._send_tf[0](enc.transforms(now, pose, map_to_odom, odom))
            elif finite.any():  # one tree: the finite robots' transforms only
                self._send_tf[0](enc.transforms_of(np.flatnonzero(finite).tolist(), now, pose,
                                                   map_to_odom, odom))
        if self.imu is not None:
            self._publish_imu(out, now, finite)
        wanted = self._truth_wanted
        if wanted.any():
            true_pose, true_v, true_omega = _truth_rows(out)
            ok = wanted & np.isfinite(true_pose).all(axis=1) & np.isfinite(true_v) \
                & np.isfinite(true_omega)
            which = np.flatnonzero(ok).tolist()
            if which:
                send = self._send_truth
                for i, data in zip(which, enc.pick(enc.truth, enc.odometry(
                        now, true_pose, true_v, true_omega, truth=True), which)):
                    send[i](data)

    def _publish_one(self, out: Any, now: int, recoveries: int,
                     map_to_odom: Optional[np.ndarray] = None) -> None:
        """
        Publish one tick of ``base_node``'s robot: :meth:`publish` for N = 1, in scalars.

        The twin of :meth:`publish` for one robot, kept beside it for speed (as
        ``BaseSimulator`` beside ``FleetSimulator``): the same rules and the same bytes (the
        encoder's scalar path, :meth:`FleetEncoder.odometry_one`...), in Python numbers
        rather than arrays of one, about a third of the CPU a cold tick spent here.
        test/nodes/test_outputs.py holds base_node's bytes (this path) and each fleet robot's
        (:meth:`publish`) equal to the same rclpy reference, tick by tick, and
        test/messages/test_outputs.py the encoder's two paths equal.

        :param out: the step's :class:`~diffdrive_ros.core.base.StepOutput` (scalars).
        :param now: the tick time, ns.
        :param recoveries: the simulator's count of recoveries from a non-finite state.
        :param map_to_odom: with a world, the ``(1, 3)`` map -> odom transform.
        """
        pose = out.pose.tolist()
        v, omega = out.v, out.omega
        angles, speeds = out.wheel_angles.tolist(), out.wheel_speeds.tolist()
        efforts = out.wheel_efforts.tolist()
        if recoveries != self._recoveries[0] or self._unreported[0]:  # rare: the fleet's rule
            self._take_recoveries(np.array([recoveries]), now, pose)
        isfinite = math.isfinite
        finite = all(isfinite(x) for x in (*pose, v, omega, *angles, *speeds, *efforts))
        if not finite:
            self._logger.error('simulator produced a non-finite value; nothing published '
                               'this tick', throttle_duration_sec=_THROTTLE_S)
        enc = self.encoder
        if finite and self._odom_read[0]:
            self._send_odom[0](enc.odometry_one(now, pose, v, omega))
        if finite and self._joints_read[0]:
            self._send_joints[0](enc.joint_states_one(now, angles, speeds, efforts))
        odom = self._node.params['enable_odom_tf']
        if finite and self._send_tf and (odom or enc.map_to_odom) and self._tf_read[0]:
            self._send_tf[0](enc.transforms_one(
                now, pose, None if map_to_odom is None else map_to_odom[0].tolist(),
                bool(odom), self.tf_per_robot))
        if self.imu is not None:
            self._publish_imu(out, now, np.array([finite]))
        if self._truth_wanted[0]:
            true_pose = out.true_pose.tolist()
            true_v, true_omega = out.true_v, out.true_omega
            if all(isfinite(x) for x in (*true_pose, true_v, true_omega)):
                self._send_truth[0](enc.odometry_one(now, true_pose, true_v, true_omega,
                                                     truth=True))

    def _take_recoveries(self, recoveries: np.ndarray, now: int, first_pose: Any) -> None:
        """
        Note the robots whose recovery count grew; name them in a line the throttle lets out.

        A recovered robot's IMU and derivatives are put back at rest (:meth:`forget`: no
        spike, as a reset); ``first_pose`` (the first robot's) is where the line says it was.
        """
        recovered = recoveries != self._recoveries
        if recovered.any():
            self._recoveries = recoveries.copy()
            if not self._unreported.any():
                self._recovered_at = (now, np.array(first_pose, dtype=float))
            self._unreported |= recovered
            self.forget(np.flatnonzero(recovered))
        if self._unreported.any():  # named at the first tick the throttle lets a line out
            self._report_recovery()

    def _publish_imu(self, out: Any, now: int, finite: np.ndarray) -> None:
        """Step the IMU (every tick); write the due samples of the robots read (``finite``)."""
        true_pose, true_v, true_omega = _truth_rows(out)
        samples = self.imu.step(now, true_pose, true_v, true_omega)
        if samples is None:
            return
        read = self._imu_read & finite
        if not read.any():
            return
        ok = np.isfinite(samples.angular_velocity).all(axis=1) \
            & np.isfinite(samples.linear_acceleration).all(axis=1) & np.isfinite(samples.yaw)
        which = np.flatnonzero(read & ok).tolist()
        if which:
            send, enc = self._send_imu, self.imu_encoder
            for i, data in zip(which, FleetEncoder.pick(enc.layout, enc.encode(now, samples),
                                                        which)):
                send[i](data)

    def _report_recovery(self) -> None:
        now, pose = self._recovered_at
        at = f'simulator state became non-finite at t={now / NS_PER_S:.3f} s'
        if self._alone:
            x, y, yaw = pose.tolist()
            line = f'{at}; reset to the last finite pose x={x:g} y={y:g} yaw={yaw:g}, at rest'
        else:
            line = (f'{at} for {self._who(self._unreported)}; reset to their last finite '
                    'poses, at rest')
        if self._logger.error(line, throttle_duration_sec=_THROTTLE_S):  # True: it went out
            self._unreported[:] = False
