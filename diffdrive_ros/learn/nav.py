"""
``DiffDriveNav-v0``: one differential-drive robot driving to a goal in a map (Gymnasium).

The robot is the node's base (:func:`.config.nav_config` reads the same parameter file), stepped
by the core as ``base_node`` steps it: the environment is :class:`.batch.NavBatch` of one robot.

- **Observation** (:mod:`.observation`): the scan down-sampled to K beams, the goal in the
  robot's frame (distance and bearing), the measured ``[v, omega]``, optionally the last action;
  a ``Box`` of :func:`.observation.observation_size` float32.
- **Action**: ``[v, omega]`` in a ``Box`` within the base's velocity limits
  (:meth:`.config.NavConfig.action_limits`), clipped to it; then the config's acceleration
  limits, deadbands, gains, wheel saturation, slip and noise apply inside the core, as in the
  node.
- **Reward** (:class:`.config.RewardConfig`): progress toward the goal, minus a collision
  penalty and a time cost, plus a goal bonus.
- **Episode** (:class:`.config.TaskConfig`): terminated at the goal (``goal_tolerance``), on
  contact (``terminate_on_contact``) or off the map; truncated at ``time_limit``.
- **Reset**: map, start and goal drawn in free space from the seed (:func:`.batch.draw_episode`);
  ``options={'map': k}`` picks map k, ``options={'start': ..., 'goal': ...}`` places them.

``info`` holds ``distance`` (m), ``reached``, ``contact``, ``off_map`` and, at reset, ``map``.
"""

from typing import Any, Dict, Optional, Tuple

from diffdrive_ros.learn.batch import draw_episode, Episode, NavBatch, placed_episode
from diffdrive_ros.learn.config import nav_config, NavConfig
from diffdrive_ros.learn.observation import observation_bounds
from diffdrive_ros.learn.optional import require
import numpy as np

gym = require('gymnasium')
spaces = require('gymnasium.spaces')


def spaces_of(nav: NavConfig) -> Tuple[Any, Any]:
    """
    Return the observation and action ``Box`` of one robot.

    :param nav: the configuration.
    """
    low, high = observation_bounds(nav.observation)
    v, w = nav.action_limits()
    return (spaces.Box(low, high, dtype=np.float32),
            spaces.Box(np.array([-v, -w], dtype=np.float32), np.array([v, w], dtype=np.float32),
                       dtype=np.float32))


def build(config: Optional[str], nav: Optional[NavConfig], kwargs: Dict[str, Any]) -> NavConfig:
    """
    Return ``nav``, or the :func:`.config.nav_config` of ``config`` and ``kwargs``.

    :param config: the parameter file.
    :param nav: a configuration already built (then ``config`` and ``kwargs`` must be empty).
    :param kwargs: :func:`.config.nav_config`'s keywords.
    :raises ValueError: if both are given.
    """
    if nav is not None:
        if config is not None or kwargs:
            raise ValueError('give nav, or config and its keywords, not both')
        return nav
    return nav_config(config, **kwargs)


def no_render(render_mode: Optional[str], name: str) -> None:
    """
    Refuse a render mode: the environments draw nothing (``metadata['render_modes']`` is empty).

    :param render_mode: Gymnasium's ``render_mode`` keyword (``None`` is taken).
    :param name: the environment, for the message.
    :raises ValueError: ``DiffDriveNav has no render mode ...`` for any other value.
    """
    if render_mode is not None:
        raise ValueError(f'{name} has no render mode (render_modes is empty), not '
                         f'{render_mode!r}: draw episodes from their poses and scans')


def check_options(options: Optional[Dict[str, Any]], allowed: Tuple[str, ...],
                  name: str) -> Dict[str, Any]:
    """
    Return a reset's ``options`` as a dict, every key one the environment takes.

    :param options: the options, or ``None``.
    :param allowed: the keys taken.
    :param name: the environment, for the message.
    :raises ValueError: naming the keys it does not take (``'maps'`` for ``'map'``, or
        ``'start'`` given to the vector environment).
    """
    options = dict(options or {})
    unknown = sorted(set(options) - set(allowed), key=str)
    if unknown:
        raise ValueError(f'{name}.reset does not take options {unknown!r}: only '
                         f'{list(allowed)!r}')
    return options


def episode_of(atlas: Any, nav: NavConfig, rng: np.random.Generator,
               options: Optional[Dict[str, Any]]) -> Episode:
    """
    Return the episode ``options`` ask for: drawn (:func:`.batch.draw_episode`), or placed.

    :param atlas: the maps.
    :param nav: the configuration.
    :param rng: the generator.
    :param options: ``map`` (an index), and ``start`` ``[x, y, yaw]`` with ``goal`` ``[x, y]``
        in that map's ``map`` frame (both or neither).
    :raises ValueError: on a start without a goal or the reverse, or another key.
    """
    options = check_options(options, ('map', 'start', 'goal'), 'DiffDriveNav')
    if ('start' in options) != ('goal' in options):
        raise ValueError("options 'start' and 'goal' go together")
    if 'start' in options:
        return placed_episode(atlas, rng, options.get('map'), options['start'], options['goal'])
    return draw_episode(atlas, nav, rng, options.get('map'))


class DiffDriveNav(gym.Env):
    """
    One robot to a goal in a map (see the module).

    :param config: a node's parameter file (``config/base.yaml``), or ``None`` for the defaults.
    :param nav: a :class:`.config.NavConfig` instead of ``config`` and the keywords.
    :param render_mode: ``None`` (no render mode is implemented: :func:`no_render`).
    :param kwargs: :func:`.config.nav_config`'s keywords (``overrides``, ``maps``, ``reward``,
        ``task``, ``observation``...).
    """

    metadata: Dict[str, Any] = {'render_modes': []}

    def __init__(self, config: Optional[str] = None, *, nav: Optional[NavConfig] = None,
                 render_mode: Optional[str] = None, **kwargs: Any) -> None:
        """Build the robot's world; reset before stepping."""
        no_render(render_mode, 'DiffDriveNav')
        self.nav = build(config, nav, kwargs)
        self.batch = NavBatch(self.nav, 1, each_other=False)
        self.observation_space, self.action_space = spaces_of(self.nav)

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        """
        Start an episode drawn from the seed (the environment's generator if ``None``).

        :param seed: the episode's seed.
        :param options: ``map`` (an index) to choose the map; ``start`` ``[x, y, yaw]`` and
            ``goal`` ``[x, y]`` (its ``map`` frame) to place them (:func:`episode_of`).
        """
        super().reset(seed=seed)
        episode = episode_of(self.batch.atlas, self.nav, self.np_random, options)
        self.batch.begin([0], [episode])
        obs = self.batch.observe()[0]
        return obs, {'distance': float(self.batch.distance[0]), 'map': episode.tile}

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """
        Command ``[v, omega]`` for :attr:`.config.NavConfig.ticks_per_step` core ticks.

        :param action: the command.
        """
        reward, terminated, truncated, info = self.batch.advance(
            np.asarray(action, dtype=float).reshape(1, 2))
        obs = self.batch.observe()[0]
        return (obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                {key: value[0].item() for key, value in info.items()})
