"""
``demo``: the whole pipeline in one command (``make demo``).

Starts ``base_node``, ``record`` and ``trajectory_node`` as separate processes from the
shipped configuration (``config/base.yaml`` and ``config/figure_eight.yaml`` for the nodes,
``config/demo.yaml`` on top: a figure-eight with feedback, a 0.3 m initial offset and a true
wheel radius 3% larger than the one the odometry believes), records one lap, stops everything
cleanly and writes into the output directory:

- ``bag/``: the rosbag2-compatible MCAP bag (``cmd_vel``, ``odom``, ``ground_truth``,
  ``joint_states``, ``reference_path``, ``reference_pose``, ``tracking_error``);
- ``trajectory.png`` and ``tracking.png`` (drawn by :mod:`diffdrive_ros.tools.plot`);
- ``logs/<process>.log``: each child's output.

**Why the feedback closes on ground truth.** Odometry integrates the encoders with the wheel
radius it *believes*, so a wrong radius is invisible in ``odom``: feedback on ``odom`` would
correct the initial offset of the odometry pose while the real body drifted by the radius
error. The demo therefore remaps the trajectory node's ``odom`` input to ``ground_truth`` (the
role an external localisation plays on a real robot): the feedback then corrects both the offset
and the radius error of the body, and the odometry path shows what the mis-calibrated encoders
believe. ``--feedback-from odom`` gives the other, standard set-up.

The demo watches the topics itself (a small rclpy node in this process) to know when each step
is ready and to show progress, and checks every child's ``poll()`` while it waits: if one dies
it stops the others and exits 1, naming the step and the process. Every child gets the DDS
pinning environment (shared memory only, localhost discovery, this run's ``ROS_DOMAIN_ID``).
"""

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Dict, IO, List, Optional, Sequence, TextIO, Tuple

import diffdrive_ros
from diffdrive_ros.params.files import load_params_file
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

#: Topics recorded (those a process does not publish are simply absent from the bag).
TOPICS = ('cmd_vel', 'odom', 'ground_truth', 'joint_states', 'reference_path', 'reference_pose',
          'tracking_error')
STEPS = ('config', 'start base_node', 'start record', 'start trajectory_node', 'record',
         'stop', 'figures')
#: Hang guards for start-up and shutdown, s (never assertions about speed).
READY_TIMEOUT = 60.0
STOP_TIMEOUT = 10.0
PROGRESS_EVERY = 5.0


class DemoError(Exception):
    """A step that failed; the message says what happened."""

    def __init__(self, step: str, message: str, log: Optional[Path] = None) -> None:
        """
        Build the error.

        :param step: the step's name (one of :data:`STEPS`).
        :param message: what went wrong.
        :param log: the log of the process involved, if any.
        """
        super().__init__(message)
        self.step = step
        self.log = log


# --------------------------------------------------------------------------- configuration

