"""The simulated base: command pipeline, timeout, realism options, and batch simulate()."""

from dataclasses import replace
import math
from typing import Dict, List

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, OUTPUT_KEYS, simulate
from diffdrive_ros.core.integrators import trapezoidal_chord_error
from diffdrive_ros.core.kinematics import Geometry, inverse
from diffdrive_ros.core.limits import Limits
import numpy as np
import pytest

GEOM = Geometry(wheel_radius=0.05, wheel_separation=0.3)
DT = 0.02


def run(sim: BaseSimulator, v: float, omega: float, seconds: float, t0: float = 0.0,
        dt: float = DT) -> List:
    """Command (v, omega) at every tick for ``seconds``; return the outputs."""
    outs = []
    for k in range(1, int(round(seconds / dt)) + 1):
        t = t0 + k * dt
        sim.set_command(v, omega, t)
        outs.append(sim.step(t, dt))
    return outs


def step_all(config: BaseConfig, ct: np.ndarray, cv: np.ndarray, cw: np.ndarray,
             ticks: np.ndarray) -> Dict[str, np.ndarray]:
    """Step a fresh simulator tick by tick: the reference for simulate()."""
    sim = BaseSimulator(config)
    order = np.argsort(ct, kind='stable')
    j = 0
    rows: Dict[str, list] = {key: [] for key in OUTPUT_KEYS}
    prev = ticks[0]
    for t in ticks:
        while j < len(order) and ct[order[j]] <= t:
            sim.set_command(cv[order[j]], cw[order[j]], ct[order[j]])
            j += 1
        out = sim.step(t, t - prev)
        prev = t
        for key in OUTPUT_KEYS:
            rows[key].append(getattr(out, key))
    return {key: np.array(value, dtype=float) for key, value in rows.items()}


def test_true_geometry_defaults_to_believed_exactly() -> None:
    """A NaN true radius/separation means the believed values, bit for bit (multipliers too)."""
    cfg = BaseConfig(Geometry(0.05, 0.3, 1.013, 0.991, 1.07))
    true = cfg.true_geometry
    assert true.left_radius == cfg.geometry.left_radius
    assert true.right_radius == cfg.geometry.right_radius
    assert true.separation == cfg.geometry.separation


def test_commanded_circle() -> None:
    """Command v = 0.5, omega = 0.5: a circle of R = 1 (eq. 1.1); wheel speeds from eq. 1.6."""
    cfg = BaseConfig(GEOM, integration_method='exact', cmd_vel_timeout=0.0)
    sim = BaseSimulator(cfg)
    sim.set_command(0.5, 0.5, 0.0)
    outs = [sim.step(k * DT, DT) for k in range(1, 629)]  # 12.56 s, about one turn
    t = DT * np.arange(1, 629)
    poses = np.array([o.pose for o in outs])
    np.testing.assert_allclose(poses[:, 0], np.sin(0.5 * t), atol=1e-9)
    np.testing.assert_allclose(poses[:, 1], 1.0 - np.cos(0.5 * t), atol=1e-9)
    w_r, w_l = inverse(0.5, 0.5, GEOM)
    np.testing.assert_allclose(outs[-1].wheel_speeds, [w_l, w_r], rtol=1e-12)
    assert outs[-1].true_v == pytest.approx(0.5) and outs[-1].true_omega == pytest.approx(0.5)
    assert np.all(np.abs(poses[:, 2]) <= math.pi)


def test_commanded_circle_trapezoidal_error_is_chord_error() -> None:
    """With eq. 1.11 the circle's radius grows by chord_error / (2 sin(omega Ts / 2))."""
    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    sim.set_command(0.5, 2.0, 0.0)
    poses = np.array([sim.step(k * 0.1, 0.1).pose for k in range(1, 200)])
    rho = 0.25 + float(trapezoidal_chord_error(0.5, 2.0, 0.1)) / (2 * math.sin(0.1))
    np.testing.assert_allclose(np.hypot(poses[:, 0], poses[:, 1] - rho), rho, atol=1e-12)


