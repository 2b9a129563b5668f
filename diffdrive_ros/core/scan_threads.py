"""
A tick's scans shared between the calling thread and worker threads: the same ranges, sooner.

The scans of one tick are independent of each other (each beam is its own ray, each robot's
noise its own stream), and the compiled kernels release the GIL (:mod:`.raycast_jit`,
``nogil``). So :class:`ScanThreads` casts a tick in two halves of time:

1. :meth:`ScanThreads.start`, after the step, on the new poses: the tick's cast is prepared
   on the caller (:meth:`.world.World.scan_plan`: the arrays, the beams' directions, the
   discs' broad phase), and the workers begin casting it, each in **one** call of the compiled
   kernel (:func:`.raycast_jit.cast_share`) that holds no GIL until it returns;
2. the caller does other work meanwhile (the nodes publish odometry, joint states and tf);
3. :meth:`ScanThreads.finish`: the caller casts from the other end of the list, in the same
   kernel, until every chunk of sensors is claimed, waits for the workers, casts any chunk not
   done (:meth:`.raycast.CastPlan.finish`), and returns what one :meth:`~.world.World.scan`
   call would have returned (:meth:`.world.World.scan_ranges`: noise, REP 117; each robot's
   scan counted once).

The threads claim chunks of :data:`.raycast.CHUNK` sensors inside the kernel, so the ends meet
within a chunk whatever the meanwhile costs (no split to tune), and a worker costs no
interpreter time per chunk: the whole tick's preparation is done once, as for one thread.
Outputs and stamps are those of one thread; only the wall time of a tick changes. With numpy
alone (no numba), or compiled discs on beams that are not at increasing angles, the plan is not
threadable (:attr:`.raycast.CastPlan.threadable`): the caller casts the tick in one call, as
with ``threads=1``.

**The GIL around the kernels.** A worker needs the GIL twice a tick (to enter its kernel, and
when it returns), and a thread waiting for it gets it only when the holder lets go: at once if
the holder waits or calls code that releases it, else after the interpreter's switch interval
(5 ms by default). The caller's meanwhile is mostly Python (the nodes' publish loops), so with
5 ms a worker could wait most of the meanwhile before it began. From :meth:`ScanThreads.start`
to the end of :meth:`ScanThreads.finish` the interval is :data:`SWITCH_S`
(``sys.setswitchinterval``), then put back as it was (the interval is the process's: while two
nodes' casts overlap, until the last one finishes).

A worker that raises is not lost and does not hang :meth:`finish`: the chunks it did not cast
are cast on the calling thread, the workers stop for good (every later tick casts on the caller
alone, as with ``threads=1``), and :attr:`failure` says what happened in one line, once, for the
caller to report. An exception of the caller's own cast propagates as ``World.scan``'s would,
after the workers are done (a worker's in the same tick is still said and stops them).
:meth:`close` ends the workers (idle between ticks; they finish what they hold first); closed
between :meth:`~ScanThreads.start` and :meth:`~ScanThreads.finish`, the tick's share of a worker
that had not begun is cast by the caller.
"""

from concurrent.futures import CancelledError, Future, ThreadPoolExecutor, wait
import os
import sys
import threading
from typing import List, Optional

import numpy as np
from numpy.typing import ArrayLike

from . import raycast

#: The fewest robots for which ``scan.threads: 0`` (auto) starts a worker: four chunks.
AUTO_FROM = 4 * raycast.CHUNK
#: The interpreter's switch interval while workers cast, s (Python's default: 5 ms).
SWITCH_S = 0.0002
#: The end of the list the workers cast from, and the caller's end (:mod:`.raycast_jit`).
FRONT, BACK = 0, 1


def thread_count(requested: int, robots: int, cores: Optional[int] = None) -> int:
    """
    Return the threads to cast with for ``scan.threads``: itself, or for 0 (auto) 1 or 2.

    Auto is 2 where the process may run on two cores or more (its CPU affinity), there are
    at least :data:`AUTO_FROM` robots and numba imports, else 1: a worker for a scan or two a
    tick costs its hand-overs and casts nothing the tick's thread would not, and with numpy
    alone no plan is threadable (:attr:`.raycast.CastPlan.threadable`), so it casts nothing.
    Not the default (``scan.threads`` is 1): in ``bench/world.py`` on this project's two
    shared cores two threads gave from 91 % of the ticks against 55 % for one (a run with the
    commanding peer taking a core) to 82 % against 98 % (with the peer at a third of a core),
    the CPU per scan 1.6 times one thread's: the two cores do not cast as two here.

    :param requested: the parameter's value, >= 0.
    :param robots: the robots the node scans.
    :param cores: the cores the process may run on (default: ``os.sched_getaffinity``).
    """
    if requested > 0:
        return int(requested)
    if not raycast.jit_available():
        return 1
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):  # not Linux
            cores = os.cpu_count() or 1
    return 2 if cores >= 2 and robots >= AUTO_FROM else 1


