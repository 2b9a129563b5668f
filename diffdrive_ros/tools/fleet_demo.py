"""
``demo --fleet N`` (``make demo-fleet``): N robots, each tracking its own circle, in 3 processes.

The processes are ``fleet_node`` (every base, one vectorised step per tick), one controllers
process hosting N :class:`~diffdrive_ros.nodes.trajectory_node.TrajectoryNode` instances (one
per robot namespace) in one executor, and ``record``. Robot k of N (from 0) tracks a circle
about the origin of radius ``0.5 + 0.15 k`` m at 0.4 rad/s, counter-clockwise, starting at the
polar angle ``2 pi k / N`` (so the fleet fans out like spokes), with feedback on its own
``odom``; it starts 0.15 m outside its circle, facing along it, so each loop visibly closes.
All robots share one world frame: ``initial_poses`` are in it and each ``<name>/odom`` frame
coincides with it. The output directory gets the bag, ``fleet.png`` (every reference and every
path in one picture) and the logs; the table lists each robot's cross-track error.
"""

import argparse
import math
from pathlib import Path
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO, Tuple

from diffdrive_ros.tools.demo import (_clear_previous, DemoError, executable, Monitor,
                                      READY_TIMEOUT, ros_environment, Run, start)

RADIUS0 = 0.5
SPACING = 0.15
ANGULAR_RATE = 0.4
START_OFFSET = 0.15
START_DELAY = 1.0


def names(count: int) -> List[str]:
    """Return the robot names ``robot1`` .. ``robotN``."""
    return [f'robot{k}' for k in range(1, count + 1)]


def circle(k: int, count: int) -> Tuple[float, float]:
    """Return robot k's circle: ``(radius, start angle)``."""
    return RADIUS0 + SPACING * k, 2.0 * math.pi * k / count


def initial_poses(count: int) -> List[float]:
    """Return the flat ``initial_poses``: each robot outside its circle, facing along it."""
    poses: List[float] = []
    for k in range(count):
        radius, angle = circle(k, count)
        r = radius + START_OFFSET
        poses += [r * math.cos(angle), r * math.sin(angle),
                  math.remainder(angle + math.pi / 2.0, 2.0 * math.pi)]
    return poses


def controller_parameters(k: int, count: int) -> Dict[str, Any]:
    """Return the trajectory_node parameters of robot k (0-based)."""
    radius, angle = circle(k, count)
    return {'trajectory': 'circle', 'mode': 'feedback', 'frame_id': f'robot{k + 1}/odom',
            'base_frame_id': f'robot{k + 1}/base_link', 'start_delay': START_DELAY,
            'circle.centre': [0.0, 0.0], 'circle.radius': radius,
            'circle.angular_rate': ANGULAR_RATE, 'circle.direction': 'ccw',
            'circle.start_angle': angle}


def fleet_parameters_file(path: Path, count: int) -> Path:
    """Write the fleet_node parameter file of the demo."""
    poses = ', '.join(f'{v:.6f}' for v in initial_poses(count))
    path.write_text('fleet_node:\n  ros__parameters:\n'
                    f'    robots: [{", ".join(names(count))}]\n'
                    f'    initial_poses: [{poses}]\n'
                    '    publish_rate: 50.0\n    cmd_vel_type: twist\n')
    return path


def controllers_main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Host the N controllers in one process and one executor until SIGINT/SIGTERM.

    :param argv: ``--fleet N``.
    :returns: 0 on a clean stop.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from diffdrive_ros.nodes.trajectory_node import TrajectoryNode

    parser = argparse.ArgumentParser(prog='fleet_demo controllers')
    parser.add_argument('--fleet', type=int, required=True)
    args = parser.parse_args(argv)
    rclpy.init()
    executor = SingleThreadedExecutor()
    nodes = []
    try:
        for k, name in enumerate(names(args.fleet)):
            params = [Parameter(n, value=v)
                      for n, v in controller_parameters(k, args.fleet).items()]
            nodes.append(TrajectoryNode(namespace=f'/{name}', parameter_overrides=params))
            executor.add_node(nodes[-1])
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def robot_series(bag: Path, count: int) -> Dict[str, Any]:
    """Return each robot's :class:`diffdrive_ros.tools.plot.Series` from the bag."""
    from diffdrive_ros.bag.reader import BagReader
    from diffdrive_ros.tools import plot

    wanted = ('odom', 'cmd_vel', 'reference_path')
    out: Dict[str, Any] = {}
    with BagReader(bag) as reader:
        messages: Dict[str, list] = {name: [] for name in names(count)}
        topics = [f'/{n}/{t}' for n in names(count) for t in wanted if f'/{n}/{t}' in
                  reader.topics]
        for m in reader.messages(topics):
            _, name, topic = m.topic.split('/', 2)
            messages[name].append((topic, m.type, m.log_time_ns, reader.decode(m)))
    for name, rows in messages.items():
        try:
            out[name] = plot.series_from_messages(rows, source=f'{bag} ({name})')
        except plot.PlotError as err:
            raise DemoError('figures', str(err)) from err
    return out


