"""Reference trajectories: closed forms, derivatives, the spline, placement in time and space."""

import math

from diffdrive_ros.core.trajectories import (Circle, FigureEight, Line, Sine, Trajectory,
                                             Waypoints)
import numpy as np
import pytest

POINTS = [[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [2.0, 2.0], [0.5, 3.0], [-1.0, 2.0]]


def shapes():
    """Return one of each shape, with non-default parameters."""
    return [
        Line((0.5, -1.0), 0.7, 0.3, 3.0),
        Circle((1.0, 2.0), 1.5, 0.4, 'cw', 0.3),
        FigureEight(1.2, 25.0),
        Sine(0.4, 3.0, 0.25),
        Waypoints(POINTS, 0.3, 1.5),
    ]


@pytest.mark.parametrize('shape', shapes(), ids=lambda s: s.name)
def test_derivatives_match_finite_differences(shape):
    """x', y', x'', y'' are the derivatives of x, y (central differences agree to 1e-6)."""
    traj = Trajectory(shape, offset=(0.3, -0.2, 0.9))
    h = 1e-4
    t = np.linspace(0.1, shape.lap_time - 0.1, 777)
    s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    np.testing.assert_allclose(s.dx, (sp.x - sm.x) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(s.dy, (sp.y - sm.y) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(s.ddx, (sp.dx - sm.dx) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(s.ddy, (sp.dy - sm.dy) / (2 * h), atol=1e-6)


@pytest.mark.parametrize('shape', shapes(), ids=lambda s: s.name)
def test_heading_is_the_tangent_and_offset_moves_the_start(shape):
    """theta_r = atan2(y', x') where moving; the offset pose is a rigid transform of the shape."""
    plain = Trajectory(shape)
    moved = Trajectory(shape, offset=(2.0, -1.0, 0.5))
    t = np.linspace(0.3, shape.lap_time - 0.3, 101)
    s, m = plain.sample(t), moved.sample(t)
    np.testing.assert_allclose(np.cos(s.heading), s.dx / s.speed, atol=1e-12)
    np.testing.assert_allclose(np.sin(s.heading), s.dy / s.speed, atol=1e-12)
    c, sn = math.cos(0.5), math.sin(0.5)
    np.testing.assert_allclose(m.x, 2.0 + c * s.x - sn * s.y, atol=1e-12)
    np.testing.assert_allclose(m.y, -1.0 + sn * s.x + c * s.y, atol=1e-12)
    np.testing.assert_allclose(m.speed, s.speed, atol=1e-12)
    np.testing.assert_allclose(np.cos(m.heading - s.heading - 0.5), 1.0, atol=1e-12)


def test_circle_closed_form():
    """A circle of radius R at rate Omega stays at distance R from its centre at speed R Omega."""
    circle = Circle((1.0, -2.0), 2.5, 0.4, 'ccw', 1.0)
    s = Trajectory(circle).sample(np.linspace(0.0, circle.lap_time, 200))
    np.testing.assert_allclose(np.hypot(s.x - 1.0, s.y + 2.0), 2.5, atol=1e-12)
    np.testing.assert_allclose(s.speed, 2.5 * 0.4, atol=1e-12)
    assert circle.lap_time == pytest.approx(2 * math.pi / 0.4)
    # The default circle starts at the origin heading +x.
    start = Trajectory(Circle()).sample(0.0)
    np.testing.assert_allclose(start.pose, [0.0, 0.0, 0.0], atol=1e-12)


def test_figure_eight_is_gerono():
    """The figure-eight is x = a sin(wt), y = a sin(wt) cos(wt), closed after one period."""
    a, period = 1.3, 20.0
    t = np.linspace(0.0, period, 301)
    s = Trajectory(FigureEight(a, period)).sample(t)
    w = 2 * math.pi / period
    np.testing.assert_allclose(s.x, a * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(s.y, a * np.sin(w * t) * np.cos(w * t), atol=1e-12)
    assert s.speed.min() == pytest.approx(a * w * math.sqrt(7) / 4, rel=1e-3)  # never at rest
    assert s.heading[0] == pytest.approx(math.pi / 4)


def test_sine_closed_form():
    """The sine is y = A sin(2 pi x / lambda) with x' = u."""
    s = Trajectory(Sine(0.4, 3.0, 0.25)).sample(np.linspace(0.0, 12.0, 100))
    np.testing.assert_allclose(s.y, 0.4 * np.sin(2 * math.pi * s.x / 3.0), atol=1e-12)
    np.testing.assert_allclose(s.dx, 0.25, atol=1e-12)


def _knot_times(wp):
    """Return the times at which the reference reaches each waypoint (knot)."""
    q = np.linspace(0.0, wp.knots[-1], 400001)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp.evaluate_q(q)[0], axis=0).T))])
    t = np.linspace(0.0, wp.lap_time, 200001)
    return np.interp(np.interp(wp.knots, q, arc), wp.scaling(t)[0], t)


