"""
The compiled twin of :func:`.contact.map_entry`'s numpy loops: the same steps, robot by robot.

Importing this module imports numba (:func:`.jit.njit`); :mod:`.contact` loads it through
:func:`.jit.engine` and keeps its numpy path where numba is missing. For each robot the kernel
visits the cells of the mask in the box that the swept disc can reach (one cell of margin on
each side, the numpy path's box is wider), and computes for each the entry into the two grown
rectangles and the four corner discs with the arithmetic of :func:`.contact._slab`,
:func:`.contact._circle` and :func:`.contact._first_entry`, in the same order; so the two give
the same first contact (``test/core/test_contact.py`` holds them equal); it skips the cells
out of the chord's reach (:data:`PRUNE`), whose pieces the numpy path finds not entered. A
first pass over the same cells finds the start distance, to which the radius of a body that
overlaps them shrinks.
:func:`hash_candidates` is the compiled broad phase of :func:`.contact.near_pairs`.
"""

import math

import numpy as np

from .jit import njit

#: Cells farther than ``r + length + PRUNE`` from a chord's start are not tested (cells): the
#: pieces of a cell are the points nearer to it than ``r``, and the chord stays within ``length``
#: of its start, so it cannot enter them; the margin is far above the rounding of the pieces.
PRUNE = 1e-6


@njit
def _slab(a, d, lo, hi, eps):  # pragma: no cover - compiled
    """Interval of ``s`` where ``a + s d`` is in ``(lo, hi)`` (:func:`.contact._slab`)."""
    if d == 0.0:
        if a > lo + eps and a < hi - eps:
            return -math.inf, math.inf
        return math.inf, -math.inf
    t1 = (lo - a) / d
    t2 = (hi - a) / d
    return min(t1, t2), max(t1, t2)


@njit
def _circle(ax, ay, dx, dy, r):  # pragma: no cover - compiled
    """Interval of ``s`` where ``|a + s d| < r`` (:func:`.contact._circle`)."""
    qa = dx * dx + dy * dy
    qb = ax * dx + ay * dy
    qc = ax * ax + ay * ay - r * r
    disc = qb * qb - qa * qc
    if disc > 0.0 and qa > 0.0:
        root = math.sqrt(disc)
        return (-qb - root) / qa, (-qb + root) / qa
    return math.inf, -math.inf


@njit
def _entry(s_in, s_out, length, eps):  # pragma: no cover - compiled
    """Return the first ``s`` in ``[0, 1]`` inside a piece (:func:`.contact._first_entry`)."""
    a = max(s_in, 0.0)
    b = min(s_out, 1.0)
    return a if (b - a) * length > eps else math.inf


@njit
def _square(px, py, i, j):  # pragma: no cover - compiled
    """Distance from a point to the unit square at ``(i, j)`` (:func:`.grid.square_distance`)."""
    dx = max(max(i - px, px - (i + 1.0)), 0.0)
    dy = max(max(j - py, py - (j + 1.0)), 0.0)
    return math.hypot(dx, dy)


@njit
def _occupied(mask, i, j):  # pragma: no cover - compiled
    """Look the mask up at an integer cell; outside the grid is free."""
    return 0 <= i < mask.shape[1] and 0 <= j < mask.shape[0] and mask[j, i]


