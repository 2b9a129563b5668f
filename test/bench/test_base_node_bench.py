"""
``bench/base_node.py`` in short: the floor and the base in one window, wall and sim, before/after.

A half-second run of each case (issue 30's goals are measured by the full run, never here):
the table the script writes has one row per case and tree, every child ticked, published and
was heard, and none of them is left running. Before issue 30's bench the script ran the floor
and the base one after the other, on wall time only, with no ``--before``: the run failed.
"""

import json
import os
from pathlib import Path
import subprocess
import sys
from typing import Any

from helpers import ros_env, script_module
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / 'bench' / 'base_node.py'


def _bench(monkeypatch: pytest.MonkeyPatch) -> Any:
    monkeypatch.syspath_prepend(str(REPO / 'bench'))  # the script imports docs_tables
    return script_module(SCRIPT, 'bench_base_node')


def _head() -> str:
    return subprocess.run(['git', '-C', str(REPO), 'rev-parse', '--short', 'HEAD'],
                          capture_output=True, text=True, check=True).stdout.strip()


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.ros
@pytest.mark.slow
def test_a_short_run_writes_one_row_per_case_and_tree(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Wall 100 Hz and sim on a 500 Hz /clock, before (HEAD) and after: four rows, all heard."""
    page, out = tmp_path / 'x.md', tmp_path / 'x.json'
    done = subprocess.run(
        [sys.executable, str(SCRIPT), '--rates', '100', '--clock-rates', '500', '--duration',
         '0.5', '--warmup', '0.5', '--repeats', '1', '--before', 'HEAD', '--markdown', str(page),
         '--json', str(out)], capture_output=True, text=True, env=ros_env(), cwd=REPO,
        timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    bench = _bench(monkeypatch)
    block = bench.docs_tables.blocks(page.read_text())['base_node']
    words = block.command.split()
    assert words[words.index('--before') + 1] == _head()  # the commit, not the name given
    assert str(tmp_path) not in block.command  # no path of this machine (--json)
    lines = block.table.splitlines()
    assert lines[0] == bench.HEADER
    width = bench.HEADER.count('|')
    rows = [line.split(' | ') for line in lines[2:] if line.startswith('| ')]
    assert all(line.count('|') == width for line in lines[2:] if line.startswith('| '))
    assert [[*cells[:2], cells[2].split(' (')[0], cells[3]] for cells in rows] == [
        ['| wall', '100 Hz', '-', 'before'], ['| wall', '100 Hz', '-', 'after'],
        ['| sim', '50 Hz', '500 Hz', 'before'], ['| sim', '50 Hz', '500 Hz', 'after']]
    assert all(cells[-1] == 'ok |' or cells[-1].startswith('MISSED: ') for cells in rows)
    result = json.loads(out.read_text())
    for figures in result['rows']:
        for kind in ('floor', 'base'):
            assert figures[f'{kind}_ticks'] > 0 and figures[f'{kind}_received'] > 0, figures
            # wakes may be 0 at a high load: a thread that always has work never blocks
            assert figures[f'{kind}_cpu'] > 0 and figures[f'{kind}_wakes'] >= 0, figures
        assert figures['base_inside'] > 0
        assert (figures.get('clock_rate', 0) > 0) == (figures['mode'] == 'sim')
    assert len(result['pids']) == 2 * 2 + 2 * 3  # floor and base; and the clock on sim time
    assert all(_gone(pid) for pid in result['pids'])


def test_a_second_clock_on_the_domain_fails_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another process's /clock (a domain shared by mistake) is refused, not measured."""
    bench = _bench(monkeypatch)

    class Graph:
        count = 1

        def count_publishers(self, topic: str) -> int:
            assert topic == '/clock'
            return self.count

    graph = Graph()
    case = bench.Case('sim', 50.0, 500.0)
    bench._one_clock(graph, case)  # the clock child alone (or not yet discovered)
    graph.count = 2
    with pytest.raises(RuntimeError, match='2 publishers of /clock'):
        bench._one_clock(graph, case)


def test_the_window_waits_until_each_child_is_heard(monkeypatch: pytest.MonkeyPatch) -> None:
    """
    Matched publishers are not enough: a child on sim time matches before its first /clock.

    A CI run on a fresh machine opened the window then, and the base had not ticked once in it
    (its row 0 ticks, 0 received). Before the fix the window opened on discovery alone.
    """
    bench = _bench(monkeypatch)

    class Entity:
        def __init__(self, count: int) -> None:
            self.count = count

        def get_publisher_count(self) -> int:
            return self.count

        def get_subscription_count(self) -> int:
            return self.count

    subs, cmd = [Entity(1), Entity(1)], Entity(1)
    assert not bench._heard({'floor': [1.0], 'base': []}, subs, cmd)  # the base not yet heard
    assert bench._heard({'floor': [1.0], 'base': [2.0]}, subs, cmd)
    assert not bench._heard({'floor': [1.0], 'base': [2.0]}, subs, Entity(0))  # cmd_vel unseen
    assert not bench._heard({'floor': [1.0], 'base': [2.0]}, [Entity(1), Entity(0)], cmd)


def test_before_exports_the_commit_and_names_it(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """``--before REV`` is HEAD's diffdrive_ros in a directory named after its commit."""
    import contextlib

    bench = _bench(monkeypatch)
    with contextlib.ExitStack() as stack:
        tree, name = bench.old_tree('HEAD', stack)
        shown = subprocess.run(['git', '-C', str(REPO), 'show',
                                'HEAD:diffdrive_ros/nodes/base_node.py'], capture_output=True,
                               text=True, check=True).stdout
        assert (Path(tree) / 'diffdrive_ros' / 'nodes' / 'base_node.py').read_text() == shown
        assert Path(tree).name == name and name == _head()
    assert not Path(tree).exists()
    assert bench.old_tree(str(tmp_path), contextlib.ExitStack()) == (str(tmp_path), str(tmp_path))
    with pytest.raises(SystemExit, match='neither a directory nor a commit'):
        bench.old_tree('no-such-rev', contextlib.ExitStack())
    assert bench._argv_named(['--before', 'HEAD', '--repeats', '1'], 'HEAD', name) == [
        '--before', name, '--repeats', '1']
    assert bench._argv_named(['--before=HEAD', '--json', 'x.json', '--json=y'], 'HEAD',
                             name) == [f'--before={name}']
