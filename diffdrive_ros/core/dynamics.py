"""
Rigid-body dynamics of the differential drive (lecture note ch. 2) and a torque-limited plant.

The lecture note is Phayuth, *My Lecture Note: Mobile Robot*, 2023. The model is its eq. 2.13
with the errata in the note's header (the corrected input matrix rows)::

    x_dot = V cos(theta),  y_dot = V sin(theta),  theta_dot = omega
    V_dot     = (tau_r + tau_l) / (m r)
    omega_dot = l (tau_r - tau_l) / (2 J r)

and eq. 2.14 is its exact inverse (:func:`torques`).

**Friction** (the dissipation term P of eq. 2.1) is viscous, per wheel:
``P = b (w_r**2 + w_l**2) / 2`` with the wheel speeds of eq. 1.6,
``w_{r,l} = (V +- l omega / 2) / r``.
Its generalised force ``dP/dq_dot`` is a torque ``-b w`` on each wheel, added to the motor torque
before eq. 2.13. Because the wheel speeds are linear in (V, omega) this decouples into::

    V_dot     = (tau_r + tau_l) / (m r)       - k_v V,      k_v = 2 b / (m r**2)
    omega_dot = l (tau_r - tau_l) / (2 J r)   - k_w omega,  k_w = b l**2 / (2 J r**2)

so with no motor torque V and omega decay exponentially (time constants 1/k_v and 1/k_w).

**Unequal wheels** (radii r_l != r_r, the body's E_d of UMBmark). Each wheel pushes the body
with the force ``tau_i / r_i`` at its contact point, which is what eq. 2.13 says with one r::

    V_dot     = (tau_r / r_r + tau_l / r_l) / m
    omega_dot = l (tau_r / r_r - tau_l / r_l) / (2 J)

and eq. 2.14 inverts it wheel by wheel, ``tau_i = r_i (m V_dot / 2 +- J omega_dot / l)``. The
friction force of a wheel is then ``-b v_i / r_i**2`` with its rim speed
``v_i = V +- l omega / 2``, so with ``c_i = b / r_i**2`` the friction couples V and omega::

    [V, omega]_dot = a - K [V, omega],
    K = M^-1 [[c_r + c_l, (c_r - c_l) l / 2], [(c_r - c_l) l / 2, (c_r + c_l) l**2 / 4]]

with ``M = diag(m, J)``. ``K`` is similar to a symmetric matrix (``M^-1/2 C M^-1/2``), so its
two decay rates are real and >= 0 and it diagonalises with a rotation: :func:`friction_modes`.
In those modes the equations decouple again and each is solved exactly as above; with equal
radii ``K = diag(k_v, k_w)`` and the plant runs the decoupled formulas unchanged.

**Integration** (:func:`propagate`). For motor torques held constant over an interval, V and
omega above are linear ODEs with an exact solution, and so is heading (their integral): these are
evaluated in closed form (``expm1`` with a series near zero friction). Only x and y need a
quadrature; Simpson's rule on each piece leaves an error of order ``v * omega**4 * h**5``,
below 1e-15 m per 1 ms piece for any sensible speed.

**The plant** (:class:`DynamicPlant`) adds the wheel-speed controller of a motor driver. It runs
on a fixed internal clock of period ``substep`` (1 ms by default), counted from
:meth:`DynamicPlant.reset` and *carried across calls*: at every tick of that clock it computes
the torques by inverse dynamics (eq. 2.14) on the commanded acceleration
``(cmd - state) / time_constant`` plus a feed-forward of the friction torque ``b w``, clips each
wheel to ``+-max_wheel_torque``, and holds them until the next tick (zero-order hold). A call to
:meth:`DynamicPlant.step` integrates exactly to the end of its ``dt``, splitting at the clock
ticks that fall inside it. Because the torques only change on the fixed clock and the motion
between changes is solved exactly, the state after a given time does not depend on how that time
is cut into ``step`` calls (the publish rate): only rounding and the Simpson error differ. This
was preferred over "whole substeps plus a shorter remainder", which makes the controller sample
at rate-dependent instants.

**Steady state.** Once a controller tick finds the twist it found at the previous tick and
computes the torques it holds already, the clock has reached a fixed point (to rounding): every
later tick repeats it, V and omega stay put, and the rest of the step is one arc of constant
twist, solved exactly (:func:`_steady_arc`) instead of piece by piece. So a long ``dt`` (an
hour-long clock jump) costs one formula once the command is reached, not ``dt / substep``
pieces, and a robot holding its command costs one piece per step.

**Step response.** Unsaturated and friction-free, the error ``cmd - V`` shrinks by the factor
``1 - (h / time_constant) phi`` per tick (``phi = (1 - exp(-k h)) / (k h) <= 1``), and clipping
only scales a wheel torque towards zero without changing the sign of the sum or difference of
the two torques, so V and omega approach the command monotonically: **no overshoot** beyond
rounding (:data:`OVERSHOOT_BOUND`, relative to the step). With friction the same holds as long as
the friction torque ``b |w|`` of every wheel speed passed on the way stays within
``max_wheel_torque`` (otherwise the command cannot be held anyway). A step large enough to
saturate both wheels rises at exactly ``2 max_wheel_torque / (m r)`` (less the friction
``k_v V``) until the error is below ``2 time_constant max_wheel_torque / (m r)``, then settles
exponentially with ``time_constant``.
"""

