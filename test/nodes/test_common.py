"""Tests of diffdrive_ros.nodes.common: descriptors from specs, validation, main."""

import math
from pathlib import Path
import signal
import subprocess
import sys
import time

from diffdrive_ros.nodes import common
from diffdrive_ros.nodes.common import make_descriptor, SpecNode
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import ParameterError, ParamSpec, spec_map
from helpers import read_stderr_until, ros_env, spin_until
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

SPECS = (
    ParamSpec('gain', 1.0, 'A gain.', low=0.0, high=5.0),
    ParamSpec('limit', float('nan'), 'An optional limit.', low=0.0, allow_nan=True),
    ParamSpec('count', 3, 'A count.', low=1, high=10),
    ParamSpec('mode', 'a', 'A mode.', choices=('a', 'b')),
    ParamSpec('rate', 10.0, 'A fixed rate.', low=1.0, high=100.0, read_only=True),
    ParamSpec('pose', [0.0, 0.0, 0.0], 'A pose.', length=3),
    ParamSpec('low', 0.0, 'Lower end.'),
    ParamSpec('high', 1.0, 'Upper end.'),
)


class RecordingNode(SpecNode):
    """A SpecNode that records its hook calls and requires low < high."""

    def __init__(self, **kwargs: object) -> None:
        """Create the node with SPECS."""
        self.changes = []
        super().__init__('recording', SPECS, **kwargs)

    def check_parameters(self, values: dict) -> None:
        """Refuse low >= high."""
        if values['low'] >= values['high']:
            raise ParameterError('low', values['low'], f'must be below high ({values["high"]})')

    def on_parameters_changed(self, changed: dict) -> None:
        """Record the change."""
        self.changes.append(dict(changed))


def _reason(name: str, value: object) -> str:
    """Return the text ParamSpec.validate gives for a refused value."""
    with pytest.raises(ParameterError) as info:
        spec_map(SPECS)[name].validate(value)
    return str(info.value)


def test_descriptor_ranges_follow_the_spec() -> None:
    """Bounded floats get a FloatingPointRange, ints an IntegerRange, NaN-able ones none."""
    by_name = spec_map(SPECS)
    gain = make_descriptor(by_name['gain'])
    assert gain.description.startswith('A gain.')
    assert gain.additional_constraints == '[0, 5]'
    assert len(gain.floating_point_range) == 1
    assert (gain.floating_point_range[0].from_value, gain.floating_point_range[0].to_value) \
        == (0.0, 5.0)
    assert not gain.read_only
    limit = make_descriptor(by_name['limit'])
    assert len(limit.floating_point_range) == 0  # a range would refuse NaN ("unset")
    assert 'NaN' in limit.additional_constraints
    count = make_descriptor(by_name['count'])
    assert (count.integer_range[0].from_value, count.integer_range[0].to_value) == (1, 10)
    assert make_descriptor(by_name['rate']).read_only
    assert make_descriptor(by_name['mode']).additional_constraints == 'one of a, b'


def test_every_base_param_gets_a_descriptor() -> None:
    """Each base parameter's descriptor carries its range text and read-only flag."""
    for spec in BASE_PARAMS:
        descriptor = make_descriptor(spec)
        assert descriptor.additional_constraints == spec.range_text()
        assert descriptor.read_only == spec.read_only


@pytest.mark.ros
def test_declares_defaults_and_overrides(context: object) -> None:
    """Defaults and overrides land in params; an int for a float parameter is converted."""
    node = RecordingNode(context=context, parameter_overrides=[
        Parameter('gain', value=2), Parameter('pose', value=[1, 2, 3]),
        Parameter('mode', value='b')])
    try:
        assert node.params['gain'] == 2.0 and isinstance(node.params['gain'], float)
        assert node.get_parameter('gain').type_ == Parameter.Type.DOUBLE
        assert node.params['pose'] == [1.0, 2.0, 3.0]
        assert node.params['mode'] == 'b'
        assert math.isnan(node.params['limit'])
        assert node.params['count'] == 3
        assert node.describe_parameter('gain').floating_point_range[0].to_value == 5.0
        assert node.changes == []  # the post-set hook is not called for declarations
    finally:
        node.destroy_node()


@pytest.mark.ros
@pytest.mark.parametrize('name, value, words', [
    ('gain', -1.0, ['gain', '-1.0', '[0, 5]']),
    ('gain', 'fast', ['gain', 'fast', 'float']),
    ('mode', 'c', ['mode', "'c'", 'one of a, b']),
    ('count', 11, ['count', '11', '[1, 10]']),
    ('count', 2.5, ['count', '2.5', 'int']),
    ('pose', [1.0, 2.0], ['pose', '3 values']),
    ('limit', -1.0, ['limit', '-1.0', 'NaN']),
])
def test_bad_override_raises_one_clear_error(context: object, name: str, value: object,
                                             words: list) -> None:
    """A bad override raises ParameterError naming the parameter, the value and the range."""
    with pytest.raises(ParameterError) as info:
        RecordingNode(context=context, parameter_overrides=[Parameter(name, value=value)])
    text = str(info.value)
    assert '\n' not in text
    for word in words:
        assert word in text


