"""
Disc robots that stop at contact: with the occupied cells of a :class:`.grid.Grid` and each other.

Numpy only, vectorised over robots. A step proposes, for every robot, an end pose (from any of
:data:`.integrators.INTEGRATORS`); :func:`move_discs` keeps as much of it as leaves the body
clear. The centre is taken along the chord from the start to the proposed end (for one tick of
a diff drive the arc is within ``L^2 kappa / 8`` of its chord, below 0.25 mm for 2 cm at
curvature 5 m^-1; the end pose itself is the integrator's whenever the step is free).

- **Against the map**: the centre may not enter the open set of points closer than the radius
  to an occupied cell: per cell, the union of two rectangles (the cell grown by the radius
  along x, and along y) and four discs at its corners. The entry time into each piece is the
  slab or quadratic root; the first over all cells near the chord is where the body touches.
- **Against each other**: robots move on one clock ``s`` in ``[0, 1]``; for a pair, the
  relative centre ``(p_i - p_j) + s (d_i - d_j)`` may not enter the disc of radius
  ``r_i + r_j``. A robot stops at its first contact with the map or any robot; a pair that
  would still overlap after the others stopped goes back to its start poses (the fallback that
  makes "never any overlap" hold for any number of robots).
- Each stop is backed off by :data:`BACKOFF` along the motion, so the clearance after a stop is
  in ``[0, BACKOFF]``, exact to far better than 1 mm.
- **Turning in place and backing out stay free**: a piece counts as entered only if the chord
  runs inside it for more than :data:`TOLERANCE`, so touching, sliding along a wall and
  moving away are allowed; a body that already overlaps (placed there) may make any motion
  that does not deepen the overlap.

**Two engines, one answer.** Where numba imports, :func:`map_entry`'s loop over the cells near
each chord runs compiled, robot by robot (:mod:`.contact_jit`, the same arithmetic in the same
order, about 6x faster for 50 robots in the warehouse); otherwise, or with ``jit=False``, it is
the numpy code here, all robots and cells at once. :func:`warm_up` loads the kernel ahead of the
first step.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

from . import jit as _engine
from .geometry import wrap_angle
from .grid import Grid, square_distance

TOLERANCE = 1e-9
BACKOFF = 1e-6


@dataclass(frozen=True)
class Motion:
    """
    What :func:`move_discs` let the robots do.

    :param poses: ``(R, 3)`` poses reached: the proposed ends where free.
    :param fraction: ``(R,)`` share of each proposed step taken, in ``[0, 1]``.
    :param contact: ``(R,)`` True where a moving robot was stopped short.
    """

    poses: np.ndarray
    fraction: np.ndarray
    contact: np.ndarray


def _slab(a: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          eps: float) -> Tuple[np.ndarray, np.ndarray]:
    """Interval of ``s`` where ``a + s d`` is in the open interval ``(lo, hi)``."""
    flat = d == 0.0
    with np.errstate(divide='ignore', invalid='ignore'):
        t1 = (lo - a) / np.where(flat, 1.0, d)
        t2 = (hi - a) / np.where(flat, 1.0, d)
    inside = (a > lo + eps) & (a < hi - eps)
    s_in = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    s_out = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return s_in, s_out


def _circle(ax: np.ndarray, ay: np.ndarray, dx: np.ndarray, dy: np.ndarray,
            r: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Interval of ``s`` where ``|a + s d| < r`` (empty where the line misses the disc)."""
    qa = dx * dx + dy * dy
    qb = ax * dx + ay * dy
    qc = ax * ax + ay * ay - r * r
    disc = qb * qb - qa * qc
    ok = (disc > 0.0) & (qa > 0.0)
    root = np.sqrt(np.where(ok, disc, 0.0))
    qa_safe = np.where(qa > 0.0, qa, 1.0)
    s_in = np.where(ok, (-qb - root) / qa_safe, np.inf)
    s_out = np.where(ok, (-qb + root) / qa_safe, -np.inf)
    return s_in, s_out


