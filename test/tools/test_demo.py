"""
The demo pipeline in a short form: the real processes, a few seconds of the figure-eight.

Bounds for the short run, and why. config/demo.yaml starts the base 0.3 m to the right of the
reference's start, facing the reference's heading, with true wheels 3% larger than the
odometry believes; the feedback closes on ground_truth; the reference waits 1 s (start_delay)
before it moves. So the cross-track error starts at 0.30 m and stays there for the first
second. The core simulation of exactly this configuration (BaseSimulator + Kanayama tracking,
gains k_x = 2 /s, k_y = 16 /m^2, k_theta = 8 /m) gives after 5 s: max 0.30 m, RMS 0.185 m,
final pose error 0.009 m; feedforward alone ends 0.33 m off. The live run differs from it only
by discovery and scheduling delays:

- max cross-track <= 0.35 m: never worse than the start plus 5 cm of start-up delay (an
  unstable or wrong-signed loop diverges past this within seconds);
- RMS cross-track < 0.25 m: the error does not stay at its initial 0.30 m;
- final pose error < 0.05 m: a sixth of the start, five times the simulated residual, and far
  below the 0.33 m feedforward alone leaves, so it fails without working feedback.
No assertion is about speed: the only timeouts are hang guards.
"""

import ast
import math
from pathlib import Path
import re
import subprocess
import sys

import diffdrive_ros.tools
from helpers import DEMO_DURATION as DURATION, failing_env, ros_env
import matplotlib.image
import numpy as np
import pytest

pytestmark = pytest.mark.ros
DEMO = str(Path(sys.executable).parent / 'demo')


def assert_png(path: Path) -> None:
    """Check the file is a real PNG: signature, decodable, non-trivial size, not blank."""
    assert path.is_file(), path
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert path.stat().st_size > 10_000
    image = matplotlib.image.imread(str(path))
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
    assert float(np.std(image[..., :3])) > 0.02


def _number(pattern: str, text: str) -> float:
    match = re.search(pattern, text)
    assert match, f'{pattern!r} not in output:\n{text}'
    return float(match.group(1))


@pytest.mark.slow
def test_demo_exits_cleanly_and_writes_the_bag_and_figures(demo_run: tuple) -> None:
    """Exit 0; the bag (MCAP + metadata.yaml) and both PNGs exist; the PNGs are images."""
    out, result = demo_run
    assert result.returncode == 0, result.stdout + result.stderr
    assert (out / 'bag' / 'metadata.yaml').is_file()
    assert (out / 'bag' / 'bag_0.mcap').stat().st_size > 10_000
    assert_png(out / 'trajectory.png')
    assert_png(out / 'tracking.png')
    for step in ('1/7', '4/7', '5/7', '7/7'):  # progress, one line per step
        assert f'] {step} ' in result.stdout


@pytest.mark.slow
def test_printed_figures_are_finite_and_within_the_short_run_bounds(demo_run: tuple) -> None:
    """The table's figures: finite, the duration as asked, the errors within the bounds."""
    _, result = demo_run
    text = result.stdout
    # The recorder stops DURATION after the demo saw the reference start, which is never before
    # it did start: the tracked span is DURATION, less what was in flight at the stop. On a
    # loaded machine that was 0.64 s once (a CI run: 4.36 s of 5), so the bound is on the shape
    # (most of the span asked for, not a fraction or the whole lap), not on the scheduler.
    tracked = _number(r'duration\s+([0-9.]+) s of tracking', text)
    assert 0.6 * DURATION <= tracked <= DURATION + 3.0  # the lap is far longer: 5 s was asked
    rms = _number(r'cross-track RMS\s+([0-9.naif]+) m', text)
    peak = _number(r'cross-track max\s+([0-9.naif]+) m', text)
    final = _number(r'final pose error\s+([0-9.naif]+) m', text)
    for value in (rms, peak, final):
        assert math.isfinite(value)
    assert peak <= 0.35
    assert rms < 0.25
    assert final < 0.05
    # 50 Hz for 5 s of tracking plus start-up: at least 4 s worth of each.
    assert _number(r'cmd_vel messages\s+(\d+)', text) >= 200
    assert _number(r'odom messages\s+(\d+)', text) >= 200


