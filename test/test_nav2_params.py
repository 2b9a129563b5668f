"""
config/nav2_params.yaml: Nav2 Jazzy's defaults made to fit this base, held to the base's values.

The file is derived from navigation2 (branch jazzy) nav2_bringup/params/nav2_params.yaml; these
tests hold what docs/nav2.md says was changed: the limits of the velocity smoother and of the
MPPI controller are the base's (config/base.yaml, which nav2.launch.py gives the base), the
costmaps' robot_radius is footprint_radius, the frames are the base's with
``footprint_frame_id: base_footprint``, every topic but the costmaps' ``/scan`` is relative and
no node gets use_sim_time from the file (the launch argument decides).
"""

from pathlib import Path
from typing import Any, Dict, Iterator, Tuple

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def _flat(tree: Dict[str, Any], prefix: str = '') -> Dict[str, Any]:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f'{prefix}{key}.'))
        else:
            out[prefix + key] = value
    return out


@pytest.fixture(scope='module')
def nav2() -> Dict[str, Any]:
    """Return each node's ros__parameters of config/nav2_params.yaml, nested keys flattened."""
    tree = yaml.safe_load((REPO / 'config' / 'nav2_params.yaml').read_text())
    out = {}
    for node, body in tree.items():
        if 'ros__parameters' not in body:  # local_costmap: local_costmap: ros__parameters
            (node, body), = ((f'{node}/{k}', v) for k, v in body.items())
        out[node] = _flat(body['ros__parameters'])
    return out


@pytest.fixture(scope='module')
def base() -> Dict[str, Any]:
    """Return config/base.yaml's values over BASE_PARAMS' and WORLD_PARAMS' defaults."""
    from diffdrive_ros.params.base import BASE_PARAMS
    from diffdrive_ros.params.world import WORLD_PARAMS

    values = {s.name: s.default for s in BASE_PARAMS + WORLD_PARAMS}
    given = yaml.safe_load((REPO / 'config' / 'base.yaml').read_text())['/**']['ros__parameters']
    values.update(_flat(given))
    return values


def test_the_velocity_smoother_has_the_bases_limits(nav2: dict, base: dict) -> None:
    """The last stage before cmd_vel: its velocity and acceleration limits are the base's."""
    v, w = base['linear.x.max_velocity'], base['angular.z.max_velocity']
    a, b = base['linear.x.max_acceleration'], base['angular.z.max_acceleration']
    d, e = base['linear.x.max_deceleration'], base['angular.z.max_deceleration']
    smoother = nav2['velocity_smoother']
    assert smoother['max_velocity'] == [v, 0.0, w]
    assert smoother['min_velocity'] == [-v, 0.0, -w]
    assert smoother['max_accel'] == [a, 0.0, b]
    assert smoother['max_decel'] == [-d, 0.0, -e]


def test_the_controller_and_behaviours_stay_within_the_base(nav2: dict, base: dict) -> None:
    """The controller's vx_max, wz_max, ax_max, ax_min, az_max are the base's; the spin within."""
    mppi = {k.split('.', 1)[1]: v for k, v in nav2['controller_server'].items()
            if k.startswith('FollowPath.')}
    assert mppi['plugin'] == 'nav2_mppi_controller::MPPIController'
    assert mppi['motion_model'] == 'DiffDrive'
    assert mppi['vx_max'] == base['linear.x.max_velocity']
    assert -base['linear.x.max_velocity'] <= mppi['vx_min'] <= 0.0
    assert mppi['wz_max'] == base['angular.z.max_velocity']
    assert mppi['ax_max'] == base['linear.x.max_acceleration']
    assert mppi['ax_min'] == -base['linear.x.max_deceleration']
    assert mppi['az_max'] == base['angular.z.max_acceleration']
    behaviours = nav2['behavior_server']
    assert behaviours['max_rotational_vel'] <= base['angular.z.max_velocity']
    assert behaviours['rotational_acc_lim'] <= base['angular.z.max_acceleration']


