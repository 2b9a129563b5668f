"""
Pose integration of the external kinematics eq. 1.9 over a sample time Ts.

Three rules, all pure functions of ``(pose, v, omega, dt)`` that broadcast over arrays of
steps (pose arrays are shape ``(..., 3)``: ``[x, y, theta]``):

* :func:`euler`, eq. 1.10 (first order);
* :func:`trapezoidal`, eq. 1.11, the default. As the errata note, it takes the heading at the
  midpoint of the step, so it is the second-order midpoint (RK2) rule; for a command held over
  the step its heading is exact and its only error is the chord-vs-arc length
  ``v Ts (1 - sinc(omega Ts / 2))`` (see :func:`trapezoidal_chord_error`);
* :func:`exact`, the closed-form arc travelled under a constant command: the chord of length
  ``v Ts sinc(omega Ts / 2)`` along the midpoint heading ``theta + omega Ts / 2``. The
  ``sinc`` switches to its Taylor series below :data:`SINC_SERIES_THRESHOLD`, where the
  series and ``sin(x) / x`` agree to machine precision, so there is no jump at small
  ``|omega Ts|`` (``diff_drive_controller`` switches formulas at 1e-6).

Headings are wrapped to ``(-pi, pi]``. :func:`step_float` is one step of any rule on Python
floats for the live tick: the same increment functions, given ``math`` instead of numpy.
"""

import math
from typing import Any, Callable, Dict, NamedTuple, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .geometry import wrap_angle, wrap_angle_float

#: Below this ``|x|``, :func:`sinc` uses its Taylor series to x**8. The first term left out,
#: ``x**10 / 11!``, is below 3e-18 there, far under half an ulp of 1, and ``sin(x) / x`` is
#: correct to an ulp or two at the threshold, so both branches agree to machine precision.
SINC_SERIES_THRESHOLD = 0.1


def sinc(x: ArrayLike) -> np.ndarray:
    """
    Return ``sin(x) / x`` (unnormalised), 1 at 0, continuous to machine precision.

    For ``|x| <`` :data:`SINC_SERIES_THRESHOLD` the Taylor series
    ``1 - x^2/3! + x^4/5! - x^6/7! + x^8/9!`` is used.

    :param x: the argument (rad).
    :returns: ``sin(x) / x``.
    """
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < SINC_SERIES_THRESHOLD
    series = _sinc_series(x * x)
    with np.errstate(divide='ignore', invalid='ignore'):
        direct = np.sin(x) / x
    return np.where(small, series, direct)


def _sinc_series(x2: Any) -> Any:
    """Taylor series of ``sin(x) / x`` to x**8, from ``x2 = x * x`` (floats or arrays)."""
    return 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0)))


def sinc_float(x: float) -> float:
    """
    Return :func:`sinc` of a Python float (the same series and switch, on ``math``).

    :param x: the argument (rad).
    :returns: ``sin(x) / x``.
    """
    if abs(x) < SINC_SERIES_THRESHOLD:
        return _sinc_series(x * x)
    return math.sin(x) / x


def trapezoidal_chord_error(v: ArrayLike, omega: ArrayLike, dt: ArrayLike) -> np.ndarray:
    """
    Position error of one eq. 1.11 step under a constant command (errata of eq. 1.11).

    Eq. 1.11 moves ``v Ts`` along the midpoint heading, the exact arc moves its chord
    ``v Ts sinc(omega Ts / 2)`` along the same heading, so the error is
    ``v Ts (1 - sinc(omega Ts / 2))`` (signed like ``v``).

    :param v: forward speed (m/s).
    :param omega: yaw rate (rad/s).
    :param dt: step Ts (s).
    :returns: the length by which eq. 1.11 overshoots the arc's chord (m).
    """
    v = np.asarray(v, dtype=float)
    dt = np.asarray(dt, dtype=float)
    return v * dt * (1.0 - sinc(np.asarray(omega, dtype=float) * dt / 2.0))


class _Ops(NamedTuple):
    """The elementary functions an increment uses: numpy's for arrays, math's for floats."""

    cos: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    sinc: Callable[[Any], Any]


_NUMPY_OPS = _Ops(np.cos, np.sin, sinc)
_FLOAT_OPS = _Ops(math.cos, math.sin, sinc_float)

