"""DiffDriveFleet: PettingZoo's API test; robots in one world see and stop at each other."""

import math

from diffdrive_ros.learn.fleet import DiffDriveFleet
from learn_helpers import BASE, ROOM
import numpy as np
from pettingzoo.test import parallel_api_test
import pytest


def test_parallel_api_test_passes() -> None:
    """The parallel API test of PettingZoo, over enough cycles for episodes to end."""
    parallel_api_test(DiffDriveFleet(3, BASE, maps=[ROOM]), num_cycles=300)


def test_robots_see_and_stop_at_each_other() -> None:
    """Two robots head on: each scans the other's disc straight ahead; they stop apart."""
    env = DiffDriveFleet(2, BASE, maps=[ROOM])
    env.reset(seed=0)
    b = env.batch
    from diffdrive_ros.learn.batch import placed_episode
    rng = np.random.default_rng(0)
    b.begin([0, 1], [placed_episode(b.atlas, rng, 0, [-1.0, 0.0, 0.0], [2.0, 1.5]),
                     placed_episode(b.atlas, rng, 0, [1.0, 0.0, math.pi], [-2.0, -1.5])])
    ranges = b.world.scan(b.true_pose)
    ahead = int(np.argmin(np.abs(b.world.beam_angles)))
    r = env.nav.footprint_radius
    assert ranges[0, ahead] == pytest.approx(2.0 - r, abs=1e-9)  # the other body, not the wall
    obs = b.observe()
    k, beams = env.nav.observation.beams, ranges.shape[1]
    sector = ahead * k // beams  # the sector that holds the beam straight ahead
    assert obs[0, sector] == pytest.approx((2.0 - r) / env.nav.observation.range_max, abs=1e-6)
    for _ in range(30):
        _, _, terminated, _, info = env.step({'robot1': [1.0, 0.0], 'robot2': [1.0, 0.0]})
        if any(terminated.values()):
            break
    assert info['robot1']['contact'] and terminated['robot1'] and terminated['robot2']
    gap = math.dist(b.true_pose[0, :2], b.true_pose[1, :2]) - 2 * r
    assert -1e-12 <= gap <= 1e-5
    assert env.agents == []


def test_an_agent_that_is_done_leaves_and_rests() -> None:
    """After robot1 reaches its goal it leaves agents; its body stays put."""
    env = DiffDriveFleet(2, BASE, maps=[ROOM])
    env.reset(seed=1)
    b = env.batch
    from diffdrive_ros.learn.batch import placed_episode
    rng = np.random.default_rng(0)
    b.begin([0, 1], [placed_episode(b.atlas, rng, 0, [0.0, 0.0, 0.0], [0.1, 0.0]),
                     placed_episode(b.atlas, rng, 0, [-2.0, 1.5, 0.0], [2.0, -1.5])])
    _, _, terminated, _, _ = env.step({'robot1': [0.0, 0.0], 'robot2': [0.0, 0.0]})
    assert terminated == {'robot1': True, 'robot2': False} and env.agents == ['robot2']
    pose = b.true_pose[0].copy()
    obs, *_ = env.step({'robot1': [1.0, 0.0], 'robot2': [0.5, 0.0]})
    assert list(obs) == ['robot2']
    np.testing.assert_array_equal(b.true_pose[0], pose)


def test_a_fleet_file_names_the_agents(tmp_path) -> None:
    """With a fleet_node file the agents are its robots, in its order."""
    path = tmp_path / 'fleet.yaml'
    path.write_text('fleet_node:\n  ros__parameters:\n    robots: [scout, hauler]\n')
    env = DiffDriveFleet(config=str(path), node_name='fleet_node', maps=[ROOM])
    assert env.possible_agents == ['scout', 'hauler']
    assert DiffDriveFleet(maps=[ROOM]).possible_agents == ['robot1', 'robot2', 'robot3']


@pytest.mark.parametrize('count, robots', [(0, None), (2.5, None), (True, None),
                                           (None, ['a', 'a']), (None, ['a b']), (None, [])])
def test_a_bad_count_or_robot_name_is_one_line(count, robots) -> None:
    """A count of 0 built 3 robots; ['a', 'a'] two agents of one name (one never commanded)."""
    with pytest.raises(ValueError) as err:
        DiffDriveFleet(count, BASE, robots=robots, maps=[ROOM])
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('num_envs', [0, -2, 2.5, True])
def test_a_bad_num_envs_is_one_line(num_envs) -> None:
    """-2 raised numpy's broadcast error, 2.5 built 2 sub-environments, True 1."""
    from diffdrive_ros.learn.vector import DiffDriveNavVector
    with pytest.raises(ValueError, match=r'num_envs = .* must be an integer >= 1'):
        DiffDriveNavVector(num_envs, BASE, maps=[ROOM])


def test_an_action_for_no_agent_is_one_line() -> None:
    """A misspelt agent's action was dropped and the robot rested without a word."""
    env = DiffDriveFleet(2, BASE, maps=[ROOM])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'robot_1'"):
        env.step({'robot_1': [0.5, 0.0], 'robot2': [0.5, 0.0]})
