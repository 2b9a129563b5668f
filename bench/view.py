"""
What the live view costs: ``fleet_node`` with 100 robots at 50 Hz, with and without a client.

One run, one ``fleet_node`` (``--n`` robots at ``--rate`` Hz) throughout, in four phases of
``--duration`` s after a ``--warmup``: no view; a ``view`` with no client; a Foxglove client (the
tests' ``test/js/client.js`` under node, counting) subscribed to every channel; the client gone.
Per phase: the ticks ``fleet_node`` made (counted from ``/robot1/odom`` by a probe in this
process, as a share of the nominal rate), ``fleet_node``'s, the view's and the client's CPU
(``/proc/PID/stat`` user + system time over wall time, % of one core), and the messages the
client received per second. The load average is in the stamp line.

    python bench/view.py [--n 100] [--rate 50] [--before DIR] [--markdown docs/benchmarks.md]
                         [--readme README.md]

``--before DIR`` measures first the view of another source tree (``git worktree add DIR
COMMIT``: the commit before a change) with the same fleet, so before and after are one run.

``--readme FILE`` writes the same block into the README too, which shows both figures (the
docs' block and the README's are checked equal by ``test/bench/test_docs_tables.py``).
"""

import argparse
import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Tuple

import docs_tables

REPO = Path(__file__).resolve().parents[1]
TICK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """Return a process's user + system CPU time, s."""
    with open(f'/proc/{pid}/stat') as handle:
        fields = handle.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


class Counter:
    """Count the messages of one topic in this process (a probe with its own thread)."""

    def __init__(self, topic: str) -> None:
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        self.node = rclpy.create_node('view_bench_probe')
        self.count = 0
        self.node.create_subscription(Odometry, topic, self._on, 100, raw=True)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        threading.Thread(target=self._spin, daemon=True).start()

    def _on(self, _data: bytes) -> None:
        self.count += 1

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(0.1)


def phase(pids: Dict[str, int], counter: Counter, client_counts: List[int],
          duration: float) -> Dict[str, float]:
    """Measure one phase: ticks, CPU of each process, client messages."""
    cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
    ticks0, msgs0, wall0 = counter.count, (client_counts or [0])[-1], time.monotonic()
    time.sleep(duration)
    wall = time.monotonic() - wall0
    out = {f'{k} cpu': 100 * (cpu_seconds(p) - cpu0[k]) / wall for k, p in pids.items()}
    out['ticks'] = counter.count - ticks0
    out['client'] = ((client_counts or [0])[-1] - msgs0) / wall
    out['wall'] = wall
    return out


def start_view(source: Optional[Path]) -> Tuple[subprocess.Popen, str]:
    """
    Start a ``view`` on any free port; return it and its URL.

    :param source: a source tree whose ``diffdrive_ros`` runs instead of this one (an older
        commit, for a before/after in one run), or None.
    """
    env = dict(os.environ)
    if source is not None:
        env['PYTHONPATH'] = os.pathsep.join([str(source)] + [
            p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p and Path(p) != REPO])
    view = subprocess.Popen([sys.executable, '-m', 'diffdrive_ros.tools.view', '--port', '0'],
                            stderr=subprocess.PIPE, text=True, stdout=subprocess.DEVNULL,
                            env=env, cwd=str(source or REPO))
    url = ''
    for line in view.stderr:
        match = re.search(r'serving on (ws://[0-9.]+:\d+)', line)
        if match:
            url = match.group(1)
            break
    threading.Thread(target=lambda: [None for _ in view.stderr], daemon=True).start()
    return view, url


def view_phases(fleet: subprocess.Popen, counter: Counter, source: Optional[Path],
                label: str, args: argparse.Namespace,
                children: List[subprocess.Popen]) -> Dict[str, Dict[str, float]]:
    """Measure one view: with no client, with a client on every channel, the client gone."""
    rows = {}
    view, url = start_view(source)
    children.append(view)
    pids = {'fleet_node': fleet.pid, 'view': view.pid}
    time.sleep(2 * args.warmup)  # the view starts and advertises every topic
    rows[f'{label}, no client'] = phase(pids, counter, [], args.duration)
    client = subprocess.Popen(['node', str(REPO / 'test' / 'js' / 'client.js'), url,
                               '--subscribe-all', '--count'],
                              stdout=subprocess.PIPE, text=True)
    children.append(client)
    counts: List[int] = []

    def read() -> None:
        for line in client.stdout:
            event = json.loads(line)
            if event['event'] == 'count':
                counts.append(event['messages'])

    threading.Thread(target=read, daemon=True).start()
    time.sleep(args.warmup)
    pids['client'] = client.pid
    rows[f'{label}, a client on every channel'] = phase(pids, counter, counts, args.duration)
    del pids['client']
    client.send_signal(signal.SIGTERM)
    client.wait(10)
    time.sleep(args.warmup)
    rows[f'{label}, client gone'] = phase(pids, counter, [], args.duration)
    view.send_signal(signal.SIGINT)
    try:
        view.wait(15)
    except subprocess.TimeoutExpired:
        view.kill()
    return rows


