"""
Live against offline: ``play --clock`` into a live ``base_node`` agrees with ``replay``.

A 9.5 s teleop-like bag (piecewise constant TwistStamped commands at 10 Hz, a pause longer than
the timeout, a rest at the end) is played with ``play BAG --clock 250 --rate 0.5`` into
``base_node`` running with ``use_sim_time`` while ``record`` records ``/odom`` and ``/cmd_vel``.
The last live odometry pose must equal the last pose of ``replay`` of the same bag within 1 cm and
0.01 rad, and ``replay`` of the bag that ``record`` wrote must agree too (the acceptance check).

Why 1 cm and 0.01 rad is the right tolerance, and what makes it hold:

* Both runs are the same core with the same parameters; they differ only in *when* each command
  takes effect. Offline, ticks run on the grid ``t0 + k T`` (T = 20 ms) from the first command;
  a command at ``t`` is taken by the tick at ``t`` and integrated over the tick before it. Live,
  the node's timer grid is anchored at sim time 0 (multiples of T) and a tick fires when the
  first ``/clock`` message at or past a grid point arrives, so its time is ``g + d`` with
  ``0 <= d``: up to the clock's sim-time step q = 2 ms (250 Hz of wall clock at half speed),
  plus the executor's lag when the machine is busy. (A 1 kHz clock is worse: the Python node
  falls behind and skips ticks; at 200 Hz and full speed the 5 ms quantum alone cost 1.9 mrad
  at one change of omega, 7 mm at the end. 500 Hz gave the same poses as 250 Hz, to 0.4 mm
  and 0.4 mrad, at 30 % more CPU: every ``/clock`` message wakes the node's executor.)
* The bag's commands sit at 10 ms past a live grid point: a command always arrives 10 ms
  (sim time) before the tick that takes it, so DDS delivery order cannot move it by a tick, and
  every segment is shifted by the same 10 ms live. A constant shift of every command leaves the
  final pose unchanged; what remains is the jitter ``d`` of the first and last tick of each
  segment: a segment of (v, omega) lasts up to d more or less, i.e. ``|v| d`` along the track
  and ``|omega| d`` in heading per command change. With |v| <= 0.3 m/s, |omega| <= 0.3 rad/s,
  3 changes of omega and d <= 2 ms that is at most 0.6 mrad per change, 4.8 mrad if every error
  had the same sign (about 1.7 mrad for independent ones), and a lateral drift of those heading
  errors over the rest of the path of a few mm; along the track at most 0.6 mm per change. A
  one-tick slip (20 ms) of one change of 0.3 rad/s is 6 mrad and 1-5 cm of drift: 1 cm and
  0.01 rad separate "the same core, jittered by the clock quantum" from "a command applied a
  tick late".
* The timeout: a stale command stops the base at the first tick with age > timeout. Live ticks
  are 10 ms later in phase than offline ones, so a timeout that is a multiple of T (the default
  0.5 s) ends live segments one tick earlier than offline (age 0.51 + d > 0.5 live, while 0.50
  is not > 0.5 offline). With 0.519 s the command is kept for the ticks up to 0.50 s
  after it offline (0.52 > 0.519 is stale) and up to 0.51 + d s live (0.53 is stale): a
  constant 10 ms shift again, for any d up to 9 ms.
  The commands are TwistStamped so the age counts from the stamp: for Twist the node takes the
  sim time at which its callback runs, and under load a callback that runs 40 ms late moves a
  timeout edge by two ticks (2 cm and 16 mrad were seen that way) -- a property of the
  executor, not of the base.
* The bag is played at half speed (``--rate 0.5``), so that the machine's load, which delays
  the node's callbacks in wall-clock time, costs half as much sim time: a 4 ms wall clock
  period is 2 ms of sim time, and a callback 16 ms late is still inside the 10 ms phase margin
  above. At full speed this test failed now and then on a loaded 2-core machine.
* The IMU (``imu.rate`` 50, issue 27) is recorded too: its gyro integrated over the samples is
  the true heading change, held to the same 0.01 rad (the same jitter moves it as it moves the
  odometry's heading); replay's equals its own final heading to 1e-9.
* The bag ends with 1 s of zero commands, because ``play``'s clock stops at the last message:
  the live base must be at rest by then, as replay brings it to rest.
"""

