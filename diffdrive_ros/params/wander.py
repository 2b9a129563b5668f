"""
The parameters of ``wander_node`` and the factory of the wander controller's config.

ROS-free, like the rest of :mod:`diffdrive_ros.params`. :data:`WANDER_PARAMS` declares every
parameter once (the node declares them through :class:`diffdrive_ros.nodes.common.SpecNode`,
``docs/world.md`` shows the table :func:`~.tables.markdown_table` renders);
:func:`wander_config` builds the plain :class:`~diffdrive_ros.core.wander.WanderConfig`,
:func:`wander_seeds` gives each robot its seed (``fleet.client_robots`` checks the robot list).
"""

from typing import Any, List, Mapping, Tuple

from diffdrive_ros.core.fleet import robot_seed
from diffdrive_ros.core.wander import WanderConfig
from diffdrive_ros.params.spec import ParameterError, ParamSpec

#: Parameters of ``wander_node``.
WANDER_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('robots', [''],
              "Robots to drive, each a namespace under the node's own (<name>/scan in, "
              "<name>/cmd_vel out), as fleet_node's robots; [''] (the default): one robot, "
              "the node's own scan and cmd_vel.", read_only=True),
    ParamSpec('rate', 10.0, 'Rate of the commands.', low=0.1, high=1000.0, read_only=True,
              unit='Hz'),
    ParamSpec('scan_timeout', 0.5,
              'A robot whose latest scan is older than this gets one zero command, then '
              'none until its scans come back.', low=1e-3, high=1e6, unit='s'),
    ParamSpec('seed', 0,
              'Seed of the random turns; robot name draws from (seed + crc32(name)) mod 2**31, '
              'as fleet_node seeds its noise.', low=0, high=2**31 - 1, read_only=True),
    ParamSpec('speed', 0.3, 'Forward speed when the way is clear.', low=1e-3, high=100.0,
              unit='m/s'),
    ParamSpec('turn_rate', 1.0, 'Turn rate in place, and the largest steering rate.',
              low=1e-3, high=100.0, unit='rad/s'),
    ParamSpec('stop_distance', 0.5,
              'A return in the corridor ahead nearer than this (from base_link) blocks: turn '
              'in place.', low=0.0, high=1000.0, unit='m'),
    ParamSpec('slow_distance', 1.2,
              'Below this the speed falls linearly to 0 at stop_distance; a block ends when '
              'the corridor is clear this far (at least stop_distance).', low=0.0, high=1000.0,
              unit='m'),
    ParamSpec('avoid_distance', 1.0,
              'A return of the front half nearer than this steers away from it (0: never).',
              low=0.0, high=1000.0, unit='m'),
    ParamSpec('half_width', 0.3,
              'Half width of the corridor ahead that counts: footprint_radius and a margin.',
              low=1e-3, high=1000.0, unit='m'),
    ParamSpec('random_turn', 1.0,
              'After a block the turn goes on abs(n) random_turn seconds, n standard normal.',
              low=0.0, high=1000.0, unit='s'),
    ParamSpec('scan_mount', [0.0, 0.0, 0.0],
              "Pose [x, y, yaw] of the scan's frame on base_link (the base's scan.mount).",
              length=3),
)

#: The parameters that :class:`WanderConfig` takes, by its field names.
_CONFIG = {'speed': 'speed', 'turn_rate': 'turn_rate', 'stop_distance': 'stop_distance',
           'slow_distance': 'slow_distance', 'avoid_distance': 'avoid_distance',
           'half_width': 'half_width', 'random_turn': 'random_turn', 'scan_mount': 'mount'}


def wander_config(values: Mapping[str, Any]) -> WanderConfig:
    """
    Build the controller's config from resolved parameter values.

    :param values: every name of :data:`WANDER_PARAMS` to its typed value.
    :raises ParameterError: if ``slow_distance`` < ``stop_distance``.
    """
    if values['slow_distance'] < values['stop_distance']:
        raise ParameterError('slow_distance', values['slow_distance'],
                             f"must be >= stop_distance ({values['stop_distance']:g})")
    kwargs = {field: values[name] for name, field in _CONFIG.items()}
    kwargs['mount'] = tuple(kwargs['mount'])
    return WanderConfig(**kwargs)


def wander_seeds(values: Mapping[str, Any], robots: List[str]) -> List[int]:
    """
    Return each robot's seed: :func:`diffdrive_ros.core.fleet.robot_seed` of its name.

    :param values: ``seed`` (typed).
    :param robots: the names (``''``: the node's own robot, seeded with ``seed`` itself).
    """
    return [robot_seed(values['seed'], name) for name in robots]
