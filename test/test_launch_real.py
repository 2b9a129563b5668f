"""
The launch files run by the real launch and launch_ros (ROS 2 Jazzy), where they are importable.

``test_launch.py`` runs each file's ``launch_setup`` with launch's classes replaced by
recorders, on every machine. These tests run the same files with launch's own
``LaunchService`` and introspect what they build with launch's own API. launch and launch_ros
are not on PyPI: on a machine without them (this repository's CI) the module is skipped in
one line; a Jazzy install (``ros-jazzy-launch-ros``) has them. docs/launch.md says how to run
them.

The install prefix is a fake one, as ``test_launch.py`` makes it (an ament index marker per
package, an executable per node), with no robot_state_publisher and no nav2_bringup unless a
test adds them. Each fake executable leaves a file in a folder when it is started, so that
"nothing was started" is checked on the processes themselves, not on launch's log.
"""

import os
from pathlib import Path
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from typing import Dict, List, Sequence, Tuple

from helpers import ros_env
import pytest

# launch.launch_service, not launch: this repository's launch/ folder imports as a namespace
# package named launch.
for _module in ('launch.launch_service', 'launch_ros.actions'):
    pytest.importorskip(_module, reason=f'{_module} is not importable (launch and launch_ros '
                        'are not on PyPI; docs/launch.md, the real launch)')

from test_launch import (_console_scripts, _nav2_installed,  # noqa: E402
                         LOCALIZATION_ARGUMENTS, NAVIGATION_ARGUMENTS)

REPO = Path(__file__).resolve().parents[1]

#: What ``ros2 launch FILE ARGS`` does (ros2/launch_ros ros2launch/api/api.py,
#: launch_a_launch_file): one LaunchService, the file included with the ``name:=value``
#: arguments, and the service's return code as the exit code.
_ROS2_LAUNCH = """
import sys
from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import AnyLaunchDescriptionSource
path, *argv = sys.argv[1:]
service = LaunchService(argv=argv, noninteractive=True)
service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
    AnyLaunchDescriptionSource(path),
    launch_arguments=[tuple(a.split(':=', 1)) for a in argv])]))
sys.exit(service.run())
"""

#: A fake executable: it leaves its name in ``$DIFFDRIVE_STARTED`` (shell built-ins only, so
#: that it runs with any PATH).
_MARKER = '#!/bin/sh\n: > "$DIFFDRIVE_STARTED/${0##*/}"\n'


def _mark_executables(prefix: Path) -> None:
    """Give ``prefix`` this package's executables; make every executable in it a marker."""
    for name in _console_scripts():
        (prefix / 'lib' / 'diffdrive_ros').mkdir(parents=True, exist_ok=True)
        (prefix / 'lib' / 'diffdrive_ros' / name).touch(mode=0o755)
    for exe in [*(prefix / 'lib').glob('*/*'), *(prefix / 'bin').glob('*')]:
        exe.write_text(_MARKER)


def _ros2_launch(name: str, prefix: Path, bin_dir: Path, started: Path,
                 arguments: Sequence[str]) -> subprocess.CompletedProcess:
    """Run ``ros2 launch diffdrive_ros NAME ARGUMENTS`` with the real launch, to its end."""
    started.mkdir()
    env = ros_env()  # this session's ROS_DOMAIN_ID and the DDS pinning
    env.update(AMENT_PREFIX_PATH=str(prefix), PATH=str(bin_dir), DIFFDRIVE_STARTED=str(started),
               ROS_LOG_DIR=str(started.parent / 'log'))
    return subprocess.run(
        [sys.executable, '-c', _ROS2_LAUNCH, str(REPO / 'launch' / name), *arguments],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120)


def _assert_refused(result: subprocess.CompletedProcess, name: str, words: Sequence[str],
                    started: Path) -> None:
    """One line naming what is missing, no traceback, no process started, launch's code 1."""
    out = result.stdout + result.stderr
    lines = [line for line in out.splitlines() if f'{name}: ' in line]
    assert len(lines) == 1, out
    for word in words:
        assert word in lines[0], out
    assert 'Traceback' not in out, out
    assert 'process started' not in out, out
    assert sorted(p.name for p in started.iterdir()) == [], out
    # launch's LaunchService.run_async: an exception raised while visiting the description is
    # logged in one line and gives return code 1 (ros2/launch launch/launch_service.py).
    assert result.returncode == 1, out


