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
``<name>/reset_odometry``   std_srvs/Trigger (service)                  ``reset_services``
``/tf``                     tf2_msgs/TFMessage                          one message, N robots
``<name>/tf``               tf2_msgs/TFMessage                          ``tf_topic: tf`` instead
==========================  ==========================================  ======================

``tf_topic`` chooses the tf layout: ``/tf`` (default) puts every robot's odom -> base in one
message on one tree, so the robots' frames must differ: a ``tf_frame_prefix`` without ``~`` or
``tf_frame_prefix_enable: false`` would give them all the same frames, and is refused at start
(and at run time) with one line. ``tf`` gives each robot a tree of its own on ``<name>/tf``
(the multi-robot layout of ``-r /tf:=tf``), where shared frame names are allowed.

The hot path creates no message object per robot. Commands go through
:class:`diffdrive_ros.nodes.intake.CommandIntake`, the intake ``base_node`` uses with N = 1:
taken raw (CDR bytes) from subscriptions of a second, hidden node that is never spun, once per
tick, and decoded with numpy record by record, so a bad record stops its own robot only;
outputs go through :class:`diffdrive_ros.nodes.outputs.NodeOutputs`, the output path
``base_node`` uses with N = 1: encoded for all robots at once and published as bytes, on
publishers without event handlers (``<name>/tf`` with tf2's broadcaster QoS, keep-last
100). So the executor waits on the timer and the parameter services only, whatever N is.
The hidden node takes the global arguments (``-r`` remaps) as the node does, under its own
name. The reset services are polled about ten
times a second; the writers' readers (beyond 50 robots; a writer no reader matches is not
written to, and no message is encoded that no reader would get) and (``cmd_vel_type: auto``)
the command publishers are looked at about once a second; all spread over the ticks.

