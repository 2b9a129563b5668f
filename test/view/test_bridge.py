"""The live bridge's discovery, on a stand-in for the node and the server's channels."""

from types import SimpleNamespace
from typing import Dict, List

from diffdrive_ros.view import bridge
from diffdrive_ros.view.bridge import Bridge
from diffdrive_ros.view.robots import TF


class _Logger:
    def __init__(self) -> None:
        self.lines: List[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)

    info = warning


class _Node:
    def __init__(self, topics: Dict[str, str]) -> None:
        self.topics = topics
        self.logger = _Logger()

    def get_topic_names_and_types(self) -> list:
        return [(t, [m]) for t, m in self.topics.items()]

    def get_logger(self) -> _Logger:
        return self.logger

    def create_timer(self, period: float, callback: object) -> None:
        pass


class _Channels:
    def __init__(self, own: Dict[str, str]) -> None:
        self.own = own

    def topics(self) -> Dict[str, str]:
        return dict(self.own)


def test_a_topic_the_view_serves_itself_is_not_called_not_viewed(monkeypatch: object) -> None:
    """Without tf2_msgs, /tf is still served (the model's transforms): the line says so."""
    monkeypatch.setattr(bridge, 'message_class', lambda msgtype: None)
    node = _Node({TF: 'tf2_msgs/msg/TFMessage', '/other': 'pkg/msg/Missing'})
    Bridge(node, SimpleNamespace(), _Channels({TF: 'tf2_msgs/msg/TFMessage'}),
           SimpleNamespace(refresh=None), named=None)
    assert node.logger.lines == [
        "'/tf' serves only the view's own robot model transforms: the graph's '/tf' is not "
        "bridged (message type 'tf2_msgs/msg/TFMessage' is not installed)"]
    node = _Node({'/r1/tf': 'tf2_msgs/msg/TFMessage'})
    Bridge(node, SimpleNamespace(), _Channels({}), SimpleNamespace(refresh=None), named=None)
    assert node.logger.lines == [
        "not viewing '/r1/tf': message type 'tf2_msgs/msg/TFMessage' is not installed"]


def test_a_graph_topic_of_another_type_than_the_views_own_channel_is_not_bridged() -> None:
    """A ``/tf`` of ``std_msgs/msg/String`` on the graph went out on the TFMessage channel."""
    node = _Node({TF: 'std_msgs/msg/String'})
    Bridge(node, SimpleNamespace(), _Channels({TF: 'tf2_msgs/msg/TFMessage'}),
           SimpleNamespace(refresh=None), named=None)
    assert node.logger.lines == [
        "not viewing '/tf': its type 'std_msgs/msg/String' is not that of the view's own "
        "'/tf' (tf2_msgs/msg/TFMessage)"]
