"""
Helpers of the replay tests: command bags written with the package's writer, replay run in-process.

Shared by ``test/tools/test_replay.py``, ``test_replay_fleet.py`` and ``test/replay/`` (the
live-against-replay runs of ``test_live.py`` and ``test_live_world.py``: :func:`live_run`).
"""

import math
from pathlib import Path
import signal
import subprocess
import sys
from types import MappingProxyType
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.geometry import wrap_angle
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.tools import replay
from helpers import ros_env, spin_until
import numpy as np
import pytest

NS = NS_PER_S
START_NS = 1_700_000_000 * NS + 10_000_000  # epoch-sized times, off the 20 ms grid


def twist_bag(path: Path, times: Sequence[float], v: Sequence[float], omega: Sequence[float],
              *, stamped: bool = False, stamps: Optional[Sequence[float]] = None,
              chunk_size: int = 1024 * 1024, extra: Optional[Dict[str, str]] = None,
              chunk_crc: bool = True) -> Path:
    """Write commands at ``times`` (s after START_NS) with the package's bulk writer."""
    msgtype = 'geometry_msgs/msg/TwistStamped' if stamped else 'geometry_msgs/msg/Twist'
    pre = 'twist.' if stamped else ''
    template = {'header': {'frame_id': 'base_link'}} if stamped else None
    layout = FixedLayout(msgtype, template)
    n = len(times)
    columns = {pre + 'linear.x': np.asarray(v, float), pre + 'angular.z': np.asarray(omega, float)}
    log = START_NS + np.round(np.asarray(times, float) * NS).astype(np.int64)
    if stamped:
        st = log if stamps is None else np.asarray(stamps, np.int64)
        columns['header.stamp.sec'] = st // NS
        columns['header.stamp.nanosec'] = st % NS
    with BagWriter(path, chunk_size=chunk_size, chunk_crc=chunk_crc) as writer:
        writer.add_topic('/cmd_vel', msgtype)
        writer.write_many('/cmd_vel', layout.encode_many(n, columns), log)
        for topic, msgtype in (extra or {}).items():
            writer.add_topic(topic, msgtype)
    return path


def run_replay(args: List[str], capsys: pytest.CaptureFixture) -> tuple:
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    try:
        code = replay.main(args)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def odometry(path: Path, topic: str = '/odom') -> Dict[str, np.ndarray]:
    """Return an output bag's odometry as arrays (stamp ns, x, y, yaw, v, omega)."""
    rows = []
    with BagReader(path) as bag:
        for msg in bag.messages([topic]):
            m = bag.decode(msg)
            p = m.pose.pose
            yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
            rows.append((m.header.stamp.sec * NS + m.header.stamp.nanosec, msg.log_time_ns,
                         p.position.x, p.position.y, yaw, m.twist.twist.linear.x,
                         m.twist.twist.angular.z))
    a = np.array(rows, dtype=object)
    return {'stamp': a[:, 0].astype(np.int64), 'log': a[:, 1].astype(np.int64),
            'x': a[:, 2].astype(float), 'y': a[:, 3].astype(float),
            'yaw': wrap_angle(a[:, 4].astype(float)), 'v': a[:, 5].astype(float),
            'omega': a[:, 6].astype(float)}


def final_pose(path: Path) -> np.ndarray:
    """Return the last odometry pose of an output bag."""
    odom = odometry(path)
    return np.array([odom['x'][-1], odom['y'][-1], odom['yaw'][-1]])


def no_partial_output(directory: Path, keep: Sequence[str]) -> bool:
    """Return True if ``directory`` holds only the names in ``keep``."""
    return sorted(p.name for p in directory.iterdir()) == sorted(keep)


def replay_refuses(args: List[str], capsys: pytest.CaptureFixture) -> str:
    """Run replay on ``args``; assert exit 2 with one ``replay: error:`` line and return it."""
    code, out, err = run_replay(args, capsys)
    assert code == 2
    assert out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert 'Traceback' not in err
    assert lines[0].startswith('replay: error: ')
    return lines[0]


BIN = Path(sys.executable).parent


