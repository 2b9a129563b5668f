"""
Benchmark: base_node against a bare rclpy floor, at 100 Hz and 1 kHz (not a test).

For each rate, two child processes run in turn for the same time:

* ``floor``: a node with one timer that stamps and publishes a pre-built ``nav_msgs/Odometry``
  and ``sensor_msgs/JointState`` (the two messages base_node publishes) and nothing else;
* ``base``: :class:`diffdrive_ros.nodes.base_node.BaseNode` with ``publish_rate`` set, driven
  by a 10 Hz ``cmd_vel`` circle from this process (``--cmd-rate``; the floor ignores it).

Each child spins for a warm-up second, then measures for ``--duration`` seconds the process
CPU time (``time.process_time``, all threads, DDS included) and the ticks its timer delivered.
This process subscribes to ``odom`` and counts the messages that arrive inside the measured
window (CLOCK_MONOTONIC is shared by all processes). Printed: CPU per tick, ticks delivered,
odom received, and base/floor ratios. Targets: CPU per tick <= 1.5x the floor; ticks delivered
>= 98% of the floor's.

Run: ``.venv/bin/python bench/base_node.py [--duration 4] [--rates 100 1000]``, with the ROS
environment of the working rules (SHM transport, localhost discovery, own domain id).
"""

import argparse
import array
import json
import os
import subprocess
import sys
import time
from typing import Any, Dict, List

import docs_tables  # bench/ is on the path when a bench script runs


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


def child(kind: str, rate: float, namespace: str, warmup: float, duration: float) -> None:
    """Run one measured node (``floor`` or ``base``) and print its figures as JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    rclpy.init()
    executor = SingleThreadedExecutor()
    if kind == 'base':
        from diffdrive_ros.nodes.base_node import BaseNode

        class CountingBase(BaseNode):
            """BaseNode that counts its ticks."""

            count = 0

            def _tick(self) -> None:
                self.count += 1
                super()._tick()

        node = CountingBase(namespace=namespace,
                            parameter_overrides=[Parameter('publish_rate', value=rate)])
        result = spin_measured(node, executor, lambda: node.count, warmup, duration)
    else:
        from diffdrive_ros.messages.fields import stamp_from_ns
        from diffdrive_ros.nodes.common import RELIABLE_10
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState

        node = rclpy.create_node('floor', namespace=namespace)
        odom_pub = node.create_publisher(Odometry, 'odom', RELIABLE_10)
        joint_pub = node.create_publisher(JointState, 'joint_states', RELIABLE_10)
        odom = Odometry()
        odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
        joints = JointState()
        joints.name = ['left_wheel_joint', 'right_wheel_joint']
        joints.position = array.array('d', [0.0, 0.0])
        joints.velocity = array.array('d', [0.0, 0.0])
        joints.effort = array.array('d', [0.0, 0.0])
        clock = node.get_clock()
        counter = [0]

        def tick() -> None:
            counter[0] += 1
            now = clock.now().nanoseconds
            stamp_from_ns(odom.header.stamp, now)
            odom_pub.publish(odom)
            stamp_from_ns(joints.header.stamp, now)
            joint_pub.publish(joints)

        node.create_timer(1.0 / rate, tick)
        result = spin_measured(node, executor, lambda: counter[0], warmup, duration)
    print(json.dumps(result), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def run_one(kind: str, rate: float, index: int, warmup: float, duration: float,
            cmd_rate: float = 10.0) -> Dict[str, float]:
    """Start one child, drive and count its odom from here; return its figures."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry

    namespace = f'bench_{kind}_{index}'
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_counter', namespace=namespace, context=context)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    arrivals: List[float] = []
    node.create_subscription(Odometry, 'odom', lambda _: arrivals.append(time.monotonic()), 100)
    cmd_pub = node.create_publisher(Twist, 'cmd_vel', 10)
    cmd = Twist()
    cmd.linear.x, cmd.angular.z = 0.5, 0.5
    if cmd_rate > 0:
        node.create_timer(1.0 / cmd_rate, lambda: cmd_pub.publish(cmd))
    proc = subprocess.Popen(
        [sys.executable, __file__, '--child', kind, '--rate', str(rate), '--namespace',
         namespace, '--warmup', str(warmup), '--duration', str(duration)],
        stdout=subprocess.PIPE, text=True)
    try:
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if proc.returncode != 0:
        raise SystemExit(f'{kind} child at {rate} Hz failed with code {proc.returncode}')
    result = json.loads(out.strip().splitlines()[-1])
    result['received'] = sum(result['start'] <= t <= result['end'] for t in arrivals)
    return result


