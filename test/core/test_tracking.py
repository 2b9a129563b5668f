"""Feedforward (eqs. 1.12-1.13, 1.6), open-loop reproduction and Kanayama feedback."""

import math

from diffdrive_ros.core.geometry import pose_error, wrap_angle
from diffdrive_ros.core.integrators import integrate
from diffdrive_ros.core.kinematics import forward, Geometry, inverse
from diffdrive_ros.core.tracking import (feedforward, feedforward_from_derivatives, Gains,
                                         kanayama, OMEGA_LIMIT, robot_frame_error, SPEED_EPS,
                                         track, Tracker)
from diffdrive_ros.core.trajectories import (Circle, FigureEight, Line, Sine, Trajectory,
                                             Waypoints)
import numpy as np
import pytest

GEOMETRY = Geometry(wheel_radius=0.05, wheel_separation=0.3)


@pytest.mark.parametrize('radius, rate, direction', [
    (1.0, 0.2, 'ccw'), (2.5, 0.7, 'cw'), (0.1, 3.0, 'ccw')])
def test_circle_gives_v_r_omega_and_omega(radius, rate, direction):
    """A circle of radius R at rate Omega: v = R Omega, omega = +-Omega (eqs. 1.12-1.13)."""
    traj = Trajectory(Circle((0.3, -0.2), radius, rate, direction, 0.4))
    v, omega = feedforward(traj.sample(np.linspace(0.0, traj.lap_time, 500)))
    np.testing.assert_allclose(v, radius * rate, rtol=1e-12)
    np.testing.assert_allclose(omega, rate if direction == 'ccw' else -rate, rtol=1e-12)


def test_line_gives_omega_zero():
    """A line: omega = 0, v = its speed."""
    traj = Trajectory(Line((1.0, 2.0), 2.1, 0.35, 5.0), offset=(0.0, 0.0, 0.3))
    v, omega = feedforward(traj.sample(np.linspace(0.0, traj.lap_time, 100)))
    np.testing.assert_allclose(v, 0.35, rtol=1e-12)
    np.testing.assert_allclose(omega, 0.0, atol=1e-12)


def test_figure_eight_omega_is_curvature_times_speed():
    """The omega of eq. 1.13 equals the Gerono curve's geometric curvature times the path speed."""
    a, period = 1.2, 25.0
    t = np.linspace(0.0, period, 1001)
    v, omega = feedforward(Trajectory(FigureEight(a, period)).sample(t))
    # Curvature from the curve's phase parametrisation, independent of time.
    phi = 2 * math.pi * t / period
    xp, yp = a * np.cos(phi), a * np.cos(2 * phi)
    xpp, ypp = -a * np.sin(phi), -2 * a * np.sin(2 * phi)
    kappa = (xp * ypp - yp * xpp) / (xp ** 2 + yp ** 2) ** 1.5
    np.testing.assert_allclose(omega, kappa * v, atol=1e-12)
    # ... and it is the time derivative of the tangent heading.
    t2 = np.linspace(0.0, period, 100001)
    s = Trajectory(FigureEight(a, period)).sample(t2)
    rate = np.gradient(np.unwrap(s.heading), t2)
    np.testing.assert_allclose(feedforward(s)[1][1:-1], rate[1:-1], atol=1e-5)
    assert np.abs(omega).max() > 0.5  # it does turn


@pytest.mark.parametrize('shape', [Sine(0.4, 3.0, 0.25), FigureEight(1.0, 20.0),
                                   Circle(radius=0.8, angular_rate=0.5, direction='cw')],
                         ids=lambda s: s.name)
def test_reverse_flips_v_and_keeps_omega_consistent(shape):
    """Reverse: v < 0 of the same size, the same omega, and omega is d(heading)/dt."""
    t = np.linspace(0.0, shape.lap_time, 20001)
    fwd = Trajectory(shape).sample(t)
    rev = Trajectory(shape, reverse=True).sample(t)
    v_f, w_f = feedforward(fwd)
    v_r, w_r = feedforward(rev)
    assert np.all(v_r < 0.0)
    np.testing.assert_allclose(v_r, -v_f, rtol=1e-12)
    np.testing.assert_allclose(w_r, w_f, rtol=1e-12)
    rate = np.gradient(np.unwrap(rev.heading), t)
    np.testing.assert_allclose(w_r[1:-1], rate[1:-1], atol=1e-4)
    # Driving backwards along heading theta moves the body along (x', y') (eq. 1.8).
    np.testing.assert_allclose(v_r * np.cos(rev.heading), rev.dx, atol=1e-12)
    np.testing.assert_allclose(v_r * np.sin(rev.heading), rev.dy, atol=1e-12)


