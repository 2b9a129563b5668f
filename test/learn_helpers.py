"""Paths the learning environments' tests share: the room map and base.yaml."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOM = str(REPO / 'maps' / 'room.yaml')
WAREHOUSE = str(REPO / 'maps' / 'warehouse.yaml')
BASE = str(REPO / 'config' / 'base.yaml')


def places_connected(grid, radius: float) -> bool:
    """Say whether a body of ``radius`` can drive between every two of the atlas's places."""
    import numpy as np
    from diffdrive_ros.core.grid import free_field
    from diffdrive_ros.learn.maps import _clear_cells
    blocked = np.pad(grid.occupied | (grid.values < 0), 1, constant_values=True)
    fits = free_field(blocked)[1:-1, 1:-1] >= radius / grid.resolution  # its centre can be there
    places = (_clear_cells(grid, radius) - 0.5).astype(int)  # (i, j) of the start/goal cells
    reach = np.zeros(fits.shape, dtype=bool)
    stack = [(places[0, 1], places[0, 0])]
    reach[stack[0]] = True
    while stack:  # flood fill from the first place
        y, x = stack.pop()
        for ny, nx in ((y + 1, x), (y - 1, x), (y, x + 1), (y, x - 1)):
            if fits[ny, nx] and not reach[ny, nx]:
                reach[ny, nx] = True
                stack.append((ny, nx))
    return bool(reach[places[:, 1], places[:, 0]].all())
