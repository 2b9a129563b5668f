"""
Soak benchmark: base_node and record over ten minutes each (not a test; not in CI).

``node``: ``base_node`` (the console script, a process of its own) at ``publish_rate`` 1000 Hz,
driven from this process by ``cmd_vel`` at 100 Hz (a circle) and one parameter change a second
(``linear.x.max_velocity`` and ``cmd_vel_timeout`` in turn, through the node's
``set_parameters`` service; every result must be successful), for ``--minutes``. Measured: the
node's RSS (``/proc/PID/status`` VmRSS) after a warm-up minute and at the end, and each minute
between; the odometry messages this process received per second against the rclpy floor (a
node with one 1 kHz timer publishing the same two messages, run for a minute just before and
just after the soak); warning and error lines in the node's log.

``record``: a child process publishes ``geometry_msgs/TwistStamped`` at 1 kHz (``linear.x`` is
its sequence number, ``header.stamp`` its send time) and ``record`` records it with
``--flush-interval 1``; at a random moment of the run the recorder is killed with SIGKILL.
Then: every message in the bag must read and decode, the sequence numbers in it must be
contiguous (nothing lost but the tail), and the tail lost (messages sent before the kill and
not in the bag) must be at most one chunk: what one flush interval holds.

Both halves run at once by default (``--part node`` or ``record`` for one). The machine is
shared: the figures printed include the load average.

Run: ``.venv/bin/python bench/soak.py [--minutes 10] [--part both] [--seed 1]``.
"""

import argparse
import json
import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Dict, List, Optional

from base_node import floor_messages  # bench/ is on the path when a bench script runs
import docs_tables
import numpy as np

NODE_RATE = 1000.0
CMD_RATE = 100.0
RECORD_RATE = 1000.0
FLUSH_INTERVAL = 1.0
FLOOR_SECONDS = 60.0
BIN = Path(sys.executable).parent


def _rss_kb(pid: int) -> int:
    with open(f'/proc/{pid}/status') as handle:
        for line in handle:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    return -1


def _load() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


# --------------------------------------------------------------------------- children

def floor_child(seconds: float, namespace: str) -> None:
    """Run a bare rclpy node with one 1 kHz timer publishing odom and joint_states (the floor)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from diffdrive_ros.messages.fields import stamp_from_ns
    from diffdrive_ros.nodes.common import RELIABLE_10
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('floor', namespace=namespace)
    odom_pub = node.create_publisher(Odometry, 'odom', RELIABLE_10)
    joint_pub = node.create_publisher(JointState, 'joint_states', RELIABLE_10)
    odom, joints = floor_messages()  # bench/base_node.py's floor
    clock = node.get_clock()

    def tick() -> None:
        now = clock.now().nanoseconds
        stamp_from_ns(odom.header.stamp, now)
        odom_pub.publish(odom)
        stamp_from_ns(joints.header.stamp, now)
        joint_pub.publish(joints)

    node.create_timer(1.0 / NODE_RATE, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # terminated by the bench once it has counted
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def publisher_child(out: str, namespace: str) -> None:
    """Publish TwistStamped at 1 kHz until SIGTERM; save each message's send time to ``out``."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init()
    node = rclpy.create_node('soak_publisher', namespace=namespace)
    pub = node.create_publisher(TwistStamped, 'data', 1000)
    sent: List[float] = []
    msg = TwistStamped()

    def tick() -> None:
        now = time.time()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(now * 1e9), 1_000_000_000)
        msg.twist.linear.x = float(len(sent))
        pub.publish(msg)
        sent.append(now)

    node.create_timer(1.0 / RECORD_RATE, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    np.save(out, np.array(sent))
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def _child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, '--child', *args])


# --------------------------------------------------------------------------- node soak

