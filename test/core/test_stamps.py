"""
The one stamp policy (core.stamps): believed stamps, fallback to the receive time.

And the rule of a clock that jumps backwards, held in both models (the single base and the
fleet).
"""

import math
from typing import Any, Optional

from diffdrive_ros.core.base import BaseConfig, BaseSimulator
from diffdrive_ros.core.fleet import FleetSimulator
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.stamps import command_times, held_command_times, RateSchedule
from diffdrive_ros.core.stamps import STAMP_TOLERANCE_NS
from diffdrive_ros.core.units import NS_PER_S
from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

T = 1_700_000_000 * NS_PER_S  # a wall-clock-like receive time


def test_unstamped_commands_take_their_receive_time() -> None:
    """A zero stamp (a Twist, or an unset header) is the receive time, and is not reported."""
    times, replaced = command_times([0, 0], [T, T + 5])
    np.testing.assert_array_equal(times, [T, T + 5])
    assert not replaced.any()


def test_a_believed_stamp_is_kept() -> None:
    """A stamp 0.3 s before its receive time (a slow link) is the command's time."""
    times, replaced = command_times([T - 3 * NS_PER_S // 10], [T])
    assert times[0] == T - 3 * NS_PER_S // 10
    assert not replaced.any()


def test_a_future_stamp_is_never_later_than_its_receive_time() -> None:
    """Skew within the tolerance: the age (now - time) can never come out negative."""
    times, replaced = command_times([T + NS_PER_S // 2], [T])
    assert times[0] == T
    assert not replaced.any()


def test_an_hour_ahead_falls_back_to_the_receive_time() -> None:
    """The issue's case: a wall-stamped teleop one hour ahead of a node on sim time."""
    times, replaced = command_times([T + 3600 * NS_PER_S, T - 3600 * NS_PER_S], [T, T])
    np.testing.assert_array_equal(times, [T, T])
    np.testing.assert_array_equal(replaced, [True, True])


def test_garbage_stamps_do_not_overflow() -> None:
    """int64 extremes are replaced, with no overflow in the distance."""
    big = np.iinfo(np.int64)
    times, replaced = command_times([big.max, big.min], [-T, T])
    np.testing.assert_array_equal(times, [-T, T])
    assert replaced.all()


@given(st.integers(-2 ** 62, 2 ** 62), st.integers(-2 ** 62, 2 ** 62))
def test_time_is_never_after_receipt_nor_beyond_the_tolerance(stamp: int, received: int) -> None:
    """Property: received - tolerance <= time <= received, whatever the stamp."""
    times, replaced = command_times([stamp], [received])
    assert received - STAMP_TOLERANCE_NS <= times[0] <= received
    assert bool(replaced[0]) == (stamp != 0 and abs(stamp - received) > STAMP_TOLERANCE_NS)


class _One:
    """The single base behind the fleet's interface (robot 0)."""

    def __init__(self, config: BaseConfig) -> None:
        self.sim = BaseSimulator(config)

    def command(self, v: float, stamp: float) -> None:
        self.sim.set_command(v, 0.0, stamp)

    def step(self, now: float, dt: float) -> float:
        return float(self.sim.step(now, dt).pose[0])


class _Fleet:
    """A fleet of two; robot 0 is driven, robot 1 never is."""

    def __init__(self, config: BaseConfig) -> None:
        self.sim = FleetSimulator(config, [[0.0, 0.0, 0.0], [0.0, 5.0, 0.0]], [1, 2])

    def command(self, v: float, stamp: float) -> None:
        self.sim.set_commands([0], [v], [0.0], [stamp])

    def step(self, now: float, dt: float) -> float:
        return float(self.sim.step(now, dt).pose[0, 0])


MODELS = {'base': _One, 'fleet': _Fleet}
DT = 0.02


def _run(sim: Any, start: float, ticks: int, command: Optional[float] = None) -> float:
    """Tick ``ticks`` times from ``start``, giving ``command`` before each tick; return x."""
    x = 0.0
    for k in range(ticks):
        now = start + k * DT
        if command is not None:
            sim.command(command, now)
        x = sim.step(now, 0.0 if k == 0 else DT)
    return x


@pytest.mark.parametrize('which', MODELS)
@pytest.mark.parametrize('timeout', [0.5, 0.0])
@pytest.mark.parametrize('delay', [0.0, 0.1])
def test_a_command_received_before_a_backwards_jump_never_drives(which: str, timeout: float,
                                                                 delay: float) -> None:
    """
    The issue's run: v = 1 for 1 s, stop; /clock jumps back 52 s; nothing drives.

    Before: the held command's stamp was clamped to the new time, fresh again, and the base
    drove at 1 m/s for the timeout (0.5 m), or for ever with the timeout off.
    """
    cfg = BaseConfig(Geometry(0.05, 0.3), cmd_vel_timeout=timeout, cmd_vel_delay=delay)
    sim = MODELS[which](cfg)
    x = _run(sim, 60.0, 51, command=1.0)  # 1 s at 1 m/s, the last command at t = 61
    if timeout > 0:
        x = _run(sim, 61.02, 50)  # no more commands: the base stops
    # a command that arrived before the jump but after the last tick (stamped 62)
    sim.command(1.0, 62.0)
    after = [sim.step(10.0 + k * DT, 0.0 if k == 0 else DT) for k in range(60)]
    assert after == [x] * 60
    # after the jump, a new command drives at once, as any command does
    assert _run(sim, 11.2, 10, command=0.5) > x


@pytest.mark.parametrize('which', MODELS)
def test_a_command_given_after_the_jump_drives(which: str) -> None:
    """Stamped at or before the new time, a command given since the last tick is kept."""
    cfg = BaseConfig(Geometry(0.05, 0.3), cmd_vel_timeout=0.5)
    sim = MODELS[which](cfg)
    x = _run(sim, 60.0, 10, command=1.0)
    sim.command(1.0, 9.99)
    y = [sim.step(10.0 + k * DT, 0.0 if k == 0 else DT) for k in range(11)]
    assert y[0] == x and y[-1] == pytest.approx(x + 0.2, abs=1e-9)


def test_the_rule_itself() -> None:
    """No jump: clamped to the tick. A jump: held ones and later-than-the-tick ones go."""
    times, gone = held_command_times([5.0, 12.0, -math.inf], [False, True, False], 10.0, 9.0)
    np.testing.assert_array_equal(times, [5.0, 10.0, -math.inf])
    assert not gone.any()
    times, gone = held_command_times([5.0, 12.0, 7.0, -math.inf], [False, True, True, False],
                                     10.0, 60.0)
    np.testing.assert_array_equal(gone, [True, True, False, False])
    np.testing.assert_array_equal(times, [-math.inf, -math.inf, 7.0, -math.inf])


def test_rate_schedule_restarts_after_a_backwards_jump() -> None:
    """
    A clock that jumps back (a looped bag, a restarted simulator) restarts the schedule.

    It failed before: the schedule waited for the old time to come round again, so the scans
    and the IMU (its one schedule) fell silent for as long as the clock had jumped back.
    """
    ms = 1_000_000
    schedule = RateSchedule(50.0)
    assert all(schedule.due(k * 20 * ms) for k in range(100))         # up to 1.98 s
    after = [schedule.due(500 * ms + k * 20 * ms) for k in range(10)]  # back to 0.5 s
    assert after == [True] * 10
    # a tick at the same time as the last due one is not a jump (at most one per tick)
    assert not schedule.due(500 * ms + 9 * 20 * ms)


def test_a_schedule_restarts_when_the_clock_jumps_backwards() -> None:
    """
    The scans and the IMU follow a clock that went back (a bag looped, a simulator reset).

    Before, a schedule waited for the clock to come back to where it had been: after a jump
    from 1000 s to 0 the scan and the IMU said nothing for 1000 s while odom went on.
    """
    schedule = RateSchedule(10.0)
    ticks = [1000 * NS_PER_S + k * NS_PER_S // 50 for k in range(6)]
    assert [schedule.due(t) for t in ticks] == [True] + [False] * 4 + [True]
    back = [k * NS_PER_S // 50 for k in range(6)]
    assert [schedule.due(t) for t in back] == [True] + [False] * 4 + [True]
    # a tick at the very time of the last due one is no jump: not due twice
    schedule = RateSchedule(10.0)
    assert schedule.due(NS_PER_S) and not schedule.due(NS_PER_S)


@pytest.mark.parametrize('shift', [-20, -1, 3, -(2 ** 63) // 100_000_000 + 1,
                                   (2 ** 63 - 2 * NS_PER_S) // 100_000_000])
def test_a_staggered_schedule_is_the_same_shifted_by_whole_periods(shift: int) -> None:
    """
    Ticks moved by whole periods find the same robots due: negative times and 2**63 alike.

    The grid is the clock's, ``phase + m P`` for every integer ``m``, so the clock's zero is
    no special time, nor are the ends of int64. Failed before: until a robot was due, a tick
    earlier than 0 counted as a jump back (the last due tick started at 0) and claimed one
    tick's share, so a late tick lost robots (robot 1 not due at the second tick here).
    """
    from diffdrive_ros.core.stamps import StaggeredSchedule

    tick, period = 10_000_000, 100_000_000
    steps = [0, 30, 30, 10, 0, 25, 140, 10, 10, -60, 20, 20, 20]  # late, standing, back
    ticks = [12_000_000 + 1_000_000 * sum(steps[:k + 1]) for k in range(len(steps))]
    here, there = StaggeredSchedule(10.0, 4, tick), StaggeredSchedule(10.0, 4, tick)
    want = [here.due(t).tolist() for t in ticks]
    assert want[1] == [1]
    assert [there.due(np.int64(t + shift * period)).tolist() for t in ticks] == want


def test_a_jump_back_before_any_robot_was_due_is_a_first_tick_again() -> None:
    """
    The first tick finds no robot due, then the clock jumps back 995 s: the scans go on.

    Failed before: the jump was not seen (no robot due yet), so nothing was due until the
    clock came back to 1000 s.
    """
    from diffdrive_ros.core.stamps import StaggeredSchedule

    schedule = StaggeredSchedule(10.0, 4, 10_000_000)
    assert schedule.due(1000 * NS_PER_S + 12_000_000).size == 0  # (1000.002, 1000.012]: none
    ticks = [5 * NS_PER_S + 12_000_000 + k * 10_000_000 for k in range(10)]
    assert [schedule.due(t).tolist() for t in ticks] == [
        [], [], [1], [], [2], [], [], [3], [], [0]]


@pytest.mark.parametrize('turns', [[0.5, 1.5], [0.0, 1.0], [0, 2 ** 64], ['0', '1'], [0, -1],
                                   [1, 1], [0]])
def test_a_staggered_schedule_refuses_turns_that_are_not_distinct_integers_below_slots(
        turns: list) -> None:
    """
    Turns are distinct integers in ``0 .. S-1``: anything else is one ValueError saying so.

    Failed before: 0.5 and 1.5 were truncated to turns 0 and 1 (and 0.0, 1.0 taken), 2**64
    was an OverflowError, and '0', '1' were parsed.
    """
    from diffdrive_ros.core.stamps import StaggeredSchedule

    with pytest.raises(ValueError, match=r'turns must be 2 distinct integers in 0\.\.2'):
        StaggeredSchedule(10.0, 2, turns=turns, slots=3)
    assert StaggeredSchedule(10.0, 2, turns=np.array([2, 0]), slots=3).phases.tolist() == [
        66_666_666, 0]
