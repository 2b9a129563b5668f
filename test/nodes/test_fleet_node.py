"""
Tests of fleet_node: the same messages as base_node, bad values, namespaces, many processes.

The comparison with base_node runs both in-process under ``use_sim_time``, driven tick by tick
by ``/clock`` from the test, one after the other on the same topics. The others start the
console script from the venv as a user would (``ros2 run`` is not available here), in
subprocesses, and wait on conditions (messages received, a line printed) with hang guards.
"""

import math
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List, Sequence

from diffdrive_ros.core.fleet import robot_seed
from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import Twist, TwistStamped
from helpers import drive_clock, ros_env, spin_until
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

NS = 1_000_000_000
pytestmark = pytest.mark.ros
FLEET_NODE = str(Path(sys.executable).parent / 'fleet_node')  # the venv's console script
T0 = 100 * NS
SHARED = {'cmd_vel_type': 'twist_stamped', 'model': 'dynamic', 'encoder_noise_stddev': 0.002,
          'left_wheel_slip': 0.05, 'true_wheel_radius': 0.052, 'cmd_vel_timeout': 0.3,
          'linear.x.max_acceleration': 3.0, 'seed': 11, 'use_sim_time': True}


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _run_one(context: Any, executor: Any, make_node: Any) -> Dict[str, Dict[int, Any]]:
    """Drive robot2 of /site1 with stamped commands over 60 ticks; return what it published."""
    node = make_node()
    rig = rclpy.create_node('rig', context=context)
    got: Dict[str, Dict[int, Any]] = {'odom': {}, 'joint_states': {}, 'ground_truth': {}}

    def keep(topic: str) -> Any:
        return lambda msg: got[topic].__setitem__(_stamp_ns(msg), msg)
    subs = [rig.create_subscription(t, f'/site1/robot2/{topic}', keep(topic), 10)
            for topic, t in (('odom', Odometry), ('joint_states', JointState),
                             ('ground_truth', Odometry))]
    clock = rig.create_publisher(Clock, '/clock', 10)
    cmd = rig.create_publisher(TwistStamped, '/site1/robot2/cmd_vel', 10)
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: all(s.get_publisher_count() >= 1 for s in subs)
                          and cmd.get_subscription_count() >= 1
                          and clock.get_subscription_count() >= 1)
        rng = np.random.default_rng(8)
        now = T0
        for k in range(60):
            if k % 7 == 3:
                msg = TwistStamped()
                msg.twist.linear.x, msg.twist.angular.z = rng.uniform(-0.8, 0.8, 2)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, NS)
                cmd.publish(msg)
                assert cmd.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
            drive_clock(executor, clock, [node], now)
            assert spin_until(executor, lambda: now in got['odom'] and now in got['joint_states'])
            now += 20_000_000
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()
    return got


@pytest.mark.slow
def test_fleet_messages_equal_base_node_messages(context: Any, executor: Any) -> None:
    """Robot2 of a fleet publishes what base_node publishes for it (dynamic model, noise on)."""
    poses = [0.5, -1.0, 0.3, 2.0, 1.0, -2.5]
    fleet_params = [Parameter(k, value=v) for k, v in SHARED.items()]
    fleet = _run_one(context, executor, lambda: FleetNode(
        context=context, namespace='/site1', parameter_overrides=fleet_params + [
            Parameter('robots', value=['robot1', 'robot2']),
            Parameter('initial_poses', value=poses)]))
    base_params = [Parameter(k, value=v) for k, v in {**SHARED, 'initial_pose': poses[3:],
                                                      'seed': robot_seed(11, 'robot2')}.items()]
    base = _run_one(context, executor, lambda: BaseNode(
        context=context, namespace='/site1/robot2', parameter_overrides=base_params))
    compared = 0
    for topic, messages in fleet.items():
        common = sorted(set(messages) & set(base[topic]))
        assert len(common) >= (30 if topic == 'ground_truth' else 60), topic
        for stamp in common:
            f, b = messages[stamp], base[topic][stamp]
            if topic == 'joint_states':
                assert list(f.name) == list(b.name) and f.header.frame_id == b.header.frame_id
                for name in ('position', 'velocity', 'effort'):
                    np.testing.assert_allclose(getattr(f, name), getattr(b, name), atol=1e-12)
            else:
                assert f.header.frame_id == b.header.frame_id
                assert f.child_frame_id == b.child_frame_id
                np.testing.assert_array_equal(f.pose.covariance, b.pose.covariance)
                np.testing.assert_array_equal(f.twist.covariance, b.twist.covariance)
                fp, bp = f.pose.pose, b.pose.pose
                np.testing.assert_allclose(
                    [fp.position.x, fp.position.y, fp.position.z, fp.orientation.x,
                     fp.orientation.y, fp.orientation.z, fp.orientation.w,
                     f.twist.twist.linear.x, f.twist.twist.angular.z],
                    [bp.position.x, bp.position.y, bp.position.z, bp.orientation.x,
                     bp.orientation.y, bp.orientation.z, bp.orientation.w,
                     b.twist.twist.linear.x, b.twist.twist.angular.z], atol=1e-12)
            compared += 1
    assert fleet['odom'][T0 + 59 * 20_000_000].header.frame_id == 'site1/robot2/odom'
    moved = fleet['odom'][T0 + 59 * 20_000_000].pose.pose.position
    assert math.hypot(moved.x - 2.0, moved.y - 1.0) > 0.05  # the commands moved it
    assert compared > 150


