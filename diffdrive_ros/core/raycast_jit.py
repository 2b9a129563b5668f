"""
The compiled twin of :mod:`.raycast`'s numpy loops: the same steps, ray by ray, by numba.

Importing this module imports numba (``numba.njit(cache=True, nogil=True)``); it raises
``ImportError`` where numba is missing, and :mod:`.raycast` then keeps its numpy path. Each
kernel does the arithmetic of its numpy twin in the same order, so the two give the same
ranges (``test/core/test_raycast.py`` holds them equal, to 1e-9 m).

Cache: numba writes the compiled code next to this file (``__pycache__``), or, where the
package directory is not writable (an install under ``/opt/ros``), in the user's cache
directory (``~/.cache/numba``), or in ``NUMBA_CACHE_DIR`` if set. Where neither can be
written, the kernels compile once per process instead of loading (a few seconds on an idle
machine; 12 s were measured at load 11 on two cores). The step helpers are compiled as their
own functions rather than inlined by numba (``inline='always'``): that compiles three times
faster (12 s against 36 s), for about 15 % fewer rays/s (3.6 against 4.2 million per
CPU-second, measured side by side).
"""

import math

import numpy as np

from .jit import njit as _njit


# A ray's state between steps: (status, t, t_end, ix, iy, at, inv_x, inv_y, ex, ey, sx, sy),
# status 0 going, 1 no hit, 2 hit at t; (ix, iy) its cell, ``at`` that cell in the flat table.
_GOING, _MISS, _FOUND = 0, 1, 2


@_njit
def _locate(o, d, t, size):  # pragma: no cover - compiled
    """Return the cell index along one axis at ``o + t d`` (a tie goes to the cell ahead)."""
    p = o + t * d
    idx = np.ceil(p) - 1.0 if d < 0.0 else np.floor(p)
    return int(min(max(idx, 0.0), size - 1.0))


@_njit
def _start(stride, w, h, ox, oy, dx, dy, t_max):  # pragma: no cover - compiled
    """Clip a ray to the grid's rectangle ``[0, w] x [0, h]``; return its first state."""
    inf = math.inf
    never = 1e300  # along a flat axis: (ix + 1e300) * 1e300 is +inf, never crossed
    # a NaN or infinite origin or direction has no return (and must never index the table)
    status = _GOING if (math.isfinite(ox) and math.isfinite(oy) and math.isfinite(dx)
                        and math.isfinite(dy)) else _MISS
    inv_x, lox, hix, ex = never, -inf, inf, never
    if dx != 0.0:
        inv_x = 1.0 / dx
        t1 = (0.0 - ox) * inv_x
        t2 = (w - ox) * inv_x
        lox, hix = min(t1, t2), max(t1, t2)
        # the next grid line along x is crossed at (ix + ex) * inv_x, ex = [dx > 0] - ox
        ex = (1.0 if dx > 0.0 else 0.0) - ox
    elif not 0.0 <= ox <= w:
        status = _MISS
    inv_y, loy, hiy, ey = never, -inf, inf, never
    if dy != 0.0:
        inv_y = 1.0 / dy
        t1 = (0.0 - oy) * inv_y
        t2 = (h - oy) * inv_y
        loy, hiy = min(t1, t2), max(t1, t2)
        ey = (1.0 if dy > 0.0 else 0.0) - oy
    elif not 0.0 <= oy <= h:
        status = _MISS
    t = max(max(lox, loy), 0.0)
    t_end = min(min(hix, hiy), t_max)
    if not t <= t_end or not math.isfinite(t):
        status = _MISS
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    ix, iy, at = 0, 0, 0
    if status == _GOING:
        ix = _locate(ox, dx, t, w)
        iy = _locate(oy, dy, t, h)
        at = (iy + 1) * stride + ix + 1
    return status, t, t_end, ix, iy, at, inv_x, inv_y, ex, ey, sx, sy


