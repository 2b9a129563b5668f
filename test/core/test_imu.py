"""
Tests of diffdrive_ros.core.imu against closed forms (issue 27 section 2; REP 145).

Every test here failed before core/imu.py existed (ImportError of the module).
"""

import math

from diffdrive_ros.core.base import BaseSimulator
from diffdrive_ros.core.fleet import FleetSimulator
from diffdrive_ros.core.imu import (Imu, imu_series, ImuConfig, specific_force,
                                    STANDARD_GRAVITY)
from diffdrive_ros.core.stamps import RateSchedule
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import resolve
import numpy as np
import pytest

G = STANDARD_GRAVITY
MS = 1_000_000


def config(**values: object):
    """Return a base config, no timeout, realism as given."""
    return base_config(resolve(BASE_PARAMS, {'cmd_vel_timeout': 0.0, **values}))


def drive(sim: BaseSimulator, imu: Imu, v: float, omega: float, ticks: int, rate: float):
    """Command (v, omega) at 0, step at ``rate``; return the outputs and the IMU samples."""
    assert sim.set_command(v, omega, 0.0)
    period = int(round(1e9 / rate))
    imu.step(0, [list(sim.config.initial_pose)], 0.0, 0.0)   # at rest at t = 0
    outs, samples = [], []
    for k in range(1, ticks + 1):
        out = sim.step(k * period * 1e-9, period * 1e-9)
        outs.append(out)
        samples.append(imu.step(k * period, [out.true_pose], out.true_v, out.true_omega))
    return outs, samples


def stack(samples, field: str) -> np.ndarray:
    """Return one field of the samples taken, robot 0, ``(K, ...)``."""
    return np.array([getattr(s, field)[0] for s in samples if s is not None])


def test_steady_circle_gyro_is_omega_and_accelerometer_is_centripetal() -> None:
    """A steady circle: gyro z = omega, accel x = 0, y = v omega (eq. 1.1, v^2/R), z = +g."""
    v, omega = 0.5, 0.4
    sim = BaseSimulator(config())
    _, samples = drive(sim, Imu(ImuConfig(rate=50.0), [0]), v, omega, 100, 50.0)
    gyro, accel = stack(samples, 'angular_velocity')[2:], stack(samples, 'linear_acceleration')[2:]
    np.testing.assert_allclose(gyro, np.tile([0.0, 0.0, omega], (len(gyro), 1)), atol=1e-12)
    np.testing.assert_allclose(accel, np.tile([0.0, v * omega, G], (len(accel), 1)),
                               atol=1e-9)


def test_at_rest_the_specific_force_is_plus_g_on_z() -> None:
    """REP 145: an accelerometer at rest reads +g on z and nothing on x and y."""
    np.testing.assert_array_equal(specific_force(0.0, 0.0, 0.0, 0.0), [0.0, 0.0, G])


def test_mount_offset_adds_the_lever_arm_terms() -> None:
    """
    A mount off the centre: the IMU point's acceleration is its world position's second derivative.

    The point ``p + R(yaw) r`` of the true poses (eq. 1.8), differentiated twice numerically
    and rotated into the IMU frame, is an independent check of the centripetal ``omega^2 r``
    and the tangential ``alpha x r`` terms (the dynamic model's angular ramp, eqs. 2.13-2.14).
    """
    rate, mount = 1000.0, (0.12, -0.05, 0.7)
    sim = BaseSimulator(config(model='dynamic', integration_method='exact'))
    imu = Imu(ImuConfig(rate=rate, mount=mount), [0])
    outs, samples = drive(sim, imu, 0.4, 1.5, 300, rate)
    pose = np.array([o.true_pose for o in outs])
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    point = pose[:, :2] + np.stack([c * mount[0] - s * mount[1], s * mount[0] + c * mount[1]], 1)
    dt = 1.0 / rate
    # each tick's velocity holds over the tick before it: the IMU's dv/dt at tick k is the
    # difference of the mean velocities over ticks k and k - 1, as the second difference of
    # the positions at ticks k - 2, k - 1, k
    world = (point[2:] - 2 * point[1:-1] + point[:-2]) / dt ** 2
    heading = pose[2:, 2] + mount[2]
    ch, sh = np.cos(heading), np.sin(heading)
    local = np.stack([ch * world[:, 0] + sh * world[:, 1], -sh * world[:, 0] + ch * world[:, 1]],
                     1)
    accel = stack(samples, 'linear_acceleration')
    assert np.abs(accel[10:, :2]).max() > 0.5                  # a real lever-arm signal
    # where the plant's saturation ends inside a tick the tick's mean velocity (the positions)
    # and its end velocity (the IMU's) differ: leave those few ticks out
    jump = np.abs(np.diff(accel[:, :2], axis=0)).max(axis=1) > 0.05
    kink = np.convolve(np.r_[jump, False], np.ones(7), 'same') > 0
    smooth = ~kink[2:]
    assert smooth.sum() > 250
    np.testing.assert_allclose(accel[2:, :2][smooth], local[smooth], atol=3e-2)
    gyro = stack(samples, 'angular_velocity')
    np.testing.assert_allclose(gyro[:, 2], [o.true_omega for o in outs], atol=0)


