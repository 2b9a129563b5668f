"""
The parameters of ``base_node`` (and of ``replay``) and the factory of the core's config.

:data:`BASE_PARAMS` declares every parameter once (the node declares them through
:class:`diffdrive_ros.nodes.common.SpecNode`, ``replay`` resolves a parameter file against
them); :func:`base_config` turns resolved values into the plain
:class:`~diffdrive_ros.core.base.BaseConfig` the core takes. ROS-free.
"""

from dataclasses import fields
from typing import Any, List, Mapping, Tuple

from diffdrive_ros.core.base import BaseConfig
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.limits import Limits, POSE_BOUND
from diffdrive_ros.params.response import CLOCK_PARAMS, RESPONSE_PARAMS
from diffdrive_ros.params.spec import NAN, ParameterError, ParamSpec


def frame_prefix_specs(enable_meaning: str) -> List[ParamSpec]:
    """
    Return the two parameters of the frame prefix rule, declared once.

    The rule is :func:`diffdrive_ros.messages.frames.resolve_frame_prefix`. base_node declares
    these, and
    so does every node whose frames must match the base's (trajectory_node; fleet_node through
    :data:`BASE_PARAMS`).

    :param enable_meaning: the description of ``tf_frame_prefix_enable`` for that node.
    """
    return [ParamSpec('tf_frame_prefix_enable', True, enable_meaning),
            ParamSpec('tf_frame_prefix', '',
                      'Prefix for frame ids; empty means the node namespace, e.g. robot1/.')]


def _limit_specs(prefix: str, unit: str) -> List[ParamSpec]:
    what = 'linear' if prefix.startswith('linear') else 'angular'
    return [
        ParamSpec(f'{prefix}.max_velocity', NAN, f'Largest |{what} velocity| commanded.',
                  low=0.0, allow_nan=True, unit=unit),
        ParamSpec(f'{prefix}.max_acceleration', NAN,
                  f'Largest {what} acceleration while |velocity| grows.',
                  low=0.0, allow_nan=True, unit=unit + '/s'),
        ParamSpec(f'{prefix}.max_deceleration', NAN,
                  f'Largest {what} deceleration while |velocity| shrinks.',
                  low=0.0, allow_nan=True, unit=unit + '/s'),
    ]


