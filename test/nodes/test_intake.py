"""
The one command intake (nodes/intake.py), each case run on both nodes.

Two robots, ``r0`` and ``r1`` under ``/site``, are either one ``fleet_node`` (robots r0, r1)
or two ``base_node`` s in ``/site/r0`` and ``/site/r1``: base_node is the fleet case N = 1, so
the same topics, services, words and behaviour are expected of both. In-process, under
``use_sim_time``, every tick driven by ``/clock`` from the test.
"""

from pathlib import Path
import signal
import struct
import subprocess
import sys
import time
from typing import Any, Dict, List, Sequence

from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import Twist, TwistStamped
from helpers import drive_clock, ros_env, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros

NS = 1_000_000_000
T0 = 100 * NS
DT = 20_000_000
ROBOTS = ['r0', 'r1']
POSES = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
NODES = ['base', 'fleet']
BIN = Path(sys.executable).parent  # the venv's console scripts


def _stamp(header: Any) -> int:
    return header.stamp.sec * NS + header.stamp.nanosec


def twist_be(v: float, omega: float) -> bytes:
    """Return a Twist as big-endian CDR (encapsulation 00 00), which rclpy reads too."""
    return b'\x00\x00\x00\x00' + struct.pack('>6d', v, 0.0, 0.0, 0.0, 0.0, omega)


def twist_stamped_be(v: float, omega: float, stamp_ns: int, frame: str = '') -> bytes:
    """Return a TwistStamped as big-endian CDR."""
    sec, nsec = divmod(stamp_ns, NS)
    text = frame.encode() + b'\x00'
    head = struct.pack('>iII', sec, nsec, len(text)) + text
    head += bytes(-len(head) % 8)
    return b'\x00\x00\x00\x00' + head + struct.pack('>6d', v, 0.0, 0.0, 0.0, 0.0, omega)


class Robots:
    """r0 and r1 under /site as one fleet_node or two base_nodes, and a rig that drives them."""

    def __init__(self, context: Any, executor: Any, which: str,
                 overrides: Sequence[Parameter] = (), cmd_type: type = Twist,
                 tf2_msgs: Any = None) -> None:
        """Create the node(s) and the rig; wait for discovery; deliver the first tick at T0."""
        self.which = which
        self.executor = executor
        common = [Parameter('use_sim_time', value=True), *overrides]
        if which == 'fleet':
            self.nodes = [FleetNode(context=context, namespace='/site', parameter_overrides=[
                Parameter('robots', value=ROBOTS),
                Parameter('initial_poses', value=[x for pose in POSES for x in pose]),
                *common])]
        else:
            self.nodes = [BaseNode(context=context, namespace=f'/site/{robot}',
                                   parameter_overrides=[Parameter('initial_pose', value=pose),
                                                        *common])
                          for robot, pose in zip(ROBOTS, POSES)]
        self.rig = rclpy.create_node('rig', context=context)
        self.clock = self.rig.create_publisher(Clock, '/clock', 10)
        self.odom: Dict[str, List[Odometry]] = {r: [] for r in ROBOTS}
        subs = [self.rig.create_subscription(Odometry, f'/site/{r}/odom', self.odom[r].append,
                                             100) for r in ROBOTS]
        self.cmd = {r: self.rig.create_publisher(cmd_type, f'/site/{r}/cmd_vel', 10)
                    for r in ROBOTS}
        self.tf: Dict[str, List[Any]] = {}
        if tf2_msgs is not None:
            for topic in ['/tf', '/site/r0/tf', '/site/r1/tf']:
                self.tf[topic] = []
                self.rig.create_subscription(tf2_msgs.TFMessage, topic, self.tf[topic].append,
                                             100)
        for node in self.nodes:
            executor.add_node(node)
        executor.add_node(self.rig)
        assert spin_until(executor, lambda: (
            all(s.get_publisher_count() >= 1 for s in subs)
            and all(c.get_subscription_count() >= 1 for c in self.cmd.values())
            and self.clock.get_subscription_count() >= len(self.nodes)), timeout=30)
        self.now = T0 - DT
        self.tick()

    def handled(self) -> int:
        """Return the cmd_vel messages the node(s) have taken so far."""
        return sum(node.commands_handled for node in self.nodes)

    def send(self, robot: str, msg: Any) -> None:
        """Publish one command (a message or raw CDR bytes) and wait until it can be taken."""
        before = self.handled()
        self.cmd[robot].publish(msg)
        assert self.cmd[robot].wait_for_all_acked(Duration(seconds=10))
        if self.which == 'base':  # taken on arrival: wait for it (the fleet drains at the tick)
            assert spin_until(self.executor, lambda: self.handled() > before)

    def tick(self, n: int = 1) -> None:
        """Advance /clock n times by one tick; wait for every robot's odom of each tick."""
        for _ in range(n):
            self.now += DT
            drive_clock(self.executor, self.clock, self.nodes, self.now)
            assert spin_until(self.executor, lambda: all(
                self.odom[r] and _stamp(self.odom[r][-1].header) == self.now for r in ROBOTS))

    def last(self, robot: str) -> Odometry:
        """Return the robot's last odometry."""
        return self.odom[robot][-1]

    def close(self) -> None:
        """Destroy every node."""
        for node in [*self.nodes, self.rig]:
            self.executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def robots(context: Any, executor: Any) -> Any:
    """Build :class:`Robots` on the test's context; destroy them afterwards."""
    made: List[Robots] = []

    def make(which: str, *overrides: Parameter, **kwargs: Any) -> Robots:
        made.append(Robots(context, executor, which, overrides, **kwargs))
        return made[-1]
    yield make
    for rig in made:
        rig.close()


