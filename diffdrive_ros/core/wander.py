"""
A reactive wander controller: laser ranges in, ``(v, omega)`` out, for one robot or N.

Numpy only, vectorised over robots x beams. Each return of a scan is placed in the base frame
through the scan's mount pose ``(m_x, m_y, m_yaw)``:

    p = (m_x + r cos(a + m_yaw), m_y + r sin(a + m_yaw))

A return is a finite range below the scan's ``range_max`` (REP 117: ``+inf``, or
``range_max`` and beyond under ``use_inf: false``, is no return; ``-inf``, a return nearer than
``range_min``, counts as range 0; NaN is ignored). Two numbers describe what is around:

- ``front``: the smallest ``p_x`` of the returns in the corridor the body sweeps going
  straight, ``p_x >= 0`` and ``|p_y| < half_width``;
- the nearest return of the front half plane (``p_x >= 0``), at distance ``d = |p|``, and its
  side ``sign(p_y)`` (+1: on the left).

The command, per robot:

- **clear** (``front >= slow_distance`` and ``d >= avoid_distance``): straight on,
  ``v = speed, omega = 0``;
- **steering**: ``v = speed * clip((front - stop_distance) / (slow_distance - stop_distance),
  0, 1)`` and ``omega = -side * turn_rate * clip(1 - d / avoid_distance, 0, 1)``: away from
  the nearest return, harder the nearer it is;
- **blocked** (``front < stop_distance``): turn in place, ``v = 0, omega = dir * turn_rate``.
  ``dir`` is chosen when the block starts, away from the nearest return (``-side``), and kept
  until the corridor is clear to ``slow_distance`` (or to ``stop_distance`` once a full turn,
  ``2 pi / turn_rate``, has not found more), and then for a random extra time
  ``|n| * random_turn`` with ``n`` a standard normal, so robots that meet the same wall leave
  it in different directions.

A return dead ahead (``p_y = 0``) has no side: each robot then takes its own preferred side,
``sign`` of the second normal of its draw 0. The draws are counter-based (:mod:`.noise`,
SplitMix64): the k-th block (k = 1, 2...) of robot ``i`` draws
``normal_pair(noise_key(seed_i), k)``, so a robot seeded alike turns alike whether it is driven
alone or in a fleet, in any process.

A node's tick is :meth:`Wanderer.command`: the latest scan of each robot
(:class:`LatestScans`, NaN-padded to one array), a robot whose scan is older than a timeout
stopped, and the commands to send.
"""

from dataclasses import dataclass
import math
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .noise import noise_keys, normal_pairs

_FULL_TURN = 2.0 * math.pi


