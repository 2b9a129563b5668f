"""
The learning environments' configuration: the node's parameter files, plus the task's own terms.

:func:`nav_config` reads the ``ros__parameters`` of a node's YAML file (``config/*.yaml``) with the
nodes' own reader and specs (:func:`diffdrive_ros.params.files.load_params_file`,
:func:`diffdrive_ros.params.spec.resolve` over ``BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS``, as
``base_node`` declares them, or ``FLEET_PARAMS`` for a ``fleet_node`` file), and builds the core's
:class:`~diffdrive_ros.core.base.BaseConfig` with :func:`~diffdrive_ros.params.base.base_config`
and the laser with :func:`~diffdrive_ros.params.world.scan_config`. So an environment built from
``config/base.yaml`` is the node's base: the model, limits, velocity response, noise and
``publish_rate`` all come from there. The map is the file's ``map:`` (loaded by
:func:`diffdrive_ros.world.mapfile.load_map`, with ``unknown_occupied`` and ``map_origin_yaw``), or
a list of map files, or generated maps (:func:`.maps.rooms_and_corridors`). A file without a map
gets generated rooms and the ``scan.`` parameters as the node would use them with a map. The
file's ``seed`` is not used: each episode's noise seed is drawn from the environment's own
(:func:`.batch.draw_episode`), so episodes differ and a reset seed reproduces them.

What the task adds (the reward, the goal tolerance, the time limit) is in :class:`RewardConfig` and
:class:`TaskConfig`, each term named and documented.
"""

from dataclasses import dataclass, field
import math
from numbers import Integral, Real
import os
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

from diffdrive_ros.core.base import BaseConfig
from diffdrive_ros.core.grid import Grid
from diffdrive_ros.core.world import ScanConfig
from diffdrive_ros.learn.maps import rooms_and_corridors
from diffdrive_ros.learn.observation import ObservationConfig
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.files import load_params_file, ROS_NODE_PARAMETERS
from diffdrive_ros.params.fleet import base_values, FLEET_PARAMS
from diffdrive_ros.params.imu import IMU_PARAMS
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.params.world import scan_config, WORLD_PARAMS
from diffdrive_ros.world.mapfile import load_map, MapError

#: The specs of ``base_node``, in its order (``nodes/base_node.py``).
BASE_NODE_PARAMS = BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS
#: A map :func:`nav_config` takes: a map YAML file's path, or a grid.
MapSource = Union[str, 'os.PathLike[str]', Grid]
#: How many maps :func:`nav_config` generates when the file names none.
GENERATED_MAPS = 8
#: The generated maps' corridor width (m), or the body's diameter plus 0.2 m if that is more.
CORRIDOR = 1.2
#: The most maps it generates (more would not fit an atlas: :data:`.maps.ATLAS_MAX_CELLS`).
MAX_GENERATED_MAPS = 100


@dataclass(frozen=True)
class RewardConfig:
    """
    The reward of one step, the sum of four named terms.

    :param progress: per metre the robot came closer to its goal this step (true pose; a step
        away costs as much).
    :param collision: subtracted on a step in which the body was stopped by a contact (a wall,
        or another robot in the fleet) or left its map.
    :param time_cost: subtracted per second of simulated time (so per step ``time_cost`` times
        the step's duration).
    :param goal_bonus: added on the step the goal is reached.
    """

    progress: float = 1.0
    collision: float = 1.0
    time_cost: float = 0.1
    goal_bonus: float = 10.0

    def __post_init__(self) -> None:
        """Check the terms: finite numbers (a NaN would make every reward NaN)."""
        for name in ('progress', 'collision', 'time_cost', 'goal_bonus'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Real) \
                    or not math.isfinite(value):
                raise ValueError(f'reward {name} = {value!r} is invalid: must be a finite number')


