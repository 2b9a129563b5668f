"""
The world the simulators drive in: a map, disc bodies stopping at contact, scans, map -> odom.

Numpy only, vectorised over robots. One :class:`World` serves N robots (``base_node`` is the
case N = 1, ``fleet_node`` and fleet replay the general one); the simulators call it from their
step (``BaseSimulator(config, world=...)``, ``FleetSimulator(..., world=...)``), and the nodes and
replay call it for scans and ``initialpose``:

- **Collisions** (:meth:`World.move`): every robot is a disc of ``footprint_radius``;
  :func:`.contact.move_discs` keeps as much of each proposed step as leaves every body clear of
  the occupied cells and of the other robots (it stops at contact, backed off by 1 um, and lets a
  robot turn in place and back out). Contacts are counted per robot.
- **What the wheels do in contact: the forward part stalls** (:func:`stall`). Contact cuts a
  step's translation to the fraction ``s`` of its length and never its turn, so the wheels,
  and so the encoders, keep the tick's turn and ``s`` of its forward motion, as motors that
  stall against an obstacle (rather than wheels that spin on the floor). Odometry therefore
  follows the body; the body's twist is ``(s v, w)``, and the dynamic model's plant restarts
  with that twist. With no other realism the odometry stays within the chord-vs-arc
  difference of one tick (``L^2 kappa / 8``, below 0.25 mm) of the true pose.
- **Scans** (:meth:`World.scan`): one :func:`.raycast.cast` call for every robot's sensor (the
  ``mount`` on ``base_link``), against the map and the other robots' discs, with the REP 117
  out-of-range values (``use_inf: false``: ``range_max - 0.1`` for no return, as
  nav2_loopback_sim) and seeded Gaussian range noise per robot. Noise is added to returns only,
  which stay in ``[range_min, range_max]`` (a return never becomes a "no return" by noise).
- **map -> odom** (:attr:`World.map_to_odom`, :meth:`World.teleport`): REP 105. ``odom`` starts
  where ``map`` is: map -> odom is the identity until the first ``initialpose``, and the
  ``initial_pose`` parameters are poses in ``map`` and odometry starts there too. An
  ``initialpose`` moves the true body (the simulators' :meth:`place`), odometry stays continuous
  and map -> odom absorbs the jump: ``map_to_odom = new_pose (+) odom_pose^-1`` (as AMCL or
  nav2_loopback_sim set it). A pose that overlaps the map or another robot (saying which), is
  off the map or beyond :data:`.limits.POSE_BOUND` (:func:`pose_problem`) is refused.
- **Where robots start** with a map and no poses given (:meth:`World.place`,
  :func:`free_places`): where they stand without a map if clear, else in free space.

Unknown cells (-1) neither block nor return a beam unless the grid was built with
``unknown_occupied`` (a property of :class:`.grid.Grid`).
"""

from dataclasses import dataclass
import math
import re
from typing import List, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from . import raycast
from .contact import edge_mask, Motion, move_discs, StandingDiscs, TOLERANCE
from .geometry import mount_pose, wrap_angle
from .grid import clearance, FIELD_CAP, free_field, Grid, square_distance
from .limits import POSE_BOUND
from .noise import noise_keys, normal_pairs
from .stamps import check_rate, StaggeredSchedule

#: Offset added to a robot's seed for its scan noise stream, outside the ``seed`` parameter's
#: range (0 .. 2**31 - 1), so a scan stream never equals any robot's encoder stream.
SCAN_STREAM = 2 ** 31
#: nav2_loopback_sim's value for no return with ``use_inf: false``: ``range_max - 0.1``.
NO_INF_MARGIN = 0.1
#: Gaps (robots checked x robots) up to which :meth:`World._overlaps` takes rows of gaps, not
#: the broad phase (an ``initialpose``: one robot's row; 0.5 MiB at most).
ROW_GAPS = 1 << 16
#: How many refused start poses :meth:`World.start_refusal` looks for before it stops: the
#: first is named, the others counted (``and at least 9 more``).
START_LIMIT = 10


def pose_problem(pose: ArrayLike, grid: Optional[Grid] = None) -> Optional[str]:
    """
    Say why a pose cannot be a body's pose, or return None.

    A pose is 3 finite numbers, with ``|x|`` and ``|y|`` at most :data:`POSE_BOUND`; with a map,
    its position lies on the map (its cells' extent: unknown cells included, not beyond them).

    :param pose: ``[x, y, yaw]`` in ``map``.
    :param grid: the map, or None.
    :returns: one line, or None if the pose is acceptable.
    """
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.size != 3 or not np.all(np.isfinite(p)):
        return f'pose {p.tolist()!r} is not 3 finite numbers [x, y, yaw]'
    x, y, yaw = p.tolist()
    if max(abs(x), abs(y)) > POSE_BOUND:
        return (f'pose [{x:g}, {y:g}, {yaw:g}] is beyond the bound of {POSE_BOUND:g} m on '
                '|x| and |y|')
    if grid is not None:
        u, w = grid.to_cells([x, y]).tolist()
        if not (0.0 <= u <= grid.width and 0.0 <= w <= grid.height):
            ox, oy, _ = grid.origin
            return (f'pose [{x:g}, {y:g}, {yaw:g}] is outside the map ({grid.width} x '
                    f'{grid.height} cells of {grid.resolution:g} m from [{ox:g}, {oy:g}])')
    return None


