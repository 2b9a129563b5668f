"""
``bench/world.py`` (issue 28): a short run gives every row, with figures that make sense.

Functional only: tiny fleets and windows, no bound on any figure's speed. The run is a real
one (fleet_node's console script in a child, this test's ROS domain), so what is checked is
that the bench measures what it says: every stage found and timed, the ticks, the CPU, the
scans cast and received, and each robot listened to heard inside the window.
"""

import importlib.util
import json
import math
from pathlib import Path
import subprocess
import sys
from typing import Any

from helpers import ros_env
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / 'bench' / 'world.py'


def _bench(monkeypatch: pytest.MonkeyPatch) -> Any:
    monkeypatch.syspath_prepend(str(REPO / 'bench'))  # the script imports its neighbours
    spec = importlib.util.spec_from_file_location('bench_world', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_placement_is_the_nodes_and_says_when_there_is_no_room(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The hall places 1000 robots 4 m apart; the warehouse has no room for 3000, and says so."""
    bench = _bench(monkeypatch)
    pitch, poses = bench.placement(bench.hall(str(tmp_path)), 1000)
    assert pitch == 4.0 and poses.shape == (1000, 3)
    pitch, why = bench.placement(bench.MAPS['warehouse'], 3000)
    assert pitch is None and 'free places for 3000 robots' in why
    pitch, poses = bench.placement(bench.MAPS['warehouse'], 300)
    assert 0.6 <= pitch < 4.0 and poses.shape == (300, 3)


def test_listened_robots_are_spread_first_and_last(monkeypatch: pytest.MonkeyPatch) -> None:
    """
    The robots counted: at most ten, the first and the last among them, each once.

    Failed before: a fleet under ten robots was counted on robot1 alone.
    """
    module = _bench(monkeypatch)
    assert module.listened(3) == [0, 1, 2]
    got = module.listened(1000)
    assert len(got) == 10 and got[0] == 0 and got[-1] == 999 and got == sorted(set(got))


@pytest.mark.ros
@pytest.mark.slow
def test_short_run_gives_rows_with_finite_positive_figures(tmp_path: Path) -> None:
    """
    Two tiny fleets in the warehouse, 1.5 s windows: each row's figures finite, > 0 where due.

    Every robot listened to has its odom and scans inside the window (the window opens only
    once every robot was heard, not at discovery), every stage is found, the child exits 0,
    and the table is written into the page given, its stamp naming no path of this machine
    (failed before: ``--json FILE`` was kept in it).
    """
    page = tmp_path / 'page.md'
    out = tmp_path / 'world.json'
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), '--ns', '2,3', '--maps', 'warehouse', '--duration', '1.5',
         '--warmup', '0.5', '--json', str(out), '--markdown', str(page)],
        env=ros_env(), capture_output=True, text=True, timeout=240, cwd=REPO / 'bench')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    results = json.loads(out.read_text())
    assert [(r['map'], r['n'], r['tree']) for r in results] == [
        ('warehouse', 2, 'after'), ('warehouse', 3, 'after')]
    for r in results:
        for key in ('cpu', 'ticks', 'span', 'ready', 'odom_received', 'scan_received',
                    'scanned', 'p99', 'longest', 'threads', 'peer_cpu'):
            assert math.isfinite(r[key]) and r[key] > 0, (key, r)
        assert r['heard'] >= 0 and r['contacts'] >= 0 and r['exit_code'] == 0
        assert r['odom_fewest'] > 0 and r['scan_fewest'] > 0, r
        assert set(r['stages']) == {'tick', 'take', 'decode', 'step', 'contact', 'scan',
                                    'encode', 'publish'}
        for key in ('stages', 'stage_walls'):  # CPU (the table's) and wall
            assert set(r[key]) == set(r['stages'])
            assert all(math.isfinite(v) and v >= 0 for v in r[key].values()), r[key]
            assert r[key]['step'] > 0 and r[key]['scan'] > 0 and r[key]['tick'] > 0
        assert r['p99'] <= r['longest']
    text = page.read_text()
    assert '<!-- bench:world -->' in text
    assert str(tmp_path) not in text  # no path of this machine in the stamp (--json left out)
    rows = [line for line in text.splitlines() if line.startswith('| warehouse |')]
    assert len(rows) == 2 and all(line.count('|') == 22 for line in rows)
    assert 'load' in proc.stdout and 'ticks' in proc.stdout
