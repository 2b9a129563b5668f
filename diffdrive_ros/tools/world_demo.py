"""
``demo --world N`` (``make demo-world``): N robots wander in the warehouse, seen in one picture.

Three processes, supervised by :mod:`.procs` as the other demos are: ``fleet_node`` with the
warehouse map (``maps/warehouse.yaml``: collisions, a 360-beam scan per robot, map -> odom),
one ``wander_node`` driving every robot from its own scan
(:mod:`diffdrive_ros.nodes.wander_node`), and ``record``. The robots start at free poses drawn
with a fixed seed (:func:`start_poses`: in the hall, clear of the racks and each other).

The contact count is the live run's, as ``fleet_node`` logs it (``contacts: k new, N in all``,
at most every 5 s while it runs, and once more as it stops if the count changed since): the
demo stops ``wander_node`` first, lets the robots come to rest (``cmd_vel_timeout``, within
:data:`REST_S`), then stops the others and reads the log's last such line.
(A replay of the recorded commands would not do: wander is a closed loop, and its commands
replayed open loop drift from the live paths and meet other walls.) The output directory gets
the bag, ``world.png``
(:func:`draw`: the map, every robot's true path, its last pose as its disc and its last scan
as points) and the logs; ``make docs-pictures`` copies the picture to ``docs/world_demo.png``.
"""

import argparse
import math
from pathlib import Path
import re
import sys
from typing import Any, Dict, List, Optional, Sequence, TextIO

from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.core.grid import clearance, Grid
from diffdrive_ros.core.world import compose
from diffdrive_ros.tools.procs import (clear_outputs, executable, Monitor, READY_TIMEOUT,
                                       ros_environment, StepError, stop, Supervisor)
from diffdrive_ros.world.mapfile import load_map, MapError
import numpy as np
import yaml

STEPS = ('config', 'start fleet_node', 'start record', 'start wander_node', 'record', 'stop',
         'figure')
#: How long fleet_node runs on after wander_node stops, s: the robots stop at cmd_vel_timeout
#: (0.5 s), and a contact in that time is counted; fleet_node logs the final count as it stops.
REST_S = 1.0
#: The demo's length, s, and robots' seed (start poses and turns).
DURATION = 60.0
SEED = 7
#: The footprint (fleet_node's default) and what the wander node is told of it.
RADIUS = 0.27
WANDER = {'speed': 0.5, 'turn_rate': 1.2, 'stop_distance': 0.6, 'slow_distance': 1.3,
          'avoid_distance': 1.0, 'half_width': 0.4, 'random_turn': 1.0}
#: Start poses: this far from the map and from each other, inside the hall's walls.
START_CLEARANCE = 0.5
START_SPACING = 1.5
_CHUNK = 256  # start-pose draws tested against the map per call
HALL = (0.5, 0.5, 29.5, 19.5)


def default_map() -> Path:
    """Return the shipped warehouse map: the repository's ``maps/``, or the installed share."""
    here = Path(__file__).resolve().parents[2] / 'maps' / 'warehouse.yaml'
    if here.is_file():
        return here
    return Path(sys.prefix) / 'share' / 'diffdrive_ros' / 'maps' / 'warehouse.yaml'


def names(count: int) -> List[str]:
    """Return the robot names ``r1`` .. ``rN``."""
    return [f'r{k}' for k in range(1, count + 1)]


def start_poses(grid: Grid, count: int, seed: int = SEED,
                bounds: Sequence[float] = HALL) -> np.ndarray:
    """
    Draw ``count`` free start poses: uniform in ``bounds``, clear of the map and of each other.

    :param grid: the map.
    :param count: the number of robots.
    :param seed: the draw's seed (the same poses every run).
    :param bounds: ``(x_min, y_min, x_max, y_max)`` to draw in, m.
    :returns: ``(count, 3)`` poses, each body :data:`START_CLEARANCE` from the map and centres
        :data:`START_SPACING` apart.
    :raises ValueError: if the map has no room for that many robots.
    """
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = bounds
    # up to 200 draws per robot, (x, y, yaw) each, in the order one draw at a time takes them
    draws = rng.uniform([x0, y0, -math.pi], [x1, y1, math.pi], size=(200 * count, 3))
    poses: List[List[float]] = []
    for start in range(0, len(draws), _CHUNK):  # the map test for a chunk of draws at once
        chunk = draws[start:start + _CHUNK]
        clear = clearance(grid, chunk[:, :2], RADIUS, reach=START_CLEARANCE) >= START_CLEARANCE
        for x, y, yaw in chunk[clear].tolist():
            if len(poses) < count and all(math.hypot(x - p[0], y - p[1]) >= START_SPACING
                                          for p in poses):
                poses.append([x, y, yaw])
        if len(poses) == count:
            break
    if len(poses) < count:
        raise ValueError(f'found room for {len(poses)} of {count} robots')
    return np.array(poses)