def test_timeout_brings_base_to_rest_through_decel_limit() -> None:
    """After cmd_vel_timeout the target is 0; v falls by max_deceleration * dt per tick."""
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.5, linear=Limits(max_deceleration=1.0),
                     angular=Limits(max_deceleration=2.0))
    sim = BaseSimulator(cfg)
    sim.set_command(0.5, 1.0, 0.0)
    outs = [sim.step(k * DT, DT) for k in range(1, 101)]
    v = np.array([o.true_v for o in outs])
    w = np.array([o.true_omega for o in outs])
    t = DT * np.arange(1, 101)
    fresh = t <= 0.5 + 1e-12
    np.testing.assert_allclose(v[fresh], 0.5)  # no acceleration limit: full speed at once
    # timed out from t = 0.52: 0.5 m/s at 1 m/s^2 takes 25 ticks; 1 rad/s at 2 rad/s^2 too
    stale = ~fresh
    expected_v = np.maximum(0.5 - 1.0 * (t[stale] - 0.5), 0.0)
    np.testing.assert_allclose(v[stale], expected_v, atol=1e-12)
    np.testing.assert_allclose(w[stale], np.maximum(1.0 - 2.0 * (t[stale] - 0.5), 0.0),
                               atol=1e-12)
    assert v[-1] == 0.0 and w[-1] == 0.0
    np.testing.assert_array_equal(outs[-1].pose, outs[-20].pose)  # at rest


def test_timeout_zero_disables() -> None:
    """cmd_vel_timeout = 0 keeps the last command forever."""
    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    sim.set_command(0.3, 0.0, 0.0)
    out = sim.step(1000.0, DT)
    assert out.true_v == pytest.approx(0.3)


def test_non_finite_command_rejected_previous_kept() -> None:
    """set_command refuses NaN/inf (returns False) and the base goes on with the old one."""
    sim = BaseSimulator(BaseConfig(GEOM))
    assert sim.set_command(0.4, 0.1, 0.0)
    assert not sim.set_command(math.nan, 0.0, 0.01)
    assert not sim.set_command(0.1, math.inf, 0.01)
    assert not sim.set_command(0.1, 0.0, math.nan)
    out = sim.step(0.02, DT)
    assert out.cmd_v == pytest.approx(0.4) and out.cmd_omega == pytest.approx(0.1)
    # the timeout still counts from the last accepted stamp (0.0)
    assert sim.step(0.6, DT).cmd_v == 0.0


def test_reset() -> None:
    """reset() returns to initial_pose at rest with zeroed wheels; reset(pose) goes there."""
    sim = BaseSimulator(BaseConfig(GEOM, initial_pose=(1.0, -1.0, 0.5)))
    first = run(sim, 0.5, 0.5, 1.0)
    sim.reset()
    out = sim.step(2.0, 0.0)
    np.testing.assert_array_equal(out.pose, [1.0, -1.0, 0.5])
    np.testing.assert_array_equal(out.true_pose, [1.0, -1.0, 0.5])
    np.testing.assert_array_equal(out.wheel_angles, [0.0, 0.0])
    assert out.v == out.omega == out.true_v == 0.0
    # the same run again gives the same result
    again = run(sim, 0.5, 0.5, 1.0)
    np.testing.assert_array_equal(again[-1].pose, first[-1].pose)
    sim.reset([3.0, 4.0, -1.0])
    np.testing.assert_array_equal(sim.step(5.0, 0.0).pose, [3.0, 4.0, -1.0])
    with pytest.raises(ValueError, match='pose'):
        sim.reset([0.0, math.nan, 0.0])


def test_nonpositive_dt_no_motion() -> None:
    """A step dt <= 0 (or NaN) leaves pose, wheels and limiter state as they were."""
    sim = BaseSimulator(BaseConfig(GEOM, linear=Limits(max_acceleration=1.0)))
    before = run(sim, 0.5, 0.2, 0.2)[-1]
    for dt in (0.0, -0.1, math.nan):
        out = sim.step(0.3, dt)
        np.testing.assert_array_equal(out.pose, before.pose)
        np.testing.assert_array_equal(out.wheel_angles, before.wheel_angles)
        assert out.cmd_v == before.cmd_v and out.stamp == 0.3
    assert sim.step(0.32, DT).cmd_v == pytest.approx(before.cmd_v + 1.0 * DT)


