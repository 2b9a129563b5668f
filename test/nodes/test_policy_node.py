"""
Tests of policy_node over ROS: scan, odom and goal_pose in, the policy's cmd_vel out.

The node runs in-process with a test rig publishing each robot's messages; its timer is on the
wall clock (``poll_rate``), and the tests wait on the commands they expect, never on a sleep.
Bad parameters are tried on the console entry as a user would run it. The parity of the node
with the vector environment is test/learn/test_parity.py.
"""

import math
import os
from pathlib import Path
import subprocess
import sys
from typing import Any, Dict, List

from diffdrive_ros.learn.observation import goal_in_frame, ObservationConfig, observe
from diffdrive_ros.nodes.policy_node import PolicyNode
from geometry_msgs.msg import PoseStamped, TwistStamped
from helpers import ros_env, spin_until
from nav_msgs.msg import Odometry
import numpy as np
import policy_examples
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import LaserScan

pytestmark = pytest.mark.ros
NS = 1_000_000_000
BEAMS = 32
ENTRY = 'from diffdrive_ros.nodes.console import policy_node; policy_node()'


def _scan(stamp_ns: int, ranges: np.ndarray) -> LaserScan:
    msg = LaserScan()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
    msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / BEAMS
    msg.range_min, msg.range_max = 0.05, 12.0
    msg.ranges = [float(r) for r in ranges]
    return msg


def _odom(stamp_ns: int, frame: str, pose, twist) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
    msg.header.frame_id = frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = pose[0], pose[1]
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = (math.sin(pose[2] / 2),
                                                                math.cos(pose[2] / 2))
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = twist
    return msg


def _goal(frame: str, x: float, y: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    return msg


def test_each_robot_gets_the_policy_of_its_observation(context: Any, executor: Any) -> None:
    """Two robots: the node's TwistStamped is the straight-to-goal policy of its observation."""
    names = ['r1', 'r2']
    node = PolicyNode(context=context, parameter_overrides=[
        Parameter('robots', value=names), Parameter('policy', value='policy_examples:straight'),
        Parameter('cmd_vel_type', value='twist_stamped')])
    rig = rclpy.create_node('rig', context=context)
    got: Dict[str, List[TwistStamped]] = {n: [] for n in names}
    for n in names:
        rig.create_subscription(TwistStamped, f'/{n}/cmd_vel',
                                lambda msg, n=n: got[n].append(msg), 10)
    pubs = {(n, kind): rig.create_publisher(t, f'/{n}/{kind}', 10) for n in names
            for kind, t in (('scan', LaserScan), ('odom', Odometry), ('goal_pose', PoseStamped))}
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()))
        poses = {'r1': (0.0, 0.0, 0.3), 'r2': (1.0, -1.0, -2.0)}
        ranges = np.linspace(0.5, 5.0, BEAMS)
        for n in names:
            pubs[n, 'odom'].publish(_odom(5 * NS, f'{n}/odom', poses[n], (0.2, 0.1)))
            pubs[n, 'goal_pose'].publish(_goal('map' if n == 'r2' else f'{n}/odom', 3.0, 1.0))
        assert spin_until(executor, lambda: all(node.driver.has_goal(i) for i in range(2)))
        for n in names:
            pubs[n, 'scan'].publish(_scan(5 * NS, ranges))
        # r1 acts; r2's goal is in map and no map -> odom came: it waits
        assert spin_until(executor, lambda: len(got['r1']) == 1)
        cfg = ObservationConfig(beams=16)
        obs = observe(cfg, ranges[None], goal_in_frame([poses['r1']], [[3.0, 1.0]]),
                      [[0.2, 0.1]])
        want = policy_examples.straight(obs)[0]
        cmd = got['r1'][0]
        assert (cmd.header.stamp.sec, cmd.header.frame_id) == (5, 'base_link')
        assert cmd.twist.linear.x == pytest.approx(want[0], abs=1e-6)
        assert cmd.twist.angular.z == pytest.approx(want[1], abs=1e-6)
        assert got['r2'] == []
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        node.destroy_node()
        rig.destroy_node()


