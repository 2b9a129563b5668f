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


def test_built_class_round_trips_with_the_package_codec(tf2_msgs: object) -> None:
    """The built class (serialised by rclpy) and the package's CDR codec agree both ways."""
    from geometry_msgs.msg import TransformStamped

    t = TransformStamped()
    t.header.stamp.sec, t.header.frame_id, t.child_frame_id = 7, 'odom', 'base_link'
    t.transform.translation.x, t.transform.rotation.w = 1.5, 1.0
    msg = tf2_msgs.TFMessage(transforms=[t, TransformStamped()])
    data = serialize_message(msg)
    ours = cdr.decode(TF, data)
    assert ours['transforms'][0]['child_frame_id'] == 'base_link'
    assert ours['transforms'][0]['transform']['translation']['x'] == 1.5
    # (not byte for byte: rclpy leaves CDR alignment padding uninitialised, the codec zeroes it)
    assert deserialize_message(cdr.encode(TF, ours), tf2_msgs.TFMessage) == msg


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