def _config_dirs() -> List[Path]:
    """Where the shipped config may be: the source tree (editable install), then share/."""
    source = Path(diffdrive_ros.__file__).resolve().parent.parent / 'config'
    dirs = [source] if (source / 'demo.yaml').is_file() else []
    for prefix in [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share' / 'diffdrive_ros' / 'config')
    return dirs


def find_config(name: str) -> Path:
    """
    Find a shipped config file.

    :param name: e.g. ``demo.yaml``.
    :returns: its path.
    :raises DemoError: if no config directory holds it.
    """
    for d in _config_dirs():
        if (d / name).is_file():
            return d / name
    raise DemoError('config', f'config file {name} not found in '
                    + ', '.join(str(d) for d in _config_dirs()))


def lap_time(param_files: Sequence[Path]) -> Tuple[float, float]:
    """
    Return the start delay and the lap time of the trajectory the files describe.

    :param param_files: ``trajectory_node`` parameter files, later ones overriding.
    :returns: ``(start_delay, lap_time)`` in seconds.
    :raises DemoError: on a bad file or parameter.
    """
    from diffdrive_ros.params.trajectory import make_trajectory, TRAJECTORY_PARAMS

    values: Dict[str, Any] = {}
    try:
        for f in param_files:
            values.update(load_params_file(str(f), 'trajectory_node'))
        traj = make_trajectory(resolve(TRAJECTORY_PARAMS, values))
    except ParameterError as err:
        raise DemoError('config', str(err)) from err
    return float(traj.start_time), float(traj.lap_time)


def executable(name: str) -> Path:
    """
    Return the installed console script ``name`` next to the running Python.

    :param name: e.g. ``base_node``.
    :raises DemoError: if it is not installed.
    """
    path = Path(sys.executable).parent / name
    if not path.is_file() or not os.access(path, os.X_OK):
        raise DemoError('config', f'executable {path} not found (is the package installed? '
                        'run make demo, which builds the environment)')
    return path


def _claim_domain_or_fail() -> Tuple[int, IO[str]]:
    try:
        return claim_domain()
    except RuntimeError as err:
        raise DemoError('config', str(err)) from err


def ros_environment() -> Tuple[Dict[str, str], Optional[IO[str]]]:
    """
    Return the children's environment: DDS on this machine, a domain of this run's own.

    ``ROS_DOMAIN_ID`` is taken from the environment when set, else a free one is claimed.

    :returns: the environment and the domain lock handle (keep it open while running).
    """
    env = dict(os.environ)
    pin_to_this_machine(env)
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    if sys.prefix not in env['AMENT_PREFIX_PATH'].split(os.pathsep):
        env['AMENT_PREFIX_PATH'] = sys.prefix + os.pathsep + env['AMENT_PREFIX_PATH']
    lock = None
    if not env.get('ROS_DOMAIN_ID', '').strip():
        domain, lock = _claim_domain_or_fail()
        env['ROS_DOMAIN_ID'] = str(domain)
    return env, lock


# --------------------------------------------------------------------------- processes

@dataclass
class Child:
    """
    A child process and its log.

    :param name: what the messages call it.
    :param proc: the process.
    :param log: its stdout and stderr.
    """

    name: str
    proc: subprocess.Popen
    log: Path

    def tail(self, lines: int = 6) -> str:
        """Return the last lines of the child's log, indented."""
        try:
            text = self.log.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        return '\n'.join('    ' + line for line in text[-lines:])


def start(name: str, argv: List[str], env: Dict[str, str], log_dir: Path) -> Child:
    """
    Start a child in its own session, its output going to ``log_dir/<name>.log``.

    In its own session a terminal Ctrl-C reaches only the demo, which then stops the children
    in order.

    :param name: the child's name.
    :param argv: the command.
    :param env: its environment.
    :param log_dir: where the log goes.
    :returns: the child.
    """
    log = log_dir / f'{name}.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    return Child(name, proc, log)


def stop(child: Child, timeout: float = STOP_TIMEOUT) -> Optional[int]:
    """
    Stop a child: SIGINT, wait; then SIGTERM, wait; SIGKILL as the last resort.

    :param child: the child.
    :param timeout: how long each signal is given.
    :returns: the exit code (negative: killed by that signal).
    """
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if child.proc.poll() is not None:
            break
        try:
            child.proc.send_signal(sig)
        except ProcessLookupError:
            break
        try:
            child.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            continue
    return child.proc.poll()


# --------------------------------------------------------------------------- monitor

class Monitor:
    """
    A small rclpy node in the demo process: counts messages, sees who subscribes.

    :param domain_env: the environment with the run's ROS settings (applied to this process
        before rclpy starts).
    :param namespace: where the watched topics are (``/robot3`` in a fleet).
    """

    def __init__(self, domain_env: Dict[str, str], namespace: Optional[str] = None) -> None:
        """Start rclpy on a private context and subscribe to odom and cmd_vel."""
        for key in ('FASTDDS_BUILTIN_TRANSPORTS', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                    'ROS_DOMAIN_ID', 'AMENT_PREFIX_PATH'):
            os.environ[key] = domain_env[key]
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('demo_monitor', context=self.context,
                                      namespace=namespace)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.counts = {'odom': 0, 'cmd_vel': 0, 'reference_pose': 0}
        self.reference_moving = False
        self._first_reference: Optional[Tuple[float, ...]] = None
        self.node.create_subscription(Odometry, 'odom', lambda _m: self._count('odom'), 10)
        self.node.create_subscription(Twist, 'cmd_vel', lambda _m: self._count('cmd_vel'), 10)
        self.node.create_subscription(PoseStamped, 'reference_pose', self._on_reference, 10)

    def _count(self, topic: str) -> None:
        self.counts[topic] += 1

    def _on_reference(self, msg: Any) -> None:
        """Note when the reference leaves its first pose: the lap has started."""
        self._count('reference_pose')
        p, q = msg.pose.position, msg.pose.orientation
        pose = (p.x, p.y, q.z, q.w)
        if self._first_reference is None:
            self._first_reference = pose
        elif max(abs(a - b) for a, b in zip(pose, self._first_reference)) > 1e-9:
            self.reference_moving = True

    def spin(self, seconds: float) -> None:
        """Handle callbacks for about ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def subscribers(self, topic: str) -> int:
        """Return how many subscriptions other than the monitor's the topic has."""
        own = 1 if topic in self.counts else 0  # the monitor subscribes to these
        return self.node.count_subscribers(topic) - own

    def close(self) -> None:
        """Shut rclpy down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


# --------------------------------------------------------------------------- the run

class Run:
    """
    One demo run: children, progress output, failure checks.

    :param out: the output directory.
    :param stream: where progress goes.
    """

    def __init__(self, out: Path, stream: TextIO) -> None:
        """Prepare an empty run."""
        self.out = out
        self.stream = stream
        self.children: List[Child] = []
        self.step = STEPS[0]
        self.monitor: Optional[Monitor] = None
        self.lock: Optional[IO[str]] = None
        self.code = 0
        self._t0 = time.monotonic()

    def __enter__(self) -> 'Run':
        """Start the steps; leaving the block always stops the children."""
        return self

    def __exit__(self, kind: Any, err: Any, trace: Any) -> bool:
        """
        Stop everything; a failed step becomes one line and code 1, Ctrl-C code 130.

        :returns: True when the exception was handled here (its code is in :attr:`code`).
        """
        try:
            if isinstance(err, DemoError):
                self.stream.flush()
                print(f'demo: step "{err.step}" failed: {err}', file=sys.stderr)
                child = next((c for c in self.children if c.log == err.log), None)
                if child is not None and child.tail():
                    print(f'  last lines of {child.log}:\n{child.tail()}', file=sys.stderr)
                self.code = 1
                return True
            if isinstance(err, KeyboardInterrupt):
                print(f'\ndemo: interrupted during step "{self.step}"; stopping',
                      file=sys.stderr)
                self.code = 130
                return True
            return False
        finally:
            self.stop_all()
            if self.monitor is not None:
                self.monitor.close()
            if self.lock is not None:
                self.lock.close()

    def say(self, text: str) -> None:
        """Print one progress line, with the elapsed time."""
        self.stream.write(f'[demo {time.monotonic() - self._t0:5.1f} s] {text}\n')
        self.stream.flush()

    def begin(self, step: str, text: str) -> None:
        """Enter a step and say so."""
        self.step = step
        number = STEPS.index(step) + 1
        self.say(f'{number}/{len(STEPS)} {text}')

    def check(self) -> None:
        """
        Fail if any child has exited.

        :raises DemoError: naming the step and the process.
        """
        for child in self.children:
            code = child.proc.poll()
            if code is not None:
                raise DemoError(self.step, f'{child.name} exited with code {code}', child.log)

    def wait_for(self, what: str, predicate: Any, timeout: float = READY_TIMEOUT) -> None:
        """
        Spin the monitor until ``predicate()`` holds, checking the children meanwhile.

        :param what: what is awaited, for the error.
        :param predicate: a callable.
        :param timeout: hang guard, s.
        :raises DemoError: on a dead child or a timeout.
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            self.check()
            if time.monotonic() > deadline:
                log = self.children[-1].log if self.children else None
                raise DemoError(self.step, f'timed out after {timeout:.0f} s waiting for {what}',
                                log)
            self.monitor.spin(0.1)

    def stop_all(self) -> Dict[str, Optional[int]]:
        """Stop the children, the recorder first so the bag ends where the run does."""
        codes = {}
        order = sorted(self.children, key=lambda c: c.name != 'record')
        for child in order:
            codes[child.name] = stop(child)
        return codes


def _clear_previous(out: Path) -> Tuple[Path, Path]:
    """Remove the previous run's bag, figures and logs; return the bag and log paths."""
    bag = out / 'bag'
    logs = out / 'logs'
    for path in (bag, logs):
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    for name in ('trajectory.png', 'tracking.png'):
        (out / name).unlink(missing_ok=True)
    for stale in out.glob('.bag*'):  # a temporary bag left by an interrupted recorder
        shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink()
    logs.mkdir(parents=True)
    return bag, logs


def _format_table(rows: Sequence[Tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return '\n'.join(f'  {k:<{width}}  {v}' for k, v in rows)


def results_table(series: Any, files: Sequence[Path] = ()) -> Tuple[str, Dict[str, float]]:
    """
    Build the printed summary and its numbers.

    :param series: the bag's arrays (:class:`diffdrive_ros.tools.plot.Series`), its primary
        track being the one the feedback closes on.
    :param files: the files written, listed last.
    :returns: the table text and a dict of the figures in SI units.
    """
    from diffdrive_ros.tools import plot

    m = plot.metrics(series)
    if m is None:
        raise DemoError('figures', f'the bag {series.source} has no reference_path, '
                        'so there are no tracking errors to report')
    figures = {
        'duration': m.duration,
        'rms_cross_track': m.rms_cross_track,
        'max_cross_track': m.max_cross_track,
        'final_position_error': m.final_position_error,
        'final_heading_error': m.final_heading_error,
        'cmd_vel': float(series.counts.get('cmd_vel', 0)),
        'odom': float(series.counts.get('odom', 0)),
    }
    label = ('the true pose of the body' if series.odom_topic == 'ground_truth'
             else 'the odometry pose')
    rows = [
        ('duration', f'{m.duration:.2f} s of tracking (the bag: {series.odom.t[-1]:.2f} s)'),
        ('tracked pose', f'/{series.odom_topic}, {label} (the feedback input)'),
        ('cross-track RMS', f'{m.rms_cross_track:.4f} m'),
        ('cross-track max', f'{m.max_cross_track:.4f} m'),
        ('final pose error', f'{m.final_position_error:.4f} m, '
                             f'{math.degrees(m.final_heading_error):+.2f} deg '
                             f'(against {m.final_reference})'),
    ]
    for name, track in series.others.items():
        other = plot.metrics(series, track)
        if other is not None:
            rows.append((f'/{name} vs reference',
                         f'cross-track RMS {other.rms_cross_track:.4f} m, '
                         f'max {other.max_cross_track:.4f} m'))
            figures[f'{name}_rms_cross_track'] = other.rms_cross_track
    rows += [('cmd_vel messages', str(series.counts.get('cmd_vel', 0))),
             ('odom messages', str(series.counts.get('odom', 0)))]
    rows += [('written' if i == 0 else '', str(f)) for i, f in enumerate(files)]
    return _format_table(rows), figures


def run(args: argparse.Namespace, stream: TextIO = sys.stdout) -> int:
    """
    Run the demo.

    :param args: the parsed command line.
    :param stream: where progress and the table go.
    :returns: the exit code.
    """
    out = Path(args.out)
    r = Run(out, stream)
    with r:
        r.begin('config', f'configuration and output directory {out}')
        config_dir = find_config('demo.yaml').parent if args.config is None else None
        demo_yaml = Path(args.config) if args.config else config_dir / 'demo.yaml'
        if not demo_yaml.is_file():
            raise DemoError('config', f'config file {demo_yaml} not found')
        base_files = [find_config('base.yaml'), demo_yaml]
        traj_files = [find_config('figure_eight.yaml'), demo_yaml]
        start_delay, lap = lap_time(traj_files)
        duration = args.duration if args.duration is not None else lap
        exe = {n: str(executable(n)) for n in ('base_node', 'trajectory_node', 'record')}
        env, r.lock = ros_environment()
        out.mkdir(parents=True, exist_ok=True)
        bag, logs = _clear_previous(out)
        r.say(f'  config {demo_yaml}, ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, '
              f'recording {duration:.1f} s of tracking, feedback from /{args.feedback_from}')
        r.monitor = Monitor(env)

        def params(files: Sequence[Path]) -> List[str]:
            argv = ['--ros-args']
            for f in files:
                argv += ['--params-file', str(f)]
            return argv

        r.begin('start base_node', 'starting base_node')
        r.children.append(start('base_node', [exe['base_node'], *params(base_files)], env, logs))
        r.wait_for('the first odom message from base_node', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'starting record into {bag}')
        r.children.append(start('record', [exe['record'], '-o', str(bag), *TOPICS], env, logs))
        r.wait_for('record to subscribe to odom and cmd_vel',
                   lambda: r.monitor.subscribers('odom') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start trajectory_node', 'starting trajectory_node')
        traj_argv = [exe['trajectory_node'], *params(traj_files)]
        if args.feedback_from != 'odom':
            traj_argv += ['-r', f'odom:={args.feedback_from}']
        r.children.append(start('trajectory_node', traj_argv, env, logs))
        r.wait_for('the first cmd_vel from trajectory_node',
                   lambda: r.monitor.counts['cmd_vel'] > 0)

        r.begin('record', f'recording {duration:.1f} s from the start of the reference')
        r.say(f'  waiting for the reference to leave its start (start_delay {start_delay:g} s)')
        r.wait_for('the reference to start (reference_pose to change)',
                   lambda: r.monitor.reference_moving, timeout=start_delay + READY_TIMEOUT)
        t_start = time.monotonic()
        counts0 = dict(r.monitor.counts)
        last = -PROGRESS_EVERY
        tty = stream.isatty()
        while True:
            r.check()
            elapsed = time.monotonic() - t_start
            if elapsed >= duration:
                break
            if tty or elapsed - last >= PROGRESS_EVERY:
                last = elapsed
                line = (f'  recording {elapsed:5.1f} / {duration:.1f} s   '
                        f'cmd_vel {r.monitor.counts["cmd_vel"] - counts0["cmd_vel"]:5d}   '
                        f'odom {r.monitor.counts["odom"] - counts0["odom"]:5d}')
                stream.write(('\r' + line) if tty else (line + '\n'))
                stream.flush()
            r.monitor.spin(min(0.2, max(duration - elapsed, 0.0)))
        if tty:
            stream.write('\n')

        r.begin('stop', 'stopping record, trajectory_node and base_node')
        codes = r.stop_all()
        if codes.get('record') != 0:
            child = next(c for c in r.children if c.name == 'record')
            raise DemoError('stop', f'record exited with code {codes.get("record")} '
                            '(the bag may not be complete)', child.log)
        r.say('  exit codes: ' + ', '.join(f'{k} {v}' for k, v in codes.items()))

        r.begin('figures', f'drawing {out / "trajectory.png"} and {out / "tracking.png"}')
        from diffdrive_ros.tools import plot
        try:
            series = plot.load(str(bag), args.feedback_from)
        except plot.PlotError as err:
            raise DemoError('figures', str(err)) from err
        plot.write_figures(series, out)
        table, _ = results_table(series, [bag, out / 'trajectory.png', out / 'tracking.png'])
        stream.write(f'\ndemo results\n{table}\n')
        stream.flush()
    return r.code


def _interrupt(signum: int, frame: Any) -> None:
    """Treat SIGTERM like Ctrl-C, so the children are stopped in order."""
    raise KeyboardInterrupt


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run ``demo [--out DIR] [--duration S] [--config YAML] [--feedback-from TOPIC]``.

    :param argv: the arguments (default ``sys.argv[1:]``).
    :returns: the exit code: 0, 1 when a step failed, 2 on bad arguments.
    """
    parser = argparse.ArgumentParser(
        prog='demo', description='Run base_node + trajectory_node, record one lap, plot it.')
    parser.add_argument('--out', default='out/demo', help='output directory (default out/demo)')
    parser.add_argument('--duration', type=float, default=None,
                        help='seconds to record (default: one lap of the configured trajectory)')
    parser.add_argument('--config', default=None,
                        help='override file for both nodes (default: the shipped demo.yaml)')
    parser.add_argument('--feedback-from', default='ground_truth',
                        choices=('ground_truth', 'odom'),
                        help='the pose topic the tracking feedback closes on')
    parser.add_argument('--fleet', type=int, nargs='?', const=12, default=None, metavar='N',
                        help='the fleet demo instead: N robots (default 12) each tracking a '
                        'circle, in fleet_node + one controllers process + record')
    args = parser.parse_args(argv)
    if args.fleet is not None and not 1 <= args.fleet <= 200:
        parser.error(f'--fleet must be 1 to 200 robots, got {args.fleet}')
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        parser.error(f'--duration must be a positive number of seconds, got {args.duration}')
    signal.signal(signal.SIGTERM, _interrupt)
    if args.fleet is not None:
        from diffdrive_ros.tools.fleet_demo import run_fleet

        return run_fleet(args)
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
