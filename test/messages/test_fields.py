"""Tests of diffdrive_ros.messages.fields: stamps and yaw written into messages."""

import math

from builtin_interfaces.msg import Time
from diffdrive_ros.core import geometry
from diffdrive_ros.messages import fields
from geometry_msgs.msg import Quaternion
import pytest


@pytest.mark.parametrize('yaw', [0.0, 0.3, -1.2, math.pi / 2, 3.0, -3.1])
def test_yaw_quaternion_round_trip(yaw: float) -> None:
    """set_yaw writes a unit quaternion about z; quaternion_to_yaw reads it back."""
    q = Quaternion()
    fields.set_yaw(q, yaw)
    assert (q.x, q.y) == (0.0, 0.0)
    assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0)
    assert (q.z, q.w) == pytest.approx(geometry.yaw_to_quaternion(yaw)[2:])
    assert geometry.quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(yaw)


def test_time_conversions() -> None:
    """builtin_interfaces/Time -> seconds, and nanoseconds written in place."""
    assert fields.time_to_seconds(Time(sec=12, nanosec=250_000_000)) == 12.25
    target = Time()
    fields.stamp_from_ns(target, 3_000_000_007)
    assert (target.sec, target.nanosec) == (3, 7)
    assert fields.time_to_ns(Time(sec=3, nanosec=7)) == 3_000_000_007
