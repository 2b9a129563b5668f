"""
Ray casting on the warehouse map: which algorithm the scan uses, measured.

Casts 360 beams to ``range_max`` 12 m from robots at random free poses of ``maps/warehouse.yaml``
(0.05 m cells) with:

- ``loopback``: a per-beam Python caster as nav2_loopback_sim's, re-implemented here (the
  line walk of ``nav2_simple_commander``'s ``LineIterator`` per beam, half a cell per step, a
  hit at value >= 60, the range as the cell-index distance), on a few robots only;
- ``traverse``: :func:`diffdrive_ros.core.raycast.grid_distances`, Amanatides-Woo one cell per
  step, all rays at once (exact);
- ``march``: the same with free-field jumps (RangeLibc's ray marching with an exact finish);
- ``march (scipy field)``: the same marching on a field from ``scipy.ndimage``'s Euclidean
  distance transform, if scipy is installed (it only changes how the field is built).

It prints rays/s per method (best of ``--repeat``), how far each method's ranges are from the
exact traversal's, the free-field build time and memory on a 4000 x 4000-cell map, and the load
average before and after (``os.getloadavg``), since the machine may be shared.
"""

import argparse
import math
import os
from pathlib import Path
import sys
import time
import tracemalloc
from typing import Callable, List, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import clearance, free_field, Grid
from diffdrive_ros.core.raycast import beam_angles, cast, step_table
from diffdrive_ros.world.mapfile import load_map
import docs_tables  # bench/ is on the path when a bench script runs
import numpy as np

MAP = Path(__file__).resolve().parents[1] / 'maps' / 'warehouse.yaml'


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


class LoopbackLine:
    """
    The line walk nav2_loopback_sim uses (``nav2_simple_commander``'s ``LineIterator``).

    From cell ``(x0, y0)`` to ``(x1, y1)`` it steps ``step`` along x (along y for a vertical
    line), takes y on the line ``y = m x + b``, and rounds both to 5 decimals.
    """

    def __init__(self, x0: int, y0: int, x1: int, y1: int, step: float = 0.5) -> None:
        """Start at ``(x0, y0)``."""
        self.x0, self.y0, self.x1, self.y1, self.step = x0, y0, x1, y1, step
        self.x, self.y = float(x0), float(y0)
        self.valid = (x0, y0) != (x1, y1)
        if x1 != x0:
            self.m = (y1 - y0) / (x1 - x0)
            self.b = y1 - self.m * x1

    def is_valid(self) -> bool:
        """Whether the walk has not passed its end."""
        return self.valid

    def advance(self) -> None:
        """Take one step."""
        if self.x1 != self.x0:
            forward = self.x1 > self.x0
            if (self.x < self.x1) if forward else (self.x > self.x1):
                nxt = self.x + self.step if forward else self.x - self.step
                lo, hi = min(self.x0, self.x1), max(self.x0, self.x1)
                self.x = round(min(max(nxt, lo), hi), 5)
                self.y = round(self.m * self.x + self.b, 5)
            else:
                self.valid = False
        else:
            forward = self.y1 > self.y0
            if (self.y < self.y1) if forward else (self.y > self.y1):
                nxt = self.y + self.step if forward else self.y - self.step
                lo, hi = min(self.y0, self.y1), max(self.y0, self.y1)
                self.y = round(min(max(nxt, lo), hi), 5)
            else:
                self.valid = False


def loopback_scan(grid: Grid, pose: Sequence[float], angles: np.ndarray,
                  range_max: float) -> np.ndarray:
    """
    Cast one scan as nav2_loopback_sim does: a Python line walk per beam, per half cell.

    A return is the first cell with a value >= 60; its range is the distance between the start
    cell and that cell's indices, times the resolution. Cells on the map's first row or column
    and beyond end the beam, as in the loopback's ``0 < mx < width`` test.
    """
    res, (ox, oy, _) = grid.resolution, grid.origin
    w, h = grid.width, grid.height
    data = grid.values.reshape(-1).tolist()
    x0, y0, theta = (float(v) for v in pose)
    mx0, my0 = int(math.floor((x0 - ox) / res)), int(math.floor((y0 - oy) / res))
    out = np.full(angles.size, np.inf)
    for k, a in enumerate(angles.tolist()):
        x1 = x0 + range_max * math.cos(theta + a)
        y1 = y0 + range_max * math.sin(theta + a)
        mx1, my1 = int(math.floor((x1 - ox) / res)), int(math.floor((y1 - oy) / res))
        line = LoopbackLine(mx0, my0, mx1, my1, 0.5)
        while line.is_valid():
            mx, my = int(line.x), int(line.y)
            if not (0 < mx < w and 0 < my < h):
                break
            if data[my * w + mx] >= 60:
                out[k] = math.sqrt((mx - mx0) ** 2 + (my - my0) ** 2) * res
                break
            line.advance()
    return out


