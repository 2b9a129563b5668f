"""
A learned (or any) policy as a ROS node: ``scan``, ``odom``, ``goal_pose`` in, ``cmd_vel`` out.

A thin node around :class:`diffdrive_ros.learn.driver.PolicyDriver`, which pairs each scan with
the odometry of its stamp, builds the observation with the environments' own function
(:func:`diffdrive_ros.learn.observation.observe`) and calls the policy once for every robot
that has a new observation. Each robot named in ``robots`` has, relative to the node's
namespace:

==========================  ==========================================  ======================
name                        type                                        note
==========================  ==========================================  ======================
``<name>/scan`` (sub)       sensor_msgs/LaserScan                       sensor-data QoS
``<name>/odom`` (sub)       nav_msgs/Odometry                           reliable
``<name>/goal_pose`` (sub)  geometry_msgs/PoseStamped                   Nav2's goal topic
``<name>/cmd_vel``          geometry_msgs/Twist or TwistStamped         ``cmd_vel_type``
``/tf`` (sub)               tf2_msgs/TFMessage                          map -> odom, map goals
==========================  ==========================================  ======================

With ``robots: ['']`` (the default) the node drives one robot on its own topics:
``policy_node --ros-args -r __ns:=/robot1 -p policy:=out/demo-learn/policy.npz`` beside a
``base_node`` in ``/robot1``. With the names of a ``fleet_node``'s robots it drives them all.

``policy`` is a saved numpy policy (``.npz``, :mod:`diffdrive_ros.learn.policy`) or a callable
``package.module:object``; one that cannot be loaded is one line and exit code 2. A robot acts
once per scan, when the odometry of the scan's stamp has come (the environments' step: the
observation of a tick, the command taken at the next). A goal is in the robot's odometry frame
(the odometry's ``header.frame_id``) or in ``map``, through the base's map -> odom on
``tf_topic``; any other frame is refused with one line. With no goal a robot gets no command
(its base stops by its ``cmd_vel_timeout``); a goal nearer than ``goal_tolerance`` is reached:
one zero command, then none until a new goal. The commands are stamped (TwistStamped) with the
observation's stamp, so the node runs on sim time (``use_sim_time``) as on wall time.

As in ``wander_node``, the per-robot entities live on a hidden node that is never spun: a
wall-clock timer at ``poll_rate`` takes every waiting record raw (CDR bytes, read with numpy:
:func:`diffdrive_ros.messages.scans.decode_scan`, :class:`diffdrive_ros.bag.cdr.FieldReader`),
and publishes the commands encoded in one numpy call. A record that cannot be read, a goal that
is not finite or in an unknown frame, and a policy that raises or returns a bad shape (every
robot of that call then gets a zero command) are each one escaped line, throttled, naming the
robots; the node keeps running.
"""

import time
from typing import Any, List, Mapping, Optional

from diffdrive_ros.bag import cdr
from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.learn.driver import finite_goal, MAP_FRAME, PolicyDriver
from diffdrive_ros.learn.observation import ObservationConfig
from diffdrive_ros.learn.policy import load_policy, policy_observation, PolicyError
from diffdrive_ros.messages.commands import ProblemReport
from diffdrive_ros.messages.frames import robot_name
from diffdrive_ros.messages.scans import decode_scan
from diffdrive_ros.nodes.common import check_robot_names, ClientNode, main_exit, RELIABLE_10
from diffdrive_ros.params.fleet import client_robots
from diffdrive_ros.params.policy import observation_fields, POLICY_PARAMS
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

_ODOM_FIELDS = ('header.stamp.sec', 'header.stamp.nanosec', 'header.frame_id',
                'pose.pose.position.x', 'pose.pose.position.y', 'pose.pose.orientation.x',
                'pose.pose.orientation.y', 'pose.pose.orientation.z', 'pose.pose.orientation.w',
                'twist.twist.linear.x', 'twist.twist.angular.z')
_NS = 1_000_000_000


