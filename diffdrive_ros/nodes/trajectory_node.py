"""
The trajectory node: a reference path, its feedforward (eqs. 1.12-1.13) and Kanayama tracking.

A thin node around :mod:`diffdrive_ros.core.trajectories` and :mod:`diffdrive_ros.core.tracking`;
the parameters are :data:`diffdrive_ros.params.trajectory.TRAJECTORY_PARAMS`. Topics (relative
names, so a namespace moves them):

======================  ==========================================  =========================
topic                   type                                        note
======================  ==========================================  =========================
``cmd_vel``             geometry_msgs/Twist or TwistStamped         ``cmd_vel_type``
``reference_path``      nav_msgs/Path                               one lap; transient-local
``reference_pose``      geometry_msgs/PoseStamped                   the reference now
``tracking_error``      geometry_msgs/Vector3Stamped                x along, y cross, z heading
``odom`` (sub)          nav_msgs/Odometry                           only in ``mode: feedback``
``path`` (sub)          nav_msgs/Path                               replaces the reference
======================  ==========================================  =========================

Frames follow base_node's prefix rule (:func:`diffdrive_ros.messages.frames.resolve_frame_prefix`):
``frame_id`` and ``base_frame_id`` get ``tf_frame_prefix``, or the namespace when it is empty,
so under ``-r __ns:=/robot1`` the reference is in ``robot1/odom``, the frame of that base's odom.

Timing. Every tick of the node clock (``use_sim_time`` works) at ``rate`` Hz asks the core's
tick policy, :class:`diffdrive_ros.core.tracking.Tracker`, for the command: the feedforward at
the middle of the interval the base holds the command for, ``t + 1 / (2 rate)``, plus in
``feedback`` mode the Kanayama correction on the latest ``odom`` pose against the reference at
the odom's stamp; without odom, or with odom older than ``odom_timeout``, the feedforward
alone. ``tracking_error`` is the odom pose seen from the reference at the same stamp
(:func:`diffdrive_ros.core.geometry.pose_error`): ``x`` along-track (ahead > 0), ``y``
cross-track (left > 0), ``z`` heading error ``theta - theta_r`` (rad), stamped with the odom's
stamp.

The reference starts at the first tick plus ``start_delay``. It restarts from the beginning
when the clock jumps backwards (a looped bag, a restarted simulation) and when a shape
parameter changes. A Path received on ``path`` replaces it with a waypoint spline through the
Path's positions (``waypoints.speed``, ``waypoints.ramp_time``, ``loop`` and ``reverse``
apply; ``offset`` and ``start_delay`` do not, the positions being in ``frame_id`` already),
starting at once; a later change of a shape parameter returns to the shape the parameters
describe. The Path's frame is taken to be ``frame_id`` (there is no tf lookup); a different
frame is logged.
"""

import math
from typing import Any, List, Mapping, Optional

from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.core.tracking import Gains, Tracker
from diffdrive_ros.core.trajectories import Trajectory
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.fields import set_yaw, stamp_from_ns, time_to_seconds
from diffdrive_ros.messages.frames import resolve_frame_prefix
from diffdrive_ros.nodes.common import main_exit, RELIABLE_10, SpecNode
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.params.trajectory import (make_gains, make_trajectory, SHAPE_PARAM_NAMES,
                                             TRAJECTORY_PARAMS)
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: QoS of ``reference_path``: the last Path stays available to late subscribers (RViz).
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
_THROTTLE_S = 5.0
_FRAME_PARAM_NAMES = frozenset({'frame_id', 'base_frame_id', 'tf_frame_prefix',
                                'tf_frame_prefix_enable'})


