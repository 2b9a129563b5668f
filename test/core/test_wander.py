"""Tests of core/wander.py: the reactive wander controller, in closed form, with no ROS."""

import math

from diffdrive_ros.core.noise import noise_key, normal_pair
from diffdrive_ros.core.wander import (LatestScans, scan_problem, surroundings, WanderConfig,
                                       Wanderer)
import numpy as np
import pytest

CONFIG = WanderConfig(speed=0.4, turn_rate=1.5, stop_distance=0.5, slow_distance=1.2,
                      avoid_distance=1.0, half_width=0.3, random_turn=1.0)
ANGLES = np.linspace(-math.pi, math.pi, 721)[:-1]  # 0.5 degree beams, one of them at 0


def _clear() -> np.ndarray:
    return np.full((1, ANGLES.size), np.inf)


def _wall(d: float) -> np.ndarray:
    """Ranges to the wall x = d in front of the scan (no return behind)."""
    with np.errstate(divide='ignore'):
        r = np.where(np.cos(ANGLES) > 1e-9, d / np.cos(ANGLES), np.inf)
    return r[None, :]


def _point(x: float, y: float) -> np.ndarray:
    """Ranges with one return, on the beam nearest the direction of (x, y)."""
    r = _clear()
    k = int(np.argmin(np.abs(np.angle(np.exp(1j * (ANGLES - math.atan2(y, x)))))))
    r[0, k] = math.hypot(x, y)
    return r


def _beam_xy(x: float, y: float) -> tuple:
    """Return the point :func:`_point` really places (on its beam)."""
    k = int(np.argmin(np.abs(np.angle(np.exp(1j * (ANGLES - math.atan2(y, x)))))))
    d = math.hypot(x, y)
    return d * math.cos(ANGLES[k]), d * math.sin(ANGLES[k])


def test_clear_goes_straight_at_speed() -> None:
    """No return at all: v = speed, omega = 0."""
    v, omega = Wanderer(CONFIG, [1]).step(_clear(), ANGLES, 0.1)
    assert v.tolist() == [0.4] and omega.tolist() == [0.0]


def test_far_wall_goes_straight() -> None:
    """A wall beyond slow_distance and avoid_distance changes nothing."""
    v, omega = Wanderer(CONFIG, [1]).step(_wall(1.5), ANGLES, 0.1)
    assert v.tolist() == [0.4] and omega.tolist() == [0.0]


@pytest.mark.parametrize('d', [0.6, 0.85, 0.99])
def test_wall_ahead_slows_linearly_and_steers_to_the_preferred_side(d: float) -> None:
    """A front at d: v = speed (d - stop) / (slow - stop); dead ahead, the robot's own side."""
    w = Wanderer(CONFIG, [7])
    v, omega = w.step(_wall(d), ANGLES, 0.1)
    assert v[0] == pytest.approx(0.4 * (d - 0.5) / 0.7, abs=1e-12)
    assert omega[0] == pytest.approx(-w.preference[0] * 1.5 * (1.0 - d / 1.0), abs=1e-12)


def test_return_on_the_left_outside_the_corridor_steers_right() -> None:
    """A return at (0.8, 0.5): not ahead, full speed, omega = -turn_rate (1 - |p| / avoid)."""
    x, y = _beam_xy(0.8, 0.5)
    v, omega = Wanderer(CONFIG, [1]).step(_point(0.8, 0.5), ANGLES, 0.1)
    assert v[0] == 0.4
    assert omega[0] == pytest.approx(-1.5 * (1.0 - math.hypot(x, y)), abs=1e-12)
    v, omega = Wanderer(CONFIG, [1]).step(_point(0.8, -0.5), ANGLES, 0.1)
    assert omega[0] == pytest.approx(+1.5 * (1.0 - math.hypot(x, y)), abs=1e-12)


def test_return_behind_is_ignored() -> None:
    """Only the front half plane steers: a return right behind leaves the robot straight."""
    v, omega = Wanderer(CONFIG, [1]).step(_point(-0.3, 0.1), ANGLES, 0.1)
    assert v.tolist() == [0.4] and omega.tolist() == [0.0]


def test_blocked_turns_in_place_away_and_keeps_its_direction_until_clear() -> None:
    """Blocked by a return on the left: turn right in place, even once it is on the right."""
    w = Wanderer(CONFIG, [3])
    v, omega = w.step(_point(0.3, 0.1), ANGLES, 0.1)
    assert v.tolist() == [0.0] and omega.tolist() == [-1.5]
    assert w.turning.tolist() == [-1.0]
    v, omega = w.step(_point(0.3, -0.1), ANGLES, 0.1)  # the body turned; it keeps turning
    assert v.tolist() == [0.0] and omega.tolist() == [-1.5]
    v, omega = w.step(_wall(0.9), ANGLES, 0.1)  # between stop and slow: not clear yet
    assert omega.tolist() == [-1.5]


