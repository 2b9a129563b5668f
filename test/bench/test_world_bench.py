"""``bench/world.py``: its start poses are the nodes' placement, for 1000 robots too."""

import importlib.util
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def _bench(monkeypatch: pytest.MonkeyPatch) -> Any:
    monkeypatch.syspath_prepend(str(REPO / 'bench'))  # the script imports its neighbours
    spec = importlib.util.spec_from_file_location('bench_world', REPO / 'bench' / 'world.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize('count', [100, 1000])
def test_start_poses_place_every_robot_clear(monkeypatch: pytest.MonkeyPatch, count: int) -> None:
    """
    Every robot placed, clear of the walls and of the others, as the nodes place them.

    Failed before for 1000: the seeded random poses ran out (811 of 1000), then a broadcast error.
    """
    from diffdrive_ros.core.world import World
    from diffdrive_ros.world.mapfile import load_map

    bench = _bench(monkeypatch)
    poses = bench.start_poses(count, 1)
    assert poses.shape == (count, 3) and np.isfinite(poses).all()
    assert World(load_map(str(bench.MAP)), bench.RADIUS, count).start_problems(poses) == []
