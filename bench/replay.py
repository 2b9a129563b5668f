"""
Benchmark: ``replay`` on a 1,000,000-message Twist bag against two reading baselines (not a test).

The bag (``geometry_msgs/Twist`` on ``/cmd_vel`` at 50 Hz, 20,000 s of random commands) is
written with :meth:`diffdrive_ros.bag.writer.BagWriter.write_many` (the bulk path). On it, in
turn:

* ``replay``: :func:`diffdrive_ros.replay.cli.main` called in-process with the same argument
  list as the command line (the same code path: parameters, reading, :func:`simulate`, encoding
  odom, joint_states and /tf for every tick, copying the commands, writing the output bag);
* ``mcap-ros2``: ``mcap_ros2.reader.read_ros2_messages`` over the file, decoding every message;
* ``rosbags raw``: ``rosbags.rosbag2.Reader.messages()``, raw bytes, no deserialisation.

Each is run ``--repeat`` times; the best and the median wall time are kept. Printed: input
messages per second for all three and the ratios. Targets: replay >= 3x mcap-ros2 and >= 1x
rosbags raw. The output bag goes to ``--out-dir`` (default: next to the input); writing 1.1 GB
into the page cache is a large part of replay's time, and on this VM the first writes into
fresh memory are several times slower than later ones, so the first run is printed apart.

Run: ``.venv/bin/python bench/replay.py [--messages 1000000] [--repeat 3] [--dir D]
[--out-dir D]``.
"""

import argparse
from pathlib import Path
import shutil
import statistics
import tempfile
import time
from typing import Callable, Dict, List

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.replay import cli as replay
import numpy as np

RATE_HZ = 50
START_NS = 1_700_000_000 * 1_000_000_000


def make_bag(path: Path, count: int) -> None:
    """Write ``count`` random Twist commands at 50 Hz with the bulk writer."""
    rng = np.random.default_rng(1)
    layout = FixedLayout('geometry_msgs/msg/Twist')
    records = layout.encode_many(count, {'linear.x': rng.uniform(-1.0, 1.0, count),
                                         'angular.z': rng.uniform(-1.5, 1.5, count)})
    log = START_NS + np.arange(count, dtype=np.int64) * (1_000_000_000 // RATE_HZ)
    with BagWriter(path) as writer:
        writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        writer.write_many('/cmd_vel', records, log)


def run_mcap_ros2(bag: Path) -> int:
    """Decode every message with mcap-ros2-support."""
    from mcap_ros2.reader import read_ros2_messages

    n = 0
    for _ in read_ros2_messages(str(next(bag.glob('*.mcap')))):
        n += 1
    return n


def run_rosbags(bag: Path) -> int:
    """Iterate every message raw with rosbags."""
    from rosbags.rosbag2 import Reader

    n = 0
    with Reader(bag) as reader:
        for _ in reader.messages():
            n += 1
    return n


def timed(fn: Callable[[], int], repeat: int) -> List[float]:
    """Return the wall times of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return times


def main() -> None:
    """Build the bag, time the three loops, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--messages', type=int, default=1_000_000)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--dir', help='where to put the bags (default: a temporary directory)')
    parser.add_argument('--out-dir', help='where replay writes (default: --dir)')
    parser.add_argument('--compression', default='none')
    args = parser.parse_args()
    root = Path(args.dir or tempfile.mkdtemp(prefix='bench_replay_'))
    out_root = Path(args.out_dir) if args.out_dir else root
    bag = root / 'twist_bag'
    out = out_root / 'replayed'
    try:
        shutil.rmtree(bag, ignore_errors=True)
        t = time.perf_counter()
        make_bag(bag, args.messages)
        print(f'wrote {args.messages} Twist messages in {time.perf_counter() - t:.2f} s '
              f'({sum(f.stat().st_size for f in bag.iterdir()) / 1e6:.0f} MB) to {bag}')
        argv = [str(bag), '-o', str(out), '--overwrite', '--quiet', '--no-progress',
                '--compression', args.compression]
        results: Dict[str, List[float]] = {}

        def do_replay() -> int:
            if replay.main(argv) != 0:
                raise RuntimeError('replay failed')
            return args.messages

        first = timed(do_replay, 1)[0]
        results['replay'] = timed(do_replay, args.repeat)
        results['mcap-ros2 decode'] = timed(lambda: run_mcap_ros2(bag), args.repeat)
        results['rosbags raw'] = timed(lambda: run_rosbags(bag), args.repeat)
        size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
        print(f'replay output: {size:.0f} MB ({args.compression}) in {out}; first replay run '
              f'{first:.2f} s = {args.messages / first:,.0f} msg/s')
        rate = {k: args.messages / min(v) for k, v in results.items()}
        print(f"{'loop':<18} {'best s':>8} {'median s':>9} {'msg/s (best)':>14}")
        for name, times in results.items():
            print(f'{name:<18} {min(times):8.2f} {statistics.median(times):9.2f} '
                  f'{rate[name]:14,.0f}')
        r1 = rate['replay'] / rate['mcap-ros2 decode']
        r2 = rate['replay'] / rate['rosbags raw']
        print(f'replay / mcap-ros2 decode = {r1:.2f}x (target >= 3)')
        print(f'replay / rosbags raw      = {r2:.2f}x (target >= 1)')
    finally:
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)
        elif out.exists():
            shutil.rmtree(out, ignore_errors=True)


if __name__ == '__main__':
    main()
