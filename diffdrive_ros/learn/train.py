"""
Train a linear or small MLP policy with the cross-entropy method, numpy alone, on a vector env.

ROS-free. The cross-entropy method (CEM; de Boer, Kroese, Mannor and Rubinstein, *A Tutorial on
the Cross-Entropy Method*, 2005) keeps a Gaussian over the policy's parameter vector
(:meth:`~.policy.MlpPolicy.vector`): each generation draws ``population`` candidates, scores
each on the same ``episodes`` start/goal pairs (common random numbers: the candidates differ
by their parameters only), and refits the mean and the standard deviation to the ``elite``
best, with an extra noise that decays (Szita and Lorincz, 2006) so the search does not
collapse early.

One generation is **one** run of a vector environment of ``population x episodes`` robots:
candidate p drives robots ``p E .. (p + 1) E - 1``, and every candidate's actions come from one
batched ``einsum`` (:func:`population_actions`), not a Python loop over candidates. Only each
robot's first episode counts; the environment's autoreset (Gymnasium's next-step mode) is
masked. Everything is seeded from ``seed``: the same seed gives the same policy, bit for bit.

The environment is anything with the Gymnasium vector API (``num_envs``, ``reset(seed=...)``,
``step(actions)`` with an ``info`` dict of arrays): the package's vector env, or a test's
stand-in. Success is read from ``info[success_key]`` (``is_success``, Stable-Baselines3's
name) on the step that ends an episode.
"""

from dataclasses import dataclass, field
from typing import Any, Callable, List, Optional, Sequence, Tuple

from diffdrive_ros.learn.observation import observation_size, ObservationConfig
from diffdrive_ros.learn.policy import MlpPolicy
import numpy as np
from numpy.typing import ArrayLike

#: ``make_env(num_envs)`` -> a vector environment of that many robots.
MakeEnv = Callable[[int], Any]


@dataclass(frozen=True)
class TrainConfig:
    """
    The cross-entropy method's settings.

    :param hidden: the hidden layers' widths; ``()`` is a linear policy.
    :param generations: generations to run.
    :param population: candidates per generation.
    :param episodes: episodes each candidate is scored on (the same for all).
    :param elite: the share of candidates the distribution is refitted to, in (0, 1].
    :param init_std: the starting standard deviation of every parameter.
    :param extra_std: extra noise added to the refitted standard deviation at generation 0.
    :param extra_decay: generations over which the extra noise decays linearly to 0.
    :param max_steps: steps of one evaluation at most (the env's time limit ends them sooner).
    :param seed: the seed of everything (draws and the episodes' seeds).
    """

    hidden: Tuple[int, ...] = ()
    generations: int = 30
    population: int = 32
    episodes: int = 8
    elite: float = 0.2
    init_std: float = 0.5
    extra_std: float = 0.2
    extra_decay: int = 20
    max_steps: int = 1000
    seed: int = 0


@dataclass
class Generation:
    """
    What one generation scored.

    :param index: its number, from 0.
    :param mean_return: the population's mean return.
    :param elite_return: the elite's mean return.
    :param best_return: the best candidate's return.
    :param success: the share of the best candidate's episodes that reached the goal.
    """

    index: int
    mean_return: float
    elite_return: float
    best_return: float
    success: float


@dataclass
class TrainResult:
    """
    The outcome: the policy of the final mean, and the learning curve.

    :param policy: the trained policy (the distribution's mean).
    :param curve: one :class:`Generation` per generation.
    :param mean: the final mean parameter vector (to continue training elsewhere).
    """

    policy: MlpPolicy
    curve: List[Generation] = field(default_factory=list)
    mean: Optional[np.ndarray] = None


def layer_sizes(observation: ObservationConfig, hidden: Sequence[int]) -> List[int]:
    """
    Return ``[D, *hidden, 2]``.

    :param observation: the observation.
    :param hidden: the hidden widths.
    """
    return [observation_size(observation), *[int(h) for h in hidden], 2]


