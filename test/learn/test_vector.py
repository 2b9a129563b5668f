"""The vector environment: FleetSimulator's step for N robots, sub-env seeds, NEXT_STEP."""

from diffdrive_ros.core.fleet import FleetSimulator
from diffdrive_ros.core.world import World
import diffdrive_ros.learn  # noqa: F401 (registers DiffDriveNav-v0)
from diffdrive_ros.learn.config import TaskConfig
from diffdrive_ros.learn.nav import DiffDriveNav
from diffdrive_ros.learn.vector import DiffDriveNavVector
import gymnasium
import numpy as np
import pytest

pytestmark = pytest.mark.filterwarnings('ignore::UserWarning')


def test_a_step_equals_fleet_simulator_step_for_the_same_commands(room_nav) -> None:
    """Three steps of 6 sub-envs equal 15 FleetSimulator.step ticks of the same commands."""
    nav = room_nav(overrides={'model': 'dynamic', 'encoder_noise_stddev': 0.0})
    env = DiffDriveNavVector(6, nav=nav)
    env.reset(seed=11)
    starts = env.batch.true_pose.copy()
    world = World(env.batch.atlas.grid, nav.footprint_radius, 6, nav.scan, each_other=False)
    sim = FleetSimulator(nav.base, starts, [0] * 6, world)
    rng = np.random.default_rng(0)
    dt, now = 1.0 / nav.publish_rate, env.batch.now
    for _ in range(3):
        actions = rng.uniform([-1.0, -3.0], [1.0, 3.0], size=(6, 2))
        obs, *_ = env.step(actions)
        sim.set_commands(np.arange(6), actions[:, 0], actions[:, 1], now)
        for _ in range(5):
            now += dt
            out = sim.step(now, dt)
        np.testing.assert_array_equal(env.batch.true_pose, out.true_pose)
        np.testing.assert_array_equal(env.batch.pose, out.pose)
        np.testing.assert_array_equal(env.batch.twist, np.stack([out.v, out.omega], axis=1))
        ranges = world.scan(out.true_pose)
        k = nav.observation.beams
        assert obs[:, :k].min(axis=1) == pytest.approx(np.nan_to_num(
            ranges, posinf=nav.observation.range_max).min(axis=1) / nav.observation.range_max)


def test_sub_env_i_is_the_single_env_seeded_seed_plus_i(room_nav) -> None:
    """Sub-env i, autoresets included, is DiffDriveNav reset(seed + i) then reset() at its ends."""
    nav = room_nav(task=TaskConfig(time_limit=0.8))  # 8 steps an episode at most
    n, seed, steps = 4, 20, 20
    rng = np.random.default_rng(1)
    actions = rng.uniform([-1.0, -3.0], [1.0, 3.0], size=(steps, n, 2))
    env = DiffDriveNavVector(n, nav=nav)
    assert env.metadata['autoreset_mode'] == gymnasium.vector.AutoresetMode.NEXT_STEP
    first, _ = env.reset(seed=seed)
    vec = [env.step(a) for a in actions]
    for i in range(n):
        single = DiffDriveNav(nav=nav)
        obs, _ = single.reset(seed=seed + i)
        np.testing.assert_array_equal(first[i], obs)
        done = False
        for k in range(steps):
            v_obs, v_reward, v_term, v_trunc, _ = vec[k]
            if done:  # NEXT_STEP: the action is ignored, the new episode begins
                obs, _ = single.reset()
                reward, terminated, truncated = 0.0, False, False
            else:
                obs, reward, terminated, truncated, _ = single.step(actions[k, i])
            np.testing.assert_array_equal(v_obs[i], obs)
            assert (v_reward[i], v_term[i], v_trunc[i]) == (reward, terminated, truncated)
            done = terminated or truncated
    assert any(v[3].any() for v in vec)  # some episode did end within the run


def test_make_vec_builds_it_and_seeds_reproduce(room_nav) -> None:
    """gymnasium.make_vec's vector entry point; the same seed gives the same steps."""
    envs = gymnasium.make_vec('DiffDriveNav-v0', num_envs=3,
                              vectorization_mode='vector_entry_point', nav=room_nav())
    assert isinstance(envs.unwrapped, DiffDriveNavVector) and envs.num_envs == 3
    a, _ = envs.reset(seed=7)
    b, _ = DiffDriveNavVector(3, nav=room_nav()).reset(seed=7)
    np.testing.assert_array_equal(a, b)
    assert envs.observation_space.shape == (3, envs.single_observation_space.shape[0])