def test_wheel_angles_unwrapped_rate_is_wheel_speed() -> None:
    """Spinning on the spot: angles grow past 2 pi without wrapping; their rate is w (eq. 1.6)."""
    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    outs = run(sim, 0.0, 3.0, 4.0)
    angles = np.array([o.wheel_angles for o in outs])
    speeds = np.array([o.wheel_speeds for o in outs])
    w_r, w_l = inverse(0.0, 3.0, GEOM)
    assert angles[-1, 1] == pytest.approx(w_r * 4.0) and angles[-1, 1] > 10 * math.pi
    assert angles[-1, 0] == pytest.approx(w_l * 4.0)
    np.testing.assert_allclose(np.diff(angles, axis=0) / DT, speeds[1:], rtol=1e-9)
    np.testing.assert_allclose(speeds, np.tile([w_l, w_r], (len(outs), 1)))


def test_saturation_keeps_curvature_in_base() -> None:
    """A command beyond max_wheel_speed is scaled so omega / v (eq. 1.3) is kept."""
    sim = BaseSimulator(BaseConfig(GEOM, max_wheel_speed=10.0))
    out = run(sim, 1.0, 2.0, 0.1)[-1]
    assert max(abs(out.wheel_speeds)) == pytest.approx(10.0)
    assert out.true_omega / out.true_v == pytest.approx(2.0)
    assert out.cmd_v == 1.0  # the rate-limited command, before saturation


def test_rate_limits_hold_in_base() -> None:
    """Linear acceleration and max velocity hold tick by tick."""
    sim = BaseSimulator(BaseConfig(GEOM, linear=Limits(0.4, 0.5, 2.0)))
    v = np.array([o.true_v for o in run(sim, 1.0, 0.0, 2.0)])
    assert np.max(np.diff(np.concatenate([[0.0], v]))) <= 0.5 * DT + 1e-12
    assert v.max() == pytest.approx(0.4) and v[-1] == pytest.approx(0.4)


def test_realism_off_odometry_equals_truth_exactly() -> None:
    """All realism off: odometry pose and twist are bit-identical to ground truth."""
    for method in ('euler', 'trapezoidal', 'exact'):
        cfg = BaseConfig(Geometry(0.05, 0.3, 1.01, 0.98, 1.03), integration_method=method,
                         max_wheel_speed=12.0, linear=Limits(1.0, 0.7, 1.5),
                         angular=Limits(2.0, 1.0, 3.0))
        sim = BaseSimulator(cfg)
        for k, out in enumerate(run(sim, 0.8, -1.3, 3.0) + run(sim, -0.2, 2.5, 3.0, t0=3.0)):
            np.testing.assert_array_equal(out.pose, out.true_pose)
            assert out.v == out.true_v and out.omega == out.true_omega
        rng = np.random.default_rng(2)
        ticks = np.cumsum(rng.uniform(0.0, 0.05, 500))
        res = simulate(cfg, ticks[::5], rng.uniform(-1, 1, 100), rng.uniform(-2, 2, 100), ticks)
        np.testing.assert_array_equal(res['pose'], res['true_pose'])
        np.testing.assert_array_equal(res['v'], res['true_v'])


def test_slip_makes_odometry_overestimate_distance() -> None:
    """Slip s on both wheels: the body covers (1 - s) of what odometry counts."""
    cfg = BaseConfig(GEOM, left_wheel_slip=0.1, right_wheel_slip=0.1, cmd_vel_timeout=0.0)
    out = run(BaseSimulator(cfg), 0.5, 0.0, 4.0)[-1]
    assert out.pose[0] == pytest.approx(2.0, rel=1e-12)  # what the encoders say
    assert out.true_pose[0] == pytest.approx(2.0 * 0.9, rel=1e-12)
    assert out.pose[0] / out.true_pose[0] == pytest.approx(1.0 / 0.9, rel=1e-12)


def test_unequal_slip_curves_the_true_path() -> None:
    """Right slip only: odometry thinks straight, truth turns at -r w s_r / l (eqs. 1.2, 1.5)."""
    cfg = BaseConfig(GEOM, right_wheel_slip=0.2, cmd_vel_timeout=0.0)
    out = run(BaseSimulator(cfg), 0.5, 0.0, 1.0)[-1]
    assert out.omega == 0.0 and out.pose[1] == 0.0
    assert out.true_omega == pytest.approx(-0.5 * 0.2 / 0.3)
    assert out.true_v == pytest.approx(0.5 * 0.9)


