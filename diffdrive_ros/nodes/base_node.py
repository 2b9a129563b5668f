"""
The simulated differential-drive base: ``cmd_vel`` in; ``odom``, ``joint_states`` out.

A thin node around :class:`diffdrive_ros.core.base.BaseSimulator`, which does every computation
(rate limits, IK eq. 1.6, saturation, FK eq. 1.5, integration eqs. 1.10/1.11). The node holds
the parameters (declared from :data:`diffdrive_ros.params.base.BASE_PARAMS`), the topics and the
timer. Topic names are relative, so a namespace moves all of them:

=====================  ============================================  ==========================
topic                  type                                          note
=====================  ============================================  ==========================
``cmd_vel`` (sub)      geometry_msgs/Twist or TwistStamped           ``cmd_vel_type``
``odom``               nav_msgs/Odometry                             odometry pose and twist
``joint_states``       sensor_msgs/JointState                        wheel angle, speed, effort
``ground_truth``       nav_msgs/Odometry                             true pose (slip, dynamics)
``/tf``                tf2_msgs/TFMessage                            ``tf_topic``; tf2_msgs
``reset_odometry``     std_srvs/Trigger (service)                    back to ``initial_pose``
=====================  ============================================  ==========================

All topics are reliable, keep-last 10, except the tf topic (reliable, keep-last 100, volatile:
tf2's broadcaster QoS): ``/tf`` by default, or ``tf_topic: tf``, ``<namespace>/tf``, a tree of
the namespace's own. The service follows the rule of both nodes
(:func:`diffdrive_ros.messages.frames.robot_name`): ``reset_odometry`` in the robot's
namespace. Each tick of the node clock (``use_sim_time`` works) steps the simulator over the
time measured since the previous tick and publishes the result stamped with the tick's time.
While the clock stands still nothing moves.

``cmd_vel`` goes through :class:`diffdrive_ros.nodes.intake.CommandIntake`, the intake of
``fleet_node`` with one robot (this node is the fleet case N = 1): records decoded with numpy
(little- or big-endian CDR; a bad record is refused with a warning), a stamp far from the node
clock replaced by the receive time, ``cmd_vel_type: auto`` following the publishers, a
backwards clock jump dropping the step, and one wording of every problem. A command the core
refuses (non-finite, or beyond :data:`diffdrive_ros.core.limits.COMMAND_BOUND`) is dropped
with a throttled warning; should the state ever become non-finite, the core puts the base
back at its last finite pose and the node says so once and carries on.

With a ``map`` (or ``map_topic``) the base drives in a world
(:class:`diffdrive_ros.nodes.world.NodeWorld`, the fleet's with N = 1): collisions in the
simulator's step, ``map``, ``scan``, ``initialpose``, map -> odom in the same TFMessage as
odom -> base, and ``ground_truth`` in ``map``.
"""

import array
from dataclasses import replace
import math
from typing import Any, List, Mapping, Optional

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, StepOutput
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.fields import set_yaw, stamp_from_ns
from diffdrive_ros.messages.frames import MAP_FRAME, OutputFrames, robot_name
from diffdrive_ros.nodes.clock import check_clock, follow_clock, own_clock
from diffdrive_ros.nodes.common import (check_robot_names, main_exit, RELIABLE_10, SpecNode,
                                        TF_QOS)
from diffdrive_ros.nodes.intake import CommandIntake
from diffdrive_ros.nodes.world import build_world, NodeWorld
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.world import WORLD_PARAMS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

try:  # tf2_msgs is not on PyPI; on a full ROS machine it is there.
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the machine
    TFMessage = None

_THROTTLE_S = 5.0


