"""``bench/learn.py``: its cases run on a few robots and its rows say what they measured."""

import importlib.util
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]


def _bench(monkeypatch: pytest.MonkeyPatch) -> Any:
    monkeypatch.syspath_prepend(str(REPO / 'bench'))  # the script imports its neighbours
    spec = importlib.util.spec_from_file_location('bench_learn', REPO / 'bench' / 'learn.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.filterwarnings('ignore::UserWarning')
def test_the_cases_run_and_the_rows_name_the_goal(monkeypatch: pytest.MonkeyPatch) -> None:
    """A vector case and the one-by-one baseline run; a row has every column, goal met or not."""
    bench = _bench(monkeypatch)
    scan = {**bench.SCAN64, 'scan.rate': 50.0}
    vector = bench.vector_case(4, 3, scan, [bench.WAREHOUSE])
    assert (vector['robots'], vector['steps'], vector['beams'], vector['ticks']) == (4, 3, 64, 1)
    single = bench.single_case(2, 2, scan)
    assert single['robots'] == 2 and single['wall'] > 0.0
    row = bench._row('vector', 'x', dict(vector, wall=1.0, cpu=0.5), 10)
    assert row.count('|') == bench.HEADER.count('|')
    assert row.endswith('| yes |')  # 12 robot steps in 1 s: 12 >= 10
