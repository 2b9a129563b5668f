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
import operator
from typing import Optional, Sequence, Tuple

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


#: The lowest rate a :class:`RateSchedule` takes, Hz: a period of 10^18 ns (31.7 years). A
#: lower one's period in ns is not a number a clock can reach (1e-300 Hz: infinite).
MIN_RATE_HZ = 1e-9


def check_rate(rate: float) -> None:
    """
    Refuse a rate no :class:`RateSchedule` can follow (the scan's and the IMU's, one check).

    :param rate: Hz.
    :raises ValueError: ``rate = ... is invalid``, with the allowed range.
    """
    if not (MIN_RATE_HZ <= rate < math.inf):
        raise ValueError(f'rate = {rate!r} is invalid: must be >= {MIN_RATE_HZ:g} Hz '
                         '(and finite)')


class RateSchedule:
    """
    The schedule of an output at ``rate`` Hz on the node's ticks: at most one per tick.

    The first tick is due; then the first tick at or after each ``1 / rate`` from the previous
    due time (a tick that finds the schedule a whole period behind restarts it from itself, so
    a stalled clock never causes a burst, and so does a tick earlier than the last due one: a
    clock that jumped back, as a looped bag's, does not silence the output until the old time
    comes round again). The IMU's schedule, live and in replay (the scans' is
    :class:`StaggeredSchedule`, whose grid is anchored on the clock, not on the first tick).

    :param rate: Hz, > 0.
    """

    def __init__(self, rate: float) -> None:
        """Start with the first tick due."""
        check_rate(rate)
        self.period = int(round(NS_PER_S / rate))
        self._next: Optional[int] = None
        self._last = 0  # the last due tick

    def due(self, now_ns: int) -> bool:
        """
        Say whether tick ``now_ns`` is due, and if so advance the schedule.

        :param now_ns: the tick time, ns.
        """
        now_ns = int(now_ns)
        jumped = self._next is not None and now_ns < self._last
        if self._next is not None and now_ns < self._next and not jumped:
            return False
        behind = self._next is None or jumped or now_ns - self._next >= self.period
        self._next = (now_ns if behind else self._next) + self.period
        self._last = now_ns
        return True