class _SwitchInterval:
    """
    The process's switch interval, shortened while any :class:`ScanThreads` casts.

    The interval is one per process, so two nodes' casts that overlap (two executors' threads)
    share it: the first start keeps the interval to put back, the last finish puts it back.
    """

    def __init__(self) -> None:
        """Hold no cast."""
        self._lock = threading.Lock()
        self._casts = 0
        self._saved = 0.0

    def shorten(self) -> None:
        """Begin a cast: the interval at most :data:`SWITCH_S`."""
        with self._lock:
            if not self._casts:
                self._saved = sys.getswitchinterval()
                sys.setswitchinterval(min(self._saved, SWITCH_S))
            self._casts += 1

    def restore(self) -> None:
        """End a cast: the interval before the first one, if it was the last."""
        with self._lock:
            self._casts -= 1
            if not self._casts:
                sys.setswitchinterval(self._saved)


#: The one per process (as the interval it stands for).
_SWITCH = _SwitchInterval()


class ScanThreads:
    """
    Cast the robots due at a tick on the caller and ``threads - 1`` workers (see the module).

    :param world: the :class:`.world.World` whose :meth:`~.world.World.scan_plan` is cast.
    :param threads: how many threads share a tick's cast, the caller included; 1: the caller
        alone (no worker thread is started).
    :param chunk: sensors per chunk a thread claims (:data:`.raycast.CHUNK`).
    :raises ValueError: on ``threads`` or ``chunk`` below 1.
    """

    def __init__(self, world, threads: int = 2, chunk: int = raycast.CHUNK) -> None:
        """Start the workers (idle until :meth:`start`)."""
        if int(threads) < 1 or int(chunk) < 1:
            raise ValueError(f'threads ({threads!r}) and chunk ({chunk!r}) must be >= 1')
        self.world = world
        self.threads = int(threads)
        self._chunk = int(chunk)
        self._pool: Optional[ThreadPoolExecutor] = None
        if self.threads > 1:
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix='scan')
        #: One line on the first exception a worker raised (the workers stopped then), or None.
        self.failure: Optional[str] = None
        self._reported = False
        self._futures: List[Future] = []
        self._plan: Optional[raycast.CastPlan] = None
        self._due = np.zeros(0, dtype=np.int64)
        self._switch = False  # whether this tick's cast holds the interval short

    def start(self, poses: ArrayLike, robots: ArrayLike) -> None:
        """
        Prepare the cast of ``robots`` from ``poses`` and begin it on the workers.

        :meth:`finish` must follow.

        :param poses: ``(N, 3)`` true poses of every robot (read now: the caller may go on).
        :param robots: the robots due (indices), as for :meth:`.world.World.scan`.
        """
        if self._futures:  # a finish interrupted while it waited: those workers end first
            wait(self._futures)
        self._futures = []
        self._plan = None
        self._plan, self._due = self.world.scan_plan(np.array(np.atleast_2d(poses), dtype=float),
                                                     robots, chunk=self._chunk)
        pool = self._pool
        if pool is None or not self._due.size or not self._plan.threadable:
            return
        if not self._switch:
            _SWITCH.shorten()
            self._switch = True
        try:
            for _ in range(self.threads - 1):  # one by one: finish waits for each one started
                self._futures.append(pool.submit(self._plan.share, FRONT))
        except RuntimeError:  # the pool was shut down (interpreter exit, or a close meanwhile)
            if not self._futures:  # none started: the caller casts all
                self._switch = False
                _SWITCH.restore()

    def finish(self) -> np.ndarray:
        """
        Cast what is left on this thread, wait for the workers; return the ``(M, B)`` ranges.

        :returns: the rows of the robots given to :meth:`start`, in their order, as one
            :meth:`.world.World.scan` call returns them; each robot's scan counted once.
        """
        job = self._plan
        if job is None:
            raise RuntimeError('ScanThreads.finish without a start')
        try:
            if self._futures:
                job.share(BACK)
        finally:
            errors = []
            try:
                for future in self._futures:  # waits for the shares they hold
                    try:
                        errors.append(future.exception())
                    except CancelledError:  # closed before it began: the caller casts its share
                        pass
            finally:  # a signal's exception while waiting (SIGINT) puts the interval back too
                self._futures = [f for f in self._futures if not f.done()]  # start waits
                if self._switch:
                    self._switch = False
                    _SWITCH.restore()
            failed = [e for e in errors if e is not None]
            if failed:  # said and stopped even when the caller's own cast raised too
                err = failed[0]
                self.failure = f'{type(err).__name__}: {err}'.splitlines()[0]
                self.close()  # for good: the next ticks cast on this thread alone
        job.finish()  # every chunk not done: all of them with no worker, else normally none
        self._plan = None
        return self.world.scan_ranges(job, self._due)

    def take_failure(self) -> Optional[str]:
        """Return :attr:`failure` the first time it is set (to be reported once), else None."""
        if self.failure is None or self._reported:
            return None
        self._reported = True
        return self.failure

    def close(self) -> None:
        """End the workers: each finishes the share it holds, takes no other, and exits."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
