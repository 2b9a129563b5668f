"""
fleet_node's ``/tf`` with the built tf2_msgs: one message per tick carrying every robot.

fleet_node (issue 11) runs as its console script under ``-r __ns:=/site``; a listener with
tf2's listener QoS checks that each ``/tf`` message holds one transform per robot, labelled
with that robot's prefixed frames, at the pose and stamp of that robot's ``odom``.
"""

from pathlib import Path
import signal
import subprocess
import sys
from typing import Any, Dict, List

from helpers import ros_env, spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

FLEET_NODE = Path(sys.executable).parent / 'fleet_node'
NS = 1_000_000_000
ROBOTS = ['a', 'b', 'c']
POSES = [0.0, 0.0, 0.0, 1.0, 2.0, 0.5, -1.0, 0.5, -2.0]
pytestmark = pytest.mark.ros


def _stamp(header: Any) -> int:
    return header.stamp.sec * NS + header.stamp.nanosec


@pytest.mark.slow
def test_one_tf_message_per_tick_carries_every_robot(context: Any, executor: Any,
                                                     tf2_msgs: Any) -> None:
    """Each /tf message: a, b, c in order, site/<robot>/odom -> base_link, odom's pose, tf QoS."""
    node = rclpy.create_node('fleet_tf_probe', context=context)
    tfs: List[Any] = []
    odom: Dict[str, Dict[int, Odometry]] = {r: {} for r in ROBOTS}
    node.create_subscription(tf2_msgs.TFMessage, '/tf', tfs.append, QoSProfile(depth=100))
    for robot in ROBOTS:
        node.create_subscription(
            Odometry, f'/site/{robot}/odom',
            lambda m, r=robot: odom[r].__setitem__(_stamp(m.header), m), 100)
    executor.add_node(node)
    proc = subprocess.Popen(
        [str(FLEET_NODE), '--ros-args', '-r', '__ns:=/site', '-p', f'robots:={ROBOTS}',
         '-p', f'initial_poses:={POSES}'], env=ros_env(), text=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        def matched() -> bool:
            return any(all(_stamp(m.transforms[0].header) in odom[r] for r in ROBOTS)
                       for m in tfs[-20:]) and len(tfs) >= 5
        assert spin_until(executor, matched, timeout=60.0), f'{len(tfs)} /tf messages'
        (info,) = node.get_publishers_info_by_topic('/tf')  # tf2's broadcaster QoS
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert info.qos_profile.durability == DurabilityPolicy.VOLATILE
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.remove_node(node)
        node.destroy_node()
    assert proc.returncode == 0, err
    assert 'tf2_msgs is not importable' not in err
    for msg in tfs:
        assert [t.child_frame_id for t in msg.transforms] == [f'site/{r}/base_link'
                                                              for r in ROBOTS]
        assert [t.header.frame_id for t in msg.transforms] == [f'site/{r}/odom' for r in ROBOTS]
        assert len({_stamp(t.header) for t in msg.transforms}) == 1
    msg = next(m for m in reversed(tfs)
               if all(_stamp(m.transforms[0].header) in odom[r] for r in ROBOTS))
    for robot, t in zip(ROBOTS, msg.transforms):
        pose = odom[robot][_stamp(t.header)].pose.pose
        assert (t.transform.translation.x, t.transform.translation.y) \
            == (pose.position.x, pose.position.y)
        assert t.transform.rotation == pose.orientation
    assert [t.transform.translation.y for t in msg.transforms] == [0.0, 2.0, 0.5]


@pytest.mark.slow
def test_tf_per_robot_and_global_remaps_reach_every_topic(context: Any, executor: Any,
                                                          tf2_msgs: Any) -> None:
    """tf_topic:=tf: each robot's tree on /site/<robot>/tf; -r remaps reach the hidden I/O node."""
    node = rclpy.create_node('fleet_tf_probe', context=context)
    tfs: Dict[str, List[Any]] = {t: [] for t in ['/tf', '/site/a/tf', '/site/b/tf']}
    for topic, got in tfs.items():
        node.create_subscription(tf2_msgs.TFMessage, topic, got.append, QoSProfile(depth=100))
    remapped: List[Odometry] = []
    node.create_subscription(Odometry, '/site/c/odom_remapped', remapped.append, 10)
    executor.add_node(node)
    proc = subprocess.Popen(
        [str(FLEET_NODE), '--ros-args', '-r', '__ns:=/site', '-r', '__node:=yard',
         '-r', '/site/c/odom:=/site/c/odom_remapped', '-p', 'tf_topic:=tf',
         '-p', 'tf_frame_prefix_enable:=false', '-p', f'robots:={ROBOTS}',
         '-p', f'initial_poses:={POSES}'], env=ros_env(), text=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        assert spin_until(executor, lambda: len(tfs['/site/a/tf']) >= 3
                          and len(tfs['/site/b/tf']) >= 3 and remapped, timeout=60)
        names = node.get_node_names()
        assert 'yard' in names and '_yard_io' in names
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.remove_node(node)
        node.destroy_node()
    assert proc.returncode == 0, err
    assert not tfs['/tf']
    for robot, pose_y in (('a', 0.0), ('b', 2.0)):  # a tree each: shared frame names are fine
        for msg in tfs[f'/site/{robot}/tf']:
            ((parent, child, y),) = [(t.header.frame_id, t.child_frame_id,
                                      t.transform.translation.y) for t in msg.transforms]
            assert (parent, child, y) == ('odom', 'base_link', pose_y)
