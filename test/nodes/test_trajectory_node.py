"""
Tests of trajectory_node: in-process with base_node on a private Context, driven by /clock.

Both nodes run with ``use_sim_time`` and the test publishes ``/clock`` itself, one tick at a
time, waiting after each for the base's odom and for the base to handle the trajectory node's
command, so the results do not depend on the machine's load. Equations: feedforward eqs.
1.12-1.13; the base turns commands into wheel speeds by eq. 1.6 and back by eq. 1.5.
"""

import math
from pathlib import Path as FsPath
import signal
import subprocess
import sys
from typing import Any, List, Optional, Sequence

from diffdrive_ros.core.geometry import pose_error, quaternion_to_yaw
from diffdrive_ros.core.tracking import feedforward
from diffdrive_ros.core.trajectories import Waypoints
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.trajectory_node import LATCHED, TrajectoryNode
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.params.trajectory import TRAJECTORY_PARAMS
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from helpers import drive_clock, publisher, ros_env, spin_until, subscribes
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock

pytestmark = pytest.mark.ros

NS = 1_000_000_000
T0 = 100 * NS
DT = 0.02  # both nodes at 50 Hz
TRAJECTORY_NODE = str(FsPath(sys.executable).parent / 'trajectory_node')
EIGHT = [('trajectory', 'figure_eight'), ('figure_eight.size', 0.6),
         ('figure_eight.period', 12.0), ('offset', [0.0, 0.0, -math.pi / 4]),
         ('rate', 50.0), ('loop', True)]


def p(name: str, value: Any) -> Parameter:
    """Shorthand for a parameter override."""
    return Parameter(name, value=value)


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _pose(msg: Odometry) -> List[float]:
    pose = msg.pose.pose
    q = pose.orientation
    return [pose.position.x, pose.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)]


class Rig:
    """base_node + trajectory_node + a test node owning /clock, path and the subscribers."""

    def __init__(self, context: Any, executor: Any, traj_params: Sequence[tuple] = (),
                 base_params: Sequence[tuple] = (), with_base: bool = True,
                 namespace: Optional[str] = None) -> None:
        """Create the nodes (in ``namespace``), wait for discovery, deliver the tick at T0."""
        self.executor = executor
        sim = p('use_sim_time', True)
        ns = {} if namespace is None else {'namespace': namespace}
        self.base = None
        if with_base:
            self.base = BaseNode(context=context, parameter_overrides=[
                sim, p('publish_rate', 50.0), *(p(*kv) for kv in base_params)], **ns)
        self.traj = TrajectoryNode(context=context, parameter_overrides=[
            sim, *(p(*kv) for kv in traj_params)], **ns)
        self.io = rclpy.create_node('rig', context=context, **ns)
        self.clock_pub = self.io.create_publisher(Clock, '/clock', 10)
        self.path_pub = self.io.create_publisher(Path, 'path', 10)
        self.odom: List[Odometry] = []
        self.errors: List[Vector3Stamped] = []
        self.ref_poses: List[PoseStamped] = []
        self.paths: List[Path] = []
        self.cmds: List[Twist] = []
        self.io.create_subscription(Odometry, 'odom', self.odom.append, 100)
        self.io.create_subscription(Vector3Stamped, 'tracking_error', self.errors.append, 100)
        self.io.create_subscription(PoseStamped, 'reference_pose', self.ref_poses.append, 100)
        self.io.create_subscription(Path, 'reference_path', self.paths.append, LATCHED)
        self.io.create_subscription(Twist, 'cmd_vel', self.cmds.append, 100)
        self.nodes = [n for n in (self.base, self.traj, self.io) if n is not None]
        for node in self.nodes:
            executor.add_node(node)
        assert spin_until(executor, lambda: (
            self.clock_pub.get_subscription_count() >= len(self.nodes) - 1
            and publisher(self.traj, 'cmd_vel').get_subscription_count() >= len(self.nodes) - 1
            and self.path_pub.get_subscription_count() >= 1
            and (self.base is None or publisher(self.base, 'odom').get_subscription_count()
                 >= 1 + subscribes(self.traj, 'odom')))), \
            'discovery'
        self.now = T0
        self.set_clock(T0)
        self.wait_tick(T0)

    def set_clock(self, ns: int) -> None:
        """Publish /clock = ns until every node's clock reads it."""
        self.now = ns
        drive_clock(self.executor, self.clock_pub,
                    [n for n in (self.base, self.traj) if n is not None], ns)

    def wait_tick(self, ns: int) -> None:
        """Spin until both nodes ticked at ``ns`` and the base handled the new command."""
        handled = self.base.commands_handled if self.base is not None else 0
        ticks = len(self.cmds)

        def done() -> bool:
            if self.traj.last_tick_ns != ns or len(self.cmds) <= ticks:
                return False
            if self.base is None:
                return True
            return (self.base.commands_handled > handled and self.odom
                    and _stamp(self.odom[-1]) == ns)
        assert spin_until(self.executor, done), f'no tick at {ns}'

    def run(self, seconds: float) -> None:
        """Advance the clock tick by tick for ``seconds``."""
        for _ in range(int(round(seconds / DT))):
            self.set_clock(self.now + int(round(DT * NS)))
            self.wait_tick(self.now)

    def close(self) -> None:
        """Destroy the nodes."""
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def rig_factory(context: Any, executor: Any) -> Any:
    """Build rigs on the test's private context; destroy them afterwards."""
    rigs = []

    def make(*args: Any, **kwargs: Any) -> Rig:
        rig = Rig(context, executor, *args, **kwargs)
        rigs.append(rig)
        return rig
    yield make
    for rig in rigs:
        rig.close()


