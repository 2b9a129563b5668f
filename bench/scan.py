"""
Laser scans on the warehouse map: the exact ray caster against a per-beam Python caster.

Casts 360 beams to ``range_max`` 12 m from ``--robots`` robots at random free poses of
``maps/warehouse.yaml`` (0.05 m cells), every way in one run, on the same poses:

- ``numba march`` / ``numba traverse``: :func:`diffdrive_ros.core.raycast.cast` compiled
  (``jit=True``): per ray, free-field jumps and exact Amanatides-Woo steps (``march``, the
  default), or one exact cell step at a time (``traverse``);
- ``numpy march`` / ``numpy traverse``: the same with ``jit=False``, all rays at once (the
  engine used where numba cannot be imported);
- ``numba march, discs``: the scan of a fleet that sees itself, every robot a 0.2 m disc to
  the others (``centres=``, ``own=``);
- ``loopback``: nav2_loopback_sim's caster re-implemented here, on ``--loopback-robots``
  robots (its ``getLaserScan`` / ``findMapRange``: per beam, a Python Amanatides-Woo loop over
  the map message's ``data``, the range as the distance between cell indices times the
  resolution, a return at a value >= 60). An earlier upstream version walked each beam with
  ``nav2_simple_commander``'s ``LineIterator`` in half-cell steps instead; it is slower still.

Printed per way: rays/s by wall time and by this process's CPU time (``time.process_time``,
best of ``--repeat``; on a shared machine the CPU figure is the "one core" one), the ratio
to the loopback caster in this run, and the median and largest ``|range - exact|`` against
``numba traverse`` where both have a return. Then: the first call of the compiled caster in a
new process (numba's import and its on-disk cache), RangeLibc's published figures beside
ours, the memory of the precomputation (free field and step table) for a 4000 x 4000-cell
map, the load average (``os.getloadavg``) before and after, and the commit.

Targets (issue 17): ``numba march`` >= 2 million exact rays/s on one core, >= 100x the
loopback caster. No test asserts them.
"""

import argparse
import math
import os
from pathlib import Path
import subprocess
import sys
import time
import tracemalloc
from types import SimpleNamespace
from typing import Callable, List, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import clearance, Grid
from diffdrive_ros.core.raycast import beam_angles, cast, jit_available, step_table
from diffdrive_ros.world.mapfile import load_map
import docs_tables  # bench/ is on the path when a bench script runs
import numpy as np

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / 'maps' / 'warehouse.yaml'
# RangeLibc's published single-thread figures: the CDDT paper (Walsh and Karaman, "CDDT: Fast
# Approximate 2D Ray Casting for Accelerated Localization", arXiv:1705.01167), as its source
# in kctess5/range_libc (paper/main.tex) gives them: mean seconds per ray cast, random queries
# on the Basement map, C++ on an Intel Core i5-4590 @ 3.30 GHz (Ubuntu 14.04); and the
# abstract's particle filter on the RACECAR's Jetson TX1, one thread.
RANGELIBC_S_PER_RAY = (('Bresenham line', 9.66e-07), ('ray marching (RM)', 2.12e-07),
                       ('CDDT', 1.58e-07), ('PCDDT', 1.41e-07), ('lookup table', 1.89e-07))
RANGELIBC_TX1_RAYS_PER_S = 2500 * 61 * 40


def random_free_poses(grid: Grid, n: int, radius: float, seed: int) -> np.ndarray:
    """Poses whose disc of ``radius`` is clear, uniform over the grid's rectangle."""
    rng = np.random.default_rng(seed)
    out: List[np.ndarray] = []
    while sum(len(p) for p in out) < n:
        cells = rng.uniform([0, 0], [grid.width, grid.height], size=(4 * n, 2))
        xy = grid.to_map(cells)
        ok = (clearance(grid, xy, radius) > 0.0) & (grid.values[
            cells[:, 1].astype(int), cells[:, 0].astype(int)] == 0)
        theta = rng.uniform(-math.pi, math.pi, ok.sum())
        out.append(np.column_stack([xy[ok], theta]))
    return np.concatenate(out)[:n]


def map_message(grid: Grid) -> SimpleNamespace:
    """Return a stand-in for the ``nav_msgs/OccupancyGrid`` the loopback caster reads."""
    info = SimpleNamespace(width=grid.width, height=grid.height, resolution=grid.resolution,
                           origin=SimpleNamespace(position=SimpleNamespace(
                               x=grid.origin[0], y=grid.origin[1])))
    return SimpleNamespace(info=info, data=grid.values.reshape(-1).tolist())


