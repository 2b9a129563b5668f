"""
A reactive wander node: ``scan`` in, ``cmd_vel`` out, for one robot or every robot of a fleet.

A thin node around :class:`diffdrive_ros.core.wander.Wanderer`, which steers away from the
nearest return, goes straight when clear and turns in place when blocked
(:mod:`diffdrive_ros.core.wander` has the rule). Each robot named in ``robots`` has, relative
to the node's namespace:

==========================  ==========================================  ======================
name                        type                                        note
==========================  ==========================================  ======================
``<name>/scan`` (sub)       sensor_msgs/LaserScan                       sensor-data QoS
``<name>/cmd_vel``          geometry_msgs/Twist                         at ``rate``
==========================  ==========================================  ======================

With ``robots: ['']`` (the default) the node drives one robot, on its own ``scan`` and
``cmd_vel``: ``wander_node --ros-args -r __ns:=/robot1`` beside a ``base_node`` in
``/robot1``. With the names of a ``fleet_node``'s robots it drives them all in one process.

As in ``fleet_node``, the per-robot entities live on a hidden node that is never spun: at each
tick the timer takes every waiting scan raw (CDR bytes, read with numpy by
:func:`diffdrive_ros.messages.scans.decode_scan`, keeping the newest), calls
:meth:`Wanderer.command` once for all robots and publishes the Twists encoded in one numpy
call, so the executor is woken by the timer alone, whatever the number of robots. A robot
whose latest scan is older than ``scan_timeout`` (node clock; received time) gets one zero
command and then none until its scans come back. A scan that cannot be read is dropped with a
throttled warning naming the robot; a scan whose geometry is not sound (non-finite angles, no
valid range interval: :func:`diffdrive_ros.core.wander.scan_problem`) is refused, and its robot
stops as if its scans had stopped, with a throttled warning.

The subscriptions are best effort (the sensor-data QoS), so they match a reliable publisher
and a best-effort one alike.
"""

import time
from typing import Any, List, Mapping, Optional

from diffdrive_ros.bag import cdr
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.core.wander import LatestScans, Wanderer
from diffdrive_ros.messages.commands import ProblemReport
from diffdrive_ros.messages.frames import robot_name
from diffdrive_ros.messages.scans import decode_scan
from diffdrive_ros.nodes.common import check_robot_names, ClientNode, main_exit, RELIABLE_10
from diffdrive_ros.params.fleet import client_robots
from diffdrive_ros.params.wander import wander_config, WANDER_PARAMS, wander_seeds
from geometry_msgs.msg import Twist
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan


class WanderNode(ClientNode):
    """
    ROS front end of :class:`Wanderer`: parameters, each robot's scan and cmd_vel, one timer.

    :attr:`wanderer` is the core object, :attr:`robots` the names in order; :attr:`scans_taken`
    counts the scans taken, unreadable ones included, and :attr:`commands_sent` the commands.
    """

    def __init__(self, node_name: str = 'wander_node', **kwargs: Any) -> None:
        """
        Declare parameters, build the controller, create every robot's topics and the timer.

        :param node_name: the node's name.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``...).
        :raises ParameterError: if a parameter override is invalid.
        """
        super().__init__(node_name, WANDER_PARAMS, **kwargs)
        p = self.params
        self.robots = client_robots(p)
        n = len(self.robots)
        self.wanderer = Wanderer(wander_config(p), wander_seeds(p, self.robots))
        self.scans = LatestScans(n)
        self.scans_taken = 0
        self.commands_sent = 0
        self._clock = self.get_clock()
        self._twist = cdr.FixedLayout('geometry_msgs/msg/Twist')
        self._unreadable = ProblemReport('scan dropped: ', '; keeping the last good scan')
        self._refused = ProblemReport('scan refused: ', '; stopped until a sound scan comes')

        self._open_io()
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        self._subs = [self._io.create_subscription(
            LaserScan, robot_name(name, 'scan'), lambda _: None, qos_profile_sensor_data,
            raw=True, event_callbacks=quiet_sub) for name in self.robots]
        self._takes = [sub.handle.take_message for sub in self._subs]
        self._pubs = [self._io.create_publisher(Twist, robot_name(name, 'cmd_vel'), RELIABLE_10,
                                                event_callbacks=quiet_pub)
                      for name in self.robots]
        self._send = [pub.handle.publish_raw for pub in self._pubs]
        self._timer = self.create_timer(1.0 / p['rate'], self._tick)
        self.get_logger().info(
            f'wander_node ready: {self.robots_text(self.robots)} at {p["rate"]:g} Hz, speed '
            f'{p["speed"]:g} m/s, stop at {p["stop_distance"]:g} m')

    # -- parameters ----------------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Check the robot list and the controller's config.

        :param values: every parameter's typed value.
        :raises ParameterError: naming what is wrong.
        """
        check_robot_names(self, client_robots(values), ('scan', 'cmd_vel'))
        wander_config(values)

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Give the controller the new config (each robot's state kept).

        :param changed: the changed parameters.
        """
        self.wanderer.config = wander_config(self.params)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{name}={value!r}' for name, value in changed.items()))

    # -- tick ----------------------------------------------------------------------------------

    def _take(self, now_ns: int) -> None:
        """Take every waiting scan of every robot; keep each robot's newest readable one."""
        sim_time = self._clock.ros_time_is_active
        for i, take in enumerate(self._takes):
            newest: Optional[bytes] = None
            received = now_ns
            got = take(LaserScan, True)
            while got is not None:
                self.scans_taken += 1
                newest = got[0]
                if not sim_time:
                    received = got[1].get('received_timestamp', 0) or now_ns
                got = take(LaserScan, True)
            if newest is None:
                continue
            try:
                scan = decode_scan(newest)
            except ValueError as err:
                self._unreadable.add(str(err), str(err), self.robots[i])
                continue
            problem = self.scans.take(i, scan.ranges, scan.angle_min, scan.angle_increment,
                                      scan.range_min, scan.range_max, received / NS_PER_S)
            if problem is not None:
                self._refused.add(problem, problem, self.robots[i])

    def _report(self, flush: bool = False) -> None:
        """Log the problem reports that are due (all that are noted if ``flush``)."""
        for report in (getattr(self, '_unreadable', None), getattr(self, '_refused', None)):
            line = None if report is None else report.line(time.monotonic(), flush)
            if line is not None:
                self.get_logger().warning(line)

    def _tick(self) -> None:
        """Take the scans, one core call for every robot, publish; no math here."""
        now = self._clock.now().nanoseconds
        self._take(now)
        out = self.wanderer.command(self.scans, now / NS_PER_S, self.params['scan_timeout'])
        self._report()
        robots = np.flatnonzero(out.send).tolist()
        if not robots:
            return
        records = self._twist.encode_many(len(robots), {
            'linear.x': out.v[robots], 'angular.z': out.omega[robots]})
        for k, i in enumerate(robots):
            self._send[i](records[k].tobytes())
        self.commands_sent += len(robots)


def main(args: Optional[List[str]] = None) -> None:
    """Run ``wander_node`` until SIGINT/SIGTERM; exit 2 with one line on a bad parameter."""
    main_exit(WanderNode, args)


if __name__ == '__main__':
    main()
