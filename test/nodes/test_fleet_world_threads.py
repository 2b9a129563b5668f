"""
fleet_node's scans cast on a worker thread (``scan.threads``): the same bytes, a clean stop.

Two fleets of the same robots, one with ``scan.threads: 1`` and one with 2, run in-process under
``use_sim_time``, driven tick by tick by ``/clock`` from the test (as test_fleet_node.py's
comparison with base_node); every robot scans every tick (``scan.rate`` = ``publish_rate``),
with noise, and each scan is compared with the other fleet's: the same stamp and the same
float32 ranges, bit for bit. A worker that raises is one line in the log, the scans go on; the
worker thread ends with the node, and the console script stops on SIGINT with code 0.
"""

from pathlib import Path
import signal
import subprocess
import sys
import threading
from typing import Any, Dict, List

from diffdrive_ros.core import raycast
from diffdrive_ros.messages.scans import decode_scan
from diffdrive_ros.nodes.fleet_node import FleetNode
from helpers import drive_clock, ros_env, spin_until
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

NS = 1_000_000_000
T0 = 100 * NS
TICK = 20_000_000
WAREHOUSE = str(Path(__file__).resolve().parents[2] / 'maps' / 'warehouse.yaml')
ROBOTS = [f'r{i}' for i in range(1, 41)]
FLEET_NODE = str(Path(sys.executable).parent / 'fleet_node')

pytestmark = pytest.mark.ros


