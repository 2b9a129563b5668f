"""
Laser ranges by ray casting on a :class:`.grid.Grid`, vectorised over robots x beams.

Numpy only. Every range is the exact distance along the beam to the *boundary* of the first
occupied cell it enters (or to the first disc it meets), not a cell-centre distance:

- **Cell traversal** (``method='traverse'``): Amanatides and Woo, "A Fast Voxel Traversal
  Algorithm for Ray Tracing" (Eurographics 1987), one cell per step. The crossing of the
  boundary into cell ``(i, j)`` is computed from the ray's origin, ``t = (k - o) / d`` for the
  grid line ``k``, so a hit costs one rounding. nav2_loopback_sim walks the same cells with a
  line iterator per beam in Python and reports ``|cell - start cell| * resolution``, which
  comes in steps of one cell; here all rays advance together, one numpy step per cell.
- **Ray marching** (``method='march'``, the default): the RM method of Walsh and Karaman's
  RangeLibc (after Perlin and Hoffert's hypertexture marching) on :attr:`.grid.Grid.free_field`.
  Where the field of the current cell is ``F > 0`` cells, no occupied point is nearer than
  ``F`` to any point of that cell, so the ray jumps ``F`` cells at once; where ``F = 0`` it
  takes one exact Amanatides-Woo step. The answer is the same as the traversal's (jumps
  never pass an occupied cell; hits are always entries found by a traversal step, or a jump
  that ends exactly on a boundary), with far fewer steps in open space. RangeLibc's RM stops
  at a distance threshold and is approximate; the exact finish is what this adds.
  ``bench/scan.py`` measures both (CDDT, RangeLibc's fastest CPU method, quantises the
  beam angle, so it cannot be exact and is not offered).

Cells outside the grid are free, so a ray that leaves the grid's rectangle has no return.
Other robots are discs: the nearer root of ``|o + t u - c|^2 = r^2``. A sensor's own disc
(``own``) is left out. Compiled, the discs come from a broad phase built once per call for all
its sensors (buckets of ``range_max`` plus the largest radius: a sensor tries the discs of its
bucket and the eight around it, not all K), each on its own fan of beams. Out-of-range values
follow REP 117: ``+inf`` for no return within ``range_max``, ``-inf`` for a return nearer than
``range_min`` (nav2_loopback_sim's ``use_inf: false`` alternative is the ``no_return``
argument).

**Two engines, one answer.** Where numba can be imported, the loops run compiled, ray by ray
(:mod:`.raycast_jit`, the same arithmetic in the same order); otherwise, or with
``jit=False``, they run as the numpy code here, all rays at once. ``jit=None`` (the default)
takes numba when it is there; ``jit=True`` requires it. The two give the same ranges
(``test_numba_and_numpy_give_the_same_ranges``); ``bench/scan.py`` measures both.
"""

import math
from types import ModuleType
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike

from . import jit
from .grid import Grid

METHODS = ('march', 'traverse')
_DISC_CHUNK = 1 << 20
_NEAR_FROM = 64  # discs above which numpy looks for the near ones sensor by sensor
_ENGINE = 'raycast_jit'


def jit_available() -> bool:
    """
    Whether the numba kernels can be used here (numba imports).

    :returns: ``True`` when ``jit=None`` runs compiled.
    """
    return jit.available(_ENGINE)


def warm_up() -> bool:
    """
    Load (or compile) the numba kernels now, so that the first scan does not wait for them.

    The first compiled call in a process imports numba and loads its on-disk cache: about a
    second on an idle machine, several on a loaded one; a node can call this at start-up.

    :returns: whether the numba engine is available (``False``: numpy is used).
    """
    if not jit.available(_ENGINE):
        return False
    for angles in ([0.0], [0.0, 0.1]):  # the discs' two kernels: any beams, increasing beams
        cast(Grid(np.zeros((2, 2), np.int8), 1.0), [[0.5, 0.5, 0.0]], angles, 4.0,
             centres=[[1.5, 0.5]], radii=0.2, jit=True)
    return True