def population_actions(thetas: np.ndarray, sizes: Sequence[int], obs: np.ndarray,
                       low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """
    Return every candidate's actions on its own robots, in one batched pass.

    Candidate p's parameters ``thetas[p]`` (:meth:`MlpPolicy.from_vector`'s order) act on rows
    ``obs[p]``; the result equals ``MlpPolicy.from_vector(thetas[p], ...)(obs[p])`` to rounding.

    :param thetas: ``(P, n)`` parameter vectors.
    :param sizes: the layer widths.
    :param obs: ``(P, E, D)`` observations.
    :param low: ``(2,)`` lowest command.
    :param high: ``(2,)`` highest command.
    :returns: ``(P, E, 2)`` commands.
    """
    h = np.asarray(obs, dtype=float)
    p = thetas.shape[0]
    at = 0
    for a, b in zip(sizes[:-1], sizes[1:]):
        w = thetas[:, at:at + a * b].reshape(p, a, b)
        at += a * b
        bias = thetas[:, at:at + b].reshape(p, 1, b)
        at += b
        h = np.tanh(np.einsum('pei,pio->peo', h, w) + bias)
    return low + 0.5 * (h + 1.0) * (high - low)


def evaluate(env: Any, act: Callable[[np.ndarray], np.ndarray], seeds: Sequence[int],
             max_steps: int, success_key: str = 'is_success'
             ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Run each robot's first episode; return its return, success and length.

    :param env: a vector environment of ``len(seeds)`` robots.
    :param act: ``(N, D)`` observations -> ``(N, 2)`` commands.
    :param seeds: each robot's seed (its episode's start and goal).
    :param max_steps: the longest run; an episode still going then counts as it stands.
    :param success_key: the info key that says an ending episode reached its goal.
    :returns: ``(N,)`` returns, ``(N,)`` bool successes, ``(N,)`` lengths (steps).
    """
    obs, _ = env.reset(seed=[int(s) for s in seeds])
    n = len(seeds)
    returns = np.zeros(n)
    success = np.zeros(n, dtype=bool)
    lengths = np.zeros(n, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    for _ in range(int(max_steps)):
        obs, reward, terminated, truncated, info = env.step(act(obs))
        live = ~done
        returns[live] += np.asarray(reward, dtype=float)[live]
        lengths[live] += 1
        ending = live & (np.asarray(terminated) | np.asarray(truncated))
        if ending.any() and success_key in info:
            success[ending] = np.asarray(info[success_key], dtype=bool)[ending]
        done |= ending
        if done.all():
            break
    return returns, success, lengths


def train(make_env: MakeEnv, observation: ObservationConfig, action_low: ArrayLike,
          action_high: ArrayLike, config: TrainConfig = TrainConfig(),
          init: Optional[np.ndarray] = None, success_key: str = 'is_success',
          progress: Optional[Callable[[Generation], None]] = None) -> TrainResult:
    """
    Run the cross-entropy method (see the module) and return the policy of the final mean.

    :param make_env: builds a vector env of ``population x episodes`` robots (called once).
    :param observation: the observation the env gives (and the policy will take).
    :param action_low: ``[v, omega]`` lowest command.
    :param action_high: ``[v, omega]`` highest command.
    :param config: the method's settings.
    :param init: a starting mean (a policy trained before, e.g. in an easier map), or None
        for zeros.
    :param success_key: the info key of success.
    :param progress: called with each generation's scores.
    """
    cfg = config
    sizes = layer_sizes(observation, cfg.hidden)
    count = MlpPolicy.parameter_count(sizes)
    low = np.asarray(action_low, dtype=float)
    high = np.asarray(action_high, dtype=float)
    rng = np.random.default_rng(cfg.seed)
    mean = np.zeros(count) if init is None else np.array(init, dtype=float)
    if mean.shape != (count,):
        raise ValueError(f'init has {mean.size} parameters; layers {sizes} have {count}')
    std = np.full(count, float(cfg.init_std))
    pop, eps = int(cfg.population), int(cfg.episodes)
    n_elite = max(1, int(round(cfg.elite * pop)))
    env = make_env(pop * eps)
    curve: List[Generation] = []
    try:
        for g in range(int(cfg.generations)):
            thetas = mean + std * rng.standard_normal((pop, count))
            thetas[0] = mean  # the mean itself is always a candidate (elitism of the mean)
            episode_seeds = rng.integers(0, 2 ** 31 - 1, size=eps)
            seeds = np.tile(episode_seeds, pop)

            def act(obs: np.ndarray, thetas: np.ndarray = thetas) -> np.ndarray:
                per = np.asarray(obs).reshape(pop, eps, -1)
                return population_actions(thetas, sizes, per, low, high).reshape(pop * eps, 2)
            returns, success, _ = evaluate(env, act, seeds, cfg.max_steps, success_key)
            score = returns.reshape(pop, eps).mean(axis=1)
            order = np.argsort(-score, kind='stable')
            elite = thetas[order[:n_elite]]
            extra = cfg.extra_std * max(0.0, 1.0 - g / max(1, cfg.extra_decay))
            mean = elite.mean(axis=0)
            std = np.sqrt(elite.var(axis=0) + extra ** 2)
            best = int(order[0])
            gen = Generation(g, float(score.mean()), float(score[order[:n_elite]].mean()),
                             float(score[best]),
                             float(success.reshape(pop, eps)[best].mean()))
            curve.append(gen)
            if progress is not None:
                progress(gen)
    finally:
        close = getattr(env, 'close', None)
        if close is not None:
            close()
    policy = MlpPolicy.from_vector(mean, sizes, observation, low, high)
    return TrainResult(policy, curve, mean)


def success_rate(make_env: MakeEnv, act: Callable[[np.ndarray], np.ndarray],
                 seeds: Sequence[int], max_steps: int = 1000,
                 success_key: str = 'is_success') -> float:
    """
    Return the share of episodes (one per seed) a policy ends at its goal.

    :param make_env: builds a vector env of ``len(seeds)`` robots.
    :param act: the batched policy.
    :param seeds: the episodes' seeds (the same for every policy compared).
    :param max_steps: the longest run.
    :param success_key: the info key of success.
    """
    env = make_env(len(seeds))
    try:
        _, success, _ = evaluate(env, act, seeds, max_steps, success_key)
    finally:
        close = getattr(env, 'close', None)
        if close is not None:
            close()
    return float(success.mean())
