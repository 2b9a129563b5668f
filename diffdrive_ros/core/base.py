"""
The simulated differential-drive base, stepped live by ``base_node`` and in batch by replay.

Per tick of length dt (the value computed at tick k is integrated over ``(t_{k-1}, t_k]``):

1. target = the last command, or zero when it is older than ``cmd_vel_timeout`` (its age is
   never negative: a command stamped after the tick counts from the tick; after a backwards
   clock jump a command received before it never drives, :func:`.stamps.held_command_times`);
   with a
   ``cmd_vel_delay`` a command takes effect, and its age counts, that long after its time
   (:mod:`.response`);
2. rate limits on v and omega (:mod:`.limits`), then the drive's response: deadbands and
   gains (:mod:`.response`);
3. inverse kinematics eq. 1.6 with the *believed* geometry (what the controller knows);
4. wheel-speed saturation, one factor for both wheels (keeps curvature, eq. 1.3);
5. the body moves: kinematic model, the forward kinematics eq. 1.5 of the *true* geometry
   (each wheel its own true radius, :attr:`BaseConfig.true_geometry`) on the wheel speeds
   times ``(1 - slip)``; dynamic model, :class:`.dynamics.DynamicPlant` with the same true
   radii, driven by the saturated command;
6. the encoders turn with the wheels (slip does not reach them) and are read with Gaussian
   noise; odometry is eq. 1.5 with the believed geometry on the reading increments over dt,
   integrated with ``integration_method`` (eq. 1.10, eq. 1.11 or the exact arc).

With a :class:`.world.World` (a map, ``footprint_radius``), step 5 ends with the collision hook
:meth:`.world.World.move`: a body that would penetrate stops at contact, and the wheels stall
(they and the encoders turn by the share of the step taken; see :mod:`.world`).

Realism (slip, encoder noise, a true geometry unlike the believed one, the dynamic model) is
off by default; then, in the kinematic model, odometry equals ground truth exactly. Noise is the
counter-based stream of :mod:`.noise` keyed by ``seed`` (restarted by
:meth:`BaseSimulator.reset`), so runs repeat, and a fleet (:mod:`.fleet`) or a replayed bag draws
the very same numbers as one base.

:func:`simulate` runs the same model over a whole sequence at once (bag replay), vectorised:
commands are looked up with ``np.searchsorted``, the timeout is an age mask, only the rate
limits (when set) loop, and poses come from :func:`.integrators.integrate`.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, Optional, Sequence, Tuple

from diffdrive_ros.core.integrators import integrate, INTEGRATORS, step_float
from diffdrive_ros.core.kinematics import (forward, forward_float, Geometry, inverse,
                                           inverse_float, saturate, saturate_float)
from diffdrive_ros.core.limits import (_limit_float, command_problem, commands_ok, limit_sequence,
                                       Limits)
from diffdrive_ros.core.noise import noise_key, normal_pair, normal_pairs
from diffdrive_ros.core.response import CommandDelay, deadband_gain, deadband_gain_float
from diffdrive_ros.core.stamps import held_command_times
from diffdrive_ros.core.world import stall
import numpy as np
from numpy.typing import ArrayLike

MODELS = ('kinematic', 'dynamic')
#: The fields of the velocity response (:mod:`.response`), each finite and >= 0.
RESPONSE_FIELDS = ('cmd_vel_delay', 'linear_deadband', 'angular_deadband', 'linear_gain',
                   'angular_gain')


@dataclass(frozen=True)
class BaseConfig:
    """
    Everything :class:`BaseSimulator` needs, as plain values.

    The node and ``replay`` build it from their parameters with
    :func:`diffdrive_ros.params.base.base_config`; the core never sees a parameter table.

    :param geometry: the believed geometry (inverse kinematics and odometry use it).
    :param max_wheel_speed: wheel speed limit, rad/s (NaN: none).
    :param linear: limits on v.
    :param angular: limits on omega.
    :param integration_method: ``'euler'`` (eq. 1.10), ``'trapezoidal'`` (eq. 1.11) or
        ``'exact'``; used for odometry and ground truth alike.
    :param cmd_vel_timeout: a command older than this (s) is replaced by zero; 0 disables.
    :param initial_pose: ``(x, y, yaw)`` at start and after :meth:`BaseSimulator.reset`.
    :param model: ``'kinematic'`` or ``'dynamic'`` (eqs. 2.13-2.14).
    :param mass: m, kg (dynamic model).
    :param inertia: J, kg m^2 (dynamic model).
    :param max_wheel_torque: per-wheel torque limit, N m (dynamic model).
    :param wheel_friction: viscous friction per wheel, N m s/rad (dynamic model).
    :param velocity_time_constant: time constant of the dynamic model's velocity controller,
        s: commanded acceleration = (command - state) / this, eq. 2.14 gives the torques.
    :param left_wheel_slip: fraction of the left rim motion lost to slip, in [0, 1).
    :param right_wheel_slip: fraction of the right rim motion lost to slip, in [0, 1).
    :param encoder_noise_stddev: standard deviation of each encoder reading, rad.
    :param true_wheel_radius: the body's actual radius of both wheels, m (NaN: as believed,
        i.e. the radius times its multipliers).
    :param true_left_wheel_radius: the body's actual left radius, m; overrides
        ``true_wheel_radius`` for that wheel (NaN: ``true_wheel_radius``, or as believed).
    :param true_right_wheel_radius: the same for the right wheel.
    :param true_wheel_separation: the body's actual separation, m (NaN: as believed).
    :param seed: seed of the noise generator.
    :param cmd_vel_delay: a command takes effect this long after its time, s
        (:mod:`.response`).
    :param linear_deadband: a rate-limited |v| below this drives the wheels at 0, m/s.
    :param angular_deadband: a rate-limited |omega| below this drives the wheels at 0, rad/s.
    :param linear_gain: the ratio of achieved to commanded v (after the deadband).
    :param angular_gain: the ratio of achieved to commanded omega (after the deadband).
    :raises ValueError: naming a field that is out of range.
    """

    geometry: Geometry
    max_wheel_speed: float = math.nan
    linear: Limits = field(default_factory=Limits)
    angular: Limits = field(default_factory=Limits)
    integration_method: str = 'trapezoidal'
    cmd_vel_timeout: float = 0.5
    initial_pose: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    model: str = 'kinematic'
    mass: float = 10.0
    inertia: float = 0.5
    max_wheel_torque: float = 2.0
    wheel_friction: float = 0.0
    velocity_time_constant: float = 0.05
    left_wheel_slip: float = 0.0
    right_wheel_slip: float = 0.0
    encoder_noise_stddev: float = 0.0
    true_wheel_radius: float = math.nan
    true_wheel_separation: float = math.nan
    seed: int = 0
    true_left_wheel_radius: float = math.nan
    true_right_wheel_radius: float = math.nan
    cmd_vel_delay: float = 0.0
    linear_deadband: float = 0.0
    angular_deadband: float = 0.0
    linear_gain: float = 1.0
    angular_gain: float = 1.0

    def __post_init__(self) -> None:
        """Check the fields that the dataclass types do not guarantee."""
        if self.integration_method not in INTEGRATORS:
            raise ValueError(f"integration_method '{self.integration_method}' is invalid: "
                             'must be one of ' + ', '.join(INTEGRATORS))
        if self.model not in MODELS:
            raise ValueError(f"model '{self.model}' is invalid: must be one of "
                             + ', '.join(MODELS))
        pose = tuple(float(x) for x in self.initial_pose)
        if len(pose) != 3 or not all(math.isfinite(x) for x in pose):
            raise ValueError(f'initial_pose = {self.initial_pose!r} is invalid: '
                             'must be 3 finite numbers [x, y, yaw]')
        object.__setattr__(self, 'initial_pose', pose)
        if not (self.max_wheel_speed >= 0 or math.isnan(self.max_wheel_speed)):
            raise ValueError(f'max_wheel_speed = {self.max_wheel_speed!r} is invalid: '
                             'must be >= 0 or NaN')
        if not (self.cmd_vel_timeout >= 0):
            raise ValueError(f'cmd_vel_timeout = {self.cmd_vel_timeout!r} is invalid: '
                             'must be >= 0')
        for name in RESPONSE_FIELDS:
            value = getattr(self, name)
            if not (0.0 <= value < math.inf):
                raise ValueError(f'{name} = {value!r} is invalid: must be finite and >= 0')
        for name in ('left_wheel_slip', 'right_wheel_slip'):
            value = getattr(self, name)
            if not (0.0 <= value < 1.0):
                raise ValueError(f'{name} = {value!r} is invalid: must be in [0, 1)')
        if not (0.0 <= self.encoder_noise_stddev < math.inf):
            raise ValueError(f'encoder_noise_stddev = {self.encoder_noise_stddev!r} is '
                             'invalid: must be finite and >= 0')
        for name in ('true_wheel_radius', 'true_wheel_separation', 'true_left_wheel_radius',
                     'true_right_wheel_radius'):
            value = getattr(self, name)
            if not (math.isnan(value) or 0.0 < value < math.inf):
                raise ValueError(f'{name} = {value!r} is invalid: must be > 0 or NaN')
        for name in ('mass', 'inertia', 'max_wheel_torque'):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f'{name} = {value!r} is invalid: must be > 0')
        if not self.wheel_friction >= 0:
            raise ValueError(f'wheel_friction = {self.wheel_friction!r} is invalid: '
                             'must be >= 0')

    @property
    def true_geometry(self) -> Geometry:
        """
        Return the geometry the body really has.

        Each wheel's true radius is the first that is set of ``true_left_wheel_radius`` (or
        ``true_right_wheel_radius``), ``true_wheel_radius`` (both wheels), and the believed
        radius (nominal times its multiplier, the same arithmetic); the separation is
        ``true_wheel_separation``, or the believed one. With everything NaN the true geometry
        is exactly the believed one. With a per-wheel radius set, the result has
        ``wheel_radius = 1`` and the radii in metres as its multipliers (the effective
        ``left_radius`` and ``right_radius`` are what eqs. 1.5-1.6 use).
        """
        g = self.geometry
        left_set = not (math.isnan(self.true_left_wheel_radius)
                        and math.isnan(self.true_right_wheel_radius))
        if math.isnan(self.true_wheel_radius):
            radius, left, right = g.wheel_radius, g.left_radius_multiplier, \
                g.right_radius_multiplier
        else:
            radius, left, right = self.true_wheel_radius, 1.0, 1.0
        if left_set:
            base_l, base_r = radius * left, radius * right
            radius = 1.0
            left = base_l if math.isnan(self.true_left_wheel_radius) \
                else self.true_left_wheel_radius
            right = base_r if math.isnan(self.true_right_wheel_radius) \
                else self.true_right_wheel_radius
        if math.isnan(self.true_wheel_separation):
            sep, sep_mult = g.wheel_separation, g.separation_multiplier
        else:
            sep, sep_mult = self.true_wheel_separation, 1.0
        return Geometry(radius, sep, left, right, sep_mult)


@dataclass
class StepOutput:
    """
    What one tick produces.

    :param stamp: tick time, s.
    :param pose: odometry pose ``[x, y, yaw]`` (encoders and believed geometry).
    :param v: odometry linear velocity (body frame), m/s.
    :param omega: odometry angular velocity, rad/s.
    :param wheel_angles: ``[left, right]`` encoder readings, rad, accumulated (not wrapped).
    :param wheel_speeds: ``[left, right]`` reading increments over dt, rad/s (the wheel speed
        when there is no encoder noise).
    :param wheel_efforts: ``[left, right]`` motor torques, N m (zeros for the kinematic model).
    :param true_pose: ground-truth pose ``[x, y, yaw]``.
    :param true_v: ground-truth linear velocity, m/s.
    :param true_omega: ground-truth angular velocity, rad/s.
    :param cmd_v: the rate-limited linear command of this tick (before wheel saturation), m/s.
    :param cmd_omega: the rate-limited angular command of this tick, rad/s.
    """

    stamp: float
    pose: np.ndarray
    v: float
    omega: float
    wheel_angles: np.ndarray
    wheel_speeds: np.ndarray
    wheel_efforts: np.ndarray
    true_pose: np.ndarray
    true_v: float
    true_omega: float
    cmd_v: float
    cmd_omega: float


def _check_pose(pose: Optional[Sequence[float]], default: Sequence[float]) -> np.ndarray:
    arr = np.array(default if pose is None else pose, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'pose = {pose!r} is invalid: must be 3 finite numbers [x, y, yaw]')
    return arr


def make_plant(config: BaseConfig) -> Any:
    """
    Build the :class:`.dynamics.DynamicPlant` of a config's true body, at rest.

    :param config: the configuration (its true geometry, mass, inertia, torque limit...).
    """
    from diffdrive_ros.core.dynamics import DynamicPlant  # needed by the dynamic model only

    true = config.true_geometry
    return DynamicPlant(
        mass=config.mass, inertia=config.inertia,
        wheel_radius=(true.left_radius + true.right_radius) / 2.0,
        wheel_separation=true.separation, max_wheel_torque=config.max_wheel_torque,
        wheel_friction=config.wheel_friction, time_constant=config.velocity_time_constant,
        left_wheel_radius=true.left_radius, right_wheel_radius=true.right_radius)


class BaseSimulator:
    """
    The base, one tick at a time (see the module docstring for the model).

    The state is kept in Python floats and a tick runs the scalar forms of the core equations
    (:func:`.kinematics.forward_float`, :func:`.kinematics.inverse_float`,
    :func:`.kinematics.saturate_float`, :func:`.integrators.step_float`), which share their
    arithmetic with the array forms :func:`simulate` uses.

    :param config: the configuration.
    :param world: the world the body drives in (robot 0 of it), or ``None``: an empty plane.
    """

    def __init__(self, config: BaseConfig, world: Any = None) -> None:
        """Build the simulator at ``config.initial_pose``, at rest, with no command."""
        self._config = config
        #: The :class:`.world.World` whose collision hook ends step 5 (``None``: none).
        self.world = world
        self._derive()
        self._plant: Any = None
        self._cmd = (0.0, 0.0)
        self._stamp = -math.inf
        self._given = False  # a command was given since the last tick
        self._last_now: Optional[float] = None  # the last tick's time (a backwards jump)
        self._delayed = CommandDelay()  # commands waiting for their time + cmd_vel_delay
        #: Ticks whose state became non-finite and were undone (back to the last finite pose,
        #: at rest); a node reports a change of this count.
        self.recoveries = 0
        self.reset()

    def _derive(self) -> None:
        """Cache what a tick needs from the config (the config is immutable)."""
        cfg = self._config
        self._true_geometry = cfg.true_geometry
        self._linear = cfg.linear.as_floats()
        self._angular = cfg.angular.as_floats()
        self._keep = (1.0 - cfg.left_wheel_slip, 1.0 - cfg.right_wheel_slip)
        self._response = (cfg.linear_deadband, cfg.linear_gain, cfg.angular_deadband,
                          cfg.angular_gain)

    @property
    def config(self) -> BaseConfig:
        """Return the current configuration."""
        return self._config

    def reconfigure(self, config: BaseConfig) -> None:
        """
        Apply new parameters and keep the state (poses, twist, wheel angles, command).

        The dynamic plant is rebuilt with the new body and the current true twist.

        :param config: the new configuration.
        """
        self._config = config
        self._derive()
        if self._plant is not None:
            self._plant = None
            if config.model == 'dynamic':
                self._make_plant().reset(self._twists[2], self._twists[3])

    def reset(self, pose: Optional[Sequence[float]] = None) -> None:
        """
        Put odometry and the body at ``pose``, at rest, wheel angles zero, noise re-seeded.

        The last command is kept (a live ``cmd_vel`` stream carries on, still subject to the
        timeout); the rate limiters restart from zero.

        :param pose: ``[x, y, yaw]``; defaults to ``config.initial_pose``.
        :raises ValueError: if the pose is not 3 finite numbers.
        """
        start = tuple(_check_pose(pose, self._config.initial_pose).tolist())
        self._pose = start        # odometry (x, y, yaw)
        self._true_pose = start   # ground truth (x, y, yaw)
        self._angles = (0.0, 0.0)  # true wheel angles (left, right)
        self._noise = (0.0, 0.0)   # reading noise of the last tick (left, right)
        self._v_cmd = 0.0
        self._w_cmd = 0.0
        self._noise_key = noise_key(self._config.seed)
        self._draws = 0  # noise pairs drawn since the reset
        self._plant = None
        # outputs of the last tick: (v, omega, true_v, true_omega), wheel speeds, efforts
        self._twists = (0.0, 0.0, 0.0, 0.0)
        self._speeds = (0.0, 0.0)
        self._efforts = (0.0, 0.0)

    def set_command(self, v: float, omega: float, stamp: float) -> bool:
        """
        Take a new velocity command.

        :param v: linear velocity, m/s.
        :param omega: angular velocity, rad/s.
        :param stamp: when it was given, s (the timeout counts from here, or from
            ``stamp + cmd_vel_delay``, when it takes effect).
        :returns: False, changing nothing, if v, omega or stamp is not finite, or v or omega
            is beyond :data:`.limits.COMMAND_BOUND` (:func:`.limits.command_problem` says
            which).
        """
        try:
            v, omega, stamp = float(v), float(omega), float(stamp)
        except (TypeError, ValueError):
            return False
        if command_problem(v, omega) is not None or not math.isfinite(stamp):
            return False
        if self._config.cmd_vel_delay > 0:
            self._delayed.push(0, v, omega, stamp)
            return True
        self._cmd = (v, omega)
        self._stamp = stamp
        self._given = True
        return True

    def _make_plant(self) -> Any:
        self._plant = make_plant(self._config)
        return self._plant

    def step(self, now: float, dt: float) -> StepOutput:
        """
        Advance one tick (steps 1-6 of the module docstring).

        :param now: the tick time, s (for the command timeout).
        :param dt: time since the previous tick, s; ``dt <= 0`` (or not finite) moves nothing
            and returns the previous outputs with ``stamp = now``.
        :returns: the outputs of this tick (fresh arrays, the caller may keep or change them).
            They are always finite: a tick whose state would not be (a finite but enormous dt,
            an unstable plant) is undone, the base left at rest at its last finite pose, and
            :attr:`recoveries` counts it.
        """
        cfg = self._config
        now = float(now)
        dt = float(dt)
        last_now, self._last_now = self._last_now, now
        if len(self._delayed):
            self._delayed.forget_before_jump(now, last_now)
            due = self._delayed.pop_due(now, cfg.cmd_vel_delay)
            self._delayed.settle()
            if due is not None:
                self._cmd = (float(due[1][0]), float(due[2][0]))
                self._stamp = float(due[3][0])
                self._given = True
        if self._stamp > now or (last_now is not None and now < last_now):
            # A command is never later than the tick that sees it, so its age never comes out
            # negative; one received before a backwards clock jump never drives again
            # (stamps.held_command_times, the rule FleetSimulator.step shares).
            times, forgotten = held_command_times(self._stamp, self._given, now, last_now)
            self._stamp = float(times)
            if forgotten:
                self._cmd = (0.0, 0.0)
        self._given = False
        if not (dt > 0 and math.isfinite(dt)):
            return self._output(now)
        before = (self._pose, self._true_pose, self._angles)
        # 1 target, with the timeout
        v_t, w_t = self._cmd
        if cfg.cmd_vel_timeout > 0 and now - self._stamp > cfg.cmd_vel_timeout:
            v_t, w_t = 0.0, 0.0
        # 2 rate limits
        v_cmd = self._v_cmd = _limit_float(v_t, self._v_cmd, dt, *self._linear)
        w_cmd = self._w_cmd = _limit_float(w_t, self._w_cmd, dt, *self._angular)
        # the drive's response: deadbands, gains
        lin_band, lin_gain, ang_band, ang_gain = self._response
        v_drive = deadband_gain_float(v_cmd, lin_band, lin_gain)
        w_drive = deadband_gain_float(w_cmd, ang_band, ang_gain)
        # 3 IK (eq. 1.6) and 4 saturation, believed geometry
        w_r, w_l = saturate_float(*inverse_float(v_drive, w_drive, cfg.geometry),
                                  cfg.max_wheel_speed)
        keep_l, keep_r = self._keep
        true_g = self._true_geometry
        method = cfg.integration_method
        # 5 the body moves
        if cfg.model == 'dynamic':
            plant = self._plant if self._plant is not None else self._make_plant()
            # the wheel-speed controller tracks (w_l, w_r); the body follows them through the
            # true geometry and slip (eq. 1.5), as in the kinematic model
            v_sat, w_sat = forward_float(w_r * keep_r, w_l * keep_l, true_g)
            result = plant.step(np.array(self._true_pose), v_sat, w_sat, dt)
            self._true_pose = tuple(np.asarray(result.pose, dtype=float).tolist())
            true_v, true_w = float(result.v), float(result.omega)
            # the plant's wheels have each its true radius; slip turns them more than the
            # ground moved
            travel_l, travel_r = np.asarray(result.wheel_travel, dtype=float).tolist()
            turned_l = travel_l / keep_l
            turned_r = travel_r / keep_r
            rate_l, rate_r = turned_l / dt, turned_r / dt
            self._efforts = tuple(np.asarray(result.torques, dtype=float).tolist())
        else:
            rate_l, rate_r = w_l, w_r
            true_v, true_w = forward_float(rate_r * keep_r, rate_l * keep_l, true_g)
            turned_l, turned_r = rate_l * dt, rate_r * dt
            self._true_pose = step_float(method, *self._true_pose, true_v, true_w, dt)
            self._efforts = (0.0, 0.0)
        if self.world is not None:  # contact: the body stops, the wheels stall (core.world)
            rate_l, rate_r, turned_l, turned_r, true_v, true_w = self._stop_at_contact(
                before[1], rate_l, rate_r, turned_l, turned_r, true_v, true_w)
        # 6 encoders and odometry
        angle_l, angle_r = self._angles
        self._angles = (angle_l + turned_l, angle_r + turned_r)
        if cfg.encoder_noise_stddev > 0:
            noise_l, noise_r = normal_pair(self._noise_key, self._draws)
            self._draws += 1
            noise_l *= cfg.encoder_noise_stddev
            noise_r *= cfg.encoder_noise_stddev
            old_l, old_r = self._noise
            speed_l = rate_l + (noise_l - old_l) / dt
            speed_r = rate_r + (noise_r - old_r) / dt
            self._noise = (noise_l, noise_r)
        else:
            speed_l, speed_r = rate_l, rate_r
            self._noise = (0.0, 0.0)
        v, w = forward_float(speed_r, speed_l, cfg.geometry)
        self._pose = step_float(method, *self._pose, v, w, dt)
        self._twists = (v, w, true_v, true_w)
        self._speeds = (speed_l, speed_r)
        if not math.isfinite(sum(self._pose) + sum(self._true_pose) + sum(self._angles)
                             + sum(self._twists) + sum(self._speeds) + sum(self._efforts)):
            self._recover(before)
        return self._output(now)

    def _stop_at_contact(self, start: tuple, *motion: float) -> Tuple[float, ...]:
        """
        Run the world's collision hook on this tick's body motion (step 5 -> 6).

        :param start: the true pose before the tick.
        :param motion: the wheel rates, wheel turns and true twist of the tick.
        :returns: the same with the forward part scaled by the share of the step taken
            (:func:`.world.stall`).
        """
        taken = self.world.move(np.array([start]), np.array([self._true_pose]))
        k = float(taken.fraction[0])
        if k == 1.0:
            return motion
        self._true_pose = tuple(taken.poses[0].tolist())
        stalled = stall(k, self._keep, self._true_geometry, *motion)
        if self._plant is not None:
            self._plant.reset(stalled[4], stalled[5])  # the stalled body: its translation stops
        return stalled

    def place(self, pose: Sequence[float]) -> None:
        """
        Move the true body to ``pose`` (``initialpose``); odometry, wheels and twist stay.

        :param pose: ``[x, y, yaw]`` in ``map``.
        :raises ValueError: if the pose is not 3 finite numbers.
        """
        self._true_pose = tuple(_check_pose(pose, self._true_pose).tolist())

    def _recover(self, before: Tuple[tuple, tuple, tuple]) -> None:
        """Go back to the last finite state, at rest (a tick produced a non-finite value)."""
        self._pose, self._true_pose, self._angles = before
        self._noise = (0.0, 0.0)
        self._v_cmd = self._w_cmd = 0.0
        self._twists = (0.0, 0.0, 0.0, 0.0)
        self._speeds = (0.0, 0.0)
        self._efforts = (0.0, 0.0)
        self._plant = None  # rebuilt at rest on the next tick
        self.recoveries += 1

    def _output(self, stamp: float) -> StepOutput:
        """Build the outputs of the current state, in fresh arrays."""
        v, w, true_v, true_w = self._twists
        (angle_l, angle_r), (noise_l, noise_r) = self._angles, self._noise
        return StepOutput(stamp, np.array(self._pose), v, w,
                          np.array((angle_l + noise_l, angle_r + noise_r)),
                          np.array(self._speeds), np.array(self._efforts),
                          np.array(self._true_pose), true_v, true_w, self._v_cmd, self._w_cmd)


OUTPUT_KEYS = ('stamp', 'pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts',
               'true_pose', 'true_v', 'true_omega', 'cmd_v', 'cmd_omega')


def _commands(cmd_times: ArrayLike, cmd_v: ArrayLike,
              cmd_omega: ArrayLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate commands, drop those set_command refuses (non-finite, beyond the bound), sort."""
    ct = np.atleast_1d(np.asarray(cmd_times, dtype=float))
    cv = np.atleast_1d(np.asarray(cmd_v, dtype=float))
    cw = np.atleast_1d(np.asarray(cmd_omega, dtype=float))
    if not (ct.ndim == cv.ndim == cw.ndim == 1 and ct.size == cv.size == cw.size):
        raise ValueError(f'cmd_times, cmd_v and cmd_omega must be 1-D of one length, got '
                         f'shapes {ct.shape}, {cv.shape}, {cw.shape}')
    keep = np.isfinite(ct) & commands_ok(cv, cw)
    if not keep.all():
        ct, cv, cw = ct[keep], cv[keep], cw[keep]
    if ct.size > 1 and not np.all(ct[1:] >= ct[:-1]):  # a recorded bag is usually in order
        order = np.argsort(ct, kind='stable')
        ct, cv, cw = ct[order], cv[order], cw[order]
    return ct, cv, cw