def test_the_controllers_horizon_fits_in_the_local_costmap_and_the_pruned_path(
        nav2: dict) -> None:
    """
    At vx_max, MPPI's horizon (time_steps * model_dt) reaches no further than the local costmap.

    nav2_mppi_controller README.md, "Prediction Horizon, Costmap Sizing, and Offsets": the
    distance covered in the horizon at vx_max must fit in the costmap's half-width (else the
    robot is artificially limited by the costmap), and prune_distance is set in proportion to
    it (Nav2's defaults: 56 * 0.05 s * 0.5 m/s = 1.4 m, a 3 m costmap, prune_distance 1.7 m).
    Before: vx_max became the base's 1.0 m/s with Nav2's 3 m costmap and 1.7 m pruning, so
    the 2.8 m horizon ran off both.
    """
    mppi = {k.split('.', 1)[1]: v for k, v in nav2['controller_server'].items()
            if k.startswith('FollowPath.')}
    reach = mppi['time_steps'] * mppi['model_dt'] * mppi['vx_max']
    local = nav2['local_costmap/local_costmap']
    assert reach <= min(local['width'], local['height']) / 2.0
    assert mppi['prune_distance'] >= reach


def test_the_costmaps_footprint_is_the_bases(nav2: dict, base: dict) -> None:
    """robot_radius of both costmaps is footprint_radius (collisions and others' scans)."""
    for costmap in ('local_costmap/local_costmap', 'global_costmap/global_costmap'):
        assert nav2[costmap]['robot_radius'] == base['footprint_radius'], costmap
        assert nav2[costmap]['inflation_layer.inflation_radius'] > base['footprint_radius']


def test_the_frames_are_the_bases(nav2: dict, base: dict) -> None:
    """map, odom, base_footprint (AMCL, collision monitor) and base_link (costmaps, behaviours)."""
    footprint = 'base_footprint'  # what nav2.launch.py sets as footprint_frame_id
    assert nav2['amcl']['base_frame_id'] == footprint
    assert nav2['collision_monitor']['base_frame_id'] == footprint
    assert nav2['amcl']['odom_frame_id'] == base['odom_frame_id']
    assert nav2['collision_monitor']['odom_frame_id'] == base['odom_frame_id']
    assert nav2['amcl']['global_frame_id'] == 'map'
    for node in ('bt_navigator', 'behavior_server', 'local_costmap/local_costmap',
                 'global_costmap/global_costmap'):
        assert nav2[node]['robot_base_frame'] == base['base_frame_id'], node
    assert nav2['local_costmap/local_costmap']['global_frame'] == base['odom_frame_id']
    assert nav2['global_costmap/global_costmap']['global_frame'] == 'map'


def _strings(nav2: dict) -> Iterator[Tuple[str, str, str]]:
    for node, values in nav2.items():
        for key, value in values.items():
            if isinstance(value, str):
                yield node, key, value


def test_topics_are_relative_and_the_scan_is_ours(nav2: dict) -> None:
    """
    Every topic resolves in the robot's namespace; the laser is the base's ``scan``.

    But the costmaps' observation sources, which Jazzy resolves in the costmap's own namespace
    (navigation2 issue #5745): Nav2's ``/scan``, which nav2.launch.py remaps to ``<ns>/scan``
    (test_launch.py follows each to the base's scan).
    """
    costmaps = ('local_costmap/local_costmap', 'global_costmap/global_costmap')
    absolute = [(n, k, v) for n, k, v in _strings(nav2) if v.startswith('/')]
    assert absolute == [(c, 'obstacle_layer.scan.topic', '/scan') for c in costmaps]
    assert nav2['amcl']['scan_topic'] == 'scan'
    assert nav2['collision_monitor']['scan.topic'] == 'scan'
    assert nav2['bt_navigator']['odom_topic'] == 'odom'


def test_use_sim_time_is_left_to_the_launch(nav2: dict) -> None:
    """No node reads use_sim_time from the file (it would win over the launch argument)."""
    assert [n for n, values in nav2.items() if 'use_sim_time' in values] == []
