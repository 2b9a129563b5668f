"""
Tests of ``demo --world``: start poses, the picture's geometry, and a short run of the demo.

The run is short (3 robots, 6 s recorded) and real: fleet_node with the warehouse map,
wander_node and record in their own processes, then the replay and the picture.
"""

import math
from pathlib import Path
import re
import subprocess
import sys
from types import SimpleNamespace
from typing import Any

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.grid import clearance, Grid
from diffdrive_ros.params.fleet import FLEET_PARAMS
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.replay.run import fleet_replay
from diffdrive_ros.tools import plot, world_demo
from diffdrive_ros.world.mapfile import load_map
from helpers import ros_env
import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest
from replay_helpers import NS, START_NS

DEMO = str(Path(sys.executable).parent / 'demo')


def _image(path: Path) -> np.ndarray:
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    return matplotlib.image.imread(str(path))


def test_start_poses_are_free_apart_and_the_same_every_run() -> None:
    """Eight poses in the hall: bodies clear of the racks by 0.5 m, centres 1.5 m apart."""
    grid = load_map(world_demo.default_map())
    poses = world_demo.start_poses(grid, 8)
    assert poses.shape == (8, 3)
    assert np.all(clearance(grid, poses[:, :2], world_demo.RADIUS) >= 0.5)
    gaps = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    assert np.all(gaps[~np.eye(8, dtype=bool)] >= 1.5)
    x0, y0, x1, y1 = world_demo.HALL
    assert np.all((poses[:, 0] >= x0) & (poses[:, 0] <= x1) & (poses[:, 1] >= y0)
                  & (poses[:, 1] <= y1))
    np.testing.assert_array_equal(world_demo.start_poses(grid, 8), poses)


def test_a_map_with_no_room_is_refused() -> None:
    """Too many robots for the room: a ValueError saying how many fit."""
    grid = load_map(Path(world_demo.default_map()).parent / 'room.yaml')
    with pytest.raises(ValueError, match=r'found room for \d+ of 12 robots'):
        world_demo.start_poses(grid, 12, bounds=(-2.0, -1.5, 2.0, 1.5))


def test_scan_points_are_the_returns_in_map() -> None:
    """Ranges 1, inf, 2 at angles 0, pi/2, pi from (1, 2) facing +y: (1, 3) and (1, 0)."""
    scan = SimpleNamespace(ranges=[1.0, math.inf, 2.0], angle_min=0.0,
                           angle_increment=math.pi / 2, range_min=0.05, range_max=12.0)
    pts = world_demo.scan_points(scan, np.array([1.0, 2.0, math.pi / 2]))
    np.testing.assert_allclose(pts, [[1.0, 3.0], [1.0, 0.0]], atol=1e-12)
    shifted = world_demo.scan_points(scan, np.array([1.0, 2.0, math.pi / 2]), (0.5, 0.0, 0.0))
    np.testing.assert_allclose(shifted, [[1.0, 3.5], [1.0, 0.5]], atol=1e-12)


@pytest.mark.slow
def test_the_picture_of_a_replayed_fleet(tmp_path: Path) -> None:
    """Two robots replayed with the map are drawn: map, paths, discs, scans, one PNG."""
    grid = load_map(world_demo.default_map())
    poses = world_demo.start_poses(grid, 2)
    layout = FixedLayout('geometry_msgs/msg/Twist')
    t = np.arange(0.0, 5.0, 0.1)
    log = START_NS + np.round(t * NS).astype(np.int64)
    with BagWriter(tmp_path / 'in') as writer:
        for name, w in (('r1', 0.3), ('r2', -0.3)):
            writer.add_topic(f'/{name}/cmd_vel', 'geometry_msgs/msg/Twist')
            writer.write_many(f'/{name}/cmd_vel', layout.encode_many(t.size, {
                'linear.x': np.full(t.size, 0.4), 'angular.z': np.full(t.size, w)}), log)
    values = {'robots': ['r1', 'r2'], 'initial_poses': poses.ravel().tolist()}
    fleet_replay(str(tmp_path / 'in'), str(tmp_path / 'out'),
                 params=resolve(FLEET_PARAMS, values), grid=grid, map_source='warehouse.yaml',
                 progress=False)
    run = world_demo.read_run(tmp_path / 'out', ['r1', 'r2'], truth='odom')
    np.testing.assert_allclose(run['r1']['path'][0], poses[0], atol=1e-9)
    assert run['r2']['scan'] is not None and len(run['r2']['scan'].ranges) == 360
    image = _image(world_demo.draw(grid, run, tmp_path / 'world.png', 'two robots'))
    assert image.shape[0] > 500 and image.shape[1] > 800
    assert float(np.std(image[..., :3])) > 0.05


def test_the_legend_is_readable_names_every_mark_and_covers_no_map() -> None:
    """
    The legends: 9 pt, under the axes, each robot and the start dot, disc and scan returns.

    Before, one 7 pt legend named the robots only, so the dots and points were unexplained.
    """
    grid = load_map(world_demo.default_map())
    poses = world_demo.start_poses(grid, 3)
    scan = SimpleNamespace(ranges=[1.0, float('inf'), 2.0], angle_min=0.0,
                           angle_increment=math.pi / 2, range_min=0.1, range_max=10.0)
    run = {f'r{k + 1}': {'path': pose + np.linspace(0.0, 1.0, 20)[:, None] * [1.0, 0.0, 0.0],
                         'scan': scan, 'scan_pose': pose} for k, pose in enumerate(poses)}
    fig = world_demo.figure(grid, run, 'three robots')
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        legends = [a for a in ax.get_children() if type(a).__name__ == 'Legend']
        texts = [t for legend in legends for t in legend.get_texts()]
        labels = ' | '.join(t.get_text() for t in texts)
        for word in ('r1', 'r2', 'r3', 'start', 'last pose', 'last scan', 'occupied'):
            assert word in labels, labels
        assert min(t.get_fontsize() for t in texts) >= 9
        for legend in legends:
            assert not legend.get_window_extent().overlaps(ax.get_window_extent())
    finally:
        plot.pyplot().close(fig)


