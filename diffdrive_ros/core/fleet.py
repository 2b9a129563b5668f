"""
A fleet of N bases stepped as arrays: one :class:`FleetSimulator.step` per tick for all of them.

Robot i of a fleet is the base of :mod:`.base` with one shared :class:`.base.BaseConfig`, its own
start pose and its own noise seed: every tick runs steps 1-6 of :mod:`.base` with the array forms
of the same core functions, each called once on ``(N,)`` or ``(N, 3)`` arrays (the
``DiffSteer`` shape of robotics-toolbox: one state row per robot):

1. per-robot command ages against ``cmd_vel_timeout`` (commands held back by
   ``cmd_vel_delay`` in one :class:`.response.CommandDelay` for all robots);
2. :func:`.limits.limit` on v and omega, then :func:`.response.deadband_gain`;
3. :func:`.kinematics.inverse` (eq. 1.6) and 4. :func:`.kinematics.saturate`;
5. :func:`.kinematics.forward` (eq. 1.5) of the true geometry with slip and the integrator of
   :data:`.integrators.INTEGRATORS` (eq. 1.10, eq. 1.11 or the exact arc), or the dynamic
   model :class:`.dynamics.DynamicFleetPlant` (eqs. 2.13-2.14);
6. encoder noise from :func:`.noise.normal_pairs` (one counter-based stream per robot), then
   eq. 1.5 with the believed geometry and the integrator again for odometry.

No step loops over robots, so robot i equals a :class:`.base.BaseSimulator` given the same
commands to rounding (the tests hold them to 1e-12). Without a world the robots pass through
each other; with a :class:`.world.World` step 5 ends with its collision hook, as in
:class:`.base.BaseSimulator` (bodies stop at contact with the map and each other, wheels stall).
"""

from dataclasses import replace
import math
from typing import Any, Dict, List, Optional, Sequence
import zlib

import numpy as np
from numpy.typing import ArrayLike

from .base import BaseConfig, make_plant, simulate, StepOutput
from .dynamics import DynamicFleetPlant
from .integrators import INTEGRATORS
from .kinematics import forward, inverse, saturate
from .limits import commands_ok, limit
from .noise import noise_keys, normal_pairs
from .response import CommandDelay, deadband_gain
from .stamps import held_command_times
from .world import stall

_SEED_RANGE = 2 ** 31


def robot_seed(seed: int, name: str) -> int:
    """
    Return the noise seed of robot ``name`` in a fleet seeded with ``seed``.

    ``(seed + crc32(name)) mod 2**31``: independent per name, the same whichever process or
    host runs the robot, and within the ``seed`` parameter's range, so a ``base_node`` given
    this seed draws the same noise.

    :param seed: the fleet's ``seed`` parameter.
    :param name: the robot's name.
    """
    return (int(seed) + zlib.crc32(name.encode('utf-8'))) % _SEED_RANGE


def row_poses(count: int, spacing: float = 1.0) -> np.ndarray:
    """
    Return ``count`` start poses in a row along y, ``spacing`` apart: robot k at (0, k spacing).

    :param count: the number of robots.
    :param spacing: the distance between neighbours, m.
    :returns: ``(count, 3)`` poses ``[x, y, yaw]``.
    """
    poses = np.zeros((int(count), 3))
    poses[:, 1] = np.arange(int(count)) * float(spacing)
    return poses


