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


#: Rays in flight at a time in :func:`grid_distances`.
LANES = 4


@_njit
def grid_distances(flat, stride, w, h, origins, directions, t_max, hit, border,
                   out):  # pragma: no cover - compiled
    """
    Fill ``out`` with each ray's distance (cells) to the boundary of the first occupied cell.

    :data:`LANES` rays are in flight at a time, one step of each in turn: a step waits on a
    table read and the cell index computed from it, and the other rays' steps fill that wait
    (4 rays: about 1.15x the rays/s of 2, measured side by side on the hall and the
    warehouse, 1.7x that of one). Each ray's arithmetic is unchanged, so are its ranges.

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
    o, d = origins, directions
    lanes = LANES
    ray = np.full(lanes, n, dtype=np.int64)  # the ray each lane casts (n: none)
    st = np.full(lanes, _MISS, dtype=np.int64)
    at = np.zeros(lanes, dtype=np.int64)
    ix, iy = np.zeros(lanes, dtype=np.int64), np.zeros(lanes, dtype=np.int64)
    sx, sy = np.ones(lanes, dtype=np.int64), np.ones(lanes, dtype=np.int64)
    t, te = np.zeros(lanes), np.zeros(lanes)
    ivx, ivy, ex, ey = np.zeros(lanes), np.zeros(lanes), np.zeros(lanes), np.zeros(lanes)
    nxt = 0
    for m in range(lanes):
        if nxt < n:
            ray[m] = nxt
            st[m], t[m], te[m], ix[m], iy[m], at[m], ivx[m], ivy[m], ex[m], ey[m], sx[m], \
                sy[m] = _start(stride, w, h, o[nxt, 0], o[nxt, 1], d[nxt, 0], d[nxt, 1], t_max)
            nxt += 1
    busy = True
    while busy:
        busy = False
        for m in range(lanes):
            k = ray[m]
            if k >= n:
                continue
            busy = True
            if st[m] == _GOING:
                st[m], t[m], ix[m], iy[m], at[m] = _step(
                    flat, stride, w, h, o[k, 0], o[k, 1], d[k, 0], d[k, 1], t[m], te[m], ix[m],
                    iy[m], at[m], ivx[m], ivy[m], ex[m], ey[m], sx[m], sy[m], hit, border)
            if st[m] != _GOING:
                out[k] = t[m] if st[m] == _FOUND else math.inf
                ray[m] = nxt
                if nxt < n:
                    st[m], t[m], te[m], ix[m], iy[m], at[m], ivx[m], ivy[m], ex[m], ey[m], \
                        sx[m], sy[m] = _start(stride, w, h, o[nxt, 0], o[nxt, 1], d[nxt, 0],
                                              d[nxt, 1], t_max)
                    nxt += 1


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
def _first_at_least(angles, guess, x):  # pragma: no cover - compiled
    """Return ``searchsorted(angles, x)``: the first index with angle >= ``x``, near ``guess``."""
    n = angles.shape[0]
    i = 0 if not guess >= 0.0 else (n if guess >= n else int(guess))  # NaN: 0
    while i > 0 and angles[i - 1] >= x:
        i -= 1
    while i < n and angles[i] < x:
        i += 1
    return i


@_njit
def _first_above(angles, guess, x):  # pragma: no cover - compiled
    """Return ``searchsorted(angles, x, 'right')``: the first index whose angle is > ``x``."""
    n = angles.shape[0]
    i = 0 if not guess >= 0.0 else (n if guess >= n else int(guess))  # NaN: 0
    while i > 0 and angles[i - 1] > x:
        i -= 1
    while i < n and angles[i] <= x:
        i += 1
    return i


@_njit
def disc_distances_near(origins, yaw, angles, directions, centres, radii, own, reach,
                        out):  # pragma: no cover - compiled
    """
    Lower ``out`` as :func:`disc_distances` does, for beams at increasing angles on each sensor.

    **The broad phase**, built once per call for all its sensors: the discs are sorted
    (counting sort) into square buckets of edge ``s = 1.001 (max(reach, 0) + max r) + 1e-9``;
    a disc that can be within ``reach`` of a sensor, or hold it, has its centre within
    ``s / 1.001`` of it, so in the sensor's bucket or the eight around it. Discs with a
    non-finite centre never lower a range and are left out; with more buckets than
    ``16 K + 64`` (discs spread far apart, or an infinite reach), all discs share one bucket.
    The order in which the discs are tried changes no range (a range is the least root, or 0
    inside a disc).

    **Each disc near** is tried only on the beams within its angular half-width
    ``asin(r / d)`` (plus 1e-6 rad) of its bearing: ``searchsorted``'s indices, found from the
    index the even spacing predicts and moved to their exact place. On those beams the
    arithmetic is :func:`disc_distances`'s, so the ranges are the same; the beams left out miss
    the disc by far more than rounding (at 1e-6 rad outside the tangent, ``b^2 - c`` is below
    ``-2e-6 r sqrt(d^2 - r^2)``). A beam whose range is already at most
    ``d - r - 1e-6 (1 + d)`` is not tried: the root is at least ``d - r`` less its rounding
    (below ``1e-7 d``, even at a tangent), so it would not lower that range.

    :param origins: ``(R, 2)`` sensor positions (m).
    :param yaw: ``(R,)`` sensor headings (rad): beam ``b`` points at ``yaw + angles[b]``.
    :param angles: ``(B,)`` strictly increasing beam angles on the sensor (rad), ``B >= 2``;
        ``|angle| + |yaw|`` at most 1e6 rad (:func:`.raycast.cast` checks it), so that the
        fans' bounds round far below their 1e-6 rad margin.
    :param directions: ``(R, B, 2)`` the beams' unit directions, ``cos`` and ``sin`` of those.
    :param centres: ``(K, 2)`` disc centres (m).
    :param radii: ``(K,)`` disc radii (m).
    :param own: ``(R,)`` index of each sensor's own disc, left out (-1: none).
    :param reach: discs beyond this distance (m) are not looked at.
    :param out: ``(R, B)`` ranges (m), lowered in place where a disc is nearer.
    """
    finite, one, nx, ny, nxi, nyi, x0, y0, s, start, order = disc_buckets(centres, radii, reach)
    if finite == 0:
        return
    for r in range(origins.shape[0]):
        _lower_sensor(r, origins, yaw, angles, directions, centres, radii, own, reach, out[r],
                      one, nx, ny, nxi, nyi, x0, y0, s, start, order)


@_njit
def disc_buckets(centres, radii, reach):  # pragma: no cover - compiled
    """
    Build the broad phase of :func:`disc_distances_near` once, for every sensor of a cast.

    :param centres: ``(K, 2)`` disc centres (m).
    :param radii: ``(K,)`` disc radii (m).
    :param reach: discs beyond this distance (m) are not looked at.
    :returns: ``(finite, one, nx, ny, nxi, nyi, x0, y0, s, start, order)``: how many discs
        have a finite centre (0: no disc lowers a range, and the rest is not read), whether
        all share one bucket, the bucket counts (as floats, then as ints), the lower corner,
        the bucket edge ``s``, and the counting sort (each bucket's first index into
        ``order``, then ``order``, the discs bucket by bucket).
    """
    k_count = centres.shape[0]
    r_max = 0.0
    x0, y0, x1, y1 = math.inf, math.inf, -math.inf, -math.inf
    finite = 0
    for k in range(k_count):
        x, y = centres[k, 0], centres[k, 1]
        if math.isfinite(x) and math.isfinite(y):
            finite += 1
            x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
            r_max = max(r_max, radii[k])
    s = 1.001 * (max(reach, 0.0) + r_max) + 1e-9
    nx, ny = math.inf, math.inf
    if finite > 0 and s > 0.0 and math.isfinite(s):
        nx = math.floor((x1 - x0) / s) + 1.0
        ny = math.floor((y1 - y0) / s) + 1.0
    one = not nx * ny <= 16.0 * k_count + 64.0  # NaN too
    nxi, nyi = (1, 1) if one else (int(nx), int(ny))
    start = np.zeros(nxi * nyi + 1, dtype=np.int64)
    bucket = np.full(k_count, -1, dtype=np.int64)
    for k in range(k_count):
        x, y = centres[k, 0], centres[k, 1]
        if math.isfinite(x) and math.isfinite(y):
            bucket[k] = 0 if one else (min(int((y - y0) / s), nyi - 1) * nxi
                                       + min(int((x - x0) / s), nxi - 1))
            start[bucket[k] + 1] += 1
    for c in range(nxi * nyi):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(finite, dtype=np.int64)
    for k in range(k_count):
        if bucket[k] >= 0:
            order[fill[bucket[k]]] = k
            fill[bucket[k]] += 1
    return finite, one, nx, ny, nxi, nyi, x0, y0, s, start, order


@_njit
def _lower_sensor(r, origins, yaw, angles, directions, centres, radii, own, reach, row, one, nx,
                  ny, nxi, nyi, x0, y0, s, start, order):  # pragma: no cover - compiled
    """Lower ``row``, sensor ``r``'s ``(B,)`` ranges, to the discs of :func:`disc_buckets`."""
    two_pi = 2.0 * math.pi
    b_count = angles.shape[0]
    first, last = angles[0], angles[b_count - 1]
    per_beam = (b_count - 1) / (last - first)
    i_lo, i_hi, j_lo, j_hi = 0, 0, 0, 0
    if not one:
        qx = math.floor((origins[r, 0] - x0) / s)
        qy = math.floor((origins[r, 1] - y0) / s)
        if not (-1.0 <= qx <= nx and -1.0 <= qy <= ny):  # NaN too: no disc near
            return
        i_lo, i_hi = max(int(qx) - 1, 0), min(int(qx) + 1, nxi - 1)
        j_lo, j_hi = max(int(qy) - 1, 0), min(int(qy) + 1, nyi - 1)
    for j in range(j_lo, j_hi + 1):
        for i in range(i_lo, i_hi + 1):
            c = j * nxi + i
            for m in range(start[c], start[c + 1]):
                k = order[m]
                if k == own[r]:
                    continue
                rx = centres[k, 0] - origins[r, 0]
                ry = centres[k, 1] - origins[r, 1]
                cc = (rx * rx + ry * ry) - radii[k] * radii[k]
                if cc <= 0.0:  # inside the disc: every beam sees 0
                    for b in range(b_count):
                        row[b] = 0.0
                    return
                dist = math.sqrt(rx * rx + ry * ry)
                if dist - radii[k] > reach or not math.isfinite(dist):  # no finite root
                    continue
                lowest = dist - radii[k] - 1e-6 * (1.0 + dist)
                half = math.asin(min(radii[k] / dist, 1.0)) + 1e-6
                bearing = math.atan2(ry, rx) - yaw[r]
                if not math.isfinite(bearing):  # a NaN heading: NaN beams, no root
                    continue
                m_lo = math.ceil((first - bearing - half) / two_pi)
                m_hi = math.floor((last - bearing + half) / two_pi)
                for turn in range(m_lo, m_hi + 1):
                    lo = bearing - half + two_pi * turn
                    hi = bearing + half + two_pi * turn
                    b0 = _first_at_least(angles, math.ceil((lo - first) * per_beam), lo)
                    b1 = _first_above(angles, math.floor((hi - first) * per_beam) + 1.0, hi)
                    for b in range(b0, b1):
                        if row[b] <= lowest:
                            continue
                        bb = directions[r, b, 0] * rx + directions[r, b, 1] * ry
                        disc = bb * bb - cc
                        if disc >= 0.0:
                            t = bb - math.sqrt(disc)
                            if 0.0 <= t < row[b]:
                                row[b] = t


