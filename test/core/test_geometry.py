"""The shared plane geometry (diffdrive_ros.core.geometry): wrapping, quaternions, pose errors."""

import math

from diffdrive_ros.core import geometry
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest


def test_wrap_angle_range() -> None:
    """wrap_angle lands in (-pi, pi], keeps the direction, and leaves in-range values as is."""
    rng = np.random.default_rng(1)
    a = np.concatenate([rng.uniform(-1e4, 1e4, 10000),
                        [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 0.0]])
    w = geometry.wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-11)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-11)
    assert geometry.wrap_angle(-math.pi) == math.pi and geometry.wrap_angle(math.pi) == math.pi
    inside = rng.uniform(-3.0, 3.0, 1000)
    np.testing.assert_array_equal(geometry.wrap_angle(inside), inside)
    assert geometry.wrap_angle(1e-300) == 1e-300


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.floats(-1e3, 1e3),
                 st.sampled_from([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 6.0])))
def test_wrap_angle_float_equals_wrap_angle(a: float) -> None:
    """wrap_angle_float gives wrap_angle's value exactly, in (-pi, pi]."""
    got = geometry.wrap_angle_float(a)
    assert got == float(geometry.wrap_angle(a)) and -math.pi < got <= math.pi


def test_wrap_angle() -> None:
    """wrap_angle maps onto (-pi, pi], with -pi going to +pi."""
    np.testing.assert_allclose(geometry.wrap_angle([-math.pi, 3 * math.pi, 0.5 - 2 * math.pi]),
                               [math.pi, math.pi, 0.5])


def test_pose_error_in_the_reference_frame() -> None:
    """A reference facing +y at the origin; a pose at (1, 2) is 2 ahead and 1 to the right."""
    along, cross, head = geometry.pose_error(np.array([1.0, 2.0, 0.0]),
                                             np.array([0.0, 0.0, math.pi / 2]))
    assert along == pytest.approx(2.0) and cross == pytest.approx(-1.0)
    assert head == pytest.approx(-math.pi / 2)


def test_pose_error_broadcasts_and_swapped_is_the_robot_frame_error() -> None:
    """Row by row; with the arguments swapped, the error is the reference seen from the pose."""
    rng = np.random.default_rng(4)
    pose, ref = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    err = geometry.pose_error(pose, ref)
    assert err.shape == (50, 3)
    np.testing.assert_array_equal(err[7], geometry.pose_error(pose[7], ref[7]))
    # the swapped error, rotated back into the world, is ref - pose
    back = geometry.pose_error(ref, pose)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    np.testing.assert_allclose(c * back[:, 0] - s * back[:, 1], ref[:, 0] - pose[:, 0],
                               atol=1e-12)
    np.testing.assert_allclose(s * back[:, 0] + c * back[:, 1], ref[:, 1] - pose[:, 1],
                               atol=1e-12)
    np.testing.assert_allclose(back[:, 2], -err[:, 2], atol=1e-12)


@pytest.mark.parametrize('yaw', [0.0, 0.3, -1.2, math.pi / 2, 3.0, -3.1])
def test_yaw_quaternion_floats_and_arrays(yaw: float) -> None:
    """A rotation about z, (0, 0, sin(yaw/2), cos(yaw/2)), on floats (math) and arrays (numpy)."""
    x, y, z, w = geometry.yaw_to_quaternion(yaw)
    assert (x, y) == (0.0, 0.0) and type(z) is float and type(w) is float
    assert (z, w) == (math.sin(yaw / 2), math.cos(yaw / 2))
    assert geometry.quaternion_to_yaw(x, y, z, w) == pytest.approx(yaw, abs=1e-15)
    yaws = np.array([yaw, -yaw, 0.5 * yaw])
    _, _, zs, ws = geometry.yaw_to_quaternion(yaws)
    np.testing.assert_array_equal(zs, np.sin(0.5 * yaws))
    np.testing.assert_array_equal(ws, np.cos(0.5 * yaws))
    np.testing.assert_allclose(geometry.quaternion_to_yaw(0.0, 0.0, zs, ws), yaws, atol=1e-15)


def test_a_quaternion_that_is_no_orientation_is_named() -> None:
    """Zero, huge, non-finite or far from unit: refused in one line; tf2's tolerance accepted."""
    for yaw in (0.0, 1.0, -3.0):
        assert geometry.quaternion_problem(*geometry.yaw_to_quaternion(yaw)) is None
    assert geometry.quaternion_problem(0.0, 0.0, 0.0, 1.004) is None  # within 10e-3
    for q in ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1e300, 1e300), (0.0, 0.0, 0.0, 1.1),
              (math.nan, 0.0, 0.0, 1.0), (0.0, math.inf, 0.0, 1.0)):
        problem = geometry.quaternion_problem(*q)
        assert problem is not None and problem.startswith('orientation [') and '\n' not in problem