Robot ``name`` draws its noise from seed ``(seed + crc32(name)) mod 2**31``
(:func:`diffdrive_ros.core.fleet.robot_seed`). Without a world robots do not collide; with a
``map`` (or ``map_topic``) the fleet shares one world
(:class:`diffdrive_ros.nodes.world.NodeWorld`): one ``map`` topic and one unprefixed ``map``
frame, ``<name>/scan`` (every robot in one vectorised call; robots see each other),
``<name>/initialpose``, map -> odom beside each odom -> base, and bodies that never overlap.
A command the core refuses
(non-finite, or beyond :data:`diffdrive_ros.core.limits.COMMAND_BOUND`) is dropped with a
throttled warning naming the robots; a robot whose state would become non-finite is put back at
its last finite pose by the core, and the node says so and carries on.
"""

import os
import sys
from typing import Any, List, Mapping, Optional, Sequence

from diffdrive_ros.core.base import StepOutput
from diffdrive_ros.core.fleet import FleetSimulator, robot_seed
from diffdrive_ros.messages.frames import MAP_FRAME, OutputFrames, robot_name, shared_frames
from diffdrive_ros.nodes.clock import check_clock, follow_clock, own_clock
from diffdrive_ros.nodes.common import check_robot_names, main_exit, SpecNode
from diffdrive_ros.nodes.entities import ignore_local_endpoints, IoNodes
from diffdrive_ros.nodes.intake import CommandIntake
from diffdrive_ros.nodes.outputs import check_frames, NodeOutputs
from diffdrive_ros.nodes.world import build_world, NodeWorld
from diffdrive_ros.params.base import base_config
from diffdrive_ros.params.fleet import base_values, fleet_layout, FLEET_PARAMS
from diffdrive_ros.params.imu import imu_config
from diffdrive_ros.params.spec import ParameterError
from std_srvs.srv import Trigger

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

    def __init__(self, node_name: str = 'fleet_node', *,
                 io_args: Optional[Sequence[str]] = None, **kwargs: Any) -> None:
        """
        Declare parameters, build the fleet, create every robot's topics and the timer.

        :param node_name: the node's name.
        :param io_args: the process's command line (as given to ``rclpy.init``): the robots'
            entities are then spread over DDS participants of their own
            (:class:`~diffdrive_ros.nodes.entities.IoNodes`), which the Fast DDS profile of
            :func:`~diffdrive_ros.nodes.entities.ignore_local_endpoints` must keep apart, as
            ``main`` does; None: on one hidden node of this node's context.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid.
        """
        self._world = None  # the core world, built by check_parameters; None without a map
        super().__init__(node_name, FLEET_PARAMS, **kwargs)
        p = self.params
        self.sim_clock = own_clock(self, p)  # publish_clock: /clock, before any timer
        self.clock_follower = follow_clock(self)  # use_sim_time: /clock off the executor
        self.robots, poses = fleet_layout(p)
        if self._world is not None and self._world.start_poses is not None:
            poses = self._world.start_poses  # no initial_poses: placed in free space of the map
        n = len(self.robots)
        seeds = [robot_seed(p['seed'], name) for name in self.robots]
        self.simulator = FleetSimulator(base_config(base_values(p)), poses, seeds, self._world)
        self._map_frame = None if self._world is None else MAP_FRAME
        self.namespaces = [_join(self.get_namespace(), name) for name in self.robots]
        self._clock = self.get_clock()
        self._ticks = 0

        # Every per-robot entity lives on a node the executor never sees: the wait set holds
        # the timer and the parameter services only, however many robots there are. It takes
        # the global arguments (remaps) like this node, under a name of its own; with io_args,
        # one such node per part of the fleet and kind of entity (writers, readers, services),
        # each on a DDS participant of its own.
        self._io = IoNodes(self.get_name(), self.get_namespace(), n, self.context, io_args,
                           kinds=('writers', 'readers')
                           + (('services',) if p['reset_services'] else ()))
        ios = [self._io.of(i) for i in range(n)]  # the writers'
        #: The output path of both nodes (:class:`NodeOutputs`): CDR for all robots at once.
        self.outputs = NodeOutputs(self, self.robots, self.namespaces, p, self._map_frame,
                                   owners=ios, seeds=seeds)
        self._reset_services = [
            self._io.of(i, 'services').create_service(
                Trigger, robot_name(name, 'reset_odometry'), lambda _, response: response)
            for i, name in enumerate(self.robots if p['reset_services'] else [])]
        # each service's take bound once: through Service.handle, a poll cost twice as much
        self._take_requests = [srv.handle.service_take_request for srv in self._reset_services]
        #: The world's topics (:class:`NodeWorld`), or None without a map.
        self.world = None if self._world is None else NodeWorld(
            self, self._world, self.robots, self.namespaces, p,
            lambda i, pose: self.simulator.place([i], [pose]), io=ios)

        rate = p['publish_rate']
        self.intake = CommandIntake(self, self.robots, p['cmd_vel_type'], rate,
                                    self.simulator.set_commands,
                                    io=[self._io.of(i, 'readers') for i in range(n)])
        self._service_every = max(1, int(rate / _SERVICE_POLL_HZ))
        self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(
            f'fleet_node ready: {n} robots ({self.robots[0]}..{self.robots[-1]}) at {rate:g} '
            f'Hz, {p["integration_method"]} odometry, model {p["model"]}, cmd_vel type '
            f'{p["cmd_vel_type"]}' + ('' if self.world is None else f'; {self.world.describe()}')
            + self.outputs.describe())

    @property
    def commands_handled(self) -> int:
        """Return the number of cmd_vel messages taken, dropped ones included."""
        return self.intake.commands_handled

    def destroy_node(self) -> None:
        """
        Log what is pending, then destroy the hidden I/O nodes with this one.

        The pending problem reports and the world's final contact count are logged; the I/O
        nodes go readers first (cheap, see entities).
        """
        if getattr(self, 'intake', None) is not None:
            self.intake.finish()
        if getattr(self, 'world', None) is not None:
            self.world.finish()
        if getattr(self, 'clock_follower', None) is not None:
            self.clock_follower.destroy()
        io = getattr(self, '_io', None)
        if io is not None:
            io.destroy()
            self._io = None
        super().destroy_node()

    # -- parameters ----------------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Check the robot list, the base config, and that robots sharing a tf tree share no frame.

        :param values: every parameter's typed value.
        :raises ParameterError: naming what is wrong.
        """
        robots, poses = fleet_layout(values)
        check_robot_names(self, robots)
        check_clock(self, values)
        base_config(base_values(values))
        imu_config(values)
        self._world = build_world(values, poses, robots,
                                  [robot_seed(values['seed'], name) for name in robots],
                                  'initial_poses', self._world,
                                  given=bool(values['initial_poses']),
                                  warn=self.get_logger().warning)
        check_frames(values, _join(self.get_namespace(), robots[0]), self._world)
        # one tree: odom -> base, or a world's map -> odom alone (enable_odom_tf false)
        ours = values['enable_odom_tf'] or (self._world is not None and values['enable_map_tf'])
        if ours and values['tf_topic'] != 'tf' and len(robots) > 1:
            namespace = self.get_namespace()
            shared = shared_frames([OutputFrames.from_params(values, _join(namespace, name))
                                    for name in robots])
            if shared:
                name = 'tf_frame_prefix' if values['tf_frame_prefix_enable'] \
                    else 'tf_frame_prefix_enable'
                raise ParameterError(name, values[name], (
                    f'gives several robots the same frames ({", ".join(shared[:4])}) on one '
                    f"{values['tf_topic']}: use a prefix with ~ (each robot's namespace) or "
                    'leave it empty, or set tf_topic: tf for a tree per robot'))

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Hand accepted changes to every robot (state kept); relabel if a label changed.

        :param changed: the changed parameters.
        """
        self.simulator.reconfigure(base_config(base_values(self.params)))
        self.outputs.relabel(self.params, changed)
        if getattr(self, 'world', None) is not None:  # the scans' frames follow
            self.world.relabel(self.params, changed)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

    # -- service -------------------------------------------------------------------------------

    def _poll_services(self) -> None:
        """Take the waiting reset requests of a share of the robots: each's every few ticks."""
        takes = self._take_requests
        every = self._service_every  # each service polled at about _SERVICE_POLL_HZ, spread
        share = -(-len(takes) // every)  # over the ticks, not all on one of them
        first = (self._ticks % every) * share
        request = Trigger.Request
        for i in range(first, min(len(takes), first + share)):
            got = takes[i](request)
            if got is None or got[1] is None:
                continue
            srv = self._reset_services[i]
            self.simulator.reset([i])
            self.outputs.forget([i])
            if self.world is not None:
                self.world.reset([i])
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
        dt = self.intake.tick(now)
        self._poll_services()
        self.outputs.look_for_readers()
        out = self.simulator.step(now * 1e-9, dt)
        if self.world is None:
            self._publish(out, now)
        else:  # the outputs go out while the scans are cast
            self.world.tick(now, out, lambda: self._publish(out, now))

    def _publish(self, out: StepOutput, now: int) -> None:
        """Publish a tick's output (:class:`NodeOutputs`, the path ``base_node`` uses too)."""
        self.outputs.publish(out, now, self.simulator.recoveries,
                             None if self.world is None else self.world.map_to_odom())


def main(args: Optional[List[str]] = None) -> None:
    """Run ``fleet_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    argv = sys.argv if args is None else args
    # Before rclpy starts; the robots then go on participants of their own (nodes.entities).
    io_args = argv if ignore_local_endpoints(os.environ) else None
    main_exit(lambda: FleetNode(io_args=io_args), args)


if __name__ == '__main__':
    main()