def test_encoder_noise_repeatable_and_seeded() -> None:
    """Same seed: identical runs; other seed: different; noise is reading noise, not a walk."""
    def outputs(seed: int) -> np.ndarray:
        cfg = BaseConfig(GEOM, encoder_noise_stddev=0.01, seed=seed, cmd_vel_timeout=0.0)
        return np.array([o.wheel_angles for o in run(BaseSimulator(cfg), 0.5, 0.3, 40.0)])

    clean = np.array([o.wheel_angles for o in run(
        BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0)), 0.5, 0.3, 40.0)])
    a, b, c = outputs(7), outputs(7), outputs(8)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3
    error = a - clean
    assert error.std() == pytest.approx(0.01, rel=0.1)
    # a random walk would have grown to about 0.01 * sqrt(2000) = 0.45 rad by the end
    assert np.max(np.abs(error[-200:])) < 0.05
    assert abs(error[:1000].std() - error[1000:].std()) < 0.002


def test_encoder_noise_reaches_odometry_and_reset_reseeds() -> None:
    """Odometry differentiates the noisy readings; reset() repeats the same noise."""
    cfg = BaseConfig(GEOM, encoder_noise_stddev=0.01, seed=3, cmd_vel_timeout=0.0)
    sim = BaseSimulator(cfg)
    first = run(sim, 0.5, 0.0, 1.0)
    assert any(o.pose[1] != 0.0 for o in first)  # noise turns the odometry heading
    sim.reset()
    again = run(sim, 0.5, 0.0, 1.0)
    np.testing.assert_array_equal(first[-1].pose, again[-1].pose)
    speeds = np.array([o.wheel_speeds for o in first])
    angles = np.array([o.wheel_angles for o in first])
    np.testing.assert_allclose(np.cumsum(speeds * DT, axis=0), angles, atol=1e-12)


def test_radius_calibration_error_drift_and_fix() -> None:
    """True radius 2% larger: odometry under-counts a straight run by 2%; multiplier fixes it."""
    believed = BaseConfig(GEOM, true_wheel_radius=0.051, cmd_vel_timeout=0.0)
    out = run(BaseSimulator(believed), 0.5, 0.0, 10.0)[-1]
    assert out.pose[0] == pytest.approx(5.0, rel=1e-12)  # IK and odometry both believe 0.05
    assert out.true_pose[0] == pytest.approx(5.0 * 1.02, rel=1e-12)
    assert out.true_pose[0] - out.pose[0] == pytest.approx(0.1, rel=1e-9)
    fixed = replace(believed, geometry=Geometry(0.05, 0.3, 1.02, 1.02))
    out = run(BaseSimulator(fixed), 0.5, 0.0, 10.0)[-1]
    assert abs(out.true_pose[0] - out.pose[0]) < 1e-12
    assert out.true_pose[0] == pytest.approx(5.0, rel=1e-12)


def test_separation_calibration_error() -> None:
    """True separation 10% larger: turning on the spot is 1/1.1 as fast as odometry thinks."""
    cfg = BaseConfig(GEOM, true_wheel_separation=0.33, cmd_vel_timeout=0.0)
    out = run(BaseSimulator(cfg), 0.0, 1.0, 1.0)[-1]
    assert out.omega == pytest.approx(1.0)
    assert out.true_omega == pytest.approx(1.0 / 1.1)


def test_reconfigure_keeps_state() -> None:
    """reconfigure() applies new limits without moving the base or resetting its pose."""
    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    before = run(sim, 0.5, 0.0, 1.0)[-1]
    sim.reconfigure(replace(sim.config, linear=Limits(max_velocity=0.1)))
    after = sim.step(1.02, DT)
    assert after.true_v == pytest.approx(0.1)
    assert after.pose[0] == pytest.approx(before.pose[0] + 0.1 * DT)


