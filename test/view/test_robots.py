"""The robots' models on a stand-in for the server's channels: tracks and wheels from raw CDR."""

from typing import Dict, List, Set, Tuple

from diffdrive_ros.view.description import expand, JointTransforms
from diffdrive_ros.view.robots import (
    DropWarnings, PATH_PUBLISH_NS, PATH_STEP_NS, prefixed, Robots, WARN_PERIOD_S)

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


def _js(sec: int, nanosec: int, names: List[str], positions: List[float]) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    js = JointState()
    js.header.stamp.sec, js.header.stamp.nanosec = sec, nanosec
    js.name, js.position = names, positions
    return serialize_message(js)


def _absurd_odom(frame: str = 'r1/odom') -> bytes:
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    msg = Odometry()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 2 ** 31 - 1, 2 ** 32 - 1
    msg.pose.pose.orientation.w = 1.0
    return serialize_message(msg)


def test_the_latest_stamp_a_message_holds_is_written_as_the_latest_time() -> None:
    """Stamped sec 2**31 - 1, nanosec 2**32 - 1 (issue 26): /tf and the track go out, clamped."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message
    from tf2_msgs.msg import TFMessage

    channels = FakeChannels({'/tf', '/r1/odom_path'})
    robots = Robots(channels, expand(''))
    robots.add('/r1', '/r1/joint_states', 0)
    robots.feed('/r1/joint_states', _js(2 ** 31 - 1, 2 ** 32 - 1, ['left_wheel_joint'], [1.0]),
                5)
    robots.feed('/r1/odom', _absurd_odom(), 6)
    latest = (2 ** 31 - 1, NS - 1)
    tf = deserialize_message(channels.logged['/tf'][0][0], TFMessage)
    assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in tf.transforms} == {latest}
    path = deserialize_message(channels.logged['/r1/odom_path'][0][0], Path)
    assert (path.header.stamp.sec, path.header.stamp.nanosec) == latest
    assert (path.poses[0].header.stamp.sec, path.poses[0].header.stamp.nanosec) == latest
    assert robots.drops.dropped == 0


def test_a_message_that_cannot_be_converted_is_dropped_with_a_throttled_warning() -> None:
    """A 200 KB frame id, NaN poses, garbage: dropped per channel, one line per period."""
    lines: List[str] = []
    channels = FakeChannels({'/tf', '/r1/odom_path'})
    robots = Robots(channels, expand(''), warn=lines.append)
    robots.add('/r1', '/r1/joint_states', 0)
    for _ in range(50):
        robots.feed('/r1/odom', _absurd_odom('x' * 200_000 + '\nFORGED'), 1)
        robots.feed('/r1/joint_states', _js(1, 0, ['left_wheel_joint'], [float('nan')]), 1)
        robots.feed('/r1/joint_states', b'\x00\x01\x00\x00\xff', 1)
    assert '/r1/odom_path' not in channels.logged and '/tf' not in channels.logged
    assert robots.drops.dropped == 150
    assert len(lines) == 2 and all('\n' not in s for s in lines)
    assert lines[0].startswith('/r1/odom_path: dropped a message of /r1/odom')
    assert 'a name of 200007 bytes (more than 256)' in lines[0]
    assert lines[1].startswith('/tf: dropped a message of /r1/joint_states')
    robots.feed('/r1/odom', _odom(NS, 1.0), 2)  # a good one after them is drawn
    assert len(channels.logged['/r1/odom_path']) == 1


def test_the_warning_repeats_after_its_period_with_the_count() -> None:
    """After ``WARN_PERIOD_S`` the next drop warns again and says how many were not told."""
    lines: List[str] = []
    now = [0.0]
    drops = DropWarnings(lines.append, clock=lambda: now[0])
    for _ in range(4):
        drops('/tf', '/r1/joint_states', ValueError('bad'))
    now[0] = WARN_PERIOD_S
    drops('/tf', '/r1/joint_states', ValueError('bad'))
    assert len(lines) == 2 and lines[1].endswith('; 3 more since the last warning')


def test_a_namespace_no_urdf_can_hold_is_one_warning_not_a_traceback() -> None:
    """
    A bag's topic ``/r<ESC>[31m1/joint_states``: no model for it, one escaped line, no raise.

    The prefixed URDF was not XML, and ``view --bag`` ended in a DescriptionError traceback.
    """
    lines: List[str] = []
    channels = FakeChannels({'/tf'})
    robots = Robots(channels, expand(''), warn=lines.append)
    namespace = '/r\x1b[31m\n1'
    assert not robots.add(namespace, namespace + '/joint_states', 0)
    assert not robots.add(namespace, namespace + '/joint_states', 0)
    assert robots.namespaces == [] and robots.sources() == set()
    assert len(lines) == 1 and '\x1b' not in lines[0] and '\n' not in lines[0]
    assert '/r\\x1b[31m\\n1' in lines[0] and 'no robot model' in lines[0]
    assert robots.add('/r2', '/r2/joint_states', 0)


def test_the_warning_escapes_the_topic_names_of_a_bag() -> None:
    """The channel and source of a drop warning come from a bag's topic names: escaped."""
    lines: List[str] = []
    drops = DropWarnings(lines.append)
    drops('/a\x1b[2J\n/odom_path', '/a\x1b[2J\n/odom', ValueError('x'))
    assert len(lines) == 1 and '\x1b' not in lines[0] and '\n' not in lines[0]
    assert lines[0].startswith('/a\\x1b[2J\\n/odom_path: dropped a message of /a\\x1b[2J\\n/odom')
