"""
Velocity, acceleration and deceleration limits on one command channel (v or omega).

A target is first clamped to ``+-max_velocity``; the value then moves from the previous one
toward it by at most ``max_acceleration * dt`` while ``|value|`` grows and at most
``max_deceleration * dt`` while it shrinks. A change of sign passes through zero: the part
toward zero is deceleration and, if zero is reached within the step, the rest of the step
accelerates toward the target. NaN means no limit. ``dt <= 0`` (or NaN) changes nothing.

Whatever the limits, a command must be *plausible*: finite, and no larger in magnitude than
:data:`COMMAND_BOUND` (m/s for v, rad/s for omega). Beyond it no body moves, and the products the
model forms (wheel speeds, poses over a tick) could overflow; :func:`command_problem` says why a
command is refused and :func:`commands_ok` checks many at once. ``BaseSimulator.set_command``
and ``simulate`` apply it, so every node and tool on the core drops such a command.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike


#: Largest |v| (m/s) or |omega| (rad/s) a command may have: ten times a rifle bullet's speed.
COMMAND_BOUND = 1.0e4
#: The largest ``|x|`` or ``|y|`` of a pose (a start pose, an ``initialpose``), m, with or
#: without a map: 1000 km, where float64 still resolves 0.1 nm. A map bounds poses further (its
#: extent, :func:`.world.pose_problem`); the ``initial_pose`` parameters carry it as their range.
POSE_BOUND = 1.0e6
#: The largest ``|x|``, ``|y|`` or ``|yaw|`` of a sensor's mount on the base (``scan.mount``,
#: ``imu.mount``): 100 m (or rad). Beyond it the lever arm's terms and the transforms lose
#: meaning, and a mount of 1e308 made every sample non-finite, dropped without a word.
MOUNT_BOUND = 100.0


def command_problem(v: float, omega: float) -> Optional[str]:
    """
    Return why a command ``(v, omega)`` is refused, or ``None`` if it is plausible.

    :param v: linear velocity, m/s.
    :param omega: angular velocity, rad/s.
    """
    for name, value in (('linear.x', v), ('angular.z', omega)):
        if not math.isfinite(value):
            return f'non-finite field ({name}={value})'
    for name, value in (('linear.x', v), ('angular.z', omega)):
        if abs(value) > COMMAND_BOUND:
            return f'{name}={value:g} is beyond the bound of {COMMAND_BOUND:g}'
    return None


def commands_ok(v: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """Return, for each command, whether :func:`command_problem` accepts it (vectorised)."""
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    with np.errstate(invalid='ignore'):
        return (np.isfinite(v) & np.isfinite(omega) & (np.abs(v) <= COMMAND_BOUND)
                & (np.abs(omega) <= COMMAND_BOUND))


@dataclass(frozen=True)
class Limits:
    """
    Limits of one channel; NaN means none.

    :param max_velocity: largest ``|value|`` (m/s or rad/s).
    :param max_acceleration: largest rate while ``|value|`` grows (per second).
    :param max_deceleration: largest rate while ``|value|`` shrinks (per second).
    :raises ValueError: if a limit is negative.
    """

    max_velocity: float = math.nan
    max_acceleration: float = math.nan
    max_deceleration: float = math.nan

    def __post_init__(self) -> None:
        """Check that every limit is >= 0 or NaN."""
        for name in ('max_velocity', 'max_acceleration', 'max_deceleration'):
            value = float(getattr(self, name))
            if value < 0:
                raise ValueError(f'Limits.{name} = {value!r} is invalid: must be >= 0 or NaN')

    @property
    def rate_limited(self) -> bool:
        """Return True if an acceleration or deceleration limit is set."""
        return not (math.isnan(self.max_acceleration) and math.isnan(self.max_deceleration))

    def as_floats(self) -> Tuple[float, float, float]:
        """Return ``(max_velocity, max_acceleration, max_deceleration)`` with NaN as inf."""
        return tuple(math.inf if math.isnan(x) else float(x)  # type: ignore[return-value]
                     for x in (self.max_velocity, self.max_acceleration,
                               self.max_deceleration))


def limit(target: ArrayLike, previous: ArrayLike, dt: ArrayLike, limits: Limits) -> np.ndarray:
    """
    Limit one step of a channel, vectorised (see the module docstring for the rules).

    :param target: the wanted value(s).
    :param previous: the value(s) at the previous step.
    :param dt: the step (s); ``dt <= 0`` returns ``previous``.
    :param limits: the limits.
    :returns: the limited value(s).
    """
    vmax, amax, dmax = limits.as_floats()
    p = np.asarray(previous, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if vmax == amax == dmax == math.inf:  # no limits (the default): the target as it is
        return np.where(dt > 0, np.asarray(target, dtype=float), p)
    t = np.clip(np.asarray(target, dtype=float), -vmax, vmax)
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        cross = p * t < 0
        grow = ~cross & (np.abs(t) >= np.abs(p))
        step = np.where(grow, amax, dmax) * dt
        delta = t - p
        same = np.where(delta > step, p + step, np.where(delta < -step, p - step, t))
        # sign change: decelerate to zero, then accelerate for the rest of the step
        dv = dmax * dt
        before = p - np.copysign(dv, p)
        rest = dt - np.abs(p) / dmax
        reach = np.where(rest > 0, amax * rest, 0.0)
        after = np.copysign(np.minimum(np.abs(t), reach), t)
        crossed = np.where(dv < np.abs(p), before, after)
    out = np.where(cross, crossed, same)
    return np.where(dt > 0, out, p)


def _limit_float(t: float, p: float, dt: float, vmax: float, amax: float,
                 dmax: float) -> float:
    """Scalar form of :func:`limit` on Python floats (limits with NaN replaced by inf)."""
    if not dt > 0:
        return p
    if t > vmax:
        t = vmax
    elif t < -vmax:
        t = -vmax
    if p * t < 0:
        dv = dmax * dt
        ap = abs(p)
        if dv < ap:
            return p - dv if p > 0 else p + dv
        rest = dt - ap / dmax
        reach = amax * rest if rest > 0 else 0.0
        at = abs(t)
        mag = at if at < reach else reach
        return mag if t > 0 else -mag
    step = (amax if abs(t) >= abs(p) else dmax) * dt
    delta = t - p
    if delta > step:
        return p + step
    if delta < -step:
        return p - step
    return t


def limit_sequence(targets: ArrayLike, dts: ArrayLike, previous: float,
                   limits: Limits) -> np.ndarray:
    """
    Apply :func:`limit` along a sequence: ``out[k] = limit(targets[k], out[k-1], dts[k])``.

    Without acceleration or deceleration limits this is vectorised (a clamp, with values held
    over steps of ``dt <= 0``); otherwise it is one tight loop over Python floats.

    :param targets: the wanted values, length N.
    :param dts: the steps, length N or a scalar (s).
    :param previous: the value before the first step.
    :param limits: the limits.
    :returns: the limited values, length N.
    """
    targets = np.atleast_1d(np.asarray(targets, dtype=float))
    targets, dts = np.broadcast_arrays(targets, np.atleast_1d(np.asarray(dts, dtype=float)))
    vmax, amax, dmax = limits.as_floats()
    moving = dts > 0
    if not limits.rate_limited:
        clamped = np.clip(targets, -vmax, vmax)
        if np.all(moving):
            return clamped
        # hold the last value over steps where no time passes
        last = np.where(moving, np.arange(targets.size), -1)
        np.maximum.accumulate(last, out=last)
        return np.where(last >= 0, clamped[np.maximum(last, 0)], float(previous))
    out = np.empty(targets.size)
    p = float(previous)
    f = _limit_float
    for k, (t, dt) in enumerate(zip(targets.tolist(), dts.tolist())):
        p = f(t, p, dt, vmax, amax, dmax)
        out[k] = p
    return out
