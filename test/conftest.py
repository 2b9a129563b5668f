"""
Test session set-up: DDS pinned to this machine, a ROS domain of the session's own.

The environment is set here, before anything imports rclpy, so every in-process node and every
subprocess a test starts stays on shared memory with localhost discovery.
"""

import atexit
import fcntl
import os
from pathlib import Path
import sys
from typing import Iterator

import pytest

REPO = Path(__file__).resolve().parents[1]

os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = 'SHM'
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')
os.environ['PYTHONUNBUFFERED'] = '1'


def _claim_domain() -> int:
    """Hold a lock file for one ROS domain id in 10..99, so parallel sessions never share one."""
    for domain in list(range(10 + os.getpid() % 90, 100)) + list(range(10, 100)):
        handle = open(f'/tmp/diffdrive_ros_domain_{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        atexit.register(handle.close)  # keep the lock for the whole session
        return domain
    raise RuntimeError('no free ROS domain id in 10..99')


os.environ['ROS_DOMAIN_ID'] = str(_claim_domain())


@pytest.fixture
def context() -> Iterator[object]:
    """Give the test a private rclpy Context, shut down afterwards."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def executor(context: object) -> Iterator[object]:
    """Give the test a single-threaded executor on its private context."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=context)
    try:
        yield ex
    finally:
        ex.shutdown()