def tick_path_cost(samples: int = 5000) -> Dict[str, float]:
    """Time the node's tick path in-process, without executor: core step, publish, whole tick."""
    import rclpy
    from diffdrive_ros.nodes.base_node import BaseNode
    from rclpy.parameter import Parameter

    rclpy.init()
    # no timeout: the base keeps moving (a command is never later than the tick, so a far
    # future stamp no longer keeps it alive)
    node = BaseNode(parameter_overrides=[Parameter('cmd_vel_timeout', value=0.0)])
    node.simulator.set_command(0.5, 0.5, 0.0)
    sim = node.simulator
    clock = [0.0]

    def step() -> Any:
        clock[0] += 0.01
        return sim.step(clock[0], 0.01)

    out = step()
    result = {}
    for name, fn in (('core step', step), ('publish', lambda: node._publish(out, 10 ** 9)),
                     ('whole tick', node._tick)):
        t0 = time.process_time()
        for _ in range(samples):
            fn()
        result[name] = (time.process_time() - t0) / samples
    node.destroy_node()
    rclpy.try_shutdown()
    return result


def _median(values: List[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def main() -> None:
    """Run the benchmark and print the table."""
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)  # the children inherit it
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--rates', type=float, nargs='+', default=[100.0, 1000.0])
    parser.add_argument('--duration', type=float, default=4.0)
    parser.add_argument('--warmup', type=float, default=1.0)
    parser.add_argument('--repeats', type=int, default=3,
                        help='runs per node and rate, alternating; medians are compared')
    parser.add_argument('--cmd-rate', type=float, default=10.0,
                        help='rate of the cmd_vel circle sent to both nodes; 0: none')
    parser.add_argument('--child', choices=('floor', 'base'))
    parser.add_argument('--rate', type=float)
    parser.add_argument('--namespace', default='bench')
    docs_tables.add_option(parser)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.rate, args.namespace, args.warmup, args.duration)
        return
    run = docs_tables.start('base_node')
    print(f'{"rate":>6} {"node":>6} {"CPU/tick us":>12} {"ticks":>7} {"expected":>8} '
          f'{"odom recv":>9}')
    summary = []
    for index, rate in enumerate(args.rates):
        figures: Dict[str, List[Dict[str, float]]] = {'floor': [], 'base': []}
        for rep in range(args.repeats):
            order = ('floor', 'base') if rep % 2 == 0 else ('base', 'floor')
            for kind in order:
                r = run_one(kind, rate, index * 100 + rep, args.warmup, args.duration,
                            args.cmd_rate)
                r['cpu_per_tick'] = r['cpu'] / max(r['ticks'], 1)
                r['expected'] = rate * (r['end'] - r['start'])
                figures[kind].append(r)
                print(f'{rate:6.0f} {kind:>6} {r["cpu_per_tick"] * 1e6:12.1f} {r["ticks"]:7d} '
                      f'{r["expected"]:8.0f} {r["received"]:9d}', flush=True)
        med = {kind: {key: _median([r[key] for r in runs])
                      for key in ('cpu_per_tick', 'ticks', 'received', 'expected')}
               for kind, runs in figures.items()}
        summary.append((rate, med))
    print()
    rows = ['| rate | floor CPU/tick | base CPU/tick | CPU ratio | floor ticks | base ticks '
            '(of nominal) | tick ratio | odom received ratio | verdict |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    for rate, med in summary:
        cpu_ratio = med['base']['cpu_per_tick'] / med['floor']['cpu_per_tick']
        tick_ratio = med['base']['ticks'] / max(med['floor']['ticks'], 1)
        recv_ratio = med['base']['received'] / max(med['floor']['received'], 1)
        verdict = 'ok' if cpu_ratio <= 1.5 and tick_ratio >= 0.98 else 'MISSED'
        rows.append(f'| {rate:g} Hz | {med["floor"]["cpu_per_tick"] * 1e6:.0f} us | '
                    f'{med["base"]["cpu_per_tick"] * 1e6:.0f} us | {cpu_ratio:.2f}x | '
                    f'{med["floor"]["ticks"]:.0f} | {med["base"]["ticks"]:.0f} '
                    f'({med["base"]["expected"]:.0f}) | {tick_ratio:.1%} | {recv_ratio:.1%} | '
                    f'{verdict} |')
    costs = tick_path_cost()
    rows += ['', f'Medians of {args.repeats} runs of {args.duration:g} s per node and rate; '
             'targets: CPU ratio <= 1.5x, tick ratio >= 98 %. The base_node tick path '
             'in-process (no executor): ' + ', '.join(
                 f'{name} {seconds * 1e6:.1f} us' for name, seconds in costs.items()) + '.']
    table = '\n'.join(rows)
    print(table)
    if args.markdown:
        run.write(args.markdown, table)
    if lock is not None:
        lock.close()


if __name__ == '__main__':
    main()