def test_torque_limited_ramp_reads_two_metres_per_second_squared() -> None:
    """
    The dynamic model's torque-limited ramp: accelerometer x = 2 tau_max / (m r) = 2.000 m/s^2.

    As test/core/test_dynamics.py's step test (eqs. 2.13-2.14, saturated wheels), with
    tau_max = 0.5 N m, m = 10 kg, r = 0.05 m.
    """
    sim = BaseSimulator(config(model='dynamic', mass=10.0, wheel_radius=0.05,
                               max_wheel_torque=0.5))
    outs, samples = drive(sim, Imu(ImuConfig(rate=1000.0), [0]), 1.0, 0.0, 300, 1000.0)
    accel = stack(samples, 'linear_acceleration')
    assert 2 * 0.5 / (10.0 * 0.05) == 2.0
    np.testing.assert_allclose(accel[:, 0], 2.000, atol=1e-9)
    np.testing.assert_allclose(accel[:, 1:], np.tile([0.0, G], (len(accel), 1)), atol=1e-12)
    assert outs[-1].true_v == pytest.approx(0.6, abs=1e-9)       # still ramping at 0.3 s


def test_wheel_slip_the_imu_keeps_the_true_omega_while_odometry_drifts() -> None:
    """With left wheel slip, the gyro reads the true yaw rate; odometry's omega is wrong."""
    sim = BaseSimulator(config(left_wheel_slip=0.2))
    outs, samples = drive(sim, Imu(ImuConfig(rate=50.0), [0]), 0.5, 0.0, 250, 50.0)
    gyro = stack(samples, 'angular_velocity')[:, 2]
    true_w = np.array([o.true_omega for o in outs])
    odom_w = np.array([o.omega for o in outs])
    np.testing.assert_array_equal(gyro, true_w)
    assert abs(true_w[-1]) > 0.1 and abs(odom_w[-1]) < 1e-12     # the body turns, odom not
    # the heading integrated from the gyro follows the true yaw; odometry's stays at 0
    yaw_gyro = np.cumsum(gyro) / 50.0
    assert yaw_gyro[-1] == pytest.approx(outs[-1].true_pose[2], rel=1e-3)
    assert abs(outs[-1].pose[2]) < 1e-12
    yaw = stack(samples, 'yaw')
    np.testing.assert_array_equal(yaw, [o.true_pose[2] for o in outs])


def test_white_noise_statistics_over_a_long_run() -> None:
    """20000 samples at rest: white noise has mean 0 and the configured std, per axis."""
    cfg = ImuConfig(rate=100.0, gyro_noise=0.02, accel_noise=0.3)
    index, s = imu_series(cfg, [7], np.arange(20000) * 10 * MS, np.zeros((1, 20000, 3)),
                          np.zeros((1, 20000)), np.zeros((1, 20000)))
    assert index.size == 20000
    gyro = s.angular_velocity[0]
    accel = s.linear_acceleration[0] - [0.0, 0.0, G]
    n = len(gyro)
    assert np.all(np.abs(gyro.mean(axis=0)) < 4 * 0.02 / math.sqrt(n))
    assert np.all(np.abs(accel.mean(axis=0)) < 4 * 0.3 / math.sqrt(n))
    np.testing.assert_allclose(gyro.std(axis=0), 0.02, rtol=0.03)
    np.testing.assert_allclose(accel.std(axis=0), 0.3, rtol=0.03)
    assert cfg.gyro_variance == pytest.approx(0.02 ** 2)


