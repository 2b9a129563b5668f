"""
Feedforward (eqs. 1.12-1.13) and closed-loop trajectory tracking (Kanayama et al. 1990).

Feedforward, for a reference ``x(t), y(t)`` from :mod:`.trajectories`:

* eq. 1.12: ``v = +-sqrt(x'^2 + y'^2)``, the sign being the direction of travel (-1 when the
  trajectory is driven in reverse; the heading then stays tangent, plus pi);
* eq. 1.13: ``omega = (x' y'' - y' x'') / (x'^2 + y'^2)``.

**Zero-speed rule.** Where the path speed is zero (before the start, after the stop, at a
cusp) eq. 1.13 is 0/0. :func:`feedforward` divides by ``max(x'^2 + y'^2, eps^2)`` with
``eps`` = :data:`SPEED_EPS` and clips the result to ``+-omega_limit``. Above ``eps`` this is eq.
1.13 exactly. Below it, ``|x' y'' - y' x''| <= |p'| |p''|`` gives
``|omega| <= |p''| |p'| / eps^2 <= |p''| / eps``, which goes to 0 with the speed wherever the
path comes to rest smoothly (``x' y'' - y' x''`` is cubic in the speed along a regular path,
so there ``omega = speed * curvature`` is recovered to within ``eps * curvature``); the clip
bounds it everywhere else. At rest the command is therefore ``v = omega = 0`` and the heading is
held at the tangent direction (:class:`.trajectories.Sample`).

The wheel speeds follow by eq. 1.6 (:func:`.kinematics.inverse`).

**Feedback.** The tracking law of Y. Kanayama, Y. Kimura, F. Miyazaki and T. Noguchi, "A stable
tracking control method for an autonomous mobile robot", Proc. IEEE ICRA 1990, pp. 384-389.
With the pose error in the robot frame

    e_x = cos(theta) (x_r - x) + sin(theta) (y_r - y)
    e_y = -sin(theta) (x_r - x) + cos(theta) (y_r - y)
    e_theta = theta_r - theta (wrapped)

the command is

    v = v_r cos(e_theta) + k_x e_x
    omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

with gains ``k_x`` (1/s), ``k_y`` (1/m^2), ``k_theta`` (1/m), all > 0; the paper proves the
reference pose is a stable equilibrium for ``v_r > 0`` and suggests ``k_theta = 2 sqrt(k_y)``
(critical damping of the linearised lateral error). For reverse driving (``v_r < 0``) the
same law is applied with ``|v_r|`` in the omega term and ``k_y e_y`` negated, which is the
forward law for the mirrored robot (x -> -x, y -> -y), so it stays stable.
It corrects an initial pose offset, a wrong wheel radius and disturbances (§1.3), where the
feedforward alone keeps whatever error it started with.

**The tick policy.** :class:`Tracker` decides what one tick of ``trajectory_node`` commands.
The base holds each command until its next tick, so the feedforward is sampled at the middle
of that interval, ``t + 1 / (2 rate)`` (the sampling that the open-loop test shows to be second
order). With odometry no older than ``odom_timeout`` the Kanayama feedback is added, the error
taken against the reference at the odometry's stamp; without it the command is the feedforward
alone. The node only reads the clock, hands odometry over and publishes.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .geometry import pose_error
from .trajectories import Sample, Trajectory

#: Path speed (m/s) below which eq. 1.13's denominator is floored at ``SPEED_EPS**2``.
SPEED_EPS = 1e-6
#: Default bound on the feedforward yaw rate (rad/s).
OMEGA_LIMIT = 100.0

Pair = Tuple[np.ndarray, np.ndarray]


def feedforward_from_derivatives(dx: ArrayLike, dy: ArrayLike, ddx: ArrayLike, ddy: ArrayLike,
                                 direction: ArrayLike = 1.0, *, eps: float = SPEED_EPS,
                                 omega_limit: float = OMEGA_LIMIT) -> Pair:
    """
    Feedforward ``v`` by eq. 1.12 and ``omega`` by eq. 1.13 from the path derivatives.

    :param dx: x' (m/s).
    :param dy: y' (m/s).
    :param ddx: x'' (m/s^2).
    :param ddy: y'' (m/s^2).
    :param direction: +1 forwards, -1 in reverse: the sign chosen in eq. 1.12.
    :param eps: the zero-speed floor of eq. 1.13's denominator (m/s), see the module doc.
    :param omega_limit: bound on ``|omega|`` (rad/s).
    :returns: ``(v, omega)``.
    """
    dx, dy, ddx, ddy = (np.asarray(a, dtype=float) for a in (dx, dy, ddx, ddy))
    speed2 = dx * dx + dy * dy
    v = np.sqrt(speed2)
    if np.ndim(direction) or direction != 1.0:
        v = np.sign(direction) * v
    omega = (dx * ddy - dy * ddx) / np.maximum(speed2, eps * eps)
    return v, np.clip(omega, -omega_limit, omega_limit)


def feedforward(sample: Sample, *, eps: float = SPEED_EPS,
                omega_limit: float = OMEGA_LIMIT) -> Pair:
    """
    Feedforward ``(v, omega)`` of a sampled reference, eqs. 1.12-1.13 (zero-speed rule above).

    :param sample: the reference at some times.
    :param eps: the zero-speed floor (m/s).
    :param omega_limit: bound on ``|omega|`` (rad/s).
    :returns: ``(v, omega)``, each of the sample's shape.
    """
    return feedforward_from_derivatives(sample.dx, sample.dy, sample.ddx, sample.ddy,
                                        sample.direction, eps=eps, omega_limit=omega_limit)


def feedforward_table(trajectory: Trajectory, t: ArrayLike, *, eps: float = SPEED_EPS,
                      omega_limit: float = OMEGA_LIMIT, block: Optional[int] = None,
                      out: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Evaluate the reference pose and feedforward (eqs. 1.12-1.13) at many times, in blocks.

    The speed and eq. 1.13 are invariant under the offset rotation, so they are computed from
    the shape-frame derivatives (:meth:`.trajectories.Trajectory.sample_shape_frame`).

    :param trajectory: the reference.
    :param t: times (s), 1-D.
    :param eps: the zero-speed floor (m/s).
    :param omega_limit: bound on ``|omega|`` (rad/s).
    :param block: samples per block (``trajectory.shape.block`` when None).
    :param out: optional array of shape ``(5, len(t))`` to write into.
    :returns: rows ``[x, y, theta_r, v, omega]``, shape ``(len(t), 5)`` (a view of ``out``).
    """
    t = np.asarray(t, dtype=float).ravel()
    if out is None:
        out = np.empty((5, t.size))
    elif out.shape != (5, t.size):
        raise ValueError(f'out has shape {out.shape}, needs (5, {t.size})')
    eps2 = eps * eps
    block = trajectory.shape.block if block is None else max(int(block), 1)
    for i in range(0, t.size, block):
        part = out[:, i:i + block]
        _, _, dx, dy, ddx, ddy, _ = trajectory.sample_shape_frame(t[i:i + block], out=part[:3])
        v, omega = part[3], part[4]
        # feedforward_from_derivatives written into ``out``, the same operations in place.
        speed2 = dx * dx
        scratch = dy * dy
        speed2 += scratch
        np.sqrt(speed2, out=v)
        if trajectory.reverse:
            np.negative(v, out=v)
        np.multiply(dx, ddy, out=omega)
        np.multiply(dy, ddx, out=scratch)
        omega -= scratch
        np.maximum(speed2, eps2, out=speed2)
        omega /= speed2
        np.clip(omega, -omega_limit, omega_limit, out=omega)
    return out.T


