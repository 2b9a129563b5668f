"""
The maps of the learning environments: random rooms and corridors, an atlas of many, free places.

Numpy only, no ROS. Three pieces:

- :func:`rooms_and_corridors`: a seeded generator of indoor maps (a walled rectangle, rooms
  carved at random, each joined to the next by an L-shaped corridor, a few boxes in the rooms),
  as a :class:`~diffdrive_ros.core.grid.Grid` with the values of a map_server trinary map.
- :class:`Atlas`: several maps laid side by side in ONE grid, each a *tile* far enough from the
  others (more than ``scan.range_max``) that no beam of a robot on one tile reaches another; so a
  single :class:`~diffdrive_ros.core.world.World` (``each_other=False``) and a single
  :class:`~diffdrive_ros.core.fleet.FleetSimulator` step robots on different maps in one call.
  A single map is its own atlas, unchanged (the node's map, in the node's ``map`` frame).
- :meth:`Atlas.sample`: a start and a goal in the known free space of a tile, from a
  ``numpy.random.Generator`` (the episode's seed), clear of the walls by a body's radius (the
  rule of :func:`~diffdrive_ros.core.world.free_places`).
"""

import math
from numbers import Integral, Real
from typing import Any, List, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import free_field, Grid
from diffdrive_ros.core.world import compose, invert
from diffdrive_ros.world.occupancy import MAX_CELLS
import numpy as np

FREE = 0
OCCUPIED = 100
#: The most rooms and the most boxes per room :func:`rooms_and_corridors` takes.
MAX_ROOMS = 1000
MAX_BOXES = 100
#: The most cells an atlas of several maps may have (about 9 bytes each once a world is built
#: on it): four of the largest map a node loads (:data:`~diffdrive_ros.world.occupancy.MAX_CELLS`).
ATLAS_MAX_CELLS = 4 * MAX_CELLS


