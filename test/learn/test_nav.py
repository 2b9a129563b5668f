"""
DiffDriveNav-v0: the Gymnasium checks, rewards and ends on hand-built cases, seeds.

The room's free interior is exactly [-2.45, 2.45] x [-1.95, 1.95] (test/core/test_world.py);
base.yaml's base ticks at 50 Hz and scans at 10 Hz, so a step is 5 ticks, 0.1 s.
"""

import math

import diffdrive_ros.learn  # noqa: F401 (registers DiffDriveNav-v0)
from diffdrive_ros.learn.config import RewardConfig, TaskConfig
from diffdrive_ros.learn.nav import DiffDriveNav
import gymnasium
from gymnasium.utils.env_checker import check_env
from learn_helpers import BASE, ROOM
import numpy as np
import pytest

pytestmark = pytest.mark.filterwarnings('ignore::UserWarning')


def test_check_env_passes_and_make_builds_it() -> None:
    """Gymnasium's own checker passes; gymnasium.make builds the registered id from a file."""
    env = gymnasium.make('DiffDriveNav-v0', config=BASE, maps=[ROOM])
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.nav.ticks_per_step == 5


def _drive(env: DiffDriveNav, action, steps: int):
    """Step ``action`` until the episode ends or ``steps``; return the per-step results."""
    out = []
    for _ in range(steps):
        out.append(env.step(np.asarray(action, dtype=np.float32)))
        if out[-1][2] or out[-1][3]:
            break
    return out


def test_reaching_the_goal_terminates_with_the_bonus(room_nav) -> None:
    """Straight at a goal 1 m ahead: progress each step, the bonus on the step it is reached."""
    rc = RewardConfig(progress=2.0, collision=1.0, time_cost=0.5, goal_bonus=7.0)
    env = DiffDriveNav(nav=room_nav(reward=rc))
    _, info = env.reset(seed=1, options={'start': [-1.0, 0.0, 0.0], 'goal': [0.0, 0.0]})
    assert info['distance'] == pytest.approx(1.0)
    previous = info['distance']
    steps = _drive(env, [1.0, 0.0], 100)
    for _, reward, terminated, truncated, info in steps:
        bonus = 7.0 if info['reached'] else 0.0
        assert reward == pytest.approx(2.0 * (previous - info['distance']) - 0.5 * 0.1 + bonus)
        previous = info['distance']
    *_, (obs, _, terminated, truncated, info) = steps
    assert terminated and not truncated and info['reached'] and not info['contact']
    assert info['distance'] <= 0.3 < steps[-2][4]['distance']


@pytest.mark.parametrize('terminate', [True, False])
def test_contact_is_penalised_and_terminates_if_asked(room_nav, terminate: bool) -> None:
    """Into the +x wall from x = 1.5: the body stops at 2.45 - 0.27; penalty; ends if asked."""
    rc = RewardConfig(progress=0.0, collision=3.0, time_cost=0.0, goal_bonus=0.0)
    env = DiffDriveNav(nav=room_nav(reward=rc, task=TaskConfig(terminate_on_contact=terminate,
                                                               time_limit=3.0)))
    env.reset(seed=2, options={'start': [1.5, 0.0, 0.0], 'goal': [-2.0, 0.0]})
    steps = _drive(env, [1.0, 0.0], 40)
    hit = [k for k, s in enumerate(steps) if s[4]['contact']]
    assert hit, 'the robot never reached the wall'
    for k, (_, reward, terminated, _, info) in enumerate(steps):
        assert reward == (-3.0 if info['contact'] else 0.0)
        assert terminated == (terminate and k == hit[0])
    if terminate:
        assert len(steps) == hit[0] + 1
    else:
        assert len(hit) > 1 and steps[-1][3]  # pressing on: contact after contact, then truncated
    x = env.batch.true_pose[0, 0]
    assert 0.0 <= 2.45 - 0.27 - x <= 1e-6 + 1e-12


