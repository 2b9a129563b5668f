"""Velocity, acceleration and deceleration limits of one command channel."""

import math

from diffdrive_ros.core.limits import limit, limit_sequence, Limits
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

NAN = math.nan
LIM = Limits(max_velocity=1.0, max_acceleration=2.0, max_deceleration=4.0)


def test_max_velocity_clamps_both_signs() -> None:
    """Targets beyond +-max_velocity are clamped; no rate limits means one step gets there."""
    lim = Limits(max_velocity=1.0)
    np.testing.assert_array_equal(limit([3.0, -3.0, 0.5], 0.0, 0.1, lim), [1.0, -1.0, 0.5])


def test_acceleration_bound_while_growing() -> None:
    """From 0 toward 1 with a = 2 and dt = 0.1 the value grows 0.2 per step and stops at 1."""
    out = limit_sequence(np.full(8, 1.0), 0.1, 0.0, LIM)
    np.testing.assert_allclose(out, [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0, 1.0], atol=1e-15)
    assert limit(-1.0, 0.0, 0.1, LIM) == pytest.approx(-0.2)  # growing backward


def test_deceleration_bound_while_shrinking() -> None:
    """From 1 toward 0 the deceleration limit (4) applies, not the acceleration limit (2)."""
    assert limit(0.0, 1.0, 0.1, LIM) == pytest.approx(0.6)
    assert limit(0.0, -1.0, 0.1, LIM) == pytest.approx(-0.6)
    assert limit(0.9, 1.0, 0.1, LIM) == pytest.approx(0.9)  # within the step: reached


def test_sign_change_decelerates_to_zero_then_accelerates() -> None:
    """-0.1 -> 0.5: 0.025 s to stop at 4, then 0.075 s at 2 gives 0.15; far targets cap."""
    assert limit(0.5, -0.1, 0.1, LIM) == pytest.approx(0.15)
    assert limit(-1.0, 1.0, 0.1, LIM) == pytest.approx(0.6)  # does not reach zero
    assert limit(-0.01, 0.1, 0.1, LIM) == pytest.approx(-0.01)  # reaches the target
    # without a deceleration limit the stop is instant and the whole step accelerates
    assert limit(0.5, -0.1, 0.1, Limits(max_acceleration=2.0)) == pytest.approx(0.2)


def test_nan_means_no_limit() -> None:
    """All-NaN limits pass the target bit-exactly."""
    values = np.array([12.5, -7.0, 0.0, 1e9])
    np.testing.assert_array_equal(limit(values, -3.0, 0.01, Limits()), values)
    np.testing.assert_array_equal(limit_sequence(values, 0.01, -3.0, Limits()), values)


def test_zero_dt_changes_nothing() -> None:
    """A step dt <= 0 (or NaN) keeps the previous value, limits or not."""
    for lim in (LIM, Limits()):
        np.testing.assert_array_equal(limit(5.0, 0.3, np.array([0.0, -1.0, NAN]), lim), 0.3)
    out = limit_sequence([1.0, 2.0, 3.0, 4.0], [0.0, 0.1, 0.0, 0.1], 0.5, Limits())
    np.testing.assert_array_equal(out, [0.5, 2.0, 2.0, 4.0])


@pytest.mark.parametrize('lim', [LIM, Limits(max_acceleration=0.5),
                                 Limits(max_deceleration=0.5), Limits(max_velocity=0.3),
                                 Limits(1.0, 0.0, 3.0), Limits()])
def test_sequence_equals_repeated_limit(lim: Limits) -> None:
    """limit_sequence (Python-float loop or vectorised) equals calling limit step by step."""
    rng = np.random.default_rng(3)
    targets = rng.uniform(-2.0, 2.0, 400)
    dts = rng.choice([0.0, 0.01, 0.05, 0.2], 400)
    out = limit_sequence(targets, dts, 0.2, lim)
    prev = 0.2
    for k in range(400):
        prev = float(limit(targets[k], prev, dts[k], lim))
        assert out[k] == prev


@settings(max_examples=300, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.0, 1.0),
       st.floats(0.0, 3.0), st.floats(0.0, 10.0), st.floats(0.0, 10.0))
@pytest.mark.slow
def test_limits_hold(target: float, prev: float, dt: float, vmax: float, amax: float,
                     dmax: float) -> None:
    """The change never exceeds the larger rate times dt, and growth never exceeds accel."""
    out = float(limit(target, prev, dt, Limits(vmax, amax, dmax)))
    tol = 1e-12
    assert abs(out - prev) <= max(amax, dmax) * dt + tol
    if abs(out) > abs(prev) and out * prev >= 0:
        assert abs(out) - abs(prev) <= amax * dt + tol
    if abs(out) < abs(prev) and out * prev >= 0:
        assert abs(prev) - abs(out) <= dmax * dt + tol
    assert abs(out) <= max(vmax, abs(prev)) + tol
    clamped = min(max(target, -vmax), vmax)
    assert min(prev, clamped) - tol <= out <= max(prev, clamped) + tol


def test_negative_limit_rejected() -> None:
    """A negative limit is a ValueError naming it."""
    with pytest.raises(ValueError, match='max_deceleration'):
        Limits(max_deceleration=-1.0)