def _odom_errors(rig: Rig) -> np.ndarray:
    """Along, cross, heading errors of every odom pose against the node's reference."""
    stamps = np.array([_stamp(m) for m in rig.odom]) / NS
    poses = np.array([_pose(m) for m in rig.odom])
    return pose_error(poses, rig.traj.trajectory.sample(stamps).pose)


@pytest.mark.slow
def test_figure_eight_end_to_end_with_feedback(rig_factory: Any) -> None:
    """base_node + trajectory_node, one period of the eight: RMS cross-track from odom < 1 cm."""
    rig = rig_factory(EIGHT + [('mode', 'feedback')])
    rig.run(12.0)
    err = _odom_errors(rig)
    rms_cross = math.sqrt(np.mean(err[:, 1] ** 2))
    assert rms_cross < 0.01
    assert np.abs(err[:, 0]).max() < 0.01 and np.abs(err[:, 2]).max() < 0.05
    # The odom trace is the eight: turned back by +45 degrees it spans [-a, a] x [-a/2, a/2].
    xy = np.array([_pose(m)[:2] for m in rig.odom])
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    u, w = c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]
    assert u.min() == pytest.approx(-0.6, abs=0.01) and u.max() == pytest.approx(0.6, abs=0.01)
    assert w.min() == pytest.approx(-0.3, abs=0.01) and w.max() == pytest.approx(0.3, abs=0.01)
    # tracking_error carries the same numbers (x along, y cross, z heading).
    published = {_stamp(m): (m.vector.x, m.vector.y, m.vector.z) for m in rig.errors}
    by_stamp = dict(zip([_stamp(m) for m in rig.odom], err.tolist()))
    common = sorted(set(published) & set(by_stamp))
    assert len(common) > 500
    np.testing.assert_allclose([published[k] for k in common], [by_stamp[k] for k in common],
                               atol=1e-9)
    assert len(rig.ref_poses) >= 600


@pytest.mark.slow
def test_feedback_removes_an_initial_offset_feedforward_does_not(rig_factory: Any) -> None:
    """Base starts 5 cm to the side: feedback converges, feedforward alone keeps the offset."""
    start = [('initial_pose', [0.0, 0.05, 0.0])]
    results = {}
    for mode in ('feedback', 'feedforward'):
        rig = rig_factory(EIGHT + [('mode', mode)], start)
        rig.run(6.0)
        results[mode] = np.hypot(*_odom_errors(rig)[:, :2].T)
        rig.close()
        rig.nodes = []
    assert results['feedback'][0] > 0.04 and results['feedforward'][0] > 0.04
    assert results['feedback'][-50:].max() < 0.005
    assert results['feedforward'][-50:].min() > 0.03


