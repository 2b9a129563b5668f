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
it stops the others and exits 1, naming the step and the process. A child that does not exit
with 0 when stopped also fails the run (code 1). Every child gets the DDS pinning environment
(shared memory only, localhost discovery, this run's ``ROS_DOMAIN_ID``). The supervision is
:mod:`diffdrive_ros.tools.procs`, which ``demo --fleet`` (:mod:`.fleet_demo`) shares.
"""

import argparse
import math
import os
from pathlib import Path
import signal
import sys
from typing import Any, Dict, List, Optional, Sequence, TextIO, Tuple

import diffdrive_ros
from diffdrive_ros.params.files import load_params_file
from diffdrive_ros.params.spec import ParameterError, resolve
from diffdrive_ros.tools.procs import (clear_outputs, executable, Monitor, READY_TIMEOUT,
                                       ros_environment, StepError, Supervisor)

#: Topics recorded (those a process does not publish are simply absent from the bag).
TOPICS = ('cmd_vel', 'odom', 'ground_truth', 'joint_states', 'reference_path', 'reference_pose',
          'tracking_error')
STEPS = ('config', 'start base_node', 'start record', 'start trajectory_node', 'record',
         'stop', 'figures')
FIGURES = ('trajectory.png', 'tracking.png')
PROGRESS_EVERY = 5.0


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
    :raises StepError: if no config directory holds it.
    """
    for d in _config_dirs():
        if (d / name).is_file():
            return d / name
    raise StepError('config', f'config file {name} not found in '
                    + ', '.join(str(d) for d in _config_dirs()))


def lap_time(param_files: Sequence[Path]) -> Tuple[float, float]:
    """
    Return the start delay and the lap time of the trajectory the files describe.

    :param param_files: ``trajectory_node`` parameter files, later ones overriding.
    :returns: ``(start_delay, lap_time)`` in seconds.
    :raises StepError: on a bad file or parameter.
    """
    from diffdrive_ros.params.trajectory import make_trajectory, TRAJECTORY_PARAMS

    values: Dict[str, Any] = {}
    try:
        for f in param_files:
            values.update(load_params_file(str(f), 'trajectory_node'))
        traj = make_trajectory(resolve(TRAJECTORY_PARAMS, values))
    except ParameterError as err:
        raise StepError('config', str(err)) from err
    return float(traj.start_time), float(traj.lap_time)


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
        raise StepError('figures', f'the bag {series.source} has no reference_path, '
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
    r = Supervisor(STEPS, stream)
    with r:
        r.begin('config', f'configuration and output directory {out}')
        config_dir = find_config('demo.yaml').parent if args.config is None else None
        demo_yaml = Path(args.config) if args.config else config_dir / 'demo.yaml'
        if not demo_yaml.is_file():
            raise StepError('config', f'config file {demo_yaml} not found')
        base_files = [find_config('base.yaml'), demo_yaml]
        traj_files = [find_config('figure_eight.yaml'), demo_yaml]
        start_delay, lap = lap_time(traj_files)
        duration = args.duration if args.duration is not None else lap
        exe = {n: str(executable(n)) for n in ('base_node', 'trajectory_node', 'record')}
        env, r.lock = ros_environment()
        bag, logs = clear_outputs(out, FIGURES)
        r.say(f'  config {demo_yaml}, ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, '
              f'recording {duration:.1f} s of tracking, feedback from /{args.feedback_from}')
        r.monitor = Monitor(env)

        def params(files: Sequence[Path]) -> List[str]:
            argv = ['--ros-args']
            for f in files:
                argv += ['--params-file', str(f)]
            return argv

        r.begin('start base_node', 'starting base_node')
        r.start('base_node', [exe['base_node'], *params(base_files)], env, logs)
        r.wait_for('the first odom message from base_node', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'starting record into {bag}')
        r.start('record', [exe['record'], '-o', str(bag), *TOPICS], env, logs)
        r.wait_for('record to subscribe to odom and cmd_vel',
                   lambda: r.monitor.subscribers('odom') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start trajectory_node', 'starting trajectory_node')
        traj_argv = [exe['trajectory_node'], *params(traj_files)]
        if args.feedback_from != 'odom':
            traj_argv += ['-r', f'odom:={args.feedback_from}']
        r.start('trajectory_node', traj_argv, env, logs)
        r.wait_for('the first cmd_vel from trajectory_node',
                   lambda: r.monitor.counts['cmd_vel'] > 0)

        r.begin('record', f'recording {duration:.1f} s from the start of the reference')
        r.say(f'  waiting for the reference to leave its start (start_delay {start_delay:g} s)')
        r.wait_for('the reference to start (reference_pose to change)',
                   lambda: r.monitor.reference_moving, timeout=start_delay + READY_TIMEOUT)
        counts0 = dict(r.monitor.counts)
        tty = stream.isatty()
        last = [-PROGRESS_EVERY]

        def progress(elapsed: float) -> None:
            if tty or elapsed - last[0] >= PROGRESS_EVERY:
                last[0] = elapsed
                line = (f'  recording {elapsed:5.1f} / {duration:.1f} s   '
                        f'cmd_vel {r.monitor.counts["cmd_vel"] - counts0["cmd_vel"]:5d}   '
                        f'odom {r.monitor.counts["odom"] - counts0["odom"]:5d}')
                stream.write(('\r' + line) if tty else (line + '\n'))
                stream.flush()

        r.run_for(duration, progress)
        if tty:
            stream.write('\n')

        r.begin('stop', 'stopping record, base_node and trajectory_node')
        r.stop_checked()

        r.begin('figures', f'drawing {out / "trajectory.png"} and {out / "tracking.png"}')
        from diffdrive_ros.tools import plot
        try:
            series = plot.load(str(bag), args.feedback_from)
        except plot.PlotError as err:
            raise StepError('figures', str(err)) from err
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
    parser.add_argument('--world', type=int, nargs='?', const=8, default=None, metavar='N',
                        help='the world demo instead: N robots (default 8) wandering in the '
                        'warehouse map, in fleet_node + wander_node + record; draws world.png')
    parser.add_argument('--map', default=None,
                        help="the world demo's map YAML (default: the shipped warehouse)")
    parser.add_argument('--learn', action='store_true',
                        help='the learning demo instead: train a policy with numpy in the room '
                        'and the warehouse, then drive fleet_node with it through policy_node')
    parser.add_argument('--quick', action='store_true',
                        help='with --learn: every stage short (a test run)')
    args = parser.parse_args(argv)
    if args.world is not None and not 1 <= args.world <= 100:
        parser.error(f'--world must be 1 to 100 robots, got {args.world}')
    if args.world is not None and args.fleet is not None:
        parser.error('--world and --fleet are two demos: choose one')
    if args.fleet is not None and not 1 <= args.fleet <= 200:
        parser.error(f'--fleet must be 1 to 200 robots, got {args.fleet}')
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        parser.error(f'--duration must be a positive number of seconds, got {args.duration}')
    if args.learn and (args.world is not None or args.fleet is not None):
        parser.error('--learn, --world and --fleet are three demos: choose one')
    signal.signal(signal.SIGTERM, _interrupt)
    if args.learn:
        from diffdrive_ros.tools.learn_demo import run_learn

        return run_learn(args)
    if args.fleet is not None:
        from diffdrive_ros.tools.fleet_demo import run_fleet

        return run_fleet(args)
    if args.world is not None:
        from diffdrive_ros.tools.world_demo import run_world

        return run_world(args)
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