from dataclasses import dataclass
import math
from typing import Any, Optional, Tuple, Union

import numpy as np

from .geometry import wrap_angle, wrap_angle_float
from .kinematics import Geometry, inverse

ArrayLike = Union[float, np.ndarray]

#: Default period of the internal controller clock and the largest integration piece, s.
SUBSTEP = 1e-3

#: Default time constant of the wheel-speed controller: the commanded acceleration is
#: ``(cmd - state) / VELOCITY_TIME_CONSTANT``. Proposed as the parameter
#: ``velocity_time_constant``; must be at least the substep for the no-overshoot guarantee.
VELOCITY_TIME_CONSTANT = 0.05

#: Largest overshoot of a step response, as a fraction of the step (rounding only).
OVERSHOOT_BOUND = 1e-9

#: Below this |k t| the friction factors use their Taylor series (error < 1e-16).
_SERIES_BELOW = 1e-4


@dataclass(frozen=True)
class Body:
    """
    Physical parameters of the body (the *true* ones, not what odometry believes).

    :param mass: m, kg (eq. 2.3).
    :param inertia: J about the vertical axis through the centre, kg m^2 (eq. 2.3).
    :param wheel_radius: r, m (eq. 2.9), of both wheels unless one is given below.
    :param wheel_separation: l, m (eq. 2.10).
    :param wheel_friction: viscous friction b per wheel, N m s/rad (term P of eq. 2.1).
    :param left_wheel_radius: r_l, m (None: ``wheel_radius``).
    :param right_wheel_radius: r_r, m (None: ``wheel_radius``).
    """

    mass: float
    inertia: float
    wheel_radius: float
    wheel_separation: float
    wheel_friction: float = 0.0
    left_wheel_radius: Optional[float] = None
    right_wheel_radius: Optional[float] = None

    def __post_init__(self) -> None:
        """Check every value, naming the bad one."""
        for name in ('mass', 'inertia', 'wheel_radius', 'wheel_separation'):
            _check_positive(name, getattr(self, name))
        for name in ('left_wheel_radius', 'right_wheel_radius'):
            if getattr(self, name) is not None:
                _check_positive(name, getattr(self, name))
        b = self.wheel_friction
        if not (isinstance(b, (int, float, np.floating)) and math.isfinite(b) and b >= 0.0):
            raise ValueError(f'wheel_friction = {b!r} is invalid: must be a finite number >= 0')

    @property
    def geometry(self) -> Geometry:
        """
        Return the wheel geometry of the body, for the kinematics (eqs. 1.5-1.6).

        With unequal wheels its nominal radius is 1 and the radii (m) are the multipliers, so
        the effective ``left_radius`` and ``right_radius`` are r_l and r_r exactly.
        """
        if self.left_wheel_radius is None and self.right_wheel_radius is None:
            return Geometry(self.wheel_radius, self.wheel_separation)
        return Geometry(1.0, self.wheel_separation, self.left_radius, self.right_radius)

    @property
    def left_radius(self) -> float:
        """Return the left wheel radius r_l, m."""
        return self.wheel_radius if self.left_wheel_radius is None else self.left_wheel_radius

    @property
    def right_radius(self) -> float:
        """Return the right wheel radius r_r, m."""
        return self.wheel_radius if self.right_wheel_radius is None else self.right_wheel_radius

    @property
    def equal_wheels(self) -> bool:
        """Return True if both wheels have the same radius (eqs. 2.13-2.14 with one r)."""
        return self.left_radius == self.right_radius

    @property
    def k_v(self) -> float:
        """Linear friction decay rate ``2 b / (m r**2)``, 1/s (equal wheels: r_l = r_r = r)."""
        return 2.0 * self.wheel_friction / (self.mass * self.wheel_radius ** 2)

    @property
    def k_omega(self) -> float:
        """Angular friction decay rate ``b l**2 / (2 J r**2)``, 1/s (equal wheels)."""
        return (self.wheel_friction * self.wheel_separation ** 2
                / (2.0 * self.inertia * self.wheel_radius ** 2))

    @property
    def friction_matrix(self) -> np.ndarray:
        """
        Return K of ``[V, omega]_dot = a - K [V, omega]`` (module docstring), 1/s.

        Diagonal, ``diag(k_v, k_omega)``, when the wheels are equal.
        """
        b, sep = self.wheel_friction, self.wheel_separation
        c_r, c_l = b / self.right_radius ** 2, b / self.left_radius ** 2
        cross = (c_r - c_l) * sep / 2.0
        return np.array([[(c_r + c_l) / self.mass, cross / self.mass],
                         [cross / self.inertia, (c_r + c_l) * sep * sep / (4.0 * self.inertia)]])


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
            and value > 0.0 and not math.isnan(value)):
        raise ValueError(f'{name} = {value!r} is invalid: must be a number > 0')