@njit
def map_entry(a, d, r, length, eps, mask, occupied):  # pragma: no cover - compiled
    """
    Return, for each moving robot, the first contact ``s`` with the cells (``+inf``: none).

    :param a: ``(M, 2)`` start centres (cells), finite.
    :param d: ``(M, 2)`` chords (cells), finite.
    :param r: ``(M,)`` radii (cells).
    :param length: ``(M,)`` chord lengths (cells).
    :param eps: the tolerance (cells).
    :param mask: the cells to test (boundary cells, or every occupied cell).
    :param occupied: the occupied mask (a centre inside an occupied cell gets 0;
        :func:`.contact.map_entry` sends such centres to :func:`.contact._buried_exit`).
    :returns: ``(M,)`` the first contact of each.
    """
    m = a.shape[0]
    out = np.full(m, math.inf)
    for n in range(m):
        ax, ay, dx, dy, rn, ln = a[n, 0], a[n, 1], d[n, 0], d[n, 1], r[n], length[n]
        if _occupied(occupied, int(math.floor(ax)), int(math.floor(ay))):
            out[n] = 0.0  # buried: it may turn, not translate
            continue
        i0 = max(int(math.floor(min(ax, ax + dx) - rn)) - 1, 0)
        i1 = min(int(math.floor(max(ax, ax + dx) + rn)) + 1, mask.shape[1] - 1)
        j0 = max(int(math.floor(min(ay, ay + dy) - rn)) - 1, 0)
        j1 = min(int(math.floor(max(ay, ay + dy) + rn)) + 1, mask.shape[0] - 1)
        near0 = math.inf
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if mask[j, i]:
                    near0 = min(near0, _square(ax, ay, float(i), float(j)))
        if near0 < rn - eps:  # overlapping at the start: the radius shrinks to the distance
            rn = near0
        best = math.inf
        reach = rn + ln + PRUNE  # a cell farther from the start cannot be entered
        for j in range(j0, j1 + 1):
            fj = float(j)
            for i in range(i0, i1 + 1):
                if not mask[j, i]:
                    continue
                fi = float(i)
                if _square(ax, ay, fi, fj) > reach:
                    continue
                first = math.inf
                for grow_x in (True, False):  # the cell grown along x, then along y
                    gx = rn if grow_x else 0.0
                    gy = 0.0 if grow_x else rn
                    x_in, x_out = _slab(ax, dx, fi - gx, fi + 1.0 + gx, eps)
                    y_in, y_out = _slab(ay, dy, fj - gy, fj + 1.0 + gy, eps)
                    first = min(first, _entry(max(x_in, y_in), min(x_out, y_out), ln, eps))
                for cx, cy in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
                    c_in, c_out = _circle(ax - (fi + cx), ay - (fj + cy), dx, dy, rn)
                    first = min(first, _entry(c_in, c_out, ln, eps))
                best = min(best, first)
        out[n] = best
    return out


@njit
def _stencil_pass(keys, order, xy, rows, side, fill, first, other):  # pragma: no cover
    """
    Count (``fill`` False) or write the candidates of :func:`hash_candidates`.

    For one offset of the stencil the target cells ``keys[k] + offset`` grow with ``k``, so
    the first and last point of each are found by two pointers that only move forward: one
    pass over the points per offset, no bisection.
    """
    m = keys.size
    count = 0
    for o in (0, 1, rows - 1, rows, rows + 1):  # (0, 0), (0, 1), (1, -1), (1, 0), (1, 1)
        lo = 0
        hi = 0
        for k in range(m):
            target = keys[k] + o
            while lo < m and keys[lo] < target:
                lo += 1
            if hi < lo:
                hi = lo
            while hi < m and keys[hi] <= target:
                hi += 1
            p = order[k]
            px, py = xy[p, 0], xy[p, 1]
            for t in range(k + 1 if o == 0 else lo, hi):
                q = order[t]
                if abs(px - xy[q, 0]) < side and abs(py - xy[q, 1]) < side:
                    if fill:
                        first[count] = p
                        other[count] = q
                    count += 1
    return count


@njit
def hash_candidates(keys, order, xy, rows, side):  # pragma: no cover - compiled
    """
    Return the candidate pairs of :func:`.contact._hash_candidates`, robot by robot.

    The same cells (the points sorted by cell key, each cell's four neighbours of the half
    stencil found by pointers that move forward), with a box test on the way: a pair farther
    than ``side`` along an axis is left out here (its distance is larger, the exact test drops
    it anyway).

    :param keys: ``(M,)`` the sorted cell keys (``column * rows + row``).
    :param order: ``(M,)`` the points in that order.
    :param xy: ``(M, 2)`` the points.
    :param rows: the key's stride between columns.
    :param side: the box test's half width (the cell side).
    :returns: ``(first, other)`` indices into ``xy``.
    """
    empty = np.zeros(0, dtype=np.int64)
    count = _stencil_pass(keys, order, xy, rows, side, False, empty, empty)
    first = np.empty(count, dtype=np.int64)
    other = np.empty(count, dtype=np.int64)
    _stencil_pass(keys, order, xy, rows, side, True, first, other)
    return first, other
