"""
The world of the simulators (core.world): contacts in the step, scans, map -> odom, initialpose.

No ROS. The collision test drives 50 robots at random in the warehouse for 10 simulated minutes
and measures every body's clearance after every tick; the closed forms use the room, whose free
interior is exactly [-2.45, 2.45] x [-1.95, 1.95].
"""

from dataclasses import replace
import math
from pathlib import Path
import time
from typing import List, Sequence
import warnings

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, simulate
from diffdrive_ros.core.fleet import FleetSimulator, simulate_fleet
from diffdrive_ros.core.grid import clearance
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.core.world import (compose, free_places, invert, POSE_BOUND, pose_problem,
                                      scan_turns, ScanConfig, World)
from diffdrive_ros.world.mapfile import load_map
import numpy as np
import pytest

MAPS = Path(__file__).resolve().parents[2] / 'maps'
ROOM = load_map(MAPS / 'room.yaml')
WAREHOUSE = load_map(MAPS / 'warehouse.yaml')
CONFIG = BaseConfig(Geometry(0.05, 0.3), cmd_vel_timeout=0.0)
R = 0.2
DT = 0.02


def _drive(sim: BaseSimulator, v: float, w: float, ticks: int, t0: float = 0.0) -> float:
    """Command (v, w) and step ``ticks`` times; return the last tick's time."""
    t = t0
    sim.set_command(v, w, t)
    for _ in range(ticks):
        t += DT
        out = sim.step(t, DT)
    return t, out


def test_a_robot_stops_at_the_wall_exact_to_1mm_and_its_wheels_stall() -> None:
    """Driving at a wall: the body stops within 1 mm of contact, wheels and odometry stop too."""
    world = World(ROOM, R)
    sim = BaseSimulator(CONFIG, world)
    t, out = _drive(sim, 1.0, 0.0, 200)
    gap = 2.45 - R - out.true_pose[0]
    assert 0.0 <= gap <= 1e-3
    assert float(world.clearances(out.true_pose[None])[0]) >= -1e-12
    # stall: the encoders counted only the motion taken, so odometry follows the body
    np.testing.assert_allclose(out.pose, out.true_pose, atol=1e-12)
    before = out.wheel_angles.copy()
    t, out = _drive(sim, 1.0, 0.0, 20, t)
    np.testing.assert_allclose(out.wheel_angles, before, atol=1e-4)
    assert abs(out.true_v) < 1e-3
    assert world.contacts[0] == 1 and world.contact_ticks[0] > 20


def test_in_contact_a_robot_can_turn_and_back_out() -> None:
    """After the stop, turning in place is free, and backing away is free."""
    world = World(ROOM, R)
    sim = BaseSimulator(CONFIG, world)
    t, out = _drive(sim, 1.0, 0.0, 200)
    x_contact = out.true_pose[0]
    t, out = _drive(sim, 0.0, 1.0, 50, t)
    assert out.true_pose[2] == pytest.approx(1.0, abs=1e-9)
    assert out.true_pose[0] == pytest.approx(x_contact, abs=1e-12)
    t, out = _drive(sim, 0.0, -1.0, 50, t)
    t, out = _drive(sim, -0.5, 0.0, 50, t)
    assert out.true_pose[0] == pytest.approx(x_contact - 0.5, abs=1e-6)
    assert world.contacts[0] == 1  # one episode, however many ticks it pressed


@pytest.mark.parametrize('model', ['kinematic', 'dynamic'])
def test_pressing_on_a_wall_a_robot_still_turns_and_odometry_follows(model: str) -> None:
    """Pressed on the +x wall, v = 0.1 m/s, w = 1 rad/s for 1 s: yaw and odometry turn 1 rad."""
    config = replace(CONFIG, model=model)
    for fleet in (False, True):
        world = World(ROOM, R)
        if fleet:
            sim = FleetSimulator(config, [config.initial_pose], [config.seed], world)

            def command(v: float, w: float, t: float) -> None:
                sim.set_commands([0], [v], [w], [t])
        else:
            sim = BaseSimulator(config, world)
            command = sim.set_command

        def step(t: float):
            return sim.step(t, DT)

        t = 0.0
        command(1.0, 0.0, t)
        for _ in range(200):
            t += DT
            step(t)
        command(0.1, 1.0, t)
        yaw0 = float(np.ravel(step(t + DT).true_pose)[2])
        t += DT
        for _ in range(50):
            t += DT
            out = step(t)
        true_pose, pose = np.ravel(out.true_pose), np.ravel(out.pose)
        assert world.contact_ticks[0] > 50  # it pressed on the wall all the while
        assert true_pose[2] - yaw0 == pytest.approx(1.0, abs=0.05 if model == 'dynamic' else 1e-9)
        assert pose[2] == pytest.approx(true_pose[2], abs=1e-9)  # the turn reached the encoders
        assert float(world.clearances(np.atleast_2d(out.true_pose))[0]) >= -1e-12


@pytest.mark.parametrize('order', [(0, 1), (1, 0)], ids=['leader first', 'follower first'])
def test_in_the_fleet_a_robot_behind_a_stopped_one_closes_up(order: tuple) -> None:
    """r1 drives behind r0 at 1 m/s, 50 Hz, into the +x wall: r0 at the wall, r1 at r0, 1 um."""
    poses = np.array([[1.5, 0.0, 0.0], [1.5 - 2 * R - 0.01, 0.0, 0.0]])[list(order)]
    world = World(ROOM, R, 2)
    sim = FleetSimulator(CONFIG, poses, [1, 2], world)
    sim.set_commands([0, 1], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0])
    t = 0.0
    for _ in range(100):
        t += DT
        out = sim.step(t, DT)
    lead, follow = np.argsort(order)
    x = out.true_pose[:, 0]
    assert 0.0 <= 2.45 - R - x[lead] <= 1e-6 + 1e-12
    assert 0.0 <= x[lead] - x[follow] - 2 * R <= 1e-6 + 1e-12
    assert np.all(world.clearances(out.true_pose) >= -1e-12)


def test_a_contact_is_counted_again_after_leaving() -> None:
    """Two separate pushes into the wall are two contacts."""
    world = World(ROOM, R)
    sim = BaseSimulator(CONFIG, world)
    t, _ = _drive(sim, 1.0, 0.0, 200)
    t, _ = _drive(sim, -0.5, 0.0, 10, t)
    t, _ = _drive(sim, 1.0, 0.0, 20, t)
    assert world.contacts[0] == 2


