"""Tests of core/fleet.py: N robots as arrays equal N independent BaseSimulator runs."""

from dataclasses import replace
import math

from diffdrive_ros.core.base import BaseConfig, BaseSimulator
from diffdrive_ros.core.fleet import FleetSimulator, robot_seed, row_poses
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.limits import Limits
import numpy as np
import pytest

GEOM = Geometry(0.05, 0.3, 1.01, 0.99, 1.02)
FIELDS = ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts', 'true_pose',
          'true_v', 'true_omega', 'cmd_v', 'cmd_omega')


def _config(model: str, method: str = 'trapezoidal') -> BaseConfig:
    return BaseConfig(GEOM, max_wheel_speed=25.0, linear=Limits(1.0, 2.0, 3.0),
                      angular=Limits(2.0, 4.0, 6.0), integration_method=method,
                      cmd_vel_timeout=0.3, model=model, wheel_friction=0.01,
                      left_wheel_slip=0.05, right_wheel_slip=0.02,
                      encoder_noise_stddev=0.003, true_left_wheel_radius=0.051,
                      true_right_wheel_radius=0.049, true_wheel_separation=0.31)


def _run(config: BaseConfig, n: int = 7, ticks: int = 150, seed: int = 1):
    """Drive a fleet and N BaseSimulators with the same commands, resets and changes."""
    rng = np.random.default_rng(seed)
    poses = rng.uniform(-3, 3, (n, 3))
    seeds = [robot_seed(5, f'robot{i}') for i in range(n)]
    fleet = FleetSimulator(config, poses, seeds)
    singles = [BaseSimulator(replace(config, initial_pose=tuple(p), seed=s))
               for p, s in zip(poses, seeds)]
    t, worst = 10.0, 0.0
    changed = replace(config, mass=14.0, max_wheel_speed=18.0)
    for k in range(ticks):
        dt = 0.0 if k == 0 else float(rng.uniform(0.008, 0.03))
        t += dt
        # some robots get one or two commands (one non-finite now and then), some none
        who = rng.choice(n, size=int(rng.integers(0, n + 3)))
        v = rng.uniform(-1.5, 1.5, who.size)
        w = rng.uniform(-3, 3, who.size)
        if who.size and k % 17 == 0:
            v[0] = math.nan
        stamps = t - rng.uniform(0, 0.02, who.size)
        accepted = fleet.set_commands(who, v, w, stamps)
        for i, vi, wi, si, ok in zip(who, v, w, stamps, accepted):
            assert singles[i].set_command(vi, wi, si) == ok
        if k == 60:
            fleet.reset([2])
            singles[2].reset()
        if k == 90:
            fleet.reconfigure(changed)
            for s in singles:
                s.reconfigure(replace(changed, initial_pose=s.config.initial_pose,
                                      seed=s.config.seed))
        out = fleet.step(t, dt)
        for i, single in enumerate(singles):
            one = single.step(t, dt)
            for name in FIELDS:
                got = np.asarray(getattr(out, name))[i]
                want = np.asarray(getattr(one, name))
                worst = max(worst, float(np.max(np.abs(got - want))))
    return worst, out


@pytest.mark.parametrize('model', ['kinematic', 'dynamic'])
@pytest.mark.slow
def test_fleet_equals_independent_bases(model: str) -> None:
    """Every output of every robot equals its own BaseSimulator within 1e-12, noise on."""
    worst, out = _run(_config(model))
    assert worst < 1e-12
    assert np.all(np.isfinite(out.pose))


@pytest.mark.parametrize('method', ['euler', 'exact'])
def test_fleet_equals_bases_for_each_integrator(method: str) -> None:
    """The other integrators are picked per fleet exactly as per base."""
    worst, _ = _run(_config('kinematic', method), n=3, ticks=60)
    assert worst < 1e-12


def test_noise_differs_between_robots() -> None:
    """Robots at rest with noise on read different encoder noise (per-robot seeds)."""
    cfg = BaseConfig(GEOM, encoder_noise_stddev=0.01, cmd_vel_timeout=0.0)
    fleet = FleetSimulator(cfg, row_poses(4), [robot_seed(0, f'r{i}') for i in range(4)])
    fleet.step(0.0, 0.0)
    out = fleet.step(0.02, 0.02)
    angles = out.wheel_angles
    assert len({round(float(a), 12) for a in angles[:, 0]}) == 4


def test_commands_last_good_one_wins_and_timeouts_are_per_robot() -> None:
    """Of several commands per robot the last finite one stays; each robot ages alone."""
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.5)
    fleet = FleetSimulator(cfg, row_poses(3), [0, 1, 2])
    fleet.step(0.0, 0.0)
    ok = fleet.set_commands([0, 0, 0, 1], [0.1, 0.2, math.nan, 0.3], [0, 0, 0, 0.5],
                            [0.0, 0.0, 0.0, 0.4])
    assert ok.tolist() == [True, True, False, True]
    assert fleet.commands[:, 0].tolist() == [0.2, 0.3, 0.0]
    out = fleet.step(0.7, 0.1)  # robot 0's command is 0.7 s old, robot 1's 0.3 s
    assert out.cmd_v.tolist() == [0.0, 0.3, 0.0]
    assert out.cmd_omega[1] == 0.5


