"""
``demo --learn`` (``make demo-learn``): learn to reach goals with numpy alone, then drive ROS.

The steps, all seeded (the same numbers every run on one machine):

1. **train room**: the cross-entropy method (:mod:`diffdrive_ros.learn.train`) over a linear
   policy of the 16-sector scan, the goal and the twist, on ``DiffDriveNavVector`` in
   ``maps/room.yaml`` (``population x episodes`` robots per generation, one vector env);
2. **train warehouse**: the same, from the room's mean, in ``maps/warehouse.yaml``;
3. **evaluate**: three success rates over the same :data:`EVAL_EPISODES` warehouse episodes:
   the learned policy, a random policy and the straight-to-goal heuristic
   (:class:`~diffdrive_ros.learn.policy.StraightToGoal`);
4. **figures**: ``curve.png`` (the learning curve of both stages) and ``episodes.png`` (some
   evaluation episodes: the map, each path, start, goal and last scan);
5. **ROS**: ``fleet_node`` in the warehouse (``publish_clock`` at :data:`SPEED_FACTOR`) with
   :data:`ROS_ROBOTS` robots at evaluation starts, one ``policy_node`` driving them all from
   the saved ``policy.npz`` on sim time, each given its goal on ``goal_pose`` (in ``map``),
   and ``record``; then ``plot`` draws the bag of the first robot (``plot/``) and
   ``ros_run.png`` shows every robot's true path, goal and last scan.

The output directory gets ``policy.npz``, ``curve.png``, ``episodes.png``, ``bag/``,
``ros_run.png``, ``plot/`` and the logs. ``--quick`` shortens every stage (the test's run).
"""

import argparse
import math
from pathlib import Path
import re
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO, Tuple

from diffdrive_ros.learn.config import nav_config, NavConfig, RewardConfig, TaskConfig
from diffdrive_ros.learn.observation import ObservationConfig
from diffdrive_ros.learn.policy import MlpPolicy, random_policy, StraightToGoal
from diffdrive_ros.learn.train import evaluate, Generation, train, TrainConfig
from diffdrive_ros.tools.procs import (clear_outputs, executable, Monitor, READY_TIMEOUT,
                                       ros_environment, StepError, stop, Supervisor)
from diffdrive_ros.tools.world_demo import read_run
import numpy as np
import yaml

STEPS = ('config', 'train room', 'train warehouse', 'evaluate', 'figures', 'start fleet_node',
         'start record', 'start policy_node', 'drive', 'stop', 'plot')
#: The observation of the learned policy.
OBSERVATION = ObservationConfig(beams=16)
#: The laser of the demo, in the environments and in fleet_node alike: 64 beams around (the
#: default's 360 cost 4 x the time to cast, and the policy sees 16 sectors of them anyway).
BEAMS = 64
SCAN = {'scan.angle_increment': 2.0 * math.pi / BEAMS,
        'scan.angle_max': math.pi - 2.0 * math.pi / BEAMS}
#: The command box of the policies (m/s, rad/s), inside the base's limits.
ACTION_LOW, ACTION_HIGH = (-0.2, -1.5), (0.8, 1.5)
#: The task: episodes of at most 30 s, goals 1 to 6 m away (straight line).
TASK = TaskConfig(time_limit=30.0, goal_distance=(1.0, 6.0))
#: The reward's terms (the environments' defaults).
REWARD = RewardConfig()
#: The training, per stage (generations; population, episodes per candidate), and its seed.
ROOM = TrainConfig(generations=8, population=24, episodes=8, max_steps=300, seed=1)
WAREHOUSE = TrainConfig(generations=20, population=32, episodes=24, max_steps=300, seed=2,
                        init_std=0.5, extra_std=0.3, extra_decay=15, elite=0.25)
#: The evaluation's episodes (their seeds), the same for the three policies.
EVAL_EPISODES = 100
EVAL_SEED = 100_000
#: The ROS run: robots, simulated seconds, sim time per wall second.
ROS_ROBOTS = 4
ROS_DURATION = 30.0
SPEED_FACTOR = 2.0
#: A quick run (the test): every stage short.
QUICK = {'room': TrainConfig(generations=2, population=8, episodes=4, max_steps=150, seed=1),
         'warehouse': TrainConfig(generations=2, population=8, episodes=4, max_steps=150,
                                  seed=2),
         'episodes': 16, 'duration': 6.0}


