"""
Parameter specifications, declared once and shared by nodes, replay and docs.

A :class:`ParamSpec` holds a parameter's name, default, range and description. The nodes turn
each spec into an ``rcl_interfaces/ParameterDescriptor`` (see :mod:`diffdrive_ros.nodes.common`),
``replay`` validates a ``--params-file`` against the same specs, and a test checks that the
README tables list every spec with its default. This module imports nothing from ROS.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import yaml

NAN = float('nan')
INF = float('inf')


class ParameterError(ValueError):
    """A parameter value that is not allowed; the message names parameter, value and range."""

    def __init__(self, name: str, value: Any, reason: str) -> None:
        """
        Build the error.

        :param name: the parameter's name.
        :param value: the rejected value.
        :param reason: what is allowed, e.g. ``'must be in [0.001, 10]'``.
        """
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"parameter '{name}' = {value!r} is invalid: {reason}")


@dataclass(frozen=True)
class ParamSpec:
    """
    One parameter: name, default, allowed values and meaning.

    :param name: the ROS parameter name (dots for nesting, as in ``linear.x.max_velocity``).
    :param default: the default value; its Python type fixes the ROS parameter type
        (``float``, ``int``, ``bool``, ``str``, or a list of floats or strings).
    :param description: one sentence for the descriptor and the README.
    :param low: inclusive lower bound for numbers (or for every element of a float list).
    :param high: inclusive upper bound for numbers.
    :param choices: the allowed strings, for string parameters.
    :param read_only: True where a change at run time makes no sense.
    :param length: the required length, for list parameters.
    :param allow_nan: True where NaN means "unset" (no limit).
    :param unit: the unit, shown in the README.
    """

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Optional[Tuple[str, ...]] = None
    read_only: bool = False
    length: Optional[int] = None
    allow_nan: bool = False
    unit: str = ''

    @property
    def kind(self) -> str:
        """Return the value kind: ``float``, ``int``, ``bool``, ``str``, ``floats``, ``strs``."""
        if isinstance(self.default, bool):
            return 'bool'
        if isinstance(self.default, int):
            return 'int'
        if isinstance(self.default, float):
            return 'float'
        if isinstance(self.default, str):
            return 'str'
        if self.default and isinstance(self.default[0], str):
            return 'strs'
        return 'floats'

    def range_text(self) -> str:
        """Describe the allowed values in words, for errors and the README."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        kind = self.kind
        if kind == 'bool':
            return 'true or false'
        if kind in ('str', 'strs'):
            text = 'any string'
        elif self.low is None and self.high is None:
            text = 'finite'
        else:
            low = '(-inf' if self.low is None else '[' + _num(self.low)
            high = 'inf)' if self.high is None else _num(self.high) + ']'
            text = f'{low}, {high}'
        if self.length is not None:
            text = f'{self.length} values, each {text}'
        if self.allow_nan:
            text += ' or NaN (unset)'
        return text

    def default_text(self) -> str:
        """Return the default as the README tables write it (``NaN``, ``true``, ``''``)."""
        return format_value(self.default)

    def coerce(self, value: Any) -> Any:
        """
        Convert a value read from YAML or the command line to this spec's type.

        Integers are accepted for float parameters (YAML writes ``1`` for ``1.0``).

        :param value: the raw value.
        :returns: the value, typed.
        :raises ParameterError: if the value has the wrong type.
        """
        kind = self.kind
        try:
            if kind == 'bool':
                if isinstance(value, bool):
                    return value
                if isinstance(value, str) and value.lower() in ('true', 'false'):
                    return value.lower() == 'true'
                raise TypeError
            if kind == 'int':
                if isinstance(value, bool) or not float(value).is_integer():
                    raise TypeError
                return int(value)
            if kind == 'float':
                if isinstance(value, bool):
                    raise TypeError
                return float(value)
            if kind == 'str':
                if not isinstance(value, str):
                    raise TypeError
                return value
            if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                raise TypeError
            items = list(value)
            if kind == 'strs':
                if not all(isinstance(v, str) for v in items):
                    raise TypeError
                return items
            if any(isinstance(v, bool) for v in items):
                raise TypeError
            return [float(v) for v in items]
        except (TypeError, ValueError):
            raise ParameterError(self.name, value, f'must be of type {kind}') from None

    def check(self, value: Any) -> Optional[str]:
        """
        Return why ``value`` is not allowed, or None if it is.

        :param value: an already typed value (see :meth:`coerce`).
        """
        kind = self.kind
        if kind == 'str' and self.choices and value not in self.choices:
            return 'must be ' + self.range_text()
        if kind in ('float', 'int'):
            return self._check_number(value)
        if kind in ('floats', 'strs'):
            if self.length is not None and len(value) != self.length:
                return 'must be ' + self.range_text()
            if kind == 'floats':
                for item in value:
                    if self._check_number(item) is not None:
                        return 'must be ' + self.range_text()
        return None

    def _check_number(self, value: float) -> Optional[str]:
        if isinstance(value, float) and math.isnan(value):
            return None if self.allow_nan else 'must be ' + self.range_text()
        if self.kind != 'int' and not math.isfinite(value) and self.high != INF:
            return 'must be ' + self.range_text()
        if self.low is not None and value < self.low:
            return 'must be ' + self.range_text()
        if self.high is not None and value > self.high:
            return 'must be ' + self.range_text()
        return None

    def validate(self, value: Any) -> Any:
        """
        Coerce and check a value.

        :param value: the raw value.
        :returns: the typed value.
        :raises ParameterError: naming the parameter, the value and the allowed range.
        """
        typed = self.coerce(value)
        reason = self.check(typed)
        if reason is not None:
            raise ParameterError(self.name, value, reason)
        return typed


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f'{x:g}'


