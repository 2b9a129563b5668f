"""
Batch work over many bags for ``replay`` and ``calibrate``: inputs, parallel runs, summaries.

**Inputs** (:func:`expand_inputs`), in the order given, each bag once:

- a bag: a directory with ``metadata.yaml`` or ``.mcap`` files, or a ``.mcap`` file;
- a directory that is not a bag: every bag below it (searched recursively, sorted by path; a
  bag directory is not searched further);
- a glob pattern (``*``, ``?``, ``[``; ``**`` recursive): the bags it matches;
- any other file: a list file, one input per line (bags, directories or globs, relative to the
  list file's directory; blank lines and ``#`` comments skipped).

**Running** (:func:`run_batch`). Each input is one call of a picklable function. By default the
calls run in local worker processes (``jobs``, default the CPU count, at most one per bag; one
job runs in this process); with ``scheduler`` they are submitted to a Dask cluster through
``dask.distributed`` (an optional dependency). A call that raises, whatever the exception, is
reported as that input's failure (a FAILED row), with the one-line message of the error
(:func:`failure_text`), and the others go on, in this process as in a worker; the outcomes come
back in input order whatever order they finished in, so the results do not depend on how the
work was spread.

**Paths** reach the workers absolute (:func:`expand_inputs` makes them so against the caller's
working directory), but they are not copied: every Dask worker must see the bags, and the
outputs, at the same paths as the caller, on a shared filesystem (NFS, a cluster's shared
home or scratch) or a copy at the same place on every machine. A worker that does not see a
bag reports it as a FAILED row naming the path.
"""

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
from dataclasses import dataclass
import glob
import multiprocessing
import os
from pathlib import Path
import sys
import threading
import time
import traceback
from typing import Any, Callable, List, Optional, Sequence

from diffdrive_ros.bag.errors import BagError

_GLOB_CHARS = set('*?[')
_KNOWN = (KeyError, IndexError, TypeError, RuntimeError, MemoryError)
_HERE = Path(__file__).resolve()
#: How long to try to reach a Dask scheduler.
CONNECT_TIMEOUT = '10s'


class BatchError(BagError):
    """Inputs or a scheduler that a batch cannot run with; the message says which."""


def is_bag(path: Path) -> bool:
    """Return True if ``path`` is a bag: a ``.mcap`` file or a directory holding a bag."""
    if path.is_file():
        return path.suffix == '.mcap'
    return path.is_dir() and ((path / 'metadata.yaml').is_file()
                              or any(path.glob('*.mcap')))


def _bags_below(root: Path) -> List[Path]:
    found: List[Path] = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if here != root and is_bag(here):
            found.append(here)
            dirnames[:] = []
            continue
        dirnames.sort()
        found.extend(here / f for f in sorted(filenames) if f.endswith('.mcap'))
    return sorted(found)


def _expand_one(item: str, base: Path, depth: int, seen_lists: set) -> List[Path]:
    path = Path(item) if Path(item).is_absolute() else base / item
    if _GLOB_CHARS & set(item):
        matches = sorted(Path(p) for p in glob.glob(str(path), recursive=True))
        bags = [m for m in matches if is_bag(m)]
        if not bags:
            raise BatchError(f'{item}: the pattern matches no bag')
        return bags
    if not path.exists():
        raise BatchError(f'{path}: no such file or directory')
    if is_bag(path):
        return [path]
    if path.is_dir():
        bags = _bags_below(path)
        if not bags:
            raise BatchError(f'{path}: a directory with no bag in it')
        return bags
    return _read_list(path, depth, seen_lists)


def _read_list(path: Path, depth: int, seen_lists: set) -> List[Path]:
    key = path.resolve()
    if key in seen_lists or depth > 8:
        raise BatchError(f'{path}: list files include each other')
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as err:
        raise BatchError(f'{path}: not a bag and not a readable list file ({err})') from err
    out: List[Path] = []
    for number, line in enumerate(text.splitlines(), 1):
        entry = line.split('#', 1)[0].strip()
        if not entry:
            continue
        try:
            out.extend(_expand_one(entry, path.parent, depth + 1, seen_lists | {key}))
        except BatchError as err:
            raise BatchError(f'{path}:{number}: {err}') from None
    if not out:
        raise BatchError(f'{path}: a list file with no bag in it')
    return out


def expand_inputs(items: Sequence[str]) -> List[Path]:
    """
    Turn command-line inputs into bags (module docstring), each once, in the order given.

    :param items: bags, directories, glob patterns and list files.
    :returns: the bag paths, absolute (:func:`absolute`), so that workers with another
        working directory find them.
    :raises BatchError: naming an input that is missing or yields no bag.
    """
    bags: List[Path] = []
    seen = set()
    for item in items:
        for bag in _expand_one(item, Path('.'), 0, set()):
            key = bag.resolve()
            if key not in seen:
                seen.add(key)
                bags.append(absolute(bag))
    return bags


