"""
Each robot's model for the viewer: its description, its fixed joints, its turning wheels.

A robot is found by its ``joint_states`` topic (live or in a bag): the robot under namespace
``/r1`` gets ``/r1/robot_description`` (the URDF with links prefixed ``r1/``, as base_node
prefixes its frames), the fixed joints on ``/tf_static`` (both latched), and, from each of its
``joint_states`` messages, the wheels' transforms on ``/tf``
(:class:`~diffdrive_ros.view.description.JointTransforms`). Foxglove draws an Odometry as one
pose, so the view also keeps each robot's track: ``<robot>/odom_path`` and
``<robot>/ground_truth_path`` (``nav_msgs/msg/Path``, a pose every ``PATH_STEP_NS`` of stamps,
the last ``PATH_POSES``, sent every ``PATH_PUBLISH_NS``). Each is computed only while a client
watches it (:meth:`Robots.sources` names the topics it needs).

Message content never stops the view: :meth:`Robots.feed` is the one place every conversion
(wheels, tracks) runs through, and a message it cannot convert (truncated, not the type, a
frame id or joint name past ``wire.MAX_NAME_BYTES``, a pose that is not finite) is dropped for
that channel, with at most one warning per channel every ``WARN_PERIOD_S``
(:class:`DropWarnings`); the message itself is still forwarded on its own channel as it came.
"""

import time
from typing import Callable, Dict, Optional, Set, Tuple
import xml.etree.ElementTree as ElementTree

from diffdrive_ros.bag.schema import message_definition
from diffdrive_ros.messages.frames import resolve_frame_prefix
from diffdrive_ros.view import wire
from diffdrive_ros.view.channels import Channels
from diffdrive_ros.view.description import (
    DescriptionError, JointTransforms, STRING, string_message, TF_MESSAGE)
from diffdrive_ros.view.logs import escaped

TF = '/tf'
TF_STATIC = '/tf_static'
PATH = 'nav_msgs/msg/Path'
#: The tracks: source topic name -> track topic name, in a robot's namespace.
TRACKS = {'odom': 'odom_path', 'ground_truth': 'ground_truth_path'}
PATH_STEP_NS = 100_000_000
PATH_POSES = 1200
PATH_PUBLISH_NS = 500_000_000
#: How old the account of the watched /tf and tracks may be when a message is fed, s.
WATCH_PERIOD_S = 0.25
#: How often one channel's warning about dropped messages may be repeated, s.
WARN_PERIOD_S = 5.0
#: The longest piece of an error's text put in a warning, characters.
WARN_TEXT = 200