@pytest.mark.ros
def test_cross_check_refuses_bad_combination_at_start(context: object) -> None:
    """check_parameters runs on the complete set of overrides."""
    with pytest.raises(ParameterError, match='must be below high'):
        RecordingNode(context=context, parameter_overrides=[Parameter('low', value=2.0)])


@pytest.mark.ros
def test_run_time_refusal_has_the_spec_reason(context: object) -> None:
    """set_parameters refuses with the text of ParamSpec.validate; the value stays."""
    node = RecordingNode(context=context)
    try:
        result, = node.set_parameters([Parameter('gain', value=7.0)])
        assert not result.successful
        assert result.reason == _reason('gain', 7.0)
        assert node.get_parameter('gain').value == 1.0 and node.params['gain'] == 1.0
        result = node.set_parameters_atomically([Parameter('mode', value='z')])
        assert result.reason == _reason('mode', 'z')
        result, = node.set_parameters([Parameter('high', value=-1.0)])
        assert not result.successful and 'must be below high' in result.reason
        result, = node.set_parameters([Parameter('rate', value=20.0)])
        assert not result.successful and 'read-only' in result.reason
        assert node.changes == []
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_run_time_change_is_converted_stored_and_applied(context: object) -> None:
    """An accepted change updates params and reaches on_parameters_changed, typed."""
    node = RecordingNode(context=context)
    try:
        result, = node.set_parameters([Parameter('gain', value=3)])
        assert result.successful
        assert node.get_parameter('gain').value == 3.0
        assert node.changes == [{'gain': 3.0}]
        assert isinstance(node.params['gain'], float)
        result = node.set_parameters_atomically([Parameter('low', value=0.5),
                                                 Parameter('limit', value=float('nan'))])
        assert result.successful
        assert node.changes[-1]['low'] == 0.5 and math.isnan(node.changes[-1]['limit'])
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_refusal_reaches_a_remote_client(context: object, executor: object) -> None:
    """The ~/set_parameters service (what ros2 param set uses) returns the same reason."""
    node = RecordingNode(context=context)
    client_node = rclpy.create_node('param_client', context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        client = AsyncParameterClient(client_node, 'recording')
        assert spin_until(executor, lambda: client.services_are_ready(), timeout=10.0)
        future = client.set_parameters([Parameter('gain', value=-2.0)])
        assert spin_until(executor, future.done, timeout=10.0)
        result, = future.result().results
        assert not result.successful
        assert result.reason == _reason('gain', -2.0)
    finally:
        client_node.destroy_node()
        node.destroy_node()


@pytest.mark.ros
def test_run_node_bad_parameter_exits_2_with_one_line(capsys: pytest.CaptureFixture) -> None:
    """A ParameterError from the factory gives code 2 and one line on stderr."""
    def factory() -> None:
        raise ParameterError('wheel_radius', -0.1, 'must be [0.001, 10]')

    code = common.run_node(factory, ['prog'], prog='prog')
    err = capsys.readouterr().err
    assert code == 2
    assert err == "prog: parameter 'wheel_radius' = -0.1 is invalid: must be [0.001, 10]\n"


@pytest.mark.ros
def test_run_node_returns_0_after_shutdown() -> None:
    """A node whose context is shut down from a callback ends the spin quietly with code 0."""
    created = []

    def factory() -> rclpy.node.Node:
        node = rclpy.create_node('short_lived')
        node.create_timer(0.01, lambda: rclpy.try_shutdown())
        created.append(node)
        return node

    assert common.run_node(factory, ['prog']) == 0
    assert created and not rclpy.ok()


@pytest.mark.ros
def test_unknown_overrides_are_reported(context: object) -> None:
    """A misspelt name in the overrides is listed (rclpy itself would drop it silently)."""
    from rclpy.parameter import Parameter

    node = SpecNode('typo_node', BASE_PARAMS, context=context, parameter_overrides=[
        Parameter('wheel_radious', value=0.1), Parameter('wheel_radius', value=0.1)])
    try:
        assert node.unknown_overrides() == ['wheel_radious']
        assert node.params['wheel_radius'] == 0.1
    finally:
        node.destroy_node()


@pytest.mark.slow
@pytest.mark.parametrize('module', ['base_node', 'fleet_node', 'trajectory_node'])
def test_signals_all_through_shutdown_still_exit_0(module: str) -> None:
    """
    SIGINT every 10 ms from "ready" until the process is gone: code 0, no traceback.

    main_exit keeps run_node's noting handlers until the process exits; restored, the default
    handler turned a signal landing after the spin into a KeyboardInterrupt (code -2).
    """
    proc = subprocess.Popen([sys.executable, '-m', f'diffdrive_ros.nodes.{module}'],
                            env=ros_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        read_stderr_until(proc, 'ready', timeout=60)
        for _ in range(3000):  # a hang guard: 30 s of signals
            if proc.poll() is not None:
                break
            proc.send_signal(signal.SIGINT)
            time.sleep(0.01)  # spacing the signals, not waiting for a condition
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err, err


@pytest.mark.slow
@pytest.mark.parametrize('text,words', [
    ('{\n', "is not valid YAML (expected the node content, but found '<stream end>' at line 2"),
    ('a: b: c\n', 'is not valid YAML (mapping values are not allowed here at line 1, column 5)'),
    ('base_node:\n  wheel_radius: 0.1\n', "entry 'base_node/wheel_radius' has a value but no "
     'ros__parameters'),
    ('base_node:\n  ros__parameters:\n    wheel_radius: [1, 2.5]\n',
     "parameter 'wheel_radius' is not a list of values of one type"),
    ('base_node:\n  ros__parameters:\n    wheel_radius:\n', "parameter 'wheel_radius' has no "
     'value'),
])
def test_a_params_file_rcl_cannot_parse_is_one_line_naming_it(tmp_path: object, text: str,
                                                              words: str) -> None:
    """Read before rcl: one line naming the file and the problem, exit 2 (not parse.c's two)."""
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    proc = subprocess.run([str(Path(sys.executable).parent / 'base_node'), '--ros-args',
                           '--params-file', str(path)], env=ros_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'parse.c' not in proc.stderr, proc.stderr
    assert lines[0].startswith(f"base_node: parameter 'params-file' = '{path}' is invalid: ")
    assert words in lines[0]


def _entry_points() -> dict:
    """Return setup.py's console scripts: name to (module, function)."""
    import re

    setup = (Path(__file__).resolve().parents[2] / 'setup.py').read_text()
    return {name: (module, func) for name, module, func
            in re.findall(r"'(\w+) = (diffdrive_ros\.[\w.]+):(\w+)'", setup)}


def _console_script(tmp_path: Path, name: str) -> Path:
    """Write ``name``'s console script as setuptools writes it, from setup.py's entry point."""
    module, func = _entry_points()[name]
    path = tmp_path / name
    path.write_text(f'#!{sys.executable}\nimport sys\nfrom {module} import {func}\n'
                    f"if __name__ == '__main__':\n    sys.exit({func}())\n")
    path.chmod(0o755)
    return path


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize('script', ['base_node', 'fleet_node', 'wander_node',
                                    'trajectory_node', 'policy_node'])
def test_a_signal_while_the_modules_load_exits_quietly(tmp_path: Path, script: str,
                                                       sig: int) -> None:
    """
    SIGINT or SIGTERM while rclpy and numpy load: code 0, no traceback, as a later one.

    ``-X importtime`` prints a line as each import ends: the signal goes once numpy has loaded
    (the node's module imports it), while the rest of the node's modules are still loading.
    """
    proc = subprocess.Popen([sys.executable, '-X', 'importtime',
                             str(_console_script(tmp_path, script))], env=ros_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        seen = read_stderr_until(proc, ' numpy\n', timeout=60)
        proc.send_signal(sig)
        err = seen + proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert 'Traceback' not in err and 'ready' not in err, err[-2000:]


def test_every_node_executable_enters_through_the_console_module() -> None:
    """setup.py's node scripts are diffdrive_ros.nodes.console's, one per node module."""
    from diffdrive_ros.nodes import console

    nodes = {name: target for name, target in _entry_points().items()
             if target[0].startswith('diffdrive_ros.nodes')}
    assert set(nodes) == {'base_node', 'fleet_node', 'wander_node', 'trajectory_node',
                          'policy_node'}
    for name, (module, func) in nodes.items():
        assert (module, func) == ('diffdrive_ros.nodes.console', name)
        assert callable(getattr(console, func))
        assert (Path(common.__file__).parent / f'{name}.py').is_file()


@pytest.mark.slow
def test_a_program_named_like_a_node_keeps_its_ctrl_c(tmp_path: Path) -> None:
    """
    Importing the nodes installs no signal handler, whatever the program is called.

    A program of another package called ``base_node`` that imports ``diffdrive_ros.nodes``
    had SIGINT and SIGTERM only noted, in a list nobody read: it could not be stopped.
    """
    path = tmp_path / 'base_node'
    path.write_text(f'#!{sys.executable}\nimport sys\nimport time\n'
                    'import diffdrive_ros.nodes.common\n'
                    "sys.stderr.write('imported\\n')\n"
                    'time.sleep(120)\n')
    path.chmod(0o755)
    proc = subprocess.Popen([str(path)], env=ros_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        read_stderr_until(proc, 'imported', timeout=60)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGTERM


@pytest.mark.ros
@pytest.mark.parametrize('robot, shown', [('~', '/~'), ('bot{1}', '/bot{1}'),
                                          ('a\nb', '/a\\nb')])
def test_a_refused_robot_name_under_a_long_namespace_shows_the_robot(
        context: object, robot: str, shown: str) -> None:
    """The name ROS refuses keeps its end (the robot's part), escaped, on one line."""
    node = rclpy.create_node('fleet_node', namespace='/' + 'n' * 200, context=context)
    try:
        with pytest.raises(ParameterError) as err:
            common.check_robot_names(node, [robot])
    finally:
        node.destroy_node()
    text = str(err.value)
    assert "gives the name '/nnn" in text and f"{shown}'" in text, text
    assert '\n' not in text
