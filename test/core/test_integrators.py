"""Pose integrators: eq. 1.10 (Euler), eq. 1.11 (midpoint, per the errata) and the exact arc."""

import math

from diffdrive_ros.core.geometry import wrap_angle
from diffdrive_ros.core.integrators import (euler, exact, integrate, INTEGRATORS, sinc,
                                            sinc_float, SINC_SERIES_THRESHOLD, step_float,
                                            trapezoidal, trapezoidal_chord_error)
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest


def circle(v: float, omega: float, t: np.ndarray) -> np.ndarray:
    """Analytic solution of eq. 1.9 from the origin, heading 0, constant command."""
    radius = v / omega
    return np.stack([radius * np.sin(omega * t), radius * (1.0 - np.cos(omega * t)),
                     wrap_angle(omega * t)], axis=-1)


def test_eq_1_10_euler_hand_computed() -> None:
    """Eq. 1.10 from (1, 2, pi/2), v = 2, omega = 1, Ts = 0.1: (1, 2.2, pi/2 + 0.1)."""
    pose = euler([1.0, 2.0, math.pi / 2.0], 2.0, 1.0, 0.1)
    np.testing.assert_allclose(pose, [1.0, 2.2, math.pi / 2.0 + 0.1], atol=1e-15)


def test_eq_1_11_trapezoidal_hand_computed() -> None:
    """Eq. 1.11 from the origin, v = 1, omega = pi, Ts = 0.5: midpoint heading pi/4."""
    pose = trapezoidal([0.0, 0.0, 0.0], 1.0, math.pi, 0.5)
    half = 0.5 * math.sqrt(0.5)
    np.testing.assert_allclose(pose, [half, half, math.pi / 2.0], atol=1e-15)


def test_exact_quarter_circle_hand_computed() -> None:
    """Exact arc: v = 1, omega = pi, Ts = 0.5 is a quarter circle of R = 1/pi: (R, R, pi/2)."""
    pose = exact([0.0, 0.0, 0.0], 1.0, math.pi, 0.5)
    np.testing.assert_allclose(pose, [1 / math.pi, 1 / math.pi, math.pi / 2.0], atol=1e-15)


def test_exact_on_circle_after_10000_steps() -> None:
    """The exact rule stays on the analytic circle within 1e-9 m after 10,000 steps."""
    v, omega, dt, n = 0.7, 0.9, 0.01, 10_000
    t = dt * np.arange(1, n + 1)
    poses = integrate('exact', [0.0, 0.0, 0.0], np.full(n, v), np.full(n, omega), dt)
    truth = circle(v, omega, t)
    assert np.max(np.hypot(*(poses[:, :2] - truth[:, :2]).T)) < 1e-9
    np.testing.assert_allclose(np.cos(poses[:, 2] - truth[:, 2]), 1.0, atol=1e-15)


@pytest.mark.parametrize('method', sorted(INTEGRATORS))
def test_every_rule_exact_on_a_line(method: str) -> None:
    """With omega = 0 every rule follows the line within 1e-9 m after 10,000 steps."""
    n, dt, yaw = 10_000, 0.01, 0.3
    poses = integrate(method, [1.0, -2.0, yaw], np.full(n, 1.5), np.zeros(n), dt)
    s = 1.5 * dt * np.arange(1, n + 1)
    np.testing.assert_allclose(poses[:, 0], 1.0 + s * math.cos(yaw), atol=1e-9)
    np.testing.assert_allclose(poses[:, 1], -2.0 + s * math.sin(yaw), atol=1e-9)
    assert np.all(poses[:, 2] == yaw)


def _final_error(method: str, dt: float) -> float:
    v, omega, duration = 1.0, 1.0, 2.0
    n = int(round(duration / dt))
    poses = integrate(method, [0.0, 0.0, 0.0], np.full(n, v), np.full(n, omega), dt)
    truth = circle(v, omega, np.array([duration]))[0]
    return float(np.hypot(*(poses[-1, :2] - truth[:2])))


def test_euler_is_first_order() -> None:
    """Halving Ts halves the eq. 1.10 error (ratio about 2)."""
    ratio = _final_error('euler', 0.02) / _final_error('euler', 0.01)
    assert 1.9 < ratio < 2.1


