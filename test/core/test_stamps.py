"""The one stamp policy (core.stamps): believed stamps, fallback to the receive time."""

from diffdrive_ros.core.stamps import command_times, STAMP_TOLERANCE_NS
from diffdrive_ros.core.units import NS_PER_S
from hypothesis import given
from hypothesis import strategies as st
import numpy as np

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
