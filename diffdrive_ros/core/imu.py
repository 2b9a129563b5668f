"""
An IMU on the true body: gyro, accelerometer and heading of N robots, live or for a whole bag.

The IMU measures the *true* motion (:class:`.base.StepOutput`'s ``true_pose``, ``true_v``,
``true_omega``), not the odometry, so wheel slip and a miscalibrated geometry show as a
difference between the wheel odometry and the IMU: what a fusion filter (robot_localization)
exists for. Per robot, in the IMU frame (``mount`` = ``[x, y, yaw]`` on ``base_link``):

- **angular velocity**: ``(0, 0, omega)``, the true yaw rate (a planar body; a yaw mount does
  not change the z axis);
- **linear acceleration**: the specific force (REP 145: at rest ``+g`` on z). A point of the
  body at ``r = (x, y)`` on ``base_link`` moves with the planar rigid body whose origin follows
  the lecture note's kinematics (eq. 1.7: in the body frame the velocity is ``v`` on x, none on
  y, ``omega`` about z; eq. 1.8 in the world). Differentiating in the rotating frame, the
  origin's acceleration is ``(dv/dt, v omega)``: tangential, and centripetal ``v^2 / R =
  v omega`` on the turn's radius R of eq. 1.1. The point's acceleration
  adds the lever-arm terms ``alpha x r + omega x (omega x r)`` with ``alpha = d omega / dt``::

      a_x = dv/dt - alpha y - omega^2 x
      a_y = v omega + alpha x - omega^2 y
      f = R(-mount_yaw) (a_x, a_y) , f_z = g

- **orientation**: the true yaw plus the mount's yaw (of the IMU frame in the frame the true
  body lives in), or unknown (:attr:`ImuConfig.orientation` False).

**The derivatives** dv/dt and d omega/dt are the backward finite differences over the tick,
``(v_k - v_{k-1}) / (t_k - t_{k-1})``, of consecutive ticks of the true state (every tick is
remembered, also when the IMU is not due): ``v_k`` is the velocity the body held over
``(t_{k-1}, t_k]``, so a velocity that changes once a tick (the kinematic model) shows as one
tick's acceleration of the size of the jump, and the dynamic model's torque-limited ramp
(eqs. 2.13-2.14, which rises by exactly ``a dt`` a tick) gives ``a`` to rounding. The first tick
(and the one after :meth:`Imu.forget`) has no previous one: its derivatives are 0.

**Noise** (all 0 by default), for each of the three gyro axes and the three accelerometer axes:
a turn-on bias drawn once per robot (standard deviation ``*_bias``), a bias random walk
(``*_bias_walk`` per sqrt(s): the walk's standard deviation after t seconds is
``*_bias_walk * sqrt(t)``) and white noise (``*_noise``, standard deviation per sample). The
normals are the counter-based streams of :mod:`.noise`, one per robot keyed by its ``seed``
(:data:`IMU_STREAM` and :data:`IMU_BIAS_STREAM` above the seed range, so they never equal an
encoder's or a scan's stream): sample k of a robot draws pairs ``6 k .. 6 k + 5``, so a live
node (:class:`Imu`, a tick at a time) and replay (:func:`imu_series`, a whole bag at once) draw
the same numbers. The message's covariances follow (:attr:`ImuConfig.gyro_variance`,
:attr:`ImuConfig.accel_variance`): white noise plus turn-on bias, ``noise^2 + bias^2`` on the
diagonal (the walk's growth is left out: it depends on the run's length).

The samples follow ``rate`` on the ticks, at most one per tick
(:class:`.stamps.RateSchedule`, the scan's schedule). Numpy only, vectorised over robots.
"""

from dataclasses import dataclass
import math
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .geometry import mount_pose
from .noise import noise_keys, normal_pairs
from .stamps import check_rate, RateSchedule
from .units import NS_PER_S

#: Standard gravity (m/s^2), the specific force on z at rest (REP 145).
STANDARD_GRAVITY = 9.80665
#: Offset added to a robot's seed for its IMU noise stream (the scan's is 2**31).
IMU_STREAM = 2 ** 32
#: Offset for the stream of its turn-on biases.
IMU_BIAS_STREAM = 2 ** 32 + 2 ** 31
#: Normal pairs drawn per sample: white noise and walk steps of 6 axes.
_PAIRS = 6


