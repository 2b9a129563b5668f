"""
The one engine of every learning environment: N robots, their goals and episodes, as arrays.

ROS-free and gymnasium-free. :class:`NavBatch` is ``fleet_node``'s assembly of the core: one
:class:`~diffdrive_ros.core.fleet.FleetSimulator` (the lecture note's kinematics, eqs. 1.5-1.11,
or dynamics, eqs. 2.13-2.14, with the config's limits and velocity response, exactly as the node
steps them) over one :class:`~diffdrive_ros.core.world.World` (contacts inside the step, scans
in one call for every robot), on the grid of an :class:`~.maps.Atlas`. What it adds is the task:
goals, rewards, terminations, episodes.

- ``DiffDriveNav`` (:mod:`.nav`) is the batch of one robot;
- the vector environment (:mod:`.vector`) is the batch of N robots with ``each_other=False``:
  N separate worlds (robots neither collide with nor see each other), on one or several maps,
  stepped by ONE vectorised core step per tick;
- ``DiffDriveFleet`` (:mod:`.fleet`) is the batch of N robots in one map with
  ``each_other=True``: they see and stop at each other, as in ``fleet_node``.

An environment step is :attr:`~.config.NavConfig.ticks_per_step` core ticks of
``1 / publish_rate`` with the commands held (given at the step's start, as a ``cmd_vel``),
then one scan of every robot from its true pose. The observation (:func:`.observation.observe`)
sees what the robot's node publishes: the scan, and the odometry (pose and measured twist), the
goal put in the robot's frame from the odometry pose (map -> odom is the identity in an
episode); the reward and the ends use the true pose.
"""

from dataclasses import dataclass
from numbers import Integral
from typing import Any, Dict, Optional, Tuple

from diffdrive_ros.core.fleet import FleetSimulator
from diffdrive_ros.core.world import compose, World
from diffdrive_ros.learn.config import NavConfig
from diffdrive_ros.learn.maps import Atlas
from diffdrive_ros.learn.observation import goal_in_frame, observation_size, observe
import numpy as np
from numpy.typing import ArrayLike

#: Noise seeds are drawn in ``[0, 2**31)``, the range of the ``seed`` parameter.
SEED_RANGE = 2 ** 31


@dataclass(frozen=True)
class Episode:
    """
    One episode's draw: its map, start, goal and noise seed.

    :param tile: the map (index into the config's maps).
    :param start: ``(3,)`` start pose in the atlas.
    :param goal: ``(2,)`` goal in the atlas.
    :param seed: the robot's noise seed for the episode (encoder and scan streams).
    """

    tile: int
    start: np.ndarray
    goal: np.ndarray
    seed: int


def draw_episode(atlas: Atlas, cfg: NavConfig, rng: np.random.Generator,
                 tile: Optional[int] = None) -> Episode:
    """
    Draw an episode from ``rng``: the one draw of the single and the vector environment.

    :param atlas: the maps.
    :param cfg: the configuration (goal distances).
    :param rng: the (sub-)environment's generator.
    :param tile: the map, or ``None`` to draw it.
    """
    k, start, goal = atlas.sample(rng, tile, cfg.task.goal_distance)
    return Episode(k, start, goal, int(rng.integers(SEED_RANGE)))


def robot_count(count: Any, name: str = 'count') -> int:
    """
    Return a number of robots, checked: an integer >= 1 (not a bool, not 2.5).

    :param count: the number.
    :param name: the argument's name, for the message.
    :raises ValueError: ``num_envs = 0 is invalid: must be an integer >= 1``.
    """
    if isinstance(count, bool) or not isinstance(count, Integral) or count < 1:
        raise ValueError(f'{name} = {count!r} is invalid: must be an integer >= 1')
    return int(count)


