"""
Benchmark: robot steps per second of the learning environments, on one core (not a test).

Cases, all in the warehouse map (``maps/warehouse.yaml``), base.yaml's base, random actions drawn
ahead of time (the policy's cost left out), every step's observation encoded (64 sectors),
autoresets included:

* ``vector``: :class:`diffdrive_ros.learn.vector.DiffDriveNavVector` of N robots, one core step
  for all of them per tick; with a 64-beam scan (``scan.angle_increment`` 2 pi / 64) cast every
  step (``scan.rate`` = ``publish_rate``, one tick per step), with base.yaml's 10 Hz scan (five
  ticks per step, one scan), and with no scan (``scan.rate: 0``);
* ``single``: ``--singles`` :class:`diffdrive_ros.learn.nav.DiffDriveNav` environments stepped one
  by one in a Python loop (the same per-robot cost whatever their number, so fewer than N are
  built: each has a world of its own);
* ``fleet_node``: the ROS fleet of N robots in the same map and scan, at its fastest:
  ``publish_clock: true`` with ``speed_factor: 1000`` (each tick then spans the simulated time
  the machine took, and the timer fires as fast as it can), ticks counted over ``--duration``
  wall seconds in a child process (its own ROS domain, shared memory, localhost); a robot step
  is a tick of one robot, its scan at ``scan.rate`` = ``publish_rate`` and its odometry and
  scan published (no subscriber reads them: fleet_node encodes no message no reader matches);
  once with the scan and once without (``scan.rate: 0``).

The measuring process (and the fleet_node child) is pinned to core 0
(``os.sched_setaffinity``), so every figure is one core's. The load average is stated.

Run: ``.venv/bin/python bench/learn.py [--robots 1000] [--steps 40] [--singles 50]
[--duration 6] [--no-ros] [--markdown docs/benchmarks.md]``.
"""

import argparse
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence

import docs_tables  # bench/ is on the path when a bench script runs

REPO = Path(__file__).resolve().parents[1]
BASE = str(REPO / 'config' / 'base.yaml')
WAREHOUSE = str(REPO / 'maps' / 'warehouse.yaml')
#: A 64-beam scan over the full circle.
SCAN64 = {'scan.angle_min': -math.pi, 'scan.angle_increment': 2.0 * math.pi / 64,
          'scan.angle_max': math.pi - 2.0 * math.pi / 64}
GOAL = 100_000
STRETCH = 1_000_000


def _pin() -> str:
    """Pin this process to core 0; say what it runs on."""
    try:
        os.sched_setaffinity(0, {0})
        return 'core 0 (sched_setaffinity)'
    except (AttributeError, OSError):
        return 'all cores (could not pin)'


def _actions(steps: int, n: int, v: float, w: float) -> Any:
    import numpy as np
    rng = np.random.default_rng(0)
    return rng.uniform([-v, -w], [v, w], size=(steps, n, 2)).astype(np.float32)


def vector_case(n: int, steps: int, overrides: Dict[str, Any],
                maps: Optional[List[str]] = None) -> Dict[str, float]:
    """Step a vector env of ``n`` robots ``steps`` times; return its figures."""
    from diffdrive_ros.learn.vector import DiffDriveNavVector

    env = DiffDriveNavVector(n, BASE, maps=maps, overrides=overrides)
    env.reset(seed=0)
    actions = _actions(steps + 3, n, *env.nav.action_limits())
    for a in actions[:3]:  # warm-up: the compiled kernels, first allocations
        env.step(a)
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions[3:]:
        env.step(a)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {'robots': n, 'steps': steps, 'wall': wall, 'cpu': cpu,
            'ticks': env.nav.ticks_per_step, 'beams': 0 if env.nav.scan is None
            else env.batch.world.beam_angles.size}


