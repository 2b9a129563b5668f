"""
Benchmark: fleet_node with a world, 100 robots at 50 Hz with 360-beam scans at 10 Hz (not a test).

In one run, two child processes run in turn for the same time, each a
:class:`diffdrive_ros.nodes.fleet_node.FleetNode` with the same ``--robots`` robots at
``--rate`` Hz, at the same start poses (the nodes' free places of ``maps/warehouse.yaml``,
every body clear of the walls and of the other robots, checked with
:meth:`diffdrive_ros.core.world.World.start_problems`):

* ``no map``: no world (the baseline: no collisions, no scans);
* ``world``: ``map: maps/warehouse.yaml`` (0.05 m cells), collisions on, ``scan.rate``
  ``--scan-rate`` Hz, the default 360 beams (``scan.angle_min`` -pi to ``scan.angle_max``
  pi - 1 deg by 1 deg), ``scan.range_max`` 12 m: every robot's scan in one vectorised call, the
  robots seeing each other;
* ``world, no scan``: the same world with ``scan.rate: 0`` (collisions alone), which tells the
  cost of the scans from that of the collisions.

While a child runs, this process publishes on every robot's ``cmd_vel`` at 10 Hz (raw Twist
bytes; each robot its own seeded forward speed and turn rate, so some drive into walls and into
each other) and counts the ``scan`` messages of a few robots. Each child spins for a warm-up,
then measures for ``--duration`` seconds its own CPU time (``time.process_time``: all threads,
DDS included), the ticks its timer ran, the scan calls and the contacts begun
(:attr:`diffdrive_ros.core.world.World.contacts`). Printed per case: CPU as % of one core,
CPU per tick, ticks delivered (of the nominal ``rate * duration``), scans per robot per second
(published, and received here), the 99th percentile and the longest wall time of one tick (the
timer drops a tick when one runs later than a whole period) and the ticks longer than a period,
and the contacts. Then the per-stage split, timed in this
process on the core without ROS: the fleet's motion step with and without the world, the scan
of every robot, and its encoding into LaserScan messages.

Target (issue 17): the world case within one core (<= 100 %) with >= 98 % of the ticks. No
test asserts it.

Run: ``.venv/bin/python bench/world.py [--duration 10] [--robots 100] [--rate 50]`` with the
ROS environment of the working rules (SHM, localhost, own domain id).
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence

import docs_tables

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / 'maps' / 'warehouse.yaml'
CMD_RATE = 10.0
RADIUS = 0.27  # footprint_radius's default
LISTENED = 5  # robots whose scans this process counts
KINDS = ('no map', 'world, no scan', 'world')


def spin_measured(node: Any, executor: Any, ticks: Any, warmup: float,
                  duration: float) -> Dict[str, float]:
    """Spin ``node``; measure CPU and ticks over ``duration`` s after ``warmup`` s."""
    executor.add_node(node)
    start = time.monotonic() + warmup
    end = start + duration
    while time.monotonic() < start:
        executor.spin_once(timeout_sec=0.05)
    t0, cpu0, n0 = time.monotonic(), time.process_time(), ticks()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    t1, cpu1, n1 = time.monotonic(), time.process_time(), ticks()
    return {'start': t0, 'end': t1, 'cpu': cpu1 - cpu0, 'ticks': n1 - n0}


def _names(n: int) -> List[str]:
    return [f'robot{i}' for i in range(1, n + 1)]


def start_poses(n: int, seed: int) -> Any:
    """
    Return ``(n, 3)`` start poses on the map: the nodes' own placement of robots without poses.

    :meth:`diffdrive_ros.core.world.World.place` with ``layout_spacing``'s default and bound
    (:func:`diffdrive_ros.params.fleet.placement_pitch`): free places nearest ``(0, 0)``, every
    body clear of the walls and of the others, for 1000 robots too (the seeded random poses of
    before ran out of candidates there, an IndexError). ``seed`` is kept for the commands.
    """
    from diffdrive_ros.core.fleet import grid_poses
    from diffdrive_ros.core.world import World
    from diffdrive_ros.params.fleet import placement_pitch
    from diffdrive_ros.world.mapfile import load_map

    del seed  # the placement is deterministic
    grid = load_map(str(MAP))
    world = World(grid, RADIUS, n)
    pitch, low = placement_pitch({})
    try:
        poses = world.place(grid_poses(n, pitch), pitch, low)
    except ValueError as err:
        raise SystemExit(f'could not place {n} robots: {err}') from None
    problems = world.start_problems(poses)
    if problems:
        raise SystemExit(f'could not place {n} robots: {problems[0]}')
    return poses


def _params_file(directory: str, kind: str, poses: Any, rate: float, scan_rate: float) -> str:
    path = Path(directory) / f'world_{kind.replace(" ", "_")}.yaml'
    flat = ', '.join(f'{v:.4f}' for v in poses.reshape(-1))
    text = ('/**:\n  ros__parameters:\n'
            f'    robots: [{", ".join(_names(len(poses)))}]\n'
            f'    initial_poses: [{flat}]\n'
            f'    publish_rate: {rate}\n'
            '    cmd_vel_type: twist\n')
    if kind != 'no map':
        text += (f'    map: {MAP}\n'
                 f'    footprint_radius: {RADIUS}\n'
                 '    scan:\n'
                 f'      rate: {scan_rate if kind == "world" else 0.0}\n'
                 '      range_max: 12.0\n')
    path.write_text(text)
    return str(path)


def child(params_file: str, warmup: float, duration: float) -> None:
    """Run one measured fleet_node and print its figures as JSON."""
    import rclpy
    from diffdrive_ros.nodes.fleet_node import FleetNode
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init(args=['bench', '--ros-args', '--params-file', params_file])
    executor = SingleThreadedExecutor()

    class CountingFleet(FleetNode):
        """FleetNode that counts its ticks."""

        count = 0
        durations: List[float] = []

        def _tick(self) -> None:
            self.count += 1
            t0 = time.monotonic()
            super()._tick()
            self.durations.append(time.monotonic() - t0)

    node = CountingFleet()
    scans = [0]
    world = None if node.world is None else node.world.world
    if world is not None:  # count the scan calls (one per due tick, every robot in it)
        cast = world.scan

        def counted(*args: Any, **kwargs: Any) -> Any:
            scans[0] += 1
            return cast(*args, **kwargs)

        world.scan = counted
    contacts = (lambda: 0) if world is None else (lambda: int(world.contacts.sum()))
    marks: Dict[str, int] = {}

    def ticks() -> int:  # called once at the start and once at the end of the window
        key = 'end' if 'start' in marks else 'start'
        marks[key + '_scans'], marks[key + '_contacts'] = scans[0], contacts()
        marks[key + '_ticks'] = len(node.durations)
        marks[key] = 1
        return node.count

    sys.stderr.write('child ready\n')
    result = spin_measured(node, executor, ticks, warmup, duration)
    result['scans'] = marks['end_scans'] - marks['start_scans']
    durations = sorted(node.durations[marks['start_ticks']:marks['end_ticks']])
    result['longest'] = durations[-1] if durations else 0.0
    result['p99'] = durations[int(0.99 * (len(durations) - 1))] if durations else 0.0
    period = 1.0 / node.params['publish_rate']
    result['over'] = sum(1 for d in durations if d > period)
    result['contacts'] = marks['end_contacts'] - marks['start_contacts']
    result['contacts_total'] = contacts()
    result['touching'] = 0 if world is None else int(world.touching.sum())
    print(json.dumps(result), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _commands(n: int, seed: int) -> List[bytes]:
    """Return each robot's Twist, serialized: 0.2 to 0.6 m/s, -0.4 to 0.4 rad/s, seeded."""
    import numpy as np
    from geometry_msgs.msg import Twist
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(seed)
    out = []
    for v, w in zip(rng.uniform(0.2, 0.6, n), rng.uniform(-0.4, 0.4, n)):
        msg = Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        out.append(serialize_message(msg))
    return out


