"""Tracking metrics (diffdrive_ros.core.analysis) against hand-computed cases; no ROS."""

import math

from diffdrive_ros.core import analysis
import numpy as np
import pytest


def _line(n: int = 11, length: float = 10.0) -> np.ndarray:
    return np.stack([np.linspace(0.0, length, n), np.zeros(n)], axis=1)


def test_straight_line_offset_gives_the_offset_everywhere() -> None:
    """Poses 0.1 m left of the x axis, heading along it: cross-track +0.1, heading error 0."""
    x = np.linspace(0.5, 9.5, 50)
    poses = np.stack([x, np.full_like(x, 0.1), np.zeros_like(x)], axis=1)
    proj = analysis.project(poses, _line())
    np.testing.assert_allclose(proj.cross_track, 0.1, atol=1e-12)
    np.testing.assert_allclose(proj.heading_error, 0.0, atol=1e-12)
    np.testing.assert_allclose(proj.point[:, 0], x, atol=1e-12)
    np.testing.assert_allclose(proj.arc_length, x, atol=1e-12)


def test_sign_is_positive_left_of_the_direction_of_travel() -> None:
    """Right of the path is negative; reversing the path flips the sign."""
    poses = np.array([[5.0, -0.2, 0.0], [5.0, 0.3, 0.0]])
    np.testing.assert_allclose(analysis.cross_track_error(poses, _line()), [-0.2, 0.3])
    np.testing.assert_allclose(analysis.cross_track_error(poses, _line()[::-1]), [0.2, -0.3])


def test_heading_error_against_the_segment_direction() -> None:
    """A 45 degree path; a pose heading along x is -45 degrees off, wrapped into (-pi, pi]."""
    path = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    poses = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, math.pi], [1.0, 1.0, -3.0 * math.pi / 4]])
    herr = analysis.heading_error(poses, path)
    np.testing.assert_allclose(herr, [-math.pi / 4, 3 * math.pi / 4, math.pi], atol=1e-12)


def test_distance_to_a_vertex_beyond_the_ends_and_at_a_corner() -> None:
    """Past the end, the nearest point is the end vertex; outside a corner, the corner."""
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])  # left turn at (1, 0)
    poses = np.array([[-3.0, 4.0], [1.3, -0.4], [0.5, 0.2]])
    proj = analysis.project(poses, path)
    np.testing.assert_allclose(np.abs(proj.cross_track), [5.0, 0.5, 0.2], atol=1e-12)
    np.testing.assert_allclose(proj.point, [[0.0, 0.0], [1.0, 0.0], [0.5, 0.0]], atol=1e-12)
    assert math.isnan(proj.heading_error[0])  # no yaw given: no heading error


def test_circle_polyline_cross_track() -> None:
    """Finely sampled unit circle (ccw): a point at radius 1.2 is 0.2 outside (right, < 0)."""
    s = np.linspace(0.0, 2 * math.pi, 2001)
    path = np.stack([np.cos(s), np.sin(s)], axis=1)
    ang = np.linspace(0.1, 6.0, 25)
    poses = np.stack([1.2 * np.cos(ang), 1.2 * np.sin(ang), ang + math.pi / 2], axis=1)
    proj = analysis.project(poses, path)
    # Chord sag of a 2000-gon: R (1 - cos(pi/2000)) ~ 1.2e-6 m.
    np.testing.assert_allclose(proj.cross_track, -0.2, atol=2e-6)
    np.testing.assert_allclose(proj.heading_error, 0.0, atol=2e-3)


def test_vertex_yaws_are_interpolated_and_reverse_driving_is_judged_by_them() -> None:
    """A path driven backwards carries yaw pi; a base facing backwards has no heading error."""
    path = _line()
    yaw = np.full(path.shape[0], math.pi)
    poses = np.array([[3.3, 0.0, math.pi], [3.3, 0.0, 0.0]])
    herr = analysis.heading_error(poses, path, yaw)
    np.testing.assert_allclose(np.abs(herr), [0.0, math.pi], atol=1e-12)
    # Interpolation between 0 and 0.2 rad at the segment midpoint.
    herr = analysis.heading_error(np.array([[0.5, 0.0, 0.0]]), np.array([[0, 0], [1, 0]]),
                                  np.array([0.0, 0.2]))
    np.testing.assert_allclose(herr, [-0.1], atol=1e-12)
    # ... and the shorter way round across +-pi.
    herr = analysis.heading_error(np.array([[0.5, 0.0, math.pi]]), np.array([[0, 0], [1, 0]]),
                                  np.array([3.0, -3.0]))
    np.testing.assert_allclose(herr, [0.0], atol=1e-12)


