"""Policies named by module path in the tests (test/ is on the path: ``policy_examples:NAME``)."""

import numpy as np

#: Not callable.
NOT_CALLABLE = 3


def slow_forward(obs: np.ndarray) -> np.ndarray:
    """Drive every robot at 0.1 m/s, straight."""
    return np.tile([0.1, 0.0], (np.shape(obs)[0], 1))


class Constant:
    """A class, which the loader refuses to instantiate."""


def _straight():
    from diffdrive_ros.learn.observation import ObservationConfig
    from diffdrive_ros.learn.policy import StraightToGoal

    return StraightToGoal(ObservationConfig(beams=16))


#: The straight-to-goal heuristic on 16 beams (it carries its observation).
straight = _straight()


def broken(obs: np.ndarray) -> np.ndarray:
    """Fail, always."""
    raise RuntimeError('broken on purpose\nsecond line')


def bad_observation(obs: np.ndarray) -> np.ndarray:
    """Stand still; its ``observation`` attribute is not an ObservationConfig."""
    return np.zeros((np.shape(obs)[0], 2))


bad_observation.observation = 'sixteen beams'