CONFIGS = {
    'plain': BaseConfig(GEOM),
    'limits': BaseConfig(Geometry(0.05, 0.3, 1.01, 0.99, 1.02), max_wheel_speed=15.0,
                         linear=Limits(0.8, 0.5, 1.0), angular=Limits(2.0, 1.5, 4.0),
                         cmd_vel_timeout=0.3, integration_method='exact'),
    'realism': BaseConfig(GEOM, integration_method='euler', linear=Limits(max_deceleration=2.0),
                          left_wheel_slip=0.05, right_wheel_slip=0.1, encoder_noise_stddev=0.002,
                          true_wheel_radius=0.052, true_wheel_separation=0.31, seed=11),
}


@pytest.mark.parametrize('name', sorted(CONFIGS))
def test_simulate_equals_stepping(name: str) -> None:
    """simulate() on a whole sequence equals stepping BaseSimulator tick by tick (1e-9)."""
    config = CONFIGS[name]
    rng = np.random.default_rng(5)
    ticks = np.round(np.cumsum(rng.choice([0.0, 0.01, 0.02, 0.03], 3000)), 6) + 0.5
    ct = np.sort(rng.uniform(0.0, ticks[-1], 300))
    ct = ct[(ct < 20.0) | (ct > 26.0)]  # a gap: the timeout fires
    cv = rng.uniform(-1.0, 1.0, ct.size)
    cw = rng.uniform(-3.0, 3.0, ct.size)
    cv[::17] = math.nan  # refused, as set_command does
    ct[5] = ct[4]  # two commands at one time: the later wins
    res = simulate(config, ct, cv, cw, ticks)
    ref = step_all(config, ct, cv, cw, ticks)
    for key in OUTPUT_KEYS:
        assert res[key].shape == ref[key].shape, key
        if key in ('pose', 'true_pose'):
            np.testing.assert_allclose(res[key][:, :2], ref[key][:, :2], atol=1e-9, err_msg=key)
            np.testing.assert_allclose(np.cos(res[key][:, 2] - ref[key][:, 2]), 1.0,
                                       atol=1e-15, err_msg=key)
        else:
            np.testing.assert_allclose(res[key], ref[key], atol=1e-9, rtol=0, err_msg=key)
    assert np.ptp(res['pose'][:, 0]) > 0.1  # it moved
    if name == 'limits':
        assert np.any(res['cmd_v'][1:] == 0.0) and np.max(np.abs(res['wheel_speeds'])) <= 15.0


def test_simulate_starts_at_rest_and_checks_input() -> None:
    """The first tick has dt = 0 (initial state); bad arrays are clear errors."""
    cfg = BaseConfig(GEOM, initial_pose=(1.0, 2.0, 0.0))
    res = simulate(cfg, [0.0], [1.0], [0.0], [0.0, 0.1])
    np.testing.assert_array_equal(res['pose'][0], [1.0, 2.0, 0.0])
    assert res['v'][0] == 0.0 and res['pose'][1, 0] == pytest.approx(1.1)
    empty = simulate(cfg, [], [], [], [0.0, 1.0])
    np.testing.assert_array_equal(empty['pose'], [[1.0, 2.0, 0.0]] * 2)
    with pytest.raises(ValueError, match='cmd_times'):
        simulate(cfg, [0.0, 1.0], [1.0], [0.0], [0.0])
    with pytest.raises(ValueError, match='tick_times'):
        simulate(cfg, [0.0], [1.0], [0.0], [0.0, math.nan])


def test_step_outputs_are_fresh_arrays() -> None:
    """Changing a returned output's arrays does not reach the simulator's state."""
    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    sim.set_command(0.5, 1.0, 0.0)
    out = sim.step(0.01, DT)
    kept = sim.step(0.01, 0.0)
    for name in ('pose', 'wheel_angles', 'wheel_speeds', 'wheel_efforts', 'true_pose'):
        getattr(out, name)[:] = 99.0
    again = sim.step(0.01, 0.0)
    for name in ('pose', 'wheel_angles', 'wheel_speeds', 'wheel_efforts', 'true_pose'):
        np.testing.assert_array_equal(getattr(again, name), getattr(kept, name), err_msg=name)
        assert getattr(again, name).dtype == np.float64
    assert again.pose[0] == pytest.approx(0.5 * DT * math.cos(DT / 2.0)) and again.v == 0.5


