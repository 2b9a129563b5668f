r"""
Message definitions for rosbag2-compatible MCAP: ``ros2msg`` schema text, type hashes, QoS.

The schema text has the form ``rosbag2_storage_mcap`` writes: the root ``.msg`` text, then every
dependency once, depth first and in sorted order within a message, each as ``'\n' + '=' * 80 +
'\nMSG: pkg/Type\n' + text``. The ``.msg`` files are read from ``share/<pkg>/msg/`` under the
``AMENT_PREFIX_PATH`` entries (and ``sys.prefix``). ``tf2_msgs/msg/TFMessage`` is built in, so
``/tf`` can be written where ``tf2_msgs`` is not installed.

Type hashes (``RIHS01_<sha256>``) are read from the rosidl-generated ``share/<pkg>/msg/*.json``
when it is there and otherwise computed the way ``rosidl_generator_type_description`` does.
"""

import copy
from dataclasses import dataclass
import functools
import hashlib
import json
import os
from pathlib import Path
import re
import sys
from typing import Any, Dict, Iterable, List, Optional, Tuple

import yaml

SEPARATOR = '=' * 80

#: ``.msg`` texts of types this package writes but whose packages may be missing.
BUILTIN_DEFINITIONS: Dict[str, str] = {
    'tf2_msgs/msg/TFMessage': 'geometry_msgs/TransformStamped[] transforms\n',
}

PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

# The regexes rosbag2_storage_mcap's message_definition_cache uses.
_TYPENAME_RE = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')

# type_description_interfaces/msg/FieldType ids.
_FIELD_TYPE_IDS = {
    'int8': 2, 'uint8': 3, 'int16': 4, 'uint16': 5, 'int32': 6, 'uint32': 7, 'int64': 8,
    'uint64': 9, 'float32': 10, 'float64': 11, 'char': 3, 'bool': 15, 'byte': 16,
    'string': 17, 'wstring': 18,
}
_NESTED_TYPE_ID = 1
_BOUNDED_STRING_ID = 21
_BOUNDED_WSTRING_ID = 22
_ARRAY_OFFSET = 48
_BOUNDED_SEQUENCE_OFFSET = 96
_UNBOUNDED_SEQUENCE_OFFSET = 144


#: libyaml's safe loader where PyYAML was built with it (about ten times the pure-Python one's
#: speed on a bag's metadata), else the pure-Python one: the same documents either way.
_SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """
    Parse YAML as ``yaml.safe_load`` does, with libyaml when it is there.

    :param text: the document.
    :returns: the parsed value.
    :raises yaml.YAMLError: if the text is not YAML.
    """
    return yaml.load(text, Loader=_SAFE_LOADER)


#: libyaml's safe dumper likewise (the writers dump a bag's metadata and every channel's QoS).
_SAFE_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def dump_yaml(value: Any, stream: Any = None) -> Optional[str]:
    """
    Serialize as ``yaml.safe_dump(value, default_flow_style=False, sort_keys=False)`` does.

    With libyaml when it is there: the same text (:mod:`test.bag.test_schema` holds them
    equal on a bag's metadata and QoS profiles), about ten times faster.

    :param value: plain data (dicts, lists, strings, numbers, None).
    :param stream: a text file to write into; ``None`` returns the text.
    """
    return yaml.dump(value, stream, Dumper=_SAFE_DUMPER, default_flow_style=False,
                     sort_keys=False)


class SchemaError(LookupError):
    """A message type's definition cannot be found or parsed."""


@dataclass(frozen=True)
class Field:
    """
    One field of a parsed ``.msg`` definition.

    ``type`` is a primitive name (``float64``, ``string``...) or a full type name
    ``pkg/msg/Type``; ``array`` is ``None`` for a scalar, ``-1`` for an unbounded sequence, ``N``
    for a fixed array of N; ``bound`` is the upper bound of a bounded sequence (``array == -1``);
    ``string_bound`` that of a bounded string; ``default`` the default value's text, if any.
    """

    name: str
    type: str  # noqa: A003
    array: Optional[int] = None
    bound: Optional[int] = None
    string_bound: Optional[int] = None
    default: Optional[str] = None

    @property
    def is_primitive(self) -> bool:
        """Whether the element type is a primitive (including strings)."""
        return self.type in PRIMITIVE_TYPES