@dataclass(frozen=True)
class ImuConfig:
    """
    An IMU as the ``imu.`` parameters describe it (:mod:`diffdrive_ros.params.imu`).

    :param rate: samples per second (Hz), at least :data:`.stamps.MIN_RATE_HZ` (at most one
        per tick).
    :param mount: the IMU frame's pose ``[x, y, yaw]`` on ``base_link``.
    :param orientation: publish the true yaw; False: orientation unknown.
    :param gyro_noise: white noise of each gyro axis, rad/s (standard deviation per sample).
    :param gyro_bias: standard deviation of each gyro axis's turn-on bias, rad/s.
    :param gyro_bias_walk: gyro bias random walk, rad/s per sqrt(s).
    :param accel_noise: white noise of each accelerometer axis, m/s^2.
    :param accel_bias: standard deviation of each accelerometer axis's turn-on bias, m/s^2.
    :param accel_bias_walk: accelerometer bias random walk, m/s^2 per sqrt(s).
    :param gravity: g, m/s^2.
    :raises ValueError: naming the field that is out of range.
    """

    rate: float = 50.0
    mount: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: bool = True
    gyro_noise: float = 0.0
    gyro_bias: float = 0.0
    gyro_bias_walk: float = 0.0
    accel_noise: float = 0.0
    accel_bias: float = 0.0
    accel_bias_walk: float = 0.0
    gravity: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        """Check the fields."""
        check_rate(self.rate)
        object.__setattr__(self, 'mount', mount_pose(self.mount))
        for name in ('gyro_noise', 'gyro_bias', 'gyro_bias_walk', 'accel_noise', 'accel_bias',
                     'accel_bias_walk', 'gravity'):
            value = getattr(self, name)
            if not (0.0 <= value < math.inf):
                raise ValueError(f'{name} = {value!r} is invalid: must be finite and >= 0')

    @property
    def noisy(self) -> bool:
        """Say whether any noise term is on."""
        return any((self.gyro_noise, self.gyro_bias, self.gyro_bias_walk, self.accel_noise,
                    self.accel_bias, self.accel_bias_walk))

    @property
    def gyro_variance(self) -> float:
        """Return each gyro axis's variance about the truth, ``noise^2 + bias^2`` (rad/s)^2."""
        return self.gyro_noise ** 2 + self.gyro_bias ** 2

    @property
    def accel_variance(self) -> float:
        """Return each accelerometer axis's variance, ``noise^2 + bias^2`` (m/s^2)^2."""
        return self.accel_noise ** 2 + self.accel_bias ** 2


class ImuSamples(NamedTuple):
    """
    IMU samples, robots first: ``(N,)`` or ``(N, K)`` leading shape (K samples of a bag).

    :param yaw: the IMU frame's heading (true yaw + mount yaw), rad.
    :param angular_velocity: ``(..., 3)`` gyro, rad/s.
    :param linear_acceleration: ``(..., 3)`` specific force, m/s^2.
    """

    yaw: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray


def specific_force(v: ArrayLike, omega: ArrayLike, dv_dt: ArrayLike, domega_dt: ArrayLike,
                   mount: Sequence[float] = (0.0, 0.0, 0.0),
                   gravity: float = STANDARD_GRAVITY) -> np.ndarray:
    """
    Return the accelerometer's specific force ``(..., 3)`` in the IMU frame (the module's form).

    :param v: the body's forward speed (eq. 1.7's v), m/s.
    :param omega: its yaw rate, rad/s.
    :param dv_dt: dv/dt, m/s^2 (tangential).
    :param domega_dt: d omega / dt, rad/s^2 (the lever arm's tangential term).
    :param mount: the IMU's ``[x, y, yaw]`` on ``base_link``.
    :param gravity: g, m/s^2 (+g on z, REP 145).
    """
    x, y, yaw = (float(m) for m in mount)
    v, omega, dv_dt, domega_dt = np.broadcast_arrays(*(np.asarray(a, dtype=float)
                                                       for a in (v, omega, dv_dt, domega_dt)))
    w2 = omega * omega
    ax = dv_dt - domega_dt * y - w2 * x
    ay = v * omega + domega_dt * x - w2 * y
    out = np.empty(v.shape + (3,))
    if yaw == 0.0:
        out[..., 0] = ax
        out[..., 1] = ay
    else:
        c, s = math.cos(yaw), math.sin(yaw)
        out[..., 0] = c * ax + s * ay
        out[..., 1] = c * ay - s * ax
    out[..., 2] = gravity
    return out