@dataclass(frozen=True)
class TaskConfig:
    """
    The task: when an episode ends, how far goals are, how often the policy acts.

    :param goal_tolerance: the goal is reached within this distance of the true centre (m).
    :param terminate_on_contact: end the episode (terminated) at the first contact; False: it
        goes on, each contact step penalised.
    :param time_limit: the episode is truncated after this much simulated time (s).
    :param goal_distance: ``(low, high)`` straight-line start -> goal distance drawn (m).
    :param ticks_per_step: core ticks (of ``1 / publish_rate``) per environment step; ``None``:
        ``publish_rate / scan.rate`` rounded (the policy acts once per scan, as ``policy_node``
        on each ``scan``), 1 without a scan.
    """

    goal_tolerance: float = 0.3
    terminate_on_contact: bool = True
    time_limit: float = 60.0
    goal_distance: Tuple[float, float] = (1.0, 8.0)
    ticks_per_step: Optional[int] = None

    def __post_init__(self) -> None:
        """Check the fields, so a bad one is one line here rather than an error mid-episode."""
        def number(value: Any) -> bool:
            return isinstance(value, Real) and not isinstance(value, bool) \
                and not math.isnan(value)

        if not (number(self.goal_tolerance) and 0.0 <= self.goal_tolerance < math.inf):
            raise ValueError(f'task goal_tolerance = {self.goal_tolerance!r} is invalid: must '
                             'be finite and >= 0 (m)')
        if not (number(self.time_limit) and 0.0 < self.time_limit < math.inf):
            raise ValueError(f'task time_limit = {self.time_limit!r} is invalid: must be finite '
                             'and > 0 (s)')
        gd = self.goal_distance
        if not (isinstance(gd, (tuple, list)) and len(gd) == 2 and all(map(number, gd))
                and 0.0 <= gd[0] <= gd[1] and gd[0] < math.inf):
            raise ValueError(f'task goal_distance = {gd!r} is invalid: must be (low, high) with '
                             '0 <= low <= high, low finite (m)')
        t = self.ticks_per_step
        if t is not None and (isinstance(t, bool) or not isinstance(t, Integral) or t < 1):
            raise ValueError(f'task ticks_per_step = {t!r} is invalid: must be None or an '
                             'integer >= 1')


@dataclass(frozen=True)
class NavConfig:
    """
    Everything an environment is built from (see the module); made by :func:`nav_config`.

    :param base: the core's base configuration (the node's ``base_config``).
    :param scan: the laser (``scan.`` parameters), or ``None`` (``scan.rate: 0``).
    :param footprint_radius: the bodies' radius (m).
    :param publish_rate: the node's tick rate (Hz): one core tick is ``1 / publish_rate``.
    :param maps: the maps an episode is drawn from.
    :param observation: the observation's layout.
    :param reward: the reward's terms.
    :param task: termination, truncation, goals, step length.
    :param values: every typed parameter value read (for the record).
    """

    base: BaseConfig
    scan: Optional[ScanConfig]
    footprint_radius: float
    publish_rate: float
    maps: Tuple[Grid, ...]
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    values: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def ticks_per_step(self) -> int:
        """Return the core ticks per environment step (:attr:`TaskConfig.ticks_per_step`)."""
        if self.task.ticks_per_step is not None:
            return max(1, int(self.task.ticks_per_step))
        if self.scan is None:
            return 1
        return max(1, int(round(self.publish_rate / self.scan.rate)))

    @property
    def step_seconds(self) -> float:
        """Return the simulated time of one environment step (s)."""
        return self.ticks_per_step / self.publish_rate

    @property
    def max_steps(self) -> int:
        """Return the steps after which an episode is truncated (:attr:`TaskConfig.time_limit`)."""
        return max(1, int(math.ceil(self.task.time_limit / self.step_seconds - 1e-9)))

    def action_limits(self) -> Tuple[float, float]:
        """
        Return ``(v_max, omega_max)``: the action box, the base's velocity limits.

        ``linear.x.max_velocity`` and ``angular.z.max_velocity``; where one is NaN (no limit),
        what ``max_wheel_speed`` allows (both wheels at it: eq. 1.5), else 1 m/s and 3 rad/s.
        """
        b = self.base
        v, w = b.linear.max_velocity, b.angular.max_velocity
        wheel = b.max_wheel_speed
        r = 0.5 * (b.geometry.left_radius + b.geometry.right_radius)
        if math.isnan(v):
            v = wheel * r if not math.isnan(wheel) else 1.0
        if math.isnan(w):
            w = 2.0 * wheel * r / b.geometry.separation if not math.isnan(wheel) else 3.0
        return float(v), float(w)


