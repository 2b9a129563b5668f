"""The robots' models on a stand-in for the server's channels: tracks and wheels from raw CDR."""

from typing import Dict, List, Set, Tuple

from diffdrive_ros.view.description import expand, JointTransforms
from diffdrive_ros.view.robots import PATH_PUBLISH_NS, PATH_STEP_NS, prefixed, Robots

NS = 1_000_000_000


class FakeChannels:
    """What :class:`Robots` uses of :class:`~diffdrive_ros.view.channels.Channels`."""

    def __init__(self, watched: Set[str]) -> None:
        self.watched = watched
        self.logged: Dict[str, List[Tuple[bytes, int]]] = {}

    def advertise(self, topic: str, msgtype: str, definition: str, latched: bool = False) -> bool:
        return True

    def log(self, topic: str, data: bytes, log_time: int) -> None:
        self.logged.setdefault(topic, []).append((data, log_time))

    send = log

    def subscribed(self, topic: str) -> bool:
        return topic in self.watched


def _odom(stamp: int, x: float) -> bytes:
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = 'r1/odom', 'r1/base_link'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, NS)
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    return serialize_message(msg)


def test_a_watched_track_is_a_pose_every_step_sent_every_publish_period() -> None:
    """An odom at 50 Hz for 1.2 s: a pose each 0.1 s of stamps, the Path sent each 0.5 s."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message

    channels = FakeChannels({'/r1/odom_path'})
    robots = Robots(channels, expand(''))
    assert robots.add('/r1', '/r1/joint_states', 0)
    assert robots.sources() == {'/r1/odom'}
    stamps = [k * NS // 50 for k in range(61)]
    for stamp in stamps:
        robots.feed('/r1/odom', _odom(stamp, stamp / NS), stamp + 7)
    robots.feed('/r1/odom', b'\x00\x01\x00\x00not odometry', 0)  # skipped, nothing raised
    sent = channels.logged['/r1/odom_path']
    assert [t for _, t in sent] == [s + 7 for s in stamps if s % PATH_PUBLISH_NS == 0]
    last = deserialize_message(sent[-1][0], Path)
    assert last.header.frame_id == 'r1/odom'
    poses = [(p.header.stamp.sec * NS + p.header.stamp.nanosec, p.pose.position.x)
             for p in last.poses]
    sent_at = stamps[-1] - stamps[-1] % PATH_PUBLISH_NS  # the last Path: 1.0 s, poses to then
    assert poses == [(s, s / NS) for s in stamps if s % PATH_STEP_NS == 0 and s <= sent_at]
    assert all(p.header.frame_id == 'r1/odom' and p.pose.orientation.w == 1.0
               for p in last.poses)
    assert '/r1/ground_truth_path' not in channels.logged  # not watched: not computed


def test_the_wheels_follow_joint_states_only_while_tf_is_watched() -> None:
    """Each joint_states fed gives the wheel transforms of its stamp on /tf, if /tf is watched."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    urdf = expand('')
    js = JointState()
    js.header.stamp.sec, js.header.stamp.nanosec = 2, 5
    js.name = ['left_wheel_joint', 'right_wheel_joint']
    js.position, js.velocity = [0.7, -2.0], [0.0, 0.0]
    quiet = FakeChannels(set())
    robots = Robots(quiet, urdf)
    robots.add('/r1', '/r1/joint_states', 0)
    robots.feed('/r1/joint_states', serialize_message(js), 9)
    assert '/tf' not in quiet.logged and robots.sources() == set()
    channels = FakeChannels({'/tf'})
    robots = Robots(channels, urdf)
    robots.add('/r1', '/r1/joint_states', 0)
    assert robots.sources() == {'/r1/joint_states'}
    robots.feed('/r1/joint_states', serialize_message(js), 9)
    expected = JointTransforms(prefixed(urdf, 'r1/')).moving_transforms(
        2 * NS + 5, {'left_wheel_joint': 0.7, 'right_wheel_joint': -2.0})
    assert channels.logged['/tf'] == [(expected, 9)]