def _simulate_stepping(config: BaseConfig, ct: np.ndarray, cv: np.ndarray, cw: np.ndarray,
                       ticks: np.ndarray, world: Any = None) -> Dict[str, np.ndarray]:
    sim = BaseSimulator(config, world)
    outs = []
    j, n_cmd = 0, ct.size
    prev = ticks[0] if ticks.size else 0.0
    for t in ticks.tolist():
        while j < n_cmd and ct[j] <= t:
            sim.set_command(cv[j], cw[j], ct[j])
            j += 1
        outs.append(sim.step(t, t - prev))
        prev = t
    result = {}
    for key in OUTPUT_KEYS:
        values = [getattr(o, key) for o in outs]
        width = {'pose': 3, 'true_pose': 3, 'wheel_angles': 2, 'wheel_speeds': 2,
                 'wheel_efforts': 2}.get(key)
        result[key] = (np.array(values, dtype=float).reshape(-1, width) if width
                       else np.array(values, dtype=float))
    return result


def simulate(config: BaseConfig, cmd_times: ArrayLike, cmd_v: ArrayLike, cmd_omega: ArrayLike,
             tick_times: ArrayLike, world: Any = None) -> Dict[str, np.ndarray]:
    """
    Run the base over a whole command sequence at once (bag replay).

    The result equals a fresh :class:`BaseSimulator` stepped at each tick time ``t_k`` with
    ``dt = t_k - t_{k-1}`` (``dt = 0`` for the first tick, so the run starts at rest at
    ``tick_times[0]``), after every command with time ``<= t_k`` was given to
    :meth:`BaseSimulator.set_command` in time order (the command time is its stamp;
    commands ``set_command`` refuses are dropped). A ``cmd_vel_delay`` shifts every command
    time by the delay (:mod:`.response`). The kinematic model is vectorised; the
    dynamic model steps the plant tick by tick, and so does a kinematic run whose state would
    overflow, so that each such tick is undone as :meth:`BaseSimulator.step` undoes it.

    :param config: the configuration.
    :param cmd_times: command times, s, length M.
    :param cmd_v: commanded linear velocities, m/s, length M.
    :param cmd_omega: commanded angular velocities, rad/s, length M.
    :param tick_times: simulation ticks, s, length N, finite and non-decreasing, as replay's
        timeline is (a tick earlier than the one before is a backwards clock jump, after which
        the stepping model forgets the held command, :func:`.stamps.held_command_times`).
    :param world: a :class:`.world.World` (collisions), stepped tick by tick; ``None``: none.
    :returns: arrays keyed as :class:`StepOutput`'s fields: ``'stamp'``, ``'v'``, ``'omega'``,
        ``'true_v'``, ``'true_omega'``, ``'cmd_v'``, ``'cmd_omega'`` of shape (N,);
        ``'pose'``, ``'true_pose'`` (N, 3); ``'wheel_angles'``, ``'wheel_speeds'``,
        ``'wheel_efforts'`` (N, 2), wheels ordered ``[left, right]``.
    :raises ValueError: on arrays of the wrong shape or non-finite tick times.
    """
    ct, cv, cw = _commands(cmd_times, cmd_v, cmd_omega)
    ticks = np.atleast_1d(np.asarray(tick_times, dtype=float))
    if ticks.ndim != 1 or not np.all(np.isfinite(ticks)):
        raise ValueError('tick_times must be a 1-D array of finite times')
    if config.model == 'dynamic' or world is not None:
        return _simulate_stepping(config, ct, cv, cw, ticks, world)
    with np.errstate(over='ignore', invalid='ignore'):  # an overflow is caught and undone below
        return _simulate_kinematic(config, ct, cv, cw, ticks)