def test_several_maps_are_tiles_that_never_meet() -> None:
    """Generated maps in one atlas: each robot stays on its tile and sees only its own map."""
    from diffdrive_ros.learn.config import nav_config
    from learn_helpers import BASE
    env = DiffDriveNavVector(8, BASE, map_count=3)
    env.reset(seed=0)
    atlas = env.batch.atlas
    assert atlas.count == 3
    for _ in range(20):
        env.step(env.action_space.sample())
        inside = ~atlas.off_map(env.batch.tiles, env.batch.true_pose[:, :2])
        assert inside.all()
    # a robot alone on its own map scans what it scans in the atlas
    nav = nav_config(BASE, maps=[env.nav.maps[env.batch.tiles[0]]])
    alone = World(nav.maps[0], nav.footprint_radius, 1, nav.scan)
    pose = env.batch.map_poses()[:1]
    np.testing.assert_allclose(env.batch.world.scan(env.batch.true_pose)[0], alone.scan(pose)[0],
                               atol=1e-9)


def test_it_steps_as_gymnasiums_sync_vector_env_of_the_single_env(room_nav) -> None:
    """Gymnasium's SyncVectorEnv of N DiffDriveNav (its reference NEXT_STEP): the same run."""
    nav = room_nav(task=TaskConfig(time_limit=0.6))
    n, steps = 3, 16
    ours = gymnasium.make_vec('DiffDriveNav-v0', num_envs=n, nav=nav)
    sync = gymnasium.make_vec('DiffDriveNav-v0', num_envs=n, vectorization_mode='sync', nav=nav)
    assert isinstance(ours, DiffDriveNavVector)
    np.testing.assert_array_equal(ours.reset(seed=4)[0], sync.reset(seed=4)[0])
    rng = np.random.default_rng(2)
    ended = 0
    for _ in range(steps):
        a = rng.uniform([-1.0, -3.0], [1.0, 3.0], size=(n, 2)).astype(np.float32)
        mine, theirs = ours.step(a), sync.step(a)
        for x, y in zip(mine[:4], theirs[:4]):
            np.testing.assert_array_equal(x, y)
        ended += int(mine[3].sum())
    assert ended >= n  # every sub-environment was truncated and autoreset at least once


def test_a_reset_mask_resets_only_those_sub_envs(room_nav) -> None:
    """options['reset_mask'] (SyncVectorEnv's): the others keep their episode, noise included."""
    nav = room_nav(overrides={'scan.noise_stddev': 0.05, 'encoder_noise_stddev': 0.01})
    rng = np.random.default_rng(3)
    actions = rng.uniform([-0.3, -1.0], [0.3, 1.0], size=(6, 3, 2))
    partial, whole = DiffDriveNavVector(3, nav=nav), DiffDriveNavVector(3, nav=nav)
    partial.reset(seed=7)
    whole.reset(seed=7)
    for a in actions[:3]:
        last, *_ = partial.step(a)
        whole.step(a)
    mask = np.array([False, True, False])
    options = {'reset_mask': mask}
    obs, info = partial.reset(seed=40, options=options)
    assert 'reset_mask' in options  # left for the wrappers (RecordEpisodeStatistics) to read
    np.testing.assert_array_equal(obs[~mask], last[~mask])
    assert info['_distance'].tolist() == mask.tolist()
    single = DiffDriveNav(nav=nav)
    np.testing.assert_array_equal(obs[1], single.reset(seed=41)[0])
    for a in actions[3:]:
        p_obs, *_ = partial.step(a)
        w_obs, *_ = whole.step(a)
        np.testing.assert_array_equal(p_obs[~mask], w_obs[~mask])
        np.testing.assert_array_equal(p_obs[1], single.step(a[1])[0])


@pytest.mark.parametrize('options', [{'start': [0.0, 0.0, 0.0], 'goal': [1.0, 0.0]},
                                     {'maps': 0}])
def test_an_option_the_env_does_not_take_is_one_line(room_nav, options) -> None:
    """The vector env ignored start/goal (the single env's) and a misspelt 'maps'."""
    nav = room_nav()
    with pytest.raises(ValueError, match='does not take options'):
        DiffDriveNavVector(2, nav=nav).reset(seed=0, options=options)
    with pytest.raises(ValueError, match=r"does not take options \['maps'\]"):
        DiffDriveNav(nav=nav).reset(seed=0, options={'maps': 0})
