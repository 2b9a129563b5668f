"""
Tests of base_node: in-process on a private Context, driven by /clock from the test.

Every in-process test runs the node with ``use_sim_time`` and publishes ``/clock`` itself, so
each tick happens at a time the test chose and dt is exact. Kinematics cited: eq. 1.5 (FK),
eq. 1.6 (IK); the circle of radius R = v / omega follows from eqs. 1.8-1.9.
"""

import math
from pathlib import Path
import signal
import subprocess
import sys
from typing import Any, List, Optional, Sequence

from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import ParameterError, spec_map
from geometry_msgs.msg import Twist, TwistStamped
from helpers import drive_clock, publisher, ros_env, signalled_exit, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros

NS = 1_000_000_000
BASE_NODE = str(Path(sys.executable).parent / 'base_node')  # the console script of the venv
T0 = 100 * NS  # the first /clock value: far from zero, so a "zero stamp" is unambiguous


def _yaw(msg: Odometry) -> float:
    q = msg.pose.pose.orientation
    return quaternion_to_yaw(q.x, q.y, q.z, q.w)


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class Rig:
    """The base node plus a test node that owns /clock, cmd_vel and the output subscribers."""

    def __init__(self, context: Any, executor: Any, overrides: Sequence[Parameter] = (),
                 namespace: Optional[str] = None, cmd_type: type = Twist) -> None:
        """Create both nodes, wait for discovery and deliver the first tick at T0."""
        kwargs = {} if namespace is None else {'namespace': namespace}
        self.executor = executor
        self.base = BaseNode(context=context, parameter_overrides=[
            Parameter('use_sim_time', value=True), *overrides], **kwargs)
        self.io = rclpy.create_node('rig', context=context, **kwargs)
        self.clock_pub = self.io.create_publisher(Clock, '/clock', 10)
        # The commander lives on a context of its own, a DDS participant of its own as in a
        # separate process: one participant cannot hold cmd_vel with two types at once.
        self.cmd_context = rclpy.Context()
        rclpy.init(context=self.cmd_context)
        self.commander = rclpy.create_node('commander', context=self.cmd_context, **kwargs)
        self.cmd_type = cmd_type
        self.cmd_pub = self.commander.create_publisher(cmd_type, 'cmd_vel', 10)
        self.odom: List[Odometry] = []
        self.joints: List[JointState] = []
        self.truth: List[Odometry] = []
        self.io.create_subscription(Odometry, 'odom', self.odom.append, 10)
        self.io.create_subscription(JointState, 'joint_states', self.joints.append, 10)
        self.io.create_subscription(Odometry, 'ground_truth', self.truth.append, 10)
        executor.add_node(self.base)
        executor.add_node(self.io)
        assert spin_until(executor, lambda: (
            self.clock_pub.get_subscription_count() >= 1
            and publisher(self.base, 'odom').get_subscription_count() >= 1
            and publisher(self.base, 'joint_states').get_subscription_count() >= 1
            and publisher(self.base, 'ground_truth').get_subscription_count() >= 1)), 'discovery'
        self.now = T0
        self.set_clock(T0)
        self.wait_odom(T0)

    def set_clock(self, ns: int) -> None:
        """Publish /clock = ns until the base node's clock reads it."""
        self.now = ns
        drive_clock(self.executor, self.clock_pub, [self.base], ns)

    def wait_odom(self, stamp: int) -> Odometry:
        """Spin until odom stamped ``stamp`` (and the matching joint state) arrived."""
        assert spin_until(self.executor, lambda: (
            self.odom and _stamp_ns(self.odom[-1]) == stamp
            and self.joints and _stamp_ns(self.joints[-1]) == stamp)), f'no odom at {stamp}'
        return self.odom[-1]

    def tick(self, n: int = 1, dt: float = 0.02) -> Odometry:
        """Advance the clock ``n`` times by ``dt`` seconds, one tick each; return the last odom."""
        for _ in range(n):
            self.set_clock(self.now + int(round(dt * NS)))
            self.wait_odom(self.now)
        return self.odom[-1]

    def command(self, v: float, omega: float, stamp_ns: Optional[int] = None) -> None:
        """Publish one command and spin until the node has handled it."""
        assert spin_until(self.executor, lambda: self.cmd_pub.get_subscription_count() >= 1)
        before = self.base.commands_handled
        if self.cmd_type is Twist:
            msg = Twist()
            msg.linear.x, msg.angular.z = v, omega
        else:
            msg = TwistStamped()
            msg.twist.linear.x, msg.twist.angular.z = v, omega
            if stamp_ns is not None:
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
        self.cmd_pub.publish(msg)
        assert spin_until(self.executor, lambda: self.base.commands_handled > before)

    def close(self) -> None:
        """Destroy both nodes."""
        self.executor.remove_node(self.base)
        self.executor.remove_node(self.io)
        self.io.destroy_node()
        self.base.destroy_node()
        self.commander.destroy_node()
        rclpy.try_shutdown(context=self.cmd_context)


