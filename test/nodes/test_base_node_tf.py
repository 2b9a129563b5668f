"""
Tests of base_node's ``/tf`` with the tf2_msgs that ``make tf2_msgs`` builds.

In-process nodes run under ``use_sim_time`` with ``/clock`` published by the test, so every tick
has a time the test chose. A listener subscribes to ``/tf`` with tf2_ros's listener QoS
(``DynamicListenerQoS``: reliable, keep-last 100, volatile) and checks that each tick's
transform ``odom -> base`` carries the stamp and the pose of that tick's ``odom``. Subprocess
tests start the console script under ``-r __ns:=/robot1``, and without tf2_msgs on its paths.
"""

from pathlib import Path
import signal
import subprocess
import sys
from typing import Any, Dict, List, Optional, Sequence

from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.common import TF_QOS
from geometry_msgs.msg import Twist
from helpers import drive_clock, read_stderr_until, ros_env, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

NS = 1_000_000_000
T0 = 100 * NS
DT = NS // 50
BASE_NODE = str(Path(sys.executable).parent / 'base_node')
#: tf2_ros DynamicListenerQoS (rclcpp::QoS(100)): what a TF listener subscribes with.
LISTENER_QOS = QoSProfile(depth=100)
pytestmark = pytest.mark.ros


def _stamp_ns(header: Any) -> int:
    return header.stamp.sec * NS + header.stamp.nanosec


class TfRig:
    """base_node plus a test node owning /clock and cmd_vel, listening on odom and /tf."""

    def __init__(self, context: Any, executor: Any, tf2_msgs: Any,
                 overrides: Sequence[Parameter] = (), namespace: Optional[str] = None) -> None:
        """Create both nodes, wait for discovery, deliver the first tick at T0."""
        kwargs = {} if namespace is None else {'namespace': namespace}
        self.executor = executor
        self.base = BaseNode(context=context, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('cmd_vel_type', value='twist'),
            Parameter('cmd_vel_timeout', value=0.0), *overrides], **kwargs)
        self.io = rclpy.create_node('tf_rig', context=context, **kwargs)
        self.clock_pub = self.io.create_publisher(Clock, '/clock', 10)
        self.cmd_pub = self.io.create_publisher(Twist, 'cmd_vel', 10)
        self.odom: Dict[int, Odometry] = {}
        self.tf: List[Any] = []
        self.io.create_subscription(Odometry, 'odom',
                                    lambda m: self.odom.__setitem__(_stamp_ns(m.header), m), 10)
        self.tf_sub = self.io.create_subscription(tf2_msgs.TFMessage, '/tf', self.tf.append,
                                                  LISTENER_QOS)
        executor.add_node(self.base)
        executor.add_node(self.io)
        assert spin_until(executor, lambda: (
            self.clock_pub.get_subscription_count() >= 1
            and self.cmd_pub.get_subscription_count() >= 1
            and self.tf_sub.get_publisher_count() >= 1
            and self.io.count_publishers(self.io.resolve_topic_name('odom')) >= 1)), 'discovery'
        self.now = T0
        self.tick(dt=0)

    def tick(self, n: int = 1, dt: int = DT) -> Odometry:
        """Advance /clock ``n`` times by ``dt`` ns; wait for each tick's odom; return the last."""
        for _ in range(n):
            self.now += dt
            drive_clock(self.executor, self.clock_pub, [self.base], self.now)
            assert spin_until(self.executor, lambda: self.now in self.odom), \
                f'no odom at {self.now}'
        return self.odom[self.now]

    def wait_tf(self, stamp: int) -> Any:
        """Spin until the transform stamped ``stamp`` arrived; return it."""
        def found() -> Any:
            return next((m for m in reversed(self.tf)
                         if _stamp_ns(m.transforms[0].header) == stamp), None)
        assert spin_until(self.executor, lambda: found() is not None), f'no /tf at {stamp}'
        return found()

    def command(self, v: float, omega: float) -> None:
        """Publish one command and spin until the base has handled it."""
        before = self.base.commands_handled
        msg = Twist()
        msg.linear.x, msg.angular.z = v, omega
        self.cmd_pub.publish(msg)
        assert spin_until(self.executor, lambda: self.base.commands_handled > before)

    def close(self) -> None:
        """Destroy both nodes."""
        for node in (self.base, self.io):
            self.executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def rig_factory(context: Any, executor: Any, tf2_msgs: Any) -> Any:
    """Build TfRigs on the test's private context; destroy them afterwards."""
    rigs: List[TfRig] = []

    def make(*overrides: Parameter, **kwargs: Any) -> TfRig:
        rigs.append(TfRig(context, executor, tf2_msgs, overrides, **kwargs))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()


def test_every_tick_publishes_odom_to_base_with_odoms_stamp_and_pose(rig_factory: Any) -> None:
    """Each tick: one TFMessage, one transform odom -> base_link, odom's stamp and pose."""
    rig = rig_factory()
    rig.command(0.4, 0.8)
    rig.tick(15)
    assert len(rig.odom) == 16
    for stamp, odom in sorted(rig.odom.items()):
        msg = rig.wait_tf(stamp)
        (t,) = msg.transforms
        assert (t.header.frame_id, t.child_frame_id) == ('odom', 'base_link')
        assert t.header.frame_id == odom.header.frame_id
        assert t.child_frame_id == odom.child_frame_id
        pose = odom.pose.pose
        assert (t.transform.translation.x, t.transform.translation.y,
                t.transform.translation.z) == (pose.position.x, pose.position.y, 0.0)
        assert t.transform.rotation == pose.orientation
    assert sorted(_stamp_ns(m.transforms[0].header) for m in rig.tf) == sorted(rig.odom)
    last = rig.tf[-1].transforms[0].transform
    assert last.translation.x > 0.05 and last.rotation.z > 0.05  # it drove and turned


