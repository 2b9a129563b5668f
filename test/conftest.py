"""
Test session set-up: DDS pinned to this machine, a ROS domain of the session's own.

The environment is set here, before anything imports rclpy, so every in-process node and every
subprocess a test starts stays on shared memory with localhost discovery.
"""

import atexit
import os
from pathlib import Path
import sys
from typing import Iterator

from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine
import pytest

REPO = Path(__file__).resolve().parents[1]

pin_to_this_machine(os.environ)  # FASTDDS_BUILTIN_TRANSPORTS=SHM, LOCALHOST discovery
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')
os.environ['PYTHONUNBUFFERED'] = '1'


_domain, _lock = claim_domain()
atexit.register(_lock.close)  # hold the domain for the whole session
os.environ['ROS_DOMAIN_ID'] = str(_domain)


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """Refuse a test that starts rclpy nodes on a private Context without the ``ros`` mark."""
    unmarked = [item.nodeid for item in items
                if 'context' in getattr(item, 'fixturenames', ())
                and item.get_closest_marker('ros') is None]
    if unmarked:
        raise pytest.UsageError('tests using the context fixture need @pytest.mark.ros: '
                                + ', '.join(unmarked))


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


@pytest.fixture(scope='session')
def dask_scheduler() -> Iterator[str]:
    """
    Give the session a Dask cluster on loopback only: its scheduler address.

    Two single-threaded workers in this process (``processes=False``), scheduler and workers
    listening on 127.0.0.1 (TCP, so the tools connect by address as to a real cluster), no
    dashboard.
    """
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol='tcp://',
                      host='127.0.0.1', dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
        yield cluster.scheduler_address
