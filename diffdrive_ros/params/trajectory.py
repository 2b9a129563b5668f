"""
The parameters of ``trajectory_node`` and the factories of the core objects they describe.

ROS-free, like the rest of :mod:`diffdrive_ros.params`: the node declares
:data:`TRAJECTORY_PARAMS` through :class:`diffdrive_ros.nodes.common.SpecNode`;
:func:`make_trajectory` builds the :class:`~diffdrive_ros.core.trajectories.Trajectory` that
resolved values describe and :func:`make_gains` the Kanayama gains. Values are validated once,
before (:func:`~diffdrive_ros.params.spec.resolve`, or the node's set-parameters path); the
factories add the checks across parameters (e.g. at least 2 waypoints) and raise
:class:`~diffdrive_ros.params.spec.ParameterError` (parameter, value, allowed range).
"""

import math
from typing import Any, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.core.tracking import Gains
from diffdrive_ros.core.trajectories import (Circle, FigureEight, Line, Shape, Sine, Trajectory,
                                             Waypoints)
from diffdrive_ros.params.base import frame_prefix_specs
from diffdrive_ros.params.spec import ParameterError, ParamSpec

#: The shapes ``trajectory`` may name.
SHAPES = ('line', 'circle', 'figure_eight', 'sine', 'waypoints')

#: Parameters of ``trajectory_node``; the shape parameters are grouped by shape name.
TRAJECTORY_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('trajectory', 'figure_eight', 'Reference shape.', choices=SHAPES),
    ParamSpec('mode', 'feedback',
              'feedforward: eqs. 1.12-1.13 only; feedback: plus Kanayama feedback on odom.',
              choices=('feedforward', 'feedback')),
    ParamSpec('rate', 50.0, 'Rate of cmd_vel, reference_pose and tracking_error.',
              low=0.1, high=10000.0, read_only=True, unit='Hz'),
    ParamSpec('loop', True, 'Repeat the lap (line and sine go on) instead of stopping.'),
    ParamSpec('reverse', False, 'Drive the path backwards: v < 0, heading = tangent + pi.'),
    ParamSpec('start_delay', 0.0, 'Time from start (or restart) until the reference moves.',
              low=0.0, high=1e6, unit='s'),
    ParamSpec('offset', [0.0, 0.0, 0.0],
              'Pose [x, y, yaw] of the shape frame in frame_id.', length=3),
    ParamSpec('frame_id', 'odom', 'Frame of the reference path, pose and odometry.'),
    ParamSpec('base_frame_id', 'base_link', 'Frame id of a TwistStamped cmd_vel.'),
    *frame_prefix_specs('Prefix frame_id and base_frame_id as base_node prefixes its frames.'),
    ParamSpec('cmd_vel_type', 'twist', 'cmd_vel message type.',
              choices=('twist', 'twist_stamped'), read_only=True),
    ParamSpec('odom_timeout', 0.5,
              'In feedback mode, odom older than this (node clock) leaves feedforward only.',
              low=1e-3, high=1e6, unit='s'),
    ParamSpec('path_points', 500, 'Number of poses in reference_path.', low=2, high=100000),
    ParamSpec('gains.k_x', 2.0, 'Kanayama along-track gain k_x.', low=0.0, high=1e3,
              unit='1/s'),
    ParamSpec('gains.k_y', 16.0, 'Kanayama cross-track gain k_y.', low=0.0, high=1e4,
              unit='1/m^2'),
    ParamSpec('gains.k_theta', 8.0, 'Kanayama heading gain k_theta (2 sqrt(k_y) is critical).',
              low=0.0, high=1e3, unit='1/m'),
    ParamSpec('line.start', [0.0, 0.0], 'First point [x, y] of the line.', length=2,
              unit='m'),
    ParamSpec('line.heading', 0.0, 'Direction of the line.', low=-10.0, high=10.0,
              unit='rad'),
    ParamSpec('line.speed', 0.2, 'Path speed on the line.', low=1e-3, high=100.0,
              unit='m/s'),
    ParamSpec('line.length', 2.0, 'Length of one lap of the line.', low=1e-3, high=1e6,
              unit='m'),
    ParamSpec('circle.centre', [0.0, 1.0], 'Centre [x, y] of the circle.', length=2,
              unit='m'),
    ParamSpec('circle.radius', 1.0, 'Radius R; v = R Omega.', low=1e-3, high=1e4, unit='m'),
    ParamSpec('circle.angular_rate', 0.2, 'Rate Omega about the centre; omega = +-Omega.',
              low=1e-4, high=100.0, unit='rad/s'),
    ParamSpec('circle.direction', 'ccw', 'Sense of travel.', choices=('ccw', 'cw')),
    ParamSpec('circle.start_angle', -math.pi / 2.0,
              'Polar angle of the first point about the centre.', low=-10.0, high=10.0,
              unit='rad'),
    ParamSpec('figure_eight.size', 1.0,
              'Gerono lemniscate a: x = a sin(wt), y = a sin(wt) cos(wt).',
              low=1e-3, high=1e4, unit='m'),
    ParamSpec('figure_eight.period', 30.0, 'Time T of one eight, w = 2 pi / T.',
              low=0.1, high=1e6, unit='s'),
    ParamSpec('sine.amplitude', 0.5, 'Amplitude A of y = A sin(2 pi x / wavelength).',
              low=0.0, high=1e4, unit='m'),
    ParamSpec('sine.wavelength', 4.0, 'Wavelength; one lap is one wavelength.',
              low=1e-3, high=1e4, unit='m'),
    ParamSpec('sine.speed', 0.2, "Forward speed x' along the sine axis.",
              low=1e-3, high=100.0, unit='m/s'),
    ParamSpec('waypoints.points', [0.0, 0.0, 1.0, 0.0, 2.0, 1.0, 3.0, 1.0],
              'Waypoints as a flat list x0, y0, x1, y1, ... (at least 2 points).', unit='m'),
    ParamSpec('waypoints.speed', 0.2, 'Cruise path speed along the spline.',
              low=1e-3, high=100.0, unit='m/s'),
    ParamSpec('waypoints.ramp_time', 2.0, 'Time to reach the cruise speed from rest, and back.',
              low=1e-3, high=1e4, unit='s'),
)