@dataclass(frozen=True)
class Gains:
    """
    Kanayama gains.

    :param k_x: along-track gain (1/s).
    :param k_y: cross-track gain (1/m^2).
    :param k_theta: heading gain (1/m).
    """

    k_x: float = 2.0
    k_y: float = 16.0
    k_theta: float = 8.0

    def __post_init__(self) -> None:
        """Check the gains are finite and >= 0."""
        for name in ('k_x', 'k_y', 'k_theta'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'gains.{name} = {value!r} is invalid: must be finite, >= 0')


def robot_frame_error(pose: ArrayLike, reference: ArrayLike) -> np.ndarray:
    """
    Return the reference pose seen from the robot, ``[e_x, e_y, e_theta]`` (Kanayama's error).

    This is :func:`.geometry.pose_error` with the roles swapped: the reference in the robot's
    frame, ``e_theta = theta_r - theta``.

    :param pose: robot poses ``[x, y, theta]``, shape (..., 3).
    :param reference: reference poses ``[x_r, y_r, theta_r]``, shape (..., 3).
    :returns: the errors, shape (..., 3); ``e_theta`` wrapped to (-pi, pi].
    """
    return pose_error(reference, pose)


def kanayama(v_r: ArrayLike, omega_r: ArrayLike, error: ArrayLike, gains: Gains) -> Pair:
    """
    Apply the Kanayama et al. (1990) tracking law (see the module doc).

    :param v_r: reference (feedforward) speed (m/s); negative when reversing.
    :param omega_r: reference yaw rate (rad/s).
    :param error: ``[e_x, e_y, e_theta]`` from :func:`robot_frame_error`, shape (..., 3).
    :param gains: the gains.
    :returns: the commanded ``(v, omega)``.
    """
    v_r = np.asarray(v_r, dtype=float)
    error = np.asarray(error, dtype=float)
    e_x, e_y, e_th = error[..., 0], error[..., 1], error[..., 2]
    direction = np.where(v_r < 0.0, -1.0, 1.0)
    v = v_r * np.cos(e_th) + gains.k_x * e_x
    omega = np.asarray(omega_r, dtype=float) + np.abs(v_r) * (
        direction * gains.k_y * e_y + gains.k_theta * np.sin(e_th))
    return v, omega