def loopback_range(map_msg: SimpleNamespace, mx: int, my: int, x: float, y: float,
                   theta: float, range_min: float, range_max: float,
                   no_return: float) -> float:
    """
    One beam as nav2_loopback_sim's ``findMapRange`` casts it (re-implemented, same steps).

    Amanatides and Woo's traversal from the sensor's cell ``(mx, my)``: ``tMax`` from the
    cell's lower-left corner (``mapToWorld``: origin + index x resolution), plus one
    resolution on axes that step up; ``tDelta = resolution / |direction|``. Each step moves
    to the next cell and returns, at the first value >= 60, the distance between the cell
    indices times the resolution (0 below ``range_min``); leaving the map or passing
    ``range_max`` gives ``no_return`` (the loopback's is ``range_max - 0.1``).
    """
    info = map_msg.info
    origin = [x, y]
    direction = [math.cos(theta), math.sin(theta)]
    current = [mx, my]
    step = [0, 0]
    t_max = [0.0, 0.0]
    t_delta = [0.0, 0.0]
    border = [info.origin.position.x + current[0] * info.resolution,
              info.origin.position.y + current[1] * info.resolution]
    for i in range(2):
        if direction[i] > 0.0:
            step[i] = 1
        elif direction[i] < 0.0:
            step[i] = -1
        if step[i] != 0:
            if step[i] == 1:
                border[i] += step[i] * info.resolution
            t_max[i] = (border[i] - origin[i]) / direction[i]
            t_delta[i] = info.resolution / abs(direction[i])
        else:
            t_max[i] = float('inf')
            t_delta[i] = float('inf')
    while True:
        dim = 0 if t_max[0] < t_max[1] else 1
        current[dim] += step[dim]
        t_max[dim] += t_delta[dim]
        if (current[0] < 0 or current[0] >= info.width or current[1] < 0
                or current[1] >= info.height):
            return no_return
        current_range = math.sqrt((current[0] - mx) ** 2
                                  + (current[1] - my) ** 2) * info.resolution
        if current_range > range_max:
            return no_return
        if map_msg.data[current[1] * info.width + current[0]] >= 60:
            return 0.0 if current_range < range_min else current_range


def loopback_scan(map_msg: SimpleNamespace, pose: Sequence[float], angles: np.ndarray,
                  range_min: float, range_max: float,
                  no_return: float = math.inf) -> List[float]:
    """Cast one scan as the loopback's ``getLaserScan`` does: one Python loop per beam."""
    x, y, theta = (float(v) for v in pose)
    info = map_msg.info
    mx = int(math.floor((x - info.origin.position.x) / info.resolution))
    my = int(math.floor((y - info.origin.position.y) / info.resolution))
    if not mx and not my:
        return [no_return] * angles.size
    return [loopback_range(map_msg, mx, my, x, y, theta + a, range_min, range_max, no_return)
            for a in angles.tolist()]


