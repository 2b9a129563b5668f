"""
fleet_node at scale (issue 19): hundreds of robots start, and stop at once on SIGINT or SIGTERM.

The 10 s bounds are functional and loose (the machine is shared and noisy); ``bench/fleet.py``
holds the real start-up and shutdown figures. Each fleet runs as the console script would, as
``python -m diffdrive_ros.nodes.fleet_node`` in a session of its own, with SIGINT at its default
in the child (a shell's ``&`` would leave it ignored), and is ready when it logs so.
"""

from pathlib import Path
import signal
import subprocess
import sys
from typing import Any, Dict, List

from helpers import read_stderr_until, ros_env, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from std_srvs.srv import Trigger

pytestmark = [pytest.mark.ros, pytest.mark.slow]
N = 300


def _params(tmp_path: Path, n: int, rate: float) -> Path:
    path = tmp_path / f'fleet_{n}.yaml'
    names = ', '.join(f'robot{i}' for i in range(1, n + 1))
    path.write_text('/**:\n  ros__parameters:\n'
                    f'    robots: [{names}]\n'
                    f'    publish_rate: {rate}\n'
                    '    cmd_vel_type: twist\n')
    return path


def _start(params: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'diffdrive_ros.nodes.fleet_node', '--ros-args',
         '--params-file', str(params)],
        env=ros_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _stop_within(proc: subprocess.Popen, sig: int, bound: float = 10.0) -> str:
    """Send ``sig``; the process must be gone within ``bound`` s (functional); return stderr."""
    proc.send_signal(sig)
    try:
        _, rest = proc.communicate(timeout=bound)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f'fleet_node still running {bound:g} s after signal {sig}')
    return rest


def test_300_robots_on_participants_of_one_kind_exit_0_within_10_s_of_sigint(
        tmp_path: Path, context: Any) -> None:
    """
    300 robots at 50 Hz: writers, readers, services on hidden nodes apart; SIGINT ends it.

    300 robots make two parts of 150 (at most 200 each); the writers, the readers and the
    services of each part have a hidden node (a DDS participant) of their own, seen in the
    graph; the last robot's reset_odometry
    answers; then SIGINT: exit 0 within 10 s, no traceback, and a peer sees every robot's
    endpoints gone. They go at once: each participant announces its removal as it is destroyed.
    The bound is the participants' lease (20 s) and a margin, not less: an announcement is
    best-effort, and one lost on a loaded machine (seen once in a fresh-clone run) leaves that
    participant's endpoints to the lease, which is still a clean stop.
    """
    node = rclpy.create_node('scale_graph', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = node.create_client(Trigger, f'/robot{N}/reset_odometry')
    proc = _start(_params(tmp_path, N, 50.0))
    try:
        seen = read_stderr_until(proc, 'fleet_node ready', timeout=120)

        def owners(topic: str, of: Any = node.get_publishers_info_by_topic) -> List[str]:
            return [info.node_name for info in of(topic)]

        def readers(topic: str) -> List[str]:
            return owners(topic, node.get_subscriptions_info_by_topic)

        def named(names: List[str]) -> bool:  # its participant's node names have arrived
            return bool(names) and '_NODE_NAME_UNKNOWN_' not in names

        assert spin_until(executor, lambda: all(
            named(owners(f'/robot{i}/odom')) and named(owners(f'/robot{i}/joint_states'))
            and named(readers(f'/robot{i}/cmd_vel')) for i in (1, 150, N)), timeout=30)
        assert owners('/robot1/odom') == owners('/robot150/joint_states') == ['_fleet_node_out']
        assert owners(f'/robot{N}/odom') == owners(f'/robot{N}/joint_states') \
            == ['_fleet_node_out_1']
        assert readers('/robot1/cmd_vel') == ['_fleet_node_in']
        assert readers(f'/robot{N}/cmd_vel') == ['_fleet_node_in_1']
        assert spin_until(executor, lambda: {'_fleet_node_srv', '_fleet_node_srv_1'}
                          <= set(node.get_node_names()), timeout=30)
        assert client.wait_for_service(timeout_sec=30)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, timeout=30)
        assert future.result().success and future.result().message.startswith(f'robot{N}:')
        rest = _stop_within(proc, signal.SIGINT)
        topics = [f'/robot{i}/{name}' for i in range(1, N + 1) for name in ('odom', 'cmd_vel')]
        assert spin_until(executor, lambda: not any(
            node.count_publishers(t) + node.count_subscribers(t) for t in topics), timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
    assert proc.returncode == 0, seen + rest
    assert 'Traceback' not in seen + rest


def test_overloaded_fleet_exits_within_10_s_of_sigterm_with_its_last_tick_whole(
        tmp_path: Path, context: Any) -> None:
    """
    300 robots at 2 kHz (far beyond what it holds): SIGTERM ends it within 10 s, code 0.

    The last tick is published whole or not at all: the first and the last robot's newest
    odometry carry the same stamp (a tick publishes robot1 first and robot300 last).
    """
    node = rclpy.create_node('scale_ears', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stamps: Dict[str, List[int]] = {'robot1': [], f'robot{N}': []}
    for name, got in stamps.items():
        node.create_subscription(
            Odometry, f'/{name}/odom',
            lambda msg, got=got: got.append(msg.header.stamp.sec * 10**9
                                            + msg.header.stamp.nanosec), 100)
    proc = _start(_params(tmp_path, N, 2000.0))
    try:
        seen = read_stderr_until(proc, 'fleet_node ready', timeout=120)
        assert spin_until(executor, lambda: all(len(g) > 20 for g in stamps.values()),
                          timeout=60), 'no odometry from the overloaded fleet'
        rest = _stop_within(proc, signal.SIGTERM)
        last = f'robot{N}'
        spin_until(executor, lambda: max(stamps['robot1']) == max(stamps[last]), timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
    assert proc.returncode == 0, seen + rest
    assert 'Traceback' not in seen + rest
    assert max(stamps['robot1']) == max(stamps[last]), 'the last tick was cut short'