def _count_odom(namespace: str, seconds: float, proc: Optional[subprocess.Popen] = None
                ) -> float:
    """Return odom messages received per second over ``seconds`` (after discovery)."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('soak_counter', namespace=namespace, context=context)
    arrivals: List[float] = []
    node.create_subscription(Odometry, 'odom', lambda _: arrivals.append(time.monotonic()), 100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 30
    while not arrivals and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    start = time.monotonic() + 2.0
    end = start + seconds
    while time.monotonic() < end and (proc is None or proc.poll() is None):
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    return sum(start <= t <= end for t in arrivals) / seconds


def floor_rate(namespace: str, seconds: float) -> float:
    """Run the floor child for ``seconds``; return its odom per second."""
    proc = _child('floor', str(seconds + 10), namespace)
    try:
        return _count_odom(namespace, seconds, proc)
    finally:
        proc.terminate()
        proc.wait()


def node_soak(minutes: float, work: Path, warmup: float = 60.0,
              floor_seconds: float = FLOOR_SECONDS) -> Dict[str, Any]:
    """Run the base_node half; return its figures."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor

    result: Dict[str, Any] = {'load_start': _load()}
    result['floor_before'] = floor_rate('soak_floor_a', floor_seconds)
    log = open(work / 'base_node.log', 'w')
    proc = subprocess.Popen(
        [str(BIN / 'base_node'), '--ros-args', '-r', '__ns:=/soak', '-p',
         f'publish_rate:={NODE_RATE}', '-p', 'cmd_vel_timeout:=0.5'],
        stdout=log, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('soak_driver', namespace='soak', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    cmd_pub = node.create_publisher(Twist, 'cmd_vel', 10)
    cmd = Twist()
    cmd.linear.x, cmd.angular.z = 0.5, 0.5
    node.create_timer(1.0 / CMD_RATE, lambda: cmd_pub.publish(cmd))
    arrivals: List[float] = []
    node.create_subscription(Odometry, 'odom', lambda _: arrivals.append(time.monotonic()), 100)
    client = node.create_client(SetParameters, 'base_node/set_parameters')
    changes = {'sent': 0, 'ok': 0, 'failed': 0}
    futures: List[Any] = []

    def change() -> None:
        k = changes['sent']
        changes['sent'] += 1
        if k % 2 == 0:
            p = Parameter(name='linear.x.max_velocity', value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=1.0 + (k // 2) % 2))
        else:
            p = Parameter(name='cmd_vel_timeout', value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=0.5 + 0.1 * ((k // 2) % 2)))
        futures.append(client.call_async(SetParameters.Request(parameters=[p])))

    try:
        deadline = time.monotonic() + 60
        while not (arrivals and client.service_is_ready()) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        warm_end = time.monotonic() + warmup
        while time.monotonic() < warm_end:
            executor.spin_once(timeout_sec=0.05)
        node.create_timer(1.0, change)
        rss = [(0.0, _rss_kb(proc.pid))]
        start = time.monotonic()
        end = start + minutes * 60.0
        next_sample = start + 60.0
        while time.monotonic() < end and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_sample:
                rss.append((time.monotonic() - start, _rss_kb(proc.pid)))
                next_sample += 60.0
        rss.append((time.monotonic() - start, _rss_kb(proc.pid)))
        drain = time.monotonic() + 5
        while time.monotonic() < drain and not all(f.done() for f in futures):
            executor.spin_once(timeout_sec=0.05)
        for f in futures:
            res = f.result() if f.done() else None
            if res is not None and all(r.successful for r in res.results):
                changes['ok'] += 1
            else:
                changes['failed'] += 1
        received = sum(start <= t <= end for t in arrivals)
        result.update(rss_kb=rss, odom_per_s=received / (end - start), changes=changes,
                      node_alive=proc.poll() is None)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    result['floor_after'] = floor_rate('soak_floor_b', floor_seconds)
    text = (work / 'base_node.log').read_text(errors='replace').splitlines()
    result['warnings'] = [line for line in text if '[WARN]' in line or '[ERROR]' in line]
    result['exit_code'] = proc.returncode
    result['load_end'] = _load()
    return result


# --------------------------------------------------------------------------- record soak

def record_soak(minutes: float, work: Path, rng: random.Random, earliest: float = 60.0
                ) -> Dict[str, Any]:
    """Run the record half; return its figures."""
    from diffdrive_ros.bag.reader import BagReader

    result: Dict[str, Any] = {'load_start': _load()}
    sent_file = work / 'sent.npy'
    bag = work / 'soak_bag'
    publisher = _child('publisher', str(sent_file), 'soak_rec')
    record = subprocess.Popen(
        [str(BIN / 'record'), '-o', str(bag), '/soak_rec/data', '--flush-interval',
         str(FLUSH_INTERVAL)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kill_after = rng.uniform(min(earliest, minutes * 30.0), minutes * 60.0)
    result['kill_after_s'] = kill_after
    time.sleep(kill_after)  # the bench waits; nothing to poll but the clock
    kill_wall = time.time()
    record.send_signal(signal.SIGKILL)
    record.wait()
    publisher.send_signal(signal.SIGTERM)
    publisher.wait(timeout=30)
    sent = np.load(sent_file)
    before_kill = int(np.searchsorted(sent, kill_wall, side='right'))
    with BagReader(bag) as reader:
        msgs = list(reader.messages())
        decoded = [reader.decode(m) for m in msgs]
        report = reader.report()
        closed = reader.closed_cleanly
    seqs = np.array([int(m.twist.linear.x) for m in decoded])
    steps = np.diff(np.sort(seqs))
    contiguous = bool(len(seqs)) and bool(np.all(steps == 1))
    # messages missing between the first and the last in the bag: never received (DDS under
    # load), as the chunks holding them are intact (no damage reported)
    result['missing_inside'] = int(np.sum(steps[steps > 1] - 1)) if len(steps) else 0
    result['gaps'] = int(np.count_nonzero(steps > 1))
    lost = before_kill - 1 - int(seqs.max()) if len(seqs) else before_kill
    result.update(sent_before_kill=before_kill, in_bag=len(msgs), first_seq=int(seqs.min()),
                  last_seq=int(seqs.max()), contiguous=contiguous, lost_tail=lost,
                  one_chunk=int(RECORD_RATE * FLUSH_INTERVAL), closed_cleanly=closed,
                  reader_report=report, load_end=_load())
    return result


# --------------------------------------------------------------------------- main

def main() -> None:
    """Run the soak and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--part', choices=('node', 'record', 'both'), default='both')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--warmup', type=float, default=60.0, help='node warm-up, s')
    parser.add_argument('--floor-seconds', type=float, default=FLOOR_SECONDS)
    parser.add_argument('--child', nargs='+')
    docs_tables.add_option(parser)
    args = parser.parse_args()
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    if args.child:
        kind, *rest = args.child
        if kind == 'floor':
            floor_child(float(rest[0]), rest[1])
        else:
            publisher_child(rest[0], rest[1])
        return
    pin_to_this_machine(os.environ)
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    run = docs_tables.start('soak')
    work = Path(tempfile.mkdtemp(prefix='soak_'))
    results: Dict[str, Any] = {}
    try:
        threads = []
        if args.part in ('record', 'both'):
            def run_record() -> None:
                results['record'] = record_soak(args.minutes, work,
                                                random.Random(args.seed))
            threads.append(threading.Thread(target=run_record))
            threads[-1].start()
        if args.part in ('node', 'both'):
            results['node'] = node_soak(args.minutes, work, args.warmup, args.floor_seconds)
        for t in threads:
            t.join()
    finally:
        print(json.dumps(results, indent=1, default=str), flush=True)
        print(_summary(results))
        if args.markdown and results:
            run.write(args.markdown, _summary(results))
        shutil.rmtree(work, ignore_errors=True)
        if lock is not None:
            lock.close()


def _summary(results: Dict[str, Any]) -> str:
    """Return the figures of each half as a Markdown table."""
    rows = ['| half | what ran | figures |', '| --- | --- | --- |']
    node = results.get('node')
    if node:
        rss = node['rss_kb']
        floor = min(node['floor_before'], node['floor_after'])
        rows.append(
            f'| `base_node` | {NODE_RATE:g} Hz `publish_rate`, a `cmd_vel` circle at '
            f'{CMD_RATE:g} Hz, one parameter change a second, {rss[-1][0] / 60:.1f} min after '
            f'the warm-up | RSS {rss[0][1] / 1024:.1f} MB after the warm-up, '
            f'{rss[-1][1] / 1024:.1f} MB at the end; odometry {node["odom_per_s"]:.1f} /s '
            f'against the floor at {node["floor_before"]:.1f} /s before and '
            f'{node["floor_after"]:.1f} /s after ({node["odom_per_s"] / floor:.1%} of the '
            f'lower); parameter changes {node["changes"]["ok"]} ok, '
            f'{node["changes"]["failed"]} failed; {len(node["warnings"])} warning or error '
            f'lines; node alive at the end: {"yes" if node["node_alive"] else "NO"}, exit code '
            f'{node["exit_code"]}; load {node["load_start"]} -> {node["load_end"]} |')
    rec = results.get('record')
    if rec:
        rows.append(
            f'| `record` | `TwistStamped` at {RECORD_RATE:g} Hz, `--flush-interval '
            f'{FLUSH_INTERVAL:g}`, SIGKILL after {rec["kill_after_s"]:.0f} s | '
            f'{rec["in_bag"]} messages read (seq {rec["first_seq"]}..{rec["last_seq"]}), '
            f'contiguous: {"yes" if rec["contiguous"] else "NO"} ({rec["missing_inside"]} '
            f'missing inside, in {rec["gaps"]} gaps); {rec["sent_before_kill"]} sent before the '
            f'kill: {rec["lost_tail"]} lost at the tail (one chunk = {rec["one_chunk"]}); load '
            f'{rec["load_start"]} -> {rec["load_end"]} |')
    return '\n'.join(rows)


if __name__ == '__main__':
    main()
