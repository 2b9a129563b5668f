"""
Benchmark: the memory and CPU time of loading a large map file (not a test).

``load_map`` reads an ``--size`` x ``--size`` 8-bit PGM (default 4096: the largest image the
reader takes, ``mapfile.MAX_CELLS``; seeded free, occupied and unknown shades) in each mode of
``--modes``. Each measurement runs in a fresh process (this script with ``--child``) that imports
``diffdrive_ros`` from a checkout (this one, and with ``--before DIR`` an older checkout or a
``git archive`` export, named in the table by its commit), loads a 64 x 64 map first (imports,
caches), then the measured map, and reports:

* the growth of the process's peak RSS (``VmHWM`` of ``/proc/self/status`` after the load minus
  before it: the child's own high-water mark, which ``ru_maxrss`` is not, as it survives the
  ``exec`` from this larger parent), in MiB and in bytes per cell;
* the CPU time of the load (``time.process_time``: user + system);
* in a second fresh process, the tracemalloc peak of the load per cell (numpy's allocations are
  traced, Pillow's and the file cache are not).

The grid keeps 2 bytes per cell (its int8 values and the occupied mask; the free field is built
on first use, not at load), so "a few bytes per cell over the final grid" means a peak of about
2-5 bytes per cell. ``test/world/test_mapfile.py`` bounds the tracemalloc peak at 6 bytes per
cell on a 1024 x 1024 map.

Run: ``.venv/bin/python bench/map_load.py [--size 4096] [--before DIR] [--markdown
docs/benchmarks.md]``.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
from typing import List, Optional, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
YAML = ('image: {image}\nmode: {mode}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n'
        'occupied_thresh: 0.65\nfree_thresh: 0.25\n')


def write_map(directory: Path, size: int, mode: str) -> Path:
    """Write a seeded ``size`` x ``size`` PGM (once) and a YAML of ``mode`` for it."""
    image = directory / f'map{size}.pgm'
    if not image.exists():
        rng = np.random.default_rng(7)
        pixels = rng.choice(np.array([0, 205, 254], dtype=np.uint8), size=(size, size))
        image.write_bytes(f'P5\n{size} {size}\n255\n'.encode() + pixels.tobytes())
    path = directory / f'map{size}_{mode}.yaml'
    path.write_text(YAML.format(image=image.name, mode=mode))
    return path


def child(root: str, yaml_path: str, small: str, trace: bool) -> None:
    """Load ``small`` then ``yaml_path`` with the code of ``root``; print the figures (JSON)."""
    import time
    import tracemalloc

    sys.path.insert(0, root)
    from diffdrive_ros.world.mapfile import load_map

    def peak_kib() -> int:
        with open('/proc/self/status') as status:
            line = next(t for t in status if t.startswith('VmHWM:'))
        return int(line.split()[1])

    load_map(small)
    rss0 = peak_kib()
    cpu0 = time.process_time()
    if trace:
        tracemalloc.start()
    grid = load_map(yaml_path)
    peak = tracemalloc.get_traced_memory()[1] if trace else 0
    cpu = time.process_time() - cpu0
    rss1 = peak_kib()
    print(json.dumps({'cells': int(grid.values.size), 'rss_kib': rss1 - rss0, 'cpu_s': cpu,
                      'traced': peak}))


def measure(root: str, yaml_path: Path, small: Path, trace: bool) -> dict:
    """Run :func:`child` in a fresh process (outside any checkout, so ``root`` comes first)."""
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    extra = [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep)
             if p and Path(p).resolve() != REPO]  # the ROS message paths, not this checkout
    env['PYTHONPATH'] = os.pathsep.join(extra)
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), '--child', root,
                          str(yaml_path), str(small)] + (['--trace'] if trace else []),
                         check=True, capture_output=True, text=True, env=env,
                         cwd=tempfile.gettempdir())
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Measure the load of one large map, for this checkout and optionally an older one."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--size', type=int, default=4096, help='map edge (pixels)')
    parser.add_argument('--modes', nargs='+', default=['trinary', 'scale'])
    parser.add_argument('--before', metavar='DIR', default=None,
                        help='an older checkout (or git archive export) to compare with')
    parser.add_argument('--child', nargs=3, metavar=('ROOT', 'YAML', 'SMALL'), default=None,
                        help=argparse.SUPPRESS)
    parser.add_argument('--trace', action='store_true', help=argparse.SUPPRESS)
    import docs_tables
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    if args.child:
        child(*args.child, trace=args.trace)
        return 0
    run = docs_tables.start('map_load', argv)
    roots = [('this commit', str(REPO))]
    if args.before:
        roots.insert(0, (f'before ({docs_tables.checkout_name(args.before)})',
                         str(Path(args.before).resolve())))
    rows: List[str] = []
    with tempfile.TemporaryDirectory(prefix='map_load_') as work:
        small = write_map(Path(work), 64, 'trinary')
        for mode in args.modes:
            path = write_map(Path(work), args.size, mode)
            for name, root in roots:
                plain = measure(root, path, small, trace=False)
                traced = measure(root, path, small, trace=True)
                cells = plain['cells']
                rss = plain['rss_kib'] * 1024
                row = (f'| {name} | {mode} | {args.size} x {args.size} | {rss / 2 ** 20:.0f} | '
                       f"{rss / cells:.1f} | {traced['traced'] / cells:.1f} | "
                       f"{plain['cpu_s']:.2f} |")
                print(row, flush=True)
                rows.append(row)
    table = '\n'.join(['| code | mode | cells | peak RSS growth (MiB) | per cell (B) | '
                       'tracemalloc peak per cell (B) | CPU (s) |',
                       '| --- | --- | --- | --- | --- | --- | --- |'] + rows)
    print(table)
    if args.markdown:
        run.write(args.markdown, table)
    return 0


if __name__ == '__main__':
    sys.exit(main())