def p(name: str, value: Any) -> Parameter:
    """Shorthand for a parameter override."""
    return Parameter(name, value=value)


def twist(v: float, omega: float = 0.0) -> Twist:
    """Return a Twist."""
    msg = Twist()
    msg.linear.x, msg.angular.z = v, omega
    return msg


def twist_stamped(v: float, omega: float, stamp_ns: int) -> TwistStamped:
    """Return a TwistStamped."""
    msg = TwistStamped()
    msg.twist.linear.x, msg.twist.angular.z = v, omega
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
    return msg


@pytest.mark.parametrize('which', NODES)
def test_a_bad_record_on_r0_does_not_stop_r1(robots: Any, which: str, capfd: Any) -> None:
    """2-byte and PL_CDR records on r0 are refused for r0 only; r1 moves; r0 takes good ones."""
    rig = robots(which, p('cmd_vel_timeout', 0.0), p('cmd_vel_type', 'twist'))
    rig.send('r0', b'\x00\x01')
    rig.send('r0', b'\x00\x03\x00\x00' + bytes(48))  # PL_CDR_LE
    rig.send('r1', twist(0.5))
    rig.tick(5)
    assert rig.last('r1').pose.pose.position.x == pytest.approx(5 * 0.02 * 0.5)
    assert rig.last('r0').pose.pose.position.x == 0.0
    rig.send('r0', b'\x00\x01')
    rig.send('r0', twist(0.25))  # the good record after a bad one is taken
    rig.tick(4)
    assert rig.last('r0').pose.pose.position.x == pytest.approx(4 * 0.02 * 0.25)
    err = capfd.readouterr().err
    dropped = [line for line in err.splitlines() if 'cmd_vel dropped: ' in line]
    assert len(dropped) == 1, err  # the first report at once, the rest within 5 s wait
    assert 'a 2-byte record is not CDR (no encapsulation header)' in dropped[0]
    assert 'encapsulation PL_CDR_LE is not plain CDR (CDR_LE or CDR_BE)' in dropped[0]
    if which == 'fleet':
        assert dropped[0].count(' for r0') == 2 and 'r1' not in dropped[0]
    assert dropped[0].endswith('keeping the last good command')


@pytest.mark.parametrize('which', NODES)
def test_problems_still_pending_when_the_node_stops_are_logged(robots: Any, which: str,
                                                               capfd: Any) -> None:
    """A refusal within 5 s of the last report, throttled, is logged as the node stops."""
    rig = robots(which, p('cmd_vel_timeout', 0.0), p('cmd_vel_type', 'twist'))
    rig.send('r0', b'\x00\x01')
    rig.tick(2)
    rig.send('r0', twist(float('nan')))
    rig.tick(2)
    running = capfd.readouterr().err
    assert running.count('cmd_vel dropped: ') == 1 and 'non-finite' not in running, running
    rig.close()
    stopped = [line for line in capfd.readouterr().err.splitlines()
               if 'cmd_vel dropped: ' in line]
    assert len(stopped) == 1 and 'linear.x' in stopped[0], stopped


