"""
``DiffDriveFleet``: N robots in ONE world that see and hit each other (a PettingZoo ParallelEnv).

:class:`.batch.NavBatch` with ``each_other=True``: the world of ``fleet_node``, where every scan
includes the other robots' discs (:meth:`~diffdrive_ros.core.world.World.scan`) and bodies stop at
contact with each other (:func:`~diffdrive_ros.core.contact.move_discs`). Each agent (named as
``fleet_node`` names its robots: ``robot1``, ``robot2``...) has its own goal, the observation,
action and reward of ``DiffDriveNav-v0``. An agent whose episode ends leaves ``agents``; its body
is commanded to rest (it stops within the base's deceleration limits) and stays, an obstacle to the
others. Starts are drawn clear of each other (their bodies and ``goal_tolerance`` apart), goals
too. Every agent is observed at the end of each step, all at once: the ``fleet_node`` that is this
environment's twin scans every robot together (``scan.stagger: false``; by default it staggers
them, each robot at its own phase of the period).
"""

import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

from diffdrive_ros.learn.batch import draw_episode, Episode, NavBatch, robot_count
from diffdrive_ros.learn.config import NavConfig
from diffdrive_ros.learn.nav import build, no_render, spaces_of
from diffdrive_ros.learn.optional import require
from diffdrive_ros.params.fleet import fleet_layout
import numpy as np

parallel = require('pettingzoo.utils.env')
seeding = require('gymnasium.utils.seeding')

#: Draws per robot before the starts and goals are declared too crowded for the map.
TRIES = 200


class DiffDriveFleet(parallel.ParallelEnv):
    """
    N robots, one map, each to its own goal (see the module).

    :param count: N (ignored if ``robots`` is given); ``None``: the ``robots`` of a
        ``fleet_node`` file (``node_name='fleet_node'``), else 3.
    :param config: a node's parameter file (``fleet_node``'s or ``base_node``'s), or ``None``.
    :param robots: the agents' names (default ``robot1`` .. ``robotN``), checked as
        ``fleet_node`` checks its ``robots``.
    :raises ValueError: on a count that is not an integer >= 1, or a name that is invalid or
        given twice.
    :param nav: a :class:`.config.NavConfig` instead of ``config`` and the keywords.
    :param render_mode: ``None`` (no render mode is implemented).
    :param kwargs: :func:`.config.nav_config`'s keywords.
    """

    metadata: Dict[str, Any] = {'name': 'diffdrive_fleet_v0', 'render_modes': []}

    def __init__(self, count: Optional[int] = None, config: Optional[str] = None, *,
                 robots: Optional[Sequence[str]] = None, nav: Optional[NavConfig] = None,
                 render_mode: Optional[str] = None, **kwargs: Any) -> None:
        """Build the shared world; reset before stepping."""
        no_render(render_mode, 'DiffDriveFleet')
        self.nav = build(config, nav, kwargs)
        if robots is None and count is None and 'robots' in self.nav.values:
            robots = self.nav.values['robots']  # a fleet_node file's robots, in its order
        if robots is None:
            robots = [f'robot{i + 1}' for i in range(3 if count is None else robot_count(count))]
        # fleet_node's checks of its robots: valid relative ROS names, at least one, none twice
        names, _ = fleet_layout({'robots': list(robots)})
        self.possible_agents: List[str] = names
        self.agents: List[str] = []
        self._index = {name: i for i, name in enumerate(names)}
        self.batch = NavBatch(self.nav, len(names), each_other=True)
        self._obs_space, self._act_space = spaces_of(self.nav)
        self._rng: Optional[np.random.Generator] = None
        self._alive = np.zeros(len(names), dtype=bool)

    def observation_space(self, agent: str) -> Any:
        """Return an agent's observation ``Box`` (the same object for every agent)."""
        return self._obs_space

    def action_space(self, agent: str) -> Any:
        """Return an agent's action ``Box`` (the same object for every agent)."""
        return self._act_space

    def _episodes(self, rng: np.random.Generator, tile: Optional[int]) -> List[Episode]:
        """Draw every robot's episode on one map, starts and goals clear of each other."""
        atlas, n = self.batch.atlas, len(self.possible_agents)
        tile = int(rng.integers(atlas.count)) if tile is None else atlas.tile(tile)
        apart = 2.0 * self.nav.footprint_radius + 0.05
        goal_apart = max(apart, 2.0 * self.nav.task.goal_tolerance)
        episodes: List[Episode] = []
        for i in range(n):
            for _ in range(TRIES):
                e = draw_episode(atlas, self.nav, rng, tile)
                if all(math.dist(e.start[:2], o.start[:2]) >= apart
                       and math.dist(e.goal, o.goal) >= goal_apart for o in episodes):
                    break
            else:
                raise ValueError(f'no room for {n} robots on map {tile}: robot {i + 1} found no '
                                 f'start {apart:g} m from the others in {TRIES} draws')
            episodes.append(e)
        return episodes

    def reset(self, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
              ) -> Tuple[Dict[str, np.ndarray], Dict[str, Dict[str, Any]]]:
        """
        Start an episode for every robot on one map drawn from the seed.

        :param seed: the episode's seed (``None``: the generator goes on).
        :param options: ``{'map': k}`` to choose the map.
        """
        options = options or {}  # PettingZoo's api test passes keys of its own: others ignored
        if seed is not None or self._rng is None:
            self._rng, _ = seeding.np_random(seed)
        n = len(self.possible_agents)
        self.batch.begin(range(n), self._episodes(self._rng, options.get('map')))
        self._alive = np.ones(n, dtype=bool)
        self.agents = list(self.possible_agents)
        obs = self.batch.observe()
        return ({a: obs[i] for i, a in enumerate(self.agents)},
                {a: {'distance': float(self.batch.distance[i])}
                 for i, a in enumerate(self.agents)})

    def step(self, actions: Dict[str, Any]) -> Tuple[Dict[str, np.ndarray], Dict[str, float],
                                                     Dict[str, bool], Dict[str, bool],
                                                     Dict[str, Dict[str, Any]]]:
        """
        Step every robot once; agents whose episode ends leave :attr:`agents`.

        :param actions: agent -> ``[v, omega]`` (a missing live agent rests; a done one's is
            ignored).
        :raises ValueError: on an action for a name that is no agent of the fleet.
        """
        a = np.zeros((len(self.possible_agents), 2))
        unknown = [name for name in actions if name not in self._index]
        if unknown:  # a misspelt agent would rest without a word
            raise ValueError(f'actions for {unknown[:5]!r}, not agents of this fleet '
                             f'(possible_agents: {self.possible_agents[:5]!r}...)')
        for name, action in actions.items():
            a[self._index[name]] = np.asarray(action, dtype=float).reshape(2)
        reward, terminated, truncated, info = self.batch.advance(a, hold=~self._alive)
        obs = self.batch.observe()
        live = [(i, name) for i, name in enumerate(self.possible_agents) if self._alive[i]]
        out = ({name: obs[i] for i, name in live},
               {name: float(reward[i]) for i, name in live},
               {name: bool(terminated[i]) for i, name in live},
               {name: bool(truncated[i]) for i, name in live},
               {name: {key: value[i].item() for key, value in info.items()} for i, name in live})
        self._alive = self._alive & ~(terminated | truncated)
        self.agents = [name for i, name in live if self._alive[i]]
        return out