def draw(series: Dict[str, Any], path: Path) -> Path:
    """Draw every reference (dashed) and every odometry path in one picture."""
    from diffdrive_ros.tools import plot

    plt = plot._pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 8.0))
    colors = plt.get_cmap('viridis')
    for i, (name, s) in enumerate(series.items()):
        color = colors(i / max(1, len(series) - 1))
        if s.path is not None:
            ax.plot(s.path[:, 0], s.path[:, 1], '--', color='0.6', lw=0.8, zorder=1)
        ax.plot(s.odom.pose[:, 0], s.odom.pose[:, 1], '-', color=color, lw=1.6, zorder=2,
                label=name)
        ax.plot(s.odom.pose[0, 0], s.odom.pose[0, 1], 'o', color=color, ms=5, zorder=3)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'{len(series)} robots, one fleet_node: odometry (solid) and references '
                 '(dashed)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc='upper right', framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_fleet(args: argparse.Namespace, stream: TextIO = sys.stdout) -> int:
    """
    Run the fleet demo.

    :param args: the parsed command line (``out``, ``fleet``, ``duration``).
    :param stream: where progress and the table go.
    :returns: the exit code.
    """
    from diffdrive_ros.tools import plot

    count = args.fleet
    out = Path(args.out)
    r = Run(out, stream)
    with r:
        r.begin('config', f'{count} robots; output directory {out}')
        lap = 2.0 * math.pi / ANGULAR_RATE
        duration = args.duration if args.duration is not None else lap + START_DELAY
        exe = {n: str(executable(n)) for n in ('fleet_node', 'record')}
        env, r.lock = ros_environment()
        out.mkdir(parents=True, exist_ok=True)
        bag, logs = _clear_previous(out)
        (out / 'fleet.png').unlink(missing_ok=True)
        params = fleet_parameters_file(logs / 'fleet.yaml', count)
        r.say(f'  ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, recording {duration:.1f} s')
        r.monitor = Monitor(env, namespace=f'/{names(count)[-1]}')

        r.begin('start base_node', f'starting fleet_node with {count} robots')
        r.children.append(start('fleet_node', [exe['fleet_node'], '--ros-args',
                                               '--params-file', str(params)], env, logs))
        r.wait_for('the first odom of the last robot', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'starting record into {bag}')
        topics = [f'/{n}/{t}' for n in names(count)
                  for t in ('odom', 'cmd_vel', 'reference_path')]
        r.children.append(start('record', [exe['record'], '-o', str(bag), *topics], env, logs))
        r.wait_for('record to subscribe to the last robot',
                   lambda: r.monitor.subscribers('odom') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start trajectory_node', f'starting {count} controllers in one process')
        r.children.append(start('controllers', [sys.executable, '-m', __name__, 'controllers',
                                                '--fleet', str(count)], env, logs))
        r.wait_for('cmd_vel of the last robot', lambda: r.monitor.counts['cmd_vel'] > 0,
                   timeout=READY_TIMEOUT + count)

        r.begin('record', f'recording {duration:.1f} s')
        t_start = time.monotonic()
        while time.monotonic() - t_start < duration:
            r.check()
            r.monitor.spin(0.2)

        r.begin('stop', 'stopping record, the controllers and fleet_node')
        codes = r.stop_all()
        if codes.get('record') != 0:
            raise DemoError('stop', f'record exited with code {codes.get("record")}',
                            r.children[1].log)
        r.say('  exit codes: ' + ', '.join(f'{k} {v}' for k, v in codes.items()))

        r.begin('figures', f'drawing {out / "fleet.png"}')
        series = robot_series(bag, count)
        draw(series, out / 'fleet.png')
        rows = []
        for name, s in series.items():
            m = plot.metrics(s)
            text = 'no reference_path' if m is None else (
                f'cross-track RMS {m.rms_cross_track:.3f} m, final {m.final_position_error:.3f}'
                f' m, {len(s.odom.t)} odom')
            rows.append(f'  {name:<8} {text}')
        stream.write('\nfleet demo results (processes: fleet_node, controllers, record)\n'
                     + '\n'.join(rows) + f'\n  written  {bag}, {out / "fleet.png"}\n')
        stream.flush()
    return r.code


if __name__ == '__main__':
    if sys.argv[1:2] == ['controllers']:
        sys.exit(controllers_main(sys.argv[2:]))
    sys.exit(2)
