"""
A tick's scans shared between the calling thread and worker threads: the same ranges, sooner.

The scans of one tick are independent of each other (:meth:`.world.World.scan` of a share of
the robots due gives those robots' rows of the whole call, bit for bit: each beam is its own
ray, each robot's noise its own stream), and the compiled kernels release the GIL
(:mod:`.raycast_jit`, ``nogil``). So :class:`ScanThreads` casts a tick in two halves of time:

1. :meth:`ScanThreads.start`, after the step, on the new poses: the workers begin casting
   the robots due, in chunks taken from the front of the list;
2. the caller does other work meanwhile (the nodes publish odometry, joint states and tf);
3. :meth:`ScanThreads.finish`: the caller casts chunks from the back of the list until the
   two ends meet, waits for the chunks the workers hold, counts every robot's scan once
   (:meth:`.world.World.advance_scans`) and returns the ``(M, B)`` ranges that one
   :meth:`~.world.World.scan` call would have returned.

The chunks shrink as the list empties (a share of what is left, at least ``chunk`` robots),
so the ends meet within a small chunk whatever the meanwhile costs: no split to tune. Outputs
and stamps are those of one thread; only the wall time of a tick changes. On one core the
threads take turns (a switch or two per tick). With numpy alone (no numba) the cast holds the
GIL for most of its time (Python between the array operations), so a worker overlaps less.

**The GIL between the kernels.** A worker needs the GIL for the Python around its kernels (a
few short stretches per chunk), and a thread waiting for it gets it only when the holder lets
go: at once if the holder waits or calls code that releases it, else after the interpreter's
switch interval (5 ms by default). The caller's meanwhile is mostly Python (the nodes' publish
loops), so with 5 ms a worker waited most of the meanwhile before its first chunk. From
:meth:`ScanThreads.start` to the end of :meth:`ScanThreads.finish` the interval is
:data:`SWITCH_S` (``sys.setswitchinterval``), then put back as it was (the interval is the
process's: while two nodes' casts overlap, until the last one finishes).

A worker that raises is not lost and does not hang :meth:`finish`: its unfinished chunk is cast
on the calling thread, the workers stop for good (every later tick casts on the caller alone,
as with ``threads=1``), and :attr:`failure` says what happened in one line, once, for the
caller to report. An exception of the caller's own cast propagates as ``World.scan``'s would,
after the workers' chunks are done (a worker's in the same tick is still said and stops
them). :meth:`close` ends the workers (idle between ticks; they finish what they hold first);
closed between :meth:`~ScanThreads.start` and :meth:`~ScanThreads.finish`, the tick's share
of a worker that had not begun is cast by the caller.
"""

from concurrent.futures import CancelledError, Future, ThreadPoolExecutor, wait
import math
import sys
import threading
from typing import List, Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

#: The fewest robots a thread takes at once (about 0.5 ms of casting in the 160 m hall).
CHUNK = 8
#: The interpreter's switch interval while workers cast, s (Python's default: 5 ms).
SWITCH_S = 0.0002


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

    :param world: the :class:`.world.World` whose :meth:`~.world.World.scan` is called.
    :param threads: how many threads share a tick's cast, the caller included; 1: the caller
        alone (no worker thread is started).
    :param chunk: the fewest robots a thread takes at once.
    :raises ValueError: on ``threads`` or ``chunk`` below 1.
    """

    def __init__(self, world, threads: int = 2, chunk: int = CHUNK) -> None:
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
        self._lock = threading.Lock()
        self._futures: List[Future] = []
        self._poses = np.zeros((0, 3))
        self._due = np.zeros(0, dtype=np.int64)
        self._out = np.zeros((0, 0))
        self._front = self._back = 0
        self._lost: List[Tuple[int, int]] = []
        self._stop = False  # a worker failed: the workers take no more chunks
        self._switch = False  # whether this tick's cast holds the interval short

    def start(self, poses: ArrayLike, robots: ArrayLike) -> None:
        """
        Begin casting ``robots`` from ``poses`` on the workers; :meth:`finish` must follow.

        :param poses: ``(N, 3)`` true poses of every robot (copied: the caller may go on).
        :param robots: the robots due (indices), as for :meth:`.world.World.scan`.
        """
        if self._futures:  # a finish interrupted while it waited: those chunks end first
            wait(self._futures)
        self._poses = np.array(np.atleast_2d(poses), dtype=float)
        self._due = np.asarray(robots, dtype=np.int64).reshape(-1)
        self._out = np.empty((self._due.size, self.world.beam_angles.size))
        self._front, self._back = 0, self._due.size
        self._lost = []
        self._futures = []
        if self._pool is not None and self._due.size:
            if not self._switch:
                _SWITCH.shorten()
                self._switch = True
            self._futures = [self._pool.submit(self._work) for _ in range(self.threads - 1)]

    def finish(self) -> np.ndarray:
        """
        Cast what is left on this thread, wait for the workers; return the ``(M, B)`` ranges.

        :returns: the rows of the robots given to :meth:`start`, in their order, as one
            :meth:`.world.World.scan` call returns them; each robot's scan counted once.
        """
        try:
            while True:
                got = self._claim(front=False)
                if got is None:
                    break
                self._cast(*got)
        finally:
            errors = []
            try:
                for future in self._futures:  # waits for the chunks they hold
                    try:
                        errors.append(future.exception())
                    except CancelledError:  # closed before it began: the caller cast its share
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
        for a, b in self._lost:
            self._cast(a, b)
        self.world.advance_scans(self._due)
        out, self._out = self._out, np.zeros((0, 0))
        return out

    def take_failure(self) -> Optional[str]:
        """Return :attr:`failure` the first time it is set (to be reported once), else None."""
        if self.failure is None or self._reported:
            return None
        self._reported = True
        return self.failure

    def close(self) -> None:
        """End the workers: each finishes the chunk it holds, takes no other, and exits."""
        pool, self._pool = self._pool, None
        self._stop = True
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def _claim(self, front: bool) -> Optional[Tuple[int, int]]:
        """Take the next chunk from the front (a worker) or the back (the caller)."""
        with self._lock:
            left = self._back - self._front
            if left <= 0 or (front and self._stop):
                return None
            # alone (no worker, or the workers stopped), the caller takes the rest in one call:
            # a cast has a cost per call that grows with the fleet (the other robots' discs)
            alone = not front and (self._pool is None or self._stop)
            size = left if alone else \
                min(left, max(self._chunk, math.ceil(left / (2 * self.threads))))
            if front:
                self._front += size
                return self._front - size, self._front
            self._back -= size
            return self._back, self._back + size

    def _cast(self, a: int, b: int) -> None:
        self._out[a:b] = self.world.scan(self._poses, self._due[a:b], advance=False)

    def _work(self) -> None:
        """Cast chunks from the front until the ends meet (a worker); an error keeps its chunk."""
        while True:
            got = self._claim(front=True)
            if got is None:
                return
            try:
                self._cast(*got)
            except BaseException:
                with self._lock:
                    self._lost.append(got)  # the caller casts it again
                    self._stop = True  # and the rest: the workers take no more
                raise
