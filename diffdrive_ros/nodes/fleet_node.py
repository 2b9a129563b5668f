"""
A fleet of simulated bases in one process: ``<name>/cmd_vel`` in, ``<name>/odom`` out, for N.

A thin node around :class:`diffdrive_ros.core.fleet.FleetSimulator`, which steps every robot in
one vectorised call per tick. Each robot named in ``robots`` gets, relative to the node's
namespace, what ``base_node`` has in the namespace ``<name>``:

==========================  ==========================================  ======================
name                        type                                        note
==========================  ==========================================  ======================
``<name>/cmd_vel`` (sub)    geometry_msgs/Twist or TwistStamped         ``cmd_vel_type``
``<name>/odom``             nav_msgs/Odometry                           frames ``<name>/odom``
``<name>/joint_states``     sensor_msgs/JointState                      wheel angle, speed
``<name>/ground_truth``     nav_msgs/Odometry                           with subscribers only
``<name>/reset_odometry``   std_srvs/Trigger (service)                  back to its start pose
``/tf``                     tf2_msgs/TFMessage                          one message, N robots
==========================  ==========================================  ======================

The hot path creates no message object per robot. Commands are taken raw (CDR bytes) from
subscriptions of a second, hidden node that is never spun, once per tick, and decoded with
numpy; outputs are encoded for all robots at once
(:class:`diffdrive_ros.messages.outputs.FleetEncoder`)
and published as bytes; publishers have no event handlers. So the executor waits on the timer
and the parameter services only, whatever N is. The reset services are polled about ten times a
second, ground-truth subscribers and (``cmd_vel_type: auto``) command publishers about once a
second, spread over the ticks.

Robot ``name`` draws its noise from seed ``(seed + crc32(name)) mod 2**31``
(:func:`diffdrive_ros.core.fleet.robot_seed`). Robots do not collide. A command the core refuses
(non-finite, or beyond :data:`diffdrive_ros.core.limits.COMMAND_BOUND`) is dropped with a
throttled warning naming the robots; a robot whose state would become non-finite is put back at
its last finite pose by the core, and the node says so and carries on.
"""

from typing import Any, Dict, List, Mapping, Optional

from diffdrive_ros.bag.cdr import CdrError, twist_records
from diffdrive_ros.core.base import StepOutput
from diffdrive_ros.core.fleet import FleetSimulator, robot_seed
from diffdrive_ros.core.limits import command_problem
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.outputs import FleetEncoder
from diffdrive_ros.nodes.common import main_exit, RELIABLE_10, SpecNode, TF_QOS
from diffdrive_ros.params.base import base_config
from diffdrive_ros.params.fleet import base_values, fleet_layout, FLEET_PARAMS
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

try:  # tf2_msgs is not on PyPI; on a full ROS machine it is there.
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the machine
    TFMessage = None

_TYPES = {'twist': (Twist, 'geometry_msgs/msg/Twist'),
          'twist_stamped': (TwistStamped, 'geometry_msgs/msg/TwistStamped')}
_THROTTLE_S = 5.0
#: Parameters that change labels (frames, joints, covariances): the encoder is rebuilt.
_LABELS = frozenset({'odom_frame_id', 'base_frame_id', 'tf_frame_prefix_enable',
                     'tf_frame_prefix', 'left_wheel_joint', 'right_wheel_joint',
                     'pose_covariance_diagonal', 'twist_covariance_diagonal'})
#: How often a reset service is polled, Hz (at least once per tick below this rate).
_SERVICE_POLL_HZ = 10.0


def _join(namespace: str, name: str) -> str:
    return namespace.rstrip('/') + '/' + name