def test_turn_on_bias_and_bias_walk_grow_as_sqrt_t() -> None:
    """Over 2000 robots: the turn-on bias has std ``bias``, the walk ``walk sqrt(t)``."""
    robots = 2000
    cfg = ImuConfig(rate=10.0, gyro_bias=0.05, gyro_bias_walk=0.01, accel_bias_walk=0.1)
    imu = Imu(cfg, list(range(robots)))
    zero, at = np.zeros(robots), {}
    for k in range(161):
        got = imu.step(k * 100 * MS, np.zeros((robots, 3)), zero, zero)
        if k in (10, 40, 160):
            at[k / 10.0] = got
    first = imu_series(cfg, list(range(robots)), [0], np.zeros((robots, 1, 3)),
                       np.zeros((robots, 1)), np.zeros((robots, 1)))[1]
    assert first.angular_velocity[:, 0, 2].std() == pytest.approx(0.05, rel=0.06)
    for t, sample in at.items():
        walk = sample.angular_velocity[:, 2] - first.angular_velocity[:, 0, 2]
        assert walk.std() == pytest.approx(0.01 * math.sqrt(t), rel=0.06), t
        accel = sample.linear_acceleration[:, 0]
        assert accel.std() == pytest.approx(0.1 * math.sqrt(t), rel=0.06), t
    # std(16 s) / std(1 s) = sqrt(16)
    ratio = (at[16.0].linear_acceleration[:, 1].std() / at[1.0].linear_acceleration[:, 1].std())
    assert ratio == pytest.approx(4.0, rel=0.1)


def test_noise_is_seeded_per_robot() -> None:
    """The same seed draws the same noise; another seed other noise."""
    cfg = ImuConfig(gyro_noise=0.1)
    a, b = (Imu(cfg, seeds).step(0, np.zeros((2, 3)), [0, 0], [0, 0])
            for seeds in ([3, 4], [3, 5]))
    assert a.angular_velocity[0, 2] == b.angular_velocity[0, 2]
    assert a.angular_velocity[1, 2] != b.angular_velocity[1, 2]


def test_live_equals_the_batch_of_a_bag_bit_for_bit() -> None:
    """Imu tick by tick (nodes) and imu_series (replay) give identical samples, noise on."""
    cfg = ImuConfig(rate=20.0, mount=(0.1, 0.02, 0.3), gyro_noise=0.01, gyro_bias=0.02,
                    gyro_bias_walk=0.003, accel_noise=0.1, accel_bias=0.05,
                    accel_bias_walk=0.01)
    rng = np.random.default_rng(1)
    ticks = np.cumsum(rng.integers(15, 25, 300)) * MS
    pose, v, w = rng.normal(size=(3, 300, 3)), rng.normal(size=(3, 300)), rng.normal(size=(3, 300))
    imu = Imu(cfg, [1, 2, 3])
    live = [imu.step(t, pose[:, k], v[:, k], w[:, k]) for k, t in enumerate(ticks.tolist())]
    index, batch = imu_series(cfg, [1, 2, 3], ticks, pose, v, w)
    assert index.tolist() == [k for k, s in enumerate(live) if s is not None]
    for field in batch._fields:
        got = np.stack([getattr(s, field) for s in live if s is not None], axis=1)
        np.testing.assert_array_equal(got, getattr(batch, field))


def test_one_robot_equals_a_fleet_of_one() -> None:
    """A fleet's IMU row equals the single base's: the same core, one robot or many."""
    cfg = config(left_wheel_slip=0.1)
    one = BaseSimulator(cfg)
    fleet = FleetSimulator(cfg, [[0.0, 0.0, 0.0]], [0])
    _, alone = drive(one, Imu(ImuConfig(gyro_noise=0.1), [0]), 0.3, 0.2, 60, 50.0)
    fleet.set_commands([0], [0.3], [0.2], [0.0])
    imu = Imu(ImuConfig(gyro_noise=0.1), [0])
    imu.step(0, [[0.0, 0.0, 0.0]], [0.0], [0.0])
    for k, mine in enumerate(alone, start=1):
        out = fleet.step(k * 0.02, 0.02)
        got = imu.step(k * 20 * MS, out.true_pose, out.true_v, out.true_omega)
        np.testing.assert_allclose(got.linear_acceleration, mine.linear_acceleration,
                                   atol=1e-12)
        np.testing.assert_allclose(got.angular_velocity, mine.angular_velocity, atol=1e-12)


def test_rate_above_the_ticks_gives_one_sample_per_tick() -> None:
    """At most one sample per tick, as the scan (RateSchedule, the one schedule)."""
    schedule = RateSchedule(500.0)
    assert all(schedule.due(k * 20 * MS) for k in range(10))
    schedule = RateSchedule(10.0)
    assert [schedule.due(k * 20 * MS) for k in range(11)] == [True] + [False] * 4 + [True] \
        + [False] * 4 + [True]


def test_config_refuses_negative_noise() -> None:
    """A negative noise term is named."""
    with pytest.raises(ValueError, match='gyro_bias_walk'):
        ImuConfig(gyro_bias_walk=-1.0)