def read_values(config: Optional[str] = None, overrides: Optional[Mapping[str, Any]] = None,
                node_name: str = 'base_node') -> Mapping[str, Any]:
    """
    Read a node's parameters as the node does: the file's entries, then ``overrides``.

    :param config: a ROS 2 parameter YAML file (entries for ``node_name`` or ``/**``), or
        ``None`` for the defaults.
    :param overrides: name -> value, as ``-p name:=value`` would give them.
    :param node_name: ``base_node`` or ``fleet_node`` (whose specs apply).
    :raises ParameterError: naming the file, parameter, value or range that is wrong.
    """
    specs = FLEET_PARAMS if node_name == 'fleet_node' else BASE_NODE_PARAMS
    raw = {} if config is None else load_params_file(str(config), node_name)
    raw.update(overrides or {})
    values = resolve(specs, {k: v for k, v in raw.items() if k not in ROS_NODE_PARAMETERS})
    return values


def nav_config(config: Optional[str] = None, *, overrides: Optional[Mapping[str, Any]] = None,
               maps: Union[None, MapSource, Sequence[MapSource]] = None,
               map_seed: int = 0, map_count: int = GENERATED_MAPS, node_name: str = 'base_node',
               observation: Optional[ObservationConfig] = None,
               reward: Optional[RewardConfig] = None,
               task: Optional[TaskConfig] = None) -> NavConfig:
    """
    Build a :class:`NavConfig` from a node's parameter file (see the module).

    :param config: the parameter file (``config/base.yaml``), or ``None``: the defaults.
    :param overrides: parameter values over the file's (``{'scan.rate': 50.0}``).
    :param maps: a map YAML file (a ``str`` or a path) or grid, or a list of them; ``None``:
        the file's ``map``, else ``map_count`` generated maps (:func:`.maps.rooms_and_corridors`
        seeded ``map_seed``, ``+1``...).
    :param map_seed: the first generated map's seed.
    :param map_count: how many maps to generate, in ``[1, MAX_GENERATED_MAPS]``.
    :param node_name: whose entries of the file apply (``base_node`` or ``fleet_node``).
    :param observation: the observation (default: 64 beams, ``range_max`` the scan's).
    :param reward: the reward's terms (default :class:`RewardConfig`).
    :param task: the task (default :class:`TaskConfig`).
    :raises ParameterError: one line naming what is wrong (a parameter, the file, a map).
    """
    values = read_values(config, overrides, node_name)
    base = base_config(base_values(values) if node_name == 'fleet_node' else values)
    scan = scan_config(values)
    sources = [values['map']] if maps is None and values['map'] else \
        [maps] if isinstance(maps, (str, os.PathLike, Grid)) else list(maps or [])
    grids = []
    for source in sources:
        if isinstance(source, Grid):
            grids.append(source)
            continue
        try:
            grids.append(load_map(source, unknown_occupied=values['unknown_occupied'],
                                  origin_yaw=values['map_origin_yaw']))
        except MapError as err:
            raise ParameterError('map', str(source), str(err)) from None
    if not grids:
        if isinstance(map_count, bool) or not isinstance(map_count, Integral) \
                or not 1 <= map_count <= MAX_GENERATED_MAPS:
            raise ValueError(f'map_count = {map_count!r} is invalid: must be an integer in '
                             f'[1, {MAX_GENERATED_MAPS}]')
        # corridors wide enough for the body (and a cell or two each side)
        corridor = max(CORRIDOR, 2.0 * float(values['footprint_radius']) + 0.2)
        grids = [rooms_and_corridors(map_seed + k, corridor=corridor)
                 for k in range(int(map_count))]
    if observation is None:
        observation = ObservationConfig(range_max=scan.range_max if scan else 12.0)
    return NavConfig(base, scan, float(values['footprint_radius']),
                     float(values['publish_rate']), tuple(grids), observation,
                     reward or RewardConfig(), task or TaskConfig(), values)