def test_feedforward_mode_publishes_eqs_1_12_1_13(rig_factory: Any) -> None:
    """Feedforward mode: no odom subscription; cmd_vel is eqs. 1.12-1.13 at t + dt/2."""
    rig = rig_factory(EIGHT + [('mode', 'feedforward')], with_base=False)
    assert not subscribes(rig.traj, 'odom')
    assert rig.traj.count_publishers('odom') == 0 or rig.traj.count_subscribers('odom') == 1
    rig.run(1.0)
    times = T0 / NS + DT * np.arange(len(rig.cmds)) + DT / 2
    v, omega = feedforward(rig.traj.trajectory.sample(times))
    np.testing.assert_allclose([m.linear.x for m in rig.cmds], v, atol=1e-12)
    np.testing.assert_allclose([m.angular.z for m in rig.cmds], omega, atol=1e-12)
    assert v.min() > 0.1
    assert not rig.errors  # no odom, no tracking_error


def test_reference_path_is_latched_and_follows_a_received_path(rig_factory: Any) -> None:
    """reference_path reaches a late subscriber; a Path on `path` becomes a waypoint spline."""
    rig = rig_factory(EIGHT, with_base=False)
    assert spin_until(rig.executor, lambda: rig.paths)
    assert len(rig.paths[-1].poses) == 500 and rig.paths[-1].header.frame_id == 'odom'
    late: List[Path] = []
    rig.io.create_subscription(Path, 'reference_path', late.append, LATCHED)
    assert spin_until(rig.executor, lambda: late), 'transient-local path not delivered'

    points = [[0.0, 0.0], [1.0, 0.0], [1.5, 1.0], [0.5, 2.0]]
    msg = Path()
    msg.header.frame_id = 'odom'
    for x, y in points:
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y = x, y
        msg.poses.append(pose)
    count = len(rig.paths)
    rig.path_pub.publish(msg)
    assert spin_until(rig.executor, lambda: isinstance(rig.traj.trajectory.shape, Waypoints))
    np.testing.assert_allclose(rig.traj.trajectory.shape.points, points)
    assert rig.traj.trajectory.start_time == pytest.approx(rig.now / NS)
    assert spin_until(rig.executor, lambda: len(rig.paths) > count)
    new = rig.paths[-1].poses
    assert (new[0].pose.position.x, new[0].pose.position.y) == pytest.approx((0.0, 0.0))
    assert (new[-1].pose.position.x, new[-1].pose.position.y) == pytest.approx((0.5, 2.0))

    # A Path with one pose is refused; the reference stays.
    before = rig.traj.trajectory
    bad = Path()
    bad.poses.append(PoseStamped())
    rig.path_pub.publish(bad)
    rig.run(0.1)
    assert rig.traj.trajectory is before


@pytest.mark.slow
def test_backwards_clock_jump_restarts_the_reference(rig_factory: Any) -> None:
    """After the clock jumps back, the reference starts again at the new time + start_delay."""
    rig = rig_factory(EIGHT + [('start_delay', 0.5)], with_base=False)
    assert rig.traj.trajectory.start_time == pytest.approx(T0 / NS + 0.5)
    rig.run(1.0)
    back = T0 - 3 * NS
    rig.set_clock(back)
    rig.run(DT)
    assert rig.traj.trajectory.start_time == pytest.approx(back / NS + 0.5, abs=DT + 1e-9)
    assert rig.cmds[-1].linear.x == 0.0  # at rest during the new start delay


def test_bad_shape_parameter_refused_in_process(context: Any) -> None:
    """A negative radius stops the constructor with a ParameterError naming it."""
    with pytest.raises(ParameterError, match="'circle.radius' = -1.0"):
        TrajectoryNode(context=context, parameter_overrides=[
            p('trajectory', 'circle'), p('circle.radius', -1.0)])
    with pytest.raises(ParameterError, match='at least 2 points'):
        TrajectoryNode(context=context, parameter_overrides=[
            p('trajectory', 'waypoints'), p('waypoints.points', [1.0, 2.0])])