# -- the console script ----------------------------------------------------------------------

def _start(args: Sequence[str]) -> subprocess.Popen:
    return subprocess.Popen([FLEET_NODE, '--ros-args', *args], env=ros_env(),
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)


def _wait_ready(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if 'fleet_node ready' in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError('fleet_node did not report ready')


def _stop(proc: subprocess.Popen) -> str:
    """Stop with SIGINT, check the clean exit; return the rest of its stderr."""
    proc.send_signal(signal.SIGINT)
    try:
        _, rest = proc.communicate(timeout=30)
        assert proc.returncode == 0, rest
    finally:
        if proc.poll() is None:
            proc.kill()
    return rest


@pytest.mark.parametrize('args, words', [
    (['-p', 'robots:=[a, b, a]'], ["'robots' = 'a'", 'listed twice']),
    (['-p', 'robots:=[a, 7b]'], ["'robots' = '7b'", 'not a valid relative ROS name']),
    (['-p', 'robots:=[a, b]', '-p', 'initial_poses:=[0.0, 0.0, 0.0]'],
     ['initial_poses', '6 for 2 robots, got 3']),
    (['-p', 'robots:=[a]', '-p', 'initial_poses:=[0.0, 1.0]'], ['3 for 1 robots, got 2']),
    (['-p', 'robots:=[]'], ["'robots' = [] is invalid: is an empty list"]),
    (['-p', 'initial_poses:=[]', '-p', 'robots:=[a]', '-p', 'publish_rate:=-1.0'],
     ["'publish_rate' = -1.0"]),  # [] for a list whose default is empty: taken
    (['-p', f'robots:=[a, {"r" * 250}]'], ["'robots' = 'rrr", 'which ROS refuses', 'namespace']),
    (['-p', f'robots:=[{"r" * 240}]'],
     ["'robots' = 'rrr", 'which ROS refuses (Invalid topic name']),
    (['-p', 'wheel_radius:=-0.1'], ['wheel_radius', '[0.001, 10]']),
    (['-p', 'tf_frame_prefix:=yard'], ["'tf_frame_prefix' = 'yard'", 'the same frames (yard/']),
])
@pytest.mark.slow
def test_bad_values_exit_2_with_one_line(args: List[str], words: List[str]) -> None:
    """Invalid or duplicate names, a pose count that does not fit, bad base values or frames."""
    proc = subprocess.run([FLEET_NODE, '--ros-args', *args], env=ros_env(),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    for word in words:
        assert word in lines[0]


def test_robots_listed_without_poses_are_laid_out(context: Any) -> None:
    """50 names and no initial_poses: 50 robots on the grid, layout_spacing apart (issue 16)."""
    names = [f'r{i}' for i in range(50)]
    node = FleetNode(context=context, parameter_overrides=[
        Parameter('robots', value=names), Parameter('layout_spacing', value=1.5)])
    try:
        poses = node.simulator.initial_poses
        assert node.robots == names and poses.shape == (50, 3)
        gaps = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
        assert gaps[~np.eye(50, dtype=bool)].min() == pytest.approx(1.5)
        assert np.all(poses[:, 2] == 0.0)
    finally:
        node.destroy_node()


class Listener:
    """A test node keeping the last odometry of some topics."""

    def __init__(self, context: Any, topics: Sequence[str]) -> None:
        """Subscribe to every topic."""
        self.node = rclpy.create_node('listener', context=context)
        self.odom: Dict[str, List[Odometry]] = {t: [] for t in topics}
        self.subs = [self.node.create_subscription(Odometry, t, self.odom[t].append, 10)
                     for t in topics]


@pytest.mark.slow
def test_namespaced_fleet_topics_frames_reset_and_bad_commands(context: Any,
                                                               executor: Any) -> None:
    """
    Run under -r __ns:=/site1: topics, frames, reset per robot, NaN and TwistStamped commands.

    Topics are /site1/<name>/..., frames site1/<name>/...; reset moves one robot only; a NaN
    command is dropped with a warning naming the robot; auto follows a TwistStamped publisher.
    Beta's Twist is Nav2 Jazzy's cmd_vel, alpha's TwistStamped Kilted's (nav2_util
    include/nav2_util/twist_subscriber.hpp, ``enable_stamped_cmd_vel`` false / true).
    """
    proc = _start(['-r', '__ns:=/site1', '-p', 'robots:=[alpha, beta]',
                   '-p', 'initial_poses:=[1.0, 2.0, 0.5, -1.0, 0.0, 0.0]',
                   '-p', 'cmd_vel_timeout:=0.0'])
    try:
        _wait_ready(proc)
        ears = Listener(context, ['/site1/alpha/odom', '/site1/beta/odom'])
        executor.add_node(ears.node)
        cmd = ears.node.create_publisher(Twist, '/site1/beta/cmd_vel', 10)
        assert spin_until(executor, lambda: all(ears.odom.values()), timeout=30)
        alpha = ears.odom['/site1/alpha/odom'][-1]
        assert alpha.header.frame_id == 'site1/alpha/odom'
        assert alpha.child_frame_id == 'site1/alpha/base_link'
        assert (alpha.pose.pose.position.x, alpha.pose.pose.position.y) == (1.0, 2.0)
        msg = Twist()
        msg.linear.x = 1.0
        assert spin_until(executor, lambda: cmd.get_subscription_count() >= 1, timeout=30)
        cmd.publish(msg)
        beta = ears.odom['/site1/beta/odom']
        assert spin_until(executor, lambda: beta[-1].pose.pose.position.x > -0.5, timeout=30)
        client = ears.node.create_client(Trigger, '/site1/beta/reset_odometry')
        assert client.wait_for_service(timeout_sec=30)
        cmd.publish(Twist())  # stop, then reset
        assert spin_until(executor, lambda: beta[-1].twist.twist.linear.x == 0.0, timeout=30)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, timeout=30)
        assert future.result().success and 'beta' in future.result().message
        n = len(beta)
        assert spin_until(executor, lambda: len(beta) > n + 2, timeout=30)
        assert beta[-1].pose.pose.position.x == -1.0
        assert ears.odom['/site1/alpha/odom'][-1].pose.pose.position.x == 1.0
        # a NaN command is dropped (one warning line) and the last good one (rest) stays
        bad = Twist()
        bad.angular.z = math.nan
        cmd.publish(bad)
        # auto: alpha only has a TwistStamped publisher, so its subscription switches
        stamped = ears.node.create_publisher(TwistStamped, '/site1/alpha/cmd_vel', 10)
        go = TwistStamped()
        go.twist.linear.x = 0.5
        alpha = ears.odom['/site1/alpha/odom']

        def alpha_moves() -> bool:
            stamped.publish(go)
            return alpha[-1].pose.pose.position.x > 1.05
        assert spin_until(executor, alpha_moves, timeout=30)
        assert beta[-1].pose.pose.position.x == -1.0 and beta[-1].twist.twist.linear.x == 0.0
        executor.remove_node(ears.node)
        ears.node.destroy_node()
    finally:
        log = _stop(proc)
    assert 'cmd_vel dropped: non-finite field (angular.z=nan) for beta' in log
    assert 'publishers on /site1/alpha/cmd_vel are geometry_msgs/msg/TwistStamped' in log


def test_absurd_commands_and_undone_ticks_name_the_robot(context: Any, executor: Any,
                                                         capfd: Any) -> None:
    """
    A 1e308 command is refused for its robot only; a non-finite tick is undone for the mover.

    Both commands of a batch are taken by one drain, so one warning names both robots with
    their reasons; the node keeps publishing every robot's odometry, all finite.
    """
    node = FleetNode(context=context, namespace='/site1', parameter_overrides=[
        Parameter('robots', value=['alpha', 'beta', 'gamma']),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0]),
        Parameter('cmd_vel_timeout', value=0.0), Parameter('use_sim_time', value=True)])
    rig = rclpy.create_node('rig', context=context)
    names = ['alpha', 'beta', 'gamma']
    odom: Dict[str, List[Odometry]] = {n: [] for n in names}
    subs = [rig.create_subscription(Odometry, f'/site1/{n}/odom', odom[n].append, 10)
            for n in names]
    cmds = {n: rig.create_publisher(Twist, f'/site1/{n}/cmd_vel', 10) for n in names}
    clock = rig.create_publisher(Clock, '/clock', 10)
    executor.add_node(node)
    executor.add_node(rig)
    now = T0
    try:
        assert spin_until(executor, lambda: all(s.get_publisher_count() >= 1 for s in subs)
                          and all(c.get_subscription_count() >= 1 for c in cmds.values())
                          and clock.get_subscription_count() >= 1)

        def tick() -> None:
            nonlocal now
            counts = [len(odom[n]) for n in names]
            drive_clock(executor, clock, [node], now)
            assert spin_until(executor, lambda: all(len(odom[n]) > c
                                                    for n, c in zip(names, counts)))
            now += 20_000_000
        tick()
        for name, (v, w) in zip(names, [(1e308, 0.0), (0.5, -2e4), (0.5, 0.0)]):
            msg = Twist()
            msg.linear.x, msg.angular.z = v, w
            cmds[name].publish(msg)
            assert cmds[name].wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        for _ in range(3):
            tick()
        assert [odom[n][-1].pose.pose.position.x for n in names[:2]] == [0.0, 0.0]
        moved = odom['gamma'][-1].pose.pose.position.x
        assert moved == pytest.approx(3 * 0.02 * 0.5)  # taken and moving from the next tick
        assert node.simulator.recoveries.tolist() == [0, 0, 0]
        # a tick no clock can give, through the node's own simulator: only gamma moves (at the
        # next tick's time, not 1e308 s ahead: the ticks after that would be a backwards jump,
        # which forgets every held command)
        node.simulator.step(now * 1e-9, 1e308)
        assert node.simulator.recoveries.tolist() == [0, 0, 1]
        for _ in range(3):
            tick()
        assert odom['gamma'][-1].pose.pose.position.x == pytest.approx(moved + 3 * 0.02 * 0.5)
        for name in names:
            for msg in odom[name]:
                p = msg.pose.pose.position
                assert math.isfinite(p.x) and math.isfinite(p.y), name
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()
    err = capfd.readouterr().err
    dropped = [line for line in err.splitlines() if 'cmd_vel dropped: ' in line]
    assert len(dropped) == 1, err  # one drain took both: one warning
    assert 'linear.x=1e+308 is beyond the bound of 10000 for alpha' in dropped[0]
    assert 'angular.z=-20000 is beyond the bound of 10000 for beta' in dropped[0]
    assert 'gamma' not in dropped[0] and dropped[0].endswith('keeping the last good command')
    assert 'became non-finite at t=' in err and 'for gamma; reset to their last finite' in err


