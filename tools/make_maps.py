"""
Draw the project's own maps into ``maps/`` as map_server YAML + PGM (trinary, map_saver style).

- ``room``: a 5 m x 4 m room at 0.05 m, walls one cell thick on the border, origin at
  ``(-2.5, -2.0)`` so the room's centre is ``map``'s origin. Its free interior is exactly
  ``[-2.45, 2.45] x [-1.95, 1.95]``: from the centre a beam at angle ``a`` meets a wall at
  ``min(2.45 / |cos a|, 1.95 / |sin a|)``, the closed forms the tests check.
- ``warehouse``: 30 m x 20 m at 0.05 m with 0.5 m of unknown around the outer walls, four
  bands of racks (1 m deep) split by a cross aisle, 2.5 m aisles between them, and a few
  pillars: the demo's world.
- ``hall`` (``--hall``, not committed: a 6.4 MB PGM): 160 m x 100 m at 0.05 m, the big map of
  issue 28's bench (``bench/world.py`` draws it into a temporary folder). Outer walls 0.1 m
  thick, origin at ``(-2, -2)`` so that the 4 m lattice of
  :func:`diffdrive_ros.core.world.free_places` (anchored at ``map``'s origin) has its 40 x 25
  = 1000 points on free floor, and rows of shelves (1 m deep, 18 m long, 4 m cross aisles) in
  the bands between the lattice's rows: a robot placed on the lattice and driving a circle of
  radius 0.75 m (0.3 m/s, 0.4 rad/s, the bench's command) clears every shelf and wall, and
  every other such robot.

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


HALL_ORIGIN = (-2.0, -2.0, 0.0)
#: The hall's size, m, and the pitch of the lattice its shelves leave free.
HALL_SIZE = (160.0, 100.0)
HALL_PITCH = 4.0


def hall() -> np.ndarray:
    """Draw the hall: 3200 x 2000 cells (160 m x 100 m), walls, rows of shelves."""
    o = HALL_ORIGIN
    width, height = HALL_SIZE
    x0, y0 = o[0], o[1]
    x1, y1 = x0 + width, y0 + height
    values = np.zeros((int(round(height / RESOLUTION)), int(round(width / RESOLUTION))),
                      dtype=np.int8)
    for box in ((x0, y0, x1, y0 + 0.1), (x0, y1 - 0.1, x1, y1),
                (x0, y0, x0 + 0.1, y1), (x1 - 0.1, y0, x1, y1)):
        _fill(values, o, *box)  # outer walls, 0.1 m
    rows = int((y1 - 2.0) // HALL_PITCH)  # bands between lattice rows y = 4 j and 4 (j + 1)
    for j in range(rows):
        if j == rows // 2:  # a main aisle along the hall
            continue
        y = HALL_PITCH * j + 2.25  # 0.48 m clear of a circle's top and of the next row
        x = 2.0
        while x + 18.0 <= x1 - 2.0:
            _fill(values, o, x, y, x + 18.0, y + 1.0)
            x += 22.0
    return values


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Write ``room`` and ``warehouse`` (or, ``--hall``, the hall) as YAML + PGM; exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--out', default=str(Path(__file__).resolve().parents[1] / 'maps'),
                        help="directory for the maps (default: the repository's maps/)")
    parser.add_argument('--hall', action='store_true',
                        help='draw only the 160 m x 100 m hall (hall.yaml/.pgm, 6.4 MB)')
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.hall:
        save_map(out / 'hall.yaml', hall(), RESOLUTION, HALL_ORIGIN)
        print(f'wrote the hall map to {out}')
        return 0
    save_map(out / 'room.yaml', room(), RESOLUTION, ROOM_ORIGIN)
    save_map(out / 'warehouse.yaml', warehouse(), RESOLUTION, WAREHOUSE_ORIGIN)
    print(f'wrote room and warehouse maps to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
