"""
The launch files, checked without launch (not on PyPI): they compile, and what they name exists.

Each ``launch/*.launch.py`` is read as Python source (its syntax tree): every executable of this
package that a ``Node`` names is a console script installed by colcon under
``lib/diffdrive_ros``, every other package it starts is an ``exec_depend``, every file it joins
onto the package's share folder exists in the colcon install, every ``xacro`` argument it
passes is declared in the xacro file, every ``LaunchConfiguration`` is declared, and every
declared argument is in the docs/launch.md table for that file with the same default. Then each
file's ``launch_setup`` is run with launch's classes replaced by recorders (see below), and what
it builds is checked: the nodes for given arguments, their namespace, parameter files, and the
robot description that its xacro command gives; and that it refuses, before building any node,
when an executable the arguments ask for (robot_state_publisher, xacro, rviz2) is not installed.
"""

import ast
import os
from pathlib import Path
import re
import sys
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple
import xml.etree.ElementTree as ElementTree

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
#: Share-folder variables of the launch files and the folder each stands for.
SHARE_VARIABLES = {'share': '', 'config': 'config'}


def _console_scripts() -> List[str]:
    return re.findall(r"'(\w+) = diffdrive_ros\.[\w.]+:\w+'", (REPO / 'setup.py').read_text())


def _tree(name: str) -> ast.Module:
    source = (REPO / 'launch' / name).read_text()
    compile(source, name, 'exec')
    return ast.parse(source)


def _calls(tree: ast.AST, func: str) -> Iterator[ast.Call]:
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Name) and f.id == func) or \
                    (isinstance(f, ast.Attribute) and f.attr == func):
                yield node


def _keyword(call: ast.Call, key: str) -> Optional[ast.AST]:
    return next((k.value for k in call.keywords if k.arg == key), None)


def _share_path(node: ast.AST) -> Optional[str]:
    """Return ``folder/file`` for ``os.path.join(share|config, 'a', 'b')``, else None."""
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == 'join' and node.args
            and isinstance(node.args[0], ast.Name) and node.args[0].id in SHARE_VARIABLES):
        return None
    rest = node.args[1:]
    if not all(isinstance(a, ast.Constant) and isinstance(a.value, str) for a in rest):
        return None
    return '/'.join([p for p in [SHARE_VARIABLES[node.args[0].id]] if p]
                    + [a.value for a in rest])


def _declared(tree: ast.AST) -> Dict[str, str]:
    """Return argument name -> default as the README writes it (a share path or the value)."""
    declared = {}
    for call in _calls(tree, 'DeclareLaunchArgument'):
        name = call.args[0].value
        default = _keyword(call, 'default_value')
        path = _share_path(default)
        declared[name] = path if path is not None else default.value
    return declared


def _configurations(tree: ast.Module) -> set:
    """
    Return the names given to ``LaunchConfiguration``.

    A name passed through a helper (``def _true(context, name): LaunchConfiguration(name)``)
    is taken from every call of that helper.
    """
    names = set()
    helpers = {}
    for func in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
        params = [a.arg for a in func.args.args]
        for call in _calls(func, 'LaunchConfiguration'):
            arg = call.args[0]
            if isinstance(arg, ast.Name) and arg.id in params:
                helpers[func.name] = params.index(arg.id)
    for call in _calls(tree, 'LaunchConfiguration'):
        if isinstance(call.args[0], ast.Constant):
            names.add(call.args[0].value)
    for name, index in helpers.items():
        for call in _calls(tree, name):
            names.add(call.args[index].value)
    return names


def _readme_table(launch_file: str) -> Dict[str, str]:
    """Return argument -> default from the docs/launch.md table after ``<!-- launch:FILE -->``."""
    readme = (REPO / 'docs' / 'launch.md').read_text()
    marker = f'<!-- launch:{launch_file} -->'
    assert marker in readme, f'docs/launch.md has no argument table for {launch_file} ({marker})'
    rows = {}
    for line in readme[readme.index(marker) + len(marker):].strip().splitlines()[2:]:
        if not line.startswith('|'):
            break
        cells = [c.strip() for c in line.strip('|').split('|')]
        default = cells[1].strip('`')
        rows[cells[0].strip('`')] = '' if default == "''" else default
    return rows


@pytest.fixture(scope='module')
def exec_depends() -> set:
    """Return the exec_depends of package.xml."""
    root = ElementTree.parse(REPO / 'package.xml').getroot()
    return {e.text for e in root.findall('exec_depend')}


def test_both_launch_files_are_shipped() -> None:
    """sim.launch.py and fleet.launch.py are in launch/ (and so installed: test_package)."""
    assert {'sim.launch.py', 'fleet.launch.py'} <= set(LAUNCH_FILES)


@pytest.mark.slow  # the colcon build
@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_executables_exist_in_the_colcon_install(name: str, colcon_install: Path,
                                                 exec_depends: set) -> None:
    """
    Each Node's executable: ours installed under lib/diffdrive_ros, others exec_depends.

    Or optional: a package the launch file checks for before starting anything (Nav2's,
    robot_localization), so that the package does not pull Nav2 in.
    """
    from diffdrive_ros.tools.executables import AMCL, EKF, NAV2

    optional = {n.package for n in NAV2 + AMCL + EKF}
    nodes = list(_calls(_tree(name), 'Node'))
    assert nodes
    for call in nodes:
        package = _keyword(call, 'package')
        executable = _keyword(call, 'executable').value
        if isinstance(package, ast.Name):  # PACKAGE
            assert executable in _console_scripts(), executable
            assert (colcon_install / 'lib' / 'diffdrive_ros' / executable).is_file(), executable
        else:
            assert package.value in exec_depends | optional, \
                f'{package.value} is not an exec_depend'


@pytest.mark.slow  # the colcon build
@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_referenced_files_exist_in_the_colcon_install(name: str, colcon_install: Path) -> None:
    """Every config, URDF and RViz file joined onto the share folder is installed."""
    paths = {p for p in map(_share_path, ast.walk(_tree(name))) if p is not None}
    assert 'urdf/diffdrive.urdf.xacro' in paths and 'config/base.yaml' in paths
    if name == 'sim.launch.py':
        assert {'rviz/diffdrive.rviz', 'config/figure_eight.yaml'} <= paths
    for path in paths:
        assert (colcon_install / 'share' / 'diffdrive_ros' / path).is_file(), path


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_xacro_arguments_are_declared_in_the_description(name: str) -> None:
    """The ``name:=`` arguments the launch file gives xacro are xacro:args of the file."""
    xacro_args = set(re.findall(r'<xacro:arg name="(\w+)"',
                                (REPO / 'urdf' / 'diffdrive.urdf.xacro').read_text()))
    passed = set()
    for call in _calls(_tree(name), 'Command'):
        for item in call.args[0].elts:
            if isinstance(item, ast.Constant):
                passed |= set(re.findall(r'(\w+):=$', item.value))
    assert passed == {'prefix', 'params_file'}
    assert passed <= xacro_args


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_every_argument_is_declared_and_documented(name: str) -> None:
    """Every LaunchConfiguration is declared; docs/launch.md lists each with its default."""
    tree = _tree(name)
    declared = _declared(tree)
    assert _configurations(tree) == set(declared), name
    documented = _readme_table(name)
    assert documented == declared


def test_sim_launch_has_the_arguments_a_jazzy_user_expects() -> None:
    """Arguments: namespace, params files, trajectory (none: no node), sim time, model, rviz."""
    declared = _declared(_tree('sim.launch.py'))
    assert declared == {
        'namespace': '', 'params_file': 'config/base.yaml',
        'trajectory_params_file': 'config/figure_eight.yaml', 'trajectory': 'file',
        'use_sim_time': 'false', 'description': 'true', 'rviz': 'false', 'map': ''}
    source = (REPO / 'launch' / 'sim.launch.py').read_text()
    assert "if trajectory != 'none':" in source
    assert 'ParameterValue(description, value_type=str)' in source


