"""``record`` as a subprocess fed by an in-test publisher: SIGINT, SIGKILL, bad input."""

from pathlib import Path
import signal
import subprocess
import sys
import warnings

from diffdrive_ros.bag import BagReader, BagWarning
from geometry_msgs.msg import Twist
from helpers import ros_env, spin_until
import pytest
from std_msgs.msg import String

RECORD = [sys.executable, '-m', 'diffdrive_ros.tools.record']


def _start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(RECORD + ['-o', str(out), *extra], env=ros_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _count(out: Path) -> int:
    """Messages readable from the (maybe unfinished) bag; 0 if there is no file yet."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', BagWarning)
            with BagReader(out) as bag:
                return bag.message_count
    except Exception:  # noqa: B902 - the file may be mid-write; keep polling
        return 0


@pytest.mark.slow
@pytest.mark.ros
def test_record_then_sigint_gives_complete_bag(tmp_path: Path, context: object,
                                               executor: object) -> None:
    """Both topics recorded raw with receive/send times; SIGINT finishes file and metadata."""
    import rclpy
    from rosbags.highlevel import AnyReader

    out = tmp_path / 'rec'
    proc = _start(out, '/rec_test/cmd_vel', '/rec_test/chatter')
    node = rclpy.create_node('record_test_pub', context=context)
    executor.add_node(node)
    pub_t = node.create_publisher(Twist, '/rec_test/cmd_vel', 10)
    pub_s = node.create_publisher(String, '/rec_test/chatter', 10)
    try:
        assert spin_until(executor, lambda: pub_t.get_subscription_count() > 0
                          and pub_s.get_subscription_count() > 0, timeout=30.0)
        for i in range(30):
            t = Twist()
            t.linear.x = float(i)
            pub_t.publish(t)
            pub_s.publish(String(data=f'hello {i}'))
            spin_until(executor, lambda: False, timeout=0.01)
        spin_until(executor, lambda: False, timeout=1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert (out / 'metadata.yaml').is_file()
    with BagReader(out) as bag:
        assert bag.closed_cleanly
        assert bag.topics['/rec_test/cmd_vel'].type == 'geometry_msgs/msg/Twist'
        assert bag.topics['/rec_test/cmd_vel'].qos[0]['reliability'] == 'reliable'
        msgs = list(bag.messages(['/rec_test/cmd_vel']))
        assert [bag.decode(m).linear.x for m in msgs] == [float(i) for i in range(30)]
        assert all(0 < m.publish_time_ns <= m.log_time_ns for m in msgs)
        assert [bag.decode(m).data for m in bag.messages(['/rec_test/chatter'])] == [
            f'hello {i}' for i in range(30)]
    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == 60


@pytest.mark.slow
@pytest.mark.ros
def test_sigkilled_record_is_readable_up_to_last_chunk(tmp_path: Path, context: object,
                                                       executor: object) -> None:
    """After SIGKILL the flushed messages read, with a warning that the bag was not closed."""
    import rclpy

    out = tmp_path / 'killed'
    proc = _start(out, '/kill_test/cmd_vel', '--flush-interval', '0.2')
    node = rclpy.create_node('record_kill_pub', context=context)
    executor.add_node(node)
    pub = node.create_publisher(Twist, '/kill_test/cmd_vel', 10)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, timeout=30.0)
        for i in range(20):
            t = Twist()
            t.linear.x = float(i)
            pub.publish(t)
            spin_until(executor, lambda: False, timeout=0.01)
        assert spin_until(executor, lambda: _count(out) == 20, timeout=30.0)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / 'metadata.yaml').exists()
    with pytest.warns(BagWarning, match='not closed'):
        bag = BagReader(out)
    with bag:
        assert not bag.closed_cleanly
        assert bag.read_twist('/kill_test/cmd_vel').linear[:, 0].tolist() == [
            float(i) for i in range(20)]


@pytest.mark.slow
def test_existing_output_is_refused(tmp_path: Path) -> None:
    """An existing output exits 2 in one line and is left untouched."""
    out = tmp_path / 'taken'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    result = subprocess.run(RECORD + ['-o', str(out), '/x'], env=ros_env(),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().count('\n') == 0 and 'Traceback' not in result.stderr
    assert 'output exists' in result.stderr and str(out) in result.stderr
    assert [p.name for p in out.iterdir()] == ['keep.txt']