import math
import os
from pathlib import Path
import sys
from typing import Dict, List, Sequence, Tuple

from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.core.geometry import wrap_angle
from diffdrive_ros.tools import replay
import numpy as np
import pytest
from replay_helpers import live_run, teleop_bag

#: ``live``: the live-vs-replay runs of test_live.py and test_live_world.py share one xdist
#: worker, one after the other, so that two of them never compete for the CPU (each is a timing
#: test of the live node), and, as a group, they start with the first work of a run.
pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group('live')]

NS = 1_000_000_000
START_NS = 1_700_000_000 * NS + 10_000_000  # 10 ms past a multiple of the 20 ms tick
TIMEOUT = 0.519
CLOCK_HZ = int(os.environ.get('LIVE_CLOCK_HZ', '250'))
#: Playback speed: at half speed a wall-clock lag L of the node's executor is L / 2 of sim time.
RATE = float(os.environ.get('LIVE_RATE', '0.5'))
BIN = Path(sys.executable).parent

#: (start s, end s, v, omega); commands every 0.1 s in [start, end); gaps are pauses. A
#: 9.5 s teleop: straight, a turn, a pause longer than the timeout, the other turn, a rest.
SEGMENTS: List[Tuple[float, float, float, float]] = [
    (0.0, 1.0, 0.0, 0.0),
    (1.0, 3.0, 0.3, 0.0),
    (3.0, 5.0, 0.2, 0.3),
    # 5-6.3 s: no commands; the timeout stops the base. Every start is a multiple of 0.1 s, so
    # every command keeps the 10 ms phase (6.25 s put this turn on the live grid: one tick late,
    # 6 mm and 4 mrad of the tolerance, every run)
    (6.3, 8.5, 0.3, -0.2),
    (8.5, 9.5, 0.0, 0.0),
]


def last_pose(path: Path, topic: str = '/odom') -> np.ndarray:
    """Return the last odometry pose of a bag."""
    with BagReader(path) as bag:
        messages = list(bag.messages([topic]))
        msg = bag.decode(messages[-1])
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y,
                     float(wrap_angle(2.0 * math.atan2(p.orientation.z, p.orientation.w)))])


def pose_error(a: np.ndarray, b: np.ndarray) -> Tuple[float, float]:
    """Return the position and heading differences."""
    return float(np.hypot(*(a[:2] - b[:2]))), abs(float(wrap_angle(a[2] - b[2])))


def _replay(bag: Path, out: Path) -> np.ndarray:
    code = replay.main([str(bag), '-o', str(out), '-q', '-p', f'cmd_vel_timeout:={TIMEOUT}',
                        '-p', f'imu.rate:={IMU_HZ}'])
    assert code == 0
    return last_pose(out)


#: The IMU's rate in the base's live run and its replay: every tick.
IMU_HZ = 50.0


def imu_heading(path: Path, topic: str = '/imu') -> Tuple[int, float, float, float]:
    """
    Return an output's IMU: samples, heading from the gyro, worst |a_z - g|, largest gap (s).

    Gyro z at a tick is the true yaw rate over the tick before it (core.imu), so the sum of
    ``omega_k (t_k - t_{k-1})`` is the true heading change: live and replay must agree on it
    as on the final pose (samples at rest add nothing).
    """
    from diffdrive_ros.core.imu import STANDARD_GRAVITY

    with BagReader(path) as bag:
        msgs = [bag.decode(m) for m in bag.messages([topic])]
    stamps = np.array([m.header.stamp.sec * NS + m.header.stamp.nanosec for m in msgs])
    gyro = np.array([m.angular_velocity.z for m in msgs])
    heading = float(np.sum(gyro[1:] * np.diff(stamps) / NS))
    worst_z = max(abs(m.linear_acceleration.z - STANDARD_GRAVITY) for m in msgs)
    gap = float(np.max(np.diff(stamps)) / NS) if len(stamps) > 1 else math.inf
    return len(msgs), heading, worst_z, gap