def _lines_said(executor: Any, capfd: Any, node: Any, rig_name: str, publishers: List[tuple],
                marker: str) -> List[str]:
    """
    Spin ``node`` beside publishers of a context of its own until ``marker`` is logged.

    Then two more rounds of the node's looking at publishers; return the lines with ``marker``.
    A participant of its own: one may not hold a topic of two types.
    """
    own = rclpy.Context()
    rclpy.init(context=own)
    rig = rclpy.create_node(rig_name, context=own)
    for msg_type, topic, qos in publishers:
        rig.create_publisher(msg_type, topic, qos)
    executor.add_node(node)
    err: List[str] = []
    try:
        def said() -> bool:
            err.append(capfd.readouterr().err)
            return marker in ''.join(err)
        assert spin_until(executor, said)
        spin_until(executor, lambda: False, timeout=2.5)  # two more rounds of looking
        err.append(capfd.readouterr().err)
    finally:
        executor.remove_node(node)
        rig.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=own)
    return [line for line in ''.join(err).splitlines() if marker in line]


@pytest.mark.parametrize('which', NODES)
def test_a_fixed_type_with_only_publishers_of_the_other_says_so_once(
        context: Any, executor: Any, which: str, capfd: Any) -> None:
    """cmd_vel_type twist, a TwistStamped publisher on b's cmd_vel only: one warning, for b."""
    fixed = [Parameter('cmd_vel_type', value='twist')]
    node = BaseNode(context=context, namespace='/yard/b', parameter_overrides=fixed) \
        if which == 'base' else FleetNode(context=context, namespace='/yard', parameter_overrides=[
            *fixed, Parameter('robots', value=['a', 'b'])])
    lines = _lines_said(executor, capfd, node, 'typed_rig', [
        (Twist, '/yard/a/cmd_vel', 10), (TwistStamped, '/yard/b/cmd_vel', 10)],
        'cmd_vel_type twist: ')
    assert len(lines) == 1, lines
    assert lines[0].endswith('cmd_vel_type twist: only publishers of '
                             'geometry_msgs/msg/TwistStamped on cmd_vel'
                             + (' for b' if which == 'fleet' else '')
                             + '; no command of theirs is taken (cmd_vel_type auto follows '
                             'the publishers)'), lines[0]


@pytest.mark.parametrize('which', NODES)
@pytest.mark.parametrize('cmd_vel_type', ['auto', 'twist'])
def test_a_best_effort_cmd_vel_publisher_is_named_once(
        context: Any, executor: Any, which: str, cmd_vel_type: str, capfd: Any) -> None:
    """A best-effort publisher on b's cmd_vel (never received: reliable): one line, for b."""
    given = [Parameter('cmd_vel_type', value=cmd_vel_type)]
    node = BaseNode(context=context, namespace='/yard/b', parameter_overrides=given) \
        if which == 'base' else FleetNode(context=context, namespace='/yard', parameter_overrides=[
            *given, Parameter('robots', value=['a', 'b'])])
    lines = _lines_said(executor, capfd, node, 'teleop', [
        (Twist, '/yard/a/cmd_vel', 10),
        (Twist, '/yard/b/cmd_vel',
         QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))],
        'cmd_vel QoS: ')
    assert len(lines) == 1, lines
    assert lines[0].endswith('cmd_vel QoS: /teleop publishes best effort, and cmd_vel '
                             'is subscribed reliable' + (' for b' if which == 'fleet' else '')
                             + '; none of their commands is received (publish cmd_vel '
                             'reliable)'), lines[0]


@pytest.mark.parametrize('which', NODES)
def test_big_endian_cdr_is_read_by_both(robots: Any, which: str) -> None:
    """Big-endian Twist and TwistStamped records drive the robot as little-endian ones do."""
    rig = robots(which, p('cmd_vel_timeout', 0.0), p('cmd_vel_type', 'twist_stamped'),
                 cmd_type=TwistStamped)
    rig.send('r0', twist_stamped_be(0.5, 0.25, rig.now, 'base_link'))
    rig.send('r1', twist_stamped(0.5, 0.25, rig.now))
    rig.tick(3)
    for robot in ROBOTS:
        odom = rig.last(robot)
        assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) \
            == pytest.approx((0.5, 0.25), abs=1e-12), robot
    assert rig.last('r0').pose.pose.position.x == pytest.approx(
        rig.last('r1').pose.pose.position.x, abs=1e-12)


