"""The trajectory_node table and its factories: shapes, trajectories, gains (no ROS)."""

import math

from diffdrive_ros.core.trajectories import Circle, FigureEight, Line, Sine, Waypoints
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.params.trajectory import (make_gains, make_trajectory, points_from_flat,
                                             TRAJECTORY_PARAMS)
import pytest


@pytest.mark.parametrize('values, name', [
    ({'trajectory': 'circle', 'circle.radius': -1.0}, 'circle.radius'),
    ({'trajectory': 'circle', 'circle.radius': 0.0}, 'circle.radius'),
    ({'trajectory': 'waypoints', 'waypoints.points': [0.0, 0.0]}, 'waypoints.points'),
    ({'trajectory': 'waypoints', 'waypoints.points': [0.0, 0.0, 1.0]}, 'waypoints.points'),
    ({'trajectory': 'waypoints', 'waypoints.points': [1.0, 1.0, 1.0, 1.0]},
     'waypoints.points'),
    ({'trajectory': 'waypoints', 'waypoints.points': [0.0, 0.0, 1.0, math.nan]},
     'waypoints.points'),
    ({'figure_eight.size': math.nan}, 'figure_eight.size'),
    ({'figure_eight.period': math.inf}, 'figure_eight.period'),
    ({'trajectory': 'line', 'line.speed': 0.0}, 'line.speed'),
    ({'offset': [0.0, math.inf, 0.0]}, 'offset'),
    ({'offset': [0.0, 0.0]}, 'offset'),
    ({'trajectory': 'spiral'}, 'trajectory'),
    ({'circle.direction': 'up'}, 'circle.direction'),
    ({'circle.radus': 1.0}, 'circle.radus'),
    ({'sine.amplitude': -0.1}, 'sine.amplitude'),
])
def test_bad_parameters_are_refused_by_name(values, name):
    """Bad shape parameters raise ParameterError naming the parameter."""
    with pytest.raises(ParameterError) as info:
        make_trajectory(resolve(TRAJECTORY_PARAMS, values))
    assert info.value.name == name
    assert name in str(info.value)


def test_bad_gains_and_waypoint_lists():
    """Negative gains are refused; a flat waypoint list needs x, y pairs."""
    with pytest.raises(ParameterError, match='gains.k_y'):
        make_gains(resolve(TRAJECTORY_PARAMS, {'gains.k_y': -1.0}))
    with pytest.raises(ParameterError, match='even'):
        points_from_flat([0.0, 1.0, 2.0])


def test_factory_builds_each_shape_from_defaults():
    """make_trajectory builds every shape from the defaults, placed by offset and start_delay."""
    kinds = {'line': Line, 'circle': Circle, 'figure_eight': FigureEight, 'sine': Sine,
             'waypoints': Waypoints}
    for kind, cls in kinds.items():
        traj = make_trajectory(resolve(TRAJECTORY_PARAMS, {
            'trajectory': kind, 'start_delay': 2.0, 'offset': [1.0, 2.0, 0.0]}), start_time=10.0)
        assert isinstance(traj.shape, cls)
        assert traj.start_time == 12.0
    traj = make_trajectory(resolve(TRAJECTORY_PARAMS, {'trajectory': 'line'}),
                           points=[[0.0, 0.0], [0.0, 2.0]])
    assert isinstance(traj.shape, Waypoints)  # a received Path replaces the shape
    names = [s.name for s in TRAJECTORY_PARAMS]
    assert len(names) == len(set(names))