def accelerations(tau_r: ArrayLike, tau_l: ArrayLike, body: Body) -> Tuple[ArrayLike, ArrayLike]:
    """
    Forward dynamics, eq. 2.13 (corrected rows), without friction.

    :param tau_r: right wheel torque, N m.
    :param tau_l: left wheel torque, N m.
    :param body: the physical parameters.
    :returns: ``(V_dot, omega_dot)`` = ``((tau_r + tau_l) / (m r), l (tau_r - tau_l) / (2 J r))``;
        with unequal wheels ``((tau_r / r_r + tau_l / r_l) / m,
        l (tau_r / r_r - tau_l / r_l) / (2 J))`` (module docstring).
    """
    tau_r = np.asarray(tau_r, dtype=float)
    tau_l = np.asarray(tau_l, dtype=float)
    if not body.equal_wheels:
        f_r, f_l = tau_r / body.right_radius, tau_l / body.left_radius
        return ((f_r + f_l) / body.mass,
                body.wheel_separation * (f_r - f_l) / (2.0 * body.inertia))
    r = body.wheel_radius
    v_dot = (tau_r + tau_l) / (body.mass * r)
    omega_dot = body.wheel_separation * (tau_r - tau_l) / (2.0 * body.inertia * r)
    return v_dot, omega_dot


def torques(v_dot: ArrayLike, omega_dot: ArrayLike, body: Body) -> Tuple[ArrayLike, ArrayLike]:
    """
    Inverse dynamics, eq. 2.14: the wheel torques that give the accelerations (no friction).

    :param v_dot: linear acceleration, m/s^2.
    :param omega_dot: angular acceleration, rad/s^2.
    :param body: the physical parameters.
    :returns: ``(tau_r, tau_l)`` = ``m r V_dot / 2 +- J r omega_dot / l`` (with unequal wheels
        each wheel's own r_r, r_l).
    """
    v_dot = np.asarray(v_dot, dtype=float)
    omega_dot = np.asarray(omega_dot, dtype=float)
    if not body.equal_wheels:
        common = body.mass * v_dot / 2.0
        differential = body.inertia * omega_dot / body.wheel_separation
        return (body.right_radius * (common + differential),
                body.left_radius * (common - differential))
    r = body.wheel_radius
    common = body.mass * r * v_dot / 2.0
    differential = body.inertia * r * omega_dot / body.wheel_separation
    return common + differential, common - differential


def friction_torques(v: ArrayLike, omega: ArrayLike, body: Body) -> Tuple[ArrayLike, ArrayLike]:
    """
    Viscous friction torque on each wheel, ``-b w`` with w from eq. 1.6 (``-dP/dw``, eq. 2.1).

    :param v: linear velocity, m/s.
    :param omega: angular velocity, rad/s.
    :param body: the physical parameters.
    :returns: ``(tau_r, tau_l)``, N m (opposing the wheel motion).
    """
    w_r, w_l = inverse(v, omega, body.geometry)
    return -body.wheel_friction * w_r, -body.wheel_friction * w_l


def friction_modes(body: Body) -> Optional[Tuple[np.ndarray, np.ndarray, Tuple[float, float]]]:
    """
    Diagonalise the friction matrix of a body with unequal wheels: ``K = P diag(k) P^-1``.

    With ``S = M^-1/2 C M^-1/2`` (symmetric) rotated by ``phi = atan2(2 S01, S00 - S11) / 2``,
    ``P = M^-1/2 Q(phi)`` and ``P^-1 = Q(phi)^T M^1/2``.

    :param body: the physical parameters.
    :returns: ``(P, P_inv, (k1, k2))``, or None when K is diagonal (equal wheels or no
        friction), where the decoupled rates ``k_v``, ``k_omega`` apply.
    """
    if body.equal_wheels or body.wheel_friction == 0.0:
        return None
    k = body.friction_matrix
    sm, sj = math.sqrt(body.mass), math.sqrt(body.inertia)
    s00, s11 = k[0, 0], k[1, 1]
    s01 = k[0, 1] * sm / sj  # M^1/2 K M^-1/2 is symmetric
    phi = 0.5 * math.atan2(2.0 * s01, s00 - s11)
    c, s = math.cos(phi), math.sin(phi)
    k1 = s00 * c * c + 2.0 * s01 * s * c + s11 * s * s
    k2 = s00 * s * s - 2.0 * s01 * s * c + s11 * c * c
    p = np.array([[c / sm, -s / sm], [s / sj, c / sj]])
    p_inv = np.array([[c * sm, s * sj], [-s * sm, c * sj]])
    return p, p_inv, (max(k1, 0.0), max(k2, 0.0))


def clip_torques(tau_r: ArrayLike, tau_l: ArrayLike,
                 max_wheel_torque: float) -> Tuple[ArrayLike, ArrayLike]:
    """
    Clip each wheel torque to ``+-max_wheel_torque`` on its own.

    Per-wheel clipping never flips the sign of ``tau_r + tau_l`` or ``tau_r - tau_l`` and never
    increases their magnitude, so it slows an approach but never reverses it.

    :param tau_r: right torque, N m.
    :param tau_l: left torque, N m.
    :param max_wheel_torque: the limit (> 0; ``inf`` for none).
    :returns: the clipped ``(tau_r, tau_l)``.
    """
    return (np.clip(tau_r, -max_wheel_torque, max_wheel_torque),
            np.clip(tau_l, -max_wheel_torque, max_wheel_torque))


def _phi_array(z: np.ndarray) -> np.ndarray:
    """Return ``(1 - exp(-z)) / z``, 1 at z = 0 (elementwise)."""
    small = np.abs(z) < _SERIES_BELOW
    safe = np.where(small, 1.0, z)
    return np.where(small, 1.0 - z / 2.0 + z * z / 6.0, -np.expm1(-safe) / safe)