class StaggeredSchedule:
    """
    The schedule of N robots' outputs at ``rate`` Hz each, their phases spread over the period.

    The scans of a fleet (``base_node`` is the case N = 1), live and in replay. Robot ``i`` is
    due at the times ``phase[i] + m P`` of the clock (``m`` an integer, the times measured from
    the clock's zero), ``P = 1 / rate`` in ns and ``phase[i] = floor(turn[i] P / S)`` for the
    robot's turn among ``S`` slots (the live fleet's size; ``S = N``, the turns the indices,
    unless given). **The grid is anchored on the clock, not on a tick**: the phases depend on
    the turn, the slots and the period only, so a live node (whenever it started) and a replay
    (whose ticks start at the bag's first command) find every robot due at the same grid times,
    and on the same ticks wherever their ticks coincide; a replay of part of a fleet, given the
    live turns and slots, scans each robot at its live ticks. Nothing needs to be recorded.

    Each tick claims the grid times in ``(previous tick, now]``: each robot is due at the first
    tick at or after each of its grid times, at most once per tick; a tick of length ``d``
    finds at most ``ceil(S d / P)`` robots due, ``ceil(S / k)`` for ``k`` ticks per period.

    The clock's misbehaviour:

    - the first tick claims the window ``(now - w, now]``, ``w = min(tick period, P)``: what
      it would have claimed had the clock ticked before (with no tick period given, ``w`` is
      one turn's share, ``P / S``: about one robot, and for N = 1 the whole period, so the
      first tick is due, as :class:`RateSchedule`'s);
    - **a late tick catches up at most two ticks** (the overload rule): it claims
      ``(max(previous tick, now - c), now]``, ``c = min(2 tick periods, P)`` (``P`` with no
      tick period given), so a scan whose time passed is taken at the first tick after it
      if that tick is at most two tick periods after it, and skipped otherwise: no tick scans
      more than two ticks' shares, nor a robot twice. A node whose scans make it late so does
      not scan more for being late (a whole period of catch-up, the rule before, scanned the
      whole fleet at every tick once ticks were a period apart: 1000 robots in bench/world.py
      delivered 16 % of their ticks, 39 % with this rule, the scans at the same 7.8 Hz a
      robot); ticks late by three scan each robot at 2/3 of ``rate`` (the rule before that
      restarted the schedule at one tick's share: 1/3). A clock that stalls or jumps forward
      is a tick late by more than two ticks: two ticks' shares are due;
    - a tick earlier than the last tick at which a robot was due (before any was, than the
      previous tick: the clock's zero is no special time; a clock that jumped back: a looped
      bag, a restarted simulator) is a first tick again, so the outputs never fall
      silent until an old time comes round; a tick at or after that one but not after the
      previous tick, or a standing clock (the tick's time again), finds nothing due.

    With ``scan.rate`` at or above the tick rate (``w = P``) every robot is due every tick.

    :param rate: Hz, > 0.
    :param count: N, the number of robots, >= 1.
    :param tick_ns: the tick period (``1 / publish_rate``), ns; None: unknown (``w = P / S``).
    :param turns: each robot's turn, distinct integers in ``0 .. S-1`` (None: its index), so
        the turns can follow the robots' names rather than their places in a list
        (:func:`diffdrive_ros.core.world.scan_turns`).
    :param slots: S, the turns of the fleet the phases are spread over (the live fleet's
        size, for a replay of part of it), >= N; None: N.
    """

    def __init__(self, rate: float, count: int = 1, tick_ns: Optional[int] = None,
                 turns: Optional[Sequence[int]] = None, slots: Optional[int] = None) -> None:
        """Claim nothing yet: the first tick claims its window."""
        check_rate(rate)
        self.period = int(round(NS_PER_S / rate))
        self.count = int(count)
        if self.count < 1:
            raise ValueError(f'count = {count!r} is invalid: must be >= 1')
        self.slots = self.count if slots is None else int(slots)
        if self.slots < self.count:
            raise ValueError(f'slots = {slots!r} is invalid: must be >= count ({self.count})')
        try:  # integers only (operator.index): a float turn is not truncated into another's
            order = list(range(self.count)) if turns is None else \
                [operator.index(t) for t in np.asarray(turns, dtype=object).reshape(-1)]
        except TypeError:
            order = []
        if len(order) != self.count or len(set(order)) != self.count or not all(
                0 <= t < self.slots for t in order):
            raise ValueError(f'turns must be {self.count} distinct integers in '
                             f'0..{self.slots - 1}')
        p = self.period
        #: ``(N,)`` each robot's phase in the period, ns.
        self.phases = np.array([t * p // self.slots for t in order], dtype=np.int64)
        self._robots = np.argsort(self.phases, kind='stable')  # the robots in phase order
        self._sorted = self.phases[self._robots]
        # the first tick's window: a tick's share; with no tick period, one turn's (N = 1:
        # the period, so the first tick is due, as RateSchedule's)
        self._window = max(1, p // self.slots) if tick_ns is None else \
            min(max(1, int(tick_ns)), p)
        # how far back a late tick claims: two ticks' shares (the period, unknown ticks)
        self._catch_up = p if tick_ns is None else min(2 * max(1, int(tick_ns)), p)
        self._prev: Optional[int] = None  # the previous tick: every grid time up to it claimed
        self._last: Optional[int] = None  # the last tick at which a robot was due

    def _claim(self, lo: int, hi: int) -> np.ndarray:
        """Return the robots with a grid time in ``(lo, hi]`` (``hi - lo <= P``), sorted."""
        p = self.period
        if hi - lo >= p:
            return np.arange(self.count, dtype=np.int64)
        a = int(np.searchsorted(self._sorted, lo % p, side='right'))
        b = int(np.searchsorted(self._sorted, hi % p, side='right'))
        if lo % p <= hi % p:
            robots = self._robots[a:b]
        else:
            robots = np.concatenate([self._robots[:b], self._robots[a:]])
        return np.sort(robots)

    def due(self, now_ns: int) -> np.ndarray:
        """
        Return the robots due at tick ``now_ns`` (sorted indices), and advance the schedule.

        :param now_ns: the tick time, ns.
        :returns: ``(M,)`` int64 indices, empty when none is due.
        """
        now = int(now_ns)
        last = self._prev if self._last is None else self._last  # none due yet: the tick
        if self._prev is None or now < last:  # the first tick, or the clock jumped back
            robots = self._claim(now - self._window, now)
        elif now <= self._prev:
            return np.zeros(0, dtype=np.int64)
        else:  # the grid times since the previous tick, at most two ticks of them
            robots = self._claim(max(self._prev, now - self._catch_up), now)
        self._prev = now
        if robots.size:
            self._last = now
        return robots
