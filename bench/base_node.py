"""
Benchmark: base_node beside a bare rclpy floor in one window, on wall and sim time (not a test).

Issue 30's goals, measured as a user would run the node, the floor beside it and not after it
(on two shared cores the order alone moves the ratio by more than the goal). Each run starts
its children together:

* ``floor``: a bare rclpy node, spun by rclpy's ``SingleThreadedExecutor``, whose timer stamps
  and publishes a pre-built ``nav_msgs/Odometry`` and ``sensor_msgs/JointState`` at the rate
  (nothing else: no subscription, rclpy's default publishers), in a namespace of its own;
* ``base``: base_node as its console script runs it (``main`` with ``--ros-args``:
  ``-r __ns:=``, ``publish_rate``, ``use_sim_time``), in another namespace, driven by a
  ``--cmd-rate`` (20 Hz) ``cmd_vel`` circle from this process;
* ``clock``, on sim time only: a process of its own publishing ``rosgraph_msgs/Clock`` on
  ``/clock`` at each of ``--clock-rates``, advancing 1:1 with the wall time (a paced loop); the
  floor and the base both follow it (``use_sim_time: true``) at ``--sim-rate`` (50 Hz). Its
  CPU is its own, not the node's.

Once every child is built and this process has matched their topics (the floor's and the
base's ``odom``, the base's ``cmd_vel``), it gives them one window on CLOCK_MONOTONIC (shared
by all processes): ``--warmup`` s from then, ``--duration`` s long. Each child measures over it its
own CPU time (``time.process_time``: all threads, DDS included), its ticks (the floor's timer
callbacks, the base's simulator steps), the CPU time its spinning thread spent inside callbacks
(every timer and subscription of its node, wrapped with ``time.thread_time``: the rest of the
process's CPU is the executor's waits and wait sets, and the middleware's threads) and that
thread's wakes (its voluntary context switches, ``/proc/self/task/PID/status``). This process
counts the ``odom`` messages of each that arrive inside the window.

``--before REV`` (a commit, checked out with ``git archive`` into a temporary directory) or
``--before DIR`` (an older checkout): the same runs for that tree's base_node too, its child
run with ``PYTHONPATH`` pointing at the tree, interleaved with the current one (the order
alternates with each repeat), so that before and after are in one table at one load. The floor
and the clock are the same in both. Medians of ``--repeats`` runs; the ratios are the medians
of each run's own ratio, taken in one window.

Goals (issue 30): on wall time at 100 Hz and 1 kHz, the base <= 0.8x the floor's CPU per tick
and >= 0.99 of its ticks; on sim time at 50 Hz with a 500 Hz and a 1 kHz ``/clock``, the base
<= 15 % of a core (with >= 0.99 of the expected 50 ticks per sim second).

Run: ``.venv/bin/python bench/base_node.py [--rates 100 1000] [--clock-rates 500 1000]
[--duration 8] [--repeats 3] [--before REV|DIR] [--markdown docs/benchmarks.md]`` with the ROS
environment of the working rules (SHM transport, localhost discovery, own domain id).
"""

import argparse
import array
import contextlib
from dataclasses import dataclass
import functools
import io
import json
import os
from pathlib import Path
import signal
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from typing import Any, Callable, Dict, IO, List, Optional, Sequence, Tuple

import docs_tables  # bench/ is on the path when a bench script runs

REPO = Path(__file__).resolve().parents[1]
NS_PER_S = 10 ** 9
#: The simulated time at the clock process's start, s (not 0: ROS time 0 means "no time").
SIM_START_S = 1000
#: Goals of issue 30.
CPU_RATIO_GOAL = 0.8
TICK_RATIO_GOAL = 0.99
SIM_CORE_GOAL = 15.0
#: Hang guards, s (never assertions about speed): children built, then gone after the window.
READY_TIMEOUT = 90.0
EXIT_TIMEOUT = 30.0
#: The clock keeps publishing this long after the window, s, so that no tick in it waits.
CLOCK_LINGER = 0.5
#: The clock catches up (publishes without sleeping) when it is at most this many periods late.
CLOCK_CATCH_UP = 5
#: How often the publishers of /clock are counted during a window on sim time, s.
CLOCK_CHECK_S = 0.5