def _fit_circle(points: np.ndarray) -> tuple:
    """Least-squares circle x^2 + y^2 + D x + E y + F = 0: return centre and radius."""
    x, y = points[:, 0], points[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    d, e, f = np.linalg.lstsq(a, -(x * x + y * y), rcond=None)[0]
    centre = np.array([-d / 2, -e / 2])
    return centre, float(np.sqrt(centre @ centre - f))


@pytest.mark.slow
def test_fifty_robots_two_driven_trace_their_circles(context: Any, executor: Any,
                                                     tmp_path: Path) -> None:
    """Acceptance: 50 robots; robot7 and robot33 circle with R = v / omega, the rest stay."""
    names = [f'robot{i}' for i in range(1, 51)]
    grid = [(float(i % 10) * 3.0, float(i // 10) * 3.0, 0.0) for i in range(50)]
    poses = [value for pose in grid for value in pose]
    params = tmp_path / 'fleet.yaml'
    params.write_text('fleet_node:\n  ros__parameters:\n'
                      f'    robots: [{", ".join(names)}]\n'
                      f'    initial_poses: [{", ".join(map(str, poses))}]\n')
    proc = _start(['--params-file', str(params)])
    try:
        _wait_ready(proc)
        watched = ['robot1', 'robot7', 'robot20', 'robot33', 'robot50']
        ears = Listener(context, [f'/{n}/odom' for n in watched])
        executor.add_node(ears.node)
        drives = {'robot7': (0.4, 1.0), 'robot33': (0.5, -2.0)}  # R = 0.4 m and 0.25 m
        pubs = {n: ears.node.create_publisher(Twist, f'/{n}/cmd_vel', 10) for n in drives}
        assert spin_until(executor, lambda: all(ears.odom.values())
                          and all(p.get_subscription_count() for p in pubs.values()),
                          timeout=30)

        def every_robot_in_the_graph() -> bool:  # discovery brings them in any order
            topics = {name for name, _ in ears.node.get_topic_names_and_types()}
            return all(f'/{n}/odom' in topics and f'/{n}/cmd_vel' in topics for n in names)
        assert spin_until(executor, every_robot_in_the_graph, timeout=30)

        def drive() -> None:
            for name, (v, w) in drives.items():
                msg = Twist()
                msg.linear.x, msg.angular.z = v, w
                pubs[name].publish(msg)
        start = {n: len(ears.odom[f'/{n}/odom']) for n in drives}
        timer = ears.node.create_timer(0.1, drive)
        # over half a lap of robot7 (pi / 1.0 s, 157 ticks at 50 Hz) after the 25 skipped;
        # robot33 laps once
        assert spin_until(executor, lambda: len(ears.odom['/robot7/odom']) > start['robot7']
                          + 200, timeout=120)
        ears.node.destroy_timer(timer)
        for name, (v, w) in drives.items():
            path = ears.odom[f'/{name}/odom'][start[name] + 25:]
            points = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in path])
            i = names.index(name)
            centre, radius = _fit_circle(points)
            assert radius == pytest.approx(v / abs(w), rel=0.01), name
            # the centre is R to the left (omega > 0) or right of the start, heading +x
            side = math.copysign(v / abs(w), w)
            np.testing.assert_allclose(centre, [poses[3 * i], poses[3 * i + 1] + side],
                                       atol=0.01)
            gaps = np.abs(np.hypot(*(points - centre).T) - radius)
            assert gaps.max() < 0.01, name
        for name in ('robot1', 'robot20', 'robot50'):
            i = names.index(name)
            for msg in ears.odom[f'/{name}/odom']:
                q = msg.pose.pose.orientation
                assert (msg.pose.pose.position.x, msg.pose.pose.position.y,
                        quaternion_to_yaw(q.x, q.y, q.z, q.w)) == tuple(poses[3 * i:3 * i + 3])
        executor.remove_node(ears.node)
        ears.node.destroy_node()
    finally:
        _stop(proc)


@pytest.mark.slow
def test_two_processes_disjoint_robots_one_listener_sees_all(context: Any,
                                                             executor: Any) -> None:
    """A fleet split over two fleet_node processes: a third process hears every robot."""
    procs = [_start(['-r', '__node:=fleet_a', '-p', 'robots:=[a1, a2]',
                     '-p', 'initial_poses:=[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]']),
             _start(['-r', '__node:=fleet_b', '-p', 'robots:=[b1, b2, b3]'])]
    try:
        for proc in procs:
            _wait_ready(proc)
        topics = [f'/{n}/odom' for n in ('a1', 'a2', 'b1', 'b2', 'b3')]
        ears = Listener(context, topics)
        executor.add_node(ears.node)
        assert spin_until(executor, lambda: all(len(v) >= 3 for v in ears.odom.values()),
                          timeout=60)
        assert ears.odom['/a2/odom'][-1].pose.pose.position.y == 1.0
        b3 = ears.odom['/b3/odom'][-1].pose.pose.position  # no poses: the grid's third
        assert (b3.x, b3.y) == (1.0, 0.0)
        # the graph lists both processes' nodes (discovery of node names may lag the data)
        assert spin_until(executor, lambda: {'fleet_a', 'fleet_b'} <= {
            n for n, _ in ears.node.get_node_names_and_namespaces()}, timeout=30)
        executor.remove_node(ears.node)
        ears.node.destroy_node()
    finally:
        for proc in procs:
            _stop(proc)


def test_shared_frames_are_refused_when_only_map_to_odom_shares_the_tree(context: Any) -> None:
    """
    enable_odom_tf false with a world still publishes each robot's map -> odom on one /tf.

    Two robots both ``odom`` under ``map`` is one frame pulled two ways: refused in one line,
    as with the odom transform on (before, accepted: both pulled ``odom``).
    """
    room = str(Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml')
    with pytest.raises(ParameterError, match='the same frames \\(base_link, odom\\)'):
        FleetNode(context=context, parameter_overrides=[
            Parameter('robots', value=['a', 'b']), Parameter('map', value=room),
            Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, -1.0, 0.5]),
            Parameter('enable_odom_tf', value=False),
            Parameter('tf_frame_prefix_enable', value=False)])
