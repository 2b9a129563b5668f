"""
Benchmark: fleet_node in a world, from 100 to 3000 robots at 50 Hz with scans (not a test).

Issue 28's measurement, run as a user runs it. For each map of ``--maps`` and each N of
``--ns``, one child process runs ``fleet_node`` through its console script
(:func:`diffdrive_ros.nodes.console.fleet_node`, ``--ros-args --params-file``), on this
process's ROS domain (one of its own, claimed) and DDS on shared memory, localhost only:

* ``hall``: the 160 m x 100 m hall at 0.05 m (3200 x 2000 cells, outer walls and rows of
  shelves; ``tools/make_maps.py --hall`` draws it into a temporary folder for the run);
* ``warehouse``: ``maps/warehouse.yaml`` (31 m x 21 m at 0.05 m).

The node's parameters: ``robots`` robot1..robotN, ``initial_poses`` the free places 4 m apart
that the node would choose itself with ``layout_spacing: 4.0`` (:func:`placement`: where a map
has too few, the pitch shrinks, and the row gives the pitch used; a map with no room for N is a
row of dashes),
collisions on (``footprint_radius`` 0.27 m), ``scan.rate`` ``--scan-rate`` (10 Hz) with the
default 360 beams, ``scan.range_max`` 12 m, ``publish_rate`` ``--rate`` (50 Hz),
``cmd_vel_type: twist``; the rest at their defaults.

This process is the one peer: it publishes the same Twist (v 0.3 m/s, w 0.4 rad/s: circles of
0.75 m radius that touch nothing in the hall at 4 m) on every robot's ``cmd_vel`` at 10 Hz, as
raw bytes (``publish_raw`` of one serialized message: the peer is not the bottleneck), and
reads the ``odom`` and ``scan`` of :data:`LISTENED` robots spread over the fleet (raw, counted
by arrival time). Before the window opens every robot must have been *heard*: its ``odom``
taken here at least once (a reader on every robot's odom, polled with raw takes; discovery
alone is not enough, a node can be matched and not yet ticking). Those readers then go
(``--read-all`` keeps them, and adds one on every scan: DDS delivers every message, Python
takes none), and the window opens ``--warmup`` s later, ``--duration`` s long, on
CLOCK_MONOTONIC, which the child and this process share.

The child (:func:`child`) measures over the window, in the node's own process: its CPU time
(``time.process_time``: all threads, DDS included), the ticks its timer ran and the wall time
of each, the robots scanned (the rows :meth:`~diffdrive_ros.core.world.World.scan` returned),
the contacts begun (:attr:`~diffdrive_ros.core.world.World.contacts`) and the CPU time of
the thread that runs each stage (``time.thread_time``; the scan's on every thread that casts a
share, :mod:`diffdrive_ros.core.scan_threads`, added up: stages that run at once on two threads
are not counted twice; the table) and its wall time (``perf_counter``: printed, and in
``--json``) of each stage of the tick:
``take`` (the raw takes of every ``cmd_vel``), ``decode`` (decoding and handing the commands
over), ``step`` (the core's motion step without its collision hook), ``contact``
(:meth:`~diffdrive_ros.core.world.World.move`), ``scan`` (the ray casts), ``encode`` (every
output's and every scan's CDR) and ``publish`` (the rest of the tick's process CPU, all
threads: the raw publishes, the polls of readers and services, DDS's threads meanwhile). The
stages are timed by wrapping those functions of the built node in the child
(:class:`StageProbe`), the way ``bench/fleet.py`` does: the node itself carries no timing code
(the probe's own clock reads, about 25 per tick, are in the figures). CPU rather than wall time
for the stages: on a shared machine a stage's wall time holds the waits for a core. Then the
child stops as on SIGINT, and this process notes its exit code and how long it took.

``--before REV`` (a commit, exported with ``git archive``) or ``--before DIR`` (an older
checkout): the same cases for that tree's fleet_node too, interleaved with this one (the order
alternates from case to case), in one run at one load. A stage the older node does not have
(a function renamed) reads ``-``.

Goals (issue 28, two cores): 1000 robots in the hall, >= 98 % of the ticks, every robot's scan
at >= 9.8 Hz, within 1.5 cores (stretch: 1); 300 in the warehouse within half a core. No test
asserts them.

Run: ``.venv/bin/python bench/world.py [--ns 100,300,1000,3000] [--maps hall,warehouse]
[--duration 10] [--before REV|DIR] [--markdown docs/benchmarks.md [--block world-large]]`` with
the ROS environment
of the working rules (SHM, localhost; the domain is claimed here).
"""

