"""``rviz/diffdrive.rviz``: a valid RViz 2 config with the displays the docs promise."""

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def config() -> dict:
    """Return the parsed config."""
    return yaml.safe_load((REPO / 'rviz' / 'diffdrive.rviz').read_text())


def _displays(config: dict) -> dict:
    return {(d['Class'], d.get('Topic', d.get('Description Topic', {})).get('Value')): d
            for d in config['Visualization Manager']['Displays']}


def test_fixed_frame_is_odom(config: dict) -> None:
    """Fixed frame odom (the launch file passes -f robot1/odom under a namespace)."""
    assert config['Visualization Manager']['Global Options']['Fixed Frame'] == 'odom'


def test_displays_and_their_topics(config: dict) -> None:
    """RobotModel, TF, Odometry on odom and ground_truth, Path and Pose of the reference."""
    displays = _displays(config)
    assert {
        ('rviz_default_plugins/RobotModel', 'robot_description'),
        ('rviz_default_plugins/TF', None),
        ('rviz_default_plugins/Odometry', 'odom'),
        ('rviz_default_plugins/Odometry', 'ground_truth'),
        ('rviz_default_plugins/Path', 'reference_path'),
        ('rviz_default_plugins/Pose', 'reference_pose'),
    } <= set(displays)
    assert all(d['Enabled'] for d in displays.values())
    model = displays[('rviz_default_plugins/RobotModel', 'robot_description')]
    assert model['Description Source'] == 'Topic'


def test_topic_qos_matches_the_publishers(config: dict) -> None:
    """Latched topics (robot_description, reference_path) are read transient-local; relative."""
    for (cls, topic), display in _displays(config).items():
        if topic is None:
            continue
        qos = display.get('Topic', display.get('Description Topic'))
        assert not topic.startswith('/'), f'{topic}: relative, so a namespace moves it'
        latched = topic in ('robot_description', 'reference_path')
        assert qos['Durability Policy'] == ('Transient Local' if latched else 'Volatile'), topic
        assert qos['Reliability Policy'] == 'Reliable'
