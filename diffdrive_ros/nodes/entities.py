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
- **unpairing and the entity list**: removing an endpoint still visits every endpoint of the
  other kind in its participant (Fast DDS's unpairing), R x W visits for R readers and W
  writers, and every entity created or destroyed republishes its participant's whole list of
  entities (``ros_discovery_info``). :class:`IoNodes` puts each kind of per-robot entity
  (writers, readers, services: :data:`KINDS`) of each part of :data:`ROBOTS_PER_PARTICIPANT`
  robots on a participant of its own (one rclpy ``Context`` each, as rmw_fastrtps makes one
  participant per context): a participant of writers has no reader to visit, one of readers no
  writer, and the lists grow with the part, not the fleet. The profile of
  :func:`ignore_local_endpoints` also sets ``ignoreParticipantFlags`` to
  ``FILTER_SAME_PROCESS``: the participants of one process do not discover each other (else
  each would match every endpoint of the others, the O(N^2) cost again); those of other
  processes discover each as before.
- **what remains**: each participant discovers every endpoint of every peer, so a peer with
  an endpoint per robot costs each participant of ours a share of the start-up; parts of 200
  robots keep their number at 15 for 1000 robots. rclpy holds the GIL while it creates or
  destroys an entity (its pybind11 constructors and ``destroy`` release nothing), so threads
  would not overlap that work (two threads creating on two participants took as long as one);
  and a context's participant is destroyed only once every entity on it is (rclpy's handles
  keep it alive): 1000 robots' entities left to the interpreter's exit took 10 s to go,
  against 1.5 s destroyed in order here.