def split_type_name(type_name: str) -> Tuple[str, str, str]:
    """
    Split ``pkg/msg/Type`` or ``pkg/Type`` into ``(pkg, 'msg', Type)``.

    :raises SchemaError: if the name is not a ROS 2 message type name.
    """
    match = _TYPENAME_RE.match(type_name)
    if not match:
        raise SchemaError(f"'{type_name}' is not a message type name of the form pkg/msg/Type")
    return match.group(1), (match.group(2) or 'msg/').rstrip('/'), match.group(3)


def full_type_name(type_name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``."""
    pkg, ns, name = split_type_name(type_name)
    return f'{pkg}/{ns}/{name}'


def share_directories() -> List[Path]:
    """Return the ``share`` directories searched for ``.msg`` files, in search order."""
    dirs: List[Path] = []
    for entry in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if entry:
            dirs.append(Path(entry) / 'share')
    dirs.append(Path(sys.prefix) / 'share')
    unique: List[Path] = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def _find_interface_file(type_name: str, suffix: str) -> Optional[Path]:
    pkg, ns, name = split_type_name(type_name)
    for share in share_directories():
        candidate = share / pkg / ns / (name + suffix)
        if candidate.is_file():
            return candidate
    return None


@functools.lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """
    Return the ``.msg`` text of one type (not its dependencies).

    :raises SchemaError: if no ``.msg`` file is installed and the type is not built in.
    """
    full = full_type_name(type_name)
    path = _find_interface_file(full, '.msg')
    if path is not None:
        return path.read_text(encoding='utf-8')
    if full in BUILTIN_DEFINITIONS:
        return BUILTIN_DEFINITIONS[full]
    searched = ', '.join(str(d) for d in share_directories())
    raise SchemaError(f"unknown message type '{full}': no .msg file under {searched}")


def _dependencies(text: str, package: str) -> List[str]:
    """Return the dependency names as rosbag2 spells them (``pkg/Type``), sorted."""
    deps = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """
    Return the full ``ros2msg`` schema text for ``type_name``, as rosbag2 writes it.

    :raises SchemaError: if the type or one of its dependencies is unknown.
    """
    seen = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaError(f"definition of '{type_name}' nests too deeply")
        text = msg_text(name)
        result = text
        for dep in _dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + SEPARATOR + '\nMSG: ' + dep + '\n' + append(dep, depth - 1)
        return result

    return append(full_type_name(type_name), 50)


def split_definition(type_name: str, text: str) -> Dict[str, str]:
    """
    Split a ``ros2msg`` schema text (root plus ``MSG:`` sections) into per-type ``.msg`` texts.

    :returns: full type name (``pkg/msg/Type``) -> ``.msg`` text.
    :raises SchemaError: on a section header that is not a type name.
    """
    sections = re.split(r'\n?' + SEPARATOR + r'\n', text)
    out = {full_type_name(type_name): sections[0]}
    for section in sections[1:]:
        header, _, body = section.partition('\n')
        if not header.startswith('MSG: '):
            raise SchemaError(f"schema of '{type_name}': unexpected section '{header}'")
        out[full_type_name(header[5:].strip())] = body
    return out


def _strip_comment(line: str) -> str:
    # A '#' inside a string constant's value is kept by rosidl; constants are skipped here.
    return line.split('#', 1)[0].strip()


@functools.lru_cache(maxsize=None)
def parse_msg(type_name: str) -> Tuple[Field, ...]:
    """
    Parse the fields of one installed (or built-in) message type; constants are skipped.

    :raises SchemaError: on an unknown type or a line that cannot be parsed.
    """
    full = full_type_name(type_name)
    return parse_msg_text(full, msg_text(full))


@functools.lru_cache(maxsize=256)
def parse_msg_text(type_name: str, text: str) -> Tuple[Field, ...]:
    """
    Parse the fields of ``type_name`` from its ``.msg`` text; constants are skipped.

    :raises SchemaError: on a line that cannot be parsed.
    """
    full = full_type_name(type_name)
    package = split_type_name(full)[0]
    fields: List[Field] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw)
        if not line:
            continue
        match = _FIELD_LINE_RE.match(line)
        if not match:
            raise SchemaError(f"{full} line {lineno}: cannot parse '{raw.strip()}'")
        if match.group(3):
            continue  # a constant: TYPE NAME=VALUE
        field = _parse_field(full, package, lineno, match.group(1), match.group(2))
        if match.group(4):
            field = Field(field.name, field.type, field.array, field.bound, field.string_bound,
                          match.group(4))
        fields.append(field)
    return tuple(fields)


_FIELD_LINE_RE = re.compile(r'^(\S+)\s+([A-Za-z][A-Za-z0-9_]*)\s*(=)?\s*(.*)$')
_ARRAY_RE = re.compile(r'^([^\[]+)(?:\[(<=)?(\d*)\])?$')


def _parse_field(full: str, package: str, lineno: int, ftype: str, name: str) -> Field:
    match = _ARRAY_RE.match(ftype)
    if not match:
        raise SchemaError(f"{full} line {lineno}: cannot parse type '{ftype}'")
    base, bounded, size = match.group(1), match.group(2), match.group(3)
    string_bound = None
    if base.startswith(('string<=', 'wstring<=')):
        base, bound_text = base.split('<=')
        string_bound = int(bound_text)
    if '[' not in ftype:
        array = bound = None
    elif bounded:
        array, bound = -1, int(size)
    elif size:
        array, bound = int(size), None
    else:
        array, bound = -1, None
    if base not in PRIMITIVE_TYPES:
        base = full_type_name(base if '/' in base else f'{package}/{base}')
    return Field(name, base, array, bound, string_bound)


# --------------------------------------------------------------------------- type hashes

def _field_type_description(field: Field) -> dict:
    if field.is_primitive:
        type_id = _FIELD_TYPE_IDS[field.type]
        nested = ''
        if field.string_bound is not None:
            type_id = _BOUNDED_STRING_ID if field.type == 'string' else _BOUNDED_WSTRING_ID
    else:
        type_id = _NESTED_TYPE_ID
        nested = field.type
    capacity = 0
    if field.array is not None:
        if field.array >= 0:
            type_id += _ARRAY_OFFSET
            capacity = field.array
        elif field.bound is not None:
            type_id += _BOUNDED_SEQUENCE_OFFSET
            capacity = field.bound
        else:
            type_id += _UNBOUNDED_SEQUENCE_OFFSET
    return {
        'type_id': type_id,
        'capacity': capacity,
        'string_capacity': field.string_bound or 0,
        'nested_type_name': nested,
    }


def _individual_description(type_name: str) -> dict:
    fields = parse_msg(type_name)
    if not fields:
        fields = (Field('structure_needs_at_least_one_member', 'uint8'),)
    return {
        'type_name': full_type_name(type_name),
        'fields': [
            {'name': f.name, 'type': _field_type_description(f), 'default_value': ''}
            for f in fields
        ],
    }


def type_description(type_name: str) -> dict:
    """Return the ``TypeDescription`` dict of ``type_name``, computed from ``.msg`` files."""
    root = full_type_name(type_name)
    referenced: Dict[str, dict] = {}
    pending = [root]
    while pending:
        name = pending.pop()
        for f in parse_msg(name):
            if not f.is_primitive and f.type not in referenced:
                referenced[f.type] = _individual_description(f.type)
                pending.append(f.type)
    return {
        'type_description': _individual_description(root),
        'referenced_type_descriptions': [referenced[k] for k in sorted(referenced)],
    }


def hash_type_description(description: dict) -> str:
    """Return the ``RIHS01_`` hash of a type description dict (default values are ignored)."""
    hashable = {
        'type_description': _without_defaults(description['type_description']),
        'referenced_type_descriptions': [
            _without_defaults(d) for d in description['referenced_type_descriptions']],
    }
    text = json.dumps(hashable, skipkeys=False, ensure_ascii=True, check_circular=True,
                      allow_nan=False, indent=None, separators=(', ', ': '), sort_keys=False)
    return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()


def _without_defaults(individual: dict) -> dict:
    return {
        'type_name': individual['type_name'],
        'fields': [{'name': f['name'], 'type': f['type']} for f in individual['fields']],
    }


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """
    Return the ``RIHS01_...`` type hash of ``type_name``.

    Read from the installed rosidl type description JSON when there is one, else computed.

    :raises SchemaError: if the type is unknown.
    """
    full = full_type_name(type_name)
    path = _find_interface_file(full, '.json')
    if path is not None:
        try:
            data = json.loads(path.read_text(encoding='utf-8'))
            for entry in data['type_hashes']:
                if entry['type_name'] == full:
                    return entry['hash_string']
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return hash_type_description(type_description(full))


# --------------------------------------------------------------------------- QoS

_DURATION_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}
# Infinity as older rmw implementations reported it (rosbag2_storage qos.cpp).
_FOXY_INFINITIES = ((9223372036, 854775807), (2147483647, 4294967295), (2147483647, 2147483647))


def qos_profile(*, reliability: str = 'reliable', durability: str = 'volatile',
                history: str = 'keep_last', depth: int = 10) -> dict:
    """Return one offered QoS profile in the rosbag2 v9 dict form."""
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(_DURATION_INFINITE),
        'lifespan': dict(_DURATION_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_DURATION_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


def dump_qos_profiles(profiles: Iterable[dict]) -> str:
    """Serialize offered QoS profiles as the v9 YAML list rosbag2 stores in channel metadata."""
    profiles = [normalize_qos(p) for p in profiles]
    if not profiles:
        return ''
    return dump_yaml(profiles).rstrip('\n')


def _policy(value: object, names: Dict[int, str], what: str) -> str:
    if isinstance(value, bool):
        raise ValueError(f'QoS {what}: {value!r} is not a policy')
    if isinstance(value, int):
        if value not in names:
            raise ValueError(f'QoS {what}: unknown numeric value {value}')
        return names[value]
    if isinstance(value, str):
        text = value.strip().lower()
        if text.isdigit():
            return _policy(int(text), names, what)
        if text not in names.values():
            raise ValueError(f"QoS {what}: unknown value '{value}'")
        return text
    raise ValueError(f'QoS {what}: {value!r} is not a policy')


def _duration(value: object, what: str) -> dict:
    if not isinstance(value, dict) or 'sec' not in value or 'nsec' not in value:
        raise ValueError(f'QoS {what}: expected a mapping with sec and nsec, got {value!r}')
    sec, nsec = int(value['sec']), int(value['nsec'])
    if (sec, nsec) in _FOXY_INFINITIES:
        return dict(_DURATION_INFINITE)
    return {'sec': sec, 'nsec': nsec}


def normalize_qos(profile: dict) -> dict:
    """
    Return a QoS profile in v9 form from a v8 (numeric policies) or v9 (names) dict.

    :raises ValueError: on a missing key or an unknown policy value.
    """
    try:
        return {
            'history': _policy(profile['history'], _HISTORY, 'history'),
            'depth': int(profile['depth']),
            'reliability': _policy(profile['reliability'], _RELIABILITY, 'reliability'),
            'durability': _policy(profile['durability'], _DURABILITY, 'durability'),
            'deadline': _duration(profile['deadline'], 'deadline'),
            'lifespan': _duration(profile['lifespan'], 'lifespan'),
            'liveliness': _policy(profile['liveliness'], _LIVELINESS, 'liveliness'),
            'liveliness_lease_duration': _duration(
                profile['liveliness_lease_duration'], 'liveliness_lease_duration'),
            'avoid_ros_namespace_conventions': bool(
                profile.get('avoid_ros_namespace_conventions', False)),
        }
    except KeyError as err:
        raise ValueError(f'QoS profile lacks {err.args[0]!r}') from err
    except TypeError as err:
        raise ValueError(f'QoS profile is not a mapping: {profile!r}') from err


def parse_qos_profiles(text: object) -> List[dict]:
    """
    Parse ``offered_qos_profiles``: a YAML string (v8 numeric or v9 names) or a list.

    :raises ValueError: if the text is not YAML or a profile is malformed.
    """
    if text is None or text == '':
        return []
    if isinstance(text, (bytes, str)):
        return copy.deepcopy(_parse_qos_text(text))
    return _qos_list(text)


@functools.lru_cache(maxsize=256)
def _parse_qos_text(text: Any) -> List[dict]:
    """Parse a QoS text for :func:`parse_qos_profiles`, once (a bag repeats it per channel)."""
    try:
        items = load_yaml(text)
    except yaml.YAMLError as err:
        raise ValueError(f'offered_qos_profiles is not YAML: {err}') from err
    return _qos_list(items)


def _qos_list(items: Any) -> List[dict]:
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError('offered_qos_profiles is not a list')
    return [normalize_qos(item) for item in items]
