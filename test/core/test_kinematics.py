"""Kinematics eqs. 1.2-1.9 of the lecture note, each on its own, and wheel-speed saturation."""

import math

from diffdrive_ros.core.kinematics import (body_velocity, forward, forward_float, Geometry,
                                           internal_velocity, inverse, inverse_float,
                                           rim_speeds_to_twist, saturate, saturate_float,
                                           turn_radius)
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

GEOM = Geometry(wheel_radius=0.05, wheel_separation=0.3)

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
positive = st.floats(min_value=0.01, max_value=2.0)
multiplier = st.floats(min_value=0.5, max_value=2.0)
geometries = st.builds(Geometry, positive, positive, multiplier, multiplier, multiplier)


def test_eq_1_2_omega_from_rim_speeds() -> None:
    """Eq. 1.2: omega = (v_r - v_l) / l; v_r = 1.2, v_l = 0.8, l = 0.4 gives 1.0 rad/s."""
    _, omega = rim_speeds_to_twist(1.2, 0.8, 0.4)
    assert omega == pytest.approx(1.0, abs=1e-15)


def test_eq_1_4_v_from_rim_speeds() -> None:
    """Eq. 1.4: v = (v_r + v_l) / 2; v_r = 1.2, v_l = 0.8 gives 1.0 m/s."""
    v, _ = rim_speeds_to_twist(1.2, 0.8, 0.4)
    assert v == pytest.approx(1.0, abs=1e-15)


def test_eq_1_3_turn_radius() -> None:
    """Eq. 1.3: R = (v_r + v_l)/(v_r - v_l) l/2 = 2.0/0.4 * 0.2 = 1.0, and omega = v / R."""
    radius = turn_radius(1.2, 0.8, 0.4)
    assert radius == pytest.approx(1.0, abs=1e-15)
    v, omega = rim_speeds_to_twist(1.2, 0.8, 0.4)
    assert omega == pytest.approx(v / radius)  # eq. 1.1
    # turning right: centre on the right, negative radius
    assert turn_radius(0.8, 1.2, 0.4) == pytest.approx(-1.0)


def test_eq_1_3_turn_radius_straight_point_turn_and_rest() -> None:
    """R is +inf straight ahead, -inf straight back, 0 on the spot, NaN at rest."""
    radius = turn_radius(np.array([1.0, -1.0, 1.0, 0.0]), np.array([1.0, -1.0, -1.0, 0.0]), 0.3)
    assert radius[0] == math.inf
    assert radius[1] == -math.inf
    assert radius[2] == 0.0
    assert math.isnan(radius[3])


def test_eq_1_5_forward() -> None:
    """Eq. 1.5: r = 0.05, l = 0.3, w_r = 10, w_l = 6 gives v = 0.4 m/s, omega = 2/3 rad/s."""
    v, omega = forward(10.0, 6.0, GEOM)
    assert v == pytest.approx(0.4, abs=1e-15)
    assert omega == pytest.approx(0.05 * 4.0 / 0.3, abs=1e-15)


def test_eq_1_5_forward_per_wheel_radius() -> None:
    """With left multiplier 1.1 the left rim speed is w_l * 0.055 in eqs. 1.2 and 1.4."""
    geom = Geometry(0.05, 0.3, left_radius_multiplier=1.1, separation_multiplier=2.0)
    v, omega = forward(10.0, 10.0, geom)
    assert v == pytest.approx((0.5 + 0.55) / 2.0)
    assert omega == pytest.approx((0.5 - 0.55) / 0.6)


def test_eq_1_6_inverse() -> None:
    """Eq. 1.6: v = 0.4, omega = 2/3 gives w_r = (0.8 + 0.2)/0.1 = 10, w_l = 6."""
    w_r, w_l = inverse(0.4, 0.05 * 4.0 / 0.3, GEOM)
    assert w_r == pytest.approx(10.0, abs=1e-13)
    assert w_l == pytest.approx(6.0, abs=1e-13)


def test_eq_1_7_internal_velocity() -> None:
    """Eq. 1.7: body-frame rate is [r/2 (w_r + w_l), 0, r/l (w_r - w_l)]."""
    x_dot, y_dot, th_dot = internal_velocity(np.array([10.0, -2.0]), np.array([6.0, 4.0]), GEOM)
    np.testing.assert_allclose(x_dot, [0.025 * 16.0, 0.025 * 2.0], rtol=1e-15)
    np.testing.assert_array_equal(y_dot, [0.0, 0.0])
    np.testing.assert_allclose(th_dot, [0.05 / 0.3 * 4.0, 0.05 / 0.3 * -6.0], rtol=1e-15)


def test_eq_1_8_body_velocity() -> None:
    """Eqs. 1.8-1.9: theta = pi/3, v = 2, omega = 0.5 gives (1, sqrt 3, 0.5)."""
    x_dot, y_dot, th_dot = body_velocity(math.pi / 3.0, 2.0, 0.5)
    assert x_dot == pytest.approx(1.0, abs=1e-15)
    assert y_dot == pytest.approx(math.sqrt(3.0), abs=1e-15)
    assert th_dot == 0.5


