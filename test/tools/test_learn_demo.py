"""
Tests of ``demo --learn``: the ROS run's episodes, and a short run of the whole demo.

The short run (``--quick``) is real: two generations in each map, the evaluation of the three
policies, the pictures, then fleet_node, policy_node and record in their own processes, and
plot of the bag.
"""

from pathlib import Path
import re
import subprocess
import sys

from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.learn.policy import load_policy
from diffdrive_ros.tools import learn_demo
from helpers import ros_env
import matplotlib.image
import numpy as np
import pytest

pytest.importorskip('gymnasium')


def test_the_ros_episodes_are_apart_and_the_same_every_run() -> None:
    """Four warehouse episodes whose starts and goals are 1.5 m from each other's."""
    nav = learn_demo.navigation(learn_demo.repo_map('warehouse.yaml'))
    starts, goals = learn_demo.ros_episodes(nav, 4)
    points = np.concatenate([starts[:, :2], goals])
    owner = np.array([0, 1, 2, 3, 0, 1, 2, 3])
    gaps = np.hypot(*(points[:, None] - points[None, :]).transpose(2, 0, 1))
    assert np.all(gaps[owner[:, None] != owner[None, :]] >= 1.5)
    again = learn_demo.ros_episodes(nav, 4)
    np.testing.assert_array_equal(again[0], starts)
    np.testing.assert_array_equal(again[1], goals)


@pytest.mark.slow
@pytest.mark.ros
def test_a_short_learning_demo_runs_end_to_end(tmp_path: Path) -> None:
    """Run demo --learn --quick: three rates printed, pictures, a bag plot draws, exit 0."""
    out = tmp_path / 'out'
    done = subprocess.run([sys.executable, '-m', 'diffdrive_ros.tools.demo', '--learn',
                           '--quick', '--out', str(out)], capture_output=True, text=True,
                          env=ros_env(), timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert 'exit codes: record 0, fleet_node 0, policy_node 0' in done.stdout
    rates = re.search(r'success over the same 16 warehouse episodes: learned (\d+)%, random '
                      r'(\d+)%, straight-to-goal (\d+)%', done.stdout)
    assert rates, done.stdout
    policy = load_policy(str(out / 'policy.npz'))
    assert policy.observation == learn_demo.OBSERVATION
    for name in ('curve.png', 'episodes.png', 'ros_run.png', 'plot/trajectory.png'):
        assert matplotlib.image.imread(str(out / name)).shape[0] > 300, name
    with BagReader(out / 'bag') as bag:
        for robot in ('r1', 'r2', 'r3', 'r4'):
            assert bag.topics[f'/{robot}/cmd_vel'].count > 10
            assert bag.topics[f'/{robot}/goal_pose'].count == 1
        odom = [bag.decode(m) for m in bag.messages(['/r1/odom'])]
    moved = np.hypot(odom[-1].pose.pose.position.x - odom[0].pose.pose.position.x,
                     odom[-1].pose.pose.position.y - odom[0].pose.pose.position.y)
    assert moved > 0.2


def test_learn_with_another_demo_exits_2() -> None:
    """--learn with --world: argparse's one line, exit 2."""
    done = subprocess.run([sys.executable, '-m', 'diffdrive_ros.tools.demo', '--learn',
                           '--world', '3'], capture_output=True, text=True, env=ros_env(),
                          timeout=60)
    assert done.returncode == 2 and 'Traceback' not in done.stderr, done.stderr