def _replay_fleet(bag: Path, out: Path, params: Path) -> Dict[str, np.ndarray]:
    assert replay.main([str(bag), '-o', str(out), '-q', '--params-file', str(params)]) == 0
    return {name: last_pose(out, f'/{name}/odom') for name in FLEET}


#: Odometry stamped this far into the bag is from the final rest (the last command is at 9.4 s).
REST_NS = 9 * NS


def _live_run(bag: Path, out: Path, observer: object, executor: object,
              node_args: Sequence[str] = (), namespaces: Sequence[str] = ('',),
              rest_ns: int = REST_NS,
              extra: Sequence[str] = ()) -> Tuple[Dict[str, np.ndarray], Path]:
    """
    Play ``bag`` into a live node under sim time, record it; return the last pose of each.

    ``node_args``: the node's command line (default: base_node with the test's parameters);
    ``namespaces``: its robots (``''``: base_node's own topics). The run is
    :func:`replay_helpers.live_run`'s, with ``play --clock CLOCK_HZ --rate RATE``.
    """
    live, _ = live_run(bag, out, list(node_args) or [
        str(BIN / 'base_node'), '--ros-args', '-p', 'use_sim_time:=true',
        '-p', f'cmd_vel_timeout:={TIMEOUT}', '-p', 'cmd_vel_type:=twist_stamped',
        '-p', f'imu.rate:={IMU_HZ}'],
        namespaces, rest_ns, observer, executor, clock_hz=CLOCK_HZ, rate=RATE, extra=extra)
    return {ns: last_pose(live, f'{ns}/odom') for ns in namespaces}, live


#: Live runs allowed: a second one only when the first missed the tolerance (see below).
ATTEMPTS = 2


@pytest.mark.skipif(not (BIN / 'play').exists() or not (BIN / 'record').exists(),
                    reason='play / record are not installed')
def test_live_play_into_base_node_agrees_with_replay(tmp_path: Path, context: object,
                                                     executor: object) -> None:
    """
    Final poses within 1 cm and 0.01 rad (see the module docstring for why).

    The live run depends on the machine: when it is heavily loaded (two test suites at once
    were seen to do it), a command can reach the node's executor after the tick that should
    take it, which is a different input, not a different base. So a miss is followed by one
    more, independent live run, and the test passes only if a live run agrees; every attempt
    is printed. A base that really differs from replay misses in every attempt.
    """
    bag = teleop_bag(tmp_path / 'teleop', SEGMENTS)
    offline = _replay(bag, tmp_path / 'offline')
    offline_imu = imu_heading(tmp_path / 'offline')
    assert np.hypot(*offline[:2]) > 1.2  # the bag really goes somewhere

    import rclpy

    observer = rclpy.create_node('live_vs_replay_observer', context=context)
    executor.add_node(observer)
    try:
        for attempt in range(1, ATTEMPTS + 1):
            poses, live_bag = _live_run(bag, tmp_path / f'attempt{attempt}', observer,
                                        executor, extra=('imu',))
            live = poses['']
            dp, dyaw = pose_error(live, offline)
            live_imu = imu_heading(live_bag)
            dimu = abs(live_imu[1] - offline_imu[1])
            print(f'attempt {attempt}: live {live}, offline {offline}: {dp * 1000:.2f} mm, '
                  f'{dyaw * 1000:.2f} mrad; imu heading {dimu * 1000:.2f} mrad')
            if dp < 0.01 and dyaw < 0.01 and dimu < 0.01:
                break
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
    assert dp < 0.01 and dyaw < 0.01
    # the IMU (issue 27): replay's gyro integrates to its true heading; live agrees within
    # the pose's tolerance (the same jitter of the segments' ends), +g on z throughout
    assert offline_imu[1] == pytest.approx(offline[2], abs=1e-9)
    assert dimu < 0.01 and live_imu[2] == 0.0 and offline_imu[2] == 0.0
    # replay samples every 1 / IMU_HZ of the 9.5 s; live most of it (how much of its start and
    # end the recorder catches, and whether a tick is late under load, depends on the machine:
    # 'at least 9.0 s of samples' failed 1 run in 3 at load 2, with gaps of 30-166 ms live)
    assert offline_imu[0] >= 9.4 * IMU_HZ and offline_imu[3] == pytest.approx(1 / IMU_HZ)
    assert live_imu[0] >= 8.0 * IMU_HZ

    # acceptance: the bag recorded from the live node replays, and its odometry matches
    with BagReader(bag) as src, BagReader(live_bag) as rec:
        # the first commands (1 s of zeros, at rest) may go out before record subscribes
        assert rec.topics['/cmd_vel'].count >= src.topics['/cmd_vel'].count - 10
    rerun = _replay(live_bag, tmp_path / 'rerun')
    dp2, dyaw2 = pose_error(rerun, live)
    print(f'replay of the recorded bag {rerun}: {dp2 * 1000:.2f} mm, {dyaw2 * 1000:.2f} mrad')
    assert dp2 < 0.01 and dyaw2 < 0.01


