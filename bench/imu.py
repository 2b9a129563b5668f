"""
Benchmark: the IMU's cost on the output path of ``fleet_node``, in CPU time (not a test).

One tick of :class:`~diffdrive_ros.nodes.outputs.NodeOutputs` (the readers asked, then
``publish``) for N robots stepped at RATE, timed on the publishing thread with
``time.thread_time`` (so neither other processes nor the reader's DDS threads count): without
the IMU, with it exact, and with noise of every kind (``fleet.IMU_PARAMS``); each with no reader
but ``/tf`` (the model alone), and with a reader on every robot's ``imu`` (``read``: the model,
its CDR and the publish). The difference to ``no IMU`` is the IMU's own cost, as a share of one
core at that rate. The process runs of ``bench/fleet.py`` cannot resolve it on a loaded
machine. Target (issue 27): within 1 % of a core for 100 robots at 50 Hz.

Run: ``.venv/bin/python bench/imu.py [--cases 100@50 1000@50] [--ticks 1500]
[--markdown docs/benchmarks.md]``.
"""

import argparse
import os
import time
from typing import Dict, List, Optional

import docs_tables  # bench/ is on the path when a bench script runs
from fleet import _names, IMU_PARAMS

#: The issue's bound on the IMU's cost: a share of one core.
TARGET = 0.01


def output_cost(n: int, rate: float, ticks: int = 1500) -> Dict[str, float]:
    """Return the output path's CPU per tick (us) of N robots: no IMU, exact, noisy."""
    import rclpy
    from rclpy.parameter import Parameter
    import yaml

    from diffdrive_ros.nodes.fleet_node import FleetNode

    rclpy.init()
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu
    reader = rclpy.create_node('imu_bench_reader')
    names = _names(n)
    poses = [c for i in range(n) for c in (i % 40 * 2.0, i // 40 * 2.0, 0.0)]
    noise = [tuple(line.strip().split(': ')) for line in IMU_PARAMS.splitlines()]
    cases = {'no IMU': [], 'IMU exact': [('imu.rate', str(rate))],
             'IMU noisy': [('imu.rate', str(rate))] + noise}
    cases.update({f'{label}, read': extra for label, extra in list(cases.items())[1:]})
    cases['no IMU, odom read'] = []  # the same count of Odometry publishes, for comparison
    costs = {}
    try:
        for label, extra in cases.items():
            kind, topic = (Odometry, 'odom') if 'odom' in label else (Imu, 'imu')
            subs = [reader.create_subscription(kind, f'{name}/{topic}', lambda _: None, 10)
                    for name in names] if label.endswith('read') else []
            node = FleetNode(parameter_overrides=[
                Parameter('robots', value=names), Parameter('initial_poses', value=poses),
                Parameter('publish_rate', value=rate)]
                + [Parameter(k, value=yaml.safe_load(v)) for k, v in extra])
            node._timer.cancel()
            sim, outputs = node.simulator, node.outputs
            outputs_of = [c[0] for c in outputs._counts] if 'odom' in label else \
                [pub.get_subscription_count for pub in getattr(outputs, 'imu_pubs', [])]
            deadline = time.monotonic() + 30.0  # every reader discovered (never taken)
            while subs and time.monotonic() < deadline and not all(c() for c in outputs_of):
                time.sleep(0.05)
            if subs and not all(c() for c in outputs_of):
                raise SystemExit(f'{label}: not every imu reader was discovered in 30 s')
            sim.set_commands(list(range(n)), [0.2] * n, [0.1] * n, [0.0] * n)
            dt, spent = 1.0 / rate, 0.0
            for k in range(1, ticks + 1):
                out = sim.step(k * dt, dt)
                t0 = time.thread_time()
                outputs.look_for_readers()
                outputs.publish(out, int(round(k * dt * 1e9)), sim.recoveries)
                spent += time.thread_time() - t0
            costs[label] = spent / ticks * 1e6
            node.destroy_node()
            for sub in subs:
                reader.destroy_subscription(sub)
    finally:
        reader.destroy_node()
        rclpy.try_shutdown()
    return costs


def main(argv: Optional[List[str]] = None) -> None:
    """Measure each case and print (and with --markdown write) the table."""
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--cases', nargs='+', default=['100@50'], metavar='N@RATE')
    parser.add_argument('--ticks', type=int, default=1500)
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('imu', argv)
    rows = ["| robots | rate | case | output path CPU/tick | IMU's own | % of a core | verdict |",
            '| --- | --- | --- | --- | --- | --- | --- |']
    for case in args.cases:
        n_text, _, rate_text = case.partition('@')
        n, rate = int(n_text), float(rate_text)
        costs = output_cost(n, rate, args.ticks)
        for label, us in costs.items():
            extra = us - costs['no IMU']
            share = extra * 1e-6 * rate
            verdict = '' if label.startswith('no IMU') else (
                'ok' if share <= TARGET else 'MISSED')
            rows.append(f'| {n} | {rate:g} Hz | {label} | {us:.0f} us | {extra:+.0f} us | '
                        f'{100 * share:.2f} % | {verdict} |')
            print(rows[-1], flush=True)
    rows += ['', f"{args.ticks} ticks per case, CPU time of this process (other processes' load "
             'does not count); no reader but /tf (nothing encoded for odom or the IMU), and with '
             "`read`, a reader (never spun) on every robot's imu: the samples encoded and "
             'published too; `no IMU, odom read`: a reader on every odom instead, the same '
             'count of publishes of an Odometry, for comparison (the cost of a publish a '
             'reader matches). '
             f'Target (issue 27): the IMU within {100 * TARGET:g} % of a core.']
    table = '\n'.join(rows)
    if args.markdown:
        run.write(args.markdown, table)
    if lock is not None:
        lock.close()


if __name__ == '__main__':
    main()
