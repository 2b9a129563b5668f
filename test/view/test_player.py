"""The bag player's controls: seeks within the bag's span, speeds finite and positive."""

from dataclasses import dataclass
from types import SimpleNamespace
from typing import List, Optional

from diffdrive_ros.view.player import Player
import pytest

foxglove = pytest.importorskip('foxglove')
import foxglove.websocket  # noqa: E402,I100,I202

START, END = 1_700_000_000_000_000_000, 1_700_000_010_000_000_000


@dataclass
class _Bag:
    topics: dict
    start_time_ns: int = START
    end_time_ns: int = END


def _player() -> tuple:
    lines: List[str] = []
    player = Player(_Bag({}), SimpleNamespace(), SimpleNamespace(), rate=2.0,
                    warn=lines.append)
    player.foxglove = foxglove
    return player, lines


def _request(speed: float, seek: Optional[int] = None) -> SimpleNamespace:
    return SimpleNamespace(playback_command=foxglove.websocket.PlaybackCommand.Play,
                           playback_speed=speed, seek_time=seek, request_id='r')


@pytest.mark.parametrize('seek, now', [
    (0, START), (START - 1, START), (START + 5, START + 5), (END, END), (2 ** 64 - 1, END)])
def test_a_seek_goes_no_further_than_the_bags_span(seek: int, now: int) -> None:
    """A seek before the start (it froze playback, 31 years ahead) goes to the start."""
    player, lines = _player()
    state = player.control(_request(1.0, seek))
    assert player.now_ns == now and state.current_time == now and state.did_seek
    assert lines == []


@pytest.mark.parametrize('speed', [float('inf'), float('-inf'), float('nan'), 0.0, -1.0,
                                   1e38, 100.001])
def test_a_speed_that_is_not_finite_and_positive_is_refused_in_one_line(speed: float) -> None:
    """
    +inf sent the whole bag in one burst: now the speed stays, and one line says so.

    So did 1e38 (a float32 a client can send), and any speed past ``MAX_SPEED``.
    """
    player, lines = _player()
    state = player.control(_request(speed))
    assert player.speed == 2.0 and state.playback_speed == 2.0
    assert len(lines) == 1 and 'must be finite and > 0, at most 100; playing on at 2' in lines[0]
    player.control(_request(0.5))
    assert player.speed == 0.5 and len(lines) == 1


def test_a_bag_topic_of_another_type_than_the_views_own_channel_is_not_played() -> None:
    """A bag's ``/tf`` of ``std_msgs/msg/String`` was played on the TFMessage channel."""
    from diffdrive_ros.view.channels import Channels
    from diffdrive_ros.view.description import expand
    from diffdrive_ros.view.robots import Robots

    fake = SimpleNamespace(Schema=lambda **_: None,
                           Channel=lambda topic, **_: SimpleNamespace(log=lambda *a, **k: None))
    channels = Channels(fake)
    robots = Robots(channels, expand(''))
    info = SimpleNamespace(type='std_msgs/msg/String', definition='string data',
                           serialization_format='cdr')
    joints = SimpleNamespace(type='sensor_msgs/msg/JointState', definition='x',
                             serialization_format='cdr')
    lines: List[str] = []
    player = Player(_Bag({'/tf': info, '/r1/joint_states': joints}), channels, robots,
                    warn=lines.append)
    assert player.topics == {'/r1/joint_states': 'sensor_msgs/msg/JointState'}
    assert channels.topics()['/tf'] == 'tf2_msgs/msg/TFMessage'
    assert lines == ["not playing '/tf': its type 'std_msgs/msg/String' is not that of the "
                     "view's own '/tf' (tf2_msgs/msg/TFMessage)"]