@pytest.mark.parametrize('model', ['kinematic', 'dynamic'])
@pytest.mark.slow
def test_with_a_world_the_base_and_the_fleet_of_one_agree(model: str) -> None:
    """BaseSimulator, FleetSimulator (N = 1), simulate and simulate_fleet: one hook, 1e-12."""
    config = replace(CONFIG, model=model, initial_pose=(1.5, 0.3, 0.4), encoder_noise_stddev=0.01,
                     left_wheel_slip=0.05)
    times = np.arange(0.0, 4.0, 0.5)
    rng = np.random.default_rng(3)
    v, w = rng.uniform(0.6, 1.2, times.size), rng.uniform(-1.0, 1.0, times.size)
    ticks = np.arange(0.0, 4.0, 2 * DT)
    base = simulate(config, times, v, w, ticks, world=World(ROOM, R))
    fleet = simulate_fleet(config, [config.initial_pose], [config.seed], [(times, v, w)], ticks,
                           world=World(ROOM, R))[0]
    stepped = FleetSimulator(config, [config.initial_pose], [config.seed], World(ROOM, R))
    j, rows = 0, []
    for k, t in enumerate(ticks.tolist()):
        while j < times.size and times[j] <= t:
            stepped.set_commands([0], [v[j]], [w[j]], [times[j]])
            j += 1
        rows.append(stepped.step(t, t - ticks[max(k - 1, 0)]).true_pose[0].copy())
    free = simulate(config, times, v, w, ticks)
    assert np.max(np.abs(free['true_pose'] - base['true_pose'])) > 0.1  # the walls mattered
    for key in ('pose', 'true_pose', 'wheel_angles', 'true_v', 'v'):
        np.testing.assert_allclose(fleet[key], base[key], rtol=0, atol=1e-12, err_msg=key)
    np.testing.assert_allclose(np.array(rows), base['true_pose'], rtol=0, atol=1e-12)
    assert np.min(clearance(ROOM, base['true_pose'][:, :2], R)) >= -1e-9


def _random_free_poses(grid: object, count: int, radius: float, rng: np.random.Generator
                       ) -> np.ndarray:
    poses = np.zeros((0, 3))
    while poses.shape[0] < count:
        p = np.array([rng.uniform(0.5, 29.5), rng.uniform(0.5, 19.5), rng.uniform(-3, 3)])
        if clearance(grid, p[None, :2], radius)[0] < 0.05:
            continue
        if poses.size and np.min(np.hypot(*(poses[:, :2] - p[:2]).T)) < 2 * radius + 0.05:
            continue
        poses = np.vstack([poses, p])
    return poses


@pytest.mark.slow
def test_fifty_robots_at_random_in_the_warehouse_for_ten_minutes_never_overlap() -> None:
    """50 robots, random commands every 2 s, 10 simulated minutes at 10 Hz: clearance >= -1e-9."""
    rng = np.random.default_rng(17)
    n, radius, dt = 50, 0.27, 0.1
    poses = _random_free_poses(WAREHOUSE, n, radius, rng)
    world = World(WAREHOUSE, radius, n)
    fleet = FleetSimulator(replace(CONFIG, cmd_vel_timeout=0.0), poses, list(range(n)), world)
    worst = np.inf
    for k in range(int(600 / dt)):
        t = k * dt
        if k % 20 == 0:
            fleet.set_commands(np.arange(n), rng.uniform(-0.3, 1.2, n), rng.uniform(-1.5, 1.5, n),
                               np.full(n, t))
        out = fleet.step(t + dt, dt if k else 0.0)
        p = out.true_pose
        cells = np.floor(WAREHOUSE.to_cells(p[:, :2])).astype(int)
        near = WAREHOUSE.free_field[cells[:, 1], cells[:, 0]] * WAREHOUSE.resolution < 0.5
        walls = clearance(WAREHOUSE, p[near, :2], radius, reach=0.05)
        gap = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        gap[np.arange(n), np.arange(n)] = np.inf
        worst = min(worst, float(walls.min(initial=np.inf)), float(gap.min() - 2 * radius))
    assert worst >= -1e-9
    assert world.contacts.sum() > 50  # robots met walls and each other, and were counted
    assert np.all(world.contact_ticks >= world.contacts)


def test_initialpose_moves_the_body_odometry_continues_map_to_odom_takes_the_jump() -> None:
    """After a teleport, odom is unchanged, map -> odom (+) odom is the new pose: the jump."""
    world = World(ROOM, R)
    sim = BaseSimulator(CONFIG, world)
    t, out = _drive(sim, 0.5, 0.3, 50)
    old_true, odom = out.true_pose.copy(), out.pose.copy()
    target = np.array([-1.0, 1.0, 2.0])
    assert world.teleport(0, target, out.true_pose[None], out.pose) is None
    sim.place(target)
    jump = compose(target, invert(old_true))
    np.testing.assert_allclose(world.map_to_odom[0], jump, atol=1e-12)
    np.testing.assert_allclose(compose(world.map_to_odom[0], odom), target, atol=1e-12)
    t, after = _drive(sim, 0.5, 0.3, 1, t)
    # odometry continues from where it was; the body from the new pose, by the same step
    step_odom = compose(invert(odom), after.pose)
    step_true = compose(invert(target), after.true_pose)
    np.testing.assert_allclose(step_odom, step_true, atol=1e-12)
    assert np.hypot(*(after.pose[:2] - odom[:2])) < 0.02


def test_initialpose_inside_an_obstacle_or_another_robot_is_refused() -> None:
    """A pose in the wall or on another robot is refused and map -> odom stays."""
    world = World(ROOM, R, 2)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for pose in ([2.4, 0.0, 0.0], [1.2, 0.1, 0.0], [math.nan, 0.0, 0.0]):
        problem = world.teleport(0, pose, poses, poses[0])
        assert problem is not None and '\n' not in problem
    assert not world.map_to_odom.any()
    assert world.teleport(0, [-1.0, 0.0, 0.0], poses, poses[0]) is None