def test_zero_speed_rule_is_bounded():
    """At rest or a cusp omega is finite and bounded; at a smooth stop it goes to 0."""
    v, omega = feedforward_from_derivatives(0.0, 0.0, 1.0, 2.0)
    assert v == 0.0 and omega == 0.0
    # A cusp x = t^3, y = t^2 at t = 0: x' = y' = 0 while y'' = 2.
    t = np.linspace(-1e-3, 1e-3, 2001)
    _, omega = feedforward_from_derivatives(3 * t ** 2, 2 * t, 6 * t, 2.0 + 0 * t)
    assert np.all(np.isfinite(omega)) and np.abs(omega).max() <= OMEGA_LIMIT
    # Near-zero speed with a large acceleration: the clip holds.
    _, omega = feedforward_from_derivatives(0.5 * SPEED_EPS, 0.0, 0.0, 1e6)
    assert abs(omega) == OMEGA_LIMIT
    # The spline starts and stops from rest: omega -> 0, no spikes.
    wp = Trajectory(Waypoints([[0, 0], [1, 0.5], [1.5, 2.0], [0, 2.5]], 0.3, 1.0))
    t = np.linspace(0.0, wp.lap_time, 20001)
    v, omega = feedforward(wp.sample(t))
    assert v[0] == 0.0 and omega[0] == 0.0 and abs(omega[-1]) < 1e-9
    assert np.abs(omega).max() < 5.0
    assert np.max(np.abs(np.diff(omega))) < 1e-2  # continuous, including near rest
    # Before the start: command 0, heading the start tangent.
    later = Trajectory(FigureEight(), start_time=10.0).sample(np.array([0.0, 5.0]))
    v, omega = feedforward(later)
    np.testing.assert_allclose([v, omega], 0.0)
    np.testing.assert_allclose(later.heading, math.pi / 4)


def _open_loop_error(traj, rate):
    """Integrate the feedforward sampled at step midpoints with the exact arc; max error (m)."""
    dt = 1.0 / rate
    n = int(math.floor(traj.lap_time / dt + 1e-9))
    t0 = np.arange(n) * dt
    v, omega = feedforward(traj.sample(t0 + dt / 2))
    poses = integrate('exact', traj.sample(0.0).pose, v, omega, dt)
    ref = traj.sample(t0 + dt)
    err = np.hypot(poses[:, 0] - ref.x, poses[:, 1] - ref.y)
    return err.max(), np.abs(wrap_angle(poses[:, 2] - ref.heading)).max()


@pytest.mark.parametrize('traj', [
    Trajectory(Line((0.0, 0.0), 0.4, 0.3, 3.0)),
    Trajectory(Circle((0.0, 1.0), 1.0, 0.2)),
    Trajectory(Circle((0.0, 0.5), 0.5, 1.0, 'cw'), reverse=True),
    Trajectory(FigureEight(1.0, 60.0), offset=(0.5, 0.5, 1.0)),
    Trajectory(Sine(0.3, 4.0, 0.2)),
], ids=['line', 'circle', 'circle-reverse', 'figure_eight', 'sine'])
def test_open_loop_reproduces_the_reference(traj):
    """
    Feedforward integrated by the exact arc at 100 Hz stays within 1e-6 m over one period.

    The command is held over each step (t_k, t_k + dt] and sampled at the step's midpoint. For
    a constant (v, omega) (line, circle) the arc is the reference itself: error ~1e-13. For the
    figure-eight and the sine (v, omega) vary, and no piecewise-constant command can be exact:
    per step the arc misses the curve by (v omega)' dt^3 / 12 sideways, which sums to a
    second-order error of at most about dt^2 / 12 (2 max|v omega| + integral |v| omega^2 dt)
    plus the midpoint rule's heading error omega'' dt^3 / 24 per step. The shapes here are ones
    where that is below 1e-6 m at 100 Hz (the test below checks the dt^2 behaviour).
    """
    pos, heading = _open_loop_error(traj, 100.0)
    assert pos < 1e-6
    assert heading < 1e-6


def test_open_loop_error_is_second_order():
    """Halving the step divides the figure-eight's open-loop error by about 4 (dt^2)."""
    traj = Trajectory(FigureEight(1.0, 20.0))
    coarse, fine = _open_loop_error(traj, 100.0)[0], _open_loop_error(traj, 200.0)[0]
    assert 3.5 < coarse / fine < 4.5
    assert coarse > 1e-6  # a fast eight at 100 Hz does exceed 1e-6: the bound is real