def _tf_type() -> Any:
    """Return tf2_msgs' TFMessage, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class PolicyNode(ClientNode):
    """
    ROS front end of :class:`PolicyDriver`: parameters, each robot's topics, one timer.

    :attr:`driver` is the core object, :attr:`robots` the names in order;
    :attr:`commands_sent` counts the commands published.
    """

    def __init__(self, node_name: str = 'policy_node', **kwargs: Any) -> None:
        """
        Declare parameters, load the policy, create every robot's topics and the timer.

        :param node_name: the node's name.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid or the policy cannot be
            loaded.
        """
        self._policy: Any = None
        super().__init__(node_name, POLICY_PARAMS, **kwargs)
        p = self.params
        self.robots = client_robots(p)
        n = len(self.robots)
        observation = policy_observation(self._policy, ObservationConfig(**observation_fields(p)))
        self.driver = PolicyDriver(n, self._policy, observation, p['goal_tolerance'])
        self.commands_sent = 0
        self._stamped = p['cmd_vel_type'] == 'twist_stamped'
        self._cmd = cdr.FixedLayout(
            'geometry_msgs/msg/TwistStamped' if self._stamped else 'geometry_msgs/msg/Twist',
            {'header': {'frame_id': p['base_frame_id']}} if self._stamped else None)
        self._odom = cdr.FieldReader('nav_msgs/msg/Odometry', _ODOM_FIELDS)
        self._reports = {
            'scan': ProblemReport('scan dropped: ', '; waiting for a readable scan'),
            'odom': ProblemReport('odom dropped: ', '; waiting for readable odometry'),
            'goal': ProblemReport('goal_pose refused: ', '; keeping the previous goal'),
            'policy': ProblemReport('policy failed: ', '; those robots get a zero command'),
            'tf': ProblemReport('map goal: ', '; the robot waits'),
            'waiting': ProblemReport('no command: ', '; the robot waits (its goal is kept)')}

        self._open_io()
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)

        def subscribe(msg_type: Any, name: str, qos: Any, raw: bool = True) -> List[Any]:
            return [self._io.create_subscription(msg_type, robot_name(robot, name),
                                                 lambda _: None, qos, raw=raw,
                                                 event_callbacks=quiet_sub)
                    for robot in self.robots]
        self._scans = subscribe(LaserScan, 'scan', qos_profile_sensor_data)
        self._odoms = subscribe(Odometry, 'odom', RELIABLE_10)
        self._goals = subscribe(PoseStamped, 'goal_pose', RELIABLE_10, raw=False)
        self._tf_type = _tf_type()
        self._tfs = [] if self._tf_type is None else (
            subscribe(self._tf_type, 'tf', RELIABLE_10) if p['tf_topic'] == 'tf' else
            [self._io.create_subscription(self._tf_type, '/tf', lambda _: None, RELIABLE_10,
                                          raw=True, event_callbacks=quiet_sub)])
        msg_type = TwistStamped if self._stamped else Twist
        self._send = [self._io.create_publisher(msg_type, robot_name(name, 'cmd_vel'),
                                                RELIABLE_10, event_callbacks=quiet_pub)
                      .handle.publish_raw for name in self.robots]
        self._timer = self.create_timer(1.0 / p['poll_rate'], self._tick,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'policy_node ready: {self.robots_text(self.robots)}, policy {peer_text(p["policy"])} '
            f'({observation.beams} beams{", last action" if observation.last_action else ""}'
            f'), cmd_vel {p["cmd_vel_type"]}')

    # -- parameters ----------------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Check the robots and the observation; load the policy (once, at start).

        :param values: every parameter's typed value.
        :raises ParameterError: naming what is wrong.
        """
        check_robot_names(self, client_robots(values), ('scan', 'odom', 'goal_pose',
                                                        'cmd_vel', 'tf'))
        try:
            ObservationConfig(**observation_fields(values))
        except ValueError as err:
            raise ParameterError('observation', '', str(err)) from None
        if self._policy is None:
            try:
                policy = load_policy(values['policy'])
                policy_observation(policy, ObservationConfig())  # its own, if any, is one
                self._policy = policy
            except PolicyError as err:
                raise ParameterError('policy', values['policy'], str(err)) from None

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Take a new goal tolerance.

        :param changed: the changed parameters.
        """
        self.driver.goal_tolerance = self.params['goal_tolerance']
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

    # -- taking --------------------------------------------------------------------------------

    def _take_goals(self) -> None:
        for i, sub in enumerate(self._goals):
            got = sub.handle.take_message(PoseStamped, False)
            while got is not None:
                msg = got[0]
                frame = msg.header.frame_id
                xy = (msg.pose.position.x, msg.pose.position.y)
                problem = None if finite_goal(xy) else f'position {xy} is not finite'
                problem = problem or self.driver.goal_problem(i, frame)
                if frame == MAP_FRAME and problem is None and self._tf_type is None:
                    problem = 'a goal in map needs tf2_msgs (map -> odom), which is not installed'
                if problem is not None:
                    text = peer_text(problem)
                    self._reports['goal'].add(text, text, self.robots[i])
                else:
                    self.driver.set_goal(i, frame, np.array(xy))
                got = sub.handle.take_message(PoseStamped, False)

    def _take_odometry(self) -> None:
        records, robots = [], []
        for i, sub in enumerate(self._odoms):
            got = sub.handle.take_message(Odometry, True)
            while got is not None:
                records.append(got[0])
                robots.append(i)
                got = sub.handle.take_message(Odometry, True)
        if not records:
            return
        sizes = np.array([len(r) for r in records], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        cols = self._odom.read(np.frombuffer(b''.join(records), dtype=np.uint8), starts, sizes)
        v = cols.values
        stamps = v['header.stamp.sec'].astype(np.int64) * _NS + v['header.stamp.nanosec']
        yaw = quaternion_to_yaw(v['pose.pose.orientation.x'], v['pose.pose.orientation.y'],
                                v['pose.pose.orientation.z'], v['pose.pose.orientation.w'])
        poses = np.stack([v['pose.pose.position.x'], v['pose.pose.position.y'], yaw], axis=-1)
        twists = np.stack([v['twist.twist.linear.x'], v['twist.twist.angular.z']], axis=-1)
        good = cols.ok & np.isfinite(poses).all(axis=1) & np.isfinite(twists).all(axis=1)
        for k, i in enumerate(robots):
            if not good[k]:
                why = 'unreadable record' if not cols.ok[k] else 'pose or twist not finite'
                self._reports['odom'].add(why, why, self.robots[i])
                continue
            self.driver.take_odometry(i, int(stamps[k]), v['header.frame_id'][k], poses[k],
                                      twists[k])

    def _take_scans(self) -> None:
        for i, sub in enumerate(self._scans):
            newest = None
            got = sub.handle.take_message(LaserScan, True)
            while got is not None:
                newest = got[0]
                got = sub.handle.take_message(LaserScan, True)
            if newest is None:
                continue
            try:
                scan = decode_scan(newest)
                if scan.ranges.size == 0:
                    raise ValueError('a LaserScan with no ranges')
            except ValueError as err:
                text = peer_text(str(err))
                self._reports['scan'].add(text, text, self.robots[i])
                continue
            self.driver.take_scan(i, scan.stamp_ns, scan.ranges)

    def _take_map_to_odom(self) -> None:
        """
        Read map -> odom of every robot whose odom frame is known, from every waiting tf message.

        Every message (at most the queue's depth), not only the newest: /tf has many
        publishers (a base per robot, robot_state_publisher), each with its own transforms.
        """
        if not self._tfs:
            return
        from rclpy.serialization import deserialize_message

        frames = {}
        for i in range(len(self.robots)):
            odom = self.driver.odom_frame(i)
            if odom is not None:
                frames[odom] = i
        for sub in self._tfs:
            records = []
            got = sub.handle.take_message(self._tf_type, True)
            while got is not None:
                records.append(got[0])
                got = sub.handle.take_message(self._tf_type, True)
            if frames:
                for record in records:
                    self._read_map_to_odom(deserialize_message, record, frames)

    def _read_map_to_odom(self, deserialize: Any, record: bytes, frames: Mapping[str, int]
                          ) -> None:
        """Note the map -> odom transforms of one raw tf message."""
        try:
            msg = deserialize(record, self._tf_type)
        except Exception as err:  # noqa: B902 - rclpy raises its own error types
            text = peer_text(f'an unreadable tf message ({type(err).__name__})')
            self._reports['tf'].add(text, text, '')
            return
        for t in msg.transforms:
            i = frames.get(t.child_frame_id)
            if i is None or t.header.frame_id != MAP_FRAME:
                continue
            q, p = t.transform.rotation, t.transform.translation
            pose = np.array([p.x, p.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w))])
            if np.all(np.isfinite(pose)):
                self.driver.set_map_to_odom(i, pose)

    def _report(self, flush: bool = False) -> None:
        """Log the problem reports that are due (all that are noted if ``flush``)."""
        now = time.monotonic()
        for report in getattr(self, '_reports', {}).values():
            line = report.line(now, flush)
            if line is not None:
                self.get_logger().warning(line)

    # -- tick ----------------------------------------------------------------------------------

    def _tick(self) -> None:
        """Take what is waiting, one driver call for every robot, publish; no math here."""
        self._take_odometry()  # first: a goal's frame is checked against the odometry's
        self._take_goals()
        self._take_map_to_odom()
        self._take_scans()
        out = self.driver.commands()
        if out.error is not None:
            for i in out.robots[out.failed].tolist():
                self._reports['policy'].add(out.error, out.error, self.robots[i])
        for i, why in self.driver.waiting():
            text = peer_text(why)  # an odometry frame id, from a peer
            self._reports['waiting'].add(text, text, self.robots[i])
        for i in out.robots[out.reached].tolist():
            self.get_logger().info(f'{self.robots[i] or "the robot"}: goal reached')
        self._report()
        if out.robots.size:
            self._publish(out)

    def _publish(self, out: Any) -> None:
        columns = {'linear.x': out.v, 'angular.z': out.omega}
        if self._stamped:
            columns = {'twist.' + name: value for name, value in columns.items()}
            columns['header.stamp.sec'] = out.stamps_ns // _NS
            columns['header.stamp.nanosec'] = out.stamps_ns % _NS
        records = self._cmd.encode_many(out.robots.size, columns)
        for k, i in enumerate(out.robots.tolist()):
            self._send[i](records[k].tobytes())
        self.commands_sent += int(out.robots.size)


def main(args: Optional[List[str]] = None) -> None:
    """Run ``policy_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(PolicyNode, args)


if __name__ == '__main__':
    main()
