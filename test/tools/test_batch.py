"""Batch plumbing: inputs (bags, directories, globs, list files), parallel runs, tables."""

from fractions import Fraction
from functools import partial
import math
import os
from pathlib import Path
import subprocess
import sys

from diffdrive_ros.tools import batch
from helpers import ros_env, square_or_fail
import pytest


def _bag(path: Path) -> Path:
    """Make something that looks like a bag directory (the expansion does not read it)."""
    path.mkdir(parents=True)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (path / f'{path.name}_0.mcap').write_bytes(b'')
    return path


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """runs/{a, b, nested/c, loose/d.mcap}, and notes.txt that is no bag."""
    for name in ('a', 'b', 'nested/c'):
        _bag(tmp_path / 'runs' / name)
    (tmp_path / 'runs' / 'loose').mkdir()
    (tmp_path / 'runs' / 'loose' / 'd.mcap').write_bytes(b'')   # a bag without metadata
    (tmp_path / 'runs' / 'notes.txt').write_text('no bag\n')
    return tmp_path


def test_a_directory_of_bags_expands_recursively_in_path_order(tree: Path) -> None:
    """Bags below a directory, sorted; a bag directory is not searched further."""
    bags = batch.expand_inputs([str(tree / 'runs')])
    assert [b.relative_to(tree / 'runs').as_posix() for b in bags] == [
        'a', 'b', 'loose', 'nested/c']


def test_globs_list_files_and_duplicates(tree: Path) -> None:
    """Globs match bags only; list files are read relative to themselves; each bag once."""
    assert [b.name for b in batch.expand_inputs([str(tree / 'runs' / '*')])] == [
        'a', 'b', 'loose']
    assert [b.name for b in batch.expand_inputs([str(tree / 'runs' / '**' / '*.mcap')])] == [
        'a_0.mcap', 'b_0.mcap', 'd.mcap', 'c_0.mcap']
    listing = tree / 'bags.txt'
    listing.write_text('# my runs\nruns/b\n\nruns/nested/*   # the nested ones\nruns/a\n')
    bags = batch.expand_inputs([str(listing), str(tree / 'runs' / 'a')])
    assert [b.name for b in bags] == ['b', 'c', 'a']


@pytest.mark.parametrize('item, message', [
    ('missing', 'no such file'), ('runs/x*', 'matches no bag'), ('empty', 'no bag in it'),
    ('bad.txt', 'bad.txt:1: .*no such file'), ('runs/notes.txt', 'notes.txt:1: '),
])
def test_inputs_that_give_no_bag_are_named(tree: Path, item: str, message: str) -> None:
    """A missing path, an empty glob or directory, a bad list line: one error naming it."""
    (tree / 'empty').mkdir()
    (tree / 'bad.txt').write_text('nowhere\n')
    with pytest.raises(batch.BatchError, match=message):
        batch.expand_inputs([str(tree / item)])


def test_single_bag_is_one_bag_path_only(tree: Path) -> None:
    """Only one bag path given as such is a single run; a directory of bags is a batch."""
    assert batch.single_bag([str(tree / 'runs' / 'a')])
    assert batch.single_bag([str(tree / 'runs' / 'loose' / 'd.mcap')])
    assert batch.single_bag([str(tree / 'runs' / 'loose')])
    assert not batch.single_bag([str(tree / 'runs')])
    assert not batch.single_bag([str(tree / 'runs' / 'a'), str(tree / 'runs' / 'b')])
    assert not batch.single_bag([str(tree / 'runs' / '[a]')])


@pytest.mark.parametrize('jobs', [1, 2, 4])
@pytest.mark.slow
def test_outcomes_come_back_in_input_order_and_a_failure_stays_alone(jobs: int) -> None:
    """Whatever the number of processes: input order, one-line errors, the rest done."""
    outcomes = batch.run_batch(square_or_fail, list(range(7)), prog='t', jobs=jobs,
                               progress=False)
    assert [o.index for o in outcomes] == list(range(7))
    assert [o.value for o in outcomes if o.ok] == [0, 1, 4, 16, 25, 36]
    bad = [o for o in outcomes if not o.ok]
    assert len(bad) == 1 and bad[0].item == 3 and bad[0].error == 'item 3 is bad'


@pytest.mark.slow
def test_dask_cluster_gives_the_same_outcomes(dask_scheduler: str) -> None:
    """On a (loopback) Dask cluster: the same values, order and failure as locally."""
    local = batch.run_batch(square_or_fail, list(range(7)), prog='t', jobs=1, progress=False)
    dask = batch.run_batch(square_or_fail, list(range(7)), prog='t', scheduler=dask_scheduler,
                           progress=False)
    assert [(o.value, o.error) for o in dask] == [(o.value, o.error) for o in local]


