"""Parameter specs: typing, range checks, YAML files and ``-p`` overrides (no ROS)."""

import math

from diffdrive_ros.params import (BASE_PARAMS, load_params_file, ParameterError,
                                  ParamSpec, parse_assignment, resolve, spec_map)
import pytest


def test_every_base_param_has_a_description_and_valid_default() -> None:
    """Each spec's default passes its own check, so a node starts with no overrides."""
    for spec in BASE_PARAMS:
        assert spec.description.strip(), spec.name
        assert spec.check(spec.coerce(spec.default)) is None, spec.name
    assert len(spec_map(BASE_PARAMS)) == len(BASE_PARAMS), 'duplicate parameter names'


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


def test_load_params_file_flattens_and_selects_node(tmp_path) -> None:
    """Nested YAML keys become dotted names; /** and the node's own entry both apply."""
    path = tmp_path / 'p.yaml'
    path.write_text(
        '/**:\n  ros__parameters:\n    wheel_radius: 0.1\n'
        'base_node:\n  ros__parameters:\n    linear:\n      x:\n        max_velocity: 1.5\n'
        'other_node:\n  ros__parameters:\n    wheel_radius: 9.0\n')
    flat = load_params_file(str(path), 'base_node')
    assert flat == {'wheel_radius': 0.1, 'linear.x.max_velocity': 1.5}


def test_load_params_file_errors_name_the_file(tmp_path) -> None:
    """Missing files, bad YAML and files without the node's entry name the file."""
    with pytest.raises(ParameterError, match='cannot be read'):
        load_params_file(str(tmp_path / 'missing.yaml'), 'base_node')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [1, 2\n')
    with pytest.raises(ParameterError, match='not valid YAML'):
        load_params_file(str(bad), 'base_node')
    other = tmp_path / 'other.yaml'
    other.write_text('x:\n  ros__parameters: {}\n')
    with pytest.raises(ParameterError, match="no entry for 'base_node'"):
        load_params_file(str(other), 'base_node')


def test_parse_assignment() -> None:
    """``name:=value`` parses the value as YAML, with nan accepted."""
    assert parse_assignment('wheel_radius:=0.2') == ('wheel_radius', 0.2)
    assert parse_assignment('integration_method:=exact') == ('integration_method', 'exact')
    name, value = parse_assignment('max_wheel_speed:=nan')
    assert name == 'max_wheel_speed' and math.isnan(value)
    with pytest.raises(ParameterError):
        parse_assignment('wheel_radius=0.2')
