"""
``demo --fleet N`` (``make demo-fleet``): N robots, each tracking its own circle, in 3 processes.

The processes are ``fleet_node`` (every base, one vectorised step per tick), one controllers
process (:mod:`diffdrive_ros.nodes.trajectory_group`: one ``trajectory_node`` per robot
namespace, all in one executor) and ``record``, supervised by :mod:`.procs`. The robots stand
where ``fleet_node`` puts robots listed without ``initial_poses``: the automatic layout of
:func:`diffdrive_ros.params.fleet.fleet_layout`, here :data:`SPACING` apart, the one rule the
node, ``launch/fleet.launch.py`` and this demo share. Robot k tracks a circle of radius
:data:`RADIUS` at 0.4 rad/s, counter-clockwise, that passes :data:`START_OFFSET` m above its
start pose: it starts outside its circle, facing along it (+x, yaw 0), so each loop visibly
closes, with feedback on its own ``odom``. Each ``<name>/odom`` frame coincides with the world
frame the layout is in. The output directory gets the bag, ``fleet.png`` (every reference and
every path in one picture) and the logs; the table lists each robot's cross-track error.
"""

import argparse
import math
from pathlib import Path
import sys
from typing import Any, Dict, List, TextIO

from diffdrive_ros.params.fleet import fleet_layout
from diffdrive_ros.tools.procs import (clear_outputs, executable, Monitor, READY_TIMEOUT,
                                       ros_environment, StepError, Supervisor)
import numpy as np
import yaml

STEPS = ('config', 'start fleet_node', 'start record', 'start controllers', 'record', 'stop',
         'figures')
#: The demo's ``layout_spacing``, m: wide enough for a circle per robot.
SPACING = 1.5
RADIUS = 0.5
ANGULAR_RATE = 0.4
START_OFFSET = 0.15
START_DELAY = 1.0


def names(count: int) -> List[str]:
    """Return the robot names ``robot1`` .. ``robotN``."""
    return [f'robot{k}' for k in range(1, count + 1)]


def start_poses(count: int) -> np.ndarray:
    """Return the ``(N, 3)`` start poses: fleet_node's automatic layout, :data:`SPACING` apart."""
    _, poses = fleet_layout({'robots': names(count), 'initial_poses': [],
                             'layout_spacing': SPACING})
    return poses


def controller_parameters(k: int, pose: Any) -> Dict[str, Any]:
    """
    Return the trajectory_node parameters of robot k (0-based) starting at ``pose``.

    The circle's lowest point is :data:`START_OFFSET` above the start, where a ccw circle's
    tangent points along +x, the robot's heading (the layout's yaw is 0).
    """
    x, y = float(pose[0]), float(pose[1])
    return {'trajectory': 'circle', 'mode': 'feedback', 'frame_id': f'robot{k + 1}/odom',
            'base_frame_id': f'robot{k + 1}/base_link', 'start_delay': START_DELAY,
            'circle.centre': [x, y + START_OFFSET + RADIUS], 'circle.radius': RADIUS,
            'circle.angular_rate': ANGULAR_RATE, 'circle.direction': 'ccw',
            'circle.start_angle': -math.pi / 2.0}


def fleet_parameters_file(path: Path, count: int) -> Path:
    """Write the fleet_node parameter file of the demo: the robots, no ``initial_poses``."""
    path.write_text(yaml.safe_dump({'fleet_node': {'ros__parameters': {
        'robots': names(count), 'layout_spacing': SPACING, 'publish_rate': 50.0,
        'cmd_vel_type': 'twist'}}}, sort_keys=False))
    return path


def controllers_parameters_file(path: Path, count: int) -> Path:
    """Write the controllers' parameter file: one ``/<robot>/trajectory_node`` section each."""
    sections = {f'/{name}/trajectory_node': {'ros__parameters': controller_parameters(k, pose)}
                for k, (name, pose) in enumerate(zip(names(count), start_poses(count)))}
    path.write_text(yaml.safe_dump(sections, sort_keys=False))
    return path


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
            raise StepError('figures', str(err)) from err
    return out


#: Distinct colours for the robots' paths: matplotlib's qualitative tab10 with navy for its
#: grey (the references are grey), then black and gold.
ROBOT_COLORS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red', 'tab:purple', 'tab:brown',
                'tab:pink', 'navy', 'tab:olive', 'tab:cyan', 'black', 'gold')
#: The references' colour.
REFERENCE_COLOR = '0.6'
#: The robots the legend names: those whose look (:func:`robot_style`) is their own.
LEGEND_ROBOTS = 48


def robot_style(i: int) -> tuple:
    """Return robot i's (0-based) colour and line style: distinct for the first 48."""
    from diffdrive_ros.tools import plot

    return plot.robot_style(i, ROBOT_COLORS)