def _kernels(use: Optional[bool]) -> Optional[ModuleType]:
    """Return the numba kernels for ``use`` (``None``: if importable), or ``None`` for numpy."""
    return jit.engine(_ENGINE, use)


def beam_angles(angle_min: float, angle_max: float, angle_increment: float) -> np.ndarray:
    """
    Return the beam angles of a ``sensor_msgs/LaserScan``: ``angle_min + k * increment``.

    Beams run while the angle stays at most ``angle_max`` (to 1e-9 of an increment), as the
    message defines them; for a full turn give ``angle_max = angle_min + 2 pi - increment``.

    :param angle_min: first beam (rad).
    :param angle_max: last beam at most (rad), >= ``angle_min``.
    :param angle_increment: step between beams (rad), > 0.
    :returns: the ``(B,)`` angles on the sensor frame.
    :raises ValueError: on ``angle_max < angle_min`` or an increment that is not > 0.
    """
    if not (math.isfinite(angle_increment) and angle_increment > 0.0):
        raise ValueError(f'angle_increment must be > 0, not {angle_increment!r}')
    if not (math.isfinite(angle_min) and math.isfinite(angle_max) and angle_max >= angle_min):
        raise ValueError(f'angle_max ({angle_max!r}) must be >= angle_min ({angle_min!r})')
    n = int(math.floor((angle_max - angle_min) / angle_increment + 1e-9)) + 1
    return angle_min + angle_increment * np.arange(n)