@pytest.fixture
def rig_factory(context: Any, executor: Any) -> Any:
    """Build rigs on the test's private context; destroy them afterwards."""
    rigs = []

    def make(*overrides: Parameter, **kwargs: Any) -> Rig:
        rig = Rig(context, executor, overrides, **kwargs)
        rigs.append(rig)
        return rig
    yield make
    for rig in rigs:
        rig.close()


def p(name: str, value: Any) -> Parameter:
    """Shorthand for a parameter override."""
    return Parameter(name, value=value)


@pytest.mark.slow
def test_commanded_circle_appears_in_odom(rig_factory: Any) -> None:
    """v=0.5, omega=0.5 for one period: every pose on the circle R=1 about (0, 1), closed."""
    rig = rig_factory(p('cmd_vel_timeout', 0.0), p('publish_rate', 10.0))
    first = rig.odom[-1]
    assert (first.pose.pose.position.x, first.pose.pose.position.y, _yaw(first)) == (0, 0, 0)
    rig.command(0.5, 0.5)
    period = 2 * math.pi / 0.5
    steps = int(round(period / 0.1))
    rig.tick(steps, 0.1)
    circle = rig.odom[-steps:]
    for k, msg in enumerate(circle, start=1):
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        assert math.hypot(x, y - 1.0) == pytest.approx(1.0, abs=1e-3)
        assert math.cos(_yaw(msg) - 0.05 * k) == pytest.approx(1.0)  # omega t, wrapped
        assert msg.twist.twist.linear.x == pytest.approx(0.5)
        assert msg.twist.twist.angular.z == pytest.approx(0.5)
    last = circle[-1].pose.pose.position
    arc_short = 0.5 * (period - steps * 0.1)  # 126 steps overshoot the period by 0.0074 s
    assert math.hypot(last.x, last.y) == pytest.approx(abs(arc_short), abs=2e-3)
    ys = [m.pose.pose.position.y for m in circle]
    assert max(ys) == pytest.approx(2.0, abs=1e-2)
    assert circle[-1].header.frame_id == 'odom' and circle[-1].child_frame_id == 'base_link'
    diag = spec_map(BASE_PARAMS)['pose_covariance_diagonal'].default
    assert [circle[-1].pose.covariance[7 * i] for i in range(6)] == pytest.approx(diag)


def test_joint_angles_agree_with_odometry(rig_factory: Any) -> None:
    """Eq. 1.5 on the accumulated wheel angles gives the distance and heading odom shows."""
    r, sep = 0.04, 0.25
    rig = rig_factory(p('wheel_radius', r), p('wheel_separation', sep),
                      p('cmd_vel_timeout', 0.0), p('integration_method', 'exact'),
                      p('left_wheel_joint', 'wl'), p('right_wheel_joint', 'wr'))
    rig.command(0.3, -0.8)
    rig.tick(50)
    joints = rig.joints[-1]
    assert list(joints.name) == ['wl', 'wr']
    phi_l, phi_r = joints.position
    w_l, w_r = joints.velocity
    assert w_r == pytest.approx((0.3 + (-0.8) * sep / 2) / r)  # eq. 1.6
    assert w_l == pytest.approx((0.3 - (-0.8) * sep / 2) / r)
    distance = r * (phi_r + phi_l) / 2
    heading = r * (phi_r - phi_l) / sep
    assert distance == pytest.approx(0.3 * 50 * 0.02)
    assert heading == pytest.approx(-0.8 * 50 * 0.02)
    odom = rig.odom[-1]
    assert _yaw(odom) == pytest.approx(heading)
    radius = 0.3 / 0.8  # exact arc: chord from the origin, turning right
    chord = 2 * radius * math.sin(abs(heading) / 2)
    assert math.hypot(odom.pose.pose.position.x, odom.pose.pose.position.y) \
        == pytest.approx(chord)
    assert list(joints.effort) == [0.0, 0.0]