@pytest.mark.slow
def test_a_second_run_replaces_the_previous_bag(fleet_run: tuple) -> None:
    """
    The demo owns its output directory: running again replaces the bag and logs, no refusal.

    The session's ``demo --fleet 3`` runs in a copy of the ``demo`` run's directory
    (conftest.py): its bag holds the fleet's topics only, and the logs are the fleet's.
    """
    out, result = fleet_run
    assert (out / 'trajectory.png').is_file()  # it did run over the first run's directory
    assert result.returncode == 0, result.stdout + result.stderr
    from diffdrive_ros.bag.reader import BagReader

    with BagReader(out / 'bag') as bag:
        assert '/robot1/odom' in bag.topics and '/odom' not in bag.topics
    logs = sorted(p.name for p in (out / 'logs').iterdir())
    assert 'fleet_node.log' in logs and 'base_node.log' not in logs, logs


@pytest.mark.slow
def test_a_child_that_dies_fails_the_named_step(tmp_path: Path) -> None:
    """A config the base refuses: exit 1, naming the step and base_node, with its log."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('base_node:\n  ros__parameters:\n    wheel_radius: -0.1\n'
                   'trajectory_node:\n  ros__parameters:\n    mode: feedback\n')
    result = subprocess.run([DEMO, '--out', str(tmp_path / 'out'), '--duration', '1',
                             '--config', str(bad)],
                            capture_output=True, text=True, env=ros_env(), timeout=240)
    assert result.returncode == 1
    assert 'step "start base_node" failed: base_node exited with code' in result.stderr
    assert 'wheel_radius' in result.stderr  # the tail of base_node's log
    assert 'Traceback' not in result.stderr


@pytest.mark.slow
def test_fleet_demo_three_processes_every_robot_tracks(fleet_run: tuple) -> None:
    """
    Run demo --fleet 3 in three processes; each robot closes onto its circle.

    The processes are fleet_node, one controllers process and record. Each robot starts
    0.15 m outside its circle and the reference waits 1 s, so a working loop brings the final
    error well under the start offset within the 6 s.
    """
    out, result = fleet_run
    assert result.returncode == 0, result.stderr
    assert 'exit codes: record 0, fleet_node 0, controllers 0' in result.stdout
    for name in ('robot1', 'robot2', 'robot3'):
        final = _number(rf'{name}\s+cross-track RMS [0-9.]+ m, final ([0-9.]+) m', result.stdout)
        assert final < 0.05, name
    assert_png(out / 'fleet.png')
    from diffdrive_ros.bag.reader import BagReader

    with BagReader(out / 'bag') as bag:
        assert {'/robot3/odom', '/robot3/cmd_vel', '/robot1/reference_path'} <= set(bag.topics)


@pytest.mark.slow
def test_a_process_that_fails_at_stop_fails_the_fleet_demo(tmp_path: Path) -> None:
    """
    fleet_node exiting 3 when stopped: the demo exits 1 naming it, never 0 (issue 16).

    The failure is injected at fleet_node's exit (helpers.failing_env); the old demo only
    checked the recorder's code and returned 0.
    """
    env = failing_env(tmp_path, 'fleet_node', 'exit')
    result = subprocess.run([DEMO, '--fleet', '2', '--out', str(tmp_path / 'out'),
                             '--duration', '1'], capture_output=True, text=True, env=env,
                            timeout=240)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'exit codes: record 0, fleet_node 3, controllers 0' in result.stdout
    assert 'step "stop" failed: fleet_node exited with code 3' in result.stderr
    assert 'Traceback' not in result.stderr


@pytest.mark.slow
def test_the_fleet_demo_names_its_own_steps(tmp_path: Path) -> None:
    """fleet_node dying at start fails step "start fleet_node", not "start base_node"."""
    env = failing_env(tmp_path, 'fleet_node', 'start')
    result = subprocess.run([DEMO, '--fleet', '2', '--out', str(tmp_path / 'out'),
                             '--duration', '1'], capture_output=True, text=True, env=env,
                            timeout=240)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'step "start fleet_node" failed: fleet_node exited with code 3' in result.stderr
    assert 'base_node' not in result.stdout + result.stderr


def _package_imports(path: Path) -> set:
    """Return the diffdrive_ros modules a file imports, anywhere in it."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f'{node.module}.{a.name}' for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n.startswith('diffdrive_ros.')}


def test_the_demos_share_procs_and_import_no_node() -> None:
    """fleet_demo imports neither demo nor a node module; procs neither demo; no cycle."""
    tools = Path(diffdrive_ros.tools.__file__).parent
    fleet = _package_imports(tools / 'fleet_demo.py')
    procs = _package_imports(tools / 'procs.py')
    assert 'diffdrive_ros.tools.procs' in fleet
    assert not {n for n in fleet | procs if n.startswith('diffdrive_ros.tools.demo')}
    for path in sorted(tools.glob('*.py')):
        assert not {n for n in _package_imports(path)
                    if n.startswith('diffdrive_ros.nodes')}, path.name
