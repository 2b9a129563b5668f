"""
A tick's scans cast on several threads (core.scan_threads): the same bytes as on one, or a line.

No ROS. The fleets are random robots in the warehouse (seen by each other, with noise), cast
by one ``World.scan`` call and by :class:`ScanThreads` with 1 to 4 threads and several chunk
sizes, on numba and on numpy: the ranges must be the same bits, and so must the noise of the
scans that follow (each robot's scan counted once). A worker's share is one call of
:meth:`~diffdrive_ros.core.raycast.CastPlan.share` (one kernel call), which the tests replace
to make a worker fail, wait or report. A worker that raises is reported in one line, its share
cast on the caller, and the workers stop; close ends the worker threads.
"""

from pathlib import Path
import signal
import sys
import threading
import time

from diffdrive_ros.core import raycast
from diffdrive_ros.core.scan_threads import AUTO_FROM, ScanThreads, SWITCH_S, thread_count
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
    """Run the world's casts on numpy or numba (``raycast.plan``'s ``jit``)."""
    plan = raycast.plan
    monkeypatch.setattr(raycast, 'plan', lambda *a, **k: plan(*a, **{**k, 'jit': request.param}))
    return request.param


class _Interrupted(Exception):
    """What the tests' SIGUSR1 raises in the main thread (a signal's exception, as SIGINT's)."""


def _interrupt(signum, frame) -> None:
    raise _Interrupted()


def _waiting_in_finish(ident: int) -> bool:
    """Whether thread ``ident`` is blocked in a wait inside ScanThreads.finish."""
    frame = sys._current_frames().get(ident)
    names = []
    while frame is not None:
        names.append(frame.f_code.co_name)
        frame = frame.f_back
    return names[:1] == ['wait'] and 'finish' in names


def _replace_share(monkeypatch: pytest.MonkeyPatch, fn) -> None:
    """Make every thread's share call ``fn(share, plan, side)``, ``share`` the real one."""
    share = raycast.CastPlan.share
    monkeypatch.setattr(raycast.CastPlan, 'share', lambda self, side: fn(share, self, side))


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