def _legend_run(grid: Any, count: int, scan: bool = True) -> dict:
    """``count`` robots at the demo's start poses, each driven 1 m east, with a scan or none."""
    beams = SimpleNamespace(ranges=[1.0, float('inf'), 2.0], angle_min=0.0,
                            angle_increment=math.pi / 2, range_min=0.1, range_max=10.0)
    return {f'r{k + 1}': {'path': pose + np.linspace(0.0, 1.0, 20)[:, None] * [1.0, 0.0, 0.0],
                          'scan': beams if scan else None, 'scan_pose': pose}
            for k, pose in enumerate(world_demo.start_poses(grid, count))}


@pytest.mark.parametrize('count', [1, 12, 13, 40])
def test_both_legends_are_inside_the_picture_and_every_robot_looks_its_own(count: int) -> None:
    """
    1 to 40 robots: the two legends within the figure, apart; no two robots drawn alike.

    Before, from 11 robots (a second row of robots) the marks' legend was cut off the bottom,
    and robot k and robot k + 10 had the same colour and line.
    """
    grid = load_map(world_demo.default_map())
    fig = world_demo.figure(grid, _legend_run(grid, count), f'{count} robots')
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        boxes = [a.get_window_extent() for a in ax.get_children()
                 if type(a).__name__ == 'Legend']
        assert len(boxes) == 2
        page = fig.bbox
        for box in boxes:
            assert page.containsx(box.x0) and page.containsx(box.x1), (box, page)
            assert page.containsy(box.y0) and page.containsy(box.y1), (box, page)
            assert not box.overlaps(ax.get_window_extent())
        assert not boxes[0].overlaps(boxes[1])
        paths = [line for line in ax.get_lines() if line.get_label().startswith('r')]
        looks = {(matplotlib.colors.to_rgb(line.get_color()), line.get_linestyle())
                 for line in paths}
        assert len(paths) == count and len(looks) == count
    finally:
        plot.pyplot().close(fig)


def test_the_legend_names_only_the_marks_drawn() -> None:
    """No scan recorded: no 'last scan' in the legend; a map with no unknown cell: no 'unknown'."""
    grid = load_map(world_demo.default_map())
    known = Grid(np.where(grid.values < 0, 0, grid.values), grid.resolution, grid.origin)
    for g, scan, absent, present in ((grid, False, ['last scan'], ['unknown', 'occupied']),
                                     (known, True, ['unknown'], ['last scan', 'occupied'])):
        fig = world_demo.figure(g, _legend_run(g, 2, scan), 'two robots')
        try:
            labels = ' | '.join(t.get_text() for a in fig.axes[0].get_children()
                                if type(a).__name__ == 'Legend' for t in a.get_texts())
            assert all(word not in labels for word in absent), labels
            assert all(word in labels for word in present), labels
        finally:
            plot.pyplot().close(fig)


def test_the_contact_count_is_the_last_logged_total(tmp_path: Path) -> None:
    """The last 'contacts: k new, N in all' line of the node's log; no line: None."""
    log = tmp_path / 'fleet_node.log'
    log.write_text('[INFO] [1.0] [fleet_node]: contacts: 2 new, 2 in all; in contact now: r1\n'
                   '[INFO] [7.0] [fleet_node]: contacts: 3 new, 5 in all\n')
    assert world_demo.logged_contacts(log) == 5
    log.write_text('[INFO] [1.0] [fleet_node]: fleet_node ready\n')
    assert world_demo.logged_contacts(log) is None


@pytest.mark.slow
@pytest.mark.ros
def test_a_short_world_demo_runs_and_counts_contacts(tmp_path: Path) -> None:
    """Run demo --world 3 --duration 6: three processes exit 0, a picture, the contacts."""
    out = tmp_path / 'out'
    done = subprocess.run([DEMO, '--world', '3', '--duration', '6', '--out', str(out)],
                          capture_output=True, text=True, env=ros_env(), timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert 'exit codes: record 0, fleet_node 0, wander 0' in done.stdout
    assert re.search(r"contacts: \d+ \(fleet_node's count\)", done.stdout), done.stdout
    image = _image(out / 'world.png')
    assert image.shape[0] > 500
    with BagReader(out / 'bag') as bag:
        for name in ('r1', 'r2', 'r3'):
            assert bag.topics[f'/{name}/scan'].count > 20
            assert bag.topics[f'/{name}/cmd_vel'].count > 20
    moved = [line for line in done.stdout.splitlines() if line.endswith(' m driven')]
    assert len(moved) == 3 and all(float(line.split()[1]) > 0.5 for line in moved), moved


def test_bad_world_arguments_exit_2() -> None:
    """--world 0, and --world with --fleet: argparse's one line, exit 2."""
    for args in (['--world', '0'], ['--world', '3', '--fleet', '2']):
        done = subprocess.run([sys.executable, '-m', 'diffdrive_ros.tools.demo', *args],
                              capture_output=True, text=True, env=ros_env(), timeout=60)
        assert done.returncode == 2 and 'Traceback' not in done.stderr, done.stderr
