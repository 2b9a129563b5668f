"""Schema text, type hashes and QoS of diffdrive_ros.bag.schema against rosbag2's forms."""

import glob
import json
import os
import sys

from diffdrive_ros.bag import schema
import pytest

SHARE = os.path.join(sys.prefix, 'share')
SEP = '\n' + '=' * 80 + '\n'


def _msg(pkg: str, name: str) -> str:
    with open(os.path.join(SHARE, pkg, 'msg', name + '.msg'), encoding='utf-8') as handle:
        return handle.read()


def test_twist_schema_matches_rosbag2_form() -> None:
    """Twist: its text, then Vector3 once, as rosbag2_storage_mcap writes it."""
    expected = _msg('geometry_msgs', 'Twist') + SEP + 'MSG: geometry_msgs/Vector3\n' + _msg(
        'geometry_msgs', 'Vector3')
    assert schema.message_definition('geometry_msgs/msg/Twist') == expected


def test_twist_stamped_schema_is_depth_first_and_sorted() -> None:
    """TwistStamped: dependencies sorted per message, each depth first, each once."""
    expected = (_msg('geometry_msgs', 'TwistStamped')
                + SEP + 'MSG: geometry_msgs/Twist\n' + _msg('geometry_msgs', 'Twist')
                + SEP + 'MSG: geometry_msgs/Vector3\n' + _msg('geometry_msgs', 'Vector3')
                + SEP + 'MSG: std_msgs/Header\n' + _msg('std_msgs', 'Header')
                + SEP + 'MSG: builtin_interfaces/Time\n' + _msg('builtin_interfaces', 'Time'))
    assert schema.message_definition('geometry_msgs/msg/TwistStamped') == expected


