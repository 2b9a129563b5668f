"""
The ``robots`` launch argument in each of the forms a user may write, parsed to names and poses.

ROS-free, like the rest of :mod:`diffdrive_ros.params`; ``launch/fleet.launch.py`` and
``launch/nav2.launch.py`` both read their ``robots:=`` through :func:`parse_robots`. Three forms:

- ours, a YAML list of names, ``[robot1, robot2]`` (the poses then come from ``initial_poses``
  or the grid);
- Nav2 Jazzy's, as its ``cloned_multi_tb3_simulation_launch.py`` takes it (nav2_common's
  ``ParseMultiRobotPose``, navigation2 branch ``jazzy``): ``name={pose}`` entries separated by
  ``;``, each pose a YAML mapping, ``robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: -1.0}``;
- Nav2 main's (the same launch file on branch ``main``): YAML mappings separated by ``;``,
  ``{name: robot1, pose: {x: 0.5, y: 0.5, yaw: 0}}; {name: robot2, pose: {...}}``.

In both Nav2 forms a missing pose key is 0, as there; ``z``, ``roll`` and ``pitch`` are accepted
(the cloned bringup's keys) and must be 0 for a planar base. A number YAML 1.1 reads as a string
(``1e-3``, with no dot) is taken as the number. Anything else is refused with one line naming
the entry.
"""

import math
from typing import List, Optional, Tuple

import yaml

#: The pose keys of Nav2's cloned bringup; the planar base uses x, y and yaw.
POSE_KEYS = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')
_PLANAR = ('x', 'y', 'yaw')


def _short(text: str, limit: int = 80) -> str:
    text = ' '.join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _pose(name: str, pose: object, entry: str) -> List[float]:
    """Return ``[x, y, yaw]`` of one Nav2 pose mapping (missing keys 0), or raise ValueError."""
    if pose is None:
        pose = {}
    if not isinstance(pose, dict):
        raise ValueError(f"robot '{name}': the pose in '{_short(entry)}' is not a mapping such "
                         f'as {{x: 1.0, y: 2.0, yaw: 0.0}}')
    unknown = sorted(str(k) for k in pose if k not in POSE_KEYS)
    if unknown:
        raise ValueError(f"robot '{name}': unknown pose key {unknown[0]!r} (allowed: "
                         f"{', '.join(POSE_KEYS)})")
    values = {}
    for key in POSE_KEYS:
        value = pose.get(key, 0.0)
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ValueError(f"robot '{name}': pose {key}: {value!r} is not a finite number")
        values[key] = float(value)
    for key in ('z', 'roll', 'pitch'):
        if values[key] != 0.0:
            raise ValueError(f"robot '{name}': pose {key}: {values[key]!r} must be 0 (the base "
                             'is planar: x, y, yaw)')
    return [values[k] for k in _PLANAR]


def _nav2_entry(entry: str) -> Tuple[str, List[float]]:
    """Parse one ``;``-separated entry of either Nav2 form."""
    name, sep, rest = entry.partition('=')
    if sep and not name.strip().startswith('{'):  # Jazzy: name={pose}
        try:
            pose = yaml.safe_load(rest)
        except yaml.YAMLError:
            raise ValueError(f"'{_short(entry)}' is not name={{x: .., y: .., yaw: ..}}: the "
                             'pose is not YAML') from None
        return name.strip(), _pose(name.strip(), pose, entry)
    try:
        value = yaml.safe_load(entry)
    except yaml.YAMLError:
        value = None
    if not isinstance(value, dict) or 'name' not in value:
        raise ValueError(f"'{_short(entry)}' is neither name={{x: .., y: .., yaw: ..}} nor "
                         '{name: .., pose: {x: .., y: .., yaw: ..}}')
    extra = sorted(str(k) for k in value if k not in ('name', 'pose'))
    if extra:
        raise ValueError(f"'{_short(entry)}': unknown key {extra[0]!r} (allowed: name, pose)")
    return str(value['name']), _pose(str(value['name']), value.get('pose'), entry)


def parse_robots(text: str) -> Tuple[List[str], Optional[List[float]]]:
    """
    Return the names and, for the Nav2 forms, the poses (x, y, yaw per robot, flat).

    Our YAML list gives ``(names, None)``: the poses are ``initial_poses``'s or the layout's.
    The names are checked by :func:`diffdrive_ros.params.fleet.fleet_layout` later, as for
    every form.

    :param text: the argument as written after ``robots:=``.
    :raises ValueError: one line saying what is wrong, e.g. an entry that is neither form, an
        unknown pose key, or a pose value that is not a finite number.
    """
    stripped = text.strip()
    if stripped.startswith('[') or not stripped:
        try:
            value = yaml.safe_load(stripped)
        except yaml.YAMLError:
            value = None
        if not isinstance(value, list) or not value \
                or not all(isinstance(v, (str, int)) and not isinstance(v, bool)
                           for v in value):
            raise ValueError(f"robots:='{_short(text)}' is not a YAML list of names, e.g. "
                             "[a, b], nor Nav2's 'robot1={x: 1.0, y: 1.0, yaw: 0.0}; "
                             "robot2={...}'")
        return [str(v) for v in value], None
    names, poses = [], []
    for entry in (e.strip() for e in stripped.split(';')):
        if not entry:
            continue
        try:
            name, pose = _nav2_entry(entry)
        except ValueError as err:
            raise ValueError(f'robots:= {err}') from None
        names.append(name)
        poses += pose
    return names, poses
