"""
The world's parameters (a map, the footprint, the laser), declared once for both nodes.

``base_node`` declares :data:`WORLD_PARAMS` after :data:`.base.BASE_PARAMS`, ``fleet_node``
after its own and the base ones, so the names are the same for one base and a fleet: ``map``
(a YAML path; empty: no world, exactly as without these parameters), ``map_topic``,
``map_origin_yaw`` (the one policy for a file's and a topic's origin yaw, see
:mod:`diffdrive_ros.world.mapfile`),
``footprint_radius``, ``unknown_occupied`` and the laser under ``scan.``. :func:`scan_config`
turns the values into the core's :class:`~diffdrive_ros.core.world.ScanConfig`. ROS-free; reading
the map file is :mod:`diffdrive_ros.world.mapfile`'s job (the nodes call it).
"""

import math
from typing import Any, Mapping, Optional, Tuple

from diffdrive_ros.core.limits import MOUNT_BOUND
from diffdrive_ros.core.world import ScanConfig
from diffdrive_ros.params.spec import ParameterError, ParamSpec

_DEG = math.pi / 180.0

#: The parameters of the world, the same in ``base_node`` and ``fleet_node``.
WORLD_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('map', '',
              'Map YAML in map_server format (image, mode, resolution, origin, negate, '
              'thresholds); empty: no world (no collisions, scans or map frame) unless '
              'map_topic is set.', read_only=True),
    ParamSpec('map_topic', '',
              'Take the map from this nav_msgs/OccupancyGrid topic (a map_server, '
              'transient-local) instead of a file, e.g. /map; empty: none.', read_only=True),
    ParamSpec('map_origin_yaw', 'ignore',
              "The map origin's yaw: ignore it, as Nav2's costmap (StaticLayer) and AMCL do "
              '(they use only x and y), or apply it (rotate the walls); a yaw other than 0 is '
              'warned about once.', choices=('ignore', 'apply'), read_only=True),
    ParamSpec('enable_map_tf', True,
              'Publish map -> odom (ground-truth localisation, as nav2_loopback_sim); false: '
              'never, AMCL owns it (initialpose still moves the body).', read_only=True),
    ParamSpec('footprint_radius', 0.27,
              "Radius of each robot's disc body for collisions and other robots' scans "
              "(0.27 m holds the URDF's 0.40 x 0.34 m footprint).", low=0.0, high=100.0,
              read_only=True, unit='m'),
    ParamSpec('unknown_occupied', False,
              'Unknown map cells (-1) block and return beams; false: they are free, as in '
              'nav2_loopback_sim.', read_only=True),
    ParamSpec('scan.rate', 10.0, 'LaserScan rate on scan (per robot, staggered: each robot '
              'at its own phase of the period); 0: no scan.',
              low=0.0, high=1000.0, read_only=True, unit='Hz'),
    ParamSpec('scan.frame_id', 'base_scan',
              'Frame of the scan, prefixed like base_frame_id; base_frame_id -> it is '
              'published on /tf_static from scan.mount.', read_only=True),
    ParamSpec('scan.angle_min', -math.pi, 'First beam angle on the scan frame.',
              low=-2.0 * math.pi, high=2.0 * math.pi, read_only=True, unit='rad'),
    ParamSpec('scan.angle_max', math.pi - _DEG,
              'Last beam angle at most, >= scan.angle_min (the default gives 360 beams).',
              low=-2.0 * math.pi, high=2.0 * math.pi, read_only=True, unit='rad'),
    ParamSpec('scan.angle_increment', _DEG, 'Angle between beams, > 0.', low=1e-5,
              high=2.0 * math.pi, read_only=True, unit='rad'),
    ParamSpec('scan.range_min', 0.05,
              'Nearest valid return; nearer returns are -inf (REP 117).', low=0.0, high=1e4,
              read_only=True, unit='m'),
    ParamSpec('scan.range_max', 12.0,
              'Farthest valid return, > scan.range_min; no return is +inf (REP 117).',
              low=1e-3, high=1e4, read_only=True, unit='m'),
    ParamSpec('scan.mount', [0.0, 0.0, 0.0], 'Pose [x, y, yaw] of the scan frame on base_link.',
              length=3, low=-MOUNT_BOUND, high=MOUNT_BOUND,
              read_only=True),
    ParamSpec('scan.noise_stddev', 0.0,
              'Gaussian range noise, seeded per robot as the encoder noise; 0: exact ranges.',
              low=0.0, high=100.0, read_only=True, unit='m'),
    ParamSpec('scan.use_inf', True,
              'No return is +inf (REP 117); false: scan.range_max - 0.1, as nav2_loopback_sim.',
              read_only=True),
    ParamSpec('scan.stagger', True,
              'Each robot scans at its own phase of the period, a share of the fleet per tick; '
              "false: every robot at the same ticks (a DiffDriveFleet episode's ROS twin).",
              read_only=True),
    ParamSpec('scan.threads', 1,
              "Threads that cast a tick's scans: 1, the tick's own thread; 2 or more, workers "
              'cast while the tick publishes odometry and tf, then the tick casts with them '
              '(the same ranges, stamps and order; compiled kernels only: with numpy the tick '
              'casts alone); 0, auto: 2 where the process may run on two cores or more, numba '
              'imports and the node has at least 16 robots, else 1 (docs/world.md: on this '
              "project's 2-core machine one thread cost less CPU a scan).",
              low=0, high=64, read_only=True),
)


def world_enabled(values: Mapping[str, Any]) -> bool:
    """
    Say whether the values ask for a world (a ``map`` file or a ``map_topic``).

    :param values: the node's typed parameter values.
    """
    return bool(values['map'] or values['map_topic'])


def scan_config(values: Mapping[str, Any]) -> Optional[ScanConfig]:
    """
    Build the laser of the ``scan.`` values, or ``None`` for ``scan.rate: 0``.

    :param values: the node's typed parameter values.
    :returns: the core's scan configuration.
    :raises ParameterError: naming the parameter the core refuses (``scan.angle_max`` below
        ``scan.angle_min``, ``scan.range_max`` not above ``scan.range_min``).
    """
    if values['scan.rate'] <= 0.0:
        return None
    if values['scan.angle_max'] < values['scan.angle_min']:
        raise ParameterError('scan.angle_max', values['scan.angle_max'],
                             f"must be >= scan.angle_min ({values['scan.angle_min']!r})")
    if values['scan.range_max'] <= values['scan.range_min']:
        raise ParameterError('scan.range_max', values['scan.range_max'],
                             f"must be > scan.range_min ({values['scan.range_min']!r})")
    try:
        return ScanConfig(angle_min=values['scan.angle_min'],
                          angle_max=values['scan.angle_max'],
                          angle_increment=values['scan.angle_increment'],
                          range_min=values['scan.range_min'], range_max=values['scan.range_max'],
                          rate=values['scan.rate'], mount=tuple(values['scan.mount']),
                          noise_stddev=values['scan.noise_stddev'],
                          use_inf=values['scan.use_inf'], stagger=values['scan.stagger'])
    except ValueError as err:
        raise ParameterError('scan', '', str(err)) from None