Increments = Tuple[Any, Any, Any]


def _euler_increment(theta: Any, v: Any, omega: Any, dt: Any,
                     ops: _Ops = _NUMPY_OPS) -> Increments:
    """Position and heading increments of eq. 1.10."""
    ds = v * dt
    return ds * ops.cos(theta), ds * ops.sin(theta), omega * dt


def _trapezoidal_increment(theta: Any, v: Any, omega: Any, dt: Any,
                           ops: _Ops = _NUMPY_OPS) -> Increments:
    """Position and heading increments of eq. 1.11 (midpoint heading)."""
    ds = v * dt
    dtheta = omega * dt
    mid = theta + dtheta / 2.0
    return ds * ops.cos(mid), ds * ops.sin(mid), dtheta


def _exact_increment(theta: Any, v: Any, omega: Any, dt: Any,
                     ops: _Ops = _NUMPY_OPS) -> Increments:
    """Increments along the exact arc: chord ``v Ts sinc(omega Ts / 2)`` at the mid heading."""
    dtheta = omega * dt
    half = dtheta / 2.0
    chord = v * dt * ops.sinc(half)
    mid = theta + half
    return chord * ops.cos(mid), chord * ops.sin(mid), dtheta


_INCREMENTS = {
    'euler': _euler_increment,
    'trapezoidal': _trapezoidal_increment,
    'exact': _exact_increment,
}


def _step(increment: Callable, pose: ArrayLike, v: ArrayLike, omega: ArrayLike,
          dt: ArrayLike) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1:] != (3,):
        raise ValueError(f'pose must have shape (..., 3), got {pose.shape}')
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    dt = np.asarray(dt, dtype=float)
    theta = pose[..., 2]
    dx, dy, dtheta = increment(theta, v, omega, dt)
    x = pose[..., 0] + dx
    y = pose[..., 1] + dy
    th = wrap_angle(theta + dtheta)
    x, y, th = np.broadcast_arrays(x, y, th)
    return np.stack([x, y, th], axis=-1)


def euler(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: ArrayLike) -> np.ndarray:
    """
    One Euler step, eq. 1.10.

    ``x_k = x_{k-1} + v cos(theta_{k-1}) Ts``, ``y_k = y_{k-1} + v sin(theta_{k-1}) Ts``,
    ``theta_k = theta_{k-1} + omega Ts`` (wrapped to ``(-pi, pi]``).

    :param pose: ``[x, y, theta]`` before the step, shape ``(..., 3)``.
    :param v: forward speed held over the step (m/s).
    :param omega: yaw rate held over the step (rad/s).
    :param dt: the step Ts (s).
    :returns: the pose after the step, shape ``(..., 3)``.
    """
    return _step(_euler_increment, pose, v, omega, dt)


def trapezoidal(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: ArrayLike) -> np.ndarray:
    """
    One "trapezoidal" step, eq. 1.11 (the midpoint rule, see the errata).

    ``x_k = x_{k-1} + v cos(theta_{k-1} + omega Ts / 2) Ts``, likewise ``y`` with ``sin``,
    ``theta_k = theta_{k-1} + omega Ts`` (wrapped to ``(-pi, pi]``).

    :param pose: ``[x, y, theta]`` before the step, shape ``(..., 3)``.
    :param v: forward speed held over the step (m/s).
    :param omega: yaw rate held over the step (rad/s).
    :param dt: the step Ts (s).
    :returns: the pose after the step, shape ``(..., 3)``.
    """
    return _step(_trapezoidal_increment, pose, v, omega, dt)


def exact(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: ArrayLike) -> np.ndarray:
    """
    One exact step of eq. 1.9 under a constant command: the closed-form arc.

    The base runs on a circle of radius ``v / omega`` (eq. 1.1); after Ts it has moved along
    the chord ``v Ts sinc(omega Ts / 2)`` in the direction ``theta + omega Ts / 2``. This equals
    the usual ``sin(a) / a`` and ``(1 - cos a) / a`` form (``a = omega Ts``) and needs no
    switch for straight motion: :func:`sinc` is a series for small arguments.

    :param pose: ``[x, y, theta]`` before the step, shape ``(..., 3)``.
    :param v: forward speed held over the step (m/s).
    :param omega: yaw rate held over the step (rad/s).
    :param dt: the step Ts (s).
    :returns: the pose after the step, shape ``(..., 3)``.
    """
    return _step(_exact_increment, pose, v, omega, dt)


