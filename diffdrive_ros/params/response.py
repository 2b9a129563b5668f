"""
The parameters of the velocity response and of the node's own clock, declared once.

:data:`RESPONSE_PARAMS` are ``nav2_loopback_sim``'s names for an imperfect velocity response
(``cmd_vel_delay``, deadbands, gains); each is a field of the same name of
:class:`diffdrive_ros.core.base.BaseConfig`, applied by :mod:`diffdrive_ros.core.response` in the
single base, replay and the fleet alike. :data:`CLOCK_PARAMS` (``publish_clock``,
``speed_factor``) belong to the nodes (:mod:`diffdrive_ros.nodes.clock`); ``replay`` runs on the
bag's clock and reads them without using them. Both are part of
:data:`diffdrive_ros.params.base.BASE_PARAMS` (so of ``fleet_node``'s parameters too). ROS-free.
"""

from typing import Tuple

from diffdrive_ros.params.spec import ParamSpec

#: The drive's velocity response; the defaults give the exact, immediate response.
RESPONSE_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('cmd_vel_delay', 0.0,
              'A command takes effect this long after its stamp (or receive time), and its '
              'cmd_vel_timeout counts from then; 0: at the next tick.',
              low=0.0, high=10.0, unit='s'),
    ParamSpec('linear_deadband', 0.0,
              'A rate-limited |v| below this drives the wheels at 0 (the base does not move).',
              low=0.0, high=100.0, unit='m/s'),
    ParamSpec('angular_deadband', 0.0,
              'A rate-limited |omega| below this drives the wheels at 0 (the base does not turn).',
              low=0.0, high=100.0, unit='rad/s'),
    ParamSpec('linear_gain', 1.0,
              'Ratio of achieved to commanded v, after the deadband (before wheel saturation).',
              low=0.0, high=10.0),
    ParamSpec('angular_gain', 1.0,
              'Ratio of achieved to commanded omega, after the deadband (before wheel '
              'saturation).', low=0.0, high=10.0),
)

#: The node's own simulated clock (base_node and fleet_node).
CLOCK_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('publish_clock', False,
              'Own the simulated time: publish /clock (rosgraph_msgs/Clock) at speed_factor x '
              'wall time and run every timer and stamp on it; nodes with use_sim_time follow. '
              'Not together with use_sim_time.', read_only=True),
    ParamSpec('speed_factor', 1.0,
              'With publish_clock: simulated seconds per wall second (2.0 runs twice as fast).',
              low=0.001, high=1000.0),
)
