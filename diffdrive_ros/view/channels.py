"""
The Foxglove side of the view: one channel per topic, the clients' subscriptions, latched messages.

A channel carries the topic's CDR bytes unchanged (``message_encoding='cdr'``) with its ``ros2msg``
schema text. The server calls :meth:`Channels.on_subscribe` and :meth:`Channels.on_unsubscribe`
from its own threads; the bridge reads :meth:`Channels.wanted` to subscribe on the ROS side only
to what some client watches. Messages of latched topics (``/tf_static``, ``robot_description``,
``map``: transient-local on the ROS side) are kept and sent again to each client that subscribes
later, as a transient-local subscriber would receive them: at most ``LATCHED_DEPTH`` messages and
``LATCHED_BYTES`` per topic (the oldest go first, the newest is always kept), so a map
republished a thousand times is not kept a thousand times.
"""

from collections import deque
import threading
from typing import Any, Callable, Dict, Set, Tuple

#: Latched messages kept per topic (a ``/tf_static`` publisher sends one message, a fleet many).
LATCHED_DEPTH = 1000
#: The bytes of latched messages kept per topic (beyond the newest message, whatever its size).
LATCHED_BYTES = 64 * 1024 * 1024


class _Kept(deque):
    """A latched topic's messages, bounded in count and in bytes."""

    def __init__(self) -> None:
        super().__init__()
        self.size = 0

    def append(self, item: Tuple[bytes, int]) -> None:
        super().append(item)
        self.size += len(item[0])
        while len(self) > 1 and (len(self) > LATCHED_DEPTH or self.size > LATCHED_BYTES):
            self.size -= len(self.popleft()[0])

    def clear(self) -> None:
        super().clear()
        self.size = 0


class Channels:
    """
    The channels of one Foxglove server, and what its clients subscribe to.

    :param foxglove: the imported ``foxglove`` module.
    """

    def __init__(self, foxglove: Any) -> None:
        """Start with no channel."""
        self._fg = foxglove
        self._lock = threading.Lock()
        self._channels: Dict[str, Any] = {}
        self._types: Dict[str, str] = {}
        self._latched: Dict[str, _Kept] = {}
        self._clients: Dict[str, Set[int]] = {}
        #: (client, topic) owed its latched messages, each once, in the order subscribed
        self._pending: Dict[Tuple[int, str], None] = {}
        self.version = 0  # bumped on every subscription change

    def advertise(self, topic: str, msgtype: str, definition: str, latched: bool = False) -> bool:
        """
        Create the channel of ``topic`` unless it exists; return whether it was created.

        :param msgtype: ``pkg/msg/Type``, the schema name.
        :param definition: the ``ros2msg`` schema text.
        :param latched: keep its messages for clients that subscribe later.
        """
        with self._lock:
            if topic in self._channels:
                if latched:
                    self._latched.setdefault(topic, _Kept())
                return False
            if latched:
                self._latched[topic] = _Kept()
            self._types[topic] = msgtype
        schema = self._fg.Schema(name=msgtype, encoding='ros2msg',
                                 data=definition.encode('utf-8'))
        channel = self._fg.Channel(topic, message_encoding='cdr', schema=schema)
        with self._lock:
            self._channels[topic] = channel
        return True

    def topics(self) -> Dict[str, str]:
        """Return the advertised topics and their types."""
        with self._lock:
            return {t: self._types[t] for t in self._channels}

    def log(self, topic: str, data: bytes, log_time: int) -> None:
        """Send one message on ``topic`` to every subscribed client (and keep it if latched)."""
        with self._lock:
            channel = self._channels.get(topic)
            kept = self._latched.get(topic)
            if kept is not None:
                kept.append((data, log_time))
        if channel is not None:
            channel.log(data, log_time=log_time)

    def sender(self, topic: str) -> Callable[[bytes, int], None]:
        """
        Return ``send(data, log_time)`` for many messages of ``topic``: :meth:`log`, cheaper.

        A topic that is not latched goes straight to its channel's ``foxglove.BaseChannel``
        (no lock, no lookup, no Python frame): the bridge forwards thousands of messages a
        second this way.
        """
        with self._lock:
            channel = self._channels.get(topic)
            latched = topic in self._latched
        if channel is None or latched:
            return lambda data, log_time: self.log(topic, data, log_time)
        base = getattr(channel, 'base', None)  # foxglove.BaseChannel: log(data, log_time)
        if base is not None:
            return base.log  # no Python frame per message (Channel.log checks its encoding)
        return lambda data, log_time: channel.log(data, log_time=log_time)

    def send(self, topic: str, data: bytes, log_time: int) -> None:
        """Send one message on ``topic`` without keeping it (a latched one sent again)."""
        with self._lock:
            channel = self._channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=log_time)

    def forget(self, topic: str) -> None:
        """Drop the latched messages of ``topic`` (its ROS subscription is gone)."""
        with self._lock:
            if topic in self._latched:
                self._latched[topic].clear()

    def subscribed(self, topic: str) -> bool:
        """Whether some client subscribes to ``topic`` (the server's own account)."""
        with self._lock:
            channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def wanted(self) -> Set[str]:
        """Return the topics some client subscribes to (the server's own account)."""
        with self._lock:
            channels = dict(self._channels)
        return {t for t, c in channels.items() if c.has_sinks()}

    # ---------------------------------------------------------------- the server's listener

    def replay(self) -> None:
        """
        Send the latched messages owed to clients that subscribed since the last call.

        Called from the bridge's drain (or the player's loop), after the server has taken the
        subscription: a message sent to a client from within its ``on_subscribe`` can be lost.
        """
        with self._lock:
            pending, self._pending = self._pending, {}
            owed = [(client, self._channels[topic], list(self._latched.get(topic, ())))
                    for client, topic in pending if topic in self._channels]
        for client, channel, kept in owed:
            for data, log_time in kept:
                channel.log(data, log_time=log_time, sink_id=client)

    def on_subscribe(self, client: Any, channel: Any) -> None:
        """
        Note the subscription; its latched messages follow at the next :meth:`replay`.

        A client owes them once however often it subscribes before that replay (a client
        sending subscribe and unsubscribe a thousand times was sent them a thousand times).
        """
        with self._lock:
            self._clients.setdefault(channel.topic, set()).add(client.id)
            self.version += 1
            if channel.topic in self._latched:
                self._pending[(client.id, channel.topic)] = None

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """Forget the subscription (also called when a client goes) and what it was owed."""
        with self._lock:
            self._clients.get(channel.topic, set()).discard(client.id)
            self._pending.pop((client.id, channel.topic), None)
            self.version += 1