def absolute(path: Path) -> Path:
    """
    Return ``path`` made absolute against this process's working directory (not resolved).

    Batch work runs in other processes, possibly on other machines (a Dask worker starts in
    its own directory): a path handed to it must not depend on where the caller stands.
    Symbolic links are kept as given (``os.path.abspath``).

    :param path: a path, relative or absolute.
    """
    return Path(os.path.abspath(path))


def single_bag(items: Sequence[str]) -> bool:
    """Return True if the inputs are exactly one bag given by its path (not a batch)."""
    return len(items) == 1 and not (_GLOB_CHARS & set(items[0])) and is_bag(Path(items[0]))


def bag_name(path: Path) -> str:
    """Return a bag's name: its directory name, or the ``.mcap`` file's stem."""
    return path.stem if path.is_file() else path.name


@dataclass
class Outcome:
    """
    What one call of a batch gave.

    :param index: the input's position.
    :param item: the input.
    :param value: the call's result (None when it failed).
    :param error: the one-line error (None when it succeeded).
    :param seconds: how long the call took, s.
    """

    index: int
    item: Any
    value: Any = None
    error: Optional[str] = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """Return True if the call succeeded."""
        return self.error is None


def call(fn: Callable[[Any], Any], index: int, item: Any) -> Outcome:
    """
    Run ``fn(item)`` and catch its failure as a one-line error (the unit of batch work).

    :param fn: the work (picklable for processes and Dask).
    :param index: the input's position.
    :param item: the input.
    :returns: the outcome.
    """
    start = time.perf_counter()
    try:
        value = fn(item)
    except Exception as err:  # noqa: B902 - any failure of one item is that item's FAILED row
        return Outcome(index, item, None, failure_text(err), time.perf_counter() - start)
    return Outcome(index, item, value, None, time.perf_counter() - start)


def failure_text(err: BaseException) -> str:
    """
    Return the one-line message of a failed call, the same in this process and in a worker.

    An expected error (bad data: :class:`BagError`, ``ValueError``, ``OSError``) is its own
    message; any other exception is named by type, and one that is not a known kind of
    trouble (``KeyError``, ``IndexError``, ``TypeError``, ``RuntimeError``, ``MemoryError``)
    is called unexpected, with the line it was raised at, for a bug report.

    :param err: the exception.
    """
    text = ' '.join(str(err).split()) or type(err).__name__
    if isinstance(err, (BagError, ValueError, OSError)):
        return text
    text = f'{type(err).__name__}: {text}'
    if isinstance(err, _KNOWN):
        return text
    frames = [f for f in traceback.extract_tb(err.__traceback__)
              if Path(f.filename).resolve() != _HERE]
    where = f' (at {Path(frames[-1].filename).name}:{frames[-1].lineno})' if frames else ''
    return f'unexpected {text}{where}'


class Progress:
    """
    A one-line progress bar on stderr: ``PROG: [####    ] 3/8 bags 1 failed 2.1 s``.

    :param prog: the program name.
    :param total: how many calls.
    :param enabled: draw it (False: say nothing).
    """

    def __init__(self, prog: str, total: int, enabled: bool) -> None:
        """Start the clock."""
        self.prog = prog
        self.total = max(1, total)
        self.enabled = enabled
        self.done = 0
        self.failed = 0
        self._start = time.monotonic()

    def update(self, outcome: Outcome) -> None:
        """Count one finished call and redraw."""
        self.done += 1
        self.failed += 0 if outcome.ok else 1
        if not self.enabled:
            return
        width = 30
        bar = '#' * int(width * self.done / self.total)
        failed = f' {self.failed} failed' if self.failed else ''
        sys.stderr.write(f'\r{self.prog}: [{bar:<{width}}] {self.done}/{self.total} bags'
                         f'{failed} {time.monotonic() - self._start:6.1f} s')
        if self.done >= self.total:
            sys.stderr.write('\n')
        sys.stderr.flush()


def start_method() -> str:
    """
    Return how to start worker processes.

    ``fork`` where it is safe (Linux, and this process runs no other thread: workers start in
    milliseconds with the modules already imported); ``forkserver`` when threads run (a Dask
    client or cluster in this process, an I/O thread), since a forked child could inherit a
    lock another thread holds; ``spawn`` elsewhere.
    """
    if not sys.platform.startswith('linux'):
        return 'spawn'
    return 'fork' if threading.active_count() == 1 else 'forkserver'