def test_after_a_block_the_extra_turn_is_the_seeded_draw() -> None:
    """Clear again: the turn goes on |n| random_turn seconds, n = draw 1 of the robot's seed."""
    seed, dt = 12, 0.01
    extra = abs(normal_pair(noise_key(seed), 1)[0]) * CONFIG.random_turn
    w = Wanderer(CONFIG, [seed])
    w.step(_point(0.3, 0.1), ANGLES, dt)
    held = 0
    for _ in range(100000):
        v, omega = w.step(_clear(), ANGLES, dt)
        if omega[0] == 0.0:
            break
        assert v.tolist() == [0.0] and omega.tolist() == [-1.5]
        held += 1
    assert v.tolist() == [0.4]
    # The first clear step releases the block, and the turn is held while less than the extra
    # time has passed since: the fewest whole steps that cover it.
    assert 0.05 < extra and abs(extra / dt - round(extra / dt)) > 1e-6  # no tie to round
    assert held == math.ceil(extra / dt)


def test_a_full_turn_without_room_ends_at_stop_distance() -> None:
    """Boxed in at 0.9 m all round: after one full turn the robot drives on, slowly."""
    config = WanderConfig(speed=0.4, turn_rate=2.0, random_turn=0.0)
    w = Wanderer(config, [1])
    w.step(_point(0.3, 0.1), ANGLES, 0.1)
    ring = np.full((1, ANGLES.size), 0.9)
    turned = 0.0
    while w.step(ring, ANGLES, 0.1)[0][0] == 0.0:
        turned += 0.1
        assert turned < 10.0
    assert turned == pytest.approx(2.0 * math.pi / 2.0, abs=0.1 + 1e-9)


def test_minus_inf_is_a_return_at_the_sensor_and_blocks() -> None:
    """REP 117: -inf is nearer than range_min, a return at range 0."""
    r = _clear()
    r[0, 360] = -np.inf
    v, omega = Wanderer(CONFIG, [1]).step(r, ANGLES, 0.1)
    assert v.tolist() == [0.0] and abs(omega[0]) == 1.5


def test_nan_and_ranges_at_range_max_are_no_return() -> None:
    """Ranges NaN (padding, a bad beam) and >= range_max (use_inf: false) are ignored."""
    r = np.full((1, ANGLES.size), 12.0)
    r[0, ::7] = np.nan
    v, omega = Wanderer(CONFIG, [1]).step(r, ANGLES, 0.1, range_max=12.0)
    assert v.tolist() == [0.4] and omega.tolist() == [0.0]
    assert surroundings(CONFIG, r, ANGLES, 12.0).nearest.tolist() == [math.inf]
    assert surroundings(CONFIG, r, ANGLES, 12.5).nearest[0] == pytest.approx(12.0, abs=1e-12)


def test_mount_yaw_turns_the_scan_into_the_base_frame() -> None:
    """A scan mounted backwards sees a wall 'ahead' of it behind the robot: clear."""
    back = WanderConfig(mount=(0.0, 0.0, math.pi))
    v, omega = Wanderer(back, [1]).step(_wall(0.3), ANGLES, 0.1)
    assert v.tolist() == [back.speed] and omega.tolist() == [0.0]


def test_mount_offset_moves_the_returns() -> None:
    """Mounted 0.2 m ahead, a wall 0.45 m from the scan is 0.65 m from the base: front 0.65."""
    config = WanderConfig(mount=(0.2, 0.0, 0.0))
    seen = surroundings(config, _wall(0.45), ANGLES)
    assert seen.front[0] == pytest.approx(0.65, abs=1e-12)
    assert seen.nearest[0] == pytest.approx(0.65, abs=1e-12)


def test_many_robots_in_one_call_equal_each_alone() -> None:
    """One vectorised step of N robots gives each robot's command alone, step after step."""
    rng = np.random.default_rng(4)
    n, seeds = 12, list(range(100, 112))
    fleet = Wanderer(CONFIG, seeds)
    alone = [Wanderer(CONFIG, [s]) for s in seeds]
    for _ in range(40):
        ranges = rng.uniform(0.2, 3.0, (n, ANGLES.size))
        ranges[rng.random((n, ANGLES.size)) < 0.6] = np.inf
        v, omega = fleet.step(ranges, ANGLES, 0.1)
        for i, w in enumerate(alone):
            vi, oi = w.step(ranges[i:i + 1], ANGLES, 0.1)
            assert (v[i], omega[i]) == (vi[0], oi[0])


def test_inactive_robots_stop_and_keep_their_state() -> None:
    """A robot without a fresh scan gets (0, 0); its block goes on when its scans return."""
    w = Wanderer(CONFIG, [1, 2])
    both = np.vstack([_point(0.3, 0.1), _clear()])
    w.step(both, ANGLES, 0.1)
    v, omega = w.step(both, ANGLES, 0.1, active=[False, True])
    assert v.tolist() == [0.0, 0.4] and omega.tolist() == [0.0, 0.0]
    assert w.turning.tolist() == [-1.0, 0.0]