def format_value(value: Any) -> str:
    """
    Write a parameter value the way the README tables and error messages show it.

    :param value: a float, int, bool, string or list of those.
    :returns: e.g. ``0.05``, ``NaN``, ``true``, ``''``, ``[0.0, 0.0, 0.0]``.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return 'NaN' if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_value(v) for v in value) + ']'
    return str(value)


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
    ParamSpec('odom_frame_id', 'odom', 'Frame of the odometry pose.'),
    ParamSpec('base_frame_id', 'base_link', 'Frame of the robot body (child frame).'),
    ParamSpec('tf_frame_prefix_enable', True,
              'Prefix frame ids with tf_frame_prefix (or the namespace when it is empty).'),
    ParamSpec('tf_frame_prefix', '',
              'Prefix for frame ids; empty means the node namespace, e.g. robot1/.'),
    ParamSpec('left_wheel_joint', 'left_wheel_joint', 'Left wheel name in JointState.'),
    ParamSpec('right_wheel_joint', 'right_wheel_joint', 'Right wheel name in JointState.'),
    ParamSpec('pose_covariance_diagonal', [0.001, 0.001, 0.001, 0.001, 0.001, 0.01],
              'Diagonal of the pose covariance (x, y, z, roll, pitch, yaw).',
              low=0.0, length=6),
    ParamSpec('twist_covariance_diagonal', [0.001, 0.001, 0.001, 0.001, 0.001, 0.01],
              'Diagonal of the twist covariance (vx, vy, vz, wx, wy, wz).',
              low=0.0, length=6),
    ParamSpec('enable_odom_tf', True, 'Publish odom -> base on /tf (needs tf2_msgs).'),
    ParamSpec('initial_pose', [0.0, 0.0, 0.0],
              'Start pose [x, y, yaw]; ~/reset_odometry returns here.', length=3),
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
              'Actual wheel radius of the simulated body; NaN: as the odometry believes.',
              low=1e-3, high=10.0, allow_nan=True, unit='m'),
    ParamSpec('true_wheel_separation', NAN,
              'Actual wheel separation of the body; NaN: as the odometry believes.',
              low=1e-3, high=100.0, allow_nan=True, unit='m'),
    ParamSpec('seed', 0, 'Seed of the slip and noise generators.', low=0, high=2**31 - 1,
              read_only=True),
)


def spec_map(specs: Sequence[ParamSpec]) -> Dict[str, ParamSpec]:
    """
    Index specs by name.

    :param specs: the specs.
    :returns: a dict from name to spec.
    """
    return {s.name: s for s in specs}


def defaults(specs: Sequence[ParamSpec]) -> Dict[str, Any]:
    """
    Return every spec's default value.

    :param specs: the specs.
    """
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default)
            for s in specs}


def resolve(specs: Sequence[ParamSpec], overrides: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Apply overrides to the defaults and validate every value.

    :param specs: the parameter specs.
    :param overrides: name to raw value; unknown names are an error.
    :returns: name to typed value, for every spec.
    :raises ParameterError: on an unknown name or an invalid value.
    """
    by_name = spec_map(specs)
    values = defaults(specs)
    for name, raw in overrides.items():
        if name not in by_name:
            raise ParameterError(name, raw, 'unknown parameter')
        values[name] = by_name[name].validate(raw)
    return values


