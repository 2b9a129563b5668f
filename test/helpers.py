"""Shared helpers for the tests (importable because setup.cfg puts test/ on the path)."""

import os
import time
from typing import Callable


def ros_env() -> dict:
    """Return the environment for a subprocess: this session's domain and DDS pinning."""
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def spin_until(executor: object, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    """
    Spin ``executor`` until ``predicate()`` holds or ``timeout`` seconds pass.

    The timeout is a guard against a hang, never an assertion about speed.

    :returns: the last value of ``predicate()``.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
    return bool(predicate())


def drive_clock(executor: object, publisher: object, nodes: list, ns: int) -> None:
    """
    Publish ``/clock`` = ``ns`` until every node's clock reads it (sim time driven by a test).

    :param executor: spins the nodes.
    :param publisher: a ``rosgraph_msgs/Clock`` publisher on ``/clock``.
    :param nodes: the nodes under ``use_sim_time``.
    :param ns: the time, nanoseconds.
    """
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)

    def arrived() -> bool:
        if all(n.get_clock().now().nanoseconds == ns for n in nodes):
            return True
        publisher.publish(msg)
        return False
    assert spin_until(executor, arrived), f'/clock {ns} never reached {len(nodes)} node(s)'