def fleet_parameters_file(path: Path, robots: List[str], poses: np.ndarray,
                          map_file: Path) -> Path:
    """Write the fleet_node parameter file: the robots, their poses and the map."""
    path.write_text(yaml.safe_dump({'fleet_node': {'ros__parameters': {
        'robots': robots, 'initial_poses': [round(float(v), 6) for v in poses.ravel()],
        'map': str(map_file), 'footprint_radius': RADIUS, 'publish_rate': 50.0,
        'cmd_vel_type': 'twist'}}}, sort_keys=False))
    return path


def wander_parameters_file(path: Path, robots: List[str]) -> Path:
    """Write the wander_node parameter file: the same robots, the demo's driving."""
    path.write_text(yaml.safe_dump({'wander_node': {'ros__parameters': {
        'robots': robots, 'seed': SEED, **WANDER}}}, sort_keys=False))
    return path


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def read_run(bag: Path, robots: Sequence[str], truth: str = 'ground_truth') -> Dict[str, Any]:
    """
    Return each robot's true path ``(T, 3)``, its last scan and that scan's pose, from a bag.

    :param bag: a bag with ``/<robot>/<truth>`` (nav_msgs/Odometry) and ``/<robot>/scan``.
    :param robots: the robot names.
    :param truth: the pose topic (``ground_truth`` live, ``odom`` also works: map -> odom is
        the identity when no ``initialpose`` was given).
    :returns: name -> ``{'path', 'scan', 'scan_pose'}`` (``scan`` None if none was recorded).
    :raises StepError: if a robot has no pose in the bag.
    """
    out: Dict[str, Any] = {}
    with BagReader(bag) as reader:
        for name in robots:
            rows = []
            for m in reader.messages([f'/{name}/{truth}']):
                msg = reader.decode(m)
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                rows.append((_stamp(msg), p.x, p.y, 2.0 * math.atan2(q.z, q.w)))
            if not rows:
                raise StepError('figure', f'{bag}: no /{name}/{truth} messages')
            path = np.array(rows)
            scan = scan_pose = None
            topic = f'/{name}/scan'
            if topic in reader.topics and reader.topics[topic].count:
                scan = reader.decode(list(reader.messages([topic]))[-1])
                k = int(np.argmin(np.abs(path[:, 0] - _stamp(scan))))
                scan_pose = path[k, 1:]
            out[name] = {'path': path[:, 1:], 'scan': scan, 'scan_pose': scan_pose}
    return out


def scan_points(scan: Any, pose: np.ndarray, mount: Sequence[float] = (0.0, 0.0, 0.0)
                ) -> np.ndarray:
    """
    Return a LaserScan's returns as ``(M, 2)`` points in ``map``, seen from ``pose``.

    :param scan: the sensor_msgs/LaserScan.
    :param pose: the body's ``[x, y, yaw]`` in ``map`` when it was taken.
    :param mount: the scan frame on the body (``scan.mount``).
    """
    r = np.asarray(scan.ranges, dtype=float)
    a = scan.angle_min + scan.angle_increment * np.arange(r.size)
    hit = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
    sensor = compose(pose, mount)
    local = np.stack([r[hit] * np.cos(a[hit]), r[hit] * np.sin(a[hit]), np.zeros(hit.sum())],
                     axis=-1)
    return compose(np.broadcast_to(sensor, local.shape), local)[:, :2]


#: The robots' colours on the map: matplotlib's qualitative tab10 (no black: the walls are);
#: past ten robots, the colours come round with the next line style (:func:`plot.robot_style`).
ROBOT_COLORS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red', 'tab:purple', 'tab:brown',
                'tab:pink', 'tab:gray', 'tab:olive', 'tab:cyan')
#: The robots' legend's columns.
LEGEND_COLUMNS = 10