def test_timeout_stops_the_base(rig_factory: Any) -> None:
    """A command older than cmd_vel_timeout brings the base to rest; the pose then holds."""
    rig = rig_factory(p('cmd_vel_timeout', 0.5))
    rig.command(0.4, 0.0)
    rig.tick(50)  # 1.0 s
    moving = [m for m in rig.odom[1:] if m.twist.twist.linear.x != 0.0]
    assert moving and all(m.twist.twist.linear.x == pytest.approx(0.4) for m in moving)
    last_moving = _stamp_ns(moving[-1])
    assert (last_moving - T0) / NS == pytest.approx(0.5, abs=0.021)
    resting = rig.odom[-10:]
    assert all(m.twist.twist.linear.x == 0.0 for m in resting)
    xs = {m.pose.pose.position.x for m in resting}
    assert len(xs) == 1 and xs.pop() == pytest.approx(0.4 * 0.5, abs=0.4 * 0.021)


def test_nan_and_inf_commands_are_ignored(rig_factory: Any, capfd: Any) -> None:
    """Non-finite commands are dropped with a warning; the last good command stays."""
    rig = rig_factory(p('cmd_vel_timeout', 0.0))
    rig.command(0.2, 0.1)
    rig.tick(5)
    rig.command(float('nan'), 0.1)
    rig.command(0.2, float('inf'))
    rig.tick(5)
    assert rig.base.last_command == (0.2, 0.1)
    for msg in rig.odom:
        values = [msg.pose.pose.position.x, msg.pose.pose.position.y, _yaw(msg),
                  msg.twist.twist.linear.x, msg.twist.twist.angular.z]
        assert all(math.isfinite(v) for v in values)
    assert rig.odom[-1].twist.twist.linear.x == pytest.approx(0.2)
    assert all(math.isfinite(v) for j in rig.joints for v in [*j.position, *j.velocity])
    assert 'cmd_vel dropped: non-finite' in capfd.readouterr().err


def test_auto_type_with_twist_publisher(rig_factory: Any) -> None:
    """
    cmd_vel_type auto subscribes Twist when a Twist publisher is there.

    Nav2 Jazzy: nav2_util include/nav2_util/twist_publisher.hpp / twist_subscriber.hpp send
    Twist with ``enable_stamped_cmd_vel: false``, its default in Jazzy.
    """
    rig = rig_factory(cmd_type=Twist)
    assert rig.base.cmd_vel_type == 'twist'
    rig.command(0.5, 0.0)
    assert rig.tick(2).twist.twist.linear.x == pytest.approx(0.5)


def test_auto_type_switches_to_twist_stamped(rig_factory: Any, capfd: Any) -> None:
    """
    Only TwistStamped publishers on cmd_vel: auto switches and uses the stamp.

    Nav2 Kilted: nav2_util include/nav2_util/twist_publisher.hpp / twist_subscriber.hpp send
    TwistStamped with ``enable_stamped_cmd_vel: true``, its default from Kilted on.
    """
    rig = rig_factory(cmd_type=TwistStamped)
    assert rig.base.cmd_vel_type == 'twist'  # nothing seen yet at start: Twist
    # the node's graph must know the publisher before node time runs (discovery takes wall time)
    assert spin_until(rig.executor, lambda: rig.base.count_publishers('cmd_vel') >= 1)
    for _ in range(3 * 50):  # auto looks at the publishers once a second of node time
        if rig.base.cmd_vel_type == 'twist_stamped':
            break
        rig.tick()
    assert rig.base.cmd_vel_type == 'twist_stamped'
    assert 'switching from geometry_msgs/msg/Twist' in capfd.readouterr().err
    rig.command(0.5, 0.25)  # zero stamp: now
    assert rig.tick(2).twist.twist.angular.z == pytest.approx(0.25)


def test_twist_stamped_stamp_drives_the_timeout(rig_factory: Any) -> None:
    """A TwistStamped older than the timeout is stale at once; a fresh one moves the base."""
    rig = rig_factory(p('cmd_vel_type', 'twist_stamped'), p('cmd_vel_timeout', 0.5),
                      cmd_type=TwistStamped)
    rig.command(0.5, 0.0, stamp_ns=rig.now - NS)  # one second old
    assert rig.tick(3).twist.twist.linear.x == 0.0
    rig.command(0.5, 0.0, stamp_ns=rig.now)
    assert rig.tick(3).twist.twist.linear.x == pytest.approx(0.5)