# -- the children ----------------------------------------------------------------------------


def _die_with_parent(parent: int) -> None:
    """Have the kernel kill this child when the bench process dies, however it dies."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the call
        os._exit(1)


def _wakes() -> int:
    """Return the voluntary context switches of this process's main (spinning) thread."""
    with open(f'/proc/self/task/{os.getpid()}/status') as status:
        for line in status:
            if line.startswith('voluntary_ctxt_switches:'):
                return int(line.split()[1])
    return 0


class Probe:
    """
    What a child measures over the window the bench gives it on its stdin.

    :param nodes: returns the nodes whose timers and subscriptions are profiled.
    :param stop: called once the figures are printed (ends the child's spin).
    :param linger: seconds to wait after the window before calling ``stop``.
    """

    def __init__(self, nodes: Callable[[], Sequence[Any]], stop: Callable[[], None],
                 linger: float = 0.0) -> None:
        """Start the measuring thread; it says ``ready`` at once."""
        self.ticks = 0
        self.inside = 0.0
        self.calls = 0
        self._nodes = nodes
        self._stop = stop
        self._linger = linger
        self._wrapped: set = set()
        threading.Thread(target=self._measure, daemon=True).start()

    def counted(self, func: Callable[..., Any]) -> Callable[..., Any]:
        """Return ``func`` counting a tick per call."""
        def tick(*args: Any, **kwargs: Any) -> Any:
            self.ticks += 1
            return func(*args, **kwargs)
        return tick

    def _timed(self, func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)  # its signature: rclpy passes the message info if it takes it
        def timed(*args: Any) -> Any:
            t0 = time.thread_time()
            try:
                return func(*args)
            finally:
                self.inside += time.thread_time() - t0
                self.calls += 1
        self._wrapped.add(timed)
        return timed

    def _profile(self) -> None:
        """Time every timer and subscription callback of the nodes (the executor reads them)."""
        for node in self._nodes():
            for entity in (*node.timers, *node.subscriptions):
                if entity.callback not in self._wrapped:
                    entity.callback = self._timed(entity.callback)

    def _snapshot(self) -> Dict[str, float]:
        return {'t': time.monotonic(), 'cpu': time.process_time(), 'ticks': self.ticks,
                'inside': self.inside, 'calls': self.calls, 'wakes': _wakes()}

    def _measure(self) -> None:
        print('ready', flush=True)
        line = sys.stdin.readline()
        if not line:  # the bench went away
            self._stop()
            return
        start, end = (float(x) for x in line.split())
        time.sleep(max(0.0, start - time.monotonic()))
        self._profile()
        a = self._snapshot()
        time.sleep(max(0.0, end - time.monotonic()))
        b = self._snapshot()
        import diffdrive_ros

        result = {key: b[key] - a[key] for key in ('cpu', 'ticks', 'inside', 'calls', 'wakes')}
        result.update(start=a['t'], end=b['t'],
                      module=str(Path(diffdrive_ros.__file__).resolve().parent))
        print(json.dumps(result), flush=True)
        time.sleep(self._linger)
        self._stop()