def test_start_poses_inside_obstacles_are_named() -> None:
    """start_problems names each robot whose body overlaps a wall or another robot."""
    world = World(ROOM, R, 3)
    problems = world.start_problems([[2.4, 0, 0], [0, 0, 0], [0.3, 0, 0]], ['a', 'b', 'c'])
    assert [p.split(':')[0] for p in problems] == ['a', 'b', 'c']
    assert World(ROOM, R, 2).start_problems([[0, 0, 0], [1, 0, 0]]) == []


def test_absurd_poses_are_refused_off_the_map_and_beyond_the_bound() -> None:
    """
    A pose at x = 1e300 is refused in one line, with no numpy warning; so is one off the map.

    Before: accepted ("body moved to x=1e+300"), with a RuntimeWarning from core/grid.py.
    """
    poses = np.array([[0.0, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        for world in (World(ROOM, R), World(None, R)):
            problem = world.teleport(0, [1e300, 0.0, 0.0], poses, poses[0])
            assert problem == 'pose [1e+300, 0, 0] is beyond the bound of 1e+06 m on |x| and |y|'
            assert world.start_problems([[0.0, -1e300, 0.0]], ['r0']) == [
                'r0: start pose [0, -1e+300, 0] is beyond the bound of 1e+06 m on |x| and |y|']
        assert World(None, R).teleport(0, [POSE_BOUND, 0.0, 0.0], poses, poses[0]) is None
        off = World(ROOM, R).teleport(0, [100.0, 0.0, 0.0], poses, poses[0])
        assert off is not None and off.startswith('pose [100, 0, 0] is outside the map (')
        assert pose_problem([2.0, 1.0, 0.0], ROOM) is None
    assert not World(ROOM, R).map_to_odom.any()


def test_a_refused_pose_says_which_obstacle_or_robot() -> None:
    """The map, or the other robot by name (before: 'an obstacle or another robot')."""
    world = World(ROOM, R, 3)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    names = ['r0', 'r1', 'r2']
    on_r1 = world.teleport(0, [1.2, 0.0, 0.0], poses, poses[0], names=names)
    assert 'inside another robot, r1 (overlap 0.2 m)' in on_r1
    assert 'obstacle' not in on_r1
    wall = world.teleport(0, [2.4, 0.0, 0.0], poses, poses[0], names=names)
    assert 'inside an obstacle of the map (overlap' in wall and 'robot' not in wall
    problems = world.start_problems([[2.4, 0, 0], [0, 0, 0], [0.3, 0, 0]], names)
    assert 'r0: start pose [2.4, 0, 0] puts the body (radius 0.2 m) inside an obstacle of ' \
        'the map' in problems[0]
    assert problems[1].startswith('r1: ') and problems[1].endswith(
        'inside another robot, r2 (overlap 0.1 m)')


@pytest.mark.parametrize('count', [1, 20, 1000])
def test_free_places_are_clear_of_the_walls_and_of_each_other(count: int) -> None:
    """
    With no poses, robots stand in free space of the warehouse: deterministic and clear.

    Before: the fleet laid its grid from (0, 0), inside the wall, and exited 2.
    """
    r = 0.27
    poses, pitch = free_places(WAREHOUSE, r, count, 1.0, 0.6)
    again, _ = free_places(WAREHOUSE, r, count, 1.0, 0.6)
    np.testing.assert_array_equal(poses, again)
    assert poses.shape == (count, 3) and not poses[:, 2].any()
    # each body clear of the walls by its radius; 1000 need the fallback: by a cell
    gap = r if count <= 20 else WAREHOUSE.resolution
    assert clearance(WAREHOUSE, poses[:, :2], r).min() >= gap - 1e-9
    cells = np.floor(WAREHOUSE.to_cells(poses[:, :2])).astype(int)
    assert (WAREHOUSE.values[cells[:, 1], cells[:, 0]] == 0).all()
    assert World(WAREHOUSE, r, count).start_problems(poses) == []
    if count > 1:
        d = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
        d[np.arange(count), np.arange(count)] = np.inf
        assert d.min() >= pitch - 1e-9 and pitch > 2 * r
    if count <= 20:
        assert pitch == 1.0  # room enough at the pitch asked for
    # the nearest places to (0, 0) come first
    dist = np.hypot(poses[:, 0], poses[:, 1])
    assert np.all(np.diff(np.round(dist / pitch, 9)) >= 0)


def test_a_point_body_is_never_placed_nor_accepted_inside_a_wall() -> None:
    """
    A point body (footprint_radius 0, which its range allows) is never placed in a wall.

    Free places are known free cells, and a centre in an occupied cell is refused.

    Before: free_places put 50 points on occupied cells of the warehouse (need = 0 cells), and
    start_problems / teleport accepted a centre inside a wall (clearance -0 m), so World.place
    kept a start pose in the warehouse's wall.
    """
    poses, _ = free_places(WAREHOUSE, 0.0, 50, 1.0, 0.6)
    cells = np.floor(WAREHOUSE.to_cells(poses[:, :2])).astype(int)
    assert (WAREHOUSE.values[cells[:, 1], cells[:, 0]] == 0).all()
    world = World(WAREHOUSE, 0.0, 1)
    in_wall = [[0.025, 0.025, 0.0]]  # the centre of an occupied cell, by the unknown corner
    assert WAREHOUSE.occupied_at_cells(*np.floor(WAREHOUSE.to_cells(in_wall[0][:2])).astype(int))
    assert 'inside an obstacle of the map (overlap 0.025 m)' in world.start_problems(in_wall)[0]
    assert 'inside an obstacle of the map' in world.teleport(0, in_wall[0], in_wall, in_wall[0])
    placed = world.place(in_wall, 1.0, 0.6)
    assert world.start_poses is not None and world.start_problems(placed) == []


def test_a_large_body_is_placed_clear_of_the_walls_by_a_cell() -> None:
    """
    A large body is placed: on the one-cell fallback, on the lattice of the pitch asked.

    A radius the free field cannot measure twice over (2 r > 64 cells) still gets the fallback,
    and one robot is looked for on the lattice of the pitch asked, whatever its radius.

    Before: free_places raised 'beyond what placement measures' for r > 1.6 m in the
    warehouse before trying the places clear of the walls by one cell, which exist; and one
    robot's lattice was 2 r + 1 cell coarse, so r = 1.5 m found a place and 1.61-1.65 m none.
    """
    for r in (1.5, 1.61, 1.65, 1.7):
        poses, _ = free_places(WAREHOUSE, r, 1, 1.0, 0.6)
        assert clearance(WAREHOUSE, poses[:, :2], r, reach=2.0).min() >= 0.0
        assert World(WAREHOUSE, r, 1).start_problems(poses) == []
    with pytest.raises(ValueError, match='beyond what placement measures on this map'):
        free_places(WAREHOUSE, 3.2, 1, 1.0, 0.6)


def test_free_places_refuses_a_map_without_room() -> None:
    """More robots than places: one line saying how many places there are."""
    with pytest.raises(ValueError, match=r'^only \d+ free places for 5000 robots of radius 0.27'):
        free_places(WAREHOUSE, 0.27, 5000, 1.0, 0.6)


def _room_range(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore'):
        return np.minimum(2.45 / np.abs(np.cos(a)), 1.95 / np.abs(np.sin(a)))


def test_scans_in_the_room_equal_the_closed_form_and_see_the_other_robot() -> None:
    """From the centre the walls are min(2.45/|cos|, 1.95/|sin|); robot 1 is a disc at 1 m."""
    scan = ScanConfig(range_max=10.0, range_min=0.0)
    world = World(ROOM, 0.25, 2, scan)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2]])
    ranges = world.scan(poses)
    a = world.beam_angles
    expected = _room_range(a)
    # the disc of robot 1 (centre (1, 0), r 0.25) along beam a: 1 cos a - sqrt(r^2 - sin^2 a)
    s = np.sin(a)
    hit = (np.cos(a) > 0) & (np.abs(s) < 0.25)
    disc = np.cos(a) - np.sqrt(np.maximum(0.25 ** 2 - s ** 2, 0.0))
    expected = np.where(hit, np.minimum(expected, disc), expected)
    np.testing.assert_allclose(ranges[0], expected, rtol=0, atol=1e-9)
    # robot 1 looks along +y from (1, 0): the wall at 1.95, robot 0 behind it
    assert ranges[1][np.argmin(np.abs(a))] == pytest.approx(1.95, abs=1e-9)
    assert ranges[1][np.argmin(np.abs(a - math.pi / 2))] == pytest.approx(0.75, abs=1e-9)


def test_scan_mount_and_out_of_range_values() -> None:
    """A mounted sensor casts from its own pose; REP 117 +inf, or range_max - 0.1."""
    scan = ScanConfig(angle_min=0.0, angle_max=0.0, range_max=2.0, mount=(0.1, 0.0, math.pi))
    world = World(ROOM, R, 1, scan)
    # mount at +0.1 m looking backwards: the wall at x = -2.45 is 2.45 + 0.1 - ... = 2.55 away
    assert world.scan([[0.0, 0.0, 0.0]])[0, 0] == math.inf
    assert world.scan([[-1.0, 0.0, 0.0]])[0, 0] == pytest.approx(1.55, abs=1e-9)
    quiet = World(ROOM, R, 1, replace(scan, use_inf=False))
    assert quiet.scan([[0.0, 0.0, 0.0]])[0, 0] == pytest.approx(1.9)
    near = World(ROOM, R, 1, replace(scan, range_min=0.5))
    assert near.scan([[-2.1, 0.0, 0.0]])[0, 0] == -math.inf


def test_scan_noise_is_seeded_per_robot_and_touches_returns_only() -> None:
    """Same seeds, same noise; other robots, other noise; std as set; +inf stays +inf."""
    scan = ScanConfig(noise_stddev=0.02, range_max=2.2)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    a = World(ROOM, 0.0, 2, scan, seeds=[5, 6]).scan(poses)
    b = World(ROOM, 0.0, 2, scan, seeds=[5, 6]).scan(poses)
    np.testing.assert_array_equal(a, b)
    exact = World(ROOM, 0.0, 2, replace(scan, noise_stddev=0.0), seeds=[5, 6]).scan(poses)
    ret = np.isfinite(exact)
    np.testing.assert_array_equal(np.isfinite(a), ret)
    noise = np.where(ret, a, 0.0) - np.where(ret, exact, 0.0)  # no inf - inf at no return
    d = noise[ret]
    assert 0.012 < np.std(d) < 0.028
    assert not np.allclose(noise[0][ret[0]][:50], noise[1][ret[1]][:50])
    assert np.all((a[ret] >= scan.range_min) & (a[ret] <= scan.range_max))
    world = World(ROOM, 0.0, 1, scan, seeds=[5])
    assert not np.array_equal(world.scan(poses[:1]), world.scan(poses[:1]))  # a new draw


@pytest.mark.parametrize('kwargs', [{'angle_min': 0.5, 'angle_max': 0.1},
                                    {'angle_increment': 0.0}, {'range_min': 3.0, 'range_max': 2.0},
                                    {'rate': 0.0}, {'mount': (0.0, math.nan, 0.0)},
                                    {'noise_stddev': -1.0}])
def test_a_bad_scan_configuration_is_refused(kwargs: dict) -> None:
    """angle_max < angle_min, a zero increment, ranges out of order...: ValueError."""
    with pytest.raises(ValueError):
        ScanConfig(**kwargs)


def test_compose_and_invert() -> None:
    """invert(a) (+) a is the identity; composing is associative."""
    rng = np.random.default_rng(1)
    a, b, c = rng.uniform(-3, 3, (3, 10, 3))
    np.testing.assert_allclose(compose(invert(a), a), 0.0, atol=1e-12)
    np.testing.assert_allclose(compose(compose(a, b), c), compose(a, compose(b, c)), atol=1e-12)


def test_scans_are_due_at_the_rate_on_the_tick_clock() -> None:
    """10 Hz on 50 Hz ticks: every 5th tick from the first; a stalled clock gives no burst."""
    world = World(ROOM, R, 1, ScanConfig(rate=10.0))
    ticks = [k * 20_000_000 for k in range(12)]
    assert [k for k, t in enumerate(ticks) if world.scans_due(t).tolist() == [0]] == [0, 5, 10]
    assert world.scans_due(10 * 1_000_000_000).tolist() == [0]  # long after: the schedule
    assert world.scans_due(10 * 1_000_000_000 + 20_000_000).size == 0  # restarts
    assert World(ROOM, R).scans_due(0).size == 0  # no scan configured


def _due(world: World, ticks: Sequence[int]) -> List[np.ndarray]:
    return [world.scans_due(t).tolist() for t in ticks]


@pytest.mark.parametrize('count, rate, tick_rate', [
    (1000, 10.0, 50.0), (7, 10.0, 50.0), (13, 15.0, 50.0), (300, 10.0, 30.0), (4, 60.0, 50.0)])
def test_scans_are_staggered_each_robot_at_its_rate(count: int, rate: float,
                                                    tick_rate: float) -> None:
    """
    Each robot scans at its own phase: a share of the fleet per tick, each at the rate.

    ``k`` ticks per scan period: no tick scans more than ``ceil(N / k)`` robots, every robot
    scans once per period (to the tick), the robots take turns, and the schedule is a function
    of the tick times alone. Failed before: every robot scanned at the same tick.
    """
    tick = int(round(1e9 / tick_rate))
    period = int(round(1e9 / rate))
    k = max(1.0, period / tick)
    start = 1_700_000_000 * NS_PER_S + 10_000_000
    ticks = [start + n * tick for n in range(int(20 * tick_rate))]
    due = _due(World(None, R, count, ScanConfig(rate=rate), tick_rate=tick_rate), ticks)
    assert due == _due(World(None, R, count, ScanConfig(rate=rate), tick_rate=tick_rate), ticks)
    assert max(len(d) for d in due) <= math.ceil(count / k)
    times = [[] for _ in range(count)]
    for t, d in zip(ticks, due):
        for i in d:
            times[i].append(t)
    span = ticks[-1] - ticks[0]
    for i, got in enumerate(times):
        gaps = np.diff(got)
        if rate >= tick_rate:  # one scan per tick at most: every tick
            assert len(got) == len(ticks)
            continue
        assert gaps.min() > period - tick and gaps.max() < period + tick, (i, gaps)
        assert abs(len(got) - span / period) <= 1.0  # at the rate, over time
    counts = [len(got) for got in times]
    assert max(counts) - min(counts) <= 1  # fair: no robot scans more often than another
    if count > 1 and rate < tick_rate:
        assert len({got[0] for got in times}) > 1  # staggered: not all at the first tick


@pytest.mark.parametrize('count', [1, 2, 1000])
def test_staggered_scans_survive_clock_jumps(count: int) -> None:
    """
    A clock that jumps back starts again, a standing one scans nothing, a stall is no burst.

    After a jump back the first tick scans its share again (the scans do not fall silent
    until the old time comes round), a tick at the same time as the previous one scans
    nothing, and after a stall of seconds the first tick scans at most two ticks' shares (the
    catch-up is two ticks at most), then the shares go on; every robot scans within a period
    and a tick.
    """
    tick, period = 20_000_000, 100_000_000
    share = math.ceil(count / 5)
    world = World(None, R, count, ScanConfig(rate=10.0), tick_rate=50.0)
    start = 1000 * NS_PER_S
    run = [start + n * tick for n in range(50)]
    back = [5 * NS_PER_S + n * tick for n in range(50)]       # a looped bag: 1000 s -> 5 s
    stall = [back[-1] + 3 * NS_PER_S + n * tick for n in range(50)]  # 3 s without a tick
    due = _due(world, run)
    assert world.scans_due(run[-1]).size == 0  # the same time again: nothing due
    after_back, after_stall = _due(world, back), _due(world, stall)
    assert 0 in after_back[0] and len(after_stall[0]) <= math.ceil(2 * count / 5)
    for part in (due, after_back, after_stall[1:]):
        assert max(len(d) for d in part) <= share
    for part in (due, after_back, after_stall):
        first = {}
        for n, d in enumerate(part):
            for i in d:
                first.setdefault(i, n)
        assert len(first) == count and max(first.values()) * tick <= period + tick


@pytest.mark.parametrize('late', [3, 7])
def test_a_late_tick_catches_up_at_most_two_ticks_shares(late: int) -> None:
    """
    Ticks ``late`` times their period apart (an overloaded node): each claims two ticks' times.

    A late tick scans the robots whose times fell in the two tick periods before it (40 ms at
    50 Hz), each once: 60 ms ticks scan each robot at 6.7 Hz, 140 ms ticks at 2.9 Hz, and no
    tick scans more than two ticks' shares. So a node whose scans make it late does not scan
    more for being late. Failed before (bench/world.py, 1000 robots in the hall, load 1.4-4):
    the catch-up was a whole period, every robot at every tick once ticks were 100 ms apart,
    and the node delivered 16 % of its ticks (56.7 % under the rule before that, which
    restarted at one tick's share); with two ticks, 39 %, the scans at the same 7.8 Hz.
    """
    count, tick, period = 300, 20_000_000, 100_000_000
    world = World(None, R, count, ScanConfig(rate=10.0), tick_rate=50.0)
    ticks = [NS_PER_S + n * late * tick for n in range(200)]
    due = _due(world, ticks)
    window = min(late, 2) * tick
    assert max(len(d) for d in due) <= math.ceil(count * window / period)
    assert all(len(set(d)) == len(d) for d in due)
    counts = np.bincount(np.concatenate([d for d in due if d]).astype(int), minlength=count)
    want = (len(ticks) - 1) * window / period  # the grid times the ticks claim, a robot's
    assert counts.min() >= want - 1 and counts.max() <= want + 1, (counts.min(), want)


def test_a_world_with_no_tick_rate_scans_each_robot_once_a_period() -> None:
    """
    ``World``'s default (no ``tick_rate``): the first tick claims about one robot's share.

    The tick's share is unknown, so the first tick and a jump back take one turn's share
    (``P / N``), no robot scans twice within a period, and a stall (3 s) catches up once: each
    robot scans at its first tick after (a scan late by up to a period: its next, on time,
    may come sooner than a period after it).
    """
    world = World(None, R, 4, ScanConfig(rate=10.0))
    tick, period = 20_000_000, 100_000_000
    ticks = [NS_PER_S + n * tick for n in range(30)]
    ticks += [ticks[-1] - 5 * NS_PER_S + n * tick for n in range(30)]  # a jump back
    ticks += [ticks[-1] + 3 * NS_PER_S + n * tick for n in range(30)]  # a stall
    due = _due(world, ticks)
    assert len(due[0]) <= 1 and len(due[30]) <= 1 and due[60] == [0, 1, 2, 3]
    times = [[] for _ in range(4)]
    for t, d in zip(ticks[:60] + ticks[61:], due[:60] + due[61:]):  # the catch-up aside
        for i in d:
            times[i].append(t)
    for got in times:
        gaps = np.diff(got)
        assert gaps[gaps > 0].min() >= period - tick, gaps


def test_a_fleet_of_one_scans_at_the_first_tick_after_each_period_of_the_clock() -> None:
    """
    N = 1: due at the first tick at or after each multiple of the period, jumps and all.

    ``base_node`` is the fleet of one. The grid is the clock's (its zero, not the first tick),
    a late tick catches up two ticks at most (one scan at most), a jump back is a first tick
    again (due, with no tick period; with one, if a multiple lies within the tick before it),
    and a standing or
    slightly earlier clock is not due: a reference written from those rules, on jittered,
    standing, stalled and jumping ticks.
    """
    from diffdrive_ros.core.stamps import StaggeredSchedule

    rng = np.random.default_rng(7)
    steps = rng.choice([0, 1, 19, 20, 21, 20, 20, 150, -3000, -5, 40, 99, 100, 101], 3000)
    ticks = 1_000_000_007 + np.cumsum(steps * 1_000_000)
    for rate, tick in ((10.0, None), (15.0, None), (10.0, 20_000_000), (70.0, 20_000_000)):
        one = StaggeredSchedule(rate, 1, tick)
        p = one.period
        w = p if tick is None else min(tick, p)
        c = p if tick is None else min(2 * tick, p)  # a late tick's catch-up: two ticks
        prev, last, want = None, 0, []
        for t in ticks.tolist():
            if prev is None or t < last:
                lo = t - w
            elif t <= prev:
                want.append(False)
                continue
            else:
                lo = max(prev, t - c)
            hit = t // p > lo // p  # a multiple of the period in (lo, t]
            want.append(hit)
            prev = t
            last = t if hit else last
        assert [one.due(t).tolist() == [0] for t in ticks.tolist()] == want, rate


def test_live_and_replay_scan_a_fleet_at_the_same_ticks_whenever_each_started() -> None:
    """
    A node ticking since 1000.013 s and a replay starting 37 ticks later: the same robots due.

    The replay's ticks start at 1000.753 s, not on a period boundary; at every one of them
    the same robots are due as at the node's. The grid is anchored on the clock, so when
    either started changes nothing. Failed before: each anchored the grid at its own first
    tick, so the replay's phases were 40 ms off the node's.
    """
    tick, n = 20_000_000, 4
    live_ticks = [1000 * NS_PER_S + 13_000_000 + k * tick for k in range(300)]
    names = ['robot1', 'robot2', 'robot3', 'robot4']
    live = World(None, R, n, ScanConfig(rate=10.0), tick_rate=50.0, turns=scan_turns(names))
    replay = World(None, R, n, ScanConfig(rate=10.0), tick_rate=50.0, turns=scan_turns(names))
    due_live = _due(live, live_ticks)
    assert _due(replay, live_ticks[37:]) == due_live[37:]


def test_unknown_cells_are_free_unless_unknown_occupied() -> None:
    """A band of -1 cells: beams and bodies pass by default; with unknown_occupied they stop."""
    from diffdrive_ros.core.grid import Grid

    values = np.zeros((40, 80), dtype=np.int8)
    values[:, 50:60] = -1  # x in [2.5, 3.0) m
    scan = ScanConfig(angle_min=0.0, angle_max=0.0, range_max=3.9, range_min=0.0)
    for occupied, hit in ((False, math.inf), (True, 1.5)):
        grid = Grid(values, 0.05, (0.0, 0.0, 0.0), unknown_occupied=occupied)
        world = World(grid, R, 1, scan)
        assert world.scan([[1.0, 1.0, 0.0]])[0, 0] == pytest.approx(hit, abs=1e-9)
        sim = BaseSimulator(replace(CONFIG, initial_pose=(1.0, 1.0, 0.0)), world)
        _, out = _drive(sim, 1.0, 0.0, 150)
        assert (out.true_pose[0] < 2.5 - R + 1e-9) == occupied


def test_a_new_map_with_a_wall_through_the_robot_lets_it_back_out() -> None:
    """
    A new map (``map_topic``) puts a 0.5 m wall under the body's centre: it backs out west.

    Forward (deeper) it does not move, its wheels stall; backing, it leaves the wall and drives
    on until its body is clear. Failed before: the centre in an occupied cell only turned.
    """
    from diffdrive_ros.core.grid import Grid

    world = World(ROOM, R)
    sim = BaseSimulator(replace(CONFIG, initial_pose=(1.0, 0.0, 0.0)), world)
    t, out = _drive(sim, 0.0, 0.0, 1)
    values = ROOM.values.copy()
    cells = np.floor(ROOM.to_cells([[0.98, 0.0], [1.48, 0.0]])).astype(int)
    values[:, cells[0, 0]:cells[1, 0]] = 100  # x in [0.95, 1.45): the centre 5 cm deep
    world.set_grid(Grid(values, ROOM.resolution, ROOM.origin))
    t, out = _drive(sim, 0.2, 0.0, 25, t)
    assert out.true_pose[0] == pytest.approx(1.0, abs=1e-6)
    t, out = _drive(sim, -0.2, 0.0, 100, t)
    assert out.true_pose[0] < 0.95 - R
    assert float(world.clearances(out.true_pose[None])[0]) >= -1e-12


def test_a_thousand_robots_step_on_issue_28s_floor_and_never_overlap() -> None:
    """
    1000 robots on the 160 m x 100 m shelf floor, 2 s at 50 Hz: clear every fifth tick.

    Most drive circles (0.3 m/s, 0.4 rad/s); a block of 16 packed 1 mm apart drives into itself
    and a row drives into a shelf. Functional bounds only: every body clear of the map and of
    the others, contacts counted, and one pressed step the same with either engine.
    """
    from diffdrive_ros.core import jit
    from diffdrive_ros.core.contact import edge_mask, move_discs
    from helpers import shelf_map

    grid = shelf_map()
    n, radius = 1000, 0.27
    pitch = 2.0 * radius + 1e-3  # the block, in the 5 m aisle above the first row of shelves
    block = np.array([[-70.0 + pitch * (k % 4), -42.0 + pitch * (k // 4), 0.0] for k in range(16)])
    row = np.column_stack([np.linspace(-60.0, -50.0, 8), np.full(8, -43.6), np.full(8, -1.2)])
    places, _ = free_places(grid, radius, n + 100, 4.0, 1.0)
    special = np.concatenate([block, row])
    away = np.hypot(*(places[:, None, :2] - special[None, :, :2]).transpose(2, 0, 1)).min(1) > 1.0
    poses = np.concatenate([special, places[away][:n - 24]])
    poses[:16, 2] = np.where(np.arange(16) < 8, math.pi / 2, -math.pi / 2)  # into each other
    assert World(grid, radius, n).start_problems(poses) == []
    world = World(grid, radius, n)
    fleet = FleetSimulator(CONFIG, poses, list(range(n)), world)
    v, w = np.full(n, 0.3), np.full(n, 0.4)
    v[:24], w[:24] = 0.5, 0.0  # the block straight at its own rows; the row at a shelf
    fleet.set_commands(np.arange(n), v, w, np.zeros(n))
    p = poses
    engines = [False] + ([True] if jit.available('contact_jit') else [])
    for k in range(100):
        if k == 60:  # one pressed step of everybody: the same with either engine
            end = p.copy()
            end[:, :2] += 0.01 * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])])
            steps = [move_discs(grid, p, end, radius, edges=edge_mask(grid.occupied), jit=e)
                     for e in engines]
            for other in steps[1:]:
                np.testing.assert_array_equal(other.poses, steps[0].poses)
            assert steps[0].contact.sum() >= 8
        p = fleet.step((k + 1) * DT, DT).true_pose
        if k % 5:
            continue  # every fifth tick (the pairs cost a million distances)
        assert float(clearance(grid, p[:, :2], radius, reach=0.05).min()) >= -1e-9
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        d[np.arange(n), np.arange(n)] = np.inf
        assert float(d.min()) >= 2.0 * radius - 1e-9
    assert world.touching[:24].sum() >= 16  # the block and the row are pressed, and counted
    assert np.all(world.contacts[:24] >= 1) and np.all(world.contact_ticks >= world.contacts)
    assert world.contacts[24:].sum() < 100  # the circles touch little


def test_refusals_name_the_nearest_overlapping_robot_as_all_pairs_would() -> None:
    """A crowd of 300 random bodies (many overlapping, radii 0.1 to 0.3 m) in the warehouse."""
    rng = np.random.default_rng(28)
    n = 300
    poses = np.column_stack([rng.uniform(1.0, 6.0, n), rng.uniform(1.0, 6.0, n), np.zeros(n)])
    radius = rng.uniform(0.1, 0.3, n)
    world = World(WAREHOUSE, radius, n)
    got = world.start_problems(poses)
    d = np.hypot(poses[:, None, 0] - poses[None, :, 0], poses[:, None, 1] - poses[None, :, 1])
    d = d - radius[:, None] - radius[None, :]
    d[np.arange(n), np.arange(n)] = np.inf
    nearest = d.argmin(axis=1)  # all pairs, one by one: the first of the smallest gaps
    walls = clearance(WAREHOUSE, poses[:, :2], radius)
    robots = [f'robot {i}: ' for i in range(n) if d[i, nearest[i]] < -1e-9 or walls[i] < -1e-9]
    assert [line[:len(who)] for line, who in zip(got, robots)] == robots
    for line, who in zip(got, robots):
        i = int(who.split()[1][:-1])
        if d[i, nearest[i]] < -1e-9:
            assert f'another robot, robot {nearest[i]} (overlap {-d[i, nearest[i]]:.3g} m)' in line
        else:
            assert 'another robot' not in line
    assert len(robots) > 100


def test_a_new_map_for_3000_robots_is_checked_without_all_pairs() -> None:
    """
    3000 robots' start poses on issue 28's floor are checked in a peak of 64 MiB at most.

    Failed before: the gaps of all pairs, 3000 x 3000 at once (a peak of 206 MiB and 2 s, at
    every new map); the refusals are the same as all pairs' (the test above).
    """
    import tracemalloc

    from helpers import shelf_map

    grid = shelf_map()
    poses, _ = free_places(grid, 0.27, 3000, 4.0, 1.0)
    poses[1, :2] = poses[0, :2] + [0.3, 0.0]  # one pair overlapping
    world = World(grid, 0.27, 3000)
    tracemalloc.start()
    try:
        problems = world.start_problems(poses)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20
    assert [p.split(':')[0] for p in problems] == ['robot 0', 'robot 1']
    assert 'another robot, robot 1 (overlap 0.24 m)' in problems[0]


def test_robots_that_do_not_meet_pass_through_and_do_not_see_each_other() -> None:
    """each_other=False: two bodies head on pass through; scans and clearances see the map only."""
    scan = ScanConfig(range_max=10.0, range_min=0.0)
    poses = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, math.pi]])
    world = World(ROOM, R, 2, scan, each_other=False)
    sim = FleetSimulator(CONFIG, poses, [1, 2], world)
    sim.set_commands([0, 1], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0])
    t = 0.0
    for _ in range(50):  # 1 m each: they cross
        t += DT
        out = sim.step(t, DT)
    np.testing.assert_allclose(out.true_pose[:, 0], [0.5, -0.5], atol=1e-9)
    assert world.contacts.tolist() == [0, 0]
    alone = World(ROOM, R, 1, scan)
    np.testing.assert_array_equal(world.scan(poses), np.concatenate(
        [alone.scan(poses[:1]), alone.scan(poses[1:])]))
    np.testing.assert_array_equal(world.clearances(poses), [World(ROOM, R).clearances(p[None])[0]
                                                            for p in poses])
    assert world.start_problems(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])) == []