def test_seeds_spread_the_robots_and_repeat() -> None:
    """Facing a wall dead ahead, about half the robots turn each way; the same seeds repeat."""
    seeds = list(range(400))
    ranges = np.repeat(_wall(0.3), len(seeds), axis=0)
    _, omega = Wanderer(CONFIG, seeds).step(ranges, ANGLES, 0.1)
    left = np.mean(omega > 0)
    assert 0.4 < left < 0.6
    _, again = Wanderer(CONFIG, seeds).step(ranges, ANGLES, 0.1)
    assert again.tolist() == omega.tolist()


@pytest.mark.parametrize('kwargs,words', [
    ({'speed': 0.0}, 'speed must be > 0'),
    ({'turn_rate': math.nan}, 'turn_rate must be > 0'),
    ({'stop_distance': 1.0, 'slow_distance': 0.5}, 'must be >= stop_distance'),
    ({'random_turn': -1.0}, 'random_turn must be >= 0'),
    ({'mount': (0.0, 0.0)}, 'mount must be 3 finite values'),
])
def test_bad_config_is_refused(kwargs: dict, words: str) -> None:
    """Each bad value is refused with its name."""
    with pytest.raises(ValueError, match=words):
        WanderConfig(**kwargs)


def test_command_stops_a_robot_whose_scans_stopped_once() -> None:
    """A stale scan: one (0, 0), then nothing; a robot never scanned gets nothing."""
    w = Wanderer(CONFIG, [1, 2, 3])
    scans = LatestScans(3)
    scans.put(0, _clear()[0], ANGLES, math.inf, 10.0)
    scans.put(1, _clear()[0][:100], ANGLES[:100], math.inf, 10.0)  # a shorter scan
    first = w.command(scans, 10.1, 0.5)
    assert first.send.tolist() == [True, True, False]
    assert first.v.tolist() == [0.4, 0.4, 0.0]
    scans.put(0, _clear()[0], ANGLES, math.inf, 10.5)
    second = w.command(scans, 10.7, 0.5)  # robot 1's scan is 0.7 s old
    assert second.send.tolist() == [True, True, False]
    assert second.v.tolist() == [0.4, 0.0, 0.0] and second.omega.tolist() == [0.0, 0.0, 0.0]
    third = w.command(scans, 10.8, 0.5)
    assert third.send.tolist() == [True, False, False]


def test_latest_scans_pad_with_nan() -> None:
    """Scans of different lengths stack into one array, NaN beyond each one's beams."""
    scans = LatestScans(2)
    scans.put(1, [1.0, 2.0], [0.0, 0.1], 5.0, 1.0)
    ranges, angles = scans.arrays()
    assert ranges.shape == (2, 2) and np.isnan(ranges[0]).all()
    assert ranges[1].tolist() == [1.0, 2.0] and angles[1].tolist() == [0.0, 0.1]
    assert scans.range_max.tolist() == [math.inf, 5.0]
    assert LatestScans(2).arrays()[0].shape == (2, 0)
    v, omega = Wanderer(CONFIG, [1, 2]).step(*LatestScans(2).arrays(), 0.1)
    assert v.tolist() == [0.4, 0.4]


@pytest.mark.parametrize('field,value', [
    ('angle_increment', math.nan), ('angle_min', math.inf), ('angle_min', -math.inf),
    ('range_max', math.nan), ('range_max', -1.0), ('range_min', math.nan),
    ('range_min', 13.0), ('angle_increment', 1e308),
])
def test_a_scan_with_unsound_geometry_is_refused_and_its_robot_stops(field: str,
                                                                     value: float) -> None:
    """Returns at 0.2 m (stop at 0.5) that the geometry hides: refused, one (0, 0), no drive."""
    geometry = {'angle_min': -math.pi, 'angle_increment': 2 * math.pi / ANGLES.size,
                'range_min': 0.05, 'range_max': 12.0}
    assert scan_problem(beams=ANGLES.size, **geometry) is None
    w = Wanderer(CONFIG, [1])
    scans = LatestScans(1)
    assert scans.take(0, np.full(ANGLES.size, 5.0), time=10.0, **geometry) is None
    assert w.command(scans, 10.0, 0.5).v.tolist() == [0.4]
    geometry[field] = value
    problem = scans.take(0, np.full(ANGLES.size, 0.2), time=10.1, **geometry)
    assert problem is not None and field in problem
    first = w.command(scans, 10.1, 0.5)
    assert first.send.tolist() == [True]
    assert (first.v.tolist(), first.omega.tolist()) == ([0.0], [0.0])
    assert w.command(scans, 10.2, 0.5).send.tolist() == [False]


def test_a_scan_with_no_ranges_is_refused_and_a_clockwise_one_is_kept() -> None:
    """No beams say nothing of the way ahead (refused); a negative increment is valid ROS."""
    scans = LatestScans(2)
    assert 'no ranges' in scans.take(0, [], 0.0, 0.01, 0.1, 10.0, 1.0)
    assert not scans.fresh(1.0, 1.0)[0]
    beams = 629
    assert scan_problem(math.pi, -0.01, 0.1, 10.0, beams) is None
    assert scans.take(1, np.full(beams, 0.2), math.pi, -0.01, 0.1, 10.0, 1.0) is None
    assert scans.fresh(1.0, 1.0)[1]
