"""
params/robots.py: the ``robots`` launch argument in our form and in Nav2's two.

Nav2's forms are those of navigation2's nav2_bringup/launch/cloned_multi_tb3_simulation_launch.py:
branch jazzy, ``name={x: .., y: .., yaw: ..}; ...`` (nav2_common's ParseMultiRobotPose), and
branch main, ``{name: .., pose: {..}}; ...``.
"""

from diffdrive_ros.params.robots import parse_robots
from hypothesis import given, strategies as st
import pytest


def test_our_list_gives_names_and_no_poses() -> None:
    """``[a, b]``: the poses are initial_poses' or the layout's."""
    assert parse_robots('[a, b]') == (['a', 'b'], None)


def test_jazzys_form_gives_names_and_poses_missing_keys_zero() -> None:
    """Missing pose keys are 0, as ParseMultiRobotPose leaves them to the launch's defaults."""
    assert parse_robots('robot1={x: 1.0, y: 1.0, yaw: 0.0}; robot2={x: -1.0, yaw: 1.57};') \
        == (['robot1', 'robot2'], [1.0, 1.0, 0.0, -1.0, 0.0, 1.57])
    assert parse_robots('r={}') == (['r'], [0.0, 0.0, 0.0])


def test_mains_form_gives_names_and_poses() -> None:
    """The default of main's cloned bringup, z, roll and pitch 0."""
    text = ("{name: 'robot1', pose: {x: 0.5, y: 0.5, yaw: 0}};"
            "{name: 'robot2', pose: {x: -0.5, y: -0.5, z: 0, roll: 0, pitch: 0, yaw: 1.5707}}")
    assert parse_robots(text) == (['robot1', 'robot2'], [0.5, 0.5, 0.0, -0.5, -0.5, 1.5707])


@pytest.mark.parametrize('text, words', [
    ('', ['not a YAML list']),
    ('[]', ['not a YAML list']),
    ('r={x: .nan}', ['finite']),
    ('r={x: true}', ['finite']),
    ('r=[1, 2]', ['not a mapping']),
    ('r={roll: 0.1}', ['roll', 'planar']),
    ('{name: r, pose: {x: 1}, colour: red}', ["unknown key 'colour'"]),
    ('{pose: {x: 1}}', ['neither']),
])
def test_bad_input_is_one_line(text: str, words: list) -> None:
    """Each refusal is one line naming what is wrong."""
    with pytest.raises(ValueError) as err:
        parse_robots(text)
    assert '\n' not in str(err.value)
    for word in words:
        assert word in str(err.value)


@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-4.0, 4.0)),
                min_size=1, max_size=8))
def test_jazzys_form_round_trips(poses: list) -> None:
    """Poses written in Jazzy's form come back exactly, in order."""
    text = '; '.join(f'robot{i}={{x: {x!r}, y: {y!r}, yaw: {w!r}}}'
                     for i, (x, y, w) in enumerate(poses))
    names, flat = parse_robots(text)
    assert names == [f'robot{i}' for i in range(len(poses))]
    assert flat == [v for pose in poses for v in pose]
