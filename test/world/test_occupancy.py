"""OccupancyGrid fields to a grid and back (diffdrive_ros.world.occupancy)."""

from array import array
import math

from diffdrive_ros.world.occupancy import grid_from_occupancy, occupancy_data, OccupancyError
import numpy as np
import pytest


def test_fields_to_grid_and_back() -> None:
    """Row-major data with row 0 at the lowest y; the same data comes back."""
    data = [0, 100, -1, 0, 0, 100]
    g = grid_from_occupancy(data, 3, 2, 0.1, (1.0, 2.0, math.pi / 2))
    assert g.values.tolist() == [[0, 100, -1], [0, 0, 100]]
    assert g.origin == (1.0, 2.0, math.pi / 2)
    assert occupancy_data(g).tolist() == data
    assert g.occupied.tolist() == [[False, True, False], [False, False, True]]


def test_message_data_types() -> None:
    """A list, rclpy's array('b'), bytes and a numpy array give the same grid."""
    values = [0, 100, -1, 50]
    for data in (values, array('b', values), bytes(np.array(values, np.int8)),
                 np.array(values, dtype=np.int8)):
        g = grid_from_occupancy(data, 2, 2, 0.05, (0.0, 0.0, 0.0), unknown_occupied=True)
        assert g.values.tolist() == [[0, 100], [-1, 50]]
        assert g.occupied.tolist() == [[False, True], [True, False]]


@pytest.mark.parametrize('args,problem', [
    (([0] * 5, 2, 3, 0.05, (0, 0, 0)), 'data has 5 values, but info.width x info.height'),
    (([], 0, 0, 0.05, (0, 0, 0)), 'the map is empty'),
    (([0] * 4, 2, 2, 0.0, (0, 0, 0)), 'info.resolution must be > 0'),
    (([0] * 4, 2, 2, 0.05, (0, math.inf, 0)), 'info.origin must be finite'),
])
def test_malformed_messages_are_refused(args, problem: str) -> None:
    """One line naming the field, so the node can warn and keep its last good map."""
    with pytest.raises(OccupancyError, match=problem):
        grid_from_occupancy(*args)