def test_reseeded_scan_noise_draws_as_a_new_world() -> None:
    """After reseed, robot i's scans are those of a world built with the new seed."""
    scan = ScanConfig(noise_stddev=0.02, range_max=2.2)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    world = World(ROOM, 0.0, 2, scan, seeds=[5, 6])
    world.scan(poses)
    world.reseed([1], [9])
    fresh = World(ROOM, 0.0, 2, scan, seeds=[5, 9]).scan(poses)
    again = world.scan(poses)
    np.testing.assert_array_equal(again[1], fresh[1])
    assert not np.array_equal(again[0], fresh[0])  # robot 0 draws its second scan


def test_an_initialpose_is_checked_against_the_others_without_the_fleets_broad_phase(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """
    One robot's teleport in a fleet of 3000: its own row of gaps, not a hash of every robot.

    The refusal names the robot in the way (the lowest index on a tie), as the broad phase
    would. Failed before: each ``initialpose`` hashed the whole fleet (``near_pairs`` of 3000
    points, 0.83 ms a request against 0.14 ms for the row, load 15: a script placing every
    robot stalled a tick for 2.5 s).
    """
    import diffdrive_ros.core.world as world_module

    calls = []
    real = world_module.StandingDiscs

    def counted(xy: np.ndarray, *args: object) -> object:
        calls.append(xy.shape[0])
        return real(xy, *args)
    monkeypatch.setattr(world_module, 'StandingDiscs', counted)
    n = 3000
    k = int(math.ceil(math.sqrt(n)))
    poses = np.column_stack([np.arange(n) % k * 2.0, np.arange(n) // k * 2.0, np.zeros(n)])
    world = World(None, 0.6, n)
    line = world.teleport(7, [1.0, 0.0, 0.0], poses, poses[7])
    assert 'another robot, robot 0 (overlap 0.2 m)' in line  # robots 0 and 1 tie: robot 0
    assert world.teleport(7, [1.0, 1.0, 0.0], poses, poses[7]) is None
    assert calls == []
    assert [p.split(':')[0] for p in world.start_problems(poses)] == []
    assert calls == [n]  # the whole fleet's check keeps the broad phase


def test_scan_stagger_false_scans_every_robot_at_robot_zeros_ticks() -> None:
    """
    ``scan.stagger: false``: the whole fleet at the ticks robot 0 scans at, and only then.

    DiffDriveFleet observes every agent at once; fleet_node with this parameter is its twin
    (test/learn/test_parity.py). Failed before: there was no such field, robots took turns.
    """
    tick, count = 20_000_000, 7
    ticks = [NS_PER_S + n * tick for n in range(100)]
    together = _due(World(None, R, count, ScanConfig(rate=10.0, stagger=False), tick_rate=50.0),
                    ticks)
    alone = _due(World(None, R, 1, ScanConfig(rate=10.0), tick_rate=50.0), ticks)
    assert [d == list(range(count)) for d in together] == [d == [0] for d in alone]
    assert all(d in ([], list(range(count))) for d in together)
    assert sum(bool(d) for d in together) == 20  # 10 Hz over 2 s


def test_3000_robots_at_one_start_pose_are_refused_in_one_line_in_bounded_memory() -> None:
    """
    3000 identical start poses: one line naming the first two robots, a few MiB, not every pair.

    Failed before: the check listed every pair (4.5 million, 584 MiB and 4.2 CPU-s at load
    0.3 to refuse); now the whole check peaks at 27 MiB and the nodes' refusal (it stops at
    :data:`START_LIMIT` robots) at 18 MiB in 0.07 s.
    """
    import tracemalloc

    from diffdrive_ros.core.world import START_LIMIT

    n = 3000
    names = [f'robot{i}' for i in range(n)]
    world = World(None, 0.27, n)
    poses = np.zeros((n, 3))
    tracemalloc.start()
    try:
        every = world.start_problems(poses, names)
        whole = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        line = world.start_refusal(poses, names)
        first = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(every) == n and every[0] == line.split(' (and ')[0]
    assert line == ('robot0: start pose [0, 0, 0] puts the body (radius 0.27 m) inside another '
                    f'robot, robot1 (overlap 0.54 m) (and at least {START_LIMIT - 1} more)')
    assert whole < 64 << 20 and first < 64 << 20
    assert world.start_problems(poses, names, limit=3) == every[:3]


def test_the_start_check_stops_at_its_limit_and_keeps_the_robot_order() -> None:
    """Off-map, walled-in and overlapping robots: the first ``limit`` refusals, in order."""
    n = 400
    poses = np.column_stack([np.arange(n) % 20 * 0.2 - 2.0, np.arange(n) // 20 * 0.09 - 1.92,
                             np.zeros(n)])  # row 0 in the wall, each row in the next
    poses[1] = [np.nan, 0.0, 0.0]
    world = World(ROOM, 0.05, n)
    every = world.start_problems(poses)
    assert len(every) == n and 'not 3 finite numbers' in every[1]
    assert 'an obstacle of the map' in every[0] and 'robot 20' in every[0]
    for limit in (1, 2, 5, 12):
        assert world.start_problems(poses, limit=limit) == every[:limit]
    assert world.start_refusal(poses).endswith(f'(and at least {9} more)')
    clear = World(ROOM, 0.05, 2)
    assert clear.start_refusal([[0, 0, 0], [1, 0, 0]]) is None
    assert clear.start_refusal([[0, 0, 0], [0.05, 0, 0]]).endswith(' (and 1 more)')


@pytest.mark.parametrize('limit', [0, -1, -10])
def test_a_start_check_limit_below_one_is_refused_naming_it(limit: int) -> None:
    """
    ``limit`` < 1 is a ValueError naming it: an empty list says every body is clear.

    Failed before: ``max(1, limit)`` returned the first refusal for ``limit=0`` (and for any
    negative limit), one line where at most ``limit`` were asked for; returning none instead
    would tell a caller (``place``, ``start_refusal``: "no lines, the poses are clear") that
    two bodies at one point are clear.
    """
    world = World(ROOM, 0.2, 2)
    poses = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    with pytest.raises(ValueError, match=rf'^limit = {limit} is invalid: must be >= 1 '):
        world.start_problems(poses, limit=limit)
    assert len(world.start_problems(poses, limit=1)) == 1 and len(world.start_problems(poses)) == 2


def test_points_at_one_start_pose_are_accepted_without_pairing_them() -> None:
    """
    20000 robots of radius 0 at one pose: points never overlap, so no pair is looked at.

    Accepted, as every tick's move_discs takes them; the check is the poses' own (on the
    map, within the bound), not the 200 million pairs of one hash cell. Failed before: 30
    CPU-s (the broad phase listed every pair of the cell).
    """
    n = 20000
    world = World(WAREHOUSE, 0.0, n)
    poses = np.tile([2.0, 2.0, 0.0], (n, 1))
    start = time.process_time()
    assert world.start_refusal(poses) is None and world.start_problems(poses) == []
    assert time.process_time() - start < 10.0
    poses[7] = [1e7, 0.0, 0.0]  # the poses' own check still runs
    assert world.start_refusal(poses).startswith('robot 7: start pose [1e+07, 0, 0] is beyond')
