"""
The mutation fuzzer (``bench/fuzz_bags.py``) over replay, plot and play's reader: 160 cases.

Each case is one seeded mutation of a valid bag (ours, with and without chunk CRCs, rosbags',
mcap-ros2-support's; Twist and TwistStamped; uncompressed, zstd and lz4), so a failure repeats
with its case number. The tools
run in process through their ``main`` functions; a few cases also run as processes, for the
exit code and no-traceback contract of the installed console scripts. The time limit here is
only a guard against hangs, 30 s per tool run (the engine's ``10 x (2 x intact + 1 s)`` with
:data:`INTACT_S` for every intact time, not measured: the tools take 0.1-2 s on these seeds): no
test asserts timing on the shared machine; ``bench/fuzz_bags.py`` measures the intact seeds and
applies the exact limit. The cases are marked ``slow``
(about a minute): ``make test`` runs them, ``make test-fast`` leaves them out.
"""

import fcntl
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
from typing import Iterator

from helpers import ros_env, script_module
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SEED = 20261215
BATCHES = 4
INTACT_S = 1.0  # the intact time the hang guard assumes for every seed and tool, s
PER_BATCH = 40  # 160 cases: each of the 5 seeds x 8 mutation kinds four times


fuzz = script_module(REPO / 'bench' / 'fuzz_bags.py')


@pytest.fixture(scope='module')
def seeds(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple]:
    """
    Build the seed bags once per test run, and give them with a work directory of this worker.

    Under pytest-xdist the workers share the run's temporary root: the first to ask builds the
    seeds there, under a lock, and the others read them (the seeds are only ever copied).
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get('PYTEST_XDIST_WORKER') else base
    shared = root / 'fuzz_seeds'
    with open(root / 'fuzz_seeds.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (shared / 'seeds.json').exists():
            shutil.rmtree(shared, ignore_errors=True)
            shared.mkdir()
            bags = fuzz.build_seeds(shared, commands=200, crcless=True)
            (shared / 'seeds.json').write_text(json.dumps(
                [[b.name, str(b.path), str(b.mcap)] for b in bags]))
        bags = [fuzz.Seed(name, Path(path), Path(mcap))
                for name, path, mcap in json.loads((shared / 'seeds.json').read_text())]
    yield bags, tmp_path_factory.mktemp('fuzz')


@pytest.fixture(scope='module')
def corpus(seeds: tuple) -> Iterator[tuple]:
    """
    Give the seeds with the intact time of each tool the hang guard assumes (:data:`INTACT_S`).

    Each tool runs once first (plot with its figures), so that their first imports
    (matplotlib's, and the deprecation warnings of its dependencies) happen here, not inside a
    case's warning capture.
    """
    bags, work = seeds
    for tool in fuzz.TOOLS:
        warm = fuzz.run_tool(tool, bags[0].path, work / f'warm_{tool}', figures=tool == 'plot')
        assert warm.code == 0 and warm.error is None, warm.error or warm.stderr
    tools = fuzz.TOOLS + ('plot+figures',)
    yield bags, {(bag.name, tool): INTACT_S for bag in bags for tool in tools}, work


@pytest.mark.slow
@pytest.mark.parametrize('batch', range(BATCHES))
def test_fuzz_cases(corpus: tuple, batch: int) -> None:
    """Every case ends in exit 0 with the loss stated or exit 2 in one line; nothing else."""
    seeds, intact, work = corpus
    failures = []
    kinds = set()
    with fuzz.address_space_cap(2000):
        for number in range(batch * PER_BATCH, (batch + 1) * PER_BATCH):
            case = fuzz.run_case(number, seeds, work, SEED, intact, figures_every=40,
                                 hang_factor=10.0)
            kinds.add(case.kind)
            if case.problems:
                failures.append(f'case {number} ({case.seed}, {case.kind}: {case.note}): '
                                + '; '.join(case.problems))
    assert kinds == set(fuzz.KINDS)
    assert not failures, '\n'.join(failures)


@pytest.mark.slow
def test_mutations_are_repeatable(seeds: tuple, tmp_path: Path) -> None:
    """The same case number gives the same mutated bytes."""
    seeds, _ = seeds
    for number in (3, 17, 45):
        got = []
        for k in range(2):
            target = tmp_path / f'c{number}_{k}'
            rng = np.random.default_rng([SEED, number])
            seed = seeds[number % len(seeds)]
            fuzz.mutate(seed, target, fuzz.KINDS[(number // len(seeds)) % len(fuzz.KINDS)],
                        rng)
            got.append(sorted((p.name, p.read_bytes()) for p in target.iterdir()))
        assert got[0] == got[1]


@pytest.mark.slow
@pytest.mark.parametrize('number', [0, 5, 10, 22, 27, 28, 29])
def test_console_scripts_keep_the_contract(seeds: tuple, tmp_path: Path, number: int) -> None:
    """As processes: exit 0, or exit 2 with one stderr line; never a traceback."""
    seeds, _ = seeds
    seed = seeds[number % len(seeds)]
    kind = fuzz.KINDS[(number // len(seeds)) % len(fuzz.KINDS)]
    case = tmp_path / 'case'
    fuzz.mutate(seed, case, kind, np.random.default_rng([SEED, number]))
    bag = case if seed.path.is_dir() else case / seed.mcap.name
    for argv in ([str(BIN / 'replay'), str(bag), '-o', str(tmp_path / 'out'), '-q'],
                 [str(BIN / 'plot'), str(bag), '-o', str(tmp_path / 'fig'), '--no-figures'],
                 [str(BIN / 'play'), str(bag), '--dry-run']):
        run = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=ros_env())
        assert 'Traceback' not in run.stderr, run.stderr
        assert run.returncode in (0, 2), (argv[0], run.returncode, run.stderr)
        if run.returncode == 2:
            lines = run.stderr.strip().splitlines()
            assert len(lines) == 1 and ': error: ' in lines[0], run.stderr
            assert not (tmp_path / 'out').exists()