def test_reset_one_robot_leaves_the_others() -> None:
    """reset([i]) puts robot i back at its start pose only; earlier outputs do not change."""
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.0)
    poses = row_poses(3, 2.0)
    fleet = FleetSimulator(cfg, poses, [0, 1, 2])
    fleet.set_commands([0, 1, 2], [0.5] * 3, [0.0] * 3, [0.0] * 3)
    fleet.step(0.0, 0.0)
    before = fleet.step(1.0, 1.0)
    kept = before.pose.copy()
    fleet.reset([1])
    after = fleet.step(1.0, 0.0)
    np.testing.assert_array_equal(before.pose, kept)
    np.testing.assert_array_equal(after.pose[1], poses[1])
    np.testing.assert_array_equal(after.pose[[0, 2]], kept[[0, 2]])
    assert after.v[1] == 0.0 and after.v[0] == pytest.approx(0.5)


def test_robot_seed_is_per_name_and_in_range() -> None:
    """Seeds differ by name, do not depend on the order, and fit the seed parameter."""
    seeds = {robot_seed(0, f'robot{i}') for i in range(1000)}
    assert len(seeds) == 1000
    assert all(0 <= s < 2 ** 31 for s in seeds)
    assert robot_seed(7, 'a') == robot_seed(7, 'a') != robot_seed(8, 'a')


def test_bad_shapes_are_refused() -> None:
    """Poses must be N x 3 finite numbers and there must be one seed per robot."""
    cfg = BaseConfig(GEOM)
    with pytest.raises(ValueError, match='initial_poses'):
        FleetSimulator(cfg, np.zeros((2, 2)), [0, 1])
    with pytest.raises(ValueError, match='initial_poses'):
        FleetSimulator(cfg, [[0, 0, math.nan]], [0])
    with pytest.raises(ValueError, match='seeds'):
        FleetSimulator(cfg, np.zeros((2, 3)), [0])


@pytest.mark.parametrize('model', ['kinematic', 'dynamic'])
@pytest.mark.slow
def test_simulate_fleet_equals_simulate_per_robot(model: str) -> None:
    """A whole fleet run (fleet replay) gives each robot what simulate() gives it alone."""
    from diffdrive_ros.core.base import simulate
    from diffdrive_ros.core.fleet import simulate_fleet

    cfg = _config(model)
    rng = np.random.default_rng(3)
    ticks = np.arange(0, 4.0, 0.02)
    commands = []
    for _ in range(3):
        m = int(rng.integers(5, 30))
        times = np.sort(rng.uniform(0, 3.0, m))
        v, w = rng.uniform(-1, 1, m), rng.uniform(-2, 2, m)
        v[0] = math.nan  # dropped by both
        commands.append((times, v, w))
    poses = rng.uniform(-1, 1, (3, 3))
    seeds = [robot_seed(0, f'r{i}') for i in range(3)]
    fleet = simulate_fleet(cfg, poses, seeds, commands, ticks)
    # as fleet_node steps them (what simulate_fleet itself runs with the dynamic model)
    stepped = _stepped(cfg, poses, seeds, commands, ticks) if model == 'kinematic' else None
    worst = 0.0
    for i, (times, v, w) in enumerate(commands):
        alone = simulate(replace(cfg, initial_pose=tuple(poses[i]), seed=seeds[i]), times, v, w,
                         ticks)
        for key in ('stamp',) + FIELDS:
            worst = max(worst, float(np.max(np.abs(fleet[i][key] - alone[key]))))
            if stepped is not None and key != 'stamp':
                worst = max(worst, float(np.max(np.abs(stepped[key][:, i] - alone[key]))))
    assert worst < 1e-12
    assert np.ptp(fleet[0]['pose'][:, 0]) > 0.1  # the commands moved it


def _stepped(cfg: BaseConfig, poses: np.ndarray, seeds: list, commands: list,
             ticks: np.ndarray) -> dict:
    """Step a FleetSimulator over the ticks, each command given once its time has come."""
    sim = FleetSimulator(cfg, poses, seeds)
    given = [0] * len(commands)
    rows = []
    previous = ticks[0]
    for now in ticks.tolist():
        for i, (times, v, w) in enumerate(commands):
            due = int(np.searchsorted(times, now, side='right'))
            if due > given[i]:
                sim.set_commands(np.full(due - given[i], i), v[given[i]:due], w[given[i]:due],
                                 times[given[i]:due])
                given[i] = due
        rows.append(sim.step(now, now - previous))
        previous = now
    return {key: np.array([getattr(row, key) for row in rows]) for key in FIELDS}


