"""
Plane geometry every layer shares: angle wrapping, yaw <-> quaternion, pose errors.

Numpy only, no ROS, like the rest of the core. Each helper lives here once: the integrators,
the tracking law and the metrics of :mod:`.analysis` wrap angles with :func:`wrap_angle`; the
nodes, ``replay`` and ``plot`` turn headings into quaternions and back with
:func:`yaw_to_quaternion` and :func:`quaternion_to_yaw`; ``tracking_error``, the plots and the
demo measure a pose against a reference with :func:`pose_error`.

Poses are ``[x, y, theta]`` (theta in rad, counter-clockwise), as in :mod:`.integrators`. A
rotation by ``yaw`` about z is the unit quaternion ``(0, 0, sin(yaw / 2), cos(yaw / 2))``.
"""

import math
from typing import Any, Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

_TWO_PI = 2.0 * math.pi


def mount_pose(mount: Any) -> Tuple[float, float, float]:
    """
    Return a sensor's mount on the base as 3 floats ``(x, y, yaw)``.

    :raises ValueError: unless it is 3 finite numbers.
    """
    pose = tuple(float(v) for v in mount)
    if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
        raise ValueError(f'mount = {mount!r} is invalid: must be 3 finite numbers [x, y, yaw]')
    return pose  # type: ignore[return-value]


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """
    Wrap angles to ``(-pi, pi]``; angles already in range are returned unchanged (bit-exact).

    :param a: angles (rad).
    :returns: the equivalent angles in ``(-pi, pi]`` (NaN stays NaN).
    """
    a = np.asarray(a, dtype=float)
    outside = (a > math.pi) | (a <= -math.pi)
    if not np.any(outside):
        return a.copy()
    wrapped = np.remainder(a + math.pi, _TWO_PI) - math.pi  # [-pi, pi]
    wrapped = np.where(wrapped <= -math.pi, wrapped + _TWO_PI, wrapped)
    return np.where(outside, wrapped, a)


def wrap_angle_float(a: float) -> float:
    """
    Return :func:`wrap_angle` of a Python float, for one live tick (no numpy overhead).

    The same numerics: Python's ``%`` on floats rounds exactly as ``np.remainder`` does (both
    are ``fmod`` plus the divisor when the signs differ), so both give the same bits.

    :param a: an angle (rad).
    :returns: the equivalent angle in ``(-pi, pi]``; ``a`` itself if already in range.
    """
    if -math.pi < a <= math.pi:
        return a
    wrapped = (a + math.pi) % _TWO_PI - math.pi  # [-pi, pi]
    return wrapped + _TWO_PI if wrapped <= -math.pi else wrapped


def yaw_to_quaternion(yaw: ArrayLike) -> Tuple[Any, Any, Any, Any]:
    """
    Return the unit quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about z.

    A number gives floats (computed with :mod:`math`, for one message: a live tick calls this
    three times); an array gives arrays for ``z`` and ``w`` (numpy, for a whole bag) and
    ``x = y = 0.0``.

    :param yaw: heading(s) in radians.
    :returns: ``(0.0, 0.0, sin(yaw / 2), cos(yaw / 2))``.
    """
    if isinstance(yaw, (float, int)):  # numpy float64 scalars too
        half = 0.5 * yaw
        return 0.0, 0.0, math.sin(half), math.cos(half)
    half = 0.5 * np.asarray(yaw, dtype=float)
    return 0.0, 0.0, np.sin(half), np.cos(half)


#: How far a quaternion's squared norm may be from 1 (tf2's ``QUATERNION_NORMALIZATION_TOLERANCE``
#: of ``buffer_core.cpp``, which refuses a transform beyond it).
QUATERNION_TOLERANCE = 10e-3


def quaternion_problem(x: float, y: float, z: float, w: float) -> Optional[str]:
    """
    Say why a quaternion is not an orientation, or return None.

    Four finite numbers whose squared norm is within :data:`QUATERNION_TOLERANCE` of 1, as tf2
    checks a transform's rotation; a zero quaternion (a message left at its defaults) or one of
    1e300 has no yaw, though :func:`quaternion_to_yaw` returns one.

    :param x: quaternion x.
    :param y: quaternion y.
    :param z: quaternion z.
    :param w: quaternion w.
    :returns: one line, or None.
    """
    q = [float(c) for c in (x, y, z, w)]
    if not all(math.isfinite(c) for c in q):
        return f'orientation {q!r} is not 4 finite numbers'
    norm2 = math.fsum(c * c for c in q)
    if not abs(norm2 - 1.0) <= QUATERNION_TOLERANCE:
        return f'orientation {q!r} is not a unit quaternion (squared norm {norm2:.3g})'
    return None


def quaternion_to_yaw(x: ArrayLike, y: ArrayLike, z: ArrayLike, w: ArrayLike) -> Any:
    """
    Return the yaw (rotation about z, radians in ``(-pi, pi]``) of a quaternion.

    Roll and pitch are ignored. Numbers give a float (:mod:`math`), arrays an array (numpy).

    :param x: quaternion x.
    :param y: quaternion y.
    :param z: quaternion z.
    :param w: quaternion w.
    """
    numbers = (float, int)
    atan2 = math.atan2 if (isinstance(x, numbers) and isinstance(y, numbers)
                           and isinstance(z, numbers) and isinstance(w, numbers)) else np.arctan2
    return atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_error(pose: ArrayLike, reference: ArrayLike) -> np.ndarray:
    """
    Return ``pose`` seen from ``reference``: ``[along, cross, heading]``.

    ``along`` is the offset of ``pose`` ahead of ``reference`` along the reference heading,
    ``cross`` the offset to its left, ``heading = theta - theta_ref`` wrapped to ``(-pi, pi]``.
    This is what ``tracking_error`` publishes (the robot seen from the reference), and with
    the arguments swapped it is Kanayama's error ``[e_x, e_y, e_theta]`` (the reference seen
    from the robot, :func:`.tracking.robot_frame_error`).

    :param pose: poses ``[x, y, theta]``, shape (..., 3).
    :param reference: reference poses, shape (..., 3), broadcast against ``pose``.
    :returns: the errors, shape (..., 3).
    """
    pose = np.asarray(pose, dtype=float)
    ref = np.asarray(reference, dtype=float)
    dx = pose[..., 0] - ref[..., 0]
    dy = pose[..., 1] - ref[..., 1]
    c, s = np.cos(ref[..., 2]), np.sin(ref[..., 2])
    e_th = wrap_angle(pose[..., 2] - ref[..., 2])
    return np.stack(np.broadcast_arrays(c * dx + s * dy, -s * dx + c * dy, e_th), axis=-1)
