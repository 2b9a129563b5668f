"""BaseSimulator with model='dynamic': the plant of core.dynamics behind the base (ch. 2)."""

import math

from diffdrive_ros.core.base import BaseSimulator
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import resolve
import numpy as np
import pytest

MASS, RADIUS, SEPARATION, TORQUE = 10.0, 0.05, 0.30, 2.0


def make_sim(**overrides: object) -> BaseSimulator:
    """Build a dynamic base at rest, no timeout, no rate limits, realism off."""
    values = {'model': 'dynamic', 'mass': MASS, 'inertia': 0.5, 'wheel_radius': RADIUS,
              'wheel_separation': SEPARATION, 'max_wheel_torque': TORQUE,
              'wheel_friction': 0.0, 'cmd_vel_timeout': 0.0}
    values.update(overrides)
    return BaseSimulator(base_config(resolve(BASE_PARAMS, values)))


def drive(sim: BaseSimulator, v: float, omega: float, duration: float, rate: float,
          start: float = 0.0):
    """Command (v, omega) at ``start`` and step at ``rate`` for ``duration``."""
    assert sim.set_command(v, omega, start)
    dt = 1.0 / rate
    n = int(round(duration * rate))
    return [sim.step(start + dt * k, dt) for k in range(1, n + 1)]


def test_step_ramps_at_torque_limited_rate() -> None:
    """A 1 m/s step saturates both wheels: true V rises at 2 tau_max/(m r) = 8 m/s^2."""
    sim = make_sim()
    outs = drive(sim, 1.0, 0.0, 0.07, 1000.0)      # saturated for t < 0.075 s (see dynamics)
    t = 1e-3 * np.arange(1, len(outs) + 1)
    true_v = np.array([o.true_v for o in outs])
    slope = 2 * TORQUE / (MASS * RADIUS)
    np.testing.assert_allclose(true_v, slope * t, rtol=0, atol=1e-9)
    assert true_v[-1] < 0.6                          # a ramp, not a jump to the command


def test_step_settles_and_torque_limit_speeds_it_up() -> None:
    """The base reaches the command without overshoot, sooner with a larger torque limit."""
    def crossing(torque: float) -> float:
        outs = drive(make_sim(max_wheel_torque=torque), 1.0, 0.0, 1.0, 50.0)
        true_v = np.array([o.true_v for o in outs])
        assert true_v.max() <= 1.0 + 1e-9
        assert true_v[-1] == pytest.approx(1.0, abs=1e-6)
        return float(np.argmax(true_v >= 0.9))
    assert crossing(4.0) < crossing(1.0)


def test_wheel_efforts_carry_the_torques() -> None:
    """StepOutput.wheel_efforts is [left, right] motor torque: +-tau_max while saturated."""
    sim = make_sim()
    outs = drive(sim, 1.0, 0.0, 0.06, 1000.0)
    np.testing.assert_allclose([o.wheel_efforts for o in outs], TORQUE, rtol=0, atol=1e-12)
    # a pure turn: opposite torques, right wheel forward
    sim = make_sim()
    outs = drive(sim, 0.0, 3.0, 0.01, 1000.0)
    left, right = outs[0].wheel_efforts
    assert right == pytest.approx(TORQUE) and left == pytest.approx(-TORQUE)
    # settled at constant speed with no friction: no torque needed
    sim = make_sim()
    outs = drive(sim, 0.5, 0.0, 2.0, 50.0)
    np.testing.assert_allclose(outs[-1].wheel_efforts, 0.0, atol=1e-9)


def test_friction_shows_in_efforts() -> None:
    """With friction b, holding speed takes b w on each wheel (eq. 2.1 term P)."""
    b = 0.02
    outs = drive(make_sim(wheel_friction=b), 0.5, 1.0, 2.0, 50.0)
    w_r = (0.5 + SEPARATION * 1.0 / 2) / RADIUS
    w_l = (0.5 - SEPARATION * 1.0 / 2) / RADIUS
    np.testing.assert_allclose(outs[-1].wheel_efforts, [b * w_l, b * w_r], atol=1e-7)
    np.testing.assert_allclose(outs[-1].wheel_speeds, [w_l, w_r], atol=1e-6)


def odometry_errors(method: str, rate: float):
    """Drive a left then a right curve; return max position, heading and speed errors, path."""
    sim = make_sim(integration_method=method)
    outs = drive(sim, 0.5, 1.2, 2.0, rate)
    outs += drive(sim, -0.3, -0.8, 2.0, rate, start=2.0)
    pos = max(float(np.hypot(*(o.pose[:2] - o.true_pose[:2]))) for o in outs)
    yaw = max(abs(math.remainder(o.pose[2] - o.true_pose[2], 2 * math.pi)) for o in outs)
    speed = max(abs(o.v - o.true_v) for o in outs)
    path = sum(abs(o.true_v) for o in outs) / rate
    return pos, yaw, speed, path, outs[-1]