import argparse
import contextlib
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

# bench/ is on the path: one home for what both benches do
from base_node import _argv_named, _die_with_parent, end_child, old_tree
import docs_tables

REPO = Path(__file__).resolve().parents[1]
MAPS = {'hall': None, 'warehouse': REPO / 'maps' / 'warehouse.yaml'}  # hall: drawn per run
NS = (100, 300, 1000, 3000)
RADIUS = 0.27  # footprint_radius's default
PITCH = 4.0
CMD_RATE = 10.0
COMMAND = (0.3, 0.4)  # v, w: a circle of 0.75 m radius
LISTENED = 10  # robots whose odom and scan this process counts
STAGES = ('take', 'decode', 'step', 'contact', 'scan', 'encode', 'publish')
#: Hang guards, s (never assertions about speed): a child built, then heard (each a fixed part
#: and a part per robot: the DDS endpoints' discovery grows with N, and a fleet asks its writers
#: for readers in turn, a share per tick, so an overloaded one, a few ticks a second, takes
#: minutes to write to every reader: 3000 robots in the hall at load 6-12 had 1112 heard after
#: 210 s), then gone.
READY_TIMEOUT = (120.0, 0.1)
HEARD_TIMEOUT = (60.0, 0.3)
#: How often the wait for every robot to be heard says how far it got, s.
PROGRESS_S = 15.0
EXIT_TIMEOUT = 60.0
#: The encoder methods of the outputs (``bench/fleet.py``'s list) that are timed as encode.
OUTPUT_ENCODERS = ('odometry', 'joint_states', 'split', 'pick', 'transforms',
                   'robot_transforms')


# -- the child -------------------------------------------------------------------------------