def _psi_array(z: np.ndarray) -> np.ndarray:
    """Return ``(z - 1 + exp(-z)) / z**2``, 1/2 at z = 0 (elementwise)."""
    small = np.abs(z) < _SERIES_BELOW
    safe = np.where(small, 1.0, z)
    return np.where(small, 0.5 - z / 6.0 + z * z / 24.0, (safe + np.expm1(-safe)) / (safe * safe))


def _phi_scalar(z: float) -> float:
    """Return ``(1 - exp(-z)) / z`` for one float."""
    if abs(z) < _SERIES_BELOW:
        return 1.0 - z / 2.0 + z * z / 6.0
    return -math.expm1(-z) / z


def _psi_scalar(z: float) -> float:
    """Return ``(z - 1 + exp(-z)) / z**2`` for one float."""
    if abs(z) < _SERIES_BELOW:
        return 0.5 - z / 6.0 + z * z / 24.0
    return (z + math.expm1(-z)) / (z * z)


def _control_law(body: Body, time_constant: float, v_cmd: Any, omega_cmd: Any, v: Any,
                 omega: Any) -> Tuple[Any, Any]:
    """
    Return the controller's torques before clipping, on Python floats or arrays alike.

    Eq. 2.14 on the commanded acceleration ``(cmd - state) / time_constant``, plus the friction
    feed-forward ``b w`` with the wheel speeds w of eq. 1.6 (each wheel its own radius when
    they differ).
    """
    r, sep, b = body.wheel_radius, body.wheel_separation, body.wheel_friction
    if not body.equal_wheels:
        r_r, r_l = body.right_radius, body.left_radius
        common = body.mass * (v_cmd - v) / (2.0 * time_constant)
        differential = body.inertia * (omega_cmd - omega) / (sep * time_constant)
        w_r = (v + sep * omega / 2.0) / r_r
        w_l = (v - sep * omega / 2.0) / r_l
        return r_r * (common + differential) + b * w_r, r_l * (common - differential) + b * w_l
    # eq. 2.14 on (cmd - state) / time_constant, written out for scalar speed
    common = body.mass * r * (v_cmd - v) / (2.0 * time_constant)
    differential = body.inertia * r * (omega_cmd - omega) / (sep * time_constant)
    # friction feed-forward b w, w from eq. 1.6
    w_r = (v + sep * omega / 2.0) / r
    w_l = (v - sep * omega / 2.0) / r
    return common + differential + b * w_r, common - differential + b * w_l


def _sinc_array(z: np.ndarray) -> np.ndarray:
    """Return ``sin(z) / z``, 1 at z = 0 (elementwise)."""
    return np.sinc(z / np.pi)


def _sinc_scalar(z: float) -> float:
    """Return ``sin(z) / z`` for one float."""
    if abs(z) < _SERIES_BELOW:
        return 1.0 - z * z / 6.0
    return math.sin(z) / z


_ARRAY_OPS = (np.cos, np.sin, _phi_array, _psi_array, _sinc_array)
_SCALAR_OPS = (math.cos, math.sin, _phi_scalar, _psi_scalar, _sinc_scalar)
#: Arrays of robots, one piece length for all (a float): phi and psi of one float each.
_UNIFORM_OPS = (np.cos, np.sin, _phi_scalar, _psi_scalar, _sinc_array)


def _kernel(ops, x, y, th0, v0, w0, a_v, a_w, k_v, k_w, t):
    """
    Solve one constant-torque piece; the one formula behind both backends.

    ``x_dot = a - k x`` from x0 gives ``x(t) = x0 + (a - k x0) t phi(k t)`` and
    ``integral = x0 t + (a - k x0) t**2 psi(k t)``; x, y by Simpson's rule.
    """
    cos, sin, phi, psi, _ = ops
    drive_v = a_v - k_v * v0
    drive_w = a_w - k_w * w0
    half = t / 2.0
    v1 = v0 + drive_v * t * phi(k_v * t)
    vh = v0 + drive_v * half * phi(k_v * half)
    w1 = w0 + drive_w * t * phi(k_w * t)
    dist = v0 * t + drive_v * t * t * psi(k_v * t)
    dth = w0 * t + drive_w * t * t * psi(k_w * t)
    th_h = th0 + w0 * half + drive_w * half * half * psi(k_w * half)
    th1 = th0 + dth
    x1 = x + t / 6.0 * (v0 * cos(th0) + 4.0 * vh * cos(th_h) + v1 * cos(th1))
    y1 = y + t / 6.0 * (v0 * sin(th0) + 4.0 * vh * sin(th_h) + v1 * sin(th1))
    return x1, y1, th1, v1, w1, dist, dth


def _steady_arc(ops, x, y, th0, v, w, t):
    """
    Move along one arc of constant twist for ``t``: exact (eqs. 1.1-1.3 integrated).

    ``theta(t) = th0 + w t``, and x, y by the chord ``v t sinc(w t / 2)`` along the mean
    heading ``th0 + w t / 2``; ``t = 0`` leaves the pose unchanged.
    """
    cos, sin, _, _, sinc = ops
    half = w * t / 2.0
    chord = v * t * sinc(half)
    mid = th0 + half
    return x + chord * cos(mid), y + chord * sin(mid), th0 + w * t