@_njit
def _step(flat, stride, w, h, ox, oy, dx, dy, t, t_end, ix, iy, at, inv_x, inv_y, ex, ey, sx,
          sy, hit, border):  # pragma: no cover - compiled
    """Take one jump or one exact cell step; return ``(status, t, ix, iy, at)``."""
    code = flat[at]
    if code == hit:
        return _FOUND, t, ix, iy, at
    if code > 0:  # a free-field jump: no occupied point nearer than `code` cells
        t = t + code
        if not t <= t_end:
            return _MISS, t, ix, iy, at
        ix = _locate(ox, dx, t, w)
        iy = _locate(oy, dy, t, h)
        return _GOING, t, ix, iy, (iy + 1) * stride + ix + 1
    # one exact Amanatides-Woo step out of the current cell, from the ray's origin
    tx = (ix + ex) * inv_x
    ty = (iy + ey) * inv_y
    if tx <= ty:
        t_step, nat, nix, niy = max(tx, t), at + sx, ix + sx, iy
    else:
        t_step, nat, nix, niy = max(ty, t), at + sy * stride, ix, iy + sy
    ncode = flat[nat]
    if ncode == border or not t_step <= t_end:
        return _MISS, t, ix, iy, at
    if ncode == hit:
        return _FOUND, t_step, ix, iy, at
    return _GOING, t_step, nix, niy, nat


@_njit
def grid_distances(flat, stride, w, h, origins, directions, t_max, hit, border,
                   out):  # pragma: no cover - compiled
    """
    Fill ``out`` with each ray's distance (cells) to the boundary of the first occupied cell.

    Two rays are in flight at a time, one step of each in turn: a step waits on a table read
    and the cell index computed from it, and the other ray's step fills part of that wait
    (about 1.1x the rays/s of one ray at a time). Each ray's arithmetic is unchanged.

    :param flat: the padded step table (:func:`.raycast.step_table`), flattened.
    :param stride: its row length, ``width + 2``.
    :param w: grid width (cells).
    :param h: grid height (cells).
    :param origins: ``(N, 2)`` ray origins in grid units.
    :param directions: ``(N, 2)`` unit directions in the grid frame.
    :param t_max: the longest distance of interest (cells).
    :param hit: the table's code of an occupied cell.
    :param border: the table's code of the border outside the grid.
    :param out: ``(N,)`` float64, written with the distances, ``+inf`` for no hit.
    """
    n = origins.shape[0]
    if n == 0:
        return
    o, d = origins, directions
    ka, kb, nxt = 0, 1, 2
    sa, ta, tea, ixa, iya, ata, ivxa, ivya, exa, eya, sxa, sya = _start(
        stride, w, h, o[0, 0], o[0, 1], d[0, 0], d[0, 1], t_max)
    sb, tb, teb, ixb, iyb, atb, ivxb, ivyb, exb, eyb, sxb, syb = _MISS, 0.0, 0.0, 0, 0, 0, \
        0.0, 0.0, 0.0, 0.0, 1, 1
    if n > 1:
        sb, tb, teb, ixb, iyb, atb, ivxb, ivyb, exb, eyb, sxb, syb = _start(
            stride, w, h, o[1, 0], o[1, 1], d[1, 0], d[1, 1], t_max)
    while ka < n or kb < n:
        if ka < n:
            if sa == _GOING:
                sa, ta, ixa, iya, ata = _step(
                    flat, stride, w, h, o[ka, 0], o[ka, 1], d[ka, 0], d[ka, 1], ta, tea, ixa,
                    iya, ata, ivxa, ivya, exa, eya, sxa, sya, hit, border)
            if sa != _GOING:
                out[ka] = ta if sa == _FOUND else math.inf
                ka, nxt = nxt, nxt + 1
                if ka < n:
                    sa, ta, tea, ixa, iya, ata, ivxa, ivya, exa, eya, sxa, sya = _start(
                        stride, w, h, o[ka, 0], o[ka, 1], d[ka, 0], d[ka, 1], t_max)
        if kb < n:
            if sb == _GOING:
                sb, tb, ixb, iyb, atb = _step(
                    flat, stride, w, h, o[kb, 0], o[kb, 1], d[kb, 0], d[kb, 1], tb, teb, ixb,
                    iyb, atb, ivxb, ivyb, exb, eyb, sxb, syb, hit, border)
            if sb != _GOING:
                out[kb] = tb if sb == _FOUND else math.inf
                kb, nxt = nxt, nxt + 1
                if kb < n:
                    sb, tb, teb, ixb, iyb, atb, ivxb, ivyb, exb, eyb, sxb, syb = _start(
                        stride, w, h, o[kb, 0], o[kb, 1], d[kb, 0], d[kb, 1], t_max)


