"""
Live against offline, in a world: a node given a ``map`` agrees with ``replay --map``.

The pattern of ``test_live.py`` (read its docstring for the timing argument: TwistStamped
commands 10 ms past the 20 ms tick grid, a timeout of 0.519 s, ``play --clock 250 --rate 0.5``
into the node under ``use_sim_time``, 1 cm and 0.01 rad on the final pose), with the room map:

- ``base_node`` drives into the room's east wall and pushes on for 1 s, turns in place, drives
  off and rests; the contact stops the body at the same place in both runs, whatever the
  timing, so the tolerance covers the later segments only;
- ``fleet_node`` drives two robots head-on into each other, then each turns and drives off.

In both, the final poses agree, the last scans (taken at rest from those poses) agree to 2 cm on
nine beams in ten, and the contact count the node logs is the one replay prints. The fleet's
scans are staggered live and in replay alike (:meth:`World.scans_due`): each robot scans at
10 Hz, the second half a period after the first.
"""

import math
from pathlib import Path
import re
import sys
from typing import List, Sequence, Tuple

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
BIN = Path(sys.executable).parent
ROOM = Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml'

#: The base starts 1 m east of the room's centre, drives into the east wall 1.18 m ahead (at
#: 4.93 s), pushes on for 1.07 s, turns 1.8 rad in place (more than a right angle: the way off
#: the wall is clear), drives off and rests. Turns at 0.3 rad/s, so that a command taken a
#: tick late live (a loaded machine) costs 6 mrad, inside the tolerance, as in test_live.py.
BASE_START = '[1.0, 0.0, 0.0]'
BASE_SEGMENTS = [(0.0, 1.0, 0.0, 0.0), (1.0, 6.0, 0.3, 0.0), (6.0, 12.0, 0.0, 0.3),
                 (12.0, 13.5, 0.2, 0.0), (13.5, 14.55, 0.0, 0.0)]
#: For each robot of the fleet: head-on contact at 3.43 s, push, turn 1.8 rad, drive apart, rest.
FLEET_SEGMENTS = [(0.0, 1.0, 0.0, 0.0), (1.0, 4.0, 0.3, 0.0), (4.0, 10.0, 0.0, 0.3),
                  (10.0, 11.5, 0.2, 0.0), (11.5, 12.55, 0.0, 0.0)]
FLEET = ('r0', 'r1')
FLEET_POSES = [-1.0, 0.0, 0.0, 1.0, 0.0, math.pi]


def _last(path: Path, topic: str) -> object:
    with BagReader(path) as bag:
        return bag.decode(list(bag.messages([topic]))[-1])


def _pose(msg: object) -> np.ndarray:
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y,
                     float(wrap_angle(2.0 * math.atan2(p.orientation.z, p.orientation.w)))])


def _live(bag: Path, out: Path, node_args: List[str], namespaces: Sequence[str],
          rest_ns: int, observer: object, executor: object) -> Tuple[Path, str]:
    """Play ``bag`` into the node under sim time and record it, scans too; the bag and log."""
    return live_run(bag, out, node_args, namespaces, rest_ns, observer, executor,
                    extra=['scan'])


def _replay(args: List[str], capsys: pytest.CaptureFixture) -> str:
    assert replay.main(args) == 0
    return capsys.readouterr().out


def _logged_contacts(log: str) -> int:
    found = re.findall(r'contacts: \d+ new, (\d+) in all', log)
    assert found, log[-2000:]
    return int(found[-1])


def _compare(live: Path, offline: Path, namespaces: Sequence[str]) -> List[str]:
    """Return what differs beyond the tolerance between the final poses and scans."""
    problems = []
    for ns in namespaces:
        a, b = _pose(_last(live, f'{ns}/odom')), _pose(_last(offline, f'{ns}/odom'))
        dp, dyaw = float(np.hypot(*(a[:2] - b[:2]))), abs(float(wrap_angle(a[2] - b[2])))
        print(f'{ns or "base"}: live {a}, offline {b}: {dp * 1000:.2f} mm, '
              f'{dyaw * 1000:.2f} mrad')
        if not (dp < 0.01 and dyaw < 0.01):
            problems.append(f'{ns or "base"} pose: {dp * 1000:.2f} mm, {dyaw * 1000:.2f} mrad')
        sa = np.array(_last(live, f'{ns}/scan').ranges)
        sb = np.array(_last(offline, f'{ns}/scan').ranges)
        both = np.isfinite(sa) & np.isfinite(sb)
        assert np.array_equal(np.isfinite(sa), np.isfinite(sb)) or both.mean() > 0.9
        p90 = float(np.percentile(np.abs(sa[both] - sb[both]), 90))
        print(f'{ns or "base"}: last scans, 90th percentile of |live - offline| '
              f'{p90 * 1000:.2f} mm')
        if p90 >= 0.02:
            problems.append(f'{ns or "base"} scan: {p90 * 1000:.2f} mm')
    return problems


def _scan_stamps(path: Path, topic: str) -> np.ndarray:
    with BagReader(path) as bag:
        return np.array([m.header.stamp.sec * NS + m.header.stamp.nanosec
                         for m in (bag.decode(r) for r in bag.messages([topic]))])