@pytest.mark.parametrize('which', NODES)
def test_big_endian_twist_is_read_by_both(robots: Any, which: str) -> None:
    """A big-endian Twist (no header) moves r0."""
    rig = robots(which, p('cmd_vel_timeout', 0.0), p('cmd_vel_type', 'twist'))
    rig.send('r0', twist_be(0.4, -0.5))
    rig.tick(2)
    odom = rig.last('r0')
    assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) \
        == pytest.approx((0.4, -0.5), abs=1e-12)


@pytest.mark.parametrize('which', NODES)
def test_an_hour_ahead_stamp_does_not_defeat_the_timeout(robots: Any, which: str,
                                                         capfd: Any) -> None:
    """A wall-stamped teleop into a node on sim time: the receive time is used, and said."""
    rig = robots(which, p('cmd_vel_timeout', 0.5), p('cmd_vel_type', 'twist_stamped'),
                 cmd_type=TwistStamped)
    rig.send('r0', twist_stamped(0.4, 0.0, rig.now + 3600 * NS))
    rig.tick(50)  # 1 s
    moving = [m for m in rig.odom['r0'] if m.twist.twist.linear.x != 0.0]
    assert moving and rig.last('r0').twist.twist.linear.x == 0.0
    assert (_stamp(moving[-1].header) - T0) / NS <= 0.5 + 2 * DT / NS
    assert rig.last('r0').pose.pose.position.x == pytest.approx(0.4 * 0.5, abs=0.4 * 0.05)
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if 'cmd_vel stamp not believed: ' in line]
    assert len(lines) == 1, err
    assert 's ahead of the node clock (more than 1 s)' in lines[0]
    assert lines[0].endswith('; using the receive time')
    if which == 'fleet':
        assert 'for r0' in lines[0]


@pytest.mark.parametrize('which', NODES)
def test_reset_service_is_reset_odometry_in_the_robot_namespace(robots: Any,
                                                                which: str) -> None:
    """One rule: /site/<robot>/reset_odometry, whether the robot is a base_node or in a fleet."""
    rig = robots(which, p('cmd_vel_timeout', 0.0))
    rig.send('r1', twist(0.5))
    rig.send('r0', twist(0.5))
    rig.tick(5)
    rig.send('r1', twist(0.0))  # at rest, then reset
    rig.tick()
    assert rig.last('r1').pose.pose.position.x > 0.0
    services = dict(rig.rig.get_service_names_and_types())
    assert '/site/r0/reset_odometry' in services and '/site/r1/reset_odometry' in services
    client = rig.rig.create_client(Trigger, '/site/r1/reset_odometry')
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(Trigger.Request())

    def answered() -> bool:
        if not future.done():
            rig.tick()  # the fleet answers from its tick
        return future.done()
    assert spin_until(rig.executor, answered, timeout=30)
    assert future.result().success
    rig.tick()
    assert rig.last('r1').pose.pose.position.x == 0.0
    assert rig.last('r1').pose.pose.position.y == 1.0
    assert rig.last('r0').pose.pose.position.x > 0.0


@pytest.mark.parametrize('layout', ['/tf', 'tf'])
@pytest.mark.parametrize('which', NODES)
def test_tf_layouts(robots: Any, which: str, layout: str, tf2_msgs: Any) -> None:
    """tf_topic /tf: every robot on /tf; tf: each robot's transform on /site/<robot>/tf only."""
    rig = robots(which, p('tf_topic', layout), tf2_msgs=tf2_msgs)
    rig.tick(3)
    assert spin_until(rig.executor, lambda: all(
        any(t.child_frame_id == f'site/{r}/base_link' for m in msgs for t in m.transforms)
        for r in ROBOTS for msgs in ([rig.tf['/tf']] if layout == '/tf'
                                     else [rig.tf[f'/site/{r}/tf']])))
    if layout == '/tf':
        assert not rig.tf['/site/r0/tf'] and not rig.tf['/site/r1/tf']
        if which == 'fleet':  # one message carries every robot
            assert [t.child_frame_id for t in rig.tf['/tf'][-1].transforms] \
                == ['site/r0/base_link', 'site/r1/base_link']
    else:
        assert not rig.tf['/tf']
        for robot in ROBOTS:
            for msg in rig.tf[f'/site/{robot}/tf']:
                assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] \
                    == [(f'site/{robot}/odom', f'site/{robot}/base_link')]
    r1 = [t for m in rig.tf['/site/r1/tf' if layout == 'tf' else '/tf'] for t in m.transforms
          if t.child_frame_id == 'site/r1/base_link']
    assert r1 and all(t.transform.translation.y == 1.0 for t in r1)