def _flatten(tree: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    flat: Dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_params_file(path: str, node_name: str) -> Dict[str, Any]:
    """
    Read the ``ros__parameters`` for one node from a ROS 2 parameter YAML file.

    Entries under ``/**``, ``node_name``, ``/node_name`` and namespaced forms ending in
    ``/node_name`` apply, in file order, as ``--params-file`` does for a node.

    :param path: the YAML file.
    :param node_name: the node whose parameters to take (e.g. ``base_node``).
    :returns: flat name to raw value (nested keys joined by dots).
    :raises ParameterError: if the file is missing or not parameter YAML.
    """
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ParameterError('params-file', path, f'cannot be read ({err.strerror})') from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ParameterError('params-file', path, f'is not valid YAML ({err})') from err
    if not isinstance(doc, Mapping):
        raise ParameterError('params-file', path, 'is not a mapping of node names')
    flat: Dict[str, Any] = {}
    found = False
    for key, body in doc.items():
        key = str(key)
        if key in ('/**', node_name, '/' + node_name) or key.endswith('/' + node_name):
            if not isinstance(body, Mapping) or 'ros__parameters' not in body:
                raise ParameterError('params-file', path,
                                     f"entry '{key}' has no ros__parameters")
            found = True
            flat.update(_flatten(body['ros__parameters'] or {}))
    if not found:
        raise ParameterError('params-file', path,
                             f"has no entry for '{node_name}' or '/**'")
    return flat


def parse_assignment(text: str) -> Tuple[str, Any]:
    """
    Parse a ``name:=value`` override as ``-p`` gives it; the value is read as YAML.

    :param text: the assignment.
    :returns: name and raw value.
    :raises ParameterError: if there is no ``:=``.
    """
    name, sep, raw = text.partition(':=')
    if not sep or not name:
        raise ParameterError(text, text, 'must be written as name:=value')
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    if isinstance(value, str) and value.lower() == 'nan':
        value = NAN
    return name.strip(), value


def markdown_table(specs: Sequence[ParamSpec]) -> str:
    """
    Render specs as the README's parameter table (name, default, range, unit, meaning).

    :param specs: the specs, in declaration order.
    :returns: a GitHub-flavoured Markdown table, one row per parameter.
    """
    rows = ['| parameter | default | allowed | unit | meaning |',
            '| --- | --- | --- | --- | --- |']
    for spec in specs:
        meaning = spec.description + (' Read-only at run time.' if spec.read_only else '')
        rows.append(f'| `{spec.name}` | `{spec.default_text()}` | {spec.range_text()} | '
                    f'{spec.unit} | {meaning} |')
    return '\n'.join(rows)