def figure(series: Dict[str, Any]) -> Any:
    """
    Build the picture of every reference (dashed grey) and every odometry path (not saved).

    Each robot has a colour of its own (:func:`robot_style`); the legend is outside the axes,
    at their right, so it covers no path; the figure is as wide as the paths' extent and the
    legend's columns (24 robots each, the first :data:`LEGEND_ROBOTS` named) need, so that
    nothing is cut off.

    :param series: robot name -> its :class:`diffdrive_ros.tools.plot.Series`.
    :returns: the matplotlib figure.
    """
    from diffdrive_ros.tools import plot

    plt = plot.pyplot()
    named = min(len(series), LEGEND_ROBOTS)
    ncol = 1 + (named - 1) // 24
    # The axes as wide as the paths' extent at a height of 6.8 in, and the legend beside them.
    points = np.concatenate([s.odom.pose[:, :2] for s in series.values()]
                            + [s.path[:, :2] for s in series.values() if s.path is not None])
    span = np.ptp(points, axis=0) + 0.5
    wide = float(np.clip(6.8 * span[0] / span[1], 3.0, 11.0))
    fig, ax = plt.subplots(figsize=(wide + 1.2 + 1.3 * ncol, 8.0), layout='constrained')
    for i, (name, s) in enumerate(series.items()):
        color, style = robot_style(i)
        if s.path is not None:
            ax.plot(s.path[:, 0], s.path[:, 1], '--', color=REFERENCE_COLOR, lw=0.8, zorder=1)
        ax.plot(s.odom.pose[:, 0], s.odom.pose[:, 1], ls=style, color=color, lw=1.6, zorder=2,
                label=name if i < named else '_')
        ax.plot(s.odom.pose[0, 0], s.odom.pose[0, 1], 'o', color=color, ms=5, zorder=3)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    robots = '1 robot' if len(series) == 1 else f'{len(series)} robots'
    ax.set_title(f'{robots}, one fleet_node: odometry (in colour) and references (dashed grey)')
    ax.grid(True, alpha=0.3)
    fig.legend(fontsize=9, ncol=ncol, loc='outside right upper', framealpha=0.8,
               title=None if named == len(series) else f'the first {named}')
    return fig


def draw(series: Dict[str, Any], path: Path) -> Path:
    """Draw :func:`figure` into ``path``."""
    from diffdrive_ros.tools import plot

    fig = figure(series)
    fig.savefig(path, dpi=110)
    plot.pyplot().close(fig)
    return path


def run_fleet(args: argparse.Namespace, stream: TextIO = sys.stdout) -> int:
    """
    Run the fleet demo.

    :param args: the parsed command line (``out``, ``fleet``, ``duration``).
    :param stream: where progress and the table go.
    :returns: the exit code: 0, or 1 when a step failed (a process included).
    """
    from diffdrive_ros.tools import plot

    count = args.fleet
    out = Path(args.out)
    r = Supervisor(STEPS, stream)
    with r:
        r.begin('config', f'{count} robots; output directory {out}')
        lap = 2.0 * math.pi / ANGULAR_RATE
        duration = args.duration if args.duration is not None else lap + START_DELAY
        exe = {n: str(executable(n)) for n in ('fleet_node', 'record')}
        env, r.lock = ros_environment()
        bag, logs = clear_outputs(out, ('fleet.png',))
        params = fleet_parameters_file(logs / 'fleet.yaml', count)
        controllers = controllers_parameters_file(logs / 'controllers.yaml', count)
        r.say(f'  ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, recording {duration:.1f} s')
        r.monitor = Monitor(env, namespace=f'/{names(count)[-1]}')

        r.begin('start fleet_node', f'starting fleet_node with {count} robots')
        r.start('fleet_node', [exe['fleet_node'], '--ros-args', '--params-file', str(params)],
                env, logs)
        r.wait_for('the first odom of the last robot', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'starting record into {bag}')
        topics = [f'/{n}/{t}' for n in names(count)
                  for t in ('odom', 'cmd_vel', 'reference_path')]
        r.start('record', [exe['record'], '-o', str(bag), *topics], env, logs)
        r.wait_for('record to subscribe to the last robot',
                   lambda: r.monitor.subscribers('odom') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start controllers', f'starting {count} controllers in one process')
        r.start('controllers', [sys.executable, '-m', 'diffdrive_ros.nodes.trajectory_group',
                                *names(count), '--ros-args', '--params-file', str(controllers)],
                env, logs)
        r.wait_for('cmd_vel of the last robot', lambda: r.monitor.counts['cmd_vel'] > 0,
                   timeout=READY_TIMEOUT + count)

        r.begin('record', f'recording {duration:.1f} s')
        r.run_for(duration)

        r.begin('stop', 'stopping record, fleet_node and the controllers')
        r.stop_checked()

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