def floor_messages() -> tuple:
    """Return the floor's pre-built Odometry and JointState (base_node's labels, at rest)."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
    joints = JointState()
    joints.name = ['left_wheel_joint', 'right_wheel_joint']
    joints.position = array.array('d', [0.0, 0.0])
    joints.velocity = array.array('d', [0.0, 0.0])
    joints.effort = array.array('d', [0.0, 0.0])
    return odom, joints


def floor_child(rate: float, namespace: str, sim: bool) -> None:
    """Run the bare rclpy floor: a timer publishing a pre-built Odometry and JointState."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    rclpy.init()
    executor = SingleThreadedExecutor()
    node = rclpy.create_node('floor', namespace=namespace, parameter_overrides=[
        Parameter('use_sim_time', value=sim)])
    odom_pub = node.create_publisher(Odometry, 'odom', 10)
    joint_pub = node.create_publisher(JointState, 'joint_states', 10)
    odom, joints = floor_messages()
    clock = node.get_clock()
    done = threading.Event()
    probe = Probe(lambda: [node], done.set)

    def tick() -> None:
        probe.ticks += 1
        now = clock.now().nanoseconds
        odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(now, NS_PER_S)
        odom_pub.publish(odom)
        joints.header.stamp.sec, joints.header.stamp.nanosec = divmod(now, NS_PER_S)
        joint_pub.publish(joints)

    node.create_timer(1.0 / rate, tick)
    executor.add_node(node)
    while not done.is_set():
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def base_child(rate: float, namespace: str, sim: bool) -> None:
    """
    Run base_node's ``main`` as its console script does; measure the node it builds.

    The same on the tree of ``--before`` (``PYTHONPATH``): only ``main``, the ``BaseNode``
    class it builds and the node's ``simulator.step`` are assumed.
    """
    from diffdrive_ros.nodes import base_node

    class MeasuredBase(base_node.BaseNode):
        """BaseNode whose simulator steps are counted (one per tick)."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            probe = Probe(lambda: [self], lambda: os.kill(os.getpid(), signal.SIGINT))
            self.simulator.step = probe.counted(self.simulator.step)

    base_node.BaseNode = MeasuredBase  # what main builds
    base_node.main(['base_node', '--ros-args', '-r', f'__ns:=/{namespace}',
                    '-p', f'publish_rate:={float(rate)!r}',
                    '-p', f'use_sim_time:={"true" if sim else "false"}'])


def clock_child(rate: float) -> None:
    """Publish /clock at ``rate``, advancing 1:1 with the wall time, until the window is over."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    rclpy.init()
    node = rclpy.create_node('bench_clock')
    publisher = node.create_publisher(Clock, '/clock', 10)
    message = Clock()
    done = threading.Event()
    probe = Probe(lambda: [], done.set, linger=CLOCK_LINGER)
    period = 1.0 / rate
    origin = time.monotonic_ns() - SIM_START_S * NS_PER_S
    due = time.monotonic()
    while not done.is_set():
        message.clock.sec, message.clock.nanosec = divmod(time.monotonic_ns() - origin,
                                                          NS_PER_S)
        publisher.publish(message)
        probe.ticks += 1
        due += period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -CLOCK_CATCH_UP * period:  # far behind: no long burst to catch up
            due = time.monotonic()
    node.destroy_node()
    rclpy.try_shutdown()


# -- one run: the children side by side --------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One configuration: ``wall`` at ``rate``, or ``sim`` at ``rate`` on a ``clock`` Hz clock."""

    mode: str
    rate: float
    clock: Optional[float] = None

    def label(self) -> str:
        """Return e.g. ``wall 100 Hz`` or ``sim 50 Hz, /clock 500 Hz``."""
        clock = '' if self.clock is None else f', /clock {self.clock:g} Hz'
        return f'{self.mode} {self.rate:g} Hz{clock}'