def grid_poses(count: int, spacing: float = 1.0) -> np.ndarray:
    """
    Return ``count`` start poses on a square grid, ``spacing`` apart, every yaw 0.

    Rows of ``ceil(sqrt(count))`` robots along y, the rows stacked along +x: robot k at
    ``((k // cols) spacing, (k % cols) spacing)``. Up to two robots this is :func:`row_poses`.

    :param count: the number of robots.
    :param spacing: the distance between neighbours, m.
    :returns: ``(count, 3)`` poses ``[x, y, yaw]``.
    """
    count = int(count)
    cols = math.isqrt(count - 1) + 1 if count > 0 else 1  # ceil(sqrt(count)), exactly
    k = np.arange(count)
    poses = np.zeros((count, 3))
    poses[:, 0] = (k // cols) * float(spacing)
    poses[:, 1] = (k % cols) * float(spacing)
    return poses


class FleetSimulator:
    """
    N bases, one tick at a time, as arrays (see the module docstring).

    :param config: the configuration of every robot (its ``initial_pose`` and ``seed`` are
        replaced by ``initial_poses`` and ``seeds``).
    :param initial_poses: ``(N, 3)`` start poses ``[x, y, yaw]``.
    :param seeds: N noise seeds (e.g. :func:`robot_seed` of each name).
    :param world: the world of the N bodies, or ``None``: an empty plane, no collisions.
    :raises ValueError: on poses that are not ``(N, 3)`` finite numbers or a seed count that
        does not match.
    """

    def __init__(self, config: BaseConfig, initial_poses: ArrayLike,
                 seeds: Sequence[int], world: Any = None) -> None:
        """Build the fleet at its start poses, at rest, with no command."""
        poses = np.array(initial_poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or not np.all(np.isfinite(poses)):
            raise ValueError(f'initial_poses of shape {poses.shape} is invalid: must be N rows '
                             'of 3 finite numbers [x, y, yaw]')
        self._n = poses.shape[0]
        if len(seeds) != self._n:
            raise ValueError(f'{len(seeds)} seeds for {self._n} robots')
        self._initial = poses
        #: The :class:`.world.World` whose collision hook ends step 5 (``None``: none).
        self.world = world
        self._keys = noise_keys(np.asarray(seeds, dtype=np.int64))
        self._config = config
        self._plant: Optional[DynamicFleetPlant] = None
        self._live = np.zeros(self._n, dtype=bool)  # robots whose dynamic plant has run
        self._cmd_v = np.zeros(self._n)
        self._cmd_w = np.zeros(self._n)
        self._stamp = np.full(self._n, -math.inf)
        self._given = np.zeros(self._n, dtype=bool)  # a command given since the last tick
        self._last_now: Optional[float] = None  # the last tick's time (a backwards jump)
        self._delayed = CommandDelay()  # commands waiting for their time + cmd_vel_delay
        self._pose = poses.copy()
        self._true_pose = poses.copy()
        self._angles = np.zeros((self._n, 2))
        self._noise = np.zeros((self._n, 2))
        self._draws = np.zeros(self._n, dtype=np.uint64)
        self._v_cmd = np.zeros(self._n)
        self._w_cmd = np.zeros(self._n)
        self._twists = np.zeros((4, self._n))  # v, omega, true_v, true_omega
        self._speeds = np.zeros((self._n, 2))
        self._efforts = np.zeros((self._n, 2))
        #: Per robot, the ticks whose state became non-finite and were undone (back to the
        #: last finite pose, at rest), as :attr:`.base.BaseSimulator.recoveries` counts them.
        self.recoveries = np.zeros(self._n, dtype=np.int64)

    @property
    def size(self) -> int:
        """Return the number of robots N."""
        return self._n

    @property
    def config(self) -> BaseConfig:
        """Return the configuration every robot shares."""
        return self._config

    @property
    def initial_poses(self) -> np.ndarray:
        """Return a copy of the ``(N, 3)`` start poses."""
        return self._initial.copy()

    def reconfigure(self, config: BaseConfig) -> None:
        """
        Apply new parameters to every robot and keep the state (:meth:`BaseSimulator.reconfigure`).

        :param config: the new configuration.
        """
        self._config = config
        if self._plant is not None:
            self._plant = None
            if config.model == 'dynamic':
                self._make_plant().reset(self._live, self._twists[2][self._live],
                                         self._twists[3][self._live])
        if config.model != 'dynamic':
            self._live[:] = False

    def reset(self, robots: Any = None, poses: Optional[ArrayLike] = None) -> None:
        """
        Do :meth:`BaseSimulator.reset` for some robots (all by default); their commands stay.

        :param robots: indices or a boolean mask; None for every robot.
        :param poses: ``(M, 3)`` poses for them; their ``initial_poses`` by default.
        :raises ValueError: if a pose is not finite.
        """
        sel = np.arange(self._n) if robots is None else np.asarray(robots)
        start = self._initial[sel] if poses is None else np.asarray(poses, dtype=float)
        if not np.all(np.isfinite(start)):
            raise ValueError(f'poses {start.tolist()!r} are invalid: must be finite')
        # fresh arrays: outputs handed out earlier never change under the caller
        self._pose = self._pose.copy()
        self._true_pose = self._true_pose.copy()
        self._pose[sel] = start
        self._true_pose[sel] = start
        for name in ('_angles', '_noise', '_draws', '_v_cmd', '_w_cmd', '_speeds', '_efforts'):
            value = getattr(self, name).copy()
            value[sel] = 0
            setattr(self, name, value)
        self._twists = self._twists.copy()
        self._twists[:, sel] = 0.0
        self._live = self._live.copy()
        self._live[sel] = False

    def forget_commands(self, robots: ArrayLike) -> None:
        """
        Drop some robots' commands, held and waiting (``cmd_vel_delay``): as if never given.

        A new episode of a learning environment begins with no command of the last one (which
        :meth:`reset` keeps, as the node does): the robot rests until its first new command
        takes effect, as a fleet just built.

        :param robots: robot indices.
        """
        sel = np.asarray(robots, dtype=np.int64).reshape(-1)
        self._delayed.forget(sel)
        self._cmd_v[sel] = 0.0
        self._cmd_w[sel] = 0.0
        self._stamp[sel] = -math.inf
        self._given[sel] = False

    def reseed(self, robots: ArrayLike, seeds: Sequence[int]) -> None:
        """
        Give some robots new encoder noise seeds and restart their streams (a new episode).

        After a :meth:`reset` of the same robots, robot i draws what a fleet built with these
        seeds draws from its start.

        :param robots: robot indices.
        :param seeds: one seed per robot listed.
        """
        sel = np.asarray(robots, dtype=np.int64).reshape(-1)
        self._keys = self._keys.copy()
        self._keys[sel] = noise_keys(np.asarray(seeds, dtype=np.int64).reshape(-1))
        self._draws = self._draws.copy()
        self._draws[sel] = 0

    def set_commands(self, robots: ArrayLike, v: ArrayLike, omega: ArrayLike,
                     stamps: ArrayLike) -> np.ndarray:
        """
        Take commands, in order, for the robots named by index (:meth:`BaseSimulator.set_command`).

        A command :func:`.limits.commands_ok` refuses (non-finite, or beyond
        :data:`.limits.COMMAND_BOUND`) or with a non-finite stamp changes nothing; of several
        for one robot the last good one is kept.

        :param robots: ``(M,)`` robot indices.
        :param v: ``(M,)`` linear velocities, m/s.
        :param omega: ``(M,)`` angular velocities, rad/s.
        :param stamps: ``(M,)`` times given, s (the timeout counts from here, or from
            ``stamp + cmd_vel_delay``, when the command takes effect).
        :returns: ``(M,)`` bool, True where the command was accepted.
        """
        idx = np.asarray(robots, dtype=np.int64).reshape(-1)
        v = np.asarray(v, dtype=float).reshape(-1)
        omega = np.asarray(omega, dtype=float).reshape(-1)
        stamps = np.broadcast_to(np.asarray(stamps, dtype=float), idx.shape)
        good = commands_ok(v, omega) & np.isfinite(stamps)
        taken = np.flatnonzero(good)
        if taken.size and self._config.cmd_vel_delay > 0:
            self._delayed.push(idx[taken], v[taken], omega[taken], stamps[taken])
        elif taken.size:
            # the last good command of each robot: first occurrence in the reversed order
            last = taken[::-1]
            _, first = np.unique(idx[last], return_index=True)
            pick = last[first]
            self._cmd_v[idx[pick]] = v[pick]
            self._cmd_w[idx[pick]] = omega[pick]
            self._stamp[idx[pick]] = stamps[pick]
            self._given[idx[pick]] = True
        return good

    @property
    def commands(self) -> np.ndarray:
        """Return the held commands as ``(N, 3)``: v, omega and stamp of each robot."""
        return np.stack([self._cmd_v, self._cmd_w, self._stamp], axis=-1)

    def _make_plant(self) -> DynamicFleetPlant:
        self._plant = DynamicFleetPlant(self._n, make_plant(self._config))
        return self._plant

    def step(self, now: float, dt: float) -> StepOutput:
        """
        Advance every robot one tick (:meth:`BaseSimulator.step`, on arrays).

        :param now: the tick time, s (for the command timeouts).
        :param dt: time since the previous tick, s; ``dt <= 0`` (or not finite) moves nothing.
        :returns: a :class:`.base.StepOutput` whose fields carry a leading robot axis:
            ``pose`` ``(N, 3)``, ``v`` ``(N,)``, ``wheel_angles`` ``(N, 2)``... (``stamp`` is
            the one float ``now``). The arrays are not changed by later calls. They are
            always finite: a robot whose state would not be (a finite but enormous dt, an
            unstable plant) has its tick undone, left at rest at its last finite pose, and
            :attr:`recoveries` counts it; the other robots' ticks stand.
        """
        now = float(now)
        dt = float(dt)
        last_now, self._last_now = self._last_now, now
        if len(self._delayed):
            self._delayed.forget_before_jump(now, last_now)
            due = self._delayed.pop_due(now, self._config.cmd_vel_delay)
            self._delayed.settle()
            if due is not None:
                robots, v, omega, effective = due
                self._cmd_v[robots] = v
                self._cmd_w[robots] = omega
                self._stamp[robots] = effective
                self._given[robots] = True
        # never later than the tick, and forgotten if received before a backwards clock jump
        # (BaseSimulator.step, stamps.held_command_times): ages never come out negative
        self._stamp, forgotten = held_command_times(self._stamp, self._given, now, last_now)
        if forgotten.any():
            self._cmd_v[forgotten] = 0.0
            self._cmd_w[forgotten] = 0.0
        self._given[:] = False
        if not (dt > 0 and math.isfinite(dt)):
            return self._output(now)
        with np.errstate(over='ignore', invalid='ignore'):  # an overflow is caught and undone
            self._advance(now, dt)
        return self._output(now)

    def _advance(self, now: float, dt: float) -> None:
        """Run steps 1-6 of one tick (dt > 0), then undo it for robots left non-finite."""
        cfg = self._config
        before = (self._pose, self._true_pose, self._angles)
        # 1 targets, with per-robot command ages
        v_t, w_t = self._cmd_v, self._cmd_w
        if cfg.cmd_vel_timeout > 0:
            stale = now - self._stamp > cfg.cmd_vel_timeout
            v_t = np.where(stale, 0.0, v_t)
            w_t = np.where(stale, 0.0, w_t)
        # 2 rate limits
        v_cmd = self._v_cmd = limit(v_t, self._v_cmd, dt, cfg.linear)
        w_cmd = self._w_cmd = limit(w_t, self._w_cmd, dt, cfg.angular)
        # the drive's response: deadbands, gains
        v_drive = deadband_gain(v_cmd, cfg.linear_deadband, cfg.linear_gain)
        w_drive = deadband_gain(w_cmd, cfg.angular_deadband, cfg.angular_gain)
        # 3 IK (eq. 1.6) and 4 saturation, believed geometry
        w_r, w_l = saturate(*inverse(v_drive, w_drive, cfg.geometry), cfg.max_wheel_speed)
        keep_l, keep_r = 1.0 - cfg.left_wheel_slip, 1.0 - cfg.right_wheel_slip
        true_g = cfg.true_geometry
        integrator = INTEGRATORS[cfg.integration_method]
        # 5 the bodies move
        if cfg.model == 'dynamic':
            plant = self._plant if self._plant is not None else self._make_plant()
            fresh = ~self._live
            if fresh.any():  # a robot's first dynamic tick since a reset: its plant at rest
                plant.reset(fresh)
                self._live = np.ones(self._n, dtype=bool)
            v_sat, w_sat = forward(w_r * keep_r, w_l * keep_l, true_g)
            result = plant.step(self._true_pose, v_sat, w_sat, dt)
            self._true_pose = result.pose
            true_v, true_w = result.v, result.omega
            # each wheel of the plant has its true radius; slip turns it more than the ground
            turned_l = result.wheel_travel[:, 0] / keep_l
            turned_r = result.wheel_travel[:, 1] / keep_r
            rate_l, rate_r = turned_l / dt, turned_r / dt
            self._efforts = result.torques
        else:
            rate_l, rate_r = w_l, w_r
            true_v, true_w = forward(rate_r * keep_r, rate_l * keep_l, true_g)
            turned_l, turned_r = rate_l * dt, rate_r * dt
            self._true_pose = integrator(self._true_pose, true_v, true_w, dt)
            self._efforts = np.zeros((self._n, 2))
        if self.world is not None:  # contact: the bodies stop, the wheels stall (core.world)
            rate_l, rate_r, turned_l, turned_r, true_v, true_w = self._stop_at_contact(
                before[1], rate_l, rate_r, turned_l, turned_r, true_v, true_w)
        # 6 encoders and odometry
        self._angles = self._angles + np.stack([turned_l, turned_r], axis=-1)
        rates = np.stack([rate_l, rate_r], axis=-1)
        if cfg.encoder_noise_stddev > 0:
            noise = normal_pairs(self._keys, self._draws) * cfg.encoder_noise_stddev
            self._draws = self._draws + np.uint64(1)
            speeds = rates + (noise - self._noise) / dt
            self._noise = noise
        else:
            speeds = rates
            self._noise = np.zeros((self._n, 2))
        v, w = forward(speeds[:, 1], speeds[:, 0], cfg.geometry)
        self._pose = integrator(self._pose, v, w, dt)
        self._twists = np.stack([v, w, true_v, true_w])
        self._speeds = speeds
        bad = ~(np.isfinite(self._pose).all(axis=1) & np.isfinite(self._true_pose).all(axis=1)
                & np.isfinite(self._angles).all(axis=1) & np.isfinite(self._twists).all(axis=0)
                & np.isfinite(self._speeds).all(axis=1) & np.isfinite(self._efforts).all(axis=1))
        if bad.any():
            self._recover(bad, before)

    def _stop_at_contact(self, start: np.ndarray, *motion: np.ndarray) -> tuple:
        """
        Run the world's collision hook on this tick's motions (:meth:`.base.BaseSimulator`'s).

        :param start: ``(N, 3)`` true poses before the tick.
        :param motion: the wheel rates, wheel turns and true twists of the tick, ``(N,)`` each.
        :returns: the same with the forward parts scaled by each robot's share of the step
            taken (:func:`.world.stall`).
        """
        taken = self.world.move(start, self._true_pose)
        k = taken.fraction
        stalled = k < 1.0
        if not stalled.any():
            return motion
        self._true_pose = taken.poses
        cfg = self.config
        keep = (1.0 - cfg.left_wheel_slip, 1.0 - cfg.right_wheel_slip)
        # new arrays, before the reset: the plant's state may be among the inputs
        scaled = stall(k, keep, cfg.true_geometry, *motion)
        if self._plant is not None:  # the stalled bodies: their translation stops
            self._plant.reset(stalled, scaled[4][stalled], scaled[5][stalled])
        return scaled

    def place(self, robots: ArrayLike, poses: ArrayLike) -> None:
        """
        Move true bodies (``initialpose``); odometry, wheels and twists stay (as a base's).

        :param robots: robot indices.
        :param poses: ``(M, 3)`` poses in ``map``.
        :raises ValueError: if a pose is not finite.
        """
        sel = np.asarray(robots, dtype=np.int64).reshape(-1)
        p = np.asarray(poses, dtype=float).reshape(sel.size, 3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f'poses {p.tolist()!r} are invalid: must be finite')
        self._true_pose = self._true_pose.copy()
        self._true_pose[sel] = p

    def _recover(self, bad: np.ndarray, before: tuple) -> None:
        """Put the robots ``bad`` back at their last finite state, at rest (as a base does)."""
        for name, old in zip(('_pose', '_true_pose', '_angles'), before):
            value = getattr(self, name).copy()
            value[bad] = old[bad]
            setattr(self, name, value)
        for name in ('_noise', '_v_cmd', '_w_cmd', '_speeds', '_efforts'):
            value = getattr(self, name).copy()
            value[bad] = 0.0
            setattr(self, name, value)
        self._twists = self._twists.copy()
        self._twists[:, bad] = 0.0
        self._live = self._live & ~bad  # their plants restart at rest on the next tick
        self.recoveries = self.recoveries + bad

    def _output(self, stamp: float) -> StepOutput:
        v, w, true_v, true_w = self._twists
        return StepOutput(stamp, self._pose, v, w, self._angles + self._noise, self._speeds,
                          self._efforts, self._true_pose, true_v, true_w, self._v_cmd,
                          self._w_cmd)


#: The fields of :class:`.base.StepOutput` that :func:`simulate_fleet` returns per robot.
_FIELDS = ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts', 'true_pose',
           'true_v', 'true_omega', 'cmd_v', 'cmd_omega')


def simulate_fleet(config: BaseConfig, initial_poses: ArrayLike, seeds: Sequence[int],
                   commands: Sequence[Any], tick_times: ArrayLike,
                   world: Any = None) -> List[Dict[str, np.ndarray]]:
    """
    Run a fleet over a whole command sequence (fleet replay).

    Robot i equals :func:`.base.simulate` of its own commands on the same ticks (a fresh base
    stepped at each tick after every command with time ``<= t_k``), to rounding. With the
    dynamic model or a world (the robots meet) this is :class:`FleetSimulator`, the core of
    ``fleet_node``, stepped over the ticks, each step vectorised over the robots. With the
    kinematic model and no world the robots never interact, and each one is
    :func:`.base.simulate` of its own, vectorised over the ticks: the same numbers to rounding
    (``test/core/test_fleet.py`` holds both equal), without a Python step per tick.

    :param config: the configuration every robot shares.
    :param initial_poses: ``(N, 3)`` start poses.
    :param seeds: N noise seeds.
    :param commands: N triples ``(times, v, omega)`` of 1-D arrays, s, m/s, rad/s; commands
        that :meth:`FleetSimulator.set_commands` refuses are dropped.
    :param tick_times: the ticks, s, 1-D, finite, non-decreasing.
    :param world: a :class:`.world.World` of the N robots (collisions), or ``None``.
    :returns: one dict per robot keyed as :func:`.base.simulate`'s (``'stamp'``, ``'pose'``...).
    :raises ValueError: on arrays of the wrong shape or non-finite tick times.
    """
    ticks = np.atleast_1d(np.asarray(tick_times, dtype=float))
    if ticks.ndim != 1 or not np.all(np.isfinite(ticks)):
        raise ValueError('tick_times must be a 1-D array of finite times')
    fleet = FleetSimulator(config, initial_poses, seeds, world)
    n = fleet.size
    if len(commands) != n:
        raise ValueError(f'{len(commands)} command sequences for {n} robots')
    parts = [tuple(np.atleast_1d(np.asarray(c, dtype=float)) for c in triple)
             for triple in commands]
    if any(not (len(p) == 3 and p[0].ndim == p[1].ndim == p[2].ndim == 1
                and p[0].size == p[1].size == p[2].size) for p in parts):
        raise ValueError('each command sequence needs times, v and omega of one length')
    if world is None and config.model != 'dynamic':  # independent robots: each one at once
        return [simulate(replace(config, initial_pose=tuple(pose), seed=int(seed)), *part,
                         ticks)
                for pose, seed, part in zip(fleet.initial_poses.tolist(), seeds, parts)]
    robot = np.concatenate([np.full(p[0].size, i) for i, p in enumerate(parts)] + [[]])
    t, v, w = (np.concatenate([p[j] for p in parts] + [np.zeros(0)]) for j in range(3))
    keep = np.isfinite(t)
    order = np.flatnonzero(keep)[np.argsort(t[keep], kind='stable')]
    robot, t, v, w = robot[order].astype(np.int64), t[order], v[order], w[order]
    cut = np.searchsorted(t, ticks, side='right').tolist()
    out: Dict[str, np.ndarray] = {}
    given = 0
    previous = ticks[0] if ticks.size else 0.0
    for k, now in enumerate(ticks.tolist()):
        if cut[k] > given:
            fleet.set_commands(robot[given:cut[k]], v[given:cut[k]], w[given:cut[k]],
                               t[given:cut[k]])
            given = cut[k]
        step = fleet.step(now, now - previous)
        previous = now
        if not out:
            out = {key: np.empty((ticks.size,) + np.shape(getattr(step, key)))
                   for key in _FIELDS}
        for key in _FIELDS:
            out[key][k] = getattr(step, key)
    return [dict({key: out[key][:, i] for key in out}, stamp=ticks.copy()) for i in range(n)]