class StageProbe:
    """
    The stages of a built fleet_node's ticks, timed over the window its stdin gives.

    Wraps, on the node object (nothing in the node's code): the timer's tick callback
    (counted, its wall time kept), the intake's ``_drain`` and ``_take``, the simulator's
    ``step``, the world's ``move`` and its scans (``scan_plan`` and ``scan_ranges``, and, on
    the class, ``raycast.CastPlan``'s ``share`` and ``finish`` on every thread that casts;
    ``scan`` in a tree before plans), the outputs' encoders and every ``encode*`` method of
    the world's scan encoders. A function the node does not have is left out (its stage reads
    as absent).

    :param node: the :class:`~diffdrive_ros.nodes.fleet_node.FleetNode`, just built.
    """

    def __init__(self, node: Any) -> None:
        """Wrap the stages, say ``ready`` and start the thread that waits for the window."""
        self.totals = dict.fromkeys(STAGES + ('tick',), 0.0)  # wall, s
        # the tick: process CPU (all threads); a stage: its thread's CPU (added up over threads)
        self.cpu = dict.fromkeys(STAGES + ('tick',), 0.0)  # s
        self._lock = threading.Lock()  # the scan stage runs on several threads at once
        self.found: set = set()
        self.ticks = 0
        self.scanned = 0
        self.tick_log: List[Tuple[float, float]] = []  # (start, wall) of every tick
        self._node = node
        self._wrap_tick(node)
        intake = getattr(node, 'intake', None)
        self._wrap(intake, '_drain', 'take')
        self._wrap(intake, '_take', 'decode')
        simulator = getattr(node, 'simulator', None)
        self._wrap(simulator, 'step', 'step')
        self.world = getattr(simulator, 'world', None) or getattr(
            getattr(node, 'world', None), 'world', None)
        self._wrap(self.world, 'move', 'contact')
        if hasattr(self.world, 'scan_plan'):  # a tick's cast: prepared, shared, finished, read
            from diffdrive_ros.core import raycast
            self._wrap(self.world, 'scan_plan', 'scan')
            self._wrap(raycast.CastPlan, 'share', 'scan')
            self._wrap(raycast.CastPlan, 'finish', 'scan')
            self._wrap(self.world, 'scan_ranges', 'scan', count=True)
        else:  # a tree before plans: one World.scan call (or one per chunk)
            self._wrap(self.world, 'scan', 'scan', count=True)
        outputs = getattr(node, 'outputs', None)
        encoder = getattr(outputs, 'encoder', None) or getattr(node, '_encoder', None)
        for name in OUTPUT_ENCODERS:
            self._wrap(encoder, name, 'encode')
        node_world = getattr(node, 'world', None)
        for value in list(vars(node_world).values()) if node_world is not None else []:
            if type(value).__name__.endswith('Encoder'):  # the scans' (ScanEncoder)
                for name in dir(value):
                    if name.startswith('encode') and callable(getattr(value, name)):
                        self._wrap(value, name, 'encode')
        self.threads = len(os.listdir('/proc/self/task'))
        print('ready', flush=True)
        threading.Thread(target=self._measure, daemon=True).start()

    def _wrap_tick(self, node: Any) -> None:
        for timer in node.timers:
            if getattr(timer.callback, '__name__', '') == '_tick':
                tick = timer.callback
                log, totals, cpu = self.tick_log, self.totals, self.cpu

                def counted() -> None:
                    self.ticks += 1
                    t0, c0 = time.perf_counter(), time.process_time()
                    try:
                        tick()
                    finally:
                        cpu['tick'] += time.process_time() - c0
                        wall = time.perf_counter() - t0
                        totals['tick'] += wall
                        log.append((time.monotonic() - wall, wall))

                timer.callback = counted
                self.found.add('tick')

    def _wrap(self, owner: Any, name: str, stage: str, count: bool = False) -> None:
        func = getattr(owner, name, None)
        if func is None or not callable(func):
            return
        totals, cpu, lock = self.totals, self.cpu, self._lock

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                out = func(*args, **kwargs)
            finally:
                spent, wall = time.thread_time() - c0, time.perf_counter() - t0
                with lock:
                    cpu[stage] += spent
                    totals[stage] += wall
            if count:
                with lock:
                    self.scanned += len(out)
            return out

        setattr(owner, name, timed)
        self.found.add(stage)

    def _contacts(self) -> int:
        return 0 if self.world is None else int(self.world.contacts.sum())

    def _snapshot(self) -> Dict[str, Any]:
        return {'t': time.monotonic(), 'cpu': time.process_time(), 'ticks': self.ticks,
                'scanned': self.scanned, 'contacts': self._contacts(),
                'totals': dict(self.totals), 'stage_cpu': dict(self.cpu)}

    def _stages(self, a: Dict[str, float], b: Dict[str, float]) -> Dict[str, float]:
        """Return each stage's time between two snapshots; ``publish``: the rest of the tick."""
        stages = {k: b[k] - a[k] for k in a if k in self.found}
        timed = sum(stages.get(k, 0.0) for k in STAGES if k != 'publish')
        if 'step' in stages and 'contact' in stages:  # the collision hook runs inside step
            stages['step'] -= stages['contact']
            timed -= stages['contact']
        if 'tick' in stages:
            stages['publish'] = stages['tick'] - timed
        return stages

    def _measure(self) -> None:
        line = sys.stdin.readline()
        if not line:  # the bench went away
            os.kill(os.getpid(), signal.SIGINT)
            return
        start, end = (float(x) for x in line.split())
        time.sleep(max(0.0, start - time.monotonic()))
        a = self._snapshot()
        time.sleep(max(0.0, end - time.monotonic()))
        b = self._snapshot()
        import diffdrive_ros

        walls = sorted(w for t, w in list(self.tick_log) if a['t'] <= t <= b['t'])
        walls_of, cpu_of = (self._stages(a[key], b[key]) for key in ('totals', 'stage_cpu'))
        result = {key: b[key] - a[key] for key in ('cpu', 'ticks', 'scanned', 'contacts')}
        result.update(
            start=a['t'], end=b['t'], stages=cpu_of, stage_walls=walls_of, threads=self.threads,
            p99=walls[min(len(walls) - 1, math.ceil(0.99 * len(walls)) - 1)] if walls else 0.0,
            longest=walls[-1] if walls else 0.0,
            over=sum(1 for w in walls if w > 1.0 / self._node.params['publish_rate']),
            touching=0 if self.world is None else int(self.world.touching.sum()),
            module=str(Path(diffdrive_ros.__file__).resolve().parent))
        print(json.dumps(result), flush=True)
        os.kill(os.getpid(), signal.SIGINT)  # as a user stops it


