"""
The README is the front door: it must list what the nodes really declare and ship.

Every parameter a node declares (read back from a live node, not from the specs) must have a row
in the README with the same default; every executable and config file must be named; the
tables must match the specs they are generated from (``diffdrive_ros.params.tables``).
"""

from pathlib import Path
import re
from typing import Dict

from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.fleet import FLEET_OWN_PARAMS
from diffdrive_ros.params.spec import format_value
from diffdrive_ros.params.tables import markdown_table
from diffdrive_ros.params.trajectory import TRAJECTORY_PARAMS
import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / 'README.md').read_text()
#: Declared by rclpy itself for every node; the README names them in prose.
RCLPY_BUILTINS = ('use_sim_time', 'start_type_description_service')
ROW = re.compile(r'^\| `([\w.]+)` \| `([^`]*)` \|', re.MULTILINE)


def _readme_defaults(table: str) -> Dict[str, str]:
    """Return name -> default from the README table that follows ``<!-- table:NAME -->``."""
    start = README.index(f'<!-- table:{table} -->')
    end = README.find('\n\n', start)
    return dict(ROW.findall(README[start:end]))


def _declared(node: object) -> Dict[str, str]:
    params = node.get_parameters_by_prefix('')
    return {name: format_value(p.value) for name, p in params.items()
            if name not in RCLPY_BUILTINS}


@pytest.mark.ros
@pytest.mark.parametrize('module, cls, table', [('base_node', 'BaseNode', 'base'),
                                                ('trajectory_node', 'TrajectoryNode',
                                                 'trajectory')])
def test_every_declared_parameter_is_in_the_readme_with_its_default(
        context: object, module: str, cls: str, table: str) -> None:
    """Start the node, read back every parameter it declares, find each in the README."""
    import importlib

    node_class = getattr(importlib.import_module(f'diffdrive_ros.nodes.{module}'), cls)
    node = node_class(context=context)
    try:
        declared = _declared(node)
    finally:
        node.destroy_node()
    documented = _readme_defaults(table)
    assert declared, 'the node declared no parameters'
    for builtin in RCLPY_BUILTINS:
        assert f'`{builtin}`' in README
    missing = sorted(set(declared) - set(documented))
    assert not missing, f'{module} parameters missing from README: {missing}'
    wrong = {n: (declared[n], documented[n]) for n in declared if declared[n] != documented[n]}
    assert not wrong, f'README defaults differ from the declared ones: {wrong}'


@pytest.mark.ros
def test_fleet_node_parameters_are_its_table_plus_the_base_table(context: object) -> None:
    """fleet_node declares its own table's parameters and every base one but initial_pose."""
    from diffdrive_ros.nodes.fleet_node import FleetNode

    node = FleetNode(context=context)
    try:
        declared = _declared(node)
    finally:
        node.destroy_node()
    documented = {**_readme_defaults('base'), **_readme_defaults('fleet')}
    del documented['initial_pose']
    assert set(declared) == set(documented)
    wrong = {n: (declared[n], documented[n]) for n in declared if declared[n] != documented[n]}
    assert not wrong, f'README defaults differ from the declared ones: {wrong}'


@pytest.mark.parametrize('specs', [BASE_PARAMS, TRAJECTORY_PARAMS, FLEET_OWN_PARAMS])
def test_parameter_tables_are_the_generated_ones(specs: tuple) -> None:
    """The README tables are exactly what ``markdown_table`` renders (ranges, units, meaning)."""
    assert markdown_table(specs) in README


def test_readme_names_the_two_commands_every_executable_and_config() -> None:
    """Both make targets, every console script and every config file appear in the README."""
    assert 'make test' in README and 'make demo' in README
    scripts = re.findall(r"'(\w+) = diffdrive_ros", (REPO / 'setup.py').read_text())
    assert scripts
    for exe in scripts:
        assert f'ros2 run diffdrive_ros {exe}' in README, exe
    for cfg in (REPO / 'config').glob('*.yaml'):
        assert f'config/{cfg.name}' in README, cfg.name


def test_readme_embeds_the_demo_picture() -> None:
    """The README shows the demo's trajectory plot, and the picture is in the repository."""
    match = re.search(r'!\[[^\]]*\]\(([^)]+\.png)\)', README)
    assert match, 'no embedded PNG'
    assert (REPO / match.group(1)).is_file()


def test_nothing_points_outside_the_repository() -> None:
    """The README and the code cite the lecture note by title, never by a path of one machine."""
    forbidden = ('shared' + '/reference', '/work' + '/')
    files = [REPO / 'README.md', REPO / 'package.xml', REPO / 'setup.py', REPO / 'Makefile']
    for folder in ('diffdrive_ros', 'bench', 'launch', 'test', 'config'):
        files += sorted((REPO / folder).rglob('*.py')) + sorted((REPO / folder).rglob('*.yaml'))
    found = [f'{path.relative_to(REPO)}: {word}' for path in files
             for word in forbidden if word in path.read_text()]
    assert not found, found
    assert 'Phayuth, *My Lecture Note: Mobile Robot*, 2023' in README