def _fleet(context: Any, namespace: str, threads: int, **extra: Any) -> FleetNode:
    values = {'map': WAREHOUSE, 'robots': ROBOTS, 'layout_spacing': 1.0, 'use_sim_time': True,
              'scan.rate': 50.0, 'scan.noise_stddev': 0.02, 'scan.threads': threads, **extra}
    return FleetNode(context=context, namespace=namespace,
                     parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def _scans(rig: Any, namespace: str) -> Dict[str, Dict[int, bytes]]:
    """Subscribe raw to every robot's scan; return {robot: {stamp: ranges' bytes}}, filled in."""
    got: Dict[str, Dict[int, bytes]] = {name: {} for name in ROBOTS}

    def keep(name: str) -> Any:
        def on(data: bytes) -> None:
            record = decode_scan(data)
            got[name][record.stamp_ns] = record.ranges.astype(np.float32).tobytes()
        return on
    for name in ROBOTS:
        rig.create_subscription(LaserScan, f'{namespace}/{name}/scan', keep(name), 10, raw=True)
    return got


@pytest.mark.slow
def _drive(executor: Any, rig: Any, clock: Any, nodes: List[Any], ticks: int,
           arrived: Any) -> None:
    """Once every scan and the clock are matched, tick ``nodes``; each tick's scans arrive."""
    assert spin_until(executor, lambda: all(s.get_publisher_count() >= 1
                                            for s in rig.subscriptions)
                      and clock.get_subscription_count() >= len(nodes), timeout=60.0)
    for k in range(ticks):
        now = T0 + k * TICK
        drive_clock(executor, clock, nodes, now)
        assert spin_until(executor, lambda: arrived(now), timeout=60.0), k


def test_one_thread_and_two_publish_the_same_scans(context: Any, executor: Any) -> None:
    """40 robots in the warehouse, 12 ticks: every scan of both fleets, stamp and bytes equal."""
    one, two = _fleet(context, '/one', 1), _fleet(context, '/two', 2)
    rig = rclpy.create_node('rig', context=context)
    clock = rig.create_publisher(Clock, '/clock', 10)
    got = {'one': _scans(rig, '/one'), 'two': _scans(rig, '/two')}
    for node in (one, two, rig):
        executor.add_node(node)
    try:
        _drive(executor, rig, clock, [one, two], 12, lambda now: all(
            now in got[fleet][name] for fleet in got for name in ROBOTS))
    finally:
        for node in (one, two, rig):
            executor.remove_node(node)
        rig.destroy_node()
        one.destroy_node()
        two.destroy_node()
    for name in ROBOTS:
        assert got['one'][name] == got['two'][name], name
    ranges = np.frombuffer(got['one'][ROBOTS[0]][T0 + 5 * TICK], dtype=np.float32)
    assert np.isfinite(ranges).any()  # walls and robots in view: returns, not only no return


def _scan_threads() -> List[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith('scan')]


def test_scan_threads_is_one_by_default_and_auto_is_two_for_this_fleet_on_two_cores(
        context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default casts on the tick's thread; 0 (auto): 40 robots on two cores on 2 threads."""
    import os
    cases = [(None, {0, 1}, 1), (0, {0}, 1)]
    if raycast.jit_available():
        cases.append((0, {0, 1}, 2))
    for value, cores, threads in cases:
        monkeypatch.setattr(os, 'sched_getaffinity', lambda pid, cores=cores: cores)
        extra = [] if value is None else [Parameter('scan.threads', value=value)]
        node = FleetNode(context=context, namespace='/auto', parameter_overrides=[
            Parameter('map', value=WAREHOUSE), Parameter('robots', value=ROBOTS),
            Parameter('layout_spacing', value=1.0)] + extra)
        try:
            assert node.world.casts.threads == threads
            assert node.world.describe().endswith(
                ', scan 10 Hz on 2 threads' if threads == 2 else ', scan 10 Hz')
        finally:
            node.destroy_node()


def test_a_failing_worker_is_one_line_the_scans_go_on_and_the_thread_ends_with_the_node(
        context: Any, executor: Any, capfd: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    The worker's casts raise: one error line, once; every robot is still scanned each tick.

    destroy_node then leaves no scan thread behind.
    """
    before = {t.ident for t in _scan_threads()}
    node = _fleet(context, '/bad', 2)
    share, main = raycast.CastPlan.share, threading.get_ident()

    def failing(plan: Any, side: int) -> Any:  # a worker's share of a tick, its one kernel call
        if threading.get_ident() != main:
            raise RuntimeError('kernel fault\nwith a second line')
        return share(plan, side)

    monkeypatch.setattr(raycast.CastPlan, 'share', failing)
    rig = rclpy.create_node('rig', context=context)
    clock = rig.create_publisher(Clock, '/clock', 10)
    got = _scans(rig, '/bad')
    executor.add_node(node)
    executor.add_node(rig)
    try:
        _drive(executor, rig, clock, [node], 4,
               lambda now: all(now in got[name] for name in ROBOTS))
    finally:
        executor.remove_node(node)
        executor.remove_node(rig)
        rig.destroy_node()
        node.destroy_node()
    lines = [line for line in capfd.readouterr().err.splitlines() if 'scan thread' in line]
    assert len(lines) == 1 and lines[0].endswith(
        "scan thread: RuntimeError: kernel fault; the scans are cast on the tick's thread "
        'alone from now on'), lines
    assert not [t for t in _scan_threads() if t.ident not in before and t.is_alive()]


def test_the_worker_thread_ends_on_destroy_node(context: Any, executor: Any) -> None:
    """After ticks that used it, destroy_node leaves no scan thread alive."""
    before = {t.ident for t in _scan_threads()}
    node = _fleet(context, '/ends', 2, use_sim_time=False)
    cast: List[int] = []
    scan_plan = node.world.world.scan_plan

    def counted(*args: Any, **kwargs: Any) -> Any:  # a tick's cast, prepared
        cast.append(threading.get_ident())
        return scan_plan(*args, **kwargs)

    node.world.world.scan_plan = counted
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: len(cast) >= 20, timeout=60.0)
    finally:
        executor.remove_node(node)
    workers = [t for t in _scan_threads() if t.ident not in before]
    assert workers  # started by the first tick with scans
    node.destroy_node()
    assert not [t for t in workers if t.is_alive()]


@pytest.mark.slow
def test_the_console_script_stops_on_sigint_with_its_worker(context: Any, executor: Any,
                                                            tmp_path: Path) -> None:
    """fleet_node with a map and scan threads: SIGINT once it scans gives exit 0, no traceback."""
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n'
                      f'    robots: [{", ".join(ROBOTS)}]\n'
                      f'    map: {WAREHOUSE}\n    layout_spacing: 1.0\n'
                      '    scan:\n      threads: 2\n')
    rig = rclpy.create_node('rig', context=context)
    got: List[bytes] = []
    rig.create_subscription(LaserScan, f'/{ROBOTS[-1]}/scan', got.append, 10, raw=True)
    executor.add_node(rig)
    proc = subprocess.Popen([FLEET_NODE, '--ros-args', '--params-file', str(params)],
                            env=ros_env(), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True)
    try:
        assert spin_until(executor, lambda: len(got) >= 3 or proc.poll() is not None,
                          timeout=120.0)
        assert proc.poll() is None and len(got) >= 3  # its scans come: the worker is up
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60.0)  # the hang guard
    finally:
        executor.remove_node(rig)
        rig.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert 'Traceback' not in err, err[-2000:]