def test_namespace_prefixes_the_frames_on_the_global_tf(rig_factory: Any) -> None:
    """Under /robot1 the transform is robot1/odom -> robot1/base_link, still on /tf."""
    rig = rig_factory(namespace='/robot1')
    assert rig.tf_sub.topic_name == '/tf'
    assert '/robot1/tf' not in dict(rig.io.get_topic_names_and_types())
    t = rig.wait_tf(T0).transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ('robot1/odom', 'robot1/base_link')


@pytest.mark.parametrize('override, frames', [
    (Parameter('tf_frame_prefix', value='r2'), ('r2/odom', 'r2/base_link')),
    (Parameter('tf_frame_prefix', value='~/arm'), ('robot1/arm/odom', 'robot1/arm/base_link')),
    (Parameter('tf_frame_prefix_enable', value=False), ('odom', 'base_link')),
])
def test_explicit_prefix_and_disabled_prefix(rig_factory: Any, override: Parameter,
                                             frames: tuple) -> None:
    """tf_frame_prefix wins over the namespace (~ is the namespace); enable false drops it."""
    rig = rig_factory(override, namespace='/robot1')
    t = rig.wait_tf(T0).transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == frames


def test_enable_odom_tf_false_publishes_none(rig_factory: Any) -> None:
    """With enable_odom_tf false no transform is sent; turned on at run time, the next one is."""
    rig = rig_factory(Parameter('enable_odom_tf', value=False))
    rig.tick(10)
    client = AsyncParameterClient(rig.io, 'base_node')
    assert spin_until(rig.executor, client.services_are_ready)
    future = client.set_parameters([Parameter('enable_odom_tf', value=True)])
    assert spin_until(rig.executor, future.done)
    assert future.result().results[0].successful
    rig.tick()
    rig.wait_tf(rig.now)
    # /tf is reliable and ordered: anything sent during the 11 ticks before would be here first.
    assert [_stamp_ns(m.transforms[0].header) for m in rig.tf] == [rig.now]


def test_tf_qos_is_what_tf2_listeners_expect(rig_factory: Any) -> None:
    """/tf is reliable, keep-last 100, volatile (tf2_ros's broadcaster QoS), and it matches."""
    rig = rig_factory()
    (pub,) = [p for p in rig.base.publishers if p.topic_name == '/tf']
    assert pub.qos_profile == TF_QOS
    assert (TF_QOS.depth, TF_QOS.reliability, TF_QOS.durability) \
        == (100, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    (info,) = rig.io.get_publishers_info_by_topic('/tf')
    assert info.node_name == 'base_node' and info.topic_type == 'tf2_msgs/msg/TFMessage'
    assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert info.qos_profile.durability == DurabilityPolicy.VOLATILE
    assert pub.get_subscription_count() == 1  # the listener-QoS subscription matched


def _run_base(context: Any, executor: Any, env: dict, args: Sequence[str], topic: str,
              msg_type: type, count: int) -> tuple:
    """Start the console script, collect ``count`` messages of ``topic``, SIGINT it."""
    node = rclpy.create_node('tf_probe', context=context)
    got: List[Any] = []
    node.create_subscription(msg_type, topic, got.append,
                             LISTENER_QOS if topic == '/tf' else 10)
    executor.add_node(node)
    proc = subprocess.Popen([BASE_NODE, '--ros-args', *args], env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        seen = read_stderr_until(proc, 'base_node ready')
        assert spin_until(executor, lambda: len(got) >= count, timeout=30.0), seen
        tf_publishers = node.count_publishers('/tf')
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.remove_node(node)
        node.destroy_node()
    assert proc.returncode == 0, seen + rest
    return got, seen + rest, tf_publishers


@pytest.mark.slow
def test_console_script_under_namespace_publishes_prefixed_tf(
        context: Any, executor: Any, tf2_msgs: Any) -> None:
    """base_node -r __ns:=/robot1 (a process of its own) sends robot1/odom -> robot1/base_link."""
    got, log, _ = _run_base(context, executor, ros_env(), ['-r', '__ns:=/robot1'], '/tf',
                            tf2_msgs.TFMessage, 3)
    t = got[-1].transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ('robot1/odom', 'robot1/base_link')
    assert 'tf2_msgs is not importable' not in log


@pytest.mark.slow
def test_without_tf2_msgs_the_node_says_so_once_and_runs(context: Any, executor: Any) -> None:
    """On a machine without tf2_msgs: one log line, no /tf publisher, odometry as usual."""
    got, log, tf_publishers = _run_base(context, executor, ros_env(tf2=False), [], 'odom',
                                        Odometry, 3)
    assert log.count('tf2_msgs is not importable') == 1, log
    assert tf_publishers == 0
    assert got[-1].header.frame_id == 'odom'
    assert 'Traceback' not in log
