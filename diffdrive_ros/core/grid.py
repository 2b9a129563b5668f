"""
The world as an occupancy grid: a numpy array, its placement in ``map``, and its free field.

Numpy only. The values are those of a ``nav_msgs/OccupancyGrid``: ``-1`` unknown, ``0..100``
occupancy in percent, stored row-major with row 0 at the *lowest* y (the grid's ``data``
order; ``diffdrive_ros.world`` flips the image rows as ``nav2_map_server``'s ``map_io`` does).

Placement follows map_server: ``origin = (x, y, yaw)`` is the pose in ``map`` of the lower-left
corner of cell ``(0, 0)``, and cell ``(i, j)`` (column i, row j) covers the square
``[i, i + 1) x [j, j + 1)`` in grid units (metres divided by ``resolution``) of the frame
rotated by ``yaw`` about that corner.

Which cells block (the ``occupied`` mask):

- a known value ``>= occupied_at`` (default 60: ``nav2_loopback_sim`` counts a cell as a return
  when its value is at least 60; map_server's trinary mode writes 0, 100 or -1, so any
  threshold in ``1..100`` gives the same mask for a trinary map);
- unknown cells (``-1``; any negative value counts as unknown) neither block nor return a
  beam, as in nav2_loopback_sim, unless ``unknown_occupied`` is set;
- everything outside the grid is free.

The *free field* is the lower bound, in whole cells, of the distance from any point of a cell
to any point of any occupied cell. Ray marching (RangeLibc's RM) steps by it; it is the
Euclidean distance transform of cell centres to the occupied mask dilated by one cell in the
8-neighbourhood (two unit squares ``(a, b)`` cells apart are
``sqrt(max(|a| - 1, 0)^2 + max(|b| - 1, 0)^2)`` apart, which is the centre distance to the
nearest cell of the dilated square), floored and capped at :data:`FIELD_CAP` cells, so it fits
a ``uint8``. Memory: one byte per cell each for ``values``, ``occupied`` and the field, plus a
transient of ``3 * width * height`` bytes (dilated mask, column distances) plus about
``16 * ROW_BLOCK * max(width, height)`` while the field is built.
"""

import math
from typing import Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

UNKNOWN = -1
OCCUPIED_AT = 60
FIELD_CAP = 64
ROW_BLOCK = 256