def test_trapezoidal_is_second_order() -> None:
    """Halving Ts quarters the eq. 1.11 error (ratio about 4): the midpoint rule is RK2."""
    ratio = _final_error('trapezoidal', 0.02) / _final_error('trapezoidal', 0.01)
    assert 3.9 < ratio < 4.1


def test_trapezoidal_heading_exact_and_error_is_the_chord_error() -> None:
    """Errata of eq. 1.11: heading exact; per-step error is v Ts (1 - sinc(omega Ts / 2))."""
    v, omega, dt, yaw = 2.0, 1.5, 0.2, 0.4
    start = np.array([0.5, -0.5, yaw])
    trap = trapezoidal(start, v, omega, dt)
    # analytic arc end point, written independently of the integrators module
    radius = v / omega
    arc = start[:2] + radius * np.array([math.sin(yaw + omega * dt) - math.sin(yaw),
                                         math.cos(yaw) - math.cos(yaw + omega * dt)])
    assert trap[2] == pytest.approx(yaw + omega * dt, abs=1e-15)
    chord = 2.0 * radius * math.sin(omega * dt / 2.0)  # chord of the arc
    predicted = v * dt * (1.0 - math.sin(omega * dt / 2.0) / (omega * dt / 2.0))
    assert v * dt - chord == pytest.approx(predicted, rel=1e-9)
    assert float(trapezoidal_chord_error(v, omega, dt)) == pytest.approx(predicted, rel=1e-12)
    assert math.hypot(*(trap[:2] - arc)) == pytest.approx(predicted, rel=1e-9)
    # the error lies along the chord (midpoint heading): trapezoidal overshoots the arc
    direction = np.array([math.cos(yaw + omega * dt / 2), math.sin(yaw + omega * dt / 2)])
    assert float(np.dot(trap[:2] - arc, direction)) == pytest.approx(predicted, rel=1e-9)


def test_trapezoidal_radius_error_from_chord_error() -> None:
    """Chained eq. 1.11 steps lie on a circle too big by chord_error / (2 sin(omega Ts / 2))."""
    v, omega, dt, n = 1.0, 2.0, 0.05, 2000
    poses = integrate('trapezoidal', [0.0, 0.0, 0.0], np.full(n, v), np.full(n, omega), dt)
    half = omega * dt / 2.0
    rho = v / omega + float(trapezoidal_chord_error(v, omega, dt)) / (2.0 * math.sin(half))
    np.testing.assert_allclose(np.hypot(poses[:, 0], poses[:, 1] - rho), rho, atol=1e-9)
    assert rho - v / omega > 1e-4  # the error is real, not zero
    np.testing.assert_allclose(np.cos(poses[:, 2] - omega * dt * np.arange(1, n + 1)), 1.0,
                               atol=1e-12)


def _arc_reference(omega: np.ndarray, v: float, dt: float) -> np.ndarray:
    """Exact arc end (x, y) from the origin in long double, via the (1 - cos a)/a form."""
    a = omega.astype(np.longdouble) * np.longdouble(dt)
    s = np.sin(a) / a
    c = 2.0 * np.sin(a / 2) ** 2 / a
    ds = np.longdouble(v) * np.longdouble(dt)
    return np.stack([ds * s, ds * c], axis=-1)


def test_exact_continuous_across_small_omega() -> None:
    """No jump anywhere from |omega Ts| = 1e-12 to 1, incl. 1e-6 and the series threshold."""
    dt, v = 0.1, 1.0
    around = [1e-6, 2 * SINC_SERIES_THRESHOLD]  # 1e-6: diff_drive_controller; ours: a/2 = thr
    a = np.concatenate([np.logspace(-12, 0, 20001)]
                       + [x * (1.0 + np.linspace(-1e-6, 1e-6, 2001)) for x in around])
    omega = a / dt
    got = exact(np.zeros((a.size, 3)), v, omega, dt)
    ref = _arc_reference(omega, v, dt)
    err = np.abs(got[:, :2] - ref.astype(float))
    assert np.max(err) < 4e-17  # v Ts = 0.1 m: a few 1e-17 is machine precision
    # straight limit: omega = 0 is the line, and tiny omega is continuous with it
    line = exact([0.0, 0.0, 0.0], v, 0.0, dt)
    np.testing.assert_array_equal(line, [v * dt, 0.0, 0.0])
    tiny = exact([0.0, 0.0, 0.0], v, 1e-300, dt)
    np.testing.assert_allclose(tiny, line, atol=1e-300)


