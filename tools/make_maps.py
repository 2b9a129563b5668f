"""
Draw the project's own maps into ``maps/`` as map_server YAML + PGM (trinary, map_saver style).

- ``room``: a 5 m x 4 m room at 0.05 m, walls one cell thick on the border, origin at
  ``(-2.5, -2.0)`` so the room's centre is ``map``'s origin. Its free interior is exactly
  ``[-2.45, 2.45] x [-1.95, 1.95]``: from the centre a beam at angle ``a`` meets a wall at
  ``min(2.45 / |cos a|, 1.95 / |sin a|)``, the closed forms the tests check.
- ``warehouse``: 30 m x 20 m at 0.05 m with 0.5 m of unknown around the outer walls, four
  bands of racks (1 m deep) split by a cross aisle, 2.5 m aisles between them, and a few
  pillars: the demo's world.

Run ``python tools/make_maps.py`` (``--out DIR`` to write elsewhere); the maps are committed.
"""

import argparse
from pathlib import Path
import sys
from typing import Optional, Sequence

from diffdrive_ros.world.mapfile import save_map
import numpy as np

RESOLUTION = 0.05


def _fill(values: np.ndarray, origin: Sequence[float], x0: float, y0: float, x1: float,
          y1: float, value: int = 100) -> None:
    """Set the cells of the box ``[x0, x1] x [y0, y1]`` (m, map frame, yaw 0)."""
    i0 = int(round((x0 - origin[0]) / RESOLUTION))
    i1 = int(round((x1 - origin[0]) / RESOLUTION))
    j0 = int(round((y0 - origin[1]) / RESOLUTION))
    j1 = int(round((y1 - origin[1]) / RESOLUTION))
    values[j0:j1, i0:i1] = value


def room() -> np.ndarray:
    """Draw the room: 100 x 80 cells, a one-cell wall on the border, free inside."""
    values = np.zeros((80, 100), dtype=np.int8)
    values[0, :] = values[-1, :] = 100
    values[:, 0] = values[:, -1] = 100
    return values


ROOM_ORIGIN = (-2.5, -2.0, 0.0)
WAREHOUSE_ORIGIN = (-0.5, -0.5, 0.0)


def warehouse() -> np.ndarray:
    """Draw the warehouse: 620 x 420 cells (31 m x 21 m with the unknown margin)."""
    o = WAREHOUSE_ORIGIN
    values = np.full((420, 620), -1, dtype=np.int8)
    _fill(values, o, 0.0, 0.0, 30.0, 20.0, 0)  # the hall, free
    for x0, y0, x1, y1 in ((0.0, 0.0, 30.0, 0.1), (0.0, 19.9, 30.0, 20.0),
                           (0.0, 0.0, 0.1, 20.0), (29.9, 0.0, 30.0, 20.0)):
        _fill(values, o, x0, y0, x1, y1)  # outer walls, 0.1 m
    for y in (4.0, 7.5, 11.0, 14.5):  # rack bands, 1 m deep, a cross aisle at 13.5-16.5 m
        _fill(values, o, 3.0, y, 13.5, y + 1.0)
        _fill(values, o, 16.5, y, 27.0, y + 1.0)
    for x, y in ((15.0, 2.0), (15.0, 18.0), (7.0, 18.0), (23.0, 18.0)):  # pillars, 0.4 m
        _fill(values, o, x - 0.2, y - 0.2, x + 0.2, y + 0.2)
    return values


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Write ``room.yaml/.pgm`` and ``warehouse.yaml/.pgm``; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--out', default=str(Path(__file__).resolve().parents[1] / 'maps'),
                        help="directory for the maps (default: the repository's maps/)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_map(out / 'room.yaml', room(), RESOLUTION, ROOM_ORIGIN)
    save_map(out / 'warehouse.yaml', warehouse(), RESOLUTION, WAREHOUSE_ORIGIN)
    print(f'wrote room and warehouse maps to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
