"""The server's channels, on a stand-in for the ``foxglove`` module: what latched topics keep."""

from types import SimpleNamespace
from typing import List, Tuple

from diffdrive_ros.view import channels as module
from diffdrive_ros.view.channels import Channels


CREATED: List['_Channel'] = []


class _Channel:
    def __init__(self, topic: str, **_: object) -> None:
        self.topic = topic
        self.sent: List[Tuple[bytes, int, object]] = []
        CREATED.append(self)

    def log(self, data: bytes, log_time: int, sink_id: object = None) -> None:
        self.sent.append((data, log_time, sink_id))


FOXGLOVE = SimpleNamespace(Schema=lambda **_: None, Channel=_Channel)


def test_a_latched_topic_keeps_a_bounded_number_of_bytes(monkeypatch: object) -> None:
    """A 64 KB map published 1000 times is kept LATCHED_BYTES deep, the newest always."""
    monkeypatch.setattr(module, 'LATCHED_BYTES', 10 * 65536, raising=False)
    channels = Channels(FOXGLOVE)
    channels.advertise('/map', 'nav_msgs/msg/OccupancyGrid', '', latched=True)
    channel = CREATED[-1]
    for i in range(1000):
        channels.log('/map', bytes([i % 256]) * 65536, i)
    channels.on_subscribe(SimpleNamespace(id=7), SimpleNamespace(topic='/map'))
    channel.sent.clear()
    channels.replay()
    assert [t for _, t, _ in channel.sent] == list(range(990, 1000))
    channels.log('/map', b'x' * (20 * 65536), 1000)  # larger than the bound: kept alone
    channels.on_subscribe(SimpleNamespace(id=8), SimpleNamespace(topic='/map'))
    channel.sent.clear()
    channels.replay()
    assert [(len(d), t, c) for d, t, c in channel.sent] == [(20 * 65536, 1000, 8)]


def test_a_client_that_subscribes_again_and_again_gets_the_latched_messages_once() -> None:
    """
    Subscribing and unsubscribing fast does not multiply what a client is owed.

    One client that sent 1000 subscribe/unsubscribe pairs before the next replay was owed the
    latched messages 1000 times (a 4 MB map: 4 GB queued for it); one that unsubscribed was
    still sent them.
    """
    channels = Channels(FOXGLOVE)
    channels.advertise('/map', 'nav_msgs/msg/OccupancyGrid', '', latched=True)
    channel = CREATED[-1]
    channels.log('/map', b'map', 1)
    client, other = SimpleNamespace(id=7), SimpleNamespace(id=8)
    topic = SimpleNamespace(topic='/map')
    for _ in range(1000):
        channels.on_subscribe(client, topic)
        channels.on_unsubscribe(client, topic)
        channels.on_subscribe(other, topic)
    channels.on_subscribe(client, topic)
    channels.on_unsubscribe(other, topic)
    channel.sent.clear()
    channels.replay()
    assert channel.sent == [(b'map', 1, 7)]