def placed_episode(atlas: Atlas, rng: np.random.Generator, tile: Optional[int],
                   start: ArrayLike, goal: ArrayLike) -> Episode:
    """
    Return an episode with a given start and goal (in the map's ``map`` frame), its seed drawn.

    For hand-built cases and evaluations; the start is not checked for clearance.

    :param atlas: the maps.
    :param rng: the generator (the noise seed is drawn from it).
    :param tile: the map (``None``: the first).
    :param start: ``[x, y, yaw]`` in ``map``.
    :param goal: ``[x, y]`` in ``map``.
    :raises ValueError: on a start or goal that is not 3 or 2 finite numbers, or a tile that is
        not a map's index.
    """
    k = 0 if tile is None else atlas.tile(tile)
    s = np.asarray(start, dtype=float).reshape(-1)
    g = np.asarray(goal, dtype=float).reshape(-1)
    if s.shape != (3,) or g.shape != (2,) or not (np.isfinite(s).all() and np.isfinite(g).all()):
        raise ValueError(f'start {s.tolist()} and goal {g.tolist()} must be [x, y, yaw] and '
                         '[x, y], finite')
    t = atlas.to_atlas[k]
    return Episode(k, compose(t, s), compose(t, [g[0], g[1], 0.0])[:2],
                   int(rng.integers(SEED_RANGE)))


