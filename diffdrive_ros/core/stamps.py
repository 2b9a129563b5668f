"""
When a velocity command was given: the one stamp policy of the nodes and of replay.

A command's time is its ``header.stamp`` when it has one that the receiving clock could have
given, and its receive time otherwise. A stamp of zero means "unstamped" (REP 103's unset time,
what a Twist converted to TwistStamped carries). A stamp further than ``tolerance_ns`` from the
receive time, ahead or behind, is not believed: a wall-clock stamp read by a node on sim time,
a flipped bit, a garbage stamp. Such a command falls back to its receive time, and the caller
reports it (once or throttled). A stamp slightly ahead of the receive time (clock skew within the
tolerance) is kept, but no command is ever later than the time it was received, so its age
(``now - time``, what ``cmd_vel_timeout`` is compared with) never comes out negative.

The receive time must be on the same clock as the stamps: in a node, the node clock when the
command was taken; in replay, the bag's receive times moved onto the commands' clock (the
median offset of stamps and receive times, see :mod:`diffdrive_ros.replay.commands`).

Times are integer nanoseconds (``builtin_interfaces/Time`` as ``sec * 1e9 + nanosec``), scalars
or arrays alike.
"""

import math
from typing import Optional, Tuple

from diffdrive_ros.core.units import NS_PER_S
import numpy as np
from numpy.typing import ArrayLike

#: How far a stamp may be from its receive time before it is replaced by the receive time.
STAMP_TOLERANCE_NS = 1 * NS_PER_S


def command_times(stamp_ns: ArrayLike, received_ns: ArrayLike,
                  tolerance_ns: int = STAMP_TOLERANCE_NS) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the time of each command and which stamps were not believed.

    :param stamp_ns: each command's ``header.stamp`` (ns), 0 where unstamped (a Twist).
    :param received_ns: each command's receive time on the stamps' clock (ns).
    :param tolerance_ns: the largest believed distance between a stamp and its receive time.
    :returns: ``(times_ns, replaced)``: int64 times, never later than the receive time, and a
        boolean mask of the non-zero stamps that fell back to the receive time.
    """
    stamp = np.asarray(stamp_ns, dtype=np.int64)
    received = np.asarray(received_ns, dtype=np.int64)
    stamped = stamp != 0
    # the distance in float64: int64 differences of garbage stamps can overflow
    far = np.abs(stamp.astype(np.float64) - received.astype(np.float64)) > float(tolerance_ns)
    replaced = stamped & far
    times = np.where(stamped & ~far, np.minimum(stamp, received), received)
    return times.astype(np.int64), replaced


def held_command_times(times_s: ArrayLike, given: ArrayLike, now_s: float,
                       last_now_s: Optional[float]) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the held commands' times for the tick at ``now_s`` and which commands are forgotten.

    The one rule of a clock that jumps backwards (a looped bag played with ``--clock``, a
    restarted simulator), for :class:`.base.BaseSimulator`, :class:`.fleet.FleetSimulator` (and
    their :class:`.response.CommandDelay`) and so for replay: **a command received before the
    jump never drives.** A command's time is never later than its receipt
    (:func:`command_times`), and its receipt never later than the tick that takes it, so:

    - with no jump (``now_s >= last_now_s``, or no tick yet), a time later than the tick is
      clock skew within the tolerance, or a command that arrived while the tick was being
      read: it counts from the tick (``min(time, now)``), so its age is never negative;
    - when the tick is earlier than the previous one (the clock jumped back since), every
      command held at the previous tick (``given`` false) was received before the jump, and
      so was a command given since whose time is later than the tick (what is received after
      the jump is stamped at most ``now_s``). Those are forgotten: the caller drops them (the
      base stops until a new command comes), whatever ``cmd_vel_timeout``. Clamping their time
      to the tick instead made a stale command fresh again.

    :param times_s: each held command's time, s (``-inf``: none held).
    :param given: True where the command was given since the previous tick.
    :param now_s: this tick's time, s.
    :param last_now_s: the previous tick's time, s (None before the first tick).
    :returns: ``(times, forgotten)``: float64 times, ``-inf`` where forgotten and never later
        than ``now_s``, and the boolean mask of the commands forgotten.
    """
    times = np.asarray(times_s, dtype=np.float64)
    if last_now_s is not None and now_s < last_now_s:
        forgotten = ~np.asarray(given, dtype=bool) | (times > now_s)
        forgotten &= times > -math.inf
    else:
        forgotten = np.zeros(times.shape, dtype=bool)
    return np.where(forgotten, -math.inf, np.fmin(times, now_s)), forgotten


def received_before_jump(received_ns: ArrayLike,
                         min_jump_ns: int = STAMP_TOLERANCE_NS) -> np.ndarray:
    """
    Return which commands, in the order received, came before the clock's last backwards jump.

    Replay's form of :func:`held_command_times`: a bag recorded on a clock that jumped back (a
    looped bag played with ``--clock``, recorded on sim time) holds, in file order, receive
    times that go back. Replay runs one timeline that never goes back, so it keeps the rule by
    dropping every command received before the last jump: none of them ever drives on the
    timeline of the commands after it. A receive time more than ``min_jump_ns`` earlier than
    the one received just before it is a jump; less is delivery order, which replay sorts as
    before.

    :param received_ns: the receive times in the order received (file order), ns.
    :param min_jump_ns: the smallest step back that counts as a jump, ns.
    :returns: a boolean mask, True for the commands received before the last jump.
    """
    received = np.asarray(received_ns, dtype=np.int64).reshape(-1)
    before = np.zeros(received.size, dtype=bool)
    if received.size < 2:
        return before
    back = received[:-1].astype(np.float64) - received[1:].astype(np.float64) > min_jump_ns
    if back.any():
        before[:int(np.flatnonzero(back)[-1]) + 1] = True
    return before


class RateSchedule:
    """
    The schedule of an output at ``rate`` Hz on the node's ticks: at most one per tick.

    The first tick is due; then the first tick at or after each ``1 / rate`` from the previous
    due time (a tick that finds the schedule a whole period behind restarts it from itself, so
    a stalled clock never causes a burst, and so does a tick before the previous due time: the
    clock jumped backwards). The one schedule of the scans and the IMU, live and in replay.

    :param rate: Hz, > 0.
    """

    def __init__(self, rate: float) -> None:
        """Start with the first tick due."""
        self.period = int(round(NS_PER_S / rate))
        self._next: Optional[int] = None

    def due(self, now_ns: int) -> bool:
        """
        Say whether tick ``now_ns`` is due, and if so advance the schedule.

        :param now_ns: the tick time, ns.
        """
        now_ns = int(now_ns)
        back = self._next is not None and now_ns < self._next - self.period  # the clock went back
        if self._next is not None and now_ns < self._next and not back:
            return False
        behind = back or self._next is None or now_ns - self._next >= self.period
        self._next = (now_ns if behind else self._next) + self.period
        return True