def test_bad_goals_are_refused_and_the_node_keeps_running(context: Any, executor: Any) -> None:
    """A goal in an unknown frame or not finite is refused; a good one then drives."""
    node = PolicyNode(context=context, parameter_overrides=[
        Parameter('policy', value='policy_examples:straight')])
    rig = rclpy.create_node('rig', context=context)
    got: List[Any] = []
    from geometry_msgs.msg import Twist
    rig.create_subscription(Twist, '/cmd_vel', got.append, 10)
    goal = rig.create_publisher(PoseStamped, '/goal_pose', 10)
    odom = rig.create_publisher(Odometry, '/odom', 10)
    scan = rig.create_publisher(LaserScan, '/scan', 10)
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: goal.get_subscription_count() > 0
                          and scan.get_subscription_count() > 0)
        odom.publish(_odom(NS, 'odom', (0.0, 0.0, 0.0), (0.0, 0.0)))
        goal.publish(_goal('base_link', 1.0, 0.0))
        goal.publish(_goal('odom', math.nan, 0.0))
        scan.publish(_scan(NS, np.ones(BEAMS)))
        assert spin_until(executor, lambda: node.driver.odom_frame(0) == 'odom')
        assert not spin_until(executor, lambda: bool(got), timeout=0.5)  # no goal: no command
        goal.publish(_goal('odom', 2.0, 0.0))
        assert spin_until(executor, lambda: node.driver.has_goal(0))
        odom.publish(_odom(2 * NS, 'odom', (0.0, 0.0, 0.0), (0.0, 0.0)))
        scan.publish(_scan(2 * NS, np.ones(BEAMS)))
        assert spin_until(executor, lambda: len(got) == 1)
        assert got[0].linear.x > 0.0
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        node.destroy_node()
        rig.destroy_node()


@pytest.mark.parametrize('policy, words', [
    (None, 'no policy given'),
    ('policy_examples:nothing', "'nothing' not found"),
    ('no/such/policy.npz', 'cannot be read as a saved policy'),
    ('os.path', 'neither a saved policy'),
    # failed before: the PolicyError was raised after the parameters' check, a traceback, exit 1
    ('policy_examples:bad_observation', 'not an ObservationConfig'),
])
def test_a_bad_policy_is_one_line_and_exit_2(policy: str, words: str) -> None:
    env = ros_env()
    env['PYTHONPATH'] = os.pathsep.join([str(Path(__file__).parents[1]),
                                         *filter(None, [env.get('PYTHONPATH')])])
    args = [] if policy is None else ['--ros-args', '-p', f'policy:={policy}']
    proc = subprocess.run([sys.executable, '-c', ENTRY, *args], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and 'Traceback' not in proc.stderr


def test_every_tf_message_of_a_poll_is_read(context: Any, executor: Any) -> None:
    """
    Two bases' map -> odom in two /tf messages taken at one poll: both are kept.

    Failed before: only the newest /tf message of a poll was read, so with several publishers
    on /tf (a base_node per robot, robot_state_publisher) a robot's map -> odom could be
    missed again and again, and its goal in map never driven to.
    """
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    names = ['r1', 'r2']
    node = PolicyNode(context=context, parameter_overrides=[
        Parameter('robots', value=names), Parameter('policy', value='policy_examples:straight'),
        Parameter('poll_rate', value=1.0)])  # both messages wait for the same poll
    rig = rclpy.create_node('rig', context=context)
    odoms = [rig.create_publisher(Odometry, f'/{n}/odom', 10) for n in names]
    tf = rig.create_publisher(TFMessage, '/tf', 10)
    executor.add_node(node)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: tf.get_subscription_count() and all(
            p.get_subscription_count() for p in odoms))
        for pub, n in zip(odoms, names):
            pub.publish(_odom(5 * NS, f'{n}/odom', (0.0, 0.0, 0.0), (0.0, 0.0)))
        for k, n in enumerate(names):
            t = TransformStamped()
            t.header.frame_id, t.child_frame_id = 'map', f'{n}/odom'
            t.transform.translation.x = float(k + 1)
            t.transform.rotation.w = 1.0
            tf.publish(TFMessage(transforms=[t]))
        robots = node.driver._robots
        assert spin_until(executor, lambda: all(r.map_to_odom is not None for r in robots)), \
            [r.map_to_odom for r in robots]
        assert [r.map_to_odom[0] for r in robots] == [1.0, 2.0]
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        node.destroy_node()
        rig.destroy_node()