def child(params_file: str) -> None:
    """
    Run fleet_node as its console script does, its node measured by :class:`StageProbe`.

    Only the module's ``FleetNode`` (the class ``main`` builds) and ``main`` are assumed, so an
    older tree (``--before``) runs the same way.
    """
    from diffdrive_ros.nodes import fleet_node

    class MeasuredFleet(fleet_node.FleetNode):
        """FleetNode whose ticks' stages are timed once it is built."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.bench_probe = StageProbe(self)

    fleet_node.FleetNode = MeasuredFleet  # what main builds
    sys.argv = ['fleet_node', '--ros-args', '--params-file', params_file]
    try:
        from diffdrive_ros.nodes.console import fleet_node as script
    except ImportError:  # an older tree: the module's main
        script = fleet_node.main
    script()


# -- the peer and one case ---------------------------------------------------------------------


def _names(n: int) -> List[str]:
    return [f'robot{i}' for i in range(1, n + 1)]


def listened(n: int) -> List[int]:
    """Return the indices of the robots whose odom and scan are counted: spread, first and last."""
    m = min(n, LISTENED)
    return sorted({round(k * (n - 1) / max(1, m - 1)) for k in range(m)})


def params_file(directory: str, map_path: Path, poses: Any, rate: float,
                scan_rate: float, threads: Optional[int] = None) -> str:
    """Write the node's parameters for one case; return the file's path."""
    path = Path(directory) / f'world_{map_path.stem}_{len(poses)}_{threads}.yaml'
    flat = ', '.join(f'{v!r}' for v in poses.reshape(-1).tolist())
    path.write_text('/**:\n  ros__parameters:\n'
                    f'    robots: [{", ".join(_names(len(poses)))}]\n'
                    f'    initial_poses: [{flat}]\n'
                    f'    publish_rate: {rate}\n'
                    '    cmd_vel_type: twist\n'
                    f'    map: {map_path}\n'
                    f'    footprint_radius: {RADIUS}\n'
                    '    scan:\n'
                    f'      rate: {scan_rate}\n'
                    '      range_max: 12.0\n'
                    + ('' if threads is None else f'      threads: {threads}\n'))
    return str(path)


def placement(map_path: Path, n: int) -> Tuple[Optional[float], Any]:
    """
    Return the pitch and the ``(n, 3)`` poses of ``n`` robots 4 m apart, or None and why not.

    The nodes' own placement (:meth:`~diffdrive_ros.core.world.World.place` with
    ``layout_spacing`` 4 m and its lower bound: free places, the pitch shrunk where there are
    too few), run here and handed to the node as ``initial_poses``, so that an older node
    without it (``--before``) stands its robots at the same places.
    """
    from diffdrive_ros.core.fleet import grid_poses
    from diffdrive_ros.core.world import World
    from diffdrive_ros.params.fleet import placement_pitch
    from diffdrive_ros.world.mapfile import load_map

    world = World(load_map(str(map_path)), RADIUS, n)
    try:
        poses = world.place(grid_poses(n, PITCH), *placement_pitch({'layout_spacing': PITCH}))
    except ValueError as err:
        return None, str(err)
    return (PITCH if world.start_poses is None else float(world.start_pitch)), poses


class Child:
    """
    One fleet_node child: its stdout read by a thread (``ready``, then its figures as JSON).

    :param argv: the child's options.
    :param env: its environment.
    :param log: where its stderr goes.
    """

    def __init__(self, argv: List[str], env: Dict[str, str], log: Any) -> None:
        """Start the child."""
        self.started = time.monotonic()
        self.ready_at: Optional[float] = None
        self.result: Optional[Dict[str, Any]] = None
        self.result_at: Optional[float] = None
        self._log = log
        self.proc = subprocess.Popen(
            [sys.executable, __file__, '--child', '--parent', str(os.getpid()), *argv],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.strip() == 'ready':
                self.ready_at = time.monotonic()
            elif line.startswith('{'):
                self.result = json.loads(line)
                self.result_at = time.monotonic()

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        self.proc.stdin.write(line + '\n')
        self.proc.stdin.flush()

    def tail(self) -> str:
        """Return the end of the child's stderr, one line."""
        self._log.flush()
        self._log.seek(0)
        return ' | '.join(self._log.read().splitlines()[-4:])[-600:]

    def stop(self) -> None:
        """End the child if it still runs: SIGINT, then SIGKILL."""
        end_child(self.proc, signal.SIGINT, 10.0)