def differences(values: np.ndarray, stamps_ns: np.ndarray) -> np.ndarray:
    """
    Return the backward differences over the tick along the last axis (the first: 0).

    :param values: ``(..., T)`` a quantity at the ticks.
    :param stamps_ns: ``(T,)`` the tick times, ns (a non-increasing step: derivative 0).
    """
    out = np.zeros(values.shape)
    dt = np.diff(np.asarray(stamps_ns, dtype=np.int64)) / NS_PER_S
    step = np.diff(values, axis=-1)
    with np.errstate(divide='ignore', invalid='ignore'):
        out[..., 1:] = np.where(dt > 0.0, step / np.where(dt > 0.0, dt, 1.0), 0.0)
    return out


def _scales(config: ImuConfig) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the white noise, walk and turn-on bias scales of the 6 axes."""
    return (np.array([config.gyro_noise] * 3 + [config.accel_noise] * 3),
            np.array([config.gyro_bias_walk] * 3 + [config.accel_bias_walk] * 3),
            np.array([config.gyro_bias] * 3 + [config.accel_bias] * 3))


def turn_on_biases(config: ImuConfig, seeds: Sequence[int]) -> np.ndarray:
    """
    Return each robot's turn-on biases ``(N, 6)`` (gyro x, y, z, accelerometer x, y, z).

    :param config: the IMU.
    :param seeds: the robots' noise seeds (each base's ``seed``).
    """
    keys = noise_keys(np.asarray(seeds, dtype=np.int64) + IMU_BIAS_STREAM)
    draws = normal_pairs(keys[:, None], np.arange(3, dtype=np.uint64)).reshape(len(keys), 6)
    return draws * _scales(config)[2]


def _draws(keys: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Return ``(N, ..., 12)`` normals of samples ``samples`` (white 6, then walk 6)."""
    k = np.asarray(samples, dtype=np.uint64)[..., None] * np.uint64(_PAIRS) \
        + np.arange(_PAIRS, dtype=np.uint64)
    shape = (len(keys),) + (1,) * k.ndim
    pairs = normal_pairs(keys.reshape(shape), k)           # (N, ..., 6, 2)
    return pairs.reshape(pairs.shape[:-2] + (2 * _PAIRS,))


def _measure(config: ImuConfig, yaw: np.ndarray, v: np.ndarray, omega: np.ndarray,
             dv: np.ndarray, domega: np.ndarray, errors: Optional[np.ndarray]) -> ImuSamples:
    """Return the samples of the true state plus ``errors`` ``(..., 6)`` (None: exact)."""
    gyro = np.zeros(np.shape(omega) + (3,))
    gyro[..., 2] = omega
    accel = specific_force(v, omega, dv, domega, config.mount, config.gravity)
    if errors is not None:
        gyro += errors[..., :3]
        accel += errors[..., 3:]
    return ImuSamples(yaw + config.mount[2], gyro, accel)


