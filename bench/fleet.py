"""
Benchmark: fleet_node against a bare rclpy floor for N = 1, 10, 100, 1000 robots (not a test).

For each case (N robots at a rate), two child processes run in turn for the same time:

* ``floor``: one bare rclpy node with, per robot, the publishers ``<name>/odom`` and
  ``<name>/joint_states`` (default event handlers off) and a ``<name>/cmd_vel`` subscription
  with an empty callback (spun as usual), and one timer that stamps and publishes a pre-built
  Odometry and JointState (constant content) for every robot;
* ``fleet``: :class:`diffdrive_ros.nodes.fleet_node.FleetNode` with the same robots.

While a child runs, this process publishes a Twist on every robot's ``cmd_vel`` at 10 Hz (raw
bytes, so that it stays cheap) and listens to ``robot1/odom``. Each child spins for a warm-up,
then measures for ``--duration`` seconds its own CPU time (``time.process_time``: all threads,
DDS included) and the ticks its timer ran. Printed per case: CPU per tick, ticks delivered (of
the nominal ``rate * duration``), CPU as % of a core, and the cost per robot per tick, for the
floor and the fleet, and the ratio. Targets: 100 robots at 50 Hz <= 0.5x the floor's CPU with
>= 98 % of the ticks; 1000 at 50 Hz within one core (stretch; the floor cannot do it).

Run: ``.venv/bin/python bench/fleet.py [--duration 8] [--cases 1@50 10@50 100@50 1000@10
1000@50]`` with the ROS environment of the working rules (SHM, localhost, own domain id).
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Tuple

from base_node import spin_measured  # bench/ is on the path when a bench script runs
import docs_tables

CASES = ('1@50', '10@50', '100@50', '1000@10', '1000@50')
CMD_RATE = 10.0


def _names(n: int) -> List[str]:
    return [f'robot{i}' for i in range(1, n + 1)]


def child(kind: str, n: int, rate: float, params_file: str, warmup: float,
          duration: float) -> None:
    """Run one measured node (``floor`` or ``fleet``) and print its figures as JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init(args=['bench', '--ros-args', '--params-file', params_file])
    executor = SingleThreadedExecutor()
    if kind == 'fleet':
        from diffdrive_ros.nodes.fleet_node import FleetNode

        class CountingFleet(FleetNode):
            """FleetNode that counts its ticks."""

            count = 0

            def _tick(self) -> None:
                self.count += 1
                super()._tick()

        node = CountingFleet()
        sys.stderr.write('child ready\n')
        result = spin_measured(node, executor, lambda: node.count, warmup, duration)
    else:
        from diffdrive_ros.messages.fields import stamp_from_ns
        from diffdrive_ros.nodes.common import RELIABLE_10
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.event_handler import PublisherEventCallbacks
        from sensor_msgs.msg import JointState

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
        result = spin_measured(node, executor, lambda: count[0], warmup, duration)
    print(json.dumps(result), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _params_file(directory: str, n: int, rate: float) -> str:
    path = Path(directory) / f'fleet_{n}_{rate:g}.yaml'
    poses = ', '.join(f'{i % 40 * 2.0}, {i // 40 * 2.0}, 0.0' for i in range(n))
    path.write_text('/**:\n  ros__parameters:\n'
                    f'    robots: [{", ".join(_names(n))}]\n'
                    f'    initial_poses: [{poses}]\n'
                    f'    publish_rate: {rate}\n'
                    '    cmd_vel_type: twist\n')
    return str(path)


def measure(kind: str, n: int, rate: float, params_file: str, warmup: float,
            duration: float) -> Dict[str, float]:
    """Run one child while this process commands every robot and listens to robot1/odom."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message

    proc = subprocess.Popen(
        [sys.executable, __file__, '--child', kind, '--n', str(n), '--rate', str(rate),
         '--params', params_file, '--warmup', str(warmup), '--duration', str(duration)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('commander')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    pubs = [node.create_publisher(Twist, f'/{r}/cmd_vel', 10) for r in _names(n)]
    command = Twist()
    command.linear.x, command.angular.z = 0.2, 0.1
    data = serialize_message(command)
    stamps: List[float] = []
    node.create_subscription(Odometry, '/robot1/odom',
                             lambda _: stamps.append(time.monotonic()), 10)
    node.create_timer(1.0 / CMD_RATE, lambda: [p.publish(data) for p in pubs])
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
        raise RuntimeError(f'{kind} child failed ({proc.returncode}): {err[-2000:]}')
    result = json.loads(lines[-1])
    result['received'] = sum(1 for t in stamps if result['start'] <= t <= result['end'])
    return result


def main() -> None:
    """Run the cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', nargs='+', default=list(CASES), help='N@RATE')
    parser.add_argument('--duration', type=float, default=8.0)
    parser.add_argument('--warmup', type=float, default=3.0)
    parser.add_argument('--child')
    parser.add_argument('--n', type=int)
    parser.add_argument('--rate', type=float)
    parser.add_argument('--params')
    docs_tables.add_option(parser)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.n, args.rate, args.params, args.warmup, args.duration)
        return
    run = docs_tables.start('fleet')
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)  # the children inherit it
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:  # a domain of its own: another run cannot mix in
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    with open('/proc/loadavg') as handle:
        load = handle.read().split()[:3]
    print(f'fleet bench: {os.cpu_count()} cores, load {" ".join(load)}, '
          f'{args.duration:g} s measured per run after {args.warmup:g} s warm-up, '
          f'cmd_vel at {CMD_RATE:g} Hz per robot from another process')
    header = ('| N | rate | floor CPU/tick | floor ticks | floor % core | fleet CPU/tick | '
              'fleet ticks | fleet % core | fleet us/robot/tick | fleet/floor CPU |')
    print(header)
    print('|' + ' --- |' * (header.count('|') - 1))
    rows: List[Tuple[Any, ...]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            n, rate = case.split('@')
            n, rate = int(n), float(rate)
            params = _params_file(tmp, n, rate)
            figures = {kind: measure(kind, n, rate, params, args.warmup, args.duration)
                       for kind in ('floor', 'fleet')}
            nominal = rate * args.duration
            cells = []
            for kind in ('floor', 'fleet'):
                f = figures[kind]
                per_tick = f['cpu'] / max(f['ticks'], 1) * 1e6
                cells += [f'{per_tick:.0f} us', f'{100 * f["ticks"] / nominal:.1f} %',
                          f'{100 * f["cpu"] / (f["end"] - f["start"]):.0f} %']
            fleet = figures['fleet']
            per_robot = fleet['cpu'] / max(fleet['ticks'], 1) / n * 1e6
            ratio = (fleet['cpu'] / max(fleet['ticks'], 1)) / (
                figures['floor']['cpu'] / max(figures['floor']['ticks'], 1))
            row = f'| {n} | {rate:g} Hz | ' + ' | '.join(cells) + \
                f' | {per_robot:.1f} | {ratio:.2f}x |'
            rows.append(row)
            print(row, flush=True)
            if args.markdown:  # after every case: an interrupted run keeps the cases it ran
                run.write(args.markdown, '\n'.join(
                    [header, '|' + ' --- |' * (header.count('|') - 1), *rows, '',
                     f'{args.duration:g} s measured per run after a {args.warmup:g} s warm-up; '
                     f'cmd_vel at {CMD_RATE:g} Hz per robot from another process. Targets: 100 '
                     'robots at 50 Hz <= 0.5x the CPU of the floor with >= 98 % of the ticks; '
                     '1000 at 50 Hz within one core (stretch).']))
    with open('/proc/loadavg') as handle:
        print('load after: ' + ' '.join(handle.read().split()[:3]))
    if lock is not None:
        lock.close()


if __name__ == '__main__':
    main()