def test_a_worker_that_raises_is_one_line_its_chunk_cast_here_and_the_workers_stop(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    A worker's share raises: the tick still returns every range, exact.

    The failure is one line, given once by take_failure; the worker thread has ended, and the
    next tick casts on the caller alone, as with one thread.
    """
    one, shared, poses = _worlds()
    main = threading.get_ident()

    def failing(share, plan, side):
        if threading.get_ident() != main:
            raise RuntimeError('a kernel went wrong\nsecond line')
        return share(plan, side)

    _replace_share(monkeypatch, failing)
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


def test_an_error_in_a_cast_propagates_as_world_scans_and_the_next_tick_casts() -> None:
    """A bad index raises as World.scan would (in the plan, at start); the next tick casts."""
    _, shared, poses = _worlds()
    casts = ScanThreads(shared, 2)
    bad = poses.copy()
    try:
        with pytest.raises(IndexError):
            casts.start(bad, np.array([0, N + 5]))  # an index past the fleet
        with pytest.raises(RuntimeError, match='finish without a start'):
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


def test_the_switch_interval_is_short_while_workers_cast_and_put_back_after(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """From start to finish the GIL changes hands within SWITCH_S; then the old interval."""
    _, shared, poses = _worlds()
    seen = []

    def spy(share, plan, side):
        seen.append(sys.getswitchinterval())
        return share(plan, side)

    _replace_share(monkeypatch, spy)
    old = sys.getswitchinterval()
    casts = ScanThreads(shared, 2, chunk=4)
    try:
        casts.start(poses, np.arange(N))
        assert sys.getswitchinterval() == pytest.approx(min(old, SWITCH_S))
        casts.finish()
    finally:
        casts.close()
    assert len(seen) == 2  # the worker's share and the caller's
    assert all(value == pytest.approx(min(old, SWITCH_S)) for value in seen)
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


def test_the_switch_interval_is_put_back_when_waiting_for_the_workers_is_interrupted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    A signal's exception while finish waits for a worker (SIGINT's KeyboardInterrupt).

    The interval is put back all the same (before, the exception left it at SWITCH_S).
    """
    _, shared, poses = _worlds()
    main = threading.main_thread().ident

    def waiting() -> bool:  # the main thread is blocked in a wait in finish (for a worker)
        return _waiting_in_finish(main)

    entered = threading.Event()

    def slow(share, plan, side):
        if threading.get_ident() == main:
            entered.wait(30.0)  # the worker is in its share before the caller casts its own
        else:
            entered.set()
            deadline = time.monotonic() + 30.0
            while not waiting() and time.monotonic() < deadline:
                time.sleep(0.001)
            signal.pthread_kill(main, signal.SIGUSR1)
        return share(plan, side)

    old = sys.getswitchinterval()
    previous = signal.signal(signal.SIGUSR1, _interrupt)
    casts = ScanThreads(shared, 2, chunk=1)
    try:
        casts.start(poses, np.arange(N))  # the worker thread begins
        casts.finish()
        _replace_share(monkeypatch, slow)
        casts.start(poses, np.arange(N))
        with pytest.raises(_Interrupted):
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


def test_a_worker_that_raises_while_the_callers_cast_raises_too_is_still_reported(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    Both raise in one tick: the caller's error propagates, and the worker's is one line.

    The workers stop for good then, as after a worker's error alone, and the next tick casts
    on the caller. Failed before its fix, when threads shared chunks of World.scan calls: the
    worker's error was dropped with the caller's, and the workers took no more chunks, with no
    line saying so.
    """
    one, shared, poses = _worlds()
    main = threading.get_ident()
    failing = {'on': True}

    def fail(share, plan, side):
        if failing['on']:
            if threading.get_ident() != main:
                raise RuntimeError('a kernel went wrong')
            raise IndexError('the cast of the caller went wrong')
        return share(plan, side)

    _replace_share(monkeypatch, fail)
    casts = ScanThreads(shared, 2, chunk=4)
    try:
        casts.start(poses, np.arange(N))
        with pytest.raises(IndexError):
            casts.finish()
        assert casts.take_failure() == 'RuntimeError: a kernel went wrong'
        failing['on'] = False
        expected = one.scan(poses, np.arange(N))
        casts.start(poses, np.arange(N))
        assert casts.finish().tobytes() == expected.tobytes()
    finally:
        casts.close()


def test_a_tick_after_an_interrupted_finish_is_not_written_by_its_workers(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    A finish interrupted while a worker holds its chunk: the next tick's ranges are its own.

    The worker still casting the old tick's share ends it before the next tick begins (and a
    share writes only its own tick's plan). Failed before its fix, when threads shared chunks
    of World.scan calls: a worker wrote the old poses' ranges into the next tick's rows once
    its cast returned, after the next tick's own casts (rows 0 .. 19, at the old poses).
    """
    one, shared, poses = _worlds()
    moved = poses.copy()
    moved[:, 2] += 1.0
    real_share = raycast.CastPlan.share
    main = threading.main_thread().ident
    state = {'stale': None}
    again = threading.Event()

    def waiting() -> bool:  # the main thread is blocked in a wait in finish (for a worker)
        return _waiting_in_finish(main)

    def until(condition) -> None:
        deadline = time.monotonic() + 30.0
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.001)

    def slow(share, plan, side):
        me = threading.get_ident()
        if me == main or state['stale'] not in (None, me):
            return share(plan, side)
        if state['stale'] is None:  # the first worker's share: the one interrupted
            state['stale'] = me
            until(waiting)
            out = share(plan, side)
            signal.pthread_kill(main, signal.SIGUSR1)
            if again.wait(2.0):  # the next tick began without waiting for this chunk
                until(waiting)
            state['stale'] = -1
            return out
        return share(plan, side)

    old = sys.getswitchinterval()
    previous = signal.signal(signal.SIGUSR1, _interrupt)
    casts = ScanThreads(shared, 3)
    try:
        casts.start(poses, np.arange(N))  # the worker threads begin
        casts.finish()
        one.scan(poses, np.arange(N))
        _replace_share(monkeypatch, slow)
        casts.start(poses, np.arange(N))
        with pytest.raises(_Interrupted):
            casts.finish()  # no scan counted: the next tick draws this tick's noise
        monkeypatch.setattr(raycast.CastPlan, 'share', real_share)
        casts.start(moved, np.arange(N))
        again.set()
        assert casts.finish().tobytes() == one.scan(moved, np.arange(N)).tobytes()
    finally:
        casts.close()
        signal.signal(signal.SIGUSR1, previous)
        sys.setswitchinterval(old)


@pytest.mark.skipif(not raycast.jit_available(), reason='numba is not installed here')
@pytest.mark.parametrize('threads', [1, 2, 3])
def test_a_tick_is_prepared_once_and_each_thread_casts_it_in_one_kernel_call(
        monkeypatch: pytest.MonkeyPatch, threads: int) -> None:
    """
    One plan a tick (World.scan_plan), one kernel call per thread, and one to finish.

    Preparing a cast costs in proportion to the fleet (every robot's disc, the broad phase),
    and each kernel call needs the GIL. Failed before (964e4ab): a thread called World.scan
    per chunk, each call preparing the whole fleet again, and the chunks shrank as the list
    emptied (12 calls for 120 robots on two threads): 40 to 60 % more CPU per scan with two
    threads in bench/world.py.
    """
    one, shared, poses = _worlds()
    plans, runs = [], []
    scan_plan = shared.scan_plan
    shared.scan_plan = lambda *a, **k: plans.append(1) or scan_plan(*a, **k)
    run = raycast.CastPlan._run
    monkeypatch.setattr(raycast.CastPlan, '_run',
                        lambda self, side: runs.append(side) or run(self, side))
    casts = ScanThreads(shared, threads, chunk=1)
    try:
        casts.start(poses, np.arange(N))
        got = casts.finish()
    finally:
        casts.close()
    assert plans == [1]
    assert sorted(runs) == sorted([0] * (threads - 1) + [1] * (threads > 1) + [2])
    assert got.tobytes() == one.scan(poses, np.arange(N)).tobytes()


@pytest.mark.skipif(not raycast.jit_available(), reason='numba is not installed here')
def test_the_worker_casts_while_the_caller_does_other_work() -> None:
    """
    Between start and finish the worker casts the tick on its own (the GIL is not held).

    The caller only waits here (its "meanwhile"); the worker's one kernel call casts every
    chunk, and finish has nothing left to cast but returns the same bits.
    """
    one, shared, poses = _worlds()
    casts = ScanThreads(shared, 2, chunk=2)
    try:
        casts.start(poses, np.arange(N))
        deadline = time.monotonic() + 30.0
        while not all(f.done() for f in casts._futures) and time.monotonic() < deadline:
            time.sleep(0.001)
        assert casts._plan._done.all()
        assert casts.finish().tobytes() == one.scan(poses, np.arange(N)).tobytes()
    finally:
        casts.close()


@pytest.mark.skipif(not raycast.jit_available(), reason='numba is not installed here')
def test_a_pool_shut_down_between_two_workers_submits_is_waited_for_by_finish(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    The pool refuses the second worker's share (closed on another thread meanwhile).

    finish still waits for the worker that did start, and the interval stays short until it
    has. Failed on s9-plan: start's list of futures was built in one expression, so the first
    future was dropped with the error; finish cast the tick alone and returned while that
    worker was still to cast, the interval already put back.
    """
    from concurrent.futures import ThreadPoolExecutor
    one, shared, poses = _worlds()
    submit = ThreadPoolExecutor.submit
    calls = []

    def second_refused(pool, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError('cannot schedule new futures after shutdown')
        return submit(pool, *args, **kwargs)

    back = threading.Event()
    worker = {}

    def share(real, plan, side):
        if threading.get_ident() == threading.main_thread().ident:
            back.set()
        else:
            back.wait(2.0)  # until the caller casts its end (never, on s9-plan)
            worker['interval'] = sys.getswitchinterval()
        real(plan, side)
        if threading.get_ident() != threading.main_thread().ident:
            worker['done'] = True

    monkeypatch.setattr(ThreadPoolExecutor, 'submit', second_refused)
    _replace_share(monkeypatch, share)
    old = sys.getswitchinterval()
    casts = ScanThreads(shared, 3)
    try:
        casts.start(poses, np.arange(N))
        assert casts.finish().tobytes() == one.scan(poses, np.arange(N)).tobytes()
        assert worker.get('done')  # the worker it started has ended
        assert worker['interval'] == pytest.approx(min(old, SWITCH_S))
        assert sys.getswitchinterval() == old
    finally:
        casts.close()


@pytest.mark.parametrize('threads', [1, 2])
def test_a_tick_with_no_robot_due_gives_no_rows_with_noise_on(threads: int) -> None:
    """
    An empty list started and finished gives ``(0, B)`` ranges, as on 964e4ab and World.scan.

    Failed on s9-plan: finish now reads the noise of the rows (World.scan_ranges), whose
    reshape of zero robots' draws to ``(0, -1)`` raised ValueError (World.scan of no robot
    with noise raised so on 964e4ab too).
    """
    one, shared, poses = _worlds()
    casts = ScanThreads(shared, threads)
    try:
        casts.start(poses, np.zeros(0, np.int64))
        assert casts.finish().shape == (0, SCAN.angles.size)
        assert one.scan(poses, np.zeros(0, np.int64)).shape == (0, SCAN.angles.size)
    finally:
        casts.close()


def test_auto_threads_are_two_for_a_fleet_on_two_cores_else_one() -> None:
    """scan.threads 0: 2 with two cores and AUTO_FROM robots or more; a number is itself."""
    assert AUTO_FROM == 16
    assert thread_count(0, AUTO_FROM, cores=2) == 2
    assert thread_count(0, 1000, cores=8) == 2
    assert thread_count(0, AUTO_FROM - 1, cores=2) == 1  # a worker for a scan or two a tick
    assert thread_count(0, 1000, cores=1) == 1  # one core: the worker would only take turns
    assert thread_count(0, 1) == 1  # base_node, on this machine
    assert thread_count(1, 1000, cores=8) == 1 and thread_count(3, 1, cores=1) == 3


def test_auto_threads_are_one_where_numba_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    """
    scan.threads 0 without numba: 1, since no plan is threadable there (numpy casts).

    Failed on s9-plan: auto gave 2 for 1000 robots on two cores without numba, so a worker
    thread stood idle (every tick cast on the tick's thread alone, in one call) and the
    ready line said ``on 2 threads``.
    """
    monkeypatch.setattr(raycast, 'jit_available', lambda: False)
    assert thread_count(0, 1000, cores=2) == 1
    assert thread_count(2, 1000, cores=2) == 2  # asked for: as given