class Child:
    """
    One child process: its stdout read by a thread (``ready``, then its figures as JSON).

    :param kind: ``floor``, ``base`` or ``clock``.
    :param argv: the child's options.
    :param env: its environment.
    :param log: where its stderr goes.
    """

    def __init__(self, kind: str, argv: List[str], env: Dict[str, str], log: IO[str]) -> None:
        """Start the child."""
        self.kind = kind
        self.ready = False
        self.result: Optional[Dict[str, Any]] = None
        self._log = log
        self.proc = subprocess.Popen(
            [sys.executable, __file__, '--child', kind, '--parent', str(os.getpid()), *argv],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.strip() == 'ready':
                self.ready = True
            elif line.startswith('{'):
                self.result = json.loads(line)

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        self.proc.stdin.write(line + '\n')
        self.proc.stdin.flush()

    def gone(self) -> bool:
        """Return whether the child exited (its output then read to the end)."""
        if self.proc.poll() is None:
            return False
        self._reader.join(timeout=5.0)
        return True

    def tail(self) -> str:
        """Return the end of the child's stderr, one line."""
        self._log.flush()
        self._log.seek(0)
        return ' | '.join(self._log.read().splitlines()[-6:])

    def stop(self) -> None:
        """End the child if it still runs: SIGTERM, then SIGKILL."""
        end_child(self.proc, signal.SIGTERM, 3.0)


def end_child(proc: subprocess.Popen, first: int, timeout: float) -> None:
    """
    End a bench child if it still runs (``first``, then SIGKILL), and close its pipes.

    :param proc: the child, with ``stdin`` and ``stdout`` pipes.
    :param first: the signal it is given first.
    :param timeout: seconds it has to exit before SIGKILL.
    """
    if proc.poll() is None:
        proc.send_signal(first)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdin, proc.stdout):
        with contextlib.suppress(OSError):
            stream.close()


def _one_clock(node: Any, case: Case) -> None:
    """Refuse a run on sim time that another process's ``/clock`` (a shared domain) drives."""
    clocks = node.count_publishers('/clock')
    if clocks > 1:
        raise RuntimeError(f'{case.label()}: {clocks} publishers of /clock on ROS_DOMAIN_ID '
                           f'{os.environ.get("ROS_DOMAIN_ID")}, not only the clock child: '
                           'another process shares the domain (let the bench claim one)')


def _heard(arrivals: Dict[str, List[float]], odom_subs: Sequence[Any], cmd_pub: Any) -> bool:
    """
    Return whether the window may open: every child's odom matched *and heard*, cmd_vel matched.

    Discovery alone is not enough: a child on sim time has matched its publishers before the
    first ``/clock`` reaches it, and a window opened then can close before it ticks once.
    """
    return all(arrivals.values()) and all(sub.get_publisher_count() for sub in odom_subs) and (
        bool(cmd_pub.get_subscription_count()))


