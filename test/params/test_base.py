"""The base_node table and its config factory, base_config (no ROS)."""

import math

from diffdrive_ros.core.base import BaseConfig
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import ParameterError, resolve, spec_map
import pytest

GEOM = Geometry(wheel_radius=0.05, wheel_separation=0.3)


def test_every_base_param_has_a_description_and_valid_default() -> None:
    """Each spec's default passes its own check, so a node starts with no overrides."""
    for spec in BASE_PARAMS:
        assert spec.description.strip(), spec.name
        assert spec.check(spec.coerce(spec.default)) is None, spec.name
    assert len(spec_map(BASE_PARAMS)) == len(BASE_PARAMS), 'duplicate parameter names'


def test_base_config_maps_names_and_validates() -> None:
    """Parameter names map to the config; believed geometry carries the multipliers."""
    cfg = base_config(resolve(BASE_PARAMS, {
        'wheel_radius': 0.1, 'left_wheel_radius_multiplier': 1.02,
        'wheel_separation_multiplier': 1.1, 'linear.x.max_deceleration': 2.5,
        'angular.z.max_velocity': 1.5, 'integration_method': 'exact', 'initial_pose': [1, 2, 3],
        'true_wheel_radius': 0.11, 'encoder_noise_stddev': 0.01, 'seed': 4}))
    assert cfg.geometry.left_radius == pytest.approx(0.102)
    assert cfg.geometry.right_radius == pytest.approx(0.1)
    assert cfg.geometry.separation == pytest.approx(0.33)
    assert cfg.linear.max_deceleration == 2.5 and math.isnan(cfg.linear.max_acceleration)
    assert cfg.angular.max_velocity == 1.5
    assert cfg.integration_method == 'exact' and cfg.initial_pose == (1.0, 2.0, 3.0)
    assert cfg.true_geometry.left_radius == cfg.true_geometry.right_radius == 0.11
    assert cfg.true_geometry.separation == cfg.geometry.separation
    assert cfg.encoder_noise_stddev == 0.01 and cfg.seed == 4
    with pytest.raises(ParameterError, match='wheel_radius'):
        base_config(resolve(BASE_PARAMS, {'wheel_radius': -1.0}))
    with pytest.raises(ValueError, match='left_wheel_slip'):
        BaseConfig(GEOM, left_wheel_slip=1.0)


def test_a_core_refusal_is_one_parameter_error() -> None:
    """What the core refuses (a ValueError) becomes one ParameterError line, here and only here."""
    values = resolve(BASE_PARAMS, {})
    values['left_wheel_slip'] = 1.0  # past the spec's range: only the core's check is left
    with pytest.raises(ParameterError) as info:
        base_config(values)
    text = str(info.value)
    assert info.value.name == 'base configuration' and 'left_wheel_slip' in text
    assert '\n' not in text


def test_every_config_field_comes_from_a_parameter() -> None:
    """base_config fills each BaseConfig field: the three built ones, the rest by name."""
    from dataclasses import fields

    names = {spec.name for spec in BASE_PARAMS}
    assert {f.name for f in fields(BaseConfig)} - names == {'geometry', 'linear', 'angular'}
    values = resolve(BASE_PARAMS, {'mass': 3.0, 'seed': 7, 'model': 'dynamic'})
    cfg = base_config(values)
    assert (cfg.mass, cfg.seed, cfg.model) == (3.0, 7, 'dynamic')
