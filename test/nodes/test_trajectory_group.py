"""
trajectory_group: one trajectory_node per namespace in one process, as demo --fleet runs them.

The process is started as the fleet demo starts it (``python -m``), with a parameter file of
one section per node's full name; the test listens from its own context and waits on
messages, never on a fixed sleep.
"""

import math
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List

from helpers import ros_env, spin_until
from nav_msgs.msg import Path as PathMsg
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

pytestmark = pytest.mark.ros
GROUP = [sys.executable, '-m', 'diffdrive_ros.nodes.trajectory_group']
RADII = {'g1': 0.5, 'g2': 1.5}
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _params(path: Path) -> Path:
    """One section per node (its full name), and a shared one for all."""
    text = '/**:\n  ros__parameters:\n    trajectory: circle\n    mode: feedforward\n'
    for name, radius in RADII.items():
        text += (f'/{name}/trajectory_node:\n  ros__parameters:\n'
                 f'    circle.radius: {radius}\n    circle.centre: [0.0, 0.0]\n')
    path.write_text(text)
    return path


@pytest.mark.slow
def test_each_node_takes_its_section_and_a_burst_of_sigints_exits_0(
        tmp_path: Path, context: Any, executor: Any) -> None:
    """
    Per-node parameters by full name; SIGINT x5 while publishing gives code 0, no traceback.

    The old controllers process of demo --fleet (its own main, rclpy's default handlers) let a
    KeyboardInterrupt land in its shutdown when a signal arrived late, and exited -2: the
    race behind the flaky fleet demo test. A burst of signals makes that moment certain.
    """
    proc = subprocess.Popen([*GROUP, *RADII, '--ros-args', '--params-file',
                             str(_params(tmp_path / 'group.yaml'))], env=ros_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        node = rclpy.create_node('group_probe', context=context)
        executor.add_node(node)
        paths: Dict[str, List[PathMsg]] = {name: [] for name in RADII}
        for name in RADII:
            node.create_subscription(PathMsg, f'/{name}/reference_path', paths[name].append,
                                     LATCHED)
        assert spin_until(executor, lambda: all(paths.values()), timeout=60), \
            'no reference_path from every node'
        for name, radius in RADII.items():
            pts = paths[name][-1].poses
            assert max(math.hypot(p.pose.position.x, p.pose.position.y) for p in pts) \
                == pytest.approx(radius, rel=1e-6), name
        for _ in range(5):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.002)  # spacing the signals, not waiting for a condition
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert 'Traceback' not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_a_bad_parameter_exits_2_with_one_line_naming_the_namespace() -> None:
    """A value every node refuses: one line, code 2, naming the parameter and the first node."""
    result = subprocess.run([*GROUP, 'g1', 'g2', '--ros-args', '-p', 'rate:=-1.0'],
                            env=ros_env(), capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "'rate'" in lines[0] and '(in /g1)' in lines[0], result.stderr


def test_no_namespace_is_a_usage_error() -> None:
    """Without a namespace argparse refuses (code 2)."""
    result = subprocess.run([*GROUP, '--ros-args'], env=ros_env(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and 'NAMESPACE' in result.stderr