def run_case(map_path: Path, poses: Any, tree: Optional[str], args: Any,
             directory: str, threads: Optional[int] = None) -> Dict[str, Any]:
    """
    Run one child while this process commands every robot; return its figures and ours.

    :raises RuntimeError: a child that failed, or did not get ready, heard or gone in time.
    """
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import LaserScan

    n = len(poses)
    env = dict(os.environ)
    if tree:
        env['PYTHONPATH'] = tree + os.pathsep + env.get('PYTHONPATH', '')
    names = _names(n)
    command = Twist()
    command.linear.x, command.angular.z = COMMAND
    data = serialize_message(command)
    node = rclpy.create_node('bench_commander')
    ears = rclpy.create_node('bench_ears')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # no QoS event handlers: rclpy's defaults put two events per publisher in every wait set
    # the executor builds, and 1000 of them took 93 % of a core here (8 % without)
    quiet = PublisherEventCallbacks(use_default_callbacks=False)
    sends = [node.create_publisher(Twist, f'/{r}/cmd_vel', 10,
                                   event_callbacks=quiet).handle.publish_raw for r in names]
    node.create_timer(1.0 / CMD_RATE, lambda: [send(data) for send in sends])
    arrivals: Dict[str, Dict[int, List[float]]] = {'odom': {}, 'scan': {}}
    for i in listened(n):
        for kind, msg_type in (('odom', Odometry), ('scan', LaserScan)):
            got = arrivals[kind].setdefault(i, [])
            node.create_subscription(msg_type, f'/{names[i]}/{kind}',
                                     lambda _, got=got: got.append(time.monotonic()), 10,
                                     raw=True)
    odoms = [ears.create_subscription(Odometry, f'/{r}/odom', lambda _: None, 10, raw=True)
             for r in names]
    if args.read_all:
        for r in names:
            ears.create_subscription(LaserScan, f'/{r}/scan', lambda _: None, 10, raw=True)
    unheard = set(range(n))
    log = tempfile.TemporaryFile('w+')
    params = params_file(directory, map_path, poses, args.rate, args.scan_rate, threads)
    kid = Child(['--params', params], env, log)
    window: Optional[Tuple[float, float]] = None
    heard_at = None
    listening = False
    try:
        deadline = time.monotonic() + READY_TIMEOUT[0] + READY_TIMEOUT[1] * n
        peer: List[Tuple[float, float]] = []  # (monotonic, this process's CPU) in the window
        while kid.result is None and kid.proc.poll() is None:
            executor.spin_once(timeout_sec=0.02)
            if window is not None and window[0] <= time.monotonic() <= window[1]:
                peer.append((time.monotonic(), time.process_time()))
            if window is None and kid.ready_at is not None:
                if not listening:  # built: the time to be heard starts now
                    listening = True
                    deadline = kid.ready_at + HEARD_TIMEOUT[0] + HEARD_TIMEOUT[1] * n
                    said = kid.ready_at
                if time.monotonic() - said > PROGRESS_S:
                    said = time.monotonic()
                    print(f'  {n - len(unheard)} of {n} robots heard, '
                          f'{said - kid.ready_at:.0f} s after the node was built', flush=True)
                for i in list(unheard):  # a raw take: no message built
                    if odoms[i].handle.take_message(Odometry, True) is not None:
                        unheard.discard(i)
                if not unheard:
                    heard_at = time.monotonic()
                    if not args.read_all:  # the fleet writes only to writers a reader matches
                        ears.destroy_node()
                        ears = None
                    start = time.monotonic() + args.warmup
                    window = (start, start + args.duration)
                    kid.send(f'{window[0]!r} {window[1]!r}')
                    deadline = window[1] + EXIT_TIMEOUT
            if time.monotonic() > deadline:
                what = 'get ready' if kid.ready_at is None else \
                    f'be heard ({len(unheard)} robots unheard)' if window is None else 'report'
                raise RuntimeError(f'{map_path.stem}, {n} robots: the child did not {what} in '
                                   f'time: {kid.tail()}')
        if kid.result is None:
            raise RuntimeError(f'{map_path.stem}, {n} robots: the child exited with code '
                               f'{kid.proc.returncode}: {kid.tail()}')
        try:
            code = kid.proc.wait(timeout=EXIT_TIMEOUT)
        except subprocess.TimeoutExpired:
            code = None
        gone = time.monotonic()
    finally:
        kid.stop()
        node.destroy_node()
        if ears is not None:
            ears.destroy_node()
    result = kid.result
    result['peer_cpu'] = ((peer[-1][1] - peer[0][1]) / (peer[-1][0] - peer[0][0])
                          if len(peer) > 1 and peer[-1][0] > peer[0][0] else float('nan'))
    if tree and not Path(result['module']).is_relative_to(Path(tree).resolve()):
        raise RuntimeError(f'the child ran {result["module"]}, not the tree under {tree}')
    span = result['end'] - result['start']
    for kind, robots in arrivals.items():  # per robot listened: its messages in the window
        inside = [sum(1 for t in got if result['start'] <= t <= result['end'])
                  for got in robots.values()]
        result[f'{kind}_received'] = sum(inside) / len(inside) / span
        result[f'{kind}_fewest'] = min(inside)
    result.update(ready=kid.ready_at - kid.started, heard=heard_at - kid.ready_at,
                  exit_code=code, exit_after=gone - kid.result_at, n=n, span=span)
    if code != 0:
        print(f'warning: the child exited with code {code}: {kid.tail()}', flush=True)
    return result