@pytest.mark.parametrize('model', ['kinematic', 'dynamic'])
def test_absurd_commands_and_overflowing_ticks_as_a_base_handles_them(model: str) -> None:
    """
    Apply the core's guard per robot: 1e308 refused; a tick that overflows undone, at rest.

    The enormous dt is for the kinematic model only: the dynamic plant steps its 1 ms clock
    through any dt, for one base as for a fleet.
    """
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.0, model=model, encoder_noise_stddev=0.001)
    poses = row_poses(3)
    seeds = [1, 2, 3]
    fleet = FleetSimulator(cfg, poses, seeds)
    singles = [BaseSimulator(replace(cfg, initial_pose=tuple(p), seed=s))
               for p, s in zip(poses, seeds)]
    commands = [(1e308, 0.0), (5e3, 1.0), (0.0, 0.0)]
    ok = fleet.set_commands([0, 1, 2], *zip(*commands), [0.0] * 3)
    assert ok.tolist() == [False, True, True]
    assert [s.set_command(v, w, 0.0) for s, (v, w) in zip(singles, commands)] == ok.tolist()
    ticks = [(0.0, 0.0), (0.02, 0.02), (1e306, 1e306), (1e306 + 0.02, 0.02)]
    for now, dt in ticks if model == 'kinematic' else ticks[:2]:
        out = fleet.step(now, dt)
        for i, single in enumerate(singles):
            one = single.step(now, dt)
            for name in FIELDS:
                np.testing.assert_allclose(np.asarray(getattr(out, name))[i],
                                           getattr(one, name), rtol=1e-12, atol=1e-12)
        assert all(np.isfinite(np.asarray(getattr(out, name))).all() for name in FIELDS)
    expected = [0, 1, 0] if model == 'kinematic' else [0, 0, 0]
    assert fleet.recoveries.tolist() == [s.recoveries for s in singles] == expected


def test_a_command_stamped_after_the_tick_still_times_out_per_robot() -> None:
    """As for one base: robot 1's hour-ahead stamp counts from the tick; robot 0 is unaffected."""
    fleet = FleetSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.5), row_poses(2), [0, 1])
    fleet.step(100.0, 0.0)
    fleet.set_commands([0, 1], [0.2, 0.4], [0.0, 0.0], [100.0, 100.0 + 3600.0])
    cmd_v = np.array([fleet.step(100.0 + 0.02 * k, 0.02).cmd_v for k in range(1, 51)])
    assert cmd_v[0].tolist() == [0.2, 0.4] and cmd_v[-1].tolist() == [0.0, 0.0]
    stopped = (cmd_v == 0.0).argmax(axis=0)  # robot 1 counts from the tick after t = 100 s
    assert 24 <= stopped[0] <= 25 and 25 <= stopped[1] <= 26


def test_reseed_after_reset_draws_as_a_new_fleet() -> None:
    """Robot 1 reset and reseeded with 9 then draws the encoder noise of a fleet seeded 9."""
    cfg = BaseConfig(GEOM, encoder_noise_stddev=0.01, cmd_vel_timeout=0.0)
    poses = row_poses(2)

    def drive(fleet: FleetSimulator, t0: float) -> np.ndarray:
        fleet.set_commands([0, 1], [0.5, 0.5], [0.3, 0.3], [t0, t0])
        for k in range(20):
            out = fleet.step(t0 + (k + 1) * 0.02, 0.02)
        return out.pose

    fleet = FleetSimulator(cfg, poses, [3, 4])
    drive(fleet, 0.0)
    fleet.reset([1])
    fleet.reseed([1], [9])
    mixed = drive(fleet, 1.0)
    fresh = drive(FleetSimulator(cfg, poses, [3, 9]), 1.0)
    np.testing.assert_array_equal(mixed[1], fresh[1])


def test_forget_commands_drops_the_held_and_the_delayed_of_those_robots_only() -> None:
    """After a reset and forget_commands robot 0 rests as a fleet just built; robot 1 drives on."""
    config = replace(_config('kinematic'), cmd_vel_delay=0.1)
    fleet = FleetSimulator(config, np.zeros((2, 3)), [1, 2])
    fresh = FleetSimulator(config, np.zeros((2, 3)), [1, 2])
    dt, now = 0.02, 0.0
    for _ in range(10):  # commands held and still waiting for both
        now += dt
        fleet.set_commands([0, 1], [0.5, 0.5], [1.0, 1.0], now)
        fleet.step(now, dt)
    fleet.reset([0], np.zeros((1, 3)))
    fleet.forget_commands([0])
    assert fleet.commands[0].tolist() == [0.0, 0.0, -math.inf]
    for _ in range(10):
        now += dt
        out = fleet.step(now, dt)
        ref = fresh.step(now, dt)
    np.testing.assert_array_equal(out.true_pose[0], ref.true_pose[0])
    assert out.v[1] > 0.0  # its waiting commands stayed