def start_fleet(tmp: Path, names: List[str], rate: float,
                children: List[subprocess.Popen]) -> Tuple[subprocess.Popen, Counter]:
    """
    Start ``fleet_node`` with ``names`` at ``rate`` Hz; return it once it ticks, and a counter.

    The process is put in ``children`` at once, so the caller stops it whatever happens next.
    The counter counts ``/robot1/odom`` (the first robot's, as every bench names them).
    """
    params = tmp / 'fleet.yaml'
    params.write_text('/**:\n  ros__parameters:\n    robots: [' + ', '.join(names)
                      + f']\n    publish_rate: {rate}\n')
    exe = Path(sys.executable).parent / 'fleet_node'
    fleet = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(params)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children.append(fleet)
    counter = Counter('/robot1/odom')
    while counter.count < 2 * rate:  # fleet_node up and ticking
        time.sleep(0.2)
    return fleet, counter


def main() -> None:
    """Run the phases and print (and write) the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--n', type=int, default=100)
    parser.add_argument('--rate', type=float, default=50.0)
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--warmup', type=float, default=5.0)
    parser.add_argument('--before', type=Path, metavar='DIR', default=None,
                        help='first measure the view of this source tree (an older commit: '
                        '`git worktree add DIR COMMIT`), in the same run')
    docs_tables.add_option(parser)
    parser.add_argument('--readme', type=Path, metavar='FILE', default=None,
                        help='write the same block into FILE (README.md) too')
    args = parser.parse_args()
    run = docs_tables.start('view')
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    names = [f'robot{k}' for k in range(1, args.n + 1)]
    children: List[subprocess.Popen] = []
    before = ''
    try:
        with tempfile.TemporaryDirectory() as tmp:
            fleet, counter = start_fleet(Path(tmp), names, args.rate, children)
            time.sleep(args.warmup)
            rows = {'no view': phase({'fleet_node': fleet.pid}, counter, [], args.duration)}
            if args.before is not None:
                before = _commit(args.before)
                rows.update(view_phases(fleet, counter, args.before.resolve(),
                                        f'view before ({before})', args, children))
            rows.update(view_phases(fleet, counter, None, 'view', args, children))
            counter.stop.set()
    finally:
        for child in reversed(children):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                try:
                    child.wait(15)
                except subprocess.TimeoutExpired:
                    child.kill()
    header = ('| phase | fleet_node ticks | fleet_node % core | view % core | '
              'client % core | messages to the client /s |')
    lines = [header, '| --- | --- | --- | --- | --- | --- |']
    for name, r in rows.items():
        share = 100 * r['ticks'] / (args.rate * r['wall'])
        client = f"{r['client cpu']:.0f} %" if 'client cpu' in r else '-'
        lines.append(f"| {name} | {share:.1f} % | {r['fleet_node cpu']:.0f} % | "
                     f"{r.get('view cpu', 0.0):.0f} % | {client} | {r['client']:.0f} |")
    lines += ['', f'fleet_node with {args.n} robots at {args.rate:g} Hz and one view at a time, '
              f'{args.duration:g} s per phase after {args.warmup:g} s; ticks counted from '
              '/robot1/odom (% of the nominal rate); CPU from /proc (100 % = one core); the '
              'client is test/js/client.js under node, counting.']
    if before:
        lines[-1] += (f' "view before ({before})" is the view of commit {before}, measured in '
                      "the same run just before this commit's.")
    print('\n'.join(lines))
    if args.markdown:
        run.write(args.markdown, '\n'.join(lines))
    if args.readme:
        run.write(args.readme, '\n'.join(lines))
    if lock is not None:
        lock.close()


def _commit(tree: Path) -> str:
    """Return the short commit of a source tree (a git worktree or checkout)."""
    out = subprocess.run(['git', '-C', str(tree), 'rev-parse', '--short', 'HEAD'],
                         capture_output=True, text=True)
    return out.stdout.strip() or tree.name


if __name__ == '__main__':
    main()
