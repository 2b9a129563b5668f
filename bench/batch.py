"""
Benchmark: ``replay`` and ``calibrate`` over 200 small bags, 1, 2 and N jobs and Dask (not a test).

The bags: ``--bags`` (200) command bags of ``--seconds`` (10 s) of random 20 Hz Twist commands,
written with the bulk writer; replayed once (serially, not timed) through the miscalibrated
body of the calibration demo with ``--ground-truth`` to give the recordings ``calibrate``
reads (``joint_states`` and ``ground_truth`` at 50 Hz, 500 ticks each).

Timed, each ``--repeat`` times (best kept), through :func:`diffdrive_ros.tools.batch.run_batch`
exactly as the command lines call it:

* ``replay``: every command bag to an output directory (:func:`replay.replay_item`);
* ``calibrate``: every recording read (:func:`calibrate.read_bag`), then one joint fit
  (:func:`diffdrive_ros.core.calibration.calibrate`) over all of them;

with 1 job (in this process), 2 and N local worker processes (N = ``--jobs-max``, default
twice the CPU count), and on a ``dask.distributed.LocalCluster`` of 2 worker processes
listening on 127.0.0.1 only. Printed: bags per second, the speed-up over 1 job, the CPU time
per bag (this process and its local workers; not measured for Dask), the load average before
each way (the machine is shared: a speed-up needs idle cores), and a check that every way gave
the same results (replay: the same final poses; calibrate: the same multipliers, bit for bit).

Run: ``.venv/bin/python bench/batch.py [--bags 200] [--seconds 10] [--repeat 3]``.
"""

import argparse
from functools import partial
import os
from pathlib import Path
import resource
import shutil
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from diffdrive_ros.core.calibration import calibrate
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.replay.run import replay, replay_item
from diffdrive_ros.tools import batch
from diffdrive_ros.tools.calibrate import read_bag
from diffdrive_ros.tools.calibration_demo import BELIEVED, body_params, write_commands
import docs_tables  # bench/ is on the path when a bench script runs
import numpy as np


def make_bags(root: Path, count: int, seconds: float) -> Tuple[List[Path], List[Path]]:
    """Write the command bags and their recordings; return both lists."""
    rng = np.random.default_rng(7)
    commands, recordings = [], []
    (root / 'commands').mkdir(parents=True)
    (root / 'recorded').mkdir()
    t = np.arange(0.0, seconds, 0.05)
    for k in range(count):
        # piecewise-constant random commands, a new one every second
        v = np.repeat(rng.uniform(-0.5, 0.5, int(seconds) + 1), 20)[:t.size]
        w = np.repeat(rng.uniform(-1.0, 1.0, int(seconds) + 1), 20)[:t.size]
        cmd = write_commands(root / 'commands' / f'bag{k:03d}', t, v, w)
        rec = root / 'recorded' / f'bag{k:03d}'
        replay(str(cmd), str(rec), params=resolve(BASE_PARAMS, body_params(noise=0.001, seed=k)),
               ground_truth=True)
        commands.append(cmd)
        recordings.append(rec)
    return commands, recordings


def _cpu() -> float:
    """Return CPU seconds of this process and its finished children (user + system)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed(fn: Callable[[], Any], repeat: int, before: Optional[Callable[[], None]] = None
          ) -> Tuple[float, float, Any]:
    """
    Run ``fn`` ``repeat`` times (``before`` untimed each time).

    :returns: the best wall time, the CPU time of that run (this process and its finished
        worker processes; a Dask cluster's workers are not counted), and the last value.
    """
    best, best_cpu, value = float('inf'), float('nan'), None
    for _ in range(repeat):
        if before is not None:
            before()
        cpu = _cpu()
        start = time.perf_counter()
        value = fn()
        wall = time.perf_counter() - start
        if wall < best:
            best, best_cpu = wall, _cpu() - cpu
    return best, best_cpu, value


def main() -> None:
    """Build the bags, time every way, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--bags', type=int, default=200)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--jobs-max', type=int, default=2 * (os.cpu_count() or 1))
    parser.add_argument('--dir', default=None, help='work directory (default: a temporary one)')
    docs_tables.add_option(parser)
    args = parser.parse_args()
    root = Path(args.dir or tempfile.mkdtemp(prefix='bench_batch_'))
    try:
        run(root, args)
    finally:
        if args.dir is None:
            shutil.rmtree(root, ignore_errors=True)


