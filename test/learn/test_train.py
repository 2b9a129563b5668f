"""The cross-entropy method on a tiny stand-in vector env: it learns, reproducibly."""

from diffdrive_ros.learn.observation import goal_in_frame, ObservationConfig, observe
from diffdrive_ros.learn.policy import MlpPolicy
from diffdrive_ros.learn.train import (
    evaluate, layer_sizes, population_actions, train, TrainConfig)
import numpy as np

CFG = ObservationConfig(beams=2, goal_scale=2.0)
LOW, HIGH = np.array([-0.2, -1.5]), np.array([0.6, 1.5])


class PointGoals:
    """N unicycles on an empty plane driving to goals 1-2 m away (the vector API, no scans)."""

    def __init__(self, n: int, dt: float = 0.1, limit: int = 80) -> None:
        self.num_envs, self.dt, self.limit = n, dt, limit

    def _obs(self) -> np.ndarray:
        rel = goal_in_frame(self.pose, self.goal)
        return observe(CFG, np.full((self.num_envs, 4), 12.0), rel, self.twist)

    def reset(self, seed=None):
        self.rng = [np.random.default_rng(s) for s in seed]
        self.pose = np.zeros((self.num_envs, 3))
        self.pose[:, 2] = [r.uniform(-np.pi, np.pi) for r in self.rng]
        angle = np.array([r.uniform(-np.pi, np.pi) for r in self.rng])
        dist = np.array([r.uniform(1.0, 2.0) for r in self.rng])
        self.goal = np.stack([dist * np.cos(angle), dist * np.sin(angle)], axis=-1)
        self.twist = np.zeros((self.num_envs, 2))
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        a = np.clip(action, LOW, HIGH)
        before = np.hypot(*(self.goal - self.pose[:, :2]).T)
        x, y, th = self.pose.T
        self.pose = np.stack([x + a[:, 0] * np.cos(th) * self.dt,
                              y + a[:, 0] * np.sin(th) * self.dt, th + a[:, 1] * self.dt], -1)
        self.twist = a
        self.t += 1
        after = np.hypot(*(self.goal - self.pose[:, :2]).T)
        reached = after < 0.3
        reward = before - after + 5.0 * reached
        truncated = np.full(self.num_envs, self.t >= self.limit) & ~reached
        return self._obs(), reward, reached, truncated, {'is_success': reached}


def test_population_actions_equal_each_policy() -> None:
    sizes = layer_sizes(CFG, (5,))
    rng = np.random.default_rng(0)
    thetas = rng.normal(size=(3, MlpPolicy.parameter_count(sizes)))
    obs = rng.uniform(size=(3, 4, sizes[0]))
    got = population_actions(thetas, sizes, obs, LOW, HIGH)
    for p in range(3):
        want = MlpPolicy.from_vector(thetas[p], sizes, CFG, LOW, HIGH)(obs[p])
        np.testing.assert_allclose(got[p], want, rtol=0, atol=1e-12)


def test_cem_learns_and_is_reproducible() -> None:
    config = TrainConfig(generations=12, population=16, episodes=6, seed=3, max_steps=80)
    runs = [train(PointGoals, CFG, LOW, HIGH, config) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].mean, runs[1].mean)
    curve = runs[0].curve
    assert len(curve) == 12 and curve[-1].elite_return > curve[0].mean_return
    seeds = list(range(100, 140))
    zero = MlpPolicy.from_vector(np.zeros_like(runs[0].mean), layer_sizes(CFG, ()), CFG, LOW,
                                 HIGH)
    _, learned, _ = evaluate(PointGoals(40), runs[0].policy, seeds, 80)
    _, untrained, _ = evaluate(PointGoals(40), zero, seeds, 80)
    assert learned.mean() > untrained.mean() + 0.3, (learned.mean(), untrained.mean())
