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
