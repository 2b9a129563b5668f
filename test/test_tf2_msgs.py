"""
The tf2_msgs that ``make tf2_msgs`` builds is Jazzy's, and replay's ``/tf`` records are its type.

``tools/build_tf2_msgs.sh`` generates tf2_msgs from ``tools/tf2_msgs/msg/TFMessage.msg`` with
the PyPI build wheels. The checks here: its message text is the one ``bag/schema.py`` writes
into bags, its RIHS01 hash equals an independent computation (rosbags' Jazzy type store), and
the ``/tf`` records that ``replay`` encodes from the ``.msg`` text on a machine *without*
tf2_msgs (a subprocess with the built prefix taken off its paths) deserialise with the built
class and carry the built package's type hash.
"""

import json
from pathlib import Path
import subprocess
import sys

from diffdrive_ros.bag import BagReader, BagWriter, cdr, schema
from geometry_msgs.msg import Twist
from helpers import ros_env, TF2_PREFIX
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message

REPO = Path(__file__).resolve().parents[1]
TF = 'tf2_msgs/msg/TFMessage'
NS = 1_000_000_000


def _built_json() -> dict:
    return json.loads((TF2_PREFIX / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.json').read_text())


def _built_hash() -> str:
    return next(h['hash_string'] for h in _built_json()['type_hashes'] if h['type_name'] == TF)


def test_built_message_text_is_upstreams_field() -> None:
    """The source, the installed .msg and schema's built-in text are one field, upstream's."""
    source = (REPO / 'tools' / 'tf2_msgs' / 'msg' / 'TFMessage.msg').read_text()
    installed = (TF2_PREFIX / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.msg').read_text()
    assert source == installed == schema.BUILTIN_DEFINITIONS[TF] \
        == 'geometry_msgs/TransformStamped[] transforms\n'


def test_built_type_hash_is_jazzys() -> None:
    """The hash rosidl gave the built type = schema's computation = rosbags' Jazzy type store's."""
    from rosbags.typesys import get_typestore, Stores

    built = _built_hash()
    assert built.startswith('RIHS01_')
    assert schema.hash_type_description(schema.type_description(TF)) == built
    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01(TF) == built


def test_built_class_reads_the_package_encoder(tf2_msgs: object) -> None:
    """The TFMessage records of FixedLayout (replay's encoder) read with the built class."""
    layout = cdr.FixedLayout(TF, {'transforms': [
        {'header': {'frame_id': 'odom'}, 'child_frame_id': 'base_link',
         'transform': {'rotation': {'w': 1.0}}},
        {'header': {'frame_id': 'odom'}, 'child_frame_id': 'other'}]})
    records = layout.encode_many(3, {'transforms[0].transform.translation.x': [1.0, 2.0, 3.0],
                                     'transforms[0].header.stamp.sec': [7, 8, 9]})
    for i, record in enumerate(records):
        msg = deserialize_message(bytes(record), tf2_msgs.TFMessage)
        first, second = msg.transforms
        assert (first.header.frame_id, first.child_frame_id) == ('odom', 'base_link')
        assert first.header.stamp.sec == 7 + i
        assert first.transform.translation.x == 1.0 + i
        assert first.transform.rotation.w == 1.0
        assert second.child_frame_id == 'other' and second.transform.rotation.w == 1.0
    # and the other way: rclpy's bytes of the built class read by rosbags' Jazzy store
    from rosbags.typesys import get_typestore, Stores

    theirs = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(
        serialize_message(deserialize_message(bytes(records[1]), tf2_msgs.TFMessage)), TF)
    assert theirs.transforms[0].transform.translation.x == 2.0
    assert theirs.transforms[1].child_frame_id == 'other'


@pytest.mark.slow
def test_replay_tf_without_tf2_msgs_is_the_built_type(tmp_path: Path, tf2_msgs: object) -> None:
    """Replay on a machine without tf2_msgs writes /tf records the built type reads exactly."""
    with BagWriter(tmp_path / 'in') as bag:
        bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = 0.3, 0.5
        for i in range(6):
            bag.write('/cmd_vel', serialize_message(cmd), 100 * NS + i * NS // 10)
    env = ros_env(tf2=False)
    probe = subprocess.run([sys.executable, '-c', 'import tf2_msgs'], env=env,
                           capture_output=True, text=True, timeout=60)
    assert probe.returncode != 0, 'tf2_msgs still importable without the built prefix'
    result = subprocess.run(
        [str(Path(sys.executable).parent / 'replay'), str(tmp_path / 'in'),
         '-o', str(tmp_path / 'out'), '-q', '-p', 'tf_frame_prefix:=robot1'],
        env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr

    with BagReader(tmp_path / 'out') as out:
        info = out.topics['/tf']
        assert info.type == TF
        assert info.type_hash == _built_hash()
        assert info.definition.startswith(schema.BUILTIN_DEFINITIONS[TF])
        odoms = [deserialize_message(m.data, Odometry) for m in out.messages(['/odom'])]
        tfs = [deserialize_message(m.data, tf2_msgs.TFMessage) for m in out.messages(['/tf'])]
    assert len(tfs) == len(odoms) > 10
    for tf, odom in zip(tfs, odoms):
        (t,) = tf.transforms
        assert t.header.stamp == odom.header.stamp
        assert (t.header.frame_id, t.child_frame_id) == ('robot1/odom', 'robot1/base_link')
        assert t.transform.translation.x == odom.pose.pose.position.x
        assert t.transform.translation.y == odom.pose.pose.position.y
        assert t.transform.rotation == odom.pose.pose.orientation
    assert tfs[-1].transforms[0].transform.rotation.z != 0.0  # it turned


@pytest.mark.parametrize('name', ['AMENT_PREFIX_PATH', 'PYTHONPATH', 'LD_LIBRARY_PATH'])
def test_subprocesses_find_the_built_package(name: str) -> None:
    """The session environment puts the built prefix on each path a subprocess needs."""
    assert str(TF2_PREFIX) in ros_env()[name]
    assert str(TF2_PREFIX) not in ros_env(tf2=False).get(name, '')