def test_time_limit_truncates_at_its_step(room_nav) -> None:
    """time_limit 0.5 s, steps of 0.1 s: truncated at step 5, not before, not terminated."""
    env = DiffDriveNav(nav=room_nav(task=TaskConfig(time_limit=0.5)))
    env.reset(seed=3, options={'start': [0.0, 0.0, 0.0], 'goal': [2.0, 1.0]})
    steps = _drive(env, [0.0, 0.0], 10)
    assert [s[3] for s in steps] == [False] * 4 + [True]
    assert not any(s[2] for s in steps)


def test_seeds_reproduce_episodes(room_nav) -> None:
    """The same seed and actions give the same episode; another seed another start."""
    def run(seed: int):
        env = DiffDriveNav(nav=room_nav(overrides={'encoder_noise_stddev': 0.01,
                                                   'scan.noise_stddev': 0.02}))
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        seen = [obs]
        for _ in range(30):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            seen.append(np.append(obs, reward))
            if terminated or truncated:
                seen.append(env.reset()[0])
        return seen

    a, b, c = run(5), run(5), run(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_the_action_box_is_the_base_limits(room_nav) -> None:
    """base.yaml: |v| <= 1 m/s, |w| <= 3 rad/s; a larger action is clipped, NaN rests."""
    env = DiffDriveNav(nav=room_nav())
    np.testing.assert_array_equal(env.action_space.high, [1.0, 3.0])
    env.reset(seed=0, options={'start': [0.0, 0.0, 0.0], 'goal': [1.0, 0.0]})
    np.testing.assert_array_equal(env.batch.clip([[5.0, -math.nan]]), [[1.0, 0.0]])
    with pytest.raises(ValueError, match='together'):
        env.reset(options={'start': [0.0, 0.0, 0.0]})


def test_an_episode_after_a_reset_is_a_fresh_envs_with_a_command_delay() -> None:
    """With cmd_vel_delay, no command of the last episode (queued or held) drives the next."""
    def make():
        return DiffDriveNav(BASE, maps=[ROOM], overrides={'cmd_vel_delay': 0.2})

    used, fresh = make(), make()
    used.reset(seed=1)
    for _ in range(3):
        used.step([1.0, 3.0])  # still queued (and held) when the episode is reset
    obs, _ = used.reset(seed=2)
    np.testing.assert_array_equal(obs, fresh.reset(seed=2)[0])
    for _ in range(5):
        np.testing.assert_array_equal(used.step([0.0, 0.0])[0], fresh.step([0.0, 0.0])[0])
    np.testing.assert_array_equal(used.batch.true_pose, fresh.batch.true_pose)


@pytest.mark.parametrize('options', [{'map': 1}, {'map': -1}, {'map': 0.5},
                                     {'map': 1, 'start': [0.0, 0.0, 0.0], 'goal': [1.0, 0.0]}])
def test_a_map_option_that_is_no_maps_index_is_one_line(options) -> None:
    """One map: 1 and 0.5 are no index (an IndexError or map 0 before), nor -1 (the last)."""
    env = DiffDriveNav(BASE, maps=[ROOM])
    with pytest.raises(ValueError, match=r'map = .* must be an integer in \[0, 1\)'):
        env.reset(seed=0, options=options)


def test_a_render_mode_is_refused_in_one_line_naming_it() -> None:
    """render_mode='rgb_array' (RecordVideo's) was "nav_config() got an unexpected keyword"."""
    from diffdrive_ros.learn.fleet import DiffDriveFleet
    with pytest.raises(ValueError, match="no render mode .* 'rgb_array'"):
        gymnasium.make('DiffDriveNav-v0', config=BASE, maps=[ROOM], render_mode='rgb_array')
    with pytest.raises(ValueError, match="no render mode .* 'rgb_array'"):
        gymnasium.make_vec('DiffDriveNav-v0', 2, vectorization_mode='vector_entry_point',
                           config=BASE, maps=[ROOM], render_mode='rgb_array')
    with pytest.raises(ValueError, match="no render mode .* 'human'"):
        DiffDriveFleet(2, BASE, maps=[ROOM], render_mode='human')
