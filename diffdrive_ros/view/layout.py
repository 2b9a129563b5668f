"""
The shipped Foxglove layout, ``foxglove/diffdrive.json``: the Foxglove ``rviz/diffdrive.rviz``.

:func:`layout` is the file's content (``test/view/test_layout.py`` holds the file equal to it as
JSON with an indent of 2, and rewrites it with ``DIFFDRIVE_WRITE_LAYOUT=1``), in the format that
Foxglove's and Lichtblick's "Import layout" read (``configById`` and a split tree):

- a 3D panel in ``odom`` with the map, every robot model (``robot_description``), the odom and
  ground-truth tracks (the view's ``odom_path`` and ``ground_truth_path``), the reference path
  and the scans, for the single base and for the ``make demo-fleet`` robots (``robot1`` ...);
- plots of v and omega (odom and ground truth), of the tracking error, and of the wheel speeds.
"""

from typing import Any, Dict, List, Sequence

#: The robots the layout names: the single base (namespace ``/``) and the fleet demo's twelve.
ROBOTS = ('',) + tuple(f'robot{k}' for k in range(1, 13))
COLORS = {'odom_path': '#f5a623', 'ground_truth_path': '#2ecc71', 'reference_path': '#9b59b6',
          'scan': '#e74c3c'}


def _topic(robot: str, name: str) -> str:
    return f'/{robot}/{name}' if robot else f'/{name}'


def _three_d(robots: Sequence[str]) -> Dict[str, Any]:
    topics: Dict[str, Any] = {'/map': {'visible': True, 'colorMode': 'map', 'alpha': 0.8}}
    for robot in robots:
        topics[_topic(robot, 'robot_description')] = {'visible': True}
        for name in ('odom_path', 'ground_truth_path', 'reference_path'):
            topics[_topic(robot, name)] = {'visible': True, 'type': 'line', 'lineWidth': 0.02,
                                           'gradient': [COLORS[name], COLORS[name]]}
        topics[_topic(robot, 'scan')] = {'visible': True, 'pointSize': 3,
                                         'colorMode': 'flat', 'flatColor': COLORS['scan']}
        topics[_topic(robot, 'odom')] = {'visible': False}
    return {
        'cameraState': {'distance': 8, 'perspective': False, 'phi': 0, 'thetaOffset': 90,
                        'target': [0, 0, 0], 'targetOffset': [0, 0, 0],
                        'targetOrientation': [0, 0, 0, 1], 'fovy': 45, 'near': 0.01,
                        'far': 5000},
        'followMode': 'follow-none',
        'followTf': 'odom',
        'scene': {'transforms': {'showLabel': False, 'axisScale': 0.3}},
        'transforms': {},
        'topics': topics,
        'layers': {'grid': {'visible': True, 'layerId': 'foxglove.Grid', 'frameId': 'odom',
                            'size': 10, 'divisions': 10, 'lineWidth': 1,
                            'color': '#248eff66', 'position': [0, 0, 0],
                            'rotation': [0, 0, 0]}},
        'publish': {'type': 'point'},
        'imageMode': {},
    }


def _plot(title: str, paths: List[Dict[str, str]]) -> Dict[str, Any]:
    return {
        'title': title,
        'paths': [{'value': p['value'], 'label': p['label'], 'enabled': True,
                   'timestampMethod': 'receiveTime'} for p in paths],
        'showXAxisLabels': True, 'showYAxisLabels': True, 'showLegend': True,
        'legendDisplay': 'floating', 'isSynced': True, 'xAxisVal': 'timestamp',
        'followingViewWidth': 30,
    }


def layout(robots: Sequence[str] = ROBOTS) -> Dict[str, Any]:
    """Return the layout as a dict (the JSON of ``foxglove/diffdrive.json``)."""
    configs = {
        '3D!diffdrive': _three_d(robots),
        'Plot!v': _plot('v (m/s)', [
            {'value': '/odom.twist.twist.linear.x', 'label': 'v odom'},
            {'value': '/ground_truth.twist.twist.linear.x', 'label': 'v true'}]),
        'Plot!omega': _plot('omega (rad/s)', [
            {'value': '/odom.twist.twist.angular.z', 'label': 'omega odom'},
            {'value': '/ground_truth.twist.twist.angular.z', 'label': 'omega true'},
            {'value': '/imu.angular_velocity.z', 'label': 'omega imu'}]),
        'Plot!tracking': _plot('tracking error (m, rad)', [
            {'value': '/tracking_error.vector.x', 'label': 'along-track'},
            {'value': '/tracking_error.vector.y', 'label': 'cross-track'},
            {'value': '/tracking_error.vector.z', 'label': 'heading'}]),
        'Plot!wheels': _plot('wheel speeds (rad/s)', [
            {'value': '/joint_states.velocity[0]', 'label': 'left'},
            {'value': '/joint_states.velocity[1]', 'label': 'right'}]),
    }
    plots = {'first': {'first': 'Plot!v', 'second': 'Plot!omega', 'direction': 'column'},
             'second': {'first': 'Plot!tracking', 'second': 'Plot!wheels',
                        'direction': 'column'},
             'direction': 'column'}
    return {
        'configById': configs,
        'globalVariables': {},
        'userNodes': {},
        'playbackConfig': {'speed': 1},
        'layout': {'first': '3D!diffdrive', 'second': plots, 'direction': 'row',
                   'splitPercentage': 60},
    }