class FleetNode(SpecNode):
    """
    ROS front end of :class:`FleetSimulator`: parameters, N robots' topics, one timer.

    :attr:`simulator` is the core object, :attr:`robots` the names in order and
    :attr:`namespaces` their full namespaces; :attr:`commands_handled` counts the cmd_vel
    messages taken, dropped ones included.
    """

    def __init__(self, node_name: str = 'fleet_node', **kwargs: Any) -> None:
        """
        Declare parameters, build the fleet, create every robot's topics and the timer.

        :param node_name: the node's name.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid.
        """
        super().__init__(node_name, FLEET_PARAMS, **kwargs)
        p = self.params
        self.robots, poses = fleet_layout(p)
        n = len(self.robots)
        self.simulator = FleetSimulator(base_config(base_values(p)), poses,
                                        [robot_seed(p['seed'], name) for name in self.robots])
        self.namespaces = [_join(self.get_namespace(), name) for name in self.robots]
        self.commands_handled = 0
        self._clock = self.get_clock()
        self._last_tick_ns: Optional[int] = None
        self._ticks = 0
        self._recoveries = self.simulator.recoveries
        self._encoder = FleetEncoder(p, self.namespaces)

        # Every per-robot entity lives on a node the executor never sees: the wait set holds
        # the timer and the parameter services only, however many robots there are.
        self._io = Node(f'_{self.get_name()}_io', namespace=self.get_namespace(),
                        context=self.context, use_global_arguments=False,
                        start_parameter_services=False, enable_rosout=False)
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        io = self._io

        def publishers(msg_type: Any, topic: str) -> List[Any]:
            return [io.create_publisher(msg_type, f'{name}/{topic}', RELIABLE_10,
                                        event_callbacks=quiet) for name in self.robots]

        self._odom_pubs = publishers(Odometry, 'odom')
        self._joint_pubs = publishers(JointState, 'joint_states')
        self._truth_pubs = publishers(Odometry, 'ground_truth')
        # The raw publish of each handle, bound once: Publisher.publish(bytes) calls it after a
        # type check, a few microseconds per message that add up over N robots every tick.
        self._send_odom = [pub.handle.publish_raw for pub in self._odom_pubs]
        self._send_joints = [pub.handle.publish_raw for pub in self._joint_pubs]
        self._truth_wanted = np.zeros(n, dtype=bool)
        self._tf_pub = None
        if TFMessage is not None:
            self._tf_pub = io.create_publisher(TFMessage, '/tf', TF_QOS, event_callbacks=quiet)
        elif p['enable_odom_tf']:
            self.get_logger().info(
                'tf2_msgs is not importable: odom -> base is not published on /tf '
                '(each odom carries the same pose)')
        self._reset_services = [
            io.create_service(Trigger, f'{name}/reset_odometry', lambda _, response: response)
            for name in self.robots]

        auto = p['cmd_vel_type'] == 'auto'
        self._kinds = ['twist' if auto else p['cmd_vel_type']] * n
        self._subs: List[Any] = [None] * n
        self._takes: List[Any] = [None] * n  # (take_message of the handle, message type)
        for i in range(n):
            self._subscribe(i, self._kinds[i])
        rate = p['publish_rate']
        self._per_second = max(1, int(round(rate)))
        self._service_every = max(1, int(rate / _SERVICE_POLL_HZ))
        self._poll_types = auto
        self._poll_next = 0
        self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(
            f'fleet_node ready: {n} robots ({self.robots[0]}..{self.robots[-1]}) at {rate:g} '
            f'Hz, {p["integration_method"]} odometry, model {p["model"]}, cmd_vel type '
            f'{p["cmd_vel_type"]}')

    def destroy_node(self) -> None:
        """Destroy the hidden I/O node with this one."""
        io = getattr(self, '_io', None)
        if io is not None:
            io.destroy_node()
            self._io = None
        super().destroy_node()

    # -- parameters ----------------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Check the robot list and that the base parameters make a valid config.

        :param values: every parameter's typed value.
        :raises ParameterError: naming what is wrong.
        """
        fleet_layout(values)
        base_config(base_values(values))

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Hand accepted changes to every robot (state kept); relabel if a label changed.

        :param changed: the changed parameters.
        """
        self.simulator.reconfigure(base_config(base_values(self.params)))
        if _LABELS & set(changed):
            self._encoder = FleetEncoder(self.params, self.namespaces)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

    # -- cmd_vel -------------------------------------------------------------------------------

    def _subscribe(self, i: int, kind: str) -> None:
        """(Re)subscribe robot i's cmd_vel, raw, as message type ``kind``."""
        if self._subs[i] is not None:
            self._io.destroy_subscription(self._subs[i])
        self._subs[i] = self._io.create_subscription(
            _TYPES[kind][0], f'{self.robots[i]}/cmd_vel', lambda _: None, RELIABLE_10,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False), raw=True)
        self._takes[i] = (self._subs[i].handle.take_message, self._subs[i].msg_type)
        self._kinds[i] = kind

    def _poll_cmd_vel_types(self) -> None:
        """Follow the publishers of a few robots' cmd_vel (each robot about once a second)."""
        n = len(self.robots)
        count = -(-n // self._per_second)
        for i in range(self._poll_next, min(n, self._poll_next + count)):
            sub = self._subs[i]
            found = {info.topic_type
                     for info in self._io.get_publishers_info_by_topic(sub.topic_name)}
            current = _TYPES[self._kinds[i]][1]
            other = 'twist_stamped' if self._kinds[i] == 'twist' else 'twist'
            if current not in found and _TYPES[other][1] in found:
                self.get_logger().info(
                    f'cmd_vel_type auto: publishers on {sub.topic_name} are '
                    f'{_TYPES[other][1]}; switching from {current}')
                self._subscribe(i, other)
        self._poll_next = 0 if self._poll_next + count >= n else self._poll_next + count

    def _drain(self, now_ns: int) -> None:
        """Take every waiting command of every robot, raw, and hand them over at once."""
        taken = {'twist': ([], [], []), 'twist_stamped': ([], [], [])}
        for i, (take, msg_type) in enumerate(self._takes):
            got = take(msg_type, True)
            if got is None:
                continue
            data, robots, received = taken[self._kinds[i]]
            while got is not None:
                data.append(got[0])
                robots.append(i)
                received.append(got[1].get('received_timestamp', 0))
                got = take(msg_type, True)
        sim_time = self._clock.ros_time_is_active
        for kind, (data, robots, received) in taken.items():
            if data:
                self._command(kind == 'twist_stamped', data, np.array(robots),
                              np.zeros(len(data), np.int64) if sim_time
                              else np.array(received, dtype=np.int64), now_ns)

    def _command(self, stamped: bool, data: List[bytes], robots: np.ndarray,
                 received_ns: np.ndarray, now_ns: int) -> None:
        """Decode one batch of commands with numpy and give the good ones to the fleet."""
        self.commands_handled += len(data)
        sizes = np.array([len(d) for d in data], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        try:
            linear, angular, stamp = twist_records(
                np.frombuffer(b''.join(data), dtype=np.uint8), starts, sizes, stamped)
        except CdrError as err:
            self.get_logger().warning(f'cmd_vel dropped: {err}',
                                      throttle_duration_sec=_THROTTLE_S)
            return
        # the time of a command: its receive time (the tick's under sim time), or a stamp
        times = np.where(received_ns > 0, received_ns, now_ns)
        if stamp is not None:
            times = np.where(stamp != 0, stamp, times)
        good = np.isfinite(linear).all(axis=1) & np.isfinite(angular).all(axis=1)
        refused = ~good
        refused[good] = ~self.simulator.set_commands(robots[good], linear[good, 0],
                                                     angular[good, 2], times[good] * 1e-9)
        if refused.any():
            self._warn_refused(robots, linear, angular, refused)

    def _warn_refused(self, robots: np.ndarray, linear: np.ndarray, angular: np.ndarray,
                      refused: np.ndarray) -> None:
        """Warn (throttled) naming each refused robot and why: the core's own words."""
        why: Dict[str, List[str]] = {}
        for k in np.flatnonzero(refused).tolist():
            name = self.robots[int(robots[k])]
            v, omega = float(linear[k, 0]), float(angular[k, 2])
            finite = bool(np.isfinite(linear[k]).all() and np.isfinite(angular[k]).all())
            problem = command_problem(v, omega) or (
                'non-finite stamp' if finite
                else 'non-finite field (linear.y, linear.z, angular.x or angular.y)')
            names = why.setdefault(problem, [])
            if name not in names:
                names.append(name)
        text = '; '.join(f'{problem} for {", ".join(sorted(names))}'
                         for problem, names in why.items())
        self.get_logger().warning(f'cmd_vel dropped: {text}; keeping the last good command',
                                  throttle_duration_sec=_THROTTLE_S)

    # -- service -------------------------------------------------------------------------------

    def _poll_services(self) -> None:
        for i, srv in enumerate(self._reset_services):
            got = srv.handle.service_take_request(Trigger.Request)
            if got is None or got[1] is None:
                continue
            self.simulator.reset([i])
            x, y, yaw = self.simulator.initial_poses[i].tolist()
            response = Trigger.Response(
                success=True,
                message=f'{self.robots[i]}: odometry reset to x={x:g} y={y:g} yaw={yaw:g}')
            self.get_logger().info(response.message)
            srv.send_response(response, got[1])

    # -- tick ----------------------------------------------------------------------------------

    def _tick(self) -> None:
        """Take commands, step every robot over the measured dt, publish; no math here."""
        self._ticks += 1
        now = self._clock.now().nanoseconds
        self._drain(now)
        if self._ticks % self._service_every == 0:
            self._poll_services()
        if self._poll_types:
            self._poll_cmd_vel_types()
        if self._ticks % self._per_second == 1 % self._per_second:
            self._truth_wanted = np.array([pub.get_subscription_count() > 0
                                           for pub in self._truth_pubs])
        last = self._last_tick_ns
        self._last_tick_ns = now
        if last is None or now == last:
            self._publish(self.simulator.step(now * 1e-9, 0.0), now)
        elif now > last:
            self._publish(self.simulator.step(now * 1e-9, (now - last) * 1e-9), now)
        else:
            self.get_logger().warning(
                f'clock jumped backwards by {(last - now) / NS_PER_S:.3f} s; step dropped, '
                're-anchored on the new time', throttle_duration_sec=_THROTTLE_S)
            held = self.simulator.commands
            have = np.flatnonzero(np.isfinite(held[:, 2]))
            self.simulator.set_commands(have, held[have, 0], held[have, 1], now * 1e-9)
            self._publish(self.simulator.step(now * 1e-9, 0.0), now)

    def _publish(self, out: StepOutput, now: int) -> None:
        recovered = self.simulator.recoveries != self._recoveries
        if recovered.any():
            self._recoveries = self.simulator.recoveries
            self.get_logger().error(
                f'simulator state became non-finite at t={now / NS_PER_S:.3f} s for '
                + ', '.join(np.array(self.robots)[recovered].tolist())
                + '; reset to their last finite poses, at rest',
                throttle_duration_sec=_THROTTLE_S)
        enc = self._encoder
        finite = (np.isfinite(out.pose).all(axis=1) & np.isfinite(out.v)
                  & np.isfinite(out.omega) & np.isfinite(out.wheel_angles).all(axis=1)
                  & np.isfinite(out.wheel_speeds).all(axis=1)
                  & np.isfinite(out.wheel_efforts).all(axis=1))
        every = bool(finite.all())
        if not every:
            self.get_logger().error(
                'simulator produced a non-finite value for '
                + ', '.join(np.array(self.robots)[~finite].tolist())
                + '; nothing published for them this tick', throttle_duration_sec=_THROTTLE_S)
        odom = enc.split(enc.odom, enc.odometry(now, out.pose, out.v, out.omega))
        joints = enc.split(enc.joints, enc.joint_states(now, out.wheel_angles,
                                                        out.wheel_speeds, out.wheel_efforts))
        robots = range(len(odom)) if every else np.flatnonzero(finite).tolist()
        send_odom, send_joints = self._send_odom, self._send_joints
        for i in robots:
            send_odom[i](odom[i])
            send_joints[i](joints[i])
        if self._tf_pub is not None and self.params['enable_odom_tf'] and every:
            self._tf_pub.publish(enc.transforms(now, out.pose))
        wanted = self._truth_wanted
        if wanted.any():
            ok = wanted & np.isfinite(out.true_pose).all(axis=1) & np.isfinite(out.true_v) \
                & np.isfinite(out.true_omega)
            truth = enc.split(enc.truth, enc.odometry(now, out.true_pose, out.true_v,
                                                      out.true_omega, truth=True))
            for i in np.flatnonzero(ok).tolist():
                self._truth_pubs[i].publish(truth[i])


def main(args: Optional[List[str]] = None) -> None:
    """Run ``fleet_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(FleetNode, args)


if __name__ == '__main__':
    main()
