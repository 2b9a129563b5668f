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
- **Against each other**: robots move on one clock ``t`` in ``[0, 1]``, each along its chord
  until its stop; for a pair the relative centre may not enter the disc of radius
  ``r_i + r_j``. A contact stops the robot whose own motion closes the gap (both, head on; the
  one behind, when it catches up). The stops are a fixed point (:func:`_settle`): each robot
  goes to its first contact with the map or with the others' actual, cut motions, so a queue
  behind a wall closes up, in any order of the robot list.
- Each stop is backed off by :data:`BACKOFF` along the motion, so the clearance after a stop is
  in ``[0, BACKOFF]``, and a robot stopped short is within ``BACKOFF`` of its first contact.
- **Three rules.** (1) The heading is never cut: a disc's turn cannot penetrate, so the end
  pose's heading is always the integrator's. (2) A body never goes deeper into a wall or a
  robot, and never through one: one that overlaps at the start (placed there, or a new map)
  keeps its start distance as its radius along the whole chord, to the cells and to each
  robot it overlaps; a centre inside an occupied cell may not get deeper (its distance to
  the nearest cell not occupied, :func:`_buried_exit`), so it backs out. (3) Each body takes the
  largest fraction of its step that keeps (1) and (2), to :data:`BACKOFF`. A piece counts
  as entered only if the chord runs inside it for more than :data:`TOLERANCE`, so touching,
  sliding along a wall and moving away are free.