def _lattice_places(grid: Grid, clear: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    p: float) -> np.ndarray:
    """Return the points of the lattice of pitch ``p`` (anchored at 0, 0) on ``clear`` cells."""
    i = np.arange(math.ceil(lo[0] / p), math.floor(hi[0] / p) + 1)
    j = np.arange(math.ceil(lo[1] / p), math.floor(hi[1] / p) + 1)
    jj, ii = np.meshgrid(j, i, indexing='ij')
    xy = np.stack([ii.ravel() * p, jj.ravel() * p], axis=-1)
    c = np.floor(grid.to_cells(xy)).astype(np.int64)
    inside = (c[:, 0] >= 0) & (c[:, 0] < grid.width) & (c[:, 1] >= 0) & (c[:, 1] < grid.height)
    ok = np.zeros(len(xy), dtype=bool)
    ok[inside] = clear[c[inside, 1], c[inside, 0]]
    return xy[ok]


def free_places(grid: Grid, radius: float, count: int, pitch: float,
                min_pitch: Optional[float] = None) -> Tuple[np.ndarray, float]:
    """
    Place ``count`` robots in free space on a map: deterministic, vectorised, numpy only.

    The places are the points of a square lattice of ``pitch`` in the ``map`` frame, anchored
    at its origin ``(0, 0)``, on a known free cell (not unknown, below the occupied threshold)
    whose distance to every blocked cell (occupied, unknown, or off the map) is at least
    ``2 * radius``: the body is clear of the walls by its radius. That distance is the free
    field of the blocked cells (:func:`.grid.free_field`, a lower bound in whole cells, so a
    place is never closer). Of the places, the ``count`` nearest ``(0, 0)`` are taken (ties by
    y, then x); they are ``pitch`` apart at least, and the pitch is more than ``2 * radius``
    plus a cell, so the bodies are clear of each other. If the lattice has fewer places than
    robots, the pitch shrinks by 10 % at a time, down to ``min_pitch``; if that is still too
    few, the same again with the bodies clear of the walls by one cell instead of their radius
    (1000 robots of 0.27 m fill the 31 x 21 m warehouse map so). Every robot faces +x (yaw 0).

    :param grid: the map.
    :param radius: the bodies' radius, m, >= 0.
    :param count: the number of robots, >= 1.
    :param pitch: the lattice pitch to try first, m.
    :param min_pitch: the smallest pitch to try, m (default ``pitch``); for several robots
        at least ``2 * radius`` plus one cell is used.
    :returns: ``(poses, pitch)``: ``(count, 3)`` poses, and the pitch they stand on.
    :raises ValueError: if even the smallest pitch has fewer places than robots (the message
        says how many there are).
    """
    radius = float(radius)
    # robots a pitch apart are clear of each other; one robot needs no more than the pitch asked
    floor = 2.0 * radius + grid.resolution if count > 1 else grid.resolution
    low = max(floor, float(pitch if min_pitch is None else min_pitch))
    blocked = np.pad(grid.occupied | (grid.values < 0), 1, constant_values=True)
    field = free_field(blocked)[1:-1, 1:-1]
    # the map's extent in map coordinates (its four corners), for the lattice's bounds
    corners = grid.to_map(np.array([[0.0, 0.0], [grid.width, 0.0], [0.0, grid.height],
                                    [grid.width, grid.height]]))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    gaps = [gap for gap in sorted({radius, min(radius, grid.resolution)}, reverse=True)
            if (radius + gap) / grid.resolution <= FIELD_CAP]  # the field measures so far
    if not gaps:
        raise ValueError(f'a radius of {radius:g} m is beyond what placement measures on '
                         f'this map ({FIELD_CAP * grid.resolution - grid.resolution:g} m)')
    for gap in gaps:
        need = (radius + gap) / grid.resolution
        clear = field >= max(need, 1.0)  # a known free cell, even for a point (radius 0)
        p = max(float(pitch), low)
        while True:
            found = _lattice_places(grid, clear, lo, hi, p)
            if len(found) >= count or p <= low:
                break
            p = max(low, p * 0.9)
        if len(found) >= count:
            break
    if len(found) < count and count == 1:
        raise ValueError(f'no free place for a body of radius {radius:g} m clear of the walls '
                         '(known free cells only)')
    if len(found) < count:
        raise ValueError(f'only {len(found)} free places for {count} robots of radius '
                         f'{radius:g} m ({p:g} m apart, each clear of the walls)')
    key = np.round(np.hypot(found[:, 0], found[:, 1]) / p, 9)
    order = np.lexsort((found[:, 0], found[:, 1], key))[:count]
    poses = np.zeros((count, 3))
    poses[:, :2] = found[order]
    return poses, p