def test_vectorised_shapes_broadcast() -> None:
    """Arrays broadcast: a (4, 1) by (3,) input gives (4, 3) outputs matching scalar calls."""
    w_r = np.linspace(-5.0, 5.0, 4)[:, None]
    w_l = np.array([1.0, 2.0, 3.0])
    v, omega = forward(w_r, w_l, GEOM)
    assert v.shape == omega.shape == (4, 3)
    for i in range(4):
        for j in range(3):
            vs, os_ = forward(float(w_r[i, 0]), float(w_l[j]), GEOM)
            assert v[i, j] == vs and omega[i, j] == os_


@settings(max_examples=200, deadline=None)
@given(geometries, finite, finite)
def test_inverse_of_forward_is_identity(geom: Geometry, w_r: float, w_l: float) -> None:
    """IK(FK(w_r, w_l)) == (w_r, w_l) for any geometry (eqs. 1.5 and 1.6 are inverses)."""
    back = inverse(*forward(w_r, w_l, geom), geom)
    np.testing.assert_allclose(back, [w_r, w_l], rtol=1e-9, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(geometries, finite, finite)
def test_forward_of_inverse_is_identity(geom: Geometry, v: float, omega: float) -> None:
    """FK(IK(v, omega)) == (v, omega) for any geometry."""
    back = forward(*inverse(v, omega, geom), geom)
    np.testing.assert_allclose(back, [v, omega], rtol=1e-9, atol=1e-9)


def test_saturate_keeps_curvature_and_respects_limit() -> None:
    """The faster wheel ends at the limit, both scale alike, so omega / v is unchanged."""
    w_r, w_l = inverse(1.0, 2.0, GEOM)  # w_r = 26, w_l = 14
    s_r, s_l = saturate(w_r, w_l, 10.0)
    assert max(abs(s_r), abs(s_l)) == pytest.approx(10.0)
    assert s_r / s_l == pytest.approx(w_r / w_l)
    v, omega = forward(s_r, s_l, GEOM)
    assert omega / v == pytest.approx(2.0)
    assert v == pytest.approx(10.0 / 26.0)


def test_saturate_negative_and_vectorised() -> None:
    """Backward or spinning commands are limited by |w| and keep their signs."""
    s_r, s_l = saturate(np.array([-20.0, 5.0, 12.0]), np.array([-10.0, -15.0, 3.0]), 10.0)
    np.testing.assert_allclose(s_r, [-10.0, 5.0 * 10 / 15, 10.0])
    np.testing.assert_allclose(s_l, [-5.0, -10.0, 2.5])


def test_saturate_below_limit_and_nan_unchanged() -> None:
    """Below the limit, with a NaN limit, or at rest the speeds pass bit-exactly."""
    assert saturate(3.0, -4.0, 5.0) == (3.0, -4.0)
    assert saturate(300.0, -400.0, math.nan) == (300.0, -400.0)
    assert saturate(0.0, 0.0, 0.0) == (0.0, 0.0)
    s_r, s_l = saturate(3.0, 1.0, 0.0)
    assert s_r == 0.0 and s_l == 0.0


def test_geometry_effective_values_and_validation() -> None:
    """Effective radii and separation include the multipliers; bad values are rejected."""
    geom = Geometry(0.1, 0.5, 1.02, 0.98, 1.1)
    assert geom.left_radius == pytest.approx(0.102)
    assert geom.right_radius == pytest.approx(0.098)
    assert geom.separation == pytest.approx(0.55)
    with pytest.raises(ValueError, match='wheel_radius'):
        Geometry(0.0, 0.5)
    with pytest.raises(ValueError, match='separation_multiplier'):
        Geometry(0.1, 0.5, separation_multiplier=math.nan)


@settings(max_examples=300, deadline=None)
@given(geometries, finite, finite)
@pytest.mark.slow
def test_float_forms_equal_array_forms_eqs_1_5_1_6(geometry: Geometry, a: float,
                                                   b: float) -> None:
    """forward_float / inverse_float (eqs. 1.5, 1.6) give forward / inverse's numbers exactly."""
    v, omega = forward_float(a, b, geometry)
    assert type(v) is float and type(omega) is float
    assert (v, omega) == tuple(float(x) for x in forward(a, b, geometry))
    w_r, w_l = inverse_float(a, b, geometry)
    assert type(w_r) is float and type(w_l) is float
    assert (w_r, w_l) == tuple(float(x) for x in inverse(a, b, geometry))


@settings(max_examples=300, deadline=None)
@given(finite, finite, st.one_of(st.just(math.nan), st.floats(min_value=0.0, max_value=60.0)))
def test_saturate_float_equals_saturate(w_r: float, w_l: float, limit: float) -> None:
    """saturate_float gives saturate's wheel speeds exactly (NaN limit: unchanged)."""
    assert saturate_float(w_r, w_l, limit) == tuple(float(x) for x in saturate(w_r, w_l, limit))
    if math.isnan(limit):
        assert saturate_float(w_r, w_l, limit) == (w_r, w_l)


def test_wheel_speeds_follow_eq_1_6():
    """The wheel speeds of a command are eq. 1.6: (2v + l omega)/(2r) and (2v - l omega)/(2r)."""
    w_r, w_l = inverse(np.array([0.2, -0.1]), np.array([0.5, 1.0]), GEOM)
    np.testing.assert_allclose(w_r, [(0.4 + 0.15) / 0.1, (-0.2 + 0.3) / 0.1])
    np.testing.assert_allclose(w_l, [(0.4 - 0.15) / 0.1, (-0.2 - 0.3) / 0.1])
