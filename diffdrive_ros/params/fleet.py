"""
Parameters of ``fleet_node``: the robots, their start poses, and every base parameter.

ROS-free, like the rest of :mod:`diffdrive_ros.params`. :data:`FLEET_PARAMS` is
:data:`FLEET_OWN_PARAMS` followed by every spec of :data:`.base.BASE_PARAMS` except
``initial_pose`` (``initial_poses`` replaces it), so each base parameter has one spec, one
range and one validation whether one base or a fleet uses it. :func:`fleet_layout` checks what
the specs cannot: the names, their uniqueness, and one pose per name; with no ``initial_poses``
it lays the robots out itself (:func:`diffdrive_ros.core.fleet.grid_poses`, ``layout_spacing``
apart). ``fleet_node``, ``launch/fleet.launch.py`` and ``demo --fleet`` all place robots
through it.
"""

import re
from typing import Any, Dict, List, Mapping, Tuple

from diffdrive_ros.core.fleet import grid_poses
from diffdrive_ros.core.limits import POSE_BOUND
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.imu import IMU_PARAMS
from diffdrive_ros.params.spec import ParameterError, ParamSpec, spec_map
from diffdrive_ros.params.world import WORLD_PARAMS
import numpy as np

#: A relative ROS name: tokens of letters, digits and underscores (not starting with a
#: digit), joined by single slashes, e.g. ``robot1`` or ``site1/robot1``.
_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')

#: The parameters only ``fleet_node`` has.
FLEET_OWN_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('robots', ['robot1', 'robot2', 'robot3'],
              "Robot names; each is a namespace under the node's own (topics, service, "
              'frame prefix).', read_only=True),
    ParamSpec('initial_poses', [],
              'Start poses, x, y, yaw per robot in robots order (3 values each); empty: '
              'a square grid, rows of ceil(sqrt(N)) robots along y, layout_spacing apart, '
              'yaw 0, or with a map file free places layout_spacing apart nearest (0, 0) '
              "(docs/world.md). Each robot's reset_odometry returns there.",
              low=-POSE_BOUND, high=POSE_BOUND, read_only=True),
    ParamSpec('layout_spacing', 1.0,
              'Distance between neighbours when initial_poses is empty; at least 0.6 m, more '
              "than the 0.53 m diagonal of the URDF's 0.40 x 0.34 m footprint, so robots "
              'placed automatically never overlap.', low=0.6, high=1000.0, read_only=True,
              unit='m'),
    ParamSpec('reset_services', True,
              "Offer each robot's <name>/reset_odometry (std_srvs/Trigger). Each service is two "
              'DDS endpoints, the costliest per-robot entities to create and destroy (bench/'
              'fleet.py); false leaves them out, for fleets of thousands.', read_only=True),
)

_INITIAL_POSE = spec_map(BASE_PARAMS)['initial_pose']
_SPACING = spec_map(FLEET_OWN_PARAMS)['layout_spacing']

#: Every parameter of ``fleet_node``, declared once each (the world's last, as in base_node).
FLEET_PARAMS: Tuple[ParamSpec, ...] = FLEET_OWN_PARAMS + tuple(
    spec for spec in BASE_PARAMS if spec.name != 'initial_pose') + WORLD_PARAMS + IMU_PARAMS


def fleet_layout(values: Mapping[str, Any]) -> Tuple[List[str], np.ndarray]:
    """
    Return the robot names and their ``(N, 3)`` start poses, checked.

    Poses that are given win; with ``initial_poses`` empty or absent the robots stand on the
    grid of :func:`diffdrive_ros.core.fleet.grid_poses`, ``layout_spacing`` apart.

    :param values: ``robots``, optionally ``initial_poses`` and ``layout_spacing`` (typed, as
        the specs give them; a missing spacing takes its default).
    :raises ParameterError: naming an invalid or duplicate robot name, an empty list, an
        ``initial_poses`` length that is not 3 per robot, or a spacing out of its range.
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
    poses = list(values.get('initial_poses') or [])
    if not poses:
        spacing = _SPACING.validate(values.get('layout_spacing', _SPACING.default))
        return robots, grid_poses(len(robots), spacing)
    if len(poses) != 3 * len(robots):
        raise ParameterError('initial_poses', poses if len(poses) <= 12 else f'{len(poses)} '
                             'values', f'must have 3 values (x, y, yaw) per robot: '
                             f'{3 * len(robots)} for {len(robots)} robots, got {len(poses)} '
                             '(or none, for the automatic layout)')
    return robots, np.array(poses, dtype=float).reshape(len(robots), 3)


def placement_pitch(values: Mapping[str, Any]) -> Tuple[float, float]:
    """
    Return the pitch of the free places of a map, and the smallest one to fall back to, m.

    ``layout_spacing`` (its default for ``base_node``, which has none) and its lower bound:
    the one placement of :meth:`diffdrive_ros.core.world.World.place`.
    """
    return float(values.get('layout_spacing', _SPACING.default)), float(_SPACING.low)


def placement_fix(pose_parameter: str, count: int) -> str:
    """
    Say what fixes a map with no room for the robots placed (nodes and replay alike).

    :func:`placement_pitch` already shrinks the pitch to its lower bound whatever
    ``layout_spacing`` is, so a smaller one never helps: the poses, a smaller body or fewer
    robots do.

    :param pose_parameter: the parameter of the start poses (``initial_pose(s)``).
    :param count: the number of robots.
    """
    return (f'give {pose_parameter}, or a smaller footprint_radius'
            + (', or fewer robots' if count > 1 else ''))


def base_values(values: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return every base parameter for :func:`.base.base_config`, from a fleet's values.

    ``initial_pose``, which the fleet does not have, takes its default: each robot's start
    pose comes from ``initial_poses`` instead.
    """
    own = {spec.name for spec in FLEET_OWN_PARAMS}
    base = {name: value for name, value in values.items() if name not in own}
    base.setdefault('initial_pose', list(_INITIAL_POSE.default))
    return base


def split_fleet(robots: List[str], poses: np.ndarray,
                workers: int) -> List[Tuple[List[str], np.ndarray]]:
    """
    Split one fleet into ``workers`` contiguous parts, for as many ``fleet_node`` processes.

    Each robot keeps its name and its pose (laid out on the whole fleet first, by
    :func:`fleet_layout`), so a robot stands where it would in one process and draws the same
    noise (its seed comes from its name).

    :param robots: the names, in order.
    :param poses: their ``(N, 3)`` start poses.
    :param workers: the number of parts, 1 to N.
    :returns: ``(names, poses)`` per part, sizes differing by one at most.
    :raises ParameterError: if ``workers`` is not between 1 and the number of robots.
    """
    if not 1 <= workers <= len(robots):
        raise ParameterError('workers', workers, f'must be between 1 and the number of robots '
                             f'({len(robots)})')
    bounds = [len(robots) * k // workers for k in range(workers + 1)]
    return [(robots[a:b], poses[a:b]) for a, b in zip(bounds, bounds[1:])]


def client_robots(values: Mapping[str, Any]) -> List[str]:
    """
    Return the robots a client node drives, checked as ``fleet_node`` checks its own.

    ``wander_node`` and ``policy_node`` take ``robots`` in this form; ``['']`` is one robot, on
    the node's own topics.

    :param values: ``robots`` (typed).
    :raises ParameterError: naming an invalid or duplicate name, an empty list, or ``''``
        beside other names.
    """
    robots = list(values['robots'])
    if robots == ['']:
        return robots
    if '' in robots:
        raise ParameterError('robots', robots, "'' (the node's own topics) must be alone")
    return fleet_layout({'robots': robots})[0]