class BaseNode(SpecNode):
    """
    ROS front end of :class:`BaseSimulator`: parameters, topics, timer, service.

    :attr:`simulator` is the core object; :attr:`cmd_vel_type` is the message type currently
    subscribed (``twist`` or ``twist_stamped``); :attr:`last_command` is the last good
    ``(v, omega)`` and :attr:`commands_handled` counts cmd_vel messages, dropped ones included.
    """

    def __init__(self, node_name: str = 'base_node', **kwargs: Any) -> None:
        """
        Declare parameters, build the simulator, create topics, the service and the timers.

        :param node_name: the node's name.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid.
        """
        self._config: Optional[BaseConfig] = None  # built by check_parameters
        self._world = None  # idem: the core world, None without a map
        super().__init__(node_name, BASE_PARAMS + WORLD_PARAMS, **kwargs)
        p = self.params
        self.sim_clock = own_clock(self, p)  # publish_clock: /clock, before any timer
        self.clock_follower = follow_clock(self)  # use_sim_time: /clock off the executor
        self.simulator = BaseSimulator(self._config, self._world)
        self._clock = self.get_clock()
        self.last_command = (0.0, 0.0)
        self._recoveries = 0

        # Output publishers without rclpy's default QoS/type event handlers: each handler is
        # one more entity in every executor wait; the subscriber side still reports mismatches.
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._odom_pub = self.create_publisher(Odometry, 'odom', RELIABLE_10,
                                               event_callbacks=quiet)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', RELIABLE_10,
                                                event_callbacks=quiet)
        self._truth_pub = self.create_publisher(Odometry, 'ground_truth', RELIABLE_10,
                                                event_callbacks=quiet)
        self._tf_pub = None
        if TFMessage is not None:
            self._tf_pub = self.create_publisher(TFMessage, p['tf_topic'], TF_QOS,
                                                 event_callbacks=quiet)
        elif p['enable_odom_tf']:
            self.get_logger().info(
                'tf2_msgs is not importable: odom -> base is not published on /tf '
                '(odom carries the same pose)')
        self._build_messages()

        # One robot, named '' (its topics are the node's): the fleet's intake with N = 1.
        self.intake = CommandIntake(self, [''], p['cmd_vel_type'], p['publish_rate'],
                                    self._take_commands)
        self.create_service(Trigger, robot_name('', 'reset_odometry'), self._on_reset)
        #: The world's topics (:class:`NodeWorld`, robot ''), or None without a map.
        self.world = None if self._world is None else NodeWorld(
            self, self._world, [''], [self.get_namespace()], p,
            lambda i, pose: self.simulator.place(pose))
        self._timer = self.create_timer(1.0 / p['publish_rate'], self._tick)
        self.get_logger().info(
            f'base_node ready: {p["publish_rate"]:g} Hz, {p["integration_method"]} odometry, '
            f'model {p["model"]}, frames {self._odom_frame} -> {self._base_frame}, '
            f'cmd_vel type {p["cmd_vel_type"]}'
            + ('' if self.world is None else f'; {self.world.describe()}'))

    # -- parameters ----------------------------------------------------------------------------

    def destroy_node(self) -> None:
        """Log the pending problem reports and the world's final contact count, then go."""
        if getattr(self, 'intake', None) is not None:
            self.intake.finish()
        if getattr(self, 'world', None) is not None:
            self.world.finish()
        if getattr(self, 'clock_follower', None) is not None:
            self.clock_follower.destroy()
        super().destroy_node()

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Build the :class:`BaseConfig` the values make (cross checks live in the core).

        The config is kept for :meth:`on_parameters_changed`, which follows only when the
        change is accepted, so a change is validated and built once.

        :param values: every parameter's typed value, the proposed change applied.
        :raises ParameterError: if the core refuses the combination.
        """
        check_clock(self, values)
        check_robot_names(self, [''], parameter='namespace')
        self._config = base_config(values)
        self._world = build_world(values, [values['initial_pose']], [''], [values['seed']],
                                  'initial_pose', self._world,
                                  warn=self.get_logger().warning,
                                  given=self.given('initial_pose', values))
        if self._world is not None and self._world.start_poses is not None \
                and not self.given('initial_pose', values):  # placed in free space of the map
            self._config = replace(self._config,
                                   initial_pose=tuple(self._world.start_poses[0].tolist()))

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Hand accepted changes to the simulator (state kept) and rebuild the message headers.

        :param changed: the changed parameters.
        """
        self.simulator.reconfigure(self._config)
        self._build_messages()
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

    # -- pre-built messages --------------------------------------------------------------------

    def _build_messages(self) -> None:
        """Fill every field that does not change per tick; keep handles to the ones that do."""
        p = self.params
        frames = OutputFrames.from_params(p, self.get_namespace())
        self._odom_frame = frames.odom_frame
        self._base_frame = frames.base_frame
        self._odom = self._odometry_message(np.array(frames.pose_covariance),
                                            np.array(frames.twist_covariance))
        self._truth = self._odometry_message(np.zeros(36), np.zeros(36))
        if self._world is not None:  # the true body lives in map
            self._truth.header.frame_id = MAP_FRAME

        joints = JointState()
        joints.name = list(frames.joints)
        joints.position = array.array('d', [0.0, 0.0])
        joints.velocity = array.array('d', [0.0, 0.0])
        joints.effort = array.array('d', [0.0, 0.0])
        self._joints = joints

        self._tf = None
        if self._tf_pub is not None and p['enable_odom_tf']:
            transform = TransformStamped()
            transform.header.frame_id = self._odom_frame
            transform.child_frame_id = self._base_frame
            transform.transform.rotation.w = 1.0
            self._tf = TFMessage(transforms=[transform])
            if self._world is not None:  # map -> odom in the same message (REP 105)
                map_odom = TransformStamped()
                map_odom.header.frame_id = MAP_FRAME
                map_odom.child_frame_id = self._odom_frame
                map_odom.transform.rotation.w = 1.0
                self._tf.transforms.append(map_odom)

    def _odometry_message(self, pose_cov: np.ndarray, twist_cov: np.ndarray) -> Odometry:
        msg = Odometry()
        msg.header.frame_id = self._odom_frame
        msg.child_frame_id = self._base_frame
        msg.pose.pose.orientation.w = 1.0
        msg.pose.covariance = pose_cov
        msg.twist.covariance = twist_cov
        return msg

    # -- cmd_vel -------------------------------------------------------------------------------

    @property
    def cmd_vel_type(self) -> str:
        """Return the message type subscribed on cmd_vel now: ``twist`` or ``twist_stamped``."""
        return self.intake.kinds[0]

    @property
    def commands_handled(self) -> int:
        """Return the number of cmd_vel messages taken, dropped ones included."""
        return self.intake.commands_handled

    def _take_commands(self, robots: np.ndarray, v: np.ndarray, omega: np.ndarray,
                       times: np.ndarray) -> np.ndarray:
        """Hand the intake's commands to the simulator in order; return which it took."""
        taken = np.array([self.simulator.set_command(a, b, t) for a, b, t
                          in zip(v.tolist(), omega.tolist(), times.tolist())], dtype=bool)
        if taken.any():
            k = int(np.flatnonzero(taken)[-1])
            self.last_command = (float(v[k]), float(omega[k]))
        return taken

    # -- service -------------------------------------------------------------------------------

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.simulator.reset()
        if self.world is not None:
            self.world.reset([0])
        x, y, yaw = self.simulator.config.initial_pose
        response.success = True
        response.message = f'odometry reset to x={x:g} y={y:g} yaw={yaw:g}'
        self.get_logger().info(response.message)
        return response

    # -- tick ----------------------------------------------------------------------------------

    def _tick(self) -> None:
        """Take the commands, step the simulator over the measured dt and publish."""
        now = self._clock.now().nanoseconds
        out = self.simulator.step(now * 1e-9, self.intake.tick(now))
        if self.world is not None:
            self.world.tick(now, out)
        self._publish(out, now)

    def _publish(self, out: StepOutput, now: int) -> None:
        if self.simulator.recoveries != self._recoveries:
            self._recoveries = self.simulator.recoveries
            x, y, yaw = out.pose
            self.get_logger().error(
                f'simulator state became non-finite at t={now / NS_PER_S:.3f} s; reset to the '
                f'last finite pose x={x:g} y={y:g} yaw={yaw:g}, at rest', once=True)
        pose = out.pose
        angles = out.wheel_angles
        speeds = out.wheel_speeds
        efforts = out.wheel_efforts
        if not math.isfinite(pose[0] + pose[1] + pose[2] + out.v + out.omega + angles[0]
                             + angles[1] + speeds[0] + speeds[1] + efforts[0] + efforts[1]):
            self.get_logger().error(
                'simulator produced a non-finite value; nothing published this tick',
                throttle_duration_sec=_THROTTLE_S)
            return
        odom = self._odom
        stamp_from_ns(odom.header.stamp, now)
        position = odom.pose.pose.position
        position.x = pose[0]
        position.y = pose[1]
        set_yaw(odom.pose.pose.orientation, pose[2])
        odom.twist.twist.linear.x = out.v
        odom.twist.twist.angular.z = out.omega
        self._odom_pub.publish(odom)

        joints = self._joints
        stamp_from_ns(joints.header.stamp, now)
        position = joints.position
        position[0] = angles[0]
        position[1] = angles[1]
        velocity = joints.velocity
        velocity[0] = speeds[0]
        velocity[1] = speeds[1]
        effort = joints.effort
        effort[0] = efforts[0]
        effort[1] = efforts[1]
        self._joint_pub.publish(joints)

        if self._tf is not None:
            transform = self._tf.transforms[0]
            stamp_from_ns(transform.header.stamp, now)
            transform.transform.translation.x = pose[0]
            transform.transform.translation.y = pose[1]
            set_yaw(transform.transform.rotation, pose[2])
            if self.world is not None:
                map_odom = self._tf.transforms[1]
                map_odom.header.stamp = transform.header.stamp
                mx, my, myaw = self.world.map_to_odom()[0].tolist()
                map_odom.transform.translation.x = mx
                map_odom.transform.translation.y = my
                set_yaw(map_odom.transform.rotation, myaw)
            self._tf_pub.publish(self._tf)

        if self._truth_pub.get_subscription_count():
            self._publish_truth(out, now)

    def _publish_truth(self, out: StepOutput, now: int) -> None:
        true_pose = out.true_pose
        if not math.isfinite(true_pose[0] + true_pose[1] + true_pose[2] + out.true_v
                             + out.true_omega):
            return
        truth = self._truth
        stamp_from_ns(truth.header.stamp, now)
        truth.pose.pose.position.x = true_pose[0]
        truth.pose.pose.position.y = true_pose[1]
        set_yaw(truth.pose.pose.orientation, true_pose[2])
        truth.twist.twist.linear.x = out.true_v
        truth.twist.twist.angular.z = out.true_omega
        self._truth_pub.publish(truth)


def main(args: Optional[List[str]] = None) -> None:
    """Run ``base_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(BaseNode, args)


if __name__ == '__main__':
    main()