class NavBatch:
    """
    N robots driving to goals, stepped together (see the module).

    :param cfg: the configuration.
    :param count: N, an integer >= 1 (:func:`robot_count`).
    :param each_other: whether the robots meet (one shared world) or not (N worlds).
    """

    def __init__(self, cfg: NavConfig, count: int, each_other: bool) -> None:
        """Build the atlas, the world and the fleet; every robot at rest, not yet reset."""
        self.cfg = cfg
        self.count = n = robot_count(count)
        radius = cfg.footprint_radius
        reach = (cfg.scan.range_max if cfg.scan is not None else 0.0) + 2.0 * radius + 1.0
        #: The maps, as tiles of one grid.
        self.atlas = Atlas(cfg.maps, radius, reach)
        #: The core world (contacts, scans), as ``fleet_node`` builds it.
        self.world = World(self.atlas.grid, radius, n, cfg.scan, [0] * n, each_other=each_other)
        poses = np.zeros((n, 3))
        poses[:, :2] = self.atlas.places[0][0]
        #: The core fleet (one vectorised step per tick for all N).
        self.sim = FleetSimulator(cfg.base, poses, [0] * n, self.world)
        self.now = 0.0
        self.dt = 1.0 / cfg.publish_rate
        self.ticks = cfg.ticks_per_step
        self.v_max, self.w_max = cfg.action_limits()
        self._all = np.arange(n)
        #: ``(N, 2)`` goals, ``(N,)`` tiles, steps taken, distances to goal (true pose).
        self.goals = np.zeros((n, 2))
        self.tiles = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.distance = np.zeros(n)
        self.last_action = np.zeros((n, 2))
        self.true_pose = poses.copy()
        self.pose = poses.copy()
        self.twist = np.zeros((n, 2))
        self.size = observation_size(cfg.observation)

    def clip(self, actions: ArrayLike) -> np.ndarray:
        """Return ``(N, 2)`` actions clipped to the box ``|v| <= v_max``, ``|w| <= w_max``."""
        a = np.asarray(actions, dtype=float).reshape(self.count, 2)
        a = np.nan_to_num(a, nan=0.0)
        return np.clip(a, [-self.v_max, -self.w_max], [self.v_max, self.w_max])

    def begin(self, robots: ArrayLike, episodes: list) -> None:
        """
        Start new episodes for some robots: placed at rest at the start, noise reseeded.

        :param robots: robot indices.
        :param episodes: one :class:`Episode` per robot listed.
        """
        sel = np.asarray(robots, dtype=np.int64).reshape(-1)
        if not sel.size:
            return
        starts = np.stack([e.start for e in episodes])
        seeds = [e.seed for e in episodes]
        self.sim.reset(sel, starts)
        self.sim.forget_commands(sel)  # none of the last episode's, delayed or held
        self.sim.reseed(sel, seeds)
        self.world.reseed(sel, seeds)
        self.sim.set_commands(sel, np.zeros(sel.size), np.zeros(sel.size), self.now)
        for name in ('goals', 'tiles', 'steps', 'distance', 'last_action', 'true_pose', 'pose',
                     'twist'):
            setattr(self, name, getattr(self, name).copy())
        self.goals[sel] = np.stack([e.goal for e in episodes])
        self.tiles[sel] = [e.tile for e in episodes]
        self.steps[sel] = 0
        self.last_action[sel] = 0.0
        self.true_pose[sel] = starts
        self.pose[sel] = starts
        self.twist[sel] = 0.0
        self.distance[sel] = np.hypot(*(starts[:, :2] - self.goals[sel]).T)

    def observe(self, robots: Optional[ArrayLike] = None) -> np.ndarray:
        """
        Scan the robots (all by default) and return their ``(M, D)`` float32 observations.

        :param robots: robot indices.
        """
        sel = self._all if robots is None else np.asarray(robots, dtype=np.int64).reshape(-1)
        if self.world.scan_config is not None:
            ranges = self.world.scan(self.true_pose, None if robots is None else sel)
        else:
            ranges = np.zeros((sel.size, 0))
        return observe(self.cfg.observation, ranges,
                       goal_in_frame(self.pose[sel], self.goals[sel]), self.twist[sel],
                       self.last_action[sel])

    def advance(self, actions: ArrayLike, hold: Optional[np.ndarray] = None
                ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, Dict[str, np.ndarray]]:
        """
        Step every robot one environment step; return rewards, terminations, truncations, info.

        No observation yet: call :meth:`observe` after any :meth:`begin` of this step, so one
        scan serves every robot.

        :param actions: ``(N, 2)`` commands ``[v, omega]`` (clipped to the action box).
        :param hold: ``(N,)`` robots commanded to rest instead (done, or about to be reset).
        :returns: ``(reward, terminated, truncated, info)``, ``(N,)`` each; info has
            ``distance``, ``reached``, ``contact`` and ``off_map``.
        """
        a = self.clip(actions)
        if hold is not None:
            a = np.where(hold[:, None], 0.0, a)
        self.sim.set_commands(self._all, a[:, 0], a[:, 1], self.now)
        before = self.world.contact_ticks.copy()
        for _ in range(self.ticks):
            self.now += self.dt
            out = self.sim.step(self.now, self.dt)
        contact = self.world.contact_ticks > before
        self.true_pose = out.true_pose
        self.pose = out.pose
        self.twist = np.stack([out.v, out.omega], axis=1)
        self.last_action = a
        d = np.hypot(*(out.true_pose[:, :2] - self.goals).T)
        progress = self.distance - d
        self.distance = d
        self.steps = self.steps + 1
        task, rc = self.cfg.task, self.cfg.reward
        reached = d <= task.goal_tolerance
        off = self.atlas.off_map(self.tiles, out.true_pose[:, :2])
        hit = contact | off
        reward = (rc.progress * progress - rc.collision * hit
                  - rc.time_cost * self.cfg.step_seconds + rc.goal_bonus * reached)
        terminated = reached | off | (hit & task.terminate_on_contact)
        truncated = ~terminated & (self.steps >= self.cfg.max_steps)
        info = {'distance': d, 'reached': reached, 'contact': contact, 'off_map': off}
        return reward, terminated, truncated, info

    def map_poses(self) -> np.ndarray:
        """Return the ``(N, 3)`` true poses in each robot's own ``map`` frame."""
        return self.atlas.to_map(self.tiles, self.true_pose)

    def episode_goal_map(self) -> np.ndarray:
        """Return the ``(N, 2)`` goals in each robot's own ``map`` frame."""
        g = np.column_stack([self.goals, np.zeros(self.count)])
        return self.atlas.to_map(self.tiles, g)[:, :2]