@dataclass(frozen=True)
class WanderConfig:
    """
    The wander controller's plain values (``diffdrive_ros.params.wander`` builds them).

    :param speed: forward speed when clear, m/s (> 0).
    :param turn_rate: turn rate in place, and the largest steering rate, rad/s (> 0).
    :param stop_distance: a return in the corridor nearer than this (along x, from the base
        frame's origin) blocks: turn in place, m.
    :param slow_distance: below this the forward speed falls linearly to 0 at
        ``stop_distance``; a block ends when the corridor is clear this far, m.
    :param avoid_distance: a return of the front half plane nearer than this steers the
        robot away from it, m.
    :param half_width: half the width of the corridor ahead that counts (the footprint radius
        and a margin), m.
    :param random_turn: scale of the random extra turn after a block, s (0: none).
    :param mount: the scan's pose ``(x, y, yaw)`` on the base frame.
    :raises ValueError: if a value is out of range or ``stop_distance > slow_distance``.
    """

    speed: float = 0.3
    turn_rate: float = 1.0
    stop_distance: float = 0.5
    slow_distance: float = 1.2
    avoid_distance: float = 1.0
    half_width: float = 0.3
    random_turn: float = 1.0
    mount: Tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        """Check the values."""
        for name in ('speed', 'turn_rate', 'half_width'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be > 0, not {value!r}')
        for name in ('stop_distance', 'slow_distance', 'avoid_distance', 'random_turn'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be >= 0, not {value!r}')
        if self.slow_distance < self.stop_distance:
            raise ValueError(f'slow_distance ({self.slow_distance!r}) must be >= '
                             f'stop_distance ({self.stop_distance!r})')
        if len(self.mount) != 3 or not all(math.isfinite(m) for m in self.mount):
            raise ValueError(f'mount must be 3 finite values (x, y, yaw), not {self.mount!r}')


class Surroundings(NamedTuple):
    """
    What a scan shows, per robot: the corridor's ``front`` and the nearest return's side.

    :param front: ``(R,)`` smallest ``p_x`` in the corridor (``inf``: none), m.
    :param nearest: ``(R,)`` distance of the nearest return with ``p_x >= 0`` (``inf``: none).
    :param side: ``(R,)`` ``sign(p_y)`` of that return: +1 left, -1 right, 0 dead ahead or none.
    """

    front: np.ndarray
    nearest: np.ndarray
    side: np.ndarray


def surroundings(config: WanderConfig, ranges: ArrayLike, angles: ArrayLike,
                 range_max: ArrayLike = math.inf) -> Surroundings:
    """
    Place every return in the base frame and find the corridor's front and the nearest return.

    :param config: the controller's values (``mount``, ``half_width``).
    :param ranges: ``(R, B)`` ranges, m (NaN: ignored, as padding is).
    :param angles: ``(B,)`` or ``(R, B)`` beam angles on the scan frame, rad.
    :param range_max: the scans' ``range_max``, one or ``(R,)``: ranges at or beyond it are no
        return.
    :returns: the surroundings of each robot.
    """
    r = np.atleast_2d(np.asarray(ranges, dtype=float))
    if r.shape[1] == 0:
        none = np.full(r.shape[0], np.inf)
        return Surroundings(none, none.copy(), np.zeros(r.shape[0]))
    a = np.broadcast_to(np.asarray(angles, dtype=float), r.shape)
    top = np.asarray(range_max, dtype=float).reshape(-1, 1)
    r = np.where(r == -np.inf, 0.0, r)
    valid = np.isfinite(r) & (r < top) & np.isfinite(a)
    r = np.where(valid, r, 0.0)
    mx, my, myaw = config.mount
    phi = np.where(valid, a, 0.0) + myaw
    px = mx + r * np.cos(phi)
    py = my + r * np.sin(phi)
    ahead = valid & (px >= 0.0) & (np.abs(py) < config.half_width)
    front = np.where(ahead, px, np.inf).min(axis=1)
    dist = np.where(valid & (px >= 0.0), np.hypot(px, py), np.inf)
    k = dist.argmin(axis=1)
    rows = np.arange(r.shape[0])
    nearest = dist[rows, k]
    side = np.where(np.isfinite(nearest), np.sign(py[rows, k]), 0.0)
    return Surroundings(front, nearest, side)


def scan_problem(angle_min: float, angle_increment: float, range_min: float,
                 range_max: float, beams: int) -> Optional[str]:
    """
    Return why a scan's geometry cannot be used, or None if it can.

    The beams' angles ``angle_min + k angle_increment`` must all be finite, and the valid
    ranges an interval: ``0 <= range_min < range_max`` (``range_max`` may be ``+inf``).
    With anything else (NaN, an infinite angle, ``range_max`` NaN or negative) no return could
    be placed, and a robot would drive on as if the way were clear; so too with no ranges at
    all. A negative ``angle_increment`` (a scan taken clockwise) is valid.

    :param angle_min: the first beam's angle, rad.
    :param angle_increment: the angle between beams, rad.
    :param range_min: the scan's ``range_min``, m.
    :param range_max: the scan's ``range_max``, m.
    :param beams: the number of ranges.
    :returns: the problem in words, or None.
    """
    if beams < 1:  # no beam at all: nothing is known of the way ahead
        return 'the scan has no ranges'
    last = angle_min + angle_increment * max(beams - 1, 0)
    if not (math.isfinite(angle_min) and math.isfinite(angle_increment) and math.isfinite(last)):
        return (f'beam angles are not finite (angle_min {angle_min!r}, angle_increment '
                f'{angle_increment!r}, {beams} beams)')
    if not (math.isfinite(range_min) and 0.0 <= range_min < range_max):
        return (f'range_min {range_min!r} and range_max {range_max!r} are not a valid '
                'interval (0 <= range_min < range_max)')
    return None


class LatestScans:
    """
    The latest scan of each of N robots and when it came: what :meth:`Wanderer.command` reads.

    Scans of different lengths are padded with NaN (no return) into one ``(N, B)`` array. A
    scan whose geometry :func:`scan_problem` refuses is not kept, and the robot's scan is
    then stale: it stops (one zero command) until a good scan comes.

    :param count: the number of robots.
    """

    def __init__(self, count: int) -> None:
        """Start with no scan for any robot."""
        self.count = count
        self.times = np.full(count, -np.inf)
        self.range_max = np.full(count, np.inf)
        self._ranges = [np.zeros(0)] * count
        self._angles = [np.zeros(0)] * count

    def put(self, robot: int, ranges: ArrayLike, angles: ArrayLike, range_max: float,
            time: float) -> None:
        """
        Keep a robot's newest scan.

        :param robot: the robot's index.
        :param ranges: ``(B,)`` ranges, m.
        :param angles: ``(B,)`` beam angles on the scan frame, rad.
        :param range_max: the scan's ``range_max``, m.
        :param time: when it was received, s (the node clock).
        """
        self._ranges[robot] = np.asarray(ranges, dtype=float)
        self._angles[robot] = np.asarray(angles, dtype=float)
        self.range_max[robot] = range_max
        self.times[robot] = time

    def take(self, robot: int, ranges: ArrayLike, angle_min: float, angle_increment: float,
             range_min: float, range_max: float, time: float) -> Optional[str]:
        """
        Keep a robot's newest scan if its geometry is sound; else drop its scan (it stops).

        :param robot: the robot's index.
        :param ranges: ``(B,)`` ranges, m.
        :param angle_min: the first beam's angle, rad.
        :param angle_increment: the angle between beams, rad.
        :param range_min: the scan's ``range_min``, m.
        :param range_max: the scan's ``range_max``, m.
        :param time: when it was received, s (the node clock).
        :returns: None if kept, else the problem (:func:`scan_problem`).
        """
        r = np.asarray(ranges, dtype=float)
        problem = scan_problem(angle_min, angle_increment, range_min, range_max, r.size)
        if problem is not None:
            self.put(robot, np.zeros(0), np.zeros(0), math.inf, -np.inf)
            return problem
        self.put(robot, r, angle_min + angle_increment * np.arange(r.size), range_max, time)
        return None

    def fresh(self, now: float, timeout: float) -> np.ndarray:
        """
        Return which robots have a scan no older than ``timeout`` at ``now``.

        :param now: the time, s.
        :param timeout: the longest age of a usable scan, s.
        """
        return (now - self.times) <= timeout

    def arrays(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(ranges, angles)``, both ``(N, B)``, NaN-padded to the longest scan."""
        width = max((r.size for r in self._ranges), default=0)
        ranges = np.full((self.count, width), np.nan)
        angles = np.full((self.count, width), np.nan)
        for i, (r, a) in enumerate(zip(self._ranges, self._angles)):
            ranges[i, :r.size] = r
            angles[i, :a.size] = a
        return ranges, angles


class Command(NamedTuple):
    """
    One tick's commands for N robots.

    :param v: ``(N,)`` forward speeds, m/s.
    :param omega: ``(N,)`` turn rates, rad/s.
    :param send: ``(N,)`` which robots get a command this tick: those with a fresh scan, and
        once, with ``(0, 0)``, a robot whose scans stopped.
    """

    v: np.ndarray
    omega: np.ndarray
    send: np.ndarray


class Wanderer:
    """
    The controller of N robots: call :meth:`step` with their scans, get their commands.

    State per robot: whether it is turning in place, which way, for how long, and how many
    random draws it has taken. :attr:`preference` is each robot's side for a return dead ahead
    (+1: turn left), :attr:`turning` its current turn direction (0: not turning).

    :param config: the controller's values.
    :param seeds: one seed per robot (e.g. :func:`.fleet.robot_seed` of its name).
    """

    def __init__(self, config: WanderConfig, seeds: Sequence[int]) -> None:
        """Draw each robot's preferred side (draw 0 of its stream)."""
        self.config = config
        self._keys = noise_keys(np.asarray(list(seeds), dtype=np.int64))
        n = self._keys.size
        first = normal_pairs(self._keys, np.zeros(n, dtype=np.uint64))
        self.preference = np.where(first[:, 1] < 0.0, -1.0, 1.0)
        self.turning = np.zeros(n)
        self._draws = np.ones(n, dtype=np.uint64)
        self._turned = np.zeros(n)  # time spent turning in this block, s
        self._extra = np.zeros(n)  # the extra time of this block, s
        self._released = np.zeros(n, dtype=bool)  # the corridor cleared; extra time running
        self._last: Optional[float] = None  # the previous command()'s time, s
        self._fresh = np.zeros(n, dtype=bool)  # who had a fresh scan then

    @property
    def size(self) -> int:
        """Return the number of robots."""
        return self._keys.size

    def draw(self, robots: ArrayLike) -> np.ndarray:
        """
        Return the next random pair of each robot of ``robots`` and count it (``(k, 2)``).

        :param robots: robot indices.
        """
        robots = np.asarray(robots, dtype=np.int64)
        pairs = normal_pairs(self._keys[robots], self._draws[robots])
        self._draws[robots] += np.uint64(1)
        return pairs

    def command(self, scans: LatestScans, now: float, timeout: float) -> Command:
        """
        Return every robot's command from its latest scan: the tick of a wander node.

        Each step holds for the time since the previous tick (0 at the first, and after the
        clock went back).

        :param scans: the robots' latest scans.
        :param now: the tick's time, s.
        :param timeout: a scan older than this stops its robot, s.
        :returns: the commands, and which robots to send them to.
        """
        fresh = scans.fresh(now, timeout)
        ranges, angles = scans.arrays()
        dt = 0.0 if self._last is None else max(now - self._last, 0.0)
        v, omega = self.step(ranges, angles, dt, scans.range_max, fresh)
        send = fresh | self._fresh
        self._last, self._fresh = now, fresh
        return Command(v, omega, send)

    def step(self, ranges: ArrayLike, angles: ArrayLike, dt: ArrayLike,
             range_max: ArrayLike = math.inf, active: Optional[ArrayLike] = None
             ) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return every robot's command from its latest scan.

        :param ranges: ``(N, B)`` ranges, robot i in row i (NaN: ignored).
        :param angles: ``(B,)`` or ``(N, B)`` beam angles, rad.
        :param dt: the time since the previous step, s (one, or ``(N,)``): how long the last
            command was held.
        :param range_max: the scans' ``range_max``, one or ``(N,)``.
        :param active: ``(N,)`` bools; an inactive robot (no fresh scan) gets ``(0, 0)`` and
            keeps its state. None: all active.
        :returns: ``(v, omega)``, two ``(N,)`` arrays.
        """
        c = self.config
        n = self.size
        on = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        seen = surroundings(c, ranges, angles, range_max)
        front, nearest = seen.front, seen.nearest
        side = np.where(seen.side == 0.0, self.preference, seen.side)
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (n,))

        # The blocks that went on: time turned, and the corridor cleared (then the extra time).
        going = on & (self.turning != 0.0)
        self._turned = np.where(going, self._turned + dt, self._turned)
        self._extra = np.where(going & self._released, self._extra - dt, self._extra)
        full = self._turned >= _FULL_TURN / c.turn_rate
        clear = (front >= c.slow_distance) | (full & (front >= c.stop_distance))
        self._released |= going & clear
        done = going & self._released & (self._extra <= 0.0)
        self.turning[done] = 0.0

        # New blocks: away from the nearest return, with a random extra time.
        start = on & (self.turning == 0.0) & (front < c.stop_distance)
        if start.any():
            rows = np.flatnonzero(start)
            pairs = self.draw(rows)
            self.turning[rows] = -side[rows]
            self._extra[rows] = np.abs(pairs[:, 0]) * c.random_turn
            self._turned[rows] = 0.0
            self._released[rows] = False

        span = max(c.slow_distance - c.stop_distance, 1e-12)
        v = c.speed * np.clip((front - c.stop_distance) / span, 0.0, 1.0)
        avoid = np.clip(1.0 - nearest / c.avoid_distance, 0.0, 1.0) if c.avoid_distance > 0.0 \
            else np.zeros(n)
        omega = -side * c.turn_rate * avoid
        blocked = self.turning != 0.0
        v = np.where(blocked, 0.0, v)
        omega = np.where(blocked, self.turning * c.turn_rate, omega)
        return np.where(on, v, 0.0), np.where(on, omega, 0.0)