def step_float(method: str, x: float, y: float, theta: float, v: float, omega: float,
               dt: float) -> Tuple[float, float, float]:
    """
    One step of :func:`euler`, :func:`trapezoidal` or :func:`exact` on Python floats.

    The same increments (eq. 1.10, eq. 1.11, the exact arc) as the array functions, computed
    with ``math.cos``/``math.sin``/:func:`sinc_float`, and the heading wrapped by
    :func:`.geometry.wrap_angle_float`: no numpy overhead, for one live tick.

    :param method: ``'euler'``, ``'trapezoidal'`` or ``'exact'``.
    :param x: x before the step (m).
    :param y: y before the step (m).
    :param theta: heading before the step (rad).
    :param v: forward speed held over the step (m/s).
    :param omega: yaw rate held over the step (rad/s).
    :param dt: the step Ts (s).
    :returns: ``(x, y, theta)`` after the step.
    :raises ValueError: on an unknown method.
    """
    try:
        increment = _INCREMENTS[method]
    except KeyError:
        raise ValueError(f"integration method '{method}' is invalid: must be one of "
                         + ', '.join(_INCREMENTS)) from None
    dx, dy, dtheta = increment(theta, v, omega, dt, _FLOAT_OPS)
    return x + dx, y + dy, wrap_angle_float(theta + dtheta)


#: Integrator by name, as the ``integration_method`` parameter spells it.
INTEGRATORS: Dict[str, Callable[..., np.ndarray]] = {
    'euler': euler,
    'trapezoidal': trapezoidal,
    'exact': exact,
}


def integrate(method: str, pose0: ArrayLike, v: ArrayLike, omega: ArrayLike,
              dt: ArrayLike) -> np.ndarray:
    """
    Chain N steps of one rule (eq. 1.10, eq. 1.11 or the exact arc), vectorised.

    Headings before each step come from a cumulative sum of ``omega dt``; each step's position
    increment is then computed at once and positions are cumulative sums from ``pose0``. The
    sums add in the same order as stepping one at a time, so the result equals repeated calls
    of the single-step rule up to the rounding of the heading wrap.

    :param method: ``'euler'``, ``'trapezoidal'`` or ``'exact'``.
    :param pose0: the start pose ``[x, y, theta]``.
    :param v: forward speed of each step, length N (m/s).
    :param omega: yaw rate of each step, length N (rad/s).
    :param dt: duration of each step, length N or a scalar (s).
    :returns: poses, shape ``(N, 3)``; row k is the pose after step k.
    :raises ValueError: on an unknown method or a pose0 that is not 3 numbers.
    """
    try:
        increment = _INCREMENTS[method]
    except KeyError:
        raise ValueError(f"integration method '{method}' is invalid: must be one of "
                         + ', '.join(_INCREMENTS)) from None
    pose0 = np.asarray(pose0, dtype=float)
    if pose0.shape != (3,):
        raise ValueError(f'pose0 must be [x, y, theta], got shape {pose0.shape}')
    v, omega, dt = np.broadcast_arrays(np.atleast_1d(np.asarray(v, dtype=float)),
                                       np.atleast_1d(np.asarray(omega, dtype=float)),
                                       np.atleast_1d(np.asarray(dt, dtype=float)))
    if v.ndim != 1:
        raise ValueError(f'v, omega and dt must be one-dimensional, got shape {v.shape}')
    n = v.shape[0]
    dtheta = omega * dt
    headings = np.cumsum(np.concatenate(([pose0[2]], dtheta)))
    dx, dy, _ = increment(headings[:n], v, omega, dt)
    out = np.empty((n, 3))
    out[:, 0] = np.cumsum(np.concatenate(([pose0[0]], dx)))[1:]
    out[:, 1] = np.cumsum(np.concatenate(([pose0[1]], dy)))[1:]
    out[:, 2] = wrap_angle(headings[1:])
    return out