def scan_turns(names: Sequence[str], fleet: Optional[Sequence[str]] = None) -> List[int]:
    """
    Return each robot's turn in the staggered scans: the rank of its name in natural order.

    Digits compare as numbers (``robot2`` before ``robot10``), then the names themselves, so
    a fleet listed ``robot1 .. robot10`` keeps its list's order, and a list in any other order
    (a glob replay finds the topics sorted: ``robot1, robot10, robot2``) gives each named robot
    the same turn: live and replay scan it at the same ticks. A replay of part of a fleet
    ranks its robots among the whole ``fleet`` (and spreads the phases over
    ``len(fleet)`` slots: :class:`World`'s ``slots``), so each keeps its live turn.

    :param names: the robots' names (unique; ``''``: the one robot of ``base_node``).
    :param fleet: the whole fleet's names, ``names`` among them (None: ``names``).
    :returns: ``turns[i]``, distinct integers in ``0 .. len(fleet) - 1`` (a permutation of
        ``0 .. N-1`` without ``fleet``).
    :raises ValueError: if a name is not in ``fleet``.
    """
    def key(name: str) -> Tuple[List[Tuple[str, int, str]], str]:
        # a number compares by its length without leading zeros, then its digits (no int():
        # a name of 5000 digits is no ValueError)
        return [(text, len(digits.lstrip('0')), digits.lstrip('0'))
                for text, digits in re.findall(r'(\D*)(\d*)', name)], name
    whole = list(names) if fleet is None else list(fleet)
    rank = {name: turn for turn, name in enumerate(sorted(whole, key=key))}
    missing = [name for name in names if name not in rank]
    if missing:
        raise ValueError(f'robot {missing[0]!r} is not in the fleet')
    return [rank[name] for name in names]


def _depth(grid: Grid, xy: np.ndarray, reach: int = 8) -> np.ndarray:
    """
    Return how deep each point lies in the occupied cells: its distance to the nearest free one.

    0 for a point in a free cell or on its edge; a point inside the occupied cells gets its
    distance (m) to the nearest cell that is not occupied (outside the grid is free), at least
    ``reach`` cells where none is nearer. A point in a wall is inside it, whatever the radius.

    :param grid: the map.
    :param xy: ``(N, 2)`` points in ``map`` (m).
    :param reach: how many cells around each point to look at.
    """
    c = np.atleast_2d(grid.to_cells(xy))
    k = np.arange(-reach, reach + 1)
    ii = np.floor(c[:, 0]).astype(np.int64)[:, None, None] + k[None, None, :]
    jj = np.floor(c[:, 1]).astype(np.int64)[:, None, None] + k[None, :, None]
    free = ~grid.occupied_at_cells(ii, jj)
    d = square_distance(c[:, 0, None, None], c[:, 1, None, None], ii, jj)
    d = np.where(free, d, np.inf).reshape(len(c), -1).min(axis=1)
    return np.minimum(d, reach) * grid.resolution


