"""
Test session set-up: DDS pinned to this machine, a ROS domain of the session's own, tf2_msgs.

The expensive fixtures are session-scoped, shared by every module that asks: one colcon build
(``colcon_install``), one ``demo`` run (``demo_run``) and one ``demo --fleet 3`` run
(``fleet_run``) per test session. ``make test`` runs the tests in pytest-xdist workers; each
worker is a session with a ROS domain of its own, and the tests of one fixture share a worker
(:data:`FIXTURE_GROUPS`).

The environment is set here, before anything imports rclpy, so every in-process node and every
subprocess a test starts stays on shared memory with localhost discovery.

tf2_msgs (not on PyPI) is built by ``make tf2_msgs`` into ``.venv/tf2_msgs``. Its three paths
(``AMENT_PREFIX_PATH``, ``PYTHONPATH``, ``LD_LIBRARY_PATH``) are added here for subprocesses.
In this interpreter they only take effect when set before it starts (the wheels' ``.pth``
re-executes the interpreter with ``LD_LIBRARY_PATH`` once), which ``make test`` does; the
``tf2_msgs`` fixture fails with that advice when the type cannot be imported.
"""

import atexit
import compileall
import os
from pathlib import Path
import shutil
import subprocess
import sys
from typing import Iterator

from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine
from helpers import DEMO_DURATION, ros_env, TF2_PREFIX, with_tf2_msgs
import pytest

REPO = Path(__file__).resolve().parents[1]

pin_to_this_machine(os.environ)  # FASTDDS_BUILTIN_TRANSPORTS=SHM, LOCALHOST discovery
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')
os.environ['PYTHONUNBUFFERED'] = '1'
if TF2_PREFIX.is_dir():
    with_tf2_msgs(os.environ)


_domain, _lock = claim_domain()
atexit.register(_lock.close)  # hold the domain for the whole session
os.environ['ROS_DOMAIN_ID'] = str(_domain)


#: Session fixtures -> the pytest-xdist group of the tests that use them: with ``-n N
#: --dist loadgroup`` (``make test``) each group runs in one worker, so each fixture is still
#: paid once per run, not once per worker. ``spread`` (test_batch.py) reaches ``dask_scheduler``
#: through ``request.getfixturevalue``, which the grouping cannot see, so it is named too.
FIXTURE_GROUPS = {'colcon_install': 'colcon', 'demo_run': 'demo', 'fleet_run': 'demo',
                  'dask_scheduler': 'dask', 'spread': 'dask'}


@pytest.hookimpl(trylast=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    """
    Compile, once per run, what every worker and node process would otherwise compile again.

    In the controller (or a run without workers), once the run's clock has started (the time
    pytest reports includes this) and before the workers start: the package's byte code
    (``compileall``, which writes ``__pycache__`` even under ``PYTHONDONTWRITEBYTECODE``), and
    the numba kernels of the world (:func:`diffdrive_ros.core.raycast.warm_up` and
    :func:`diffdrive_ros.core.contact.warm_up`, into numba's on-disk cache). On a fresh clone
    each of the suite's node processes would compile the imported modules anew, and each
    worker or node that casts a scan or solves a contact before the first cache file is written
    would compile the kernels (about 10 s of CPU each).

    :param session: the pytest session.
    """
    if hasattr(session.config, 'workerinput'):
        return
    compileall.compile_dir(str(REPO / 'diffdrive_ros'), quiet=1)
    from diffdrive_ros.core import contact, raycast

    raycast.warm_up()
    contact.warm_up()


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """
    Refuse a ``context`` test without the ``ros`` mark; group the session fixtures' users.

    :param config: the pytest config.
    :param items: the collected tests.
    """
    unmarked = [item.nodeid for item in items
                if 'context' in getattr(item, 'fixturenames', ())
                and item.get_closest_marker('ros') is None]
    if unmarked:
        raise pytest.UsageError('tests using the context fixture need @pytest.mark.ros: '
                                + ', '.join(unmarked))
    for item in items:
        groups = {FIXTURE_GROUPS[name] for name in getattr(item, 'fixturenames', ())
                  if name in FIXTURE_GROUPS}
        if len(groups) > 1:
            raise pytest.UsageError(f'{item.nodeid} uses session fixtures of two xdist '
                                    f'groups ({", ".join(sorted(groups))}): merge the groups')
        if groups:
            item.add_marker(pytest.mark.xdist_group(groups.pop()))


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


@pytest.fixture(scope='module')
def dask_scheduler() -> Iterator[str]:
    """
    Give the module a Dask cluster on loopback only: its scheduler address.

    Two single-threaded workers in this process (``processes=False``), scheduler and workers
    listening on 127.0.0.1 (TCP, so the tools connect by address as to a real cluster), no
    dashboard; the scheduler's own HTTP server (health, metrics), which runs even without
    one, on 127.0.0.1 at a free port rather than 8787. One per module (it starts in 0.05 s),
    not per session: its tornado loop draws from the global ``random`` (timer jitter), and,
    alive during a later Hypothesis test in the same worker, it made Hypothesis warn that a
    strategy used ``random``.
    """
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol='tcp://',
                      host='127.0.0.1', dashboard_address=None,
                      scheduler_kwargs={'dashboard_address': '127.0.0.1:0'}) as cluster:
        assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
        yield cluster.scheduler_address


