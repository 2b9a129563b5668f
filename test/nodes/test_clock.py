"""
publish_clock and speed_factor (nodes/clock.py), each case run on base_node and fleet_node.

The node under test owns ``/clock``: nothing here publishes a clock. A follower node started
with ``use_sim_time`` subscribes to it, as any other node of a simulation would, and drives the
robot ``/c/r0`` (a ``base_node`` in ``/c/r0``, or a ``fleet_node`` in ``/c`` with the one robot
``r0``). No assertion is about wall-clock speed: the only wall-time figure is the ratio of
simulated to wall time seen by the follower, held within a factor of two of ``speed_factor``.
"""

from pathlib import Path
import subprocess
import sys
import threading
import time
from typing import Any, List, Tuple

from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import Twist
from helpers import drive_clock, publisher, ros_env, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.time import Time
from rclpy.waitable import NumberOfEntities
from rosgraph_msgs.msg import Clock

pytestmark = pytest.mark.ros

NS = 1_000_000_000
NODES = ['base', 'fleet']
SPEED = 4.0
RATE = 50.0
BASE_NODE = str(Path(sys.executable).parent / 'base_node')


def p(name: str, value: Any) -> Parameter:
    """Shorthand for a parameter override."""
    return Parameter(name, value=value)


def make_node(which: str, context: Any, *overrides: Parameter) -> Any:
    """Return robot /c/r0 as a base_node or as the one robot of a fleet_node."""
    if which == 'fleet':
        return FleetNode(context=context, namespace='/c', parameter_overrides=[
            p('robots', ['r0']), *overrides])
    return BaseNode(context=context, namespace='/c/r0', parameter_overrides=list(overrides))


def _stamp(header: Any) -> int:
    return header.stamp.sec * NS + header.stamp.nanosec


def _stamp_of(msg: Clock) -> int:
    return msg.clock.sec * NS + msg.clock.nanosec


@pytest.mark.slow
@pytest.mark.parametrize('which', NODES)
def test_the_node_owns_clock_at_speed_factor_and_use_sim_time_nodes_follow(
        context: Any, executor: Any, which: str) -> None:
    """/clock runs at about speed_factor x wall time from 0; odom and the follower are on it."""
    created = time.monotonic()
    node = make_node(which, context, p('publish_clock', True), p('speed_factor', SPEED),
                     p('publish_rate', RATE), p('cmd_vel_timeout', 0.0))
    follower = rclpy.create_node('follower', context=context,
                                 parameter_overrides=[p('use_sim_time', True)])
    seen: List[Tuple[float, int]] = []  # (monotonic s at receipt, /clock ns)
    odom: List[Odometry] = []
    clock_sub = follower.create_subscription(
        Clock, '/clock', lambda m: seen.append((time.monotonic(), _stamp_of(m))), 10)
    odom_sub = follower.create_subscription(Odometry, '/c/r0/odom', odom.append, 1000)
    cmd = follower.create_publisher(Twist, '/c/r0/cmd_vel', 10)
    try:
        executor.add_node(node)
        executor.add_node(follower)
        assert spin_until(executor, lambda: (
            clock_sub.get_publisher_count() >= 1 and odom_sub.get_publisher_count() >= 1
            and cmd.get_subscription_count() >= 1), timeout=30), 'discovery'
        msg = Twist()
        msg.linear.x = 0.5
        cmd.publish(msg)
        assert cmd.wait_for_all_acked(Duration(seconds=10))
        moving = [o for o in odom if o.twist.twist.linear.x == 0.5]

        def enough() -> bool:
            moving[:] = [o for o in odom if o.twist.twist.linear.x == 0.5]
            return follower.get_clock().now().nanoseconds >= 8 * NS and len(moving) >= 10
        assert spin_until(executor, enough, timeout=120), (len(seen), len(odom))
        sim_now = node.sim_clock.sim_ns
        wall = time.monotonic() - created
        follower_now = follower.get_clock().now().nanoseconds
    finally:
        for made in (node, follower):
            executor.remove_node(made)
            made.destroy_node()
    # /clock: from 0 (no more than SPEED x the wall time since the node was made: discovery
    # may take seconds on a loaded machine, so the first /clock seen may be late), never
    # backwards, at about SPEED x wall time as the follower sees it
    times = [ns for _, ns in seen]
    assert times == sorted(times) and times[-1] <= sim_now <= SPEED * wall * NS
    ratio = (times[-1] - times[0]) / NS / (seen[-1][0] - seen[0][0])
    assert SPEED / 2 < ratio < SPEED * 2, ratio
    # the follower's clock is the node's simulated time (not the wall clock's 1.8e9 s)
    assert 8 * NS <= follower_now <= sim_now
    # odom is stamped on the simulated time, at most once per tick of it (n ticks are due
    # (n - 1) periods apart; each is stamped when it runs, at or after its due time, and the
    # first may be up to a period late: the simulated time leaps when the executor starts,
    # and rcl skips the periods missed, so n - 1 < span / period + 1)...
    stamps = [_stamp(o.header) for o in odom]
    assert stamps == sorted(set(stamps)) and stamps[-1] <= sim_now
    assert len(odom) < (stamps[-1] - stamps[0]) / NS * RATE + 2
    # ...and the simulator steps over it: x grows by v times the stamps' difference
    first = moving[0]
    for later in moving[1:]:
        dt = (_stamp(later.header) - _stamp(first.header)) / NS
        assert later.pose.pose.position.x - first.pose.pose.position.x == \
            pytest.approx(0.5 * dt, abs=1e-9)


