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
``imu``                sensor_msgs/Imu                               ``imu.rate`` > 0
``/tf_static``         tf2_msgs/TFMessage                            latched fixed frames
``reset_odometry``     std_srvs/Trigger (service)                    back to ``initial_pose``
=====================  ============================================  ==========================

The outputs take the fleet's path with N = 1 (:class:`diffdrive_ros.nodes.outputs.NodeOutputs`):
encoded as CDR with numpy and published as bytes, on writers without event handlers, and a
writer no reader matches is not written to (the tf writer is asked at every tick). All topics
are reliable, keep-last 10, except the tf topic (reliable, keep-last 100, volatile:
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

from dataclasses import replace
from typing import Any, List, Mapping, Optional

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, StepOutput
from diffdrive_ros.messages.frames import MAP_FRAME, robot_name
from diffdrive_ros.nodes.clock import check_clock, follow_clock, own_clock
from diffdrive_ros.nodes.common import check_robot_names, main_exit, SpecNode
from diffdrive_ros.nodes.intake import CommandIntake
from diffdrive_ros.nodes.outputs import check_frames, NodeOutputs
from diffdrive_ros.nodes.world import build_world, NodeWorld
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.imu import imu_config, IMU_PARAMS
from diffdrive_ros.params.world import WORLD_PARAMS
import numpy as np
from std_srvs.srv import Trigger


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
        super().__init__(node_name, BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS, **kwargs)
        p = self.params
        self.sim_clock = own_clock(self, p)  # publish_clock: /clock, before any timer
        self.clock_follower = follow_clock(self)  # use_sim_time: /clock off the executor
        self.simulator = BaseSimulator(self._config, self._world)
        self._clock = self.get_clock()
        self._clock_handle = self._clock.handle
        self.last_command = (0.0, 0.0)

        # The fleet's output path with N = 1: CDR for odom, joint_states, ground_truth and /tf,
        # on writers without event handlers (they never enter the executor's wait set).
        self.outputs = NodeOutputs(self, [''], [self.get_namespace()], p,
                                   None if self._world is None else MAP_FRAME)
        frames = self.outputs.frames[0]
        self._odom_frame, self._base_frame = frames.odom_frame, frames.child_frame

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
            + ('' if self.world is None else f'; {self.world.describe()}')
            + self.outputs.describe())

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
        imu_config(values)
        self._world = build_world(values, [values['initial_pose']], [''], [values['seed']],
                                  'initial_pose', self._world,
                                  warn=self.get_logger().warning,
                                  given=self.given('initial_pose', values))
        check_frames(values, self.get_namespace(), self._world)
        if self._world is not None and self._world.start_poses is not None \
                and not self.given('initial_pose', values):  # placed in free space of the map
            self._config = replace(self._config,
                                   initial_pose=tuple(self._world.start_poses[0].tolist()))

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Hand accepted changes to the simulator (state kept); relabel if a label changed.

        :param changed: the changed parameters.
        """
        self.simulator.reconfigure(self._config)
        self.outputs.relabel(self.params, changed)
        if getattr(self, 'world', None) is not None:  # the scans' frames follow
            self.world.relabel(self.params, changed)
        frames = self.outputs.frames[0]
        self._odom_frame, self._base_frame = frames.odom_frame, frames.child_frame
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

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
        self.outputs.forget([0])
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
        clock = self._clock_handle  # Clock.now() without its Time object: the same reading
        with clock:
            now = clock.get_now().nanoseconds
        out = self.simulator.step(now * 1e-9, self.intake.tick(now))
        if self.world is None:
            self._publish(out, now)
        else:  # the outputs go out while the scan is cast, as in fleet_node
            self.world.tick(now, out, lambda: self._publish(out, now))

    def _publish(self, out: StepOutput, now: int) -> None:
        """Publish a tick's output through the fleet's path (:class:`NodeOutputs`, N = 1)."""
        outputs = self.outputs
        outputs.look_for_readers()
        outputs.publish(out, now, self.simulator.recoveries,
                        None if self.world is None else self.world.map_to_odom())


def main(args: Optional[List[str]] = None) -> None:
    """Run ``base_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(BaseNode, args)


if __name__ == '__main__':
    main()
