"""
A tick's scans cast on several threads (core.scan_threads): the same bytes as on one, or a line.

No ROS. The fleets are random robots in the warehouse (seen by each other, with noise), cast
by one ``World.scan`` call and by :class:`ScanThreads` with 1 to 4 threads and several chunk
sizes, on numba and on numpy: the ranges must be the same bits, and so must the noise of the
scans that follow (each robot's scan counted once). A worker that raises is reported in one
line, its chunk cast on the caller, and the workers stop; close ends the worker threads.
"""

from pathlib import Path
import signal
import sys
import threading
import time

from diffdrive_ros.core import raycast
from diffdrive_ros.core.scan_threads import ScanThreads, SWITCH_S
from diffdrive_ros.core.world import free_places, ScanConfig, World
from diffdrive_ros.world.mapfile import load_map
import numpy as np
import pytest

MAPS = Path(__file__).resolve().parents[2] / 'maps'
WAREHOUSE = load_map(MAPS / 'warehouse.yaml')
N = 120
SCAN = ScanConfig(range_max=12.0, noise_stddev=0.01)
ENGINES = [False] + ([None] if raycast.jit_available() else [])


def _worlds(count: int = N):
    """Two equal worlds of ``count`` robots on free places of the warehouse, and the poses."""
    poses, _ = free_places(WAREHOUSE, 0.27, count, 1.0)
    rng = np.random.default_rng(7)
    poses[:, 2] = rng.uniform(-np.pi, np.pi, count)
    seeds = list(range(count))
    return (World(WAREHOUSE, 0.27, count, SCAN, seeds), World(WAREHOUSE, 0.27, count, SCAN,
                                                              seeds), poses)


