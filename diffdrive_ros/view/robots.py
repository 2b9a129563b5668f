"""
Each robot's model for the viewer: its description, its fixed joints, its turning wheels.

A robot is found by its ``joint_states`` topic (live or in a bag): the robot under namespace
``/r1`` gets ``/r1/robot_description`` (the URDF with links prefixed ``r1/``, as base_node
prefixes its frames), the fixed joints on ``/tf_static`` (both latched), and, from each of its
``joint_states`` messages, the wheels' transforms on ``/tf``
(:class:`~diffdrive_ros.view.description.JointTransforms`).
"""

from typing import Dict, Optional
import xml.etree.ElementTree as ElementTree

from diffdrive_ros.bag.schema import message_definition
from diffdrive_ros.messages.frames import resolve_frame_prefix
from diffdrive_ros.view.channels import Channels
from diffdrive_ros.view.description import (
    JointTransforms, STRING, string_message, TF_MESSAGE)

TF = '/tf'
TF_STATIC = '/tf_static'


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


def description_topic(namespace: str) -> str:
    """Return the robot description's topic for the robot of ``namespace``."""
    return namespace.rstrip('/') + '/robot_description'


class Robots:
    """
    The robots' models on a server's channels.

    :param channels: the server's channels.
    :param urdf: the expanded URDF without prefix; None: no description (``--no-description``).
    """

    def __init__(self, channels: Channels, urdf: Optional[str]) -> None:
        """Advertise ``/tf`` and ``/tf_static`` when there is a description."""
        self._channels = channels
        self._urdf = urdf
        self._robots: Dict[str, JointTransforms] = {}
        self._by_topic: Dict[str, JointTransforms] = {}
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

    def add(self, namespace: str, joint_states_topic: str, now_ns: int) -> bool:
        """
        Publish the model of the robot of ``namespace`` (once); return whether it was new.

        :param joint_states_topic: its ``joint_states`` topic, whose messages turn its wheels.
        :param now_ns: the time to stamp the fixed joints with.
        """
        if self._urdf is None or namespace in self._robots:
            return False
        urdf = prefixed(self._urdf, resolve_frame_prefix('', namespace))
        joints = JointTransforms(urdf)
        self._robots[namespace] = joints
        self._by_topic[joint_states_topic] = joints
        topic = description_topic(namespace)
        self._channels.advertise(topic, STRING, message_definition(STRING), latched=True)
        self._channels.log(topic, string_message(urdf), now_ns)
        static = joints.static(now_ns)
        if static is not None:
            self._channels.log(TF_STATIC, static, now_ns)
        return True

    def wants_joint_states(self) -> bool:
        """Whether ``joint_states`` is needed now: a client watches ``/tf``."""
        return self._urdf is not None and self._channels.subscribed(TF)

    def joint_states(self, topic: str, data: bytes, log_time: int) -> None:
        """Send the wheels' transforms for one ``joint_states`` message (CDR) on ``/tf``."""
        joints = self._by_topic.get(topic)
        if joints is None:
            return
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        try:
            msg = deserialize_message(data, JointState)
        except (RuntimeError, ValueError):
            return  # not a JointState: nothing to draw; the message itself is forwarded as is
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        out = joints.moving_transforms(stamp, dict(zip(msg.name, msg.position)))
        if out is not None:
            self._channels.log(TF, out, log_time)