@pytest.mark.parametrize('override', [p('tf_frame_prefix', 'fleet'),
                                      p('tf_frame_prefix_enable', False)])
def test_a_fleet_sharing_frames_on_one_tree_is_refused(context: Any,
                                                       override: Parameter) -> None:
    """
    Robots with the same frames on one /tf: refused at start, at run time; fine on tf per robot.

    fleet_node only: two base_nodes are two processes that cannot see each other's prefix.
    """
    def fleet(*extra: Parameter) -> FleetNode:
        return FleetNode(context=context, namespace='/site', parameter_overrides=[
            p('robots', ROBOTS), p('initial_poses', [0.0] * 6), *extra])
    with pytest.raises(ParameterError, match=override.name) as refused:
        fleet(override)
    assert 'gives several robots the same frames' in str(refused.value)
    assert 'tf_topic: tf' in str(refused.value)
    fleet(override, p('tf_topic', 'tf')).destroy_node()
    fleet(override, p('enable_odom_tf', False)).destroy_node()
    node = fleet()
    try:
        result = node.set_parameters([override])[0]
        assert not result.successful and 'same frames' in result.reason
        assert node.params[override.name] != override.value
    finally:
        node.destroy_node()


@pytest.mark.parametrize('which', NODES)
def test_a_backwards_clock_jump_drops_the_step_and_the_held_command(robots: Any, which: str,
                                                                    capfd: Any) -> None:
    """
    The same words in both; no motion over the jump, nor after it.

    The held command was received before the jump and never drives again (before the fix it
    drove 0.25 m, its age counted from the jump).
    """
    rig = robots(which, p('cmd_vel_timeout', 0.5))
    rig.send('r0', twist(0.5))
    rig.tick(10)
    x = rig.last('r0').pose.pose.position.x
    rig.now -= 5 * NS
    drive_clock(rig.executor, rig.clock, rig.nodes, rig.now)  # the timer re-arms on it
    rig.tick()  # the first tick after the jump
    assert rig.last('r0').pose.pose.position.x == x
    assert 'clock jumped backwards by 4.980 s; step dropped, re-anchored on the new time' \
        in capfd.readouterr().err
    rig.tick(40)
    assert rig.last('r0').twist.twist.linear.x == 0.0
    assert rig.last('r0').pose.pose.position.x == x
    rig.send('r0', twist(0.5))  # a new command drives
    rig.tick(5)
    assert rig.last('r0').pose.pose.position.x > x


@pytest.mark.parametrize('which', NODES)
def test_a_command_received_just_before_a_backwards_jump_never_drives(robots: Any,
                                                                      which: str) -> None:
    """
    A command taken at the first tick after the jump, but received before it, does not drive.

    base_node takes it on arrival (its receipt is before the jump, so the core forgets it);
    fleet_node drains it at the tick. Before the fix the fleet counted its receipt from the
    tick after the jump, so it drove 0.5 s (0.25 m) with no command after the jump.
    """
    rig = robots(which, p('cmd_vel_timeout', 0.5))
    rig.send('r0', twist(0.5))
    rig.tick(10)
    rig.send('r0', twist(0.5))  # received before the jump, taken at the tick after it
    x = rig.last('r0').pose.pose.position.x
    rig.now -= 5 * NS
    drive_clock(rig.executor, rig.clock, rig.nodes, rig.now)
    rig.tick(30)
    assert rig.last('r0').pose.pose.position.x == x
    assert rig.last('r0').twist.twist.linear.x == 0.0


def _clock_unspun(rig: Robots, ns: int) -> None:
    """Publish /clock = ns, spinning nothing, until every node's clock reads it (the follower)."""
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, NS)
    deadline = time.monotonic() + 10.0  # a hang guard
    while any(n.get_clock().now().nanoseconds != ns for n in rig.nodes):
        assert time.monotonic() < deadline, f'/clock {ns} never reached the node(s)'
        rig.clock.publish(msg)
        time.sleep(0.005)  # the publisher's pace, not an assertion


