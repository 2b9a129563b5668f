"""Tests of params/wander.py: the wander node's table, its config, robots and seeds."""

from pathlib import Path

from diffdrive_ros.core.fleet import robot_seed
from diffdrive_ros.core.wander import WanderConfig
from diffdrive_ros.params.fleet import client_robots
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.params.tables import markdown_table
from diffdrive_ros.params.wander import wander_config, WANDER_PARAMS, wander_seeds
import pytest

WORLD_DOCS = Path(__file__).resolve().parents[2] / 'docs' / 'world.md'


def test_defaults_build_the_cores_defaults() -> None:
    """The parameter defaults are the core's defaults, field by field."""
    assert wander_config(resolve(WANDER_PARAMS, {})) == WanderConfig()


def test_values_reach_the_config() -> None:
    """Each parameter lands in its field; scan_mount is the mount."""
    values = resolve(WANDER_PARAMS, {'speed': 0.5, 'scan_mount': [0.1, 0.0, 3.0],
                                     'random_turn': 0.0})
    config = wander_config(values)
    assert (config.speed, config.mount, config.random_turn) == (0.5, (0.1, 0.0, 3.0), 0.0)


def test_slow_below_stop_is_refused_naming_both() -> None:
    """slow_distance < stop_distance: a ParameterError naming slow_distance and the bound."""
    with pytest.raises(ParameterError, match=r"'slow_distance' = 0.4 .* >= stop_distance \(0.5"):
        wander_config(resolve(WANDER_PARAMS, {'slow_distance': 0.4}))


def test_robots_and_seeds() -> None:
    """[''] is the node's own robot, seeded with seed; names are seeded as fleet_node does."""
    values = resolve(WANDER_PARAMS, {'seed': 3})
    assert client_robots(values) == ['']
    assert wander_seeds(values, ['']) == [3]
    assert wander_seeds(values, ['r1', 'r2']) == [robot_seed(3, 'r1'), robot_seed(3, 'r2')]
    with pytest.raises(ParameterError, match='listed twice'):
        client_robots({'robots': ['a', 'a']})
    with pytest.raises(ParameterError, match="'' .the node's own topics. must be alone"):
        client_robots({'robots': ['a', '']})  # wander_node's and policy_node's one check


def test_the_world_page_has_the_generated_table() -> None:
    """docs/world.md shows exactly the table markdown_table renders from WANDER_PARAMS."""
    marker = '<!-- table:wander -->'
    rendered = markdown_table(WANDER_PARAMS)
    text = WORLD_DOCS.read_text()
    found = f'{marker}\n{rendered}\n' in text
    after = text.split(f'{marker}\n{rendered}\n', 1)[-1] if found else ''
    assert found and not after.startswith('|'), \
        f'docs/world.md: the table after {marker} must be, as generated:\n{rendered}'
