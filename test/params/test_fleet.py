"""The fleet's robots and start poses: given poses win, none gives the automatic layout."""

from itertools import combinations
import math

from diffdrive_ros.core.fleet import grid_poses, row_poses
from diffdrive_ros.params.fleet import fleet_layout, FLEET_PARAMS
from diffdrive_ros.params.spec import ParameterError, spec_map
import numpy as np
import pytest

#: The circle round the URDF's 0.40 x 0.34 m footprint (chassis length, wheel to wheel).
FOOTPRINT_DIAMETER = math.hypot(0.40, 0.34)


@pytest.mark.parametrize('count', [1, 2, 3, 7, 50, 1000])
def test_robots_without_poses_stand_on_a_grid_apart_by_more_than_their_size(count: int) -> None:
    """No initial_poses: N distinct poses, neighbours layout_spacing apart, yaw 0."""
    names = [f'r{i}' for i in range(count)]
    robots, poses = fleet_layout({'robots': names})
    assert robots == names and poses.shape == (count, 3)
    assert np.all(poses[:, 2] == 0.0)
    spacing = spec_map(FLEET_PARAMS)['layout_spacing'].default
    assert spacing > FOOTPRINT_DIAMETER
    assert spec_map(FLEET_PARAMS)['layout_spacing'].low > FOOTPRINT_DIAMETER
    if count > 1:
        xy = poses[:, :2]
        if count <= 50:
            gaps = [math.dist(a, b) for a, b in combinations(xy.tolist(), 2)]
            assert min(gaps) == pytest.approx(spacing)
        cols = math.ceil(math.sqrt(count))
        assert np.ptp(xy[:, 1]) == pytest.approx((cols - 1) * spacing)  # square-ish, not a row
        assert np.ptp(xy[:, 0]) <= np.ptp(xy[:, 1])


def test_an_empty_list_is_the_automatic_layout_with_the_given_spacing() -> None:
    """initial_poses [] is the same as absent; layout_spacing scales the grid."""
    names = ['a', 'b', 'c', 'd']
    _, absent = fleet_layout({'robots': names})
    _, empty = fleet_layout({'robots': names, 'initial_poses': [], 'layout_spacing': 2.0})
    np.testing.assert_array_equal(empty, 2.0 * absent)
    np.testing.assert_array_equal(absent, grid_poses(4, 1.0))


def test_given_poses_win() -> None:
    """Poses that are given are used as given, whatever the spacing."""
    poses = [1.0, 2.0, 0.5, -1.0, 0.0, 0.0]
    _, got = fleet_layout({'robots': ['a', 'b'], 'initial_poses': poses, 'layout_spacing': 5.0})
    np.testing.assert_array_equal(got, np.reshape(poses, (2, 3)))


@pytest.mark.parametrize('values, words', [
    ({'robots': ['a', 'b'], 'initial_poses': [0.0, 0.0, 0.0]}, ['initial_poses', '6 for 2']),
    ({'robots': ['a'], 'initial_poses': [0.0, 1.0]}, ['3 for 1 robots, got 2']),
    ({'robots': ['a'], 'layout_spacing': 0.3}, ['layout_spacing', '[0.6, 1000]']),
])
def test_a_wrong_count_or_spacing_stays_an_error(values: dict, words: list) -> None:
    """A pose count that does not fit 3 per robot, or robots that would overlap: one line."""
    with pytest.raises(ParameterError) as err:
        fleet_layout(values)
    for word in words:
        assert word in str(err.value)


def test_the_grid_of_two_is_the_row() -> None:
    """Up to two robots the grid is the row along y."""
    np.testing.assert_array_equal(grid_poses(2, 1.5), row_poses(2, 1.5))
    assert grid_poses(0).shape == (0, 3)


def test_split_fleet_gives_contiguous_parts_that_differ_by_one_at_most() -> None:
    """One list over K processes: every robot once, in order, with its own pose; K checked."""
    from diffdrive_ros.params.fleet import split_fleet

    names = [f'r{i}' for i in range(7)]
    poses = np.arange(21.0).reshape(7, 3)
    parts = split_fleet(names, poses, 3)
    assert [p[0] for p in parts] == [names[:2], names[2:4], names[4:]]
    np.testing.assert_array_equal(np.vstack([p[1] for p in parts]), poses)
    assert split_fleet(names, poses, 1)[0][0] == names
    for workers in (0, 8):
        with pytest.raises(ParameterError, match='workers'):
            split_fleet(names, poses, workers)
