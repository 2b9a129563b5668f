"""Parameter values from ROS 2 parameter YAML files and ``-p`` overrides (no ROS)."""

import math
import os

from diffdrive_ros.params.files import (check_params_args, has_entry, load_parameters,
                                        load_params_file, read_params_file)
from diffdrive_ros.params.files import parse_assignment
from diffdrive_ros.params.fleet import FLEET_PARAMS
from diffdrive_ros.params.spec import ParameterError
import pytest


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


def test_load_parameters_for_base_node_and_fleet_node(tmp_path) -> None:
    """A node's file entries, then the -p overrides, validated against that node's specs."""
    path = tmp_path / 'fleet.yaml'
    path.write_text('/site/fleet_node:\n  ros__parameters:\n    use_sim_time: true\n'
                    '    robots: [r0, r1]\n    initial_poses: [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]\n'
                    '    seed: 5\n')
    assert has_entry(str(path), 'fleet_node') and not has_entry(str(path), 'base_node')
    values = load_parameters(str(path), ['seed:=6'], node_name='fleet_node', specs=FLEET_PARAMS)
    assert values['robots'] == ['r0', 'r1'] and values['seed'] == 6
    assert 'use_sim_time' not in values and 'initial_pose' not in values
    base = load_parameters(None, ['wheel_radius:=0.2'])
    assert base['wheel_radius'] == 0.2 and base['initial_pose'] == [0.0, 0.0, 0.0]
    with pytest.raises(ParameterError, match="'robots'.*unknown parameter"):
        load_parameters(None, ['robots:=[r0]'])
    with pytest.raises(ParameterError, match="has no entry for 'base_node'"):
        load_parameters(str(path))


def test_read_params_file_checks_what_rcl_refuses(tmp_path) -> None:
    """Nested namespaces and typed lists pass; a value before ros__parameters does not."""
    good = tmp_path / 'good.yaml'
    good.write_text('ns:\n  base_node:\n    ros__parameters:\n      pose: [0.0, 1.5]\n'
                    '      robots: [a, b]\n      linear: {x: {max_velocity: 1}}\n')
    assert read_params_file(str(good))['ns']['base_node']['ros__parameters']['pose'] == [0.0, 1.5]
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    assert read_params_file(str(empty)) == {}
    for text, words in [('- 1\n', 'not a mapping of node names'),
                        ('n:\n  ros__parameters: [1]\n', "entry 'n/ros__parameters' is not a "
                         'mapping'),
                        ('n:\n  ros__parameters:\n    a: [[1]]\n', "'a' is not a list"),
                        ('n:\n  ros__parameters:\n    a: [true, 1]\n', "'a' is not a list")]:
        bad = tmp_path / 'bad.yaml'
        bad.write_text(text)
        with pytest.raises(ParameterError, match=words):
            read_params_file(str(bad))
    with pytest.raises(ParameterError, match="bad.yaml' is invalid"):
        check_params_args(['prog', '--ros-args', '-p', 'a:=1', '--params-file', str(bad)])
    check_params_args(['prog', '--params-file', str(bad)])  # not a ROS argument


@pytest.mark.parametrize('make, words', [
    (lambda p: os.mkfifo(p), 'is not a regular file'),
    (lambda p: p.write_bytes(b'a: ' + b' ' * (2 << 20) + b'1\n'), 'is larger than'),
    (lambda p: p.write_text('a: &a [1, 1]\nb: &b [*a, *a]\nc: [*b, *b]\n'), 'aliases'),
    (lambda p: p.write_text('n:\n  ros__parameters:\n    x: ' + '[' * 5000 + ']' * 5000 + '\n'),
     'nests too deeply'),
    (lambda p: p.write_bytes(b'\xff\xfe\x00garbage'), 'cannot be read'),
    (lambda p: p.write_text('n:\n  ros__parameters:\n    "a\\nFORGED": [1, 2.5]\n'), 'a\\nFORGED'),
])
def test_read_params_file_bounds_what_it_reads(tmp_path, make, words) -> None:
    """A FIFO, a huge file, an alias bomb, deep nesting, garbage: one ParameterError line."""
    path = tmp_path / 'params.yaml'
    make(path)
    with pytest.raises(ParameterError) as info:
        read_params_file(str(path))
    assert words in str(info.value) and '\n' not in str(info.value), str(info.value)


def test_read_params_file_refuses_special_files_before_reading(tmp_path) -> None:
    """/dev/zero is endless: refused before a byte is read."""
    with pytest.raises(ParameterError, match='not a regular file'):
        read_params_file('/dev/zero')