#: Parameters of ``base_node`` (and of ``replay``, which runs the same core).
BASE_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('wheel_radius', 0.05, 'Nominal wheel radius r (eqs. 1.5-1.6).',
              low=1e-3, high=10.0, unit='m'),
    ParamSpec('wheel_separation', 0.30, 'Nominal distance l between the wheels (eqs. 1.2-1.6).',
              low=1e-3, high=100.0, unit='m'),
    ParamSpec('wheel_separation_multiplier', 1.0, 'Calibration factor on wheel_separation.',
              low=0.1, high=10.0),
    ParamSpec('left_wheel_radius_multiplier', 1.0, 'Calibration factor on the left radius.',
              low=0.1, high=10.0),
    ParamSpec('right_wheel_radius_multiplier', 1.0, 'Calibration factor on the right radius.',
              low=0.1, high=10.0),
    ParamSpec('publish_rate', 50.0, 'Simulation and publishing rate.', low=0.1, high=10000.0,
              read_only=True, unit='Hz'),
    *CLOCK_PARAMS,
    ParamSpec('integration_method', 'trapezoidal',
              'Odometry integrator: eq. 1.10, eq. 1.11, or the closed-form arc.',
              choices=('euler', 'trapezoidal', 'exact')),
    ParamSpec('cmd_vel_timeout', 0.5,
              'A command older than this brings the base to rest; 0 disables the timeout.',
              low=0.0, high=1e6, unit='s'),
    ParamSpec('cmd_vel_type', 'auto',
              'cmd_vel message type; auto follows the publishers found on the topic.',
              choices=('auto', 'twist', 'twist_stamped'), read_only=True),
    ParamSpec('max_wheel_speed', NAN,
              'Wheel speed limit; both wheels are scaled by one factor, keeping curvature.',
              low=0.0, allow_nan=True, unit='rad/s'),
    *_limit_specs('linear.x', 'm/s'),
    *_limit_specs('angular.z', 'rad/s'),
    *RESPONSE_PARAMS,
    ParamSpec('odom_frame_id', 'odom', 'Frame of the odometry pose.'),
    ParamSpec('base_frame_id', 'base_link', 'Frame of the robot body (child frame).'),
    ParamSpec('footprint_frame_id', '',
              "REP 105 footprint frame, e.g. base_footprint (Nav2's default): odom -> it on "
              'tf_topic and in odom, it -> base_frame_id (identity) on /tf_static; empty: '
              'odom -> base_frame_id.', read_only=True),
    *frame_prefix_specs('Prefix frame ids with tf_frame_prefix (or the namespace when it is '
                        'empty).'),
    ParamSpec('left_wheel_joint', 'left_wheel_joint', 'Left wheel name in JointState.'),
    ParamSpec('right_wheel_joint', 'right_wheel_joint', 'Right wheel name in JointState.'),
    ParamSpec('pose_covariance_diagonal', [0.001, 0.001, 0.001, 0.001, 0.001, 0.01],
              'Diagonal of the pose covariance (x, y, z, roll, pitch, yaw).',
              low=0.0, length=6),
    ParamSpec('twist_covariance_diagonal', [0.001, 0.001, 0.001, 0.001, 0.001, 0.01],
              'Diagonal of the twist covariance (vx, vy, vz, wx, wy, wz).',
              low=0.0, length=6),
    ParamSpec('enable_odom_tf', True,
              'Publish odom -> base on tf_topic (needs tf2_msgs); false: another node owns '
              'it (robot_localization), map -> odom (enable_map_tf) is still published.'),
    ParamSpec('tf_topic', '/tf',
              'Topic of odom -> base: /tf, one tree for every robot; tf, a tree per robot '
              'namespace (<name>/tf in a fleet).', choices=('/tf', 'tf'), read_only=True),
    ParamSpec('initial_pose', [0.0, 0.0, 0.0],
              'Start pose [x, y, yaw]; reset_odometry returns here. With a map file and no '
              'initial_pose given, the free place nearest (0, 0) (docs/world.md).',
              low=-POSE_BOUND, high=POSE_BOUND, length=3),
    # Dynamics and realism (lecture note ch. 2); all off by default.
    ParamSpec('model', 'kinematic',
              'kinematic: wheels reach the commanded speed at once; dynamic: eqs. 2.13-2.14.',
              choices=('kinematic', 'dynamic'), read_only=True),
    ParamSpec('mass', 10.0, 'Robot mass m (eq. 2.3).', low=1e-3, high=1e5, unit='kg'),
    ParamSpec('inertia', 0.5, 'Yaw moment of inertia J about the centre (eq. 2.3).',
              low=1e-6, high=1e5, unit='kg m^2'),
    ParamSpec('max_wheel_torque', 2.0, 'Torque limit on each wheel (dynamic model).',
              low=1e-6, high=1e5, unit='N m'),
    ParamSpec('wheel_friction', 0.0,
              'Viscous friction per wheel, the dissipation term P of eq. 2.1.',
              low=0.0, high=1e5, unit='N m s/rad'),
    ParamSpec('velocity_time_constant', 0.05,
              'Dynamic model: commanded acceleration = (command - state) / this (eq. 2.14).',
              low=0.002, high=10.0, unit='s'),
    ParamSpec('left_wheel_slip', 0.0, 'Fraction of left wheel motion lost to slip.',
              low=0.0, high=0.99),
    ParamSpec('right_wheel_slip', 0.0, 'Fraction of right wheel motion lost to slip.',
              low=0.0, high=0.99),
    ParamSpec('encoder_noise_stddev', 0.0, 'Gaussian noise on each encoder angle reading.',
              low=0.0, high=10.0, unit='rad'),
    ParamSpec('true_wheel_radius', NAN,
              'Actual radius of both wheels of the simulated body, unless a per-wheel '
              'true radius below is set; NaN: as the odometry believes.',
              low=1e-3, high=10.0, allow_nan=True, unit='m'),
    ParamSpec('true_left_wheel_radius', NAN,
              'Actual left wheel radius; overrides true_wheel_radius for this wheel; '
              'NaN: true_wheel_radius, or as believed.',
              low=1e-3, high=10.0, allow_nan=True, unit='m'),
    ParamSpec('true_right_wheel_radius', NAN,
              'Actual right wheel radius; overrides true_wheel_radius for this wheel; '
              'NaN: true_wheel_radius, or as believed.',
              low=1e-3, high=10.0, allow_nan=True, unit='m'),
    ParamSpec('true_wheel_separation', NAN,
              'Actual wheel separation of the body; NaN: as the odometry believes.',
              low=1e-3, high=100.0, allow_nan=True, unit='m'),
    ParamSpec('seed', 0, 'Seed of the slip and noise generators.', low=0, high=2**31 - 1,
              read_only=True),
)

_NAMES = frozenset(spec.name for spec in BASE_PARAMS)


def base_config(values: Mapping[str, Any]) -> BaseConfig:
    """
    Build the core's config from resolved base parameter values.

    The values are validated already, each once (by :func:`~diffdrive_ros.params.spec.resolve`
    or by the node's set-parameters path); here the core checks the combination. Names that
    are not base parameters are not read.

    :param values: every name of :data:`BASE_PARAMS` to its typed value, e.g.
        ``resolve(BASE_PARAMS, {'linear.x.max_velocity': 0.5})``.
    :returns: the config.
    :raises ParameterError: if the core refuses the combination (its ``ValueError``, in one
        line: the one place where a core error becomes a parameter error).
    """
    p = values

    def limits(prefix: str) -> Limits:
        return Limits(p[f'{prefix}.max_velocity'], p[f'{prefix}.max_acceleration'],
                      p[f'{prefix}.max_deceleration'])

    # The config's other fields carry their parameter's name (mass, model, seed, ...).
    same_name = {f.name: p[f.name] for f in fields(BaseConfig) if f.name in _NAMES}
    try:
        return BaseConfig(
            geometry=Geometry(p['wheel_radius'], p['wheel_separation'],
                              p['left_wheel_radius_multiplier'],
                              p['right_wheel_radius_multiplier'],
                              p['wheel_separation_multiplier']),
            linear=limits('linear.x'),
            angular=limits('angular.z'),
            **same_name)
    except ValueError as err:
        raise ParameterError('base configuration', '', str(err)) from None