@pytest.fixture(scope='session')
def tf2_msgs() -> object:
    """Return the built ``tf2_msgs.msg`` module; fail (never skip) when it is not importable."""
    try:
        from tf2_msgs import msg
    except ImportError as err:
        pytest.fail(f'tf2_msgs is not importable in this interpreter ({err}): run the tests '
                    'with make test, or make tf2_msgs && eval "$(make -s tf2-env)" before '
                    'pytest', pytrace=False)
    return msg


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """
    Build the package with colcon into a temporary folder, once; return its install prefix.

    Only diffdrive_ros is built: ``tools/tf2_msgs`` (the test environment's tf2_msgs) carries
    a COLCON_IGNORE, so a workspace holding this repository never builds it.
    """
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.fail(f'colcon is not installed in {colcon.parent}: run make venv')
    work = tmp_path_factory.mktemp('colcon')
    src = work / 'src' / 'diffdrive_ros'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'out', 'build', 'install', 'log', '*.egg-info', '__pycache__',
        '.pytest_cache', '.hypothesis'))
    result = subprocess.run(
        [str(colcon), '--log-base', str(work / 'log'), 'build',
         '--base-paths', str(work / 'src'),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
        cwd=work, env=ros_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert sorted(p.name for p in (work / 'install').iterdir() if p.is_dir()) \
        == ['diffdrive_ros'], result.stdout
    return work / 'install' / 'diffdrive_ros'


def _demo(out: Path, *args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / 'demo'
    return subprocess.run([str(exe), '--out', str(out), *args], capture_output=True, text=True,
                          env=ros_env(), timeout=240)


@pytest.fixture(scope='session')
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """Run the installed ``demo`` once per session: ``(out, CompletedProcess)``."""
    out = tmp_path_factory.mktemp('demo') / 'out'
    return out, _demo(out, '--duration', str(DEMO_DURATION))


@pytest.fixture(scope='session')
def fleet_run(tmp_path_factory: pytest.TempPathFactory, demo_run: tuple) -> tuple:
    """
    Run ``demo --fleet 3`` once per session: ``(out, CompletedProcess)``.

    It runs in a copy of ``demo_run``'s output directory, so it is also a second run over a
    previous one's bag, logs and figures (``test_a_second_run_replaces_the_previous_bag``).
    """
    out = tmp_path_factory.mktemp('demo_fleet') / 'out'
    if demo_run[0].is_dir():
        shutil.copytree(demo_run[0], out)
    return out, _demo(out, '--fleet', '3', '--duration', '6')