@pytest.mark.parametrize('which', NODES)
def test_a_command_still_waiting_at_the_first_tick_after_a_jump_never_drives(
        robots: Any, which: str) -> None:
    """
    A command that arrived before the jump and waits, untaken, until the tick after it.

    Nothing is spun from the command to that tick, so base_node too takes it at the tick (with
    the timer ready): like the fleet's drain, its unknown arrival counts as before the jump.
    Before the fix base_node counted it from the tick, so it drove 0.5 s after the jump.
    """
    rig = robots(which, p('cmd_vel_timeout', 0.5))
    rig.send('r0', twist(0.5))
    rig.tick(10)
    x = rig.last('r0').pose.pose.position.x
    rig.cmd['r0'].publish(twist(0.5))
    assert rig.cmd['r0'].wait_for_all_acked(Duration(seconds=10))  # waiting in the node's queue
    rig.now -= 5 * NS
    _clock_unspun(rig, rig.now)  # the timer re-arms on it
    rig.now += DT
    _clock_unspun(rig, rig.now)  # and is due
    assert spin_until(rig.executor, lambda: _stamp(rig.last('r0').header) == rig.now)
    rig.tick(30)
    assert rig.last('r0').pose.pose.position.x == x
    assert rig.last('r0').twist.twist.linear.x == 0.0


def _console(which: str) -> List[str]:
    common = ['-p', 'cmd_vel_type:=twist_stamped', '-p', 'cmd_vel_timeout:=0.5']
    if which == 'base':
        return [str(BIN / 'base_node'), '--ros-args', '-r', '__ns:=/site/r0', *common]
    return [str(BIN / 'fleet_node'), '--ros-args', '-r', '__ns:=/site', '-p', 'robots:=[r0]',
            '-p', 'initial_poses:=[0.0, 0.0, 0.0]', *common]


@pytest.mark.parametrize('which', NODES)
@pytest.mark.slow
def test_off_sim_time_an_hour_ahead_stamp_stops_once_commands_stop(context: Any,
                                                                   executor: Any,
                                                                   which: str) -> None:
    """The issue's run: wall-stamped an hour ahead, off sim time; the robot still stops."""
    proc = subprocess.Popen(_console(which), env=ros_env(), text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    node = rclpy.create_node('teleop', context=context)
    odom: List[Odometry] = []
    sub = node.create_subscription(Odometry, '/site/r0/odom', odom.append, 10)
    cmd = node.create_publisher(TwistStamped, '/site/r0/cmd_vel', 10)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: sub.get_publisher_count() >= 1
                          and cmd.get_subscription_count() >= 1, timeout=60)

        def moving() -> bool:
            cmd.publish(twist_stamped(0.4, 0.0, time.time_ns() + 3600 * NS))
            return bool(odom) and odom[-1].twist.twist.linear.x == pytest.approx(0.4)
        assert spin_until(executor, moving, timeout=30)
        # no more commands: the timeout counts from their receipt, not from an hour ahead
        assert spin_until(executor, lambda: odom[-1].twist.twist.linear.x == 0.0, timeout=30)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    assert 'cmd_vel stamp not believed: header.stamp 3' in err
    assert 's ahead of the node clock (more than 1 s)' in err


def test_the_fleet_asks_whether_sim_time_is_on_once_a_tick_whatever_its_robots_records(
        robots: Any, monkeypatch: Any) -> None:
    """
    The drain reads ``ros_time_is_active`` (a lock and a C call, 2 us) once a tick, not per robot.

    Asked only when a record waits (base_node's tick, nothing waiting, asks nothing), and then
    once for every robot of the fleet: before, once per robot with a record (2 us x 1000
    robots a tick).
    """
    from rclpy.clock import ROSClock

    rig = robots('fleet')
    for robot in ROBOTS:
        rig.send(robot, twist(0.3))
    calls: List[int] = []
    real = ROSClock.ros_time_is_active
    monkeypatch.setattr(ROSClock, 'ros_time_is_active',
                        property(lambda clock: calls.append(1) or real.fget(clock)))
    rig.tick()
    assert [rig.last(r).twist.twist.linear.x for r in ROBOTS] == [0.3, 0.3]
    assert len(calls) == 1, calls
    calls.clear()
    rig.tick()  # nothing waiting: not asked
    assert not calls