#: Sides of :func:`cast_share`: from the front, from the back, every chunk not yet done.
FRONT, BACK, REST = 0, 1, 2


@_njit
def _cast_chunk(a, b, flat, stride, w, h, cells_origins, grid_dirs, t_max, hit, border, res,
                grid_on, xy, yaw, angles, dirs, centres, radii, own, reach, discs_on, one, nx,
                ny, nxi, nyi, x0, y0, s, start, order, cells, rows, out):  # pragma: no cover
    """
    Cast sensors ``a`` to ``b`` (exclusive) of a plan: the grid, then the discs, then copy.

    The rows are cast in this thread's own ``cells`` and ``rows`` (at least ``(b - a) B``
    each) and only then copied into ``out``, the plan's: a thread that casts the same chunk at
    once writes there the same final values, never a grid range over the other's lowering.
    """
    b_count = angles.shape[0]
    m = b - a
    if grid_on:
        lo, hi = a * b_count, b * b_count
        grid_distances(flat, stride, w, h, cells_origins[lo:hi], grid_dirs[lo:hi], t_max, hit,
                       border, cells[:m * b_count])
        for i in range(m):
            for k in range(b_count):
                rows[i, k] = cells[i * b_count + k] * res
    else:
        for i in range(m):
            for k in range(b_count):
                rows[i, k] = math.inf
    if discs_on:
        for i in range(m):
            _lower_sensor(a + i, xy, yaw, angles, dirs, centres, radii, own, reach, rows[i],
                          one, nx, ny, nxi, nyi, x0, y0, s, start, order)
    for i in range(m):
        for k in range(b_count):
            out[a + i, k] = rows[i, k]