def measure(n: int, params_file: str, warmup: float, duration: float,
            commands: Sequence[bytes]) -> Dict[str, float]:
    """Run one child while this process commands every robot and counts a few robots' scans."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import LaserScan

    proc = subprocess.Popen(
        [sys.executable, __file__, '--child', '--params', params_file, '--warmup', str(warmup),
         '--duration', str(duration)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('commander')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    names = _names(n)
    pubs = [node.create_publisher(Twist, f'/{r}/cmd_vel', 10) for r in names]
    stamps: List[float] = []
    for r in names[:LISTENED]:
        node.create_subscription(LaserScan, f'/{r}/scan',
                                 lambda _: stamps.append(time.monotonic()), 10, raw=True)
    node.create_timer(1.0 / CMD_RATE,
                      lambda: [p.publish(data) for p, data in zip(pubs, commands)])
    try:
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.try_shutdown()
    lines = [line for line in out.splitlines() if line.startswith('{')]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f'child failed ({proc.returncode}): {err[-2000:]}')
    result = json.loads(lines[-1])
    result['received'] = sum(1 for t in stamps if result['start'] <= t <= result['end'])
    return result


def stages(poses: Any, rate: float, scan_rate: float, seconds: float = 1.0) -> Dict[str, float]:
    """
    Time the stages of a world tick on the core, in this process: s of CPU per call.

    :returns: ``step, no map``, ``step, world`` (motion with the collision hook), ``scan``
        (every robot) and ``encode`` (the scans into LaserScan messages).
    """
    import numpy as np
    from diffdrive_ros.core.fleet import FleetSimulator, robot_seed
    from diffdrive_ros.core.world import ScanConfig, World
    from diffdrive_ros.messages.outputs import ScanEncoder
    from diffdrive_ros.params.base import BASE_PARAMS, base_config
    from diffdrive_ros.params.spec import defaults
    from diffdrive_ros.world.mapfile import load_map

    n = len(poses)
    names = _names(n)
    seeds = [robot_seed(0, name) for name in names]
    config = base_config(defaults(BASE_PARAMS))
    scan = ScanConfig(rate=scan_rate, range_max=12.0)
    world = World(load_map(str(MAP)), RADIUS, n, scan, seeds)
    rng = np.random.default_rng(2)
    v, w = rng.uniform(0.2, 0.6, n), rng.uniform(-0.4, 0.4, n)
    dt = 1.0 / rate

    def timed(fn: Any) -> float:
        fn()  # compile, caches
        calls, t0 = 0, time.process_time()
        while time.process_time() - t0 < seconds:
            fn()
            calls += 1
        return (time.process_time() - t0) / calls

    out: Dict[str, float] = {}
    for key, hook in (('step, no map', None), ('step, world', world)):
        sim = FleetSimulator(config, poses, seeds, hook)
        clock = [0.0, 0]
        every = max(1, int(round(rate / CMD_RATE)))

        def step(sim: Any = sim, clock: List[Any] = clock) -> None:
            clock[0] += dt
            clock[1] += 1
            if clock[1] % every == 0:  # fresh commands at CMD_RATE, as from cmd_vel
                sim.set_commands(np.arange(n), v, w, np.full(n, clock[0]))
            sim.step(clock[0], dt)

        sim.set_commands(np.arange(n), v, w, np.zeros(n))
        out[key] = timed(step)
    ranges = world.scan(poses)
    out['scan'] = timed(lambda: world.scan(poses))
    encoder = ScanEncoder([f'{r}/base_scan' for r in names], scan)
    out['encode'] = timed(lambda: encoder.encode(10 ** 9, ranges))
    out['contacts'] = int(world.contacts.sum())
    return out


def _load() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def main(argv: Optional[Sequence[str]] = None) -> None:
    """Run both cases and the stage split, and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--robots', type=int, default=100)
    parser.add_argument('--rate', type=float, default=50.0)
    parser.add_argument('--scan-rate', type=float, default=10.0)
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--warmup', type=float, default=3.0)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--child', action='store_true')
    parser.add_argument('--params')
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    if args.child:
        child(args.params, args.warmup, args.duration)
        return
    run = docs_tables.start('world', argv)
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)  # the children inherit it
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:  # a domain of its own: another run cannot mix in
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    n, rate = args.robots, args.rate
    print(f'world bench: {n} robots at {rate:g} Hz, scans at {args.scan_rate:g} Hz (360 beams, '
          f'range_max 12 m) on {MAP.name}; {os.cpu_count()} cores, load {_load()}, commit '
          f'{run.commit}; {args.duration:g} s measured per run after {args.warmup:g} s warm-up')
    poses = start_poses(n, args.seed)
    commands = _commands(n, args.seed)
    header = ('| case | CPU, % of a core | CPU/tick | ticks delivered | scans/robot/s '
              '(published) | scans/robot/s (received) | tick wall p99 / max | ticks > 1 period '
              '| contacts begun |')
    rule = '|' + ' --- |' * (header.count('|') - 1)
    print(header)
    print(rule)
    rows = []
    nominal = rate * args.duration
    with tempfile.TemporaryDirectory() as tmp:
        for kind in KINDS:
            params = _params_file(tmp, kind, poses, rate, args.scan_rate)
            f = measure(n, params, args.warmup, args.duration, commands)
            span = f['end'] - f['start']
            scans = f'{f["scans"] / span:.2f}' if kind == 'world' else '-'
            received = f'{f["received"] / LISTENED / span:.2f}' if kind == 'world' else '-'
            contacts = (f'{f["contacts"]} ({f["contacts_total"]} since start, '
                        f'{f["touching"]} touching at the end)') if kind != 'no map' else '-'
            wall = f'{f["p99"] * 1e3:.1f} / {f["longest"] * 1e3:.1f} ms'
            row = (f'| {kind} | {100 * f["cpu"] / span:.0f} % | '
                   f'{f["cpu"] / max(f["ticks"], 1) * 1e3:.2f} ms | '
                   f'{100 * f["ticks"] / nominal:.1f} % | {scans} | {received} | {wall} | '
                   f'{f["over"]} | {contacts} |')
            rows.append(row)
            print(row, flush=True)
    split = stages(poses, rate, args.scan_rate)
    per_second = {'step, no map': rate, 'step, world': rate, 'scan': args.scan_rate,
                  'encode': args.scan_rate}
    # a list, not a second table: the page's check wants one table width per block
    stage_header = ('Stages, the core alone in the bench process (CPU per call x calls per '
                    's = share of a core):')
    stage_rows = [f'- {key}: {split[key] * 1e3:.2f} ms x {per_second[key]:g}/s = '
                  f'{100 * split[key] * per_second[key]:.1f} %' for key in per_second]
    print()
    print(stage_header)
    for row in stage_rows:
        print(row)
    print(f'load after: {_load()}')
    if args.markdown:
        run.write(args.markdown, '\n'.join(
            [header, rule, *rows, '', stage_header, '', *stage_rows, '',
             f'{n} robots at {rate:g} Hz on `maps/warehouse.yaml` (0.05 m), random free start '
             f'poses (seed {args.seed}), cmd_vel at {CMD_RATE:g} Hz per robot from another '
             f'process (0.2-0.6 m/s, -0.4-0.4 rad/s); scans at {args.scan_rate:g} Hz, 360 beams '
             f'to 12 m; {args.duration:g} s measured per run after a {args.warmup:g} s warm-up; '
             f'received: the scans of {LISTENED} robots counted in the commanding process. '
             'CPU is `time.process_time` of the node process (all threads, DDS included). '
             'Target: the world within one core with >= 98 % of the ticks.']))
    if lock is not None:
        lock.close()


if __name__ == '__main__':
    main()