def _local(fn: Callable, items: Sequence[Any], jobs: int, progress: Progress) -> List[Outcome]:
    if jobs <= 1 or len(items) <= 1:
        outcomes = []
        for i, item in enumerate(items):
            outcomes.append(call(fn, i, item))
            progress.update(outcomes[-1])
        return outcomes
    context = multiprocessing.get_context(start_method())
    done: List[Optional[Outcome]] = [None] * len(items)
    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=context) as pool:
        futures = {pool.submit(call, fn, i, item): i for i, item in enumerate(items)}
        for future in as_completed(futures):
            i = futures[future]
            try:
                outcome = future.result()
            except Exception as err:  # noqa: B902 - a worker died (e.g. killed): report it
                outcome = Outcome(i, items[i], None, f'worker failed: {type(err).__name__}: '
                                  f'{err}')
            done[i] = outcome
            progress.update(outcome)
    return [o for o in done if o is not None]


def _dask(fn: Callable, items: Sequence[Any], scheduler: str,
          progress: Progress) -> List[Outcome]:
    try:
        from dask.distributed import as_completed as dask_completed, Client
    except ImportError:
        raise BatchError('--scheduler needs dask.distributed: pip install distributed') from None
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise BatchError(f'cannot connect to the Dask scheduler at {scheduler} ({err})') from None
    done: List[Optional[Outcome]] = [None] * len(items)
    try:
        futures = [client.submit(call, fn, i, item, pure=False) for i, item in enumerate(items)]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in dask_completed(futures, loop=client.loop):
            i = index[future.key]
            try:
                outcome = future.result()
            except Exception as err:  # noqa: B902 - a worker lost the task: report it
                outcome = Outcome(i, items[i], None, f'worker failed: {type(err).__name__}: '
                                  f'{err}')
            done[i] = outcome
            progress.update(outcome)
    finally:
        client.close()
    return [o for o in done if o is not None]


def add_batch_arguments(parser: argparse.ArgumentParser, *, work: str, progress_default: str
                        ) -> None:
    """
    Add the options every many-bag tool shares: ``--progress``, ``-j/--jobs``, ``--scheduler``.

    :param parser: the tool's parser.
    :param work: what the tool does to each bag, for the help text (e.g. ``'replay'``).
    :param progress_default: when the progress bar shows by default, for the help text.
    """
    parser.add_argument('--progress', action=argparse.BooleanOptionalAction, default=None,
                        help=f'show or hide the progress bar (default: {progress_default})')
    parser.add_argument('-j', '--jobs', type=int, default=None, metavar='N',
                        help='local worker processes for many bags (default: CPU count)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help=f'{work} many bags on a Dask cluster (dask.distributed), e.g. '
                        'tcp://127.0.0.1:8786; its workers must see the bags (and outputs) at '
                        'the same absolute paths: a shared filesystem')


def run_batch(fn: Callable[[Any], Any], items: Sequence[Any], *, prog: str,
              jobs: Optional[int] = None, scheduler: Optional[str] = None,
              progress: Optional[bool] = None) -> List[Outcome]:
    """
    Run ``fn`` on every item, in local processes or on a Dask cluster (module docstring).

    :param fn: the work; a module-level function (or a ``functools.partial`` of one).
    :param items: the inputs.
    :param prog: the program name, for the progress bar.
    :param jobs: local worker processes (default: the CPU count); 1 runs in this process.
    :param scheduler: a Dask scheduler address (``tcp://127.0.0.1:8786``) or a
        ``dask.distributed`` cluster object; None runs locally.
    :param progress: draw a progress bar on stderr (None: when stderr is a terminal).
    :returns: one outcome per item, in input order.
    :raises BatchError: if ``jobs`` < 1, or the scheduler cannot be used.
    """
    if jobs is not None and jobs < 1:
        raise BatchError(f'--jobs {jobs}: must be at least 1')
    bar = Progress(prog, len(items), sys.stderr.isatty() if progress is None else progress)
    if scheduler is not None:
        return _dask(fn, items, scheduler, bar)
    return _local(fn, items, jobs or os.cpu_count() or 1, bar)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """
    Render rows as a plain-text table with aligned columns (numbers right-aligned).

    :param headers: the column titles.
    :param rows: the cells (anything with ``str``; floats as given).
    :returns: the table, one line per row after the header and a rule.
    """
    cells = [[str(c) for c in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]

    def numeric(text: str) -> bool:
        try:
            float(text)
        except ValueError:
            return False
        return True

    lines = []
    for k, row in enumerate(cells):
        parts = [c.rjust(w) if k and numeric(c) else c.ljust(w) for c, w in zip(row, widths)]
        lines.append('  '.join(parts).rstrip())
        if k == 0:
            lines.append('  '.join('-' * w for w in widths))
    return '\n'.join(lines)