def _phase_after(rest: ArrayLike, h: float) -> ArrayLike:
    """Return the controller clock's phase in (0, h] after ``rest`` s counted from a tick."""
    pieces = np.maximum(np.ceil(np.asarray(rest) / h), 1.0)
    return np.clip(rest - (pieces - 1.0) * h, 0.0, h)


def _kernel_modes(ops, x, y, th0, v0, w0, a_v, a_w, modes, t):
    """
    Solve one piece as :func:`_kernel` does, for a coupled friction matrix.

    Each mode of :func:`friction_modes` is one decoupled ``z_dot = alpha - k z``, solved as
    there; V and omega are ``P z``.
    """
    cos, sin, phi, psi, _ = ops
    p, p_inv, (k1, k2) = modes
    z1_0 = p_inv[0, 0] * v0 + p_inv[0, 1] * w0
    z2_0 = p_inv[1, 0] * v0 + p_inv[1, 1] * w0
    d1 = p_inv[0, 0] * a_v + p_inv[0, 1] * a_w - k1 * z1_0
    d2 = p_inv[1, 0] * a_v + p_inv[1, 1] * a_w - k2 * z2_0
    half = t / 2.0
    z1_t, z2_t = z1_0 + d1 * t * phi(k1 * t), z2_0 + d2 * t * phi(k2 * t)
    z1_h, z2_h = z1_0 + d1 * half * phi(k1 * half), z2_0 + d2 * half * phi(k2 * half)
    i1_t, i2_t = z1_0 * t + d1 * t * t * psi(k1 * t), z2_0 * t + d2 * t * t * psi(k2 * t)
    i1_h = z1_0 * half + d1 * half * half * psi(k1 * half)
    i2_h = z2_0 * half + d2 * half * half * psi(k2 * half)
    v1, w1 = p[0, 0] * z1_t + p[0, 1] * z2_t, p[1, 0] * z1_t + p[1, 1] * z2_t
    vh = p[0, 0] * z1_h + p[0, 1] * z2_h
    dist = p[0, 0] * i1_t + p[0, 1] * i2_t
    dth = p[1, 0] * i1_t + p[1, 1] * i2_t
    th_h = th0 + p[1, 0] * i1_h + p[1, 1] * i2_h
    th1 = th0 + dth
    x1 = x + t / 6.0 * (v0 * cos(th0) + 4.0 * vh * cos(th_h) + v1 * cos(th1))
    y1 = y + t / 6.0 * (v0 * sin(th0) + 4.0 * vh * sin(th_h) + v1 * sin(th1))
    return x1, y1, th1, v1, w1, dist, dth


def propagate(pose: np.ndarray, v: ArrayLike, omega: ArrayLike, tau_r: ArrayLike,
              tau_l: ArrayLike, t: ArrayLike, body: Body) -> Tuple[np.ndarray, ...]:
    """
    Advance eq. 2.13 (corrected, with friction) over ``t`` with the motor torques held constant.

    V, omega and heading are exact; x, y use Simpson's rule on the one piece, so keep ``t``
    short (see :data:`SUBSTEP`) for positions. Broadcasts over leading dimensions.

    :param pose: ``(..., 3)`` start pose ``[x, y, theta]``.
    :param v: start linear velocity, m/s.
    :param omega: start angular velocity, rad/s.
    :param tau_r: right motor torque, N m (friction is added from ``body``).
    :param tau_l: left motor torque, N m.
    :param t: duration, s (>= 0).
    :param body: the physical parameters.
    :returns: ``(pose, v, omega, distance, dtheta)`` at ``t``: the new pose (heading not
        wrapped), velocities, and the integrals of V and omega over the interval.
    """
    pose = np.asarray(pose, dtype=float)
    a_v, a_w = accelerations(tau_r, tau_l, body)
    modes = friction_modes(body)
    args = (pose[..., 0], pose[..., 1], pose[..., 2], np.asarray(v, dtype=float),
            np.asarray(omega, dtype=float), a_v, a_w)
    if modes is None:
        x1, y1, th1, v1, w1, dist, dth = _kernel(_ARRAY_OPS, *args, body.k_v, body.k_omega,
                                                 np.asarray(t, dtype=float))
    else:
        x1, y1, th1, v1, w1, dist, dth = _kernel_modes(_ARRAY_OPS, *args, modes,
                                                       np.asarray(t, dtype=float))
    new_pose = np.stack(np.broadcast_arrays(x1, y1, th1), axis=-1)
    return new_pose, v1, w1, dist, dth


@dataclass
class PlantStep:
    """
    Result of one :meth:`DynamicPlant.step`.

    :param pose: ``(3,)`` true pose after ``dt`` (heading wrapped to (-pi, pi]).
    :param v: true linear velocity at the end of ``dt``, m/s.
    :param omega: true angular velocity at the end of ``dt``, rad/s.
    :param wheel_travel: ``[left, right]`` wheel rotation over ``dt``, rad (true geometry,
        each wheel's own radius).
    :param torques: ``[left, right]`` motor torque averaged over ``dt``, N m (the held torque
        when ``dt <= 0``).
    """

    pose: np.ndarray
    v: float
    omega: float
    wheel_travel: np.ndarray
    torques: np.ndarray