@pytest.mark.slow
def test_bad_parameter_at_start_exits_2_with_one_line() -> None:
    """trajectory_node -p figure_eight.size:=.nan exits 2 with one line, no traceback."""
    proc = subprocess.run([TRAJECTORY_NODE, '--ros-args', '-p', 'figure_eight.size:=-2.0'],
                          env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'figure_eight.size' in lines[0] and '-2.0' in lines[0]
    assert 'Traceback' not in proc.stderr


def test_bad_parameter_at_run_time_refused_good_one_restarts(rig_factory: Any) -> None:
    """Run-time sets: a bad radius or too few waypoints are refused; a good shape restarts."""
    rig = rig_factory(EIGHT, with_base=False)
    client = AsyncParameterClient(rig.io, 'trajectory_node')
    assert spin_until(rig.executor, client.services_are_ready)

    def set_params(*params: Parameter) -> Any:
        future = client.set_parameters(list(params))
        assert spin_until(rig.executor, future.done)
        return future.result().results

    result, = set_params(p('circle.radius', -1.0))
    assert not result.successful and 'circle.radius' in result.reason
    result, = set_params(p('trajectory', 'waypoints'))
    assert result.successful
    result, = set_params(p('waypoints.points', [0.0, 0.0]))
    assert not result.successful and 'at least 2 points' in result.reason
    result, = set_params(p('waypoints.points', [0.0, 0.0, 1.0, 1.0, 0.0, 2.0, math.inf]))
    assert not result.successful and 'waypoints.points' in result.reason
    result, = set_params(p('figure_eight.size', math.nan))
    assert not result.successful and 'figure_eight.size' in result.reason
    rig.run(0.5)
    result, = set_params(p('trajectory', 'circle'))
    assert result.successful
    rig.run(DT)
    assert rig.traj.trajectory.name == 'circle'
    assert rig.traj.trajectory.start_time == pytest.approx(rig.now / NS)
    result, = set_params(p('gains.k_y', 25.0))
    assert result.successful and rig.traj.gains.k_y == 25.0


def test_every_parameter_is_declared_with_its_range(rig_factory: Any) -> None:
    """Each spec is a declared parameter with its description."""
    rig = rig_factory(with_base=False)
    for spec in TRAJECTORY_PARAMS:
        descriptor = rig.traj.describe_parameter(spec.name)
        assert spec.description in descriptor.description
        assert descriptor.read_only == spec.read_only


def _frames(rig: Rig) -> set:
    """Every frame id the trajectory node put on its messages so far, with odom's."""
    msgs = [*rig.paths, *rig.ref_poses, *rig.errors, *rig.odom]
    return {m.header.frame_id for m in msgs}


def test_namespace_gives_the_bases_prefixed_frames(rig_factory: Any, capfd: Any) -> None:
    """Under /robot1 the reference is in robot1/odom, odom's frame: no mismatch warning."""
    rig = rig_factory(EIGHT, namespace='/robot1')
    rig.run(0.5)
    assert rig.traj.frame_id == 'robot1/odom' and rig.traj.base_frame_id == 'robot1/base_link'
    assert rig.paths and rig.ref_poses and rig.errors and rig.odom
    assert _frames(rig) == {'robot1/odom'}
    assert rig.paths[-1].poses[0].header.frame_id == 'robot1/odom'
    assert 'compared as if the same' not in capfd.readouterr().err


@pytest.mark.parametrize('prefix, expected', [
    ([('tf_frame_prefix', 'fleet/r7')], 'fleet/r7/odom'),
    ([('tf_frame_prefix', '~/sim')], 'robot1/sim/odom'),
    ([('tf_frame_prefix_enable', False)], 'odom'),
])
def test_explicit_prefix_is_base_nodes_rule(rig_factory: Any, capfd: Any, prefix: list,
                                            expected: str) -> None:
    """The same prefix parameters on both nodes give the same frame: tf_frame_prefix, ~, off."""
    rig = rig_factory(EIGHT + prefix, base_params=prefix, namespace='/robot1')
    rig.run(0.2)
    assert _frames(rig) == {expected}
    assert 'compared as if the same' not in capfd.readouterr().err


def test_prefix_mismatch_is_still_named(rig_factory: Any, capfd: Any) -> None:
    """A base with its prefix turned off under /robot1: the frame mismatch is logged once."""
    rig = rig_factory(EIGHT, base_params=[('tf_frame_prefix_enable', False)],
                      namespace='/robot1')
    rig.run(0.2)
    err = capfd.readouterr().err
    assert err.count("odom is in frame 'odom', the reference in 'robot1/odom'") == 1, err


def test_run_time_prefix_change_applies_at_once(rig_factory: Any) -> None:
    """A new tf_frame_prefix re-publishes the path and labels the next messages with it."""
    rig = rig_factory(EIGHT + [('mode', 'feedforward')], with_base=False, namespace='/robot1')
    client = AsyncParameterClient(rig.io, 'trajectory_node')
    assert spin_until(rig.executor, client.services_are_ready)
    future = client.set_parameters([p('tf_frame_prefix', 'r9')])
    assert spin_until(rig.executor, future.done)
    assert future.result().results[0].successful
    assert spin_until(rig.executor, lambda: rig.paths[-1].header.frame_id == 'r9/odom')
    rig.run(DT)
    assert rig.ref_poses[-1].header.frame_id == 'r9/odom'
    assert (rig.traj.frame_id, rig.traj.base_frame_id) == ('r9/odom', 'r9/base_link')


def test_stamped_cmd_vel_carries_the_prefixed_base_frame(context: Any, executor: Any) -> None:
    """Under /robot1 a TwistStamped cmd_vel is in robot1/base_link, the base's child frame."""
    traj = TrajectoryNode(context=context, namespace='/robot1', parameter_overrides=[
        p('cmd_vel_type', 'twist_stamped'), p('mode', 'feedforward')])
    listener = rclpy.create_node('listener', context=context, namespace='/robot1')
    got: List[TwistStamped] = []
    listener.create_subscription(TwistStamped, 'cmd_vel', got.append, 10)
    for node in (traj, listener):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: bool(got)), 'no cmd_vel'
    finally:
        for node in (traj, listener):
            executor.remove_node(node)
            node.destroy_node()
    assert got[-1].header.frame_id == 'robot1/base_link'