@_njit
def cast_share(flat, stride, w, h, cells_origins, grid_dirs, t_max, hit, border, res, grid_on,
               xy, yaw, angles, dirs, centres, radii, own, reach, discs_on, one, nx, ny, nxi,
               nyi, x0, y0, s, start, order, out, chunk, claimed, done,
               side):  # pragma: no cover - compiled
    """
    Cast the chunks of a plan's sensors that no other thread claimed, from one end of the list.

    The sensors go in chunks of ``chunk``. A thread claims chunk ``c`` by reading
    ``claimed[c]`` as 0 and setting it, then casts it and sets ``done[c]``; a claimed chunk is
    skipped. Two threads that read the same 0 at once both cast it, each in its own buffers
    (:func:`_cast_chunk`), and both copy the same values into the same rows; a chunk is never
    left out, since a thread skips only a chunk some thread claimed, and that thread casts it.
    ``side`` :data:`FRONT` goes up the list (the workers), :data:`BACK` down it (the tick's
    thread), :data:`REST` casts every chunk not yet done, claimed or not (alone, or after the
    workers ended: a worker that failed in a chunk left it claimed and not done).

    The arithmetic of each sensor is that of :func:`grid_distances` (the rays), the product
    by the resolution of :func:`.raycast.cast`, then :func:`disc_distances_near` (the discs, with
    the broad phase :func:`disc_buckets` built once for the plan): the same ranges as one
    :func:`.raycast.cast` call, whatever the chunks and the threads.

    :param chunk: sensors per chunk (>= 1).
    :param claimed: ``(C,)`` uint8, the chunks a thread took.
    :param done: ``(C,)`` uint8, the chunks cast.
    :param side: :data:`FRONT`, :data:`BACK` or :data:`REST`.
    """
    n = out.shape[0]
    count = claimed.shape[0]
    b_count = angles.shape[0]
    m = min(chunk, n)
    cells = np.empty(m * b_count if grid_on else 0)  # this thread's: see _cast_chunk
    rows = np.empty((m, b_count))
    for q in range(count):
        c = q if side != BACK else count - 1 - q
        if side == REST:
            if done[c]:
                continue
        elif claimed[c]:
            continue
        claimed[c] = 1
        a = c * chunk
        _cast_chunk(a, min(a + chunk, n), flat, stride, w, h, cells_origins, grid_dirs, t_max,
                    hit, border, res, grid_on, xy, yaw, angles, dirs, centres, radii, own, reach,
                    discs_on, one, nx, ny, nxi, nyi, x0, y0, s, start, order, cells, rows,
                    out)
        done[c] = 1
