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
