"""
Benchmark: fleet_node from 10 to 1000 (3000) robots against a bare rclpy floor (not a test).

For each case ``N@RATE`` (``N@RATExK``: the robots split over K fleet_node processes, as
``fleet.launch.py workers:=K`` does), child processes run in turn:

* ``floor``: one bare rclpy node with, per robot, the publishers ``<name>/odom`` and
  ``<name>/joint_states`` (default event handlers off) and a ``<name>/cmd_vel`` subscription
  with an empty callback (spun as usual), and one timer that stamps and publishes a pre-built
  Odometry and JointState (constant content) for every robot (K = 1 only);
* ``fleet``: :class:`diffdrive_ros.nodes.fleet_node.FleetNode` with the same robots, started as
  the console script starts it (the Fast DDS profile of :mod:`diffdrive_ros.nodes.entities`);
  with ``--before TREE`` also the same from an older checkout of ``diffdrive_ros`` (the
  figures before a change, in the same run and at the same load).

While the children run, this process publishes a Twist on every robot's ``cmd_vel`` at 10 Hz (raw
bytes) and listens to ``robot1/odom`` (a case ``N@RATE+all``: also every robot's ``odom`` and
``joint_states``, on a node it never spins, so DDS delivers every message and Python takes none;
fleet_node writes only to writers some reader matches; ``+imu``: every robot's IMU on, at the tick
rate with noise of every kind, and with ``+all`` its ``imu`` read too). Each child spins for a
warm-up, then measures for ``--duration`` seconds its own CPU time (``time.process_time``: all
threads, DDS included) and the ticks its timer ran. A fleet child also reports its start-up (from
the child's start, before ``rclpy.init``, to the node being built: the moment ``fleet_node`` logs
"ready") and its shutdown (``destroy_node`` and ``rclpy.try_shutdown``: what follows SIGINT), and
the time of each stage of its ticks per robot: take (the raw takes of every cmd_vel), decode
(decoding and handing the commands over), step (the core), encode (every output's CDR) and publish
(the raw publishes and the checks around them). The floor's child leaves without tearing down.

The IMU's own cost on the output path is ``bench/imu.py``'s.

Run: ``.venv/bin/python bench/fleet.py [--duration 4] [--cases 10@50 100@50 ...] [--large]
[--before DIR]`` with the ROS environment of the working rules (SHM, localhost).
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import docs_tables  # bench/ is on the path when a bench script runs

CASES = ('10@50', '100@50', '300@50', '1000@50', '1000@50x2', '2000@50x2')
LARGE = ('3000@50', '3000@50x2')
CMD_RATE = 10.0
STAGES = ('take', 'decode', 'step', 'encode', 'publish')


def _names(n: int, first: int = 1) -> List[str]:
    return [f'robot{i}' for i in range(first, first + n)]


def _spin(executor: Any, ticks: Callable[[], int], warmup: float, duration: float,
          mark: Callable[[], None]) -> Dict[str, float]:
    """Spin; measure CPU and ticks over ``duration`` s after ``warmup`` s (``mark`` at start)."""
    start = time.monotonic() + warmup
    end = start + duration
    while time.monotonic() < start:
        executor.spin_once(timeout_sec=0.05)
    mark()
    t0, cpu0, n0 = time.monotonic(), time.process_time(), ticks()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    t1, cpu1, n1 = time.monotonic(), time.process_time(), ticks()
    return {'start': t0, 'end': t1, 'cpu': cpu1 - cpu0, 'ticks': n1 - n0}


def _timed(totals: Dict[str, float], stage: str, func: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return func(*args, **kwargs)
        finally:
            totals[stage] += time.perf_counter() - t0
    return wrapper


def fleet_child(params_file: str, warmup: float, duration: float) -> Dict[str, Any]:
    """Build, spin and destroy one FleetNode as fleet_node's main does; return its figures."""
    started = time.monotonic()
    ours = False
    try:  # the console script's Fast DDS profile (absent from older checkouts)
        from diffdrive_ros.nodes.entities import ignore_local_endpoints
        ours = bool(ignore_local_endpoints(os.environ))
    except ImportError:
        pass
    import inspect
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diffdrive_ros.nodes.fleet_node import FleetNode

    args = ['bench', '--ros-args', '--params-file', params_file]
    rclpy.init(args=args)
    executor = SingleThreadedExecutor()
    # as fleet_node's main builds it (older checkouts have no io_args)
    split = ours and 'io_args' in inspect.signature(FleetNode.__init__).parameters
    building, building_cpu = time.monotonic(), time.process_time()
    node = FleetNode(io_args=args) if split else FleetNode()
    ready, built_cpu = time.monotonic(), time.process_time()
    threads = len(os.listdir('/proc/self/task'))
    sys.stderr.write('child ready\n')
    count = [0]
    tick = node._tick

    def counted() -> None:
        count[0] += 1
        tick()

    node._tick = counted
    node._timer.callback = counted
    totals = dict.fromkeys(STAGES + ('all_publish',), 0.0)
    intake = node.intake
    # the output path of both nodes since issue 30; older checkouts keep the encoder on the node
    encoder = node.outputs.encoder if hasattr(node, 'outputs') else node._encoder
    intake._drain = _timed(totals, 'take', intake._drain)
    intake._take = _timed(totals, 'decode', intake._take)
    node.simulator.step = _timed(totals, 'step', node.simulator.step)
    for name in ('odometry', 'joint_states', 'split', 'pick', 'transforms', 'robot_transforms'):
        if hasattr(encoder, name):
            setattr(encoder, name, _timed(totals, 'encode', getattr(encoder, name)))
    imu = getattr(getattr(node, 'outputs', None), 'imu_encoder', None)
    if imu is not None:  # the IMU's CDR (its core step counts as publish)
        imu.encode = _timed(totals, 'encode', imu.encode)
    node._publish = _timed(totals, 'all_publish', node._publish)
    snapshot: Dict[str, float] = {}
    executor.add_node(node)
    result = _spin(executor, lambda: count[0], warmup, duration,
                   lambda: snapshot.update(totals))
    stages = {stage: totals[stage] - snapshot[stage] for stage in totals}
    stages['publish'] = stages.pop('all_publish') - stages['encode']
    result['stages'] = stages
    stop, stop_cpu = time.monotonic(), time.process_time()
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    result['threads'] = threads
    result['startup'] = ready - started
    result['build'] = ready - building
    result['build_cpu'] = built_cpu - building_cpu
    result['shutdown'] = time.monotonic() - stop
    result['shutdown_cpu'] = time.process_time() - stop_cpu
    return result