# -- launch_setup run against recording stand-ins of launch's classes -----------------------------
#
# launch and launch_ros are not on PyPI. To run each file's generate_launch_description() and
# launch_setup() all the same, the few classes they use are replaced (in sys.modules, for one
# test) by recorders that keep their arguments; ament_index_python is the real one, on the colcon
# install. What the files build (which nodes, parameters, namespaces, the xacro command) is then
# checked, and the xacro command is run.

#: Every recorder made since the last _fake_launch, in order.
_MADE: List['_Recorded'] = []


class _Recorded:
    """Keep positional and keyword arguments."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        """Record the arguments."""
        self.args = args
        self.kwargs = kwargs
        _MADE.append(self)


class _LaunchConfiguration(_Recorded):
    """``LaunchConfiguration(name).perform(context)``: the argument's value in the context."""

    def perform(self, context: '_Context') -> str:
        """Return the value."""
        return context.launch_configurations[self.args[0]]


class _Context:
    """A launch context: the launch configurations (arguments, ``ros_namespace``)."""

    def __init__(self, configurations: Dict[str, str]) -> None:
        """Hold ``configurations``."""
        self.launch_configurations = dict(configurations)


def _fake_launch(monkeypatch: pytest.MonkeyPatch) -> None:
    import types

    _MADE.clear()

    classes = {
        'launch': ['LaunchDescription', 'LaunchContext'],
        'launch.actions': ['DeclareLaunchArgument', 'GroupAction', 'OpaqueFunction',
                           'IncludeLaunchDescription'],
        'launch.launch_description_sources': ['PythonLaunchDescriptionSource'],
        'launch.substitutions': ['Command', 'FindExecutable'],
        'launch_ros.actions': ['Node', 'PushRosNamespace', 'SetParameter', 'SetRemap'],
        'launch_ros.parameter_descriptions': ['ParameterValue'],
    }
    for module, names in classes.items():
        fake = types.ModuleType(module)
        for cls in names:
            setattr(fake, cls, type(cls, (_Recorded,), {}))
        monkeypatch.setitem(sys.modules, module, fake)
    sys.modules['launch.substitutions'].LaunchConfiguration = _LaunchConfiguration
    monkeypatch.setitem(sys.modules, 'launch_ros', types.ModuleType('launch_ros'))


def _installed(root: Path, packages: Sequence[str] = ('robot_state_publisher', 'rviz2'),
               xacro: bool = True) -> Tuple[Path, Path]:
    """
    Make an install prefix holding ``packages`` (each its executable) and a bin for PATH.

    As launch_ros finds them: an ament index marker per package and an executable file
    ``lib/<package>/<package>``; ``xacro`` in ``bin`` (found by FindExecutable on the PATH).
    diffdrive_ros gets a marker and a share folder too, for the launch files' own look-ups.
    Returns ``(prefix, bin)``.
    """
    index = root / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True, exist_ok=True)
    (root / 'share' / 'diffdrive_ros').mkdir(exist_ok=True)
    (index / 'diffdrive_ros').touch()
    for package in packages:
        (index / package).touch()
        exe = root / 'lib' / package / package
        exe.parent.mkdir(parents=True, exist_ok=True)
        exe.write_text('#!/bin/sh\n')
        exe.chmod(0o755)
    bin_dir = root / 'bin'
    bin_dir.mkdir(exist_ok=True)
    if xacro:
        (bin_dir / 'xacro').write_text('#!/bin/sh\n')
        (bin_dir / 'xacro').chmod(0o755)
    return root, bin_dir


@pytest.fixture
def jazzy(tmp_path: Path) -> Tuple[Path, Path]:
    """Give an install prefix with robot_state_publisher and rviz2, and xacro in a PATH entry."""
    return _installed(tmp_path / 'jazzy')


def _run_launch(name: str, monkeypatch: pytest.MonkeyPatch, prefixes: Sequence[Path],
                path: Path, **arguments: str) -> Tuple[List[_Recorded], Dict[str, str]]:
    """
    Run the file's launch_setup with ``arguments`` over the defaults; return its actions.

    :param prefixes: the whole ``AMENT_PREFIX_PATH`` (so the machine's own never counts).
    :param path: the whole ``PATH``.
    """
    import importlib.util

    _fake_launch(monkeypatch)
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(map(str, prefixes)))
    monkeypatch.setenv('PATH', str(path))
    spec = importlib.util.spec_from_file_location(name.split('.')[0] + '_launch',
                                                  REPO / 'launch' / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    entities = description.args[0]
    defaults = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    for key, value in arguments.items():
        choices = next(e.kwargs.get('choices') for e in entities
                       if type(e).__name__ == 'DeclareLaunchArgument' and e.args[0] == key)
        assert choices is None or value in choices, (key, value, choices)
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    context = _Context({**defaults, **arguments})
    (group,) = opaque.kwargs['function'](context)
    return _flatten(group.args[0]), defaults


def _flatten(actions: list, namespace: str = '') -> List[_Recorded]:
    """Nodes with the namespace their PushRosNamespace actions give them (``.namespace``)."""
    out = []
    for action in actions:
        kind = type(action).__name__
        if kind == 'PushRosNamespace':
            pushed = action.args[0]
            namespace = pushed if pushed.startswith('/') else namespace + '/' + pushed
            namespace = namespace.rstrip('/')
        elif kind == 'GroupAction':
            out += _flatten(action.args[0], namespace)
        elif kind == 'Node':
            action.namespace = namespace or '/'
            out.append(action)
    return out


def _xacro_urdf(node: _Recorded) -> str:
    """Run the Command that gives robot_description; return the URDF text."""
    import shlex
    import subprocess

    (params,) = [p for p in node.kwargs['parameters'] if 'robot_description' in p]
    value = params['robot_description']
    assert type(value).__name__ == 'ParameterValue' and value.kwargs == {'value_type': str}
    parts = value.args[0].args[0]
    finder = parts[0]
    assert type(finder).__name__ == 'FindExecutable' and finder.kwargs == {'name': 'xacro'}
    command = str(Path(sys.executable).parent / 'xacro') + ''.join(parts[1:])
    return subprocess.run(shlex.split(command), capture_output=True, text=True, check=True,
                          timeout=60).stdout


@pytest.mark.slow  # the colcon build
@pytest.mark.parametrize('arguments, namespace, prefix', [
    ({}, '/', ''),
    ({'namespace': 'robot1', 'rviz': 'true', 'trajectory': 'circle'}, '/robot1', 'robot1/'),
    ({'namespace': '/site/r2', 'trajectory': 'none', 'description': 'false'}, '/site/r2',
     'site/r2/'),
    ({'map': 'maps/warehouse.yaml', 'description': 'false'}, '/', ''),
])
def test_sim_launch_builds_consistent_nodes(monkeypatch: pytest.MonkeyPatch,
                                            colcon_install: Path, jazzy: Tuple[Path, Path],
                                            arguments: dict, namespace: str,
                                            prefix: str) -> None:
    """Nodes in the namespace; trajectory, map (base_node's, absolute); description, RViz."""
    from urdf_parser_py.urdf import URDF

    nodes, _ = _run_launch('sim.launch.py', monkeypatch, [colcon_install, jazzy[0]], jazzy[1],
                           **arguments)
    by_exe = {n.kwargs['executable']: n for n in nodes}
    expected = {'base_node'}
    if arguments.get('trajectory') != 'none':
        expected.add('trajectory_node')
    if arguments.get('description', 'true') == 'true':
        expected.add('robot_state_publisher')
    if arguments.get('rviz') == 'true':
        expected.add('rviz2')
    assert set(by_exe) == expected
    assert {n.namespace for n in nodes} == {namespace}
    share = colcon_install / 'share' / 'diffdrive_ros'
    base_params = by_exe['base_node'].kwargs['parameters']
    assert base_params[0] == str(share / 'config' / 'base.yaml')
    assert {'use_sim_time': False} in base_params
    maps = [p['map'] for p in base_params if isinstance(p, dict) and 'map' in p]
    assert maps == ([os.path.abspath(arguments['map'])] if 'map' in arguments else [])
    if 'trajectory_node' in by_exe:
        params = by_exe['trajectory_node'].kwargs['parameters']
        assert params[0] == str(share / 'config' / 'figure_eight.yaml')
        assert ({'trajectory': 'circle'} in params) == (arguments.get('trajectory') == 'circle')
    if 'robot_state_publisher' in by_exe:
        robot = URDF.from_xml_string(_xacro_urdf(by_exe['robot_state_publisher']))
        assert robot.get_root() == prefix + 'base_link'
    if 'rviz2' in by_exe:
        args = by_exe['rviz2'].kwargs['arguments']
        assert args == ['-d', str(share / 'rviz' / 'diffdrive.rviz'), '-f', prefix + 'odom']


@pytest.mark.slow  # the colcon build
def test_fleet_launch_builds_one_description_per_robot(monkeypatch: pytest.MonkeyPatch,
                                                       colcon_install: Path,
                                                       jazzy: Tuple[Path, Path]) -> None:
    """fleet_node gets robots and initial_poses as lists; each robot a prefixed description."""
    from urdf_parser_py.urdf import URDF

    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [colcon_install, jazzy[0]],
                           jazzy[1], namespace='site', robots='[a, b]',
                           initial_poses='[0, 0, 0, 1, 2, 0.5]')
    (fleet,) = [n for n in nodes if n.kwargs['executable'] == 'fleet_node']
    assert fleet.namespace == '/site'
    params = fleet.kwargs['parameters']
    assert {'robots': ['a', 'b'], 'initial_poses': [0.0, 0.0, 0.0, 1.0, 2.0, 0.5]} in params
    publishers = [n for n in nodes if n.kwargs['executable'] == 'robot_state_publisher']
    assert [n.namespace for n in publishers] == ['/site/a', '/site/b']
    roots = [URDF.from_xml_string(_xacro_urdf(n)).get_root() for n in publishers]
    assert roots == ['site/a/base_link', 'site/b/base_link']