def figure(grid: Grid, run: Dict[str, Any], title: str) -> Any:
    """
    Build the picture of the map, every robot's path, its final disc and its last scan.

    The legends, under the axes, name each robot's colour and line style, and what the marks
    are: the start dot, the last pose (disc and heading), the last scan's returns (if any
    robot has one), occupied and unknown cells (if the map has any). They are placed a fixed
    distance under the axes, the marks under the robots, and the margins are measured from
    them, so both are within the figure whatever the number of robots.

    :param grid: the map (occupied black, free white, unknown grey).
    :param run: :func:`read_run`'s result.
    :param title: the picture's title.
    :returns: the matplotlib figure (the caller saves and closes it).
    """
    from diffdrive_ros.tools import plot
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.transforms import ScaledTranslation

    plt = plot.pyplot()
    shade = np.where(grid.values < 0, 0.75, 1.0 - np.clip(grid.values, 0, 100) / 100.0)
    ox, oy, _ = grid.origin
    extent = (ox, ox + grid.width * grid.resolution, oy, oy + grid.height * grid.resolution)
    rows = 1 + (len(run) - 1) // LEGEND_COLUMNS
    fig, ax = plt.subplots(figsize=(11.0, 8.0 + 0.25 * rows))
    ax.imshow(shade, cmap='gray', vmin=0.0, vmax=1.0, origin='lower', extent=extent,
              interpolation='nearest', zorder=0)
    for i, (name, r) in enumerate(run.items()):
        color, style = plot.robot_style(i, ROBOT_COLORS)
        p = r['path']
        ax.plot(p[:, 0], p[:, 1], ls=style, color=color, lw=1.3, zorder=2, label=name)
        ax.plot(p[0, 0], p[0, 1], 'o', color=color, ms=5, zorder=3)
        ax.add_patch(plt.Circle((p[-1, 0], p[-1, 1]), RADIUS, color=color, alpha=0.8,
                                zorder=4))
        ax.plot([p[-1, 0], p[-1, 0] + RADIUS * math.cos(p[-1, 2])],
                [p[-1, 1], p[-1, 1] + RADIUS * math.sin(p[-1, 2])], '-', color='k', lw=1.0,
                zorder=5)
        if r['scan'] is not None:
            pts = scan_points(r['scan'], r['scan_pose'])
            ax.plot(pts[:, 0], pts[:, 1], '.', color=color, ms=3.0, zorder=3)
    ax.set_aspect('equal')
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel('x in map [m]')
    ax.set_ylabel('y in map [m]')
    ax.set_title(title, fontsize=10)
    marks = [Line2D([], [], ls='none', marker='o', ms=5, color='0.3', label='start'),
             Line2D([], [], ls='none', marker='o', ms=13, color='0.3', alpha=0.8,
                    label='last pose (disc, heading)')]
    if any(r['scan'] is not None for r in run.values()):
        marks.append(Line2D([], [], ls='none', marker='.', ms=6, color='0.3',
                            label='last scan (returns)'))
    if np.any(grid.values > 0):
        marks.append(Patch(facecolor='k', label='occupied'))
    if np.any(grid.values < 0):
        marks.append(Patch(facecolor='0.75', edgecolor='0.5', label='unknown'))

    def under(inches: float) -> Any:  # the axes' bottom centre, ``inches`` lower
        return ax.transAxes + ScaledTranslation(0.0, -inches, fig.dpi_scale_trans)

    below = 0.5  # the x tick labels and the x label
    robots = ax.legend(fontsize=9, ncol=min(len(run), LEGEND_COLUMNS), loc='upper center',
                       bbox_to_anchor=(0.5, 0.0), bbox_transform=under(below),
                       framealpha=0.8)
    ax.add_artist(robots)  # a second legend would replace it otherwise
    height = robots.get_window_extent(fig.canvas.get_renderer()).height / fig.dpi
    lower = below + height + 0.08
    legend = ax.legend(handles=marks, fontsize=9, ncol=len(marks), loc='upper center',
                       bbox_to_anchor=(0.5, 0.0), bbox_transform=under(lower),
                       framealpha=0.8)
    # The margins in inches: the title above, the tick labels and label at the left, and the
    # two legends under the axes (the equal aspect then shrinks the axes within, never out).
    width, tall = fig.get_size_inches()
    bottom = lower + legend.get_window_extent(fig.canvas.get_renderer()).height / fig.dpi
    fig.subplots_adjust(left=0.75 / width, right=1.0 - 0.15 / width,
                        bottom=(bottom + 0.1) / tall, top=1.0 - 0.4 / tall)
    return fig


