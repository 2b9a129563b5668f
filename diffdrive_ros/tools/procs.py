"""
Process supervision for the demos: children on local DDS, watched, stopped in order.

What ``demo`` and ``demo --fleet`` (:mod:`.demo`, :mod:`.fleet_demo`) share, and nothing
else: each demo names its own steps and its own children.

- :func:`ros_environment`: the children's environment, DDS pinned to this machine (shared
  memory, localhost discovery) and a ``ROS_DOMAIN_ID`` of the run's own
  (:mod:`.local_dds`);
- :func:`executable` finds an installed console script, :func:`start` starts a child in its
  own session with its output in ``logs/<name>.log``;
- :class:`Monitor`, a small rclpy node in the demo's process, counts the messages that say a
  step is ready;
- :class:`Supervisor` runs the steps: it prints progress, checks every child's ``poll()``
  while it waits (a child that exits fails the step, naming it), and on leaving stops every
  child, the recorder first, each with SIGINT, then SIGTERM, then SIGKILL
  (:func:`stop`). :meth:`Supervisor.stop_all` collects the exit codes; a code other than 0
  fails the ``stop`` step, so a demo never returns 0 while one of its processes failed.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Dict, IO, List, Optional, Sequence, TextIO, Tuple

from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

#: Hang guards for start-up and shutdown, s (never assertions about speed).
READY_TIMEOUT = 60.0
STOP_TIMEOUT = 10.0
#: The child stopped first, so that the bag ends where the run does.
RECORDER = 'record'


class StepError(Exception):
    """A step that failed; the message says what happened."""

    def __init__(self, step: str, message: str, log: Optional[Path] = None) -> None:
        """
        Build the error.

        :param step: the step's name (one of the supervisor's steps).
        :param message: what went wrong.
        :param log: the log of the process involved, if any.
        """
        super().__init__(message)
        self.step = step
        self.log = log


def executable(name: str) -> Path:
    """
    Return the installed console script ``name`` next to the running Python.

    :param name: e.g. ``base_node``.
    :raises StepError: if it is not installed (step ``config``).
    """
    path = Path(sys.executable).parent / name
    if not path.is_file() or not os.access(path, os.X_OK):
        raise StepError('config', f'executable {path} not found (is the package installed? '
                        'run make demo, which builds the environment)')
    return path


def ros_environment() -> Tuple[Dict[str, str], Optional[IO[str]]]:
    """
    Return the children's environment: DDS on this machine, a domain of this run's own.

    ``ROS_DOMAIN_ID`` is taken from the environment when set, else a free one is claimed.

    :returns: the environment and the domain lock handle (keep it open while running).
    :raises StepError: if no domain is free (step ``config``).
    """
    env = dict(os.environ)
    pin_to_this_machine(env)
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    if sys.prefix not in env['AMENT_PREFIX_PATH'].split(os.pathsep):
        env['AMENT_PREFIX_PATH'] = sys.prefix + os.pathsep + env['AMENT_PREFIX_PATH']
    lock = None
    if not env.get('ROS_DOMAIN_ID', '').strip():
        try:
            domain, lock = claim_domain()
        except RuntimeError as err:
            raise StepError('config', str(err)) from err
        env['ROS_DOMAIN_ID'] = str(domain)
    return env, lock


def clear_outputs(out: Path, files: Sequence[str] = ()) -> Tuple[Path, Path]:
    """
    Remove the previous run's bag, logs and ``files``; return the bag and the (new) log paths.

    :param out: the output directory (created if missing).
    :param files: file names in ``out`` a run writes (figures).
    """
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    logs = out / 'logs'
    for path in (bag, logs):
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    for name in files:
        (out / name).unlink(missing_ok=True)
    for stale in out.glob('.bag*'):  # a temporary bag left by an interrupted recorder
        shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink()
    logs.mkdir(parents=True)
    return bag, logs


# --------------------------------------------------------------------------- children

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

class Supervisor:
    """
    One supervised run: its steps, its children, progress output, failure checks.

    Use it as a context manager: leaving the block always stops the children; a
    :class:`StepError` becomes one line on stderr and :attr:`code` 1, Ctrl-C code 130.

    :param steps: the run's step names, in order (progress prints ``k/len(steps)``).
    :param stream: where progress goes.
    :param prog: the program name in progress and error lines.
    """

    def __init__(self, steps: Sequence[str], stream: TextIO, prog: str = 'demo') -> None:
        """Prepare an empty run."""
        self.steps = tuple(steps)
        self.stream = stream
        self.prog = prog
        self.children: List[Child] = []
        self.step = self.steps[0]
        self.monitor: Optional[Monitor] = None
        self.lock: Optional[IO[str]] = None
        self.code = 0
        self._t0 = time.monotonic()

    def __enter__(self) -> 'Supervisor':
        """Start the steps."""
        return self

    def __exit__(self, kind: Any, err: Any, trace: Any) -> bool:
        """
        Stop everything; a failed step becomes one line and code 1, Ctrl-C code 130.

        :returns: True when the exception was handled here (its code is in :attr:`code`).
        """
        try:
            if isinstance(err, StepError):
                self.stream.flush()
                print(f'{self.prog}: step "{err.step}" failed: {err}', file=sys.stderr)
                child = next((c for c in self.children if c.log == err.log), None)
                if child is not None and child.tail():
                    print(f'  last lines of {child.log}:\n{child.tail()}', file=sys.stderr)
                self.code = 1
                return True
            if isinstance(err, KeyboardInterrupt):
                print(f'\n{self.prog}: interrupted during step "{self.step}"; stopping',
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
        self.stream.write(f'[{self.prog} {time.monotonic() - self._t0:5.1f} s] {text}\n')
        self.stream.flush()

    def begin(self, step: str, text: str) -> None:
        """Enter a step and say so."""
        self.step = step
        number = self.steps.index(step) + 1
        self.say(f'{number}/{len(self.steps)} {text}')

    def start(self, name: str, argv: List[str], env: Dict[str, str], log_dir: Path) -> Child:
        """Start a child (:func:`start`) and supervise it from now on."""
        self.children.append(start(name, argv, env, log_dir))
        return self.children[-1]

    def check(self) -> None:
        """
        Fail if any child has exited.

        :raises StepError: naming the step and the process.
        """
        for child in self.children:
            code = child.proc.poll()
            if code is not None:
                raise StepError(self.step, f'{child.name} exited with code {code}', child.log)

    def wait_for(self, what: str, predicate: Callable[[], bool],
                 timeout: float = READY_TIMEOUT) -> None:
        """
        Spin the monitor until ``predicate()`` holds, checking the children meanwhile.

        :param what: what is awaited, for the error.
        :param predicate: a callable.
        :param timeout: hang guard, s.
        :raises StepError: on a dead child or a timeout.
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            self.check()
            if time.monotonic() > deadline:
                log = self.children[-1].log if self.children else None
                raise StepError(self.step, f'timed out after {timeout:.0f} s waiting for {what}',
                                log)
            self.monitor.spin(0.1)

    def run_for(self, seconds: float, progress: Optional[Callable[[float], None]] = None,
                every: float = 0.2) -> None:
        """
        Spin the monitor for ``seconds``, checking the children; call ``progress(elapsed)``.

        :param seconds: how long.
        :param progress: called about every ``every`` seconds with the time elapsed.
        :param every: the spin slice, s.
        :raises StepError: if a child exits meanwhile.
        """
        t_start = time.monotonic()
        while True:
            self.check()
            elapsed = time.monotonic() - t_start
            if elapsed >= seconds:
                return
            if progress is not None:
                progress(elapsed)
            self.monitor.spin(min(every, max(seconds - elapsed, 0.0)))

    def stop_all(self) -> Dict[str, Optional[int]]:
        """Stop the children, the recorder first; return each one's exit code, in that order."""
        codes = {}
        for child in sorted(self.children, key=lambda c: c.name != RECORDER):
            codes[child.name] = stop(child)
        return codes

    def stop_checked(self) -> Dict[str, Optional[int]]:
        """
        Stop the children (:meth:`stop_all`), say their exit codes, and fail on any but 0.

        :returns: the exit codes.
        :raises StepError: naming every process that did not exit with 0, with the first one's
            log (the recorder's note: the bag may not be complete).
        """
        codes = self.stop_all()
        summary = ', '.join(f'{k} {v}' for k, v in codes.items())
        self.say('  exit codes: ' + summary)
        failed = [c for c in self.children if codes.get(c.name) != 0]
        if failed:
            failed.sort(key=lambda c: c.name != RECORDER)
            names = ', '.join(f'{c.name} exited with code {codes[c.name]}' for c in failed)
            note = ' (the bag may not be complete)' if failed[0].name == RECORDER else ''
            raise StepError(self.step, f'{names}{note}', failed[0].log)
        return codes