@pytest.mark.parametrize('name, arguments, packages, xacro, words', [
    ('sim.launch.py', {}, ['rviz2'], True,
     ['robot_state_publisher is not installed', 'description:=false']),
    ('sim.launch.py', {}, ['robot_state_publisher'], False,
     ['xacro is not installed (not found on the PATH)', 'description:=false']),
    ('sim.launch.py', {'rviz': 'true'}, ['robot_state_publisher'], True,
     ['rviz2 is not installed', 'rviz:=false']),
    ('sim.launch.py', {'rviz': 'true', 'description': 'false'}, [], True,
     ['rviz2', 'rviz:=false']),
    ('fleet.launch.py', {}, [], True,
     ['robot_state_publisher is not installed', 'description:=false']),
])
def test_a_missing_executable_stops_the_launch_before_any_node(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, arguments: dict,
        packages: list, xacro: bool, words: list) -> None:
    """One line naming what is missing and the argument without it; no Node was built."""
    from diffdrive_ros.tools.executables import MissingExecutable

    prefix, bin_dir = _installed(tmp_path, packages, xacro)
    with pytest.raises(MissingExecutable) as err:
        _run_launch(name, monkeypatch, [prefix], bin_dir, **arguments)
    message = str(err.value)
    assert '\n' not in message and message.startswith(f'{name}: nothing started: ')
    for word in words:
        assert word in message
    assert not [r for r in _MADE if type(r).__name__ == 'Node']


def test_fleet_launch_map_gives_the_fleet_one_world_in_one_process(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """map:= reaches fleet_node absolute; with workers:=2 it stops with one line, nothing built."""
    prefix, bin_dir = _installed(tmp_path, [], xacro=False)
    monkeypatch.chdir(REPO)
    nodes, defaults = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                                  description='false', map='maps/room.yaml')
    assert defaults['map'] == ''
    (fleet,) = nodes
    assert {'map': str(REPO / 'maps' / 'room.yaml')} in fleet.kwargs['parameters']
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false')
    assert not [p for p in nodes[0].kwargs['parameters'] if isinstance(p, dict) and 'map' in p]
    _MADE.clear()
    with pytest.raises(ValueError) as err:
        _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir, description='false',
                    map='maps/room.yaml', workers='2')
    message = str(err.value)
    assert '\n' not in message and message.startswith('fleet.launch.py: map:=maps/room.yaml')
    assert 'workers:=1' in message
    assert not [r for r in _MADE if type(r).__name__ == 'Node']


def test_fleet_launch_with_a_map_and_no_poses_lets_fleet_node_place_the_robots(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    map:= without initial_poses passes no poses: fleet_node places the robots in free space.

    Before: the launch laid the grid out from (0, 0) and passed it as initial_poses, inside the
    warehouse's wall, and fleet_node exited 2.
    """
    prefix, bin_dir = _installed(tmp_path, [], xacro=False)
    monkeypatch.chdir(REPO)
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false', map='maps/warehouse.yaml')
    (fleet,) = nodes
    given = [p for p in fleet.kwargs['parameters'] if isinstance(p, dict) and 'robots' in p]
    assert given and all('initial_poses' not in p for p in given)
    # the launch's layout_spacing reaches fleet_node's placement (before: dropped with the
    # poses, so layout_spacing:=2.0 was ignored with a map)
    _MADE.clear()
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false', map='maps/warehouse.yaml', layout_spacing='2.0')
    assert {'robots': ['robot1', 'robot2', 'robot3'], 'layout_spacing': 2.0} \
        in nodes[0].kwargs['parameters']
    _MADE.clear()
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false', map='maps/warehouse.yaml',
                           initial_poses='[1.0, 2.0, 0.0, 3.0, 2.0, 0.0, 5.0, 2.0, 0.0]')
    assert {'robots': ['robot1', 'robot2', 'robot3'],
            'initial_poses': [1.0, 2.0, 0.0, 3.0, 2.0, 0.0, 5.0, 2.0, 0.0]} \
        in nodes[0].kwargs['parameters']


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_without_the_description_nothing_of_it_is_needed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    """description:=false: no robot_state_publisher, no xacro on the machine, still launches."""
    if name == 'nav2.launch.py':  # Nav2 installed, the description's executables not
        prefix, bin_dir = _nav2_installed(tmp_path, ['robot_state_publisher', 'xacro'])
        monkeypatch.chdir(REPO)
    else:
        prefix, bin_dir = _installed(tmp_path, [], xacro=False)
    nodes, _ = _run_launch(name, monkeypatch, [prefix], bin_dir, description='false')
    exes = {n.kwargs['executable'] for n in nodes}
    assert 'robot_state_publisher' not in exes and exes & {'base_node', 'fleet_node'}


def test_the_description_found_where_launch_ros_looks(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An executable under <prefix>/lib/<package>/ of an indexed package counts; else not."""
    from diffdrive_ros.tools.executables import DESCRIPTION, find, package_executable

    prefix, bin_dir = _installed(tmp_path, ['robot_state_publisher'])
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(bin_dir))
    assert package_executable('robot_state_publisher', 'robot_state_publisher') \
        == prefix / 'lib' / 'robot_state_publisher' / 'robot_state_publisher'
    assert [find(n) for n in DESCRIPTION] == [
        str(prefix / 'lib' / 'robot_state_publisher' / 'robot_state_publisher'),
        str(bin_dir / 'xacro')]
    (prefix / 'lib' / 'robot_state_publisher' / 'robot_state_publisher').chmod(0o644)
    assert package_executable('robot_state_publisher', 'robot_state_publisher') is None
    assert package_executable('rviz2', 'rviz2') is None