class Grid:
    """
    An occupancy grid placed in the ``map`` frame, immutable once built.

    :param values: cell values, shape ``(height, width)``, row 0 at the lowest y; ``-1``
        unknown, ``0..100`` occupancy (int8 as in ``nav_msgs/OccupancyGrid``).
    :param resolution: cell edge (m), > 0.
    :param origin: ``(x, y, yaw)`` of the lower-left corner of cell ``(0, 0)`` in ``map``.
    :param occupied_at: known values at or above this block and return beams.
    :param unknown_occupied: make unknown cells (-1) occupied too.
    :raises ValueError: on a value array that is not 2-D, a non-positive resolution or an
        origin that is not three finite numbers.
    """

    def __init__(self, values: ArrayLike, resolution: float,
                 origin: Sequence[float] = (0.0, 0.0, 0.0), *, occupied_at: int = OCCUPIED_AT,
                 unknown_occupied: bool = False) -> None:
        """Validate and store the grid; the free field is built on first use."""
        v = np.asarray(values)
        if v.ndim != 2 or v.size == 0:
            raise ValueError(f'grid values must be a non-empty 2-D array, not shape {v.shape}')
        if not (math.isfinite(resolution) and resolution > 0.0):
            raise ValueError(f'grid resolution must be > 0, not {resolution!r}')
        o = tuple(float(c) for c in origin)
        if len(o) != 3 or not all(math.isfinite(c) for c in o):
            raise ValueError(
                f'grid origin must be three finite numbers [x, y, yaw], not {origin!r}')
        self.values = np.ascontiguousarray(v, dtype=np.int8)
        self.values.flags.writeable = False
        self.resolution = float(resolution)
        self.origin: Tuple[float, float, float] = o  # type: ignore[assignment]
        self.occupied_at = int(occupied_at)
        self.unknown_occupied = bool(unknown_occupied)
        occ = self.values >= self.occupied_at
        if self.unknown_occupied:
            occ |= self.values < 0
        self.occupied = occ
        self.occupied.flags.writeable = False
        self._cos = math.cos(o[2])
        self._sin = math.sin(o[2])
        self._field: Optional[np.ndarray] = None

    @property
    def height(self) -> int:
        """Rows (cells along the grid's y)."""
        return self.values.shape[0]

    @property
    def width(self) -> int:
        """Columns (cells along the grid's x)."""
        return self.values.shape[1]

    def to_cells(self, xy: ArrayLike) -> np.ndarray:
        """
        Map-frame points to grid units (cells; the integer part is the cell index).

        :param xy: points ``(..., 2)`` in ``map`` (m).
        :returns: ``(..., 2)`` grid coordinates ``R(-yaw) (p - origin) / resolution``.
        """
        p = np.asarray(xy, dtype=float)
        dx = p[..., 0] - self.origin[0]
        dy = p[..., 1] - self.origin[1]
        u = (self._cos * dx + self._sin * dy) / self.resolution
        w = (-self._sin * dx + self._cos * dy) / self.resolution
        return np.stack([u, w], axis=-1)

    def to_map(self, cells: ArrayLike) -> np.ndarray:
        """
        Grid units back to map-frame points (the inverse of :meth:`to_cells`).

        :param cells: ``(..., 2)`` grid coordinates (cells).
        :returns: ``(..., 2)`` points in ``map`` (m).
        """
        c = np.asarray(cells, dtype=float) * self.resolution
        x = self.origin[0] + self._cos * c[..., 0] - self._sin * c[..., 1]
        y = self.origin[1] + self._sin * c[..., 0] + self._cos * c[..., 1]
        return np.stack([x, y], axis=-1)

    def to_grid_angle(self, theta: ArrayLike) -> np.ndarray:
        """
        Map-frame headings to the grid frame (minus the origin's yaw).

        :param theta: headings in ``map`` (rad).
        :returns: the same directions measured in the grid frame (rad).
        """
        return np.asarray(theta, dtype=float) - self.origin[2]

    def occupied_at_cells(self, i: ArrayLike, j: ArrayLike) -> np.ndarray:
        """
        Look up the occupied mask at integer cells; outside the grid is free.

        :param i: column indices.
        :param j: row indices (same shape).
        :returns: booleans of that shape.
        """
        i, j = np.broadcast_arrays(np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64))
        inside = (i >= 0) & (i < self.width) & (j >= 0) & (j < self.height)
        out = np.zeros(i.shape, dtype=bool)
        out[inside] = self.occupied[j[inside], i[inside]]
        return out

    def is_occupied(self, xy: ArrayLike) -> np.ndarray:
        """
        Whether map-frame points lie in an occupied cell.

        :param xy: points ``(..., 2)`` in ``map`` (m).
        :returns: booleans ``(...)``.
        """
        c = np.floor(self.to_cells(xy))
        return self.occupied_at_cells(c[..., 0], c[..., 1])

    @property
    def free_field(self) -> np.ndarray:
        """
        Return the free field (see the module), ``uint8``, ``(height, width)``, built once.

        :returns: for each cell a lower bound, in whole cells, of its distance to occupancy.
        """
        if self._field is None:
            self._field = free_field(self.occupied)
            self._field.flags.writeable = False
        return self._field

    def field_bytes(self) -> int:
        """
        Bytes this grid keeps: values, occupied mask and (once built) the free field.

        :returns: the byte count (3 bytes per cell with the field).
        """
        n = self.values.nbytes + self.occupied.nbytes
        return n + (self._field.nbytes if self._field is not None else 0)


def _dilate8(mask: np.ndarray) -> np.ndarray:
    out = mask.copy()
    out[1:, :] |= mask[:-1, :]
    out[:-1, :] |= mask[1:, :]
    rows = out.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def _column_distance(mask: np.ndarray, cap: int) -> np.ndarray:
    """Distance in cells, along each column, to the nearest True cell, capped at ``cap``."""
    h, w = mask.shape
    rows = np.arange(h, dtype=np.int32)[:, None]
    far = np.int32(h + cap + 1)
    out = np.empty((h, w), dtype=np.int16)
    for c0 in range(0, w, ROW_BLOCK):  # column blocks bound the int32 transients
        m = mask[:, c0:c0 + ROW_BLOCK]
        last = np.where(m, rows, -far)
        np.maximum.accumulate(last, axis=0, out=last)
        nxt = np.where(m, rows, far + h)[::-1]
        nxt = np.minimum.accumulate(nxt, axis=0)[::-1]
        out[:, c0:c0 + ROW_BLOCK] = np.minimum(np.minimum(rows - last, nxt - rows), cap)
    return out