def best_time(fn: Callable[[], object], repeat: int) -> Tuple[float, float]:
    """
    Return the fastest of ``repeat`` runs: wall time and this process's CPU time (s).

    On a shared machine the CPU time is the fairer "one core" figure: it leaves out the time
    the process waited for a core (not the slowdown of shared caches).
    """
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def scipy_field(occupied: np.ndarray, cap: int = 64) -> Optional[np.ndarray]:
    """Build the free field from scipy's exact EDT (None without scipy)."""
    try:
        from scipy import ndimage
    except ImportError:
        return None
    dil = ndimage.binary_dilation(occupied, structure=np.ones((3, 3), bool))
    d = ndimage.distance_transform_edt(~dil)
    return np.minimum(np.floor(d + 1e-9), cap).astype(np.uint8)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the bench; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--robots', type=int, default=100)
    parser.add_argument('--beams', type=int, default=360)
    parser.add_argument('--range-max', type=float, default=12.0)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--loopback-robots', type=int, default=3)
    parser.add_argument('--big', type=int, default=4000, help='edge of the memory test map')
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('raycast', argv)
    load0 = os.getloadavg()
    grid = load_map(MAP)
    inc = 2.0 * math.pi / args.beams
    angles = beam_angles(-math.pi, math.pi - inc, inc)
    poses = random_free_poses(grid, args.robots, 0.2, seed=1)
    rays = poses.shape[0] * angles.size
    print(f'map {MAP.name}: {grid.width} x {grid.height} cells at {grid.resolution} m; '
          f'{poses.shape[0]} robots x {angles.size} beams = {rays} rays, '
          f'range_max {args.range_max} m')
    print(f'load average before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} '
          f'({os.cpu_count()} CPUs)')
    t0 = time.perf_counter()
    tables = {m: step_table(grid, m) for m in ('traverse', 'march')}
    print(f'free field + step tables: {time.perf_counter() - t0:.3f} s')
    exact = cast(grid, poses, angles, args.range_max, method='traverse',
                 table=tables['traverse'])
    rows = []
    for name, method, table in (('traverse', 'traverse', tables['traverse']),
                                ('march', 'march', tables['march'])):
        dt, cpu = best_time(lambda: cast(grid, poses, angles, args.range_max, method=method,
                                         table=table), args.repeat)
        r = cast(grid, poses, angles, args.range_max, method=method, table=table)
        rows.append((name, rays / dt, rays / cpu, _max_diff(r, exact)))
    field = scipy_field(grid.occupied)
    if field is None:
        print('march (scipy field): scipy is not installed here; skipped')
    else:
        table = tables['march'].copy()
        table[1:-1, 1:-1] = np.where(grid.occupied, 255, np.minimum(field, 253))
        dt, cpu = best_time(lambda: cast(grid, poses, angles, args.range_max, method='march',
                                         table=table), args.repeat)
        r = cast(grid, poses, angles, args.range_max, method='march', table=table)
        rows.append(('march (scipy field)', rays / dt, rays / cpu, _max_diff(r, exact)))
    lb = poses[:args.loopback_robots]
    t0, c0 = time.perf_counter(), time.process_time()
    lb_ranges = np.array([loopback_scan(grid, p, angles, args.range_max) for p in lb])
    lb_rate = lb_ranges.size / (time.perf_counter() - t0)
    lb_cpu = lb_ranges.size / (time.process_time() - c0)
    rows.append(('loopback (per-beam Python)', lb_rate, lb_cpu,
                 _max_diff(lb_ranges, exact[:args.loopback_robots])))
    print(f'{"method":28s} {"rays/s wall":>12s} {"rays/s CPU":>12s} {"x loopback":>16s} '
          f'{"|range - exact| m, median / max":>32s}')
    print('(x loopback: wall / CPU-time ratios in this run; the error column compares beams '
          'where both have a return; loopback measures from cell to cell)')
    table = ['| method | rays/s wall | rays/s CPU | x loopback (wall / CPU) '
             '| abs(range - exact) m, median / max |', '| --- | --- | --- | --- | --- |']
    for name, rate, cpu_rate, diff in rows:
        ratio = f'{rate / lb_rate:.0f} / {cpu_rate / lb_cpu:.0f}'
        print(f'{name:28s} {rate:12.0f} {cpu_rate:12.0f} {ratio:>16s} {diff:>32s}')
        table.append(f'| {name} | {rate:.0f} | {cpu_rate:.0f} | {ratio} | {diff} |')
    big = np.zeros((args.big, args.big), dtype=bool)
    big[::80, :] = True
    big[:, ::120] = True
    tracemalloc.start()
    t0 = time.perf_counter()
    f = free_field(big)
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f'free field of a {args.big} x {args.big} map: {dt:.2f} s, {f.nbytes / 2**20:.1f} MiB '
          f'kept, peak while building {peak / 2**20:.1f} MiB (values + mask + field: 3 bytes '
          f'per cell = {3 * big.size / 2**20:.1f} MiB; the step table adds '
          f'{(args.big + 2) ** 2 / 2**20:.1f} MiB)')
    load1 = os.getloadavg()
    print(f'load average after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}')
    if args.markdown:
        summary = (f'{poses.shape[0]} robots x {angles.size} beams on {MAP.name}, range_max '
                   f'{args.range_max:g} m, best of {args.repeat}; loopback on '
                   f'{lb.shape[0]} robots.\n\n' + '\n'.join(table) + '\n\n'
                   f'Free field of a {args.big} x {args.big} map: {dt:.2f} s, '
                   f'{f.nbytes / 2**20:.1f} MiB kept, peak while building '
                   f'{peak / 2**20:.1f} MiB.')
        run.write(args.markdown, summary)
    return 0


def _max_diff(a: np.ndarray, b: np.ndarray) -> str:
    """Return the median and largest difference where both have a return."""
    both = np.isfinite(a) & np.isfinite(b)
    d = np.abs(a[both] - b[both])
    if d.size == 0:
        return '-'
    return f'{np.median(d):.3g} / {d.max():.3g}'


if __name__ == '__main__':
    sys.exit(main())