@pytest.mark.slow
def test_console_scripts_under_ns_agree_on_frames(context: Any, executor: Any) -> None:
    """base_node and trajectory_node with -r __ns:=/robot1, no frame parameters: one frame."""
    listener = rclpy.create_node('listener', context=context)
    got: dict = {'odom': [], 'reference_pose': [], 'tracking_error': []}
    for topic, msg_type in (('odom', Odometry), ('reference_pose', PoseStamped),
                            ('tracking_error', Vector3Stamped)):
        listener.create_subscription(msg_type, '/robot1/' + topic, got[topic].append, 10)
    executor.add_node(listener)
    args = ['--ros-args', '-r', '__ns:=/robot1']
    procs = [subprocess.Popen([str(FsPath(sys.executable).parent / exe), *args], env=ros_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for exe in ('base_node', 'trajectory_node')]
    try:
        assert spin_until(executor, lambda: all(len(v) >= 3 for v in got.values()),
                          timeout=60.0), {k: len(v) for k, v in got.items()}
    finally:
        logs = []
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                logs.append(proc.communicate(timeout=30)[1])
            except subprocess.TimeoutExpired:
                proc.kill()
                logs.append(proc.communicate()[1])
        executor.remove_node(listener)
        listener.destroy_node()
    assert [proc.returncode for proc in procs] == [0, 0], logs
    assert {m.header.frame_id for v in got.values() for m in v} == {'robot1/odom'}
    assert got['odom'][-1].child_frame_id == 'robot1/base_link'
    assert 'odom is in frame' not in logs[1], logs[1]
    assert 'frame robot1/odom' in logs[1]  # the ready line names the resolved frame