def test_forget_drops_the_previous_tick_of_a_reset_robot() -> None:
    """A robot reset to rest (reset_odometry) shows no deceleration spike; the others do."""
    imu = Imu(ImuConfig(rate=50.0), [0, 1])
    imu.step(0, np.zeros((2, 3)), [0.5, 0.5], [0.0, 0.0])
    imu.forget([0])
    got = imu.step(20 * MS, np.zeros((2, 3)), [0.0, 0.0], [0.0, 0.0])
    assert got.linear_acceleration[0, 0] == 0.0
    assert got.linear_acceleration[1, 0] == pytest.approx(-25.0)


def test_a_backwards_clock_jump_keeps_the_samples_coming_with_no_spike() -> None:
    """
    After the clock jumps back 1.5 s the IMU samples at once, at its rate, and reads no spike.

    It failed before: no sample until the clock was back at the time before the jump (1.5 s of
    silence here; a looped 60 s bag went 60 s without an IMU).
    """
    imu = Imu(ImuConfig(rate=50.0), [0])
    rest = np.zeros((1, 3))
    for k in range(100):                                             # 0 .. 1.98 s at 1 m/s
        imu.step(k * 20 * MS, rest, [1.0], [0.5])
    got = [imu.step(500 * MS + k * 20 * MS, rest, [1.0], [0.5]) for k in range(10)]
    assert all(s is not None for s in got)
    for s in got:
        np.testing.assert_allclose(s.linear_acceleration[0], [0.0, 0.5, G], atol=1e-12)


def test_a_rate_whose_period_is_no_number_is_refused_by_name() -> None:
    """
    imu.rate 1e-300 (inside the parameter's [0, 1000]): one ValueError naming rate.

    It failed before: the config took it and the schedule's period, 1e9 / 1e-300 ns, was
    infinite: OverflowError and a traceback from base_node (the scan's rate too).
    """
    from diffdrive_ros.core.world import ScanConfig
    for make in (ImuConfig, ScanConfig):
        with pytest.raises(ValueError, match=r'^rate = 1e-300 is invalid: must be >= 1e-09'):
            make(rate=1e-300)
        assert make(rate=1e-9).rate == 1e-9


@pytest.mark.parametrize('v, omega', [(0.5, 0.4), (0.5, -0.4), (-0.5, 0.4), (-0.5, -0.4)],
                         ids=['forward left', 'forward right', 'reverse left', 'reverse right'])
def test_steady_circle_signs_with_a_mount_in_both_turns_and_reversing(
        v: float, omega: float) -> None:
    """
    Every sign of a steady circle, at a mount turned 90 degrees: the closed form per axis.

    On base_link the IMU point at r = (x, y) reads ``(-omega^2 x, v omega - omega^2 y)``
    (centripetal towards the turn's centre R = v / omega on y, eq. 1.1; no tangential term on
    a steady circle); the IMU frame is turned by +90 degrees, so its x reads base_link's y and
    its y reads minus base_link's x. A review test (it passes on main): the one circle test
    before had v, omega > 0 only and no mount.
    """
    x, y = 0.2, -0.1
    sim = BaseSimulator(config())
    _, samples = drive(sim, Imu(ImuConfig(rate=50.0, mount=(x, y, math.pi / 2)), [0]),
                       v, omega, 20, 50.0)
    accel = stack(samples, 'linear_acceleration')[2:]
    base_x, base_y = -omega ** 2 * x, v * omega - omega ** 2 * y
    np.testing.assert_allclose(accel, np.tile([base_y, -base_x, G], (len(accel), 1)),
                               atol=1e-12)
    yaw = stack(samples, 'yaw')
    assert np.all(np.diff(yaw) * np.sign(omega) > 0)         # the heading turns with omega


def test_the_lever_arm_tangential_term_has_the_cross_product_sign() -> None:
    """The lever arm alpha x r, alpha on z: (-alpha y, alpha x) on base_link, either sign."""
    for alpha in (2.0, -2.0):
        got = specific_force(0.0, 0.0, 0.0, alpha, mount=(0.1, 0.3, 0.0))
        np.testing.assert_allclose(got, [-alpha * 0.3, alpha * 0.1, G], atol=1e-15)


def test_the_torque_limited_ramp_in_reverse_reads_minus_two() -> None:
    """Reversing from rest at the torque limit: accelerometer x = -2.000 m/s^2 (as forward)."""
    sim = BaseSimulator(config(model='dynamic', mass=10.0, wheel_radius=0.05,
                               max_wheel_torque=0.5))
    _, samples = drive(sim, Imu(ImuConfig(rate=1000.0), [0]), -1.0, 0.0, 300, 1000.0)
    np.testing.assert_allclose(stack(samples, 'linear_acceleration')[:, 0], -2.0, atol=1e-9)
