"""Tests of :mod:`diffdrive_ros.learn.observation`: layout, down-sampling, goal frame."""

import math

from diffdrive_ros.learn.observation import (downsample, goal_in_frame, observation_bounds,
                                             observation_size, ObservationConfig, observe)
import numpy as np
import pytest


def test_size_counts_every_part() -> None:
    """K beams, 3 for the goal, 2 for the twist, 2 more with the last action."""
    assert observation_size(ObservationConfig()) == 64 + 3 + 2
    assert observation_size(ObservationConfig(beams=8, last_action=True)) == 8 + 3 + 2 + 2


@pytest.mark.parametrize('field, value', [('beams', 0), ('beams', 2.5), ('beams', True),
                                          ('range_max', 0.0), ('range_max', math.inf),
                                          ('goal_scale', -1.0), ('goal_scale', math.nan)])
def test_bad_config_names_the_field(field: str, value: object) -> None:
    """A field out of range is refused with its name."""
    with pytest.raises(ValueError, match=field):
        ObservationConfig(**{field: value})


def test_goal_in_frame_closed_form() -> None:
    """A goal 1 m ahead of a robot facing +y is at (0, 1) in the map: ahead in its frame."""
    poses = np.array([[0.0, 0.0, math.pi / 2], [1.0, 1.0, 0.0], [2.0, -1.0, math.pi]])
    goals = np.array([[0.0, 1.0], [1.0, 3.0], [0.0, -2.0]])
    rel = goal_in_frame(poses, goals)
    np.testing.assert_allclose(rel, [[1.0, 0.0], [0.0, 2.0], [2.0, 1.0]], atol=1e-12)


def test_downsample_takes_the_minimum_of_each_sector() -> None:
    """Six beams into three sectors of two; no return reads range_max, -inf reads 0."""
    r = np.array([[1.0, 2.0, np.inf, np.nan, 30.0, -np.inf]])
    np.testing.assert_allclose(downsample(r, 3, 10.0), [[0.1, 1.0, 0.0]])


def test_downsample_uneven_and_fewer_beams() -> None:
    """Sectors of floor(j B / K) cover every beam once; fewer beams than sectors repeat."""
    r = np.arange(1.0, 11.0)[None, :]  # 10 beams into 4 sectors: starts 0, 2, 5, 7
    np.testing.assert_allclose(downsample(r, 4, 100.0), [[0.01, 0.03, 0.06, 0.08]])
    np.testing.assert_allclose(downsample(np.array([[1.0, 2.0]]), 4, 10.0),
                               [[0.1, 0.1, 0.2, 0.2]])


def test_observe_layout_and_bounds() -> None:
    """Each part lands where the module says, float32, within :func:`observation_bounds`."""
    cfg = ObservationConfig(beams=4, range_max=5.0, goal_scale=2.0, last_action=True)
    ranges = np.array([[1.0, np.inf, 2.5, 6.0], [0.5, 0.5, 0.5, 0.5]])
    obs = observe(cfg, ranges, [[3.0, 4.0], [0.0, 0.0]], [[0.2, -0.1], [0.0, 0.3]],
                  [[0.5, 0.5], [-0.5, 0.0]])
    assert obs.dtype == np.float32 and obs.shape == (2, observation_size(cfg))
    np.testing.assert_allclose(obs[0], [0.2, 1.0, 0.5, 1.0, 2.5, 0.6, 0.8, 0.2, -0.1, 0.5, 0.5],
                               rtol=1e-6)
    np.testing.assert_allclose(obs[1, 4:7], [0.0, 1.0, 0.0])  # at the goal: bearing 0
    low, high = observation_bounds(cfg)
    assert np.all((obs >= low) & (obs <= high))


def test_last_action_defaults_to_zero_and_is_left_out_unless_asked() -> None:
    """Without last_action the row ends with the twist; with it and None, zeros."""
    args = (np.ones((1, 3)), [[1.0, 0.0]], [[0.1, 0.2]])
    assert observe(ObservationConfig(beams=3), *args, [[9.0, 9.0]]).shape == (1, 8)
    obs = observe(ObservationConfig(beams=3, last_action=True), *args)
    np.testing.assert_array_equal(obs[0, -2:], [0.0, 0.0])


def test_row_counts_must_agree() -> None:
    """Scans, goals and twists of different N are refused in one line."""
    with pytest.raises(ValueError, match='as many'):
        observe(ObservationConfig(beams=2), np.ones((2, 2)), [[1.0, 0.0]], [[0.0, 0.0]])