# -- the table -------------------------------------------------------------------------------


HEADER = ('| map | N | pitch | code | ready | ticks delivered | CPU/tick | % of a core | '
          'peer % of a core | tick wall p99 / max | scans/robot/s cast / received | '
          'CPU per scan | odom/robot/s received | contacts begun | take | decode | step | '
          'contact | scan | encode | publish |')


def _us(result: Dict[str, Any], stage: str, key: str = 'stages') -> str:
    spent = result[key].get(stage)
    if spent is None:
        return '-'
    return f'{spent / max(result["ticks"], 1) / result["n"] * 1e6:.2f}'


def _per_scan(result: Dict[str, Any]) -> str:
    """Return the scan stage's CPU per robot scanned, us: one robot's scan, whatever the rate."""
    spent = result['stages'].get('scan')
    if spent is None or not result['scanned']:
        return '-'
    return f'{spent / result["scanned"] * 1e6:.0f} us'


def _peer(result: Dict[str, Any]) -> str:
    """Return the commanding peer's CPU over the window, as a share of a core (or a dash)."""
    peer = result.get('peer_cpu', float('nan'))
    return '-' if not math.isfinite(peer) else f'{100 * peer:.0f} %'


def row(map_name: str, n: int, pitch: str, label: str, f: Optional[Dict[str, Any]],
        rate: float) -> str:
    """Return the table's line for one case and tree (dashes when the case did not run)."""
    cells = [map_name, str(n), pitch, label]
    if f is None:
        return '| ' + ' | '.join(cells + ['-'] * (HEADER.count('|') - 1 - len(cells))) + ' |'
    span = f['span']
    cells += [f'{f["ready"]:.1f} s', f'{100 * f["ticks"] / (rate * span):.1f} %',
              f'{f["cpu"] / max(f["ticks"], 1) * 1e3:.2f} ms',
              f'{100 * f["cpu"] / span:.0f} %', _peer(f),
              f'{f["p99"] * 1e3:.1f} / {f["longest"] * 1e3:.1f} ms',
              f'{f["scanned"] / n / span:.2f} / {f["scan_received"]:.2f}', _per_scan(f),
              f'{f["odom_received"]:.1f}', str(f['contacts'])]
    cells += [_us(f, stage) for stage in STAGES]
    return '| ' + ' | '.join(cells) + ' |'