def test_odometry_schema_lists_each_dependency_once() -> None:
    """Odometry: Twist/Vector3 reached twice but written once, in rosbag2's order."""
    text = schema.message_definition('nav_msgs/msg/Odometry')
    headers = [line for line in text.split('\n') if line.startswith('MSG: ')]
    assert headers == [
        'MSG: geometry_msgs/PoseWithCovariance', 'MSG: geometry_msgs/Pose',
        'MSG: geometry_msgs/Point', 'MSG: geometry_msgs/Quaternion',
        'MSG: geometry_msgs/TwistWithCovariance', 'MSG: geometry_msgs/Twist',
        'MSG: geometry_msgs/Vector3', 'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert text.startswith(_msg('nav_msgs', 'Odometry') + SEP)


def test_schema_is_understood_by_mcap_ros2_parser() -> None:
    """Foxglove's parser (mcap-ros2-support) builds a decoder from our Odometry schema text."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    decoder = DecoderFactory().decoder_for('cdr', Schema(
        id=1, name='nav_msgs/msg/Odometry', encoding='ros2msg',
        data=schema.message_definition('nav_msgs/msg/Odometry').encode()))
    assert decoder is not None
    assert decoder(serialize_message(Odometry(child_frame_id='base'))).child_frame_id == 'base'


def test_split_definition_inverts_message_definition() -> None:
    """Splitting the full text gives back each type's .msg text."""
    parts = schema.split_definition('nav_msgs/msg/Odometry',
                                    schema.message_definition('nav_msgs/msg/Odometry'))
    assert parts['nav_msgs/msg/Odometry'] == _msg('nav_msgs', 'Odometry')
    assert parts['geometry_msgs/msg/Point'] == _msg('geometry_msgs', 'Point')


def test_tfmessage_is_built_in() -> None:
    """The TFMessage definition is built in (tf2_msgs is not in the venv's own share)."""
    assert not os.path.isdir(os.path.join(SHARE, 'tf2_msgs'))
    assert schema.BUILTIN_DEFINITIONS['tf2_msgs/msg/TFMessage'] \
        == 'geometry_msgs/TransformStamped[] transforms\n'  # upstream's one field
    text = schema.message_definition('tf2_msgs/msg/TFMessage')
    assert text.startswith('geometry_msgs/TransformStamped[] transforms\n' + SEP)
    assert 'MSG: geometry_msgs/Transform\n' in text
    fields = schema.parse_msg('tf2_msgs/msg/TFMessage')
    assert fields[0].type == 'geometry_msgs/msg/TransformStamped' and fields[0].array == -1


def test_computed_type_hashes_match_every_installed_json() -> None:
    """The RIHS01 computation reproduces rosidl's hash for every installed message type."""
    checked = 0
    for path in glob.glob(os.path.join(SHARE, '*', 'msg', '*.json')):
        with open(path, encoding='utf-8') as handle:
            data = json.load(handle)
        name = data['type_description_msg']['type_description']['type_name']
        expected = next(h['hash_string'] for h in data['type_hashes'] if h['type_name'] == name)
        assert schema.hash_type_description(schema.type_description(name)) == expected, name
        checked += 1
    assert checked > 100


def test_type_hash_of_tfmessage_is_computed() -> None:
    """The hash (from the built tf2_msgs' JSON under make test) equals the computed one."""
    h = schema.type_hash('tf2_msgs/msg/TFMessage')
    assert h.startswith('RIHS01_') and len(h) == len('RIHS01_') + 64
    assert h == schema.hash_type_description(schema.type_description('tf2_msgs/msg/TFMessage'))


def test_unknown_type_names_the_type() -> None:
    """An unknown type is an error naming it; a malformed name too."""
    with pytest.raises(schema.SchemaError, match="'nosuch_msgs/msg/Thing'"):
        schema.message_definition('nosuch_msgs/msg/Thing')
    with pytest.raises(schema.SchemaError, match='not a message type name'):
        schema.full_type_name('not a type')


def test_constants_and_defaults_are_parsed() -> None:
    """Constants are skipped; default values are kept as text."""
    fields = schema.parse_msg_text('x_msgs/msg/Y', 'uint8 A=1\nuint8 B = 2\nfloat64 w 1\n'
                                   'int32[3] c\nstring<=5 s\nfloat64[<=4] d\n')
    assert [f.name for f in fields] == ['w', 'c', 's', 'd']
    assert fields[0].default == '1'
    assert fields[1].array == 3 and fields[2].string_bound == 5
    assert fields[3].array == -1 and fields[3].bound == 4


def test_qos_dump_parse_round_trip() -> None:
    """The v9 YAML list round-trips."""
    profiles = [schema.qos_profile(), schema.qos_profile(reliability='best_effort', depth=5)]
    text = schema.dump_qos_profiles(profiles)
    assert text.startswith('- history: keep_last\n')
    assert schema.parse_qos_profiles(text) == profiles


def test_qos_v8_numeric_strings_parse_to_names() -> None:
    """A v8 (Humble/Iron) numeric profile, with Foxy's infinity, becomes the v9 form."""
    v8 = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n'
          '  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n'
          '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n'
          '  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
          '  avoid_ros_namespace_conventions: false\n')
    (p,) = schema.parse_qos_profiles(v8)
    assert (p['history'], p['reliability'], p['durability'], p['liveliness']) == (
        'unknown', 'reliable', 'volatile', 'automatic')
    assert p['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert p['liveliness_lease_duration'] == {'sec': 0, 'nsec': 0}


def test_bad_qos_is_an_error() -> None:
    """Unknown policies and non-lists are rejected with the policy named."""
    with pytest.raises(ValueError, match='reliability'):
        schema.normalize_qos(dict(schema.qos_profile(), reliability='sometimes'))
    with pytest.raises(ValueError, match='not a list'):
        schema.parse_qos_profiles('a: 1')
    assert schema.parse_qos_profiles('') == []


def test_dump_yaml_writes_what_safe_dump_writes(tmp_path: object) -> None:
    """The writers' metadata and QoS text is yaml.safe_dump's, with or without libyaml."""
    import yaml

    from diffdrive_ros.bag.writer import BagWriter

    with BagWriter(tmp_path / 'bag') as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist',
                    qos=[schema.qos_profile(reliability='best_effort', depth=7)])
        w.add_topic('/robot_ä/odom: #1', 'nav_msgs/msg/Odometry')
        w.write('/cmd_vel', b'\x00\x01\x00\x00' + bytes(48), 5)
    doc = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text(encoding='utf-8'))
    odd = {'empty': '', 'colon': 'a: b', 'hash': '# c', 'quote': "it's", 'multi': 'a\nb',
           'long': 'x ' * 80, 'big': 2 ** 63 - 1, 'float': 0.1, 'none': None, 'yes': 'yes',
           'list': [[], {}, [1, 'two']], 'unicode': 'ä→', 'number': '0123'}
    for value in (doc, odd, [schema.normalize_qos(schema.qos_profile())]):
        expected = yaml.safe_dump(value, default_flow_style=False, sort_keys=False)
        assert schema.dump_yaml(value) == expected
    assert schema.dump_qos_profiles([schema.qos_profile()]) == yaml.safe_dump(
        [schema.normalize_qos(schema.qos_profile())], default_flow_style=False,
        sort_keys=False).rstrip('\n')
