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

from typing import Tuple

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
