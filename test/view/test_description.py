"""The robot description for the viewer, and the wheels' transforms (no ROS needed)."""

import math

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.view.description import (
    axis_angle_quaternion, expand, JointTransforms, multiply, parse_joints, rpy_quaternion)
from diffdrive_ros.view.robots import prefixed
from diffdrive_ros.view.topics import is_viewed, robot_namespace
import numpy as np
import pytest


def _rotate(q: tuple, v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_rpy_quaternion_is_fixed_axis_roll_pitch_yaw() -> None:
    """URDF rpy turns as Rz(yaw) Ry(pitch) Rx(roll)."""
    q = rpy_quaternion(0.3, -0.4, 1.1)
    expect = multiply(axis_angle_quaternion((0, 0, 1), 1.1), multiply(
        axis_angle_quaternion((0, 1, 0), -0.4), axis_angle_quaternion((1, 0, 0), 0.3)))
    assert np.allclose(q, expect)


def test_axis_angle_turns_about_the_axis() -> None:
    """A quarter turn about +y takes +x to -z."""
    q = axis_angle_quaternion((0, 2, 0), math.pi / 2)
    assert np.allclose(_rotate(q, np.array([1.0, 0, 0])), [0, 0, -1])


def test_prefixing_links_matches_the_xacro_prefix() -> None:
    """The view expands once and prefixes per robot; the joints equal xacro's prefix:=r1/."""
    assert parse_joints(prefixed(expand(''), 'r1/')) == parse_joints(expand('r1/'))


def test_wheel_transforms_follow_the_joint_positions() -> None:
    """Each moving joint: origin, then the position about the axis; caster and laser are static."""
    joints = JointTransforms(expand(''))
    assert joints.joint_names == ['left_wheel_joint', 'right_wheel_joint']
    assert [j.child for j in joints.fixed] == ['caster_link', 'base_scan', 'imu_link']
    positions = {'left_wheel_joint': 0.7, 'right_wheel_joint': -2.0}
    data = joints.moving_transforms(1_500_000_000, positions)
    layout = FixedLayout('tf2_msgs/msg/TFMessage', {'transforms': [
        {'header': {'frame_id': 'base_link'}, 'child_frame_id': c,
         'transform': {'rotation': {'w': 1.0}}} for c in ('left_wheel_link', 'right_wheel_link')]})
    assert len(data) == layout.size
    rec = np.frombuffer(data, dtype=np.uint8)
    for i, (angle, y) in enumerate(((0.7, 0.15), (-2.0, -0.15))):
        off = layout.leaves[f'transforms[{i}].transform.rotation.x'][0]
        q = rec[off:off + 32].view('<f8')
        assert np.allclose(q, axis_angle_quaternion((0, 1, 0), angle))
        off = layout.leaves[f'transforms[{i}].transform.translation.x'][0]
        assert np.allclose(rec[off:off + 24].view('<f8'), [0.0, y, 0.05])
        off = layout.leaves[f'transforms[{i}].header.stamp.sec'][0]
        assert rec[off:off + 8].view('<i4').tolist() == [1, 500_000_000]


def test_with_footprint_frame_id_the_view_latches_base_footprint_to_base_link(
        tmp_path: object) -> None:
    """
    A parameter file with footprint_frame_id: the view's model holds base_footprint -> base_link.

    So the 3D panel reaches the prefixed model from odom -> base_footprint (the node's /tf),
    as robot_state_publisher would from the same URDF (REP 105; nav2_loopback_sim's layout).
    """
    params = tmp_path / 'nav2.yaml'
    params.write_text('base_node:\n  ros__parameters:\n    footprint_frame_id: base_footprint\n')
    joints = JointTransforms(prefixed(expand('', str(params)), 'r1/'))
    fixed = {(j.parent, j.child) for j in joints.fixed}
    assert ('r1/base_footprint', 'r1/base_link') in fixed
    assert joints.static(0) is not None


@pytest.mark.parametrize('topic, viewed', [
    ('/odom', True), ('/r7/odom', True), ('/r7/joint_states', True), ('/tf', True),
    ('/tf_static', True), ('/map', True), ('/r2/scan', True), ('/tracking_error', True),
    ('/imu', True), ('/r2/imu', True),
    ('/cmd_vel', False), ('/clock', False), ('/rosout', False), ('/parameter_events', False)])
def test_the_package_topics_are_viewed(topic: str, viewed: bool) -> None:
    """The package's topics, in any namespace; not the commands or the ROS internals."""
    assert is_viewed(topic) is viewed


def test_a_robot_is_the_namespace_of_its_joint_states() -> None:
    """/joint_states: the robot of /; /r1/joint_states: of /r1; other topics: none."""
    assert robot_namespace('/joint_states') == '/'
    assert robot_namespace('/fleet/r1/joint_states') == '/fleet/r1'
    assert robot_namespace('/r1/odom') is None
