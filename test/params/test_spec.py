"""Parameter specs: typing and range checks, shown on the base table (no ROS)."""

import math

from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import ParameterError, ParamSpec, resolve
import pytest


def test_out_of_range_names_parameter_value_and_range() -> None:
    """wheel_radius: -0.1 is refused with the name, the value and the allowed range."""
    with pytest.raises(ParameterError) as err:
        resolve(BASE_PARAMS, {'wheel_radius': -0.1})
    text = str(err.value)
    assert 'wheel_radius' in text and '-0.1' in text and '[0.001, 10]' in text


def test_unknown_choice_lists_the_choices() -> None:
    """An unknown integration method lists the allowed ones."""
    with pytest.raises(ParameterError, match='euler, trapezoidal, exact'):
        resolve(BASE_PARAMS, {'integration_method': 'rk4'})


def test_nan_means_unset_only_where_allowed() -> None:
    """A NaN is accepted for limits (unset) and refused for the wheel radius."""
    values = resolve(BASE_PARAMS, {'linear.x.max_velocity': float('nan')})
    assert math.isnan(values['linear.x.max_velocity'])
    with pytest.raises(ParameterError):
        resolve(BASE_PARAMS, {'wheel_radius': float('nan')})
    with pytest.raises(ParameterError):
        resolve(BASE_PARAMS, {'linear.x.max_velocity': -1.0})


def test_types_are_checked_and_ints_accepted_for_floats() -> None:
    """A YAML ``1`` is a valid float; a string for a float or a bad list length is not."""
    assert resolve(BASE_PARAMS, {'wheel_separation': 1})['wheel_separation'] == 1.0
    with pytest.raises(ParameterError, match='type float'):
        resolve(BASE_PARAMS, {'wheel_separation': 'wide'})
    with pytest.raises(ParameterError, match='3 values'):
        resolve(BASE_PARAMS, {'initial_pose': [0.0, 1.0]})
    with pytest.raises(ParameterError, match='unknown parameter'):
        resolve(BASE_PARAMS, {'wheel_radious': 0.1})


def test_initial_pose_must_be_finite() -> None:
    """A non-finite initial pose is refused."""
    with pytest.raises(ParameterError):
        resolve(BASE_PARAMS, {'initial_pose': [0.0, float('inf'), 0.0]})


def test_int_spec_range() -> None:
    """Integer specs check their bounds and refuse fractions."""
    spec = ParamSpec('n', 3, 'count', low=1, high=5)
    assert spec.validate(4) == 4
    with pytest.raises(ParameterError):
        spec.validate(6)
    with pytest.raises(ParameterError):
        spec.validate(2.5)