def run(root: Path, args: argparse.Namespace) -> None:
    """Time replay and calibrate every way over the bags in ``root``."""
    run_stamp = docs_tables.start('batch')
    start = time.perf_counter()
    commands, recordings = make_bags(root, args.bags, args.seconds)
    print(f'{args.bags} bags of {args.seconds:g} s written and recorded in '
          f'{time.perf_counter() - start:.1f} s; cpu count {os.cpu_count()}, load '
          f'{os.getloadavg()[0]:.2f}')
    out = root / 'replayed'
    items = [(str(c), str(out / c.name)) for c in commands]
    replay_work = partial(replay_item, params=resolve(BASE_PARAMS, BELIEVED), progress=False,
                          overwrite=True)
    values = resolve(BASE_PARAMS, BELIEVED)
    geometry = base_config(values).geometry
    read_work = partial(read_bag)

    def fresh_output() -> None:
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()

    def do_replay(**how: Any) -> List[Tuple[float, ...]]:
        outcomes = batch.run_batch(replay_work, items, prog='bench', progress=False, **how)
        assert all(o.ok for o in outcomes), [o.error for o in outcomes if not o.ok]
        return [o.value.final_pose for o in outcomes]

    def do_calibrate(**how: Any) -> np.ndarray:
        outcomes = batch.run_batch(read_work, recordings, prog='bench', progress=False, **how)
        assert all(o.ok for o in outcomes), [o.error for o in outcomes if not o.ok]
        cal = calibrate([o.value[0] for o in outcomes], geometry)
        return cal.multipliers

    ways: List[Tuple[str, Dict[str, Any]]] = [('1 job', {'jobs': 1}), ('2 jobs', {'jobs': 2}),
                                              (f'{args.jobs_max} jobs', {'jobs': args.jobs_max})]
    ways.append(('dask, 2 workers', {'scheduler': None}))
    rows = []
    reference: Dict[str, Any] = {}
    cluster = None
    try:
        for name, how in ways:
            if 'scheduler' in how:
                # started last: its threads would make the local pools use forkserver
                from dask.distributed import LocalCluster
                cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host='127.0.0.1', dashboard_address=None,
                                       scheduler_kwargs={'dashboard_address': '127.0.0.1:0'})
                how = {'scheduler': cluster.scheduler_address}
            load = os.getloadavg()[0]
            t_rep, c_rep, poses = timed(lambda: do_replay(**how), args.repeat, fresh_output)
            t_cal, c_cal, mult = timed(lambda: do_calibrate(**how), args.repeat)
            same_rep = reference.setdefault('replay', poses) == poses
            same_cal = np.array_equal(reference.setdefault('calibrate', mult), mult)
            if 'scheduler' in how:
                c_rep = c_cal = float('nan')
            rows.append((name, t_rep, c_rep, t_cal, c_cal, same_rep and same_cal, load))
    finally:
        if cluster is not None:
            cluster.close()
    base_rep, base_cal = rows[0][1], rows[0][3]
    print(f'load after: {os.getloadavg()[0]:.2f}; best of {args.repeat}; multipliers '
          f'{np.round(reference["calibrate"], 6).tolist()}')
    lines = ['| way | load before | replay bags/s | speed-up | CPU ms/bag | calibrate bags/s | '
             'speed-up | CPU ms/bag | same results |',
             '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']

    def ms(cpu: float) -> str:
        return 'n/a' if cpu != cpu else f'{1000 * cpu / args.bags:.0f}'
    for name, t_rep, c_rep, t_cal, c_cal, same, load in rows:
        lines.append(f'| {name} | {load:.1f} | {args.bags / t_rep:.1f} | '
                     f'{base_rep / t_rep:.2f}x | {ms(c_rep)} | {args.bags / t_cal:.1f} | '
                     f'{base_cal / t_cal:.2f}x | {ms(c_cal)} | {"yes" if same else "NO"} |')
    lines += ['', f'{args.bags} bags of {args.seconds:g} s, best of {args.repeat}; '
              '`load before` is the 1-minute load average when each way started.']
    print('\n'.join(lines))
    if args.markdown:
        run_stamp.write(args.markdown, '\n'.join(lines))


if __name__ == '__main__':
    main()