def test_self_crossing_path_keeps_to_the_branch_the_heading_agrees_with() -> None:
    """
    Two branches cross at the origin; a pose on the x branch near it stays on the x branch.

    The pose (0.05, 0.01) heading along +x is 0.01 m from the x branch and 0.05 m from the
    y branch: plain nearest picks x too. Move it to (0.005, 0.02): 0.005 m from the y branch,
    0.02 m from the x branch; the heading (0 vs pi/2, costing 0.25 * pi/2 = 0.39 m) keeps it on
    the x branch, so the heading error is 0 and the cross-track 0.02, not a 90 degree spike.
    """
    path = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0],
                     [0.0, 0.5], [0.0, -1.0]])
    poses = np.array([[0.005, 0.02, 0.0]])
    proj = analysis.project(poses, path)
    np.testing.assert_allclose(proj.cross_track, [0.02], atol=1e-12)
    np.testing.assert_allclose(proj.heading_error, [0.0], atol=1e-12)
    plain = analysis.project(poses, path, heading_weight=0.0)
    np.testing.assert_allclose(np.abs(plain.cross_track), [0.005], atol=1e-12)
    np.testing.assert_allclose(plain.heading_error, [math.pi / 2], atol=1e-12)


def test_duplicate_vertices_and_degenerate_paths() -> None:
    """Repeated vertices are ignored; fewer than 2 distinct points is a clear error."""
    path = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(analysis.cross_track_error(np.array([[1.0, 0.5, 0.0]]), path),
                               [0.5])
    with pytest.raises(ValueError, match='at least 2 distinct'):
        analysis.project(np.zeros((1, 3)), np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match='poses must be'):
        analysis.project(np.zeros(3), _line())
    with pytest.raises(ValueError, match='path_yaw has 2 values'):
        analysis.project(np.zeros((1, 3)), _line(), np.zeros(2))


def test_long_inputs_are_processed_in_blocks_with_the_same_result(monkeypatch) -> None:
    """Blocking over poses (to bound memory) does not change the answer."""
    rng = np.random.default_rng(1)
    s = np.linspace(0.0, 2 * math.pi, 300)
    path = np.stack([np.sin(s), np.sin(s) * np.cos(s)], axis=1)
    poses = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.uniform(-3, 3, 500)])
    whole = analysis.project(poses, path)
    monkeypatch.setattr(analysis, '_BLOCK', 1000)  # 3 poses per block
    blocked = analysis.project(poses, path)
    np.testing.assert_array_equal(whole.cross_track, blocked.cross_track)
    np.testing.assert_array_equal(whole.segment, blocked.segment)


def test_rms_and_max_abs() -> None:
    """RMS of [3, -4] is sqrt(12.5); max |.| is 4; NaNs are ignored; empty gives NaN."""
    assert analysis.rms([3.0, -4.0, math.nan]) == pytest.approx(math.sqrt(12.5))
    assert analysis.max_abs([3.0, -4.0, math.nan]) == 4.0
    assert math.isnan(analysis.rms([])) and math.isnan(analysis.max_abs([math.nan]))


def test_interpolate_poses_and_hold() -> None:
    """Linear interpolation (yaw across +-pi the short way); zero-order hold of commands."""
    ref = np.array([[0.0, 0.0, 3.0], [2.0, 4.0, -3.0]])
    out = analysis.interpolate_poses(np.array([-1.0, 0.5, 2.0]), np.array([0.0, 1.0]), ref)
    np.testing.assert_allclose(out[1, :2], [1.0, 2.0])
    assert abs(out[1, 2]) == pytest.approx(math.pi)
    np.testing.assert_allclose(out[0], ref[0])
    np.testing.assert_allclose(out[2], ref[1])
    held = analysis.hold(np.array([-1.0, 0.0, 0.5, 1.0, 5.0]), np.array([0.0, 1.0]),
                         np.array([10.0, 20.0]), initial=0.0)
    np.testing.assert_array_equal(held, [0.0, 10.0, 10.0, 20.0, 20.0])
    assert np.isnan(analysis.hold(np.array([1.0]), np.array([]), np.array([]))).all()


def test_tracking_metrics_on_a_hand_made_run() -> None:
    """A run 0.1 m off a line for half the time and on it after: RMS 0.1/sqrt(2), max 0.1."""
    t = np.arange(10) * 0.1
    y = np.where(np.arange(10) < 5, 0.1, 0.0)
    poses = np.stack([t, y, np.zeros(10)], axis=1)
    m = analysis.tracking_metrics(t, poses, _line())
    assert m.duration == pytest.approx(0.9) and m.samples == 10
    assert m.rms_cross_track == pytest.approx(0.1 / math.sqrt(2))
    assert m.max_cross_track == pytest.approx(0.1)
    assert m.rms_heading == 0.0 and m.final_position_error == 0.0
    assert m.final_reference == 'path'
    m = analysis.tracking_metrics(t, poses, _line(), final_reference=[0.9, 0.3, 0.4])
    assert m.final_position_error == pytest.approx(0.3)
    assert m.final_heading_error == pytest.approx(-0.4)
    assert m.final_reference == 'reference_pose'
