"""
``nav_msgs/OccupancyGrid`` fields to a :class:`~diffdrive_ros.core.grid.Grid` and back.

ROS-free: a node passes the message's fields (``data``, ``info.width``, ``info.height``,
``info.resolution`` and the origin as ``x, y, yaw``, the yaw from
:func:`diffdrive_ros.core.geometry.quaternion_to_yaw`), so a map from a real map_server's
``map`` topic becomes the same grid as a map file would. A malformed message raises
:class:`OccupancyError` naming the field; the node warns and keeps its last good map.
"""

import math
from typing import Any, Optional, Sequence

from diffdrive_ros.core.grid import Grid, OCCUPIED_AT
import numpy as np

#: The largest map, in cells, from a file (its image's pixels) or a topic: 4096 x 4096, a
#: 205 m square at 0.05 m (``mapfile.MAX_CELLS`` is this one).
MAX_CELLS = 4096 * 4096
#: The finest cell edge a map may have (m). The collision and clearance windows of a body of
#: radius r span ``2 (r + 1 m) / resolution`` cells a side: 2543 at 1 mm for the 0.27 m base,
#: and ``1e-300`` (or ``5e-324``, whose inverse is inf) made ``base_node`` die in its start check.
MIN_RESOLUTION = 1e-3
#: The coarsest cell edge (m); the OccupancyGrid carries it as a float32.
MAX_RESOLUTION = 1e3
#: How far (in cells) the origin may be from the map frame's (0, 0): cell indices stay exact
#: integers and every cell edge is far above the float64 spacing of its coordinates.
MAX_ORIGIN_CELLS = 2 ** 31


def resolution_problem(resolution: float) -> Optional[str]:
    """
    Say what is wrong with a map's cell edge, or None when it is usable.

    :param resolution: the cell edge (m), of a map file or an OccupancyGrid.
    :returns: the problem (``'must be ...'``), or None.
    """
    if not (math.isfinite(resolution) and MIN_RESOLUTION <= resolution <= MAX_RESOLUTION):
        return (f'must be a cell edge in [{MIN_RESOLUTION:g}, {MAX_RESOLUTION:g}] m, '
                f'not {resolution!r}')
    return None


def origin_problem(origin: Sequence[float], resolution: float) -> Optional[str]:
    """
    Say what is wrong with a map's origin, or None when it is usable.

    :param origin: ``(x, y, yaw)``; the caller has checked that the three are finite.
    :param resolution: the (usable) cell edge (m).
    :returns: the problem (``'must be ...'``), or None.
    """
    reach = MAX_ORIGIN_CELLS * resolution
    if abs(origin[0]) > reach or abs(origin[1]) > reach:
        return (f'must lie within {MAX_ORIGIN_CELLS} cells ({reach:g} m at {resolution:g} m) '
                f'of the map frame, not at ({origin[0]!r}, {origin[1]!r})')
    return None


class OccupancyError(ValueError):
    """A received OccupancyGrid that cannot be used; the message names the field."""


def grid_from_occupancy(data: Any, width: int, height: int, resolution: float,
                        origin: Sequence[float], *, occupied_at: int = OCCUPIED_AT,
                        unknown_occupied: bool = False) -> Grid:
    """
    Build a grid from an OccupancyGrid's fields (row-major ``data``, row 0 at the lowest y).

    :param data: the ``data`` field: int8 values (a list, ``array('b')``, bytes or an array).
    :param width: ``info.width`` (cells).
    :param height: ``info.height`` (cells).
    :param resolution: ``info.resolution`` (m).
    :param origin: ``(x, y, yaw)`` of ``info.origin``.
    :param occupied_at: values at or above this block (see :mod:`diffdrive_ros.core.grid`).
    :param unknown_occupied: make unknown cells occupied.
    :returns: the grid.
    :raises OccupancyError: on an empty map, one of more than :data:`MAX_CELLS` cells,
        ``len(data) != width * height``, a resolution
        outside ``[MIN_RESOLUTION, MAX_RESOLUTION]`` or an origin that is not finite or lies
        beyond ``MAX_ORIGIN_CELLS`` cells.
    """
    if isinstance(data, (bytes, bytearray, memoryview)):
        values = np.frombuffer(data, dtype=np.int8)
    else:
        values = np.asarray(data).astype(np.int8, copy=False).reshape(-1)
    if width <= 0 or height <= 0:
        raise OccupancyError(f'OccupancyGrid info.width x info.height is {width} x {height}: '
                             'the map is empty')
    if width * height > MAX_CELLS:
        raise OccupancyError(f'OccupancyGrid info.width x info.height is {width} x {height}, '
                             f'beyond the limit of {MAX_CELLS} cells (occupancy.MAX_CELLS, '
                             'as for a map file)')
    if values.size != width * height:
        raise OccupancyError(f'OccupancyGrid data has {values.size} values, but info.width x '
                             f'info.height = {width} x {height} = {width * height}')
    if not (math.isfinite(resolution) and resolution > 0.0):
        raise OccupancyError(f'OccupancyGrid info.resolution must be > 0, not {resolution!r}')
    problem = resolution_problem(resolution)
    if problem is not None:
        raise OccupancyError(f'OccupancyGrid info.resolution {problem}')
    if len(origin) != 3 or not all(math.isfinite(float(c)) for c in origin):
        raise OccupancyError(f'OccupancyGrid info.origin must be finite, not {origin!r}')
    problem = origin_problem([float(c) for c in origin], resolution)
    if problem is not None:
        raise OccupancyError(f'OccupancyGrid info.origin {problem}')
    return Grid(values.reshape(height, width), resolution, origin, occupied_at=occupied_at,
                unknown_occupied=unknown_occupied)


def occupancy_data(grid: Grid) -> np.ndarray:
    """
    Return the ``data`` field of the OccupancyGrid that carries ``grid`` (row-major values).

    :param grid: the grid.
    :returns: flat ``int8`` values (``info.width = grid.width``, ``info.height = grid.height``).
    """
    return grid.values.reshape(-1)