def free_field(occupied: np.ndarray, cap: int = FIELD_CAP) -> np.ndarray:
    """
    Build the free field of an occupied mask (the module says what it bounds).

    A separable exact Euclidean distance transform, capped: the column pass is exact, the row
    pass takes ``min_k k^2 + g(x + k)^2`` over ``|k| <= cap``, which is exact wherever the
    true distance is at most ``cap`` and at least ``cap`` elsewhere. Rows go in blocks of
    :data:`ROW_BLOCK` to bound the transient memory.

    :param occupied: boolean ``(height, width)`` mask.
    :param cap: the largest distance kept (cells), <= 126 (int16 arithmetic).
    :returns: ``uint8`` ``(height, width)``: ``floor`` of the distance, at most ``cap``.
    """
    if not 0 < cap <= 126:
        raise ValueError(f'cap must be in 1..126, not {cap}')
    dil = _dilate8(np.asarray(occupied, dtype=bool))
    g = _column_distance(dil, cap + 1)
    h, w = g.shape
    out = np.empty((h, w), dtype=np.uint8)
    big = np.int16((cap + 1) ** 2)  # (cap + 1)^2 + cap^2 < 2^15: int16 is enough
    for r0 in range(0, h, ROW_BLOCK):
        gb = g[r0:r0 + ROW_BLOCK]
        g2 = gb * gb
        d2 = np.minimum(g2, big)
        for k in range(1, min(cap, w - 1) + 1):
            k2 = np.int16(k * k)
            np.minimum(d2[:, k:], g2[:, :-k] + k2, out=d2[:, k:])
            np.minimum(d2[:, :-k], g2[:, k:] + k2, out=d2[:, :-k])
        d = np.floor(np.sqrt(d2.astype(np.float64)) + 1e-9)
        out[r0:r0 + ROW_BLOCK] = np.minimum(d, cap).astype(np.uint8)
    return out


def square_distance(px: np.ndarray, py: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """
    Euclidean distance from points to the unit squares ``[i, i + 1] x [j, j + 1]`` (cells).

    :param px: point x (cells), broadcastable with the others.
    :param py: point y (cells).
    :param i: square column.
    :param j: square row.
    :returns: the distances (0 inside or on a square).
    """
    dx = np.maximum(np.maximum(i - px, px - (i + 1)), 0.0)
    dy = np.maximum(np.maximum(j - py, py - (j + 1)), 0.0)
    return np.hypot(dx, dy)


#: Window cells :func:`clearance` looks at in one go, at most (about 40 bytes each at the peak).
CLEARANCE_CELLS = 1 << 20


def clearance(grid: Grid, xy: ArrayLike, radius: ArrayLike, reach: float = 1.0) -> np.ndarray:
    """
    Exact clearance of discs against the occupied cells: distance to the nearest minus radius.

    Occupied cells farther than ``radius + reach`` (m) are not looked at; a disc with none
    nearer gets ``+inf``. Negative values are overlaps (their depth, for a disc whose centre is
    outside every occupied cell).

    The discs are measured in groups of at most :data:`CLEARANCE_CELLS` window cells, so the
    memory does not grow with robots x window (a fine map's windows are large: at 1 mm, a
    0.27 m disc's is 2545^2 cells).

    :param grid: the grid.
    :param xy: disc centres ``(N, 2)`` in ``map`` (m).
    :param radius: disc radii (m), scalar or ``(N,)``.
    :param reach: how far beyond the radius to look (m).
    :returns: ``(N,)`` clearances (m).
    """
    c = np.atleast_2d(grid.to_cells(xy))
    n = c.shape[0]
    r = np.broadcast_to(np.asarray(radius, dtype=float), (n,)) / grid.resolution
    half = int(math.ceil(float(np.max(r, initial=0.0)) + reach / grid.resolution)) + 1
    group = max(1, CLEARANCE_CELLS // (2 * half + 1) ** 2)
    if n > group:
        return np.concatenate([_clearance_cells(grid, c[s:s + group], r[s:s + group], half)
                               for s in range(0, n, group)])
    return _clearance_cells(grid, c, r, half)


def _clearance_cells(grid: Grid, c: np.ndarray, r: np.ndarray, half: int) -> np.ndarray:
    """:func:`clearance` of ``(n, 2)`` centres and radii in cells, in a window of ``half``."""
    n = c.shape[0]
    k = np.arange(-half, half + 1)
    ci = np.floor(c[:, 0]).astype(np.int64)
    cj = np.floor(c[:, 1]).astype(np.int64)
    ii = ci[:, None, None] + k[None, None, :]
    jj = cj[:, None, None] + k[None, :, None]
    occ = grid.occupied_at_cells(ii, jj)
    d = square_distance(c[:, 0, None, None], c[:, 1, None, None], ii, jj)
    d = np.where(occ, d, np.inf).reshape(n, -1).min(axis=1)
    # a square outside the window is at least ``half`` cells from any point of the centre cell
    return np.where(d < half, d - r, np.inf) * grid.resolution
