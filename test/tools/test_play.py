"""``play`` publishes a bag into an in-test subscriber; bad input exits 2 in one line."""

from pathlib import Path
import subprocess
import sys

from diffdrive_ros.bag import BagWriter, cdr
from geometry_msgs.msg import Twist
from helpers import ros_env, spin_until
import pytest
from rclpy.serialization import serialize_message

PLAY = [sys.executable, '-m', 'diffdrive_ros.tools.play']
N = 20
T0 = 1_700_000_000 * 10**9


def _bag(path: Path) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        for i in range(N):
            t = Twist()
            t.linear.x = float(i)
            w.write('/cmd_vel', serialize_message(t), T0 + i * 20_000_000)
        w.write('/tf', cdr.FixedLayout('tf2_msgs/msg/TFMessage').template, T0)
    return path


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('tf2', [False, True], ids=['without_tf2_msgs', 'with_tf2_msgs'])
def test_play_delivers_messages_and_clock(tmp_path: Path, context: object,
                                          executor: object, tf2: bool) -> None:
    """
    Every message arrives in order on the remapped topic; /clock follows the bag time.

    Without tf2_msgs on the machine /tf is skipped with a message; with it (the built one),
    the TFMessage is played too.
    """
    import rclpy
    from rosgraph_msgs.msg import Clock

    bag = _bag(tmp_path / 'bag')
    node = rclpy.create_node('play_test_sub', context=context)
    executor.add_node(node)
    got, clock, tfs = [], [], []
    if tf2:
        from tf2_msgs.msg import TFMessage
        node.create_subscription(TFMessage, '/tf', tfs.append, 100)
    # deep queues: a test executor stalled by the machine's load must not lose messages
    node.create_subscription(Twist, '/play_test/vel', lambda m: got.append(m.linear.x), 100)
    node.create_subscription(
        Clock, '/clock', lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 1000)
    proc = subprocess.Popen(
        PLAY + [str(bag), '--clock', '100', '--remap', '/cmd_vel:=/play_test/vel',
                '--wait-for-subscribers', '--delay', '0.5'],
        env=ros_env(tf2=tf2), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        done = spin_until(executor, lambda: proc.poll() is not None and len(got) >= N
                          and len(tfs) == tf2, timeout=60.0)
        spin_until(executor, lambda: False, timeout=0.3)  # take what is still queued
    finally:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
    assert done, f'received {len(got)} of {N}; play said: {err}'
    assert proc.returncode == 0, err
    assert got == [float(i) for i in range(N)]
    if tf2:
        assert "skipping '/tf'" not in err and list(tfs[0].transforms) == []
    else:
        assert "skipping '/tf'" in err  # TFMessage has no Python class there
    assert clock, 'no /clock received'
    assert clock == sorted(clock)
    assert T0 <= clock[0] and clock[-1] <= T0 + (N - 1) * 20_000_000


def test_messages_play_in_time_order_whatever_the_file_order(tmp_path: Path) -> None:
    """
    Two topics written one after the other are played interleaved, by log time.

    Regression: ``schedule`` yielded the file order, so a bag written topic by topic played
    every message of the first topic before the second's.
    """
    from diffdrive_ros.bag import BagReader
    from diffdrive_ros.tools.play import schedule

    layout = cdr.FixedLayout('geometry_msgs/msg/Twist')
    with BagWriter(tmp_path / 'bag') as w:
        for k, topic in enumerate(('/a', '/b')):
            w.add_topic(topic, 'geometry_msgs/msg/Twist')
            w.write_many(topic, layout.encode_many(N, {'linear.x': [float(i) for i in range(N)]}),
                         [T0 + (2 * i + k) * 10_000_000 for i in range(N)])
    with BagReader(tmp_path / 'bag') as bag:
        order = [(msg.topic, due) for due, msg in schedule(bag, ['/a', '/b'], T0, 2.0)]
    assert [topic for topic, _ in order] == ['/a', '/b'] * N
    assert [due for _, due in order] == pytest.approx([0.005 * i for i in range(2 * N)])


def _run(args: list, tf2: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(PLAY + args, env=ros_env(tf2=tf2), capture_output=True, text=True,
                          timeout=60)


def _one_line_exit_2(result: subprocess.CompletedProcess, *needles: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and 'Traceback' not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0]


@pytest.mark.slow
def test_bad_inputs_exit_2(tmp_path: Path) -> None:
    """Missing file, not an MCAP, unknown topic, unknown message type, bad option."""
    _one_line_exit_2(_run([str(tmp_path / 'missing')]), 'missing', 'no such file')
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'\x00' * 64)
    _one_line_exit_2(_run([str(junk)]), 'junk.mcap', 'not an MCAP file')
    bag = _bag(tmp_path / 'bag')
    _one_line_exit_2(_run([str(bag), '--topics', '/odom']), 'no topic /odom', '/cmd_vel')
    _one_line_exit_2(_run([str(bag), '--topics', '/tf'], tf2=False),  # a machine without it
                     "unknown message type 'tf2_msgs/msg/TFMessage'")
    _one_line_exit_2(_run([str(bag), '--rate', '0']), '--rate')
