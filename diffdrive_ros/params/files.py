"""
Parameter values from outside: ROS 2 parameter YAML files and ``-p name:=value`` overrides.

``replay``, ``calibrate`` and ``demo`` read the nodes' own parameter files with these, as
``--params-file`` and ``--ros-args -p`` would give them to a node (:func:`load_parameters`:
the file, then the overrides, validated against the node's specs). ROS-free.
"""

from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.core.text import peer_text
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import NAN, ParameterError, ParamSpec, resolve
import yaml

#: The largest parameter file read, bytes: a node's own files are a few kilobytes.
PARAMS_FILE_MAX_BYTES = 1 << 20


class _NoAliasLoader(yaml.SafeLoader):
    """
    PyYAML's safe loader, refusing aliases as rcl's parser does ("Will not support aliasing").

    An alias bomb is then refused before anything is expanded.
    """

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(
                None, None, 'aliases (*name) are not supported by rcl',
                self.peek_event().start_mark)
        return super().compose_node(parent, index)


#: Parameters every ROS node has; accepted in a params file and ignored.
ROS_NODE_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


def _flatten(tree: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    flat: Dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_params_file(path: str, node_name: str) -> Dict[str, Any]:
    """
    Read the ``ros__parameters`` for one node from a ROS 2 parameter YAML file.

    Entries under ``/**``, ``node_name``, ``/node_name`` and namespaced forms ending in
    ``/node_name`` apply, in file order, as ``--params-file`` does for a node.

    :param path: the YAML file.
    :param node_name: the node whose parameters to take (e.g. ``base_node``).
    :returns: flat name to raw value (nested keys joined by dots).
    :raises ParameterError: if the file is missing or not parameter YAML.
    """
    doc = read_params_file(path)
    flat: Dict[str, Any] = {}
    found = False
    for key, body in doc.items():
        key = str(key)
        if key == '/**' or _names(key, node_name):
            if not isinstance(body, Mapping) or 'ros__parameters' not in body:
                raise ParameterError('params-file', path,
                                     f"entry '{key}' has no ros__parameters")
            found = True
            flat.update(_flatten(body['ros__parameters'] or {}))
    if not found:
        raise ParameterError('params-file', path,
                             f"has no entry for '{node_name}' or '/**'")
    return flat


def read_params_file(path: str) -> Mapping[Any, Any]:
    """
    Read a ROS 2 parameter YAML file and check it as rcl's parser would, before rcl sees it.

    The one reader of ``--params-file`` for the nodes (:func:`check_params_args`, called by
    ``run_node`` before ``rclpy.init``) and the tools (:func:`load_params_file`): a file rcl
    cannot parse gives one line naming the file and the problem, not rcl's two lines ending
    in ``parse.c``. Checked: the YAML itself, a mapping at the top (an empty file is no
    entries), mappings down to each ``ros__parameters`` (rcl: no value before it), and each
    value: not empty, and a list of one type (rcl refuses ``[1, 2.5]``) of plain values.

    :param path: the YAML file.
    :returns: the document (``{}`` for an empty file).
    :raises ParameterError: naming the file and the problem.
    """
    try:
        if Path(path).exists() and not Path(path).is_file():
            # a directory, a FIFO (open would wait for a writer), /dev/zero (endless)
            raise ParameterError('params-file', path, 'is not a regular file')
        with open(path, 'rb') as stream:
            data = stream.read(PARAMS_FILE_MAX_BYTES + 1)
        if len(data) > PARAMS_FILE_MAX_BYTES:
            raise ParameterError('params-file', path, 'is larger than '
                                 f'{PARAMS_FILE_MAX_BYTES} bytes')
        text = data.decode('utf-8')
    except (OSError, UnicodeDecodeError) as err:
        raise ParameterError('params-file', path, 'cannot be read '
                             f'({getattr(err, "strerror", None) or err})') from err
    try:
        doc = yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as err:
        raise ParameterError('params-file', path, f'is not valid YAML ({_yaml_problem(err)})'
                             ) from err
    except RecursionError:
        raise ParameterError('params-file', path, 'nests too deeply') from None
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise ParameterError('params-file', path, 'is not a mapping of node names')
    try:
        _check_entries(path, doc, '')
    except RecursionError:
        raise ParameterError('params-file', path, 'nests too deeply') from None
    return doc


def _yaml_problem(err: yaml.YAMLError) -> str:
    """Return PyYAML's problem and where, on one line, without its excerpt of the file."""
    mark = getattr(err, 'problem_mark', None)
    problem = getattr(err, 'problem', None)
    if problem and mark is not None:
        return f'{problem} at line {mark.line + 1}, column {mark.column + 1}'
    return ' '.join(str(err).split())


def _check_entries(path: str, tree: Mapping[Any, Any], prefix: str) -> None:
    for key, body in tree.items():
        name = peer_text(f'{prefix}{key}', 80)
        if key == 'ros__parameters':
            if body is not None and not isinstance(body, Mapping):
                raise ParameterError('params-file', path,
                                     f"entry '{name}' is not a mapping of parameters")
            _check_values(path, body or {}, '')
        elif isinstance(body, Mapping):
            _check_entries(path, body, name + '/')
        else:
            raise ParameterError('params-file', path,
                                 f"entry '{name}' has a value but no ros__parameters")


def _check_values(path: str, tree: Mapping[Any, Any], prefix: str) -> None:
    for key, value in tree.items():
        name = peer_text(f'{prefix}{key}', 80)
        if isinstance(value, Mapping):
            _check_values(path, value, name + '.')
            continue
        if value is None:
            raise ParameterError('params-file', path, f"parameter '{name}' has no value")
        if isinstance(value, list):
            kinds = {type(v) for v in value}
            if not kinds <= {bool, int, float, str} or len(kinds) > 1:
                raise ParameterError('params-file', path, f"parameter '{name}' is not a list "
                                     'of values of one type (write 1.0, not 1, among floats)')


def check_params_args(argv: Sequence[str]) -> None:
    """
    Read every ``--params-file`` of a node's command line with :func:`read_params_file`.

    :param argv: the command line (``--params-file`` counts after ``--ros-args``).
    :raises ParameterError: naming the first file that rcl could not parse.
    """
    args = list(argv)
    ros = False
    for i, arg in enumerate(args):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and i + 1 < len(args):
            read_params_file(args[i + 1])


def _names(key: str, node_name: str) -> bool:
    """Return True if the file entry ``key`` names the node ``node_name`` (not ``/**``)."""
    return key in (node_name, '/' + node_name) or key.endswith('/' + node_name)


def has_entry(path: str, node_name: str) -> bool:
    """
    Return True if a parameter YAML file has an entry for ``node_name`` itself (not ``/**``).

    :raises ParameterError: if the file is missing or not parameter YAML.
    """
    return any(_names(str(key), node_name) for key in read_params_file(path))


def load_parameters(params_file: Optional[str] = None, assignments: Sequence[str] = (), *,
                    node_name: str = 'base_node',
                    specs: Sequence[ParamSpec] = BASE_PARAMS) -> Dict[str, Any]:
    """
    Read a node's parameters as the node does: the YAML file, then ``-p`` overrides.

    :param params_file: a ROS 2 parameter YAML file (entries for ``node_name`` or ``/**``).
    :param assignments: ``name:=value`` overrides, applied after the file.
    :param node_name: the node whose entries apply (``base_node``, ``fleet_node``).
    :param specs: that node's parameters (:data:`.base.BASE_PARAMS`,
        :data:`.fleet.FLEET_PARAMS`); :data:`ROS_NODE_PARAMETERS` are ignored.
    :returns: every parameter of ``specs``, typed and validated (once: the tools take them as
        they are).
    :raises ParameterError: naming the parameter, the value and the allowed range.
    """
    raw: Dict[str, Any] = {}
    if params_file is not None:
        raw.update(load_params_file(params_file, node_name))
    for text in assignments:
        name, value = parse_assignment(text)
        raw[name] = value
    return resolve(specs, {k: v for k, v in raw.items() if k not in ROS_NODE_PARAMETERS})


def parse_assignment(text: str) -> Tuple[str, Any]:
    """
    Parse a ``name:=value`` override as ``-p`` gives it; the value is read as YAML.

    :param text: the assignment.
    :returns: name and raw value.
    :raises ParameterError: if there is no ``:=``.
    """
    name, sep, raw = text.partition(':=')
    if not sep or not name:
        raise ParameterError(text, text, 'must be written as name:=value')
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    if isinstance(value, str) and value.lower() == 'nan':
        value = NAN
    return name.strip(), value