def test_bad_parameter_refused_in_process(context: Any) -> None:
    """An unknown integration method stops the constructor with a ParameterError."""
    with pytest.raises(ParameterError, match="'integration_method' = 'rk4'.*euler"):
        BaseNode(context=context, parameter_overrides=[p('integration_method', 'rk4')])


@pytest.mark.slow
def test_bad_parameter_at_start_exits_2_with_one_line() -> None:
    """base_node -p wheel_radius:=-0.1 exits 2 with one line naming value and range."""
    proc = subprocess.run([BASE_NODE, '--ros-args', '-p', 'wheel_radius:=-0.1'],
                          env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'wheel_radius' in lines[0] and '-0.1' in lines[0] and '[0.001, 10]' in lines[0]
    assert 'Traceback' not in proc.stderr


@pytest.mark.slow
def test_a_namespace_too_long_for_the_nodes_names_exits_2_with_one_line() -> None:
    """A namespace rcl refuses once expanded (the parameter services) is one line, exit 2."""
    proc = subprocess.run([BASE_NODE, '--ros-args', '-r', '__ns:=/' + 'n' * 236],
                          env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert 'should not exceed' in lines[0]


def test_bad_parameter_at_run_time_refused_with_reason(rig_factory: Any) -> None:
    """The set-parameters service refuses with the start-up reason; good changes apply."""
    rig = rig_factory()
    client = AsyncParameterClient(rig.io, 'base_node')
    assert spin_until(rig.executor, client.services_are_ready)
    future = client.set_parameters([p('wheel_radius', -0.1)])
    assert spin_until(rig.executor, future.done)
    result, = future.result().results
    assert not result.successful
    with pytest.raises(ParameterError) as info:
        spec_map(BASE_PARAMS)['wheel_radius'].validate(-0.1)
    assert result.reason == str(info.value)
    assert rig.base.simulator.config.geometry.wheel_radius == 0.05
    future = client.set_parameters([p('wheel_radius', 0.1), p('odom_frame_id', 'world')])
    assert spin_until(rig.executor, future.done)
    assert all(r.successful for r in future.result().results)
    assert rig.base.simulator.config.geometry.wheel_radius == 0.1
    assert rig.tick().header.frame_id == 'world'


def test_reset_returns_to_initial_pose(rig_factory: Any) -> None:
    """reset_odometry (in the robot's namespace) puts the pose back to initial_pose."""
    rig = rig_factory(p('initial_pose', [1.0, -2.0, 0.5]), p('cmd_vel_timeout', 0.0))
    start = rig.odom[-1]
    assert (start.pose.pose.position.x, start.pose.pose.position.y) == (1.0, -2.0)
    assert _yaw(start) == pytest.approx(0.5)
    rig.command(0.5, 0.3)
    moved = rig.tick(20).pose.pose.position
    assert math.hypot(moved.x - 1.0, moved.y + 2.0) > 0.1
    client = rig.io.create_client(Trigger, 'reset_odometry')
    assert spin_until(rig.executor, client.service_is_ready)
    rig.command(0.0, 0.0)
    future = client.call_async(Trigger.Request())
    assert spin_until(rig.executor, future.done)
    assert future.result().success
    after = rig.tick()
    assert (after.pose.pose.position.x, after.pose.pose.position.y) \
        == pytest.approx((1.0, -2.0))
    assert _yaw(after) == pytest.approx(0.5)


def test_namespace_prefixes_topics_and_frames(rig_factory: Any) -> None:
    """Under /robot1 the topics and service move and the frames get the robot1/ prefix."""
    rig = rig_factory(namespace='robot1')
    topics = dict(rig.base.get_topic_names_and_types())
    assert '/robot1/odom' in topics and '/robot1/joint_states' in topics
    assert '/robot1/cmd_vel' in topics and '/odom' not in topics
    services = dict(rig.base.get_service_names_and_types())
    assert '/robot1/reset_odometry' in services
    odom = rig.odom[-1]
    assert odom.header.frame_id == 'robot1/odom' and odom.child_frame_id == 'robot1/base_link'


def test_explicit_frame_prefix_and_disable(rig_factory: Any) -> None:
    """tf_frame_prefix wins over the namespace; tf_frame_prefix_enable false removes it."""
    rig = rig_factory(p('tf_frame_prefix', 'r2'), namespace='robot1')
    assert rig.odom[-1].header.frame_id == 'r2/odom'
    rig2 = rig_factory(p('tf_frame_prefix_enable', False), namespace='robot3')
    assert rig2.odom[-1].child_frame_id == 'base_link'


def test_sim_time_still_clock_and_backwards_jump(rig_factory: Any, capfd: Any) -> None:
    """A still /clock moves nothing; a backwards jump warns, drops the step, keeps going."""
    rig = rig_factory(p('cmd_vel_timeout', 0.5))
    rig.command(0.5, 0.0)
    rig.tick(10)
    count = len(rig.odom)
    x_before = rig.odom[-1].pose.pose.position.x
    assert x_before == pytest.approx(0.5 * 0.2)
    for _ in range(20):  # the clock stands still: no tick, no motion
        rig.executor.spin_once(timeout_sec=0.01)
    assert len(rig.odom) == count
    jump_to = rig.now - 5 * NS
    rig.set_clock(jump_to)
    dropped = rig.tick()  # the first tick after the jump: warned, no motion, new stamp
    assert _stamp_ns(dropped) == jump_to + int(0.02 * NS)
    assert dropped.pose.pose.position.x == x_before
    assert 'clock jumped backwards by 4.980 s' in capfd.readouterr().err
    # still running, from the pose before the jump; the command received before the jump
    # never drives again (before the fix its age counted from the jump: 0.25 m more)
    rig.tick(34)
    assert rig.odom[-1].twist.twist.linear.x == 0.0
    assert rig.odom[-1].pose.pose.position.x == x_before
    rig.command(0.5, 0.0)
    after = rig.tick(4)
    assert after.pose.pose.position.x == pytest.approx(x_before + 4 * 0.02 * 0.5)
    assert all(math.isfinite(m.pose.pose.position.x) for m in rig.odom)


def test_ground_truth_matches_odometry_without_slip(rig_factory: Any) -> None:
    """ground_truth carries the true pose; with no slip it equals odometry."""
    rig = rig_factory(p('cmd_vel_timeout', 0.0))
    rig.command(0.3, 0.4)
    rig.tick(10)
    assert spin_until(rig.executor, lambda: rig.truth and
                      _stamp_ns(rig.truth[-1]) == rig.now)
    truth, odom = rig.truth[-1], rig.odom[-1]
    assert truth.pose.pose.position.x == pytest.approx(odom.pose.pose.position.x)
    assert truth.pose.pose.position.y == pytest.approx(odom.pose.pose.position.y)
    assert truth.twist.twist.angular.z == pytest.approx(0.4)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_signal_gives_clean_exit(sig: int) -> None:
    """SIGINT and SIGTERM end base_node with code 0 and no traceback."""
    code, err = signalled_exit([BASE_NODE], 'base_node ready', sig)
    assert code == 0, err
    assert 'Traceback' not in err
    assert err.count('tf2_msgs is not importable') <= 1


def test_overflowing_command_is_dropped_and_the_base_keeps_publishing(
        rig_factory: Any, capfd: Any) -> None:
    """
    A finite but absurd command (1e308) is dropped with a warning, as a NaN one is.

    Before: it was accepted, the pose became NaN from the next tick and odom went silent.
    """
    rig = rig_factory(p('cmd_vel_timeout', 0.0))
    rig.command(0.2, 0.1)
    rig.tick(3)
    rig.command(1e308, 1e308)
    rig.command(0.2, -2e4)
    after = rig.tick(5)
    assert rig.base.last_command == (0.2, 0.1)
    assert after.twist.twist.linear.x == pytest.approx(0.2)
    assert len(rig.odom) == 9  # the first tick, 3 and 5: one per tick, none skipped
    for msg in rig.odom:
        pose = (msg.pose.pose.position.x, msg.pose.pose.position.y, _yaw(msg))
        assert all(math.isfinite(v) for v in pose)
    err = capfd.readouterr().err
    assert 'cmd_vel dropped: linear.x=1e+308 is beyond the bound of 10000' in err


def test_forward_clock_jump_moves_no_further_than_the_timeout(rig_factory: Any) -> None:
    """/clock jumping an hour ahead: the command has timed out, so the base does not move."""
    rig = rig_factory(p('cmd_vel_timeout', 0.5))
    rig.command(0.4, 0.0)
    before = rig.tick(10).pose.pose.position.x  # 0.2 s of 0.4 m/s
    rig.set_clock(rig.now + 3600 * NS)
    jumped = rig.wait_odom(rig.now)
    assert jumped.pose.pose.position.x - before <= 0.4 * 0.5
    assert jumped.pose.pose.position.x == before  # the target at the tick is zero
    assert jumped.twist.twist.linear.x == 0.0
    assert rig.tick(3).pose.pose.position.x == before


@pytest.mark.parametrize('omega', [0.0, 0.25])
def test_forward_clock_jump_without_timeout_is_the_closed_form(
        rig_factory: Any, omega: float) -> None:
    """With the timeout off, an hour's jump moves exactly the held command's arc (eq. 1.9)."""
    rig = rig_factory(p('cmd_vel_timeout', 0.0), p('integration_method', 'exact'))
    rig.command(0.4, omega)
    start = rig.tick()
    x0, y0, th0 = start.pose.pose.position.x, start.pose.pose.position.y, _yaw(start)
    rig.set_clock(rig.now + 3600 * NS)
    end = rig.wait_odom(rig.now)
    dt = 3600.0
    if omega == 0.0:
        x, y = x0 + 0.4 * dt * math.cos(th0), y0 + 0.4 * dt * math.sin(th0)
    else:
        r = 0.4 / omega
        x = x0 + r * (math.sin(th0 + omega * dt) - math.sin(th0))
        y = y0 - r * (math.cos(th0 + omega * dt) - math.cos(th0))
    assert end.pose.pose.position.x == pytest.approx(x, abs=1e-6)
    assert end.pose.pose.position.y == pytest.approx(y, abs=1e-6)
    assert end.twist.twist.linear.x == pytest.approx(0.4)


@pytest.mark.parametrize('in_flight', [False, True])
@pytest.mark.slow
def test_clock_stopping_and_resuming(rig_factory: Any, in_flight: bool) -> None:
    """
    /clock stops (no ticks, nothing moves), then resumes from where it stood.

    With a command sent while it stood still, the command is stamped with the stopped time
    and drives the base once time moves again, until its timeout.
    """
    rig = rig_factory(p('cmd_vel_timeout', 0.5))
    rig.command(0.5, 0.0)
    x = rig.tick(10).pose.pose.position.x
    rig.tick(40)  # timed out: at rest
    x = rig.odom[-1].pose.pose.position.x
    count = len(rig.odom)
    if in_flight:
        rig.command(0.3, 0.0)  # the clock stands still: stamped with the stopped time
    for _ in range(25):  # about half a second of wall time, no /clock
        rig.executor.spin_once(timeout_sec=0.02)
    assert len(rig.odom) == count
    assert rig.odom[-1].pose.pose.position.x == x
    resumed = rig.tick(5)
    assert len(rig.odom) == count + 5
    if in_flight:
        assert resumed.twist.twist.linear.x == pytest.approx(0.3)
        assert resumed.pose.pose.position.x == pytest.approx(x + 0.3 * 0.1)
        rig.tick(30)  # then the command times out, 0.5 s of sim time after its stamp
        assert rig.odom[-1].twist.twist.linear.x == 0.0
        assert rig.odom[-1].pose.pose.position.x == pytest.approx(x + 0.3 * 0.5, abs=0.007)
    else:
        assert resumed.twist.twist.linear.x == 0.0
        assert resumed.pose.pose.position.x == x


def test_non_finite_state_is_reported_once_and_publishing_goes_on(
        rig_factory: Any, capfd: Any) -> None:
    """A tick undone by the core (here: a dt of 1e308 s) is reported once; odom keeps coming."""
    rig = rig_factory(p('cmd_vel_timeout', 0.0))
    rig.command(0.5, 0.0)
    before = rig.tick(3).pose.pose.position.x
    for _ in range(2):  # two ticks no clock can give, through the node's own simulator (at
        # the node's time: 1e308 s ahead, the next tick would be a backwards jump, which forgets
        # the held command)
        rig.base.simulator.step(rig.now * 1e-9, 1e308)
    after = rig.tick(3)
    assert rig.base.simulator.recoveries == 2
    assert after.pose.pose.position.x == pytest.approx(before + 3 * 0.02 * 0.5)
    err = capfd.readouterr().err
    assert err.count('simulator state became non-finite') == 1
    assert 'reset to the last finite pose' in err
