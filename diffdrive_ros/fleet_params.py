"""
Parameters of ``fleet_node``: the robots, their start poses, and every base parameter.

ROS-free, like :mod:`diffdrive_ros.params`. :data:`FLEET_PARAMS` is :data:`FLEET_OWN_PARAMS`
followed by every spec of :data:`~diffdrive_ros.params.BASE_PARAMS` except ``initial_pose``
(``initial_poses`` replaces it), so each base parameter has one spec, one range and one
validation whether one base or a fleet uses it. :func:`fleet_layout` checks what the specs
cannot: the names, their uniqueness, and one pose per name.
"""

import re
from typing import Any, List, Mapping, Tuple

from diffdrive_ros.params import BASE_PARAMS, ParameterError, ParamSpec
import numpy as np

#: A relative ROS name: tokens of letters, digits and underscores (not starting with a
#: digit), joined by single slashes, e.g. ``robot1`` or ``site1/robot1``.
_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')

#: The parameters only ``fleet_node`` has.
FLEET_OWN_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('robots', ['robot1', 'robot2', 'robot3'],
              "Robot names; each is a namespace under the node's own (topics, service, "
              'frame prefix).', read_only=True),
    ParamSpec('initial_poses', [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0],
              'Start poses, x, y, yaw per robot in robots order (3 values each); '
              "each robot's reset_odometry returns there.", read_only=True),
)

#: Every parameter of ``fleet_node``, declared once each.
FLEET_PARAMS: Tuple[ParamSpec, ...] = FLEET_OWN_PARAMS + tuple(
    spec for spec in BASE_PARAMS if spec.name != 'initial_pose')


def fleet_layout(values: Mapping[str, Any]) -> Tuple[List[str], np.ndarray]:
    """
    Return the robot names and their ``(N, 3)`` start poses, checked.

    :param values: ``robots`` and ``initial_poses`` (typed, as the specs give them).
    :raises ParameterError: naming an invalid or duplicate robot name, an empty list, or an
        ``initial_poses`` length that is not 3 per robot.
    """
    robots = list(values['robots'])
    if not robots:
        raise ParameterError('robots', robots, 'must name at least one robot')
    for name in robots:
        if not _NAME.fullmatch(name):
            raise ParameterError('robots', name, 'is not a valid relative ROS name (letters, '
                                 'digits, _ and single /, not starting with a digit)')
    seen = set()
    for name in robots:
        if name in seen:
            raise ParameterError('robots', name, 'is listed twice')
        seen.add(name)
    poses = list(values['initial_poses'])
    if len(poses) != 3 * len(robots):
        raise ParameterError('initial_poses', poses if len(poses) <= 12 else f'{len(poses)} '
                             'values', f'must have 3 values (x, y, yaw) per robot: '
                             f'{3 * len(robots)} for {len(robots)} robots, got {len(poses)}')
    return robots, np.array(poses, dtype=float).reshape(len(robots), 3)


def base_values(values: Mapping[str, Any]) -> dict:
    """Return the base parameters among ``values`` (what every robot's config is built from)."""
    own = {spec.name for spec in FLEET_OWN_PARAMS}
    return {name: value for name, value in values.items() if name not in own}
