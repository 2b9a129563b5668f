"""
The vector environment of ``DiffDriveNav-v0``: N robots, N separate worlds, one core step.

A ``gymnasium.vector.VectorEnv`` over :class:`.batch.NavBatch` with ``each_other=False``: robot
i drives in a world of its own (it neither collides with nor sees the others), on one of the
config's maps, and every tick of all N robots is ONE call of
:meth:`~diffdrive_ros.core.fleet.FleetSimulator.step` (contacts and scans included), not N
environments in a loop. Sub-environment i is ``DiffDriveNav-v0`` reset with seed ``seed + i``:
it draws the same episodes from its own generator (:func:`.batch.draw_episode`), so its
observations, rewards and ends are those of the single environment (``test_vector.py``).

Autoreset is Gymnasium 1.x's default, ``AutoresetMode.NEXT_STEP``
(``metadata['autoreset_mode']``): the step after a sub-environment terminates or truncates
ignores its action and returns its new episode's first observation, reward 0, neither
terminated nor truncated. ``infos`` has ``distance``, ``reached``, ``contact`` and ``off_map``,
each with its ``_`` mask (as Gymnasium's vector infos). ``reset(options={'reset_mask': mask})``
resets only the sub-environments of the mask, as Gymnasium's own vector environments do.
"""

from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from diffdrive_ros.learn.batch import draw_episode, NavBatch, robot_count
from diffdrive_ros.learn.config import NavConfig
from diffdrive_ros.learn.nav import build, check_options, no_render, spaces_of
from diffdrive_ros.learn.optional import require
import numpy as np

gym = require('gymnasium')
vector = require('gymnasium.vector')
vector_utils = require('gymnasium.vector.utils')
seeding = require('gymnasium.utils.seeding')


class DiffDriveNavVector(vector.VectorEnv):
    """
    N sub-environments of ``DiffDriveNav-v0`` stepped as one (see the module).

    :param num_envs: N.
    :param config: a node's parameter file, or ``None`` for the defaults.
    :param nav: a :class:`.config.NavConfig` instead of ``config`` and the keywords.
    :param render_mode: ``None`` (no render mode is implemented).
    :param kwargs: :func:`.config.nav_config`'s keywords.
    """

    metadata: Dict[str, Any] = {'autoreset_mode': vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, config: Optional[str] = None, *,
                 nav: Optional[NavConfig] = None, render_mode: Optional[str] = None,
                 **kwargs: Any) -> None:
        """Build the N worlds; reset before stepping."""
        no_render(render_mode, 'DiffDriveNavVector')
        self.nav = build(config, nav, kwargs)
        self.num_envs = robot_count(num_envs, 'num_envs')
        self.batch = NavBatch(self.nav, self.num_envs, each_other=False)
        self.single_observation_space, self.single_action_space = spaces_of(self.nav)
        self.observation_space = vector_utils.batch_space(self.single_observation_space,
                                                          self.num_envs)
        self.action_space = vector_utils.batch_space(self.single_action_space, self.num_envs)
        self._rngs: List[Optional[np.random.Generator]] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)  # the last returned

    def _draw(self, robots: Sequence[int], tile: Optional[int] = None) -> None:
        """Draw and begin the next episode of each sub-environment listed, from its generator."""
        episodes = [draw_episode(self.batch.atlas, self.nav, self._rngs[i], tile)
                    for i in robots]
        self.batch.begin(list(robots), episodes)

    def reset(self, *, seed: Union[None, int, Sequence[Optional[int]]] = None,
              options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        """
        Reset every sub-environment (or those of ``options['reset_mask']``), i with ``seed + i``.

        :param seed: an int, one seed (or ``None``) per sub-environment, or ``None``: each
            generator goes on (a fresh random one the first time).
        :param options: ``{'map': k}`` to put the sub-environments reset on map k;
            ``{'reset_mask': mask}``, ``(N,)`` bool, to reset only those (Gymnasium's
            ``SyncVectorEnv`` option): the others keep their episode and their observation,
            and the infos' ``_`` masks are the mask.
        :raises ValueError: on seeds that are not N, a mask that is not ``(N,)`` bool with a
            True, or another option (``start`` and ``goal`` are the single environment's).
        """
        n = self.num_envs
        # a copy, not the caller's: wrappers read reset_mask after us
        options = check_options(options, ('map', 'reset_mask'), 'DiffDriveNavVector')
        mask = options.pop('reset_mask', None)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be ({n},) bool with a True, not "
                                 f'{mask.dtype} of shape {mask.shape}')
        robots = np.arange(n) if mask is None else np.flatnonzero(mask)
        if seed is None:
            seeds: List[Optional[int]] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f'{len(seeds)} seeds for {n} sub-environments')
        for i in robots.tolist():
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        if seed is not None and mask is None:
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        self._draw(robots.tolist(), options.get('map'))
        self._autoreset = self._autoreset.copy()
        self._autoreset[robots] = False
        if mask is None:
            self._obs = self.batch.observe()
        else:  # only those reset are scanned: the others' scan noise streams stay where they are
            self._obs = self._obs.copy()
            self._obs[robots] = self.batch.observe(robots)
        return self._obs.copy(), self._infos({'distance': self.batch.distance.copy()}, mask)

    def step(self, actions: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          Dict[str, Any]]:
        """
        Step every sub-environment: one vectorised core step per tick for all of them.

        :param actions: ``(N, 2)`` commands ``[v, omega]``.
        """
        again = np.flatnonzero(self._autoreset)
        reward, terminated, truncated, info = self.batch.advance(actions, hold=self._autoreset)
        if again.size:  # NEXT_STEP: these ignore their action and begin a new episode
            self._draw(again.tolist())
            reward[again] = 0.0
            terminated[again] = False
            truncated[again] = False
            info['distance'][again] = self.batch.distance[again]
            for key in ('reached', 'contact', 'off_map'):
                info[key][again] = False
        self._obs = self.batch.observe()
        self._autoreset = terminated | truncated
        return self._obs.copy(), reward, terminated, truncated, self._infos(info)

    @staticmethod
    def _infos(info: Dict[str, np.ndarray], mask: Optional[np.ndarray] = None
               ) -> Dict[str, Any]:
        out: Dict[str, Any] = {}
        every = mask
        for key, value in info.items():
            every = np.ones(value.shape[0], dtype=bool) if every is None else every
            out[key] = value
            out['_' + key] = every  # one mask for all: every sub-environment has each key
        return out