class DynamicPlant:
    """
    Torque-limited differential drive: eq. 2.13 (corrected) driven by a wheel-speed controller.

    See the module docstring for the controller, its fixed clock and the integration.
    """

    def __init__(self, *, mass: float, inertia: float, wheel_radius: float,
                 wheel_separation: float, max_wheel_torque: float, wheel_friction: float,
                 substep: float = SUBSTEP,
                 time_constant: float = VELOCITY_TIME_CONSTANT,
                 left_wheel_radius: Optional[float] = None,
                 right_wheel_radius: Optional[float] = None) -> None:
        """
        Build the plant at rest.

        :param mass: m, kg.
        :param inertia: J, kg m^2.
        :param wheel_radius: true r, m.
        :param wheel_separation: true l, m.
        :param max_wheel_torque: per-wheel torque limit, N m (> 0, ``inf`` for none).
        :param wheel_friction: viscous friction b per wheel, N m s/rad (>= 0).
        :param substep: controller clock period and longest integration piece, s.
        :param time_constant: the controller's velocity time constant, s (>= substep).
        :param left_wheel_radius: true r_l, m (None: ``wheel_radius``).
        :param right_wheel_radius: true r_r, m (None: ``wheel_radius``).
        :raises ValueError: naming the parameter that is out of range.
        """
        self._body = Body(mass=mass, inertia=inertia, wheel_radius=wheel_radius,
                          wheel_separation=wheel_separation, wheel_friction=wheel_friction,
                          left_wheel_radius=left_wheel_radius,
                          right_wheel_radius=right_wheel_radius)
        self._modes = friction_modes(self._body)
        _check_positive('max_wheel_torque', max_wheel_torque)
        _check_positive('substep', substep)
        if not math.isfinite(substep):
            raise ValueError(f'substep = {substep!r} is invalid: must be finite')
        _check_positive('time_constant', time_constant)
        if not (math.isfinite(time_constant) and time_constant >= substep):
            raise ValueError(f'time_constant = {time_constant!r} is invalid: must be finite '
                             f'and >= substep ({substep!r})')
        self._max_torque = float(max_wheel_torque)
        self._h = float(substep)
        self._tc = float(time_constant)
        #: The constant-torque pieces integrated so far, steady arcs included: the plant's cost.
        self.pieces = 0
        self.reset()

    @property
    def body(self) -> Body:
        """Return the physical parameters."""
        return self._body

    @property
    def max_wheel_torque(self) -> float:
        """Return the per-wheel torque limit, N m."""
        return self._max_torque

    @property
    def substep(self) -> float:
        """Return the controller clock period, s."""
        return self._h

    @property
    def time_constant(self) -> float:
        """Return the controller's velocity time constant, s."""
        return self._tc

    @property
    def v(self) -> float:
        """Return the true linear velocity, m/s."""
        return self._v

    @property
    def omega(self) -> float:
        """Return the true angular velocity, rad/s."""
        return self._omega

    @property
    def held_torques(self) -> np.ndarray:
        """Return the motor torques ``[left, right]`` held since the last tick, N m."""
        return np.array([self._tau_l, self._tau_r])

    def reset(self, v: float = 0.0, omega: float = 0.0) -> None:
        """
        Set the twist, zero the held torques and restart the controller clock.

        :param v: linear velocity, m/s.
        :param omega: angular velocity, rad/s.
        :raises ValueError: if v or omega is not finite.
        """
        _check_finite(v=v, omega=omega)
        self._v = float(v)
        self._omega = float(omega)
        self._tau_r = 0.0
        self._tau_l = 0.0
        self._since_tick = self._h  # the first step ticks the controller at once
        self._tick_v = self._tick_w = math.nan  # the twist at the last tick: none yet

    def control(self, v_cmd: float, omega_cmd: float) -> Tuple[float, float]:
        """
        Compute the torques the controller applies now for a command.

        Eq. 2.14 on the commanded acceleration ``(cmd - state) / time_constant`` (each wheel
        with its own radius), plus the friction feed-forward ``b w``, each wheel clipped to
        ``+-max_wheel_torque``.

        :param v_cmd: commanded linear velocity, m/s.
        :param omega_cmd: commanded angular velocity, rad/s.
        :returns: ``(tau_r, tau_l)``, N m.
        """
        tau_r, tau_l = _control_law(self._body, self._tc, v_cmd, omega_cmd, self._v, self._omega)
        limit = self._max_torque
        return min(max(tau_r, -limit), limit), min(max(tau_l, -limit), limit)

    def step(self, pose: np.ndarray, v_cmd: float, omega_cmd: float, dt: float) -> PlantStep:
        """
        Track a commanded twist for ``dt`` seconds.

        ``v_cmd`` and ``omega_cmd`` are the twist the *true* wheels should produce (a caller with
        calibration error converts its wheel-speed targets with the true geometry first).

        :param pose: ``(3,)`` true pose at the start.
        :param v_cmd: commanded linear velocity, m/s, held over ``dt``.
        :param omega_cmd: commanded angular velocity, rad/s, held over ``dt``.
        :param dt: duration, s; ``dt <= 0`` changes nothing.
        :returns: the :class:`PlantStep`.
        :raises ValueError: if a command, ``dt`` or the pose is not finite.
        """
        _check_finite(v_cmd=v_cmd, omega_cmd=omega_cmd, dt=dt)
        return self._advance(pose, dt, (float(v_cmd), float(omega_cmd)), None)

    def step_open_loop(self, pose: np.ndarray, tau_left: float, tau_right: float,
                       dt: float) -> PlantStep:
        """
        Apply constant motor torques for ``dt`` (no controller), clipped to the limit.

        The controller clock restarts at the next :meth:`step`.

        :param pose: ``(3,)`` true pose at the start.
        :param tau_left: left motor torque, N m.
        :param tau_right: right motor torque, N m.
        :param dt: duration, s; ``dt <= 0`` changes nothing.
        :returns: the :class:`PlantStep`.
        :raises ValueError: if a torque, ``dt`` or the pose is not finite.
        """
        _check_finite(tau_left=tau_left, tau_right=tau_right, dt=dt)
        tau_r, tau_l = clip_torques(float(tau_right), float(tau_left), self._max_torque)
        out = self._advance(pose, dt, None, (float(tau_r), float(tau_l)))
        self._since_tick = self._h
        self._tick_v = self._tick_w = math.nan
        return out

    def _advance(self, pose: np.ndarray, dt: float, command: Optional[Tuple[float, float]],
                 fixed: Optional[Tuple[float, float]]) -> PlantStep:
        pose = np.array(pose, dtype=float).reshape(3)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f'pose = {pose.tolist()!r} is invalid: must be 3 finite numbers')
        if fixed is not None:
            self._tau_r, self._tau_l = fixed
        body = self._body
        equal = body.equal_wheels
        m_r = body.mass * body.wheel_radius
        two_j_r = 2.0 * body.inertia * body.wheel_radius
        k_v, k_w = body.k_v, body.k_omega
        r_r, r_l = body.right_radius, body.left_radius
        modes = self._modes
        h = self._h
        tick_slack = 1e-9 * h
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        v, w = self._v, self._omega
        left = float(dt)
        dist = dtheta = impulse_r = impulse_l = 0.0
        while left > 0.0:
            if command is not None:
                if self._since_tick >= h - tick_slack:
                    self._v, self._omega = v, w
                    tau = self.control(*command)
                    steady = (v == self._tick_v and w == self._tick_w
                              and tau == (self._tau_r, self._tau_l))
                    self._tick_v, self._tick_w = v, w
                    self._tau_r, self._tau_l = tau
                    self._since_tick = 0.0
                    if steady:  # a fixed point: the rest of dt is one arc (module docstring)
                        x, y, th = _steady_arc(_SCALAR_OPS, x, y, th, v, w, left)
                        dist += v * left
                        dtheta += w * left
                        impulse_r += tau[0] * left
                        impulse_l += tau[1] * left
                        self._since_tick = float(_phase_after(left, h))
                        self.pieces += 1
                        break
                piece = min(h - self._since_tick, left)
            else:
                piece = min(h, left)
            tau_r, tau_l = self._tau_r, self._tau_l
            if equal:
                a_v = (tau_r + tau_l) / m_r  # eq. 2.13 (corrected)
                a_w = body.wheel_separation * (tau_r - tau_l) / two_j_r
            else:  # each wheel pushes with tau_i / r_i
                f_r, f_l = tau_r / r_r, tau_l / r_l
                a_v = (f_r + f_l) / body.mass
                a_w = body.wheel_separation * (f_r - f_l) / (2.0 * body.inertia)
            if modes is None:
                x, y, th, v, w, d, dth = _kernel(_SCALAR_OPS, x, y, th, v, w, a_v, a_w, k_v,
                                                 k_w, piece)
            else:
                x, y, th, v, w, d, dth = _kernel_modes(_SCALAR_OPS, x, y, th, v, w, a_v, a_w,
                                                       modes, piece)
            dist += d
            dtheta += dth
            impulse_r += tau_r * piece
            impulse_l += tau_l * piece
            self._since_tick += piece
            left -= piece
            self.pieces += 1
        self._v, self._omega = v, w
        if dt > 0.0:
            mean = np.array([impulse_l, impulse_r]) / dt
        else:
            mean = self.held_torques
        half = body.wheel_separation * dtheta / 2.0
        travel = np.array([(dist - half) / r_l, (dist + half) / r_r])
        return PlantStep(pose=np.array([x, y, wrap_angle_float(th)]), v=v, omega=w,
                         wheel_travel=travel, torques=mean)