@pytest.mark.parametrize('name, missing, arguments, words', [
    ('nav2.launch.py', ['nav2_bringup'], [], ['nothing started', 'nav2_bringup']),
    ('nav2.launch.py', ['nav2_bringup'], ['localization:=amcl', 'robots:=[a, b]'],
     ['nothing started', 'nav2_bringup']),
    ('sim.launch.py', ['robot_state_publisher'], [],
     ['nothing started', 'robot_state_publisher', 'description:=false']),
    ('sim.launch.py', ['rviz2'], ['rviz:=true', 'description:=false'],
     ['nothing started', 'rviz2', 'rviz:=false']),
])
def test_a_missing_package_stops_the_real_launch_before_any_process(
        tmp_path: Path, name: str, missing: List[str], arguments: List[str],
        words: List[str]) -> None:
    """Without nav2_bringup, robot_state_publisher or rviz2: one line, nothing running."""
    prefix, bin_dir = _nav2_installed(tmp_path / 'prefix', missing)
    _mark_executables(prefix)
    started = tmp_path / 'started'
    result = _ros2_launch(name, prefix, bin_dir, started, arguments)
    _assert_refused(result, name, words, started)


@pytest.mark.parametrize('name, arguments', [
    ('fleet.launch.py', ['description:=false', 'robots:=robot1={x: 1.0, q: 2}']),
    ('nav2.launch.py', ['robots:=robot1={x: 1.0, q: 2}']),
])
def test_bad_robots_stop_the_real_launch_before_any_process(
        tmp_path: Path, name: str, arguments: List[str]) -> None:
    """A robots:= in neither form: one line naming robots:=, nothing running."""
    prefix, bin_dir = _nav2_installed(tmp_path / 'prefix')
    _mark_executables(prefix)
    started = tmp_path / 'started'
    result = _ros2_launch(name, prefix, bin_dir, started, arguments)
    _assert_refused(result, name, ['robots:='], started)


# -- what nav2.launch.py would run, read with launch's own introspection -------------------------


def _includes(prefix: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch,
              arguments: Dict[str, str]) -> List[Tuple[str, Dict[str, str], List[str], str]]:
    """
    Visit nav2.launch.py's description as launch does; return what each include would get.

    Every entity is visited with one LaunchContext in order (so that GroupAction's scopes,
    PushRosNamespace and the declared defaults apply as in a run), except the includes and the
    nodes, which would start something. For each include: the file, its launch arguments
    resolved in the context, the arguments that file declares (launch's
    ``LaunchDescription.get_launch_arguments()``), and the ROS namespace of its scope.
    """
    from launch import LaunchContext
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource
    from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions
    from launch_ros.actions import Node

    monkeypatch.chdir(REPO)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(bin_dir))
    context = LaunchContext()
    context.launch_configurations.update(arguments)  # as an include's launch_arguments do
    description = PythonLaunchDescriptionSource(
        str(REPO / 'launch' / 'nav2.launch.py')).get_launch_description(context)
    found = []

    def resolve(value: object) -> str:
        return perform_substitutions(context, normalize_to_list_of_substitutions(value))

    def visit(entities: Sequence[object]) -> None:
        for entity in entities:
            if isinstance(entity, IncludeLaunchDescription):
                source = entity.launch_description_source
                included = source.get_launch_description(context)
                found.append((Path(source.location).name,
                              {resolve(k): resolve(v) for k, v in entity.launch_arguments},
                              [a.name for a in included.get_launch_arguments()],
                              context.launch_configurations.get('ros_namespace', '')))
            elif not isinstance(entity, Node):
                visit(entity.visit(context) or [])

    visit([description])
    return found