def _stagger(path: Path, namespaces: Sequence[str]) -> List[str]:
    """
    Say how the robots' scans in a bag are not staggered at 10 Hz (empty: they are).

    Each robot scans every 100 ms (the median gap, to a tick); robot i scans ``i / N`` of the
    period after robot 0, to a tick of 20 ms either way (each at the first tick at or after its
    scan time, which a live tick under sim time may reach a few ms late).
    """
    problems = []
    first = _scan_stamps(path, f'{namespaces[0]}/scan')
    for i, ns in enumerate(namespaces):
        stamps = _scan_stamps(path, f'{ns}/scan')
        gap = float(np.median(np.diff(stamps))) / 1e6
        # each scan's delay after robot 0's latest scan at or before it
        before = first[np.searchsorted(first, stamps, side='right') - 1][stamps >= first[0]]
        offset = float(np.median(stamps[stamps >= first[0]] - before)) / 1e6
        want = 100.0 * i / len(namespaces)
        print(f'{path.name} {ns}: {stamps.size} scans, median gap {gap:.1f} ms, '
              f'{offset:.1f} ms after {namespaces[0]} (its phase {want:.0f} ms)')
        if not (abs(gap - 100.0) <= 20.0 and abs(offset - want) <= 20.0):
            problems.append(f'{ns} scans: gap {gap:.1f} ms, {offset:.1f} ms after '
                            f'{namespaces[0]}, not {want:.0f} ms')
    return problems


@pytest.mark.skipif(not (BIN / 'play').exists() or not (BIN / 'record').exists(),
                    reason='play / record are not installed')
def test_live_base_node_with_a_map_agrees_with_replay_map(
        tmp_path: Path, capsys: pytest.CaptureFixture, context: object,
        executor: object) -> None:
    """The base against the wall: final pose, last scan and contact count as replay's."""
    bag = teleop_bag(tmp_path / 'teleop', BASE_SEGMENTS)
    out = _replay([str(bag), '-o', str(tmp_path / 'offline'), '--map', str(ROOM),
                   '-p', f'cmd_vel_timeout:={TIMEOUT}', '-p', f'initial_pose:={BASE_START}'],
                  capsys)
    assert 'contacts: 1' in out.splitlines()
    import rclpy

    observer = rclpy.create_node('live_world_observer', context=context)
    executor.add_node(observer)
    try:
        for attempt in (1, 2):  # a second, independent run only if the first missed
            live, log = _live(bag, tmp_path / f'attempt{attempt}', [
                str(BIN / 'base_node'), '--ros-args', '-p', 'use_sim_time:=true',
                '-p', f'cmd_vel_timeout:={TIMEOUT}', '-p', 'cmd_vel_type:=twist_stamped',
                '-p', f'map:={ROOM}', '-p', f'initial_pose:={BASE_START}'], [''],
                int(13.6 * NS), observer, executor)
            problems = _compare(live, tmp_path / 'offline', [''])
            if not problems:
                break
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
    assert not problems, problems
    assert _logged_contacts(log) == 1


@pytest.mark.skipif(not (BIN / 'play').exists() or not (BIN / 'record').exists(),
                    reason='play / record are not installed')
def test_live_fleet_node_with_a_map_agrees_with_fleet_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture, context: object,
        executor: object) -> None:
    """
    Two robots head-on: final poses, last scans and contacts as fleet replay's; scans staggered.

    The staggered scans failed before: both robots scanned at the same ticks, live and replay.
    """
    bag = teleop_bag(tmp_path / 'teleop', FLEET_SEGMENTS,
                     {f'/{name}/cmd_vel': 1.0 for name in FLEET})
    params = tmp_path / 'fleet.yaml'
    params.write_text(
        'fleet_node:\n  ros__parameters:\n    use_sim_time: true\n'
        f'    robots: [{", ".join(FLEET)}]\n    initial_poses: {FLEET_POSES}\n'
        f'    cmd_vel_timeout: {TIMEOUT}\n    cmd_vel_type: twist_stamped\n    map: {ROOM}\n')
    out = _replay([str(bag), '-o', str(tmp_path / 'offline'), '--params-file', str(params)],
                  capsys)
    assert 'contacts: 2 (r0 1, r1 1)' in out
    namespaces = [f'/{name}' for name in FLEET]
    assert not _stagger(tmp_path / 'offline', namespaces)
    import rclpy

    observer = rclpy.create_node('live_world_fleet_observer', context=context)
    executor.add_node(observer)
    try:
        for attempt in (1, 2):
            live, log = _live(bag, tmp_path / f'attempt{attempt}', [
                str(BIN / 'fleet_node'), '--ros-args', '--params-file', str(params)],
                namespaces, int(11.6 * NS), observer, executor)
            problems = _compare(live, tmp_path / 'offline', namespaces) \
                + _stagger(live, namespaces)
            if not problems:
                break
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
    assert not problems, problems
    assert _logged_contacts(log) == 2
