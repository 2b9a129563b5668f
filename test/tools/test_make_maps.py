"""tools/make_maps.py: the committed maps are the ones the script draws."""

import importlib.util
from pathlib import Path

from diffdrive_ros.world.mapfile import load_map
import numpy as np

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / 'tools' / 'make_maps.py'


def _script():
    spec = importlib.util.spec_from_file_location('make_maps', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_maps_are_the_drawn_maps(tmp_path: Path) -> None:
    """Running the script writes byte-identical files to maps/, and they load as drawn."""
    make_maps = _script()
    assert make_maps.main(['--out', str(tmp_path)]) == 0
    for name in ('room.yaml', 'room.pgm', 'warehouse.yaml', 'warehouse.pgm'):
        assert (tmp_path / name).read_bytes() == (REPO / 'maps' / name).read_bytes(), name
    room = load_map(REPO / 'maps' / 'room.yaml')
    np.testing.assert_array_equal(room.values, make_maps.room())
    warehouse = load_map(REPO / 'maps' / 'warehouse.yaml')
    np.testing.assert_array_equal(warehouse.values, make_maps.warehouse())
    assert set(np.unique(warehouse.values)) == {-1, 0, 100}


def test_room_interior_is_the_closed_form_box() -> None:
    """The room's free cells are exactly [-2.45, 2.45] x [-1.95, 1.95] in map."""
    room = load_map(REPO / 'maps' / 'room.yaml')
    free = np.argwhere(room.values == 0)
    lo = room.to_map(free.min(axis=0)[::-1].astype(float))
    hi = room.to_map(free.max(axis=0)[::-1].astype(float) + 1.0)
    np.testing.assert_allclose([lo, hi], [[-2.45, -1.95], [2.45, 1.95]], atol=1e-12)


def test_hall_holds_1000_robots_on_4_m_circles_clear_of_everything(tmp_path: Path) -> None:
    """
    The hall (issue 28's big map): 160 m x 100 m, and 1000 free places 4 m apart.

    The node places 1000 robots there 4 m apart (its own free places), and the bench's circle
    from each (0.75 m radius, turning left from yaw 0) keeps the body clear of every wall and
    shelf. Failed before: the script drew no hall.
    """
    from diffdrive_ros.core.fleet import grid_poses
    from diffdrive_ros.core.grid import clearance
    from diffdrive_ros.core.world import World

    make_maps = _script()
    assert make_maps.main(['--hall', '--out', str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ['hall.pgm', 'hall.yaml']
    hall = load_map(tmp_path / 'hall.yaml')
    np.testing.assert_array_equal(hall.values, make_maps.hall())
    assert (hall.width * hall.resolution, hall.height * hall.resolution) == (160.0, 100.0)
    assert hall.resolution == 0.05 and set(np.unique(hall.values)) == {0, 100}
    world = World(hall, 0.27, 1000)
    poses = world.place(grid_poses(1000, 4.0), 4.0, 0.6)
    assert world.start_pitch == 4.0 and world.start_problems(poses) == []
    t = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    circle = np.stack([0.75 * np.sin(t), 0.75 * (1.0 - np.cos(t))], axis=-1)
    path = (poses[:, None, :2] + circle[None]).reshape(-1, 2)
    assert clearance(hall, path, np.full(len(path), 0.27)).min() > 0.1
    assert hall.occupied.mean() > 0.05  # the shelves are there