:func:`create_publishers` and :func:`create_subscriptions` are the fast path for N topics of one
type: no QoS event handlers (so the entities never enter a wait set), raw subscriptions with no
callback (taken with ``handle.take_message``), names relative to the node's namespace.
"""

import hashlib
import os
from pathlib import Path
import tempfile
from typing import Any, Dict, Iterable, List, MutableMapping, Optional, Sequence

from rclpy.context import Context
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile

#: The Fast DDS variables naming a default XML profile file (either disables ours).
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')

_IGNORE_LOCAL_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- diffdrive_ros fleet_node: no matching of endpoints inside one participant, and no
       discovery between the participants of one process -->
  <participant profile_name="diffdrive_ros_fleet" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <ignoreParticipantFlags>FILTER_SAME_PROCESS</ignoreParticipantFlags>
        </discovery_config>
      </builtin>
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
    Point Fast DDS at a default profile that does not match endpoints within a process.

    Call it before ``rclpy.init``, in a process whose nodes talk to other processes only (as
    ``fleet_node``'s do): a subscription and a publisher in the same process, on one context or
    on two, would no longer meet. A profile file the user named already
    (:data:`PROFILE_VARIABLES`) is kept, and ``RMW_IMPLEMENTATION`` other than Fast DDS ignores
    the variable. The file's name carries a digest of its text, so processes of another
    version of this package never rewrite the one in use.

    :param environ: the environment to change (``os.environ``).
    :returns: whether the profile is ours (set now, or inherited from a process that set it).
    """
    digest = hashlib.sha1(_IGNORE_LOCAL_XML.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f'diffdrive_ros_fastdds_{os.getuid()}_{digest}.xml'
    named = [environ.get(name) for name in PROFILE_VARIABLES if environ.get(name)]
    if named:
        return named == [str(path)]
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


def drop_event_handlers(node: Node, entity: Any) -> None:
    """
    Take rclpy's default QoS event handlers off a publisher or subscription rclpy made.

    Each handler is a waitable of the node, one more entity in every executor wait; rclpy's
    own ``/parameter_events`` publisher has two. The entity itself stays.

    :param node: the node that holds the entity.
    :param entity: its publisher or subscription.
    """
    for handler in entity.event_handlers:
        node.remove_waitable(handler)
        handler.destroy()
    entity.event_handlers = []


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
    ``node.destroy_node()`` afterwards finds only its timers and guards left. Once the context
    is shut down (an external shutdown) no entity can be made: they are destroyed without it.

    :param node: the node.
    """
    if not node.context.ok():
        for entity in list(node.subscriptions):
            node.destroy_subscription(entity)
        for entity in list(node.services):
            node.destroy_service(entity)
        for entity in list(node.clients):
            node.destroy_client(entity)
        for entity in list(node.publishers):
            node.destroy_publisher(entity)
        return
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


#: Robots whose entities of one kind share one DDS participant in :class:`IoNodes` (see the
#: module docstring). With writers, readers and services on participants of their own, 1000
#: robots alone stop in about 0.5-0.8 s of CPU on participants of 200 against 1.3 s on the
#: 100-robot participants holding all three. Larger parts make fewer participants (each
#: discovers every endpoint of every peer) but longer entity lists, republished at every
#: entity created or destroyed: with a peer, parts of 500 started and stopped no better.
ROBOTS_PER_PARTICIPANT = 200

#: Fleets of up to this many robots keep every entity on one hidden node of the visible
#: node's context, with ``args`` too: their teardown is short on one participant, and each
#: participant costs threads and start-up.
SHARED_UP_TO = 100

#: The kinds of per-robot entities :class:`IoNodes` keeps on participants of their own, and
#: the suffix of their hidden nodes' names: the writers (odom, joint_states, ground_truth,
#: tf), the readers (cmd_vel), the services (reset_odometry).
KINDS = {'writers': 'out', 'readers': 'in', 'services': 'srv'}

#: The ROS arguments that name a value (``-r from:=to``), of which :func:`participant_args`
#: keeps the remaps and the enclave.
_KEPT = ('-r', '--remap', '-e', '--enclave')
_VALUED = _KEPT + ('-p', '--param', '--params-file', '--log-level', '--log-config-file')


def participant_args(args: Sequence[str]) -> List[str]:
    """
    Return the ROS arguments of a command line that concern hidden nodes: remaps, enclave.

    Parameters and logging options are left out (the hidden nodes have no parameters and no
    ``rosout``); the program name is kept first.

    :param args: the command line given to ``rclpy.init`` (``sys.argv``).
    :returns: ``[program, '--ros-args', '-r', rule, ...]``.
    """
    kept: List[str] = []
    ros = False
    items = list(args[1:])
    k = 0
    while k < len(items):
        item = items[k]
        if item == '--ros-args':
            ros = True
        elif item == '--':
            ros = False
        elif ros and item in _VALUED and k + 1 < len(items):
            if item in _KEPT:
                kept += [item, items[k + 1]]
            k += 1
        k += 1
    return list(args[:1]) + (['--ros-args'] + kept if kept else [])


class IoNodes:
    """
    The hidden nodes that hold a fleet's per-robot entities; never spun.

    With ``args`` None, or at most ``shared_up_to`` robots, one node on ``context`` holds every
    entity. Else, with the process's command line, the robots are cut into parts of
    :data:`ROBOTS_PER_PARTICIPANT`, and each part has one node per kind of entity
    (:data:`KINDS`), each on a context (a DDS participant) of its own, initialised with the
    remaps of ``args`` (:func:`participant_args`) on ``context``'s domain: only with the
    profile of :func:`ignore_local_endpoints` in place, which keeps the participants of one
    process from discovering each other. A participant of writers only has no reader to visit
    when one of its writers goes (Fast DDS's unpairing, see the module docstring), and one of
    readers only no writer.

    The one node is named ``_<name>_io``; the others ``_<name>_<suffix>`` for the first part
    and ``_<name>_<suffix>_<k>`` for the k-th (k >= 1), the suffix that of the kind
    (``_fleet_node_out``, ``_fleet_node_in_1``, ...); each takes the global arguments (remaps)
    under its own name.
    :attr:`nodes` are the nodes, :meth:`of` robot i's of a kind.

    :param name: the visible node's name.
    :param namespace: its namespace.
    :param count: the number of robots.
    :param context: the visible node's context.
    :param args: the process's command line, or None (see above).
    :param per_participant: robots per participant (with ``args``).
    :param kinds: the kinds the fleet has (with ``args``; the others get no participant).
    :param shared_up_to: the largest fleet kept on one node of ``context``.
    """

    def __init__(self, name: str, namespace: str, count: int, context: Context,
                 args: Optional[Sequence[str]] = None,
                 per_participant: int = ROBOTS_PER_PARTICIPANT,
                 kinds: Iterable[str] = tuple(KINDS),
                 shared_up_to: int = SHARED_UP_TO) -> None:
        """Create the contexts (with ``args``) and the nodes."""
        self._contexts: List[Context] = []
        parts = 1 if args is None else max(1, -(-count // max(1, per_participant)))
        self._per = max(1, -(-count // parts))
        self.nodes: List[Node] = []
        self._kinds: Dict[str, List[Node]] = {}
        if args is None or count <= shared_up_to:
            self._per = max(1, count)
            io_name = f'_{name}_io'
            node = Node(io_name, namespace=namespace, context=context,
                        cli_args=['--ros-args', '-r', f'__node:={io_name}'],
                        start_parameter_services=False, enable_rosout=False)
            self.nodes.append(node)
            self._kinds = {kind: [node] for kind in KINDS}
            return
        wanted = set(kinds)
        for kind, suffix in KINDS.items():
            if kind not in wanted:
                continue
            self._kinds[kind] = []
            for k in range(parts):
                own = Context()
                own.init(participant_args(args), initialize_logging=False,
                         domain_id=context.get_domain_id())
                self._contexts.append(own)
                io_name = f'_{name}_{suffix}' + (f'_{k}' if k else '')
                node = Node(io_name, namespace=namespace, context=own,
                            cli_args=['--ros-args', '-r', f'__node:={io_name}'],
                            start_parameter_services=False, enable_rosout=False)
                self.nodes.append(node)
                self._kinds[kind].append(node)

    def of(self, i: int, kind: str = 'writers') -> Node:
        """Return the node that holds robot i's entities of a kind (:data:`KINDS`)."""
        return self._kinds[kind][i // self._per]

    def destroy(self) -> None:
        """Destroy every node's entities (:func:`destroy_entities`), the nodes, own contexts."""
        for node in self.nodes:
            destroy_entities(node)
            node.destroy_node()
        for context in self._contexts:
            context.try_shutdown()
        self.nodes = []
        self._kinds = {}
        self._contexts = []