def _first_entry(s_in: np.ndarray, s_out: np.ndarray, length: np.ndarray,
                 eps: float) -> np.ndarray:
    """Return the first ``s`` in ``[0, 1]`` inside a piece, if the chord is inside > eps."""
    a = np.maximum(s_in, 0.0)
    b = np.minimum(s_out, 1.0)
    with np.errstate(invalid='ignore'):  # an empty piece of a still pair: -inf * 0
        entered = (b - a) * length > eps
    return np.where(entered, a, np.inf)


def _far(grid: Grid, a: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """
    Say which discs cannot touch an occupied cell: the free field of the start cell exceeds reach.

    The free field bounds from below, in whole cells, the distance from any point of a cell to
    any occupied cell (:attr:`.grid.Grid.free_field`), so a centre starting in that cell and
    moving at most ``length`` stays farther than ``r`` from every occupied cell when the field
    exceeds ``r + length`` (plus one cell of margin). Starts outside the grid are not skipped.
    """
    ci = np.floor(a[:, 0]).astype(np.int64)
    cj = np.floor(a[:, 1]).astype(np.int64)
    inside = (ci >= 0) & (ci < grid.width) & (cj >= 0) & (cj < grid.height)
    field = np.zeros(a.shape[0])
    field[inside] = grid.free_field[cj[inside], ci[inside]]
    return inside & (field > reach + 1.0)


def edge_mask(occupied: np.ndarray) -> np.ndarray:
    """
    Return the occupied cells with a free 4-neighbour (cells outside the grid count as free).

    The distance from a point outside the occupied set to the set is its distance to these
    cells (the nearest point lies on the set's boundary, on an edge or a corner of such a
    cell), so :func:`map_entry` may test them alone: inside a thick obstacle most cells drop.

    :param occupied: boolean ``(height, width)`` mask.
    :returns: the boolean mask of the boundary cells.
    """
    occ = np.asarray(occupied, dtype=bool)
    pad = np.pad(occ, 1, constant_values=False)
    inner = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
    return occ & ~inner


def _cells(mask: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Look ``mask`` up at integer cells; outside the grid is False."""
    h, w = mask.shape
    i, j = np.broadcast_arrays(i, j)
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    out = np.zeros(i.shape, dtype=bool)
    out[inside] = mask[j[inside], i[inside]]
    return out


def warm_up() -> bool:
    """
    Load (or compile) the numba kernel of :func:`map_entry` now, not in the first contact's tick.

    :returns: whether the numba engine is available (``False``: numpy is used).
    """
    kernels = _engine.engine('contact_jit', None)
    if kernels is None:
        return False
    cells = np.ones((1, 2))
    mask = np.ones((2, 2), dtype=bool)
    kernels.map_entry(cells, cells, np.ones(1), np.ones(1), TOLERANCE, mask, mask, True)
    return True


def map_entry(grid: Grid, start: np.ndarray, end: np.ndarray, radius: np.ndarray,
              edges: Optional[np.ndarray] = None, jit: Optional[bool] = None) -> np.ndarray:
    """
    Return the share of each chord a disc can travel before it touches an occupied cell.

    A disc that already overlaps a cell at the start (deeper than :data:`TOLERANCE`) gets 0
    if the end is nearer to the cells than the start, else ``+inf`` (it may leave); so does a
    centre inside an occupied cell (``+inf``: it may move as it likes, as ever).

    :param grid: the grid.
    :param start: ``(R, 2)`` start centres in ``map`` (m).
    :param end: ``(R, 2)`` proposed end centres (m).
    :param radius: ``(R,)`` disc radii (m).
    :param edges: :func:`edge_mask` of ``grid.occupied``, to test the boundary cells only
        (the same contacts, far fewer cells); ``None``: every occupied cell.
    :param jit: the cells' loop compiled by numba (``True``, :mod:`.contact_jit`), numpy
        (``False``), or numba where it imports (``None``); the same contacts.
    :returns: ``(R,)`` the first contact ``s`` in ``[0, 1]``, or ``+inf`` for a free chord.
    """
    a = grid.to_cells(start)
    d = grid.to_cells(end) - a
    r = radius / grid.resolution
    eps = TOLERANCE / grid.resolution
    length = np.hypot(d[:, 0], d[:, 1])
    out = np.full(a.shape[0], np.inf)
    moving = np.flatnonzero(length > 0.0)
    if moving.size:
        moving = moving[~_far(grid, a[moving], r[moving] + length[moving])]
    if moving.size == 0:
        return out
    a, d, r, length = a[moving], d[moving], r[moving], length[moving]
    kernels = _engine.engine('contact_jit', jit)
    if kernels is not None:
        mask = grid.occupied if edges is None else edges
        out[moving] = kernels.map_entry(a, d, r, length, eps, mask, grid.occupied,
                                        edges is not None)
        return out
    lo = np.floor(np.minimum(a, a + d) - r[:, None]).astype(np.int64) - 1
    k = int(np.ceil(np.max(np.abs(d)) + 2.0 * np.max(r))) + 3
    span = np.arange(k)
    ii = lo[:, 0, None, None] + span[None, None, :]
    jj = lo[:, 1, None, None] + span[None, :, None]
    occ = grid.occupied_at_cells(ii, jj) if edges is None else _cells(edges, ii, jj)
    m, wj, wi = np.nonzero(occ)
    if m.size == 0:
        return out
    i = (lo[m, 0] + wi).astype(float)
    j = (lo[m, 1] + wj).astype(float)
    ax, ay, dx, dy, rm, lm = a[m, 0], a[m, 1], d[m, 0], d[m, 1], r[m], length[m]
    first = np.full(m.size, np.inf)
    for gx, gy in ((rm, 0.0), (0.0, rm)):  # the cell grown along x, then along y
        x_in, x_out = _slab(ax, dx, i - gx, i + 1.0 + gx, eps)
        y_in, y_out = _slab(ay, dy, j - gy, j + 1.0 + gy, eps)
        s = _first_entry(np.maximum(x_in, y_in), np.minimum(x_out, y_out), lm, eps)
        first = np.minimum(first, s)
    for cx, cy in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):  # the corner discs
        c_in, c_out = _circle(ax - (i + cx), ay - (j + cy), dx, dy, rm)
        first = np.minimum(first, _first_entry(c_in, c_out, lm, eps))
    best = np.full(moving.size, np.inf)
    np.minimum.at(best, m, first)
    # already overlapping at the start (placed there): leave, but do not go deeper
    near0 = np.full(moving.size, np.inf)
    np.minimum.at(near0, m, square_distance(ax, ay, i, j))
    deep = near0 < r - eps
    if edges is not None:  # a centre in an occupied cell is 0 from it, whatever the edges say
        own = grid.occupied_at_cells(np.floor(a[:, 0]), np.floor(a[:, 1]))
        near0 = np.where(own, 0.0, near0)
        deep |= own
    if deep.any():
        near1 = np.full(moving.size, np.inf)
        np.minimum.at(near1, m, square_distance(ax + dx, ay + dy, i, j))
        if edges is not None:  # an end inside an occupied cell is 0 from the cells
            b = a + d
            near1 = np.where(grid.occupied_at_cells(np.floor(b[:, 0]), np.floor(b[:, 1])),
                             0.0, near1)
        best = np.where(deep, np.where(near1 < near0, 0.0, np.inf), best)
    out[moving] = best
    return out


def pair_entry(start: np.ndarray, end: np.ndarray,
               radius: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Find, for the pairs of discs that can meet in this step, the first ``s`` of contact.

    Pairs farther apart than their radii plus both step lengths are left out. A pair that
    already overlaps (deeper than :data:`TOLERANCE`) gets 0 if it would come closer, else
    ``+inf``.

    :param start: ``(R, 2)`` start centres (m).
    :param end: ``(R, 2)`` proposed end centres (m).
    :param radius: ``(R,)`` radii (m).
    :returns: pair indices ``i < j`` and each pair's contact ``s`` (``+inf``: none).
    """
    d = end - start
    step = np.hypot(d[:, 0], d[:, 1])
    gap = np.hypot(start[:, 0, None] - start[None, :, 0], start[:, 1, None] - start[None, :, 1])
    reach = radius[:, None] + radius[None, :] + step[:, None] + step[None, :] + TOLERANCE
    i, j = np.nonzero(np.triu(gap < reach, 1))
    ax, ay = start[i, 0] - start[j, 0], start[i, 1] - start[j, 1]
    dx, dy = d[i, 0] - d[j, 0], d[i, 1] - d[j, 1]
    rr = radius[i] + radius[j]
    s_in, s_out = _circle(ax, ay, dx, dy, rr)
    s = _first_entry(s_in, s_out, np.hypot(dx, dy), TOLERANCE)
    g0 = gap[i, j]
    deep = g0 < rr - TOLERANCE
    if deep.any():
        closer = np.hypot(ax + dx, ay + dy) < g0
        s = np.where(deep, np.where(closer, 0.0, np.inf), s)
    return i, j, s


def move_discs(grid: Optional[Grid], start: ArrayLike, end: ArrayLike, radius: ArrayLike, *,
               each_other: bool = True, edges: Optional[np.ndarray] = None,
               jit: Optional[bool] = None) -> Motion:
    """
    Move disc robots from ``start`` towards the proposed ``end``, stopping at contact.

    :param grid: the map, or ``None`` for an empty plane.
    :param start: ``(R, 3)`` poses before the step (clear of everything, or see the module).
    :param end: ``(R, 3)`` poses the integrator proposes.
    :param radius: disc radii (m), one or ``(R,)`` (``footprint_radius``).
    :param each_other: whether the robots collide with one another.
    :param edges: :func:`edge_mask` of the grid, built once per map (faster, same motion).
    :param jit: :func:`map_entry`'s engine (``None``: numba where it imports; same motion).
    :returns: the :class:`Motion` taken.
    """
    p0 = np.atleast_2d(np.asarray(start, dtype=float))
    p1 = np.atleast_2d(np.asarray(end, dtype=float))
    n = p0.shape[0]
    r = np.broadcast_to(np.asarray(radius, dtype=float), (n,)).copy()
    a, b = p0[:, :2], p1[:, :2]
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    s = np.ones(n)
    if grid is not None:
        s = np.minimum(s, map_entry(grid, a, b, r, edges, jit))
    pairs = None
    if each_other and n > 1:
        pairs = pair_entry(a, b, r)
        i, j, s_ij = pairs
        np.minimum.at(s, i, s_ij)
        np.minimum.at(s, j, s_ij)
    with np.errstate(divide='ignore', invalid='ignore'):
        backed = np.maximum(s - BACKOFF / length, 0.0)
    s = np.where(s < 1.0, backed, 1.0)
    s = np.where(length > 0.0, s, 1.0)
    if pairs is not None and pairs[0].size:
        s = _settle(a, b, r, s, pairs[0], pairs[1])
    xy = a + s[:, None] * (b - a)
    theta = p0[:, 2] + s * wrap_angle(p1[:, 2] - p0[:, 2])
    poses = np.where((s == 1.0)[:, None], p1, np.column_stack([xy, theta]))
    return Motion(poses=poses, fraction=s, contact=(s < 1.0) & (length > 0.0))


def _settle(a: np.ndarray, b: np.ndarray, r: np.ndarray, s: np.ndarray, i: np.ndarray,
            j: np.ndarray) -> np.ndarray:
    """Send both robots of any pair that would overlap after the stops back to their start."""
    s = s.copy()
    rr = r[i] + r[j]
    gap0 = np.hypot(a[i, 0] - a[j, 0], a[i, 1] - a[j, 1])
    for _ in range(a.shape[0] + 1):
        xy = a + s[:, None] * (b - a)
        gap = np.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1])
        bad = (gap < rr - TOLERANCE) & (gap < gap0)
        if not bad.any():
            break
        s[i[bad]] = 0.0
        s[j[bad]] = 0.0
    return s
