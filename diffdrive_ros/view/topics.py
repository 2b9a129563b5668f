"""
Which topics the view bridges, and which robot a topic belongs to (ROS-free).

By default the view bridges every topic of the package's nodes that it finds on the graph:
each robot's ``odom``, ``ground_truth``, ``joint_states``, ``scan``, ``imu`` and
``robot_description``,
the trajectory node's ``reference_path``, ``reference_pose`` and ``tracking_error``, the
world's ``map``, and the transforms (``/tf``, ``/tf_static``, and ``<robot>/tf`` of a fleet
with ``tf_topic: tf``). A topic is matched by its last name, so every robot of a fleet
(``/r1/odom``, ``/r2/odom``) and every namespace is found, including robots that appear later.
"""

from typing import Iterable, Optional

#: The last names of the package's topics that the view bridges.
VIEWED_NAMES = frozenset({
    'odom', 'ground_truth', 'joint_states', 'reference_path', 'reference_pose',
    'tracking_error', 'map', 'scan', 'imu', 'robot_description', 'tf', 'tf_static',
})
#: The topic whose messages give a robot: each publisher of it is one base.
JOINT_STATES = 'joint_states'


def absolute(topic: str) -> str:
    """Return ``topic`` with a leading ``/``."""
    return topic if topic.startswith('/') else '/' + topic


def is_viewed(topic: str, named: Optional[Iterable[str]] = None) -> bool:
    """
    Whether the view bridges ``topic``.

    :param topic: an absolute topic name.
    :param named: the topics named on the command line; None: the package's topics.
    """
    if named is not None:
        return absolute(topic) in {absolute(t) for t in named}
    return topic.rsplit('/', 1)[-1] in VIEWED_NAMES


def robot_namespace(topic: str) -> Optional[str]:
    """
    Return the namespace of the robot whose ``joint_states`` this is, or None.

    ``/joint_states`` is the robot of namespace ``/``; ``/r1/joint_states`` that of ``/r1``.
    """
    head, _, last = absolute(topic).rpartition('/')
    if last != JOINT_STATES:
        return None
    return head or '/'