def draw(grid: Grid, run: Dict[str, Any], path: Path, title: str) -> Path:
    """
    Draw :func:`figure` into ``path``.

    :param grid: the map.
    :param run: :func:`read_run`'s result.
    :param path: the PNG to write.
    :param title: the picture's title.
    """
    from diffdrive_ros.tools import plot

    fig = figure(grid, run, title)
    fig.savefig(path, dpi=100)
    plot.pyplot().close(fig)
    return path


def logged_contacts(log: Path) -> Optional[int]:
    """Return the last contact total a node logged (``contacts: k new, N in all``), or None."""
    found = re.findall(r'contacts: \d+ new, (\d+) in all', log.read_text(errors='replace'))
    return int(found[-1]) if found else None


def run_world(args: argparse.Namespace, stream: TextIO = sys.stdout) -> int:
    """
    Run the world demo.

    :param args: the parsed command line (``out``, ``world``, ``duration``, ``map``).
    :param stream: where progress and the results go.
    :returns: the exit code: 0, or 1 when a step failed (a process included).
    """
    count = args.world
    out = Path(args.out)
    robots = names(count)
    r = Supervisor(STEPS, stream)
    with r:
        map_file = Path(args.map) if getattr(args, 'map', None) else default_map()
        r.begin('config', f'{count} robots in {map_file}; output directory {out}')
        try:
            grid = load_map(map_file)
            poses = start_poses(grid, count)
        except (MapError, ValueError) as err:
            raise StepError('config', str(err)) from err
        duration = args.duration if args.duration is not None else DURATION
        exe = {n: str(executable(n)) for n in ('fleet_node', 'record')}
        env, r.lock = ros_environment()
        bag, logs = clear_outputs(out, ('world.png',))
        params = fleet_parameters_file(logs / 'fleet.yaml', robots, poses, map_file)
        wander = wander_parameters_file(logs / 'wander.yaml', robots)
        r.say(f'  ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, recording {duration:.1f} s')
        r.monitor = Monitor(env, namespace=f'/{robots[-1]}')

        r.begin('start fleet_node', f'starting fleet_node with {count} robots and the map')
        r.start('fleet_node', [exe['fleet_node'], '--ros-args', '--params-file', str(params)],
                env, logs)
        r.wait_for('the first odom of the last robot', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'starting record into {bag}')
        topics = [f'/{n}/{t}' for n in robots for t in ('ground_truth', 'scan', 'cmd_vel')]
        r.start('record', [exe['record'], '-o', str(bag), *topics], env, logs)
        r.wait_for('record to subscribe to the last robot',
                   lambda: r.monitor.subscribers('scan') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start wander_node', f'starting one wander_node for the {count} robots')
        driver = r.start('wander', [sys.executable, '-m', 'diffdrive_ros.nodes.wander_node',
                                    '--ros-args', '--params-file', str(wander)], env, logs)
        r.wait_for('cmd_vel of the last robot', lambda: r.monitor.counts['cmd_vel'] > 0,
                   timeout=READY_TIMEOUT + count)

        r.begin('record', f'recording {duration:.1f} s')
        r.run_for(duration)

        r.begin('stop', f'stopping wander_node; {REST_S:g} s for the robots to stop; stopping '
                'record and fleet_node')
        stop(driver)  # the robots stop at cmd_vel_timeout
        r.monitor.spin(REST_S)
        r.stop_checked()
        found = logged_contacts(logs / 'fleet_node.log')
        total = 0 if found is None else found  # no line: no contact

        r.begin('figure', f'drawing {out / "world.png"}')
        run = read_run(bag, robots)
        draw(grid, run, out / 'world.png',
             f'{count} robot{"" if count == 1 else "s"}, one fleet_node and one wander_node, '
             f'{duration:.0f} s in '
             f'{map_file.name}: true paths, last poses and last scans; {total} contacts')
        rows = []
        for name in robots:
            p = run[name]['path']
            length = float(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T)))
            rows.append(f'  {name:<4} {length:6.2f} m driven')
        stream.write('\nworld demo results (processes: fleet_node, wander_node, record)\n'
                     + '\n'.join(rows)
                     + f"\n  contacts: {total} (fleet_node's count)\n"
                     f'  written  {bag}, {out / "world.png"}\n')
        stream.flush()
    return r.code