def test_kanayama_law_and_errors():
    """The Kanayama law term by term, and the error frames."""
    gains = Gains(2.0, 16.0, 8.0)
    pose = np.array([1.0, 2.0, 0.5])
    ref = np.array([1.3, 2.1, 0.8])
    e = robot_frame_error(pose, ref)
    c, s = math.cos(0.5), math.sin(0.5)
    np.testing.assert_allclose(e, [c * 0.3 + s * 0.1, -s * 0.3 + c * 0.1, 0.3], atol=1e-12)
    v, omega = kanayama(0.4, 0.1, e, gains)
    assert v == pytest.approx(0.4 * math.cos(0.3) + 2.0 * e[0])
    assert omega == pytest.approx(0.1 + 0.4 * (16.0 * e[1] + 8.0 * math.sin(0.3)))
    # No error: the feedforward passes unchanged.
    v, omega = kanayama(0.4, 0.1, np.zeros(3), gains)
    assert (v, omega) == (pytest.approx(0.4), pytest.approx(0.1))
    # pose_error: the robot seen from the reference (along, cross, heading).
    err = pose_error([1.0, 1.0, 0.0], [0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(err, [1.0, -1.0, -math.pi / 2], atol=1e-12)
    with pytest.raises(ValueError, match='k_x'):
        Gains(k_x=-1.0)


def _closed_loop(traj, gains, feedback, pose0, radius_error=1.05, rate=100.0, laps=2.0):
    """
    Simulate a base whose true wheel radius is ``radius_error`` times the believed one.

    Each tick asks :class:`Tracker` (the node's tick policy) for the command; commands go
    through eq. 1.6 with the believed geometry and back through eq. 1.5 with the true one, then
    the exact arc; the feedback sees the true pose at the tick (perfect localisation; the
    base's own odometry would not see a wrong radius).
    """
    true_geometry = Geometry(GEOMETRY.wheel_radius * radius_error, GEOMETRY.wheel_separation)
    dt = 1.0 / rate
    n = int(laps * traj.lap_time * rate)
    pose = np.array(pose0, dtype=float)
    errors = np.empty(n)
    tracker = Tracker(rate, gains, odom_timeout=math.inf)
    for k in range(n):
        t = k * dt
        if feedback:  # error against the reference now, feedforward at the step's midpoint
            tracker.set_odometry(pose, t)
        command = tracker.step(traj, t)
        assert command.feedback == feedback
        w_r, w_l = inverse(command.v, command.omega, GEOMETRY)
        v_true, w_true = forward(w_r, w_l, true_geometry)
        pose = integrate('exact', pose, [float(v_true)], [float(w_true)], dt)[0]
        ref = traj.sample(t + dt)
        errors[k] = math.hypot(pose[0] - ref.x, pose[1] - ref.y)
    return errors


def _offset_start(traj, distance=0.3, angle_deg=20.0):
    start = traj.sample(0.0).pose
    th = start[2]
    return [start[0] - distance * math.sin(th), start[1] + distance * math.cos(th),
            th + math.radians(angle_deg)]


@pytest.mark.parametrize('reverse', [False, True], ids=['forward', 'reverse'])
@pytest.mark.slow
def test_feedback_converges_from_an_offset_with_a_wrong_wheel_radius(reverse):
    """0.3 m / 20 deg off, 5 % wrong radius: Kanayama tracking ends below 2 cm, ff alone not."""
    traj = Trajectory(FigureEight(1.0, 30.0), loop=True, reverse=reverse)
    pose0 = _offset_start(traj)
    gains = Gains(2.0, 16.0, 8.0)
    closed = _closed_loop(traj, gains, True, pose0, rate=50.0)
    opened = _closed_loop(traj, gains, False, pose0, rate=50.0)
    last_lap = slice(len(closed) // 2, None)
    assert closed[0] > 0.25
    assert closed[last_lap].max() < 0.02
    assert opened[last_lap].min() > 0.1  # without feedback the error stays


def test_tracker_is_the_tick_policy():
    """Feedforward at t + 1/(2 rate); feedback on odom no older than the timeout; error once."""
    traj = Trajectory(Circle((0.0, 1.0), 1.0, 0.2))
    gains = Gains(2.0, 16.0, 8.0)
    tracker = Tracker(50.0, gains, odom_timeout=0.5)
    cmd = tracker.step(traj, 1.0)  # no odometry yet
    v, omega = feedforward(traj.sample(1.0 + 0.01))
    assert (cmd.v, cmd.omega) == (float(v), float(omega))
    assert not cmd.feedback and cmd.error is None
    np.testing.assert_array_equal(cmd.reference, traj.sample(1.0).pose)
    pose = traj.sample(1.0).pose + np.array([0.05, -0.02, 0.1])
    tracker.set_odometry(pose, 1.0)
    cmd = tracker.step(traj, 1.2)
    v, omega = track(pose, traj.sample(1.0), gains, feedforward_sample=traj.sample(1.21))
    assert cmd.feedback and (cmd.v, cmd.omega) == (float(v), float(omega))
    np.testing.assert_array_equal(cmd.error, pose_error(pose, traj.sample(1.0).pose))
    again = tracker.step(traj, 1.22)  # the same odometry: still feedback, no new error
    assert again.feedback and again.error is None
    stale = tracker.step(traj, 1.51)  # 0.51 s old: feedforward only
    assert not stale.feedback
    tracker.odom_timeout = 1.0
    assert tracker.step(traj, 1.51).feedback
    tracker.clear_odometry()
    assert not tracker.step(traj, 1.52).feedback