def track(pose: ArrayLike, sample: Sample, gains: Gains, *,
          feedforward_sample: Optional[Sample] = None, eps: float = SPEED_EPS,
          omega_limit: float = OMEGA_LIMIT) -> Pair:
    """
    Tracking command: the feedforward plus Kanayama feedback on ``pose``.

    :param pose: robot poses, shape (..., 3) matching the sample's shape.
    :param sample: the reference at the time of ``pose`` (the error is taken against it).
    :param gains: the gains.
    :param feedforward_sample: the reference where ``v_r, omega_r`` are taken, e.g. the middle
        of the interval the command will be held over; ``sample`` when None.
    :param eps: zero-speed floor of eq. 1.13 (m/s).
    :param omega_limit: bound on the feedforward ``|omega|`` (rad/s).
    :returns: ``(v, omega)``.
    """
    ff = sample if feedforward_sample is None else feedforward_sample
    v_r, omega_r = feedforward(ff, eps=eps, omega_limit=omega_limit)
    return kanayama(v_r, omega_r, robot_frame_error(pose, sample.pose), gains)


@dataclass(frozen=True)
class TrackingCommand:
    """
    What one tick of :class:`Tracker` decides.

    :param v: the commanded forward speed, m/s.
    :param omega: the commanded yaw rate, rad/s.
    :param reference: the reference pose ``[x, y, theta]`` at the tick time.
    :param feedback: True if odometry was recent enough for the feedback term.
    :param error: :func:`.geometry.pose_error` of odometry that arrived since the previous tick
        against the reference at its stamp (``[along, cross, heading]``), else None.
    """

    v: float
    omega: float
    reference: np.ndarray
    feedback: bool
    error: Optional[np.ndarray]


class Tracker:
    """
    The tick policy of ``trajectory_node``, ROS-free (see the module docstring).

    :param rate: the tick rate, Hz: each command is held for ``1 / rate`` s, so the feedforward
        is sampled at ``t + 1 / (2 rate)``.
    :param gains: the Kanayama gains (:attr:`gains` may be replaced at run time).
    :param odom_timeout: odometry older than this (s, tick time minus its stamp) is not used
        (:attr:`odom_timeout` may be replaced at run time).
    """

    def __init__(self, rate: float, gains: Gains, odom_timeout: float) -> None:
        """Start with no odometry: feedforward only until :meth:`set_odometry`."""
        self._half_period = 0.5 / rate
        self.gains = gains
        self.odom_timeout = odom_timeout
        self._pose: Optional[np.ndarray] = None
        self._stamp = 0.0
        self._fresh = False

    def set_odometry(self, pose: ArrayLike, stamp: float) -> None:
        """
        Take a new odometry pose.

        :param pose: ``[x, y, theta]``.
        :param stamp: its time, s (on the tick clock).
        """
        self._pose = np.asarray(pose, dtype=float)
        self._stamp = stamp
        self._fresh = True

    def clear_odometry(self) -> None:
        """Forget the odometry (feedforward only until the next :meth:`set_odometry`)."""
        self._pose = None
        self._fresh = False

    def step(self, trajectory: Trajectory, now: float) -> TrackingCommand:
        """
        Decide the command of the tick at ``now``.

        :param trajectory: the reference.
        :param now: the tick time, s.
        :returns: the command, the reference pose now and the error of new odometry.
        """
        ahead = trajectory.sample(now + self._half_period)
        pose = self._pose
        error = None
        if pose is not None and now - self._stamp <= self.odom_timeout:
            at_odom = trajectory.sample(self._stamp)
            v, omega = track(pose, at_odom, self.gains, feedforward_sample=ahead)
            if self._fresh:
                self._fresh = False
                error = pose_error(pose, at_odom.pose)
            feedback = True
        else:
            v, omega = feedforward(ahead)
            feedback = False
        return TrackingCommand(float(v), float(omega), trajectory.sample(now).pose, feedback,
                               error)