def floor_child(n: int, rate: float, warmup: float, duration: float) -> Dict[str, Any]:
    """One bare rclpy node publishing constant messages for N robots; return its figures."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diffdrive_ros.messages.fields import stamp_from_ns
    from diffdrive_ros.nodes.common import RELIABLE_10
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.event_handler import PublisherEventCallbacks
    from sensor_msgs.msg import JointState

    rclpy.init()
    executor = SingleThreadedExecutor()
    node = rclpy.create_node('floor')
    quiet = PublisherEventCallbacks(use_default_callbacks=False)
    names = _names(n)
    odom_pubs = [node.create_publisher(Odometry, f'{r}/odom', RELIABLE_10,
                                       event_callbacks=quiet) for r in names]
    joint_pubs = [node.create_publisher(JointState, f'{r}/joint_states', RELIABLE_10,
                                        event_callbacks=quiet) for r in names]
    for r in names:
        node.create_subscription(Twist, f'{r}/cmd_vel', lambda _: None, RELIABLE_10)
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
    odom.pose.pose.orientation.w = 1.0
    joints = JointState()
    joints.name = ['left_wheel_joint', 'right_wheel_joint']
    joints.position = joints.velocity = joints.effort = [0.0, 0.0]
    clock = node.get_clock()
    count = [0]

    def tick() -> None:
        count[0] += 1
        now = clock.now().nanoseconds
        stamp_from_ns(odom.header.stamp, now)
        stamp_from_ns(joints.header.stamp, now)
        for odom_pub, joint_pub in zip(odom_pubs, joint_pubs):
            odom_pub.publish(odom)
            joint_pub.publish(joints)

    node.create_timer(1.0 / rate, tick)
    sys.stderr.write('child ready\n')
    executor.add_node(node)
    return _spin(executor, lambda: count[0], warmup, duration, lambda: None)


#: The IMU of the ``+imu`` cases: every sample, noise of every kind (the costliest IMU).
IMU_PARAMS = ('    imu.gyro_noise: 0.005\n    imu.gyro_bias: 0.002\n'
              '    imu.gyro_bias_walk: 0.0005\n'
              '    imu.accel_noise: 0.05\n    imu.accel_bias: 0.02\n'
              '    imu.accel_bias_walk: 0.001\n    imu.mount: [0.1, 0.0, 0.0]\n')


def _params_file(directory: str, names: List[str], first: int, rate: float,
                 imu: bool = False) -> str:
    path = Path(directory) / f'fleet_{first}_{len(names)}_{rate:g}{"_imu" if imu else ""}.yaml'
    poses = ', '.join(f'{i % 40 * 2.0}, {i // 40 * 2.0}, 0.0'
                      for i in range(first - 1, first - 1 + len(names)))
    path.write_text('/**:\n  ros__parameters:\n'
                    f'    robots: [{", ".join(names)}]\n'
                    f'    initial_poses: [{poses}]\n'
                    f'    publish_rate: {rate}\n'
                    '    cmd_vel_type: twist\n'
                    + (f'    imu.rate: {rate}\n' + IMU_PARAMS if imu else ''))
    return str(path)


def measure(kind: str, n: int, rate: float, workers: int, directory: str, warmup: float,
            duration: float, tree: Optional[str] = None,
            read_all: bool = False, imu: bool = False) -> List[Dict[str, Any]]:
    """
    Run the children of one case while this process commands every robot; their figures.

    ``read_all``: every robot's odom and joint_states also have a reader here (on a node that
    is never spun: DDS receives every message, Python takes none); with ``imu`` their imu too.
    ``imu``: the IMU on (:data:`IMU_PARAMS`).
    """
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message

    env = dict(os.environ)
    if tree:
        env['PYTHONPATH'] = tree + os.pathsep + env.get('PYTHONPATH', '')
    procs = []
    for k in range(workers):
        first = 1 + n * k // workers
        names = _names(n * (k + 1) // workers - n * k // workers, first)
        params = _params_file(directory, names, first, rate, imu)
        procs.append(subprocess.Popen(
            [sys.executable, __file__, '--child', kind, '--n', str(n), '--rate', str(rate),
             '--params', params, '--warmup', str(warmup), '--duration', str(duration)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env))
    rclpy.init()
    node = rclpy.create_node('commander')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # no QoS event handlers: rclpy's defaults put two events per publisher in every wait set
    # the executor builds (1000 of them: 93 % of a core for the commander, 8 % without)
    quiet = PublisherEventCallbacks(use_default_callbacks=False)
    pubs = [node.create_publisher(Twist, f'/{r}/cmd_vel', 10, event_callbacks=quiet)
            for r in _names(n)]
    command = Twist()
    command.linear.x, command.angular.z = 0.2, 0.1
    data = serialize_message(command)
    stamps: List[float] = []
    node.create_subscription(Odometry, '/robot1/odom',
                             lambda _: stamps.append(time.monotonic()), 10)
    node.create_timer(1.0 / CMD_RATE, lambda: [p.publish(data) for p in pubs])
    ears = rclpy.create_node('ears') if read_all else None
    if ears is not None:
        from sensor_msgs.msg import JointState

        for r in _names(n):
            ears.create_subscription(Odometry, f'/{r}/odom', lambda _: None, 10, raw=True)
            ears.create_subscription(JointState, f'/{r}/joint_states', lambda _: None, 10,
                                     raw=True)
            if imu:
                from sensor_msgs.msg import Imu

                ears.create_subscription(Imu, f'/{r}/imu', lambda _: None, 10, raw=True)
    outputs = []
    try:
        while any(p.poll() is None for p in procs):
            executor.spin_once(timeout_sec=0.05)
        outputs = [p.communicate() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        node.destroy_node()
        if ears is not None:
            ears.destroy_node()
        rclpy.try_shutdown()
    results = []
    for proc, (out, err) in zip(procs, outputs):
        lines = [line for line in out.splitlines() if line.startswith('{')]
        if proc.returncode != 0 or not lines:
            raise RuntimeError(f'{kind} child failed ({proc.returncode}): {err[-2000:]}')
        results.append(json.loads(lines[-1]))
    results[0]['received'] = sum(1 for t in stamps
                                 if results[0]['start'] <= t <= results[0]['end'])
    return results


def _per_tick(f: Dict[str, Any]) -> float:
    return f['cpu'] / max(f['ticks'], 1)


def _cpu(fleet: List[Dict[str, Any]], key: str) -> str:
    return f'{max(f[key] for f in fleet):.2f} s CPU' if key in fleet[0] else 'CPU -'


def _row(n: int, rate: float, workers: int, label: str, fleet: List[Dict[str, Any]],
         floor: Optional[Dict[str, Any]], duration: float, read_all: bool = False,
         imu: bool = False) -> str:
    nominal = rate * duration
    cpu = sum(f['cpu'] for f in fleet)
    ticks = min(f['ticks'] for f in fleet)
    per_tick = cpu / max(ticks, 1)
    span = max(f['end'] - f['start'] for f in fleet)
    cells = [str(n) + (' imu' if imu else '') + (' (all read)' if read_all else ''),
             f'{rate:g} Hz', str(workers), label,
             f'{max(f["startup"] for f in fleet):.2f} s',
             f'{max(f["build"] for f in fleet):.2f} s ({_cpu(fleet, "build_cpu")})',
             f'{max(f["shutdown"] for f in fleet):.2f} s ({_cpu(fleet, "shutdown_cpu")})',
             str(max(f.get('threads', 0) for f in fleet))]
    if floor is not None:
        cells += [f'{_per_tick(floor) * 1e6:.0f} us',
                  f'{100 * floor["ticks"] / nominal:.1f} %']
    else:
        cells += ['-', '-']
    cells += [f'{per_tick * 1e6:.0f} us', f'{100 * ticks / nominal:.1f} %',
              f'{100 * cpu / span / workers:.0f} %',
              f'{per_tick / _per_tick(floor):.2f}x' if floor is not None else '-']
    for stage in STAGES:
        spent = sum(f['stages'][stage] for f in fleet)
        cells.append(f'{spent / max(ticks, 1) / n * 1e6:.2f}')
    return '| ' + ' | '.join(cells) + ' |'


HEADER = ('| N | rate | processes | code | startup | of which build | shutdown | threads | '
          'floor CPU/tick | floor ticks | fleet CPU/tick | fleet ticks | fleet % core (each) | '
          'fleet/floor CPU | take | decode | step | encode | publish |')


def main() -> None:
    """Run the cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', nargs='+', default=None,
                        help='N@RATE or N@RATExK; +all: every odom and joint_states read; '
                             '+imu: the IMU on (with +all, read too)')
    parser.add_argument('--large', action='store_true', help='also 3000 robots (slow)')
    parser.add_argument('--before', metavar='DIR', default=None,
                        help='a directory holding an older diffdrive_ros package: its fleet '
                             'runs too, as the "before" rows (not for 3000 robots)')
    parser.add_argument('--duration', type=float, default=4.0)
    parser.add_argument('--warmup', type=float, default=2.0)
    parser.add_argument('--child')
    parser.add_argument('--n', type=int)
    parser.add_argument('--rate', type=float)
    parser.add_argument('--params')
    docs_tables.add_option(parser)
    args = parser.parse_args()
    if args.child:
        if args.child == 'fleet':
            result = fleet_child(args.params, args.warmup, args.duration)
        else:
            result = floor_child(args.n, args.rate, args.warmup, args.duration)
        print(json.dumps(result), flush=True)
        os._exit(0)  # the floor is not torn down; the fleet was, measured
    cases = list(args.cases or CASES) + (list(LARGE) if args.large else [])
    run = docs_tables.start('fleet')
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)  # the children inherit it
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:  # a domain of its own: another run cannot mix in
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'fleet bench: {os.cpu_count()} cores, load {load}, {args.duration:g} s measured per '
          f'run after {args.warmup:g} s warm-up, cmd_vel at {CMD_RATE:g} Hz per robot from '
          'another process')
    rule = '|' + ' --- |' * (HEADER.count('|') - 1)
    print(HEADER)
    print(rule)
    rows: List[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            spec, *suffixes = case.split('+')
            n_text, _, rest = spec.partition('@')
            rate_text, _, workers_text = rest.partition('x')
            n, rate, workers = int(n_text), float(rate_text), int(workers_text or 1)
            if set(suffixes) - {'all', 'imu'}:
                parser.error(f'case {case}: the suffixes are +all and +imu')
            read_all, imu = 'all' in suffixes, 'imu' in suffixes
            floor = measure('floor', n, rate, 1, tmp, args.warmup, args.duration,
                            read_all=read_all)[0] if workers == 1 else None
            runs: List[Tuple[str, Optional[str]]] = [('after', None)]
            if args.before and n <= 1000:
                runs.insert(0, ('before', args.before))
            for label, tree in runs:
                fleet = measure('fleet', n, rate, workers, tmp, args.warmup, args.duration,
                                tree, read_all, imu)
                rows.append(_row(n, rate, workers, label, fleet, floor, args.duration,
                                 read_all, imu))
                print(rows[-1], flush=True)
            if args.markdown:  # after every case: an interrupted run keeps the cases it ran
                run.write(args.markdown, '\n'.join([HEADER, rule, *rows, '', _NOTE.format(
                    duration=args.duration, warmup=args.warmup, rate=CMD_RATE)]))
    print('load after: ' + ' '.join(f'{x:.2f}' for x in os.getloadavg()))
    if lock is not None:
        lock.close()


_NOTE = ('{duration:g} s measured per run after a {warmup:g} s warm-up; cmd_vel at {rate:g} Hz '
         'per robot from another process. `code`: `before` is the fleet_node of the checkout '
         'given with --before (its commit in the stamp), `after` this one, in the same run. '
         '`startup`: from the child start '
         'to the node built (fleet_node "ready"; imports and rclpy.init included), `build` the '
         'FleetNode constructor alone, with its CPU time in brackets (all threads); '
         '`shutdown`: destroy_node and rclpy.try_shutdown (what follows SIGINT), the slowest '
         "process of the case; `N (all read)`: every robot's odom and joint_states have a "
         'reader in the commanding process (else robot1/odom only); `threads`: the fleet '
         "process's OS threads once built (DDS included); `N imu`: every robot's IMU at the "
         'tick rate, noise of every kind (its CDR is in encode, its core step in publish). '
         'take, decode, step, encode, '
         'publish: us per robot per tick. '
         'Targets: 1000 robots ready in <= 5 s and stopped in <= 2 s; 1000 at 50 Hz >= 98 % '
         'of the ticks within one core (stretch).')


if __name__ == '__main__':
    main()