def _fleet_poses(nodes: List[_Recorded]) -> List[float]:
    (fleet,) = [n for n in nodes if n.kwargs['executable'] == 'fleet_node']
    (given,) = [p for p in fleet.kwargs['parameters'] if isinstance(p, dict) and 'robots' in p]
    return given['initial_poses']


def test_fleet_launch_lays_out_robots_listed_without_poses(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No initial_poses: fleet_node gets fleet_layout's grid, at the launch's spacing."""
    from diffdrive_ros.params.fleet import fleet_layout

    prefix, bin_dir = _installed(tmp_path)
    names = [f'r{i}' for i in range(50)]
    nodes, defaults = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                                  robots='[' + ', '.join(names) + ']', layout_spacing='2.0',
                                  description='false')
    _, expected = fleet_layout({'robots': names, 'layout_spacing': 2.0})
    assert _fleet_poses(nodes) == expected.ravel().tolist()
    assert defaults['initial_poses'] == '[]'


def test_fleet_launch_spacing_default_is_fleet_nodes() -> None:
    """The launch's layout_spacing default is the parameter's (declared once, in params)."""
    from diffdrive_ros.params.fleet import FLEET_PARAMS
    from diffdrive_ros.params.spec import spec_map

    declared = _declared(_tree('fleet.launch.py'))
    assert float(declared['layout_spacing']) == spec_map(FLEET_PARAMS)['layout_spacing'].default


def test_fleet_launch_splits_the_robots_over_workers(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """workers:=3: three fleet_nodes, contiguous parts of one list, poses laid out on it all."""
    from diffdrive_ros.params.fleet import fleet_layout

    prefix, bin_dir = _installed(tmp_path)
    names = [f'r{i}' for i in range(10)]
    nodes, defaults = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                                  robots='[' + ', '.join(names) + ']', workers='3',
                                  description='false')
    fleets = [n for n in nodes if n.kwargs['executable'] == 'fleet_node']
    assert [n.kwargs['name'] for n in fleets] == ['fleet_node_1', 'fleet_node_2', 'fleet_node_3']
    parts = [next(p for p in n.kwargs['parameters'] if isinstance(p, dict) and 'robots' in p)
             for n in fleets]
    assert [p['robots'] for p in parts] == [names[:3], names[3:6], names[6:]]
    _, expected = fleet_layout({'robots': names})
    assert sum((p['initial_poses'] for p in parts), []) == expected.ravel().tolist()
    assert defaults['workers'] == '1'


@pytest.mark.parametrize('poses, words', [
    ('[0, 0, 0]', ["'initial_poses'", '6 for 2 robots, got 3']),
    ('[0, 0, 0, 1, 2]', ['6 for 2 robots, got 5']),
])
def test_fleet_launch_refuses_a_wrong_pose_count_before_any_node(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, poses: str, words: list) -> None:
    """Poses that are given win; a count that does not fit is fleet_node's one line."""
    prefix, bin_dir = _installed(tmp_path)
    with pytest.raises(ValueError) as err:
        _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir, robots='[a, b]',
                    initial_poses=poses)
    assert str(err.value).startswith('fleet.launch.py: ')
    for word in words:
        assert word in str(err.value)
    assert not [r for r in _MADE if type(r).__name__ == 'Node']


def test_sim_launch_shapes_are_the_trajectory_nodes() -> None:
    """trajectory:= accepts exactly the shapes trajectory_node's ``trajectory`` parameter does."""
    from diffdrive_ros.params.trajectory import SHAPES

    (assign,) = [n for n in _tree('sim.launch.py').body if isinstance(n, ast.Assign)
                 and getattr(n.targets[0], 'id', '') == 'SHAPES']
    assert tuple(ast.literal_eval(assign.value)) == SHAPES


# -- robots:= in Nav2's form ----------------------------------------------------------------------


def test_fleet_launch_takes_nav2s_robots_form(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """
    ``robots:='robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={...}'`` gives names and poses.

    The form of navigation2 (branch jazzy)
    nav2_bringup/launch/cloned_multi_tb3_simulation_launch.py
    (nav2_common.launch.ParseMultiRobotPose); main's ``{name: .., pose: {..}}`` entries too.
    Before: fleet.launch.py read only a YAML list and refused it.
    """
    prefix, bin_dir = _installed(tmp_path, [], xacro=False)
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false',
                           robots='robot1={x: 1.0, y: 1.0, yaw: 0.0}; '
                                  'robot2={x: -1.0, y: 1.0, yaw: 1.57}')
    (fleet,) = nodes
    assert {'robots': ['robot1', 'robot2'],
            'initial_poses': [1.0, 1.0, 0.0, -1.0, 1.0, 1.57]} in fleet.kwargs['parameters']
    _MADE.clear()
    nodes, _ = _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir,
                           description='false',
                           robots="{name: 'a', pose: {x: 0.5, y: 0.5, yaw: 0}}; "
                                  "{name: 'b', pose: {x: -0.5, y: -0.5, z: 0, roll: 0, "
                                  'pitch: 0, yaw: 1.5707}}')
    assert _fleet_poses(nodes) == [0.5, 0.5, 0.0, -0.5, -0.5, 1.5707]


@pytest.mark.parametrize('robots, poses, words', [
    ('robot1={x: 1.0, y: 1.0}; robot2={x: oops}', '[]', ["robot 'robot2'", 'x', 'finite']),
    ('robot1={x: 1.0, q: 2}', '[]', ["unknown pose key 'q'"]),
    ('robot1={x: 1.0, pitch: 0.3}', '[]', ['pitch', 'planar']),
    ('robot1={x: 1.0, y: [}', '[]', ['not YAML']),
    ('robot1 robot2', '[]', ['neither']),
    ('robot1={x: 1.0}; robot1={x: 2.0}', '[]', ['listed twice']),
    ('robot1={x: 1.0}', '[0, 0, 0]', ['initial_poses:=[]']),
    ('1r={x: 1.0}', '[]', ['not a valid relative ROS name']),
    ('[a, {b: 1}]', '[]', ['not a YAML list of names']),
])
def test_fleet_launch_refuses_a_bad_nav2_robots_form_before_any_node(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, robots: str, poses: str,
        words: list) -> None:
    """One line starting with the file's name and naming what is wrong; no Node was built."""
    prefix, bin_dir = _installed(tmp_path, [], xacro=False)
    with pytest.raises(ValueError) as err:
        _run_launch('fleet.launch.py', monkeypatch, [prefix], bin_dir, description='false',
                    robots=robots, initial_poses=poses)
    message = str(err.value)
    assert '\n' not in message and message.startswith('fleet.launch.py: '), message
    for word in words:
        assert word in message, message
    assert not [r for r in _MADE if type(r).__name__ == 'Node']