def _simulate_kinematic(config: BaseConfig, ct: np.ndarray, cv: np.ndarray, cw: np.ndarray,
                        ticks: np.ndarray) -> Dict[str, np.ndarray]:
    """Run the vectorised kinematic model of :func:`simulate` (validated, sorted commands)."""
    n = ticks.size
    dts = np.diff(ticks, prepend=ticks[:1]) if n else np.zeros(0)
    # each command takes effect (and ages) from its time + cmd_vel_delay
    due = ct + config.cmd_vel_delay if config.cmd_vel_delay > 0 else ct
    # 1 targets: last command at or before each tick, zero when none or timed out
    idx = np.searchsorted(due, ticks, side='right') - 1
    has = idx >= 0
    safe = np.maximum(idx, 0)
    if ct.size:
        stale = ~has
        if config.cmd_vel_timeout > 0:
            stale |= ticks - due[safe] > config.cmd_vel_timeout
        v_t = np.where(stale, 0.0, cv[safe])
        w_t = np.where(stale, 0.0, cw[safe])
    else:
        v_t = w_t = np.zeros(n)
    # only ticks where time passes change anything; the others repeat the previous outputs
    moving = dts > 0
    mt, mdt = ticks[moving], dts[moving]
    m = mt.size
    # 2 rate limits
    v_cmd = limit_sequence(v_t[moving], mdt, 0.0, config.linear)
    w_cmd = limit_sequence(w_t[moving], mdt, 0.0, config.angular)
    # the drive's response: deadbands, gains
    v_drive = deadband_gain(v_cmd, config.linear_deadband, config.linear_gain)
    w_drive = deadband_gain(w_cmd, config.angular_deadband, config.angular_gain)
    # 3 IK, 4 saturation
    w_r, w_l = saturate(*inverse(v_drive, w_drive, config.geometry), config.max_wheel_speed)
    rates = np.stack([w_l, w_r], axis=-1).reshape(m, 2)
    # 5 the body (true geometry, slip)
    keep_l, keep_r = 1.0 - config.left_wheel_slip, 1.0 - config.right_wheel_slip
    true_v, true_w = forward(rates[:, 1] * keep_r, rates[:, 0] * keep_l, config.true_geometry)
    pose0 = np.array(config.initial_pose, dtype=float)
    true_pose = integrate(config.integration_method, pose0, true_v, true_w, mdt)
    # 6 encoders, odometry
    turned = rates * mdt[:, None]
    angles = np.empty((m, 2))
    for wheel in range(2):
        angles[:, wheel] = np.cumsum(np.concatenate(([0.0], turned[:, wheel])))[1:]
    if config.encoder_noise_stddev > 0:
        noise = normal_pairs(noise_key(config.seed), np.arange(m)) * config.encoder_noise_stddev
        before = np.concatenate([np.zeros((1, 2)), noise])[:m]
        measured = rates + (noise - before) / mdt[:, None]
        readings = angles + noise
    else:
        measured = rates
        readings = angles + np.zeros((m, 2))
    v, w = forward(measured[:, 1], measured[:, 0], config.geometry)
    pose = integrate(config.integration_method, pose0, v, w, mdt)
    # expand: row 0 is the state before the first moving tick
    sel = None if m == n else np.cumsum(moving)
    # the usual case: only the first tick (dt = 0) stands still, so it is prepended
    only_first = m == n - 1 and n > 0 and not moving[0]

    def fill(initial: ArrayLike, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if sel is None:
            return values.reshape((n,) + values.shape[1:])
        first = np.broadcast_to(np.asarray(initial, dtype=float), (1,) + values.shape[1:])
        stacked = np.concatenate([first, values.reshape((m,) + values.shape[1:])])
        return stacked if only_first else stacked[sel]

    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(true_pose))
            and np.all(np.isfinite(readings)) and np.all(np.isfinite(measured))):
        # a state that overflowed: step tick by tick, which undoes such ticks (_recover)
        return _simulate_stepping(config, ct, cv, cw, ticks)
    return {
        'stamp': ticks.copy(),
        'pose': fill(pose0, pose),
        'v': fill(0.0, v),
        'omega': fill(0.0, w),
        'wheel_angles': fill(0.0, readings),
        'wheel_speeds': fill(0.0, measured),
        'wheel_efforts': np.zeros((n, 2)),
        'true_pose': fill(pose0, true_pose),
        'true_v': fill(0.0, true_v),
        'true_omega': fill(0.0, true_w),
        'cmd_v': fill(0.0, v_cmd),
        'cmd_omega': fill(0.0, w_cmd),
    }