_NOTE = ('{duration:g} s measured per case after every robot was heard and a {warmup:g} s '
         'warm-up; fleet_node through its console script, robots on the free places the node '
         'chooses with `layout_spacing` {pitch:g} m (`pitch`: the one used, smaller where the '
         'map has too few places at {pitch:g} m), collisions on, scans at {scan:g} Hz (360 '
         'beams to 12 m), '
         '{rate:g} Hz ticks; every robot commanded at {cmd:g} Hz (v {v:g} m/s, w {w:g} rad/s) '
         'by one peer process (raw publishes), which counts the odom and scans of {listened} '
         'robots spread over the fleet{read}. `hall`: 160 m x 100 m at 0.05 m '
         '(`tools/make_maps.py --hall`), `warehouse`: `maps/warehouse.yaml` (31 m x 21 m). '
         '`code`: `before` is the fleet_node of the --before commit, `after` this one '
         '(`after, k threads`: with `scan.threads: k`), interleaved. `ready`: from the '
         'process start to the node built. CPU: the node '
         "process's `time.process_time` (all threads, DDS included) per tick delivered, and "
         "as a share of one core; `peer`: the commanding process's own CPU over the window "
         "(its publishers have no QoS event handlers: with rclpy's defaults it took 93 % of "
         'a core for 1000 robots, and the node had one core left). `scans/robot/s cast`: '
         'robots scanned per robot per second '
         'in the node; `received`: at the peer; `CPU per scan`: the scan stage per robot '
         'scanned (a tick late enough scans every robot, so the scan column per tick depends on '
         'the ticks delivered, this does not). take ... publish: CPU time per robot per '
         'tick (us) in each stage of the tick, of the thread that runs it (`scan`: of every '
         "thread that casts, added up; `publish`: the rest of the tick's process CPU, all "
         'threads: raw publishes, polls, DDS). Goals (issue 28): 1000 in the hall >= 98 % of '
         'the ticks, scans >= 9.8 Hz, within 150 % of a core (stretch 100 %); 300 in the '
         'warehouse within 50 %.')


# -- the command line ------------------------------------------------------------------------