@pytest.mark.parametrize('method', ['euler', 'trapezoidal', 'exact'])
@pytest.mark.slow
def test_realism_off_odometry_follows_ground_truth(method: str) -> None:
    """
    With realism off, odometry from the encoders stays on the true path.

    Each tick the encoders give the exact distance ds and heading change dth of the body, so
    the odometry heading is exact (1e-12), and positions only lose *where* in the tick the
    turning happened: Euler (eq. 1.10) at most ds dth / 2 per tick, the midpoint rule (eq. 1.11)
    ds dth**2 / 24 (chord against arc, see the errata) plus, as for the exact arc, the error of
    assuming constant curvature in the few ticks where the plant accelerates. Bounds summed over
    the path at 50 Hz with |omega| <= 1.2 rad/s: 1.9e-2 m (Euler; measured 1.3e-2),
    3.7e-5 m + 1e-5 (midpoint; measured 1.9e-5), 1e-5 (exact; measured 2.7e-6). The errors
    shrink with the tick as integration errors must: first order for Euler, second order for
    the others (20x shorter ticks: /20 and /400 measured). The odometry speed is the tick
    average, the true speed the end-of-tick value: they differ by at most a_max dt / 2.
    """
    dt = 1 / 50.0
    pos, yaw, speed, path, last = odometry_errors(method, 50.0)
    dth = 1.2 * dt
    bound = {'euler': path * dth / 2, 'trapezoidal': path * dth ** 2 / 24 + 1e-5,
             'exact': 1e-5}[method]
    assert pos < bound
    assert yaw < 1e-12
    a_max = 2 * TORQUE / (MASS * RADIUS)
    assert speed <= a_max * dt / 2
    assert last.v == pytest.approx(last.true_v, abs=1e-9)    # settled: equal again
    fine = odometry_errors(method, 1000.0)[0]
    assert fine < pos / ({'euler': 10.0}.get(method, 100.0))


@pytest.mark.parametrize('realism', [
    {'true_wheel_radius': 0.051, 'true_wheel_separation': 0.29, 'right_wheel_slip': 0.1},
    {'left_wheel_radius_multiplier': 1.02, 'right_wheel_radius_multiplier': 0.99},
])
def test_steady_state_matches_kinematic_model(realism: dict) -> None:
    """
    Once settled, the dynamic base moves as the kinematic one, realism included.

    The wheel-speed controller tracks the wheel speeds of eq. 1.6 with the believed geometry;
    the body then moves by the true geometry and slip (eq. 1.5), in both models. The second
    case has unequal (believed = true) radii: odometry must still equal ground truth.
    """
    last = {}
    for model in ('kinematic', 'dynamic'):
        sim = make_sim(model=model, **realism)
        last[model] = drive(sim, 0.5, 0.5, 3.0, 50.0)[-1]
    kin, dyn = last['kinematic'], last['dynamic']
    if 'right_wheel_slip' in realism:
        assert kin.true_v != pytest.approx(0.5, abs=1e-3)  # the realism does change the motion
    else:
        assert dyn.v == pytest.approx(dyn.true_v, abs=1e-9)
        assert dyn.omega == pytest.approx(dyn.true_omega, abs=1e-9)
    for name in ('true_v', 'true_omega', 'v', 'omega'):
        assert getattr(dyn, name) == pytest.approx(getattr(kin, name), abs=1e-9), name
    np.testing.assert_allclose(dyn.wheel_speeds, kin.wheel_speeds, atol=1e-8)


@pytest.mark.parametrize('tau', [0.05, 0.2])
def test_velocity_time_constant_sets_the_unsaturated_response(tau: float) -> None:
    """Below the torque limit, V follows 1 - exp(-t / velocity_time_constant)."""
    sim = make_sim(velocity_time_constant=tau)
    command = 0.1                                 # 0.1 / tau <= 2 m/s^2 < 8 m/s^2: unsaturated
    outs = drive(sim, command, 0.0, tau, 1000.0)
    # the controller samples every 1 ms, so the discrete law is within ~1 ms of the continuous one
    assert outs[-1].true_v == pytest.approx(command * (1.0 - math.exp(-1.0)), rel=0.02)
    assert max(abs(o.wheel_efforts).max() for o in outs) < TORQUE