@pytest.mark.parametrize('which', NODES)
def test_bad_clock_settings_are_refused_with_one_line(context: Any, which: str) -> None:
    """speed_factor <= 0, or publish_clock with use_sim_time: refused at start and at run time."""
    with pytest.raises(ParameterError, match=r"'speed_factor' = 0.0 is invalid: must be \[0.001"):
        make_node(which, context, p('publish_clock', True), p('speed_factor', 0.0))
    with pytest.raises(ParameterError,
                       match="'publish_clock' = True is invalid: cannot be combined with "
                             'use_sim_time: true'):
        make_node(which, context, p('publish_clock', True), p('use_sim_time', True))
    node = make_node(which, context, p('publish_clock', True))
    try:
        refused = node.set_parameters([p('use_sim_time', True)])[0]
        assert not refused.successful and 'cannot be combined with use_sim_time' in \
            refused.reason
        assert not node.get_clock().now().nanoseconds > 1e6 * NS  # still the simulated time
        assert not node.set_parameters([p('speed_factor', -1.0)])[0].successful
        assert node.set_parameters([p('speed_factor', 2.5)])[0].successful
        assert node.sim_clock.speed_factor == 2.5
        assert not node.set_parameters([p('publish_clock', False)])[0].successful  # read-only
    finally:
        node.destroy_node()
    plain = make_node(which, context)
    try:  # the default: no clock of its own, the node clock as before
        assert plain.sim_clock is None
        with pytest.raises(AssertionError):
            publisher(plain, '/clock')
    finally:
        plain.destroy_node()


@pytest.mark.slow
def test_publish_clock_with_use_sim_time_exits_2_with_one_line() -> None:
    """base_node -p publish_clock:=true -p use_sim_time:=true exits 2, one line, no trace."""
    proc = subprocess.run([BASE_NODE, '--ros-args', '-p', 'publish_clock:=true', '-p',
                           'use_sim_time:=true'], env=ros_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "'publish_clock' = True is invalid: cannot be combined with use_sim_time" in lines[0]
    assert 'Traceback' not in proc.stderr


# -- use_sim_time: /clock followed off the executor (ClockFollower) ------------------------------

def _entities_of(waitables: Any) -> dict:
    total = sum((w.get_num_entities() for w in waitables), NumberOfEntities())
    return {name: getattr(total, name) for name in NumberOfEntities.__slots__}


def _wait_set_entities(node: Any) -> dict:
    """Count what rclpy's executor puts in its wait set for ``node`` (its public attributes)."""
    return {'subscriptions': sorted(sub.topic_name for sub in node.subscriptions),
            'timers': len(list(node.timers)), 'services': len(list(node.services)),
            'clients': len(list(node.clients)), 'guards': len(list(node.guards)),
            'waitable entities': _entities_of(node.waitables)}


@pytest.mark.parametrize('which', NODES)
def test_sim_time_adds_nothing_to_the_wait_set_and_no_event_handler_is_in_it(
        context: Any, which: str) -> None:
    """On sim time the executor waits on what it waits on off it: no /clock, no handlers."""
    counts = {}
    for sim in (False, True):
        node = make_node(which, context, p('use_sim_time', sim))
        try:
            counts[sim] = _wait_set_entities(node)
        finally:
            node.destroy_node()
    assert counts[True] == counts[False], counts
    assert '/clock' not in counts[True]['subscriptions']
    # no QoS event handler: the waitables put nothing in the wait set, base and fleet alike
    assert not any(counts[True]['waitable entities'].values()), counts


def _publish_until(pub: Any, ns: int, done: Any, timeout: float = 10.0) -> bool:
    """Publish /clock = ns until ``done()``, without spinning anything (a guard timeout)."""
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, NS)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if done():
            return True
        pub.publish(msg)
        time.sleep(0.005)  # the publisher's pace, not an assertion
    return bool(done())