def test_spline_passes_through_every_waypoint():
    """The spline's value at each knot is the waypoint, and the reference passes through it."""
    wp = Waypoints(POINTS, 0.3, 1.5)
    p, _, _ = wp.evaluate_q(wp.knots)
    np.testing.assert_allclose(p, POINTS, atol=1e-12)
    s = Trajectory(wp).sample(_knot_times(wp))
    np.testing.assert_allclose(np.stack([s.x, s.y], axis=1), POINTS, atol=1e-5)


def test_spline_is_c2_at_the_knots():
    """p, p_q and p_qq are continuous at the inner knots; p_qq = 0 at the ends (natural)."""
    wp = Waypoints(POINTS, 0.3, 1.5)
    inner = wp.knots[1:-1]
    eps = 1e-9
    for k in range(3):
        left = wp.evaluate_q(inner - eps)[k]
        right = wp.evaluate_q(inner + eps)[k]
        np.testing.assert_allclose(left, right, atol=1e-6)
    _, _, pqq_end = wp.evaluate_q(wp.knots[[0, -1]])
    np.testing.assert_allclose(pqq_end, 0.0, atol=1e-9)
    # In time, x'' and y'' are continuous where the reference crosses an inner knot.
    traj = Trajectory(wp)
    t_knots = _knot_times(wp)[1:-1]
    before, after = traj.sample(t_knots - 1e-7), traj.sample(t_knots + 1e-7)
    np.testing.assert_allclose([before.ddx, before.ddy], [after.ddx, after.ddy], atol=1e-5)
    assert np.abs(before.ddx).max() > 0.01  # the path does accelerate there


def test_spline_is_driven_by_arc_length_with_smooth_start_and_stop():
    """Constant cruise speed, zero speed at both ends, s' and s'' continuous, exact length."""
    wp = Waypoints(POINTS, 0.3, 1.5)
    dense = wp.evaluate_q(np.linspace(0.0, wp.knots[-1], 200001))[0]
    assert wp.length == pytest.approx(np.sum(np.hypot(*np.diff(dense, axis=0).T)), abs=1e-6)
    t = np.linspace(0.0, wp.lap_time, 100001)
    s = Trajectory(wp).sample(t)
    cruise = (t > 1.5) & (t < wp.lap_time - 1.5)
    np.testing.assert_allclose(s.speed[cruise], 0.3, atol=1e-9)
    assert s.speed[0] == 0.0 and s.speed[-1] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose([s.x[-1], s.y[-1]], POINTS[-1], atol=1e-9)
    _, ds, dds = wp.scaling(t)
    assert np.max(np.abs(np.diff(ds))) < 1e-4 and np.max(np.abs(np.diff(dds))) < 1e-3
    assert wp.lap_time == pytest.approx(wp.length / 0.3 + 1.5)


def test_short_spline_lowers_the_speed():
    """A path too short to reach the speed within the two ramps still starts and stops at rest."""
    wp = Waypoints([[0.0, 0.0], [0.1, 0.0]], 1.0, 2.0)
    assert wp.cruise_speed == pytest.approx(0.05)
    s = Trajectory(wp).sample(np.linspace(0.0, wp.lap_time, 1001))
    assert s.x[-1] == pytest.approx(0.1) and s.speed.max() == pytest.approx(0.05, rel=1e-3)


