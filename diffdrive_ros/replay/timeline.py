"""
The robots of a replay, the one tick timeline they share, and their simulation.

Ticks are ``t0 + k / publish_rate`` with ``t0`` the first command's time (of any robot); the
first tick (``dt = 0``) starts at rest. They run to the latest end any robot needs: the later of
the bag's last message (its receive time moved onto the commands' clock,
:class:`.commands.Clock`) and the moment the robot is at rest again, i.e. the last command's time
plus ``cmd_vel_delay`` plus ``cmd_vel_timeout`` (no timeout if the command is zero and the timeout
is off) plus the time the deceleration limits need to bring the largest command to zero, plus
two ticks. With the timeout off and a last command that is not zero the base never stops, so
the ticks end at the last message. For the dynamic model the plant may still coast then; the
tail is doubled (up to five times) until every robot's odometry and ground truth are at rest.

One robot is the fleet with N = 1: the same span, the same ticks and the same tail. Its
simulation is :func:`diffdrive_ros.core.base.simulate` (what ``base_node`` steps, with the
kinematic model vectorised over the ticks); N robots run
:func:`diffdrive_ros.core.fleet.simulate_fleet` (what ``fleet_node`` steps, vectorised over the
robots), which equals :func:`simulate` per robot to rounding (the fleet replay tests hold it).

With a map (``replay --map``) both get a :class:`diffdrive_ros.core.world.World` of the robots
(:mod:`.world`), built afresh for each run of the tail loop, so the collisions and the contact
counts are those of one run from the start; the single base then steps tick by tick, as the
node does.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.bag.reader import TopicInfo
from diffdrive_ros.core.base import BaseConfig, simulate
from diffdrive_ros.core.fleet import simulate_fleet
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.core.world import World
from diffdrive_ros.replay.commands import Commands, ReplayError
import numpy as np

#: Refuse bags whose commands would need more ticks than this (``--max-ticks`` allows more):
#: at 50 Hz, 10^7 ticks are 2.3 days, far more than any recording, and a bag that spans years
#: (a gap between two commands, stamps far from receive times) is damage, not a plan.
MAX_TICKS = 10_000_000
_REST = 1e-9
_MAX_TAIL_DOUBLINGS = 5


@dataclass
class Robot:
    """
    One replayed robot: its command topic, where its outputs go, how it starts, its results.

    :param info: the command topic.
    :param namespace: the full namespace of its outputs (``/`` for ``base_node``'s topics).
    :param name: the name its noise seed is derived from (fleet_node's robot name).
    :param seed: its noise seed.
    :param pose: its start pose ``(x, y, yaw)``.
    :param cmds: its commands.
    """

    info: TopicInfo
    namespace: str
    name: str
    seed: int
    pose: Tuple[float, float, float]
    cmds: Commands
    out: Dict[str, np.ndarray] = field(default_factory=dict)


def realism_on(config: BaseConfig) -> bool:
    """Return True if the body can move unlike the odometry says (so ground truth matters)."""
    return (config.model != 'kinematic' or config.left_wheel_slip > 0
            or config.right_wheel_slip > 0 or config.encoder_noise_stddev > 0
            or not math.isnan(config.true_wheel_radius)
            or not math.isnan(config.true_left_wheel_radius)
            or not math.isnan(config.true_right_wheel_radius)
            or not math.isnan(config.true_wheel_separation))


def _rest_tail_ns(config: BaseConfig, cmds: Commands, last_ns: int) -> Optional[int]:
    """Return when the base is at rest after the last command (ns), or None if never."""
    finite = np.isfinite(cmds.v) & np.isfinite(cmds.omega)
    if not np.any(finite):
        return last_ns
    times = cmds.time_ns[finite]
    last = int(times.max())
    delay = int(math.ceil(config.cmd_vel_delay * NS_PER_S))  # it takes effect this much later
    if config.cmd_vel_timeout > 0:
        stop = last + delay + int(math.ceil(config.cmd_vel_timeout * NS_PER_S))
    else:
        final = np.argmax(np.where(times == last, np.arange(len(times)), -1))
        if cmds.v[finite][final] != 0.0 or cmds.omega[finite][final] != 0.0:
            return None
        stop = last + delay
    ramp = 0.0
    for values, limits in ((cmds.v[finite], config.linear), (cmds.omega[finite], config.angular)):
        peak = float(np.max(np.abs(values)))
        if not math.isnan(limits.max_velocity):
            peak = min(peak, limits.max_velocity)
        if not math.isnan(limits.max_deceleration) and limits.max_deceleration > 0:
            ramp = max(ramp, peak / limits.max_deceleration)
        elif limits.max_deceleration == 0 and peak > 0:
            return None  # a zero deceleration limit never stops the base
    return stop + int(math.ceil(ramp * NS_PER_S))


def tick_times_ns(t0_ns: int, end_ns: int, rate: float, max_ticks: int = MAX_TICKS,
                  command_times_ns: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the ticks ``t0 + round(k * 1e9 / rate)`` ns for k = 0.. until the first >= end.

    :param max_ticks: refuse more ticks than this (0: no bound).
    :param command_times_ns: the command times, to name the largest gap in the error.
    :raises ReplayError: naming the span, if that would be more than ``max_ticks`` ticks.
    """
    period = NS_PER_S / rate
    span = max(0, end_ns - t0_ns)
    count = int(math.ceil(span / period)) + 1
    if max_ticks and count > max_ticks:
        gap = ''
        if command_times_ns is not None and len(command_times_ns) > 1:
            steps = np.diff(np.sort(command_times_ns).astype(np.float64))
            gap = f'; the largest gap between two commands is {_span_text(steps.max())}'
        raise ReplayError(
            f'the commands span {_span_text(span)} ({t0_ns} to {end_ns} ns): {count} ticks at '
            f'{rate:g} Hz, more than --max-ticks {max_ticks}{gap}. A bag spanning years is '
            'usually damage (a flipped bit in a time, stamps far from the receive times); '
            'pass --max-ticks with a larger bound (or 0) to replay it anyway')
    return t0_ns + np.round(np.arange(count, dtype=np.float64) * period).astype(np.int64)


def _span_text(ns: float) -> str:
    seconds = ns / NS_PER_S
    for unit, size in (('years', 365.25 * 86400), ('days', 86400), ('h', 3600)):
        if seconds >= size:
            return f'{seconds:.0f} s ({seconds / size:.1f} {unit})'
    return f'{seconds:.1f} s'


def usable_times(cmds: Commands) -> np.ndarray:
    """Return the times of the commands the base takes (all of them if it takes none)."""
    usable = np.isfinite(cmds.v) & np.isfinite(cmds.omega)
    return cmds.time_ns[usable] if np.any(usable) else cmds.time_ns


def command_span(config: BaseConfig, cmds: Commands, bag_end_ns: int,
                 rate: float) -> Tuple[int, int, int, Optional[int]]:
    """
    Return when the ticks of a command stream start and end, ns: ``(t0, end, tail, rest)``.

    ``t0`` is the first command, ``end`` the bag's last message on the commands' clock,
    ``tail`` the extra time until the base is at rest (plus two ticks), ``rest`` that moment
    (None if it never rests). After a backwards jump of the receive times the bag ends, for
    these commands, at their last receive time after it (:attr:`Commands.end_ns`). The span
    is that of the commands the base takes (dropped ones do not stretch it).
    """
    times = usable_times(cmds)
    t0 = int(times.min())
    last_cmd = int(times.max())
    if cmds.end_ns is not None:  # the receive times jumped back: the bag ends there for them
        bag_end_ns = min(bag_end_ns, cmds.end_ns)
    end = max(last_cmd, int(cmds.clock(np.array([bag_end_ns]))[0]))
    rest = _rest_tail_ns(config, cmds, last_cmd)
    margin = int(2 * NS_PER_S / rate)
    tail = 0 if rest is None else max(0, rest + margin - end)
    return t0, end, tail, rest


def at_rest(out: Mapping[str, np.ndarray]) -> bool:
    """Return True if the last tick of :func:`simulate`'s arrays is at rest."""
    return all(abs(float(out[k][-1])) < _REST for k in ('v', 'omega', 'true_v', 'true_omega'))


def _simulate(config: BaseConfig, robots: Sequence[Robot], t0: int,
              ticks: np.ndarray, world: Optional[World] = None) -> List[Dict[str, np.ndarray]]:
    rel = (ticks - t0) * 1e-9
    if len(robots) == 1:  # the fleet of one: the single base's core, vectorised over the ticks
        r = robots[0]
        mine = replace(config, seed=int(r.seed), initial_pose=tuple(r.pose))
        return [simulate(mine, (r.cmds.time_ns - t0) * 1e-9, r.cmds.v, r.cmds.omega, rel,
                         world=world)]
    poses = np.array([r.pose for r in robots], dtype=float)
    commands = [((r.cmds.time_ns - t0) * 1e-9, r.cmds.v, r.cmds.omega) for r in robots]
    return simulate_fleet(config, poses, [int(r.seed) for r in robots], commands, rel,
                          world=world)


def simulate_robots(config: BaseConfig, robots: Sequence[Robot], bag_end_ns: int, rate: float,
                    max_ticks: int = MAX_TICKS,
                    make_world: Optional[Callable[[], World]] = None
                    ) -> Tuple[np.ndarray, Optional[World]]:
    """
    Give every robot its results (:attr:`Robot.out`) on one shared timeline; return the ticks.

    Times go to the core in seconds relative to the first command, computed from integer
    nanoseconds, so long bags keep full resolution.

    :param config: the configuration every robot shares (each has its own seed and pose).
    :param robots: one or more robots.
    :param bag_end_ns: the bag's last receive time.
    :param rate: the tick rate, Hz.
    :param max_ticks: refuse more ticks than this (0: no bound).
    :param make_world: builds the robots' world (a map: collisions), afresh for each run;
        None: no world.
    :returns: the ticks, int64 ns, and the world of the last run (None without one).
    :raises ReplayError: if the ticks would be more than ``max_ticks``.
    """
    spans = [command_span(config, r.cmds, bag_end_ns, rate) for r in robots]
    times = np.concatenate([usable_times(r.cmds) for r in robots])
    t0 = min(s[0] for s in spans)
    end = max(s[1] for s in spans)
    tail = max(max(0, s[1] + s[2] - end) for s in spans)
    moving = any(s[3] is not None for s in spans)
    world = None
    for _ in range(_MAX_TAIL_DOUBLINGS + 1):
        ticks = tick_times_ns(t0, end + tail, rate, max_ticks, times)
        world = None if make_world is None else make_world()
        for robot, out in zip(robots, _simulate(config, robots, t0, ticks, world)):
            robot.out = out
        if not moving or config.model == 'kinematic' or all(at_rest(r.out) for r in robots):
            break
        tail = 2 * tail + int(NS_PER_S)
    return ticks, world
