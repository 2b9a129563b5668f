"""
The live bridge: the package's topics, taken raw from the ROS graph, on Foxglove channels.

Every half second the bridge looks at the graph: each new topic it views
(:func:`~diffdrive_ros.view.topics.is_viewed`) gets a channel with its ``ros2msg`` schema, and each
new ``joint_states`` a robot model (:class:`~diffdrive_ros.view.robots.Robots`), so robots that
appear later are advertised then. The ROS subscriptions follow the clients: a topic is
subscribed (raw, best effort unless it is latched:
:func:`~diffdrive_ros.bag.qos.subscription_qos`) while some client watches it, so the view costs
almost nothing with no client. As ``fleet_node`` takes its commands, the subscriptions belong
to a second node that is never spun and are drained by one timer (``poll_hz``), so the executor
is not woken once per message whatever the fleet's size.
"""

import time
from typing import Any, Dict, Iterable, List, Optional, Tuple

from diffdrive_ros.bag.qos import subscription_qos
from diffdrive_ros.bag.reader import message_class
from diffdrive_ros.bag.schema import message_definition, SchemaError
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.view.channels import Channels
from diffdrive_ros.view.robots import Robots
from diffdrive_ros.view.topics import is_viewed, robot_namespace

DISCOVER_PERIOD_S = 0.5
#: How often the subscriptions are checked against the clients' and the robots' models sent again.
RECONCILE_PERIOD_S = 0.25
REFRESH_PERIOD_S = 5.0
#: What a drain does with a subscription's messages besides forwarding them.
FEED, JOINTS = 'feed every message to the robots', 'feed the newest to the robots'


class Bridge:
    """
    The view's ROS side.

    :param node: the spun node (its timers discover and drain).
    :param io: a node that is never spun, holding the raw subscriptions.
    :param channels: the server's channels.
    :param robots: the robots' models.
    :param named: the topics named on the command line; None: the package's topics.
    :param poll_hz: how often the subscriptions are drained.
    """

    def __init__(self, node: Any, io: Any, channels: Channels, robots: Robots,
                 named: Optional[Iterable[str]] = None, poll_hz: float = 50.0) -> None:
        """Create the timers; the first discovery runs at once."""
        self.node = node
        self.io = io
        self.channels = channels
        self.robots = robots
        self.named = list(named) if named is not None else None
        self._types: Dict[str, str] = {}
        self._classes: Dict[str, Any] = {}
        self._subs: Dict[str, Any] = {}
        self._skipped: set = set()
        self._version = -1
        self._readers: List[Tuple[str, Any, Any, Any, Optional[str]]] = []
        self.forwarded = 0
        self.discover()
        node.create_timer(DISCOVER_PERIOD_S, self.discover)
        node.create_timer(RECONCILE_PERIOD_S, self._reconcile)
        node.create_timer(REFRESH_PERIOD_S, robots.refresh)
        node.create_timer(1.0 / poll_hz, self.drain)

    def discover(self) -> None:
        """Advertise the viewed topics and robots that appeared since the last look."""
        now = time.time_ns()
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._types or topic in self._skipped or not types:
                continue
            if not is_viewed(topic, self.named):
                continue
            msgtype = types[0]
            cls = message_class(msgtype)
            try:
                definition = message_definition(msgtype) if cls is not None else None
            except SchemaError:
                definition = None
            if definition is None:
                self._skipped.add(topic)
                self.node.get_logger().warning(self._not_bridged(topic, msgtype))
                continue
            own = self.channels.topics().get(topic)
            if own is not None and own != msgtype:  # the view's own /tf: one schema a channel
                self._skipped.add(topic)
                self.node.get_logger().warning(
                    f"not viewing '{peer_text(topic)}': its type '{peer_text(msgtype)}' is not "
                    f"that of the view's own '{peer_text(topic)}' ({own})")
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            latched = bool(infos) and subscription_qos(infos).durability.name == \
                'TRANSIENT_LOCAL'
            self._types[topic], self._classes[topic] = msgtype, cls
            self.channels.advertise(topic, msgtype, definition, latched=latched)
            self.node.get_logger().info(f'advertising {peer_text(topic)} ({peer_text(msgtype)})')
            namespace = robot_namespace(topic)
            if namespace is not None and self.robots.add(namespace, topic, now):
                self.node.get_logger().info(f'robot model for {peer_text(namespace)}')
        self._version = -1  # publishers may have changed: look at the subscriptions again

    def _not_bridged(self, topic: str, msgtype: str) -> str:
        """Say that ``topic`` of the graph is not bridged, and what its channel serves if any."""
        name = peer_text(topic)
        why = f"message type '{peer_text(msgtype)}' is not installed"
        if topic not in self.channels.topics():
            return f"not viewing '{name}': {why}"
        return (f"'{name}' serves only the view's own robot model transforms: the graph's "
                f"'{name}' is not bridged ({why})")

    def _reconcile(self) -> None:
        """Subscribe to what clients watch (and joint_states for the wheels); drop the rest."""
        sources = self.robots.sources()
        wanted = (self.channels.wanted() | sources) & set(self._types)
        for topic in set(self._subs) - wanted:
            self.io.destroy_subscription(self._subs.pop(topic))
            self.channels.forget(topic)
        for topic in wanted - set(self._subs):
            qos = subscription_qos(self.io.get_publishers_info_by_topic(topic), best_effort=True)
            self._subs[topic] = self.io.create_subscription(
                self._classes[topic], topic, _ignore, qos, raw=True)
        self._readers = [
            (topic, sub.handle.take_message, self._classes[topic],
             self.channels.sender(topic) if self.channels.subscribed(topic) else None,
             (JOINTS if topic in self.robots.joint_states_topics else FEED)
             if topic in sources else None)
            for topic, sub in self._subs.items()]

    def drain(self) -> None:
        """
        Forward every message waiting in the subscriptions; feed the robots' models.

        Per message only the take and the send run in Python; the wheels need only the newest
        ``joint_states`` of each robot, so the others of one drain are not decoded.
        """
        version = self.channels.version
        if version != self._version:
            self._version = version
            self._reconcile()
        self.channels.replay()
        feed = self.robots.feed
        now = time.time_ns
        forwarded = 0
        for topic, take, cls, send, use in self._readers:
            newest = None
            got = take(cls, True)
            while got is not None:
                data, info = got
                received = info.get('received_timestamp') or now()
                if send is not None:
                    send(data, received)  # the server sends it to the subscribed clients
                    forwarded += 1
                if use is FEED:
                    feed(topic, data, received)
                newest = got
                got = take(cls, True)
            if use is JOINTS and newest is not None:
                feed(topic, newest[0], newest[1].get('received_timestamp') or now())
        self.forwarded += forwarded


def _ignore(_msg: Any) -> None:
    """Stand in for a callback: the subscriptions are drained, never spun."""