#: The fleet's robots; r1 turns the other way, half as fast, from another start pose.
FLEET = ('r0', 'r1')
FLEET_POSES = [0.0, 0.0, 0.0, 1.0, -2.0, 1.5]
#: The fleet's teleop: the base's.
FLEET_SEGMENTS = SEGMENTS
FLEET_REST_NS = REST_NS


@pytest.mark.skipif(not (BIN / 'play').exists() or not (BIN / 'record').exists(),
                    reason='play / record are not installed')
def test_live_play_into_fleet_node_agrees_with_replay(tmp_path: Path, context: object,
                                                      executor: object) -> None:
    """
    A fleet_node run, recorded, and fleet replay with its parameter file: the same poses.

    The base_node test above, for a fleet_node of two robots with their own start poses
    (``initial_poses``), names and seeds, run from one parameter file that replay reads too:
    each robot's final pose within 1 cm and 0.01 rad of replay of the played bag, and replay of
    the recorded bag (the commands the node received) agrees with the live run.
    """
    bag = teleop_bag(tmp_path / 'teleop', FLEET_SEGMENTS,
                     {f'/{name}/cmd_vel': turn for name, turn in zip(FLEET, (1.0, -0.5))})
    params = tmp_path / 'fleet.yaml'
    params.write_text(
        'fleet_node:\n  ros__parameters:\n    use_sim_time: true\n'
        f'    robots: [{", ".join(FLEET)}]\n    initial_poses: {FLEET_POSES}\n'
        f'    cmd_vel_timeout: {TIMEOUT}\n    cmd_vel_type: twist_stamped\n')
    offline = _replay_fleet(bag, tmp_path / 'offline', params)
    apart, turned = pose_error(offline['r0'], offline['r1'])
    assert apart > 0.5 and turned > 0.5  # the robots end far apart, facing different ways
    np.testing.assert_allclose(last_pose(tmp_path / 'offline', '/r1/odom'), offline['r1'])

    import rclpy

    observer = rclpy.create_node('live_vs_replay_fleet_observer', context=context)
    executor.add_node(observer)
    node = [str(BIN / 'fleet_node'), '--ros-args', '--params-file', str(params)]
    try:
        for attempt in range(1, ATTEMPTS + 1):
            poses, live_bag = _live_run(bag, tmp_path / f'attempt{attempt}', observer, executor,
                                        node, [f'/{name}' for name in FLEET], FLEET_REST_NS)
            errors = [pose_error(poses[f'/{name}'], offline[name]) for name in FLEET]
            print(f'attempt {attempt}: ' + '; '.join(
                f'{name} {dp * 1000:.2f} mm, {dyaw * 1000:.2f} mrad'
                for name, (dp, dyaw) in zip(FLEET, errors)))
            if all(dp < 0.01 and dyaw < 0.01 for dp, dyaw in errors):
                break
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
    assert all(dp < 0.01 and dyaw < 0.01 for dp, dyaw in errors), errors

    rerun = _replay_fleet(live_bag, tmp_path / 'rerun', params)
    for name in FLEET:
        dp, dyaw = pose_error(rerun[name], poses[f'/{name}'])
        print(f'replay of the recorded bag, {name}: {dp * 1000:.2f} mm, {dyaw * 1000:.2f} mrad')
        assert dp < 0.01 and dyaw < 0.01
