"""
``publish_clock``: the node owns ``/clock`` and runs on it at ``speed_factor`` x wall time.

The clock of ``nav2_loopback_sim``, for ``base_node`` and ``fleet_node`` alike (one
:class:`SimClock` each): a steady (wall) timer advances the simulated time by ``speed_factor``
times the wall time elapsed since its previous call, and publishes it on ``/clock``
(rosgraph_msgs/Clock, reliable, keep-last 10, which rclpy's best-effort ``/clock`` subscription
matches too). It does so every :data:`RESOLUTION_S` of simulated time, or every tick if the
node's ticks are shorter, and at most once per :data:`MIN_WALL_PERIOD_S` of wall time (beyond
that speed a tick spans several periods, and the simulator steps over the measured time, as it
always does). Simulated time starts at 0. Other nodes started with ``use_sim_time: true``
follow it as they follow any ``/clock``.

The node does not follow its own ``/clock`` through the middleware: it drives its own clock
directly, through an rclpy ``TimeSource`` that has no node (so it subscribes to nothing),
attached to the node's clock and fed the very message published. The node's timers, its
stamps and the intake's receive times are then on the simulated time exactly as under
``use_sim_time``, with no round trip and no waiting on itself. ``use_sim_time: true`` with
``publish_clock: true`` would make two clocks drive one: it is refused at start (one line,
exit 2, :func:`check_clock` in the node's cross checks) and at run time (the set is refused
with the same words). ``speed_factor`` may change at run time; the time already elapsed keeps
the old factor.
"""

import time
from typing import Any, List, Mapping, Optional

from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.nodes.common import RELIABLE_10
from diffdrive_ros.params.spec import ParameterError
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock as ClockMessage

#: Simulated seconds per ``/clock`` message (``nav2_loopback_sim``'s resolution).
RESOLUTION_S = 0.01
#: The shortest wall period between two ``/clock`` messages (1 kHz at most).
MIN_WALL_PERIOD_S = 0.001
_CONFLICT = ('cannot be combined with use_sim_time: true (this node owns /clock; start the '
             'other nodes with use_sim_time: true to follow it)')


def check_clock(node: Node, values: Mapping[str, Any]) -> None:
    """
    Refuse ``publish_clock`` together with ``use_sim_time`` (a node's cross check).

    :param node: the node (its ``use_sim_time`` is read).
    :param values: its typed parameter values (``publish_clock``).
    :raises ParameterError: naming ``publish_clock`` and why.
    """
    if values['publish_clock'] and node.get_parameter('use_sim_time').value is True:
        raise ParameterError('publish_clock', True, _CONFLICT)


class SimClock:
    """
    The simulated time a node owns: advanced by a wall timer, published on ``/clock``.

    :param node: the node whose clock it drives (before the node creates its timers).
    :param speed_factor: simulated seconds per wall second, > 0.
    :param tick_period: the node's tick period, s (a message at least once per tick).
    """

    def __init__(self, node: Node, speed_factor: float, tick_period: float) -> None:
        """Put the node's clock on simulated time 0 and start the wall timer."""
        self._node = node
        self._source = TimeSource()
        self._source.ros_time_is_active = True  # no node attached: it subscribes to nothing
        self._source.attach_clock(node.get_clock())  # the node's clock now reads 0
        self._publisher = node.create_publisher(ClockMessage, '/clock', RELIABLE_10)
        self._message = ClockMessage()
        self._resolution = min(RESOLUTION_S, float(tick_period))
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer: Any = None
        self._last_wall_ns = time.monotonic_ns()
        self._speed = 1.0
        #: The simulated time, ns (the last value published).
        self.sim_ns = 0
        #: The ``/clock`` messages published so far.
        self.published = 0
        self.set_speed_factor(speed_factor)
        node.add_on_set_parameters_callback(self._refuse_sim_time)
        node.add_post_set_parameters_callback(self._follow_speed_factor)
        node.get_logger().info(
            f'publish_clock: this node owns /clock, {self._speed:g} x wall time from 0 '
            f'(a message per {self._resolution * 1e3:g} ms of simulated time)')

    @property
    def speed_factor(self) -> float:
        """Return the simulated seconds per wall second."""
        return self._speed

    def set_speed_factor(self, speed_factor: float) -> None:
        """
        Run at a new speed from now on; the time elapsed so far keeps the old one.

        :param speed_factor: simulated seconds per wall second, > 0.
        :raises ValueError: if it is not a positive finite number.
        """
        speed = float(speed_factor)
        if not (0.0 < speed < float('inf')):
            raise ValueError(f'speed_factor = {speed_factor!r} is invalid: must be > 0')
        self._elapse()
        self._speed = speed
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
        period = max(self._resolution / speed, MIN_WALL_PERIOD_S)
        self._timer = self._node.create_timer(period, self._tick, clock=self._wall)

    def _elapse(self) -> None:
        """Add the wall time since the last call, times the speed, to the simulated time."""
        now = time.monotonic_ns()
        self.sim_ns += int(round((now - self._last_wall_ns) * self._speed))
        self._last_wall_ns = now

    def _tick(self) -> None:
        """Advance, set the node's clock, publish (the wall timer's callback)."""
        self._elapse()
        msg = self._message
        msg.clock.sec, msg.clock.nanosec = divmod(self.sim_ns, NS_PER_S)
        self._source.clock_callback(msg)
        self._publisher.publish(msg)
        self.published += 1

    def _refuse_sim_time(self, parameters: List[Parameter]) -> SetParametersResult:
        for param in parameters:
            if param.name == 'use_sim_time' and param.value is True:
                return SetParametersResult(successful=False,
                                           reason=str(ParameterError('publish_clock', True,
                                                                     _CONFLICT)))
        return SetParametersResult(successful=True)

    def _follow_speed_factor(self, parameters: List[Parameter]) -> None:
        for param in parameters:
            if param.name == 'speed_factor':
                self.set_speed_factor(param.value)


def own_clock(node: Node, values: Mapping[str, Any]) -> Optional[SimClock]:
    """
    Start the node's :class:`SimClock` if ``publish_clock`` is on (call before any timer).

    :param node: the node.
    :param values: its typed parameter values (``publish_clock``, ``speed_factor``,
        ``publish_rate``).
    :returns: the clock, or None with ``publish_clock: false`` (the node clock as it is).
    """
    if not values['publish_clock']:
        return None
    return SimClock(node, values['speed_factor'], 1.0 / values['publish_rate'])