def compose(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """
    Compose planar poses ``a (+) b`` (b expressed in a's frame), elementwise over rows.

    :param a: ``(..., 3)`` poses ``[x, y, theta]``.
    :param b: ``(..., 3)`` poses.
    :returns: ``(..., 3)`` the pose of b in the frame a is expressed in (theta wrapped).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1],
                     a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def invert(a: ArrayLike) -> np.ndarray:
    """
    Return the inverse of planar poses: composed with the pose, it gives the identity.

    :param a: ``(..., 3)`` poses.
    :returns: ``(..., 3)`` inverses.
    """
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1],
                     wrap_angle(-a[..., 2])], axis=-1)


def stall(share: ArrayLike, keep: Tuple[float, float], geometry, rate_l: ArrayLike,
          rate_r: ArrayLike, turned_l: ArrayLike, turned_r: ArrayLike, true_v: ArrayLike,
          true_w: ArrayLike) -> tuple:
    """
    Return a tick's wheel motion when contact keeps the share ``s`` of its translation.

    Each wheel's rim motion (rate x (1 - slip) x true radius, eq. 1.5) is the body's forward
    motion plus or minus its turn: the forward part shrinks to ``s`` of itself, the turn stays.
    One formula for the base (floats) and the fleet (arrays).

    :param share: the fraction of the step taken, ``s`` in ``[0, 1]``.
    :param keep: ``(1 - left slip, 1 - right slip)``.
    :param geometry: the true geometry (its effective radii).
    :returns: ``(rate_l, rate_r, turned_l, turned_r, true_v, true_w)`` of the tick, stalled.
    """
    rim_l = keep[0] * geometry.left_radius
    rim_r = keep[1] * geometry.right_radius
    lost = 1.0 - share
    rate = 0.5 * (rate_l * rim_l + rate_r * rim_r) * lost
    turn = 0.5 * (turned_l * rim_l + turned_r * rim_r) * lost
    return (rate_l - rate / rim_l, rate_r - rate / rim_r, turned_l - turn / rim_l,
            turned_r - turn / rim_r, true_v * share, true_w)


@dataclass(frozen=True)
class ScanConfig:
    """
    A planar laser as ``sensor_msgs/LaserScan`` describes it (the ``scan.`` parameters).

    :param angle_min: first beam on the sensor frame (rad).
    :param angle_max: last beam at most (rad), >= ``angle_min``.
    :param angle_increment: between beams (rad), > 0.
    :param range_min: nearest valid return (m), >= 0.
    :param range_max: farthest valid return (m), > ``range_min``.
    :param rate: scans per second (Hz), at least :data:`.stamps.MIN_RATE_HZ`.
    :param mount: the sensor's pose ``[x, y, yaw]`` on ``base_link``.
    :param noise_stddev: Gaussian range noise (m), >= 0 (0: exact ranges).
    :param use_inf: REP 117's ``+inf`` for no return; False: ``range_max - 0.1``.
    :param stagger: each robot scans at its own phase of the period (a share of the fleet per
        tick); False: every robot at the same ticks, robot 0's (a fleet observed at once, as
        :class:`diffdrive_ros.learn.fleet.DiffDriveFleet` steps every agent together).
    :raises ValueError: naming the field that is out of range.
    """

    angle_min: float = -math.pi
    angle_max: float = math.pi - math.pi / 180.0
    angle_increment: float = math.pi / 180.0
    range_min: float = 0.05
    range_max: float = 12.0
    rate: float = 10.0
    mount: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_stddev: float = 0.0
    use_inf: bool = True
    stagger: bool = True

    def __post_init__(self) -> None:
        """Check the fields (the beam angles via :func:`.raycast.beam_angles`)."""
        raycast.beam_angles(self.angle_min, self.angle_max, self.angle_increment)
        if not (0.0 <= self.range_min < self.range_max < math.inf):
            raise ValueError(f'range_min ({self.range_min!r}) and range_max '
                             f'({self.range_max!r}) must satisfy 0 <= range_min < range_max')
        check_rate(self.rate)
        object.__setattr__(self, 'mount', mount_pose(self.mount))
        if not (0.0 <= self.noise_stddev < math.inf):
            raise ValueError(f'noise_stddev = {self.noise_stddev!r} is invalid: must be '
                             'finite and >= 0')

    @property
    def angles(self) -> np.ndarray:
        """Return the ``(B,)`` beam angles, by :func:`.raycast.beam_angles`."""
        return raycast.beam_angles(self.angle_min, self.angle_max, self.angle_increment)

    @property
    def no_return(self) -> float:
        """Return the range written for no return (``+inf``, or ``range_max - 0.1``)."""
        return math.inf if self.use_inf else self.range_max - NO_INF_MARGIN


class World:
    """
    The map and the bodies of N robots: contacts, scans and map -> odom (see the module).

    :param grid: the occupancy grid, or ``None`` (robots still collide with each other and see
        each other; a map can come later with :meth:`set_grid`).
    :param radius: ``footprint_radius`` (m), one for all or ``(N,)``, >= 0.
    :param count: N, the number of robots.
    :param scan: the laser every robot carries, or ``None`` for no scans.
    :param seeds: the N robots' noise seeds (the ``seed`` of each base, as the encoder noise);
        scan noise draws from a stream of its own per robot.
    :param tick_rate: the rate of the ticks that ask :meth:`scans_due` (``publish_rate``),
        Hz, for the scan schedule's restarts (:class:`.stamps.StaggeredSchedule`); None:
        unknown.
    :param turns: each robot's turn in the scan schedule (:func:`scan_turns` of the names:
        the nodes and replay pass it, so the turns do not follow the list's order); None:
        the index.
    :param slots: the number of turns the scan phases are spread over: the live fleet's
        size, for a replay of part of it (:func:`scan_turns` with ``fleet``); None: N.
    :param each_other: whether the robots meet: collide with and see each other (the nodes);
        False: each body is alone in the map, as N separate worlds sharing one map (the
        learning environments' vector of sub-environments, :mod:`diffdrive_ros.learn`).
    :raises ValueError: on a negative or non-finite radius or a seed count that is not N.
    """

    def __init__(self, grid: Optional[Grid], radius: ArrayLike, count: int = 1,
                 scan: Optional[ScanConfig] = None, seeds: Optional[Sequence[int]] = None,
                 tick_rate: Optional[float] = None, turns: Optional[Sequence[int]] = None,
                 *, each_other: bool = True, slots: Optional[int] = None) -> None:
        """Build the world with no contact yet and map -> odom the identity."""
        self.count = int(count)
        #: Whether the robots collide with and see each other.
        self.each_other = bool(each_other)
        r = np.broadcast_to(np.asarray(radius, dtype=float), (self.count,)).copy()
        if not np.all(np.isfinite(r) & (r >= 0.0)):
            raise ValueError(f'footprint_radius = {radius!r} is invalid: must be >= 0')
        self.radius = r
        seeds = [0] * self.count if seeds is None else list(seeds)
        if len(seeds) != self.count:
            raise ValueError(f'{len(seeds)} seeds for {self.count} robots')
        self._scan_keys = noise_keys(np.asarray(seeds, dtype=np.int64) + SCAN_STREAM)
        self.scan_config = scan
        self._angles = scan.angles if scan is not None else np.zeros(0)
        self.grid: Optional[Grid] = None
        self._table: Optional[np.ndarray] = None
        #: ``(N, 3)`` the start poses :meth:`place` chose in free space (None: poses given).
        self.start_poses: Optional[np.ndarray] = None
        #: The lattice pitch of those places (m).
        self.start_pitch = 0.0
        self.set_grid(grid)
        #: ``(N, 3)`` map -> odom of each robot (identity until a :meth:`teleport`).
        self.map_to_odom = np.zeros((self.count, 3))
        #: ``(N,)`` contacts per robot: ticks where a stop began (touching again after a free
        #: tick counts again; pressing on for many ticks counts once).
        self.contacts = np.zeros(self.count, dtype=np.int64)
        #: ``(N,)`` ticks per robot whose step was cut short by a contact.
        self.contact_ticks = np.zeros(self.count, dtype=np.int64)
        #: ``(N,)`` whether each robot's last step ended in contact.
        self.touching = np.zeros(self.count, dtype=bool)
        self._scans = np.zeros(self.count, dtype=np.uint64)
        tick_ns = None if tick_rate is None else int(round(1e9 / tick_rate))
        together = scan is not None and not scan.stagger
        self._schedule = None if scan is None else StaggeredSchedule(
            scan.rate, 1, tick_ns) if together else StaggeredSchedule(
            scan.rate, self.count, tick_ns, turns, slots)
        self._together = together

    def place(self, poses: ArrayLike, pitch: float,
              min_pitch: Optional[float] = None) -> np.ndarray:
        """
        Return start poses for robots whose poses were not given: ``poses``, or free places.

        The one placement of ``base_node`` (N = 1), ``fleet_node`` and replay, when a map is
        given and start poses are not. The layout the robots have without a map (``poses``:
        ``(0, 0, 0)``, the fleet's grid) is kept if every body is clear there; otherwise the
        robots stand on :func:`free_places`, kept in :attr:`start_poses`.

        :param poses: ``(N, 3)`` the layout without a map.
        :param pitch: the lattice pitch to try first (``layout_spacing``), m.
        :param min_pitch: the smallest pitch to fall back to, m.
        :returns: the ``(N, 3)`` poses.
        :raises ValueError: if the map has no room for the robots.
        """
        p = np.atleast_2d(np.asarray(poses, dtype=float))
        if self.grid is None or not self.start_problems(p, limit=1):
            return p
        self.start_poses, self.start_pitch = free_places(
            self.grid, float(self.radius.max(initial=0.0)), self.count, pitch, min_pitch)
        return self.start_poses

    def placement_line(self, names: Sequence[str]) -> str:
        """
        Say in one line where :meth:`place` put the robots (the nodes log it, replay notes it).

        :param names: the robots' names (``''``: the one robot of ``base_node``).
        """
        p = self.start_poses
        if p is None:
            return ''

        def at(i: int) -> str:
            return f'[{p[i, 0]:g}, {p[i, 1]:g}, {p[i, 2]:g}]'
        if self.count == 1:
            who = f'{names[0]} ' if names and names[0] else ''
            return f'no start pose given: {who}placed in free space at {at(0)}, the free place ' \
                'nearest (0, 0), clear of the walls'
        return (f'no start poses given: {self.count} robots placed in free space, '
                f'{self.start_pitch:g} m apart, nearest (0, 0) first: {names[0]} at {at(0)} .. '
                f'{names[-1]} at {at(self.count - 1)}')

    def scans_due(self, now_ns: int) -> np.ndarray:
        """
        Return the robots whose scan is due at tick ``now_ns``: the one schedule of all callers.

        The scans are staggered (:class:`.stamps.StaggeredSchedule`): robot i scans at its own
        phase, ``turn / N`` of the period, on a grid anchored on the clock (the times
        ``phase + m / rate``), at the first tick at or after each of its scan times, so a tick
        scans a share of the fleet, at most ``ceil(N / k)`` robots for ``k`` ticks per period
        (``base_node``, N = 1: the first tick at or after each multiple of ``1 / rate``). A
        late tick catches up at most two ticks (each robot at most once); a clock that jumps
        back starts again at the tick. With ``scan.stagger`` false every robot is due at
        robot 0's ticks.

        :param now_ns: the tick time, ns.
        :returns: ``(M,)`` sorted robot indices to pass to :meth:`scan` (empty: none, or no
            scan configured).
        """
        if self._schedule is None:
            return np.zeros(0, dtype=np.int64)
        if self._together:  # scan.stagger false: robot 0's schedule for every robot
            due = self._schedule.due(now_ns)
            return np.arange(self.count if due.size else 0, dtype=np.int64)
        return self._schedule.due(now_ns)

    def set_grid(self, grid: Optional[Grid]) -> None:
        """
        Use a new map (a ``map`` topic's latest good message); the ray-casting table is rebuilt.

        :param grid: the grid, or ``None``.
        """
        self.grid = grid
        self._table = raycast.step_table(grid) if grid is not None else None
        self._edges = edge_mask(grid.occupied) if grid is not None else None

    @property
    def beam_angles(self) -> np.ndarray:
        """Return the ``(B,)`` beam angles of the scan (empty with no scan)."""
        return self._angles

    def move(self, start: ArrayLike, end: ArrayLike) -> Motion:
        """
        Move every robot from ``start`` towards ``end`` as far as it stays clear; count contacts.

        This is the collision hook of the simulators' step: ``end`` is what the integrator
        proposes for the true bodies.

        :param start: ``(N, 3)`` true poses before the step.
        :param end: ``(N, 3)`` proposed true poses.
        :returns: the :class:`.contact.Motion` taken (poses, fraction ``s`` and contact mask).
        """
        motion = move_discs(self.grid, start, end, self.radius, each_other=self.each_other,
                            edges=self._edges)
        hit = motion.contact
        self.contacts += hit & ~self.touching
        self.contact_ticks += hit
        self.touching = hit
        return motion

    def clearances(self, poses: ArrayLike, robots: Optional[ArrayLike] = None) -> np.ndarray:
        """
        Exact clearance of the given robots' bodies: to the map and to the other robots.

        :param poses: ``(N, 3)`` true poses of every robot.
        :param robots: which robots to measure (indices); all by default.
        :returns: ``(M,)`` clearances (m), negative where a body overlaps (``+inf``: nothing
            within 1 m of the map and no other robot).
        """
        p = np.atleast_2d(np.asarray(poses, dtype=float))
        sel = np.arange(self.count) if robots is None else np.asarray(robots, dtype=np.int64)
        out = np.full(sel.size, np.inf)
        if self.grid is not None:
            out = clearance(self.grid, p[sel, :2], self.radius[sel])
        if self.count > 1 and self.each_other:
            gap = np.hypot(p[sel, 0, None] - p[None, :, 0], p[sel, 1, None] - p[None, :, 1])
            gap = gap - self.radius[sel, None] - self.radius[None, :]
            gap[np.arange(sel.size), sel] = np.inf
            out = np.minimum(out, gap.min(axis=1))
        return out

    def _overlaps(self, p: np.ndarray, sel: np.ndarray,
                  discs: Optional[StandingDiscs] = None) -> Tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """
        Return the map clearance, the nearest other robot and the gap to it, per robot.

        Exact for every body that overlaps something (what :meth:`_refusal` reports); a body
        clear of the map by more than a cell gets ``+inf``, and one clear of every robot by
        more than :data:`.contact.TOLERANCE` gets ``(-1, +inf)``. The robots come from the
        broad phase (:class:`.contact.StandingDiscs`, ``discs`` if given: the fleet hashed
        once), not from all pairs, in chunks of bounded memory: a new map for 3000 robots took
        2 s and 200 MiB, and 3000 at one point 584 MiB; a few robots (up to :data:`ROW_GAPS`
        gaps: an ``initialpose``) take their rows of gaps instead, the same pairs, 6x faster
        than hashing the fleet for one robot. Points (every radius 0) overlap nothing: no
        robot is looked at.
        """
        wall = np.full(sel.size, np.inf)
        if self.grid is not None and sel.size:
            wall = clearance(self.grid, p[sel, :2], self.radius[sel], self.grid.resolution)
            # a centre inside an occupied cell is in the obstacle by the radius plus its
            # distance to free space (clearance says only -radius: 0 for a point)
            depth = _depth(self.grid, p[sel, :2])
            wall = np.where(depth > 0, np.minimum(wall, -self.radius[sel] - depth), wall)
        nearest = np.full(sel.size, -1, dtype=np.int64)
        gap = np.full(sel.size, np.inf)
        # points (every radius 0) never overlap: no pairs, as in move_discs (else a crowd of
        # them at one place is every pair of one hash cell)
        meet = self.count > 1 and sel.size and self.each_other and float(self.radius.max()) > 0
        if meet and discs is None and sel.size * self.count <= ROW_GAPS:
            # a few robots (an initialpose): their rows of gaps, O(N), not a hash of all
            xy = p[:, :2]
            dist = np.hypot(xy[sel, 0, None] - xy[None, :, 0], xy[sel, 1, None] - xy[None, :, 1])
            d = dist - self.radius[sel, None] - self.radius[None, :]
            # the pairs near_pairs would list (nearer than the radii and TOLERANCE), self aside
            near = dist < self.radius[sel, None] + self.radius[None, :] + TOLERANCE
            near[np.arange(sel.size), sel] = False
            d = np.where(near, d, np.inf)
            nearest = d.argmin(axis=1)  # the smallest gap, the lowest index on a tie
            gap = d[np.arange(sel.size), nearest]
            nearest = np.where(np.isfinite(gap), nearest, -1)
        elif meet:
            if discs is None:
                discs = StandingDiscs(p[:, :2], self.radius)
            nearest, gap = discs.nearest(sel)
        return wall, nearest, gap

    def _refusal(self, robot: int, pose: np.ndarray, wall: float, other: int, gap: float,
                 names: Optional[Sequence[str]], tolerance: float) -> Optional[str]:
        """Say what a body at ``pose`` is inside of (the map, which robot), or None."""
        inside = []
        if wall < -tolerance:
            inside.append(f'an obstacle of the map (overlap {-wall:.3g} m)')
        if gap < -tolerance:
            who = names[other] if names is not None else f'robot {other}'
            inside.append(f'another robot, {who} (overlap {-gap:.3g} m)')
        if not inside:
            return None
        x, y, yaw = pose.tolist()
        return (f'pose [{x:g}, {y:g}, {yaw:g}] puts the body (radius {self.radius[robot]:g} m) '
                f'inside ' + ' and '.join(inside))

    def start_problems(self, poses: ArrayLike, names: Optional[Sequence[str]] = None,
                       tolerance: float = 1e-9, limit: Optional[int] = None) -> List[str]:
        """
        Say which start poses are refused, one line each, and why.

        A pose off the map or beyond :data:`POSE_BOUND` (:func:`pose_problem`), or one that puts
        the body inside an obstacle of the map or another robot (named), is refused. The robots
        are checked in blocks in their order, so with ``limit`` the check stops at the block
        where ``limit`` refusals are found: 3000 robots at one point cost a few blocks, not
        every pair (the memory is bounded either way, :class:`.contact.StandingDiscs`).

        :param poses: ``(N, 3)`` start poses (the ``initial_pose`` parameters).
        :param names: robot names for the messages (default: ``robot 0``, ``robot 1``...).
        :param tolerance: overlap accepted (m).
        :param limit: the most lines returned (the first robots refused, in order), at least
            1; None: all.
        :returns: the problems, empty if every body is clear.
        :raises ValueError: if ``limit`` is below 1: an empty list says every body is clear,
            so no limit may ask for none (the callers pass 1, :data:`START_LIMIT` or None).
        """
        if limit is not None and int(limit) < 1:
            raise ValueError(f'limit = {limit!r} is invalid: must be >= 1 (or None: every '
                             'refusal)')
        p = np.array(np.atleast_2d(np.asarray(poses, dtype=float)))
        lines: List[Optional[str]] = [pose_problem(pose, self.grid) for pose in p]
        bad = np.array([line is not None for line in lines], dtype=bool)
        if bad.any():  # far apart and off the map, so the others' overlaps stay exact
            far = 2.0 * POSE_BOUND + np.arange(int(bad.sum())) * (2.0 * self.radius.max() + 1.0)
            p[bad] = np.stack([far, np.zeros_like(far), np.zeros_like(far)], axis=-1)
        good = np.flatnonzero(~bad)
        wanted = len(lines) if limit is None else int(limit)
        discs = StandingDiscs(p[:, :2], self.radius) if (
            self.count > 1 and self.each_other and float(self.radius.max()) > 0
            and good.size * self.count > ROW_GAPS) else None
        size, done = 64, 0
        while done < good.size:  # blocks in robot order, growing: stop once enough are found
            block = good[done:done + size]
            wall, nearest, gap = self._overlaps(p, block, discs)
            for k, i in enumerate(block.tolist()):
                lines[i] = self._refusal(i, p[i], float(wall[k]), int(nearest[k]),
                                         float(gap[k]), names, tolerance)
            done += block.size
            size *= 4
            upto = int(block[-1]) + 1
            refused = sum(line is not None for line in lines[:upto])
            if refused >= wanted:
                lines = lines[:upto]
                break
        found = [f"{names[i] if names is not None else f'robot {i}'}: start {line}"
                 for i, line in enumerate(lines) if line is not None]
        return found[:wanted]

    def start_refusal(self, poses: ArrayLike, names: Optional[Sequence[str]] = None,
                      tolerance: float = 1e-9) -> Optional[str]:
        """
        Say in one line why the start poses are refused, or None: the nodes' and replay's check.

        The first robot refused (:meth:`start_problems`), and how many more were found before
        the check stopped at :data:`START_LIMIT`.

        :param poses: ``(N, 3)`` start poses.
        :param names: robot names for the message (default: ``robot 0``, ``robot 1``...).
        :param tolerance: overlap accepted (m).
        """
        problems = self.start_problems(poses, names, tolerance, START_LIMIT)
        if not problems:
            return None
        extra = len(problems) - 1
        if not extra:
            return problems[0]
        least = 'at least ' if len(problems) >= START_LIMIT else ''
        return f'{problems[0]} (and {least}{extra} more)'

    def teleport(self, robot: int, pose: ArrayLike, true_poses: ArrayLike,
                 odom_pose: ArrayLike, tolerance: float = 1e-9,
                 names: Optional[Sequence[str]] = None) -> Optional[str]:
        """
        Accept or refuse an ``initialpose`` for one robot; on accepting, update map -> odom.

        The caller then moves the true body with the simulator's ``place`` (odometry is left
        alone, so it stays continuous): ``map_to_odom[robot] = pose (+) odom_pose^-1``. A pose
        :func:`pose_problem` refuses (off the map, beyond :data:`POSE_BOUND`), or that puts the
        body inside an obstacle or another robot, is refused, saying which.

        :param robot: the robot's index.
        :param pose: the requested ``[x, y, yaw]`` in ``map``.
        :param true_poses: ``(N, 3)`` every robot's true pose now (for the overlap test).
        :param odom_pose: the robot's odometry pose now ``[x, y, yaw]``.
        :param tolerance: overlap accepted (m).
        :param names: the robots' names, to say which one is in the way (default ``robot i``).
        :returns: ``None`` if accepted, else one line saying why it is refused.
        """
        target = np.asarray(pose, dtype=float).reshape(-1)
        problem = pose_problem(target, self.grid)
        if problem is not None:
            return problem
        p = np.array(np.atleast_2d(np.asarray(true_poses, dtype=float)))
        p[robot] = target
        wall, nearest, gap = self._overlaps(p, np.array([robot]))
        problem = self._refusal(robot, target, float(wall[0]), int(nearest[0]), float(gap[0]),
                                names, tolerance)
        if problem is not None:
            return problem
        self.map_to_odom = self.map_to_odom.copy()
        self.map_to_odom[robot] = compose(target, invert(odom_pose))
        return None

    def scan(self, poses: ArrayLike, robots: Optional[ArrayLike] = None,
             method: str = 'march', *, advance: bool = True) -> np.ndarray:
        """
        Cast every listed robot's scan in one call, from the true poses; advance its noise.

        The sensor sits at :attr:`ScanConfig.mount` on each body; the other robots are discs of
        their ``footprint_radius`` (a sensor's own body is left out). Ranges are float64, exact
        to rounding before the float32 of the message; noise (``noise_stddev > 0``) is
        ``noise_stddev * N(0, 1)`` per beam from robot i's counter-based stream, draw numbers
        ``k * ceil(B / 2) + b`` for its k-th scan, so a replay draws the same.

        :param poses: ``(N, 3)`` true poses of every robot.
        :param robots: the robots to scan (indices); all by default.
        :param method: :data:`.raycast.METHODS`.
        :param advance: advance the listed robots' noise streams (count the scan); False: the
            world is only read, and the caller counts them with :meth:`advance_scans`
            (:class:`.scan_threads.ScanThreads` shares a :meth:`scan_plan` instead).
        :returns: ``(M, B)`` ranges (m), REP 117 out-of-range values.
        :raises ValueError: if the world has no scan.
        """
        job, sel = self.scan_plan(poses, robots, method)
        job.finish()
        return self.scan_ranges(job, sel, advance=advance)

    def scan_plan(self, poses: ArrayLike, robots: Optional[ArrayLike] = None,
                  method: str = 'march', *,
                  chunk: int = raycast.CHUNK) -> Tuple[raycast.CastPlan, np.ndarray]:
        """
        Prepare :meth:`scan`'s cast (:func:`.raycast.plan`), for one thread or several.

        :meth:`scan` is ``scan_plan``, :meth:`.raycast.CastPlan.finish`, :meth:`scan_ranges`;
        threads may call :meth:`.raycast.CastPlan.share` on the plan before the finish
        (:class:`.scan_threads.ScanThreads`). The world is only read until :meth:`scan_ranges`.

        :param poses: ``(N, 3)`` true poses of every robot.
        :param robots: the robots to scan (indices); all by default.
        :param method: :data:`.raycast.METHODS`.
        :param chunk: sensors per chunk a thread claims (:func:`.raycast.plan`).
        :returns: the plan, and the robots it casts (indices).
        :raises ValueError: if the world has no scan.
        """
        cfg = self.scan_config
        if cfg is None:
            raise ValueError('this world has no scan configured')
        p = np.atleast_2d(np.asarray(poses, dtype=float))
        sel = np.arange(self.count) if robots is None else np.asarray(robots, dtype=np.int64)
        sensors = raycast.sensor_poses(p[sel], cfg.mount)
        kwargs = {}
        if self.count > 1 and self.each_other:
            kwargs = {'centres': p[:, :2], 'radii': self.radius, 'own': sel}
        table = self._table if method == 'march' else None
        job = raycast.plan(self.grid, sensors, self._angles, cfg.range_max, cfg.range_min,
                           method=method, table=table, chunk=chunk, **kwargs)
        return job, sel

    def scan_ranges(self, job: raycast.CastPlan, robots: np.ndarray, *,
                    advance: bool = True) -> np.ndarray:
        """
        Return the ranges of a finished :meth:`scan_plan`: REP 117 values, noise, ``use_inf``.

        :param job: the plan, after :meth:`.raycast.CastPlan.finish`.
        :param robots: the robots it cast, as :meth:`scan_plan` returned them.
        :param advance: advance their noise streams (count the scan), as :meth:`scan` does.
        :returns: ``(M, B)`` ranges (m).
        """
        cfg = self.scan_config
        sel = robots
        ranges = job.ranges()
        if cfg.noise_stddev > 0.0:
            b = self._angles.size
            half = (b + 1) // 2
            draws = self._scans[sel, None] * np.uint64(half) + np.arange(half, dtype=np.uint64)
            pairs = normal_pairs(self._scan_keys[sel, None], draws)
            noise = pairs.reshape(sel.size, 2 * half)[:, :b]  # (0, 2 half) for no robot
            ret = (ranges >= cfg.range_min) & (ranges <= cfg.range_max)
            noisy = np.clip(ranges + cfg.noise_stddev * noise, cfg.range_min, cfg.range_max)
            ranges = np.where(ret, noisy, ranges)
        if not cfg.use_inf:
            ranges = np.where(ranges == np.inf, cfg.no_return, ranges)
        if advance:
            self.advance_scans(sel)
        return ranges

    def advance_scans(self, robots: ArrayLike) -> None:
        """
        Count a scan of each listed robot: its next scan draws the next noise (``k + 1``).

        :meth:`scan` and :meth:`scan_ranges` do it, unless told not to.

        :param robots: robot indices, each once.
        """
        self._scans = self._scans.copy()
        self._scans[np.asarray(robots, dtype=np.int64)] += np.uint64(1)

    def reseed(self, robots: ArrayLike, seeds: Sequence[int]) -> None:
        """
        Restart some robots' scan noise from new seeds (a new episode), their scan count zero.

        Robot i's k-th scan from then on draws what a world built with ``seeds`` draws for its
        k-th scan, whatever the robot did before.

        :param robots: robot indices.
        :param seeds: one seed per robot listed.
        """
        sel = np.asarray(robots, dtype=np.int64).reshape(-1)
        self._scan_keys = self._scan_keys.copy()
        self._scan_keys[sel] = noise_keys(np.asarray(seeds, dtype=np.int64).reshape(-1)
                                          + SCAN_STREAM)
        self._scans = self._scans.copy()
        self._scans[sel] = 0

    def reset_counts(self) -> None:
        """Zero the contact counts (the contacts of a new run)."""
        self.contacts = np.zeros(self.count, dtype=np.int64)
        self.contact_ticks = np.zeros(self.count, dtype=np.int64)
        self.touching = np.zeros(self.count, dtype=bool)