@pytest.fixture(params=ENGINES, ids=lambda jit: 'numpy' if jit is False else 'numba')
def engine(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    """Run the world's casts on numpy or numba (``raycast.cast``'s ``jit``)."""
    cast = raycast.cast
    monkeypatch.setattr(raycast, 'cast', lambda *a, **k: cast(*a, **{**k, 'jit': request.param}))
    return request.param


@pytest.mark.parametrize('threads, chunk', [(1, 8), (2, 1), (2, 8), (2, 1000), (4, 3)])
def test_threads_give_the_bits_of_one_call_and_count_each_scan_once(
        engine, threads: int, chunk: int) -> None:
    """Three ticks of due robots (all, a share, one): the same bytes as World.scan's."""
    one, shared, poses = _worlds()
    casts = ScanThreads(shared, threads, chunk)
    try:
        for due in (np.arange(N), np.arange(17, 70), np.array([5]), np.arange(N)):
            expected = one.scan(poses, due)
            casts.start(poses, due)
            got = casts.finish()
            assert got.dtype == expected.dtype and got.shape == expected.shape
            assert got.tobytes() == expected.tobytes()  # noise included: counts advanced once
    finally:
        casts.close()
    assert casts.failure is None


def test_the_caller_may_change_its_poses_while_the_workers_cast() -> None:
    """Start copies the poses: moving the caller's array meanwhile changes no range."""
    one, shared, poses = _worlds()
    expected = one.scan(poses, np.arange(N))
    casts = ScanThreads(shared, 2)
    mine = poses.copy()
    try:
        casts.start(mine, np.arange(N))
        mine[:] += 1.0
        assert casts.finish().tobytes() == expected.tobytes()
    finally:
        casts.close()


def test_a_worker_that_raises_is_one_line_its_chunk_cast_here_and_the_workers_stop() -> None:
    """
    The first chunk a worker takes raises: the tick still returns every range, exact.

    The failure is one line, given once by take_failure; the worker thread has ended, and the
    next tick casts on the caller alone, as with one thread.
    """
    one, shared, poses = _worlds()
    scan = shared.scan
    main = threading.get_ident()

    def failing(*args, **kwargs):
        if threading.get_ident() != main:
            raise RuntimeError('a kernel went wrong\nsecond line')
        return scan(*args, **kwargs)

    shared.scan = failing
    casts = ScanThreads(shared, 2, chunk=4)
    before = {t.ident for t in threading.enumerate()}
    try:
        for due in (np.arange(N), np.arange(N)):
            expected = one.scan(poses, due)
            casts.start(poses, due)
            assert casts.finish().tobytes() == expected.tobytes()
        assert casts.failure == 'RuntimeError: a kernel went wrong'
        assert casts.take_failure() == casts.failure and casts.take_failure() is None
        assert not [t for t in threading.enumerate()
                    if t.name.startswith('scan') and t.ident not in before]
    finally:
        casts.close()


def test_an_error_in_a_cast_propagates_as_world_scans_once_the_workers_finish() -> None:
    """A bad index raises as World.scan would (after the workers stop); the next tick casts."""
    _, shared, poses = _worlds()
    casts = ScanThreads(shared, 2)
    bad = poses.copy()
    try:
        casts.start(bad, np.array([0, N + 5]))  # an index past the fleet
        with pytest.raises(IndexError):
            casts.finish()
        casts.start(poses, np.arange(N))  # the next tick is a good one
        assert casts.finish().shape == (N, SCAN.angles.size)
    finally:
        casts.close()


def test_close_ends_the_worker_threads_promptly() -> None:
    """The workers exit on close (idle, or after the chunk they hold): no thread is left."""
    _, shared, poses = _worlds()
    casts = ScanThreads(shared, 3)
    casts.start(poses, np.arange(N))
    casts.finish()
    workers = [t for t in threading.enumerate() if t.name.startswith('scan')]
    assert len(workers) == 2
    start = time.monotonic()
    casts.close()
    casts.close()  # twice is harmless
    assert all(not t.is_alive() for t in workers)
    assert time.monotonic() - start < 30.0  # a hang guard, not a speed bound
    casts.start(poses, np.arange(N))  # after close: the caller alone
    assert casts.finish().shape == (N, SCAN.angles.size)


def test_one_thread_starts_none_and_bad_counts_are_refused() -> None:
    """threads=1 is the caller alone; threads or chunk below 1 is a ValueError naming them."""
    _, shared, _ = _worlds(4)
    before = threading.active_count()
    ScanThreads(shared, 1).close()
    assert threading.active_count() == before
    for threads, chunk in ((0, 8), (2, 0)):
        with pytest.raises(ValueError, match='threads .* and chunk .* must be >= 1'):
            ScanThreads(shared, threads, chunk)


def test_the_switch_interval_is_short_while_workers_cast_and_put_back_after() -> None:
    """From start to finish the GIL changes hands within SWITCH_S; then the old interval."""
    _, shared, poses = _worlds()
    seen = []
    scan = shared.scan

    def spy(*args, **kwargs):
        seen.append(sys.getswitchinterval())
        return scan(*args, **kwargs)

    shared.scan = spy
    old = sys.getswitchinterval()
    casts = ScanThreads(shared, 2, chunk=4)
    try:
        casts.start(poses, np.arange(N))
        assert sys.getswitchinterval() == pytest.approx(min(old, SWITCH_S))
        casts.finish()
    finally:
        casts.close()
    assert seen and all(value == pytest.approx(min(old, SWITCH_S)) for value in seen)
    assert sys.getswitchinterval() == old


def test_close_while_a_tick_is_in_flight_still_gives_every_range_and_the_interval_back() -> None:
    """
    Closed between start and finish (a node destroyed mid-tick): the tick's bits, no error.

    close cancels a worker's call that has not begun; finish then cast that share on the
    caller (it raised CancelledError and left the switch interval at SWITCH_S before).
    """
    one, shared, poses = _worlds()
    old = sys.getswitchinterval()
    for _ in range(5):
        casts = ScanThreads(shared, 2)
        expected = one.scan(poses, np.arange(N))
        casts.start(poses, np.arange(N))
        assert casts.finish().tobytes() == expected.tobytes()  # the worker idle now
        expected = one.scan(poses, np.arange(N))
        casts.start(poses, np.arange(N))
        casts.close()
        assert casts.finish().tobytes() == expected.tobytes()
        assert sys.getswitchinterval() == old
        assert casts.failure is None


def test_the_switch_interval_is_put_back_when_waiting_for_the_workers_is_interrupted() -> None:
    """
    A signal's exception while finish waits for a worker (SIGINT's KeyboardInterrupt).

    The interval is put back all the same (before, the exception left it at SWITCH_S).
    """
    _, shared, poses = _worlds()
    scan = shared.scan
    main = threading.main_thread().ident

    class Interrupted(Exception):
        pass

    def interrupt(signum, frame):
        raise Interrupted()

    def waiting() -> bool:  # the main thread is blocked in a wait in finish (for the worker)
        frame = sys._current_frames().get(main)
        names = []
        while frame is not None:
            names.append(frame.f_code.co_name)
            frame = frame.f_back
        return names[:1] == ['wait'] and 'finish' in names

    entered = threading.Event()

    def slow(*args, **kwargs):
        if threading.get_ident() == main:
            entered.wait(30.0)  # the worker holds a chunk before the caller casts its own
        else:
            entered.set()
            deadline = time.monotonic() + 30.0
            while not waiting() and time.monotonic() < deadline:
                time.sleep(0.001)
            signal.pthread_kill(main, signal.SIGUSR1)
        return scan(*args, **kwargs)

    old = sys.getswitchinterval()
    previous = signal.signal(signal.SIGUSR1, interrupt)
    casts = ScanThreads(shared, 2, chunk=1)
    try:
        casts.start(poses, np.arange(N))  # the worker thread begins
        casts.finish()
        shared.scan = slow
        casts.start(poses, np.arange(N))
        with pytest.raises(Interrupted):
            casts.finish()
        assert sys.getswitchinterval() == old
    finally:
        casts.close()
        signal.signal(signal.SIGUSR1, previous)
        sys.setswitchinterval(old)


def test_two_fleets_casting_at_once_put_the_interval_back_when_both_are_done() -> None:
    """
    Two nodes' casts overlapping (two executors' threads in one process): the interval is one.

    The switch interval is the process's: it stays short while either casts and is put back
    when the last finishes. Failed before: the second start kept SWITCH_S as the interval to
    put back, so it was left at 0.2 ms for good.
    """
    _, a, poses = _worlds()
    _, b, _ = _worlds()
    old = sys.getswitchinterval()
    first, second = ScanThreads(a, 2), ScanThreads(b, 2)
    try:
        first.start(poses, np.arange(N))
        second.start(poses, np.arange(N))
        first.finish()
        assert sys.getswitchinterval() == pytest.approx(min(old, SWITCH_S))  # b still casts
        second.finish()
        assert sys.getswitchinterval() == old
    finally:
        first.close()
        second.close()
        sys.setswitchinterval(old)


def test_a_worker_that_raises_while_the_callers_cast_raises_too_is_still_reported() -> None:
    """
    Both raise in one tick: the caller's error propagates, and the worker's is one line.

    The workers stop for good then, as after a worker's error alone, and the next tick casts
    on the caller. Failed before: the worker's error was dropped with the caller's, and the
    workers took no more chunks, with no line saying so.
    """
    one, shared, poses = _worlds()
    scan = shared.scan
    main = threading.get_ident()

    def failing(*args, **kwargs):
        if threading.get_ident() != main:
            raise RuntimeError('a kernel went wrong')
        return scan(*args, **kwargs)

    shared.scan = failing
    casts = ScanThreads(shared, 2, chunk=4)
    try:
        casts.start(poses, np.append(np.arange(N), N + 5))  # the caller's first chunk: bad
        with pytest.raises(IndexError):
            casts.finish()
        assert casts.take_failure() == 'RuntimeError: a kernel went wrong'
        expected = one.scan(poses, np.arange(N))
        casts.start(poses, np.arange(N))
        assert casts.finish().tobytes() == expected.tobytes()
    finally:
        casts.close()


def test_a_tick_after_an_interrupted_finish_is_not_written_by_its_workers() -> None:
    """
    A finish interrupted while a worker holds its chunk: the next tick's ranges are its own.

    The worker still casting the old tick's chunk ends it before the next tick begins.
    Failed before: it wrote the old poses' ranges into the next tick's rows once its cast
    returned, after the next tick's own casts (rows 0 .. 19 of the robots at the old poses).
    """
    one, shared, poses = _worlds()
    moved = poses.copy()
    moved[:, 2] += 1.0
    scan = shared.scan
    main = threading.main_thread().ident
    state = {'stale': None}
    again = threading.Event()

    class Interrupted(Exception):
        pass

    def interrupt(signum, frame):
        raise Interrupted()

    def waiting() -> bool:  # the main thread is blocked in a wait in finish
        frame = sys._current_frames().get(main)
        names = []
        while frame is not None:
            names.append(frame.f_code.co_name)
            frame = frame.f_back
        return names[:1] == ['wait'] and 'finish' in names

    def until(condition) -> None:
        deadline = time.monotonic() + 30.0
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.001)

    def slow(*args, **kwargs):
        me = threading.get_ident()
        if me == main or state['stale'] not in (None, me):
            return scan(*args, **kwargs)
        if state['stale'] is None:  # the first worker's first chunk: the one interrupted
            state['stale'] = me
            until(waiting)
            out = scan(*args, **kwargs)
            signal.pthread_kill(main, signal.SIGUSR1)
            if again.wait(2.0):  # the next tick began without waiting for this chunk
                until(waiting)
            state['stale'] = -1
            return out
        return scan(*args, **kwargs)

    old = sys.getswitchinterval()
    previous = signal.signal(signal.SIGUSR1, interrupt)
    casts = ScanThreads(shared, 3)
    try:
        casts.start(poses, np.arange(N))  # the worker threads begin
        casts.finish()
        one.scan(poses, np.arange(N))
        shared.scan = slow
        casts.start(poses, np.arange(N))
        with pytest.raises(Interrupted):
            casts.finish()  # no scan counted: the next tick draws this tick's noise
        shared.scan = scan
        casts.start(moved, np.arange(N))
        again.set()
        assert casts.finish().tobytes() == one.scan(moved, np.arange(N)).tobytes()
    finally:
        casts.close()
        signal.signal(signal.SIGUSR1, previous)
        sys.setswitchinterval(old)


def test_one_thread_casts_a_tick_in_one_call_as_world_scan_does() -> None:
    """
    With no worker the caller casts every robot due in one World.scan call.

    A cast costs per call in proportion to the fleet (every other robot's disc), so chunks on
    one thread only added calls: 20 % more CPU per scan in bench/world.py at 300 robots.
    Failed before: the caller took shrinking chunks (5 calls for 120 robots).
    """
    one, shared, poses = _worlds()
    calls = []
    scan = shared.scan

    def spy(*args, **kwargs):
        calls.append(1)
        return scan(*args, **kwargs)

    shared.scan = spy
    casts = ScanThreads(shared, 1, chunk=8)
    try:
        casts.start(poses, np.arange(N))
        got = casts.finish()
    finally:
        casts.close()
    assert len(calls) == 1
    assert got.tobytes() == one.scan(poses, np.arange(N)).tobytes()