def run_case(case: Case, tree: Optional[str], index: int, warmup: float, duration: float,
             cmd_rate: float, pids: List[int]) -> Dict[str, Dict[str, Any]]:
    """
    Run the floor, the base (of ``tree``, else this checkout) and the clock side by side.

    :returns: each child's figures over the window, ``received``: its odom that arrived here.
    :raises RuntimeError: naming the child that failed, or did not start or stop in time.
    """
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor

    tree = tree or str(REPO)
    env = dict(os.environ)
    env['PYTHONPATH'] = tree + os.pathsep + env.get('PYTHONPATH', '')
    namespaces = {'floor': f'bench_floor_{index}', 'base': f'bench_base_{index}'}
    sim = ['--sim'] if case.mode == 'sim' else []
    node = rclpy.create_node(f'bench_driver_{index}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    arrivals: Dict[str, List[float]] = {kind: [] for kind in namespaces}
    odom_subs = [node.create_subscription(
        Odometry, f'/{namespace}/odom', lambda _, got=arrivals[kind]: got.append(time.monotonic()),
        10, raw=True) for kind, namespace in namespaces.items()]
    cmd_pub = node.create_publisher(Twist, f'/{namespaces["base"]}/cmd_vel', 10)
    cmd = Twist()
    cmd.linear.x, cmd.angular.z = 0.5, 0.5
    node.create_timer(1.0 / cmd_rate, lambda: cmd_pub.publish(cmd))
    children: List[Child] = []
    with contextlib.ExitStack() as stack:
        stack.callback(lambda: (executor.shutdown(), node.destroy_node()))
        stack.callback(lambda: [child.stop() for child in children])  # every exit path

        def start(kind: str, argv: List[str], child_env: Dict[str, str]) -> None:
            log = stack.enter_context(tempfile.TemporaryFile('w+'))
            children.append(Child(kind, argv, child_env, log))
            pids.append(children[-1].proc.pid)

        if case.clock is not None:
            start('clock', ['--rate', str(case.clock)], dict(os.environ))
        start('floor', ['--rate', str(case.rate), '--namespace', namespaces['floor'], *sim],
              dict(os.environ))
        start('base', ['--rate', str(case.rate), '--namespace', namespaces['base'], *sim], env)
        deadline = time.monotonic() + READY_TIMEOUT
        window = None
        check = 0.0
        while not all(child.gone() for child in children):
            executor.spin_once(timeout_sec=0.01)
            if case.clock is not None and window is not None and check < time.monotonic() < (
                    window[1]):
                _one_clock(node, case)
                check = time.monotonic() + CLOCK_CHECK_S
            for child in children:
                if child.gone() and child.result is None:
                    raise RuntimeError(f'{case.label()}: the {child.kind} child exited with '
                                       f'code {child.proc.returncode} before its figures: '
                                       f'{child.tail()}')
            found = _heard(arrivals, odom_subs, cmd_pub)
            if window is None and found and all(child.ready for child in children):
                window = (time.monotonic() + warmup, time.monotonic() + warmup + duration)
                for child in children:
                    child.send(f'{window[0]!r} {window[1]!r}')
                deadline = window[1] + EXIT_TIMEOUT
            if time.monotonic() > deadline:
                late = [c for c in children if not (c.ready if window is None else c.gone())]
                what = ('stop' if window is not None else 'start' if late else
                        'hear the odom of the floor and the base, or find their cmd_vel')
                raise RuntimeError(f'{case.label()}: did not {what} in time' + ''.join(
                    f'; the {c.kind} child: {c.tail()}' for c in late))
        for child in children:
            if child.proc.returncode != 0:
                print(f'warning: the {child.kind} child exited with code '
                      f'{child.proc.returncode}: {child.tail()}', flush=True)
    results = {child.kind: child.result for child in children}
    expected = Path(tree).resolve()
    if not Path(results['base']['module']).is_relative_to(expected):
        raise RuntimeError(f'the base child ran {results["base"]["module"]}, not the tree '
                           f'under {expected}')
    for kind, got in arrivals.items():
        figures = results[kind]
        figures['received'] = sum(figures['start'] <= t <= figures['end'] for t in got)
    return results


# -- the table -------------------------------------------------------------------------------


def _figures(run: Dict[str, Dict[str, Any]], rate: float) -> Dict[str, float]:
    """Return one run's figures: per tick, ratios, % of a core."""
    floor, base = run['floor'], run['base']
    span = base['end'] - base['start']
    out = {'floor_cpu': floor['cpu'] / max(floor['ticks'], 1),
           'base_cpu': base['cpu'] / max(base['ticks'], 1),
           'floor_ticks': floor['ticks'], 'base_ticks': base['ticks'],
           'expected': rate * span,
           'tick_ratio': base['ticks'] / max(floor['ticks'], 1),
           'floor_received': floor['received'], 'base_received': base['received'],
           'base_core': 100.0 * base['cpu'] / span,
           'floor_core': 100.0 * floor['cpu'] / (floor['end'] - floor['start']),
           'base_inside': base['inside'] / max(base['ticks'], 1),
           'base_wakes': base['wakes'] / max(base['ticks'], 1),
           'floor_inside': floor['inside'] / max(floor['ticks'], 1),
           'floor_wakes': floor['wakes'] / max(floor['ticks'], 1)}
    out['cpu_ratio'] = out['base_cpu'] / out['floor_cpu'] if floor['ticks'] else float('inf')
    if 'clock' in run:
        clock = run['clock']
        out['clock_core'] = 100.0 * clock['cpu'] / (clock['end'] - clock['start'])
        out['clock_rate'] = clock['ticks'] / (clock['end'] - clock['start'])
    return out


def _verdict(case: Case, med: Dict[str, float]) -> str:
    misses = []
    if case.mode == 'wall':
        if med['cpu_ratio'] > CPU_RATIO_GOAL:
            misses.append(f'CPU {med["cpu_ratio"]:.2f}x > {CPU_RATIO_GOAL:g}x')
        if med['tick_ratio'] < TICK_RATIO_GOAL:
            misses.append(f'ticks {med["tick_ratio"]:.3f} < {TICK_RATIO_GOAL:g}')
    else:
        if med['base_core'] > SIM_CORE_GOAL:
            misses.append(f'{med["base_core"]:.1f} % > {SIM_CORE_GOAL:g} % of a core')
        if med['base_ticks'] < TICK_RATIO_GOAL * med['expected']:
            misses.append(f'ticks {med["base_ticks"] / med["expected"]:.3f} of expected')
    return 'ok' if not misses else 'MISSED: ' + ', '.join(misses)


HEADER = ('| mode | rate | /clock | tree | floor CPU/tick | base CPU/tick | base/floor CPU | '
          'floor ticks | base ticks (expected) | base/floor ticks | odom received floor / base '
          '| % core floor / base | base CPU/tick in callbacks / outside | base wakes/tick | '
          'verdict |')


def row(case: Case, tree: str, runs: List[Dict[str, Dict[str, Any]]]) -> Tuple[str, Dict]:
    """Return the table row of one case and tree (medians over its runs), and the medians."""
    per_run = [_figures(run, case.rate) for run in runs]
    med = {key: statistics.median(f[key] for f in per_run) for key in per_run[0]}
    us = 1e6
    clock = '-' if case.clock is None else (
        f'{case.clock:g} Hz ({med["clock_rate"]:.0f}/s, {med["clock_core"]:.0f} % core)')
    cells = [case.mode, f'{case.rate:g} Hz', clock,
             tree, f'{med["floor_cpu"] * us:.0f} us', f'{med["base_cpu"] * us:.0f} us',
             f'{med["cpu_ratio"]:.2f}x', f'{med["floor_ticks"]:.0f}',
             f'{med["base_ticks"]:.0f} ({med["expected"]:.0f})', f'{med["tick_ratio"]:.3f}',
             f'{med["floor_received"]:.0f} / {med["base_received"]:.0f}',
             f'{med["floor_core"]:.1f} / {med["base_core"]:.1f} %',
             f'{med["base_inside"] * us:.0f} / {(med["base_cpu"] - med["base_inside"]) * us:.0f}'
             ' us', f'{med["base_wakes"]:.1f}', _verdict(case, med)]
    return '| ' + ' | '.join(cells) + ' |', med


def _print_run(case: Case, tree: str, rep: int, run: Dict[str, Dict[str, Any]]) -> None:
    f = _figures(run, case.rate)
    clock = ('' if 'clock_rate' not in f else
             f'; clock {f["clock_rate"]:.0f} msg/s at {f["clock_core"]:.1f} % of a core')
    print(f'{case.label()}, {tree}, run {rep + 1}: floor {f["floor_cpu"] * 1e6:.0f} us/tick '
          f'({f["floor_inside"] * 1e6:.0f} in callbacks, {f["floor_wakes"]:.1f} wakes), '
          f'{f["floor_ticks"]} ticks, {f["floor_core"]:.1f} % core; base '
          f'{f["base_cpu"] * 1e6:.0f} us/tick ({f["base_inside"] * 1e6:.0f} in callbacks, '
          f'{f["base_wakes"]:.1f} wakes), {f["base_ticks"]} ticks ({f["expected"]:.0f}), '
          f'{f["base_core"]:.1f} % core; {f["cpu_ratio"]:.2f}x{clock}', flush=True)


_NOTE = ('Medians of {repeats} runs of {duration:g} s after a {warmup:g} s warm-up. In each run '
         'the floor (a bare rclpy timer publishing a pre-built Odometry and JointState) and '
         'base_node (its `main`, the base driven by a {cmd:g} Hz cmd_vel circle) run side by '
         'side in one window, in namespaces of their own; `sim`: both with use_sim_time, '
         'following a /clock published 1:1 with the wall time by a third process (its messages '
         "per second and its CPU, not counted as the node's, in brackets). CPU: each "
         "process's own (all threads); `in callbacks`: the spinning thread's CPU inside the "
         "node's timer and subscription callbacks, `outside`: the rest "
         '(executor, wait sets, DDS threads); `wakes`: voluntary context switches of the '
         'spinning thread. Each ratio is the median of the ratios of the runs. `tree`: '
         '`before` is the base_node of the --before commit, `after` this one, interleaved in '
         'one run. '
         'Goals (issue 30): wall, base/floor CPU <= {ratio:g}x and ticks >= {ticks:g}; sim, '
         'base <= {core:g} % of a core.')


# -- the command line ------------------------------------------------------------------------


def old_tree(ref: str, stack: contextlib.ExitStack) -> Tuple[str, str]:
    """
    Return the directory holding the ``diffdrive_ros`` of ``ref``, and the name to stamp.

    :param ref: a directory (an older checkout, used as is) or a commit of this repository,
        exported with ``git archive`` into a temporary directory that ``stack`` removes.
    :raises SystemExit: one line if ``ref`` is neither.
    """
    if Path(ref).is_dir():
        return str(Path(ref).resolve()), ref
    git = ['git', '-C', str(REPO)]
    found = subprocess.run([*git, 'rev-parse', '--verify', '--quiet', '--short',
                            f'{ref}^{{commit}}'], capture_output=True, text=True)
    if found.returncode != 0:
        raise SystemExit(f'--before {ref}: neither a directory nor a commit of {REPO}')
    commit = found.stdout.strip()
    root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix='bench_before_')))
    tree = root / commit  # named after its commit, as docs_tables names a plain export
    tree.mkdir()
    archive = subprocess.run([*git, 'archive', '--format=tar', commit, 'diffdrive_ros'],
                             capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(tree, filter='data')
    return str(tree), commit


def _argv_named(argv: List[str], ref: Optional[str], name: str) -> List[str]:
    """
    Return ``argv`` for the stamp: ``--before``'s value as ``name``, ``--json FILE`` left out.

    (``--markdown`` and a ``--before DIR`` are left to :mod:`docs_tables`.)
    """
    out: List[str] = []
    skip = False
    for i, arg in enumerate(argv):
        if skip:
            skip = False
        elif arg == '--json':
            skip = True
        elif arg.startswith('--json='):
            pass
        elif arg == f'--before={ref}':
            out.append(f'--before={name}')
        elif i > 0 and argv[i - 1] == '--before' and arg == ref:
            out.append(name)
        else:
            out.append(arg)
    return out


def main(argv: Optional[List[str]] = None) -> None:
    """Run the benchmark and print the table (or, with ``--child``, be one child)."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--rates', type=float, nargs='*', default=[100.0, 1000.0],
                        help='publish_rate on wall time, Hz (none: no wall-time runs)')
    parser.add_argument('--clock-rates', type=float, nargs='*', default=[500.0, 1000.0],
                        help='/clock rates for the sim-time runs, Hz (none: no sim-time runs)')
    parser.add_argument('--sim-rate', type=float, default=50.0,
                        help='publish_rate on sim time, Hz')
    parser.add_argument('--duration', type=float, default=8.0, help='the window, s')
    parser.add_argument('--warmup', type=float, default=2.0,
                        help='from every child built to the window, s')
    parser.add_argument('--repeats', type=int, default=3,
                        help='runs per case and tree, before and after alternating')
    parser.add_argument('--cmd-rate', type=float, default=20.0,
                        help='rate of the cmd_vel circle sent to the base, Hz')
    parser.add_argument('--before', metavar='REV|DIR', default=None,
                        help='a commit (exported with git archive) or an older checkout: its '
                             'base_node runs too, as the "before" rows')
    parser.add_argument('--json', type=Path, metavar='FILE', default=None,
                        help='also write the rows and the pids of the children as JSON')
    parser.add_argument('--child', choices=('floor', 'base', 'clock'), help=argparse.SUPPRESS)
    parser.add_argument('--parent', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, help=argparse.SUPPRESS)
    parser.add_argument('--namespace', help=argparse.SUPPRESS)
    parser.add_argument('--sim', action='store_true', help=argparse.SUPPRESS)
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    if args.child:
        _die_with_parent(args.parent)
        if args.child == 'clock':
            clock_child(args.rate)
        elif args.child == 'floor':
            floor_child(args.rate, args.namespace, args.sim)
        else:
            base_child(args.rate, args.namespace, args.sim)
        return
    if args.repeats < 1 or args.duration <= 0 or args.cmd_rate <= 0:
        parser.error('--repeats >= 1, --duration > 0 and --cmd-rate > 0')
    cases = ([Case('wall', rate) for rate in args.rates]
             + [Case('sim', args.sim_rate, clock) for clock in args.clock_rates])
    if not cases:
        parser.error('nothing to run: give --rates or --clock-rates')
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    with contextlib.ExitStack() as stack:
        trees: List[Tuple[str, Optional[str]]] = [('after', None)]
        name = None
        if args.before:
            directory, name = old_tree(args.before, stack)
            trees.insert(0, ('before', directory))
        run = docs_tables.start('base_node', _argv_named(argv, args.before, name))
        pin_to_this_machine(os.environ)  # the children inherit it
        if 'ROS_DOMAIN_ID' not in os.environ:
            domain, lock = claim_domain()
            stack.callback(lock.close)
            os.environ['ROS_DOMAIN_ID'] = str(domain)
        signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C: children stop
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C: KeyboardInterrupt
        stack.callback(rclpy.try_shutdown)
        load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
        print(f'base_node bench: {os.cpu_count()} cores, load {load}, ROS_DOMAIN_ID '
              f'{os.environ["ROS_DOMAIN_ID"]}, {args.duration:g} s windows after '
              f'{args.warmup:g} s, cmd_vel at {args.cmd_rate:g} Hz'
              + ('' if name is None else f', before = {name}'), flush=True)
        rows: List[str] = []
        medians: List[Dict[str, Any]] = []
        pids: List[int] = []
        index = 0
        for case in cases:
            runs: Dict[str, List[Dict[str, Dict[str, Any]]]] = {label: [] for label, _ in trees}
            for rep in range(args.repeats):
                for label, tree in (trees if rep % 2 == 0 else trees[::-1]):
                    index += 1
                    result = run_case(case, tree, index, args.warmup, args.duration,
                                      args.cmd_rate, pids)
                    runs[label].append(result)
                    _print_run(case, label, rep, result)
            for label, _ in trees:
                text, med = row(case, label, runs[label])
                rows.append(text)
                medians.append({'mode': case.mode, 'rate': case.rate, 'clock': case.clock,
                                'tree': label, **med})
        table = '\n'.join([HEADER, '|' + ' --- |' * (HEADER.count('|') - 1), *rows, '',
                           _NOTE.format(repeats=args.repeats, duration=args.duration,
                                        warmup=args.warmup, cmd=args.cmd_rate,
                                        ratio=CPU_RATIO_GOAL, ticks=TICK_RATIO_GOAL,
                                        core=SIM_CORE_GOAL)])
        print()
        print(table)
        print('load after: ' + ' '.join(f'{x:.2f}' for x in os.getloadavg()), flush=True)
        if args.markdown:
            run.write(args.markdown, table)
        if args.json:
            args.json.write_text(json.dumps({'rows': medians, 'pids': pids}, indent=1))


if __name__ == '__main__':
    try:
        main()
    except KeyboardInterrupt:  # the children were stopped on the way out
        sys.exit('base_node bench: interrupted')
    except RuntimeError as err:  # a child failed, hung, or a foreign /clock: one line
        sys.exit(f'base_node bench: {err}')