def repo_map(name: str) -> Path:
    """Return a shipped map: the repository's ``maps/``, or the installed share."""
    here = Path(__file__).resolve().parents[2] / 'maps' / name
    if here.is_file():
        return here
    return Path(sys.prefix) / 'share' / 'diffdrive_ros' / 'maps' / name


def navigation(map_file: Path) -> NavConfig:
    """Return the environments' configuration: the base's defaults, the laser, map and task."""
    return nav_config(None, overrides=SCAN, maps=str(map_file), observation=OBSERVATION,
                      task=TASK, reward=REWARD)


def vector_maker(nav: NavConfig) -> Any:
    """Return ``make_env(n)``: a vector env of n robots on ``nav``."""
    from diffdrive_ros.learn.vector import DiffDriveNavVector

    return lambda n: DiffDriveNavVector(n, nav=nav)


def eval_seeds(count: int) -> List[int]:
    """Return the evaluation's episode seeds."""
    return list(range(EVAL_SEED, EVAL_SEED + int(count)))


def success_rates(nav: NavConfig, policy: MlpPolicy, count: int,
                  max_steps: int) -> Dict[str, float]:
    """Return the share of the same ``count`` episodes each of the three policies reaches."""
    make = vector_maker(nav)
    seeds = eval_seeds(count)
    policies = {'learned': policy, 'random': random_policy(ACTION_LOW, ACTION_HIGH, seed=0),
                'straight-to-goal': StraightToGoal(OBSERVATION)}
    rates = {}
    for name, act in policies.items():
        env = make(len(seeds))
        _, success, _ = evaluate(env, act, seeds, max_steps, 'reached')
        rates[name] = float(success.mean())
    return rates


def episodes(nav: NavConfig, policy: MlpPolicy, seeds: Sequence[int],
             max_steps: int) -> List[Dict[str, Any]]:
    """
    Run episodes and keep what the figure draws: path, start, goal, last scan, outcome.

    :param nav: the configuration.
    :param policy: the policy.
    :param seeds: one episode per seed.
    :param max_steps: the longest run.
    """
    env = vector_maker(nav)(len(seeds))
    obs, _ = env.reset(seed=list(seeds))
    batch = env.batch
    n = len(seeds)
    paths = [[batch.map_poses()[i].copy()] for i in range(n)]
    goals = batch.episode_goal_map().copy()
    done = np.zeros(n, dtype=bool)
    reached = np.zeros(n, dtype=bool)
    scans: List[Optional[np.ndarray]] = [None] * n
    for _ in range(int(max_steps)):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        poses = batch.map_poses()
        ending = ~done & (terminated | truncated)
        for i in np.flatnonzero(~done).tolist():
            paths[i].append(poses[i].copy())
        if ending.any():
            ranges = batch.world.scan(batch.true_pose, np.flatnonzero(ending))
            for k, i in enumerate(np.flatnonzero(ending).tolist()):
                scans[i] = ranges[k]
                reached[i] = bool(info['reached'][i])
        done |= ending
        if done.all():
            break
    return [{'path': np.array(paths[i]), 'goal': goals[i], 'scan': scans[i],
             'reached': bool(reached[i])} for i in range(n)]


def _map_image(ax: Any, grid: Any) -> Tuple[float, float, float, float]:
    shade = np.where(grid.values < 0, 0.75, 1.0 - np.clip(grid.values, 0, 100) / 100.0)
    ox, oy, _ = grid.origin
    extent = (ox, ox + grid.width * grid.resolution, oy, oy + grid.height * grid.resolution)
    ax.imshow(shade, cmap='gray', vmin=0.0, vmax=1.0, origin='lower', extent=extent,
              interpolation='nearest', zorder=0)
    ax.set_aspect('equal')
    return extent


def _scan_xy(nav: NavConfig, ranges: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Return the returns of a scan as map points (the laser's mount on the pose)."""
    scan = nav.scan
    angles = scan.angle_min + scan.angle_increment * np.arange(ranges.size)
    ok = np.isfinite(ranges) & (ranges < scan.range_max)
    mx, my, myaw = scan.mount
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x0, y0 = pose[0] + c * mx - s * my, pose[1] + s * mx + c * my
    a = pose[2] + myaw + angles[ok]
    return np.stack([x0 + ranges[ok] * np.cos(a), y0 + ranges[ok] * np.sin(a)], axis=-1)


def draw_curve(stages: Dict[str, List[Generation]], path: Path) -> Path:
    """Draw the learning curve: mean and elite return, best's success, per generation."""
    from diffdrive_ros.tools import plot

    plt = plot.pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.0))
    start = 0
    for (name, curve), color in zip(stages.items(), ('tab:blue', 'tab:orange')):
        x = np.arange(start, start + len(curve))
        ax.plot(x, [g.mean_return for g in curve], '-', color=color, label=f'{name}: mean')
        ax.plot(x, [g.elite_return for g in curve], '--', color=color, label=f'{name}: elite')
        bx.plot(x, [g.success for g in curve], '-o', ms=3, color=color, label=name)
        start += len(curve)
    ax.set_xlabel('generation')
    ax.set_ylabel('return per episode')
    ax.legend(fontsize=8)
    bx.set_xlabel('generation')
    bx.set_ylabel("best candidate's episodes at the goal")
    bx.set_ylim(-0.05, 1.05)
    bx.legend(fontsize=8)
    fig.suptitle('cross-entropy method, linear policy, numpy only: room, then warehouse',
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def draw_episodes(nav: NavConfig, runs: List[Dict[str, Any]], path: Path, title: str) -> Path:
    """Draw episodes on the map: path, start, goal (star), last scan, reached or not."""
    from diffdrive_ros.tools import plot

    plt = plot.pyplot()
    fig, ax = plt.subplots(figsize=(11.0, 8.0))
    extent = _map_image(ax, nav.maps[0])
    colors = plt.get_cmap('tab10')
    for i, run in enumerate(runs):
        color = colors(i % 10)
        p = run['path']
        ax.plot(p[:, 0], p[:, 1], '-', color=color, lw=1.4,
                label=('reached' if run['reached'] else 'not reached') + f' ({i})')
        ax.plot(p[0, 0], p[0, 1], 'o', color=color, ms=5)
        ax.plot(run['goal'][0], run['goal'][1], '*', color=color, ms=12, mec='k', mew=0.5)
        if run['scan'] is not None:
            pts = _scan_xy(nav, run['scan'], p[-1])
            ax.plot(pts[:, 0], pts[:, 1], '.', color=color, ms=2.0)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel('x in map [m]')
    ax.set_ylabel('y in map [m]')
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=4, loc='upper center', bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def ros_episodes(nav: NavConfig, count: int, spacing: float = 1.5
                 ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Pick ``count`` evaluation episodes whose starts, and goals, are ``spacing`` apart.

    In ``fleet_node`` the robots share one world (they see and stop at each other), so the
    episodes are chosen apart. :returns: ``(count, 3)`` starts and ``(count, 2)`` goals.
    """
    env = vector_maker(nav)(1)
    starts: List[np.ndarray] = []
    goals: List[np.ndarray] = []
    for seed in range(EVAL_SEED, EVAL_SEED + 50 * count):
        env.reset(seed=seed)
        s, g = env.batch.map_poses()[0], env.batch.episode_goal_map()[0]
        if all(np.hypot(*(s[:2] - t[:2])) >= spacing and np.hypot(*(g - h)) >= spacing
               and np.hypot(*(s[:2] - h)) >= spacing and np.hypot(*(g - t[:2])) >= spacing
               for t, h in zip(starts, goals)):
            starts.append(s)
            goals.append(g)
        if len(starts) == count:
            break
    if len(starts) < count:
        raise ValueError(f'found {len(starts)} of {count} episodes apart')
    return np.array(starts), np.array(goals)


def fleet_parameters_file(path: Path, robots: List[str], poses: np.ndarray,
                          map_file: Path) -> Path:
    """
    Write fleet_node's file: the robots at their starts, the map, its own clock.

    cmd_vel is a Twist, as the demos' monitor and ``record`` take it (one type per topic).
    """
    path.write_text(yaml.safe_dump({'fleet_node': {'ros__parameters': {
        'robots': robots, 'initial_poses': [round(float(v), 9) for v in poses.ravel()],
        'map': str(map_file), 'publish_clock': True, 'speed_factor': SPEED_FACTOR,
        'cmd_vel_type': 'twist', 'reset_services': False, **SCAN}}},
        sort_keys=False))
    return path


def policy_parameters_file(path: Path, robots: List[str], policy: Path) -> Path:
    """Write policy_node's file: the same robots, the saved policy, sim time."""
    path.write_text(yaml.safe_dump({'policy_node': {'ros__parameters': {
        'robots': robots, 'policy': str(policy), 'use_sim_time': True,
        'cmd_vel_type': 'twist', 'goal_tolerance': TASK.goal_tolerance}}},
        sort_keys=False))
    return path


def _train(r: Supervisor, step: str, nav: NavConfig, config: TrainConfig,
           init: Optional[np.ndarray]) -> Any:
    t0 = time.monotonic()

    def progress(g: Generation) -> None:
        r.say(f'  {step}: generation {g.index + 1}/{config.generations}: mean return '
              f'{g.mean_return:6.2f}, elite {g.elite_return:6.2f}, best at goal '
              f'{g.success:.0%} ({time.monotonic() - t0:.0f} s)')
    return train(vector_maker(nav), OBSERVATION, ACTION_LOW, ACTION_HIGH, config, init=init,
                 success_key='reached', progress=progress)


def run_learn(args: argparse.Namespace, stream: TextIO = sys.stdout) -> int:
    """
    Run the learning demo.

    :param args: the parsed command line (``out``, ``quick``).
    :param stream: where progress and the results go.
    :returns: the exit code: 0, or 1 when a step failed (a process included).
    """
    out = Path(args.out)
    quick = bool(getattr(args, 'quick', False))
    room_cfg = QUICK['room'] if quick else ROOM
    warehouse_cfg = QUICK['warehouse'] if quick else WAREHOUSE
    count = QUICK['episodes'] if quick else EVAL_EPISODES
    duration = QUICK['duration'] if quick else ROS_DURATION
    r = Supervisor(STEPS, stream)
    with r:
        r.begin('config', f'maps room and warehouse; output directory {out}')
        room_map, warehouse_map = repo_map('room.yaml'), repo_map('warehouse.yaml')
        try:
            room, warehouse = navigation(room_map), navigation(warehouse_map)
        except ValueError as err:
            raise StepError('config', str(err)) from err
        bag, logs = clear_outputs(out, ('policy.npz', 'curve.png', 'episodes.png',
                                        'ros_run.png'))

        r.begin('train room', f'cross-entropy method in {room_map.name}: '
                f'{room_cfg.generations} generations of {room_cfg.population} x '
                f'{room_cfg.episodes} robots')
        first = _train(r, 'room', room, room_cfg, None)
        r.begin('train warehouse', f'from the room policy, in {warehouse_map.name}: '
                f'{warehouse_cfg.generations} generations')
        second = _train(r, 'warehouse', warehouse, warehouse_cfg, first.mean)
        policy_path = second.policy.save(out / 'policy.npz')
        r.say(f'  saved {policy_path}')

        r.begin('evaluate', f'{count} warehouse episodes, the same for the three policies')
        rates = success_rates(warehouse, second.policy, count, warehouse.max_steps)
        room_rates = success_rates(room, first.policy, count, room.max_steps)

        r.begin('figures', f'drawing {out / "curve.png"} and {out / "episodes.png"}')
        draw_curve({'room': first.curve, 'warehouse': second.curve}, out / 'curve.png')
        shown = episodes(warehouse, second.policy, eval_seeds(8), warehouse.max_steps)
        draw_episodes(warehouse, shown, out / 'episodes.png',
                      f'learned policy, 8 warehouse episodes: paths, starts (o), goals (*), '
                      f'last scans; {sum(e["reached"] for e in shown)} of 8 reached')

        robots = [f'r{k}' for k in range(1, ROS_ROBOTS + 1)]
        try:
            starts, goals = ros_episodes(warehouse, ROS_ROBOTS)
        except ValueError as err:
            raise StepError('start fleet_node', str(err)) from err
        env, r.lock = ros_environment()
        fleet_file = fleet_parameters_file(logs / 'fleet.yaml', robots, starts, warehouse_map)
        policy_file = policy_parameters_file(logs / 'policy.yaml', robots,
                                             policy_path.resolve())
        r.say(f'  ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, {duration:.0f} s of sim time at '
              f'{SPEED_FACTOR:g} x')
        r.monitor = Monitor(env, namespace=f'/{robots[0]}')
        r.begin('start fleet_node', f'fleet_node: {ROS_ROBOTS} robots in {warehouse_map.name}')
        r.start('fleet_node', [str(executable('fleet_node')), '--ros-args', '--params-file',
                               str(fleet_file)], env, logs)
        r.wait_for('the first odom', lambda: r.monitor.counts['odom'] > 0)

        r.begin('start record', f'record into {bag}')
        topics = [f'/{n}/{t}' for n in robots
                  for t in ('odom', 'ground_truth', 'scan', 'cmd_vel', 'goal_pose')]
        r.start('record', [str(executable('record')), '-o', str(bag), *topics], env, logs)
        r.wait_for('record to subscribe', lambda: r.monitor.subscribers('scan') >= 1
                   and r.monitor.subscribers('cmd_vel') >= 2)

        r.begin('start policy_node', f'one policy_node for the {ROS_ROBOTS} robots')
        driver = r.start('policy_node', [sys.executable, '-m', 'diffdrive_ros.nodes.policy_node',
                                         '--ros-args', '--params-file', str(policy_file)],
                         env, logs)
        import rclpy
        from geometry_msgs.msg import PoseStamped

        goals_node = rclpy.create_node('demo_learn_goals', context=r.monitor.context)
        pubs = [goals_node.create_publisher(PoseStamped, f'/{n}/goal_pose', 10)
                for n in robots]
        r.wait_for('policy_node and record to subscribe to goal_pose',
                   lambda: all(p.get_subscription_count() >= 2 for p in pubs),
                   timeout=READY_TIMEOUT + 30)
        for pub, goal in zip(pubs, goals):
            msg = PoseStamped()
            msg.header.frame_id = 'map'
            msg.pose.position.x, msg.pose.position.y = (float(v) for v in goal)
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
        r.wait_for('the first command', lambda: r.monitor.counts['cmd_vel'] > 0)

        r.begin('drive', f'{duration:.0f} s of sim time ({duration / SPEED_FACTOR:.0f} s)')
        r.run_for(duration / SPEED_FACTOR)

        r.begin('stop', 'stopping policy_node, then record and fleet_node')
        stop(driver)
        r.monitor.spin(0.5)
        r.stop_checked()
        log = (logs / 'policy_node.log').read_text(errors='replace')
        reached = sorted(set(re.findall(r'\]: (r\d+): goal reached', log)))

        r.begin('plot', f'plot {bag} (/{robots[0]}/odom) and {out / "ros_run.png"}')
        from diffdrive_ros.tools import plot

        code = plot.main([str(bag), '--topic', f'/{robots[0]}/odom', '-o', str(out / 'plot')])
        if code != 0:
            raise StepError('plot', f'plot exited with code {code}')
        run = read_run(bag, robots)
        ros_runs = [{'path': run[n]['path'], 'goal': g, 'scan': None,
                     'reached': n in reached} for n, g in zip(robots, goals)]
        draw_episodes(warehouse, ros_runs, out / 'ros_run.png',
                      f'policy_node + fleet_node ({ROS_ROBOTS} robots, {duration:.0f} s of sim '
                      f'time): true paths, starts, goals; {len(reached)} reached')
        stream.write(
            '\nlearning demo results (numpy cross-entropy method; policy_node + fleet_node)\n'
            f'  success over the same {count} warehouse episodes: learned {rates["learned"]:.0%}'
            f', random {rates["random"]:.0%}, straight-to-goal '
            f'{rates["straight-to-goal"]:.0%}\n'
            f'  room ({count} episodes): learned {room_rates["learned"]:.0%}, random '
            f'{room_rates["random"]:.0%}, straight-to-goal {room_rates["straight-to-goal"]:.0%}\n'
            f'  ROS run: {len(reached)} of {ROS_ROBOTS} robots reached their goal\n'
            f'  written  {policy_path}, {out / "curve.png"}, {out / "episodes.png"}, {bag}, '
            f'{out / "ros_run.png"}, {out / "plot"}\n')
        stream.flush()
        if not quick and not (rates['learned'] > rates['random']
                              and rates['learned'] > rates['straight-to-goal']):
            raise StepError('evaluate', 'the learned policy did not beat both baselines')
    return r.code