#: Parameters that change the reference (a change rebuilds it); the rest change the controller
#: or the publishing.
SHAPE_PARAM_NAMES = frozenset(
    ['trajectory', 'loop', 'reverse', 'start_delay', 'offset']
    + [s.name for s in TRAJECTORY_PARAMS if s.name.split('.')[0] in SHAPES])


def points_from_flat(values: Sequence[float], name: str = 'waypoints.points') -> list:
    """
    Turn a flat list ``x0, y0, x1, y1, ...`` into points.

    :param values: the flat list.
    :param name: the parameter name for errors.
    :returns: a list of ``[x, y]``.
    :raises ParameterError: on an odd count or fewer than 2 points.
    """
    values = list(values)
    if len(values) % 2:
        raise ParameterError(name, values, 'must hold x, y pairs (an even count of numbers)')
    if len(values) < 4:
        raise ParameterError(name, values, 'must hold at least 2 points (4 numbers)')
    return [values[i:i + 2] for i in range(0, len(values), 2)]


def make_shape(values: Mapping[str, Any], points: Optional[Sequence[Sequence[float]]] = None
               ) -> Shape:
    """
    Build the shape the (validated) parameter values describe.

    :param values: every name of :data:`TRAJECTORY_PARAMS` to a typed value.
    :param points: waypoints replacing ``waypoints.points`` (e.g. from a nav_msgs/Path).
    :returns: the shape.
    :raises ParameterError: if the shape cannot be built from the values.
    """
    kind = 'waypoints' if points is not None else values['trajectory']
    try:
        if kind == 'line':
            return Line(values['line.start'], values['line.heading'], values['line.speed'],
                        values['line.length'])
        if kind == 'circle':
            return Circle(values['circle.centre'], values['circle.radius'],
                          values['circle.angular_rate'], values['circle.direction'],
                          values['circle.start_angle'])
        if kind == 'figure_eight':
            return FigureEight(values['figure_eight.size'], values['figure_eight.period'])
        if kind == 'sine':
            return Sine(values['sine.amplitude'], values['sine.wavelength'],
                        values['sine.speed'])
        if points is None:
            points = points_from_flat(values['waypoints.points'])
            name = 'waypoints.points'
        else:
            name = 'path'
        try:
            return Waypoints(points, values['waypoints.speed'], values['waypoints.ramp_time'])
        except ValueError as err:
            raise ParameterError(name, [list(p) for p in points], str(err)) from None
    except ParameterError:
        raise
    except ValueError as err:
        raise ParameterError(kind, kind, str(err)) from None


def make_trajectory(values: Mapping[str, Any], *, start_time: float = 0.0,
                    points: Optional[Sequence[Sequence[float]]] = None) -> Trajectory:
    """
    Build the trajectory that resolved parameter values describe.

    :param values: every name of :data:`TRAJECTORY_PARAMS` to its typed value, e.g.
        ``resolve(TRAJECTORY_PARAMS, {'trajectory': 'circle'})``.
    :param start_time: clock time of the start before ``start_delay`` (s).
    :param points: waypoints replacing ``waypoints.points``; given, the shape is ``waypoints``
        whatever ``trajectory`` says (a nav_msgs/Path received by the node).
    :returns: the trajectory, starting at ``start_time + start_delay``.
    :raises ParameterError: if the shape cannot be built (fewer than 2 waypoints, ...), naming
        the parameter, the value and the reason.
    """
    shape = make_shape(values, points)
    return Trajectory(shape, offset=values['offset'],
                      start_time=start_time + values['start_delay'],
                      loop=values['loop'], reverse=values['reverse'])


def make_gains(values: Mapping[str, Any]) -> Gains:
    """
    Build the Kanayama gains from resolved parameter values.

    :param values: the typed values of ``gains.k_x``, ``gains.k_y`` and ``gains.k_theta``
        (within their ranges, so the gains are valid).
    :returns: the gains.
    """
    return Gains(values['gains.k_x'], values['gains.k_y'], values['gains.k_theta'])