def test_simulate_regular_ticks_and_unsorted_commands() -> None:
    """Regular ticks (only the first stands still) and commands out of order equal stepping."""
    config = CONFIGS[sorted(CONFIGS)[0]]
    rng = np.random.default_rng(9)
    ticks = 0.5 + 0.02 * np.arange(1500)
    ct = rng.uniform(0.0, ticks[-1], 200)  # not sorted
    cv = rng.uniform(-1.0, 1.0, ct.size)
    cw = rng.uniform(-3.0, 3.0, ct.size)
    res = simulate(config, ct, cv, cw, ticks)
    ref = step_all(config, ct, cv, cw, ticks)
    for key in OUTPUT_KEYS:
        assert res[key].shape == ref[key].shape, key
        np.testing.assert_allclose(res[key], ref[key], atol=1e-9, rtol=0, err_msg=key)
    assert np.ptp(res['pose'][:, 0]) > 0.1
    assert np.array_equal(res['pose'][0], np.asarray(config.initial_pose, dtype=float))


def test_true_wheel_radius_and_per_wheel_radii() -> None:
    """A per-wheel true radius overrides true_wheel_radius for that wheel only; NaN falls back."""
    both = BaseConfig(GEOM, true_wheel_radius=0.06, true_left_wheel_radius=0.049)
    assert both.true_geometry.left_radius == 0.049
    assert both.true_geometry.right_radius == 0.06
    one = BaseConfig(Geometry(0.05, 0.3, 1.0, 1.01), true_right_wheel_radius=0.052)
    assert one.true_geometry.left_radius == one.geometry.left_radius
    assert one.true_geometry.right_radius == 0.052
    assert one.true_geometry.separation == one.geometry.separation
    with pytest.raises(ValueError, match='true_left_wheel_radius'):
        BaseConfig(GEOM, true_left_wheel_radius=-0.05)
    cfg = BaseConfig(GEOM, true_left_wheel_radius=0.048, true_right_wheel_radius=0.051)
    assert (cfg.true_geometry.left_radius, cfg.true_geometry.right_radius) == (0.048, 0.051)


def straight_with_unequal_wheels(model: str, friction: float = 0.0) -> Dict[str, np.ndarray]:
    """Drive 'straight' (omega = 0) for 6 s on a body with r_l = 0.0495, r_r = 0.0505, l = 0.31."""
    cfg = BaseConfig(GEOM, model=model, wheel_friction=friction, integration_method='exact',
                     cmd_vel_timeout=0.0, true_left_wheel_radius=0.0495,
                     true_right_wheel_radius=0.0505, true_wheel_separation=0.31)
    ticks = np.arange(0, 301) * DT
    return simulate(cfg, [0.0], [0.4], [0.0], ticks)


@pytest.mark.parametrize('model, friction', [('kinematic', 0.0), ('dynamic', 0.0),
                                             ('dynamic', 0.05)])
def test_straight_command_with_unequal_wheels_curves_with_the_closed_form_radius(
        model: str, friction: float) -> None:
    """
    A straight command on wheels r_l != r_r turns on the circle of eqs. 1.2-1.5.

    IK (eq. 1.6, believed r = 0.05) turns both wheels at w = v / r = 8 rad/s; the rims move at
    v_i = w r_i (eq. 1.5), so eq. 1.4 gives V = w (r_r + r_l) / 2 = 0.4 m/s, eq. 1.2
    omega = w (r_r - r_l) / l and eq. 1.3 R = (v_r + v_l) / (v_r - v_l) l / 2 = 15.5 m. The
    kinematic body stays on the circle of radius R about (0, R) from the first tick; the
    dynamic one (with and without friction, which couples V and omega) ends on it at the
    closed-form V and omega once its controller settled, the wheels at exactly w.
    """
    w = 0.4 / 0.05
    v_r, v_l = w * 0.0505, w * 0.0495
    radius = (v_r + v_l) / (v_r - v_l) * 0.31 / 2
    assert radius == pytest.approx(15.5)
    out = straight_with_unequal_wheels(model, friction)
    pose = out['true_pose']
    assert out['true_omega'][-1] == pytest.approx((v_r - v_l) / 0.31, rel=1e-9)
    assert out['true_v'][-1] == pytest.approx((v_r + v_l) / 2, rel=1e-9)
    np.testing.assert_allclose(out['wheel_speeds'][-1], [w, w], rtol=1e-9)
    if model == 'kinematic':
        centre_distance = np.hypot(pose[:, 0], pose[:, 1] - radius)
        np.testing.assert_allclose(centre_distance, radius, rtol=1e-12)
        assert pose[-1, 2] == pytest.approx(0.4 * 6.0 / radius, rel=1e-12)
    else:
        assert out['true_v'][-1] / out['true_omega'][-1] == pytest.approx(radius, rel=1e-9)
    # the odometry believes equal wheels: once the wheels turn alike it goes straight
    np.testing.assert_allclose(out['omega'][-50:], 0.0, atol=1e-9)