def sensor_poses(poses: ArrayLike, mount: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """
    Sensor poses in ``map`` from body poses and a mount ``[x, y, yaw]`` on ``base_link``.

    :param poses: ``(R, 3)`` body poses ``[x, y, theta]``.
    :param mount: the sensor's pose on the body.
    :returns: ``(R, 3)`` sensor poses.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    mx, my, myaw = (float(v) for v in mount)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    return np.stack([p[:, 0] + c * mx - s * my, p[:, 1] + s * mx + c * my, p[:, 2] + myaw], 1)


def _axis(o: np.ndarray, d: np.ndarray, size: int):
    """Return per axis the reciprocal direction and the slab interval against ``[0, size]``."""
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), np.inf)
        t1 = (0.0 - o) * inv
        t2 = (size - o) * inv
    flat = d == 0.0
    inside = (o >= 0.0) & (o <= size)
    lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return inv, lo, hi


def _locate(o: np.ndarray, d: np.ndarray, t: np.ndarray, size: int) -> np.ndarray:
    """Return the cell index along one axis at ``o + t d`` (a tie goes to the cell ahead)."""
    p = o + t * d
    idx = np.where(d < 0.0, np.ceil(p) - 1.0, np.floor(p))
    return np.minimum(np.maximum(idx, 0.0), size - 1.0)


_HIT = 255
_OUT = 254
_NEVER = 1e300


def step_table(grid: Grid, method: str = 'march') -> np.ndarray:
    """
    Build the one table a ray step reads: per cell, how far it may jump, or a hit.

    ``255`` marks an occupied cell, ``254`` the one-cell border outside the grid, and other
    values the free field (``'march'``) or 0 (``'traverse'``). Shape ``(height + 2, width + 2)``.

    :param grid: the grid.
    :param method: one of :data:`METHODS`.
    :returns: the padded ``uint8`` table.
    """
    if method not in METHODS:
        raise ValueError(f'method must be one of {METHODS}, not {method!r}')
    field = grid.free_field if method == 'march' else None  # its build's transients first
    table = np.full((grid.height + 2, grid.width + 2), _OUT, dtype=np.uint8)
    inner = table[1:-1, 1:-1]  # written in place: no transient beyond the table
    if field is not None:
        np.minimum(field, _OUT - 1, out=inner)
    else:
        inner[...] = 0
    inner[grid.occupied] = _HIT
    return table


def _table_of(grid: Grid, method: str, table: Optional[np.ndarray]) -> np.ndarray:
    """Return ``table``, or build it, once checked to be the step table of ``grid``'s shape."""
    if table is None:
        table = step_table(grid, method)
    w, h = grid.width, grid.height
    if table.shape != (h + 2, w + 2) or table.dtype != np.uint8:
        raise ValueError(f'table must be the uint8 step_table of this grid, shape {(h + 2, w + 2)}'
                         f', not {table.dtype} {table.shape}')
    return table


def grid_distances(grid: Grid, origins: np.ndarray, directions: np.ndarray, t_max: float,
                   method: str = 'march', table: Optional[np.ndarray] = None, *,
                   jit: Optional[bool] = None) -> np.ndarray:
    """
    Distance along each ray, in cells, to the boundary of the first occupied cell.

    Compiled (numba), each ray runs its own loop of jumps and exact cell steps. In numpy, all
    rays advance together, one jump or one exact cell step per ray and loop pass; finished rays
    stay (frozen) until half are finished, then leave in one gather.

    :param grid: the grid.
    :param origins: ``(N, 2)`` ray origins in grid units.
    :param directions: ``(N, 2)`` unit directions in the grid frame.
    :param t_max: the longest distance of interest (cells).
    :param method: ``'march'`` (free-field jumps plus exact steps) or ``'traverse'``.
    :param table: :func:`step_table` of ``grid`` and ``method``, if already built.
    :param jit: numba (``True``), numpy (``False``) or numba where it imports (``None``).
    :returns: ``(N,)`` distances (cells), ``+inf`` where nothing is hit within ``t_max``.
    :raises ValueError: on an unknown method or a table not of this grid's shape.
    """
    table = _table_of(grid, method, table)
    w, h = grid.width, grid.height
    kernels = _kernels(jit)
    if kernels is not None:
        out = np.empty(origins.shape[0])
        kernels.grid_distances(np.ascontiguousarray(table).reshape(-1), w + 2, w, h,
                               np.ascontiguousarray(origins, dtype=float),
                               np.ascontiguousarray(directions, dtype=float), float(t_max),
                               _HIT, _OUT, out)
        return out
    flat = table.reshape(-1)
    stride = float(w + 2)
    ox, oy = origins[:, 0], origins[:, 1]
    dx, dy = directions[:, 0], directions[:, 1]
    inv_x, lox, hix = _axis(ox, dx, w)
    inv_y, loy, hiy = _axis(oy, dy, h)
    t_in = np.maximum(np.maximum(lox, loy), 0.0)
    t_end = np.minimum(np.minimum(hix, hiy), t_max)
    out = np.full(origins.shape[0], np.inf)
    idx = np.flatnonzero(t_in <= t_end)
    ray = idx
    ox, oy, dx, dy, t_end, t = ox[idx], oy[idx], dx[idx], dy[idx], t_end[idx], t_in[idx]
    bx, by = (dx > 0.0).astype(float), (dy > 0.0).astype(float)
    sx, sy = 2.0 * bx - 1.0, 2.0 * by - 1.0
    # the next grid line along x is crossed at (ix + ex) * ivx, ex = [dx > 0] - ox; along a
    # flat axis (d = 0) it must never be: ex = ivx = 1e300 make the product +inf
    ex = np.where(dx == 0.0, _NEVER, bx - ox)
    ey = np.where(dy == 0.0, _NEVER, by - oy)
    ivx = np.where(dx == 0.0, _NEVER, inv_x[idx])
    ivy = np.where(dy == 0.0, _NEVER, inv_y[idx])
    ix, iy = _locate(ox, dx, t, w), _locate(oy, dy, t, h)
    live = np.ones(ray.size, dtype=bool)
    while ray.size:
        code = flat[((iy + 1.0) * stride + (ix + 1.0)).astype(np.intp)]
        hit = (code == _HIT) & live
        # one exact Amanatides-Woo step out of the current cell, from the ray's origin
        with np.errstate(over='ignore'):
            tx = (ix + ex) * ivx
            ty = (iy + ey) * ivy
        along_x = tx <= ty
        t_step = np.maximum(np.minimum(tx, ty), t)
        nix = ix + along_x * sx
        niy = iy + ~along_x * sy
        ncode = flat[((niy + 1.0) * stride + (nix + 1.0)).astype(np.intp)]
        jumping = (code > 0) & (code != _HIT)
        t_jump = t + code
        going = (ncode != _OUT) & (t_step <= t_end)
        entered = live & ~jumping & ~hit & going & (ncode == _HIT)
        out[ray[hit]] = t[hit]
        out[ray[entered]] = t_step[entered]
        live &= np.where(jumping, t_jump <= t_end, going & (ncode != _HIT)) & ~hit
        t = np.where(jumping, t_jump, t_step)
        # a jump lands anywhere: find its cell again; a step moved to the next cell
        ix = np.where(live, np.where(jumping, _locate(ox, dx, t, w), nix), ix)
        iy = np.where(live, np.where(jumping, _locate(oy, dy, t, h), niy), iy)
        n_live = np.count_nonzero(live)
        if n_live < ray.size // 2 or n_live == 0:  # compact now and then: a gather is dear
            k = np.flatnonzero(live)
            ray, ox, oy, dx, dy, ivx, ivy = (a[k] for a in (ray, ox, oy, dx, dy, ivx, ivy))
            t_end, t, ix, iy, ex, ey, sx, sy = (a[k] for a in (t_end, t, ix, iy, ex, ey, sx, sy))
            live = live[k]
    return out


def disc_distances(origins: np.ndarray, directions: np.ndarray, centres: ArrayLike,
                   radii: ArrayLike, own: Optional[ArrayLike] = None, *,
                   jit: Optional[bool] = None, out: Optional[np.ndarray] = None,
                   reach: float = math.inf) -> np.ndarray:
    """
    Distance along each beam to the nearest disc: the first root of ``|o + t u - c| = r``.

    :param origins: ``(R, 2)`` sensor positions (m).
    :param directions: ``(R, B, 2)`` unit beam directions.
    :param centres: ``(K, 2)`` disc centres (m).
    :param radii: ``(K,)`` disc radii (m), or one radius; each >= 0.
    :param own: ``(R,)`` index of each sensor's own disc, left out (-1: none).
    :param jit: numba (``True``), numpy (``False``) or numba where it imports (``None``).
    :param out: ``(R, B)`` float64 ranges to lower in place (the grid's), or ``None``.
    :param reach: discs whose nearest point is farther than this from a sensor may be skipped
        (their ranges would exceed it; :func:`cast` passes ``range_max``).
    :returns: ``(R, B)`` distances (m), ``out`` lowered where a disc is nearer (``+inf`` for no
        disc when ``out`` is ``None``); 0 from inside a disc.
    :raises ValueError: on a radius that is negative or NaN.
    """
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    k = c.shape[0]
    r_count, b_count = directions.shape[:2]
    if out is None:
        out = np.full((r_count, b_count), np.inf)
    if k == 0:
        return out
    rad = _radii(radii, k)
    own_idx = np.full(r_count, -1) if own is None else np.asarray(own).reshape(r_count)
    kernels = _kernels(jit)
    if kernels is not None:
        kernels.disc_distances(np.ascontiguousarray(origins, dtype=float),
                               np.ascontiguousarray(directions, dtype=float), c,
                               np.ascontiguousarray(rad), own_idx.astype(np.int64),
                               float(reach), out)
        return out
    if k > _NEAR_FROM and math.isfinite(reach):
        # a broad phase, sensor by sensor: the discs that can be within reach, or hold it
        # (skipped: d - r > max(reach, 0) + 1e-6 (1 + d), so their roots, rounded, exceed
        # reach, and cast gives no_return there as before)
        for r in range(r_count):
            rel = c - origins[r]
            with np.errstate(invalid='ignore'):
                dist = np.hypot(rel[:, 0], rel[:, 1])
                near = ~(dist - rad > max(reach, 0.0) + 1e-6 * (1.0 + dist))
            if 0 <= own_idx[r] < k:
                near[own_idx[r]] = False
            if near.any():
                _lower_discs(origins[r:r + 1], directions[r:r + 1], c[near], rad[near],
                             np.full(1, -1), out[r:r + 1], reach)
        return out
    rows = max(1, _DISC_CHUNK // max(1, b_count * k))
    for r0 in range(0, r_count, rows):
        sl = slice(r0, r0 + rows)
        _lower_discs(origins[sl], directions[sl], c, rad, own_idx[sl], out[sl], reach)
    return out


def _radii(radii: ArrayLike, k: int) -> np.ndarray:
    """Return the ``(K,)`` radii; refuse one that is negative or NaN (the engines differed)."""
    rad = np.broadcast_to(np.asarray(radii, dtype=float), (k,))
    if not np.all(rad >= 0.0):
        raise ValueError(f'radii must be >= 0, not {float(rad[~(rad >= 0.0)][0])!r}')
    return rad


class _Beams:
    """
    The unit vectors of headings ``theta_r + a_b`` by the angle sum, without a trig call per beam.

    ``cos(t + a) = cos t cos a - sin t sin a`` and ``sin(t + a) = sin t cos a + cos t sin a``:
    2 R + 2 B trig calls and four products per beam, instead of 2 R B trig calls (the cost of
    the directions was about a third of a 1000-robot, 64-beam scan). The same directions to
    rounding (a few 1e-16).
    """

    def __init__(self, angles: np.ndarray) -> None:
        self._ca, self._sa = np.cos(angles)[None, :], np.sin(angles)[None, :]

    def directions(self, theta: np.ndarray) -> np.ndarray:
        """Return the ``(R, B, 2)`` unit vectors of headings ``theta[r] + angles[b]``."""
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        out = np.empty((c.shape[0], self._ca.shape[1], 2))
        np.subtract(c * self._ca, s * self._sa, out=out[..., 0])
        np.add(s * self._ca, c * self._sa, out=out[..., 1])
        return out


def _lower_discs(origins: np.ndarray, directions: np.ndarray, c: np.ndarray, rad: np.ndarray,
                 own_idx: np.ndarray, out: np.ndarray, reach: float = math.inf) -> None:
    """
    Lower ``out`` (a view, in place) to the discs' roots on every beam: the numpy kernel.

    A disc with ``sqrt(|c - o|^2) - r > reach`` is left out, as the compiled kernels leave it
    (the same arithmetic): its root, rounded, may come out at ``reach`` or just below, which
    would be a return where numba gives none.
    """
    rel = c[None, :, :] - origins[:, None, :]  # (r, K, 2)
    d2 = np.einsum('rkj,rkj->rk', rel, rel)
    cc = d2 - rad[None, :] ** 2
    with np.errstate(invalid='ignore'):
        beyond = np.sqrt(d2) - rad[None, :] > reach
    # own body, and discs beyond reach (never one holding the sensor: there d <= r)
    cc = np.where((own_idx[:, None] == np.arange(c.shape[0])[None, :]) | (beyond & (cc > 0.0)),
                  np.inf, cc)
    b = np.einsum('rbj,rkj->rbk', directions, rel)
    disc = b * b - cc[:, None, :]
    with np.errstate(invalid='ignore'):
        t = b - np.sqrt(disc)
    t = np.where(cc[:, None, :] <= 0.0, 0.0, np.where((disc >= 0.0) & (t >= 0.0), t, np.inf))
    np.minimum(out, t.min(axis=2), out=out)


#: The largest ``|angle| + |heading|`` (rad) whose fans the compiled discs find: the bearing
#: ``atan2 - heading`` and the fan's bounds ``bearing +- half + 2 pi m`` round by about 1e-16 of
#: it, far below the fans' 1e-6 rad margin here; beyond it (a heading of 1e11 rad lost beams)
#: every disc is tried on every beam, as numpy does.
_FAN_ANGLES = 1e6


def _fans_hold(angles: np.ndarray, yaw: np.ndarray) -> bool:
    """Whether the compiled discs may be tried on their fans: increasing beams, angles small."""
    if angles.size < 2 or not np.all(np.diff(angles) > 0.0):
        return False
    finite = np.isfinite(yaw)  # a heading that is not finite has no return either way
    heading = float(np.max(np.abs(yaw), where=finite, initial=0.0))
    return max(abs(float(angles[0])), abs(float(angles[-1]))) + heading <= _FAN_ANGLES


def cast(grid: Optional[Grid], poses: ArrayLike, angles: ArrayLike, range_max: float,
         range_min: float = 0.0, *, centres: Optional[ArrayLike] = None,
         radii: ArrayLike = 0.0, own: Optional[ArrayLike] = None, method: str = 'march',
         no_return: float = math.inf, table: Optional[np.ndarray] = None,
         jit: Optional[bool] = None) -> np.ndarray:
    """
    Laser ranges for ``R`` sensors x ``B`` beams against a grid and discs, with REP 117 values.

    :param grid: the map, or ``None`` for an empty plane (discs only).
    :param poses: ``(R, 3)`` sensor poses in ``map`` (:func:`sensor_poses` from bodies).
    :param angles: ``(B,)`` beam angles on the sensor (:func:`beam_angles`).
    :param range_max: longest valid return (m); beyond it, ``no_return``.
    :param range_min: shortest valid return (m); nearer returns are ``-inf``.
    :param centres: ``(K, 2)`` disc centres (other robots), or ``None``.
    :param radii: disc radii (m), one or ``(K,)``, each >= 0.
    :param own: ``(R,)`` index into ``centres`` of each sensor's own body (-1: none).
    :param method: ray casting on the grid, one of :data:`METHODS`.
    :param no_return: the value for no return within ``range_max`` (REP 117: ``+inf``).
    :param table: :func:`step_table` of ``grid`` and ``method``, to build it once per map.
    :param jit: numba (``True``), numpy (``False``) or numba where it imports (``None``); the
        ranges are the same.
    :returns: ``(R, B)`` ranges (m).
    :raises ValueError: on a disc radius that is negative or NaN.
    """
    job = plan(grid, poses, angles, range_max, range_min, centres=centres, radii=radii, own=own,
               method=method, no_return=no_return, table=table, jit=jit)
    job.finish()
    return job.ranges()


#: Sensors a thread casts at a time in a :class:`CastPlan` (1440 rays with 360 beams).
CHUNK = 4


def plan(grid: Optional[Grid], poses: ArrayLike, angles: ArrayLike, range_max: float,
         range_min: float = 0.0, *, centres: Optional[ArrayLike] = None,
         radii: ArrayLike = 0.0, own: Optional[ArrayLike] = None, method: str = 'march',
         no_return: float = math.inf, table: Optional[np.ndarray] = None,
         jit: Optional[bool] = None, chunk: int = CHUNK) -> 'CastPlan':
    """
    Prepare the :func:`cast` of the same arguments, to be cast by one thread or several.

    Everything that needs the interpreter (the arrays, the directions, the discs' broad phase)
    is done here. Compiled, with no discs, or beams at increasing angles (any LaserScan) and
    every ``|angle| + |heading|`` at most 1e6 rad (:data:`_FAN_ANGLES`), the plan is
    :attr:`~CastPlan.threadable`: its sensors are cast in chunks by one kernel call per thread
    (:meth:`CastPlan.share`), which releases the GIL for the whole share. Otherwise (numpy, or
    compiled discs on other beams or headings) :meth:`CastPlan.finish` makes the one call that
    :func:`cast` made before plans were (the same code).

    :param chunk: sensors per chunk (>= 1).
    :returns: the plan; :meth:`CastPlan.finish` then :meth:`CastPlan.ranges` give
        :func:`cast`'s ranges.
    :raises ValueError: as :func:`cast`.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    a = np.ascontiguousarray(np.asarray(angles, dtype=float).reshape(-1))
    kernels = _kernels(jit)
    if kernels is None or (centres is not None and not _fans_hold(a, p[:, 2])):
        def one_call() -> np.ndarray:
            return _cast_one_call(grid, p, a, range_max, range_min, centres, radii, own, method,
                                  table, jit)
        return CastPlan(None, one_call, (p.shape[0], a.size), range_max, range_min, no_return,
                        chunk)
    args = _kernel_args(kernels, grid, p, a, range_max, centres, radii, own, method, table)
    return CastPlan(kernels, args, (p.shape[0], a.size), range_max, range_min, no_return,
                    chunk)


def _kernel_args(kernels: ModuleType, grid: Optional[Grid], p: np.ndarray, a: np.ndarray,
                 range_max: float, centres: Optional[ArrayLike], radii: ArrayLike,
                 own: Optional[ArrayLike], method: str, table: Optional[np.ndarray]) -> tuple:
    """Return the arguments of :func:`.raycast_jit.cast_share` before ``out`` (:func:`plan`)."""
    b = a.size
    beams = _Beams(a)
    dirs = None
    none2, none1 = np.zeros((0, 2)), np.zeros(0)
    grid_part: tuple = (np.zeros(1, np.uint8), 1, 0, 0, none2, none2, 0.0, _HIT, _OUT, 1.0,
                        False)
    if grid is not None:
        table = _table_of(grid, method, table)
        w, h = grid.width, grid.height
        o = grid.to_cells(p[:, :2])
        dirs = beams.directions(grid.to_grid_angle(p[:, 2]))
        grid_part = (np.ascontiguousarray(table).reshape(-1), w + 2, w, h,
                     np.ascontiguousarray(np.repeat(o, b, axis=0), dtype=float),
                     np.ascontiguousarray(dirs.reshape(-1, 2), dtype=float),
                     float(range_max / grid.resolution), _HIT, _OUT, float(grid.resolution),
                     True)
    disc_part: tuple = (none2, none1, a, np.zeros((0, b, 2)), none2, none1,
                        np.zeros(0, np.int64), 0.0, False, True, math.inf, math.inf, 1, 1, 0.0,
                        0.0, 0.0, np.zeros(2, np.int64), np.zeros(0, np.int64))
    if centres is not None:
        if grid is None or grid.origin[2] != 0.0:  # else the grid's directions are the map's
            dirs = beams.directions(p[:, 2])
        # contiguous, as warm_up's: a fleet's centres (a column slice) compile nothing new
        c = np.ascontiguousarray(np.asarray(centres, dtype=float).reshape(-1, 2))
        # a writable copy, as the no-disc default's: numba types a read-only array (radii
        # broadcast from one, as warm_up's) apart, and would compile cast_share again
        rad = np.array(_radii(radii, c.shape[0]))
        # one per sensor (the kernel reads own[r] unchecked)
        own_idx = np.full(p.shape[0], -1) if own is None else np.asarray(own).reshape(p.shape[0])
        finite, *broad = kernels.disc_buckets(c, rad, float(range_max))
        if finite:
            disc_part = (np.ascontiguousarray(p[:, :2]), np.ascontiguousarray(p[:, 2]), a,
                         np.ascontiguousarray(dirs), c, rad, own_idx.astype(np.int64),
                         float(range_max), True, *broad)
    return grid_part + disc_part


class CastPlan:
    """
    One :func:`cast`, prepared by :func:`plan`: cast on one thread, or shared between several.

    Compiled (:attr:`threadable`), the sensors go in chunks that threads claim
    (:func:`.raycast_jit.cast_share`): each thread calls :meth:`share` with its own side, the
    workers from the front, the tick's thread from the back, each until every chunk is
    claimed; then, once the workers have returned, :meth:`finish` casts any chunk not done (a
    worker that failed, or none ran) and :meth:`ranges` applies REP 117. Each row is the same
    whichever thread cast it. Not threadable, :meth:`share` does nothing and :meth:`finish`
    casts everything in one call.
    """

    def __init__(self, kernels: Optional[ModuleType], work, shape: tuple, range_max: float,
                 range_min: float, no_return: float, chunk: int = CHUNK) -> None:
        """Hold the work: the kernels' arguments, or the one call (``kernels`` None)."""
        if int(chunk) < 1:
            raise ValueError(f'chunk must be >= 1, not {chunk!r}')
        self._kernels = kernels
        self._work = work
        self._limits = (float(range_max), float(range_min), float(no_return))
        self._out = np.full(shape, np.inf)
        self._chunk = int(chunk)
        count = -(-shape[0] // self._chunk)
        self._claimed = np.zeros(count, np.uint8)
        self._done = np.zeros(count, np.uint8)
        self._finished = False
        self._ranged = False  # REP 117 applied (once: a no_return below range_min is kept)

    @property
    def threadable(self) -> bool:
        """Whether :meth:`share` casts (compiled kernels that release the GIL)."""
        return self._kernels is not None

    def share(self, side: int) -> None:
        """
        Cast the chunks not claimed yet from one end (:data:`.raycast_jit.FRONT` or ``BACK``).

        Call it from any number of threads at once; the GIL is released for the whole share.
        """
        if self._kernels is not None and not self._finished:
            self._run(side)

    def finish(self) -> None:
        """Cast every chunk not done (everything, if no thread shared): call it last, alone."""
        if self._finished:
            return
        if self._kernels is None:
            self._out = self._work()
        else:
            self._run(self._kernels.REST)
        self._finished = True

    def ranges(self) -> np.ndarray:
        """Return the ``(R, B)`` ranges of :func:`cast` (after :meth:`finish`): one array."""
        if not self._finished:
            raise RuntimeError('CastPlan.ranges before finish')
        dist = self._out  # the plan's own array
        if not self._ranged:
            range_max, range_min, no_return = self._limits
            far, near = dist > range_max, dist < range_min
            dist[far] = no_return
            dist[near] = -np.inf
            self._ranged = True
        return dist

    def _run(self, side: int) -> None:
        self._kernels.cast_share(*self._work, self._out, self._chunk, self._claimed,
                                 self._done, int(side))


def _cast_one_call(grid: Optional[Grid], p: np.ndarray, a: np.ndarray, range_max: float,
                   range_min: float, centres: Optional[ArrayLike], radii: ArrayLike,
                   own: Optional[ArrayLike], method: str, table: Optional[np.ndarray],
                   jit: Optional[bool]) -> np.ndarray:
    """Cast in one call, before REP 117 (numpy, or compiled discs on any beams)."""
    dist = np.full((p.shape[0], a.size), np.inf)
    beams = _Beams(a)
    dirs = None
    if grid is not None:
        o = grid.to_cells(p[:, :2])
        dirs = beams.directions(grid.to_grid_angle(p[:, 2]))
        origins = np.repeat(o, a.size, axis=0)
        cells = grid_distances(grid, origins, dirs.reshape(-1, 2), range_max / grid.resolution,
                               method, table, jit=jit)
        dist = cells.reshape(dist.shape) * grid.resolution
    if centres is not None:
        if grid is None or grid.origin[2] != 0.0:  # else the grid's directions are the map's
            dirs = beams.directions(p[:, 2])
        dist = disc_distances(p[:, :2], dirs, centres, radii, own, jit=jit, out=dist,
                              reach=range_max)
    return dist