@pytest.mark.parametrize('which', NODES)
def test_use_sim_time_follows_clock_without_the_executor_jumps_stands_and_switches(
        context: Any, executor: Any, which: str) -> None:
    """/clock moves the node clock unspun; jumps back; stands; use_sim_time off and on; stops."""
    node = make_node(which, context, p('use_sim_time', True), p('publish_rate', RATE),
                     p('cmd_vel_timeout', 0.0))
    peer = rclpy.create_node('clock_peer', context=context)
    clock_pub = peer.create_publisher(Clock, '/clock', 10)
    odom: List[int] = []
    peer.create_subscription(Odometry, '/c/r0/odom', lambda m: odom.append(_stamp(m.header)),
                             1000)
    now = node.get_clock().now
    destroyed = False
    try:
        assert spin_until(executor, lambda: clock_pub.get_subscription_count() >= 1, 30)
        # the node clock follows /clock with nobody spinning the node
        assert _publish_until(clock_pub, 1 * NS, lambda: now().nanoseconds == 1 * NS)
        executor.add_node(node)
        executor.add_node(peer)
        assert spin_until(executor, lambda: 1 * NS in odom), odom
        # a standing clock: /clock taken again and again, no tick
        follower = node.clock_follower
        ticks, taken = len(odom), follower.received
        for _ in range(20):
            clock_pub.publish(Clock(clock=Time(seconds=1).to_msg()))
            executor.spin_once(timeout_sec=0.01)
        assert spin_until(executor, lambda: follower.received >= taken + 5)
        executor.spin_once(timeout_sec=0.05)
        assert len(odom) == ticks and max(odom) == 1 * NS, odom[ticks:]
        # forward, then a jump backwards: the ticks follow the new time
        drive_clock(executor, clock_pub, [node], 2 * NS)
        assert spin_until(executor, lambda: 2 * NS in odom), odom[-3:]
        drive_clock(executor, clock_pub, [node], NS // 2)
        drive_clock(executor, clock_pub, [node], NS // 2 + NS // 10)
        assert spin_until(executor, lambda: NS // 2 < odom[-1] <= NS // 2 + NS // 10), odom[-3:]
        # use_sim_time off: wall time, /clock no longer subscribed; on: /clock followed again
        assert node.set_parameters([p('use_sim_time', False)])[0].successful
        assert not follower.following and now().nanoseconds > 1000 * NS
        assert spin_until(executor, lambda: clock_pub.get_subscription_count() == 0)
        assert node.set_parameters([p('use_sim_time', True)])[0].successful
        assert follower.following and now().nanoseconds == NS // 2 + NS // 10
        executor.remove_node(node)
        assert _publish_until(clock_pub, 3 * NS, lambda: now().nanoseconds == 3 * NS)
        # destroy_node stops the follower's thread (bounded: a hang fails, not blocks)
        done = threading.Thread(target=node.destroy_node, daemon=True)
        done.start()
        done.join(5.0)
        destroyed = True
        assert not done.is_alive() and not follower.following
    finally:
        executor.remove_node(peer)
        peer.destroy_node()
        if not destroyed:
            executor.remove_node(node)
            node.destroy_node()


def test_clock_time_reads_both_byte_orders_and_refuses_what_is_not_cdr() -> None:
    """The follower's decoding of rosgraph_msgs/Clock, against rclpy's own serialisation."""
    from diffdrive_ros.nodes.clock import clock_time
    from rclpy.serialization import serialize_message

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = 1_700_000_000, 999_999_999
    little = serialize_message(msg)
    assert clock_time(little) == (1_700_000_000, 999_999_999)
    big = b'\x00\x00\x00\x00' + (1_700_000_000).to_bytes(4, 'big') + \
        (999_999_999).to_bytes(4, 'big')
    assert clock_time(big) == (1_700_000_000, 999_999_999)
    assert clock_time(little[:11]) is None
    assert clock_time(b'\x00\x03' + little[2:]) is None  # parameter-list CDR: not read
    # plain CDR2 (XCDR2), as rclpy's typed subscription read it: a final struct of int32 and
    # uint32 is laid out as in CDR
    assert clock_time(b'\x00\x07' + little[2:]) == (1_700_000_000, 999_999_999)
    assert clock_time(b'\x00\x06' + big[2:]) == (1_700_000_000, 999_999_999)
    assert clock_time(b'\x00\x09' + little[2:]) is None  # delimited CDR2: a header first


def _remove(executor: Any, *nodes: Any) -> None:
    """Take the nodes off the executor and destroy them."""
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()


def _until_warned(executor: Any, send: Any, capfd: Any, err: List[str]) -> None:
    """Send a /clock record until the node says it ignored one; keep what stderr said."""
    def warned() -> bool:
        send()
        err.append(capfd.readouterr().err)
        return '/clock: ignored' in ''.join(err)
    assert spin_until(executor, warned)


@pytest.mark.parametrize('which', NODES)
def test_a_clock_record_that_is_not_followed_is_named_in_one_line(
        context: Any, executor: Any, which: str, capfd: Any) -> None:
    """A /clock record the follower cannot read: one line saying what is wrong with it."""
    node = make_node(which, context, p('use_sim_time', True))
    peer = rclpy.create_node('clock_peer', context=context)
    clock_pub = peer.create_publisher(Clock, '/clock', 10)
    executor.add_node(node)
    executor.add_node(peer)
    err: List[str] = []
    try:
        assert spin_until(executor, lambda: clock_pub.get_subscription_count() >= 1, 30)
        _until_warned(executor, lambda: clock_pub.publish(b'\x00\x03\x00\x00' + bytes(8)),
                      capfd, err)  # parameter-list CDR
    finally:
        _remove(executor, peer, node)
    lines = [line for line in ''.join(err).splitlines() if '/clock: ignored' in line]
    assert lines[0].endswith('/clock: ignored a message: encapsulation PL_CDR_LE is not plain '
                             'CDR (CDR_LE, CDR_BE, CDR2_LE or CDR2_BE)'), lines
    assert node.get_clock().now().nanoseconds == 0


@pytest.mark.parametrize('which', NODES)
def test_a_clock_past_the_last_stamp_is_ignored_in_one_line_and_the_node_runs_on(
        context: Any, executor: Any, which: str, capfd: Any) -> None:
    """
    /clock ``sec = 2**31 - 1, nanosec = 4e9``: past any stamp (int32 seconds), not followed.

    Followed, the next tick stamped its odom at 2147483651 s, which no ``builtin_interfaces/
    Time`` holds: the tick raised (OverflowError out of the executor, the node gone). Now the
    record is named in one line, the clock stays, and a good /clock drives the node on.
    """
    node = make_node(which, context, p('use_sim_time', True), p('publish_rate', RATE))
    peer = rclpy.create_node('clock_peer', context=context)
    clock_pub = peer.create_publisher(Clock, '/clock', 10)
    odom: List[int] = []
    peer.create_subscription(Odometry, '/c/r0/odom', lambda m: odom.append(_stamp(m.header)),
                             100)
    executor.add_node(node)
    executor.add_node(peer)
    err: List[str] = []
    late = Clock()
    late.clock.sec, late.clock.nanosec = 2**31 - 1, 4_000_000_000
    try:
        assert spin_until(executor, lambda: clock_pub.get_subscription_count() >= 1
                          and peer.count_publishers('/c/r0/odom') >= 1, 30)

        _until_warned(executor, lambda: clock_pub.publish(late), capfd, err)
        for _ in range(10):  # a tick would be due at once had the clock moved
            clock_pub.publish(late)
            executor.spin_once(timeout_sec=0.01)
        assert node.get_clock().now().nanoseconds == 0 and not odom
        drive_clock(executor, clock_pub, [node], 5 * NS)
        assert spin_until(executor, lambda: 5 * NS in odom), odom
    finally:
        _remove(executor, peer, node)
    lines = [line for line in ''.join(err).splitlines() if '/clock: ignored' in line]
    assert lines[0].endswith('/clock: ignored a message: sec = 2147483647, nanosec = '
                             '4000000000 is past the last time a stamp holds '
                             '(2147483647.999999999 s)'), lines


def test_clock_followed_is_the_span_of_a_stamp() -> None:
    """From time 0 to the last time a builtin_interfaces/Time holds, nanosec carrying over."""
    from diffdrive_ros.nodes.clock import clock_followed

    last = 2**31 - 1
    assert clock_followed((0, 0)) and clock_followed((last, NS - 1))
    assert clock_followed((last - 1, 2 * NS - 1)) and not clock_followed((last - 1, 2 * NS))
    assert not clock_followed((last, NS)) and not clock_followed((last, 2**32 - 1))
    assert not clock_followed((-1, NS)) and not clock_followed(None)