def _load() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def _ints(text: str) -> List[int]:
    try:
        values = [int(x) for x in text.split(',') if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: comma-separated robot counts') from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f'{text!r}: counts of at least 1')
    return values


def _maps(text: str) -> List[str]:
    names = [x for x in text.split(',') if x]
    unknown = sorted(set(names) - set(MAPS))
    if not names or unknown:
        raise argparse.ArgumentTypeError(f'{text!r}: comma-separated, of {", ".join(MAPS)}')
    return names


def _block(text: str) -> str:
    if not re.fullmatch(r'world(-[a-z0-9]+)?', text):
        raise argparse.ArgumentTypeError(f'{text!r}: world or world-NAME (lower case)')
    return text


def hall(directory: str) -> Path:
    """Draw the hall into ``directory`` with ``tools/make_maps.py --hall``; its YAML."""
    subprocess.run([sys.executable, str(REPO / 'tools' / 'make_maps.py'), '--hall', '--out',
                    directory], check=True, capture_output=True)
    return Path(directory) / 'hall.yaml'


def main(argv: Optional[List[str]] = None) -> List[Dict[str, Any]]:
    """Run the cases and print the table (or, with ``--child``, be one child); the results."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--ns', type=_ints, default=list(NS), help='robot counts, e.g. 100,300')
    parser.add_argument('--maps', type=_maps, default=list(MAPS), help='hall,warehouse')
    parser.add_argument('--rate', type=float, default=50.0, help='publish_rate, Hz')
    parser.add_argument('--scan-rate', type=float, default=10.0, help='scan.rate, Hz')
    parser.add_argument('--duration', type=float, default=10.0, help='the window, s')
    parser.add_argument('--warmup', type=float, default=3.0,
                        help='from every robot heard to the window, s')
    parser.add_argument('--read-all', action='store_true',
                        help="keep a reader on every robot's odom and scan (never taken)")
    parser.add_argument('--threads', type=_ints, default=None,
                        help='scan.threads values for this tree, e.g. 1,2: a row each '
                             '(none: the default)')
    parser.add_argument('--before', metavar='REV|DIR', default=None,
                        help='a commit (exported with git archive) or an older checkout: its '
                             'fleet_node runs too, as the "before" rows')
    parser.add_argument('--json', type=Path, metavar='FILE', default=None,
                        help="also write every case's figures as JSON")
    parser.add_argument('--block', default='world', type=_block,
                        help='the block of --markdown written (default world; world-large: '
                             'the 3000-robot run, kept beside the main table)')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--parent', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--params', help=argparse.SUPPRESS)
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    if args.child:
        _die_with_parent(args.parent)
        child(args.params)
        return []
    if args.duration <= 0 or args.warmup < 0 or args.rate <= 0:
        parser.error('--duration > 0, --warmup >= 0 and --rate > 0')
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    results: List[Dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        trees: List[Tuple[str, Optional[str], Optional[int]]] = [
            ('after', None, None)] if not args.threads else [
            (f'after, {t} thread{"s" * (t != 1)}', None, t) for t in args.threads]
        name = None
        if args.before:
            directory, name = old_tree(args.before, stack)
            trees.insert(0, ('before', directory, None))
        run = docs_tables.start('world', _argv_named(argv, args.before, name), args.block)
        pin_to_this_machine(os.environ)  # the children inherit it
        if 'ROS_DOMAIN_ID' not in os.environ:  # a domain of its own: another run cannot mix in
            domain, lock = claim_domain()
            stack.callback(lock.close)
            os.environ['ROS_DOMAIN_ID'] = str(domain)
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        stack.callback(rclpy.try_shutdown)
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix='bench_world_'))
        print(f'world bench: {os.cpu_count()} cores, load {_load()}, ROS_DOMAIN_ID '
              f'{os.environ["ROS_DOMAIN_ID"]}, commit {run.commit}; N {args.ns} on '
              f'{args.maps}; {args.duration:g} s windows after every robot heard and '
              f'{args.warmup:g} s' + ('' if name is None else f'; before = {name}'), flush=True)
        rule = '|' + ' --- |' * (HEADER.count('|') - 1)
        rows: List[str] = []
        index = 0
        for map_name in args.maps:
            map_path = MAPS[map_name] or hall(tmp)
            for n in args.ns:
                pitch, poses = placement(map_path, n)
                if pitch is None:
                    print(f'{map_name}, {n} robots: not run: {poses}', flush=True)
                    rows.append(row(map_name, n, 'no room', '-', None, args.rate))
                    continue
                order = trees if index % 2 == 0 else trees[::-1]
                index += 1
                done = {}
                for label, tree, threads in order:
                    print(f'{map_name}, {n} robots ({pitch:.2f} m apart), {label}: load '
                          f'{_load()}', flush=True)
                    try:
                        f = run_case(map_path, poses, tree, args, tmp, threads)
                    except RuntimeError as err:
                        print(f'  failed: {err}', flush=True)
                        f = None
                    done[label] = f
                    if f is not None:
                        results.append({'map': map_name, 'tree': label, 'pitch': pitch, **f})
                        print(f'  {_say(f, args.rate)}', flush=True)
                for label, _, _ in trees:
                    rows.append(row(map_name, n, f'{pitch:.2f} m', label, done[label],
                                    args.rate))
                if args.markdown:  # after every case: an interrupted run keeps what it ran
                    run.write(args.markdown, _table(rule, rows, args))
        print()
        print(_table(rule, rows, args))
        print(f'load after: {_load()}', flush=True)
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))
    return results


def _say(f: Dict[str, Any], rate: float) -> str:
    """Return one case's figures in a line: what it measured."""
    stages = ', '.join(f'{stage} {_us(f, stage)} ({_us(f, stage, "stage_walls")})'
                       for stage in STAGES)
    return (f'ready {f["ready"]:.1f} s, heard {f["heard"]:.1f} s later; {f["ticks"]} ticks '
            f'({100 * f["ticks"] / (rate * f["span"]):.1f} %), {100 * f["cpu"] / f["span"]:.0f} '
            f'% of a core (the peer {_peer(f)}), {f["cpu"] / max(f["ticks"], 1) * 1e3:.2f} ms '
            'CPU/tick, tick wall p99 '
            f'{f["p99"] * 1e3:.1f} max {f["longest"] * 1e3:.1f} ms ({f["over"]} over a period), '
            f'scans/robot/s {f["scanned"] / f["n"] / f["span"]:.2f} cast '
            f'{f["scan_received"]:.2f} received, {_per_scan(f)} CPU per robot scan, odom '
            f'{f["odom_received"]:.1f}/s, contacts '
            f'{f["contacts"]} ({f["touching"]} touching), {f["threads"]} threads; us/robot/'
            f'tick, CPU (wall): {stages}; exit {f["exit_code"]} {f["exit_after"]:.1f} s after '
            'its figures')


def _table(rule: str, rows: Sequence[str], args: Any) -> str:
    read = ("; with --read-all a reader on every robot's odom and scan too" if args.read_all
            else '')
    return '\n'.join([HEADER, rule, *rows, '', _NOTE.format(
        duration=args.duration, warmup=args.warmup, pitch=PITCH, scan=args.scan_rate,
        rate=args.rate, cmd=CMD_RATE, v=COMMAND[0], w=COMMAND[1], listened=LISTENED,
        read=read)])


def _entry() -> None:
    try:
        main()
    except KeyboardInterrupt:
        sys.exit('world bench: interrupted')


if __name__ == '__main__':
    _entry()