def _check_finite(**values: float) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                or not math.isfinite(value):
            raise ValueError(f'{name} = {value!r} is invalid: must be a finite number')


class DynamicFleetPlant:
    """
    N :class:`DynamicPlant` of one body, stepped as arrays: a fleet's dynamic model.

    Robot i behaves exactly as a :class:`DynamicPlant` of its own: the same controller law
    (:func:`_control_law`, clipped per wheel), the same fixed controller clock carried across
    calls, here one phase per robot (a robot reset alone restarts its own clock), and the same
    exact pieces (:func:`_kernel` on numpy). The loop is over clock pieces, never over robots.

    :param count: the number of robots N.
    :param plant: the body, torque limit, substep and time constant every robot shares.
    """

    def __init__(self, count: int, plant: DynamicPlant) -> None:
        """Build N plants at rest with the parameters of ``plant``."""
        self._n = int(count)
        self._body = plant.body
        self._modes = friction_modes(plant.body)
        self._max_torque = plant.max_wheel_torque
        self._h = plant.substep
        self._tc = plant.time_constant
        self.v = np.zeros(self._n)
        self.omega = np.zeros(self._n)
        self._tau_r = np.zeros(self._n)
        self._tau_l = np.zeros(self._n)
        self._since = np.full(self._n, self._h)
        self._tick_v = np.full(self._n, np.nan)  # each robot's twist at its last tick
        self._tick_w = np.full(self._n, np.nan)
        #: The vectorised pieces integrated so far, steady arcs included: the fleet's cost.
        self.pieces = 0

    @property
    def body(self) -> Body:
        """Return the physical parameters every robot shares."""
        return self._body

    def reset(self, robots: Any, v: ArrayLike = 0.0, omega: ArrayLike = 0.0) -> None:
        """
        Do :meth:`DynamicPlant.reset` for some robots: twist set, torques zero, clock restarted.

        :param robots: indices or a boolean mask.
        :param v: linear velocity of each, m/s.
        :param omega: angular velocity of each, rad/s.
        """
        self.v[robots] = v
        self.omega[robots] = omega
        self._tau_r[robots] = 0.0
        self._tau_l[robots] = 0.0
        self._since[robots] = self._h
        self._tick_v[robots] = np.nan
        self._tick_w[robots] = np.nan

    def step(self, pose: np.ndarray, v_cmd: np.ndarray, omega_cmd: np.ndarray,
             dt: float) -> PlantStep:
        """
        Do :meth:`DynamicPlant.step` for every robot over the same ``dt``.

        :param pose: ``(N, 3)`` true poses at the start.
        :param v_cmd: ``(N,)`` commanded linear velocities, m/s.
        :param omega_cmd: ``(N,)`` commanded angular velocities, rad/s.
        :param dt: duration, s (> 0).
        :returns: a :class:`PlantStep` of arrays: pose ``(N, 3)``, v and omega ``(N,)``,
            wheel_travel and torques ``(N, 2)`` ``[left, right]``.
        """
        body, h, limit = self._body, self._h, self._max_torque
        tick_slack = 1e-9 * h
        modes = self._modes
        x, y, th = pose[:, 0], pose[:, 1], pose[:, 2]
        v, w = self.v, self.omega
        tau_r, tau_l, since = self._tau_r, self._tau_l, self._since
        tick_v, tick_w = self._tick_v, self._tick_w
        left = np.full(self._n, float(dt))
        dist = dtheta = impulse_r = impulse_l = np.zeros(self._n)
        while True:
            active = left > 0.0
            if not active.any():
                break
            tick = active & (since >= h - tick_slack)
            if tick.any():
                new_r, new_l = _control_law(body, self._tc, v_cmd, omega_cmd, v, w)
                new_r, new_l = np.clip(new_r, -limit, limit), np.clip(new_l, -limit, limit)
                steady = tick & (v == tick_v) & (w == tick_w) & (new_r == tau_r) \
                    & (new_l == tau_l)
                tau_r = np.where(tick, new_r, tau_r)
                tau_l = np.where(tick, new_l, tau_l)
                tick_v, tick_w = np.where(tick, v, tick_v), np.where(tick, w, tick_w)
                since = np.where(tick, 0.0, since)
                if steady.any():  # fixed points: the rest of dt is one arc (module docstring)
                    rest = np.where(steady, left, 0.0)
                    x, y, th = _steady_arc(_ARRAY_OPS, x, y, th, v, w, rest)
                    dist = dist + v * rest
                    dtheta = dtheta + w * rest
                    impulse_r = impulse_r + tau_r * rest
                    impulse_l = impulse_l + tau_l * rest
                    since = np.where(steady, _phase_after(rest, h), since)
                    left = np.where(steady, 0.0, left)
                    active = left > 0.0
                    self.pieces += 1
                    if not active.any():
                        break
            piece = np.where(active, np.minimum(h - since, left), 0.0)
            a_v, a_w = accelerations(tau_r, tau_l, body)  # eq. 2.13 (corrected)
            # robots ticking together (the usual case) share one piece: phi, psi of one float
            uniform = piece.min() == piece.max()
            ops, t = (_UNIFORM_OPS, float(piece[0])) if uniform else (_ARRAY_OPS, piece)
            if modes is None:
                x, y, th, v, w, d, dth = _kernel(ops, x, y, th, v, w, a_v, a_w,
                                                 body.k_v, body.k_omega, t)
            else:
                x, y, th, v, w, d, dth = _kernel_modes(ops, x, y, th, v, w, a_v, a_w, modes, t)
            dist = dist + d
            dtheta = dtheta + dth
            impulse_r = impulse_r + tau_r * piece
            impulse_l = impulse_l + tau_l * piece
            since = since + piece
            left = left - piece
            self.pieces += 1
        self.v, self.omega = v, w
        self._tau_r, self._tau_l, self._since = tau_r, tau_l, since
        self._tick_v, self._tick_w = tick_v, tick_w
        half = body.wheel_separation * dtheta / 2.0
        travel = np.stack([(dist - half) / body.left_radius, (dist + half) / body.right_radius],
                          axis=-1)
        torques = np.stack([impulse_l, impulse_r], axis=-1) / dt
        return PlantStep(pose=np.stack([x, y, wrap_angle(th)], axis=-1), v=v, omega=w,
                         wheel_travel=travel, torques=torques)
