"""
Differential-drive kinematics (lecture note §1.1, eqs. 1.2-1.9), vectorised.

The lecture note is Phayuth, *My Lecture Note: Mobile Robot*, 2023; equation numbers are its.

Every function takes numpy scalars or arrays (they broadcast) and returns results of the
broadcast shape. :func:`forward_float`, :func:`inverse_float` and :func:`saturate_float` are the
same equations on Python floats for the live tick (no numpy overhead); :func:`forward` and
:func:`inverse` run the very same arithmetic on arrays. Conventions: ``v`` is the forward
speed of the wheel-axle midpoint (m/s), ``omega`` the yaw rate (rad/s, positive
counter-clockwise), ``w_r``/``w_l`` the right and left wheel rotational speeds (rad/s),
``v_r``/``v_l`` the rim (ground contact) speeds (m/s).
"""

from dataclasses import dataclass
from typing import Any, Tuple

import numpy as np
from numpy.typing import ArrayLike

Pair = Tuple[np.ndarray, np.ndarray]
Triple = Tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Geometry:
    """
    Wheel geometry: nominal radius r and separation l, with calibration multipliers.

    The effective values (what eqs. 1.5-1.6 use) are ``left_radius``, ``right_radius`` and
    ``separation``, i.e. the nominal values times their multipliers.

    :param wheel_radius: nominal wheel radius r (m).
    :param wheel_separation: nominal distance l between the wheel contact points (m).
    :param left_radius_multiplier: calibration factor on the left radius.
    :param right_radius_multiplier: calibration factor on the right radius.
    :param separation_multiplier: calibration factor on the separation.
    :raises ValueError: if any value is not finite and positive.
    """

    wheel_radius: float
    wheel_separation: float
    left_radius_multiplier: float = 1.0
    right_radius_multiplier: float = 1.0
    separation_multiplier: float = 1.0

    def __post_init__(self) -> None:
        """Check that every value is finite and positive."""
        for name in ('wheel_radius', 'wheel_separation', 'left_radius_multiplier',
                     'right_radius_multiplier', 'separation_multiplier'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f'Geometry.{name} = {value!r} is invalid: '
                                 'must be finite and > 0')

    @property
    def left_radius(self) -> float:
        """Return the effective left wheel radius (m)."""
        return self.wheel_radius * self.left_radius_multiplier

    @property
    def right_radius(self) -> float:
        """Return the effective right wheel radius (m)."""
        return self.wheel_radius * self.right_radius_multiplier

    @property
    def separation(self) -> float:
        """Return the effective wheel separation l (m)."""
        return self.wheel_separation * self.separation_multiplier


def rim_speeds_to_twist(v_r: ArrayLike, v_l: ArrayLike, separation: ArrayLike) -> Pair:
    """
    Body twist from the rim speeds of the wheels: eq. 1.4 for v and eq. 1.2 for omega.

    ``v = (v_r + v_l) / 2`` (eq. 1.4), ``omega = (v_r - v_l) / l`` (eq. 1.2).

    :param v_r: right rim speed (m/s).
    :param v_l: left rim speed (m/s).
    :param separation: wheel separation l (m).
    :returns: ``(v, omega)``.
    """
    return _twist(np.asarray(v_r, dtype=float), np.asarray(v_l, dtype=float),
                  np.asarray(separation, dtype=float))


def _twist(v_r: Any, v_l: Any, separation: Any) -> Tuple[Any, Any]:
    """Eqs. 1.4 and 1.2 on anything with arithmetic: Python floats or numpy arrays."""
    return (v_r + v_l) / 2.0, (v_r - v_l) / separation


def turn_radius(v_r: ArrayLike, v_l: ArrayLike, separation: ArrayLike) -> np.ndarray:
    """
    Signed turning radius R of the axle midpoint, eq. 1.3.

    ``R = (v_r + v_l) / (v_r - v_l) * l / 2``. Straight motion (``v_r == v_l != 0``) gives
    ``+inf`` moving forward and ``-inf`` moving backward; a base at rest has no radius (NaN).
    R > 0 means the centre of rotation is on the left.

    :param v_r: right rim speed (m/s).
    :param v_l: left rim speed (m/s).
    :param separation: wheel separation l (m).
    :returns: R (m).
    """
    v_r = np.asarray(v_r, dtype=float)
    v_l = np.asarray(v_l, dtype=float)
    total = v_r + v_l
    diff = v_r - v_l
    half = np.asarray(separation, dtype=float) / 2.0
    with np.errstate(divide='ignore', invalid='ignore'):
        radius = total / diff * half
    straight = diff == 0
    return np.where(straight, np.where(total == 0, np.nan, np.copysign(np.inf, total)),
                    radius)


def forward(w_r: ArrayLike, w_l: ArrayLike, geometry: Geometry) -> Pair:
    """
    Forward kinematics, eq. 1.5, with a radius per wheel.

    ``v = (w_r r_r + w_l r_l) / 2``, ``omega = (w_r r_r - w_l r_l) / l``; with equal radii
    this is eq. 1.5 exactly (and eqs. 1.2, 1.4 with rim speeds ``v_i = w_i r_i``).

    :param w_r: right wheel speed (rad/s).
    :param w_l: left wheel speed (rad/s).
    :param geometry: the geometry (effective radii and separation are used).
    :returns: ``(v, omega)``.
    """
    return forward_float(np.asarray(w_r, dtype=float), np.asarray(w_l, dtype=float), geometry)