class TrajectoryNode(SpecNode):
    """
    ROS front end of the trajectory core: parameters, topics, timer.

    :attr:`trajectory` is the current reference (None until the first tick), :attr:`tracker`
    the core's tick policy, :attr:`gains` its Kanayama gains, :attr:`ticks` counts timer ticks,
    :attr:`last_command` is the last ``(v, omega)`` published and :attr:`last_tick_ns` the
    clock time of the last tick.
    :attr:`frame_id` and :attr:`base_frame_id` are the parameters with base_node's prefix
    (``tf_frame_prefix``, or the namespace), as the messages carry them.
    """

    def __init__(self, node_name: str = 'trajectory_node', **kwargs: Any) -> None:
        """
        Declare the parameters, check the shape, create topics and the timer.

        :param node_name: the node's name.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid or the shape cannot be built.
        """
        super().__init__(node_name, TRAJECTORY_PARAMS, **kwargs)
        p = self.params
        self._clock = self.get_clock()
        self.tracker = Tracker(p['rate'], make_gains(p), p['odom_timeout'])
        self.trajectory: Optional[Trajectory] = None
        self._points: Optional[List[List[float]]] = None
        self._restart_pending = True
        self.last_tick_ns: Optional[int] = None
        self.last_command = (0.0, 0.0)
        self.ticks = 0
        self._odom_stamp_ns = 0
        self._warned_frame = False

        stamped = p['cmd_vel_type'] == 'twist_stamped'
        self._cmd = TwistStamped() if stamped else Twist()
        self._twist = self._cmd.twist if stamped else self._cmd
        self._set_frames()
        self._cmd_pub = self.create_publisher(type(self._cmd), 'cmd_vel', RELIABLE_10)
        self._path_pub = self.create_publisher(Path, 'reference_path', LATCHED)
        self._pose_pub = self.create_publisher(PoseStamped, 'reference_pose', RELIABLE_10)
        self._error_pub = self.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE_10)
        self._pose_msg = PoseStamped()
        self._error_msg = Vector3Stamped()
        self._odom_sub = None
        self._set_mode(p['mode'])
        self.create_subscription(Path, 'path', self._on_path, RELIABLE_10)
        self._timer = self.create_timer(1.0 / p['rate'], self._tick)
        self.get_logger().info(
            f'trajectory_node ready: {p["trajectory"]}, {p["mode"]}, {p["rate"]:g} Hz, '
            f'loop {str(p["loop"]).lower()}, frame {self.frame_id}')

    @property
    def gains(self) -> Gains:
        """Return the Kanayama gains in use."""
        return self.tracker.gains

    # -- parameters ----------------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Refuse a set of values the shape cannot be built from (e.g. fewer than 2 waypoints).

        :param values: every parameter with the proposed changes applied.
        :raises ParameterError: naming the parameter, value and allowed range.
        """
        make_trajectory(values)

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Apply accepted changes: rebuild the reference, the gains, the odom subscription.

        :param changed: the changed names and values.
        """
        if SHAPE_PARAM_NAMES & set(changed):
            self._points = None
            self._restart_pending = True
        if any(name.startswith('gains.') for name in changed):
            self.tracker.gains = make_gains(self.params)
        if 'odom_timeout' in changed:
            self.tracker.odom_timeout = changed['odom_timeout']
        if 'mode' in changed:
            self._set_mode(changed['mode'])
        if _FRAME_PARAM_NAMES & set(changed):
            self._set_frames()
        if {'frame_id', 'tf_frame_prefix', 'tf_frame_prefix_enable', 'path_points'} & set(changed):
            self._publish_path()

    def _set_frames(self) -> None:
        """Resolve :attr:`frame_id` and :attr:`base_frame_id` with base_node's prefix rule."""
        p = self.params
        prefix = resolve_frame_prefix(p['tf_frame_prefix'], self.get_namespace(),
                                      p['tf_frame_prefix_enable'])
        self.frame_id = prefix + p['frame_id']
        self.base_frame_id = prefix + p['base_frame_id']
        if isinstance(self._cmd, TwistStamped):
            self._cmd.header.frame_id = self.base_frame_id

    def _set_mode(self, mode: str) -> None:
        """Subscribe to odom in feedback mode only."""
        if mode == 'feedback' and self._odom_sub is None:
            self._odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom,
                                                      RELIABLE_10)
        elif mode != 'feedback' and self._odom_sub is not None:
            self.destroy_subscription(self._odom_sub)
            self._odom_sub = None
            self.tracker.clear_odometry()

    # -- subscriptions -------------------------------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        pose = msg.pose.pose
        q = pose.orientation
        self.tracker.set_odometry((pose.position.x, pose.position.y,
                                   quaternion_to_yaw(q.x, q.y, q.z, q.w)),
                                  time_to_seconds(msg.header.stamp))
        self._odom_stamp_ns = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
        if msg.header.frame_id and msg.header.frame_id != self.frame_id \
                and not self._warned_frame:
            self._warned_frame = True
            self.get_logger().warning(
                f"odom is in frame '{peer_text(msg.header.frame_id)}', the reference in "
                f"'{self.frame_id}'; they are compared as if the same")

    def _on_path(self, msg: Path) -> None:
        points = [[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses]
        now = self._clock.now().nanoseconds / NS_PER_S
        try:
            trajectory = make_trajectory(self._path_values(), start_time=now, points=points)
        except ParameterError as err:
            self.get_logger().error(f'path ignored, the reference is unchanged: {err}')
            return
        if msg.header.frame_id and msg.header.frame_id != self.frame_id:
            self.get_logger().warning(
                f"path is in frame '{peer_text(msg.header.frame_id)}', taken as "
                f"'{self.frame_id}' (no tf lookup)")
        self._points = points
        self._restart_pending = False
        self._install(trajectory)
        self.get_logger().info(
            f'following a received path: {len(points)} poses, '
            f'{trajectory.shape.length:.3f} m, {trajectory.lap_time:.2f} s a lap')

    # -- reference -----------------------------------------------------------------------------

    def _path_values(self) -> Mapping[str, Any]:
        """Return the parameters for a received Path: already in frame_id, no delay."""
        return dict(self.params, offset=[0.0, 0.0, 0.0], start_delay=0.0)

    def _restart(self, now: float) -> None:
        """(Re)build the reference to start at ``now`` (+ start_delay for the parameter shape)."""
        self._restart_pending = False
        values = self.params if self._points is None else self._path_values()
        self._install(make_trajectory(values, start_time=now, points=self._points))

    def _install(self, trajectory: Trajectory) -> None:
        self.trajectory = trajectory
        self._publish_path()

    def _publish_path(self) -> None:
        if self.trajectory is None:
            return
        msg = Path()
        msg.header.frame_id = self.frame_id
        stamp_from_ns(msg.header.stamp, self._clock.now().nanoseconds)
        for x, y, yaw in self.trajectory.path(self.params['path_points']).tolist():
            pose = PoseStamped()
            pose.header = msg.header
            pose.pose.position.x = x
            pose.pose.position.y = y
            set_yaw(pose.pose.orientation, yaw)
            msg.poses.append(pose)
        self._path_pub.publish(msg)

    # -- tick ----------------------------------------------------------------------------------

    def _tick(self) -> None:
        """Read the clock, ask the core's tick policy for the command, publish; no math here."""
        now_ns = self._clock.now().nanoseconds
        last = self.last_tick_ns
        self.last_tick_ns = now_ns
        self.ticks += 1
        now = now_ns / NS_PER_S
        if last is not None and now_ns < last:
            self.get_logger().warning(
                f'clock jumped backwards by {(last - now_ns) / NS_PER_S:.3f} s; '
                'the reference restarts', throttle_duration_sec=_THROTTLE_S)
            self._restart_pending = True
        if self._restart_pending or self.trajectory is None:
            self._restart(now)
        command = self.tracker.step(self.trajectory, now)
        if command.error is not None:
            self._publish_error(command.error)
        if not command.feedback and self._odom_sub is not None:
            self.get_logger().warning(
                'feedback mode without recent odom: publishing feedforward only',
                throttle_duration_sec=_THROTTLE_S)
        self._publish_command(command.v, command.omega, now_ns)
        self._publish_pose(command.reference, now_ns)

    def _publish_command(self, v: float, omega: float, now_ns: int) -> None:
        if not math.isfinite(v + omega):
            self.get_logger().error('non-finite command; nothing published',
                                    throttle_duration_sec=_THROTTLE_S)
            return
        self._twist.linear.x = v
        self._twist.angular.z = omega
        if isinstance(self._cmd, TwistStamped):
            stamp_from_ns(self._cmd.header.stamp, now_ns)
        self._cmd_pub.publish(self._cmd)
        self.last_command = (v, omega)

    def _publish_pose(self, pose: np.ndarray, now_ns: int) -> None:
        msg = self._pose_msg
        msg.header.frame_id = self.frame_id
        stamp_from_ns(msg.header.stamp, now_ns)
        msg.pose.position.x = float(pose[0])
        msg.pose.position.y = float(pose[1])
        set_yaw(msg.pose.orientation, float(pose[2]))
        self._pose_pub.publish(msg)

    def _publish_error(self, error: np.ndarray) -> None:
        msg = self._error_msg
        msg.header.frame_id = self.frame_id
        stamp_from_ns(msg.header.stamp, self._odom_stamp_ns)
        msg.vector.x = float(error[0])
        msg.vector.y = float(error[1])
        msg.vector.z = float(error[2])
        self._error_pub.publish(msg)


def main(args: Optional[List[str]] = None) -> None:
    """Run ``trajectory_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(TrajectoryNode, args)


if __name__ == '__main__':
    main()