def rooms_and_corridors(seed: int, width: float = 16.0, height: float = 12.0,
                        resolution: float = 0.05, rooms: Tuple[int, int] = (3, 6),
                        room_size: Tuple[float, float] = (2.5, 5.0), corridor: float = 1.2,
                        boxes: int = 2) -> Grid:
    """
    Return a random indoor map: rooms joined by corridors inside a walled rectangle.

    The same ``seed`` gives the same map. Rooms are axis-aligned rectangles of sides in
    ``room_size``, placed at random (they may overlap, which makes larger rooms); room k is
    joined to room k + 1 by an L-shaped corridor ``corridor`` wide, so every free cell is
    reachable from every other. Up to ``boxes`` square boxes (0.3 to 0.6 m) stand in each room,
    away from its centre and off the corridors (so a body narrower than ``corridor`` goes from
    any room to any other). The outer wall is one cell thick at least; the origin is
    ``(0, 0, 0)``.

    :param seed: the map's seed.
    :param width: the map's extent along x (m).
    :param height: the map's extent along y (m).
    :param resolution: the cell size (m).
    :param rooms: the number of rooms, ``[low, high]``.
    :param room_size: a room's side (m), ``[low, high]``.
    :param corridor: the corridors' width (m).
    :param boxes: the most boxes per room.
    :raises ValueError: if the rooms cannot fit the map, or on a size that is not a finite
        positive number, counts that are not integers ``low <= high``, or a map beyond
        :data:`~diffdrive_ros.world.occupancy.MAX_CELLS` (the node's largest).
    """
    for name, value in (('width', width), ('height', height), ('resolution', resolution),
                        ('corridor', corridor), ('room_size', room_size[0]),
                        ('room_size', room_size[1])):
        if isinstance(value, bool) or not isinstance(value, Real) \
                or not 0.0 < value < math.inf:
            raise ValueError(f'{name} = {value!r} is invalid: must be a finite number > 0 (m)')
    lo_rooms, hi_rooms = rooms
    for name, value, top in (('rooms', lo_rooms, hi_rooms), ('rooms', hi_rooms, MAX_ROOMS),
                             ('boxes', boxes, MAX_BOXES)):
        if isinstance(value, bool) or not isinstance(value, Integral) or not 0 <= value <= top:
            raise ValueError(f'{name} = {value!r} is invalid: must be an integer in [0, {top}]'
                             + (' (rooms: low <= high)' if name == 'rooms' else ''))
    if (width / resolution) * (height / resolution) > MAX_CELLS:
        raise ValueError(f'a {width:g} x {height:g} m map at {resolution:g} m is more than '
                         f'{MAX_CELLS} cells')
    rng = np.random.default_rng(seed)
    w, h = int(round(width / resolution)), int(round(height / resolution))
    lo, hi = (int(round(s / resolution)) for s in room_size)
    if lo < 2 or hi < lo or hi > min(w, h) - 4:
        raise ValueError(f'room_size {room_size!r} does not fit a {width:g} x {height:g} m map')
    values = np.full((h, w), OCCUPIED, dtype=np.int8)
    count = int(rng.integers(rooms[0], rooms[1] + 1))
    sizes = rng.integers(lo, hi + 1, size=(count, 2))
    x0 = rng.integers(2, w - 2 - sizes[:, 0] + 1)
    y0 = rng.integers(2, h - 2 - sizes[:, 1] + 1)
    centres = np.stack([x0 + sizes[:, 0] // 2, y0 + sizes[:, 1] // 2], axis=1)
    for (sx, sy), x, y in zip(sizes.tolist(), x0.tolist(), y0.tolist()):
        values[y:y + sy, x:x + sx] = FREE
    half = max(1, int(round(corridor / resolution / 2)))
    strips = []  # the corridors' rectangles, carved again over the boxes
    for (ax, ay), (bx, by) in zip(centres[:-1].tolist(), centres[1:].tolist()):
        if rng.random() < 0.5:  # along x first, or along y first
            corner = (bx, ay)
        else:
            corner = (ax, by)
        for (px, py), (qx, qy) in (((ax, ay), corner), (corner, (bx, by))):
            xa, xb = sorted((px, qx))
            ya, yb = sorted((py, qy))
            strip = (slice(max(1, ya - half), min(h - 1, yb + half + 1)),
                     slice(max(1, xa - half), min(w - 1, xb + half + 1)))
            values[strip] = FREE
            strips.append(strip)
    for (sx, sy), x, y in zip(sizes.tolist(), x0.tolist(), y0.tolist()):
        for _ in range(int(rng.integers(0, boxes + 1))):
            side = int(rng.integers(int(0.3 / resolution), int(0.6 / resolution) + 1))
            if sx < 3 * side or sy < 3 * side:
                continue
            bx = x + int(rng.integers(0, sx - side + 1))
            by = y + int(rng.integers(0, sy - side + 1))
            cx, cy = x + sx // 2, y + sy // 2
            if abs(bx + side / 2 - cx) < side and abs(by + side / 2 - cy) < side:
                continue  # the room's centre, where a corridor starts, stays free
            values[by:by + side, bx:bx + side] = OCCUPIED
    for strip in strips:  # a box never narrows a corridor (two of them could close one)
        values[strip] = FREE
    values[0, :] = values[-1, :] = OCCUPIED
    values[:, 0] = values[:, -1] = OCCUPIED
    return Grid(values, resolution)


def _clear_cells(grid: Grid, radius: float) -> np.ndarray:
    """
    Return the ``(K, 2)`` centres (grid units) of the known free cells a body fits on.

    As :func:`~diffdrive_ros.core.world.free_places`: the cell is known free and its free
    field to every blocked cell (occupied, unknown, off the map) is at least ``2 radius``
    (else ``radius`` plus a cell, for a tight map).
    """
    blocked = np.pad(grid.occupied | (grid.values < 0), 1, constant_values=True)
    field = free_field(blocked)[1:-1, 1:-1]
    for need in (2.0 * radius, radius + grid.resolution):
        clear = field >= max(need / grid.resolution, 1.0)
        if clear.any():
            break
    j, i = np.nonzero(clear)
    return np.stack([i + 0.5, j + 0.5], axis=1)


class Atlas:
    """
    Maps as tiles of one grid (see the module); robots on different tiles never meet.

    :param grids: the maps, all of one resolution and one occupancy rule.
    :param radius: the bodies' radius (m), for the free places.
    :param reach: the distance no beam or step may cross between tiles (m): the scan's
        ``range_max`` plus a margin.
    :raises ValueError: on no map, maps of different resolutions or occupancy rules, or an
        atlas beyond :data:`ATLAS_MAX_CELLS`.
    """

    def __init__(self, grids: Sequence[Grid], radius: float, reach: float) -> None:
        """Lay the maps out, the first at the atlas's origin if it is alone."""
        grids = list(grids)
        if not grids:
            raise ValueError('no map given: a list of map files, or a generator')
        res = {g.resolution for g in grids}
        if len(res) > 1:
            raise ValueError(f'maps of one environment must share a resolution, not '
                             f'{sorted(res)} (resample them, or use one per environment)')
        rules = {(g.occupied_at, g.unknown_occupied) for g in grids}
        if len(rules) > 1:
            raise ValueError(f'maps of one environment must share one occupancy rule, not '
                             f'(occupied_at, unknown_occupied) {sorted(rules)}')
        self.count = len(grids)
        first = grids[0]
        if self.count == 1:
            #: The grid every robot drives in (one map: that map, in its own frame).
            self.grid = first
            #: ``(M, 3)`` the pose of each map's ``map`` frame in the atlas.
            self.to_atlas = np.zeros((1, 3))
            placements = [np.zeros(2)]
        else:
            r = first.resolution
            gap = int(math.ceil(reach / r)) + 2
            pw = max(g.width for g in grids) + gap
            ph = max(g.height for g in grids) + gap
            cols = math.isqrt(self.count - 1) + 1
            rows = -(-self.count // cols)
            if rows * ph * cols * pw > ATLAS_MAX_CELLS:
                raise ValueError(
                    f'{self.count} maps make an atlas of {cols * pw} x {rows * ph} cells, more '
                    f'than {ATLAS_MAX_CELLS}: each tile is {pw} x {ph} cells with the gap of the '
                    f'reach {reach:g} m (scan.range_max); use fewer or smaller maps or a shorter '
                    'scan.range_max')
            values = np.zeros((rows * ph, cols * pw), dtype=np.int8)  # free, as off a map
            placements = []
            for k, g in enumerate(grids):
                ox, oy = (k % cols) * pw, (k // cols) * ph
                values[oy:oy + g.height, ox:ox + g.width] = g.values
                placements.append(np.array([ox * r, oy * r]))
            self.grid = Grid(values, r, occupied_at=first.occupied_at,
                             unknown_occupied=first.unknown_occupied)
            # map -> atlas: the map's cell (0, 0) corner (its origin) goes to the tile's corner
            self.to_atlas = np.stack([compose([p[0], p[1], 0.0], invert(g.origin))
                                      for p, g in zip(placements, grids)])
        cells = [_clear_cells(g, radius) for g in grids]
        #: Per tile, the ``(K, 2)`` free places, in the atlas frame.
        self.places: List[np.ndarray] = []
        #: ``(M, 2, 2)`` each tile's bounds ``[[x_lo, y_lo], [x_hi, y_hi]]`` in the atlas.
        self.bounds = np.zeros((self.count, 2, 2))
        for k, (g, c) in enumerate(zip(grids, cells)):
            if self.count == 1:
                xy = g.to_map(c) if c.size else np.zeros((0, 2))
                corners = g.to_map(np.array([[0.0, 0.0], [g.width, 0.0], [0.0, g.height],
                                             [g.width, g.height]]))
            else:
                xy = c * g.resolution + placements[k]
                corners = np.array([[0.0, 0.0], [g.width, g.height]]) * g.resolution \
                    + placements[k]
            if not xy.size:
                raise ValueError(f'map {k} has no free place for a body of radius {radius:g} m')
            self.places.append(xy)
            self.bounds[k] = [corners.min(axis=0), corners.max(axis=0)]

    def tile(self, k: Any) -> int:
        """
        Return the map index ``k`` (a reset's ``options['map']``), checked.

        :param k: an integer in ``[0, count)``.
        :raises ValueError: ``map = 5 is invalid: must be an integer in [0, 2)``.
        """
        if isinstance(k, bool) or not isinstance(k, Integral) or not 0 <= k < self.count:
            raise ValueError(f'map = {k!r} is invalid: must be an integer in [0, {self.count})')
        return int(k)

    def sample(self, rng: np.random.Generator, tile: Optional[int] = None,
               goal_distance: Tuple[float, float] = (1.0, math.inf), tries: int = 64
               ) -> Tuple[int, np.ndarray, np.ndarray]:
        """
        Draw an episode's map, start pose and goal from ``rng`` (reproducible from its seed).

        The tile is uniform over the maps (unless given); the start a uniform free place of it,
        its yaw uniform in ``[-pi, pi)``; the goal the first of ``tries`` free places drawn
        whose distance to the start is within ``goal_distance`` (if none is, the one nearest
        that range). Reachability is not checked (the generator's maps are connected).

        :param rng: the episode's generator.
        :param tile: the map, or ``None`` to draw one.
        :param goal_distance: ``(low, high)`` straight-line distance start -> goal (m).
        :param tries: goal candidates drawn.
        :returns: ``(tile, start (3,), goal (2,))`` in the atlas frame.
        :raises ValueError: on a ``tile`` that is not a map's index.
        """
        k = int(rng.integers(self.count)) if tile is None else self.tile(tile)
        places = self.places[k]
        start = places[int(rng.integers(len(places)))]
        yaw = float(rng.uniform(-math.pi, math.pi))
        cand = places[rng.integers(len(places), size=tries)]
        d = np.hypot(cand[:, 0] - start[0], cand[:, 1] - start[1])
        lo, hi = goal_distance
        miss = np.maximum(lo - d, 0.0) + np.maximum(d - hi, 0.0)
        goal = cand[int(np.argmin(miss))]  # the first in range (argmin takes the first 0)
        return k, np.array([start[0], start[1], yaw]), goal.copy()

    def off_map(self, tiles: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """
        Say which robots left their map's rectangle (beyond it, only free space is simulated).

        A map whose origin has a yaw is a rotated rectangle: it is checked in its cells (its
        :attr:`bounds`, axis-aligned, hold more than the map).

        :param tiles: ``(N,)`` each robot's tile.
        :param xy: ``(N, 2)`` their positions in the atlas.
        """
        if self.count == 1 and self.grid.origin[2] != 0.0:
            c = self.grid.to_cells(xy)
            return ((c[:, 0] < 0.0) | (c[:, 0] > self.grid.width) | (c[:, 1] < 0.0)
                    | (c[:, 1] > self.grid.height))
        b = self.bounds[0] if self.count == 1 else self.bounds[tiles]
        lo, hi = b[..., 0, :], b[..., 1, :]
        return ((xy[:, 0] < lo[..., 0]) | (xy[:, 0] > hi[..., 0]) | (xy[:, 1] < lo[..., 1])
                | (xy[:, 1] > hi[..., 1]))

    def to_map(self, tiles: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """
        Return atlas poses in their maps' ``map`` frames.

        :param tiles: ``(N,)`` each pose's tile.
        :param poses: ``(N, 3)`` poses in the atlas.
        """
        return compose(invert(self.to_atlas[tiles]), poses)