def forward_float(w_r: float, w_l: float, geometry: Geometry) -> Tuple[float, float]:
    """
    Forward kinematics eq. 1.5 on Python floats: the arithmetic of :func:`forward`.

    :func:`forward` calls this with arrays, so both give the same numbers.

    :param w_r: right wheel speed (rad/s).
    :param w_l: left wheel speed (rad/s).
    :param geometry: the geometry (effective radii and separation are used).
    :returns: ``(v, omega)``.
    """
    return _twist(w_r * geometry.right_radius, w_l * geometry.left_radius, geometry.separation)


def inverse(v: ArrayLike, omega: ArrayLike, geometry: Geometry) -> Pair:
    """
    Inverse kinematics, eq. 1.6, with a radius per wheel.

    ``w_r = (2 v + l omega) / (2 r_r)``, ``w_l = (2 v - l omega) / (2 r_l)``.

    :param v: forward speed (m/s).
    :param omega: yaw rate (rad/s).
    :param geometry: the geometry (effective radii and separation are used).
    :returns: ``(w_r, w_l)`` in rad/s.
    """
    return inverse_float(np.asarray(v, dtype=float), np.asarray(omega, dtype=float), geometry)


def inverse_float(v: float, omega: float, geometry: Geometry) -> Tuple[float, float]:
    """
    Inverse kinematics eq. 1.6 on Python floats: the arithmetic of :func:`inverse`.

    :func:`inverse` calls this with arrays, so both give the same numbers.

    :param v: forward speed (m/s).
    :param omega: yaw rate (rad/s).
    :param geometry: the geometry (effective radii and separation are used).
    :returns: ``(w_r, w_l)`` in rad/s.
    """
    turn = geometry.separation * omega
    return ((2.0 * v + turn) / (2.0 * geometry.right_radius),
            (2.0 * v - turn) / (2.0 * geometry.left_radius))


def saturate(w_r: ArrayLike, w_l: ArrayLike, max_wheel_speed: ArrayLike) -> Pair:
    """
    Limit both wheel speeds to ``max_wheel_speed`` with one common scale factor.

    Scaling both wheels of eq. 1.6 by the same factor scales v and omega alike, so the
    curvature ``omega / v = 1 / R`` (eq. 1.3) is kept. NaN means no limit.

    :param w_r: right wheel speed (rad/s).
    :param w_l: left wheel speed (rad/s).
    :param max_wheel_speed: the limit (rad/s, >= 0), or NaN for none.
    :returns: ``(w_r, w_l)``, scaled down where the faster wheel exceeds the limit.
    """
    w_r = np.asarray(w_r, dtype=float)
    w_l = np.asarray(w_l, dtype=float)
    limit = np.asarray(max_wheel_speed, dtype=float)
    fastest = np.maximum(np.abs(w_r), np.abs(w_l))
    over = fastest > limit  # False where the limit is NaN
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        scale = np.where(over, limit / fastest, 1.0)
    return np.where(over, w_r * scale, w_r), np.where(over, w_l * scale, w_l)


def saturate_float(w_r: float, w_l: float, max_wheel_speed: float) -> Tuple[float, float]:
    """
    :func:`saturate` on Python floats (the same common scale factor ``limit / fastest``).

    For finite wheel speeds the result equals :func:`saturate`'s.

    :param w_r: right wheel speed (rad/s).
    :param w_l: left wheel speed (rad/s).
    :param max_wheel_speed: the limit (rad/s, >= 0), or NaN for none.
    :returns: ``(w_r, w_l)``, scaled down if the faster wheel exceeds the limit.
    """
    fastest = max(abs(w_r), abs(w_l))
    if fastest > max_wheel_speed:  # False where the limit is NaN
        scale = max_wheel_speed / fastest
        return w_r * scale, w_l * scale
    return w_r, w_l


def body_velocity(theta: ArrayLike, v: ArrayLike, omega: ArrayLike) -> Triple:
    """
    World-frame pose rate from the body twist, the external kinematics eqs. 1.8-1.9.

    ``x_dot = v cos(theta)``, ``y_dot = v sin(theta)``, ``theta_dot = omega``.

    :param theta: heading (rad).
    :param v: forward speed (m/s).
    :param omega: yaw rate (rad/s).
    :returns: ``(x_dot, y_dot, theta_dot)``.
    """
    theta = np.asarray(theta, dtype=float)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    x_dot = v * np.cos(theta)
    y_dot = v * np.sin(theta)
    shape = np.broadcast(x_dot, omega).shape
    return (np.broadcast_to(x_dot, shape).copy(), np.broadcast_to(y_dot, shape).copy(),
            np.broadcast_to(omega, shape).astype(float, copy=True))


def internal_velocity(w_r: ArrayLike, w_l: ArrayLike, geometry: Geometry) -> Triple:
    """
    Body-frame pose rate from the wheel speeds, the internal kinematics eq. 1.7.

    ``x_dot_body = (r_r w_r + r_l w_l) / 2``, ``y_dot_body = 0`` (the nonholonomic
    constraint), ``theta_dot = (r_r w_r - r_l w_l) / l``.

    :param w_r: right wheel speed (rad/s).
    :param w_l: left wheel speed (rad/s).
    :param geometry: the geometry.
    :returns: ``(x_dot_body, y_dot_body, theta_dot)``.
    """
    v, omega = forward(w_r, w_l, geometry)
    v, omega = np.broadcast_arrays(v, omega)
    return v.copy(), np.zeros_like(v), omega.copy()