class DropWarnings:
    """
    The throttled warnings for messages a channel could not convert.

    :param warn: called with each warning line.
    :param period: at most one line per channel this often, s; the others are counted.
    :param clock: monotonic seconds.
    """

    def __init__(self, warn: Callable[[str], None], period: float = WARN_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Start with nothing dropped."""
        self._warn = warn
        self._period = period
        self._clock = clock
        self._last: Dict[str, Tuple[float, int]] = {}  # channel -> (last warned, dropped since)
        self.dropped = 0

    def __call__(self, channel: str, source: str, err: BaseException) -> None:
        """Count one message of ``source`` dropped for ``channel``; warn if the period is up."""
        self.dropped += 1
        now = self._clock()
        last, since = self._last.get(channel, (None, 0))
        if last is not None and now - last < self._period:
            self._last[channel] = (last, since + 1)
            return
        self._last[channel] = (now, 0)
        more = f'; {since} more since the last warning' if since else ''
        self._warn(f'{escaped(channel)}: dropped a message of {escaped(source)} that cannot be '
                   f'converted ({type(err).__name__}: {escaped(str(err), WARN_TEXT)}){more}')


class _Track:
    """One robot's track of one Odometry topic."""

    def __init__(self) -> None:
        self.poses: Optional[wire.PathBuffer] = None
        self.last_ns: Optional[int] = None
        self.sent_ns: Optional[int] = None


def prefixed(urdf: str, prefix: str) -> str:
    """
    Return ``urdf`` with ``prefix`` before every link name, as the xacro's ``prefix`` argument.

    Joint names stay as ``joint_states`` has them; link names (frames) and the joints' parent
    and child links get the prefix.
    """
    if not prefix:
        return urdf
    root = ElementTree.fromstring(urdf)
    for link in root.iter('link'):
        link.set('name', prefix + link.get('name', ''))
    for joint in root.iter('joint'):
        for end in ('parent', 'child'):
            element = joint.find(end)
            if element is not None:
                element.set('link', prefix + element.get('link', ''))
    return ElementTree.tostring(root, encoding='unicode')


def _track_topic(source: str) -> str:
    head, _, last = source.rpartition('/')
    return f'{head}/{TRACKS[last]}'


def description_topic(namespace: str) -> str:
    """Return the robot description's topic for the robot of ``namespace``."""
    return namespace.rstrip('/') + '/robot_description'


class Robots:
    """
    The robots' models on a server's channels.

    :param channels: the server's channels.
    :param urdf: the expanded URDF without prefix; None: no description (``--no-description``).
    :param warn: called with the warning line of a message dropped (throttled per channel).
    """

    def __init__(self, channels: Channels, urdf: Optional[str],
                 warn: Callable[[str], None] = lambda line: None) -> None:
        """Advertise ``/tf`` and ``/tf_static`` when there is a description."""
        self._channels = channels
        self._warn = warn
        self.drops = DropWarnings(warn)
        self._refused: Set[str] = set()  # namespaces no robot model can be made for
        self._urdf = urdf
        self._robots: Dict[str, JointTransforms] = {}
        self._by_topic: Dict[str, JointTransforms] = {}
        self._tracks: Dict[str, _Track] = {}  # source topic -> its track
        self._latched: list = []  # (topic, data, log_time): sent again by refresh()
        self._watched_at = -WATCH_PERIOD_S
        self._tf_watched = False
        self._watched_tracks: Set[str] = set()
        if urdf is not None:
            channels.advertise(TF, TF_MESSAGE, message_definition(TF_MESSAGE))
            channels.advertise(TF_STATIC, TF_MESSAGE, message_definition(TF_MESSAGE),
                               latched=True)

    @property
    def enabled(self) -> bool:
        """Whether the view publishes the robots' description."""
        return self._urdf is not None

    @property
    def namespaces(self) -> list:
        """Return the namespaces of the robots found so far."""
        return sorted(self._robots)

    @property
    def joint_states_topics(self) -> Set[str]:
        """Return the robots' ``joint_states`` topics (only the newest message of each matters)."""
        return set(self._by_topic)

    def add(self, namespace: str, joint_states_topic: str, now_ns: int) -> bool:
        """
        Publish the model of the robot of ``namespace`` (once); return whether it was new.

        :param joint_states_topic: its ``joint_states`` topic, whose messages turn its wheels.
        :param now_ns: the time to stamp the fixed joints with.

        A namespace whose prefixed link names are not XML (a bag's topic name can hold any
        character: ``view --bag`` ended in a traceback) gets no model, and one warning.
        """
        if self._urdf is None or namespace in self._robots or namespace in self._refused:
            return False
        try:
            urdf = prefixed(self._urdf, resolve_frame_prefix('', namespace))
            joints = JointTransforms(urdf)
        except (DescriptionError, ElementTree.ParseError) as err:
            self._refused.add(namespace)
            self._warn(f'no robot model for the namespace {escaped(namespace)} of '
                       f'{escaped(joint_states_topic)}: {escaped(str(err), WARN_TEXT)}')
            return False
        self._robots[namespace] = joints
        self._by_topic[joint_states_topic] = joints
        topic = description_topic(namespace)
        self._channels.advertise(topic, STRING, message_definition(STRING), latched=True)
        self._latched.append((topic, string_message(urdf), now_ns))
        self._channels.log(*self._latched[-1])
        static = joints.static(now_ns)
        if static is not None:
            self._latched.append((TF_STATIC, static, now_ns))
            self._channels.log(*self._latched[-1])
        base = namespace.rstrip('/')
        for source, track in TRACKS.items():
            self._tracks[f'{base}/{source}'] = _Track()
            self._channels.advertise(f'{base}/{track}', PATH, message_definition(PATH))
        return True

    def refresh(self) -> None:
        """
        Send every robot's description and fixed joints again to the clients watching them.

        A client that subscribed gets them at once (:meth:`Channels.replay`); this covers one
        that lost them from a full queue. Called every few seconds.
        """
        for topic, data, log_time in self._latched:
            self._channels.send(topic, data, log_time)

    def sources(self) -> Set[str]:
        """Return the topics needed now: joint_states for a watched /tf, odom for its track."""
        self._watch()
        needed = set(self._by_topic) if self._tf_watched else set()
        return needed | self._watched_tracks

    def _watch(self) -> None:
        """Look again at which of the robots' channels clients watch (the server's account)."""
        self._watched_at = time.monotonic()
        self._tf_watched = self._urdf is not None and self._channels.subscribed(TF)
        self._watched_tracks = {s for s in self._tracks
                                if self._channels.subscribed(_track_topic(s))}

    def _watching(self) -> None:
        """Refresh :meth:`_watch` if it is older than ``WATCH_PERIOD_S`` (per message: cheap)."""
        if time.monotonic() - self._watched_at >= WATCH_PERIOD_S:
            self._watch()

    def feed(self, topic: str, data: bytes, log_time: int) -> None:
        """
        Use one message of a source topic: wheels from joint_states, a track from odom.

        Whatever the message holds, nothing is raised: a message that cannot be converted is
        dropped for the channel it feeds, with a throttled warning (:class:`DropWarnings`).
        """
        self._watching()
        if topic in self._by_topic:
            if self._tf_watched:
                channel, convert = TF, self.joint_states
            else:
                return
        elif topic in self._watched_tracks:
            channel, convert = _track_topic(topic), self._track
        else:
            return
        try:
            convert(topic, data, log_time)
        except Exception as err:  # noqa: B902 (message content never stops the view)
            self.drops(channel, topic, err)

    def _track(self, topic: str, data: bytes, log_time: int) -> None:
        track = self._tracks[topic]
        stamp = wire.stamp_ns(data)
        if track.last_ns is not None and stamp < track.last_ns and track.poses is not None:
            track.poses.clear()  # the clock went back (a looped bag): a new track
            track.sent_ns = None
        if track.last_ns is None or stamp - track.last_ns >= PATH_STEP_NS or not track.poses:
            stamp, frame, pose = wire.odometry_pose(data)
            if track.poses is None or track.poses.frame != frame:
                track.poses = wire.PathBuffer(frame, PATH_POSES)
            track.poses.append(stamp, pose)
            track.last_ns = stamp
        if track.sent_ns is None or stamp - track.sent_ns >= PATH_PUBLISH_NS:
            track.sent_ns = stamp
            self._channels.log(_track_topic(topic), track.poses.encode(stamp), log_time)

    def joint_states(self, topic: str, data: bytes, log_time: int) -> None:
        """
        Send the wheels' transforms for one ``joint_states`` message (CDR) on ``/tf``.

        :raises wire.WireError: if the bytes are not a JointState the view can use.
        """
        joints = self._by_topic.get(topic)
        if joints is None:
            return
        stamp, positions = wire.joint_positions(data)
        out = joints.moving_transforms(stamp, positions)
        if out is not None:
            self._channels.log(TF, out, log_time)
