"""
Parity: one policy, one seed, run in the vector env and as policy_node + fleet_node on sim time.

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
  the policy's command, before the next. So every dt is exactly 20 ms (the env's), no tick is
  skipped, and a command is never a tick late, whatever the machine's load. Under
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
from typing import Any, Dict, List, Tuple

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


def _params_file(path: Path, start: List[float]) -> Path:
    path.write_text(
        'fleet_node:\n  ros__parameters:\n    use_sim_time: true\n    robots: [r0]\n'
        f'    map: {REPO / "maps" / "room.yaml"}\n    initial_poses: {list(start)}\n'
        '    cmd_vel_type: twist_stamped\n    reset_services: false\n')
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


def live_run(context: Any, executor: Any, params: Path, policy_path: Path, goal_xy: List[float],
             steps: int, ticks_per_step: int, dt_ns: int) -> np.ndarray:
    """Run fleet_node and policy_node on the test's /clock in lock-step; odometry per step."""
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
                             'use_sim_time:=true', '-p', 'robots:=[r0]', '-p',
                             f'policy:={policy_path}', '-p', 'cmd_vel_type:=twist_stamped'],
                            env=env, stdout=subprocess.DEVNULL)
    rig = rclpy.create_node('parity_rig', context=context)
    odom: Dict[int, Tuple[float, float, float]] = {}
    cmds: Dict[int, Tuple[float, float]] = {}

    def on_odom(msg: Any) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        odom[msg.header.stamp.sec * NS + msg.header.stamp.nanosec] = (
            p.x, p.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    def on_cmd(msg: Any) -> None:
        cmds[msg.header.stamp.sec * NS + msg.header.stamp.nanosec] = (msg.twist.linear.x,
                                                                      msg.twist.angular.z)
    rig.create_subscription(Odometry, '/r0/odom', on_odom, 100)
    rig.create_subscription(TwistStamped, '/r0/cmd_vel', on_cmd, 100)
    clock = rig.create_publisher(Clock, '/clock', 10)
    goal_pub = rig.create_publisher(PoseStamped, '/r0/goal_pose', 10)
    executor.add_node(rig)
    try:
        assert spin_until(executor, lambda: clock.get_subscription_count() >= 2
                          and goal_pub.get_subscription_count() >= 1
                          and rig.count_publishers('/r0/odom') >= 1
                          and rig.count_publishers('/r0/cmd_vel') >= 1, timeout=60.0), \
            'fleet_node and policy_node did not come up'
        tick = Clock()

        def at(t: int, guard: float) -> bool:
            """Put /clock at t until the tick's odometry is seen (best effort: said again)."""
            tick.clock.sec, tick.clock.nanosec = divmod(t, NS)

            def ticked() -> bool:
                if t in odom:
                    return True
                clock.publish(tick)
                return False
            return spin_until(executor, ticked, timeout=guard)
        # Warm-up, at rest (no goal yet: policy_node sends nothing): the first ticks' messages
        # may go out before fleet_node's writers know our reader, so they are not awaited.
        for k in range(WARM_UP, 0, -1):
            at(START_NS - k * dt_ns, 1.0)
        goal = PoseStamped()
        goal.header.frame_id = 'map'
        goal.pose.position.x, goal.pose.position.y = goal_xy
        poses = []
        for k in range(steps * ticks_per_step + 1):
            t = START_NS + k * dt_ns
            assert at(t, 30.0), f'no odom at {t}'
            if k == 0:  # the goal with the episode's first scan, which policy_node keeps
                goal_pub.publish(goal)
            if k % ticks_per_step == 0:
                poses.append(odom[t])
                if k < steps * ticks_per_step:
                    assert spin_until(executor, lambda: t in cmds, timeout=30.0), \
                        f'no command for the scan at {t}'
        return np.array(poses)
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
        live = live_run(context, executor, params, policy_path, goal, steps,
                        nav.ticks_per_step, dt_ns)
        dp = np.hypot(*(live[:, :2] - offline[:, :2]).T)
        dyaw = np.abs(wrap_angle(live[:, 2] - offline[:, 2]))
        print(f'attempt {attempt}: {steps} steps, {travelled:.2f} m; worst {dp.max():.3g} m, '
              f'{dyaw.max():.3g} rad')
        if dp.max() < 0.01 and dyaw.max() < 0.01:
            break
    assert dp.max() < 0.01 and dyaw.max() < 0.01
    assert math.isfinite(travelled)
