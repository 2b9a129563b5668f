"""The environments' config comes from the nodes' parameter files, through the nodes' specs."""

import math

from diffdrive_ros.learn.config import nav_config, RewardConfig, TaskConfig
from diffdrive_ros.params.base import base_config
from diffdrive_ros.params.files import load_parameters
from diffdrive_ros.params.fleet import base_values, FLEET_PARAMS
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.params.world import scan_config
from learn_helpers import BASE, REPO, ROOM, WAREHOUSE
import pytest


def test_base_yaml_is_the_nodes_base() -> None:
    """BaseConfig, scan and rate are what base_node builds from base.yaml."""
    from diffdrive_ros.learn.config import BASE_NODE_PARAMS
    values = load_parameters(BASE, specs=BASE_NODE_PARAMS)
    nav = nav_config(BASE, maps=[ROOM])
    assert nav.base == base_config(values)
    assert nav.scan == scan_config(values)
    assert nav.publish_rate == values['publish_rate'] == 50.0
    assert nav.footprint_radius == values['footprint_radius']
    assert nav.ticks_per_step == 5 and nav.step_seconds == pytest.approx(0.1)
    assert nav.action_limits() == (1.0, 3.0)


def test_overrides_and_the_map_parameter_apply_as_in_the_node() -> None:
    """map: is loaded as the node loads it; the model, noise and scan come from overrides."""
    nav = nav_config(BASE, overrides={'map': WAREHOUSE, 'model': 'dynamic',
                                      'encoder_noise_stddev': 0.01, 'scan.rate': 25.0})
    assert len(nav.maps) == 1 and nav.maps[0].width == 620
    assert nav.base.model == 'dynamic' and nav.base.encoder_noise_stddev == 0.01
    assert nav.ticks_per_step == 2
    assert nav_config(BASE, task=TaskConfig(ticks_per_step=3)).ticks_per_step == 3
    assert len(nav_config(BASE, map_count=2).maps) == 2  # no map: generated rooms


def test_a_fleet_file_is_read_with_the_fleet_specs(tmp_path) -> None:
    """A fleet_node entry is read with FLEET_PARAMS, the base part as fleet_node takes it."""
    path = tmp_path / 'fleet.yaml'
    path.write_text('fleet_node:\n  ros__parameters:\n    robots: [a, b]\n'
                    '    linear:\n      x:\n        max_velocity: 0.5\n')
    nav = nav_config(str(path), node_name='fleet_node', maps=[ROOM])
    values = load_parameters(str(path), node_name='fleet_node', specs=FLEET_PARAMS)
    assert nav.base == base_config(base_values(values))
    assert nav.action_limits()[0] == 0.5


@pytest.mark.parametrize('overrides, name', [({'scan.rate': -1.0}, 'scan.rate'),
                                             ({'nonsense': 1}, 'nonsense'),
                                             ({'map': str(REPO / 'no-such.yaml')}, 'map')])
def test_bad_parameters_are_one_line_naming_them(overrides: dict, name: str) -> None:
    """An out-of-range value, an unknown name or a missing map: ParameterError naming it."""
    with pytest.raises(ParameterError, match=name) as err:
        nav_config(BASE, overrides=overrides)
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('make, name', [
    (lambda: TaskConfig(time_limit=math.nan), 'time_limit'),
    (lambda: TaskConfig(time_limit=math.inf), 'time_limit'),
    (lambda: TaskConfig(goal_tolerance=-1.0), 'goal_tolerance'),
    (lambda: TaskConfig(goal_distance=(5.0, 1.0)), 'goal_distance'),
    (lambda: TaskConfig(ticks_per_step=0), 'ticks_per_step'),
    (lambda: RewardConfig(progress=math.nan), 'progress'),
    (lambda: RewardConfig(collision='1'), 'collision'),
])
def test_a_bad_task_or_reward_term_is_one_line_naming_it(make, name) -> None:
    """A NaN time limit, a reversed goal range... are refused when built, not mid-episode."""
    with pytest.raises(ValueError, match=name) as err:
        make()
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('count', [0, 2.5, 10 ** 6])
def test_map_count_is_bounded_before_any_map_is_generated(count) -> None:
    """A million maps were generated (minutes) before the atlas could refuse; 2.5 made 2."""
    with pytest.raises(ValueError, match=r'map_count = .* must be an integer in \[1, 100\]'):
        nav_config(BASE, map_count=count)


def test_the_most_generated_maps_fit_an_atlas() -> None:
    """MAX_GENERATED_MAPS default maps with base.yaml's scan are within ATLAS_MAX_CELLS."""
    from diffdrive_ros.learn.config import MAX_GENERATED_MAPS
    from diffdrive_ros.learn.maps import Atlas
    nav = nav_config(BASE, map_count=MAX_GENERATED_MAPS)
    Atlas(nav.maps, nav.footprint_radius, nav.scan.range_max + 2 * nav.footprint_radius + 1.0)


def test_a_map_given_as_a_path_is_that_map() -> None:
    """maps=Path(...) raised "'PosixPath' object is not iterable"; it is the str's map."""
    from pathlib import Path
    (got,), (want,) = nav_config(BASE, maps=Path(ROOM)).maps, nav_config(BASE, maps=ROOM).maps
    assert (got.origin, got.resolution) == (want.origin, want.resolution)
    assert (got.values == want.values).all()


def test_generated_corridors_let_the_configs_body_through() -> None:
    """footprint_radius 0.7 (1.4 m) met 1.2 m corridors: each room's goals were cut off."""
    from learn_helpers import places_connected
    nav = nav_config(BASE, overrides={'footprint_radius': 0.7}, map_count=2)
    assert all(places_connected(g, 0.7) for g in nav.maps)
