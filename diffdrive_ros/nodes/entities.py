"""
Many per-robot DDS entities, created and destroyed at a cost that stays flat per entity.

With rmw_fastrtps (Fast DDS 2.14, the Jazzy default) two costs grow with the number of entities
already in a participant, so N robots cost O(N^2) when created or destroyed the plain way
(``bench/fleet.py`` measures it):

- **creation**: each new reader is matched against every writer of its own participant, and
  each new writer against every reader, copying the other endpoint's discovery data for each
  pair (``EDP::pairing_*_with_any_local_*``), although the per-robot topics never meet inside
  the process. :func:`ignore_local_endpoints` turns that matching off for a process (the
  property ``fastdds.ignore_local_endpoints`` in a default participant profile) before rclpy
  starts; endpoints in other processes, and in other contexts of the same process, still match.
- **destruction**: destroying an endpoint asks Fast DDS whether its type is still in use, which
  walks the participant's readers in topic-name order (copying each one's topic attributes)
  until one of that type is found: for a type that no reader has (Odometry, JointState, a
  service's reply) it walks them all, and a ``cmd_vel`` reader's walk passes every service's
  request reader (``rq/...`` sorts before ``rt/...``). :func:`destroy_entities` first creates,
  per type the node uses, one subscription on a topic outside the ROS conventions
  (``/<namespace>/_type_in_use_<package>_<type>``, which sorts before every ``r...`` topic), so
  every walk stops at once; then it destroys the readers (whose removal also visits every
  writer), the writers, and those subscriptions last.

:func:`create_publishers` and :func:`create_subscriptions` are the fast path for N topics of one
type: no QoS event handlers (so the entities never enter a wait set), raw subscriptions with no
callback (taken with ``handle.take_message``), names relative to the node's namespace.
"""

import os
from pathlib import Path
import tempfile
from typing import Any, Dict, Iterable, List, MutableMapping

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile

#: The Fast DDS variables naming a default XML profile file (either disables ours).
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')

_IGNORE_LOCAL_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- diffdrive_ros fleet_node: no matching of endpoints inside one participant -->
  <participant profile_name="diffdrive_ros_fleet" is_default_profile="true">
    <rtps>
      <propertiesPolicy>
        <properties>
          <property>
            <name>fastdds.ignore_local_endpoints</name>
            <value>true</value>
          </property>
        </properties>
      </propertiesPolicy>
    </rtps>
  </participant>
</profiles>
"""


def ignore_local_endpoints(environ: MutableMapping[str, str]) -> bool:
    """
    Point Fast DDS at a default profile that does not match endpoints within a participant.

    Call it before ``rclpy.init``, in a process whose nodes talk to other processes only (as
    ``fleet_node``'s do): a subscription and a publisher on the same context would no longer
    meet. A profile file the user named already (:data:`PROFILE_VARIABLES`) is kept, and
    ``RMW_IMPLEMENTATION`` other than Fast DDS ignores the variable.

    :param environ: the environment to change (``os.environ``).
    :returns: whether the profile was set.
    """
    if any(environ.get(name) for name in PROFILE_VARIABLES):
        return False
    path = Path(tempfile.gettempdir()) / f'diffdrive_ros_fastdds_{os.getuid()}.xml'
    if not path.exists() or path.read_text() != _IGNORE_LOCAL_XML:
        part = path.with_name(f'{path.name}.{os.getpid()}')
        part.write_text(_IGNORE_LOCAL_XML)
        part.replace(path)
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    return True


def create_publishers(node: Node, msg_type: Any, topics: Iterable[str],
                      qos: QoSProfile) -> List[Any]:
    """
    Create one publisher per topic, without QoS event handlers.

    :param node: the node that holds them (never spun, for ``fleet_node``).
    :param msg_type: the message class.
    :param topics: topic names, relative to the node's namespace.
    :param qos: their QoS.
    :returns: the publishers, in ``topics`` order.
    """
    quiet = PublisherEventCallbacks(use_default_callbacks=False)
    return [node.create_publisher(msg_type, topic, qos, event_callbacks=quiet)
            for topic in topics]


def create_subscriptions(node: Node, msg_type: Any, topics: Iterable[str],
                         qos: QoSProfile) -> List[Any]:
    """
    Create one raw subscription per topic, with no callback and no QoS event handlers.

    The records are taken with ``subscription.handle.take_message(subscription.msg_type,
    True)``, which returns ``(bytes, info)`` or None.

    :param node: the node that holds them (never spun).
    :param msg_type: the message class.
    :param topics: topic names, relative to the node's namespace.
    :param qos: their QoS.
    :returns: the subscriptions, in ``topics`` order.
    """
    quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
    return [node.create_subscription(msg_type, topic, _never_called, qos, raw=True,
                                     event_callbacks=quiet)
            for topic in topics]


def _never_called(_: Any) -> None:  # the node is never spun: records are taken by hand
    pass


def destroy_entities(node: Node) -> None:
    """
    Destroy a node's subscriptions, services, clients and publishers at a flat cost each.

    One subscription per type in use is made first, where Fast DDS's type-in-use walk finds it
    at once (see the module docstring), and destroyed last; the readers go before the writers.
    With them, destroying N robots' entities costs O(N) walks instead of O(N^2).
    ``node.destroy_node()`` afterwards finds only its timers and guards left.

    :param node: the node.
    """
    types: Dict[str, Any] = {}
    for entity in list(node.subscriptions) + list(node.publishers):
        types.setdefault(_type_key(entity.msg_type), entity.msg_type)
    for entity in list(node.services) + list(node.clients):
        for msg_type in (entity.srv_type.Request, entity.srv_type.Response):
            types.setdefault(_type_key(msg_type), msg_type)
    kept = list(node.subscriptions)
    first = QoSProfile(depth=1, avoid_ros_namespace_conventions=True)
    sentinels = [node.create_subscription(msg_type, '_type_in_use_' + key, _never_called,
                                          first, raw=True,
                                          event_callbacks=SubscriptionEventCallbacks(
                                              use_default_callbacks=False))
                 for key, msg_type in sorted(types.items())]
    for sub in kept:
        node.destroy_subscription(sub)
    for srv in list(node.services):
        node.destroy_service(srv)
    for client in list(node.clients):
        node.destroy_client(client)
    for pub in list(node.publishers):
        node.destroy_publisher(pub)
    for sub in sentinels:
        node.destroy_subscription(sub)


def _type_key(msg_type: Any) -> str:
    """Return ``<package>_<Type>`` for a message class, a valid ROS name token."""
    return f"{msg_type.__module__.split('.')[0]}_{msg_type.__name__}"