class Imu:
    """
    The IMUs of N robots, stepped at every tick (the live nodes; :func:`imu_series` for a bag).

    :param config: the IMU every robot carries.
    :param seeds: the robots' noise seeds (each base's ``seed``, a fleet's per-robot seeds).
    """

    def __init__(self, config: ImuConfig, seeds: Sequence[int]) -> None:
        """Start with no tick seen, the biases at their turn-on values."""
        self.config = config
        self.count = len(seeds)
        self._keys = noise_keys(np.asarray(seeds, dtype=np.int64) + IMU_STREAM)
        self._noise, self._walk_scale, _ = _scales(config)
        self._bias = turn_on_biases(config, seeds)
        #: ``(N, 6)`` each robot's bias random walk so far.
        self.walk = np.zeros((self.count, 6))
        self.samples = 0  # samples taken (the draw counter)
        self._schedule = RateSchedule(config.rate)
        self._last: Optional[Tuple[int, np.ndarray, np.ndarray]] = None
        self._last_sample: Optional[int] = None
        self._fresh = np.zeros(self.count, dtype=bool)

    def forget(self, robots: ArrayLike) -> None:
        """
        Drop the previous tick of robots whose body jumped to rest (reset): derivatives 0 next.

        :param robots: indices.
        """
        self._fresh[np.asarray(robots, dtype=np.int64)] = True

    def step(self, now_ns: int, true_pose: ArrayLike, true_v: ArrayLike,
             true_omega: ArrayLike) -> Optional[ImuSamples]:
        """
        Take a tick of the true state; return the samples if the IMU is due, else None.

        :param now_ns: the tick time, ns.
        :param true_pose: ``(N, 3)`` (or ``(3,)``) true poses.
        :param true_v: ``(N,)`` true speeds.
        :param true_omega: ``(N,)`` true yaw rates.
        """
        now_ns = int(now_ns)
        v = np.atleast_1d(np.asarray(true_v, dtype=float))
        w = np.atleast_1d(np.asarray(true_omega, dtype=float))
        last, self._last = self._last, (now_ns, v, w)
        dv = np.zeros(self.count)
        dw = np.zeros(self.count)
        if last is not None and now_ns > last[0]:
            dt = (now_ns - last[0]) / NS_PER_S
            dv = (v - last[1]) / dt
            dw = (w - last[2]) / dt
            if self._fresh.any():
                dv[self._fresh] = 0.0
                dw[self._fresh] = 0.0
        self._fresh[:] = False
        if not self._schedule.due(now_ns):
            return None
        errors = None
        if self.config.noisy:
            n = _draws(self._keys, np.array(self.samples))
            if self._last_sample is not None:
                span = math.sqrt(max(0, now_ns - self._last_sample) / NS_PER_S)
                self.walk = self.walk + self._walk_scale * span * n[:, 6:]
            errors = self._bias + self.walk + self._noise * n[:, :6]
        self._last_sample = now_ns
        self.samples += 1
        yaw = np.atleast_2d(np.asarray(true_pose, dtype=float))[:, 2]
        return _measure(self.config, yaw, v, w, dv, dw, errors)


def sample_ticks(config: ImuConfig, ticks_ns: ArrayLike) -> np.ndarray:
    """
    Return the indices of the ticks the IMU samples at (:class:`.stamps.RateSchedule`).

    :param config: the IMU.
    :param ticks_ns: the tick times, ns.
    """
    schedule = RateSchedule(config.rate)
    return np.array([k for k, now in enumerate(np.asarray(ticks_ns).tolist())
                     if schedule.due(now)], dtype=np.int64)


def imu_series(config: ImuConfig, seeds: Sequence[int], ticks_ns: ArrayLike,
               true_pose: ArrayLike, true_v: ArrayLike,
               true_omega: ArrayLike) -> Tuple[np.ndarray, ImuSamples]:
    """
    Return the samples of N robots over T ticks at once, as :class:`Imu` gives them tick by tick.

    :param config: the IMU.
    :param seeds: the N robots' noise seeds.
    :param ticks_ns: ``(T,)`` the tick times, ns.
    :param true_pose: ``(N, T, 3)`` true poses.
    :param true_v: ``(N, T)`` true speeds.
    :param true_omega: ``(N, T)`` true yaw rates.
    :returns: ``(index, samples)``: the sample ticks ``(K,)`` and samples ``(N, K, ...)``.
    """
    ticks = np.asarray(ticks_ns, dtype=np.int64)
    v = np.asarray(true_v, dtype=float)
    w = np.asarray(true_omega, dtype=float)
    pose = np.asarray(true_pose, dtype=float)
    index = sample_ticks(config, ticks)
    dv = differences(v, ticks)[:, index]
    dw = differences(w, ticks)[:, index]
    errors = None
    if config.noisy and index.size:
        keys = noise_keys(np.asarray(seeds, dtype=np.int64) + IMU_STREAM)
        noise, walk_scale, _ = _scales(config)
        n = _draws(keys, np.arange(index.size))                   # (N, K, 12)
        span = np.zeros(index.size)
        span[1:] = np.sqrt(np.diff(ticks[index]) / NS_PER_S)
        walk = np.cumsum(walk_scale * span[:, None] * n[..., 6:], axis=1)
        walk[:, 0] = 0.0
        errors = turn_on_biases(config, seeds)[:, None, :] + walk + noise * n[..., :6]
    return index, _measure(config, pose[:, index, 2], v[:, index], w[:, index], dv, dw, errors)