@pytest.mark.parametrize('v,omega', [(1e308, 1e308), (2e4, 0.0), (0.0, -1e5), (math.inf, 0.0)])
def test_implausible_command_is_refused(v: float, omega: float) -> None:
    """
    A command beyond COMMAND_BOUND (1e308 the example) is refused like a NaN one.

    Before: ``set_command(1e308, 1e308, t)`` was accepted and the pose was NaN a tick later.
    """
    from diffdrive_ros.core.limits import command_problem, COMMAND_BOUND

    sim = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.0))
    assert sim.set_command(0.5, 0.1, 0.0)
    assert not sim.set_command(v, omega, 0.0)
    assert command_problem(v, omega) is not None
    outs = [sim.step(k * DT, DT) for k in range(1, 6)]
    assert all(np.all(np.isfinite(o.pose)) for o in outs)
    assert outs[-1].v == pytest.approx(0.5) and outs[-1].omega == pytest.approx(0.1)
    assert command_problem(COMMAND_BOUND, -COMMAND_BOUND) is None
    res = simulate(BaseConfig(GEOM, cmd_vel_timeout=0.0), [0.0, 0.05], [0.5, v], [0.1, omega],
                   np.arange(6) * DT)
    assert np.all(np.isfinite(res['pose'])) and res['v'][-1] == pytest.approx(0.5)


def test_a_tick_that_overflows_is_undone() -> None:
    """A finite dt so large that the pose overflows: back to the last finite pose, at rest."""
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.0)
    sim = BaseSimulator(cfg)
    sim.set_command(1.0, 0.0, 0.0)
    good = sim.step(DT, DT)
    assert sim.recoveries == 0
    bad = sim.step(DT + 1e308, 1e308)
    assert sim.recoveries == 1
    assert bad.pose.tolist() == good.pose.tolist() and bad.v == 0.0
    assert all(np.all(np.isfinite(getattr(bad, k))) for k in OUTPUT_KEYS)
    after = sim.step(2 * DT + 1e308, DT)  # and carries on from there, the command still held
    assert after.pose[0] == pytest.approx(good.pose[0] + DT) and sim.recoveries == 1
    res = simulate(cfg, [0.0], [1.0], [0.0], [0.0, DT, 1e308])
    assert np.all(np.isfinite(res['pose'])) and res['pose'][-1, 0] == pytest.approx(DT)


def test_dynamic_plant_survives_an_hour_long_tick() -> None:
    """The dynamic model over dt = 1 h (a clock jump) stays finite, in one steady arc."""
    sim = BaseSimulator(BaseConfig(GEOM, model='dynamic', cmd_vel_timeout=0.0))
    sim.set_command(0.5, 0.2, 0.0)
    out = sim.step(3600.0, 3600.0)
    assert all(np.all(np.isfinite(getattr(out, k))) for k in OUTPUT_KEYS)


def test_a_command_stamped_after_the_tick_still_times_out() -> None:
    """An hour-ahead stamp counts from the tick that sees it: its age is never negative."""
    base = BaseSimulator(BaseConfig(GEOM, cmd_vel_timeout=0.5))
    base.step(100.0, 0.0)
    assert base.set_command(0.4, 0.0, 100.0 + 3600.0)
    moving = [base.step(100.0 + 0.02 * k, 0.02).cmd_v for k in range(1, 51)]
    assert moving[0] == 0.4 and moving[-1] == 0.0
    # stale once older than 0.5 s, counted from the first tick that saw it (t = 100.02 s)
    assert 25 <= moving.index(0.0) <= 26