# -- nav2.launch.py: Nav2's launch files included with the arguments they declare ----------------
#
# Nav2 is not installed here (nor on PyPI). Its launch files are stood in for by stubs in a fake
# nav2_bringup share folder that declare exactly the arguments of the real ones, copied from
# navigation2's nav2_bringup/launch/navigation_launch.py and localization_launch.py (read at
# commits 040c585f413732050296070d99db0d9ea362dc14 and 029fab76f61aefe1f7774980339211e159424f7b,
# the same eight and nine DeclareLaunchArgument names as on branch jazzy). Each stub is loaded
# as launch's PythonLaunchDescriptionSource loads a file (its generate_launch_description()), and
# its declared arguments are read from the description, as launch's get_launch_arguments() does.

#: navigation_launch.py's DeclareLaunchArgument names, in its order.
NAVIGATION_ARGUMENTS = ('namespace', 'use_sim_time', 'params_file', 'autostart',
                        'use_composition', 'container_name', 'use_respawn', 'log_level')
#: localization_launch.py's DeclareLaunchArgument names, in its order.
LOCALIZATION_ARGUMENTS = ('namespace', 'map', 'use_sim_time', 'params_file', 'autostart',
                          'use_composition', 'container_name', 'use_respawn', 'log_level')
#: Every executable nav2.launch.py may ask for: (package, executable).
NAV2_EXECUTABLES = (('nav2_controller', 'controller_server'),
                    ('nav2_lifecycle_manager', 'lifecycle_manager'),
                    ('nav2_map_server', 'map_server'), ('nav2_amcl', 'amcl'),
                    ('robot_localization', 'ekf_node'),
                    ('robot_state_publisher', 'robot_state_publisher'), ('rviz2', 'rviz2'))

_STUB = '''"""Stub of nav2_bringup's {name}: the arguments the real one declares, and nothing."""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(n, default_value='') for n in {names!r}])
'''


#: nav2_bringup's two RViz views, cut to one display of each kind of topic they name (navigation2
#: nav2_bringup/rviz/nav2_default_view.rviz: absolute topics; nav2_namespaced_view.rviz: the
#: same under ``<robot_namespace>``, which its rviz_launch.py replaces with the namespace).
_RVIZ_VIEW = """Visualization Manager:
  Displays:
    - Class: rviz_default_plugins/RobotModel
      Description Topic:
        Value: {ns}/robot_description
    - Class: rviz_default_plugins/LaserScan
      Topic:
        Value: {ns}/scan
    - Class: rviz_default_plugins/Map
      Topic:
        Value: {ns}/map
    - Class: rviz_common/Group
      Displays:
        - Class: rviz_default_plugins/Map
          Topic:
            Value: {ns}/global_costmap/costmap
        - Class: rviz_default_plugins/Path
          Topic:
            Value: {ns}/plan
  Tools:
    - Class: rviz_default_plugins/SetInitialPose
      Topic:
        Value: {ns}/initialpose
"""


def _nav2_installed(root: Path, missing: Sequence[str] = ()) -> Tuple[Path, Path]:
    """
    Make an install prefix: nav2_bringup (stub launch files), every executable but ``missing``.

    ``missing`` names executables, or ``nav2_bringup`` for the whole share folder.
    """
    prefix, bin_dir = _installed(root, [], xacro='xacro' not in missing)
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    for package, executable in NAV2_EXECUTABLES:
        if executable in missing:
            continue
        (index / package).touch()
        exe = prefix / 'lib' / package / executable
        exe.parent.mkdir(parents=True, exist_ok=True)
        exe.write_text('#!/bin/sh\n')
        exe.chmod(0o755)
    if 'nav2_bringup' not in missing:
        (index / 'nav2_bringup').touch()
        launch_dir = prefix / 'share' / 'nav2_bringup' / 'launch'
        launch_dir.mkdir(parents=True)
        for name, names in (('navigation_launch.py', NAVIGATION_ARGUMENTS),
                            ('localization_launch.py', LOCALIZATION_ARGUMENTS)):
            (launch_dir / name).write_text(_STUB.format(name=name, names=names))
        rviz_dir = launch_dir.parent / 'rviz'
        rviz_dir.mkdir()
        (rviz_dir / 'nav2_default_view.rviz').write_text(_RVIZ_VIEW.format(ns=''))
        (rviz_dir / 'nav2_namespaced_view.rviz').write_text(
            _RVIZ_VIEW.format(ns='<robot_namespace>'))
    return prefix, bin_dir


def _walk(actions: list, namespace: str = '', remaps: tuple = (),
          parameters: tuple = ()) -> List[_Recorded]:
    """Nodes and included launch files with the namespace, remaps, SetParameters of their scope."""
    out = []
    for action in actions:
        kind = type(action).__name__
        if kind == 'PushRosNamespace':
            pushed = action.args[0]
            namespace = pushed if pushed.startswith('/') else namespace + '/' + pushed
            namespace = namespace.rstrip('/')
        elif kind == 'SetRemap':
            remaps = remaps + ((action.kwargs['src'], action.kwargs['dst']),)
        elif kind == 'SetParameter':
            parameters = parameters + ((action.kwargs['name'], action.kwargs['value']),)
        elif kind == 'GroupAction':
            out += _walk(action.args[0], namespace, remaps, parameters)
        elif kind in ('Node', 'IncludeLaunchDescription'):
            action.namespace = namespace or '/'
            action.remaps = dict(remaps)
            action.parameters = dict(parameters)
            out.append(action)
    return out


def _declared_by(path: str, monkeypatch: pytest.MonkeyPatch) -> List[str]:
    """Load a launch file as launch does and return the names its description declares."""
    import importlib.util

    spec = importlib.util.spec_from_file_location('included_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return [e.args[0] for e in module.generate_launch_description().args[0]
            if type(e).__name__ == 'DeclareLaunchArgument']


def _nav2_launch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                 **arguments: str) -> Tuple[List[_Recorded], Dict[str, List[_Recorded]], Path]:
    """Run nav2.launch.py; return its nodes by executable, its includes by file, the prefix."""
    import tempfile

    prefix, bin_dir = _nav2_installed(tmp_path)
    monkeypatch.chdir(REPO)
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))  # RViz's namespaced views
    _MADE.clear()
    _fake_launch(monkeypatch)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(bin_dir))
    actions = _setup('nav2.launch.py', arguments)
    nodes = [a for a in actions if type(a).__name__ == 'Node']
    includes: Dict[str, List[_Recorded]] = {}
    for include in (a for a in actions if type(a).__name__ == 'IncludeLaunchDescription'):
        (source,) = include.args
        assert type(source).__name__ == 'PythonLaunchDescriptionSource'
        include.path = source.args[0]
        include.arguments = dict(include.kwargs['launch_arguments'])
        includes.setdefault(Path(include.path).name, []).append(include)
    return nodes, includes, prefix