def stop(proc: subprocess.Popen) -> None:
    """SIGINT a child still running, and wait for it (killed after 20 s)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def live_run(bag: Path, out: Path, node_args: Sequence[str], namespaces: Sequence[str],
             rest_ns: int, observer: object, executor: object, *, extra: Sequence[str] = (),
             clock_hz: int = 250, rate: float = 0.5) -> Tuple[Path, str]:
    """
    Play ``bag`` into a live node under sim time and record it; return the bag and node log.

    ``record`` records each robot's ``odom``, ``cmd_vel`` and the ``extra`` topics (``scan``)
    of ``namespaces`` (``''``: base_node's own). ``observer`` (a node of the test) waits on
    conditions, never on fixed sleeps: before ``play`` (``--clock clock_hz --rate rate``, 2 s
    delay) until the node subscribes to every ``cmd_vel`` and ``/clock`` and ``record`` to
    every other topic; after it until the last robot's odometry stamped ``rest_ns`` into the
    bag (the final rest) has been published, which the recorder, subscribed as long as the
    observer, receives too.
    """
    from nav_msgs.msg import Odometry

    out.mkdir()
    stamps: List[int] = []
    odom = [f'{ns}/odom' for ns in namespaces]
    cmd_vel = [f'{ns}/cmd_vel' for ns in namespaces]
    recorded = odom + cmd_vel + [f'{ns}/{name}' for name in extra for ns in namespaces]
    sub = observer.create_subscription(
        Odometry, odom[-1],
        lambda msg: stamps.append(msg.header.stamp.sec * NS + msg.header.stamp.nanosec), 10)
    env = ros_env()
    logs = {name: open(out / f'{name}.log', 'w') for name in ('node', 'record', 'play')}
    node = subprocess.Popen(list(node_args), env=env, stdout=logs['node'],
                            stderr=subprocess.STDOUT)
    recorder = subprocess.Popen([str(BIN / 'record'), '-o', str(out / 'live'), *recorded],
                                env=env, stdout=logs['record'], stderr=subprocess.STDOUT)
    try:
        assert spin_until(executor, lambda: (
            all(observer.count_subscribers(t) >= 1 for t in recorded)
            and observer.count_subscribers('/clock') >= 1
            and observer.count_subscribers(odom[-1]) >= 2), timeout=60), \
            'the node and record did not subscribe: ' + (out / 'node.log').read_text()
        play = subprocess.Popen([str(BIN / 'play'), str(bag), '--clock', str(clock_hz),
                                 '--delay', '2', '--rate', str(rate)],
                                env=env, stdout=logs['play'], stderr=subprocess.STDOUT)
        try:
            assert spin_until(executor, lambda: play.poll() is not None, timeout=400), 'play hung'
        finally:
            stop(play)
        assert play.returncode == 0, (out / 'play.log').read_text()
        assert spin_until(executor, lambda: stamps and stamps[-1] >= START_NS + rest_ns,
                          timeout=30), f'no odometry from the final rest: {stamps[-1:]}'
    finally:
        stop(recorder)
        stop(node)
        observer.destroy_subscription(sub)
        for handle in logs.values():
            handle.close()
    assert recorder.returncode == 0, (out / 'record.log').read_text()
    return out / 'live', (out / 'node.log').read_text()


def teleop_bag(path: Path, segments: Sequence[Tuple[float, float, float, float]],
               turns: Mapping[str, float] = MappingProxyType({'/cmd_vel': 1.0})) -> Path:
    """
    Write the piecewise teleop commands as TwistStamped at 10 Hz, stamped with the bag time.

    :param segments: ``(start s, end s, v, omega)``; commands every 0.1 s in [start, end), gaps
        are pauses.
    :param turns: command topic -> factor of omega (robots of a fleet that turn differently).
    """
    times, v, w = [], [], []
    for start, end, vi, wi in segments:
        for k in range(int(round((end - start) * 10))):
            times.append(start + 0.1 * k)
            v.append(vi)
            w.append(wi)
    log = START_NS + np.round(np.array(times) * NS).astype(np.int64)
    layout = FixedLayout('geometry_msgs/msg/TwistStamped', {'header': {'frame_id': 'base_link'}})
    records = {topic: layout.encode_many(len(log), {
        'header.stamp.sec': log // NS, 'header.stamp.nanosec': log % NS,
        'twist.linear.x': np.array(v), 'twist.angular.z': turn * np.array(w)})
        for topic, turn in turns.items()}
    with BagWriter(path) as writer:
        for topic in turns:
            writer.add_topic(topic, 'geometry_msgs/msg/TwistStamped')
        for topic in turns:  # one topic after the other: play sorts by time
            writer.write_many(topic, records[topic], log)
    return path