def single_case(count: int, steps: int, overrides: Dict[str, Any]) -> Dict[str, float]:
    """Step ``count`` DiffDriveNav envs one by one, ``steps`` each; return the figures."""
    from diffdrive_ros.learn.config import nav_config
    from diffdrive_ros.learn.nav import DiffDriveNav

    nav = nav_config(BASE, maps=[WAREHOUSE], overrides=overrides)
    envs = [DiffDriveNav(nav=nav) for _ in range(count)]
    for i, env in enumerate(envs):
        env.reset(seed=i)
    actions = _actions(steps + 3, count, *nav.action_limits())

    def one(a: Any) -> None:
        for env, action in zip(envs, a):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
    for a in actions[:3]:
        one(a)
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions[3:]:
        one(a)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {'robots': count, 'steps': steps, 'wall': wall, 'cpu': cpu,
            'ticks': nav.ticks_per_step, 'beams': 64}


def fleet_child(params_file: str, warmup: float, duration: float) -> Dict[str, Any]:
    """Spin one FleetNode as fast as its clock lets it; count its ticks over ``duration``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diffdrive_ros.nodes.fleet_node import FleetNode

    rclpy.init(args=['bench', '--ros-args', '--params-file', params_file])
    node = FleetNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    count = [0]
    tick = node._tick

    def counted() -> None:
        count[0] += 1
        tick()
    node._timer.callback = counted
    start = time.monotonic() + warmup
    while time.monotonic() < start:
        executor.spin_once(timeout_sec=0.05)
    t0, c0, n0 = time.monotonic(), time.process_time(), count[0]
    sim0 = node.get_clock().now().nanoseconds
    while time.monotonic() < t0 + duration:
        executor.spin_once(timeout_sec=0.05)
    wall, cpu, ticks = time.monotonic() - t0, time.process_time() - c0, count[0] - n0
    sim = (node.get_clock().now().nanoseconds - sim0) * 1e-9
    robots = len(node.robots)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return {'robots': robots, 'ticks_run': ticks, 'wall': wall, 'cpu': cpu, 'sim': sim}


def fleet_case(n: int, warmup: float, duration: float, tmp: str,
               scan: bool = True) -> Dict[str, Any]:
    """Run :func:`fleet_child` in a process of its own (pinned, its own ROS domain)."""
    import yaml

    params = {'robots': [f'robot{i + 1}' for i in range(n)], 'map': WAREHOUSE,
              'publish_clock': True, 'speed_factor': 1000.0,
              'scan.rate': 50.0 if scan else 0.0, 'reset_services': False, **SCAN64}
    base = yaml.safe_load(Path(BASE).read_text())['/**']['ros__parameters']
    base.pop('initial_pose', None)
    path = Path(tmp) / 'fleet.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {**base, **params}}}))
    cmd = [sys.executable, __file__, '--child', str(path), '--warmup', str(warmup),
           '--duration', str(duration)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ))
    lines = [line for line in proc.stdout.splitlines() if line.startswith('{')]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f'fleet_node child failed ({proc.returncode}): {proc.stderr[-1500:]}')
    return json.loads(lines[-1])


def _row(case: str, what: str, f: Dict[str, Any], goal: Optional[int]) -> str:
    rate = f['robots'] * f['steps'] / f['wall']
    per_cpu = f['robots'] * f['steps'] / f['cpu']
    met = '-' if goal is None else ('yes' if rate >= goal else 'no') + (
        '' if rate >= goal or per_cpu < goal else ' (yes per CPU s)')
    return (f'| {case} | {what} | {f["robots"]} | {f.get("beams", 64)} | '
            f'{f.get("ticks", 1)} | {rate:,.0f} | {per_cpu:,.0f} | '
            f'{rate * f.get("ticks", 1):,.0f} | {100 * f["cpu"] / f["wall"]:.0f} % | {met} |')


HEADER = ('| case | what | robots | beams | ticks/step | robot steps/s | robot steps/CPU s | '
          'robot ticks/s | CPU/wall | goal met |')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the cases and print the table (and write it with ``--markdown``)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--robots', type=int, default=1000)
    parser.add_argument('--steps', type=int, default=40, help='vector env steps measured')
    parser.add_argument('--singles', type=int, default=50,
                        help='DiffDriveNav envs stepped one by one')
    parser.add_argument('--single-steps', type=int, default=20)
    parser.add_argument('--duration', type=float, default=6.0, help='fleet_node wall seconds')
    parser.add_argument('--warmup', type=float, default=3.0)
    parser.add_argument('--no-ros', action='store_true', help='leave out the fleet_node case')
    parser.add_argument('--child', help=argparse.SUPPRESS)
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    pinned = _pin()
    if args.child:
        print(json.dumps(fleet_child(args.child, args.warmup, args.duration)), flush=True)
        os._exit(0)
    try:
        from diffdrive_ros.learn.optional import MissingDependency, require
        require('gymnasium')
    except MissingDependency as err:
        print(f'learn bench: {err}', file=sys.stderr)
        return 2
    run = docs_tables.start('learn', argv)
    load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'learn bench: {pinned}, {os.cpu_count()} cores, load {load}')
    rule = '|' + ' --- |' * (HEADER.count('|') - 1)
    rows: List[str] = [HEADER, rule]
    print(HEADER)
    print(rule)
    n = args.robots
    scan50 = {**SCAN64, 'scan.rate': 50.0}
    house, rooms = [WAREHOUSE], None  # None: base.yaml has no map: 8 generated maps
    cases = [('vector', 'warehouse, 64-beam scan every step, collisions', scan50, house, GOAL),
             ('vector', "warehouse, 64-beam scan at base.yaml's 10 Hz, collisions", SCAN64,
              house, GOAL),
             ('vector', '8 generated rooms maps, 64-beam scan every step, collisions', scan50,
              rooms, GOAL),
             ('vector', 'warehouse, no scan, collisions', {'scan.rate': 0.0}, house, STRETCH)]
    for case, what, overrides, maps, goal in cases:
        f = vector_case(n, args.steps, overrides, maps)
        rows.append(_row(case, what, f, goal))
        print(rows[-1], flush=True)
    f = single_case(args.singles, args.single_steps, scan50)
    rows.append(_row('single', f'warehouse, {args.singles} DiffDriveNav-v0 one by one, 64-beam '
                     'scan every step', f, None))
    print(rows[-1], flush=True)
    if not args.no_ros:
        from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine
        pin_to_this_machine(os.environ)
        lock = None
        if 'ROS_DOMAIN_ID' not in os.environ:
            domain, lock = claim_domain()
            os.environ['ROS_DOMAIN_ID'] = str(domain)
        for scan in (True, False):
            with tempfile.TemporaryDirectory() as tmp:
                f = fleet_case(n, args.warmup, args.duration, tmp, scan)
            f.update(steps=f['ticks_run'], ticks=1, beams=64 if scan else 0)
            what = '64-beam scan every tick' if scan else 'no scan'
            rows.append(_row('fleet_node', f'warehouse, speed_factor 1000, {what}, '
                             f'{f["ticks_run"] / f["wall"]:.1f} ticks/s', f, None))
            print(rows[-1], flush=True)
        if lock is not None:
            lock.close()
    end = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'load after: {end}')
    note = (f'One core ({pinned}); base.yaml base (kinematic, trapezoidal, 50 Hz ticks), '
            'random actions, observation encoded every step, autoresets included. A robot '
            'step is one environment step of one robot (ticks/step core ticks of 20 ms); '
            'robot steps/CPU s divides by the CPU time the process got (the machine is shared: '
            'CPU/wall below 100 % means other processes ran on the core); robot ticks/s counts '
            'the core ticks. fleet_node: a tick of every robot, its odometry and scan '
            'published to no reader, its robots in one world (their scans see each other, '
            "as DiffDriveFleet's; the vector env's sub-environments do not). "
            f'Goal {GOAL:,} robot steps/s with scans, stretch {STRETCH:,} without.')
    print(note)
    if args.markdown:
        run.write(args.markdown, '\n'.join(rows + ['', note]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
