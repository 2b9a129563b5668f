"""
fleet_node in a world at scale (issue 28): 300 robots in the warehouse, driving, with scans.

Functional bounds only (no wall-clock assertion; the timeouts are hang guards):
``bench/world.py`` holds the figures. The node runs as the console script would, as
``python -m diffdrive_ros.nodes.fleet_node`` in a session of its own with SIGINT at its default,
in ``maps/warehouse.yaml`` with no start poses (the node places the 300 robots in free space
itself), collisions on and its default scans (360 beams at 10 Hz). The test commands every
robot at 10 Hz (raw bytes; circles at 0.3 m/s and 0.4 rad/s, which on the warehouse's ~1 m
pitch run robots into racks and into each other), reads every robot's odom, scan and
ground_truth with raw takes (no Python object per message), and checks one tick's true poses.
"""

from pathlib import Path
import signal
import struct
import subprocess
import sys
import threading
from typing import Any, Dict, List

from diffdrive_ros.core.world import World
from diffdrive_ros.messages.scans import decode_scan
from diffdrive_ros.world.mapfile import load_map
from geometry_msgs.msg import Twist
from helpers import read_stderr_until, ros_env, spin_until
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import LaserScan

pytestmark = [pytest.mark.ros, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
MAP = REPO / 'maps' / 'warehouse.yaml'
N = 300
RADIUS = 0.27


def _start(tmp_path: Path) -> subprocess.Popen:
    params = tmp_path / 'world_300.yaml'
    params.write_text('/**:\n  ros__parameters:\n'
                      f'    robots: [{", ".join(f"robot{i}" for i in range(1, N + 1))}]\n'
                      '    publish_rate: 50.0\n'
                      '    cmd_vel_type: twist\n'
                      f'    map: {MAP}\n'
                      f'    footprint_radius: {RADIUS}\n')
    return subprocess.Popen(
        [sys.executable, '-m', 'diffdrive_ros.nodes.fleet_node', '--ros-args',
         '--params-file', str(params)],
        env=ros_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _stamp(raw: bytes) -> int:
    """Return the header stamp of a raw CDR message (after the 4-byte encapsulation)."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    return sec * 10 ** 9 + nanosec


def test_300_robots_in_the_warehouse_publish_odom_and_scans_never_overlap_exit_0(
        tmp_path: Path, context: Any) -> None:
    """
    300 robots placed by the node, driven: every odom and scan arrives, no body overlaps.

    Each robot's odom and 360-beam scan reach a peer; the robots move; once the node has
    logged contacts (waited for: how soon bodies meet depends on how fast the node ticks), at
    one tick (a stamp every robot's ground_truth carries) no body overlaps a rack, a wall or
    another body (:meth:`World.clearances` >= 0, contact backs off by 1 um); SIGINT: exit 0,
    no traceback.

    Failed before, 1 run in 3 at load 10: SIGINT came before the robots had met anything, and
    the check that contacts happened (the node's last lines) found none.
    """
    node = rclpy.create_node('world_scale_peer', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    names = [f'robot{i}' for i in range(1, N + 1)]
    command = Twist()
    command.linear.x, command.angular.z = 0.3, 0.4
    data = serialize_message(command)
    sends = [node.create_publisher(Twist, f'/{r}/cmd_vel', 10).handle.publish_raw
             for r in names]
    node.create_timer(0.1, lambda: [send(data) for send in sends])
    kinds = {'odom': Odometry, 'scan': LaserScan, 'ground_truth': Odometry}
    # on a node never spun: taken raw by the test, so no message is built per arrival
    ears = rclpy.create_node('world_scale_ears', context=context)
    subs = {kind: [ears.create_subscription(t, f'/{r}/{kind}', lambda _: None, 10, raw=True)
                   for r in names] for kind, t in kinds.items()}
    latest: Dict[str, List[Any]] = {kind: [None] * N for kind in kinds}
    truths: List[Dict[int, bytes]] = [{} for _ in range(N)]

    def take_all() -> None:
        for kind, t in kinds.items():
            for i, sub in enumerate(subs[kind]):
                got = sub.handle.take_message(t, True)
                while got is not None:
                    latest[kind][i] = got[0]
                    if kind == 'ground_truth':  # decoded later, only the tick checked
                        truths[i][_stamp(got[0])] = got[0]
                    got = sub.handle.take_message(t, True)

    def heard(kind: str) -> bool:
        take_all()
        return all(m is not None for m in latest[kind])

    proc = _start(tmp_path)
    later: List[str] = []  # stderr after 'ready', read as it comes (the contact lines)

    def read_later() -> None:
        for line in proc.stderr:
            later.append(line)

    reader = threading.Thread(target=read_later, daemon=True)
    try:
        seen = read_stderr_until(proc, 'fleet_node ready', timeout=120)
        assert 'placed in free space' in seen, seen
        reader.start()
        for kind in kinds:
            assert spin_until(executor, lambda kind=kind: heard(kind), timeout=60), (
                kind, sum(m is None for m in latest[kind]))
        for raw in (latest['scan'][0], latest['scan'][-1]):
            assert decode_scan(raw).ranges.size == 360
        first = [deserialize_message(m, Odometry).pose.pose.position for m in latest['odom']]
        moved = [False, False]

        def touched() -> bool:  # bodies met racks or robots: the overlap check has cases
            take_all()
            return any('contacts: ' in line for line in list(later))

        assert spin_until(executor, touched, timeout=120), ''.join(later)
        for t in truths:
            t.clear()

        def moved_and_common() -> bool:  # every robot driven, and one tick seen for all
            take_all()
            for k, i in enumerate((0, N - 1)):
                o = deserialize_message(latest['odom'][i], Odometry).pose.pose.position
                moved[k] = moved[k] or np.hypot(o.x - first[i].x, o.y - first[i].y) > 0.1
            return all(moved) and bool(set.intersection(*(set(t) for t in truths)))

        assert spin_until(executor, moved_and_common, timeout=60)
        stamp = max(set.intersection(*(set(t) for t in truths)))
        at = [deserialize_message(t[stamp], Odometry).pose.pose.position for t in truths]
        poses = np.array([[p.x, p.y, 0.0] for p in at])
        assert np.isfinite(poses).all()
        gaps = World(load_map(str(MAP)), RADIUS, N).clearances(poses)
        assert gaps.min() >= -1e-9, (int(gaps.argmin()), float(gaps.min()))
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError('fleet_node still running 30 s after SIGINT')
        reader.join(timeout=30)
        rest = ''.join(later)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ears.destroy_node()
        node.destroy_node()
    assert proc.returncode == 0, seen + rest
    assert 'Traceback' not in seen + rest