def _setup(name: str, arguments: Dict[str, str]) -> list:
    """Run the file's description and its launch_setup; return what it built."""
    import importlib.util

    spec = importlib.util.spec_from_file_location('nav2_launch', REPO / 'launch' / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    entities = module.generate_launch_description().args[0]
    declared = {e.args[0]: e for e in entities if type(e).__name__ == 'DeclareLaunchArgument'}
    for key, value in arguments.items():
        choices = declared[key].kwargs.get('choices')
        assert choices is None or value in choices, (key, value, choices)
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    context = _Context({**{k: d.kwargs['default_value'] for k, d in declared.items()},
                        **arguments})
    (group,) = opaque.kwargs['function'](context)
    return _walk(group.args[0])


def _base_params(node: _Recorded) -> dict:
    merged = {}
    for p in node.kwargs['parameters']:
        if isinstance(p, dict):
            merged.update(p)
    return merged


def test_nav2_launch_is_shipped_and_its_stubs_declare_what_nav2s_files_declare(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The stub files of the fake nav2_bringup declare the real files' arguments."""
    assert 'nav2.launch.py' in LAUNCH_FILES
    prefix, _ = _nav2_installed(tmp_path)
    _fake_launch(monkeypatch)
    launch_dir = prefix / 'share' / 'nav2_bringup' / 'launch'
    assert _declared_by(str(launch_dir / 'navigation_launch.py'), monkeypatch) \
        == list(NAVIGATION_ARGUMENTS)
    assert _declared_by(str(launch_dir / 'localization_launch.py'), monkeypatch) \
        == list(LOCALIZATION_ARGUMENTS)


@pytest.mark.parametrize('arguments', [
    {}, {'localization': 'amcl'}, {'namespace': 'robot1', 'use_sim_time': 'true'},
    {'robots': 'robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: 3.0, y: 1.0, yaw: 1.57}'},
    {'robots': '[a, b, c]', 'localization': 'amcl', 'namespace': 'site'},
])
def test_nav2_launch_passes_nav2s_files_the_arguments_they_declare(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: dict) -> None:
    """
    Every include is a nav2_bringup file, given only arguments it declares, and the ones it needs.

    navigation_launch.py always; localization_launch.py with localization:=amcl (its map the
    map:= file). params_file is config/nav2_params.yaml; the namespace passed is the one pushed
    around the include (nav2_bringup's bringup_launch.py: PushROSNamespace(namespace) and
    namespace:= for RewrittenYaml's root_key), and /tf, /tf_static are remapped to tf,
    tf_static in it, as navigation2's cloned_multi_tb3_simulation_launch.py lays robots out.
    """
    nodes, includes, prefix = _nav2_launch(tmp_path, monkeypatch, **arguments)
    bringup = prefix / 'share' / 'nav2_bringup' / 'launch'
    amcl = arguments.get('localization') == 'amcl'
    robots = {'': [''], '[a, b, c]': ['a', 'b', 'c']}.get(arguments.get('robots', ''),
                                                          ['robot1', 'robot2'])
    top = arguments.get('namespace', '')
    spaces = ['/'.join(p for p in (top, r) if p) for r in robots]
    assert set(includes) == ({'navigation_launch.py', 'localization_launch.py'} if amcl
                             else {'navigation_launch.py'})
    for name, declared in (('navigation_launch.py', NAVIGATION_ARGUMENTS),
                           ('localization_launch.py', LOCALIZATION_ARGUMENTS)):
        for include in includes.get(name, []):
            assert include.path == str(bringup / name)
            assert set(include.arguments) <= set(_declared_by(include.path, monkeypatch))
            assert set(include.arguments) <= set(declared)
            assert {'namespace', 'use_sim_time', 'params_file', 'autostart'} \
                <= set(include.arguments)
            assert include.arguments['params_file'] == str(
                prefix / 'share' / 'diffdrive_ros' / 'config' / 'nav2_params.yaml')
            assert include.arguments['use_sim_time'] == arguments.get('use_sim_time', 'false')
            assert include.namespace == (include.arguments['namespace'] or '/')
            assert include.remaps['/tf'] == 'tf' and include.remaps['/tf_static'] == 'tf_static'
            if name == 'localization_launch.py':
                assert include.arguments['map'] == str(
                    prefix / 'share' / 'diffdrive_ros' / 'maps' / 'room.yaml')
        assert sorted(i.arguments['namespace'] for i in includes.get(name, [])) \
            == (sorted('/' + s if s else '' for s in spaces)
                if name == 'navigation_launch.py' or amcl else [])


def test_nav2_launch_one_robot_owns_map_and_map_to_odom_with_sim_localization(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """localization:=sim: base_node loads the map, enable_map_tf; Nav2's frame layout."""
    nodes, includes, prefix = _nav2_launch(tmp_path, monkeypatch)
    by_exe = {n.kwargs['executable']: n for n in nodes}
    assert set(by_exe) == {'base_node', 'robot_state_publisher'}
    base = _base_params(by_exe['base_node'])
    assert by_exe['base_node'].kwargs['parameters'][0] == str(
        prefix / 'share' / 'diffdrive_ros' / 'config' / 'base.yaml')
    assert base['map'] == str(prefix / 'share' / 'diffdrive_ros' / 'maps' / 'room.yaml')
    assert base['map_topic'] == ''
    assert base['enable_map_tf'] is True and base['publish_clock'] is False
    assert base['footprint_frame_id'] == 'base_footprint'
    assert base['tf_topic'] == 'tf' and base['tf_frame_prefix_enable'] is False
    assert all(n.remaps['/tf'] == 'tf' for n in nodes)


def test_nav2_launch_with_amcl_leaves_map_and_map_to_odom_to_nav2(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    localization:=amcl: map_server serves map, AMCL map -> odom; the base takes map_topic.

    So ``map`` has one publisher (map_server; with map_topic set the base publishes none, as
    nav2_decisions says) and ``map -> odom`` one (AMCL: enable_map_tf false).
    """
    nodes, includes, _ = _nav2_launch(tmp_path, monkeypatch, localization='amcl')
    (base_node,) = [n for n in nodes if n.kwargs['executable'] == 'base_node']
    base = _base_params(base_node)
    assert base['map_topic'] == 'map' and base['map'] == ''
    assert base['enable_map_tf'] is False
    (localization,) = includes['localization_launch.py']
    assert localization.namespace == base_node.namespace == '/'


def test_nav2_launch_use_sim_time_runs_everything_on_the_bases_clock(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """use_sim_time:=true: the base publishes /clock, the others follow it; namespace pushed."""
    nodes, includes, _ = _nav2_launch(tmp_path, monkeypatch, use_sim_time='true',
                                      namespace='robot1', rviz='true')
    by_exe = {n.kwargs['executable']: n for n in nodes}
    assert {n.namespace for n in nodes} == {'/robot1'}
    assert _base_params(by_exe['base_node'])['publish_clock'] is True
    assert 'use_sim_time' not in _base_params(by_exe['base_node'])
    for exe in ('robot_state_publisher', 'rviz2'):
        assert {'use_sim_time': True} in by_exe[exe].kwargs['parameters']
    view = Path(by_exe['rviz2'].kwargs['arguments'][1]).read_text()  # the namespaced view's
    assert '/robot1/scan' in view and '<robot_namespace>' not in view


@pytest.mark.parametrize('localization', ['sim', 'amcl'])
def test_nav2_launch_robots_start_one_fleet_and_one_nav2_per_robot(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, localization: str) -> None:
    """
    robots:= in Nav2's form: one fleet_node (tf_topic: tf, unprefixed frames), a Nav2 each.

    sim: each robot's Nav2 reads the fleet's one map (remapped to it); amcl: each robot's
    map_server serves <robot>/map and the fleet keeps its file for the shared world, with no
    map -> odom of its own.
    """
    nodes, includes, prefix = _nav2_launch(
        tmp_path, monkeypatch, localization=localization, description='false',
        robots='robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: 3.0, y: 1.0, yaw: 1.57}')
    (fleet,) = nodes
    assert fleet.kwargs['executable'] == 'fleet_node' and fleet.namespace == '/'
    params = _base_params(fleet)
    assert params['robots'] == ['robot1', 'robot2']
    assert params['initial_poses'] == [1.0, 1.0, 0.0, 3.0, 1.0, 1.57]
    assert params['tf_topic'] == 'tf' and params['tf_frame_prefix_enable'] is False
    assert params['footprint_frame_id'] == 'base_footprint'
    assert params['map'] == str(prefix / 'share' / 'diffdrive_ros' / 'maps' / 'room.yaml')
    assert params['enable_map_tf'] is (localization == 'sim')
    navigation = includes['navigation_launch.py']
    assert [i.namespace for i in navigation] == ['/robot1', '/robot2']
    for include in navigation:
        assert include.remaps.get(include.namespace + '/map') == \
            ('/map' if localization == 'sim' else None)
    # with amcl, each robot's AMCL starts at the pose the fleet gives that robot
    for include, pose in zip(includes.get('localization_launch.py', []),
                             ([1.0, 1.0, 0.0], [3.0, 1.0, 1.57])):
        assert include.parameters == {'set_initial_pose': True, 'initial_pose.x': pose[0],
                                      'initial_pose.y': pose[1], 'initial_pose.yaw': pose[2]}
    assert len(includes.get('localization_launch.py', [])) == (2 if localization == 'amcl' else 0)
    assert all(include.parameters == {} for include in navigation)
    _MADE.clear()
    nodes, _, _ = _nav2_launch(tmp_path / 'rviz', monkeypatch, localization=localization,
                               description='false', rviz='true', robots='[a, b]')
    viewers = [n for n in nodes if n.kwargs['executable'] == 'rviz2']
    assert [n.namespace for n in viewers] == ['/a', '/b']
    for viewer in viewers:
        remaps = dict(viewer.kwargs['remappings'])
        own = viewer.namespace + '/map'  # the namespaced view's map
        assert remaps[own] == ('/map' if localization == 'sim' else own)
        assert remaps['/initialpose'] == 'initialpose' and viewer.remaps['/tf'] == 'tf'


@pytest.mark.parametrize('arguments, missing, words', [
    ({}, ['nav2_bringup'], ['nav2_bringup is not installed', 'install ros-jazzy-nav2-bringup']),
    ({}, ['controller_server'], ['controller_server is not installed',
                                 'install ros-jazzy-navigation2']),
    ({'localization': 'amcl'}, ['amcl'], ['amcl is not installed', 'localization:=sim']),
    ({'rviz': 'true'}, ['rviz2'], ['rviz2 is not installed', 'rviz:=false']),
    ({'ekf': 'true'}, ['ekf_node'], ['ekf_node is not installed', 'ekf:=false',
                                     'ros-jazzy-robot-localization']),
    ({}, ['robot_state_publisher'], ['robot_state_publisher', 'description:=false']),
])
def test_nav2_launch_without_nav2_refuses_before_anything(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: dict, missing: list,
        words: list) -> None:
    """One line naming the missing package; no Node built and no Nav2 file included."""
    from diffdrive_ros.tools.executables import MissingExecutable

    prefix, bin_dir = _nav2_installed(tmp_path, missing)
    _MADE.clear()
    _fake_launch(monkeypatch)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(bin_dir))
    with pytest.raises(MissingExecutable) as err:
        _setup('nav2.launch.py', arguments)
    message = str(err.value)
    assert '\n' not in message and message.startswith('nav2.launch.py: nothing started: ')
    for word in words:
        assert word in message, message
    assert not [r for r in _MADE
                if type(r).__name__ in ('Node', 'IncludeLaunchDescription')]


def test_nav2_launch_refuses_bad_robots_before_anything(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A robots:= entry that is neither form is one line; nothing built."""
    with pytest.raises(ValueError) as err:
        _nav2_launch(tmp_path, monkeypatch, robots='robot1={x: 1.0, q: 2}')
    message = str(err.value)
    assert '\n' not in message and message.startswith('nav2.launch.py: robots:= ')
    assert not [r for r in _MADE if type(r).__name__ in ('Node', 'IncludeLaunchDescription')]


def test_nav2_launch_ekf_gives_odom_to_base_footprint_to_robot_localization(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    ekf:=true: ekf_node with config/ekf.yaml in the robot's scope; the base's transform off.

    robot_localization publishes odom -> base_footprint from odom and imu, so the base turns
    its own off (enable_odom_tf: false) and its IMU on (imu.rate), as nav2_decisions names them.
    """
    nodes, _, prefix = _nav2_launch(tmp_path, monkeypatch, ekf='true', namespace='robot1')
    by_exe = {n.kwargs['executable']: n for n in nodes}
    ekf = by_exe['ekf_node']
    assert ekf.kwargs['parameters'][0] == str(
        prefix / 'share' / 'diffdrive_ros' / 'config' / 'ekf.yaml')
    assert ekf.namespace == '/robot1' and ekf.remaps['/tf'] == 'tf'
    # the file's own base_link_frame is base_link (the default layout); in Nav2's it is the
    # footprint, else base_link would get two parents (the EKF's odom and base_footprint)
    assert {'base_link_frame': 'base_footprint'} in ekf.kwargs['parameters'][1:]
    base = _base_params(by_exe['base_node'])
    assert base['enable_odom_tf'] is False and base['imu.rate'] > 0.0
    nodes, _, _ = _nav2_launch(tmp_path / 'no_ekf', monkeypatch)
    base = _base_params(next(n for n in nodes if n.kwargs['executable'] == 'base_node'))
    assert 'enable_odom_tf' not in base and 'imu.rate' not in base


def _rcl_name(name: str, namespace: str) -> str:
    """Expand a topic name for a node in ``namespace`` as rcl does (no ``~``, no ``{}``)."""
    return name if name.startswith('/') else namespace.rstrip('/') + '/' + name


def _rcl_remap(name: str, namespace: str, remaps: Dict[str, str]) -> str:
    """
    Return the topic a node in ``namespace`` subscribes for ``name``, after its scope's remaps.

    As rcl's remap.c does it: both sides of each rule are expanded in the node's namespace, the
    first rule whose expanded left side equals the expanded name wins.
    """
    full = _rcl_name(name, namespace)
    for src, dst in remaps.items():
        if _rcl_name(src, namespace) == full:
            return _rcl_name(dst, namespace)
    return full


#: Launch arguments that put Nav2 in each namespace layout: root, a robot's, a fleet's.
LAYOUTS = [
    {}, {'namespace': 'robot1'}, {'localization': 'amcl', 'namespace': 'robot1'},
    {'robots': 'robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: 3.0, y: 1.0, yaw: 1.57}'},
    {'robots': '[a, b]', 'namespace': 'site'},
    {'robots': '[a, b]', 'localization': 'amcl'},
]


def _robot_navigations(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                       arguments: dict) -> Iterator[Tuple[_Recorded, str, str, str]]:
    """
    Yield each robot's navigation include, its namespace, its base's scan and its map topic.

    The scan: ``robot_name(robot, 'scan')`` in the simulator's namespace; the map: the base's
    own (one robot) or the fleet's one map with ``localization:=sim``, the robot's map_server's
    (``map`` in the include's namespace) with ``amcl``.
    """
    nodes, includes, _ = _nav2_launch(tmp_path, monkeypatch, **arguments)
    (sim,) = [n for n in nodes if n.kwargs['executable'] in ('base_node', 'fleet_node')]
    robots = _base_params(sim).get('robots', [''])
    amcl = arguments.get('localization') == 'amcl'
    navigation = includes['navigation_launch.py']
    assert len(navigation) == len(robots)
    for robot, include in zip(robots, navigation):
        ns = include.arguments['namespace'] or ''
        scan = _rcl_name('/'.join(p for p in (robot, 'scan') if p), sim.namespace)
        yield include, ns, scan, _rcl_name('map', (ns or '/') if amcl else sim.namespace)


def _costmaps() -> Iterator[Tuple[str, Dict[str, Any]]]:
    """Yield each costmap's name and its ros__parameters in config/nav2_params.yaml."""
    # the params_file every include is given (the installed copy of this file)
    params = yaml.safe_load((REPO / 'config' / 'nav2_params.yaml').read_text())
    for costmap in ('local_costmap', 'global_costmap'):
        yield costmap, params[costmap][costmap]['ros__parameters']


@pytest.mark.parametrize('arguments', LAYOUTS)
def test_nav2_launch_global_costmap_reads_the_map_its_owner_publishes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: dict) -> None:
    """
    The static layer's map topic, after the remaps in scope, is the map owner's topic.

    As Nav2 Jazzy resolves it: a costmap is a node in ``<ns>/<costmap>`` (nav2_costmap_2d
    src/costmap_2d_ros.cpp: ``__ns:=`` parent namespace + name) whose static layer reads
    ``map_topic``, by default the absolute ``<ns>/map`` (built there from the parent
    namespace); the remaps of the include's scope then apply as rcl applies them. Before: a
    fleet's remap ``map:=/map`` was relative, so rcl matched it against
    ``<ns>/global_costmap/map`` and the costmap still read ``<ns>/map``, which nobody publishes
    with ``localization:=sim``.
    """
    for include, ns, _, map_topic in _robot_navigations(tmp_path, monkeypatch, arguments):
        for costmap, body in _costmaps():
            for plugin in body['plugins']:
                if body[plugin]['plugin'] == 'nav2_costmap_2d::StaticLayer':
                    assert _rcl_remap(ns + '/map', ns + '/' + costmap, include.remaps) \
                        == map_topic, (costmap, include.remaps)


@pytest.mark.parametrize('arguments', LAYOUTS)
def test_nav2_launch_costmaps_amcl_and_collision_monitor_read_the_bases_scan(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: dict) -> None:
    """
    Every observation source, AMCL's scan_topic and the collision monitor's scan: the base's.

    As Nav2 Jazzy resolves them: an observation source's ``topic`` in the costmap's own
    namespace ``<ns>/<costmap>`` (a relative ``scan`` is ``<ns>/local_costmap/scan``:
    navigation2 issue #5745, ros-jazzy-navigation2 1.3.10), AMCL's and the collision
    monitor's in the robot's namespace; then the remaps of the include's scope. Before: the
    file's relative ``scan`` gave ``<ns>/local_costmap/scan`` and ``<ns>/global_costmap/scan``,
    so neither costmap saw the laser, for one robot as for a fleet.
    """
    params = yaml.safe_load((REPO / 'config' / 'nav2_params.yaml').read_text())
    for include, ns, scan, _ in _robot_navigations(tmp_path, monkeypatch, arguments):
        for costmap, body in _costmaps():
            for plugin in body['plugins']:
                for source in str(body[plugin].get('observation_sources', '')).split():
                    topic = body[plugin][source]['topic']
                    assert _rcl_remap(topic, ns + '/' + costmap, include.remaps) == scan, \
                        (costmap, plugin, source, include.remaps)
        for node, topic in (('amcl', params['amcl']['ros__parameters']['scan_topic']),
                            ('collision_monitor', params['collision_monitor']
                             ['ros__parameters']['scan']['topic'])):
            assert _rcl_remap(topic, ns or '/', include.remaps) == scan, node


def _view_topics(tree: Any) -> Iterator[str]:
    """Yield every topic an RViz config names (each ``Topic`` / ``Description Topic`` value)."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            if key in ('Topic', 'Description Topic') and isinstance(value, dict):
                yield value['Value']
            else:
                yield from _view_topics(value)
    elif isinstance(tree, list):
        for item in tree:
            yield from _view_topics(item)


@pytest.mark.parametrize('arguments', LAYOUTS)
def test_nav2_launch_rviz_shows_its_robots_topics(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: dict) -> None:
    """
    Every topic of each robot's RViz view, after its remaps, is that robot's (its map the owner's).

    As Nav2's own multi-robot bringups do it (nav2_bringup launch/rviz_launch.py with
    ``use_namespace``; cloned_multi_tb3_simulation_launch.py's ``nav2_namespaced_view.rviz``):
    in a namespace, the namespaced view with ``<robot_namespace>`` replaced. Before: every RViz
    got ``nav2_default_view.rviz``, whose topics are absolute (``/scan``, ``/plan``,
    ``/global_costmap/costmap``, ``/robot_description``), so a robot's RViz under ``/robot1``
    showed the root's topics, which nothing publishes, and only the remapped map.
    """
    arguments = {**arguments, 'rviz': 'true'}
    navigations = list(_robot_navigations(tmp_path, monkeypatch, arguments))
    viewers = [a for a in _MADE if type(a).__name__ == 'Node'
               and a.kwargs['executable'] == 'rviz2']
    assert len(viewers) == len(navigations)
    for viewer, (_, ns, _, map_topic) in zip(viewers, navigations):
        assert viewer.namespace == (ns or '/')
        args = viewer.kwargs['arguments']
        config = yaml.safe_load(Path(args[args.index('-d') + 1]).read_text())
        remaps = {**viewer.remaps, **dict(viewer.kwargs.get('remappings', []))}
        topics = list(_view_topics(config))
        # the same displays in the root's view: /scan, /plan... (the template's order)
        wanted = list(_view_topics(yaml.safe_load(_RVIZ_VIEW.format(ns=''))))
        assert len(topics) == len(wanted) == 6
        for topic, root in zip(topics, wanted):
            got = _rcl_remap(topic, viewer.namespace, remaps)
            assert got == (map_topic if root == '/map' else ns + root), (topic, remaps)


def test_nav2_launch_without_the_namespaced_view_refuses_in_one_line(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A nav2_bringup without nav2_namespaced_view.rviz: one line naming it, not a traceback."""
    import tempfile

    prefix, bin_dir = _nav2_installed(tmp_path)
    (prefix / 'share' / 'nav2_bringup' / 'rviz' / 'nav2_namespaced_view.rviz').unlink()
    monkeypatch.chdir(REPO)
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))
    _fake_launch(monkeypatch)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(bin_dir))
    with pytest.raises(ValueError) as err:
        _setup('nav2.launch.py', {'namespace': 'robot1', 'rviz': 'true'})
    message = str(err.value)
    assert '\n' not in message and message.startswith('nav2.launch.py: nothing started: ')
    assert 'nav2_namespaced_view.rviz' in message and 'rviz:=false' in message


@pytest.mark.parametrize('localization, given', [('amcl', {'map': 'maps/warehouse.yaml'}),
                                                 ('sim', {'map_topic': '/other_map'})])
def test_nav2_launch_decides_the_bases_map_source_whatever_params_file_says(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, localization: str,
        given: dict) -> None:
    """
    The base gets exactly one of map and map_topic, the mode's, over a params_file's own.

    The parameters as base_node ends up with them: the file first, then the launch's dicts
    (launch_ros passes them in order, a later one wins). Before: a params_file with ``map``
    and ``localization:=amcl`` (or one with ``map_topic`` and ``sim``) gave the base both, which
    it refuses (exit 2: map and map_topic both set), so nothing drove.
    """
    params_file = tmp_path / 'mine.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': given}}))
    nodes, _, _ = _nav2_launch(tmp_path / 'prefix', monkeypatch, localization=localization,
                               params_file=str(params_file))
    (base_node,) = [n for n in nodes if n.kwargs['executable'] == 'base_node']
    values: Dict[str, Any] = {}
    for p in base_node.kwargs['parameters']:
        values.update(yaml.safe_load(Path(p).read_text())['/**']['ros__parameters']
                      if isinstance(p, str) else p)
    if localization == 'amcl':
        assert values['map_topic'] == 'map' and not values.get('map')
    else:
        assert values['map'].endswith('room.yaml') and not values.get('map_topic')