@_njit
def disc_distances(origins, directions, centres, radii, own, reach, out):  # pragma: no cover
    """
    Lower ``out`` to each beam's distance to the nearest disc: ``|o + t u - c| = r``.

    Discs whose nearest point is farther than ``reach`` from a sensor are skipped (they cannot
    lower a range that is already within ``reach``; the caller passes ``range_max``).

    :param origins: ``(R, 2)`` sensor positions (m).
    :param directions: ``(R, B, 2)`` unit beam directions.
    :param centres: ``(K, 2)`` disc centres (m).
    :param radii: ``(K,)`` disc radii (m).
    :param own: ``(R,)`` index of each sensor's own disc, left out (-1: none).
    :param reach: discs beyond this distance (m) are not looked at.
    :param out: ``(R, B)`` ranges (m), lowered in place where a disc is nearer.
    """
    k_count = centres.shape[0]
    near = np.empty(k_count, dtype=np.int64)
    for r in range(origins.shape[0]):
        n = 0
        for k in range(k_count):
            if k == own[r]:
                continue
            rx = centres[k, 0] - origins[r, 0]
            ry = centres[k, 1] - origins[r, 1]
            if math.sqrt(rx * rx + ry * ry) - radii[k] <= reach:
                near[n] = k
                n += 1
        if n == 0:
            continue
        for b in range(directions.shape[1]):
            ux = directions[r, b, 0]
            uy = directions[r, b, 1]
            best = out[r, b]
            for m in range(n):
                k = near[m]
                rx = centres[k, 0] - origins[r, 0]
                ry = centres[k, 1] - origins[r, 1]
                cc = (rx * rx + ry * ry) - radii[k] * radii[k]
                if cc <= 0.0:  # inside the disc
                    best = 0.0
                    break
                bb = ux * rx + uy * ry
                disc = bb * bb - cc
                if disc >= 0.0:
                    t = bb - math.sqrt(disc)
                    if 0.0 <= t < best:
                        best = t
            out[r, b] = best


@_njit
def disc_distances_fan(origins, yaw, angles, directions, centres, radii, own, reach,
                       out):  # pragma: no cover - compiled
    """
    Lower ``out`` as :func:`disc_distances` does, for beams at increasing angles on each sensor.

    A disc is tried only on the beams within its angular half-width ``asin(r / d)`` (plus
    1e-6 rad) of its bearing, found by bisection, so the cost grows with the beams that can
    meet it.

    On those beams the arithmetic is :func:`disc_distances`'s, so the ranges are the same; the
    beams left out miss the disc by far more than rounding (at 1e-6 rad outside the tangent,
    ``b^2 - c`` is below ``-2e-6 r sqrt(d^2 - r^2)``).

    :param origins: ``(R, 2)`` sensor positions (m).
    :param yaw: ``(R,)`` sensor headings (rad): beam ``b`` points at ``yaw + angles[b]``.
    :param angles: ``(B,)`` strictly increasing beam angles on the sensor (rad).
    :param directions: ``(R, B, 2)`` the beams' unit directions, ``cos`` and ``sin`` of those.
    :param centres: ``(K, 2)`` disc centres (m).
    :param radii: ``(K,)`` disc radii (m).
    :param own: ``(R,)`` index of each sensor's own disc, left out (-1: none).
    :param reach: discs beyond this distance (m) are not looked at.
    :param out: ``(R, B)`` ranges (m), lowered in place where a disc is nearer.
    """
    two_pi = 2.0 * math.pi
    b_count = angles.shape[0]
    first, last = angles[0], angles[b_count - 1]
    for r in range(origins.shape[0]):
        for k in range(centres.shape[0]):
            if k == own[r]:
                continue
            rx = centres[k, 0] - origins[r, 0]
            ry = centres[k, 1] - origins[r, 1]
            cc = (rx * rx + ry * ry) - radii[k] * radii[k]
            if cc <= 0.0:  # inside the disc: every beam sees 0
                for b in range(b_count):
                    out[r, b] = 0.0
                break
            dist = math.sqrt(rx * rx + ry * ry)
            if dist - radii[k] > reach:
                continue
            half = math.asin(min(radii[k] / dist, 1.0)) + 1e-6
            bearing = math.atan2(ry, rx) - yaw[r]
            m_lo = math.ceil((first - bearing - half) / two_pi)
            m_hi = math.floor((last - bearing + half) / two_pi)
            for m in range(m_lo, m_hi + 1):
                lo = bearing - half + two_pi * m
                hi = bearing + half + two_pi * m
                for b in range(np.searchsorted(angles, lo), np.searchsorted(angles, hi, 'right')):
                    bb = directions[r, b, 0] * rx + directions[r, b, 1] * ry
                    disc = bb * bb - cc
                    if disc >= 0.0:
                        t = bb - math.sqrt(disc)
                        if 0.0 <= t < out[r, b]:
                            out[r, b] = t