def best_time(fn: Callable[[], object], repeat: int) -> Tuple[float, float]:
    """Return the fastest of ``repeat`` runs: wall time and this process's CPU time (s)."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def first_call_seconds() -> Optional[float]:
    """Time a new process's first compiled scan (numba import and cache load), or None."""
    code = ('import time; t0 = time.perf_counter()\n'
            'from diffdrive_ros.core.raycast import warm_up\n'
            'assert warm_up()\n'
            'print(time.perf_counter() - t0)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=300, cwd=REPO)
    return float(out.stdout.split()[-1]) if out.returncode == 0 else None


def precomputation_memory(edge: int) -> Tuple[float, int, int, int]:
    """Build the free field and step table of an ``edge`` x ``edge`` map: s, bytes, peak."""
    values = np.zeros((edge, edge), dtype=np.int8)
    values[::80, :] = 100
    values[:, ::120] = 100
    grid = Grid(values, 0.05)
    kept0 = grid.field_bytes()
    tracemalloc.start()
    t0 = time.perf_counter()
    table = step_table(grid, 'march')  # builds the free field on the way
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return dt, grid.field_bytes() - kept0 + table.nbytes, kept0, peak


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the bench; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--robots', type=int, default=100)
    parser.add_argument('--beams', type=int, default=360)
    parser.add_argument('--range-max', type=float, default=12.0)
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--loopback-robots', type=int, default=5)
    parser.add_argument('--big', type=int, default=4000, help='edge of the memory test map')
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('scan', argv)
    if not jit_available():
        print('numba cannot be imported here: the numba rows are left out')
    grid = load_map(MAP)
    inc = 2.0 * math.pi / args.beams
    angles = beam_angles(-math.pi, math.pi - inc, inc)
    poses = random_free_poses(grid, args.robots, 0.2, seed=1)
    rays = poses.shape[0] * angles.size
    print(f'map {MAP.name}: {grid.width} x {grid.height} cells at {grid.resolution} m; '
          f'{poses.shape[0]} robots x {angles.size} beams = {rays} rays, '
          f'range_max {args.range_max} m; commit {run.commit}')
    load = run.load_start
    print(f'load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} '
          f'({os.cpu_count()} CPUs)')
    tables = {m: step_table(grid, m) for m in ('traverse', 'march')}
    engines = [True, False] if jit_available() else [False]
    exact = cast(grid, poses, angles, args.range_max, method='traverse',
                 table=tables['traverse'], jit=engines[0])
    discs = {'centres': poses[:, :2], 'radii': 0.2, 'own': np.arange(poses.shape[0])}
    ways = []
    for jit in engines:
        name = 'numba' if jit else 'numpy'
        ways += [(f'{name} march', 'march', jit, {}), (f'{name} traverse', 'traverse', jit, {})]
    ways.insert(1, (f'{ways[0][0]}, discs', 'march', engines[0], discs))
    rows = []
    for name, method, jit, extra in ways:
        def scan(method=method, jit=jit, extra=extra):
            return cast(grid, poses, angles, args.range_max, method=method,
                        table=tables[method], jit=jit, **extra)
        r = scan()  # a warm-up: numba's first call loads (or compiles) the kernels
        wall, cpu = best_time(scan, 1 if not jit and method == 'traverse' else args.repeat)
        rows.append((name, rays / wall, rays / cpu, _diff(r, exact) if not extra else
                     f'{np.count_nonzero(r < exact)} beams see a disc'))
    msg = map_message(grid)
    lb = poses[:args.loopback_robots]
    t0, c0 = time.perf_counter(), time.process_time()
    lb_ranges = np.array([loopback_scan(msg, p, angles, 0.0, args.range_max) for p in lb])
    lb_wall = lb_ranges.size / (time.perf_counter() - t0)
    lb_cpu = lb_ranges.size / (time.process_time() - c0)
    rows.append((f'loopback (per-beam Python), {lb.shape[0]} robots', lb_wall, lb_cpu,
                 _diff(lb_ranges, exact[:lb.shape[0]])))
    table = ['| way | rays/s wall | rays/s CPU | x loopback (CPU) '
             '| abs(range - exact) m, median / max |', '| --- | --- | --- | --- | --- |']
    print(f'{"way":36s} {"rays/s wall":>12s} {"rays/s CPU":>12s} {"x loopback":>11s}  '
          f'|range - exact| m, median / max')
    for name, wall, cpu, diff in rows:
        print(f'{name:36s} {wall:12,.0f} {cpu:12,.0f} {cpu / lb_cpu:10.0f}x  {diff}')
        table.append(f'| {name} | {wall:,.0f} | {cpu:,.0f} | {cpu / lb_cpu:,.0f}x | {diff} |')
    notes = []
    if engines[0]:
        best = rows[0][2]
        notes.append(f'numba march: {best / 1e6:.2f} M exact rays/s on one core (target >= 2), '
                     f'{best / lb_cpu:,.0f}x the loopback caster (target >= 100).')
        first = first_call_seconds()
        if first is not None:
            notes.append(f'First compiled scan in a new process (`raycast.warm_up()`: numba '
                         f'import and start, the kernels from its cache): {first:.2f} s.')
    published = ', '.join(f'{name} {1.0 / s / 1e6:.1f} M' for name, s in RANGELIBC_S_PER_RAY)
    notes.append(f'RangeLibc, published (CDDT paper, C++, one thread, Intel Core i5-4590 '
                 f'@ 3.30 GHz, random queries on its Basement map): {published} rays/s; '
                 f'its particle filter on a Jetson TX1: 2500 particles x 61 rays x 40 Hz = '
                 f'{RANGELIBC_TX1_RAYS_PER_S / 1e6:.1f} M rays/s. RM stops at a distance '
                 f'threshold and CDDT quantises the angle (both approximate); ours are exact.')
    dt, pre, kept, peak = precomputation_memory(args.big)
    cells = args.big * args.big
    notes.append(f'Precomputation for a {args.big} x {args.big}-cell map ({cells / 1e6:.0f} M '
                 f'cells): {pre / 2**20:.1f} MiB kept ({pre / cells:.2f} bytes per cell: the '
                 f'free field, 1, and the padded step table, 1), beside the values and '
                 f'mask the grid keeps anyway, {kept / 2**20:.1f} MiB; {dt:.2f} s to build, peak '
                 f'{peak / 2**20:.1f} MiB while building.')
    for line in notes:
        print(line)
    load = os.getloadavg()
    print(f'load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}')
    if args.markdown:
        head = (f'{poses.shape[0]} robots x {angles.size} beams on {MAP.name} (0.05 m), '
                f'range_max {args.range_max:g} m, best of {args.repeat} (numpy traverse: one '
                f'run); `exact` is the {ways[0][0].split()[0]} traverse. CPU: the CPU time '
                f'of this process, one thread.')
        run.write(args.markdown, '\n'.join([head, '', *table, '', *notes]))
    return 0


def _diff(a: np.ndarray, b: np.ndarray) -> str:
    """Return the median and largest difference where both have a return."""
    both = np.isfinite(a) & np.isfinite(b)
    d = np.abs(a[both] - b[both])
    if d.size == 0:
        return '-'
    return f'{np.median(d):.3g} / {d.max():.3g}'


if __name__ == '__main__':
    sys.exit(main())
