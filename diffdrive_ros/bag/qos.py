"""
The QoS a raw subscriber takes to hear every publisher of a topic (``record``, ``view``).

A subscription matches a publisher only if it asks for no more than the publisher offers:
a reliable reader does not match a best-effort writer, and a transient-local reader does not
match a volatile one. So the subscriber is best effort if one publisher is, and transient
local (it then gets the latched messages sent before it joined) only if all are, as
``ros2 bag record`` chooses.
"""

from typing import Any, Iterable

#: Messages each subscription queues while its reader is busy (a second at 1 kHz).
SUBSCRIPTION_DEPTH = 1000


def subscription_qos(infos: Iterable[Any], depth: int = SUBSCRIPTION_DEPTH,
                     best_effort: bool = False) -> Any:
    """
    Return the rclpy QoS profile to subscribe with, given the topic's publishers.

    :param infos: the topic's publishers (``TopicEndpointInfo``, as
        ``Node.get_publishers_info_by_topic`` returns).
    :param depth: the history depth (keep last).
    :param best_effort: best effort even where every publisher is reliable, unless all are
        transient local (latched messages need a reliable reader). A reliable reader makes each
        publisher keep and resend what it has not acknowledged; the view, which may drop a
        message, spares the simulation that work.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    infos = list(infos)
    latched = bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    qos = QoSProfile(depth=depth)
    if (infos and not all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                          for i in infos)) or (best_effort and not latched):
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    if latched:
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos
