"""
Parity: one policy, one seed, run in the vector env and as policy_node + fleet_node on sim time.

And the same for a fleet: ``DiffDriveFleet`` against one fleet_node and one policy_node for
both robots (the last test).

The episode (start and goal in ``maps/room.yaml``) is drawn by ``DiffDriveNavVector`` from the
seed; ``fleet_node`` is started from a parameter file with that start (``initial_poses``) and
the same map, and the env is built from the very same file (:func:`.config.nav_config`), so the
base, the laser and the tick rate are the node's. The policy is a saved linear policy (``.npz``)
that steers with its scan and toward its goal, loaded by ``policy_node`` from the file.

What makes the two runs equal, and how this test holds them to it:

* **The same step.** An env step is ``ticks_per_step`` core ticks of ``1 / publish_rate`` with
  the command held, given at the step's start, then one scan from the true pose
  (:mod:`.batch`). ``fleet_node`` scans at every ``publish_rate / scan.rate``-th tick
  (``scan.rate`` 10 Hz at 50 Hz: every 5th), ``policy_node`` answers each scan (paired with the
  odometry of its stamp) with a ``TwistStamped`` stamped with it, and the node's next tick takes
  it and integrates it over the tick before (:class:`~diffdrive_ros.core.fleet.FleetSimulator`):
  the command acts from the scan's time, for 5 ticks, as in the env.
* **The same ticks.** The test owns ``/clock`` and steps it in lock-step: one tick's time
  exactly (a multiple of 20 ms), then it waits for that tick's odometry, and at a scan tick for
  the policy's command, before the next (after 50 ticks at rest, the episode starts at the
  first tick that scans). So every dt is exactly 20 ms (the env's) and no tick is skipped,
  whatever the machine's load. Under
  ``publish_clock`` at a speed factor, ticks jitter by up to the clock's 10 ms resolution, a
  different input (``test_live.py`` measures that case).
* **What still differs**: the scan is float32 in the message (float64 in the env), which moves
  a normalised range by 1e-7 and so the command by about as much; poses and twists travel as
  float64. The tolerance is ``test_live.py``'s, 1 cm and 0.01 rad, at every step; the run is
  expected to agree to far less (the worst error is printed).
* A command can reach ``fleet_node`` after the test sees it and moves the clock on (two
  readers of one writer, and nothing the test can wait on in between): it then acts a tick
  late, a different input. At a load of 10 on the two cores one run in three had such a slip
  (12 mm once; 0.1 mm near the goal, where the robot is slow, otherwise), so up to two more
  independent runs are allowed, as in ``test_live.py``, and every attempt is printed.
"""

import math
import os
from pathlib import Path
import subprocess
import sys
from typing import Any, Dict, List, Sequence, Tuple

from diffdrive_ros.core.geometry import quaternion_to_yaw, wrap_angle
from diffdrive_ros.learn.config import nav_config, TaskConfig
from diffdrive_ros.learn.observation import observation_size, ObservationConfig
from diffdrive_ros.learn.policy import MlpPolicy
from helpers import ros_env, spin_until
import numpy as np
import pytest

pytest.importorskip('gymnasium')

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group('live')]

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
NS = 1_000_000_000
SEED = 7
START_NS = 2 * NS  # the episode's first tick: a multiple of the 20 ms tick and of the scan's
#: Ticks at rest before it, a whole number of scan periods (so START_NS is a scan's tick).
WARM_UP = 50
ATTEMPTS = 3
OBS = ObservationConfig(beams=16)
ENTRY = 'from diffdrive_ros.nodes.console import policy_node; policy_node()'


def steering_policy() -> MlpPolicy:
    """
    Return a hand-set linear policy: toward the goal, away from the nearer side, slower near walls.

    omega from the goal's bearing (sin) and the difference of the left and right sectors; v from
    the bearing's cosine and the front sectors. Its commands stay inside the base's limits.
    """
    k = OBS.beams
    w = np.zeros((observation_size(OBS), 2))
    # sector j covers angles -pi + (j + 0.5) 2 pi / k: front is around k / 2, left above it
    front = [k // 2 - 1, k // 2]
    left, right = list(range(k // 2 + 1, k // 2 + 4)), list(range(k // 2 - 4, k // 2 - 1))
    w[k + 1, 0] = 1.0  # cos(bearing): drive when facing the goal
    w[front, 0] = 0.8
    w[k + 2, 1] = 2.5  # sin(bearing): turn toward the goal
    w[left, 1] = 0.6  # toward the side with more room: left sectors far turn left
    w[right, 1] = -0.6
    b = np.array([-0.8, 0.0])
    return MlpPolicy([w], [b], OBS, [-0.1, -1.5], [0.6, 1.5])


def _params_file(path: Path, start: List[float], robots: Sequence[str] = ('r0',)) -> Path:
    path.write_text(
        'fleet_node:\n  ros__parameters:\n    use_sim_time: true\n'
        f'    robots: [{", ".join(robots)}]\n'
        f'    map: {REPO / "maps" / "room.yaml"}\n    initial_poses: {list(start)}\n'
        '    cmd_vel_type: twist_stamped\n    reset_services: false\n'
        # DiffDriveFleet observes every agent at once: its twin scans every robot together
        + ('    scan:\n      stagger: false\n' if len(robots) > 1 else ''))
    return path


def env_run(params: Path, policy: MlpPolicy) -> Tuple[np.ndarray, np.ndarray, List[float]]:
    """Run the episode of ``SEED`` in the vector env; return odometry poses per step, the goal."""
    from diffdrive_ros.learn.vector import DiffDriveNavVector

    nav = nav_config(str(params), node_name='fleet_node', observation=OBS,
                     task=TaskConfig(time_limit=25.0, goal_distance=(2.0, 4.0)))
    env = DiffDriveNavVector(1, nav=nav)
    obs, _ = env.reset(seed=SEED)
    start = env.batch.map_poses()[0].copy()
    goal = env.batch.episode_goal_map()[0].copy()
    poses = [env.batch.pose[0].copy()]
    while True:
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        poses.append(env.batch.pose[0].copy())
        if terminated[0] or truncated[0]:
            break
    return np.array(poses), goal, start.tolist()


def draw_episode(params: Path) -> Tuple[List[float], List[float]]:
    """Return the start and goal of the episode of ``SEED`` (in the map's frame)."""
    from diffdrive_ros.learn.vector import DiffDriveNavVector

    nav = nav_config(str(params), node_name='fleet_node', observation=OBS,
                     task=TaskConfig(time_limit=25.0, goal_distance=(2.0, 4.0)))
    env = DiffDriveNavVector(1, nav=nav)
    env.reset(seed=SEED)
    return env.batch.map_poses()[0].tolist(), env.batch.episode_goal_map()[0].tolist()


def live_run(context: Any, executor: Any, params: Path, policy_path: Path,
             goals: Sequence[Sequence[float]], ends: Sequence[int], ticks_per_step: int,
             dt_ns: int, robots: Sequence[str] = ('r0',)) -> np.ndarray:
    """
    Run fleet_node and policy_node on the test's /clock in lock-step; odometry per step.

    :param goals: each robot's goal in ``map``.
    :param ends: each robot's last step in the env (it acts up to that step's scan).
    :returns: ``(N, max(ends) + 1, 3)`` odometry poses at each step's scan tick.
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock

    env = ros_env()
    env['PYTHONPATH'] = os.pathsep.join([str(REPO / 'test'),
                                         *filter(None, [env.get('PYTHONPATH')])])
    fleet = subprocess.Popen([str(BIN / 'fleet_node'), '--ros-args', '--params-file',
                              str(params)], env=env, stdout=subprocess.DEVNULL)
    node = subprocess.Popen([sys.executable, '-c', ENTRY, '--ros-args', '-p',
                             'use_sim_time:=true', '-p', f'robots:=[{", ".join(robots)}]',
                             '-p', f'policy:={policy_path}', '-p',
                             'cmd_vel_type:=twist_stamped'], env=env, stdout=subprocess.DEVNULL)
    from sensor_msgs.msg import LaserScan

    rig = rclpy.create_node('parity_rig', context=context)
    scans: List[set] = [set() for _ in robots]
    odom: List[Dict[int, Tuple[float, float, float]]] = [{} for _ in robots]
    cmds: List[Dict[int, Tuple[float, float]]] = [{} for _ in robots]

    def on_odom(msg: Any, i: int) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        odom[i][msg.header.stamp.sec * NS + msg.header.stamp.nanosec] = (
            p.x, p.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    def on_cmd(msg: Any, i: int) -> None:
        cmds[i][msg.header.stamp.sec * NS + msg.header.stamp.nanosec] = (msg.twist.linear.x,
                                                                         msg.twist.angular.z)
    for i, name in enumerate(robots):
        rig.create_subscription(Odometry, f'/{name}/odom', lambda m, i=i: on_odom(m, i), 100)
        rig.create_subscription(LaserScan, f'/{name}/scan', lambda m, i=i: scans[i].add(
            m.header.stamp.sec * NS + m.header.stamp.nanosec), 100)
        rig.create_subscription(TwistStamped, f'/{name}/cmd_vel', lambda m, i=i: on_cmd(m, i),
                                100)
    clock = rig.create_publisher(Clock, '/clock', 10)
    goal_pubs = [rig.create_publisher(PoseStamped, f'/{name}/goal_pose', 10) for name in robots]
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: clock.get_subscription_count() >= 2
                          and all(g.get_subscription_count() >= 1 for g in goal_pubs)
                          and all(rig.count_publishers(f'/{n}/odom') >= 1
                                  and rig.count_publishers(f'/{n}/cmd_vel') >= 1
                                  for n in robots), timeout=60.0), \
            'fleet_node and policy_node did not come up'
        tick = Clock()

        def at(t: int, guard: float) -> bool:
            """Put /clock at t until the tick's odometry is seen (best effort: said again)."""
            tick.clock.sec, tick.clock.nanosec = divmod(t, NS)

            def ticked() -> bool:
                if all(t in o for o in odom):
                    return True
                clock.publish(tick)
                return False
            return spin_until(executor, ticked, timeout=guard)
        # Warm-up, at rest (no goal yet: policy_node sends nothing): the first ticks' messages
        # may go out before fleet_node's writers know our reader, so they are not awaited.
        for k in range(WARM_UP, 0, -1):
            at(START_NS - k * dt_ns, 1.0)
        # The episode starts at a tick that scans: the scans' phase is fleet_node's first tick,
        # which may have been any of the warm-up's (its first /clock messages may be lost).
        t0 = START_NS
        while True:
            assert at(t0, 30.0), f'no odom at {t0}'
            if spin_until(executor, lambda: all(t0 in seen for seen in scans), timeout=1.0):
                break
            assert t0 < START_NS + 2 * ticks_per_step * dt_ns, 'no scan tick found'
            t0 += dt_ns
        steps = max(ends)
        poses = []
        for k in range(steps * ticks_per_step + 1):
            t = t0 + k * dt_ns
            assert at(t, 30.0), f'no odom at {t}'
            if k == 0:  # the goals with the episode's first scans, which policy_node keeps
                for pub, xy in zip(goal_pubs, goals):
                    goal = PoseStamped()
                    goal.header.frame_id = 'map'
                    goal.pose.position.x, goal.pose.position.y = (float(v) for v in xy)
                    pub.publish(goal)
            if k % ticks_per_step == 0:
                j = k // ticks_per_step
                poses.append([o[t] for o in odom])
                acting = [i for i, end in enumerate(ends) if j <= end and j < steps]
                assert spin_until(executor, lambda: all(t in cmds[i] for i in acting),
                                  timeout=30.0), f'no command for the scans at {t}'
        return np.array(poses).transpose(1, 0, 2)
    finally:
        executor.remove_node(rig)
        rig.destroy_node()
        for proc in (node, fleet):
            proc.terminate()
        for proc in (node, fleet):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _errors(live: np.ndarray, offline: np.ndarray) -> Tuple[float, float]:
    """Return the worst position and heading differences."""
    dp = np.hypot(live[..., 0] - offline[..., 0], live[..., 1] - offline[..., 1])
    return float(dp.max()), float(np.abs(wrap_angle(live[..., 2] - offline[..., 2])).max())


@pytest.mark.skipif(not (BIN / 'fleet_node').exists(), reason='fleet_node is not installed')
def test_vector_env_and_policy_node_with_fleet_node_drive_the_same_path(
        tmp_path: Path, context: Any, executor: Any) -> None:
    """Every step's odometry pose within 1 cm and 0.01 rad (the module says why)."""
    policy = steering_policy()
    policy_path = policy.save(tmp_path / 'policy.npz')
    start, goal = draw_episode(_params_file(tmp_path / 'draw.yaml', [0.0, 0.0, 0.0]))
    params = _params_file(tmp_path / 'fleet.yaml', start)
    offline, env_goal, env_start = env_run(params, policy)
    np.testing.assert_allclose(env_start, start, atol=1e-9)
    np.testing.assert_allclose(env_goal, goal, atol=1e-9)
    steps = len(offline) - 1
    travelled = float(np.sum(np.hypot(*np.diff(offline[:, :2], axis=0).T)))
    assert steps >= 10 and travelled > 1.0, (steps, travelled)  # the episode goes somewhere
    nav = nav_config(str(params), node_name='fleet_node')
    dt_ns = int(round(NS / nav.publish_rate))
    for attempt in range(1, ATTEMPTS + 1):
        live = live_run(context, executor, params, policy_path, [goal], [steps],
                        nav.ticks_per_step, dt_ns)[0]
        dp, dyaw = _errors(live, offline)
        print(f'attempt {attempt}: {steps} steps, {travelled:.2f} m; worst {dp:.3g} m, '
              f'{dyaw:.3g} rad')
        if dp < 0.01 and dyaw < 0.01:
            break
    assert dp < 0.01 and dyaw < 0.01
    assert math.isfinite(travelled)


FLEET = ('r0', 'r1')


@pytest.mark.skipif(not (BIN / 'fleet_node').exists(), reason='fleet_node is not installed')
def test_fleet_env_and_one_policy_node_for_the_fleet_drive_the_same_paths(
        tmp_path: Path, context: Any, executor: Any) -> None:
    """
    Drive DiffDriveFleet (robots that see each other) and fleet_node + one policy_node alike.

    Every robot's odometry pose at every step within 1 cm and 0.01 rad, up to the first step at
    which a robot's episode ends other than at its goal (the env then rests it; policy_node,
    which knows no contacts, would drive it on). A robot at its goal rests in both.
    """
    from diffdrive_ros.learn.fleet import DiffDriveFleet

    policy = steering_policy()
    policy_path = policy.save(tmp_path / 'policy.npz')
    draw = _params_file(tmp_path / 'draw.yaml', [0.0, 0.0, 0.0, 1.0, 0.0, 0.0], FLEET)
    task = TaskConfig(time_limit=25.0, goal_distance=(2.0, 4.0))
    env = DiffDriveFleet(nav=nav_config(str(draw), node_name='fleet_node', observation=OBS,
                                        task=task))
    obs, _ = env.reset(seed=SEED)
    starts, goals = env.batch.map_poses().copy(), env.batch.episode_goal_map().copy()
    params = _params_file(tmp_path / 'fleet.yaml', starts.ravel().tolist(), FLEET)
    offline = [[p.copy()] for p in env.batch.pose]
    ends = [0] * len(FLEET)
    reached = [False] * len(FLEET)
    step = 0
    while env.agents:
        step += 1
        names = list(env.agents)
        actions = policy(np.stack([obs[a] for a in names]))
        obs, _, terminated, truncated, info = env.step(dict(zip(names, actions)))
        for i, p in enumerate(env.batch.pose):
            offline[i].append(p.copy())
        for a in names:
            if terminated[a] or truncated[a]:
                i = FLEET.index(a)
                ends[i], reached[i] = step, bool(info[a]['reached'])
    offline = np.array(offline)
    # compared up to the first end that is not a goal reached (the robots interact)
    cut = min([e for e, r in zip(ends, reached) if not r] or [max(ends)])
    assert cut >= 10, (ends, reached)
    nav = nav_config(str(params), node_name='fleet_node')
    dt_ns = int(round(NS / nav.publish_rate))
    for attempt in range(1, ATTEMPTS + 1):
        live = live_run(context, executor, params, policy_path, goals, [min(e, cut) for e in ends],
                        nav.ticks_per_step, dt_ns, FLEET)
        dp, dyaw = _errors(live[:, :cut + 1], offline[:, :cut + 1])
        print(f'attempt {attempt}: ends {ends}, reached {reached}, compared to step {cut}; '
              f'worst {dp:.3g} m, {dyaw:.3g} rad')
        if dp < 0.01 and dyaw < 0.01:
            break
    assert dp < 0.01 and dyaw < 0.01
