"""
Helpers of the replay tests: command bags written with the package's writer, replay run in-process.

Shared by ``test/tools/test_replay.py``, ``test_replay_fleet.py`` and ``test/replay/``.
"""

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.geometry import wrap_angle
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.tools import replay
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
