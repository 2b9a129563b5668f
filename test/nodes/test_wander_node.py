"""
Tests of wander_node over ROS: synthetic LaserScans in, Twists out, one robot or a fleet.

The node runs in-process under ``use_sim_time``, its ticks driven by ``/clock`` from the test,
so which tick sees which scan is exact. Bad parameters are tried on the module run as a user
would (``python -m diffdrive_ros.nodes.wander_node``).
"""

import math
import subprocess
import sys
from typing import Any, Dict, List

from diffdrive_ros.core.wander import surroundings
from diffdrive_ros.nodes.wander_node import WanderNode
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.params.wander import wander_config, WANDER_PARAMS
from geometry_msgs.msg import Twist
from helpers import drive_clock, ros_env, spin_until
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

NS = 1_000_000_000
TICK = NS // 10
T0 = 50 * NS
pytestmark = pytest.mark.ros
BEAMS = 360
INCREMENT = 2.0 * math.pi / BEAMS


def _scan(ranges: np.ndarray, stamp_ns: int) -> LaserScan:
    msg = LaserScan()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
    msg.header.frame_id = 'r/base_scan'
    msg.angle_min, msg.angle_increment = -math.pi, INCREMENT
    msg.angle_max = -math.pi + (BEAMS - 1) * INCREMENT
    msg.range_min, msg.range_max = 0.05, 12.0
    msg.ranges = [float(r) for r in ranges]
    return msg


def _angles() -> np.ndarray:
    return -math.pi + INCREMENT * np.arange(BEAMS)


def _clear() -> np.ndarray:
    return np.full(BEAMS, np.inf)


def _blocked_on_the_left() -> np.ndarray:
    """One return 0.3 m ahead, 0.1 m to the left: blocked, turn right."""
    r = _clear()
    k = int(np.argmin(np.abs(_angles() - math.atan2(0.1, 0.3))))
    r[k] = math.hypot(0.3, 0.1)
    return r


def _steer() -> np.ndarray:
    """Return a wall 0.9 m ahead: v and omega in between."""
    a = _angles()
    with np.errstate(divide='ignore'):
        return np.where(np.cos(a) > 1e-9, 0.9 / np.cos(a), np.inf)


def test_a_fleet_of_three_gets_the_cores_commands_and_a_stale_robot_stops_once(
        context: Any, executor: Any) -> None:
    """Each robot's Twist is the core's command for its scan; a silent robot gets one zero."""
    node = WanderNode(context=context, parameter_overrides=[
        Parameter('robots', value=['r1', 'r2', 'r3']), Parameter('use_sim_time', value=True),
        Parameter('scan_timeout', value=0.25), Parameter('seed', value=5)])
    rig = rclpy.create_node('rig', context=context)
    got: Dict[str, List[Twist]] = {'r1': [], 'r2': [], 'r3': []}
    subs = [rig.create_subscription(Twist, f'/{name}/cmd_vel',
                                    lambda msg, name=name: got[name].append(msg), 10)
            for name in got]
    scans = {name: rig.create_publisher(LaserScan, f'/{name}/scan', 10) for name in got}
    clock = rig.create_publisher(Clock, '/clock', 10)
    executor.add_node(node)
    executor.add_node(rig)
    shapes = {'r1': _clear(), 'r2': _blocked_on_the_left(), 'r3': _steer()}
    try:
        assert spin_until(executor, lambda: all(s.get_publisher_count() >= 1 for s in subs)
                          and all(p.get_subscription_count() >= 1 for p in scans.values())
                          and clock.get_subscription_count() >= 1)
        now = T0
        drive_clock(executor, clock, [node], now)
        # Phase 1: every robot scans every tick, until each has a command.
        while not all(got.values()):
            for name, pub in scans.items():
                pub.publish(_scan(shapes[name], now))
            now += TICK
            drive_clock(executor, clock, [node], now)
            spin_until(executor, lambda: all(got.values()), timeout=0.5)
            assert now < T0 + 100 * TICK, 'no commands'
        config = wander_config(resolve(WANDER_PARAMS, {}))
        assert (got['r1'][-1].linear.x, got['r1'][-1].angular.z) == (config.speed, 0.0)
        assert (got['r2'][-1].linear.x, got['r2'][-1].angular.z) == (0.0, -config.turn_rate)
        # What the node reads: the float32 fields of the message.
        sent = (float(np.float32(-math.pi)) + float(np.float32(INCREMENT)) * np.arange(BEAMS))
        seen = surroundings(config, _steer().astype(np.float32)[None, :], sent)
        v = config.speed * (seen.front[0] - 0.5) / 0.7
        omega = -node.wanderer.preference[2] * config.turn_rate * (1.0 - seen.nearest[0])
        assert got['r3'][-1].linear.x == pytest.approx(v, abs=1e-12)
        assert got['r3'][-1].angular.z == pytest.approx(omega, abs=1e-12)
        # Phase 2: r1 and r3 fall silent; r2 goes on. r1 gets one zero command, then none.
        for name in got:
            got[name].clear()
        for _ in range(8):
            scans['r2'].publish(_scan(shapes['r2'], now))
            count = len(got['r2'])
            now += TICK
            drive_clock(executor, clock, [node], now)
            assert spin_until(executor, lambda: len(got['r2']) > count)
        spin_until(executor, lambda: False, timeout=0.2)  # late deliveries of the other topics
        for name in ('r1', 'r3'):
            last = got[name][-1]
            assert (last.linear.x, last.angular.z) == (0.0, 0.0), name
            assert sum(1 for m in got[name] if m.linear.x == 0.0 and m.angular.z == 0.0) == 1
        assert len(got['r2']) >= 8
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()