@pytest.mark.slow
def test_the_dask_cluster_ends_with_the_module_that_used_it(tmp_path: Path) -> None:
    """
    No cluster thread outlives the module: its tornado loop draws from the global ``random``.

    A cluster kept for the whole session changed ``random``'s state while Hypothesis drew the
    arguments of a later property test in the same worker, and Hypothesis printed a
    ``HypothesisDeprecationWarning`` ("Do not use the `random` module inside strategies") for
    a plain ``floats()``. A second file, run after this module in one session, looks for the
    cluster's ``IO loop`` thread.
    """
    after = tmp_path / 'test_after.py'
    after.write_text('import threading\n\n\ndef test_no_cluster_thread() -> None:\n'
                     "    assert 'IO loop' not in [t.name for t in threading.enumerate()]\n")
    repo = Path(__file__).resolve().parents[2]
    result = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-c',
         str(repo / 'setup.cfg'), '--rootdir', str(repo),
         f'{__file__}::test_dask_cluster_gives_the_same_outcomes', str(after)],
        cwd=repo, env=ros_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert '2 passed' in result.stdout, result.stdout[-3000:]


@pytest.mark.slow
def test_bad_jobs_and_an_unreachable_scheduler_are_errors(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """--jobs 0 and a scheduler nobody listens on are one-line errors, not hangs."""
    monkeypatch.setattr(batch, 'CONNECT_TIMEOUT', '1s')
    with pytest.raises(batch.BatchError, match='--jobs 0'):
        batch.run_batch(square_or_fail, [1], prog='t', jobs=0)
    with pytest.raises(batch.BatchError, match='cannot connect'):
        batch.run_batch(square_or_fail, [1], prog='t', scheduler='tcp://127.0.0.1:9')


def test_progress_bar_counts_bags_and_failures(capsys: pytest.CaptureFixture) -> None:
    """The bar ends at n/n with the failures counted, on stderr."""
    batch.run_batch(square_or_fail, [1, 3], prog='t', jobs=1, progress=True)
    err = capsys.readouterr().err
    assert err.endswith('\n') and '2/2 bags 1 failed' in err


def test_table_aligns_columns_numbers_right() -> None:
    """Header, a rule, rows; numbers right-aligned, text left-aligned."""
    text = batch.format_table(['bag', 'n'], [['a', 5], ['long_name', 123]])
    lines = text.splitlines()
    assert lines[0].split() == ['bag', 'n'] and set(lines[1].replace(' ', '')) == {'-'}
    assert lines[2] == 'a            5' and lines[3] == 'long_name  123'


@pytest.mark.slow
def test_worker_processes_start_safely_while_threads_run() -> None:
    """With another thread alive the pool does not fork this process, and still gives all."""
    import threading

    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        assert batch.start_method() == 'forkserver'
        # a fresh interpreter imports the work by name: a library function, not this module
        outcomes = batch.run_batch(math.sqrt, [1, 4, -1, 16], prog='t', jobs=2,
                                   progress=False)
    finally:
        stop.set()
        thread.join()
    assert [o.value for o in outcomes] == [1.0, 2.0, None, 4.0]
    assert outcomes[2].error == 'math domain error'


@pytest.fixture(params=['jobs 1', 'jobs 2', 'dask'])
def spread(request: pytest.FixtureRequest) -> dict:
    """Give the three ways a batch runs, as run_batch keywords (Dask: the session cluster)."""
    if request.param == 'dask':
        return {'scheduler': request.getfixturevalue('dask_scheduler')}
    return {'jobs': int(request.param.split()[1])}


def test_paths_reach_the_workers_absolute(tree: Path, tmp_path_factory: pytest.TempPathFactory,
                                          monkeypatch: pytest.MonkeyPatch, spread: dict) -> None:
    """Bags named relative to here are found by a worker standing anywhere else."""
    monkeypatch.chdir(tree)
    bags = batch.expand_inputs(['runs/a', 'runs/*', 'runs/loose/d.mcap'])
    assert all(b.is_absolute() for b in bags)
    monkeypatch.chdir(tmp_path_factory.mktemp('elsewhere'))   # a worker's own directory
    outcomes = batch.run_batch(batch.is_bag, bags, prog='t', progress=False, **spread)
    assert [o.value for o in outcomes] == [True] * 4
    assert [Path(o.item).relative_to(tree).as_posix() for o in outcomes] == [
        'runs/a', 'runs/b', 'runs/loose', 'runs/loose/d.mcap']


@pytest.mark.slow
def test_an_unexpected_exception_is_a_failed_row_everywhere(spread: dict) -> None:
    """In this process, in worker processes and on Dask: one FAILED row, the same words."""
    outcomes = batch.run_batch(partial(Fraction, 1), [1, 0, 2], prog='t', progress=False,
                               **spread)
    assert [o.value for o in outcomes] == [Fraction(1), None, Fraction(1, 2)]
    error = outcomes[1].error
    assert error.startswith('unexpected ZeroDivisionError: Fraction(1, 0) (at fractions.py:')
    assert error.endswith(')') and '\n' not in error
    local = batch.call(partial(Fraction, 1), 1, 0)
    assert local.error == error and os.path.basename(__file__) not in error
