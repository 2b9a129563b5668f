"""The shipped Foxglove layout: written by code, its topics and message paths are real."""

import json
import os
from pathlib import Path
import re

from diffdrive_ros.bag.schema import parse_msg
from diffdrive_ros.view.layout import layout
from diffdrive_ros.view.robots import TRACKS
from diffdrive_ros.view.topics import is_viewed

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / 'foxglove' / 'diffdrive.json'
TYPES = {'odom': 'nav_msgs/msg/Odometry', 'ground_truth': 'nav_msgs/msg/Odometry',
         'tracking_error': 'geometry_msgs/msg/Vector3Stamped',
         'joint_states': 'sensor_msgs/msg/JointState', 'imu': 'sensor_msgs/msg/Imu'}


def test_the_shipped_layout_is_the_generated_one() -> None:
    """foxglove/diffdrive.json is layout() as JSON (DIFFDRIVE_WRITE_LAYOUT=1 rewrites it)."""
    text = json.dumps(layout(), indent=2) + '\n'
    if os.environ.get('DIFFDRIVE_WRITE_LAYOUT') == '1':
        SHIPPED.write_text(text)
    assert SHIPPED.read_text() == text


def test_the_layout_is_installed_under_share() -> None:
    """setup.py installs foxglove/*.json under share/diffdrive_ros/foxglove."""
    assert "('share/' + PACKAGE + '/foxglove', glob('foxglove/*.json'))" in (
        REPO / 'setup.py').read_text()


def _field_path_exists(type_name: str, path: str) -> bool:
    for part in path.split('.'):
        name = re.sub(r'\[\d+\]$', '', part)
        field = next((f for f in parse_msg(type_name) if f.name == name), None)
        if field is None:
            return False
        type_name = field.type
    return True


def test_every_plotted_path_is_a_field_of_a_viewed_topic() -> None:
    """Each plot series names a topic the view serves and a field its message has."""
    panels = layout()['configById']
    series = [p['value'] for k, c in panels.items() if k.startswith('Plot!') for p in c['paths']]
    assert len(series) == 10
    assert '/imu.angular_velocity.z' in series     # the gyro beside odom's and the true omega
    for value in series:
        topic, _, field = value.partition('.')
        assert is_viewed(topic), value
        assert _field_path_exists(TYPES[topic.rsplit('/', 1)[-1]], field), value


def test_the_3d_panel_shows_models_tracks_map_and_scans() -> None:
    """The 3D panel's topics are the view's: descriptions, its tracks, map, scans."""
    topics = layout()['configById']['3D!diffdrive']['topics']
    derived = set(TRACKS.values())
    for topic in topics:
        last = topic.rsplit('/', 1)[-1]
        assert is_viewed(topic) or last in derived, topic
    for name in ('/robot_description', '/odom_path', '/ground_truth_path', '/map', '/scan',
                 '/robot1/robot_description', '/robot12/odom_path'):
        assert name in topics