**Cost in proportion to the robots that can touch something.** A disc whose free field (the
grid's lower bound of its start cell's distance to the occupied cells) exceeds its radius plus
its step cannot enter any piece of the map this tick, and is not tested against the map. The
pairs of robots come from a broad phase (:func:`near_pairs`: a spatial hash of cells as wide as
the robots' reach), exactly the pairs that all pairs one by one would give, so a fleet of
``R`` robots costs ``O(R)`` plus the robots near a wall or near each other. Both are exact:
``test/core/test_contact.py`` holds the motion equal to that of all pairs and of no skip.

**Two engines, one answer.** Where numba imports, :func:`map_entry`'s loop over the cells near
each chord runs compiled, robot by robot (:mod:`.contact_jit`, the same arithmetic in the same
order, about 6x faster for 50 robots in the warehouse); otherwise, or with ``jit=False``, it is
the numpy code here, all robots and cells at once. The broad phase of the robot pairs
(:func:`near_pairs`: a spatial hash) has a compiled twin too. :func:`warm_up` loads the kernels
ahead of the first step. The robots' fixed point is numpy for both, vectorised over the pairs
near each other.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

from . import jit as _engine
from .grid import Grid, square_distance

TOLERANCE = 1e-9
BACKOFF = 1e-6
CHUNK = 1 << 22  # cells per chunk of robots in map_entry's numpy loop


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


def _far(grid: Grid, a: np.ndarray, reach: np.ndarray, eps: float) -> np.ndarray:
    """
    Say which discs cannot touch an occupied cell: the free field of the start cell exceeds reach.

    The free field bounds from below, in whole cells, the distance from any point of a cell to
    any occupied cell (:attr:`.grid.Grid.free_field`, exact to the floor: an integer ``k`` means
    every point of the cell is at least ``k`` cells from every occupied cell), so a centre
    starting in that cell and moving at most ``length`` stays at least ``field - length`` from
    every occupied cell, farther than ``r`` when the field exceeds ``r + length``: no piece of
    :func:`map_entry` is entered at all, not even touched. The margin ``2 eps`` (twice
    :data:`TOLERANCE`, in cells) is far above the rounding of ``r + length``. Starts outside the
    grid and centres in occupied cells (field 0) are never skipped.
    """
    inside = (a[:, 0] >= 0.0) & (a[:, 0] < grid.width) & (a[:, 1] >= 0.0) & (a[:, 1] < grid.height)
    ci = np.floor(a[inside, 0]).astype(np.int64)  # cast only inside: no overflow far away
    cj = np.floor(a[inside, 1]).astype(np.int64)
    field = np.zeros(a.shape[0])
    field[inside] = grid.free_field[cj, ci]
    return inside & (field > reach + 2.0 * eps)


def _clip(grid: Grid, a: np.ndarray, d: np.ndarray,
          r: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the share ``[s0, s1]`` of each chord inside the grid grown by the radius and 2 cells.

    Outside that box a disc touches no cell, so :func:`map_entry` tests only this part of a
    chord: its cost and the box of cells it visits are bounded by the grid, however long the
    step (a step of 1e10 m tried to allocate 1.46 TiB in numpy, and one of 1e19 m overflowed
    the compiled kernel's indices). ``s0 >= s1`` where the chord misses the box.
    """
    pad = r + 2.0
    s0, s1 = np.zeros(a.shape[0]), np.ones(a.shape[0])
    for axis, size in ((0, grid.width), (1, grid.height)):
        lo, hi = -pad, size + pad
        flat = d[:, axis] == 0.0
        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            t1 = (lo - a[:, axis]) / np.where(flat, 1.0, d[:, axis])
            t2 = (hi - a[:, axis]) / np.where(flat, 1.0, d[:, axis])
        inside = (a[:, axis] > lo) & (a[:, axis] < hi)
        s0 = np.maximum(s0, np.where(flat, np.where(inside, 0.0, np.inf), np.minimum(t1, t2)))
        s1 = np.minimum(s1, np.where(flat, np.where(inside, 1.0, -np.inf), np.maximum(t1, t2)))
    return s0, s1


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
    Load (or compile) the numba kernels (:func:`map_entry`, the broad phase) now, not in a tick.

    :returns: whether the numba engine is available (``False``: numpy is used).
    """
    kernels = _engine.engine('contact_jit', None)
    if kernels is None:
        return False
    cells = np.ones((1, 2))
    mask = np.ones((2, 2), dtype=bool)
    kernels.map_entry(cells, cells, np.ones(1), np.ones(1), TOLERANCE, mask, ~mask)
    keys = np.zeros(2, dtype=np.int64)
    kernels.hash_candidates(keys, np.arange(2), cells.reshape(2, 1).repeat(2, axis=1), 3, 1.0)
    return True


def map_entry(grid: Grid, start: np.ndarray, end: np.ndarray, radius: np.ndarray,
              edges: Optional[np.ndarray] = None, jit: Optional[bool] = None) -> np.ndarray:
    """
    Return the share of each chord a disc can travel before it touches an occupied cell.

    A disc that already overlaps the cells at the start (its centre nearer to them than the
    radius by more than :data:`TOLERANCE`) is taken with the radius shrunk to that distance:
    along the whole chord it may not come nearer to any cell than it starts, so it never goes
    deeper and never crosses a wall, yet it may slide along or leave. A centre inside an
    occupied cell goes as far as its depth does not grow (:func:`_buried_exit`, numpy for both
    engines). Only the part of a chord near the grid is tested. A chord with a non-finite end gets
    ``+inf`` (no arithmetic on it).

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
    with np.errstate(invalid='ignore', over='ignore'):  # inf * 0 of a non-finite pose
        a = grid.to_cells(start)
        d = grid.to_cells(end) - a
    out = np.full(a.shape[0], np.inf)
    # a finite start and chord: a finite end too (no arithmetic on the others)
    finite = np.isfinite(a[:, 0]) & np.isfinite(a[:, 1]) & np.isfinite(d[:, 0]) & \
        np.isfinite(d[:, 1])
    d = np.where(finite[:, None], d, 0.0)
    r = radius / grid.resolution
    eps = TOLERANCE / grid.resolution
    length = np.hypot(d[:, 0], d[:, 1])
    moving = np.flatnonzero(finite & (length > 0.0))
    if moving.size:
        moving = moving[~_far(grid, a[moving], r[moving] + length[moving], eps)]
    s0, s1 = _clip(grid, a[moving], d[moving], r[moving])
    moving, s0, s1 = moving[s0 < s1], s0[s0 < s1], s1[s0 < s1]
    if moving.size == 0:
        return out
    a, d, r, length = a[moving], d[moving], r[moving], length[moving]
    cut = (s0 > 0.0) | (s1 < 1.0)  # the part of a long chord near the grid, in its own s
    if cut.any():
        box = np.array([grid.width, grid.height], dtype=float)
        pad = (r[cut] + 2.0)[:, None]
        head = np.clip(a[cut] + s0[cut, None] * d[cut], -pad, box + pad)
        tail = np.clip(a[cut] + s1[cut, None] * d[cut], -pad, box + pad)
        a[cut], d[cut] = head, tail - head
        length[cut] = np.hypot(d[cut, 0], d[cut, 1])
    span = s1 - s0
    buried = grid.occupied_at_cells(np.floor(a[:, 0]), np.floor(a[:, 1]))
    s = np.empty(a.shape[0])
    s[~buried] = _cells_entry(grid, a[~buried], d[~buried], r[~buried], length[~buried], eps,
                              edges, jit)
    s[buried] = _buried_exit(grid, a[buried], d[buried], length[buried], eps)
    out[moving] = np.where(cut, np.where(np.isfinite(s), s0 + s * span, np.inf), s)
    return out


def _cells_entry(grid: Grid, a: np.ndarray, d: np.ndarray, r: np.ndarray, length: np.ndarray,
                 eps: float, edges: Optional[np.ndarray], jit: Optional[bool]) -> np.ndarray:
    """Run :func:`map_entry`'s loop over the cells, numba or numpy (in chunks of robots)."""
    kernels = _engine.engine('contact_jit', jit)
    if kernels is not None:
        mask = grid.occupied if edges is None else edges
        return kernels.map_entry(a, d, r, length, eps, mask, grid.occupied)
    # each robot's box of cells is k x k; robots of alike k go together, CHUNK cells at most
    k = np.ceil(np.max(np.abs(d), axis=1) + 2.0 * r).astype(np.int64) + 3
    out = np.full(a.shape[0], np.inf)
    for part in _chunks(k):
        out[part] = _cells_numpy(grid, a[part], d[part], r[part], length[part], eps, edges,
                                 int(k[part].max()))
    return out


def _chunks(k: np.ndarray) -> list:
    """Split robots into groups of alike box sides ``k``, :data:`CHUNK` cells a group at most."""
    order = np.argsort(k, kind='stable')
    groups, begin = [], 0
    while begin < order.size:
        end = begin + 1
        while end < order.size and (end + 1 - begin) * int(k[order[end]]) ** 2 <= CHUNK:
            end += 1
        groups.append(order[begin:end])
        begin = end
    return groups


def _buried_depth(grid: Grid, a: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """
    Return the distance (cells) from centres in occupied cells to the nearest other cell.

    Sought within ``reach`` cells (the step and 2 cells): ``+inf`` where no cell that near is
    free of obstacles, so the search is bounded by the step however deep a body is.
    """
    out = np.full(a.shape[0], np.inf)
    half = np.ceil(reach).astype(np.int64) + 1
    for part in _chunks(2 * half + 1):
        h = half[part]
        span = np.arange(-int(h.max()), int(h.max()) + 1)
        ci, cj = np.floor(a[part, 0]).astype(np.int64), np.floor(a[part, 1]).astype(np.int64)
        ii = ci[:, None, None] + span[None, None, :]
        jj = cj[:, None, None] + span[None, :, None]
        box = (np.abs(span)[None, None, :] <= h[:, None, None]) & \
            (np.abs(span)[None, :, None] <= h[:, None, None])
        m, wj, wi = np.nonzero(~grid.occupied_at_cells(ii, jj) & box)
        near = np.full(part.size, np.inf)
        np.minimum.at(near, m, square_distance(a[part[m], 0], a[part[m], 1],
                                               (ci[m] + span[wi]).astype(float),
                                               (cj[m] + span[wj]).astype(float)))
        out[part] = np.where(near <= reach[part], near, np.inf)  # none nearer outside the box
    return out


def _buried_exit(grid: Grid, a: np.ndarray, d: np.ndarray, length: np.ndarray,
                 eps: float) -> np.ndarray:
    """
    Return how far centres inside occupied cells may go along their chords (``+inf``: all).

    A centre's depth is its distance ``D0`` to the nearest cell not occupied. Along the chord
    the depth may not grow above ``D0`` (the centre stays in the cells not occupied grown by
    ``D0``: the union of the pieces of :func:`map_entry`, its covered share from ``s = 0`` on,
    gaps up to the tolerance): it backs out, slides at its depth, never goes deeper nor through
    the wall where the wall is deeper than ``D0``. Once out (inside a cell not occupied for more
    than the tolerance), the rest of the chord may not enter an occupied cell (the radius of a
    body that starts at distance 0, :func:`map_entry`). A centre with no such cell within its
    step and 2 cells only turns. Numpy for both engines, vectorised over the robots.
    """
    n = a.shape[0]
    grow = _buried_depth(grid, a, length + 2.0) + 2.0 * eps
    result = np.zeros(n)
    ok = np.flatnonzero(np.isfinite(grow))
    reach, out = np.zeros(n), np.full(n, np.inf)
    kk = np.ceil(np.where(np.isfinite(grow), grow, 0.0)).astype(np.int64) + 2
    lo_c = np.floor(np.minimum(a, a + d)).astype(np.int64) - kk[:, None]
    side = np.ceil(np.max(np.abs(d), axis=1)).astype(np.int64) + 2 * kk + 3
    for part in _chunks(side[ok]):
        part = ok[part]
        span = np.arange(int(side[part].max()))
        ii = lo_c[part, 0, None, None] + span[None, None, :]
        jj = lo_c[part, 1, None, None] + span[None, :, None]
        m, wj, wi = np.nonzero(~grid.occupied_at_cells(ii, jj))
        i = (lo_c[part[m], 0] + wi).astype(float)
        j = (lo_c[part[m], 1] + wj).astype(float)
        ax, ay, dx, dy = a[part[m], 0], a[part[m], 1], d[part[m], 0], d[part[m], 1]
        g = grow[part[m]]
        lo, hi = [], []
        for gx, gy in ((g, 0.0), (0.0, g)):  # the cells grown along x, then along y
            x_in, x_out = _slab(ax, dx, i - gx, i + 1.0 + gx, eps)
            y_in, y_out = _slab(ay, dy, j - gy, j + 1.0 + gy, eps)
            lo.append(np.maximum(x_in, y_in))
            hi.append(np.minimum(x_out, y_out))
        for cx, cy in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):  # the corner discs
            c_in, c_out = _circle(ax - (i + cx), ay - (j + cy), dx, dy, g)
            lo.append(c_in)
            hi.append(c_out)
        rid = np.tile(m, 6)
        lo, hi = np.concatenate(lo), np.concatenate(hi)
        keep = hi > lo
        rid, lo, hi = rid[keep], np.clip(lo[keep], -1.0, 2.0), np.clip(hi[keep], -1.0, 2.0)
        by = np.lexsort((lo, rid))  # each robot's pieces by entry
        rid, lo, hi = rid[by], lo[by], hi[by]
        head = np.r_[True, rid[1:] != rid[:-1]] if rid.size else np.zeros(0, dtype=bool)
        covered = np.maximum.accumulate(hi + 4.0 * rid) - 4.0 * rid if rid.size else hi
        before = np.maximum(np.where(head, 0.0, np.r_[0.0, covered[:-1]]), 0.0)
        gap = lo > before + eps / length[part[rid]]
        got = np.full(part.size, 0.0)
        np.maximum.at(got, rid, np.maximum(covered, 0.0))  # no gap: all that is covered
        first = np.full(part.size, rid.size)
        np.minimum.at(first, rid[gap], np.flatnonzero(gap))
        stop = first < rid.size
        got[stop] = before[first[stop]]  # the covered share ends at the first gap
        reach[part] = got
        x_in, x_out = _slab(ax, dx, i, i + 1.0, eps)  # out: first inside a cell not occupied
        y_in, y_out = _slab(ay, dy, j, j + 1.0, eps)
        enter = _first_entry(np.maximum(x_in, y_in), np.minimum(x_out, y_out), length[part[m]],
                             eps)
        first_out = np.full(part.size, np.inf)
        np.minimum.at(first_out, m, enter)
        out[part] = first_out
    top = np.minimum(reach, 1.0)
    result[ok] = np.where(reach[ok] < 1.0, reach[ok], np.inf)
    leave = ok[out[ok] < top[ok]]
    if leave.size:  # the rest from where it is out, by the tolerance, as a body of radius 0
        nudge = out[leave] + np.minimum(eps / length[leave], 0.5 * (top[leave] - out[leave]))
        rest_a = a[leave] + nudge[:, None] * d[leave]
        rest_d = d[leave] * (1.0 - nudge)[:, None]
        rest = _cells_entry(grid, rest_a, rest_d, np.zeros(leave.size), length[leave] *
                            (1.0 - nudge), eps, None, False)
        result[leave] = np.where(np.isfinite(rest), nudge + rest * (1.0 - nudge), np.inf)
    return result


def _cells_numpy(grid: Grid, a: np.ndarray, d: np.ndarray, r: np.ndarray, length: np.ndarray,
                 eps: float, edges: Optional[np.ndarray], k: int) -> np.ndarray:
    """Run the numpy loop of :func:`map_entry` over a ``k x k`` box of cells per robot."""
    out = np.full(a.shape[0], np.inf)
    lo = np.floor(np.minimum(a, a + d) - r[:, None]).astype(np.int64) - 1
    span = np.arange(k)
    ii = lo[:, 0, None, None] + span[None, None, :]
    jj = lo[:, 1, None, None] + span[None, :, None]
    occ = grid.occupied_at_cells(ii, jj) if edges is None else _cells(edges, ii, jj)
    m, wj, wi = np.nonzero(occ)
    if m.size == 0:
        return out
    i = (lo[m, 0] + wi).astype(float)
    j = (lo[m, 1] + wj).astype(float)
    ax, ay, dx, dy, lm = a[m, 0], a[m, 1], d[m, 0], d[m, 1], length[m]
    # already overlapping at the start (placed there): the radius shrinks to the start distance
    near0 = np.full(a.shape[0], np.inf)
    np.minimum.at(near0, m, square_distance(ax, ay, i, j))
    rm = np.where(near0 < r - eps, near0, r)[m]
    first = np.full(m.size, np.inf)
    for gx, gy in ((rm, 0.0), (0.0, rm)):  # the cell grown along x, then along y
        x_in, x_out = _slab(ax, dx, i - gx, i + 1.0 + gx, eps)
        y_in, y_out = _slab(ay, dy, j - gy, j + 1.0 + gy, eps)
        s = _first_entry(np.maximum(x_in, y_in), np.minimum(x_out, y_out), lm, eps)
        first = np.minimum(first, s)
    for cx, cy in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):  # the corner discs
        c_in, c_out = _circle(ax - (i + cx), ay - (j + cy), dx, dy, rm)
        first = np.minimum(first, _first_entry(c_in, c_out, lm, eps))
    best = np.full(a.shape[0], np.inf)
    np.minimum.at(best, m, first)
    buried = grid.occupied_at_cells(np.floor(a[:, 0]), np.floor(a[:, 1]))
    return np.where(buried, 0.0, best)


def _expand(lo: np.ndarray, hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(k, m)`` for every ``m`` in ``[lo[k], hi[k])``, all ``k`` (rows of candidates)."""
    count = np.maximum(hi - lo, 0)
    first = np.repeat(np.arange(lo.size), count)
    other = np.arange(first.size) - np.repeat(np.cumsum(count) - count, count) + lo[first]
    return first, other


def _cell_side(xy: np.ndarray, side: float) -> float:
    """Return the side of the hash's cells: ``side``, or wider for a fleet of 2^20 cells."""
    with np.errstate(over='ignore', invalid='ignore'):
        span = xy.max(axis=0) - xy.min(axis=0)
        return max(side, float(span.max()) / float(1 << 20)) * (1.0 + 1e-6)


def _cell_keys(xy: np.ndarray, side: float) -> Tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """
    Hash points into square cells of ``side`` (:func:`_cell_side`) for the broad phases.

    :returns: ``(keys, order, rows, cells)``: the sorted keys ``column * rows + row``, the
        points in that order, the stride (``cy + 1`` and ``cy - 1`` never alias another
        column's cell) and each point's ``(column, row)``.
    """
    side = _cell_side(xy, side)
    with np.errstate(over='ignore', invalid='ignore'):
        cell = np.floor((xy - xy.min(axis=0)) / side) if math.isfinite(side) \
            else np.zeros_like(xy)
    cell = np.clip(np.nan_to_num(cell), 0, 1 << 21).astype(np.int64)
    rows = int(cell[:, 1].max()) + 3
    key = cell[:, 0] * rows + cell[:, 1]
    order = np.argsort(key, kind='stable')
    return key[order], order, rows, cell


def _hash_candidates(xy: np.ndarray, side: float,
                     jit: Optional[bool] = None) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return pairs of points ``(k, m)`` in the same or adjacent square cells of ``side``.

    Every pair closer than ``side`` along both axes is listed once (the cell, and four of its
    eight neighbours: the half stencil); the points are sorted by cell and each cell's
    neighbours found by bisection, so the cost grows with the points and the candidates only.
    At most ``2^20`` cells a side: a wider fleet gets wider cells (more candidates, none lost).
    Compiled (:func:`.contact_jit.hash_candidates`, which also drops the pairs farther than
    ``side`` along an axis) where numba imports, numpy otherwise: :func:`near_pairs`'s exact
    test after either lists the same pairs.
    """
    keys, order, rows, _ = _cell_keys(xy, side)
    side = _cell_side(xy, side)
    kernels = _engine.engine('contact_jit', jit)
    if kernels is not None:
        return kernels.hash_candidates(keys, order, xy, rows, side)
    pos = np.arange(keys.size)
    firsts, others = [], []
    for dx, dy in ((0, 0), (0, 1), (1, -1), (1, 0), (1, 1)):
        target = keys + (dx * rows + dy)
        lo_k = pos + 1 if (dx, dy) == (0, 0) else np.searchsorted(keys, target, side='left')
        hi_k = np.searchsorted(keys, target, side='right')
        f, o = _expand(lo_k, hi_k)
        firsts.append(order[f])
        others.append(order[o])
    return np.concatenate(firsts), np.concatenate(others)


#: Candidate pairs per chunk of :meth:`StandingDiscs.nearest` (about 40 bytes each).
PAIR_CHUNK = 1 << 18


class StandingDiscs:
    """
    The broad phase of standing discs (start poses, an ``initialpose``): each one's nearest other.

    The discs are hashed once into square cells of ``2 max(radius) + TOLERANCE`` (so any two
    discs nearer than their radii and :data:`TOLERANCE` lie in the same or adjacent cells, as
    in :func:`_hash_candidates`; at most ``2^20`` cells a side). :meth:`nearest` then looks at
    the nine cells around each asked disc, in chunks of at most :data:`PAIR_CHUNK` candidate
    pairs (one disc's candidates at least), so the memory is bounded whatever the crowd:
    3000 discs at one point took 584 MiB as one list of every pair (:func:`near_pairs`), and
    take a few MiB here. The time is the candidates of the discs asked: a caller that stops at
    the first discs found overlapping (:meth:`.world.World.start_problems` with ``limit``)
    pays ``limit x N`` for N discs at one point, not ``N^2``.

    :param xy: ``(R, 2)`` centres (m), finite.
    :param radius: ``(R,)`` radii (m).
    """

    def __init__(self, xy: np.ndarray, radius: np.ndarray) -> None:
        """Hash the centres."""
        self.xy = np.asarray(xy, dtype=float)
        self.radius = np.asarray(radius, dtype=float)
        self.keys, self.order, self.rows, self.cells = _cell_keys(
            self.xy, 2.0 * float(self.radius.max(initial=0.0)) + TOLERANCE)

    def nearest(self, robots: np.ndarray,
                chunk: int = PAIR_CHUNK) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return, for each disc asked, its nearest other within the radii and TOLERANCE.

        The other is the one with the least gap among those nearer than the radii and
        :data:`TOLERANCE`.

        The pairs :func:`near_pairs` lists for standing discs, seen from each disc: the gap
        is ``|c_i - c_j| - r_i - r_j`` (negative: they overlap), the lowest index on a tie.

        :param robots: ``(M,)`` the discs asked.
        :param chunk: the most candidate pairs held at once (one disc's candidates at least).
        :returns: ``(nearest, gap)``: ``(M,)`` the other's index (-1: none) and the gap (m,
            ``+inf``: none).
        """
        robots = np.asarray(robots, dtype=np.int64).reshape(-1)
        nearest = np.full(robots.size, -1, dtype=np.int64)
        gap = np.full(robots.size, np.inf)
        if robots.size == 0 or self.xy.shape[0] < 2:
            return nearest, gap
        cell = self.cells[robots]
        lo = np.empty((robots.size, 3), dtype=np.int64)
        hi = np.empty((robots.size, 3), dtype=np.int64)
        for k, dx in enumerate((-1, 0, 1)):  # a column's three cells are consecutive keys
            base = (cell[:, 0] + dx) * self.rows + cell[:, 1]
            lo[:, k] = np.searchsorted(self.keys, base - 1, side='left')
            hi[:, k] = np.searchsorted(self.keys, base + 1, side='right')
        count = (hi - lo).sum(axis=1)
        total = np.cumsum(count)
        start = 0
        while start < robots.size:  # whole discs per chunk: each one's minimum is local
            stop = max(start + 1, int(np.searchsorted(total, (total[start] - count[start])
                                                      + chunk, side='right')))
            rows, others = _expand(lo[start:stop].reshape(-1), hi[start:stop].reshape(-1))
            row = rows // 3 + start
            a, b = robots[row], self.order[others]
            d = np.hypot(self.xy[a, 0] - self.xy[b, 0], self.xy[a, 1] - self.xy[b, 1])
            rr = self.radius[a] + self.radius[b]
            keep = (a != b) & (d < rr + TOLERANCE)
            row, b, g = row[keep], b[keep], (d - rr)[keep]
            by = np.lexsort((b, g, row))  # per disc the least gap, the lowest index first
            row, b, g = row[by], b[by], g[by]
            first = np.r_[True, row[1:] != row[:-1]] if row.size else np.zeros(0, dtype=bool)
            nearest[row[first]], gap[row[first]] = b[first], g[first]
            start = stop
        return nearest, gap


def near_pairs(start: np.ndarray, end: np.ndarray, radius: np.ndarray,
               jit: Optional[bool] = None) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Find the pairs of discs that can meet in this step, and the radius each pair keeps apart.

    Exactly the pairs whose start centres are nearer than their radii plus both step lengths
    (and :data:`TOLERANCE`) are listed, as all pairs tested one by one would list them; the
    others cannot meet. The candidates come from a broad phase whose cost grows with the robots
    and the pairs near each other, not with ``R^2``: a spatial hash of square cells as wide as
    the robots' windows (``2 (radius + step)``), each robot looking at its own and four
    adjacent cells; the few robots of a much longer reach (a window beyond four times the
    mean) are not hashed, each finds its candidates in a sweep along x (sorted centres, its
    window found by bisection), so one fast robot looks at all the others, not all the others
    at all. A pair that already overlaps (deeper than :data:`TOLERANCE`) keeps its start
    distance instead of the sum of the radii: it may slide or part, never come closer, never
    pass through.

    :param start: ``(R, 2)`` start centres (m).
    :param end: ``(R, 2)`` proposed end centres (m).
    :param radius: ``(R,)`` radii (m).
    :param jit: the hash's engine (:func:`_hash_candidates`; ``None``: numba where it imports;
        the same pairs).
    :returns: pair indices ``i < j``, ordered by ``(i, j)``, and the distance each pair may not
        go below (m).
    """
    d = end - start
    step = np.hypot(d[:, 0], d[:, 1])
    n = start.shape[0]
    ok = np.isfinite(start[:, 0]) & np.isfinite(start[:, 1]) & np.isfinite(step)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    reach = radius + step
    window = 2.0 * reach + TOLERANCE
    w = window[idx]
    with np.errstate(over='ignore'):  # steps beyond 1e300 m: one cell, the exact test after
        side = float(np.max(w, where=w <= 4.0 * (w.sum() / w.size), initial=0.0))
    long = w > side
    small = idx[~long]
    firsts, others = [], []
    if small.size > 1:
        f, o = _hash_candidates(start[small], side, jit)
        firsts.append(small[f])
        others.append(small[o])
    if long.any():  # a sweep along x for each long reach, over every robot
        order = idx[np.argsort(start[idx, 0], kind='stable')]
        xs = start[order, 0]
        big = idx[long]
        lo = np.searchsorted(xs, start[big, 0] - window[big], side='left')
        hi = np.searchsorted(xs, start[big, 0] + window[big], side='right')
        f, o = _expand(lo, hi)
        p, q = big[f], order[o]
        # a pair of two long reaches is found by the longer (the lower index on a tie)
        mine = (window[q] <= side) | (reach[p] > reach[q]) | ((reach[p] == reach[q]) & (p < q))
        firsts.append(p[mine])
        others.append(q[mine])
    p, q = np.concatenate(firsts), np.concatenate(others)
    i, j = np.minimum(p, q), np.maximum(p, q)
    gap = np.hypot(start[i, 0] - start[j, 0], start[i, 1] - start[j, 1])
    rr = radius[i] + radius[j]
    near = gap < rr + step[i] + step[j] + TOLERANCE
    i, j, gap, rr = i[near], j[near], gap[near], rr[near]
    keyed = np.argsort(i * n + j, kind='stable')  # the pairs in one order, whatever the search
    i, j, gap, rr = i[keyed], j[keyed], gap[keyed], rr[keyed]
    return i, j, np.where(gap < rr - TOLERANCE, gap, rr)


def _window_entry(ax: np.ndarray, ay: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                  rho: np.ndarray, t0: np.ndarray, t1: np.ndarray,
                  to_end: bool = False) -> np.ndarray:
    """
    Return the first ``t`` in ``[t0, t1]`` where ``a + t d`` runs inside the disc ``rho``.

    The chord counts as inside only if it runs inside for more than :data:`TOLERANCE` (touching
    and sliding are free), within the window or, with ``to_end``, from the entry on to ``t = 1``
    (an entry at ``t1`` itself counts); ``+inf`` where it does not.
    """
    with np.errstate(over='ignore', invalid='ignore'):  # a step beyond 1e154 m: no contact
        s_in, s_out = _circle(ax, ay, dx, dy, rho)
    lo = np.maximum(s_in, t0)
    hi = np.minimum(s_out, 1.0 if to_end else t1)
    with np.errstate(invalid='ignore'):  # an empty piece of a still pair: -inf * 0
        entered = ((hi - lo) * np.hypot(dx, dy) > TOLERANCE) & (lo <= t1)
    return np.where(entered, lo, np.inf)


def _cut_by_robots(a: np.ndarray, d: np.ndarray, s: np.ndarray, e: np.ndarray, i: np.ndarray,
                   j: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """
    Return, for each ordered pair, when robot ``i`` at full speed would run into robot ``j``.

    Robot ``j`` moves along its chord until ``s[j]`` and stands there; both keep one clock ``t``
    in ``[0, 1]``. A contact counts against ``i`` only where ``i``'s own motion closes the gap
    (``d_i . (p_i - p_j) < 0``): a robot that is caught up from behind is not stopped, the one
    that catches up is. ``j`` counts as moving up to its contact ``e[j]`` itself, not only to
    its stop ``s[j]`` (:data:`BACKOFF` before): two robots meeting head on both stop there,
    instead of each going on towards where the other stopped, and so on, round after round.

    :returns: ``(P,)`` the first such ``t`` (``+inf``: none).
    """
    sj, ej = s[j], np.minimum(e[j], 1.0)
    ax, ay = a[i, 0] - a[j, 0], a[i, 1] - a[j, 1]
    dix, diy = d[i, 0], d[i, 1]
    # both move: p_i - p_j = A + t (d_i - d_j), t in [0, e_j]
    rx, ry = dix - d[j, 0], diy - d[j, 1]
    t = _window_entry(ax, ay, rx, ry, rho, 0.0, ej, to_end=True)
    hit = np.isfinite(t)
    tt = np.where(hit, t, 0.0)
    first = np.where(hit & (dix * (ax + tt * rx) + diy * (ay + tt * ry) < 0.0), t, np.inf)
    # j stands at its stop: p_i - p_j = (A + s_j (d_i - d_j)) + (t - s_j) d_i, t in [s_j, 1]
    bx, by = ax + sj * rx - sj * dix, ay + sj * ry - sj * diy
    t = _window_entry(bx, by, dix, diy, rho, sj, 1.0)
    hit = np.isfinite(t)
    tt = np.where(hit, t, 0.0)
    later = np.where(hit & (dix * (bx + tt * dix) + diy * (by + tt * diy) < 0.0), t, np.inf)
    return np.minimum(first, later)


def _stops(entry: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Turn first contacts into fractions taken: :data:`BACKOFF` before a contact, else 1."""
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):  # still or subnormal
        backed = np.maximum(entry - BACKOFF / length, 0.0)
    return np.where((entry <= 1.0) & (length > 0.0), backed, 1.0)


def _settle(a: np.ndarray, d: np.ndarray, length: np.ndarray, s_map: np.ndarray,
            i: np.ndarray, j: np.ndarray, rho: np.ndarray,
            fleet: Optional[int] = None) -> np.ndarray:
    """
    Find every robot's largest fraction that stays clear of the map and of the others' motions.

    The fractions are a fixed point: each robot goes to its first contact with the map or with
    another robot's actual (cut) motion. Iterating from the map's cuts settles one contact of a
    chain per round, so a queue of ``k`` robots behind a wall takes about ``k`` rounds. If the
    rounds do not settle in ``2 R + 8``, the fractions only decrease from then on (any
    fixed point of that is clear), and a robot still changing after another ``R + 8`` rounds
    keeps its start, until nothing changes; every round is vectorised over the pairs, and
    recomputes only the pairs whose other robot's stop changed. A robot in no pair keeps its
    map stop in every round, so :func:`move_discs` settles the robots in pairs alone, with the
    fleet's ``R`` (``fleet``; default: the robots given) for the rounds: the same stops.
    """
    n = a.shape[0]
    m = n if fleet is None else fleet  # the R of the rounds
    ii, jj, rr = np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([rho, rho])
    keep = length[ii] > 0.0  # a robot that stands is never cut (its own motion closes nothing)
    by = np.argsort(ii[keep], kind='stable')
    ii, jj, rr = ii[keep][by], jj[keep][by], rr[keep][by]
    heads = np.flatnonzero(np.r_[True, ii[1:] != ii[:-1]]) if ii.size else ii
    owners = ii[heads]
    fixed = np.zeros(n, dtype=bool)
    e = s_map  # each robot's first contact; s: its stop
    s = _stops(e, length)
    c = np.full(ii.size, np.inf)
    stale = np.ones(ii.size, dtype=bool)  # pairs whose other robot's stop changed
    for k in range(4 * m + 17):
        if stale.any():
            c[stale] = _cut_by_robots(a, d, s, e, ii[stale], jj[stale], rr[stale])
        cut = np.full(n, np.inf)
        if ii.size:
            cut[owners] = np.minimum.reduceat(c, heads)
        e_new = np.where(fixed, 0.0, np.minimum(s_map, cut))
        new = _stops(e_new, length)
        if k >= 2 * m + 8:  # from here on the fractions only decrease
            e_new = np.minimum(e_new, e)
            new = np.minimum(new, s)
        changed = (new != s) | (np.minimum(e_new, 1.0) != np.minimum(e, 1.0))
        if not changed.any():
            break
        if k >= 3 * m + 16:  # from here on a robot that still changes keeps its start
            fixed |= changed
            e_new = np.where(fixed, 0.0, e_new)
            new = np.where(fixed, 0.0, new)
        s, e = new, e_new
        stale = changed[jj]
    return s


def move_discs(grid: Optional[Grid], start: ArrayLike, end: ArrayLike, radius: ArrayLike, *,
               each_other: bool = True, edges: Optional[np.ndarray] = None,
               jit: Optional[bool] = None) -> Motion:
    """
    Move disc robots from ``start`` towards the proposed ``end``, stopping at contact.

    The heading always takes the proposed end's (a disc's turn cannot penetrate); the centre
    goes along the chord to the largest fraction that stays clear (see the module).

    :param grid: the map, or ``None`` for an empty plane.
    :param start: ``(R, 3)`` poses before the step (clear of everything, or see the module).
    :param end: ``(R, 3)`` poses the integrator proposes.
    :param radius: disc radii (m), one or ``(R,)`` (``footprint_radius``).
    :param each_other: whether the robots collide with one another.
    :param edges: :func:`edge_mask` of the grid, built once per map (faster, same motion).
    :param jit: the engine of :func:`map_entry` and of :func:`near_pairs`'s hash (``None``:
        numba where it imports; the same motion).
    :returns: the :class:`Motion` taken.
    """
    p0 = np.atleast_2d(np.asarray(start, dtype=float))
    p1 = np.atleast_2d(np.asarray(end, dtype=float))
    n = p0.shape[0]
    r = np.broadcast_to(np.asarray(radius, dtype=float), (n,)).copy()
    a, b = p0[:, :2], p1[:, :2]
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    entry = np.full(n, np.inf)
    if grid is not None:
        entry = map_entry(grid, a, b, r, edges, jit)
    # points (every radius 0) never meet: no pairs, so a crowd of them at one place is not
    # the N^2 pairs of one hash cell
    meet = each_other and n > 1 and float(r.max(initial=0.0)) > 0.0
    pairs = near_pairs(a, b, r, jit) if meet else None
    s = _stops(entry, length)
    if pairs is not None and pairs[0].size:  # the robots in pairs settle, the others stay
        i, j, rho = pairs
        near = np.unique(np.concatenate([i, j]))
        with np.errstate(over='ignore'):  # steps beyond 1e154 m: no contact between them
            s[near] = _settle(a[near], (b - a)[near], length[near], entry[near],
                              np.searchsorted(near, i), np.searchsorted(near, j), rho, n)
    xy = a + s[:, None] * (b - a)
    poses = np.where((s == 1.0)[:, None], p1, np.column_stack([xy, p1[:, 2]]))
    return Motion(poses=poses, fraction=s, contact=(s < 1.0) & (length > 0.0))