def test_start_time_run_once_and_loop():
    """Rest at the start before start_time, at the end after one lap; loop repeats or goes on."""
    shape = FigureEight(1.0, 10.0)
    once = Trajectory(shape, start_time=5.0, loop=False)
    before, after = once.sample(np.array([0.0, 4.9])), once.sample(np.array([15.1, 40.0]))
    for s in (before, after):
        np.testing.assert_allclose([s.dx, s.dy, s.ddx, s.ddy], 0.0)
    np.testing.assert_allclose(before.x, 0.0, atol=1e-12)
    np.testing.assert_allclose(before.heading, math.pi / 4)
    looped = Trajectory(shape, start_time=5.0, loop=True)
    np.testing.assert_allclose(looped.sample(np.array([0.0, 4.9])).pose, before.pose)
    a, b = looped.sample(7.0), looped.sample(37.0)
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-12)
    line = Trajectory(Line(speed=0.5, length=1.0), loop=True)
    assert line.sample(10.0).x == pytest.approx(5.0)  # a looping line goes on
    wp = Trajectory(Waypoints(POINTS, 0.3, 1.5), loop=True)
    np.testing.assert_allclose(wp.sample(wp.lap_time + 1e-9).pose[:2], POINTS[0], atol=1e-6)
    assert once.end_time == 15.0 and looped.end_time == math.inf
    assert once.restarted(1.0).sample(1.0).x == pytest.approx(0.0)


def test_reverse_keeps_the_path_and_turns_the_heading():
    """Reverse: same x(t), y(t), heading + pi, direction -1."""
    fwd = Trajectory(Sine(0.4, 3.0, 0.25))
    rev = Trajectory(Sine(0.4, 3.0, 0.25), reverse=True)
    t = np.linspace(0.0, 12.0, 50)
    f, r = fwd.sample(t), rev.sample(t)
    np.testing.assert_allclose([r.x, r.y, r.dx, r.dy], [f.x, f.y, f.dx, f.dy])
    np.testing.assert_allclose(np.cos(r.heading - f.heading), -1.0, atol=1e-12)
    assert r.direction == -1.0 and f.direction == 1.0
    assert np.all((r.heading > -math.pi) & (r.heading <= math.pi))


def test_path_covers_one_lap():
    """path(count) gives count poses from the start to the end of one lap."""
    traj = Trajectory(FigureEight(1.0, 10.0), loop=True, start_time=3.0)
    poses = traj.path(101)
    assert poses.shape == (101, 3)
    np.testing.assert_allclose(poses[0], poses[-1], atol=1e-12)  # closed
    np.testing.assert_allclose(poses[50, :2], [0.0, 0.0], atol=1e-12)  # the crossing


def test_core_constructors_refuse_what_the_specs_refuse():
    """The core constructors refuse what the specs refuse."""
    with pytest.raises(ValueError, match='circle.radius'):
        Circle(radius=-1.0)
    with pytest.raises(ValueError, match='at least 2'):
        Waypoints([[0.0, 0.0]])
    with pytest.raises(ValueError, match='non-finite'):
        Waypoints([[0.0, 0.0], [math.inf, 1.0]])
    with pytest.raises(ValueError, match='shape'):
        Waypoints([0.0, 1.0, 2.0])


def test_sincos_from_half_angle_tangent_matches_sin_and_cos() -> None:
    """The half-angle tangent form of sin/cos is within 1 ulp of 1, including at odd pi."""
    from diffdrive_ros.core.trajectories import _sincos

    rng = np.random.default_rng(3)
    phi = np.concatenate([rng.uniform(-1e3, 1e3, 100_000), np.pi * np.arange(-7, 8),
                          np.pi / 2 * np.arange(-7, 8), [0.0, 1e-300, 1e10, 1e100]])
    sin, cos = _sincos(phi)
    assert np.all(np.isfinite(sin)) and np.all(np.isfinite(cos))
    np.testing.assert_allclose(sin, np.sin(phi), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(cos, np.cos(phi), rtol=0, atol=2.3e-16)