def test_one_robot_uses_the_nodes_own_topics(context: Any, executor: Any) -> None:
    """One robot, [''], in /solo: /solo/scan in, /solo/cmd_vel out, seeded with seed itself."""
    node = WanderNode(context=context, namespace='/solo',
                      parameter_overrides=[Parameter('seed', value=9)])
    rig = rclpy.create_node('rig', context=context)
    got: List[Twist] = []
    sub = rig.create_subscription(Twist, '/solo/cmd_vel', got.append, 10)
    scan = rig.create_publisher(LaserScan, '/solo/scan', 10)
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: sub.get_publisher_count() >= 1
                          and scan.get_subscription_count() >= 1)
        assert node.robots == ['']

        def arrived() -> bool:
            scan.publish(_scan(_clear(), node.get_clock().now().nanoseconds))
            return bool(got)
        assert spin_until(executor, arrived)
        assert (got[-1].linear.x, got[-1].angular.z) == (0.3, 0.0)
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()


@pytest.mark.parametrize('field,value', [
    ('angle_increment', math.nan), ('angle_min', math.inf), ('range_max', math.nan),
    ('range_max', -1.0)])
def test_a_scan_with_unsound_geometry_stops_the_robot_with_a_warning(
        context: Any, executor: Any, capfd: Any, field: str, value: float) -> None:
    """Ranges of 0.2 m (stop at 0.5) behind a NaN angle or range_max: one (0, 0), never v > 0."""
    node = WanderNode(context=context, namespace='/geo')
    rig = rclpy.create_node('rig', context=context)
    got: List[Twist] = []
    sub = rig.create_subscription(Twist, '/geo/cmd_vel', got.append, 10)
    scan = rig.create_publisher(LaserScan, '/geo/scan', 10)
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: sub.get_publisher_count() >= 1
                          and scan.get_subscription_count() >= 1)

        def clear() -> bool:
            scan.publish(_scan(_clear(), 0))
            return bool(got) and got[-1].linear.x > 0.0
        assert spin_until(executor, clear)
        bad = _scan(np.full(BEAMS, 0.2), 0)
        setattr(bad, field, value)

        def stopped() -> bool:
            scan.publish(bad)
            return got[-1].linear.x == 0.0 and got[-1].angular.z == 0.0
        assert spin_until(executor, stopped)
        count = len(got)
        spin_until(executor, lambda: (scan.publish(bad), False)[1], timeout=0.5)
        assert len(got) == count  # refused scans drive nothing, not even a turn
        assert 'scan refused: ' in capfd.readouterr().err
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()


def _run(*ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'diffdrive_ros.nodes.wander_node',
                           '--ros-args', *ros_args], env=ros_env(), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize('args,words', [
    (['-p', 'robots:=[r1, r1]'], "'robots' = 'r1' is invalid: is listed twice"),
    (['-p', 'robots:=[r1, 2x]'], 'is not a valid relative ROS name'),
    (['-p', 'robots:=[]'], "'robots' = [] is invalid: is an empty list"),
    (['-p', f'robots:=[{"r" * 250}]'], 'which ROS refuses'),
    (['-p', 'stop_distance:=2.0'], "'slow_distance' = 1.2 is invalid: must be >= stop_distance"),
    (['-p', 'speed:=-1.0'], "'speed' = -1.0 is invalid"),
])
@pytest.mark.slow
def test_bad_parameters_exit_2_with_one_line(args: List[str], words: str) -> None:
    """A bad parameter: exit 2, one line naming it, no traceback."""
    done = _run(*args)
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0], done.stderr