def test_sinc_series_and_direct_agree_at_threshold() -> None:
    """Both branches of sinc agree to machine precision on either side of the threshold."""
    x = SINC_SERIES_THRESHOLD * (1.0 + np.linspace(-1e-3, 1e-3, 10001))
    ref = np.sin(x.astype(np.longdouble)) / x.astype(np.longdouble)
    assert np.max(np.abs(sinc(x) - ref.astype(float))) < 2.3e-16
    assert sinc(0.0) == 1.0


@pytest.mark.parametrize('method', sorted(INTEGRATORS))
def test_integrate_equals_chained_steps(method: str) -> None:
    """integrate() equals calling the one-step rule N times (heading wraps several times)."""
    rng = np.random.default_rng(7)
    n = 500
    v, omega, dt = rng.uniform(-1, 2, n), rng.uniform(-3, 3, n), rng.uniform(0.0, 0.1, n)
    poses = integrate(method, [0.1, 0.2, 3.0], v, omega, dt)
    pose = np.array([0.1, 0.2, 3.0])
    step = INTEGRATORS[method]
    for k in range(n):
        pose = step(pose, v[k], omega[k], dt[k])
        np.testing.assert_allclose(poses[k, :2], pose[:2], atol=1e-12)
        assert math.cos(poses[k, 2] - pose[2]) == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.abs(poses[:, 2]) <= math.pi)


def test_step_broadcasts_over_poses() -> None:
    """One call steps many poses: shape (N, 3) in, (N, 3) out, each as a scalar call."""
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, -1.0, -2.0]])
    out = trapezoidal(poses, np.array([1.0, 2.0, 3.0]), 0.5, 0.1)
    for k in range(3):
        np.testing.assert_array_equal(out[k], trapezoidal(poses[k], [1.0, 2.0, 3.0][k], 0.5,
                                                          0.1))


def test_bad_input_errors() -> None:
    """An unknown method or a malformed pose is a clear ValueError."""
    with pytest.raises(ValueError, match="'rk4'"):
        integrate('rk4', [0, 0, 0], [1.0], [0.0], 0.1)
    with pytest.raises(ValueError, match='pose0'):
        integrate('euler', [0, 0], [1.0], [0.0], 0.1)
    with pytest.raises(ValueError, match='pose'):
        euler([0.0, 0.0], 1.0, 0.0, 0.1)


@settings(max_examples=300, deadline=None)
@given(method=st.sampled_from(sorted(INTEGRATORS)),
       x=st.floats(-100.0, 100.0), y=st.floats(-100.0, 100.0), theta=st.floats(-4.0, 4.0),
       v=st.floats(-5.0, 5.0), omega=st.floats(-20.0, 20.0), dt=st.floats(1e-4, 0.5))
@pytest.mark.slow
def test_step_float_equals_array_step(method: str, x: float, y: float, theta: float, v: float,
                                      omega: float, dt: float) -> None:
    """step_float (eq. 1.10, eq. 1.11, exact arc on floats) matches the array rule."""
    got = step_float(method, x, y, theta, v, omega, dt)
    assert all(type(c) is float for c in got)
    ref = INTEGRATORS[method]([x, y, theta], v, omega, dt)
    np.testing.assert_allclose(got[:2], ref[:2], rtol=1e-15, atol=1e-13)
    assert -math.pi < got[2] <= math.pi
    assert math.cos(got[2] - ref[2]) == pytest.approx(1.0, abs=1e-15)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.floats(-10.0, 10.0), st.floats(-2 * SINC_SERIES_THRESHOLD,
                                                   2 * SINC_SERIES_THRESHOLD)))
def test_sinc_float_equals_sinc(x: float) -> None:
    """sinc_float uses sinc's series and switch: the same value on either side."""
    assert sinc_float(x) == pytest.approx(float(sinc(x)), rel=1e-15, abs=0.0)
