"""
Writing into pre-built ROS messages, and reading their times: no ROS import.

The functions take any object with the fields of the message named (an rclpy message, or a test
double), so a timer callback fills messages it built once and allocates as little as possible.
The geometry is :mod:`diffdrive_ros.core.geometry`; the units :mod:`diffdrive_ros.core.units`.
"""

from typing import Any

from diffdrive_ros.core.geometry import yaw_to_quaternion
from diffdrive_ros.core.units import NS_PER_S


def set_yaw(quaternion: Any, yaw: float) -> None:
    """
    Write a rotation by ``yaw`` about z into a ``geometry_msgs/Quaternion`` in place.

    Only z and w are written; x and y stay as built (zero).

    :param quaternion: the message to fill.
    :param yaw: heading in radians.
    """
    _, _, quaternion.z, quaternion.w = yaw_to_quaternion(yaw)


def time_to_seconds(stamp: Any) -> float:
    """
    Convert a ``builtin_interfaces/Time`` to seconds.

    :param stamp: the message (``sec``, ``nanosec``).
    """
    return stamp.sec + stamp.nanosec * 1e-9


def time_to_ns(stamp: Any) -> int:
    """
    Convert a ``builtin_interfaces/Time`` to integer nanoseconds.

    :param stamp: the message (``sec``, ``nanosec``).
    """
    return stamp.sec * NS_PER_S + stamp.nanosec


def stamp_from_ns(stamp: Any, nanoseconds: int) -> None:
    """
    Write a time given in nanoseconds into a ``builtin_interfaces/Time`` in place.

    :param stamp: the message to fill.
    :param nanoseconds: the time, ``rclpy.time.Time.nanoseconds``.
    """
    stamp.sec = nanoseconds // NS_PER_S
    stamp.nanosec = nanoseconds % NS_PER_S
