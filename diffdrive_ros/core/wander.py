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
``sign`` of its first random draw. The draws are counter-based (:mod:`.noise`, SplitMix64):
the k-th block of robot ``i`` draws ``normal_pair(noise_key(seed_i), k)``, so a robot seeded
alike turns alike whether it is driven alone or in a fleet, in any process.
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