@pytest.mark.parametrize('arguments, navigations, localizations', [
    ({}, 1, 0),
    ({'localization': 'amcl'}, 1, 1),
    ({'robots': '[robot1, robot2]'}, 2, 0),
    ({'robots': 'robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: -1.0, y: 1.0, yaw: 1.57}',
      'localization': 'amcl'}, 2, 2),
])
def test_nav2_launch_passes_nav2s_files_only_the_arguments_they_declare(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arguments: Dict[str, str],
        navigations: int, localizations: int) -> None:
    """
    Each include of nav2_bringup gets only arguments its file declares, and the ones it needs.

    The stub files declare the names of navigation2's nav2_bringup/launch/navigation_launch.py
    and localization_launch.py (test_launch.py's NAVIGATION_ARGUMENTS, LOCALIZATION_ARGUMENTS);
    launch reads them from the stub as it reads them from the real file. One navigation per
    robot, and with localization:=amcl one localization per robot, each in its robot's scope.
    """
    prefix, bin_dir = _nav2_installed(tmp_path / 'prefix')
    import tempfile

    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))  # RViz's namespaced views
    found = _includes(prefix, bin_dir, monkeypatch, arguments)
    declares = {'navigation_launch.py': list(NAVIGATION_ARGUMENTS),
                'localization_launch.py': list(LOCALIZATION_ARGUMENTS)}
    by_file: Dict[str, list] = {}
    for name, given, declared, namespace in found:
        assert declared == declares[name], (name, declared)  # launch read the stub's names
        assert set(given) <= set(declared), (name, sorted(set(given) - set(declared)))
        assert {'namespace', 'params_file', 'use_sim_time'} <= set(given), (name, given)
        assert (namespace.rstrip('/') or '/') == (given['namespace'] or '/'), (name, given)
        by_file.setdefault(name, []).append(given)
    assert len(by_file.get('navigation_launch.py', [])) == navigations, found
    assert len(by_file.get('localization_launch.py', [])) == localizations, found
    assert len({given['namespace'] for given in by_file['navigation_launch.py']}) == navigations
    for given in by_file.get('localization_launch.py', []):
        assert given['map'].endswith('.yaml'), given


# -- a short real run: sim.launch.py starts the installed base_node and shuts it down ------------


@pytest.mark.slow  # the colcon build
def test_sim_launch_runs_base_node_and_shuts_down_cleanly(colcon_install: Path,
                                                          tmp_path: Path) -> None:
    """
    The real launch starts base_node from the colcon install; on SIGINT all of it stops.

    description:=false and trajectory:=none: no robot_state_publisher (not installed here),
    one process. The test waits for base_node's ready line, then interrupts launch as ctrl-c
    does. Non-interactive, launch passes the SIGINT on to its process itself (launch's
    ExecuteLocal: ``send_sigint=not due_to_sigint or context.noninteractive``); it exits 0
    and the process is gone.
    """
    env = ros_env()  # this session's ROS_DOMAIN_ID and the DDS pinning
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(colcon_install),
                                                env.get('AMENT_PREFIX_PATH', sys.prefix)])
    env['ROS_LOG_DIR'] = str(tmp_path / 'log')
    proc = subprocess.Popen(
        [sys.executable, '-c', _ROS2_LAUNCH, str(REPO / 'launch' / 'sim.launch.py'),
         'description:=false', 'trajectory:=none'],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: 'queue.Queue[str]' = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout],
                              daemon=True)
    reader.start()
    seen: List[str] = []
    try:
        deadline = time.monotonic() + 120  # a guard against a hang, never a timing
        while not any('base_node ready' in line for line in seen):
            try:
                seen.append(lines.get(timeout=1))
            except queue.Empty:
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail('no ready line from base_node:\n' + ''.join(seen))
        proc.send_signal(signal.SIGINT)  # as ctrl-c: launch stops its processes
        assert proc.wait(timeout=60) == 0, ''.join(seen)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    while not lines.empty():
        seen.append(lines.get())
    out = ''.join(seen)
    pids = [int(p) for p in re.findall(r'process started with pid \[(\d+)\]', out)]
    assert len(pids) == 1, out
    assert not Path(f'/proc/{pids[0]}').exists(), out
    assert 'Traceback' not in out, out
