"""
The velocity response of the drive: a command delay, deadbands and gains.

The imperfect response ``nav2_loopback_sim`` offers, with its parameter names
(``cmd_vel_delay``, ``linear_deadband``, ``angular_deadband``, ``linear_gain``,
``angular_gain``), for both models of :mod:`.base`. The single base
(:class:`.base.BaseSimulator`), bag replay (:func:`.base.simulate`) and the fleet
(:class:`.fleet.FleetSimulator`, :func:`.fleet.simulate_fleet`) all call the functions here:

- **delay**: a command given at time ``t`` takes effect at the first tick at or after
  ``t + cmd_vel_delay``, and its age for ``cmd_vel_timeout`` counts from then, so the base
  behaves as it would with every command given ``cmd_vel_delay`` later. Until then it waits in
  a :class:`CommandDelay`, one short queue for all robots (the commands of the last
  ``cmd_vel_delay`` seconds). With a delay of 0 no queue is used and a command takes effect at
  the next tick, as without this module.
- **deadband**, then **gain**, on the rate-limited command (after step 2 of :mod:`.base`,
  before inverse kinematics eq. 1.6 and wheel saturation): ``|v| < linear_deadband`` gives 0,
  then ``v * linear_gain``; the same for omega with the angular pair. The controller's command
  (``StepOutput.cmd_v``, the rate limiter's state) is left as it is; the wheels, the body and
  the encoders (so the odometry) follow the response. In the dynamic model the plant's
  velocity controller tracks the response.

With the defaults (delay 0, deadbands 0, gains 1) every result is bit for bit what it was
without the response: ``|v| < 0`` never holds and ``v * 1.0 == v``.
"""

from typing import List, Optional, Tuple

from diffdrive_ros.core.stamps import held_command_times
import numpy as np
from numpy.typing import ArrayLike


def deadband_gain_float(value: float, deadband: float, gain: float) -> float:
    """
    Return the response of one channel to a command: 0 inside the deadband, else scaled.

    The float form of :func:`deadband_gain` (the same arithmetic).

    :param value: the rate-limited command, m/s or rad/s.
    :param deadband: magnitudes below this give 0 (0: none).
    :param gain: the ratio of achieved to commanded velocity.
    """
    return (0.0 if abs(value) < deadband else value) * gain


def deadband_gain(value: ArrayLike, deadband: float, gain: float) -> np.ndarray:
    """
    Return the response of one channel to commands (an array form of the float one).

    :param value: rate-limited commands, m/s or rad/s, any shape.
    :param deadband: magnitudes below this give 0 (0: none).
    :param gain: the ratio of achieved to commanded velocity.
    """
    value = np.asarray(value, dtype=float)
    return np.where(np.abs(value) < deadband, 0.0, value) * gain


class CommandDelay:
    """
    Commands waiting until their time plus the delay, for one robot or N, in the order given.

    The single base is the case N = 1 (robot 0). :meth:`pop_due` is called at every tick with
    the delay of the current configuration, so a changed delay applies to the waiting commands
    too.
    """

    def __init__(self) -> None:
        """Start empty."""
        self._chunks: List[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._size = 0
        self._settled = 0  # the first so many were queued before the previous tick

    def __len__(self) -> int:
        """Return the number of commands waiting."""
        return self._size

    def push(self, robots: ArrayLike, v: ArrayLike, omega: ArrayLike,
             times: ArrayLike) -> None:
        """
        Queue accepted commands, in order.

        :param robots: ``(M,)`` robot indices.
        :param v: ``(M,)`` linear velocities, m/s.
        :param omega: ``(M,)`` angular velocities, rad/s.
        :param times: ``(M,)`` when each was given, s.
        """
        chunk = tuple(np.array(a, dtype=dtype).reshape(-1) for a, dtype in
                      ((robots, np.int64), (v, float), (omega, float), (times, float)))
        if chunk[0].size:
            self._chunks.append(chunk)
            self._size += chunk[0].size

    def settle(self) -> None:
        """Mark every waiting command as held at a tick (call it at the end of each tick)."""
        self._settled = self._size

    def forget_before_jump(self, now: float, last_now: Optional[float]) -> None:
        """
        Drop the waiting commands received before a backwards clock jump.

        The rule of :func:`.stamps.held_command_times`: when ``now`` is earlier than the previous
        tick, those queued before that tick, and those since whose time is later than ``now``.

        :param now: the tick time, s.
        :param last_now: the previous tick's time, s (None before the first tick).
        """
        if not self._size or last_now is None or not now < last_now:
            return
        robots, v, omega, times = (np.concatenate(parts) for parts in zip(*self._chunks))
        given = np.arange(self._size) >= self._settled
        keep = ~held_command_times(times, given, now, last_now)[1]
        self._chunks = [(robots[keep], v[keep], omega[keep], times[keep])] if keep.any() else []
        self._size = int(keep.sum())
        self._settled = 0

    def forget(self, robots: ArrayLike) -> None:
        """
        Drop every waiting command of some robots (they begin anew: a reset episode).

        :param robots: robot indices.
        """
        if not self._size:
            return
        robots_, v, omega, times = (np.concatenate(parts) for parts in zip(*self._chunks))
        keep = ~np.isin(robots_, np.asarray(robots, dtype=np.int64).reshape(-1))
        self._settled = int(keep[:self._settled].sum())
        self._chunks = [(robots_[keep], v[keep], omega[keep], times[keep])] if keep.any() else []
        self._size = int(keep.sum())

    def pop_due(self, now: float, delay: float
                ) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """
        Take out every command due at ``now`` (``time + delay <= now``); return the last of each.

        With ``delay <= 0`` every waiting command is due (the delay was switched off).

        :param now: the tick time, s.
        :param delay: the command delay, s.
        :returns: None if none is due, else ``(robots, v, omega, times)`` with, for each
            robot that has a due command, the last one given and its effective time
            ``time + delay`` (from which its age counts).
        """
        if not self._size:
            return None
        if len(self._chunks) > 1:
            self._chunks = [tuple(np.concatenate(parts) for parts in zip(*self._chunks))]
        robots, v, omega, times = self._chunks[0]
        if delay > 0:
            effective = times + delay
            due = effective <= now
            if not due.any():
                return None
        else:
            effective = times
            due = np.ones(times.size, dtype=bool)
        later = np.flatnonzero(due)[::-1]
        _, first = np.unique(robots[later], return_index=True)
        pick = later[first]
        result = (robots[pick], v[pick], omega[pick], effective[pick])
        keep = ~due
        self._chunks = [(robots[keep], v[keep], omega[keep], times[keep])] if keep.any() else []
        self._size = int(keep.sum())
        return result
