"""Output labels shared by base_node and replay (diffdrive_ros.messages.frames); no ROS."""

from diffdrive_ros.messages.frames import covariance, OutputFrames, push_namespace
from diffdrive_ros.messages.frames import resolve_frame_prefix, robot_name, shared_frames
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import resolve
import pytest


@pytest.mark.parametrize('prefix, namespace, enable, expected', [
    ('', '/', True, ''),
    ('', '/robot1', True, 'robot1/'),
    ('', '/fleet/robot1', True, 'fleet/robot1/'),
    ('r2', '/robot1', True, 'r2/'),
    ('/r2/', '/', True, 'r2/'),
    ('~/arm', '/robot1', True, 'robot1/arm/'),
    ('r2', '/robot1', False, ''),
])
def test_frame_prefix_like_diff_drive_controller(prefix: str, namespace: str, enable: bool,
                                                 expected: str) -> None:
    """tf_frame_prefix, or the namespace when empty; no leading slash, one trailing slash."""
    assert resolve_frame_prefix(prefix, namespace, enable) == expected


def test_covariance_puts_the_diagonal_on_the_diagonal() -> None:
    """Six variances land at the row-major 6x6 diagonal, zeros elsewhere."""
    cov = covariance([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert len(cov) == 36
    assert [cov[7 * i] for i in range(6)] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert sum(cov) == 21.0


def test_output_frames_from_params_in_a_namespace() -> None:
    """Frames take the namespace prefix; joints keep left-right order."""
    params = resolve(BASE_PARAMS, {'left_wheel_joint': 'wl', 'right_wheel_joint': 'wr',
                                   'base_frame_id': 'base_footprint'})
    frames = OutputFrames.from_params(params, '/robot1')
    assert (frames.odom_frame, frames.base_frame) == ('robot1/odom', 'robot1/base_footprint')
    assert frames.joints == ('wl', 'wr')
    assert frames.pose_covariance[35] == params['pose_covariance_diagonal'][5]
    assert OutputFrames.from_params(params).odom_frame == 'odom'


@pytest.mark.parametrize('current, pushed, expected', [
    ('', '', '/'), ('', 'robot1', '/robot1'), ('', '/robot1/', '/robot1'),
    ('/site', 'robot1', '/site/robot1'), ('/site', '/robot1', '/robot1'),
    ('/site/', 'a/b', '/site/a/b'), ('/site', '', '/site'),
])
def test_push_namespace_is_push_ros_namespaces_rule(
        current: str, pushed: str, expected: str) -> None:
    """Relative appends, absolute replaces, trailing slashes go (launch_ros PushRosNamespace)."""
    assert push_namespace(current, pushed) == expected


def test_launch_prefix_matches_the_nodes() -> None:
    """The prefix a launch file computes is the one base_node resolves in that namespace."""
    assert resolve_frame_prefix('', push_namespace('', 'robot1')) == 'robot1/'
    assert resolve_frame_prefix('', push_namespace('', '')) == ''
    assert resolve_frame_prefix('', push_namespace('/site', 'robot1')) == 'site/robot1/'


def test_one_naming_rule_for_a_robot_s_topics_and_service() -> None:
    """base_node is the robot '': its names are the node's; a fleet's robot r0 has r0/..."""
    assert robot_name('', 'reset_odometry') == 'reset_odometry'
    assert robot_name('r0', 'cmd_vel') == 'r0/cmd_vel'
    assert robot_name('site/r0', 'tf') == 'site/r0/tf'


def test_shared_frames_are_found() -> None:
    """Robots whose prefix lacks their namespace share odom and base_link."""
    values = resolve(BASE_PARAMS, {})
    apart = [OutputFrames.from_params(values, f'/{r}') for r in ('r0', 'r1')]
    assert shared_frames(apart) == []
    same = [OutputFrames.from_params({**values, 'tf_frame_prefix': 'yard'}, f'/{r}')
            for r in ('r0', 'r1')]
    assert shared_frames(same) == ['yard/base_link', 'yard/odom']
    assert shared_frames(same[:1]) == []


def test_the_footprint_layout_labels_odom_s_child_and_latches_base_link() -> None:
    """
    footprint_frame_id (REP 105): odom's child base_footprint, base_footprint -> base_link fixed.

    The layout of nav2_loopback_sim (navigation2 nav2_loopback_sim/loopback_simulator.py,
    base_frame_id base_footprint); empty keeps odom -> base_link and no fixed transform.
    """
    values = resolve(BASE_PARAMS, {'footprint_frame_id': 'base_footprint'})
    f = OutputFrames.from_params(values, '/r1')
    assert (f.odom_frame, f.child_frame, f.base_frame) == ('r1/odom', 'r1/base_footprint',
                                                           'r1/base_link')
    assert f.static_pairs() == [('r1/base_footprint', 'r1/base_link')]
    plain = OutputFrames.from_params(resolve(BASE_PARAMS, {}), '/r1')
    assert (plain.child_frame, plain.static_pairs()) == ('r1/base_link', [])
    unprefixed = resolve(BASE_PARAMS, {'footprint_frame_id': 'base_footprint',
                                       'tf_frame_prefix_enable': False})
    assert shared_frames([OutputFrames.from_params(unprefixed, ns) for ns in ('/a', '/b')]) \
        == ['base_footprint', 'base_link', 'odom']
